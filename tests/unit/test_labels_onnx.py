"""ONNX label adapters end to end, with tiny ONNX models exported inside the tests.

The models have the real models' signatures and outputs whose right answer is known:
input statistics, a colour rule, a fixed frontal-sphere normal map in Sapiens' convention,
an exact copy of the inputs (pad/crop, RGB order), a brute-force global-shift flow estimator.
"""

import hashlib

import numpy as np
import pytest
import torch

from avatar.labels.onnx_model import OnnxModel, SignatureError, TensorSpec
from avatar.labels.residual import ResidualFlow
from avatar.labels.sapiens import MEAN, STD, SapiensNormals, SapiensSegmentation, preprocess
from avatar.labels.waft import WaftFlow
from tests.helpers.onnx_models import ColourSeg, CopyFlow, FrontalNormals, export, sphere_sapiens


class Stats(torch.nn.Module):
    """image [B,3,h,w] -> [B,8]: per-channel value at the centre, per-channel std, h, w."""

    def forward(self, x):
        b = x.shape[0]
        hw = torch.stack([torch.ones(b) * x.shape[2], torch.ones(b) * x.shape[3]], 1)
        return torch.cat([x[:, :, x.shape[2] // 2, x.shape[3] // 2], x.std((2, 3)), hw], 1)


class ShiftFlow(torch.nn.Module):
    """Flow a -> b as one global integer shift in [-R, R]^2 chosen by mean |a(x) - b(x + s)|."""

    def __init__(self, R=4, with_init=False):
        super().__init__()
        self.R, self.with_init = R, with_init
        self.register_buffer("table", torch.tensor([(dx, dy) for dy in range(-R, R + 1) for dx in range(-R, R + 1)], dtype=torch.float32))

    def forward(self, a, b, init=None):
        R, H, W = self.R, a.shape[2], a.shape[3]
        ca = a[:, :, 2 * R : H - 2 * R, 2 * R : W - 2 * R]
        costs = []
        for dy in range(-R, R + 1):
            for dx in range(-R, R + 1):
                cb = b[:, :, 2 * R + dy : H - 2 * R + dy, 2 * R + dx : W - 2 * R + dx]
                costs.append((ca - cb).abs().mean((1, 2, 3)))
        s = self.table[torch.stack(costs, 1).argmin(1)]  # [B,2]
        flow = s[:, :, None, None] + torch.zeros_like(a[:, :2])
        if self.with_init:  # seeded: keep the seed's spatial variation, replace its mean by the shift
            flow = flow + init - init.mean((2, 3), keepdim=True)
        return flow


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    d = tmp_path_factory.mktemp("onnx")
    img = torch.zeros(1, 3, 1024, 768)
    return {
        "stats": export(Stats(), (torch.zeros(1, 3, 64, 48),), d / "stats.onnx", ["image"], ["stats"], dynamic="all"),
        "seg": export(ColourSeg(), (img,), d / "seg.onnx", ["input"], ["output"], dynamic="all"),
        "seg27": export(ColourSeg(27), (img,), d / "seg27.onnx", ["input"], ["output"], dynamic="all"),
        "normal": export(FrontalNormals(), (img,), d / "normal.onnx", ["input"], ["output"]),
        "normal_b1": export(FrontalNormals(), (img,), d / "normal_b1.onnx", ["input"], ["output"], dynamic=()),
        "copy": export(CopyFlow(), (torch.zeros(1, 3, 112, 224),) * 2, d / "copy.onnx",
                       ["image1", "image2"], ["flow_0", "flow_1", "info"], dynamic="all"),
        "shift": export(ShiftFlow(), (torch.rand(1, 3, 112, 112),) * 2, d / "shift.onnx",
                        ["image1", "image2"], ["flow"], dynamic="all"),
        "shift_init": export(ShiftFlow(with_init=True), (torch.rand(1, 3, 112, 112),) * 2 + (torch.zeros(1, 2, 112, 112),),
                             d / "shift_init.onnx", ["image1", "image2", "flow_init"], ["flow"], dynamic="all"),
    }  # fmt: skip


# ---------------------------------------------------------------- OnnxModel


def test_signature_binding_and_provenance(models):
    m = OnnxModel(models["stats"], {"image": (4, 3)}, {"stats": (2, None)})
    assert m.input_names == {"image": "image"} and m.output_names == {"stats": "stats"}
    assert m.sha256 == hashlib.sha256(models["stats"].read_bytes()).hexdigest()
    prov = m.provenance()
    assert prov["sha256"] == m.sha256 and prov["file"].endswith("stats.onnx")
    assert "CPUExecutionProvider" in prov["providers"]
    assert any("image: [batch,3,h,w] float32" == s for s in prov["inputs"]), prov["inputs"]


def test_signature_mismatch_names_both_signatures(models):
    with pytest.raises(SignatureError) as err:
        SapiensSegmentation(models["seg27"])
    text = str(err.value)
    assert "seg27.onnx" in text and "expected outputs" in text and "actual outputs" in text
    assert "rank 4 [B,28,?,?]" in text  # expected
    assert "input: [batch,3,h,w] float32" in text  # actual, dynamic dims by name
    assert "output: [batch,27,512,384] float32" in text
    with pytest.raises(SignatureError, match="not fed by this adapter"):  # a 3-input model for a 1-input adapter
        OnnxModel(models["shift_init"], {"image": (4, 3)}, {"flow": (4, 2)})
    with pytest.raises(SignatureError, match="no input fits role 'image2'"):
        OnnxModel(models["stats"], {"image1": (4, 3), "image2": (4, 3)}, {"stats": (2, None)})
    with pytest.raises(FileNotFoundError, match="missing.onnx"):
        OnnxModel(models["stats"].parent / "missing.onnx", {"image": (4, 3)}, {"stats": (2, None)})


def test_run_batched_matches_single_runs_dynamic_and_static_batch(models):
    rng = np.random.default_rng(0)
    x = rng.normal(size=(5, 3, 20, 16)).astype(np.float32)
    m = OnnxModel(models["stats"], {"image": (4, 3)}, {"stats": (2, None)})
    singles = np.concatenate([m.run({"image": x[i : i + 1]})["stats"] for i in range(5)])
    for bs in (1, 2, 5):
        np.testing.assert_allclose(m.run_batched({"image": x}, bs)["stats"], singles, rtol=1e-5)
    b1 = OnnxModel(models["normal_b1"], {"image": TensorSpec(4, (3,))}, {"n": TensorSpec(4, (3,))})
    assert b1.static_batch == 1
    img = np.zeros((3, 3, 1024, 768), np.float32)
    assert b1.run_batched({"image": img}, batch_size=4)["n"].shape == (3, 3, 512, 384)


# ---------------------------------------------------------------- Sapiens


def test_sapiens_preprocessing_through_onnx(models):
    """A uniform frame arrives at 1024x768, RGB order, (x - mean) / std per channel."""
    rgb = np.array([182, 116, 46], np.uint8)
    frames = np.broadcast_to(rgb, (2, 90, 70, 3)).copy()
    frames[1] = rgb[::-1]  # second frame: channels reversed
    m = OnnxModel(models["stats"], {"image": (4, 3)}, {"stats": (2, None)})
    out = m.run_batched({"image": preprocess(frames)}, 2)["stats"]
    expect = (np.stack([rgb, rgb[::-1]]).astype(np.float32) - MEAN) / STD
    np.testing.assert_allclose(out[:, :3], expect, atol=1e-6)
    np.testing.assert_allclose(out[:, 3:6], 0, atol=5e-3)  # uniform (float32 reduction noise only)
    np.testing.assert_array_equal(out[:, 6:], [[1024, 768]] * 2)


def test_sapiens_preprocess_matches_reference():
    """Vectorised preprocess vs a per-pixel reference on a frame already at model size."""
    rng = np.random.default_rng(1)
    im = rng.integers(0, 256, (1, 8, 6, 3), dtype=np.uint8)
    got = preprocess(im, (8, 6))
    ref = np.zeros((1, 3, 8, 6), np.float32)
    for y in range(8):
        for x in range(6):
            for c in range(3):
                ref[0, c, y, x] = (float(im[0, y, x, c]) - MEAN[c]) / STD[c]
    np.testing.assert_allclose(got, ref, rtol=1e-6)


def test_sapiens_segmentation_mask_rgb_resize_back(models):
    frames = np.zeros((3, 200, 150, 3), np.uint8)
    frames[..., 1:] = 200  # cyan background: R = 0 -> background, B high (a BGR mix-up would flip it)
    boxes = [(40, 160, 30, 100), (10, 60, 10, 140), (100, 190, 70, 140)]
    for f, (y0, y1, x0, x1) in zip(frames, boxes):
        f[y0:y1, x0:x1] = (255, 0, 0)
    seg = SapiensSegmentation(models["seg"], batch_size=2)
    assert seg.input_hw == (1024, 768)
    masks = seg.masks(frames)
    assert masks.shape == (3, 200, 150) and masks.dtype == np.uint8 and set(np.unique(masks)) <= {0, 255}
    for m, (y0, y1, x0, x1) in zip(masks, boxes):
        ref = np.zeros((200, 150), bool)
        ref[y0:y1, x0:x1] = True
        assert ((m > 0) != ref).mean() < 0.01  # only resampling at the box edges can differ
        assert (m[y0 + 2 : y1 - 2, x0 + 2 : x1 - 2] == 255).all() and m[ref == 0][::7].max() in (0, 255)
    prov = seg.provenance()
    assert prov["method"] == "sapiens_seg" and prov["sha256"] == hashlib.sha256(models["seg"].read_bytes()).hexdigest()


def test_sapiens_normals_convention_frontal_face(models):
    """Sapiens (x right, y up, z to camera) -> ours (OpenCV): facing camera z < 0, top of head y < 0."""
    H, W = 256, 192
    frames = np.zeros((2, H, W, 3), np.uint8)
    masks = np.zeros((2, H, W), np.uint8)
    masks[:, 20:236, 10:182] = 255
    net = SapiensNormals(models["normal"], batch_size=2)
    n = net.normals(frames, masks)
    assert n.shape == (2, H, W, 3) and n.dtype == np.float32
    fg = masks > 0
    np.testing.assert_allclose(np.linalg.norm(n[fg], axis=-1), 1, atol=1e-5)
    assert (n[~fg] == 0).all()
    assert (n[fg][:, 2] < 0).all()  # every visible surface faces the camera
    cy, cx = H // 2, W // 2  # sphere centre; radius 150/512*H = 75 px
    top, bottom, left, right = n[0, cy - 50, cx], n[0, cy + 50, cx], n[0, cy, cx - 50], n[0, cy, cx + 50]
    assert top[1] < -0.5 and bottom[1] > 0.5 and left[0] < -0.5 and right[0] > 0.5
    np.testing.assert_allclose(n[0, cy, cx], [0, 0, -1], atol=0.02)
    # exact: the Sapiens map resized to the frame, normalised, (x, -y, -z)
    ref = sphere_sapiens()
    ref_t = torch.nn.functional.interpolate(torch.from_numpy(ref)[None], size=(H, W), mode="bilinear", align_corners=False)[0]
    ref_t = torch.nn.functional.normalize(ref_t, dim=0).permute(1, 2, 0).numpy() * np.array([1, -1, -1], np.float32)
    np.testing.assert_allclose(n[1][fg[1]], ref_t[fg[1]], atol=1e-5)
    assert "sapiens" in net.provenance()["convention"]


# ---------------------------------------------------------------- WAFT


def test_waft_pads_crops_rgb_and_picks_final_flow(models):
    rng = np.random.default_rng(2)
    a = rng.integers(0, 256, (3, 130, 250, 3), dtype=np.uint8)  # 130 x 250 -> padded 224 x 336
    b = rng.integers(0, 256, (3, 130, 250, 3), dtype=np.uint8)
    net = WaftFlow(models["copy"], batch_size=2)
    assert not net.has_init and net.model.output_names["flow"] == "flow_1"
    f = net.flow(a, b)
    assert f.shape == (3, 130, 250, 2) and f.dtype == np.float32
    np.testing.assert_array_equal(f[..., 0], a[..., 0])  # image1 red, 0-255 floats, aligned
    np.testing.assert_array_equal(f[..., 1], b[..., 1])  # image2 green
    with pytest.raises(Exception):  # the stride matters: unpadded input breaks the model
        WaftFlow(models["copy"], stride=1).flow(a[:1], b[:1])


def _shifted_pair(shift, H=96, W=128, seed=3):
    rng = np.random.default_rng(seed)
    big = rng.integers(0, 256, (H + 20, W + 20, 3), dtype=np.uint8)
    big = np.asarray(torch.nn.functional.avg_pool2d(torch.from_numpy(big).permute(2, 0, 1)[None].float(), 3, 1, 1)[0].permute(1, 2, 0)).astype(np.uint8)
    dx, dy = shift  # next(x + s) = prev(x)
    prev = big[10 : 10 + H, 10 : 10 + W]
    nxt = big[10 - dy : 10 - dy + H, 10 - dx : 10 - dx + W]
    return np.ascontiguousarray(prev), np.ascontiguousarray(nxt)


@pytest.mark.parametrize("name", ["shift", "shift_init"])
def test_waft_residual_recovers_seed_error(models, name):
    prev, nxt = _shifted_pair((3, -2))
    true = np.broadcast_to(np.float32([3, -2]), prev.shape[:2] + (2,))
    net = WaftFlow(models[name])
    assert net.has_init == (name == "shift_init")
    np.testing.assert_allclose(net.flow(prev, nxt).mean((0, 1)), [3, -2], atol=1e-4)
    rf = ResidualFlow("onnx", model=net)
    for err in ([0, 0], [2, 1], [-1, 2]):
        w = true + np.float32(err)
        dw = rf.residual(prev, nxt, w)
        assert dw.shape == w.shape
        np.testing.assert_allclose(np.median(dw.reshape(-1, 2), 0), -np.float32(err), atol=0.05)
    batch = rf.residual_batch(np.stack([prev, prev]), np.stack([nxt, nxt]), np.stack([true, true + 1]))
    np.testing.assert_allclose(np.median(batch[1].reshape(-1, 2), 0), [-1, -1], atol=0.05)
    assert rf.provenance()["method"] == "waft"


def test_waft_signature_error(models):
    with pytest.raises(SignatureError, match="(?s)WAFT flow.*no input fits role .image2."):
        WaftFlow(models["stats"])
