import numpy as np
import pytest
import scipy.sparse as sp
import torch

import igl
from avatar.geometry import operators as op
from tests.helpers.meshes import icosphere


def grid_patch(n: int = 6, seed: int = 0):
    """Open, non-planar triangulated patch (has a boundary)."""
    x, y = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n))
    rng = np.random.default_rng(seed)
    z = 0.2 * np.sin(3 * x) * np.cos(2 * y) + 0.01 * rng.normal(size=x.shape)
    v = np.stack([x.ravel(), y.ravel(), z.ravel()], 1)
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    f = np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)])
    return v, f


MESHES = {"sphere": lambda: icosphere(2, seed=1, noise=0.02), "patch": grid_patch}


def slow_gradient(v, f):
    """Reference: per face, solve [e1; e2; n] g = [du1, du2, 0] for each hat function."""
    g = np.zeros((3 * len(f), len(v)))
    for fi, (i0, i1, i2) in enumerate(f):
        p0, p1, p2 = v[i0], v[i1], v[i2]
        e1, e2 = p1 - p0, p2 - p0
        n = np.cross(e1, e2)
        n = n / np.linalg.norm(n)
        m = np.stack([e1, e2, n])
        for k, vi in enumerate((i0, i1, i2)):
            u = np.zeros(3)
            u[k] = 1.0
            rhs = np.array([u[1] - u[0], u[2] - u[0], 0.0])
            gk = np.linalg.solve(m, rhs)
            g[3 * fi : 3 * fi + 3, vi] += gk
    return g


@pytest.mark.parametrize("mesh", MESHES)
def test_gradient_matches_slow_reference_and_igl(mesh):
    v, f = MESHES[mesh]()
    g = op.gradient(v, f)
    assert g.shape == (3 * len(f), len(v))
    np.testing.assert_allclose(g.toarray(), slow_gradient(v, f), atol=1e-10)
    np.testing.assert_allclose(g.toarray(), op.igl_grad_interleaved(v, f).toarray(), atol=1e-10)


def test_gradient_of_linear_function_is_its_tangent_gradient():
    v, f = icosphere(2, seed=2, noise=0.01)
    a = np.array([0.3, -1.2, 0.7])
    blocks = (op.gradient(v, f) @ (v @ a)).reshape(-1, 3)  # [F,3]
    normals, _ = op.face_normals_areas(v, f)
    expect = a[None] - (normals @ a)[:, None] * normals
    np.testing.assert_allclose(blocks, expect, atol=1e-10)


def test_gradient_degenerate_face_gives_zero_rows():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 0, 0]], float)
    f = np.array([[0, 1, 2], [0, 1, 3]])  # second face is collinear
    g = op.gradient(v, f).toarray()
    assert np.isfinite(g).all()
    assert np.abs(g[3:]).max() == 0.0
    assert np.abs(g[:3]).max() > 0.5


@pytest.mark.parametrize("mesh", MESHES)
def test_poisson_laplacian_equals_minus_cotmatrix(mesh):
    v, f = MESHES[mesh]()
    g = op.gradient(v, f)
    a = op.face_areas(v, f)
    np.testing.assert_allclose(a, 0.5 * igl.doublearea(v, f), rtol=1e-12)
    lap = op.poisson_laplacian(g, a)
    cot = igl.cotmatrix(v, f)
    np.testing.assert_allclose(lap.toarray(), -cot.toarray(), atol=1e-11)
    np.testing.assert_allclose(op.cotan_laplacian(v, f).toarray(), -cot.toarray(), atol=1e-12)
    assert np.abs(lap @ np.ones(len(v))).max() < 1e-10


def test_voronoi_mass_sums_to_area():
    v, f = icosphere(2, seed=3, noise=0.01)
    m = op.voronoi_mass(v, f)
    assert abs(m - sp.diags(m.diagonal())).max() == 0
    np.testing.assert_allclose(m.diagonal().sum(), op.face_areas(v, f).sum(), rtol=1e-10)


