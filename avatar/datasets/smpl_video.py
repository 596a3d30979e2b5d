"""Reader "smpl_video": a video or image folder plus a pose estimator's SMPL-family output.

Subject folder (docs/data-format.md, "smpl_video"):
    video.mp4 | video.avi | images/      the frames (as for the "video" reader)
    hmr4d_results.pt                     GVHMR: smpl_params_incam {global_orient [T,3], body_pose [T,63],
                                         betas [T,10], transl [T,3]} (SMPL-X, OpenCV camera frame) and
                                         K_fullimg [T,3,3]; the camera is the identity (incam)
    or smpl.npz / smpl.pkl               global_orient [T,3], body_pose [T,63|69], transl [T,3], optional
                                         betas; or AMASS-style poses [T,72|156], trans [T,3] (AMASS's other
                                         keys ignored); any other key is an error (a typo such as `beta`)
    cameras.npz, split.json              optional, as for the "video" reader (npz/pkl poses only)
Poses are retargeted to the template (avatar.body.retarget); the pose frame is converted to our y-up world
and the cameras follow.
"""

from pathlib import Path

import numpy as np

from avatar.body.retarget import camera_to_world_axes
from avatar.datasets import common
from avatar.io.frames import Frames, SubjectError
from avatar.io.readers import (VIDEO_OPTIONS, folder_cameras, folder_split, frames_provenance, register_reader,
                               source_frames)
from avatar.io.video import scale_intrinsics

POSE_FILES = ("hmr4d_results.pt", "smpl.npz", "smpl.pkl")
OPTIONS = {
    **VIDEO_OPTIONS,
    "pose_file": None,  # one of POSE_FILES; None picks the one present
    "model": None,  # "smpl", "smplh" or "smplx"; None: smplx for GVHMR, else from body_pose's size
    "pose_axes": None,  # a key of retarget.AXES; None: opencv (GVHMR, or no cameras.npz), z_up (AMASS poses/trans), y_up
}
SMPL_KEYS = {"global_orient", "body_pose", "transl", "betas"}
# AMASS's poses/trans (+ betas), and what else its files hold: metadata and per-part copies of `poses`.
AMASS_KEYS = {"poses", "trans", "betas", "gender", "mocap_framerate", "mocap_frame_rate", "mocap_time_length",
              "dmpls", "num_betas", "surface_model_type", "root_orient", "pose_body", "pose_hand", "pose_jaw",
              "pose_eye", "markers_latent", "latent_labels", "markers_latent_vids"}
NO_POSES = (
    "no pose file: expected one of hmr4d_results.pt (GVHMR's demo output), smpl.npz or smpl.pkl "
    "(global_orient [T,3], body_pose [T,63|69], transl [T,3], optional betas; or AMASS-style poses "
    "[T,72|156] and trans [T,3]); docs/data-format.md ('Making a pose file') shows how to make one"
)


def _pose_path(folder: Path, choice) -> Path:
    if choice is not None:
        if choice not in POSE_FILES:
            raise SubjectError(f"{folder}: option pose_file must be one of {list(POSE_FILES)}, got {choice!r}")
        if not (folder / choice).is_file():
            raise SubjectError(f"{folder / choice}: does not exist; {NO_POSES}")
        return folder / choice
    present = [folder / n for n in POSE_FILES if (folder / n).is_file()]
    if not present:
        raise SubjectError(f"{folder}: {NO_POSES}")
    if len(present) > 1:
        raise SubjectError(f"{folder}: holds several pose files {[p.name for p in present]}; set option 'pose_file'")
    return present[0]


def _gvhmr(path: Path, opt: dict) -> tuple[common.SmplParams, np.ndarray]:
    data = common.load_torch(path)
    if not isinstance(data, dict) or "smpl_params_incam" not in data:
        raise SubjectError(f"{path}: missing key 'smpl_params_incam' (GVHMR's camera-frame SMPL-X parameters)")
    incam = data["smpl_params_incam"]
    where = f"{path}: smpl_params_incam"
    if not isinstance(incam, dict):
        raise SubjectError(f"{where}: expected a dict of arrays, got {type(incam).__name__}")
    arrays = {k: common.need(incam, k, where) for k in ("global_orient", "body_pose", "transl")}
    body = arrays["body_pose"]
    if body.shape[1:] not in ((63,), (21, 3)):  # GVHMR is SMPL-X: 21 body joints
        raise SubjectError(f"{where}: body_pose has shape {list(body.shape)}, expected [T,63] (SMPL-X's 21 body "
                           "joints; GVHMR writes no SMPL hand joints)")
    betas = common.need(incam, "betas", where) if "betas" in incam else None
    K = common.need(data, "K_fullimg", str(path))
    if K.ndim != 3 or K.shape[1:] != (3, 3):
        raise SubjectError(f"{path}: K_fullimg has shape {list(K.shape)}, expected [T,3,3]")
    params = common.smpl_params(where, arrays["global_orient"], body, arrays["transl"], betas,
                                opt["model"] or "smplx", opt["pose_axes"] or "opencv")
    common.frame_count(str(path), {"smpl_params_incam": params.pose, "K_fullimg": K})
    return params, K


