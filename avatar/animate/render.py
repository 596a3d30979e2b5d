"""RGB and normal-map images of a posed avatar (animation videos, report renders)."""

import numpy as np
import torch

from avatar.render.gaussians import rasterize_gaussians
from avatar.render.mesh import render_mesh


def normal_colors(normals: torch.Tensor) -> torch.Tensor:
    """Camera-frame unit normals [...,3] -> RGB in [0,1]: (x, -y, -z) / 2 + 1/2 (facing the camera is blue)."""
    flip = torch.tensor([1.0, -1.0, -1.0], dtype=normals.dtype, device=normals.device)
    return 0.5 * (normals * flip) + 0.5


def to_uint8(img: torch.Tensor) -> np.ndarray:
    """[...,3] in [0,1] -> uint8 numpy."""
    return (img.clamp(0, 1) * 255).round().to(torch.uint8).cpu().numpy()


def render_views(
    verts: torch.Tensor,  # [B,N,3] world
    faces: torch.Tensor,  # [F,3]
    colors: torch.Tensor,  # [N,3] in [0,1]
    K: torch.Tensor,  # [B,3,3]
    world_to_cam: torch.Tensor,  # [B,4,4]
    H: int,
    W: int,
    background=(1.0, 1.0, 1.0),
    antialias: bool = True,
    splats: dict | None = None,  # the frames' Gaussians (means [B,G,3], quats, scales, opacities, colors; antialiased, supersample)
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rgb uint8 [B,H,W,3], normal map uint8 [B,H,W,3], the RGB's coverage float32 [B,H,W]) over `background`.
    RGB is the mesh with `colors` (coverage: the mesh's), or the Gaussians `splats` when given (coverage:
    their alpha); normals are always the mesh's."""
    bg = torch.as_tensor(background, dtype=verts.dtype, device=verts.device)
    with torch.no_grad():
        out = render_mesh(verts, faces, K, world_to_cam, H, W, attrs={"color": colors}, antialias=antialias)
        if splats is not None:
            gs = rasterize_gaussians(splats["means"], splats["quats"], splats["scales"], splats["opacities"],
                                     splats["colors"].clamp(0, 1), K, world_to_cam, H, W, background=bg,
                                     antialiased=bool(splats.get("antialiased", False)),
                                     supersample=int(splats.get("supersample", 1)))
    m = out["mask"][..., None]
    rgb = out["color"] + (1 - m) * bg if splats is None else gs["color"]  # the attribute is premultiplied by coverage
    nrm = normal_colors(out["normals"]) * m + (1 - m) * bg
    cover = out["mask"] if splats is None else gs["alpha"]
    return to_uint8(rgb), to_uint8(nrm), cover.cpu().numpy().astype(np.float32)
