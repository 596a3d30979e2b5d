"""OpenCV flow, warping/composition helpers and the residual-flow API on pairs with known flow."""

import cv2
import numpy as np
import pytest
import torch

from avatar.labels.flow_cv import DisFlow, FarnebackFlow, make_estimator, sample
from avatar.labels.residual import ResidualFlow, residual


def texture(H, W, seed=0):
    """Multi-scale blurred noise, uint8 RGB [H,W,3], full contrast."""
    rng = np.random.default_rng(seed)
    t = np.zeros((H, W, 3), np.float32)
    for s in (1.5, 4.0, 10.0):
        t += cv2.GaussianBlur(rng.random((H, W, 3)).astype(np.float32), (0, 0), s) * s
    t = (t - t.min()) / (t.max() - t.min())
    return (t * 255).astype(np.uint8)


def smooth_field(H, W, offset=(2.0, -1.0), amp=1.5):
    y, x = np.mgrid[:H, :W].astype(np.float32)
    return np.stack([offset[0] + amp * np.sin(2 * np.pi * y / H), offset[1] + amp * np.cos(2 * np.pi * x / W)], -1)


def pair(H=256, W=256, offset=(2.0, -1.0), amp=1.5, seed=0):
    """(a, b, flow a -> b): b(x + F(x)) = a(x) with F smooth. b(y) = a(y - G(y)); F = G(x + F)."""
    a = texture(H, W, seed)
    G = smooth_field(H, W, offset, amp)
    b = sample(a, -G)  # b(y) = a(y - G(y))
    F = G.copy()
    for _ in range(20):  # fixed point F(x) = G(x + F(x))
        F = sample(G, F)
    return a, b, F


def epe(f, g, margin=16):
    d = np.linalg.norm(f - g, axis=-1)
    return float(d[margin:-margin, margin:-margin].mean())


def bilinear_ref(img, x, y):
    """Slow reference: bilinear sample of img [H,W,C] at (x, y) with border replicate."""
    H, W = img.shape[:2]
    x, y = min(max(x, 0), W - 1), min(max(y, 0), H - 1)
    x0, y0 = int(np.floor(x)), int(np.floor(y))
    x1, y1 = min(x0 + 1, W - 1), min(y0 + 1, H - 1)
    fx, fy = x - x0, y - y0
    return (img[y0, x0] * (1 - fx) * (1 - fy) + img[y0, x1] * fx * (1 - fy)
            + img[y1, x0] * (1 - fx) * fy + img[y1, x1] * fx * fy)  # fmt: skip


def test_sample_matches_reference():
    rng = np.random.default_rng(1)
    img = rng.random((12, 10, 2)).astype(np.float32)
    flow = rng.uniform(-3, 3, (12, 10, 2)).astype(np.float32)
    got = sample(img, flow)
    ref = np.array([[bilinear_ref(img, x + flow[y, x, 0], y + flow[y, x, 1]) for x in range(10)] for y in range(12)])
    np.testing.assert_allclose(got, ref, atol=2e-2)  # remap quantises weights to 1/32 px; values in [0,1]


def test_synthetic_pair_is_consistent():
    a, b, F = pair(96, 96)
    back = sample(b, F).astype(np.float32)  # b(x + F(x)) should be a(x)
    err = np.abs(back - a)[8:-8, 8:-8].mean()  # two bilinear resamplings: a little blur
    assert err < 2.5 and np.abs(b.astype(np.float32) - a)[8:-8, 8:-8].mean() > 4 * err


@pytest.mark.parametrize("method,params", [("dis", {"preset": "medium"}), ("farneback", {})])
def test_flow_recovers_known_smooth_flow(method, params):
    a, b, F = pair()
    est = make_estimator(method, **params)
    f = est(a, b)
    assert f.shape == (256, 256, 2) and f.dtype == np.float32
    assert epe(f, F) < 0.35, epe(f, F)
    assert epe(np.zeros_like(F), F) > 2.0  # the flow is not trivially small


def test_initial_flow_is_used():
    """A 30 px motion is beyond one pyramid level; the seed makes it solvable."""
    a, b, F = pair(256, 256, offset=(30.0, -20.0), amp=2.0)
    far = FarnebackFlow(levels=1, winsize=15)
    assert epe(far(a, b), F, 40) > 10
    assert epe(far(a, b, init=F + 1.5), F, 40) < 0.5
    dis = DisFlow("fast")
    seeded = epe(dis(a, b, init=np.broadcast_to(np.float32([30, -20]), F.shape)), F, 40)
    assert seeded < 0.5, seeded
    with pytest.raises(ValueError, match="initial flow has shape"):
        dis(a, b, init=np.zeros((10, 10, 2), np.float32))


@pytest.mark.parametrize("backend", ["opencv_dis", "opencv_farneback"])
def test_residual_zero_for_true_flow_and_recovers_shift(backend):
    a, b, F = pair()
    rf = ResidualFlow(backend)
    dw = rf.residual(a, b, F)
    assert dw.shape == F.shape and dw.dtype == np.float32
    assert np.abs(dw)[16:-16, 16:-16].mean() < 0.2
    for err in ([2.5, -2.0], [-3.0, 1.0]):
        dw = rf.residual(a, b, F + np.float32(err))
        np.testing.assert_allclose(np.median(dw[16:-16, 16:-16].reshape(-1, 2), 0), -np.float32(err), atol=0.25)
        assert epe(F + np.float32(err) + dw, F) < 0.4
    batch = rf.residual_batch(np.stack([a, a]), np.stack([b, b]), np.stack([F, F + 2]))
    np.testing.assert_allclose(np.median(batch[1, 16:-16, 16:-16].reshape(-1, 2), 0), [-2, -2], atol=0.25)


