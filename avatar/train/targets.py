"""The pseudo-labels a stage fits to: labels.zarr masks and normals at a chosen resolution."""

import numpy as np
import torch

from avatar.io.frames import frame_list
from avatar.io.store import read_group
from avatar.io.video import scale_intrinsics


def load_targets(labels_path, frames, scale: float, device, ids=None):
    """labels.zarr at `scale` times the frame resolution, for frames `ids` (default: all).

    Returns masks [B,H,W] in [0,1], unit normals [B,H,W,3] (0 off the mask), K [B,3,3] for that
    resolution, and the labels' recommended normal loss weight (a silhouette prior gets less).
    B = len(ids). Frames reads without gt suffice (only T, H, W and K are used).
    """
    labels, attrs = read_group(labels_path)
    masks_np, normals_np = labels["masks"], labels["normals"]
    if masks_np.shape[0] != frames.T or normals_np.shape[0] != frames.T:
        raise ValueError(f"{labels_path}: labels have {masks_np.shape[0]} frames but the frames have {frames.T}")
    ids = np.arange(frames.T) if ids is None else np.asarray(ids, dtype=np.int64)
    masks_np, normals_np = masks_np[ids], normals_np[ids]
    empty = np.zeros(frames.T, bool)
    empty[ids] = ~(masks_np > 127).any(axis=(1, 2))
    if empty.any():
        raise ValueError(f"{labels_path}: masks are empty in frames {frame_list(empty)}; cannot fit a silhouette there")
    H, W = int(round(frames.H * scale)), int(round(frames.W * scale))
    masks = torch.as_tensor(masks_np, dtype=torch.float32)[:, None] / 255.0  # [B,1,H,W]
    normals = torch.as_tensor(normals_np, dtype=torch.float32).permute(0, 3, 1, 2)  # [B,3,H,W]
    if (H, W) != (frames.H, frames.W):
        masks = torch.nn.functional.interpolate(masks, size=(H, W), mode="area")
        normals = torch.nn.functional.interpolate(normals, size=(H, W), mode="area")
    normals = torch.nn.functional.normalize(normals.permute(0, 2, 3, 1), dim=-1)
    K = torch.as_tensor(scale_intrinsics(frames.K[ids], (frames.H, frames.W), (H, W)), dtype=torch.float32)
    return masks[:, 0].to(device), normals.to(device), K.to(device), float(attrs.get("normal_loss_weight", 1.0))
