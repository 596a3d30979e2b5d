"""Edge antialiasing that gives silhouettes gradients w.r.t. vertex positions (nvdiffrast style).

For every pair of horizontally or vertically adjacent pixels (p, q) with different face ids, the
surface in front (the foreground one of a foreground/background pair, else the one with the
smaller depth) is the occluder and the pixel it covers is `a`, the other `b`. If an occluder
silhouette edge crosses the segment between the two pixel centres at fraction t from a, the
pixel on the far side of the midpoint is blended:

    out[a if t < 0.5 else b] += (0.5 - t) * (c_b - c_a)

which is the box-filtered coverage of a straight edge along that segment. Gradients reach the
edge's vertices through t. An edge counts only for pairs along its dominant direction (steep
edges for horizontal pairs, shallow ones for vertical pairs): counting both nearly doubles the area
gradient. Silhouette edges: boundary edges, edges next to a culled face,
and edges whose neighbour triangle folds over (its opposite vertex projects to the same side of the
edge as ours). Faces the rasteriser culls (a vertex closer than `near`) have none.

2D coordinates here are in camera.raster_coords (OpenCV pixel coordinates + 0.5), where pixel
(i, j) has its centre at (j + 0.5, i + 0.5), like in raster.py.
"""

import torch

from avatar.render.camera import raster_coords

_TOPO_CACHE: list = []  # [(faces tensor, version, opp)]: one entry, keyed on tensor identity


def edge_opposites(faces: torch.Tensor) -> torch.Tensor:
    """For each face edge e = (v_e, v_{e+1}), the vertex of the neighbour face opposite it.

    faces [F,3] -> opp int64 [F,3], -1 for boundary or non-manifold edges (shared by != 2 faces).
    Cached for the last faces tensor seen (by identity and in-place version).
    """
    if _TOPO_CACHE and _TOPO_CACHE[0][0] is faces and _TOPO_CACHE[0][1] == faces._version:
        return _TOPO_CACHE[0][2]
    f = faces.long()
    F = f.shape[0]
    a = f  # [F,3] edge starts
    b = f.roll(-1, dims=1)  # [F,3] edge ends
    o = f.roll(-2, dims=1)  # [F,3] own opposite vertex
    n = int(f.max()) + 1 if F else 1
    key = (torch.minimum(a, b) * n + torch.maximum(a, b)).reshape(-1)  # [3F]
    order = torch.argsort(key, stable=True)
    ks = key[order]
    _, inv, counts = torch.unique_consecutive(ks, return_inverse=True, return_counts=True)
    first = torch.cumsum(counts, 0) - counts  # [G] sorted position of each group's first slot
    pos = torch.arange(ks.numel(), device=f.device)
    pair2 = counts[inv] == 2
    partner = torch.where(pos == first[inv], pos + 1, pos - 1)  # other slot of a 2-group
    opp_sorted = torch.where(pair2, o.reshape(-1)[order[partner.clamp(0, ks.numel() - 1)]], -1)
    opp = torch.empty_like(opp_sorted)
    opp[order] = opp_sorted
    opp = opp.view(F, 3)
    _TOPO_CACHE[:] = [(faces, faces._version, opp)]
    return opp


