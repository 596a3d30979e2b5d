"""The infer_labels and infer_flow stages: frames.zarr -> labels.zarr / flow.zarr.

Models come from config `models.sapiens_seg`, `models.sapiens_normal`, `models.waft` (paths to
ONNX files). An unset or missing file falls back to the classical method with one logged warning;
a file whose signature does not fit raises SignatureError (no silent fallback).

labels.zarr: masks uint8 [T,H,W] (0/255), normals float32 [T,H,W,3] (OpenCV camera frame, 0 off
the mask); attrs: provenance {"masks": {...}, "normals": {...}, "source": frames provenance,
"package_version"}, normal_loss_weight (1.0 for a measured map, classical_normals.DEFAULT_WEIGHT
for the silhouette prior).
flow.zarr: flow float32 [T,H,W,2], flow[t] = frame t-1 -> t on frame t-1's grid, flow[0] = 0;
attrs: provenance {"flow": {...}, "source", "package_version"}.
Each array's provenance names the ONNX file and its sha256, or `opencv:<method>` with parameters.
"""

import logging
import os
from pathlib import Path

import numpy as np
from tqdm import tqdm

import avatar
from avatar.io.frames import open_frames
from avatar.io.store import write_group
from avatar.labels.classical_masks import MaskParams, classical_masks
from avatar.labels.classical_normals import DEFAULT_WEIGHT, InflationParams, classical_normals
from avatar.labels.flow_cv import make_estimator
from avatar.labels.sapiens import SapiensNormals, SapiensSegmentation
from avatar.labels.waft import DEFAULT_STRIDE, WaftFlow

log = logging.getLogger(__name__)

LABEL_OPTIONS = {
    "batch_size": 1,  # frames per ONNX call
    "sapiens_input_hw": None,  # [H, W] for models with dynamic size; default 1024x768
    "masks": {},  # MaskParams overrides for the classical masks
    "normals": {},  # InflationParams overrides for the silhouette prior
    "dataset_masks": False,  # use the masks shipped with the dataset (frames.zarr `masks`) instead of inferring them
    "progress": True,
}
FLOW_OPTIONS = {
    "method": "dis",  # classical fallback: "dis" or "farneback"
    "dis_preset": "medium",
    "dis": {"finest_scale": 0},  # DisFlow overrides; full resolution: 1.9 px EPE vs 2.7 at the preset's half
    "farneback": {},  # FarnebackParams overrides
    "waft_stride": DEFAULT_STRIDE,
    "batch_size": 1,
    "progress": True,
}


def _options(defaults: dict, options: dict | None, what: str) -> dict:
    options = dict(options or {})
    unknown = sorted(set(options) - set(defaults))
    if unknown:
        raise ValueError(f"{what}: unknown options {unknown} (known: {sorted(defaults)})")
    return {**defaults, **options}


def model_path(models: dict | None, key: str, fallback: str) -> Path | None:
    """The configured ONNX path for `key`, or None (with one warning) when unset or missing."""
    value = (models or {}).get(key)
    if not value:
        log.warning("models.%s is not set: using the classical fallback (%s)", key, fallback)
        return None
    path = Path(os.path.expanduser(str(value)))
    if not path.is_file():
        log.warning("models.%s = %s does not exist: using the classical fallback (%s)", key, path, fallback)
        return None
    return path


def _batches(n: int, size: int):
    for a in range(0, n, max(1, size)):
        yield a, min(n, a + max(1, size))


