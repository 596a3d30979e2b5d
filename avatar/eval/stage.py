"""Stage evaluate_geometry: pose a variant's mesh on every evaluation frame and measure it against gt."""

import logging

import numpy as np
import pandas as pd
import torch

from avatar.body.lbs import lbs
from avatar.body.rig import read_rig
from avatar.device import get_device
from avatar.eval.geometry import METRIC_COLUMNS as GEOMETRY_COLUMNS
from avatar.eval.geometry import evaluate_sequence
from avatar.eval.pose import rotation_errors_deg, translation_errors_cm
from avatar.io.atomic import atomic_path
from avatar.io.frames import read_frames
from avatar.io.ply import read_ply
from avatar.io.store import read_array

log = logging.getLogger(__name__)

POSE_COLUMNS = ["rot_err_deg", "trans_err_cm"]


def evaluation_frames(split: dict, stride: int) -> dict[str, list[int]]:
    """Frame ids per split, every `stride`-th frame."""
    return {name: list(ids)[::stride] for name, ids in split.items() if len(ids)}


def pose_mesh(verts, rig, rotations, translation, batch: int = 8):
    """LBS-pose canonical `verts` [N,3] with `rig` for every frame: rotations [T,J,3],
    translation [T,3] -> [T,N,3] float32 numpy."""
    device = get_device()
    v = torch.as_tensor(verts, dtype=torch.float32, device=device)
    w = torch.as_tensor(rig.weights, dtype=torch.float32, device=device)
    joints = torch.as_tensor(rig.rest_joints, dtype=torch.float32, device=device)
    parents = torch.as_tensor(rig.parents, device=device)
    out = []
    with torch.no_grad():
        for start in range(0, len(rotations), batch):
            rot = torch.as_tensor(rotations[start : start + batch], dtype=torch.float32, device=device)
            tr = torch.as_tensor(translation[start : start + batch], dtype=torch.float32, device=device)
            out.append(lbs(v, w, rot, tr, joints, parents).cpu().numpy())
    return np.concatenate(out, 0)


def variant_poses(frames, poses_path=None) -> tuple[np.ndarray, np.ndarray]:
    """The poses a variant is driven by: the input poses, or refined ones from poses.zarr.

    Returns rotations [T,J,3] and translation [T,3].
    """
    if poses_path is None:
        return frames.rotations, frames.translation
    rot, trans = read_array(poses_path, "rotations"), read_array(poses_path, "translation")
    if rot.shape != frames.rotations.shape or trans.shape != frames.translation.shape:
        raise ValueError(
            f"{poses_path}: rotations {list(rot.shape)} / translation {list(trans.shape)} do not match "
            f"the frames' {list(frames.rotations.shape)} / {list(frames.translation.shape)}"
        )
    return rot, trans


def evaluate_geometry(
    frames_path, mesh_path, rig_path, variant: str, out_csv, options: dict, poses_path=None
) -> pd.DataFrame:
    """Write one row per evaluated frame (with its split) to `out_csv`."""
    frames = read_frames(frames_path, gt=True)
    verts, faces = read_ply(mesh_path)
    rig = read_rig(rig_path)
    if len(rig.weights) != len(verts):
        raise ValueError(f"{rig_path}: weights cover {len(rig.weights)} vertices but {mesh_path} has {len(verts)}")
    if frames.rotations.shape[1] != len(rig.joint_names):
        raise ValueError(
            f"{frames_path}: poses have {frames.rotations.shape[1]} joints but {rig_path} has {len(rig.joint_names)}"
        )
    columns = ["variant", "split", "frame", *GEOMETRY_COLUMNS, *POSE_COLUMNS]
    if frames.gt is None:
        log.warning("%s has no ground truth: geometry metrics are left empty", frames_path)
        table = pd.DataFrame(columns=columns)
    else:
        rotations, translation = variant_poses(frames, poses_path)
        parts = []
        for split, ids in evaluation_frames(frames.split, options["frame_stride"]).items():
            posed = pose_mesh(verts, rig, rotations[ids], translation[ids])
            df = evaluate_sequence(
                posed, faces, frames.gt.verts[ids], frames.gt.faces, ids,
                n_samples=options["n_samples"], seed=options["seed"],
                align=options["icp"], ne_res=options["ne_resolution"], progress=f"{variant}/{split}",
            )
            df.insert(0, "split", split)
            df["rot_err_deg"] = rotation_errors_deg(rotations[ids], frames.gt.rotations[ids])
            df["trans_err_cm"] = translation_errors_cm(translation[ids], frames.gt.translation[ids])
            parts.append(df)
            log.info("%s/%s: %d frames, %s", variant, split, len(ids),
                     ", ".join(f"{c}={df[c].mean():.4g}" for c in GEOMETRY_COLUMNS + POSE_COLUMNS))
        table = pd.concat(parts, ignore_index=True)
        table.insert(0, "variant", variant)
        table = table[columns]
    with atomic_path(out_csv) as tmp:
        table.to_csv(tmp, index=False)
    return table
