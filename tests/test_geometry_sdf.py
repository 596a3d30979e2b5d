import numpy as np
import pytest
import torch

import igl
import trimesh
from avatar.geometry.sdf import SDFGrid, closest_normals, trilinear
from avatar.io.sdf_store import read_sdf, write_sdf
from avatar.io.store import StoreError, write_group


@pytest.fixture(scope="module")
def sphere_grid():
    v, f = igl.icosahedron()
    v, f = igl.upsample(v, f, number_of_subdivs=4)
    v = v / np.linalg.norm(v, axis=1, keepdims=True)
    return v, f, SDFGrid.from_mesh(v, f, resolution=40, padding=0.2)


def random_points(n, r_lo, r_hi, seed=0):
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return d * rng.uniform(r_lo, r_hi, size=(n, 1)), d


def slow_trilinear(grid, p):
    """Reference: explicit 8-corner weights for one point in voxel coordinates (inside the grid)."""
    i, j, k = (int(np.floor(c)) for c in p)
    tx, ty, tz = p[0] - i, p[1] - j, p[2] - k
    out = 0.0
    for a in (0, 1):
        for b in (0, 1):
            for c in (0, 1):
                w = (tx if a else 1 - tx) * (ty if b else 1 - ty) * (tz if c else 1 - tz)
                out += w * grid[i + a, j + b, k + c]
    return out


def test_grid_values_are_exact_signed_distances(sphere_grid):
    v, f, sdf = sphere_grid
    assert sdf.values.shape == (40, 40, 40)
    ijk = np.array([[3, 5, 7], [20, 20, 20], [39, 0, 12]])
    pts = sdf.origin + sdf.voxel_size * ijk
    ref = igl.signed_distance(pts, v, f)[0]
    got = sdf.sample(torch.from_numpy(pts)).numpy()
    np.testing.assert_allclose(got, ref, atol=1e-6)
    # the box covers the mesh with padding
    assert (sdf.origin < -1.2 + 1e-9).all() and (sdf.origin + 39 * sdf.voxel_size > 1.2 - 1e-9).all()


def test_trilinear_matches_slow_reference():
    rng = np.random.default_rng(1)
    grid = rng.normal(size=(5, 6, 7, 2))
    pts = rng.uniform(0, 1, size=(20, 3)) * (np.array([5, 6, 7]) - 1.0001)
    got = trilinear(torch.from_numpy(grid), torch.from_numpy(pts)).numpy()
    ref = np.array([[slow_trilinear(grid[..., c], p) for c in range(2)] for p in pts])
    np.testing.assert_allclose(got, ref, atol=1e-12)
    # batch shapes are kept; points outside are clamped to the border
    out = trilinear(torch.from_numpy(grid), torch.full((2, 3, 3), -5.0, dtype=torch.float64))
    assert out.shape == (2, 3, 2)
    np.testing.assert_allclose(out[0, 0].numpy(), grid[0, 0, 0])


def test_signs_inside_and_outside(sphere_grid):
    _, _, sdf = sphere_grid
    inside, _ = random_points(200, 0.0, 0.8, seed=2)
    outside, _ = random_points(200, 1.15, 1.2, seed=3)
    s_in = sdf.sample(torch.from_numpy(inside)).numpy()
    s_out = sdf.sample(torch.from_numpy(outside)).numpy()
    assert (s_in < 0).all() and (s_out > 0).all()
    exact = np.linalg.norm(outside, axis=1) - 1.0
    assert np.abs(s_out - exact).max() < 0.02


def test_normals_radial_near_surface(sphere_grid):
    _, _, sdf = sphere_grid
    pts, dirs = random_points(500, 0.9, 1.1, seed=4)
    n = sdf.normals(torch.from_numpy(pts).float())
    assert n.dtype == torch.float32 and n.shape == (500, 3)
    cos = (n.double().numpy() * dirs).sum(1)
    angle = np.degrees(np.arccos(np.clip(cos, -1, 1)))
    assert angle.max() < 1.0, angle.max()
    np.testing.assert_allclose(np.linalg.norm(n.numpy(), axis=1), 1.0, atol=1e-5)


def test_gradients_match_finite_differences(sphere_grid):
    _, _, sdf = sphere_grid
    pts, _ = random_points(6, 0.7, 1.2, seed=5)
    p = torch.from_numpy(pts).requires_grad_(True)
    assert torch.autograd.gradcheck(sdf.sample, (p,), eps=1e-6, atol=1e-5)
    assert torch.autograd.gradcheck(sdf.normals, (p,), eps=1e-6, atol=1e-5)
    # the gradient of the sampled field approximates the normal near the surface
    s = sdf.sample(p).sum()
    (g,) = torch.autograd.grad(s, p)
    cos = torch.nn.functional.cosine_similarity(g, sdf.normals(p).detach(), dim=-1)
    assert (cos > 0.99).all()


def test_save_load_roundtrip(tmp_path, sphere_grid):
    _, _, sdf = sphere_grid
    path = tmp_path / "sdf.zarr"
    write_sdf(path, sdf.values, sdf.origin, sdf.voxel_size, {**sdf.attrs, "source": "test"})
    back = SDFGrid(*read_sdf(path))
    np.testing.assert_array_equal(back.values, sdf.values)
    np.testing.assert_array_equal(back.origin, sdf.origin)
    assert back.voxel_size == sdf.voxel_size and back.attrs["source"] == "test"
    q = torch.rand(10, 3) * 2 - 1
    torch.testing.assert_close(back.sample(q), sdf.sample(q))
    write_group(tmp_path / "bad.zarr", {"values": sdf.values}, {"voxel_size": 0.1})
    with pytest.raises(StoreError, match="lacks array 'origin'"):
        read_sdf(tmp_path / "bad.zarr")


def test_bad_input():
    with pytest.raises(ValueError, match="values must be"):
        SDFGrid(np.zeros((4, 4)), np.zeros(3), 0.1)
    grid = SDFGrid(np.zeros((4, 4, 4)), np.zeros(3), 0.1)
    with pytest.raises(ValueError, match=r"points must be"):
        grid.sample(torch.zeros(5, 2))


def test_closest_normals_are_the_closest_faces_normals():
    """On a box, points near a face (inside or outside, not near an edge) get that face's axis; a point
    on the surface gets the surface's normal."""
    m = trimesh.creation.box(extents=(0.4, 0.6, 0.8))
    v, f = np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64)
    pts = np.array([[0.21, 0.0, 0.05], [0.19, 0.05, 0.0], [0.0, -0.3, 0.1], [0.05, 0.0, 0.45], [-0.05, 0.1, -0.38]])
    want = np.array([[1, 0, 0], [1, 0, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
    assert np.allclose(closest_normals(pts, v, f), want, atol=1e-9)
