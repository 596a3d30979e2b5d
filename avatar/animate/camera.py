"""Cameras for animation videos: fixed in front of the body, or orbiting it about the vertical axis.

Both look at the centre of the motion's bounding box from the nearest distance at which all eight corners
of the box project inside the image (with a margin) in every frame's view, so the whole motion stays in
frame and fills it; an orbit keeps that one distance all the way round. Canonical frame y-up, the body
faces +z, the front camera sits on +z. OpenCV conventions (avatar.render.camera).
"""

import numpy as np
import torch

from avatar.render.camera import intrinsics, look_at

MODES = ("fixed", "orbit")


def motion_cameras(
    lo: np.ndarray,  # [3] lower corner of every posed vertex of the motion
    hi: np.ndarray,  # [3] upper corner
    n_frames: int,
    height: int,
    width: int,
    mode: str = "fixed",
    fov_deg: float = 30.0,
    elevation_deg: float = 5.0,
    azimuth_deg: float = 0.0,
    orbit_turns: float = 1.0,
    margin: float = 0.05,
) -> tuple[torch.Tensor, torch.Tensor]:
    """K [T,3,3] and world_to_cam [T,4,4] (float32) for `n_frames` frames."""
    if mode not in MODES:
        raise ValueError(f"animation camera: mode {mode!r} is not one of {list(MODES)}")
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    centre = 0.5 * (lo + hi)
    half = 0.5 * np.deg2rad(fov_deg)  # half field of view across the smaller image side
    f = 0.5 * min(height, width) / np.tan(half)
    t = np.arange(n_frames) / max(n_frames, 1)
    az = np.deg2rad(azimuth_deg) + (2.0 * np.pi * orbit_turns * t if mode == "orbit" else 0.0 * t)  # [T]
    el = np.deg2rad(elevation_deg)
    direction = np.stack([np.sin(az) * np.cos(el), np.full_like(az, np.sin(el)), np.cos(az) * np.cos(el)], 1)  # [T,3]
    centre_t = torch.as_tensor(centre, dtype=torch.float64)
    R = look_at(centre_t + torch.as_tensor(direction), centre_t.expand(n_frames, 3), (0.0, 1.0, 0.0))[:, :3, :3]
    # Box corners about the centre in each camera's axes [T,8,3]; a camera at distance d sees corner p at
    # depth d + p_z and needs |p_x| <= (d + p_z) tan_x, |p_y| <= (d + p_z) tan_y (tan: half the image / f).
    corners = np.stack(np.meshgrid(*zip(lo, hi), indexing="ij"), -1).reshape(8, 3) - centre
    p = torch.einsum("tij,kj->tki", R, torch.as_tensor(corners)).numpy()
    tan = np.array([0.5 * width / f, 0.5 * height / f])
    need = (1.0 + margin) * np.abs(p[..., :2]) / tan - p[..., 2:3]  # [T,8,2]
    radius = 0.5 * float(np.linalg.norm(hi - lo))
    distance = max(float(need.max()), float((-p[..., 2]).max()) + margin * radius, 1e-6)
    eye = torch.as_tensor(centre + distance * direction, dtype=torch.float64)  # [T,3]
    w2c = look_at(eye, centre_t.expand_as(eye), (0.0, 1.0, 0.0)).float()
    K = intrinsics(f, f, 0.5 * (width - 1), 0.5 * (height - 1)).expand(n_frames, 3, 3).clone()
    return K, w2c