def _npz(path: Path, opt: dict, has_cameras: bool) -> common.SmplParams:
    data = common.load_pickle(path) if path.suffix == ".pkl" else common.load_npz(path)
    if not isinstance(data, dict):
        raise SubjectError(f"{path}: expected a dict of arrays, got {type(data).__name__}")
    allowed = AMASS_KEYS if "poses" in data else SMPL_KEYS
    unknown = sorted(str(k) for k in data if k not in allowed)
    if unknown:  # a typo such as `beta` would otherwise fall back to the mean shape without a word
        raise SubjectError(f"{path}: unknown keys {unknown}; allowed: {sorted(allowed)}")
    betas = common.need(data, "betas", str(path)) if "betas" in data else None
    if "poses" in data:  # AMASS / AIST++: global_orient + body joints (+ hands), z-up world
        poses = common.need(data, "poses", str(path))
        if poses.ndim != 2 or poses.shape[1] not in (72, 156, 165):
            raise SubjectError(f"{path}: poses has shape {list(poses.shape)}, expected [T,72] (SMPL), [T,156] "
                               "(SMPL-H) or [T,165] (SMPL-X)")
        model = opt["model"] or {72: "smpl", 156: "smplh", 165: "smplx"}[poses.shape[1]]
        body = poses[:, 3:72] if model == "smpl" else poses[:, 3:66]
        return common.smpl_params(str(path), poses[:, :3], body, common.need(data, "trans", str(path)), betas,
                                  model, opt["pose_axes"] or "z_up")
    arrays = {k: common.need(data, k, str(path)) for k in ("global_orient", "body_pose", "transl")}
    body = arrays["body_pose"]
    n_body = body.reshape(len(body), -1).shape[1] if body.ndim else 0
    model = opt["model"] or ("smpl" if n_body == 69 else "smplx")
    axes = opt["pose_axes"] or ("y_up" if has_cameras else "opencv")
    return common.smpl_params(str(path), arrays["global_orient"], arrays["body_pose"], arrays["transl"], betas,
                              model, axes)


@register_reader("smpl_video")
def read_smpl_video(folder: Path, options: dict) -> Frames:
    """Frames + SMPL-family poses from a pose estimator, retargeted to the template (module docstring)."""
    folder, opt = common.start(folder, options, OPTIONS, "smpl_video")
    pose_path = _pose_path(folder, opt["pose_file"])  # before decoding: a missing pose file fails fast
    src, ex = source_frames(folder, opt)
    T0, idx = ex.n_source, ex.indices
    if pose_path.suffix == ".pt":
        if (folder / "cameras.npz").is_file():
            raise SubjectError(f"{folder / 'cameras.npz'}: GVHMR's hmr4d_results.pt carries the camera (K_fullimg, "
                               "incam); remove cameras.npz")
        params, K0 = _gvhmr(pose_path, opt)
        M0 = np.broadcast_to(np.eye(4), (T0, 4, 4))
        cameras = "hmr4d_results.pt: K_fullimg, identity extrinsics (incam)"
    else:
        params = _npz(pose_path, opt, (folder / "cameras.npz").is_file())
        K0, M0, cameras = folder_cameras(folder, ex, src)
    common.frame_count(str(pose_path), {"poses": params.pose}, T0, f"(the {T0} frames of {src.name})")
    rot, trans, pose_prov = common.to_template(params, opt)
    split, split_source = folder_split(folder, ex, opt["train_fraction"])
    provenance = {
        **frames_provenance("smpl_video", folder, src, ex, opt),
        "pose_file": pose_path.name,
        "cameras": cameras,
        "split": split_source,
        **pose_prov,
    }
    return Frames(
        images=ex.images,
        K=scale_intrinsics(np.asarray(K0)[idx], ex.source_hw, ex.images.shape[1:3]).astype(np.float32),
        world_to_cam=camera_to_world_axes(np.asarray(M0)[idx], params.axes).astype(np.float32),
        rotations=rot[idx],
        translation=trans[idx],
        split=split,
        provenance=provenance,
    )
