import numpy as np
import pytest
from scipy.spatial import cKDTree

import igl
from avatar.geometry.remesh import remesh
from avatar.geometry.subdivide import mesh_quality, subdivide, subdivision_matrix
from tests.helpers.meshes import icosphere


def patch(n=5):
    x, y = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n))
    v = np.stack([x.ravel(), y.ravel(), 0.3 * np.sin(3 * x.ravel()) * y.ravel()], 1)
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    return v, np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)])


def signed_volume(v, f):
    return np.einsum("ij,ij->i", v[f[:, 0]], np.cross(v[f[:, 1]], v[f[:, 2]])).sum() / 6.0


def random_weights(n, j=5, seed=0):
    w = np.random.default_rng(seed).random((n, j)) ** 3
    return (w / w.sum(1, keepdims=True)).astype(np.float32)


def slow_quality(v, f):
    """Reference: dict of undirected edges -> face count, directed edges, union-find components."""
    und, dirs = {}, {}
    for tri in f:
        for k in range(3):
            a, b = int(tri[k]), int(tri[(k + 1) % 3])
            und[tuple(sorted((a, b)))] = und.get(tuple(sorted((a, b))), 0) + 1
            dirs[(a, b)] = dirs.get((a, b), 0) + 1
    parent = list(range(len(v)))

    def find(x):
        while parent[x] != x:
            x = parent[x]
        return x

    for a, b in und:
        parent[find(a)] = find(b)
    used = {int(i) for i in np.unique(f)}
    return {
        "boundary_edges": sum(c == 1 for c in und.values()),
        "nonmanifold_edges": sum(c > 2 for c in und.values()),
        "oriented": all(c == 1 for c in dirs.values()),
        "components": len({find(i) for i in used}),
        "unreferenced_verts": len(v) - len(used),
    }


# ---------------------------------------------------------------- subdivision


@pytest.mark.parametrize("mesh", ["sphere", "patch"])
@pytest.mark.parametrize("method", ["midpoint", "loop"])
def test_subdivide_matches_libigl(mesh, method):
    v, f = icosphere(1, noise=0.05) if mesh == "sphere" else patch()
    for levels in (1, 2):
        vs, fs, _ = subdivide(v, f, levels, method)
        vi, fi = (igl.upsample if method == "midpoint" else igl.loop)(v, f, levels)
        assert fs.shape == (len(f) * 4**levels, 3) and vs.shape == vi.shape
        dist, idx = cKDTree(vi).query(vs)
        assert dist.max() < 1e-12
        # same faces up to vertex renumbering
        ours = {tuple(sorted(t)) for t in idx[fs]}
        assert ours == {tuple(sorted(t)) for t in fi}


@pytest.mark.parametrize("method", ["midpoint", "loop"])
def test_subdivide_weights_and_quality(method):
    v, f = icosphere(1, noise=0.02)
    w = random_weights(len(v))
    vs, fs, ws = subdivide(v, f, 2, method, weights=w)
    assert ws.shape == (len(vs), 5) and ws.dtype == np.float32
    assert (ws >= 0).all()
    np.testing.assert_allclose(ws.sum(1), 1.0, atol=1e-6)
    q = mesh_quality(vs, fs)
    assert q["watertight"] and q["oriented"] and q["degenerate_faces"] == 0 and q["components"] == 1
    assert signed_volume(vs, fs) > 0
    s, _ = subdivision_matrix(f, len(v), method)
    assert s.min() >= 0
    np.testing.assert_allclose(np.asarray(s.sum(1)).ravel(), 1.0, atol=1e-12)