def test_residual_torch_in_torch_out_and_errors():
    a, b, F = pair(64, 64)
    w = torch.from_numpy(F + 2.0).requires_grad_(True)
    ta, tb = torch.from_numpy(a).float() / 255, torch.from_numpy(b).float() / 255
    dw = ResidualFlow("opencv_dis").residual(ta, tb, w)
    assert isinstance(dw, torch.Tensor) and dw.device == w.device and dw.dtype == w.dtype and not dw.requires_grad
    np.testing.assert_allclose(dw.numpy(), residual(a, b, F + 2.0), atol=0.05)
    with pytest.raises(ValueError, match="W has shape"):
        residual(a, b, F[:32])
    with pytest.raises(ValueError, match=r"float images must be finite in \[0,1\]"):
        residual(a.astype(np.float32), b, F)
    prov = ResidualFlow("opencv_dis").provenance()
    assert prov["method"] == "opencv:dis" and prov["finest_scale"] == 1 and "warp" in prov["seeded"]
    with pytest.raises(ValueError, match="backend"):
        ResidualFlow("raft")
    with pytest.raises(ValueError, match="needs model"):
        ResidualFlow("onnx")


@pytest.mark.parametrize("backend", ["opencv_dis", "opencv_farneback"])
def test_residual_on_synthetic_subject(synth_frames, backend):
    """With W = the true flow, dW is near zero on the body (median under half a pixel); with W off by
    (2, -2) px, dW recovers minus the shift, and W + dW is much closer to the truth than the seed
    (2.83 px off). A DIS seeded through its initial-flow argument fails these checks (EPE 3-10 px:
    OpenCV resamples the seed to its coarsest level), hence the warp-then-estimate residual."""
    gt = synth_frames.gt
    assert np.abs(gt.flow[0]).max() == 0
    rf = ResidualFlow(backend)
    moved, corrected, at_truth = [], [], []
    for t in range(2, len(gt.flow)):
        fg = cv2.erode((gt.masks[t - 1] > 127).astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
        a, b = synth_frames.images[t - 1], synth_frames.images[t]
        w = gt.flow[t] + np.float32([2.0, -2.0])
        d0 = rf.residual(a, b, gt.flow[t])
        d1 = rf.residual(a, b, w)
        moved.append(np.median((d1 - d0)[fg], 0))
        at_truth.append(np.median(np.linalg.norm(d0[fg], axis=-1)))
        corrected.append(np.linalg.norm(w + d1 - gt.flow[t], axis=-1)[fg].mean())
    assert max(at_truth) < 0.5, at_truth
    np.testing.assert_allclose(np.median(moved, 0), [-2.0, 2.0], atol=0.5)
    assert np.mean(corrected) < 0.6 * np.hypot(2.0, 2.0), corrected


@pytest.mark.parametrize("backend", ["opencv_dis", "opencv_farneback"])
def test_residual_corrections_are_symmetric_on_the_body(synth_frames, backend):
    """W = s F with F the true flow, 0 off the body (as a rendered W is): over all the body's pixels,
    silhouette included, W + dW should move back towards F by about the same amount for s = 0.8 and
    1.2, and dW should average ~0 along F at s = 1. Composing r with W (the former residual) pulled
    towards smaller flow: along F +0.81 / -1.47 px for s = 0.8 / 1.2 (DIS; ideal +-1.38), -0.12 at s = 1,
    which shrank the NJF mesh; dW = r gives +1.31 / -1.05 and +0.07."""
    gt = synth_frames.gt
    rf = ResidualFlow(backend)
    along = {s: [] for s in (0.8, 1.0, 1.2)}
    for t in range(2, len(gt.flow)):
        body = gt.masks[t - 1] > 127
        F = gt.flow[t]
        unit = F / np.linalg.norm(F, axis=-1, keepdims=True).clip(1e-6)
        for s in along:
            dw = rf.residual(synth_frames.images[t - 1], synth_frames.images[t], (s * F).astype(np.float32))
            along[s].append(((dw * unit).sum(-1))[body].mean())
    up, truth, down = (float(np.mean(along[s])) for s in (0.8, 1.0, 1.2))
    assert up > 0.5 and down < -0.5, (up, down)  # both corrections point back to the truth
    assert abs(up + down) < 0.2 * (up - down), (up, truth, down)  # and are about equally large
    assert abs(truth) < 0.1, truth


@pytest.fixture(scope="module")
def synth_frames():
    from avatar.synth.subject import SynthConfig, generate_subject

    # 6 frames with the per-frame motion of the default 30-frame clip (the motion spans the clip)
    motion = {"turns": 0.2, "bend_cycles": 0.4}
    return generate_subject(SynthConfig(n_frames=6, height=256, width=256, motion_params=motion))
