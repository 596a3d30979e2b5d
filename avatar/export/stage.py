"""Stage export: the avatar as files other tools open.

results/{dataset}/{subject}/export/
    avatar.glb           skinned glTF 2.0 (Blender, three.js): canonical mesh, vertex colours, rig, and
                         optionally the animation track of one motion (avatar.export.glb)
    mesh_canonical.ply   the canonical mesh with vertex colours (MeshLab)
    motion_frames/       mesh_frame_{t}.ply: the motion's frames posed by the avatar itself (pose-dependent
                         deformation included once a variant has one), every `ply_stride`-th frame; empty
                         without a motion or with ply_stride 0
    export.json          what was written; the GLB read back (joint count, weight sums, glTF's skinning of the
                         file vs our LBS on the same top-4 weights) and how far top-4 skinning is from our full LBS

Vertex colours come from the avatar when it has them, else they are baked from the train frames
(avatar.export.colors). A glTF skin is linear blend skinning with four influences per vertex: it cannot
carry a pose-dependent deformation; the PLY sequence is the faithful record of such an avatar.
"""

import json
import logging
from pathlib import Path

import numpy as np

from avatar.body.rig import Rig
from avatar.datasets.motions import Clip, clip_for
from avatar.reconstruction import pose_mesh
from avatar.reconstruction import Avatar, load_avatar
from avatar.export.colors import bake_vertex_colors
from avatar.export.glb import accessor_array, dense_weights, read_glb, skin_glb, top_k_weights, validate_glb, write_glb
from avatar.io.atomic import atomic_path
from avatar.io.frames import read_frames
from avatar.io.poses import variant_poses
from avatar.io.ply import write_ply

log = logging.getLogger(__name__)

SEQUENCE_DIR = "motion_frames"  # the PLY sequence's folder in export/ (a directory() output of rule export)


def train_colors(avatar: Avatar, frames_path, poses_path=None, max_frames: int = 16) -> np.ndarray:
    """Vertex colours [N,3] baked from (at most `max_frames`, evenly spread) train frames, posed by the
    avatar with the variant's poses. Test frames are never read."""
    frames = read_frames(frames_path, gt=False)
    rotations, translation = variant_poses(frames, poses_path)
    ids = np.asarray(frames.split["train"])
    ids = ids[np.unique(np.linspace(0, len(ids) - 1, min(max_frames, len(ids))).round().astype(int))]
    posed = avatar.posed(rotations[ids], translation[ids])
    colors, seen = bake_vertex_colors(posed, avatar.faces, frames.images[ids], frames.K[ids], frames.world_to_cam[ids])
    log.info("vertex colours baked from %d train frames; %.1f%% of the vertices seen, the rest filled",
             len(ids), 100.0 * seen.mean())
    return colors


def top4_rig(rig: Rig) -> Rig:
    """The rig with the GLB's weights: each vertex's four largest, renormalised."""
    return Rig(rig.joint_names, rig.parents, rig.rest_joints, dense_weights(*top_k_weights(rig.weights), rig.num_joints))


def top4_error_mm(avatar: Avatar, clip: Clip, batch: int = 8) -> dict:
    """How far the GLB's skinning (top-4 weights) is from LBS with the full weights on the clip (mm)."""
    rig, top4 = avatar.rig, top4_rig(avatar.rig)
    err = []
    for s in range(0, len(clip.rotations), batch):
        a = pose_mesh(avatar.verts, rig, clip.rotations[s : s + batch], clip.translation[s : s + batch])
        b = pose_mesh(avatar.verts, top4, clip.rotations[s : s + batch], clip.translation[s : s + batch])
        err.append(np.linalg.norm(a - b, axis=-1))
    err = np.concatenate(err) * 1000.0
    return {"max_mm": round(float(err.max()), 3), "mean_mm": round(float(err.mean()), 4)}


