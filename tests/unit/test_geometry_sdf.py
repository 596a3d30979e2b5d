import numpy as np

import igl
import trimesh
from avatar.geometry.sdf import closest_normals, closest_point_weights


def test_closest_normals_are_the_closest_faces_normals():
    """On a box, points near a face (inside or outside, not near an edge) get that face's axis; a point
    on the surface gets the surface's normal."""
    m = trimesh.creation.box(extents=(0.4, 0.6, 0.8))
    v, f = np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64)
    pts = np.array([[0.21, 0.0, 0.05], [0.19, 0.05, 0.0], [0.0, -0.3, 0.1], [0.05, 0.0, 0.45], [-0.05, 0.1, -0.38]])
    want = np.array([[1, 0, 0], [1, 0, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
    assert np.allclose(closest_normals(pts, v, f), want, atol=1e-9)


def test_closest_normals_are_radial_around_a_sphere():
    """Inside and outside a unit sphere (not at its centre) the SDF gradient is the radial direction."""
    v, f = igl.icosahedron()
    v, f = igl.upsample(v, f, number_of_subdivs=4)
    v = v / np.linalg.norm(v, axis=1, keepdims=True)
    rng = np.random.default_rng(0)
    d = rng.normal(size=(200, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    pts = d * rng.uniform(0.7, 1.3, size=(200, 1))
    cos = (closest_normals(pts, v, f) * d).sum(-1)
    assert (cos > 0.99).all()


def test_closest_point_weights_interpolate_like_the_surface():
    """At a midpoint subdivision's vertices the weights are the subdivision stencil (ends 1, midpoints 1/2 + 1/2);
    off the surface they interpolate at the closest point (a point above a face's centroid, along its normal: 1/3 each)."""
    from avatar.geometry.subdivide import subdivide, subdivision_matrix

    m = trimesh.creation.icosphere(subdivisions=1)
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    fv, _, _ = subdivide(v, f, 1)
    stencil, _ = subdivision_matrix(f, len(v))
    W = closest_point_weights(fv, v, f)
    np.testing.assert_allclose(W.toarray(), stencil.toarray(), atol=1e-9)
    a, b, c = v[f[0]]
    n = np.cross(b - a, c - a)
    w = closest_point_weights((a + b + c) / 3 + 0.01 * n / np.linalg.norm(n), v, f).toarray()[0]
    np.testing.assert_allclose(w[f[0]], 1 / 3, atol=1e-6)
    assert np.isclose(w.sum(), 1.0)
