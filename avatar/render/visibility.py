"""Which mesh vertices a camera sees, and image values at projected points."""

import torch
import torch.nn.functional as F

from avatar.render.camera import project
from avatar.render.raster import rasterize


def sample_image(images: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
    """Bilinear samples of images [B,H,W,C] at OpenCV pixel coordinates uv [B,N,2] -> [B,N,C] (borders clamped)."""
    B, H, W, _ = images.shape
    grid = torch.stack([(uv[..., 0] + 0.5) / W * 2 - 1, (uv[..., 1] + 0.5) / H * 2 - 1], -1)[:, None]  # [B,1,N,2]
    out = F.grid_sample(images.permute(0, 3, 1, 2), grid, mode="bilinear", padding_mode="border", align_corners=False)
    return out[:, :, 0].permute(0, 2, 1)


def visible_vertices(verts_cam: torch.Tensor, faces: torch.Tensor, K: torch.Tensor, H: int, W: int,
                     depth_tol: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Which vertices a camera sees, and where: verts_cam [B,N,3] -> (visible bool [B,N], uv [B,N,2]).

    A vertex is seen when it projects into the image in front of the camera and its depth is within
    `depth_tol` of the z-buffer's at its pixel, or the pixel is background (a silhouette vertex).
    """
    frags = rasterize(verts_cam, faces, K, H, W)
    uv = project(verts_cam, K)  # [B,N,2]
    j = uv[..., 0].round().long()
    i = uv[..., 1].round().long()
    inside = (j >= 0) & (j < W) & (i >= 0) & (i < H) & (verts_cam[..., 2] > 0)
    b = torch.arange(len(verts_cam), device=verts_cam.device)[:, None].expand_as(j)
    depth = frags.depth[b, i.clamp(0, H - 1), j.clamp(0, W - 1)]  # [B,N]
    # Background at the vertex's pixel: the vertex lies on a silhouette, with nothing in front of it.
    visible = inside & ((depth == 0) | (verts_cam[..., 2] <= depth + depth_tol))
    return visible, uv
