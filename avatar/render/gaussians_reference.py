"""The slow reference of the Gaussian rasteriser (avatar.render.gaussians): 3DGS written out per pixel.

Per view, per pixel and per Gaussian, with explicit matrices and Python loops; autograd gives the backward.
For checking the vectorised rasteriser (tests/unit/test_render_gaussians.py) and timing it against
(benchmarks/gaussians.py) on small scenes, never for rendering.
"""

import torch

from avatar.geometry.rotations import quaternion_to_matrix


def reference_render(means, quats, scales, opacities, colors, K, world_to_cam, H, W, attrs=None, near=0.01):
    """The reference 3DGS forward written out per view, per pixel and per Gaussian (autograd gives the backward).

    EWA projection with explicit matrices (J clamped to 1.3x the field of view, + 0.3 I), conic by matrix
    inverse, camera-z order; per pixel centre (j, i): alpha = min(0.99, o exp(-d^T conic d / 2)), skipped when
    alpha < 1/255 or d^T conic d > 9 (3 sigma), stop before T (1 - alpha) < 1e-4. Returns the same dict keys."""
    B, G = K.shape[0], means.shape[-2]
    views = []
    for v in range(B):
        per = lambda x: x[v] if x.dim() == 3 or (x.dim() == 2 and x.shape[0] == B and x is opacities) else x  # noqa: E731
        mu, q, s, o, col = per(means), per(quats), per(scales), per(opacities), per(colors)
        feats = [col] if attrs is None else [col, per(attrs)]
        R, t = world_to_cam[v, :3, :3], world_to_cam[v, :3, 3]
        fx, sk, cx, fy, cy = K[v, 0, 0], K[v, 0, 1], K[v, 0, 2], K[v, 1, 1], K[v, 1, 2]
        pc = mu @ R.T + t  # [G,3]
        Rq = quaternion_to_matrix(q)
        cov = Rq @ torch.diag_embed(s * s) @ Rq.transpose(1, 2)  # [G,3,3]
        proj = []
        for g in range(G):
            x, y, z = pc[g]
            if z <= near:
                proj.append(None)
                continue
            uv = torch.stack([fx * x / z + sk * y / z + cx, fy * y / z + cy])
            xc = torch.clamp(x / z, -(cx / fx + 0.15 * W / fx), (W - cx) / fx + 0.15 * W / fx) * z
            yc = torch.clamp(y / z, -(cy / fy + 0.15 * H / fy), (H - cy) / fy + 0.15 * H / fy) * z
            J = torch.stack([torch.stack([fx / z, sk / z, -(fx * xc + sk * yc) / z**2]),
                             torch.stack([0 * z, fy / z, -fy * yc / z**2])])  # fmt: skip
            c2 = J @ R @ cov[g] @ R.T @ J.T + 0.3 * torch.eye(2, dtype=mu.dtype)
            f = torch.cat([feats[0][g], z[None], torch.ones(1, dtype=mu.dtype)] + [a[g] for a in feats[1:]])
            proj.append((z, uv, torch.linalg.inv(c2), f))
        order = sorted((g for g in range(G) if proj[g] is not None), key=lambda g: float(proj[g][0].detach()))
        C = 3 + 1 + 1 + (0 if attrs is None else attrs.shape[-1])
        img = [[None] * W for _ in range(H)]
        for i in range(H):
            for j in range(W):
                p = torch.tensor([float(j), float(i)], dtype=mu.dtype)
                T = torch.ones((), dtype=mu.dtype)
                acc = torch.zeros(C, dtype=mu.dtype)
                for g in order:
                    z, uv, conic, f = proj[g]
                    d = uv - p
                    m = d @ conic @ d
                    alpha = torch.clamp(o[g] * torch.exp(-0.5 * m), max=0.99)
                    if m > 9 or alpha < 1 / 255:
                        continue
                    if T * (1 - alpha) < 1e-4:
                        break
                    acc = acc + alpha * T * f
                    T = T * (1 - alpha)
                img[i][j] = acc
        views.append(torch.stack([torch.stack(row) for row in img]))
    img = torch.stack(views)  # [B,H,W,C]
    alpha = img[..., 4]
    out = {"color": img[..., :3], "alpha": alpha, "depth": img[..., 3] / alpha.clamp_min(1e-10)}
    if attrs is not None:
        out["attrs"] = img[..., 5:]
    return out
