"""The Gaussian rasteriser against a slow per-pixel reference, finite differences and known answers."""

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from avatar.geometry.rotations import matrix_to_quaternion, quaternion_to_matrix
from avatar.render import camera
from avatar.render.gaussians import (
    face_frames,
    face_quaternions,
    face_scales,
    gsplat_available,
    project_gaussians,
    rasterize_gaussians,
)
from avatar.render.gaussians_reference import reference_render


def small_scene(G=12, B=2, H=11, W=14, dtype=torch.float64, seed=0):
    """G random Gaussians in front of B cameras looking at the origin; image H x W (not tile multiples)."""
    g = torch.Generator().manual_seed(seed)
    rnd = lambda *s: torch.rand(*s, generator=g, dtype=dtype)  # noqa: E731
    f = 1.1 * W
    K = camera.intrinsics(f, f * 1.05, (W - 1) / 2 + 0.3, (H - 1) / 2 - 0.2, dtype=dtype)[None].repeat(B, 1, 1)
    eyes = torch.tensor([[0.3 * v, 0.2, -2.5] for v in range(B)], dtype=dtype)
    w2c = camera.look_at(eyes, torch.zeros(3, dtype=dtype))
    scene = {
        "means": (rnd(G, 3) - 0.5) * torch.tensor([1.2, 0.9, 0.8], dtype=dtype),
        "quats": torch.randn(G, 4, generator=g, dtype=dtype),
        "scales": 0.03 + 0.12 * rnd(G, 3),
        "opacities": 0.3 + 0.69 * rnd(G),
        "colors": rnd(G, 3),
        "K": K,
        "world_to_cam": w2c,
    }
    return scene, H, W


def leaves(scene, names=("means", "quats", "scales", "opacities", "colors")):
    return {k: v.clone().requires_grad_(k in names) for k, v in scene.items()}


def test_quaternions_match_scipy():
    q = torch.randn(20, 4, dtype=torch.float64)
    R = quaternion_to_matrix(q)
    qs = q.numpy()[:, [1, 2, 3, 0]]  # scipy: (x, y, z, w)
    np.testing.assert_allclose(R.numpy(), Rotation.from_quat(qs).as_matrix(), atol=1e-12)
    back = matrix_to_quaternion(R)
    np.testing.assert_allclose(quaternion_to_matrix(back).numpy(), R.numpy(), atol=1e-12)
    assert (back[:, 0] >= 0).all()


def test_values_match_reference():
    scene, H, W = small_scene()
    attrs = torch.randn(scene["means"].shape[0], 2, dtype=torch.float64)
    ours = rasterize_gaussians(**scene, H=H, W=W, attrs=attrs)
    ref = reference_render(**scene, H=H, W=W, attrs=attrs)
    assert ref["alpha"].max() > 0.9 and (ref["alpha"] > 0.05).float().mean() > 0.3  # the scene is not empty
    for k in ("color", "alpha", "depth", "attrs"):
        assert ours[k].shape == ref[k].shape, k
        mask = ref["alpha"] > 1e-3 if k == "depth" else slice(None)
        torch.testing.assert_close(ours[k][mask], ref[k][mask], atol=1e-9, rtol=1e-9, msg=k)


def test_gradients_match_reference():
    scene, H, W = small_scene(G=10, B=1, H=10, W=12, seed=1)
    attrs = torch.randn(10, 2, dtype=torch.float64, requires_grad=True)
    weights = {k: torch.randn(1, H, W, c, dtype=torch.float64) for k, c in (("color", 3), ("attrs", 2))}
    weights["alpha"] = torch.randn(1, H, W, dtype=torch.float64)
    weights["depth"] = torch.randn(1, H, W, dtype=torch.float64)

    def grads(fn):
        x = leaves(scene)
        a = attrs.detach().clone().requires_grad_(True)
        out = fn(**x, H=H, W=W, attrs=a)
        loss = sum((out[k] * w).sum() for k, w in weights.items() if k != "depth")
        loss = loss + (out["depth"] * out["alpha"] * weights["depth"]).sum()  # depth where the alpha is
        loss.backward()
        return {k: v.grad for k, v in x.items() if v.requires_grad} | {"attrs": a.grad}

    ours, ref = grads(rasterize_gaussians), grads(reference_render)
    for k in ref:
        assert ref[k].abs().max() > 0, k
        torch.testing.assert_close(ours[k], ref[k], atol=1e-8, rtol=1e-7, msg=k)