def _silhouette_background(img, fid, sil_flat, E0, E1, Z0, uvg, faces, B, N, F, H, W):
    """Foreground/background pairs, edge by edge: every silhouette edge lists the pixel pairs of
    its dominant direction that it crosses (rows for steep edges, columns for shallow ones); a
    crossing counts where the inside pixel is covered and the outside one is background, and a
    pair crossed by several edges keeps the one closest to the camera. Returns ([targets], [deltas]).
    """
    dev = img.device
    HW = H * W
    with torch.no_grad():
        ge = sil_flat.reshape(-1).nonzero()[:, 0]  # flat (view, face, edge) of silhouette edges
        if ge.numel() == 0:
            return [], []
        g, e = torch.div(ge, 3, rounding_mode="floor"), ge % 3
        p0, p1 = E0[g, e], E1[g, e]  # [S,2]
        z0, z1 = Z0[g, e], Z0[g, (e + 1) % 3]  # [S] camera depth of the ends
        po = E0[g, (e + 2) % 3]  # own opposite vertex: the triangle's side
        d = p1 - p0
        inside = d[:, 0] * (po[:, 1] - p0[:, 1]) - d[:, 1] * (po[:, 0] - p0[:, 0])  # [S]
        steep = d[:, 1].abs() >= d[:, 0].abs()
        fflat = fid.reshape(-1)
    targets, deltas = [], []
    for axis in (1, 0):  # 1: steep edges cross rows (horizontal pairs); 0: shallow ones, columns
        u_ax, o_ax = (0, 1) if axis == 1 else (1, 0)
        L_o, L_u = (H, W) if axis == 1 else (W, H)  # lines across, extent along
        with torch.no_grad():
            m = steep if axis == 1 else ~steep
            gi, ei, a0, a1, ins = g[m], e[m], p0[m], p1[m], inside[m]
            lo = torch.minimum(a0[:, o_ax], a1[:, o_ax])
            hi = torch.maximum(a0[:, o_ax], a1[:, o_ax])
            k0 = torch.ceil(lo - 0.5).clamp(0, L_o)  # lines with centre in [lo, hi)
            k1 = (torch.ceil(hi - 0.5) - 1).clamp(-1, L_o - 1)
            cnt = (k1 - k0 + 1).clamp(min=0).long()
            if int(cnt.sum()) == 0:
                continue
            sidx = torch.repeat_interleave(torch.arange(cnt.numel(), device=dev), cnt)
            line = k0.long()[sidx] + torch.arange(sidx.numel(), device=dev) - (torch.cumsum(cnt, 0) - cnt)[sidx]
            lc = line.to(a0.dtype) + 0.5
            A, Bq = a0[sidx], a1[sidx]
            sfr = (lc - A[:, o_ax]) / (Bq[:, o_ax] - A[:, o_ax])
            xe = A[:, u_ax] + sfr * (Bq[:, u_ax] - A[:, u_ax])
            lo_px = torch.floor(xe - 0.5)  # pixel whose centre is just before the crossing
            okx = (lo_px >= 0) & (lo_px <= L_u - 2)
            lo_px = lo_px.clamp(0, L_u - 2).long()
            # Which of the two is on the triangle's side.
            cl = torch.empty_like(A)
            cl[:, u_ax] = lo_px.to(A.dtype) + 0.5
            cl[:, o_ax] = lc
            dd = Bq - A
            sl = dd[:, 0] * (cl[:, 1] - A[:, 1]) - dd[:, 1] * (cl[:, 0] - A[:, 0])
            a_low = sl * ins[sidx] > 0
            bview = torch.div(gi[sidx], F, rounding_mode="floor")
            if axis == 1:
                p_low = bview * HW + line * W + lo_px
                step = 1
            else:
                p_low = bview * HW + lo_px * W + line
                step = W
            pa = torch.where(a_low, p_low, p_low + step)
            pb = torch.where(a_low, p_low + step, p_low)
            ok = okx & (fflat[pa] >= 0) & (fflat[pb] < 0)
            idx = ok.nonzero()[:, 0]
            if idx.numel() == 0:
                continue
            # Closest edge per pair (depth of the crossing: 1/z is linear in screen space), ties
            # to the larger candidate index.
            iz = (1 - sfr[idx]) / z0[m][sidx[idx]] + sfr[idx] / z1[m][sidx[idx]]
            key = torch.minimum(pa[idx], pb[idx])  # the pair, along this axis
            zb = torch.full((B * HW,), float("inf"), dtype=iz.dtype, device=dev)
            zb.scatter_reduce_(0, key, 1.0 / iz, reduce="amin", include_self=True)
            idx = idx[(1.0 / iz) == zb[key]]
            key = torch.minimum(pa[idx], pb[idx])  # the pair, along this axis
            best = torch.full((B * HW,), -1, dtype=torch.long, device=dev)
            best.scatter_reduce_(0, key, idx, reduce="amax", include_self=True)
            idx = idx[best[key] == idx]
            sid = sidx[idx]
            gsel, esel = gi[sid], ei[sid]
            pa, pb, lc = pa[idx], pb[idx], lc[idx]
            a_low = a_low[idx]
            ca_u = torch.where(a_low, lo_px[idx], lo_px[idx] + 1).to(A.dtype) + 0.5
        f = faces[gsel % F]
        off = torch.div(gsel, F, rounding_mode="floor") * N
        Ag = uvg[f.gather(1, esel[:, None])[:, 0] + off]  # [R,2] with gradient
        Bg = uvg[f.gather(1, ((esel + 1) % 3)[:, None])[:, 0] + off]
        sg = (lc - Ag[:, o_ax]) / (Bg[:, o_ax] - Ag[:, o_ax])
        xg = Ag[:, u_ax] + sg * (Bg[:, u_ax] - Ag[:, u_ax])
        tt = (xg - ca_u) * torch.where(a_low, 1.0, -1.0).to(xg.dtype)  # fraction from a's centre
        tgt = torch.where(tt.detach() < 0.5, pa, pb)
        deltas.append((0.5 - tt)[:, None].to(img.dtype) * (img[pb] - img[pa]))
        targets.append(tgt)
    return targets, deltas


