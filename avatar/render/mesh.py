"""Differentiable mesh rendering: masks, normals, depth and per-vertex attributes."""

import torch

from avatar.render.antialias import antialias as antialias_image
from avatar.render.camera import world_to_camera
from avatar.geometry.validate import check_mesh
from avatar.render.raster import check_inputs, interpolate, rasterize


def vertex_normals(verts: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """Area-weighted unit vertex normals [B,N,3] of verts [B,N,3] (or [N,3] -> [N,3]); differentiable.

    Face normal (v1 - v0) x (v2 - v0): outward for counter-clockwise-from-outside winding (trimesh).
    Vertices touched by no (non-degenerate) face get 0.
    """
    squeeze = verts.dim() == 2
    if squeeze:
        verts = verts[None]
    check_mesh(verts, faces, "vertex_normals", numpy=False, batched=True)
    f = faces.long()
    B, N, _ = verts.shape
    tri = verts[:, f]  # [B,F,3,3]
    fn = torch.linalg.cross(tri[:, :, 1] - tri[:, :, 0], tri[:, :, 2] - tri[:, :, 0])  # [B,F,3], |fn| = 2 area
    # Scatter every face normal to its three corners in one index_add over the flattened batch.
    idx = (f.reshape(1, -1) + N * torch.arange(B, device=f.device)[:, None]).reshape(-1)  # [B*3F]
    src = fn[:, :, None, :].expand(B, f.shape[0], 3, 3).reshape(-1, 3)
    n = torch.zeros(B * N, 3, dtype=verts.dtype, device=verts.device).index_add(0, idx, src).view(B, N, 3)
    n = n / n.norm(dim=-1, keepdim=True).clamp_min(1e-20)
    return n[0] if squeeze else n


def shade_lambert(
    albedo: torch.Tensor,  # [B,H,W,3]
    normals: torch.Tensor,  # [B,H,W,3] camera frame
    light_dir_cam,  # [3] direction from the surface towards the light, camera frame
    ambient: float = 0.3,
) -> torch.Tensor:
    """albedo * (ambient + (1 - ambient) * max(0, n . l)) -> [B,H,W,3]; l is normalised here.

    E.g. light_dir_cam = (0, 0, -1) is a head light (towards the camera).
    """
    if albedo.shape != normals.shape or albedo.shape[-1] != 3:
        raise ValueError(f"shade_lambert: albedo {tuple(albedo.shape)} and normals {tuple(normals.shape)} must both be [B,H,W,3]")
    l = torch.as_tensor(light_dir_cam, dtype=normals.dtype, device=normals.device).reshape(3)
    l = l / l.norm().clamp_min(1e-12)
    lam = (normals * l).sum(-1, keepdim=True).clamp_min(0.0)
    return albedo * (ambient + (1.0 - ambient) * lam)


def render_mesh(
    verts_world: torch.Tensor,  # [B,N,3]
    faces: torch.Tensor,  # [F,3]
    K: torch.Tensor,  # [B,3,3]
    world_to_cam: torch.Tensor,  # [B,4,4]
    H: int,
    W: int,
    attrs: dict[str, torch.Tensor] | None = None,  # name -> [B,N,C] or [N,C]
    antialias: bool = True,
    near: float = 1e-3,
) -> dict[str, torch.Tensor]:
    """Render a mesh from B views.

    Returns
    - "mask" [B,H,W] float: coverage; antialiased (differentiable w.r.t. the silhouette) when
      `antialias`, else hard 0/1. mask > 0.5 reproduces the hard coverage.
    - "normals" [B,H,W,3]: camera-frame unit normals (interpolated smooth vertex normals,
      renormalised; surfaces facing the camera have negative z), 0 where face_id < 0. With
      `antialias`, occlusion boundaries between two surfaces are blended before renormalising.
    - "depth" [B,H,W]: camera z (differentiable interpolation), 0 on background.
    - "face_id" [B,H,W] int64, -1 on background.
    - every entry of `attrs`, interpolated perspective-correctly -> [B,H,W,C], 0 on background;
      with `antialias` blended across silhouettes like the mask (premultiplied by coverage).
    """
    check_inputs(verts_world, faces, K, "render_mesh")
    if world_to_cam.dim() != 3 or tuple(world_to_cam.shape[1:]) != (4, 4) or world_to_cam.shape[0] != verts_world.shape[0]:
        raise ValueError(f"world_to_cam: expected [B={verts_world.shape[0]},4,4], got {tuple(world_to_cam.shape)}")
    B, N, _ = verts_world.shape
    attrs = dict(attrs or {})
    for name in ("mask", "normals", "depth", "face_id"):
        if name in attrs:
            raise ValueError(f"attrs: name {name!r} is reserved")
    vc = world_to_camera(verts_world, world_to_cam)  # [B,N,3]
    frags = rasterize(vc.detach(), faces, K, H, W, near=near)
    covered = (frags.face_id >= 0).to(vc.dtype)  # [B,H,W]

    chans = [vertex_normals(vc, faces), vc[..., 2:3]]  # normals 3, depth 1
    names, sizes = [], []
    for name, a in attrs.items():
        if a.dim() == 2:
            a = a[None].expand(B, -1, -1)
        if a.dim() != 3 or a.shape[:2] != (B, N):
            raise ValueError(f"attrs[{name!r}]: expected [B={B},N={N},C] or [N={N},C], got {tuple(a.shape)}")
        chans.append(a.to(vc.dtype))
        names.append(name)
        sizes.append(a.shape[-1])
    img = interpolate(torch.cat(chans, -1), frags, vc, faces, K)  # [B,H,W,4+sum C]
    normals, depth, extra = img[..., :3], img[..., 3], img[..., 4:]
    mask = covered
    if antialias:
        aa = antialias_image(torch.cat([covered[..., None], normals, extra], -1), frags, vc, faces, K, near=near)
        mask, normals, extra = aa[..., 0], aa[..., 1:4], aa[..., 4:]
    nn = normals.norm(dim=-1, keepdim=True)
    normals = torch.where(covered[..., None] > 0, normals / nn.clamp_min(1e-12), torch.zeros_like(normals))
    out = {"mask": mask, "normals": normals, "depth": depth, "face_id": frags.face_id}
    for name, piece in zip(names, torch.split(extra, sizes, dim=-1)):
        out[name] = piece
    return out
