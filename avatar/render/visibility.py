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


def visibility_weights(verts_cam: torch.Tensor, faces: torch.Tensor, K: torch.Tensor, H: int, W: int,
                       depth_tol: float) -> tuple[torch.Tensor, torch.Tensor]:
    """How much a camera sees each vertex, continuous in the vertices: verts_cam [B,N,3] -> (weights [B,N]
    in [0,1], uv [B,N,2]).

    `visible_vertices` with its two hard choices made soft: per pixel, a vertex counts fully within
    `depth_tol` behind the z-buffer's depth (or on background), not at all from 2 * depth_tol on, linearly
    between; and the four pixels around its projection are blended bilinearly, as `sample_image` does,
    instead of taking the nearest. A vertex outside the image or behind the camera weighs 0. So a change of
    the mesh by 1e-7 changes the weights by about as much, where the hard test flips vertices in or out.
    """
    frags = rasterize(verts_cam, faces, K, H, W)
    uv = project(verts_cam, K)  # [B,N,2]
    z = verts_cam[..., 2]
    x0, y0 = uv[..., 0].floor(), uv[..., 1].floor()
    fx, fy = uv[..., 0] - x0, uv[..., 1] - y0
    b = torch.arange(len(verts_cam), device=verts_cam.device)[:, None].expand_as(z)
    weights = torch.zeros_like(z)
    for dx, dy in ((0, 0), (1, 0), (0, 1), (1, 1)):
        j, i = (x0 + dx).long(), (y0 + dy).long()
        inside = (j >= 0) & (j < W) & (i >= 0) & (i < H)
        depth = frags.depth[b, i.clamp(0, H - 1), j.clamp(0, W - 1)]  # [B,N]
        seen = torch.where(depth == 0, torch.ones_like(z), ((depth + 2 * depth_tol - z) / depth_tol).clamp(0, 1))
        tap = (fx if dx else 1 - fx) * (fy if dy else 1 - fy)
        weights = weights + tap * seen * inside
    return weights * (z > 0), uv
