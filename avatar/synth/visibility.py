"""Which pixels of a ground-truth flow are seen in both frames (for a fair flow evaluation).

flow[t] follows the surface point seen at frame t-1's pixel to frame t; where that point is hidden
at t (behind another body part or itself) or leaves the image, no image-based estimator can find
it. covisible() marks the pixels whose point is visible at t by a depth test against frame t's
render: the point's camera depth at t is at most the rendered depth at its nearest pixel plus
`tol_m`. It needs only the ground-truth meshes and cameras, so frames.zarr's schema is untouched.
"""

import torch

from avatar.render import camera as camera_mod
from avatar.render.mesh import render_mesh


def covisible(
    verts: torch.Tensor,  # [T,N,3] posed world-space meshes
    faces: torch.Tensor,  # [F,3]
    K: torch.Tensor,  # [T,3,3]
    world_to_cam: torch.Tensor,  # [T,4,4]
    H: int,
    W: int,
    tol_m: float = 0.02,
    batch_frames: int = 8,
) -> torch.Tensor:
    """Bool [T,H,W]: [t] marks frame t-1's pixels whose surface point is visible at frame t; [0] is False."""
    T = verts.shape[0]
    if verts.dim() != 3 or verts.shape[-1] != 3 or T < 1:
        raise ValueError(f"covisible: verts must be [T,N,3] with T >= 1, got {tuple(verts.shape)}")
    if tuple(K.shape) != (T, 3, 3) or tuple(world_to_cam.shape) != (T, 4, 4):
        raise ValueError(f"covisible: K {tuple(K.shape)} and world_to_cam {tuple(world_to_cam.shape)} must be [T={T},3,3] and [T,4,4]")
    if not tol_m >= 0:
        raise ValueError(f"covisible: tol_m must be >= 0, got {tol_m!r}")
    vc = camera_mod.world_to_camera(verts, world_to_cam)  # [T,N,3] each frame in its own camera
    out = torch.zeros(T, H, W, dtype=torch.bool, device=verts.device)
    with torch.no_grad():
        for a in range(1, T, batch_frames):
            b = min(a + batch_frames, T)  # flows t = a..b-1: grid t-1, depth test at t
            prev = render_mesh(verts[a - 1 : b - 1], faces, K[a - 1 : b - 1], world_to_cam[a - 1 : b - 1], H, W,
                               attrs={"next": vc[a:b]}, antialias=False)  # fmt: skip
            depth_t = render_mesh(verts[a:b], faces, K[a:b], world_to_cam[a:b], H, W, antialias=False)["depth"]  # [n,H,W]
            nxt = prev["next"]  # [n,H,W,3] the point seen at t-1, in frame t's camera
            n = b - a
            uv = camera_mod.project(nxt.reshape(n, -1, 3), K[a:b]).reshape(n, H, W, 2)
            inside = (uv[..., 0] > -0.5) & (uv[..., 0] < W - 0.5) & (uv[..., 1] > -0.5) & (uv[..., 1] < H - 0.5)
            inside &= (prev["face_id"] >= 0) & (nxt[..., 2] > 0)
            j = torch.where(inside, torch.round(uv[..., 0]), torch.zeros_like(uv[..., 0])).long().clamp(0, W - 1)
            i = torch.where(inside, torch.round(uv[..., 1]), torch.zeros_like(uv[..., 1])).long().clamp(0, H - 1)
            frame = torch.arange(n, device=verts.device)[:, None, None].expand(n, H, W)
            d = depth_t[frame, i, j]  # [n,H,W] rendered depth at t under the point
            out[a:b] = inside & (d > 0) & (nxt[..., 2] <= d + tol_m)
    return out


__all__ = ["covisible"]