@pytest.mark.parametrize("name", ["means", "quats", "scales", "opacities", "colors"])
def test_central_finite_differences(name):
    scene, H, W = small_scene(G=8, B=1, H=9, W=11, seed=2)
    weights = torch.randn(1, H, W, 4, dtype=torch.float64, generator=torch.Generator().manual_seed(3))

    def loss(sc):
        out = rasterize_gaussians(**sc, H=H, W=W)
        return (torch.cat([out["color"], out["alpha"][..., None]], -1) * weights).sum()

    x = leaves(scene, (name,))
    loss(x).backward()
    g = x[name].grad.reshape(-1)
    eps = 1e-6
    checked = 0
    for idx in torch.randperm(g.shape[0], generator=torch.Generator().manual_seed(4))[:12].tolist():
        hi, lo = {k: v.clone() for k, v in scene.items()}, {k: v.clone() for k, v in scene.items()}
        hi[name].view(-1)[idx] += eps
        lo[name].view(-1)[idx] -= eps
        fd = (loss(hi) - loss(lo)) / (2 * eps)
        assert float(fd) == pytest.approx(float(g[idx]), rel=1e-4, abs=1e-6), f"{name}[{idx}]"
        checked += abs(float(fd)) > 1e-4
    assert checked >= 3  # most probed parameters move the image


def one_gaussian(mean_xyz, scale, opacity, H=9, W=9, f=10.0, dtype=torch.float64):
    """One isotropic Gaussian seen by an identity camera (K with centre ((W-1)/2, (H-1)/2))."""
    K = camera.intrinsics(f, f, (W - 1) / 2, (H - 1) / 2, dtype=dtype)[None]
    return {
        "means": torch.tensor([mean_xyz], dtype=dtype), "quats": torch.tensor([[1.0, 0, 0, 0]], dtype=dtype),
        "scales": torch.tensor([[scale, scale, scale]], dtype=dtype), "opacities": torch.tensor([opacity], dtype=dtype),
        "colors": torch.tensor([[1.0, 0.5, 0.25]], dtype=dtype), "K": K, "world_to_cam": torch.eye(4, dtype=dtype)[None],
    }  # fmt: skip


def test_alpha_clamp_and_one_over_255():
    out = rasterize_gaussians(**one_gaussian([0.0, 0.0, 2.0], 0.2, 1.0), H=9, W=9)
    assert float(out["alpha"][0, 4, 4]) == pytest.approx(0.99)  # clamped at the centre
    torch.testing.assert_close(out["color"][0, 4, 4], 0.99 * torch.tensor([1.0, 0.5, 0.25], dtype=torch.float64))
    assert float(out["depth"][0, 4, 4]) == pytest.approx(2.0)
    # Opacity just below / above 1/255 at the centre (2D sigma^2 = 1 + 0.3, so the centre sees o exactly).
    below = rasterize_gaussians(**one_gaussian([0.0, 0.0, 2.0], 0.2, 0.99 / 255), H=9, W=9)
    above = rasterize_gaussians(**one_gaussian([0.0, 0.0, 2.0], 0.2, 1.01 / 255), H=9, W=9)
    assert float(below["alpha"].max()) == 0.0
    assert float(above["alpha"][0, 4, 4]) == pytest.approx(1.01 / 255)
    assert int((above["alpha"] > 0).sum()) == 1


def test_three_sigma_extent():
    # 2D variance: (f s / z)^2 + 0.3 = 1 + 0.3; a pixel at distance r has Mahalanobis distance r / sqrt(1.3).
    out = rasterize_gaussians(**one_gaussian([0.0, 0.0, 2.0], 0.2, 1.0, W=15), H=9, W=15)
    row = out["alpha"][0, 4]
    sigma = math.sqrt(1.3)
    for dj in range(8):
        inside = dj / sigma <= 3.0
        assert (float(row[7 + dj]) > 0) == inside, dj
        if inside:
            assert float(row[7 + dj]) == pytest.approx(min(0.99, math.exp(-0.5 * dj * dj / 1.3)), rel=1e-9)


