"""Stage evaluate_geometry: pose a variant's mesh on every evaluation frame and measure it against gt.

Every variant goes through avatar.reconstruction (load_variant -> Variant.posed), driven by its own
poses: the poses.zarr refine_test_poses wrote for it (train rows: the variant's train poses; test
rows: refined at test time against the test frames' labels), so all variants are measured alike.
Pose errors against gt: rot_err_deg (mean geodesic angle over all joints), rot_err_major_deg (over
the major joints, avatar.body.template.major_joints: root, spine, neck, head, limbs; fingers and
face would otherwise dominate) and trans_err_cm (root translation). The ground-truth mesh of frame t is
frames.gt.mesh(t) (its size may change per frame, e.g. SynWild's scans), read from frames.zarr one frame
at a time (GroundTruth.meshes), so dense scans are never all in memory; without true poses
(gt.rotations / gt.translation absent) the pose-error columns are NaN.
"""

import logging

import numpy as np
import pandas as pd

from avatar.body.template import major_joints
from avatar.device import get_device
from avatar.eval.geometry import METRIC_COLUMNS as GEOMETRY_COLUMNS
from avatar.eval.geometry import evaluate_sequence
from avatar.eval.pose import rotation_errors_deg, translation_errors_cm
from avatar.io.atomic import atomic_path
from avatar.io.frames import read_frames
from avatar.io.poses import variant_poses
from avatar.reconstruction import load_variant, pose_frames

log = logging.getLogger(__name__)

POSE_COLUMNS = ["rot_err_deg", "trans_err_cm", "rot_err_major_deg"]


def evaluation_frames(split: dict, stride: int, train_stride: int = 1) -> dict[str, list[int]]:
    """Frame ids per split, every `stride`-th frame; of the train split every `train_stride`-th of those."""
    return {name: list(ids)[::stride][:: train_stride if name == "train" else 1]
            for name, ids in split.items() if len(ids)}


def evaluate_geometry(frames_path, kind: str, variant_paths: dict, variant: str, out_csv, options: dict,
                      poses_path=None) -> pd.DataFrame:
    """Write one row per evaluated frame (with its split) to `out_csv`.

    kind and variant_paths: as avatar.reconstruction.load_variant takes them; poses_path: the
    variant's poses.zarr (None: the input poses).
    """
    frames = read_frames(frames_path, gt=True)
    model = load_variant(kind, variant_paths, name=variant, device=get_device())
    if frames.rotations.shape[1] != model.rig.num_joints:
        raise ValueError(
            f"{frames_path}: poses have {frames.rotations.shape[1]} joints but variant {variant}'s rig "
            f"{variant_paths['rig']} has {model.rig.num_joints}"
        )
    faces = model.faces.cpu().numpy()
    columns = ["variant", "split", "frame", *GEOMETRY_COLUMNS, *POSE_COLUMNS]
    if frames.gt is None:
        log.warning("%s has no ground truth: geometry metrics are left empty", frames_path)
        table = pd.DataFrame(columns=columns)
    else:
        rotations, translation = variant_poses(frames, poses_path)
        gt = frames.gt
        major = major_joints(model.rig)
        if gt.rotations is None or gt.translation is None:
            log.warning("%s: ground truth has no true poses: the pose-error columns are NaN", frames_path)
        parts = []
        for split, ids in evaluation_frames(frames.split, options["frame_stride"], options.get("train_stride", 1)).items():
            posed = pose_frames(model, rotations[ids], translation[ids])
            df = evaluate_sequence(
                posed, faces, gt.meshes(ids), ids,
                n_samples=options["n_samples"], seed=options["seed"],
                align=options["icp"], ne_res=options["ne_resolution"], progress=f"{variant}/{split}",
            )
            df.insert(0, "split", split)
            df[POSE_COLUMNS] = np.nan
            if gt.rotations is not None:
                df["rot_err_deg"] = rotation_errors_deg(rotations[ids], gt.rotations[ids])
                if major.any():
                    df["rot_err_major_deg"] = rotation_errors_deg(rotations[ids], gt.rotations[ids], major)
            if gt.translation is not None:
                df["trans_err_cm"] = translation_errors_cm(translation[ids], gt.translation[ids])
            parts.append(df)
            log.info("%s/%s: %d frames, %s", variant, split, len(ids),
                     ", ".join(f"{c}={df[c].mean():.4g}" for c in GEOMETRY_COLUMNS + POSE_COLUMNS))
        table = pd.concat(parts, ignore_index=True)
        table.insert(0, "variant", variant)
        table = table[columns]
    with atomic_path(out_csv) as tmp:
        table.to_csv(tmp, index=False)
    return table