def infer_labels(frames_path, out_path, models: dict | None = None, options: dict | None = None) -> Path:
    """frames.zarr -> labels.zarr (masks, normals) with provenance; see the module docstring."""
    opt = _options(LABEL_OPTIONS, options, "infer_labels")
    reader = open_frames(frames_path)
    T, H, W = reader.T, reader.H, reader.W
    hw = opt["sapiens_input_hw"]
    bar = {"unit": "frame", "disable": not opt["progress"]}

    seg_path = None if opt["dataset_masks"] else model_path(models, "sapiens_seg", "opencv:median_background+grabcut masks")
    if opt["dataset_masks"]:
        masks = reader.dataset_masks()
        mask_prov = {"method": "dataset", "source": reader.provenance.get("masks"), "reader": reader.provenance.get("source")}
        log.info("masks: the dataset's own (%s), as labels.dataset_masks asks", mask_prov["source"])
    elif seg_path is not None:
        seg = SapiensSegmentation(seg_path, input_hw=hw, batch_size=opt["batch_size"])
        masks = np.zeros((T, H, W), np.uint8)
        with tqdm(total=T, desc="sapiens masks", **bar) as pbar:
            for a, b in _batches(T, opt["batch_size"]):
                masks[a:b] = seg.masks(np.asarray(reader.images[a:b]))
                pbar.update(b - a)
        mask_prov = seg.provenance()
    else:
        masks, mask_prov = classical_masks(reader.images, MaskParams(**opt["masks"]), progress=opt["progress"])

    normal_path = model_path(models, "sapiens_normal", "opencv:silhouette_inflation prior")
    if normal_path is not None:
        net = SapiensNormals(normal_path, input_hw=hw, batch_size=opt["batch_size"])
        normals = np.zeros((T, H, W, 3), np.float32)
        with tqdm(total=T, desc="sapiens normals", **bar) as pbar:
            for a, b in _batches(T, opt["batch_size"]):
                normals[a:b] = net.normals(np.asarray(reader.images[a:b]), masks[a:b])
                pbar.update(b - a)
        normal_prov, weight = {**net.provenance(), "background": "0 where mask < 128"}, 1.0
    else:
        params = InflationParams(**opt["normals"])
        normals, normal_prov = classical_normals(masks, params, progress=opt["progress"])
        weight = DEFAULT_WEIGHT
        log.info("normals are a silhouette prior: recommended normal loss weight %.2f", weight)

    attrs = {
        "provenance": {
            "masks": mask_prov,
            "normals": normal_prov,
            "source": reader.provenance,
            "package_version": avatar.__version__,
        },
        "normal_loss_weight": weight,
    }
    return write_group(out_path, {"masks": masks, "normals": normals}, attrs)


def infer_flow(frames_path, out_path, models: dict | None = None, options: dict | None = None) -> Path:
    """frames.zarr -> flow.zarr (flow[t] = t-1 -> t on t-1's grid, flow[0] = 0) with provenance."""
    opt = _options(FLOW_OPTIONS, options, "infer_flow")
    reader = open_frames(frames_path)
    T, H, W = reader.T, reader.H, reader.W
    flow = np.zeros((T, H, W, 2), np.float32)
    bar = {"unit": "pair", "disable": not opt["progress"]}

    waft_path = model_path(models, "waft", f"opencv:{opt['method']}")
    if waft_path is not None:
        net = WaftFlow(waft_path, stride=opt["waft_stride"], batch_size=opt["batch_size"])
        prov = net.provenance()
        with tqdm(total=max(0, T - 1), desc="waft flow", **bar) as pbar:
            for a, b in _batches(T - 1, opt["batch_size"]):  # pairs (t, t+1) for t in [a, b)
                frames = np.asarray(reader.images[a : b + 1])
                flow[a + 1 : b + 1] = net.flow(frames[:-1], frames[1:])
                pbar.update(b - a)
    else:
        if opt["method"] == "dis":
            est = make_estimator("dis", preset=opt["dis_preset"], **opt["dis"])
        else:
            est = make_estimator(opt["method"], **opt["farneback"])
        prov = est.provenance()
        prev = reader.image(0) if T else None
        for t in tqdm(range(1, T), desc=f"{opt['method']} flow", **bar):
            cur = reader.image(t)
            flow[t] = est(prev, cur)
            prev = cur
    if not np.isfinite(flow).all():
        raise FloatingPointError(f"infer_flow: the estimator ({prov['method']}) produced non-finite flow")
    attrs = {"provenance": {"flow": prov, "source": reader.provenance, "package_version": avatar.__version__}}
    return write_group(out_path, {"flow": flow}, attrs)