def test_transmittance_stop():
    """Four opaque layers of alpha 0.95: T after three is 1.25e-4 (kept), the fourth would give 6.25e-6 (stopped)."""
    dtype = torch.float64
    z = torch.tensor([2.0, 2.1, 2.2, 2.3], dtype=dtype)
    # Wide Gaussians (centre alpha = o) with o = 0.95 at the centre pixel.
    sc = one_gaussian([0.0, 0.0, 2.0], 5.0, 0.95)
    sc["means"] = torch.stack([torch.zeros(4), torch.zeros(4), z], 1).to(dtype)
    for k in ("quats", "scales"):
        sc[k] = sc[k].expand(4, -1)
    sc["opacities"] = torch.full((4,), 0.95, dtype=dtype)
    sc["colors"] = torch.zeros(4, 3, dtype=dtype)
    layer = torch.eye(4, dtype=dtype)  # attribute k marks layer k
    out = rasterize_gaussians(**sc, H=9, W=9, attrs=layer)
    a = out["attrs"][0, 4, 4]
    torch.testing.assert_close(a, torch.tensor([0.95, 0.95 * 0.05, 0.95 * 0.05**2, 0.0], dtype=dtype))
    assert float(out["alpha"][0, 4, 4]) == pytest.approx(1 - 0.05**3)
    ref = reference_render(**sc, H=9, W=9, attrs=layer)
    torch.testing.assert_close(out["attrs"], ref["attrs"])


def test_attributes_render_a_flow_map():
    """A per-view attribute [B,G,2]: the same displacement on every Gaussian renders as alpha * displacement."""
    scene, H, W = small_scene(G=12, B=2, seed=5)
    disp = torch.tensor([[1.5, -0.5], [0.25, 2.0]], dtype=torch.float64)[:, None, :].expand(2, 12, 2)
    out = rasterize_gaussians(**scene, H=H, W=W, attrs=disp)
    torch.testing.assert_close(out["attrs"], out["alpha"][..., None] * disp[:, :1, None, :])
    # Displacements of the projected means between two camera poses: each isolated splat moves by its own.
    proj = project_gaussians(scene["means"], scene["quats"], scene["scales"], scene["K"], scene["world_to_cam"], H, W)
    assert proj.means2d.shape == (2, 12, 2) and proj.valid.all()
    torch.testing.assert_close(out["means2d"], proj.means2d)


def test_chunks_and_recompute_give_the_same_image_and_gradients():
    scene, H, W = small_scene(G=40, B=2, H=21, W=19, seed=6, dtype=torch.float32)

    def run(**kw):
        x = leaves(scene)
        out = rasterize_gaussians(**x, H=H, W=W, **kw)
        (out["color"].square().sum() + out["alpha"].sum()).backward()
        return out, {k: v.grad for k, v in x.items() if v.requires_grad}

    base, g0 = run()
    for kw in ({"max_elems": 64}, {"max_elems": 64, "max_saved": 0}, {"tile": 2}, {"tile": 8, "max_saved": 100}):
        out, g = run(**kw)
        for k in ("color", "alpha", "depth"):
            torch.testing.assert_close(out[k], base[k], atol=2e-5, rtol=1e-5, msg=f"{kw} {k}")
        for k in g0:
            torch.testing.assert_close(g[k], g0[k], atol=1e-5, rtol=1e-4, msg=f"{kw} grad {k}")


def test_views_are_independent_and_background():
    scene, H, W = small_scene(G=12, B=2, seed=7)
    both = rasterize_gaussians(**scene, H=H, W=W, background=torch.tensor([0.2, 0.4, 0.6]))
    for v in range(2):
        one = {**scene, "K": scene["K"][v : v + 1], "world_to_cam": scene["world_to_cam"][v : v + 1]}
        alone = rasterize_gaussians(**one, H=H, W=W)
        torch.testing.assert_close(both["alpha"][v], alone["alpha"][0])
        bg = (1 - alone["alpha"][0])[..., None] * torch.tensor([0.2, 0.4, 0.6], dtype=torch.float64)
        torch.testing.assert_close(both["color"][v], alone["color"][0] + bg)
    # Per-view Gaussians [B,G,...] (e.g. posed per frame): view v renders its own set.
    shift = torch.tensor([[0.0, 0.0, 0.0], [0.1, -0.05, 0.2]], dtype=torch.float64)[:, None, :]
    per_view = {**scene, "means": scene["means"] + shift, "opacities": scene["opacities"].expand(2, -1)}
    out = rasterize_gaussians(**per_view, H=H, W=W)
    one = {**scene, "means": scene["means"] + shift[1], "K": scene["K"][1:], "world_to_cam": scene["world_to_cam"][1:]}
    torch.testing.assert_close(out["color"][1], rasterize_gaussians(**one, H=H, W=W)["color"][0])