def test_midpoint_weights_are_edge_averages():
    v, f = patch(4)
    w = random_weights(len(v), 3, seed=1)
    vs, fs, ws = subdivide(v, f, 1, "midpoint", weights=w)
    np.testing.assert_allclose(ws[: len(v)], w, atol=1e-7)
    edges = {tuple(sorted((int(t[k]), int(t[(k + 1) % 3])))) for t in f for k in range(3)}
    by_midpoint = {tuple(np.round(0.5 * (v[a] + v[b]), 9)): (a, b) for a, b in edges}
    assert len(by_midpoint) == len(edges) == len(vs) - len(v)
    for k in range(len(v), len(vs)):  # each new vertex is the midpoint of exactly one old edge
        a, b = by_midpoint[tuple(np.round(vs[k], 9))]
        np.testing.assert_allclose(ws[k], 0.5 * (w[a] + w[b]), atol=1e-6)


def test_subdivide_errors():
    v, f = icosphere(0)
    with pytest.raises(ValueError, match="method must be"):
        subdivide(v, f, 1, "sqrt3")
    with pytest.raises(ValueError, match=r"weights must be \[12,J\]"):
        subdivide(v, f, 1, weights=np.ones((11, 2)))
    fan = np.array([[0, 1, 2], [0, 1, 3], [0, 1, 4]])  # one edge shared by three faces
    with pytest.raises(ValueError, match="edge-manifold"):
        subdivide(np.random.rand(5, 3), fan, 1, "loop")
    with pytest.raises(ValueError, match="loop_rule must be"):
        subdivision_matrix(f, len(v), "loop", loop_rule="Warren")


def test_mesh_quality_matches_reference_on_messy_mesh():
    v1, f1 = icosphere(1)
    v2, f2 = patch(4)
    v = np.concatenate([v1, v2 + 5.0, [[9.0, 9.0, 9.0]]])  # last vertex unreferenced
    f = np.concatenate([f1, f2 + len(v1), f1[:1]])  # face 0 duplicated: 3 non-manifold edges
    f = np.concatenate([f, [[len(v1), len(v1), len(v1) + 1]]])  # repeated index: degenerate
    q = mesh_quality(v, f)
    ref = slow_quality(v, f)
    for key, val in ref.items():
        assert q[key] == val, key
    assert q["degenerate_faces"] == 1 and not q["watertight"] and not q["edge_manifold"]


# ---------------------------------------------------------------- remeshing


# (4, 800): 5120 faces > 3 x 800, decimated before the isotropic pass
@pytest.mark.parametrize("level, target", [(3, 800), (3, 4000), (4, 800)])
def test_isotropic_remesh_hits_target_and_stays_closed(level, target):
    v, f = icosphere(level, scale=(1.0, 1.6, 0.7), noise=0.005)
    rv, rf = remesh(v, f, target, "isotropic")
    assert abs(len(rf) - target) <= 0.1 * target
    q = mesh_quality(rv, rf)
    assert q["watertight"] and q["oriented"] and q["degenerate_faces"] == 0 and q["components"] == 1
    assert signed_volume(rv, rf) > 0
    np.testing.assert_allclose(signed_volume(rv, rf), signed_volume(v, f), rtol=0.03)
    dist = np.sqrt(igl.point_mesh_squared_distance(rv, v, f)[0])
    assert dist.max() < 0.02
    # isotropic: edge lengths are fairly uniform
    e = np.linalg.norm(rv[rf] - rv[np.roll(rf, 1, axis=1)], axis=-1).ravel()
    assert e.std() / e.mean() < 0.35


def test_decimate_hits_target():
    v, f = icosphere(3, scale=(1.0, 1.6, 0.7))
    rv, rf = remesh(v, f, 500, "decimate")
    assert abs(len(rf) - 500) <= 50
    q = mesh_quality(rv, rf)
    assert q["watertight"] and q["oriented"] and q["degenerate_faces"] == 0
    with pytest.raises(ValueError, match="cannot raise"):
        remesh(v, f, 10 * len(f), "decimate")
    with pytest.raises(ValueError, match="method must be"):
        remesh(v, f, 500, "voxel")
    with pytest.raises(ValueError, match="max_tries must be >= 1"):
        remesh(v, f, 500, max_tries=0)
