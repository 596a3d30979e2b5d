"""The infer_labels and infer_flow stages: frames.zarr -> labels.zarr / flow.zarr.

Models come from config `models.sapiens_seg`, `models.sapiens_normal`, `models.waft` (paths to
ONNX files). An empty key falls back to the classical method with one logged warning (for masks,
guided by the template posed with the frames' poses when a template is given); a path that is set
but does not exist raises FileNotFoundError, and a file whose signature does not fit raises
SignatureError (no silent fallback). Given the template rig, both stages first check the poses'
joint count and order against it (avatar.body.rig.check_pose_joints), before any expensive work.
Masks and normals are checked before they are written (avatar.labels.checks). The classical masks'
models (background, colours, the template's scale) learn from the train split only, so no test image
shapes another frame's labels; each frame is still segmented from its own image.

labels.zarr: masks uint8 [T,H,W] (0/255), normals float32 [T,H,W,3] (OpenCV camera frame, 0 off
the mask); attrs: provenance {"masks": {...}, "normals": {...}, "mask_check": {...} (implausible
frames), "source": frames provenance, "package_version"}, normal_loss_weight (1.0 for a measured
map, classical_normals.DEFAULT_WEIGHT for the silhouette prior).
flow.zarr: flow float32 [T,H,W,2], flow[t] = frame t-1 -> t on frame t-1's grid, flow[0] = 0;
attrs: provenance {"flow": {...}, "source", "package_version"}.
Each array's provenance names the ONNX file and its sha256, or `opencv:<method>` with parameters.
"""

import dataclasses
import logging
import os
from pathlib import Path

import numpy as np
from tqdm import tqdm

import avatar
from avatar.body.rig import check_pose_joints, read_rig
from avatar.io.frames import open_frames
from avatar.io.ply import read_ply
from avatar.io.store import write_group
from avatar.labels.checks import check_masks, check_normals
from avatar.labels.classical_masks import MaskParams, classical_masks
from avatar.labels.classical_normals import DEFAULT_WEIGHT, InflationParams, classical_normals
from avatar.labels.flow_cv import FarnebackParams, make_estimator
from avatar.labels.pose_guided_masks import GuideParams, template_masks
from avatar.labels.sapiens import SapiensNormals, SapiensSegmentation
from avatar.labels.waft import DEFAULT_STRIDE, WaftFlow

log = logging.getLogger(__name__)

