"""Motions that drive an avatar: built-in procedural ones, and SMPL-family files retargeted to the template.

A motion is named in config (`animation.motions`) with a `source`:

- "builtin": a procedural motion of avatar.synth.motion (no file needed), `n_frames` long at `fps`;
- "aist": an AIST++ npz with `poses` (N,72) and `trans` (N,3) (60 fps unless `fps` says otherwise);
- "amass": an AMASS npz with `poses` (N,156) (SMPL-H: root, 21 body joints, 2 x 15 hand joints),
  `trans` (N,3) and `mocap_framerate`; the hand joints are dropped;
- "gvhmr": GVHMR's `hmr4d_results.pt` (`smpl_params_global`: `global_orient` (N,3), `body_pose` (N,63),
  `transl` (N,3)), loaded with torch.load(weights_only=True); 30 fps unless `fps` says otherwise.

Files give SMPL-layout axis-angle (avatar.body.smpl.pose24: 24 joints, SMPL's order; SMPL-H and SMPL-X
leave the hand joints 22, 23 at rest), a translation in metres and the axes of their world (AIST++ and
GVHMR's global frame y-up, AMASS z-up; `axes` in the spec overrides). `retarget_smpl` takes them to the
template's joints with avatar.body.retarget (rest-pose offsets, hip-anchored translation, the SMPL mean
pelvis). Every clip is resampled to the animation's frame rate by nearest source frame and cut to
`max_frames`.
"""

import logging
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from avatar.body import retarget
from avatar.body.smpl import SmplError, pose24
from avatar.datasets.common import load_npz, load_torch, need
from avatar.io.frames import SubjectError
from avatar.synth import motion as procedural

log = logging.getLogger(__name__)

SOURCES = ("builtin", "aist", "amass", "gvhmr")


class MotionError(ValueError):
    """A motion file or motion config is unusable; the message names the file and the key."""


@dataclass
class SmplMotion:
    """SMPL-layout poses from a motion file."""

    poses: np.ndarray  # float64 [T,24,3] axis-angle: global orientation, then SMPL's 23 body joints
    transl: np.ndarray  # float64 [T,3] model translation (metres)
    fps: float
    source: str  # "aist:<file>", ...
    axes: str = "y_up"  # the file's world axes, a key of avatar.body.retarget.AXES


@dataclass
class Clip:
    """A motion on the template's rig, ready to drive the avatar."""

    rotations: np.ndarray  # float32 [T,J,3] axis-angle local rotations, canonical axes, relative to rest
    translation: np.ndarray  # float32 [T,3] root translation in world (metres)
    fps: float
    source: str


def _array(data: dict, key: str, where: str, width: int | None = None) -> np.ndarray:
    """data[key] as a finite float64 [N, width] array (width None: any shape); errors name the file and key."""
    try:
        arr = need(data, key, where)
    except SubjectError as err:
        raise MotionError(str(err)) from err
    if width is not None and (arr.ndim != 2 or arr.shape[1] != width):
        raise MotionError(f"{where}: {key!r} has shape {list(arr.shape)}, expected [N,{width}]")
    return arr


def _read(path, loader) -> dict:
    path = Path(path)
    if not path.is_file():
        raise MotionError(f"{path}: motion file does not exist")
    try:
        return loader(path)
    except SubjectError as err:
        raise MotionError(str(err)) from err


def _smpl(orient: np.ndarray, body: np.ndarray, transl: np.ndarray, fps: float, where: str, pose_key: str,
          trans_key: str, axes: str) -> SmplMotion:
    if len(orient) != len(transl):
        raise MotionError(f"{where}: {pose_key!r} has {len(orient)} frames but {trans_key!r} has {len(transl)}")
    if transl.shape[1:] != (3,):
        raise MotionError(f"{where}: {trans_key!r} has shape {list(transl.shape)}, expected [N,3]")
    if len(orient) == 0:
        raise MotionError(f"{where}: {pose_key!r} has no frames")
    if axes not in retarget.AXES:
        raise MotionError(f"{where}: axes {axes!r} is not one of {sorted(retarget.AXES)}")
    try:
        poses = pose24(orient, body, where)
    except SmplError as err:
        raise MotionError(str(err)) from err
    return SmplMotion(poses=poses, transl=transl, fps=float(fps), source=where, axes=axes)


def read_aist(path: str | os.PathLike, fps: float | None = None, axes: str | None = None) -> SmplMotion:
    """AIST++ npz: `poses` (N,72) SMPL axis-angle and `trans` (N,3) in a y-up world; AIST++ is 60 fps."""
    path = Path(path)
    data = _read(path, load_npz)
    poses = _array(data, "poses", str(path), 72)
    trans = _array(data, "trans", str(path), 3)
    return _smpl(poses[:, :3], poses[:, 3:], trans, fps or 60.0, f"aist:{path.name}", "poses", "trans",
                 axes or "y_up")


