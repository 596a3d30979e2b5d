"""infer_labels / infer_flow on a small synthetic frames.zarr: fallbacks, ONNX models, provenance."""

import hashlib
import logging

import cv2
import numpy as np
import pytest
import torch

from avatar.io.frames import Frames, default_split, write_frames
from avatar.io.store import read_group
from avatar.labels.classical_normals import DEFAULT_WEIGHT
from avatar.labels.onnx_model import SignatureError
from avatar.labels.stage import infer_flow, infer_labels
from test_labels_onnx import ColourSeg, CopyFlow, FrontalNormals, export

T, H, W = 8, 96, 112
VEL = np.float32([3.0, 1.0])  # the blob's rigid motion, px per frame


def _texture(h, w, seed, sigma):
    rng = np.random.default_rng(seed)
    t = cv2.GaussianBlur(rng.random((h, w, 3)).astype(np.float32), (0, 0), sigma)
    return (255 * (t - t.min()) / (t.max() - t.min())).astype(np.uint8)


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """A textured static background and a rigidly moving textured ellipse; written as frames.zarr."""
    bg = _texture(H, W, 0, 3.0)
    tex = _texture(H + 60, W + 60, 1, 1.5)
    yy, xx = np.mgrid[:H, :W].astype(np.float32)
    images, masks = np.zeros((T, H, W, 3), np.uint8), np.zeros((T, H, W), bool)
    for t in range(T):
        cx, cy = 35 + VEL[0] * t, 45 + VEL[1] * t
        m = ((xx - cx) / 16) ** 2 + ((yy - cy) / 26) ** 2 < 1
        moved = cv2.remap(tex, xx - VEL[0] * t + 30, yy - VEL[1] * t + 30, cv2.INTER_LINEAR)  # texture moves with it
        images[t] = np.where(m[..., None], moved, bg)
        masks[t] = m
    K = np.tile(np.float32([[100, 0, W / 2], [0, 100, H / 2], [0, 0, 1]]), (T, 1, 1))
    frames = Frames(images=images, K=K, world_to_cam=np.tile(np.eye(4, dtype=np.float32), (T, 1, 1)),
                    rotations=np.zeros((T, 2, 3), np.float32), translation=np.zeros((T, 3), np.float32),
                    split=default_split(T), provenance={"source": "test blob"})  # fmt: skip
    path = tmp_path_factory.mktemp("stage") / "frames.zarr"
    write_frames(path, frames)
    return path, images, masks


def test_infer_labels_fallbacks(scene, tmp_path, caplog):
    path, images, truth = scene
    with caplog.at_level(logging.WARNING, logger="avatar.labels.stage"):
        out = infer_labels(path, tmp_path / "labels.zarr", {"sapiens_seg": None, "sapiens_normal": ""}, {"progress": False})
    warned = [r.message for r in caplog.records if r.name == "avatar.labels.stage"]
    assert len(warned) == 2 and all("classical fallback" in w for w in warned)
    arrays, attrs = read_group(out)
    assert arrays["masks"].shape == (T, H, W) and arrays["masks"].dtype == np.uint8
    assert arrays["normals"].shape == (T, H, W, 3) and arrays["normals"].dtype == np.float32
    fg = arrays["masks"] > 127
    assert ((fg & truth).sum() / (fg | truth).sum()) > 0.9
    assert (arrays["normals"][fg][:, 2] < 0).all() and (arrays["normals"][~fg] == 0).all()
    prov = attrs["provenance"]
    assert prov["masks"]["method"].startswith("opencv:") and prov["normals"]["kind"] == "prior"
    assert prov["source"] == {"source": "test blob"} and "package_version" in prov
    assert attrs["normal_loss_weight"] == DEFAULT_WEIGHT


