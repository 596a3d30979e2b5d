"""Reader "vid2avatar": the Vid2Avatar preprocessed layout (SynWild, NeuMan, MonoPerfCap).

Subject folder (docs/data-format.md, "vid2avatar"):
    image/*.png, mask/*.png      frames and Vid2Avatar's coarse SMPL masks (dilated; kept as dataset masks)
    poses.npy                    [N,72] SMPL axis-angle (global_orient + 23 joints)
    mean_shape.npy               [10] SMPL betas
    normalize_trans.npy          [N,3] SMPL transl (metres, after Vid2Avatar's per-frame recentring)
    cameras_normalize.npz        world_mat_i = K E [3|4,4] (metric world, y up) and scale_mat_i (the unit-sphere
                                 normalisation, recorded but not applied: we stay metric)
The world is Vid2Avatar's (y up), so the poses need no axis change; world_mat_i is split into K and E.
"""

from pathlib import Path

import numpy as np

from avatar.datasets import common
from avatar.io.frames import Frames, SubjectError, default_split
from avatar.io.readers import register_reader, sampling
from avatar.io.video import extract_frames, scale_intrinsics

OPTIONS = {"stride": 1, "max_frames": None, "resize": None, "train_fraction": 0.8}


def _array(folder: Path, name: str, shape_tail: tuple) -> np.ndarray:
    path = folder / name
    if not path.is_file():
        raise SubjectError(f"{path}: missing (the Vid2Avatar layout needs it)")
    try:
        arr = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as err:
        raise SubjectError(f"{path}: cannot read npy without pickle ({err})") from err
    arr = common.need({name: arr}, name, name)
    if arr.shape[arr.ndim - len(shape_tail):] != shape_tail:
        raise SubjectError(f"{name}: has shape {list(arr.shape)}, expected [..., {', '.join(map(str, shape_tail))}]")
    return arr


@register_reader("vid2avatar")
def read_vid2avatar(folder: Path, options: dict) -> Frames:
    """Frames, cameras, SMPL poses (retargeted) and dataset masks of a Vid2Avatar subject folder."""
    folder, opt = common.start(folder, options, OPTIONS, "vid2avatar")
    poses = _array(folder, "poses.npy", (72,))
    transl = _array(folder, "normalize_trans.npy", (3,))
    betas = _array(folder, "mean_shape.npy", (10,))
    cam_path = folder / "cameras_normalize.npz"
    if not cam_path.is_file():
        raise SubjectError(f"{cam_path}: missing (world_mat_i = K E per frame)")
    cams = common.load_npz(cam_path)
    N = common.frame_count("poses.npy / normalize_trans.npy", {"poses.npy": poses, "normalize_trans.npy": transl})

    max_frames, resize = sampling(opt)
    ex = extract_frames(folder / "image", stride=opt["stride"], max_frames=max_frames, resize=resize)
    if ex.n_source != N:
        raise SubjectError(f"{folder / 'image'}: holds {ex.n_source} images but poses.npy has {N} frames")
    idx = ex.indices
    (H0, W0), (H, W) = ex.source_hw, ex.images.shape[1:3]
    K0, E = np.zeros((len(idx), 3, 3)), np.zeros((len(idx), 4, 4))
    for i, t in enumerate(idx):
        key = f"world_mat_{t}"
        K0[i], E[i] = common.decompose_projection(common.need(cams, key, cam_path.name), f"{cam_path.name}: {key}")
    scale = float(common.need(cams, "scale_mat_0", cam_path.name)[0, 0]) if "scale_mat_0" in cams else None

    params = common.smpl_params("poses.npy", poses[:, :3], poses[:, 3:], transl, betas, "smpl", "y_up")
    rot, trans, pose_prov = common.to_template(params, opt)
    masks = None
    if (folder / "mask").is_dir():
        masks = common.read_masks([common.mask_files(folder / "mask", N)[t] for t in idx], (H, W))
    provenance = {
        "source": "vid2avatar",
        "path": str(folder),
        "stride": int(opt["stride"]),
        "max_frames": max_frames,
        "source_frames": int(N),
        "source_hw": [int(H0), int(W0)],
        "frame_indices": idx.tolist(),
        "cameras": "cameras_normalize.npz world_mat_i (K E split by RQ); scale_mat not applied (metric)",
        "scale_mat": scale,
        "masks": "mask/ (Vid2Avatar's coarse SMPL masks, dilated)" if masks is not None else None,
        "split": f"default: first {opt['train_fraction']:.0%} train",
        **pose_prov,
    }
    return Frames(
        images=ex.images,
        K=scale_intrinsics(K0, (H0, W0), (H, W)).astype(np.float32),
        world_to_cam=E.astype(np.float32),
        rotations=rot[idx],
        translation=trans[idx],
        split=default_split(len(idx), opt["train_fraction"]),
        provenance=provenance,
        masks=masks,
    )
