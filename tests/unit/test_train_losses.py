"""The mesh-stage losses (eq. 7): known answers, slow references and gradients."""

import numpy as np
import pytest
import torch
import trimesh

from avatar.geometry.operators import dual_laplacian, face_normals_areas, to_torch_sparse
from avatar.geometry.sdf import closest_normals
from avatar.render.mesh import render_mesh
from avatar.train.losses import (deformation_l1_loss, face_normals, laplacian_loss, masked_rgb, normal_loss,
                                 normal_weights, projected_flow, rendered_flow, residual_flow_loss, rgb_l1_loss,
                                 sdf_normal_loss)


@pytest.fixture(scope="module")
def sphere():
    m = trimesh.creation.icosphere(subdivisions=3, radius=0.3)
    return np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64)


def camera(f=100.0, c=50.0):
    K = torch.tensor([[[f, 0, c], [0, f, c], [0, 0, 1.0]]])
    return K, torch.eye(4)[None]


def test_projected_flow_known_answer():
    K, w2c = camera()
    prev = torch.tensor([[[0.0, 0.0, 2.0], [0.1, -0.2, 4.0]]])
    nxt = prev + torch.tensor([0.02, 0.04, 0.0])
    flow = projected_flow(prev, nxt, K, K, w2c, w2c)
    assert flow.shape == (1, 2, 2)
    assert torch.allclose(flow[0, 0], torch.tensor([1.0, 2.0]), atol=1e-5)  # f dx / z = 100 * 0.02 / 2
    assert torch.allclose(flow[0, 1], torch.tensor([0.5, 1.0]), atol=1e-5)
    # A moving camera alone (static point) gives the opposite image motion.
    w2c_next = w2c.clone()
    w2c_next[0, 0, 3] = -0.02
    assert torch.allclose(projected_flow(prev, prev, K, K, w2c, w2c_next)[0, 0], torch.tensor([-1.0, 0.0]), atol=1e-5)


def test_residual_flow_loss_value_and_gradient():
    g = torch.Generator().manual_seed(0)
    W = torch.randn(2, 5, 6, 2, generator=g, dtype=torch.float64, requires_grad=True)
    dW = torch.randn(2, 5, 6, 2, generator=g, dtype=torch.float64)
    fg = torch.rand(2, 5, 6, generator=g) > 0.4
    loss = residual_flow_loss(W, dW, fg)
    assert loss.item() == pytest.approx((dW.abs().sum(-1)[fg]).mean().item())
    loss.backward()
    expect = -torch.sign(dW) * fg[..., None] / fg.sum()  # pulls W towards W + dW, nothing off the foreground
    assert torch.allclose(W.grad, expect)
    assert residual_flow_loss(W, dW, torch.zeros_like(fg)).item() == 0.0


def test_rendered_flow_moves_vertices_only_through_their_flow(sphere):
    """W at fixed surface points depends on the vertices only through delta u = u_next - u_prev, so
    d/d(next) = -d/d(prev) vertex by vertex up to the projection's change over the motion (a far,
    nearly affine camera: 0.1%). A differentiably rendered, antialiased W also moves the prev frame's
    silhouette and which point each pixel sees: 31% off here."""
    v, f = sphere
    K, w2c = camera(f=600.0, c=24.0)
    base = torch.as_tensor(v, dtype=torch.float32) + torch.tensor([0.0, 0.0, 20.0])  # radius ~9 px
    faces = torch.as_tensor(f)
    prev = base[None].clone().requires_grad_(True)
    nxt = (base + torch.tensor([0.033, 0.0, 0.0]))[None].clone().requires_grad_(True)  # ~1 px to the right
    W = rendered_flow(prev, nxt, faces, K, K, w2c, w2c, 48, 48)
    depth = render_mesh(base[None], faces, K, w2c, 48, 48, antialias=False)["depth"][0]
    on = depth > 0
    assert W.shape == (1, 48, 48, 2) and on.sum() > 100 and W[0][~on].abs().max() == 0
    assert torch.allclose(W[0][on][:, 0], 600 * 0.033 / depth[on], rtol=2e-3) and W[0][on][:, 1].abs().max() < 1e-5
    fg = torch.zeros(1, 48, 48, dtype=torch.bool)
    fg[0, 8:40, 8:40] = True  # the disc and some background around it
    residual_flow_loss(W, torch.tensor([0.7, -0.4]).expand(1, 48, 48, 2), fg).backward()
    assert prev.grad.abs().sum() > 0
    assert (nxt.grad + prev.grad).norm() < 0.01 * prev.grad.norm()


def test_face_normals_match_numpy(sphere):
    v, f = sphere
    ours = face_normals(torch.from_numpy(v), torch.from_numpy(f)).numpy()
    ref, _ = face_normals_areas(v, f)
    assert np.allclose(ours, ref, atol=1e-10)
    assert (np.einsum("fd,fd->f", ours, v[f].mean(1)) > 0).all()  # outward on the sphere


