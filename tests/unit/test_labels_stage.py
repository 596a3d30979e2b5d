"""infer_labels / infer_flow on a small synthetic frames.zarr: fallbacks, ONNX models, provenance."""

import hashlib
import logging
import warnings

import cv2
import numpy as np
import pytest
import torch

from avatar.io.frames import Frames, default_split, write_frames
from avatar.io.store import read_group
from avatar.labels.classical_normals import DEFAULT_WEIGHT
from avatar.labels.onnx_model import SignatureError
from avatar.labels.stage import infer_flow, infer_labels
from tests.helpers.onnx_models import ColourSeg, CopyFlow, FrontalNormals, export

T, H, W = 8, 96, 112
VEL = np.float32([3.0, 1.0])  # the blob's rigid motion, px per frame


def _texture(h, w, seed, sigma):
    rng = np.random.default_rng(seed)
    t = cv2.GaussianBlur(rng.random((h, w, 3)).astype(np.float32), (0, 0), sigma)
    return (255 * (t - t.min()) / (t.max() - t.min())).astype(np.uint8)


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """A textured static background and a rigidly moving textured ellipse; written as frames.zarr. Every frame
    is a train frame: the label models learn from the train split, and 8 frames are few enough already."""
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
                    split=default_split(T, 1.0), provenance={"source": "test blob"})  # fmt: skip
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
    with pytest.raises(ValueError, match=r"labels\.masks: unknown parameters \['treshold'\]"):
        infer_labels(path, tmp_path / "labels.zarr", {}, {"masks": {"treshold": 3.0}})


@pytest.mark.parametrize("method", ["dis", "farneback"])
def test_infer_flow_classical(scene, tmp_path, method, caplog):
    path, _, truth = scene
    with caplog.at_level(logging.WARNING, logger="avatar.labels.stage"):
        out = infer_flow(path, tmp_path / "flow.zarr", {"waft": ""}, {"method": method, "progress": False})
    assert sum("is not set" in r.message for r in caplog.records) == 1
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


# ---------------------------------------------------------------- checks before writing (issue 8)


class NanNormals(torch.nn.Module):
    """A normal model gone wrong: NaN everywhere."""

    def forward(self, x):
        return x[:, :, ::2, ::2] * float("nan")


class AllForeground(torch.nn.Module):
    """A segmentation model that calls every pixel a body part."""

    def forward(self, x):
        r = torch.nn.functional.avg_pool2d(x[:, :1], 2)
        return torch.cat([r * 0 - 10.0, r * 0 + 10.0] + [r * 0 - 10.0] * 26, 1)


def _scene_with(tmp_path, scene, images, name="frames.zarr", joint_names=None):
    """The scene's frames.zarr with other images (and optionally joint_names in its provenance)."""
    from avatar.io.frames import read_frames

    frames = read_frames(scene[0], gt=False)
    frames.images = images
    if joint_names is not None:
        frames.provenance = {**frames.provenance, "joint_names": joint_names}
    return write_frames(tmp_path / name, frames)


def test_nan_normals_are_not_written(scene, tmp_path):
    path, _, _ = scene
    img = torch.zeros(1, 3, 1024, 768)
    nan = export(NanNormals(), (img,), tmp_path / "nan_normal.onnx", ["input"], ["output"])
    with pytest.raises(ValueError, match=r"normals from the normal model .*nan_normal\.onnx have \d+ non-finite "
                                         r"pixels in frames \[0, 1, 2, 3, 4, 5, 6, 7\] \(8 frames\)"):
        infer_labels(path, tmp_path / "labels.zarr", {"sapiens_normal": str(nan)}, {"progress": False})
    assert not (tmp_path / "labels.zarr").exists() and not list(tmp_path.glob(".tmp-*"))


def test_no_person_and_all_foreground_masks_are_errors(scene, tmp_path):
    path, images, _ = scene
    empty = _scene_with(tmp_path, scene, np.repeat(_texture(H, W, 0, 3.0)[None], T, 0), "empty.zarr")
    with pytest.raises(ValueError, match=r"masks from the classical fallback .* show no person in any of the 8 "
                                         r"frames: empty \(under 0\.1% of the frame\) in frames \[0, .*\] \(8 frames\)"):
        infer_labels(empty, tmp_path / "labels.zarr", {}, {"progress": False})
    with pytest.raises(ValueError, match=r"cover more than 95% of the frame in frames .* \(8 frames\)"):
        infer_labels(path, tmp_path / "labels.zarr", {}, {"progress": False, "masks": {"threshold": -1.0}})
    seg = export(AllForeground(), (torch.zeros(1, 3, 1024, 768),), tmp_path / "everything.onnx", ["input"], ["output"])
    with pytest.raises(ValueError, match=r"masks from the segmentation model .*everything\.onnx show no person"):
        infer_labels(path, tmp_path / "labels.zarr", {"sapiens_seg": str(seg)}, {"progress": False})
    assert not (tmp_path / "labels.zarr").exists()


