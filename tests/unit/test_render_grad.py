"""Gradients of the mesh renderer against central finite differences, and toy inverse rendering."""

import math

import pytest
import torch
import trimesh

from avatar.render import camera
from avatar.render.mesh import render_mesh

H = W = 64


def _setup(subdivisions):
    m = trimesh.creation.icosphere(subdivisions=subdivisions)
    v0 = torch.tensor(m.vertices, dtype=torch.float64)[None]
    faces = torch.tensor(m.faces)
    K = camera.intrinsics(60.0, 60.0, W / 2, H / 2, dtype=torch.float64)[None]
    w2c = camera.look_at(torch.tensor([0.3, 0.2, -3.0], dtype=torch.float64), (0.0, 0.0, 0.0), (0.0, 1.0, 0.0))[None]
    return v0, faces, K, w2c


def _weights():
    g = torch.Generator().manual_seed(1)
    jj, ii = torch.meshgrid(torch.arange(W, dtype=torch.float64), torch.arange(H, dtype=torch.float64), indexing="xy")
    ramp = (1 + jj / W + 0.5 * ii / H)[None]  # [1,H,W] smooth weight for the mask
    noise = torch.rand(1, 3, H, W, dtype=torch.float64, generator=g)
    smooth = torch.nn.functional.avg_pool2d(noise, 9, 1, 4).permute(0, 2, 3, 1)  # [1,H,W,3]
    return ramp, smooth


def _check(loss, h):
    """Autograd derivative of loss(e) at 0 against a central difference with step h."""
    e = torch.zeros((), dtype=torch.float64, requires_grad=True)
    (g,) = torch.autograd.grad(loss(e), e)
    fd = (loss(torch.tensor(h, dtype=torch.float64)) - loss(torch.tensor(-h, dtype=torch.float64))) / (2 * h)
    return g.item(), fd.item()


@pytest.mark.parametrize("subdivisions", [1, 4])  # large faces and sub-pixel silhouette faces
def test_area_gradient_matches_finite_differences_and_analytic(subdivisions):
    v0, faces, K, w2c = _setup(subdivisions)
    ramp, _ = _weights()

    def area(e):  # log-scale about the centre: every silhouette pixel moves ~1 px over the step
        return render_mesh(v0 * torch.exp(e), faces, K, w2c, H, W)["mask"].sum()

    g, fd = _check(area, 0.05)
    assert abs(g - fd) < 0.1 * abs(fd)
    if subdivisions == 4:  # close to the sphere: d(pi r^2)/d ln s with r = f s / sqrt(d^2 - s^2)
        d2 = float((w2c[0, :3, 3] ** 2).sum())
        r = 60.0 / math.sqrt(d2 - 1.0)
        assert abs(g - 2 * math.pi * r * r * d2 / (d2 - 1.0)) < 0.05 * g

    A = torch.tensor([[0.3, 0.1, 0.0], [0.05, -0.2, 0.1], [0.1, 0.0, 0.2]], dtype=torch.float64)  # stretch + shear

    def weighted(e):  # a random affine deformation: every vertex moves differently
        return (render_mesh(v0 + e * (v0 @ A), faces, K, w2c, H, W)["mask"] * ramp).sum()

    g, fd = _check(weighted, 0.1)
    assert abs(g - fd) < 0.1 * abs(fd)


@pytest.mark.parametrize("subdivisions", [2, 4])
def test_attribute_image_gradient_matches_finite_differences(subdivisions):
    v0, faces, K, w2c = _setup(subdivisions)
    _, smooth = _weights()
    colour = v0[0] * 0.5 + 0.5  # [N,3]
    A = torch.tensor([[-0.2, 0.0, 0.1], [0.1, 0.3, 0.0], [0.0, 0.1, -0.1]], dtype=torch.float64)

    def scaled(e):
        out = render_mesh(v0 * torch.exp(e), faces, K, w2c, H, W, attrs={"c": colour})
        return (out["c"] * smooth).sum()

    def affine(e):
        out = render_mesh(v0 + e * (v0 @ A), faces, K, w2c, H, W, attrs={"c": colour})
        return (out["c"] * smooth).sum()

    for loss, h in ((scaled, 0.05), (affine, 0.1)):
        g, fd = _check(loss, h)
        assert abs(g - fd) < 0.1 * abs(fd), (g, fd)


def test_normals_and_depth_carry_gradients():
    v0, faces, K, w2c = _setup(2)
    v = v0.clone().requires_grad_(True)
    out = render_mesh(v, faces, K, w2c, H, W)
    (out["normals"][..., 0].sum() + out["depth"].sum()).backward()
    assert torch.isfinite(v.grad).all() and v.grad.abs().sum() > 0


def _iou(a, b):
    return float(((a > 0.5) & (b > 0.5)).sum() / ((a > 0.5) | (b > 0.5)).sum())


def test_inverse_rendering_recovers_translation_and_scale():
    m = trimesh.creation.icosphere(subdivisions=3)
    v0 = torch.tensor(m.vertices, dtype=torch.float32)[None]
    faces = torch.tensor(m.faces)
    K = camera.intrinsics(60.0, 60.0, W / 2, H / 2)[None]
    w2c = camera.look_at(torch.tensor([0.0, 0.0, -3.0]), (0.0, 0.0, 0.0), (0.0, 1.0, 0.0))[None]
    true_t, true_s = torch.tensor([0.1, -0.05, 0.0]), 0.8

    def render(t, log_s):
        return render_mesh(v0 * torch.exp(log_s) + t, faces, K, w2c, H, W)

    with torch.no_grad():
        target = render(true_t, torch.tensor(math.log(true_s)))
    t = torch.tensor([-0.12, 0.1, 0.0])  # ~4 px off in x and 3 in y
    log_s = torch.tensor(math.log(1.0))  # radius 4 px too big
    t.requires_grad_(True)
    log_s.requires_grad_(True)
    opt = torch.optim.Adam([t, log_s], lr=0.01)
    err0 = float((t.detach()[:2] - true_t[:2]).norm() + abs(log_s.detach() - math.log(true_s)))
    iou0 = _iou(render(t, log_s)["mask"], target["mask"])
    for _ in range(150):  # z stays fixed: depth and scale are nearly ambiguous for a sphere
        opt.zero_grad()
        out = render(t, log_s)
        both = (out["face_id"] >= 0) & (target["face_id"] >= 0)
        loss = ((out["mask"] - target["mask"]) ** 2).mean() + (
            ((out["normals"] - target["normals"]) ** 2).sum(-1) * both
        ).mean()
        loss.backward()
        t.grad[2] = 0
        opt.step()
    with torch.no_grad():
        iou = _iou(render(t, log_s)["mask"], target["mask"])
        err = float((t[:2] - true_t[:2]).norm() + abs(log_s - math.log(true_s)))
    assert iou0 < 0.7 and iou > 0.95
    assert err < 0.15 * err0