LABEL_OPTIONS = {
    "batch_size": 1,  # frames per ONNX call
    "sapiens_input_hw": None,  # [H, W] for models with dynamic size; default 1024x768
    "masks": {},  # MaskParams overrides for the classical masks
    "normals": {},  # InflationParams overrides for the silhouette prior
    "dataset_masks": False,  # use the masks shipped with the dataset (frames.zarr `masks`) instead of inferring them
    "pose_guided": {},  # GuideParams overrides for the pose-guided classical masks
    "seed": 0,  # OpenCV's random state (GrabCut) for the classical masks
    "progress": True,
}
FLOW_OPTIONS = {
    "method": "dis",  # classical fallback: "dis" or "farneback"
    "dis_preset": "medium",
    "dis": {"finest_scale": 0},  # DisFlow overrides; refined up to full resolution (the preset stops at half)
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


def _params(cls, overrides: dict, what: str):
    """A parameter dataclass from config overrides; unknown keys are a ValueError naming them."""
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise ValueError(f"{what}: unknown parameters {unknown} (known: {sorted(known)})")
    return cls(**overrides)


def model_path(models: dict | None, key: str, fallback: str) -> Path | None:
    """The configured ONNX path for `key`; None (with one warning) when the key is empty.

    A path that is set is an intent: a missing file is a FileNotFoundError, never a fallback."""
    value = (models or {}).get(key)
    if not value:
        log.warning("models.%s is not set: using the classical fallback (%s)", key, fallback)
        return None
    path = Path(os.path.expanduser(str(value)))
    if not path.is_file():
        raise FileNotFoundError(f"models.{key} = {path} does not exist (leave the key empty to use {fallback})")
    return path


def _check_rig(reader, rig_path) -> None:
    """The poses' joint count and order against the template rig (when one is given)."""
    if rig_path is not None:
        check_pose_joints(reader.J, reader.provenance.get("joint_names"), read_rig(rig_path),
                          f"{reader.path} (poses)", str(rig_path))


def _batches(n: int, size: int):
    for a in range(0, n, max(1, size)):
        yield a, min(n, a + max(1, size))


def infer_labels(frames_path, out_path, models: dict | None = None, options: dict | None = None,
                 template: dict | None = None, rig_path=None) -> Path:
    """frames.zarr -> labels.zarr (masks, normals) with provenance; see the module docstring.

    template: {"mesh": mesh.ply, "rig": rig.zarr}; without a segmentation model, the classical masks are
    guided by it, posed with the frames' poses (unless options pose_guided.enabled is false).
    rig_path: the template rig.zarr the poses must match (checked first), or None."""
    opt = _options(LABEL_OPTIONS, options, "infer_labels")
    reader = open_frames(frames_path)
    _check_rig(reader, rig_path)
    T, H, W = reader.T, reader.H, reader.W
    hw = opt["sapiens_input_hw"]
    bar = {"unit": "frame", "disable": not opt["progress"]}
    seg_path = None if opt["dataset_masks"] else model_path(models, "sapiens_seg", "classical OpenCV masks")
    normal_path = model_path(models, "sapiens_normal", "opencv:silhouette_inflation prior")

    if opt["dataset_masks"]:
        masks = reader.dataset_masks()
        mask_prov = {"method": "dataset", "source": reader.provenance.get("masks"), "reader": reader.provenance.get("source")}
        mask_method = f"the dataset's own masks ({mask_prov['source']})"
        log.info("masks: the dataset's own (%s), as labels.dataset_masks asks", mask_prov["source"])
    elif seg_path is not None:
        seg = SapiensSegmentation(seg_path, input_hw=hw, batch_size=opt["batch_size"])
        masks = np.zeros((T, H, W), np.uint8)
        with tqdm(total=T, desc="sapiens masks", **bar) as pbar:
            for a, b in _batches(T, opt["batch_size"]):
                masks[a:b] = seg.masks(np.asarray(reader.images[a:b]))
                pbar.update(b - a)
        mask_prov = seg.provenance()
        mask_method = f"the segmentation model {seg_path}"
    else:
        params = _params(MaskParams, opt["masks"], "labels.masks")
        guide = GuideParams.from_dict(opt["pose_guided"])
        train = learning_frames(reader)
        if template is not None and guide.enabled:
            masks, mask_prov = template_guided_masks(reader, template, params, guide, opt["progress"], train, opt["seed"])
            mask_method = "the pose-guided classical fallback (opencv:template trimap+grabcut)"
        else:
            masks, mask_prov = classical_masks(reader.images, params, progress=opt["progress"], seed=opt["seed"], frames=train)
            mask_method = "the classical fallback (opencv:median_background+grabcut)"
        mask_prov["model_frames"] = "all" if train is None else f"train split ({len(train)} of {T} frames)"
    mask_check = check_masks(masks, mask_method)

    if normal_path is not None:
        net = SapiensNormals(normal_path, input_hw=hw, batch_size=opt["batch_size"])
        normals = np.zeros((T, H, W, 3), np.float32)
        with tqdm(total=T, desc="sapiens normals", **bar) as pbar:
            for a, b in _batches(T, opt["batch_size"]):
                normals[a:b] = net.normals(np.asarray(reader.images[a:b]), masks[a:b])
                pbar.update(b - a)
        normal_prov, weight = {**net.provenance(), "background": "0 where mask < 128"}, 1.0
        normal_method = f"the normal model {normal_path}"
    else:
        params = _params(InflationParams, opt["normals"], "labels.normals")
        normals, normal_prov = classical_normals(masks, params, progress=opt["progress"])
        weight = DEFAULT_WEIGHT
        normal_method = "the classical fallback (opencv:silhouette_inflation)"
        log.info("normals are a silhouette prior: recommended normal loss weight %.2f", weight)
    check_normals(normals, masks, normal_method)

    attrs = {
        "provenance": {
            "masks": mask_prov,
            "normals": normal_prov,
            "mask_check": mask_check,
            "source": reader.provenance,
            "package_version": avatar.__version__,
        },
        "normal_loss_weight": weight,
    }
    return write_group(out_path, {"masks": masks, "normals": normals}, attrs)


def learning_frames(reader) -> list[int] | None:
    """The frames the classical label models (background, colours, template scale) learn from: the train
    split, so that no test image shapes another frame's labels; None (all) without a split."""
    split = reader.split or {}
    return sorted(int(t) for t in split["train"]) if split.get("train") else None


def template_guided_masks(reader, template: dict, params: MaskParams, guide: GuideParams, progress: bool,
                          model_frames=None, seed: int = 0):
    """Pose-guided masks of the frames with the template (mesh.ply, rig.zarr) posed by the frames' poses;
    model_frames: the frames its models learn from (learning_frames); seed: GrabCut's (labels.seed)."""
    verts, faces = read_ply(template["mesh"])
    rig = read_rig(template["rig"])
    if rig.num_joints != reader.J:
        raise ValueError(f"{reader.path}: poses have {reader.J} joints but {template['rig']} has {rig.num_joints}")
    return template_masks(reader.images, verts, faces, rig, reader.rotations, reader.translation, reader.K,
                          reader.world_to_cam, params, guide, progress, model_frames, seed)


def infer_flow(frames_path, out_path, models: dict | None = None, options: dict | None = None,
               rig_path=None) -> Path:
    """frames.zarr -> flow.zarr (flow[t] = t-1 -> t on t-1's grid, flow[0] = 0) with provenance.

    rig_path: the template rig.zarr the poses must match (checked first), or None."""
    opt = _options(FLOW_OPTIONS, options, "infer_flow")
    reader = open_frames(frames_path)
    _check_rig(reader, rig_path)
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
            params = _params(FarnebackParams, opt["farneback"], "flow.farneback")
            est = make_estimator(opt["method"], **dataclasses.asdict(params))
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
