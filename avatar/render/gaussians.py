"""Differentiable 3D Gaussian splatting in pure torch (any device), with a gsplat backend on CUDA.

Follows the reference 3DGS rasteriser (Kerbl et al. 2023) with our OpenCV cameras (`avatar.render.camera`):
- EWA projection: Sigma_2D = J W Sigma W^T J^T + 0.3 I (the low-pass dilation), J the Jacobian of the
  pinhole projection at the camera-frame mean, whose x/z and y/z are clamped to 1.3x the field of view
  (as gsplat generalises it to off-centre principal points); conic = Sigma_2D^-1.
- Pixel (i, j) is sampled at its OpenCV centre (u, v) = (j, i). A Gaussian reaches the pixels inside its
  3 sigma ellipse where alpha = min(0.99, o exp(-d^T conic d / 2)) >= 1/255.
- Front to back compositing in camera-z order, w_i = alpha_i T_i, T_i = prod_{j<i} (1 - alpha_j); a pixel stops
  before the first Gaussian that would bring its transmittance below 1e-4 (that one is not blended).
- Every output is a sum of w_i f_i over per-Gaussian features f: colour, camera z (depth), 1 (alpha) and any
  attribute [G,C] or [B,G,C] (e.g. a 2D displacement, giving the flow map).

The torch backend bins each splat's support box into 4x4-pixel tiles, sorts the (tile, splat) pairs
tile-major in depth order and processes tiles whose lists have similar lengths together, as dense
[tiles, splats, pixels] blocks of at most `max_elems` pairs (or one tile's list, when longer): log(o) + power
is a quadratic in the tile-local pixel centre (one matrix product with its monomials), the transmittance one
cumsum along the splats and the blend one batched matrix product. Memory is that bound plus the (tile, splat)
list, at any image size. The backward is hand-written (`_Composite`): with q_j = w_j f_j.g,
d loss / d alpha_i = T_i f_i.g - (sum_{j>i} q_j) / (1 - alpha_i), the suffix sum by one more cumsum (the
reference's back-to-front pass), and pixel sums of the power's gradient times the monomials give each
(tile, splat)'s gradient of mean and conic. Blocks are kept for the backward up to `max_saved` pairs in all
and recomputed there beyond.

Also here: face-anchored Gaussians from a mesh (face centres, tangent frames as quaternions, face-size scales).
"""

from dataclasses import dataclass
import math

import torch

from avatar.geometry.rotations import matrix_to_quaternion, quaternion_to_matrix

ALPHA_MIN = 1.0 / 255.0  # pairs below this alpha are skipped (reference 3DGS)
ALPHA_MAX = 0.99  # alpha clamp (reference 3DGS)
T_MIN = 1e-4  # a pixel stops before its transmittance would fall below this
EXTENT_SIGMA = 3.0  # a Gaussian reaches pixels inside its 3 sigma ellipse
EPS_2D = 0.3  # low-pass dilation of the 2D covariance, pixels^2
_POWER_MIN = -0.5 * EXTENT_SIGMA**2


@dataclass
class Projected:
    """Per-view screen-space Gaussians (all [B,G,...]; differentiable except `valid`)."""

    means2d: torch.Tensor  # [B,G,2] OpenCV pixel coordinates (u, v)
    conics: torch.Tensor  # [B,G,3] (a, b, c) of the inverse 2D covariance [[a, b], [b, c]]
    cov2d: torch.Tensor  # [B,G,3] (xx, xy, yy) of the dilated 2D covariance
    depth: torch.Tensor  # [B,G] camera z
    valid: torch.Tensor  # [B,G] bool: in front of the near plane, positive-definite
    compensation: torch.Tensor  # [B,G] sqrt(det Sigma_2D / det(Sigma_2D + 0.3 I)): the antialiased opacity factor


