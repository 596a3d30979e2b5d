"""Vertex colours of a canonical mesh baked from the train frames (the RGB of the LBS avatars).

Each train frame poses the mesh, projects every vertex and keeps those the z-buffer sees (vertex depth within
`depth_tol` of the rendered depth at its pixel, or background there: a silhouette vertex) and that face the camera; their colour is the bilinearly
sampled pixel, weighted by the cosine between the normal and the viewing ray. Vertices no frame sees take
the mean of their neighbours' colours (diffused along the mesh edges). Only train frames are read.
"""

import numpy as np
import torch

from avatar.geometry.operators import vertex_adjacency
from avatar.render.camera import world_to_camera
from avatar.render.mesh import vertex_normals
from avatar.render.visibility import sample_image, visible_vertices


def bake_vertex_colors(
    posed: np.ndarray,  # [T,N,3] world-space meshes of the train frames
    faces: np.ndarray,  # [F,3]
    images: np.ndarray,  # uint8 [T,H,W,3]
    K: np.ndarray,  # [T,3,3]
    world_to_cam: np.ndarray,  # [T,4,4]
    depth_tol: float = 0.01,
    batch: int = 4,
    device=None,
) -> tuple[np.ndarray, np.ndarray]:
    """Colours float32 [N,3] in [0,1] and the seen mask bool [N] (see the module docstring)."""
    T, N, _ = posed.shape
    H, W = images.shape[1:3]
    f = torch.as_tensor(np.asarray(faces), dtype=torch.int64, device=device)
    acc = torch.zeros(N, 3, dtype=torch.float64, device=device)
    wsum = torch.zeros(N, dtype=torch.float64, device=device)
    for s in range(0, T, batch):
        v = torch.as_tensor(posed[s : s + batch], dtype=torch.float32, device=device)
        Kb = torch.as_tensor(K[s : s + batch], dtype=torch.float32, device=device)
        M = torch.as_tensor(world_to_cam[s : s + batch], dtype=torch.float32, device=device)
        vc = world_to_camera(v, M)  # [B,N,3]
        visible, uv = visible_vertices(vc, f, Kb, H, W, depth_tol)
        n = vertex_normals(vc, f)  # [B,N,3] camera frame
        cos = -(n * vc / vc.norm(dim=-1, keepdim=True).clamp_min(1e-9)).sum(-1)  # facing the camera > 0
        w = torch.where(visible, cos.clamp_min(0), torch.zeros_like(cos)).double()  # [B,N]
        img = torch.as_tensor(images[s : s + batch], device=device).float() / 255.0
        rgb = sample_image(img, uv).double()  # [B,N,3]
        acc += (w[..., None] * rgb).sum(0)
        wsum += w.sum(0)
    seen = (wsum > 1e-6).cpu().numpy()
    colors = (acc / wsum.clamp_min(1e-12)[:, None]).cpu().numpy()
    return fill_unseen(colors, seen, faces).astype(np.float32), seen


def fill_unseen(colors: np.ndarray, seen: np.ndarray, faces: np.ndarray, iterations: int = 200) -> np.ndarray:
    """Diffuse colours [N,3] from the `seen` [N] vertices into the others along mesh edges (each step, an
    unseen vertex takes the mean of its filled neighbours); vertices no seen vertex reaches get the mean colour."""
    colors = np.where(seen[:, None], colors, 0.0)
    if not seen.any():
        return np.full_like(colors, 0.5)
    A = vertex_adjacency(faces, len(colors))
    filled = seen.astype(np.float64)
    for _ in range(iterations):
        todo = filled == 0
        if not todo.any():
            break
        count = A @ filled
        grow = todo & (count > 0)
        if not grow.any():
            break
        colors[grow] = (A @ (colors * filled[:, None]))[grow] / count[grow, None]
        filled[grow] = 1.0
    colors[filled == 0] = colors[seen].mean(0)
    return colors
