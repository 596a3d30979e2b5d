import pickle

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as sla
import torch

import igl
from avatar.geometry import operators as op
from avatar.geometry.poisson import CholeskyFactor, ScreenedPoisson, cholesky_solve
from tests.helpers.meshes import icosphere


def deform(v):
    """Smooth non-rigid map, shifted so its mean equals the rest mean (S = I screening)."""
    x, y, z = v[:, 0], v[:, 1], v[:, 2]
    out = np.stack([1.3 * x + 0.2 * y * y, 0.8 * y + 0.3 * np.sin(2 * x), z + 0.25 * x * y], 1)
    return out - out.mean(0) + v.mean(0)


def slow_face_jacobians(v, vd, f):
    """Reference: J_f = [e1' e2' n'] [e1 e2 n]^-1 per face (maps the rest normal to the deformed one)."""
    out = np.zeros((len(f), 3, 3))
    for k, (a, b, c) in enumerate(f):
        e1, e2 = v[b] - v[a], v[c] - v[a]
        d1, d2 = vd[b] - vd[a], vd[c] - vd[a]
        n = np.cross(e1, e2)
        nd = np.cross(d1, d2)
        src = np.stack([e1, e2, n / np.linalg.norm(n)], 1)
        dst = np.stack([d1, d2, nd / np.linalg.norm(nd)], 1)
        out[k] = dst @ np.linalg.inv(src)
    return out


def scipy_reference(v, f, lam, jac, screen="identity"):
    """Independent assembly: spsolve((L + lam S), G^T A J + lam S V) for one frame jac [F,3,3]."""
    g = igl.grad(v, f)  # stacked blocks: row d*F + f
    nf = len(f)
    a = 0.5 * igl.doublearea(v, f)
    lap = -igl.cotmatrix(v, f)
    s = sp.identity(len(v)) if screen == "identity" else igl.massmatrix(v, f, igl.MASSMATRIX_TYPE_VORONOI)
    # target of G Phi in stacked layout: row d*F+f, column c -> J[f, c, d]
    target = np.transpose(jac, (2, 0, 1)).reshape(3 * nf, 3)
    rhs = g.T @ sp.diags(np.tile(a, 3)) @ target + lam * (s @ v)
    return sla.spsolve((lap + lam * s).tocsc(), rhs)


@pytest.mark.parametrize("screen", ["identity", "mass"])
def test_identity_jacobians_reproduce_rest_mesh(screen):
    v, f = icosphere(2)
    v = v * np.array([1.0, 1.5, 0.7])
    solver = ScreenedPoisson(v, f, lam=0.3, screen=screen)
    eye = torch.eye(3, dtype=torch.float64).expand(2, len(f), 3, 3)
    phi = solver(eye)
    assert phi.shape == (2, len(v), 3) and phi.dtype == torch.float64
    np.testing.assert_allclose(phi.numpy(), np.broadcast_to(v, phi.shape), atol=1e-10)
    phi1 = solver(eye[0])  # unbatched
    assert phi1.shape == (len(v), 3)


@pytest.mark.parametrize("screen", ["identity", "mass"])
def test_matches_scipy_spsolve(screen):
    v, f = icosphere(2)
    rng = np.random.default_rng(0)
    jac = np.eye(3) + 0.3 * rng.normal(size=(3, len(f), 3, 3))
    solver = ScreenedPoisson(v, f, lam=2.0, screen=screen)
    phi = solver(torch.from_numpy(jac)).numpy()
    for b in range(3):
        ref = scipy_reference(v, f, 2.0, jac[b], screen)
        assert np.abs(phi[b] - ref).max() <= 1e-8 * np.abs(ref).max()


def test_jacobians_of_match_frame_reference():
    v, f = icosphere(1)
    vd = deform(v)
    solver = ScreenedPoisson(v, f, lam=1.0)
    jac = solver.jacobians_of(torch.from_numpy(vd)[None])[0].numpy()
    ref = slow_face_jacobians(v, vd, f)
    normals, _ = op.face_normals_areas(v, f)
    tangent = np.eye(3)[None] - normals[:, :, None] * normals[:, None, :]
    np.testing.assert_allclose(jac, ref @ tangent, atol=1e-10)