def test_sdf_loss_zero_on_its_own_surface_large_when_flipped(sphere):
    v, f = sphere
    V, Fc = torch.from_numpy(v), torch.from_numpy(f)
    n = torch.from_numpy(closest_normals(np.concatenate([v[f].mean(1), v]), v, f))
    tf, tv = n[: len(f)], n[len(f):]
    own = sdf_normal_loss(V, Fc, tf, tv, 1.0, 1.0).item()
    assert own < 1e-4  # the exact gradient at the rest positions is the mesh's own normal
    flipped = sdf_normal_loss(V, Fc[:, [0, 2, 1]], tf, tv, 1.0, 1.0).item()
    assert flipped > 3.99  # every normal opposite the prior: 2 per term
    # Dented: a bump rotates normals away from the sphere's and raises the loss.
    dented = V * (1 + 0.3 * torch.exp(-((V[:, 0] - 0.3) ** 2) / 0.01))[:, None]
    assert sdf_normal_loss(dented, Fc, tf, tv, 1.0, 0.0).item() > 100 * own + 1e-3
    assert sdf_normal_loss(dented, Fc, tf, tv, 0.0, 2.0).item() == pytest.approx(
        2 * sdf_normal_loss(dented, Fc, tf, tv, 0.0, 1.0).item())
    with pytest.raises(ValueError, match="targets"):
        sdf_normal_loss(V, Fc, tv, tv)


def test_sdf_loss_gradient_matches_finite_differences():
    m = trimesh.creation.icosphere(subdivisions=1, radius=0.3)
    v, f = np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64)
    n = torch.from_numpy(closest_normals(np.concatenate([v[f].mean(1), v]), v, f))
    x = (torch.from_numpy(v) * 1.02).requires_grad_(True)
    Fc = torch.from_numpy(f)
    assert torch.autograd.gradcheck(lambda p: sdf_normal_loss(p, Fc, n[: len(f)], n[len(f):], 1.0, 0.5), (x,),
                                    eps=1e-6, atol=1e-5, fast_mode=True)


def test_deformation_l1_known_answer():
    rest = torch.zeros(3, 3)
    deformed = torch.zeros(2, 3, 3)
    deformed[0, 1] = torch.tensor([0.01, -0.02, 0.0])
    deformed[1, 2] = torch.tensor([0.0, 0.0, 0.03])
    assert deformation_l1_loss(deformed, rest).item() == pytest.approx(0.06 / 18)  # mean over 2 x 3 x 3 entries


def test_dual_laplacian_loss(sphere):
    _, f = sphere
    L = to_torch_sparse(dual_laplacian(f), dtype=torch.float64)
    flat = torch.full((len(f), 3), 0.4, dtype=torch.float64)
    assert laplacian_loss(L, flat).item() == pytest.approx(0.0, abs=1e-20)
    noisy = flat + 0.1 * torch.randn(len(f), 3, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    dense = torch.from_numpy(dual_laplacian(f).toarray())
    assert laplacian_loss(L, noisy).item() == pytest.approx(((dense @ noisy) ** 2).sum(-1).mean().item())


def test_rgb_l1_over_black_background():
    img = torch.full((1, 2, 2, 3), 0.5)
    mask = torch.tensor([[[1.0, 0.0], [0.5, 1.0]]])
    out = masked_rgb(img, mask)
    assert torch.allclose(out[0, 0, 1], torch.zeros(3)) and torch.allclose(out[0, 1, 0], torch.full((3,), 0.25))
    assert rgb_l1_loss(out, img).item() == pytest.approx((0.5 + 0.25) / 4)
    with pytest.raises(ValueError):
        rgb_l1_loss(out, img[..., :2])


def test_normal_weights_keep_the_normal_term_continuous_at_the_silhouette():
    """A sphere slid sideways by one pixel in 200 steps against a fixed normal map: with a yes/no per
    pixel the normal term jumps as silhouette pixels switch; weighted by normal_weights its largest step
    is several times smaller, and the weights are the hard set away from the silhouette."""
    mesh = trimesh.creation.icosphere(subdivisions=3)
    verts = torch.as_tensor(mesh.vertices, dtype=torch.float32)[None] + torch.tensor([0.0, 0.0, 3.0])
    faces = torch.as_tensor(mesh.faces, dtype=torch.int64)
    K = torch.tensor([[[30.0, 0, 15.5], [0, 30.0, 15.5], [0, 0, 1]]])
    w2c = torch.eye(4)[None]
    target = render_mesh(verts * torch.tensor([1.1, 0.9, 1.0]), faces, K, w2c, 32, 32)["normals"]
    target = torch.nn.functional.normalize(target + torch.tensor([0.3, 0.1, -1.0]), dim=-1)
    labels = torch.ones(1, 32, 32)
    hard, soft = [], []
    for k in np.linspace(0, 1, 201):
        out = render_mesh(verts + torch.tensor([0.1 * float(k), 0.0, 0.0]), faces, K, w2c, 32, 32)  # 0.1 m = 1 px
        weights = normal_weights(out["mask"], labels)
        assert torch.equal(weights > 0, out["face_id"] >= 0) and bool((weights[out["mask"] == 1.0] == 1.0).all())
        hard.append(normal_loss(out["normals"], target, out["face_id"] >= 0).item())
        soft.append(normal_loss(out["normals"], target, weights).item())
    hard_jump, soft_jump = np.abs(np.diff(hard)).max(), np.abs(np.diff(soft)).max()
    assert soft_jump < hard_jump / 5, (hard_jump, soft_jump)
