"""Mesh rasteriser in plain PyTorch, split like nvdiffrast.

1. `rasterize` (no gradient): z-buffer -> per-pixel face id, perspective-correct barycentrics, depth.
2. `interpolate` (differentiable): recomputes the barycentrics of covered pixels from the
   grad-carrying vertices and blends per-vertex attributes.
3. `antialias` (in antialias.py, re-exported here): silhouette gradients.

Pixels are OpenCV (camera.py): pixel (i, j) is sampled at its centre (u, v) = (j, i). Internally
the kernels work in camera.raster_coords (project + 0.5), where that centre is (j + 0.5, i + 0.5)
and pixel (i, j) covers [j, j+1) x [i, i+1); every 2D coordinate below is in that frame. Both windings are
drawn (no back-face culling). Faces with any vertex closer than `near` are culled (no clipping).
"""

from dataclasses import dataclass

import torch

from avatar.geometry.validate import check_mesh
from avatar.render.camera import raster_coords

DEFAULT_CHUNK_PAIRS = 1 << 21  # (face, pixel) candidates handled at once; bounds memory


@dataclass
class Fragments:
    """Per-pixel rasterisation result (no gradient)."""

    face_id: torch.Tensor  # int64 [B,H,W], -1 on background
    bary: torch.Tensor  # float [B,H,W,3], perspective-correct, 0 on background
    depth: torch.Tensor  # float [B,H,W], camera z, 0 on background

    @property
    def shape(self) -> tuple[int, int, int]:
        return tuple(self.face_id.shape)


def check_inputs(verts: torch.Tensor, faces: torch.Tensor, K: torch.Tensor | None = None, name: str = "mesh") -> None:
    """Clear errors for malformed inputs: the mesh verts [B,N,3], faces [F,3] (avatar.geometry.validate), K [B,3,3]."""
    check_mesh(verts, faces, name, numpy=False, batched=True)
    if K is not None and (not isinstance(K, torch.Tensor) or K.dim() != 3 or tuple(K.shape[1:]) != (3, 3) or K.shape[0] != verts.shape[0]):
        raise ValueError(f"K: expected [B,3,3] with B={verts.shape[0]}, got {getattr(K, 'shape', type(K))}")


