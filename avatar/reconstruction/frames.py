"""Frames as a reconstruction is fit and evaluated on them: images at render resolution, consecutive pairs."""

import numpy as np
import torch
import torch.nn.functional as F


def consecutive_pairs(train: list[int]) -> np.ndarray:
    """[P,2] pairs (t-1, t) with both frames in `train`."""
    s = set(int(t) for t in train)
    pairs = [(t - 1, t) for t in sorted(s) if t - 1 in s]
    return np.asarray(pairs, dtype=np.int64).reshape(-1, 2)


def scaled_images(images: np.ndarray, H: int, W: int, device) -> torch.Tensor:
    """uint8 [T,H0,W0,3] -> float [T,H,W,3] in [0,1] at the training resolution (area filter)."""
    x = torch.as_tensor(images, device=device).permute(0, 3, 1, 2).float() / 255.0
    if x.shape[-2:] != (H, W):
        x = F.interpolate(x, size=(H, W), mode="area")
    return x.permute(0, 2, 3, 1).contiguous()
