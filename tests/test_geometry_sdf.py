import numpy as np

import igl
import trimesh
from avatar.geometry.sdf import closest_normals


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