def test_true_jacobians_recover_deformed_mesh_as_lambda_shrinks():
    v, f = icosphere(2)
    vd = deform(v)
    jac = torch.from_numpy(slow_face_jacobians(v, vd, f))[None]  # full 3x3, normal column included
    errors = []
    for lam in (1.0, 1e-2, 1e-4, 1e-6):
        phi = ScreenedPoisson(v, f, lam=lam, screen="identity")(jac)[0].numpy()
        errors.append(np.abs(phi - vd).max())
    assert errors[0] > errors[1] > errors[2] > errors[3]
    assert errors[0] > 1e-1  # screening visibly pulls toward the rest shape at lam = 1
    # the residual is O(lam): (L + lam I)^-1 lam (V - V') with the means matched
    assert errors[2] < 2e-2 * errors[1] and errors[3] < 2e-2 * errors[2]
    assert errors[3] < 1e-5


def test_gradcheck_through_jacobians():
    v, f = icosphere(1)
    solver = ScreenedPoisson(v, f, lam=0.5)
    weights = torch.randn(2, len(v), 3, dtype=torch.float64)
    jac = (torch.eye(3, dtype=torch.float64) + 0.2 * torch.randn(2, len(f), 3, 3, dtype=torch.float64))
    jac.requires_grad_(True)
    assert torch.autograd.gradcheck(lambda j: (solver(j) * weights).sum(-1), (jac,))
    v0, f0 = icosphere(0)
    small = ScreenedPoisson(v0, f0, lam=0.5)
    j0 = (torch.eye(3, dtype=torch.float64) + 0.2 * torch.randn(1, len(f0), 3, 3, dtype=torch.float64))
    assert torch.autograd.gradgradcheck(lambda j: small(j).square().sum(), (j0.requires_grad_(True),))


def test_fused_backward_matches_composed_pieces():
    """The fused CPU backward (numpy) equals autograd through divergence_folded + cholesky_solve."""
    v, f = icosphere(2)
    solver = ScreenedPoisson(v, f, lam=2.0, screen="mass")
    base = torch.eye(3, dtype=torch.float64) + 0.2 * torch.randn(len(f), 3, 3, 3, dtype=torch.float64)
    weights = torch.randn(3, len(v), 3, dtype=torch.float64)
    for dtype, tol in ((torch.float64, 1e-12), (torch.float32, 1e-5)):
        jac = base.to(dtype).permute(1, 0, 2, 3).requires_grad_(True)  # [3,F,3,3], non-contiguous
        (solver(jac) * weights.to(dtype)).sum().backward()
        ref_jac = base.to(dtype).permute(1, 0, 2, 3).detach().requires_grad_(True)
        rhs = solver.divergence_folded(ref_jac) + solver._const("screen_rhs", dtype).repeat(1, 3)
        phi = cholesky_solve(rhs, solver.factor).reshape(len(v), 3, 3).permute(1, 0, 2)
        (phi * weights.to(dtype)).sum().backward()
        scale = ref_jac.grad.abs().max()
        assert (jac.grad - ref_jac.grad).abs().max() <= tol * scale
        np.testing.assert_allclose(solver(jac).detach(), phi.detach(), atol=tol * phi.abs().max().item())
    j = (torch.eye(3, dtype=torch.float64) + 0.2 * torch.randn(2, len(f), 3, 3, dtype=torch.float64))
    small_v, small_f = icosphere(0)
    small = ScreenedPoisson(small_v, small_f, lam=0.5)
    j = j[:, : len(small_f)].clone().requires_grad_(True)
    assert torch.autograd.gradgradcheck(lambda x: (small(x) ** 3).sum(), (j,))