def test_a_frame_without_the_person_is_warned_and_recorded(scene, tmp_path, caplog):
    path, images, _ = scene
    images = images.copy()
    images[3] = _texture(H, W, 0, 3.0)  # the background alone: the person left the frame
    frames = _scene_with(tmp_path, scene, images)
    with caplog.at_level(logging.WARNING, logger="avatar.labels.checks"):
        out = infer_labels(frames, tmp_path / "labels.zarr", {}, {"progress": False})
    warned = [r.getMessage() for r in caplog.records if r.name == "avatar.labels.checks"]
    assert len(warned) == 1 and "empty (under 0.1% of the frame) in frames [3] (1 frame)" in warned[0]
    arrays, attrs = read_group(out)
    share = (arrays["masks"] > 127).mean((1, 2))
    assert share[3] < 0.001 and (np.delete(share, 3) > 0.05).all()  # a few speckles where no one is
    assert attrs["provenance"]["mask_check"]["implausible_frames"] == [3]
    assert attrs["provenance"]["mask_check"]["empty_frames"] == [3]


def test_configured_model_that_is_missing_is_an_error(scene, tmp_path):
    path, _, _ = scene
    for key, run, out in (("sapiens_seg", infer_labels, "labels.zarr"), ("sapiens_normal", infer_labels, "labels.zarr"),
                          ("waft", infer_flow, "flow.zarr")):
        with pytest.raises(FileNotFoundError, match=rf"models\.{key} = .*missing\.onnx does not exist"):
            run(path, tmp_path / out, {key: str(tmp_path / "missing.onnx")}, {"progress": False})
        assert not (tmp_path / out).exists()


def test_segmentation_with_a_dynamic_class_dimension_is_checked(scene, tmp_path):
    path, _, _ = scene
    img = torch.zeros(1, 3, 1024, 768)
    model = tmp_path / "seg24.onnx"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(ColourSeg(24).eval(), (img,), str(model), input_names=["input"], output_names=["output"],
                          dynamic_axes={"input": {0: "b"}, "output": {0: "b", 1: "classes"}}, dynamo=False,
                          opset_version=17)
    with pytest.raises(SignatureError, match=r"seg24\.onnx returned 24 classes, expected Sapiens' 28"):
        infer_labels(path, tmp_path / "labels.zarr", {"sapiens_seg": str(model)}, {"progress": False})
    assert not (tmp_path / "labels.zarr").exists()


def test_classical_masks_are_deterministic_in_one_process(scene):
    """GrabCut draws from OpenCV's global random state; the masks seed it, so a second call in the
    same process (after anything else drew from it) gives the same masks, and the seed matters."""
    from avatar.labels.classical_masks import classical_masks

    _, images, _ = scene
    first, prov = classical_masks(images, progress=False)
    cv2.randu(np.zeros(100, np.float32), 0, 1)  # someone else draws from the global state
    again, _ = classical_masks(images, progress=False)
    np.testing.assert_array_equal(first, again)
    other, _ = classical_masks(images, progress=False, seed=7)
    assert (other != first).any()
    assert prov["seed"] == 0


def test_joints_are_checked_against_the_rig_before_any_work(scene, tmp_path, monkeypatch):
    from avatar.body.rig import Rig, RigError, write_rig
    from avatar.labels import stage

    def rig(names):
        J = len(names)
        return write_rig(tmp_path / f"rig{J}{names[0]}.zarr", Rig(names, np.arange(J) - 1, np.zeros((J, 3), np.float32),
                                                                 np.full((4, J), 1.0 / J, np.float32)))

    monkeypatch.setattr(stage, "classical_masks", None)  # nothing expensive may start
    path, images, _ = scene
    with pytest.raises(RigError, match=r"poses have 2 joints but the template rig .*rig3a\.zarr has 3"):
        infer_labels(path, tmp_path / "labels.zarr", {}, {"progress": False}, rig_path=rig(["a", "b", "c"]))
    reversed_ = _scene_with(tmp_path, scene, images, joint_names=["b", "a"])
    with pytest.raises(RigError, match=r"joint_names are not in the order of the template rig .*: 2 of 2 positions "
                                       r"differ, the first at 0 \('b' where the rig has 'a'\)"):
        infer_flow(reversed_, tmp_path / "flow.zarr", {}, {"progress": False}, rig_path=rig(["a", "b"]))
    assert not (tmp_path / "labels.zarr").exists() and not (tmp_path / "flow.zarr").exists()


class NanFlow(torch.nn.Module):
    """A flow model gone wrong: NaN flow."""

    def forward(self, a, b):
        return (a[:, :2] + b[:, :2]) * float("nan")


def test_not_an_onnx_file_and_nan_flow_are_errors(scene, tmp_path):
    path, _, _ = scene
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(np.random.default_rng(0).bytes(2000))
    with pytest.raises(SignatureError, match=r"junk\.onnx is not a loadable ONNX model"):
        infer_labels(path, tmp_path / "labels.zarr", {"sapiens_seg": str(junk)}, {"progress": False})
    nan = export(NanFlow(), (torch.zeros(1, 3, 112, 112),) * 2, tmp_path / "nan_flow.onnx", ["image1", "image2"],
                 ["flow"], dynamic="all")
    with pytest.raises(FloatingPointError, match=r"infer_flow: the estimator \(waft\) produced non-finite"):
        infer_flow(path, tmp_path / "flow.zarr", {"waft": str(nan)}, {"progress": False})
    assert not (tmp_path / "labels.zarr").exists() and not (tmp_path / "flow.zarr").exists()