def glb_round_trip(path, avatar: Avatar, clip: Clip | None) -> dict:
    """The written GLB read back: its joint count, how far its weight rows are from summing to 1, and the
    largest distance (m) between glTF's skinning of the file (avatar.export.glb.skin_glb) and our LBS with the
    same top-4 weights, over every frame of the file's animation (the rest pose without one)."""
    doc, blob = read_glb(path)
    validate_glb(doc, blob, str(path))
    weights = accessor_array(doc, blob, doc["meshes"][0]["primitives"][0]["attributes"]["WEIGHTS_0"])
    top4 = top4_rig(avatar.rig)
    if clip is None:
        err = np.abs(skin_glb(doc, blob) - avatar.verts).max()
    else:
        ours = pose_mesh(avatar.verts, top4, clip.rotations, clip.translation)  # [T,N,3]
        err = max(np.abs(skin_glb(doc, blob, t) - ours[t]).max() for t in range(len(ours)))
    return {"joints": len(doc["skins"][0]["joints"]), "frames": 0 if clip is None else len(clip.rotations),
            "weight_sum_max_dev": float(np.abs(weights.astype(np.float64).sum(1) - 1).max()),
            "max_err_m": float(err)}


def export_avatar(avatar: Avatar, out_dir, colors: np.ndarray | None, clip: Clip | None, ply_stride: int = 0,
                  provenance: dict | None = None) -> dict:
    """Write avatar.glb, mesh_canonical.ply, motion_frames/mesh_frame_{t}.ply (every ply_stride-th frame of
    `clip`; 0 = none) and export.json into `out_dir`. Returns the export.json content."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_ply(out / "mesh_canonical.ply", avatar.verts, avatar.faces, vertex_colors=colors)
    anim = {} if clip is None else {"rotations": clip.rotations, "translation": clip.translation, "fps": clip.fps}
    write_glb(out / "avatar.glb", avatar.verts, avatar.faces, avatar.rig, colors=colors, **anim)
    round_trip = glb_round_trip(out / "avatar.glb", avatar, clip)
    log.info("GLB read back: %d joints, weight sums within %.1e of 1, glTF skinning vs our top-4 LBS over %d "
             "frames: max %.2e m", round_trip["joints"], round_trip["weight_sum_max_dev"], round_trip["frames"],
             round_trip["max_err_m"])
    for stale in out.glob("mesh_frame_*.ply"):  # a sequence written beside avatar.glb, the earlier layout
        stale.unlink()
    sequence = []
    with atomic_path(out / SEQUENCE_DIR) as folder:  # replaced whole: no frame of an earlier motion stays
        folder.mkdir()
        if clip is not None and ply_stride > 0:
            ids = np.arange(0, len(clip.rotations), ply_stride)
            posed = avatar.posed(clip.rotations[ids], clip.translation[ids])
            for t, v in zip(ids, posed):
                name = f"mesh_frame_{t:04d}.ply"
                write_ply(folder / name, v, avatar.faces, vertex_colors=colors)
                sequence.append(f"{SEQUENCE_DIR}/{name}")
    report = {
        "avatar": avatar.kind, "n_verts": int(len(avatar.verts)), "n_faces": int(len(avatar.faces)),
        "n_joints": avatar.rig.num_joints, "vertex_colors": colors is not None,
        "motion": None if clip is None else clip.source,
        "motion_frames": 0 if clip is None else int(len(clip.rotations)),
        "glb_round_trip": round_trip,
        "glb_vs_full_lbs": None if clip is None else top4_error_mm(avatar, clip),
        "ply_sequence": sequence,
        "note": "glTF skins are 4-influence LBS: a pose-dependent deformation is only in the PLY sequence",
        "provenance": dict(provenance or {}),
    }
    if report["glb_vs_full_lbs"]:
        log.info("GLB top-4 skinning vs full-weight LBS on %s: max %.3f mm, mean %.4f mm", clip.source,
                 report["glb_vs_full_lbs"]["max_mm"], report["glb_vs_full_lbs"]["mean_mm"])
    with atomic_path(out / "export.json") as tmp:
        tmp.write_text(json.dumps(report, indent=2))
    return report


def run_export(kind: str, files: dict, frames_path, out_dir, avatar_options: dict, export_options: dict,
               animation: dict) -> dict:
    """The export stage: load the avatar of `kind` from `files` (mesh, rig, poses), bake its colours when
    it has none, and write the export folder (see export_avatar)."""
    files = dict(files)
    poses = files.pop("poses", None)
    avatar = load_avatar(kind, **files)
    colors = avatar.colors
    if colors is None and avatar_options["color_frames"] > 0:
        colors = train_colors(avatar, frames_path, poses, avatar_options["color_frames"])
    motion = export_options["motion"]
    clip = clip_for(motion, animation, avatar.rig) if motion else None
    provenance = {"files": {k: str(v) for k, v in files.items()}, "poses": str(poses), "kind": kind}
    return export_avatar(avatar, out_dir, colors, clip, export_options["ply_stride"], provenance)