def test_behind_the_camera_and_empty():
    sc = one_gaussian([0.0, 0.0, -2.0], 0.2, 1.0)
    out = rasterize_gaussians(**sc, H=9, W=9)
    assert float(out["alpha"].abs().max()) == 0.0
    sc["means"] = sc["means"].clone().requires_grad_(True)
    rasterize_gaussians(**sc, H=9, W=9)["color"].sum().backward()
    assert float(sc["means"].grad.abs().max()) == 0.0


@pytest.mark.skipif(not gsplat_available(), reason="gsplat backend needs CUDA and the optional gsplat package")
def test_gsplat_backend_matches_torch():
    scene, H, W = small_scene(G=200, B=2, H=48, W=64, seed=8, dtype=torch.float32)
    scene = {k: v.cuda() for k, v in scene.items()}
    scene["scales"] = scene["scales"] * 0.5
    attrs = torch.randn(200, 2, device="cuda")
    ours = rasterize_gaussians(**scene, H=H, W=W, attrs=attrs, backend="torch")
    theirs = rasterize_gaussians(**scene, H=H, W=W, attrs=attrs, backend="gsplat")
    for k in ("color", "alpha", "attrs"):
        err = (ours[k] - theirs[k]).abs()
        assert float(err.mean()) < 2e-3 and float(err.max()) < 0.05, k  # 3 vs 3.33 sigma support, tile binning