def test_cholesky_solve_twice_differentiable():
    rng = np.random.default_rng(1)
    a = rng.normal(size=(6, 6))
    m = a @ a.T + 6 * np.eye(6)
    factor = CholeskyFactor(sp.csr_matrix(m))
    b = torch.randn(6, 2, dtype=torch.float64, requires_grad=True)
    np.testing.assert_allclose(cholesky_solve(b, factor).detach().numpy(), np.linalg.solve(m, b.detach().numpy()), atol=1e-12)
    assert torch.autograd.gradcheck(lambda x: cholesky_solve(x, factor), (b,))
    assert torch.autograd.gradgradcheck(lambda x: cholesky_solve(x, factor).pow(3).sum(), (b,))
    bb = torch.randn(3, 6, 2, dtype=torch.float64)
    np.testing.assert_allclose(
        cholesky_solve(bb, factor).numpy(), np.linalg.solve(m[None], bb.numpy()), atol=1e-12
    )


def test_factor_reads_full_matrix_not_just_upper():
    rng = np.random.default_rng(2)
    a = rng.normal(size=(5, 5))
    m = a @ a.T + 5 * np.eye(5)
    b = torch.randn(5, dtype=torch.float64)
    x = CholeskyFactor(sp.csr_matrix(m)).solve(b).numpy()
    np.testing.assert_allclose(x, np.linalg.solve(m, b.numpy()), atol=1e-12)
    with pytest.raises(ValueError, match="not symmetric"):
        CholeskyFactor(sp.triu(sp.csr_matrix(m)))


def test_two_components_and_large_batch():
    v1, f1 = icosphere(1)
    v2 = v1 * 0.5 + np.array([3.0, 0, 0])
    v = np.concatenate([v1, v2])
    f = np.concatenate([f1, f1 + len(v1)])
    solver = ScreenedPoisson(v, f, lam=0.1, screen="identity")
    rng = np.random.default_rng(3)
    jac = torch.from_numpy(np.eye(3) + 0.2 * rng.normal(size=(150, len(f), 3, 3)))  # 450 RHS columns
    phi = solver(jac)
    for b in (0, 77, 149):
        ref = scipy_reference(v, f, 0.1, jac[b].numpy())
        np.testing.assert_allclose(phi[b].numpy(), ref, atol=1e-9 * np.abs(ref).max())
    eye = torch.eye(3, dtype=torch.float64).expand(1, len(f), 3, 3)
    np.testing.assert_allclose(solver(eye)[0].numpy(), v, atol=1e-10)


def test_float32_follows_input_dtype():
    v, f = icosphere(2)
    solver = ScreenedPoisson(v, f, lam=5.0)
    jac = torch.eye(3).expand(1, len(f), 3, 3).requires_grad_(True)
    phi = solver(jac)
    assert phi.dtype == torch.float32
    phi.sum().backward()
    assert jac.grad.dtype == torch.float32 and torch.isfinite(jac.grad).all()
    np.testing.assert_allclose(phi[0].detach().numpy(), v, atol=1e-5)


def test_bad_inputs_raise_clear_errors():
    v, f = icosphere(1)
    with pytest.raises(ValueError, match="lam must be >= 0"):
        ScreenedPoisson(v, f, lam=-1.0)
    with pytest.raises(ValueError, match="screen must be"):
        ScreenedPoisson(v, f, lam=1.0, screen="none")
    solver = ScreenedPoisson(v, f, lam=1.0)
    with pytest.raises(ValueError, match=r"J must be \[B,80,3,3\]"):
        solver(torch.zeros(1, 79, 3, 3))
    with pytest.raises(ValueError, match="b must be"):
        solver.factor.solve(torch.zeros(len(v) + 1, 3, dtype=torch.float64))
    with pytest.raises(TypeError, match="cannot be pickled"):
        pickle.dumps(solver.factor)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA (cholespy GPU solver)")
