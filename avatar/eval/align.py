"""Rigid alignment of a predicted mesh to a ground-truth mesh (ICP).

The geometry protocol (docs/architecture.md, "Evaluation") aligns each posed reconstruction to the
ground-truth mesh of the same frame before measuring it, because SynWild has no
ground-truth cameras. `align_mesh` samples the predicted surface, runs ICP against the
exact ground-truth *surface* (closest points on triangles, not on a second point
sample, so a perfect copy converges to zero residual) and applies the transform to
the predicted vertices.

Pieces:
- `kabsch(src, dst, with_scale)`: closed-form rigid (or similarity, Umeyama) fit.
- `icp(src_points, dst_points, ...)`: point-to-point ICP against a point set (cKDTree),
  or point-to-plane when `dst_normals` is given.
- `icp_to_mesh(src_points, verts, faces, ...)`: the same loop against a triangle mesh.
- `align_mesh(...)`: sample, ICP to the GT mesh, transform.
- `sample_surface`, `SurfaceQuery`: area-weighted surface samples and exact
  point-to-triangle closest points (libigl AABB tree), shared with `avatar.eval.geometry`.

All arrays are numpy float64 inside; torch or numpy inputs are accepted.
Transforms are [4,4] matrices acting on column vectors: x' = T[:3,:3] @ x + T[:3,3].
"""

from __future__ import annotations

from typing import Callable

import igl
import numpy as np
from scipy.spatial import cKDTree

from avatar.geometry.operators import face_areas, face_normals_areas
from avatar.geometry.validate import check_mesh, check_points


# ----------------------------------------------------------------------------- inputs


def _as_transform(T, name: str) -> np.ndarray:
    a = np.asarray(T.detach().cpu().numpy() if hasattr(T, "detach") else T, dtype=np.float64)
    if a.shape != (4, 4) or not np.isfinite(a).all():
        raise ValueError(f"{name}: expected a finite [4,4] transform, got shape {a.shape}")
    return a