# Where to look for the occluder's silhouette edge in fg/fg pairs: the triangle at a first, then
# those at a's 4-neighbours and diagonal neighbours.
_NEIGHBOURS = ((0, 0), (-1, 0), (1, 0), (0, -1), (0, 1), (-1, -1), (-1, 1), (1, -1), (1, 1))


def antialias(
    image: torch.Tensor,  # [B,H,W,C]
    frags,  # raster.Fragments
    verts_cam: torch.Tensor,  # [B,N,3]
    faces: torch.Tensor,  # [F,3]
    K: torch.Tensor,  # [B,3,3]
    near: float = 1e-3,
) -> torch.Tensor:
    """Antialiased image [B,H,W,C]; differentiable w.r.t. image and verts_cam.

    Foreground/background pairs are found edge by edge (`_silhouette_background`), so silhouette
    faces smaller than a pixel still count. Foreground/foreground (occlusion) pairs take the
    first silhouette edge of the triangles seen at a and its eight neighbours (a's own first,
    none behind b) that crosses the pair segment along its dominant direction.
    """
    fid = frags.face_id
    B, H, W = fid.shape
    if image.dim() != 4 or tuple(image.shape[:3]) != (B, H, W):
        raise ValueError(f"image: expected [B={B},H={H},W={W},C], got {tuple(image.shape)}")
    if verts_cam.dim() != 3 or verts_cam.shape[0] != B:
        raise ValueError(f"verts_cam: expected [B={B},N,3], got {tuple(verts_cam.shape)}")
    C = image.shape[-1]
    N = verts_cam.shape[1]
    F = faces.shape[0]
    dev = image.device
    opp = edge_opposites(faces)  # [F,3]; before .long(), so the cache also hits for int32 faces
    faces = faces.long()
    img = image.reshape(B * H * W, C)
    HW = H * W

    # Per (view, face, edge) silhouette and orientation flags, without gradient.
    with torch.no_grad():
        uv = raster_coords(verts_cam.detach(), K)  # [B,N,2]
        zc = verts_cam.detach()[..., 2]  # [B,N]
        P0 = uv[:, faces]  # [B,F,3,2] edge starts
        P1 = P0.roll(-1, dims=2)  # edge ends
        Po = P0.roll(-2, dims=2)  # own opposite vertex
        Pn = uv[:, opp.clamp(min=0)]  # [B,F,3,2] neighbour's opposite vertex
        d = P1 - P0

        def side(p):  # edge function of point p w.r.t. (P0, P1)
            return d[..., 0] * (p[..., 1] - P0[..., 1]) - d[..., 1] * (p[..., 0] - P0[..., 0])

        nb_culled = zc[:, opp.clamp(min=0)] < near  # [B,F,3]
        # Faces the rasteriser culls (a vertex closer than `near`) have no silhouette of their own:
        # their projections are mirrored or infinite.
        drawn = (zc[:, faces].min(-1).values >= near) & torch.isfinite(P0).all(-1).all(-1)  # [B,F]
        sil = ((opp < 0) | nb_culled | (side(Po) * side(Pn) >= 0)) & drawn[..., None]  # [B,F,3]
        steep = d[..., 1].abs() >= d[..., 0].abs()  # closer to vertical
        sil_flat = sil.reshape(B * F, 3)
        dominant = {1: steep.reshape(B * F, 3), 0: ~steep.reshape(B * F, 3)}
        E0 = P0.reshape(B * F, 3, 2)
        E1 = P1.reshape(B * F, 3, 2)
        fflat = fid.reshape(-1)
        zflat = frags.depth.reshape(-1)
        sil_px = torch.zeros(B * HW, dtype=torch.bool, device=dev)  # pixel shows a face with a silhouette edge
        cov = fflat >= 0
        bidx = torch.div(torch.arange(B * HW, device=dev), HW, rounding_mode="floor")
        sil_px[cov] = sil_flat.any(-1)[bidx[cov] * F + fflat[cov]]
        sil_near = torch.nn.functional.max_pool2d(sil_px.view(B, 1, H, W).float(), 3, 1, 1).view(-1) > 0
        offs = torch.tensor(_NEIGHBOURS, device=dev)  # [9,2]

    # Grad-carrying pixel positions. Vertices closer than `near` belong to no drawn face and are
    # never read; moving them to z = 1 keeps inf/NaN out of the backward pass (0 * inf).
    in_front = (verts_cam[..., 2:] >= near).detach()  # [B,N,1]
    uvg = raster_coords(torch.where(in_front, verts_cam, torch.ones_like(verts_cam)), K).reshape(B * N, 2)
    targets, deltas = [], []
    for axis in (1, 0):  # 1: horizontal pairs (q = right neighbour), 0: vertical pairs (q = below)
        u_ax, o_ax = (0, 1) if axis == 1 else (1, 0)  # coordinate along / across the pair
        with torch.no_grad():
            fa, fb = (fid[:, :, :-1], fid[:, :, 1:]) if axis == 1 else (fid[:, :-1, :], fid[:, 1:, :])
            ij = (fa != fb).nonzero()  # [M,3] (b, i, j) of p
            if ij.numel() == 0:
                continue
            p = ij[:, 0] * HW + ij[:, 1] * W + ij[:, 2]
            q = p + (1 if axis == 1 else W)
            fp, fq = fflat[p], fflat[q]
            use_p = (fp >= 0) & ((fq < 0) | (zflat[p] <= zflat[q]))
            pa = torch.where(use_p, p, q)  # pixel covered by the occluder
            pb = torch.where(use_p, q, p)
            keep = (fflat[pb] >= 0) & sil_near[pa]  # fg/fg pairs; fg/bg ones come edge by edge below
            pa, pb = pa[keep], pb[keep]
            if pa.numel() == 0:
                continue
            M = pa.numel()
            bi = torch.div(pa, HW, rounding_mode="floor")
            rem = pa - bi * HW
            ra, cola = torch.div(rem, W, rounding_mode="floor"), rem % W
            centre = torch.stack([cola, ra], -1).to(uvg.dtype) + 0.5  # [M,2] (u, v) of a
            sgn = torch.where(pb > pa, 1.0, -1.0).to(uvg.dtype)  # direction a -> b along the axis
            rr, cc = ra[:, None] + offs[:, 0], cola[:, None] + offs[:, 1]  # [M,9]
            inb = (rr >= 0) & (rr < H) & (cc >= 0) & (cc < W)
            cpix = bi[:, None] * HW + rr.clamp(0, H - 1) * W + cc.clamp(0, W - 1)
            cf = fflat[cpix]
            behind = zflat[cpix] > zflat[pb][:, None]
            okc = inb & (cf >= 0) & ~behind  # [M,9]
            cg = bi[:, None] * F + cf.clamp(min=0)  # [M,9] flat (view, face)
            e0, e1 = E0[cg], E1[cg]  # [M,9,3,2]
            den = e1[..., o_ax] - e0[..., o_ax]
            s = (centre[:, None, None, o_ax] - e0[..., o_ax]) / torch.where(den == 0, torch.ones_like(den), den)
            xe = e0[..., u_ax] + s * (e1[..., u_ax] - e0[..., u_ax])
            t = (xe - centre[:, None, None, u_ax]) * sgn[:, None, None]  # [M,9,3]
            cross = okc[..., None] & sil_flat[cg] & (den != 0) & (s >= 0) & (s <= 1) & (t >= 0) & (t <= 1)
            valid = (cross & dominant[axis][cg]).reshape(M, 27)
            has = valid.any(-1)
            k = valid.to(torch.int8).argmax(-1)  # first valid (candidate, edge)
        rows = has.nonzero()[:, 0]
        if rows.numel():
            g = cg[rows, torch.div(k[rows], 3, rounding_mode="floor")]
            e = k[rows] % 3
            f = faces[g % F]  # [R,3]
            off = bi[rows] * N
            A = uvg[f.gather(1, e[:, None])[:, 0] + off]  # [R,2] edge start, with gradient
            Bv = uvg[f.gather(1, ((e + 1) % 3)[:, None])[:, 0] + off]
            c = centre[rows]
            sr = (c[:, o_ax] - A[:, o_ax]) / (Bv[:, o_ax] - A[:, o_ax])
            tt = (A[:, u_ax] + sr * (Bv[:, u_ax] - A[:, u_ax]) - c[:, u_ax]) * sgn[rows]  # [R]
            a_pix, b_pix = pa[rows], pb[rows]
            tgt = torch.where(tt.detach() < 0.5, a_pix, b_pix)
            deltas.append((0.5 - tt)[:, None].to(img.dtype) * (img[b_pix] - img[a_pix]))
            targets.append(tgt)
    t_fb, d_fb = _silhouette_background(img, fid, sil_flat, E0, E1, zc[:, faces].reshape(B * F, 3), uvg, faces, B, N, F, H, W)
    targets += t_fb
    deltas += d_fb
    if not targets:
        return image
    out = img.index_add(0, torch.cat(targets), torch.cat(deltas))
    return out.view(B, H, W, C)
