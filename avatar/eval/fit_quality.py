"""The canonical fit against ground truth: shape before/after and pose errors on the fitted frames.

fit_canonical never reads ground truth (held out); this evaluation does, for subjects that have it.
Shape: Chamfer (mm, unaligned: both meshes are in the canonical rest frame) of the template and of
the fitted coarse mesh against gt/canonical_verts and gt/canonical_faces. Poses: on the frames fit_canonical fitted
(poses.zarr attrs `fitted_frames`), the input poses ("before") and the fitted ones ("after")
against gt, over all joints, the major joints (avatar.body.template.major_joints) and the root.
Each part needs its ground truth (gt/canonical_* for the shape, gt/rotations and gt/translation for the
poses) and is left out of the report without it.
"""

import json
import logging
from pathlib import Path

import numpy as np

from avatar.body.rig import read_rig
from avatar.body.template import major_joints
from avatar.eval.geometry import geometry_metrics
from avatar.eval.pose import rotation_error_deg, translation_error_cm
from avatar.io.atomic import atomic_path
from avatar.io.frames import read_frames
from avatar.io.ply import read_ply
from avatar.io.store import read_group

log = logging.getLogger(__name__)


def fit_quality(frames_path, template_path, mesh_path, rig_path, poses_path, out_json) -> dict:
    """Write the fit's before/after errors to `out_json` (an empty dict without ground truth)."""
    frames = read_frames(frames_path, gt=True)
    report: dict = {}
    gt = frames.gt
    if gt is None:
        log.warning("%s has no ground truth: the fit-quality report is empty", frames_path)
    if gt is not None and gt.canonical_verts is not None:
        kw = dict(n_samples=10000, seed=0, align=False, ne_res=128)
        before = geometry_metrics(*read_ply(template_path), gt.canonical_verts, gt.canonical_faces, **kw)
        after = geometry_metrics(*read_ply(mesh_path), gt.canonical_verts, gt.canonical_faces, **kw)
        report.update({"chamfer_template_mm": before["chamfer_mm"], "chamfer_fitted_mm": after["chamfer_mm"],
                       "normal_error_template": before["normal_error"], "normal_error_fitted": after["normal_error"]})
    if gt is not None and gt.rotations is not None and gt.translation is not None:
        poses, attrs = read_group(poses_path)
        fitted = np.asarray(attrs.get("fitted_frames", frames.split["train"]), dtype=np.int64)
        rig = read_rig(rig_path)
        selections = {"": None, "_major": major_joints(rig), "_root": np.asarray(rig.parents) < 0}
        report["fitted_frames"] = int(len(fitted))
        true_rot = gt.rotations[fitted]
        for suffix, joints in selections.items():
            report[f"rot_err_deg{suffix}_before"] = rotation_error_deg(frames.rotations[fitted], true_rot, joints)
            report[f"rot_err_deg{suffix}_after"] = rotation_error_deg(poses["rotations"][fitted], true_rot, joints)
        report["trans_err_cm_before"] = translation_error_cm(frames.translation[fitted], gt.translation[fitted])
        report["trans_err_cm_after"] = translation_error_cm(poses["translation"][fitted], gt.translation[fitted])
    if gt is not None:
        log.info("fit quality: %s", json.dumps(report))
    with atomic_path(out_json) as tmp:
        Path(tmp).write_text(json.dumps(report, indent=2))
    return report
