"""Robust skin-weight transfer between meshes (Abdrashitov et al. 2023, "Robust Skin Weights Transfer
via Weight Inpainting").

1. Matching: each target vertex takes the source weights interpolated at its closest surface point.
   It is *matched* when that point is within `dist_ratio` x the target's bounding-box diagonal and the
   interpolated source normal is within `angle_deg` of the target normal (no abs: flipped normals fail).
2. Inpainting: unmatched weights minimise tr(W^T Q W), Q = -L + L M^-1 L (L = cotmatrix, negative
   semi-definite; M = Voronoi mass), with matched rows fixed: Q_uu W_u = -Q_uk W_k (Cholesky). Q 1 = 0,
   so rows still sum to 1; negative values are clamped and rows renormalised.
   A connected component with no matched vertex keeps its closest-point weights (the solve would be
   singular there); those vertices stay False in the returned mask.
3. Optional smoothing of unmatched vertices and their neighbourhood within the distance threshold
   (Jacobi iterations w <- (1 - alpha) w + alpha mean(neighbours)).
"""

import numpy as np
import scipy.sparse as sp
from cholespy import CholeskySolverD, MatrixType
from scipy.sparse.csgraph import connected_components, dijkstra

import igl
from avatar.geometry.validate import check_mesh


def barycentric(points: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Barycentric coordinates [N,3] of points [N,3] w.r.t. triangles tri [N,3(corner),3]."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    v0, v1, v2 = b - a, c - a, points - a
    d00, d01, d11 = (v0 * v0).sum(1), (v0 * v1).sum(1), (v1 * v1).sum(1)
    d20, d21 = (v2 * v0).sum(1), (v2 * v1).sum(1)
    den = d00 * d11 - d01 * d01
    ok = den > 1e-30
    den = np.where(ok, den, 1.0)
    bv = np.where(ok, (d11 * d20 - d01 * d21) / den, 0.0)
    bw = np.where(ok, (d00 * d21 - d01 * d20) / den, 0.0)
    out = np.stack([1.0 - bv - bw, bv, bw], 1)
    return np.clip(out, 0.0, None) / np.clip(out, 0.0, None).sum(1, keepdims=True)


def closest_point_weights(src_v, src_f, src_w, points):
    """Closest-point interpolation: (weights [N,J], normals [N,3], squared distance [N])."""
    sqd, fid, cp = igl.point_mesh_squared_distance(points, src_v, src_f)
    tri = src_f[fid]  # [N,3]
    bary = barycentric(cp, src_v[tri])  # [N,3]
    weights = np.einsum("nk,nkj->nj", bary, src_w[tri])
    vn = igl.per_vertex_normals(src_v, src_f)
    normals = np.einsum("nk,nkd->nd", bary, vn[tri])
    normals /= np.clip(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12, None)
    return weights, normals, sqd


def inpaint_weights(verts, faces, weights, known) -> np.ndarray:
    """Minimise tr(W^T Q W) with W[known] fixed. weights [n,J] (rows of unknowns ignored), known [n] bool.

    Every connected component must contain a known vertex.
    """
    n = len(verts)
    lap = igl.cotmatrix(verts, faces).tocsr()  # negative semi-definite
    mass = igl.massmatrix(verts, faces, igl.MASSMATRIX_TYPE_VORONOI).diagonal()
    inv_m = 1.0 / np.clip(mass, 1e-12 * max(mass.max(), 1e-30), None)
    q = (-lap + lap @ sp.diags(inv_m) @ lap).tocsr()
    q = 0.5 * (q + q.T)
    unknown = np.flatnonzero(~known)
    if len(unknown) == 0:
        return weights.copy()
    k_idx = np.flatnonzero(known)
    q_uu = q[unknown][:, unknown].tocoo()
    rhs = -(q[unknown][:, k_idx] @ weights[k_idx])  # [u,J]
    low = sp.tril(q_uu).tocoo()
    try:
        solver = CholeskySolverD(len(unknown), low.row.astype(np.int32), low.col.astype(np.int32), low.data, MatrixType.COO)
    except ValueError as err:
        raise ValueError(
            "inpaint_weights: Q_uu is not positive definite (a component without known vertices?)"
        ) from err
    rhs = np.ascontiguousarray(rhs, dtype=np.float64)
    sol = np.empty_like(rhs)
    solver.solve(rhs, sol)
    out = weights.astype(np.float64).copy()
    out[unknown] = sol
    assert out.shape == (n, weights.shape[1])
    return out


def _normalise(w: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    w = np.clip(w, 0.0, None)
    total = w.sum(1, keepdims=True)
    bad = total[:, 0] <= 1e-12
    w[bad] = fallback[bad]
    total[bad] = w[bad].sum(1, keepdims=True)
    return w / total


def smooth_weights(verts, faces, weights, seeds: np.ndarray, radius: float, iterations: int = 10, alpha: float = 0.2):
    """Jacobi smoothing of weights [n,J] on seeds and vertices within graph distance `radius` of them."""
    n = len(verts)
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    length = np.linalg.norm(verts[e[:, 0]] - verts[e[:, 1]], axis=1)
    graph = sp.coo_matrix((length, (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
    graph = graph.maximum(graph.T)
    seeds = np.flatnonzero(seeds)
    if len(seeds) == 0:
        return weights
    dist = dijkstra(graph, directed=False, indices=seeds, limit=radius, min_only=True)
    region = np.isfinite(dist)
    adj = graph.copy()
    adj.data[:] = 1.0
    deg = np.asarray(adj.sum(1)).ravel()
    avg = sp.diags(1.0 / np.clip(deg, 1, None)) @ adj
    w = weights.copy()
    for _ in range(iterations):
        w[region] = (1 - alpha) * w[region] + alpha * (avg @ w)[region]
    return w


def transfer_skin_weights(
    src_verts,
    src_faces,
    src_weights,
    dst_verts,
    dst_faces,
    dist_ratio: float = 0.05,
    angle_deg: float = 30.0,
    smooth: bool = False,
    smooth_iterations: int = 10,
    smooth_alpha: float = 0.2,
) -> tuple[np.ndarray, np.ndarray]:
    """Transfer src_weights [n,J] from (src_verts [n,3], src_faces) to (dst_verts [m,3], dst_faces).

    Returns (weights [m,J] in src_weights' float dtype, non-negative, rows sum to 1; matched [m] bool).
    """
    sv, sf = check_mesh(src_verts, src_faces, "src")
    dv, df = check_mesh(dst_verts, dst_faces, "dst")
    sw = np.asarray(src_weights)
    if sw.ndim != 2 or sw.shape[0] != len(sv):
        raise ValueError(f"transfer_skin_weights: src_weights must be [{len(sv)},J], got {sw.shape}")
    if not np.isfinite(sw).all() or (sw < 0).any():
        raise ValueError("transfer_skin_weights: src_weights must be finite and non-negative")
    out_dtype = sw.dtype if sw.dtype.kind == "f" else np.float32
    sw = sw.astype(np.float64)
    unref = len(dv) - len(np.unique(df))
    if unref:
        raise ValueError(f"transfer_skin_weights: dst mesh has {unref} unreferenced vertices; remove them first")

    interp, src_n, sqd = closest_point_weights(sv, sf, sw, dv)
    dst_n = igl.per_vertex_normals(dv, df)
    radius = dist_ratio * igl.bounding_box_diagonal(dv)
    cos = (src_n * dst_n).sum(1)
    matched = (sqd <= radius**2) & (cos >= np.cos(np.radians(angle_deg)))

    # Components without any match keep their closest-point weights (known, but not "matched").
    n = len(dv)
    adj = sp.coo_matrix((np.ones(3 * len(df)), (df.ravel(), np.roll(df, 1, axis=1).ravel())), shape=(n, n))
    _, comp = connected_components(adj, directed=False)
    has_match = np.bincount(comp, weights=matched.astype(float), minlength=comp.max() + 1) > 0
    known = matched | ~has_match[comp]

    w = interp.copy()
    if not known.all():
        w = inpaint_weights(dv, df, interp, known)
    w = _normalise(w, interp)
    if smooth:
        w = smooth_weights(dv, df, w, ~matched, radius, smooth_iterations, smooth_alpha)
        w = _normalise(w, interp)
    return w.astype(out_dtype), matched