def test_face_frames_quaternions_scales():
    verts = torch.tensor([[0.0, 0, 0], [2, 0, 0], [0, 1, 0], [0, 0, 3]], dtype=torch.float64)
    faces = torch.tensor([[0, 1, 2], [0, 3, 1]])
    centre, frame = face_frames(verts, faces)
    torch.testing.assert_close(centre[0], torch.tensor([2 / 3, 1 / 3, 0], dtype=torch.float64))
    torch.testing.assert_close(frame[0], torch.eye(3, dtype=torch.float64))  # t = x, b = y, n = z
    torch.testing.assert_close(frame[1][:, 0], torch.tensor([0.0, 0, 1], dtype=torch.float64))  # along v0 -> v3
    torch.testing.assert_close(frame[1][:, 2], torch.tensor([0.0, 1, 0], dtype=torch.float64))  # (v3-v0) x (v1-v0)
    eye = torch.eye(3, dtype=torch.float64)
    torch.testing.assert_close(frame.transpose(-1, -2) @ frame, eye.expand(2, 3, 3))
    assert torch.allclose(torch.linalg.det(frame), torch.ones(2, dtype=torch.float64))
    torch.testing.assert_close(quaternion_to_matrix(face_quaternions(verts, faces)), frame)
    # Scales: second moments of the uniform right triangle (0,0), (2,0), (0,1) along x and y.
    s = face_scales(verts, faces, thickness=0.1)
    pts = torch.rand(200000, 2, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    flip = pts.sum(1) > 1
    pts[flip] = 1 - pts[flip]
    sample = pts * torch.tensor([2.0, 1.0], dtype=torch.float64)
    torch.testing.assert_close(s[0, :2], sample.std(0), rtol=5e-3, atol=0)
    assert float(s[0, 2]) == pytest.approx(0.1 * float(s[0, :2].mean()))
    # Batched posed vertices [T,V,3] give [T,F,...].
    assert face_frames(verts.expand(3, 4, 3), faces)[1].shape == (3, 2, 3, 3)


def test_antialiased_mode_keeps_the_mass_of_a_subpixel_splat():
    """A Gaussian far below a pixel (sigma 0.2 px): the classic dilation (+0.3 px^2) inflates its alpha mass
    to o 2 pi (sigma^2 + 0.3), the antialiased mode's opacity factor sqrt(det S / det(S + 0.3 I)) keeps it
    at o 2 pi sigma^2, the integral of the undilated splat (less the part below alpha 1/255, ~7% here); a
    large splat is nearly unchanged."""
    K = torch.tensor([[[100.0, 0.0, 16.0], [0.0, 100.0, 16.0], [0.0, 0.0, 1.0]]])
    w2c = torch.eye(4)[None]
    means, quats = torch.tensor([[0.0, 0.0, 2.0]]), torch.tensor([[1.0, 0.0, 0.0, 0.0]])
    opac, colors = torch.tensor([0.5]), torch.ones(1, 3)
    for sigma_px, want_classic in ((0.2, False), (4.0, True)):
        scales = torch.tensor([[sigma_px * 2.0 / 100.0] * 2 + [1e-4]])  # metres at depth 2, focal 100
        mass = {}
        for aa in (False, True):
            out = rasterize_gaussians(means, quats, scales, opac, colors, K, w2c, 32, 32, antialiased=aa)
            mass[aa] = out["alpha"].sum().item()
        exact = 0.5 * 2 * math.pi * sigma_px**2
        assert mass[True] == pytest.approx(exact, rel=0.12), (sigma_px, mass, exact)
        if want_classic:
            assert mass[False] == pytest.approx(mass[True], rel=0.05)
        else:
            assert mass[False] == pytest.approx(0.5 * 2 * math.pi * (sigma_px**2 + 0.3), rel=0.05) and mass[False] > 5 * mass[True]


def test_supersampling_averages_samples_at_the_finer_grid():
    """supersample s: s x s samples per pixel, averaged. The classic dilation then acts at the samples' size,
    so a sub-pixel splat's alpha mass is o 2 pi (sigma^2 + 0.3 / s^2) in output pixels (1.07 at s = 1, 0.36 at
    s = 2 for sigma 0.2 px); the mean stays where it projects, depth and attributes are averaged with the
    alpha, and the image equals the fine render pooled by hand."""
    K = torch.tensor([[[100.0, 0.0, 15.5], [0.0, 100.0, 16.0], [0.0, 0.0, 1.0]]])
    w2c = torch.eye(4)[None]
    means, quats = torch.tensor([[0.01, -0.02, 2.0]]), torch.tensor([[1.0, 0.0, 0.0, 0.0]])
    opac, colors = torch.tensor([0.5]), torch.ones(1, 3)
    scales = torch.tensor([[0.2 * 2.0 / 100.0] * 2 + [1e-4]])
    ones = torch.ones(1, 1)
    for s in (1, 2, 3):
        out = rasterize_gaussians(means, quats, scales, opac, colors, K, w2c, 32, 32, attrs=ones, supersample=s)
        assert out["alpha"].sum().item() == pytest.approx(0.5 * 2 * math.pi * (0.04 + 0.3 / s**2), rel=0.05)
        assert torch.allclose(out["means2d"][0, 0], torch.tensor([15.5 + 0.5, 16.0 - 1.0]), atol=1e-4)
        assert torch.allclose(out["attrs"][..., 0], out["alpha"], atol=1e-6)
        covered = out["alpha"] > 1e-3
        assert torch.allclose(out["depth"][covered], torch.tensor(2.0), atol=1e-4)
    scene, H, W = small_scene(dtype=torch.float32)
    K2 = scene["K"].clone()
    K2[:, :2] *= 2
    K2[:, :2, 2] += 0.5  # sample centres of output pixel u at 2u and 2u + 1
    fine = rasterize_gaussians(**{**scene, "K": K2}, H=2 * H, W=2 * W)
    coarse = rasterize_gaussians(**scene, H=H, W=W, supersample=2, background=torch.tensor([0.2, 0.3, 0.4]))
    B = coarse["alpha"].shape[0]
    pooled = fine["color"].reshape(B, H, 2, W, 2, 3).mean((2, 4))
    alpha = fine["alpha"].reshape(B, H, 2, W, 2).mean((2, 4))
    assert torch.allclose(coarse["alpha"], alpha, atol=1e-6)
    assert torch.allclose(coarse["color"], pooled + (1 - alpha)[..., None] * torch.tensor([0.2, 0.3, 0.4]), atol=1e-6)
    with pytest.raises(ValueError, match="supersample must be an integer >= 1"):
        rasterize_gaussians(**scene, H=H, W=W, supersample=0)
