"""poses.zarr: the per-frame poses a mesh is driven by (canonical/poses.zarr from the fit, a variant's
eval/poses.zarr from test-time refinement): rotations [T,J,3], translation [T,3], every frame."""

import numpy as np

from avatar.io.store import read_array


def variant_poses(frames, poses_path=None, train_poses_path=None) -> tuple[np.ndarray, np.ndarray]:
    """The poses a variant is driven by: the input poses, or refined ones from poses.zarr.

    train_poses_path (optional): a poses.zarr whose train-split rows replace those (`ours`: the train
    poses train_gaussians corrected). Returns rotations [T,J,3] and translation [T,3].
    """
    if poses_path is None:
        rot, trans = frames.rotations, frames.translation
    else:
        rot, trans = read_array(poses_path, "rotations"), read_array(poses_path, "translation")
        if rot.shape != frames.rotations.shape or trans.shape != frames.translation.shape:
            raise ValueError(
                f"{poses_path}: rotations {list(rot.shape)} / translation {list(trans.shape)} do not match "
                f"the frames' {list(frames.rotations.shape)} / {list(frames.translation.shape)}"
            )
    train = np.asarray(frames.split.get("train", []), dtype=np.int64)
    if train_poses_path is not None and len(train):
        train_rot, train_trans = variant_poses(frames, train_poses_path)
        rot, trans = rot.copy(), trans.copy()
        rot[train], trans[train] = train_rot[train], train_trans[train]
    return rot, trans