def _per_view(name: str, x: torch.Tensor, B: int, G: int, trailing: tuple[int, ...]) -> torch.Tensor:
    """x [G,...] or [B,G,...] -> [B,G,...] (a view of x)."""
    if x.dim() == 1 + len(trailing) and x.shape[0] == G:
        return x.expand(B, *x.shape)
    if x.dim() == 2 + len(trailing) and tuple(x.shape[:2]) == (B, G):
        return x
    shape = ",".join(["G", *map(str, trailing)])
    raise ValueError(f"{name}: expected [{shape}] or [B,{shape}] with B={B}, G={G}, got {tuple(x.shape)}")


def project_gaussians(
    means: torch.Tensor,  # [G,3] or [B,G,3] world
    quats: torch.Tensor,  # [G,4] or [B,G,4] (w, x, y, z), any norm
    scales: torch.Tensor,  # [G,3] or [B,G,3] standard deviations (metres)
    K: torch.Tensor,  # [B,3,3]
    world_to_cam: torch.Tensor,  # [B,4,4]
    H: int,
    W: int,
    near: float = 0.01,
) -> Projected:
    """EWA projection of 3D Gaussians into B OpenCV cameras (differentiable)."""
    if K.dim() != 3 or K.shape[1:] != (3, 3) or world_to_cam.shape != (K.shape[0], 4, 4):
        raise ValueError(
            f"project_gaussians: K must be [B,3,3] and world_to_cam [B,4,4], "
            f"got {tuple(K.shape)}, {tuple(world_to_cam.shape)}"
        )
    B, G = K.shape[0], means.shape[-2]
    means = _per_view("means", means, B, G, (3,))
    R = quaternion_to_matrix(_per_view("quats", quats, B, G, (4,)))  # [B,G,3,3]
    L = R * _per_view("scales", scales, B, G, (3,))[..., None, :]  # R S
    dt = means.dtype
    Rw, tw = world_to_cam[:, :3, :3].to(dt), world_to_cam[:, :3, 3].to(dt)
    pc = means @ Rw.transpose(1, 2) + tw[:, None]  # [B,G,3]
    K = K.to(dt)
    fx, s, cx = K[:, 0, 0, None], K[:, 0, 1, None], K[:, 0, 2, None]  # [B,1]
    fy, cy = K[:, 1, 1, None], K[:, 1, 2, None]
    z = pc[..., 2]
    valid = z > near
    zs = torch.where(valid, z, torch.full_like(z, near))
    xn, yn = pc[..., 0] / zs, pc[..., 1] / zs
    means2d = torch.stack([fx * xn + s * yn + cx, fy * yn + cy], -1)  # [B,G,2]
    # The Jacobian is taken at x/z, y/z clamped to 1.3x the field of view (far off-screen splats stay bounded).
    xc = torch.minimum(torch.maximum(xn, -(cx / fx + 0.15 * W / fx)), (W - cx) / fx + 0.15 * W / fx)
    yc = torch.minimum(torch.maximum(yn, -(cy / fy + 0.15 * H / fy)), (H - cy) / fy + 0.15 * H / fy)
    # Sigma_2D = A A^T with A = J W R S (W the camera rotation, R S the Gaussian's rotation times scales):
    # V = W R S for all Gaussians of a view is one matrix product; J has a zero, so A is written out.
    V = torch.einsum("bik,bgkj->bgij", Rw, L)  # [B,G,3,3]
    col = lambda x: (x / zs)[..., None]  # noqa: E731  [B,G,1]
    A0 = col(fx) * V[..., 0, :] + col(s) * V[..., 1, :] - col(fx * xc + s * yc) * V[..., 2, :]  # [B,G,3]
    A1 = col(fy) * V[..., 1, :] - col(fy * yc) * V[..., 2, :]
    xx, xy, yy = (A0 * A0).sum(-1) + EPS_2D, (A0 * A1).sum(-1), (A1 * A1).sum(-1) + EPS_2D
    det = xx * yy - xy * xy
    det_raw = (xx - EPS_2D) * (yy - EPS_2D) - xy * xy
    valid = valid & (det > 0)
    det = torch.where(valid, det, torch.ones_like(det))
    conics = torch.stack([yy / det, -xy / det, xx / det], -1)
    compensation = torch.sqrt(det_raw.clamp_min(0.0) / det)
    return Projected(means2d, conics, torch.stack([xx, xy, yy], -1), z, valid, compensation)