def read_amass(path: str | os.PathLike, fps: float | None = None, axes: str | None = None) -> SmplMotion:
    """AMASS npz: `poses` (N,156) SMPL-H, `trans` (N,3) in AMASS's z-up world, `mocap_framerate`; the 30
    hand values are dropped."""
    path = Path(path)
    data = _read(path, load_npz)
    poses = _array(data, "poses", str(path), 156)
    trans = _array(data, "trans", str(path), 3)
    rate = fps or float(_array(data, "mocap_framerate", str(path)).reshape(-1)[0])
    if not rate > 0:
        raise MotionError(f"{path}: 'mocap_framerate' is {rate}, expected a positive frame rate")
    return _smpl(poses[:, :3], poses[:, 3:66], trans, rate, f"amass:{path.name}", "poses", "trans", axes or "z_up")


def read_gvhmr(path: str | os.PathLike, fps: float | None = None, axes: str | None = None) -> SmplMotion:
    """GVHMR hmr4d_results.pt: `smpl_params_global` (gravity-aligned y-up world) global_orient, body_pose, transl."""
    path = Path(path)
    data = _read(path, load_torch)
    if not isinstance(data, dict) or not isinstance(data.get("smpl_params_global"), dict):
        raise MotionError(f"{path}: missing key 'smpl_params_global' (a GVHMR hmr4d_results.pt has it)")
    params, where = data["smpl_params_global"], f"{path}: smpl_params_global"
    orient = _array(params, "global_orient", where, 3)
    body = _array(params, "body_pose", where, 63)
    transl = _array(params, "transl", where, 3)
    return _smpl(orient, body, transl, fps or 30.0, f"gvhmr:{path.name}", "body_pose", "transl", axes or "y_up")


READERS = {"aist": read_aist, "amass": read_amass, "gvhmr": read_gvhmr}


def retarget_smpl(smpl: SmplMotion, rig) -> tuple[np.ndarray, np.ndarray]:
    """SMPL-layout poses in the file's axes -> the template's (rotations [T,J,3], translation [T,3]) in our
    y-up world, by avatar.body.retarget (with the SMPL mean-body pelvis: a body of another shape is off by
    a constant offset, see avatar.body.smpl)."""
    try:
        rt = retarget.build_retargeter(rig)
    except ValueError as err:
        raise MotionError(f"{smpl.source}: {err}") from err
    pose_w, transl_w = retarget.to_world(smpl.poses, smpl.transl, smpl.axes)
    rotations = retarget.smpl_to_template(rt, pose_w)
    translation = retarget.template_translation(rt, pose_w[:, 0], transl_w)
    return rotations.numpy(), translation.numpy()


def resample(rotations: np.ndarray, translation: np.ndarray, src_fps: float, fps: float, max_frames: int = 0):
    """Nearest-source-frame resampling of a pose sequence from src_fps to fps, cut to max_frames (0 = all)."""
    T = len(rotations)
    n = max(1, int(np.floor((T - 1) * fps / src_fps)) + 1)
    if max_frames:
        n = min(n, max_frames)
    idx = np.minimum(np.round(np.arange(n) * src_fps / fps).astype(np.int64), T - 1)
    return rotations[idx], translation[idx]


def load_motion(name: str, spec: dict, rig, fps: float, seed: int = 0) -> Clip:
    """The motion `name` configured by `spec` (see the module docstring), on `rig`, at `fps`."""
    spec = dict(spec or {})
    source = spec.get("source", "builtin")
    if source not in SOURCES:
        raise MotionError(f"animation.motions.{name}: source {source!r} is not one of {list(SOURCES)}")
    max_frames = int(spec.get("max_frames", 0))
    if source == "builtin":
        kind = spec.get("motion", name)
        n = int(spec.get("n_frames", 60))
        if max_frames:
            n = min(n, max_frames)
        try:
            mot = procedural.make_motion(kind, rig, n, int(spec.get("seed", seed)), spec.get("options"))
        except ValueError as err:
            raise MotionError(f"animation.motions.{name}: {err}") from err
        return Clip(mot.rotations, mot.translation, float(fps), f"builtin:{kind}")
    if not spec.get("path"):
        raise MotionError(f"animation.motions.{name}: source {source!r} needs a 'path'")
    smpl = READERS[source](spec["path"], spec.get("fps"), spec.get("axes"))
    rotations, translation = retarget_smpl(smpl, rig)
    rotations, translation = resample(np.asarray(rotations), np.asarray(translation), smpl.fps, fps, max_frames)
    log.info("%s: %d frames at %.4g fps -> %d frames at %.4g fps", smpl.source, len(smpl.poses), smpl.fps,
             len(rotations), fps)
    return Clip(rotations.astype(np.float32), translation.astype(np.float32), float(fps), smpl.source)


def clip_for(name: str, animation: dict, rig) -> Clip:
    """The configured motion `name` (animation.motions) on `rig` at the animation's frame rate."""
    motions = animation.get("motions", {})
    if name not in motions:
        raise ValueError(f"motion {name!r} is not configured in animation.motions (has {sorted(motions)})")
    return load_motion(name, motions[name], rig, float(animation["fps"]))