@torch.no_grad()
def rasterize(
    verts_cam: torch.Tensor,  # [B,N,3] camera frame
    faces: torch.Tensor,  # [F,3] int64
    K: torch.Tensor,  # [B,3,3]
    H: int,
    W: int,
    near: float = 1e-3,
    chunk_pairs: int = DEFAULT_CHUNK_PAIRS,
) -> Fragments:
    """Z-buffer rasterisation at pixel centres; see Fragments. No gradient flows out of it.

    Every face lists the pixels of its bounding box (enumerated in chunks of at most
    `chunk_pairs` (face, pixel) candidates, so a face spanning the whole image costs memory
    O(chunk)), keeps those whose edge functions say the centre is inside (edges inclusive), and
    the closest sample wins (ties: the larger face id).
    """
    check_inputs(verts_cam, faces, K, "rasterize")
    B, N, _ = verts_cam.shape
    F = faces.shape[0]
    dev = verts_cam.device
    faces = faces.long()
    face_id = torch.full((B * H * W,), -1, dtype=torch.long, device=dev)
    bary = torch.zeros(B * H * W, 3, dtype=verts_cam.dtype, device=dev)
    depth = torch.zeros(B * H * W, dtype=verts_cam.dtype, device=dev)
    if F == 0 or B == 0:
        return Fragments(face_id.view(B, H, W), bary.view(B, H, W, 3), depth.view(B, H, W))

    uv = raster_coords(verts_cam, K)  # [B,N,2]
    tri = uv[:, faces]  # [B,F,3,2]
    tz = verts_cam[..., 2][:, faces]  # [B,F,3]
    x0, y0 = tri[..., 0, 0], tri[..., 0, 1]
    x1, y1 = tri[..., 1, 0], tri[..., 1, 1]
    x2, y2 = tri[..., 2, 0], tri[..., 2, 1]
    area = (x1 - x0) * (y2 - y0) - (y1 - y0) * (x2 - x0)  # [B,F], twice the signed area
    xmin = torch.minimum(torch.minimum(x0, x1), x2)
    xmax = torch.maximum(torch.maximum(x0, x1), x2)
    ymin = torch.minimum(torch.minimum(y0, y1), y2)
    ymax = torch.maximum(torch.maximum(y0, y1), y2)
    # Columns j whose centre j+0.5 (raster frame) lies in [xmin, xmax], clamped to the image.
    j0 = torch.ceil(xmin - 0.5).clamp(0, W)
    j1 = torch.floor(xmax - 0.5).clamp(-1, W - 1)
    i0 = torch.ceil(ymin - 0.5).clamp(0, H)
    i1 = torch.floor(ymax - 0.5).clamp(-1, H - 1)
    bw = (j1 - j0 + 1).clamp(min=0)
    bh = (i1 - i0 + 1).clamp(min=0)
    finite = torch.isfinite(tri).all(-1).all(-1)
    ok = (tz.min(-1).values >= near) & finite & (area != 0) & (bw > 0) & (bh > 0)  # [B,F]

    sel = ok.reshape(-1).nonzero()[:, 0]  # flat (b, f) of drawn faces
    if sel.numel() == 0:
        return Fragments(face_id.view(B, H, W), bary.view(B, H, W, 3), depth.view(B, H, W))
    # Per drawn face: vertex coords, 1/z, 1/area, box origin and width, pixel offset of its view.
    fx = torch.stack([x0, y0, x1, y1, x2, y2], -1).reshape(-1, 6)[sel]  # [S,6]
    finvz = (1.0 / tz).reshape(-1, 3)[sel]  # [S,3]
    finva = (1.0 / area).reshape(-1)[sel]  # [S]
    fj0 = j0.reshape(-1)[sel].long()
    fi0 = i0.reshape(-1)[sel].long()
    fbw = bw.reshape(-1)[sel].long()
    fbase = (sel // F) * (H * W)  # [S] first pixel of the face's view
    counts = fbw * bh.reshape(-1)[sel].long()  # [S] candidate pixels per face
    ends = torch.cumsum(counts, 0)
    starts = ends - counts
    total = int(ends[-1])

    pids, fids, zs, bs = [], [], [], []
    for s in range(0, total, chunk_pairs):  # loop over memory chunks, not faces or pixels
        e = min(s + chunk_pairs, total)
        p = torch.arange(s, e, device=dev)
        if s == 0 and e == total:  # one chunk: plain repeat_interleave
            k = torch.repeat_interleave(torch.arange(counts.numel(), device=dev), counts, output_size=total)
        else:
            k = torch.searchsorted(ends, p, right=True)  # [P] face of each candidate
        local = p - starts[k]
        w = fbw[k]
        row = fi0[k] + torch.div(local, w, rounding_mode="floor")
        col = fj0[k] + local % w
        px = col.to(fx.dtype) + 0.5
        py = row.to(fx.dtype) + 0.5
        c = fx[k]  # [P,6]
        ax, ay, bx, by, cx, cy = c.unbind(-1)
        inva = finva[k]
        b0 = ((cx - bx) * (py - by) - (cy - by) * (px - bx)) * inva  # edge v1->v2, weight of v0
        b1 = ((ax - cx) * (py - cy) - (ay - cy) * (px - cx)) * inva
        b2 = ((bx - ax) * (py - ay) - (by - ay) * (px - ax)) * inva
        inside = (b0 >= 0) & (b1 >= 0) & (b2 >= 0)
        idx = inside.nonzero()[:, 0]
        if idx.numel() == 0:
            continue
        kk = k[idx]
        bb = torch.stack([b0[idx], b1[idx], b2[idx]], -1)  # [M,3] screen-space
        iz = finvz[kk]  # [M,3]
        wz = bb * iz
        invz = wz.sum(-1)
        pids.append(fbase[kk] + row[idx] * W + col[idx])
        fids.append(kk)
        zs.append(1.0 / invz)
        bs.append(wz / invz[:, None])  # perspective-correct
    if not pids:
        return Fragments(face_id.view(B, H, W), bary.view(B, H, W, 3), depth.view(B, H, W))
    pid = torch.cat(pids)
    kk = torch.cat(fids)
    z = torch.cat(zs)
    bpc = torch.cat(bs)

    zbuf = torch.full((B * H * W,), float("inf"), dtype=z.dtype, device=dev)
    zbuf.scatter_reduce_(0, pid, z, reduce="amin", include_self=True)
    win = z == zbuf[pid]
    gid = sel[kk]  # flat (b, f) id, unique per drawn face
    best = torch.full((B * H * W,), -1, dtype=torch.long, device=dev)
    best.scatter_reduce_(0, pid[win], gid[win], reduce="amax", include_self=True)
    final = win & (gid == best[pid])
    fp = pid[final]
    face_id[fp] = gid[final] % F
    bary[fp] = bpc[final]
    depth[fp] = z[final]
    return Fragments(face_id.view(B, H, W), bary.view(B, H, W, 3), depth.view(B, H, W))


def pixel_barycentrics(
    frags: Fragments,
    verts_cam: torch.Tensor,  # [B,N,3]
    faces: torch.Tensor,  # [F,3]
    K: torch.Tensor,  # [B,3,3]
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Differentiable perspective-correct barycentrics of the covered pixels.

    Returns (pix [M] flat index into B*H*W, vid [M,3] flat vertex index into B*N,
    w [M,3] weights carrying gradients to verts_cam).
    """
    check_inputs(verts_cam, faces, K, "pixel_barycentrics")
    B, H, W = frags.face_id.shape
    N = verts_cam.shape[1]
    if B != verts_cam.shape[0]:
        raise ValueError(f"frags: batch {B} does not match verts_cam batch {verts_cam.shape[0]}")
    fid = frags.face_id.reshape(-1)
    pix = (fid >= 0).nonzero()[:, 0]  # [M]
    f = fid[pix]
    b = torch.div(pix, H * W, rounding_mode="floor")
    rem = pix - b * (H * W)
    row = torch.div(rem, W, rounding_mode="floor")
    col = rem - row * W
    vid = faces.long()[f] + (b * N)[:, None]  # [M,3]
    uv = raster_coords(verts_cam, K).reshape(B * N, 2)
    z = verts_cam[..., 2].reshape(B * N)
    t = uv[vid]  # [M,3,2]
    px = col.to(t.dtype) + 0.5
    py = row.to(t.dtype) + 0.5
    ax, ay = t[:, 0, 0], t[:, 0, 1]
    bx, by = t[:, 1, 0], t[:, 1, 1]
    cx, cy = t[:, 2, 0], t[:, 2, 1]
    w0 = (cx - bx) * (py - by) - (cy - by) * (px - bx)
    w1 = (ax - cx) * (py - cy) - (ay - cy) * (px - cx)
    w2 = (bx - ax) * (py - ay) - (by - ay) * (px - ax)
    # Screen barycentric / z, renormalised; the 1/area factor cancels.
    wz = torch.stack([w0, w1, w2], -1) / z[vid]  # [M,3]
    w = wz / wz.sum(-1, keepdim=True)
    return pix, vid, w


def interpolate(
    attr: torch.Tensor,  # [B,N,C] or [N,C]
    frags: Fragments,
    verts_cam: torch.Tensor,  # [B,N,3]
    faces: torch.Tensor,  # [F,3]
    K: torch.Tensor,  # [B,3,3]
) -> torch.Tensor:
    """Perspective-correct interpolation of per-vertex attributes -> [B,H,W,C], 0 on background.

    Differentiable w.r.t. attr and verts_cam (through the recomputed barycentrics).
    """
    B, H, W = frags.face_id.shape
    N = verts_cam.shape[1]
    if attr.dim() == 2:
        attr = attr[None].expand(B, -1, -1)
    if attr.dim() != 3 or attr.shape[0] != B or attr.shape[1] != N:
        raise ValueError(f"attr: expected [B={B},N={N},C] or [N,C], got {tuple(attr.shape)}")
    pix, vid, w = pixel_barycentrics(frags, verts_cam, faces, K)
    C = attr.shape[-1]
    a = attr.reshape(B * N, C)[vid]  # [M,3,C]
    vals = (a * w[..., None].to(a.dtype)).sum(1)  # [M,C]
    out = torch.zeros(B * H * W, C, dtype=vals.dtype, device=vals.device)
    return out.index_put((pix,), vals).view(B, H, W, C)


from avatar.render.antialias import antialias  # noqa: E402  (re-export; antialias imports this module)

__all__ = ["Fragments", "rasterize", "interpolate", "pixel_barycentrics", "antialias", "check_inputs"]