def test_infer_labels_onnx_models(scene, tmp_path):
    path, images, _ = scene
    img = torch.zeros(1, 3, 1024, 768)
    seg = export(ColourSeg(), (img,), tmp_path / "seg.onnx", ["input"], ["output"], dynamic="all")
    nrm = export(FrontalNormals(), (img,), tmp_path / "normal.onnx", ["input"], ["output"])
    out = infer_labels(path, tmp_path / "labels.zarr", {"sapiens_seg": str(seg), "sapiens_normal": str(nrm)},
                       {"progress": False, "batch_size": 3})  # fmt: skip
    arrays, attrs = read_group(out)
    expect = np.where((images[..., 0].astype(np.float32) - 123.5) / 58.5 > 0, 255, 0)  # the colour rule
    assert (arrays["masks"] != expect).mean() < 0.02
    fg = arrays["masks"] > 127
    assert (arrays["normals"][fg][:, 2] < 0).all() and (arrays["normals"][~fg] == 0).all()
    prov = attrs["provenance"]
    assert prov["masks"]["sha256"] == hashlib.sha256(seg.read_bytes()).hexdigest()
    assert prov["normals"]["sha256"] == hashlib.sha256(nrm.read_bytes()).hexdigest()
    assert attrs["normal_loss_weight"] == 1.0


def test_infer_labels_wrong_signature_stops(scene, tmp_path):
    path, _, _ = scene
    bad = export(ColourSeg(27), (torch.zeros(1, 3, 1024, 768),), tmp_path / "seg27.onnx", ["input"], ["output"], dynamic="all")
    with pytest.raises(SignatureError, match="seg27.onnx"):
        infer_labels(path, tmp_path / "labels.zarr", {"sapiens_seg": str(bad)}, {"progress": False})
    assert not (tmp_path / "labels.zarr").exists()
    with pytest.raises(ValueError, match="unknown options"):
        infer_labels(path, tmp_path / "labels.zarr", {}, {"bogus": 1})


@pytest.mark.parametrize("method", ["dis", "farneback"])
def test_infer_flow_classical(scene, tmp_path, method, caplog):
    path, _, truth = scene
    with caplog.at_level(logging.WARNING, logger="avatar.labels.stage"):
        out = infer_flow(path, tmp_path / "flow.zarr", {"waft": str(tmp_path / "missing.onnx")}, {"method": method, "progress": False})
    assert sum("does not exist" in r.message for r in caplog.records) == 1
    arrays, attrs = read_group(out)
    flow = arrays["flow"]
    assert flow.shape == (T, H, W, 2) and flow.dtype == np.float32 and (flow[0] == 0).all()
    for t in range(1, T):  # on frame t-1's grid: the blob interior moves by VEL, the background not
        inner = cv2.erode(truth[t - 1].astype(np.uint8), np.ones((9, 9), np.uint8)) > 0
        np.testing.assert_allclose(np.median(flow[t][inner], 0), VEL, atol=0.4)
        far = cv2.dilate(truth[t - 1].astype(np.uint8) | truth[t].astype(np.uint8), np.ones((21, 21), np.uint8)) == 0
        assert np.abs(np.median(flow[t][far], 0)).max() < 0.2
    assert attrs["provenance"]["flow"]["method"] == f"opencv:{method}"


def test_infer_flow_waft_pairs_and_grid(scene, tmp_path):
    """The copy model returns (image1.R, image2.G): flow[t] must come from the pair (t-1, t)."""
    path, images, _ = scene
    model = export(CopyFlow(), (torch.zeros(1, 3, 112, 224),) * 2, tmp_path / "copy.onnx",
                   ["image1", "image2"], ["flow_0", "flow_1", "info"], dynamic="all")  # fmt: skip
    out = infer_flow(path, tmp_path / "flow.zarr", {"waft": str(model)}, {"progress": False, "batch_size": 3})
    arrays, attrs = read_group(out)
    flow = arrays["flow"]
    assert (flow[0] == 0).all()
    np.testing.assert_array_equal(flow[1:, ..., 0], images[:-1, ..., 0])
    np.testing.assert_array_equal(flow[1:, ..., 1], images[1:, ..., 1])
    assert attrs["provenance"]["flow"]["sha256"] == hashlib.sha256(model.read_bytes()).hexdigest()