def test_uniform_laplacian_matches_loop_reference():
    v, f = grid_patch(5)
    n = len(v)
    ref = np.zeros((n, n))
    nbrs = [set() for _ in range(n)]
    for tri in f:
        for a in tri:
            for b in tri:
                if a != b:
                    nbrs[a].add(b)
    for i in range(n):
        ref[i, i] = len(nbrs[i])
        for j in nbrs[i]:
            ref[i, j] = -1.0
    np.testing.assert_array_equal(op.uniform_laplacian(f, n).toarray(), ref)


def test_umbrella_is_x_minus_the_neighbour_mean():
    v, f = icosphere(1)
    L = op.uniform_laplacian(f, len(v))
    U = op.umbrella(L)
    x = np.random.default_rng(0).normal(size=(len(v), 3))
    nbrs = [set() for _ in range(len(v))]
    for tri in f:
        for a in tri:
            nbrs[a].update(int(b) for b in tri if b != a)
    ref = np.stack([x[i] - x[sorted(nbrs[i])].mean(0) for i in range(len(v))])
    np.testing.assert_allclose(U @ x, ref, atol=1e-12)
    np.testing.assert_allclose(op.umbrella(op.dual_laplacian(f)) @ np.ones(len(f)), 0.0, atol=1e-12)


def test_dual_laplacian_matches_edge_dict_reference():
    v, f = icosphere(1)
    nf = len(f)
    edge_faces = {}
    for fi, tri in enumerate(f):
        for k in range(3):
            e = tuple(sorted((tri[k], tri[(k + 1) % 3])))
            edge_faces.setdefault(e, []).append(fi)
    ref = np.zeros((nf, nf))
    for fs in edge_faces.values():
        for a in fs:
            for b in fs:
                if a != b:
                    ref[a, b] = -1.0
    ref[np.arange(nf), np.arange(nf)] = -ref.sum(1)
    dual = op.dual_laplacian(f).toarray()
    np.testing.assert_array_equal(dual, ref)
    assert (np.diag(dual) == 3).all()  # closed mesh: three neighbours per face


@pytest.mark.parametrize("layout", ["csr", "coo"])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_to_torch_sparse_matmul_matches_scipy(layout, dtype):
    v, f = icosphere(2)
    g = op.gradient(v, f)
    x = np.random.default_rng(0).normal(size=(len(v), 3))
    t = op.to_torch_sparse(g, "cpu", dtype, layout)
    assert t.dtype == dtype and t.shape == g.shape
    out = (t @ torch.from_numpy(x).to(dtype)).double().numpy()
    tol = 1e-12 if dtype == torch.float64 else 1e-4
    np.testing.assert_allclose(out, g @ x, atol=tol * np.abs(g @ x).max())


def test_bad_input_names_the_problem():
    v, f = icosphere(0)
    with pytest.raises(ValueError, match="verts must be"):
        op.gradient(v[:, :2], f)
    with pytest.raises(ValueError, match="out of range"):
        op.gradient(v, f + 100)
    with pytest.raises(ValueError, match="integer"):
        op.gradient(v, f.astype(float))
    with pytest.raises(ValueError, match="layout"):
        op.to_torch_sparse(sp.eye(3), layout="bsr")


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_sparse_operator_matches_scipy_and_is_differentiable(dtype):
    v, f = icosphere(1)
    g = op.gradient(v, f)
    sop = op.SparseOperator(g)
    x = torch.randn(len(v), 4, dtype=dtype)
    out = sop(x)
    assert out.dtype == dtype and out.shape == (3 * len(f), 4)
    tol = 1e-12 if dtype == torch.float64 else 1e-5
    np.testing.assert_allclose(out.double().numpy(), g @ x.double().numpy(), atol=tol)
    np.testing.assert_allclose(sop(x[:, 0]).double().numpy(), g @ x[:, 0].double().numpy(), atol=tol)
    # a transposed (non-contiguous) input view
    xt = torch.randn(4, len(v), dtype=dtype).T
    np.testing.assert_allclose(sop(xt).double().numpy(), g @ xt.double().numpy(), atol=tol)
    if dtype == torch.float64:
        xg = x.clone().requires_grad_(True)
        assert torch.autograd.gradcheck(lambda a: sop(a).sin(), (xg,))
        assert torch.autograd.gradgradcheck(lambda a: sop(a).pow(2).sum(), (xg,))
    with pytest.raises(ValueError, match=r"x must be \[42,k\]"):
        sop(torch.zeros(41, 2))