def test_cuda_matches_cpu_with_chunked_rhs():
    v, f = icosphere(2)
    jac = torch.eye(3, dtype=torch.float64) + 0.2 * torch.randn(50, len(f), 3, 3, dtype=torch.float64)
    cpu = ScreenedPoisson(v, f, lam=1.0)(jac)
    gpu_solver = ScreenedPoisson(v, f, lam=1.0, device="cuda")
    jg = jac.cuda().requires_grad_(True)
    phi = gpu_solver(jg)  # 150 RHS > 128: chunked
    np.testing.assert_allclose(phi.detach().cpu().numpy(), cpu.numpy(), atol=1e-9)
    phi.square().sum().backward()
    assert torch.isfinite(jg.grad).all()


# ---------------------------------------------------------------- Large Steps (shares CholeskyFactor)

from avatar.geometry.large_steps import AdamUniform, LargeSteps, large_steps_matrix  # noqa: E402


@pytest.mark.parametrize("cotan", [False, True])
def test_large_steps_round_trip_and_matrix(cotan):
    v, f = icosphere(2)
    ls = LargeSteps(v, f, lam=10.0, cotan=cotan)
    x = torch.from_numpy(v) + 0.01 * torch.randn(len(v), 3, dtype=torch.float64)
    u = ls.to_differential(x)
    lap = -igl.cotmatrix(v, f) if cotan else op.uniform_laplacian(f, len(v))
    np.testing.assert_allclose(u.numpy(), (sp.identity(len(v)) + 10.0 * lap) @ x.numpy(), atol=1e-10)
    np.testing.assert_allclose(ls.from_differential(u).numpy(), x.numpy(), atol=1e-6)
    xf = x.float()
    assert (ls.from_differential(ls.to_differential(xf)) - xf).abs().max() < 1e-5
    m = large_steps_matrix(v, f, alpha=0.9)
    np.testing.assert_allclose((m @ np.ones(len(v))), 0.1, atol=1e-12)


def test_large_steps_gradient_matches_finite_differences():
    v, f = icosphere(1)
    ls = LargeSteps(v, f, lam=5.0)
    u = torch.randn(len(v), 3, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda a: ls.from_differential(a).sin(), (u,))
    with pytest.raises(ValueError, match=r"input must be \[42,k\]"):
        ls.from_differential(torch.zeros(41, 3))


def test_adam_uniform_matches_reference_step():
    g = torch.Generator().manual_seed(0)
    p = torch.randn(5, 3, generator=g, requires_grad=True)
    grads = [torch.randn(5, 3, generator=g) for _ in range(3)]
    opt = AdamUniform([p], lr=0.1)
    ref = p.detach().clone()
    m = torch.zeros_like(ref)
    s = torch.zeros_like(ref)
    for t, gr in enumerate(grads, start=1):
        p.grad = gr.clone()
        opt.step()
        m = 0.9 * m + 0.1 * gr
        s = 0.999 * s + 0.001 * gr * gr
        ref = ref - 0.1 * (m / (1 - 0.9**t)) / ((s / (1 - 0.999**t)).sqrt().max() + 1e-8)
    torch.testing.assert_close(p.detach(), ref)


def test_large_steps_toy_fit_converges_smoothly():
    v, f = icosphere(3)
    rng = np.random.default_rng(0)
    noisy = torch.from_numpy(v + 0.05 * rng.normal(size=v.shape)).float()
    target = torch.from_numpy(1.3 * v).float()
    ls = LargeSteps(noisy, f, lam=20.0)
    u = ls.to_differential(noisy).detach().requires_grad_(True)
    opt = AdamUniform([u], lr=0.02)
    lap = op.to_torch_sparse(op.uniform_laplacian(f, len(v)), dtype=torch.float32)

    def roughness(d):  # relative high-frequency content of a vertex field
        return ((lap @ d).norm() / d.norm()).item()

    start = (noisy - target).square().sum(1).mean().item()
    raw_grad = 2 * (noisy - target) / len(v)  # dloss/dx at the start
    for it in range(300):
        opt.zero_grad()
        x = ls.from_differential(u)
        loss = (x - target).square().sum(1).mean()
        loss.backward()
        opt.step()
        if it == 0:  # the first step moves the vertices smoothly, unlike the raw gradient
            step = ls.from_differential(u).detach() - x.detach()
            assert roughness(step) < 0.2 * roughness(raw_grad)
    x = ls.from_differential(u).detach()
    end = (x - target).square().sum(1).mean().item()
    assert end < 0.1 * start
    # the smooth (low-frequency) part of the error is gone: the radius is fitted
    assert abs(x.norm(dim=1).mean().item() - 1.3) < 0.01