def apply_transform(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """x' = R x + t for points [N,3] with T [4,4] -> [N,3]."""
    return points @ T[:3, :3].T + T[:3, 3]


# ----------------------------------------------------------------------------- surface


def sample_surface(verts, faces, n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Area-weighted uniform samples on a triangle mesh.

    verts [N,3], faces [F,3] -> (points [n,3] float64, face index [n] int64).
    Seeded (numpy default_rng); the same inputs and seed give the same samples.
    """
    v, f = check_mesh(verts, faces, "sample_surface")
    if n < 1:
        raise ValueError(f"sample_surface: n must be >= 1, got {n}")
    area = face_areas(v, f)
    total = area.sum()
    if not total > 0:
        raise ValueError("sample_surface: mesh has zero surface area")
    rng = np.random.default_rng(seed)
    cdf = np.cumsum(area)
    fid = np.searchsorted(cdf, rng.random(n) * cdf[-1], side="right")
    fid = np.minimum(fid, len(f) - 1)
    # uniform point in a triangle: fold the unit square onto the triangle
    u, w = rng.random(n), rng.random(n)
    flip = u + w > 1.0
    u[flip], w[flip] = 1.0 - u[flip], 1.0 - w[flip]
    a, b, c = v[f[fid, 0]], v[f[fid, 1]], v[f[fid, 2]]
    pts = a + u[:, None] * (b - a) + w[:, None] * (c - a)
    return pts, fid.astype(np.int64)


class SurfaceQuery:
    """Exact closest points on a triangle mesh (libigl AABB tree, built once).

    verts [N,3], faces [F,3]. `closest(points [P,3]) -> (sq_dist [P], face [P], closest [P,3])`.
    Note: libigl returns SQUARED distances.
    """

    def __init__(self, verts, faces):
        self.verts, self.faces = check_mesh(verts, faces, "SurfaceQuery")
        self.tree = igl.AABB()
        self.tree.init(self.verts, self.faces)
        self.face_normals = face_normals_areas(self.verts, self.faces)[0]  # [F,3] unit, 0 if degenerate

    def closest(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        p = np.ascontiguousarray(points, dtype=np.float64)
        sqd, fid, c = self.tree.squared_distance(self.verts, self.faces, p)
        return np.asarray(sqd), np.asarray(fid, dtype=np.int64), np.asarray(c)

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Unsquared point-to-surface distance [P]."""
        return np.sqrt(np.maximum(self.closest(points)[0], 0.0))


# ----------------------------------------------------------------------------- closed form


def kabsch(src, dst, with_scale: bool = False, weights=None) -> np.ndarray:
    """Least-squares T [4,4] minimising sum_i w_i |s R src_i + t - dst_i|^2 (Kabsch / Umeyama).

    src, dst [N,3] in correspondence (N >= 3 for a unique rotation); weights [N] >= 0 or None.
    with_scale=False: proper rotation + translation (s = 1). True: similarity (Umeyama 1991),
    T[:3,:3] = s R. Reflections are excluded (det R = +1).
    """
    s = check_points(src, "kabsch src")
    d = check_points(dst, "kabsch dst")
    if s.shape != d.shape:
        raise ValueError(f"kabsch: src {s.shape} and dst {d.shape} must have the same shape")
    if weights is None:
        w = np.full(len(s), 1.0 / len(s))
    else:
        w = np.asarray(weights, dtype=np.float64).reshape(-1)
        if w.shape[0] != len(s) or (w < 0).any() or not w.sum() > 0:
            raise ValueError("kabsch: weights must be [N], non-negative, with a positive sum")
        w = w / w.sum()
    mu_s = w @ s
    mu_d = w @ d
    sc = s - mu_s
    dc = d - mu_d
    cov = (dc * w[:, None]).T @ sc  # [3,3] = sum w d s^T
    U, S, Vt = np.linalg.svd(cov)
    D = np.ones(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        D[2] = -1.0
    R = (U * D) @ Vt
    scale = 1.0
    if with_scale:
        var_s = float(w @ (sc**2).sum(axis=1))
        if not var_s > 0:
            raise ValueError("kabsch: src points are all identical; scale is undefined")
        scale = float((S * D).sum() / var_s)
    T = np.eye(4)
    T[:3, :3] = scale * R
    T[:3, 3] = mu_d - scale * R @ mu_s
    return T


def _rodrigues(omega: np.ndarray) -> np.ndarray:
    """Axis-angle [3] -> rotation [3,3]."""
    theta = float(np.linalg.norm(omega))
    if theta < 1e-12:
        return np.eye(3)
    k = omega / theta
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(theta) * Kx + (1 - np.cos(theta)) * Kx @ Kx


def point_to_plane_step(src: np.ndarray, dst: np.ndarray, normals: np.ndarray,
                        weights: np.ndarray | None = None) -> np.ndarray:
    """One linearised point-to-plane step: T [4,4] minimising sum w ((R p + t - q) . n)^2.

    src, dst, normals [N,3] in correspondence. Small-angle linearisation R ~ I + [omega]x,
    solved by least squares, then re-orthonormalised with Rodrigues.
    """
    w = np.ones(len(src)) if weights is None else weights
    c = np.cross(src, normals)  # [N,3]
    A = np.concatenate([c, normals], axis=1)  # [N,6]
    r = ((dst - src) * normals).sum(axis=1)  # [N]
    sw = np.sqrt(w)
    x, *_ = np.linalg.lstsq(A * sw[:, None], r * sw, rcond=None)
    T = np.eye(4)
    T[:3, :3] = _rodrigues(x[:3])
    T[:3, 3] = x[3:]
    return T


# ----------------------------------------------------------------------------- ICP


def _icp_loop(src: np.ndarray, correspond: Callable, init, max_iters: int, tol: float,
              with_scale: bool, trim: float, max_distance: float | None,
              point_to_plane: bool, rtol: float = 0.0) -> tuple[np.ndarray, dict]:
    """Shared ICP iteration. correspond(points [N,3]) -> (targets [N,3], normals [N,3] | None, dist [N])."""
    if max_iters < 1:
        raise ValueError(f"icp: max_iters must be >= 1, got {max_iters}")
    if rtol < 0:
        raise ValueError(f"icp: rtol must be >= 0, got {rtol}")
    if not 0.0 < trim <= 1.0:
        raise ValueError(f"icp: trim must be in (0, 1], got {trim}")
    if point_to_plane and with_scale:
        raise ValueError("icp: point-to-plane does not estimate scale; use point-to-point with with_scale=True")
    T = np.eye(4) if init is None else _as_transform(init, "icp init")
    extent = float(np.sqrt(((src - src.mean(0)) ** 2).sum(1).mean())) or 1.0
    history = []
    converged = False
    n_keep = len(src)
    it = 0
    for it in range(1, max_iters + 1):
        cur = apply_transform(T, src)
        tgt, nrm, dist = correspond(cur)
        keep = np.isfinite(dist)
        if max_distance is not None:
            keep &= dist <= max_distance
        if trim < 1.0:
            k = max(3, int(np.ceil(trim * keep.sum())))
            if k < keep.sum():
                thresh = np.partition(np.where(keep, dist, np.inf), k - 1)[k - 1]
                keep &= dist <= thresh
        n_keep = int(keep.sum())
        if n_keep < 3:
            raise ValueError(f"icp: only {n_keep} correspondences left after rejection "
                             f"(max_distance={max_distance}, trim={trim}); meshes too far apart?")
        rmse = float(np.sqrt(np.mean(dist[keep] ** 2)))
        history.append(rmse)
        if rtol > 0 and len(history) > 1 and history[-2] - rmse < rtol * rmse:
            converged = True  # the last step improved the RMS distance by less than rtol
            if rmse > history[-2]:  # or made it worse: keep the transform before it
                T, rmse = T_prev, history[-2]
            break
        T_prev = T
        if point_to_plane:
            dT = point_to_plane_step(cur[keep], tgt[keep], nrm[keep])
        else:
            dT = kabsch(cur[keep], tgt[keep], with_scale=with_scale)
        T = dT @ T
        # size of the step: how far it moves a point at the RMS radius of the source
        step = np.linalg.norm(dT[:3, :3] - np.eye(3)) * extent + np.linalg.norm(dT[:3, 3])
        if step < tol:
            converged = True
            break
    info = {"iterations": it, "converged": converged, "rmse": rmse,
            "rmse_history": history, "n_inliers": n_keep}
    return T, info


def icp(src_points, dst_points, init=None, max_iters: int = 50, tol: float = 1e-6,
        with_scale: bool = False, trim: float = 1.0, max_distance: float | None = None,
        dst_normals=None, rtol: float = 0.0) -> tuple[np.ndarray, dict]:
    """Rigid ICP of a point set onto another point set.

    src_points [N,3], dst_points [M,3]; init [4,4] or None (identity).
    Closest points come from a cKDTree on dst. Point-to-point with a Kabsch step by default
    (with_scale=True adds a uniform scale, Umeyama); point-to-plane when dst_normals [M,3]
    is given. Outlier rejection: pairs farther than max_distance are dropped, then only the
    `trim` fraction of closest pairs is kept (trimmed ICP). Stops when a step moves points by
    less than tol (metres at the RMS radius of src), when a step improved the RMS distance of the kept
    pairs by less than rtol times that distance (relative; 0 = never: point-to-plane ICP on curved
    surfaces keeps sliding along them with steps above tol once the distance has converged), or after
    max_iters.
    Returns (T [4,4] mapping src onto dst, info dict: iterations, converged, rmse,
    rmse_history (per iteration, before that iteration's step), n_inliers).
    """
    src = check_points(src_points, "icp src_points")
    dst = check_points(dst_points, "icp dst_points")
    nrm = None
    if dst_normals is not None:
        nrm = check_points(dst_normals, "icp dst_normals")
        if nrm.shape != dst.shape:
            raise ValueError(f"icp: dst_normals {nrm.shape} must match dst_points {dst.shape}")
        nrm = nrm / np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
    tree = cKDTree(dst)

    def correspond(p):
        d, i = tree.query(p, k=1)
        return dst[i], (nrm[i] if nrm is not None else None), d

    return _icp_loop(src, correspond, init, max_iters, tol, with_scale, trim, max_distance,
                     point_to_plane=nrm is not None, rtol=rtol)


def icp_to_mesh(src_points, verts, faces, init=None, max_iters: int = 50, tol: float = 1e-6,
                with_scale: bool = False, trim: float = 1.0, max_distance: float | None = None,
                point_to_plane: bool | None = None, query: SurfaceQuery | None = None, rtol: float = 0.0
                ) -> tuple[np.ndarray, dict]:
    """Rigid ICP of a point set onto a triangle mesh surface (exact closest points).

    src_points [N,3]; verts [M,3], faces [F,3] (or a prebuilt `query`).
    point_to_plane: None -> point-to-plane (face normal of the closest triangle) unless
    with_scale, which needs point-to-point. Other arguments and returns as in `icp`.
    """
    src = check_points(src_points, "icp src_points")
    q = query if query is not None else SurfaceQuery(verts, faces)
    plane = (not with_scale) if point_to_plane is None else point_to_plane

    def correspond(p):
        sqd, fid, c = q.closest(p)
        return c, q.face_normals[fid], np.sqrt(np.maximum(sqd, 0.0))

    return _icp_loop(src, correspond, init, max_iters, tol, with_scale, trim, max_distance,
                     point_to_plane=plane, rtol=rtol)


def align_mesh(pred_verts, pred_faces, gt_verts, gt_faces, n_samples: int = 10000, seed: int = 0,
               init=None, max_iters: int = 50, tol: float = 1e-6, with_scale: bool = False,
               trim: float = 1.0, max_distance: float | None = None,
               return_info: bool = False):
    """Rigidly align a predicted mesh to the GT mesh by ICP.

    pred_verts [N,3], pred_faces [F,3], gt_verts [M,3], gt_faces [G,3].
    Samples n_samples area-weighted points on the prediction (seeded), runs `icp_to_mesh`
    against the GT surface, applies the transform to all predicted vertices.
    Returns (aligned pred verts [N,3] float64, T [4,4]) and the ICP info dict when return_info.
    """
    pv, pf = check_mesh(pred_verts, pred_faces, "pred")
    pts, _ = sample_surface(pv, pf, n_samples, seed)
    T, info = icp_to_mesh(pts, gt_verts, gt_faces, init=init, max_iters=max_iters, tol=tol,
                          with_scale=with_scale, trim=trim, max_distance=max_distance)
    out = apply_transform(T, pv)
    return (out, T, info) if return_info else (out, T)
