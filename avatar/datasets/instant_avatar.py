"""Reader "instant_avatar": PeopleSnapshot and NeuMan as InstantAvatar preprocesses them.

Subject folder (docs/data-format.md, "instant_avatar"):
    images/*.png, masks/*.npy          frames and the dataset's masks (NumPy arrays)
    cameras.npz                        intrinsic [3,3], extrinsic [4,4] (world to camera), height, width
    poses/anim_nerf_{split}.npz        (or poses/{split}.npz) for split in train, val, test: betas [1,10],
                                       global_orient [N,3], body_pose [N,69], transl [N,3] (or thetas [N,72])
The split files' frames are laid end to end over the sorted images (train, val, test) unless option
split_frames gives each split's [start, stop, step] in image indices. A split missing is skipped.
The pose frame is taken as OpenCV-like (y down: InstantAvatar's SMPL stands upright in a camera-like world)
unless option pose_axes says otherwise; the cameras follow, so geometry is the same either way.
"""

from pathlib import Path

import numpy as np

from avatar.body.retarget import camera_to_world_axes
from avatar.datasets import common
from avatar.io.frames import Frames, SubjectError
from avatar.io.readers import register_reader, sampling
from avatar.io.video import extract_frames, scale_intrinsics

SPLITS = ("train", "val", "test")
OPTIONS = {"stride": 1, "max_frames": None, "resize": None, "split_frames": None, "pose_axes": "opencv"}


def _split_file(folder: Path, split: str) -> Path | None:
    for name in (f"anim_nerf_{split}.npz", f"{split}.npz"):
        if (folder / "poses" / name).is_file():
            return folder / "poses" / name
    return None


def _split_params(path: Path, axes: str) -> common.SmplParams:
    data = common.load_npz(path)
    where = f"poses/{path.name}"
    betas = common.need(data, "betas", where) if "betas" in data else None
    if "thetas" in data:
        thetas = common.need(data, "thetas", where)
        go, body = thetas[:, :3], thetas[:, 3:]
    else:
        go, body = common.need(data, "global_orient", where), common.need(data, "body_pose", where)
    return common.smpl_params(where, go, body, common.need(data, "transl", where), betas, "smpl", axes)


def _image_indices(opt: dict, counts: dict[str, int], n_images: int) -> dict[str, np.ndarray]:
    if opt["split_frames"]:
        out = {}
        for split, n in counts.items():
            rng = opt["split_frames"].get(split)
            if rng is None or len(rng) != 3:
                raise SubjectError(f"option split_frames: {split!r} needs [start, stop, step]")
            out[split] = np.arange(*rng)
            if len(out[split]) != n or (out[split].size and out[split].max() >= n_images):
                raise SubjectError(f"option split_frames: {split!r} {rng} selects {len(out[split])} of {n_images} "
                                   f"images but poses/{split} has {n} frames")
        return out
    if sum(counts.values()) != n_images:
        raise SubjectError(f"images/: holds {n_images} images but the pose files have {counts} frames; "
                           "set option split_frames ({split: [start, stop, step]}) to say which images each covers")
    out, start = {}, 0
    for split, n in counts.items():
        out[split] = np.arange(start, start + n)
        start += n
    return out


@register_reader("instant_avatar")
def read_instant_avatar(folder: Path, options: dict) -> Frames:
    """Frames, the static camera, SMPL poses (retargeted) and masks of an InstantAvatar subject."""
    folder, opt = common.start(folder, options, OPTIONS, "instant_avatar")
    files = {s: _split_file(folder, s) for s in SPLITS}
    files = {s: p for s, p in files.items() if p is not None}
    if "train" not in files:
        raise SubjectError(f"{folder / 'poses'}: missing anim_nerf_train.npz (or train.npz)")
    params = {s: _split_params(p, opt["pose_axes"]) for s, p in files.items()}
    cam_path = folder / "cameras.npz"
    if not cam_path.is_file():
        raise SubjectError(f"{cam_path}: missing (intrinsic, extrinsic, height, width)")
    cams = common.load_npz(cam_path)
    K_src = common.need(cams, "intrinsic", cam_path.name)
    E_src = common.need(cams, "extrinsic", cam_path.name)
    hw = (int(common.need(cams, "height", cam_path.name)), int(common.need(cams, "width", cam_path.name)))
    if K_src.shape != (3, 3) or E_src.shape != (4, 4):
        raise SubjectError(f"{cam_path.name}: intrinsic {list(K_src.shape)} / extrinsic {list(E_src.shape)}, "
                           "expected [3,3] / [4,4]")

    all_images = extract_frames(folder / "images", stride=1, max_frames=1)  # the count and size only
    if tuple(all_images.source_hw) != hw:
        raise SubjectError(f"{cam_path.name}: height, width {list(hw)} but images are {list(all_images.source_hw)}")
    per_split = _image_indices(opt, {s: p.pose.shape[0] for s, p in params.items()}, all_images.n_source)
    order = np.concatenate([per_split[s] for s in params])  # image index of every pose row, split by split
    if len(np.unique(order)) != len(order):
        raise SubjectError("option split_frames: the splits share images; give disjoint ranges")
    stacked = common.SmplParams(
        pose=np.concatenate([p.pose for p in params.values()]),
        transl=np.concatenate([p.transl for p in params.values()]),
        betas=params["train"].betas, model="smpl", axes=opt["pose_axes"],
    )
    rot, trans, pose_prov = common.to_template(stacked, opt)

    max_frames, resize = sampling(opt)
    ex = extract_frames(folder / "images", stride=opt["stride"], max_frames=max_frames, resize=resize)
    row_of = np.full(ex.n_source, -1)
    row_of[order] = np.arange(len(order))
    keep = ex.indices[row_of[ex.indices] >= 0]  # images that some split covers
    pos = {int(t): i for i, t in enumerate(ex.indices)}
    images = ex.images[[pos[int(t)] for t in keep]]
    rows = row_of[keep]
    split = {s: np.flatnonzero(np.isin(keep, per_split[s])).tolist() for s in params}
    split.setdefault("test", [])
    H, W = images.shape[1:3]
    masks = None
    if (folder / "masks").is_dir():
        all_masks = common.mask_files(folder / "masks", ex.n_source)
        masks = common.read_masks([all_masks[t] for t in keep], (H, W))
    K = scale_intrinsics(np.broadcast_to(K_src, (len(keep), 3, 3)), hw, (H, W))
    E = camera_to_world_axes(np.broadcast_to(E_src, (len(keep), 4, 4)), opt["pose_axes"])
    provenance = {
        "source": "instant_avatar",
        "path": str(folder),
        "pose_files": {s: f"poses/{p.name}" for s, p in files.items()},
        "frame_indices": keep.tolist(),
        "source_frames": int(ex.n_source),
        "source_hw": list(hw),
        "cameras": "cameras.npz (intrinsic, extrinsic world to camera; static)",
        "masks": "masks/*.npy (the dataset's)" if masks is not None else None,
        "split": "split_frames option" if opt["split_frames"] else "pose files end to end: " + ", ".join(params),
        **pose_prov,
    }
    return Frames(
        images=images,
        K=K.astype(np.float32),
        world_to_cam=E.astype(np.float32),
        rotations=rot[rows],
        translation=trans[rows],
        split=split,
        provenance=provenance,
        masks=masks,
    )