class _Tiles:
    """(tile, splat) lists of the depth-sorted splats, in chunks of tiles with similar list lengths.

    Tiles are ts x ts pixel blocks of the views padded to multiples of ts, numbered (view, tile row, tile
    column). A chunk is a dense [Tc, Kc, ts*ts] block: its tiles' first Kc splats against their pixels
    (shorter lists padded with the dummy splat S, which has zero opacity)."""

    def __init__(self, splats: dict, box: torch.Tensor, B: int, H: int, W: int, ts: int, max_elems: int):
        # splats: "mx", "my", "a", "b", "c", "o" [S+1] detached (row S is the dummy);
        # box [S,5] (x0, x1, y0, y1, view) pixel ranges of the splats, in depth order within each view
        self.splats, self.ts = splats, ts
        dev = box.device
        S = box.shape[0]
        self.nty, self.ntx = -(-H // ts), -(-W // ts)
        self.n_tiles = B * self.nty * self.ntx
        t = box[:, :4] // ts  # [S,4] tile ranges
        nx, ny = t[:, 1] - t[:, 0] + 1, t[:, 3] - t[:, 2] + 1
        n = nx * ny
        sid = torch.repeat_interleave(torch.arange(S, device=dev), n)  # [M] in depth order
        k = torch.arange(sid.shape[0], device=dev) - (n.cumsum(0) - n)[sid]
        nxs = nx[sid]
        tile = (box[sid, 4] * self.nty + t[sid, 2] + k // nxs) * self.ntx + t[sid, 0] + k % nxs
        tile, order = torch.sort(tile, stable=True)  # tile-major, depth order within a tile
        self.sid = sid[order]
        tiles, counts = torch.unique_consecutive(tile, return_counts=True)
        starts = counts.cumsum(0) - counts
        # Chunks: tiles sorted by list length, grouped where the length grows by less than 25%, then split
        # so that no chunk holds more than max_elems pixel-splat pairs.
        by_len = torch.argsort(counts)
        tiles, counts, starts = tiles[by_len], counts[by_len], starts[by_len]
        group = torch.floor(torch.log(counts.double()) / math.log(1.25)).long()
        self.chunks = []
        for g in torch.unique_consecutive(group).tolist():
            idx = (group == g).nonzero()[:, 0]
            Kc = int(counts[idx[-1]])
            per = max(1, max_elems // (ts * ts * Kc))
            for i in range(0, idx.shape[0], per):
                j = idx[i : i + per]
                self.chunks.append((tiles[j], starts[j], counts[j], Kc))
        self.max_chunk = max((c[0].shape[0] * c[3] * ts * ts for c in self.chunks), default=0)
        # Monomials of the tile-local pixel centres [ts*ts, 6]: 1, x, y, x^2, x y, y^2 (row-major pixels).
        r = torch.arange(ts, device=dev, dtype=splats["mx"].dtype)
        py, px = r.repeat_interleave(ts), r.repeat(ts)
        self.basis = torch.stack([torch.ones_like(px), px, py, px * px, px * py, py * py], 1)

    def gather(self, chunk):
        """The chunk's splat ids [Tc,Kc] and their means relative to the tile origin (mx, my) and conics
        (a, b, c), each [Tc,Kc]."""
        tiles, starts, counts, Kc = chunk
        S = self.splats["o"].shape[0] - 1
        k = torch.arange(Kc, device=tiles.device)
        pos = (starts[:, None] + k).clamp_max(self.sid.shape[0] - 1)
        ids = torch.where(k < counts[:, None], self.sid[pos], S)  # [Tc,Kc]
        flat = ids.reshape(-1)
        g = {name: v.index_select(0, flat).reshape(ids.shape) for name, v in self.splats.items()}
        ty, tx = (tiles // self.ntx) % self.nty, tiles % self.ntx
        g["mx"] = g["mx"] - (tx * self.ts).to(g["mx"].dtype)[:, None]
        g["my"] = g["my"] - (ty * self.ts).to(g["my"].dtype)[:, None]
        return ids, g

    def dense(self, chunk, ws: "_Workspace"):
        """Splat ids [Tc,Kc], alpha [Tc,Kc,P] (0 where skipped) and transmittance before each pair [Tc,Kc,P]
        (0 once the pixel has stopped) of a chunk: its tiles' P = ts^2 pixels against their Kc splats."""
        ids, g = self.gather(chunk)
        mx, my, a, b, c, o = g["mx"], g["my"], g["a"], g["b"], g["c"], g["o"]
        shape = (*ids.shape, self.basis.shape[0])
        # log(o) + power as a quadratic in the pixel centre: one matrix product with the monomials.
        coef = torch.stack(
            [-0.5 * a * mx * mx - b * mx * my - 0.5 * c * my * my + torch.log(o), a * mx + b * my, b * mx + c * my,
             -0.5 * a, -b, -0.5 * c], -1)  # [Tc,Kc,6] fmt: skip
        e = torch.matmul(coef, self.basis.T, out=ws("e", shape))  # [Tc,Kc,P] log(o exp(power))
        # Support: alpha >= 1/255 and power >= -4.5 (3 sigma), i.e. e >= max(-ln 255, log(o) - 4.5).
        # Masks are 0/1 floats from heaviside: boolean masking is several times slower on CPU.
        thr = (torch.maximum(torch.log(o), torch.full_like(o, math.log(ALPHA_MIN) - _POWER_MIN)) + _POWER_MIN)[..., None]
        keep = torch.heaviside(e.sub_(thr), ws.one, out=ws("m", shape))
        alpha = e.add_(thr).exp().clamp_max_(ALPHA_MAX).mul_(keep)
        log1m = torch.neg(alpha, out=ws("l", shape)).log1p_()
        incl = torch.cumsum(log1m, 1, out=ws("c", shape))
        live = torch.heaviside(torch.sub(incl, math.log(T_MIN), out=e), ws.one, out=keep)  # T_i (1 - alpha_i) >= 1e-4
        T = torch.sub(incl, log1m).exp_().mul_(live)
        return ids, alpha, T


class _Workspace:
    """Flat buffers reused by every chunk for the big [Tc,Kc,P] temporaries: on CPU a fresh large tensor
    costs page faults worth several arithmetic passes over it."""

    def __init__(self, n: int, like: torch.Tensor):
        self.n, self.like, self.bufs = n, like, {}
        self.one, self.zero = like.new_ones(()), like.new_zeros(())

    def __call__(self, name: str, shape: tuple) -> torch.Tensor:
        if name not in self.bufs:
            self.bufs[name] = self.like.new_empty(self.n)
        return self.bufs[name][: math.prod(shape)].view(shape)


class _Composite(torch.autograd.Function):
    """Front-to-back alpha compositing of the depth-sorted splats: per pixel sum_i w_i f_i, hand-written backward.

    Inputs: means2d [S,2], conics [S,3], opac [S], feats [S,C], box [S,5] -> tile images [n_tiles, ts*ts, C]."""

    @staticmethod
    def forward(ctx, means2d, conics, opac, feats, box, B: int, H: int, W: int, ts: int, max_elems: int, max_saved: int):
        dummy = means2d.new_zeros(1)
        cols = [means2d[:, 0], means2d[:, 1], conics[:, 0], conics[:, 1], conics[:, 2], opac]
        splats = {n: torch.cat([v.detach(), dummy]).contiguous() for n, v in zip(("mx", "my", "a", "b", "c", "o"), cols)}
        tiles = _Tiles(splats, box, B, H, W, ts, max_elems)
        featp = torch.cat([feats, feats.new_zeros(1, feats.shape[1])])  # [S+1,C]
        out = feats.new_zeros(tiles.n_tiles, ts * ts, feats.shape[1])
        saved, n_saved = [], 0
        ws = _Workspace(tiles.max_chunk, feats)
        for chunk in tiles.chunks:
            ids, alpha, T = tiles.dense(chunk, ws)
            f = featp.index_select(0, ids.reshape(-1)).reshape(*ids.shape, -1)  # [Tc,Kc,C]
            w = torch.mul(alpha, T, out=ws("e", alpha.shape))
            out[chunk[0]] = torch.bmm(w.transpose(1, 2), f)
            n_saved += alpha.numel()
            saved.append((ids, alpha, T) if n_saved <= max_saved else None)
        ctx.tiles, ctx.saved = tiles, saved
        ctx.save_for_backward(feats)
        return out

    @staticmethod
    def backward(ctx, g_out):
        (feats,) = ctx.saved_tensors
        tiles = ctx.tiles
        S, C = feats.shape
        featp = torch.cat([feats, feats.new_zeros(1, C)])
        g_geo = feats.new_zeros(S + 1, 6)  # d (mx, my, a, b, c, o)
        g_feat = feats.new_zeros(S + 1, C)
        ws = _Workspace(tiles.max_chunk, feats)
        for chunk, dense in zip(tiles.chunks, ctx.saved):
            ids, alpha, T = dense if dense is not None else tiles.dense(chunk, ws)
            _, g = tiles.gather(chunk)
            flat = ids.reshape(-1)
            gF = g_out.index_select(0, chunk[0])  # [Tc,P,C]
            f = featp.index_select(0, flat).reshape(*ids.shape, C)  # [Tc,Kc,C]
            w = torch.mul(alpha, T, out=ws("w", alpha.shape))
            g_feat.index_add_(0, flat, torch.bmm(w, gF).reshape(-1, C))
            fg = torch.bmm(f, gF.transpose(1, 2), out=ws("fg", alpha.shape))  # [Tc,Kc,P] f_i . d loss / d pixel
            q = w.mul_(fg)
            total = q.sum(1, keepdim=True)
            later = torch.cumsum(q, 1, out=ws("c", alpha.shape)).neg_().add_(total)  # over the pixel's later pairs
            # d loss / d alpha_i = T_i f_i.g - later / (1 - alpha_i); times d alpha / d power = alpha (unclamped).
            # Skipped pairs have alpha = 0 and stopped ones T = 0 = later, so they contribute nothing.
            g_power = fg.mul_(T).sub_(later.div_(torch.neg(alpha, out=w).add_(1))).mul_(alpha)
            g_power.mul_(torch.heaviside(torch.neg(alpha, out=w).add_(ALPHA_MAX), ws.zero, out=later))  # clamped: 0
            M = g_power @ tiles.basis  # [Tc,Kc,6] sums over the pixels of g_power * (1, x, y, x^2, x y, y^2)
            M0, Mx, My, Mxx, Mxy, Myy = M.unbind(-1)
            mx, my, a, b, c = g["mx"], g["my"], g["a"], g["b"], g["c"]
            sx, sy = mx * M0 - Mx, my * M0 - My  # sums of g_power dx, g_power dy (dx = mean - pixel)
            rows = torch.stack(
                [
                    -(a * sx + b * sy),
                    -(b * sx + c * sy),
                    -0.5 * (mx * mx * M0 - 2 * mx * Mx + Mxx),
                    -(mx * my * M0 - mx * My - my * Mx + Mxy),
                    -0.5 * (my * my * M0 - 2 * my * My + Myy),
                    M0 / g["o"].clamp_min(1e-30),
                ],
                -1,
            ).reshape(-1, 6)
            g_geo.index_add_(0, flat, rows)
        ctx.tiles = ctx.saved = None
        return g_geo[:S, :2], g_geo[:S, 2:5], g_geo[:S, 5], g_feat[:S], *([None] * 7)


def _pixel_boxes(proj: Projected, opac: torch.Tensor, H: int, W: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Pixel-centre bounding boxes [B,G,4] (x0, x1, y0, y1) of each splat's support, the ellipse where
    power >= max(-4.5, -ln(255 o)) (3 sigma and alpha >= 1/255), and whether it has any pixel [B,G]."""
    tau = torch.minimum(torch.full_like(opac, -_POWER_MIN), torch.log(255 * opac.clamp_min(1e-30)))  # [B,G]
    r = torch.sqrt(2 * tau.clamp_min(0)[..., None] * proj.cov2d[..., [0, 2]])  # [B,G,2] half extents
    lo, hi = torch.ceil(proj.means2d - r), torch.floor(proj.means2d + r)
    lim = torch.tensor([W - 1, H - 1], dtype=lo.dtype, device=lo.device)
    lo, hi = lo.clamp_min(0), torch.minimum(hi, lim)
    ok = proj.valid & (tau > 0) & (lo <= hi).all(-1)
    lo, hi = lo.long(), hi.long()
    return torch.stack([lo[..., 0], hi[..., 0], lo[..., 1], hi[..., 1]], -1), ok


def rasterize_gaussians(
    means: torch.Tensor,  # [G,3] or [B,G,3] world
    quats: torch.Tensor,  # [G,4] or [B,G,4] (w, x, y, z)
    scales: torch.Tensor,  # [G,3] or [B,G,3] standard deviations
    opacities: torch.Tensor,  # [G] or [B,G] in [0,1]
    colors: torch.Tensor,  # [G,3] or [B,G,3]
    K: torch.Tensor,  # [B,3,3]
    world_to_cam: torch.Tensor,  # [B,4,4]
    H: int,
    W: int,
    attrs: torch.Tensor | None = None,  # [G,C] or [B,G,C]
    background: torch.Tensor | None = None,  # [3] colour behind the splats (default black)
    near: float = 0.01,
    tile: int = 4,
    max_elems: int = 1 << 21,
    max_saved: int = 1 << 23,
    backend: str = "auto",
    antialiased: bool = False,
    supersample: int = 1,
) -> dict:
    """Render B views of G Gaussians. Returns "color" [B,H,W,3], "alpha" [B,H,W], "depth" [B,H,W] (expected
    camera z, sum w z / alpha), "attrs" [B,H,W,C] (sum w a, when attrs is given) and "means2d" [B,G,2].

    Work is done in chunks of `tile` x `tile` pixel tiles of at most `max_elems` (pixel, splat) pairs (about
    30 bytes of temporaries each); at most `max_saved` pairs (8 bytes each) are kept for the backward, later
    chunks are recomputed there. backend: "torch", "gsplat" (CUDA, needs the gsplat package) or "auto" (gsplat when the
    tensors are on CUDA and gsplat imports, else torch). antialiased: scale each opacity by
    sqrt(det Sigma_2D / det(Sigma_2D + 0.3 I)) (Mip-Splatting's compensated low-pass filter, gsplat's
    "antialiased" mode): splats smaller than a pixel keep their energy instead of growing to the dilation's
    size, so silhouettes stay as sharp as the surface's. supersample s > 1: render s x s samples per pixel
    (the cameras' pixel grid refined, the dilation at the samples') and average them, as a camera
    integrates over its pixels; "means2d" stays in the output pixels.
    """
    if backend not in ("auto", "torch", "gsplat"):
        raise ValueError(f"rasterize_gaussians: backend must be 'auto', 'torch' or 'gsplat', got {backend!r}")
    if int(supersample) != supersample or supersample < 1:
        raise ValueError(f"rasterize_gaussians: supersample must be an integer >= 1, got {supersample}")
    if supersample > 1:
        s = int(supersample)
        fine = rasterize_gaussians(means, quats, scales, opacities, colors, supersampled_intrinsics(K, s), world_to_cam,
                                   H * s, W * s, attrs, None, near, tile, max_elems, max_saved, backend, antialiased)
        pool = lambda x: x.reshape(x.shape[0], H, s, W, s, *x.shape[3:]).mean((2, 4))  # noqa: E731
        img = torch.cat([pool(fine["color"]), pool(fine["depth"] * fine["alpha"])[..., None], pool(fine["alpha"])[..., None]]
                        + ([pool(fine["attrs"])] if attrs is not None else []), -1)
        return _outputs(img, attrs is not None, background, (fine["means2d"] + 0.5) / s - 0.5)
    if backend == "gsplat" or (backend == "auto" and means.is_cuda and gsplat_available()):
        return _rasterize_gsplat(means, quats, scales, opacities, colors, K, world_to_cam, H, W, attrs, background, near,
                                 antialiased)
    B, G = K.shape[0], means.shape[-2]
    proj = project_gaussians(means, quats, scales, K, world_to_cam, H, W, near)
    opac = _per_view("opacities", opacities, B, G, ())
    if antialiased:
        opac = opac * proj.compensation
    feats = [_per_view("colors", colors, B, G, (3,)), proj.depth[..., None], torch.ones_like(proj.depth)[..., None]]
    if attrs is not None:
        feats.append(_per_view("attrs", attrs, B, G, (attrs.shape[-1],)))
    feats = torch.cat(feats, -1)  # [B,G,C]
    box, ok = _pixel_boxes(proj, opac.detach(), H, W)
    view = torch.arange(B, device=means.device).repeat_interleave(G)
    # Splats that reach a pixel, view-major and in depth order within a view.
    order = torch.argsort(torch.where(ok, proj.depth.detach(), torch.inf).reshape(-1), stable=True)
    order = order[torch.argsort(view[order], stable=True)]
    order = order[ok.reshape(-1)[order]]
    box = torch.cat([box.reshape(-1, 4)[order], view[order, None]], 1)  # [S,5] (x0, x1, y0, y1, view)
    pick = lambda x: x.reshape(B * G, -1).index_select(0, order)  # noqa: E731  (backward: index_add)
    img = _Composite.apply(
        pick(proj.means2d), pick(proj.conics), pick(opac)[:, 0], pick(feats), box, B, H, W, tile, max_elems, max_saved,
    )  # [n_tiles, tile^2, C]
    nty, ntx = -(-H // tile), -(-W // tile)
    img = img.reshape(B, nty, ntx, tile, tile, -1).permute(0, 1, 3, 2, 4, 5).reshape(B, nty * tile, ntx * tile, -1)
    return _outputs(img[:, :H, :W], attrs is not None, background, proj.means2d)


def supersampled_intrinsics(K: torch.Tensor, s: int) -> torch.Tensor:
    """K [B,3,3] of an image -> the K of the same camera sampled s times finer per side: the pixel centre
    u maps to s (u + 1/2) - 1/2 (OpenCV centres at integers), so every pixel holds s x s sample centres."""
    Ks = K.clone()
    Ks[:, :2] = K[:, :2] * s
    Ks[:, :2, 2] += (s - 1) / 2
    return Ks


def _outputs(img: torch.Tensor, has_attrs: bool, background, means2d) -> dict:
    """img [B,H,W,5+C] = (colour, sum w z, alpha, attrs) -> the output dict."""
    alpha = img[..., 4]
    color = img[..., :3]
    if background is not None:
        color = color + (1 - alpha)[..., None] * torch.as_tensor(background, dtype=img.dtype, device=img.device)
    out = {"color": color, "alpha": alpha, "depth": img[..., 3] / alpha.clamp_min(1e-10), "means2d": means2d}
    if has_attrs:
        out["attrs"] = img[..., 5:]
    return out


def gsplat_available() -> bool:
    """True when CUDA is present and the optional gsplat package imports."""
    if not torch.cuda.is_available():
        return False
    try:
        import gsplat  # noqa: F401
    except ImportError:
        return False
    return True


def _rasterize_gsplat(means, quats, scales, opacities, colors, K, world_to_cam, H, W, attrs, background, near,
                      antialiased=False) -> dict:
    """The same render through gsplat.rasterization (classic or antialiased mode, eps2d 0.3), one call per view.

    gsplat samples pixel (i, j) at (j + 0.5, i + 0.5), so the principal point is shifted by +0.5 to keep
    OpenCV's pixel centres."""
    import gsplat

    B, G = K.shape[0], means.shape[-2]
    means = _per_view("means", means, B, G, (3,))
    quats, scales = _per_view("quats", quats, B, G, (4,)), _per_view("scales", scales, B, G, (3,))
    opac = _per_view("opacities", opacities, B, G, ())
    feats = [_per_view("colors", colors, B, G, (3,))]
    if attrs is not None:
        feats.append(_per_view("attrs", attrs, B, G, (attrs.shape[-1],)))
    feats = torch.cat(feats, -1)  # [B,G,3+C]
    Kg = K.clone()
    Kg[:, :2, 2] += 0.5
    imgs, means2d = [], []
    for b in range(B):
        rgbd, alpha, meta = gsplat.rasterization(
            means[b], quats[b], scales[b], opac[b], feats[b], world_to_cam[b : b + 1], Kg[b : b + 1], W, H,
            near_plane=near, eps2d=EPS_2D, render_mode="RGB+D", rasterize_mode="antialiased" if antialiased else "classic", packed=False,
        )  # fmt: skip
        d = rgbd[0, ..., -1:]
        imgs.append(torch.cat([rgbd[0, ..., :3], d, alpha[0], rgbd[0, ..., 3:-1]], -1))
        means2d.append(meta["means2d"][0] - 0.5)
    return _outputs(torch.stack(imgs), attrs is not None, background, torch.stack(means2d))


# ---------------------------------------------------------------- face-anchored Gaussians


def face_frames(verts: torch.Tensor, faces: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Face centres [...,F,3] and orthonormal frames [...,F,3,3] whose columns are the tangent (along the
    first edge v0 -> v1), the bitangent (normal x tangent) and the unit normal ((v1 - v0) x (v2 - v0)).

    verts [...,V,3], faces [F,3] int64. Differentiable; degenerate faces give NaN frames.
    """
    tri = verts[..., faces, :]  # [...,F,3,3]
    e1, e2 = tri[..., 1, :] - tri[..., 0, :], tri[..., 2, :] - tri[..., 0, :]
    n = torch.nn.functional.normalize(torch.linalg.cross(e1, e2, dim=-1), dim=-1, eps=0.0)
    t = torch.nn.functional.normalize(e1, dim=-1, eps=0.0)
    bt = torch.linalg.cross(n, t, dim=-1)
    return tri.mean(-2), torch.stack([t, bt, n], -1)


def face_quaternions(verts: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """Rotation (w, x, y, z) [...,F,4] taking the Gaussian's local x, y, z to the face's tangent, bitangent, normal."""
    return matrix_to_quaternion(face_frames(verts, faces)[1])


def face_scales(verts: torch.Tensor, faces: torch.Tensor, thickness: float = 0.1) -> torch.Tensor:
    """Initial standard deviations [...,F,3] along (tangent, bitangent, normal): the in-plane ones match the
    second moments of the uniform triangle along the tangent and the bitangent
    (Cov = (1/12) sum_k (v_k - c)(v_k - c)^T); the normal one is `thickness` times their mean."""
    tri = verts[..., faces, :]  # [...,F,3,3]
    centre, frame = face_frames(verts, faces)
    local = (tri - centre[..., None, :]) @ frame  # [...,F,3,3] vertex offsets in (t, b, n)
    sd = torch.sqrt((local[..., :2] ** 2).sum(-2) / 12)  # [...,F,2]
    return torch.cat([sd, thickness * sd.mean(-1, keepdim=True)], -1)


def render_gaussians(gs: dict, K: torch.Tensor, w2c: torch.Tensor, H: int, W: int, attrs=None, background=None,
                     antialiased: bool = False, supersample: int = 1) -> dict:
    """Rasterise a GaussianModel output `gs` (B frames) into cameras K [B,3,3], w2c [B,4,4]."""
    return rasterize_gaussians(gs["means"], gs["quats"], gs["scales"], gs["opacities"], gs["colors"], K, w2c, H, W,
                               attrs=attrs, background=background, antialiased=antialiased, supersample=supersample)