def test_plain_poisson_recovers_any_deformation_up_to_pinned_translation():
    """lam = 0: no screening; each component is recovered exactly, its area-weighted mean at the rest mean."""
    v1, f1 = icosphere(2)
    v = np.concatenate([v1, 0.5 * v1 + np.array([3.0, 0, 0])])
    f = np.concatenate([f1, f1 + len(v1)])
    vd = np.concatenate([deform(v1) + np.array([0.3, -0.2, 0.1]), 2.0 * v1[:, [1, 2, 0]] + 7.0])
    solver = ScreenedPoisson(v, f, lam=0.0)
    jac = solver.jacobians_of(torch.from_numpy(vd)[None])
    phi = solver(jac)[0].numpy()
    mass = igl.massmatrix(v, f, igl.MASSMATRIX_TYPE_VORONOI).diagonal()
    for part in (slice(0, len(v1)), slice(len(v1), len(v))):
        w = mass[part] / mass[part].sum()
        expected = vd[part] - w @ vd[part] + w @ v[part]
        np.testing.assert_allclose(phi[part], expected, atol=1e-8)
    # screened instead, the component's 2x stretch (a long wavelength) is largely held at the rest shape
    held = ScreenedPoisson(v, f, lam=5.0)(jac)[0].numpy()
    assert np.abs(held - phi)[len(v1):].max() > 0.3
    j = (torch.eye(3, dtype=torch.float64) + 0.2 * torch.randn(1, len(f1), 3, 3, dtype=torch.float64)).requires_grad_(True)
    plain = ScreenedPoisson(v1, f1, lam=0.0)
    weights = torch.randn(1, len(v1), 3, dtype=torch.float64)
    assert torch.autograd.gradcheck(lambda x: (plain(x) * weights).sum(-1), (j,))


def test_normalized_screening_is_independent_of_resolution_and_unit():
    """screen="normalized": the same smooth deformation keeps the same fraction on a 4x finer mesh and in cm."""
    fractions = []
    for level, unit in ((3, 1.0), (5, 1.0), (3, 100.0)):
        v, f = icosphere(level)
        v = 0.3 * unit * v
        bump = 0.02 * unit * np.sin(2 * np.pi * v[:, 1] / (0.2 * unit))[:, None] * v / np.linalg.norm(v, axis=1, keepdims=True)
        solver = ScreenedPoisson(v, f, lam=5.0)
        jac = solver.jacobians_of(torch.from_numpy(v + bump)[None])
        phi = solver(jac)[0].numpy()
        mass = igl.massmatrix(v, f, igl.MASSMATRIX_TYPE_VORONOI).diagonal()
        fractions.append(float((mass[:, None] * (phi - v) * bump).sum() / (mass[:, None] * bump * bump).sum()))
    assert 0.3 < fractions[0] < 0.99  # screening is active at this wavelength
    assert abs(fractions[1] - fractions[0]) < 0.03 and abs(fractions[2] - fractions[0]) < 0.03, fractions
    ident = [ScreenedPoisson(0.3 * icosphere(k)[0], icosphere(k)[1], lam=5.0, screen="identity") for k in (2, 4)]
    assert ident[1].screen_weights.sum() > 10 * ident[0].screen_weights.sum()  # S = I: grows with the vertex count
