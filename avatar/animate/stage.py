"""Stage animate: drive an avatar with a motion and write an RGB video and a normal-map video.

RGB is the avatar's Gaussians when it has them (`ours`: njf_fine's mesh with the trained Gaussians),
else its vertex colours (baked from the train frames for the LBS avatars), normals are the posed mesh's camera-frame normals as colours
((x, -y, -z) / 2 + 1/2: facing the camera is blue). Poses further from rest than any train pose (per
joint, plus a margin) still render; the log names those frames and joints.
"""

import json
import logging
import time

import numpy as np
import torch
from tqdm import tqdm

from avatar.animate.camera import motion_cameras
from avatar.animate.pose_range import out_of_range_frames
from avatar.animate.render import render_views
from avatar.datasets.motions import Clip, clip_for
from avatar.device import get_device
from avatar.reconstruction import Avatar, load_avatar
from avatar.io.atomic import atomic_path
from avatar.io.frames import open_frames
from avatar.io.poses import variant_poses
from avatar.io.video import VideoWriter

log = logging.getLogger(__name__)


def frame_ranges(frames) -> str:
    """Compact frame list: [1, 2, 3, 7] -> "1-3, 7"."""
    frames = sorted(int(f) for f in frames)
    parts, start = [], None
    for a, b in zip(frames, frames[1:] + [None]):
        start = a if start is None else start
        if b != a + 1:
            parts.append(f"{start}" if start == a else f"{start}-{a}")
            start = None
    return ", ".join(parts)


POSED_CACHE_BYTES = 512 * 2**20  # posed vertices of a whole clip kept between the two passes up to this size


def motion_bounds(avatar: Avatar, clip: Clip, batch: int) -> tuple[np.ndarray, np.ndarray, list | None]:
    """Corners [3], [3] of the box holding every posed vertex of the clip, and the posed batches
    ([B,N,3] each, `batch` frames) when the whole clip fits POSED_CACHE_BYTES (else None: pose again)."""
    keep = len(clip.rotations) * len(avatar.verts) * 3 * 4 <= POSED_CACHE_BYTES
    lo, hi, posed = np.full(3, np.inf), np.full(3, -np.inf), []
    for s in range(0, len(clip.rotations), batch):
        v = avatar.posed(clip.rotations[s : s + batch], clip.translation[s : s + batch])
        lo, hi = np.minimum(lo, v.reshape(-1, 3).min(0)), np.maximum(hi, v.reshape(-1, 3).max(0))
        if keep:
            posed.append(v)
    return lo, hi, posed if keep else None


def animate(
    avatar: Avatar,
    clip: Clip,
    out_rgb,
    out_normals,
    out_json,
    options: dict,
    train_rotations: np.ndarray | None = None,  # [T',J,3] poses the avatar was trained on
) -> dict:
    """Render `clip` on `avatar` into the two MP4s and a JSON summary; returns the summary.

    options: height, width, camera ("fixed"/"orbit"), fov_deg, elevation_deg, orbit_turns, background
    ([3] in [0,1]), antialias, batch_frames, range_margin_deg.
    """
    H, W = int(options["height"]), int(options["width"])
    T, batch = len(clip.rotations), int(options["batch_frames"])
    if clip.rotations.shape[1] != avatar.rig.num_joints:
        raise ValueError(f"motion {clip.source}: {clip.rotations.shape[1]} joints but the avatar's rig has "
                         f"{avatar.rig.num_joints}")
    outside = {}
    if train_rotations is not None:
        outside = out_of_range_frames(clip.rotations, train_rotations, avatar.rig.joint_names,
                                      options["range_margin_deg"])
        if outside:
            joints = sorted({j for names in outside.values() for j in names})
            log.warning("%s: %d of %d frames bend joints beyond the training range (+%g deg): frames %s; joints %s",
                        clip.source, len(outside), T, options["range_margin_deg"], frame_ranges(outside),
                        ", ".join(joints))
        else:
            log.info("%s: every frame within the training range (+%g deg) of every joint", clip.source,
                     options["range_margin_deg"])
    device = get_device()
    start, cpu_start = time.perf_counter(), time.process_time()
    lo, hi, posed = motion_bounds(avatar, clip, batch)
    K, w2c = motion_cameras(lo, hi, T, H, W, options["camera"], options["fov_deg"], options["elevation_deg"],
                            0.0, options["orbit_turns"])
    faces = torch.as_tensor(avatar.faces, dtype=torch.int64, device=device)
    colors = avatar.colors if avatar.colors is not None else np.full((len(avatar.verts), 3), 0.7, np.float32)
    colors = torch.as_tensor(colors, dtype=torch.float32, device=device)
    with VideoWriter(out_rgb, clip.fps, H, W) as rgb_video, VideoWriter(out_normals, clip.fps, H, W) as n_video:
        for k, s in enumerate(tqdm(range(0, T, batch), desc=f"animate {clip.source}", unit="batch")):
            v = posed[k] if posed is not None else avatar.posed(clip.rotations[s : s + batch],
                                                                 clip.translation[s : s + batch])
            v = torch.as_tensor(v, dtype=torch.float32, device=device)
            B = len(v)
            splats = avatar.splats(clip.rotations[s : s + B], v) if avatar.splats is not None else None
            rgb, nrm, _ = render_views(v, faces, colors, K[s : s + B].to(device), w2c[s : s + B].to(device), H, W,
                                       options["background"], bool(options["antialias"]), splats)
            for frames, video in ((rgb, rgb_video), (nrm, n_video)):
                for f in frames:
                    video.write(f)
    seconds, cpu_seconds = time.perf_counter() - start, time.process_time() - cpu_start
    summary = {
        "motion": clip.source, "frames": T, "fps": clip.fps, "height": H, "width": W,
        "camera": options["camera"], "seconds": round(seconds, 3), "seconds_per_frame": round(seconds / T, 4),
        "cpu_seconds_per_frame": round(cpu_seconds / T, 4),
        "device": str(device), "avatar": avatar.kind, "n_verts": int(len(avatar.verts)),
        "rgb": "gaussians" if avatar.splats is not None else "mesh colours",
        "out_of_range_frames": {str(t): names for t, names in outside.items()},
    }
    log.info("%s: %d frames, %.3f s per frame (%.3f CPU s) on %s", clip.source, T, seconds / T, cpu_seconds / T,
             device)
    with atomic_path(out_json) as tmp:
        tmp.write_text(json.dumps(summary, indent=2))
    return summary


def run_animate(kind: str, files: dict, frames_path, motion: str, out_rgb, out_normals, out_json,
                animation: dict, colors_path=None) -> dict:
    """The animate stage: the avatar of `kind` (files: mesh, rig, poses, ...; colours from `colors_path`,
    the export's mesh_canonical.ply, when it has none) driven by motion `motion` of animation.motions; the
    train poses set the range that out-of-range frames are flagged against."""
    files = dict(files)
    poses = files.pop("poses", None)
    avatar = load_avatar(kind, colors_path, **files)
    frames = open_frames(frames_path)
    rotations, _ = variant_poses(frames, poses)
    clip = clip_for(motion, animation, avatar.rig)
    return animate(avatar, clip, out_rgb, out_normals, out_json, animation, rotations[frames.split["train"]])
