"""Mesh subdivision as a sparse stencil matrix (so skin weights follow the vertices), and mesh checks.

One level maps n vertices to n + E (E = unique edges): V' = S V, W' = S W, each face split in 4:
    [a, ab, ca], [ab, b, bc], [ca, bc, c], [ab, bc, ca]   (orientation kept)
"midpoint" leaves old vertices in place and puts new ones at edge midpoints; "loop" uses Loop's
stencils with Warren's even-vertex weight beta = 3/(8n) (3/16 for n = 3), as igl.loop does
(Loop's original beta is available via `loop_rule="loop"`); boundary curves use the cubic
B-spline 1/8, 3/4, 1/8 and edge midpoints.
"""

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from avatar.geometry.validate import check_mesh


def unique_edges(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """edges [E,2] (sorted pairs) and edge_of [F,3]: id of edge (f[k], f[(k+1)%3])."""
    f = np.asarray(faces, dtype=np.int64)
    half = np.stack([f, np.roll(f, -1, axis=1)], axis=-1).reshape(-1, 2)  # [3F,2]
    edges, inv = np.unique(np.sort(half, axis=1), axis=0, return_inverse=True)
    return edges, inv.reshape(len(f), 3)


def loop_beta(valence: np.ndarray, rule: str = "warren") -> np.ndarray:
    """Even-vertex neighbour weight: Loop's original rule, or Warren's 3/(8n) (3/16 for n = 3)."""
    if rule not in ("warren", "loop"):
        raise ValueError(f"subdivide: loop_rule must be 'warren' or 'loop', got {rule!r}")
    n = np.asarray(valence, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        if rule == "warren":
            beta = np.where(n == 3, 3 / 16, 3 / (8 * n))
        else:
            beta = (5 / 8 - (3 / 8 + np.cos(2 * np.pi / n) / 4) ** 2) / n
    return np.where(n > 0, beta, 0.0)


def subdivision_matrix(
    faces, n_verts: int, method: str = "midpoint", loop_rule: str = "warren"
) -> tuple[sp.csr_matrix, np.ndarray]:
    """One subdivision level: (S csr [(n+E) x n], new faces [4F,3])."""
    if method not in ("midpoint", "loop"):
        raise ValueError(f"subdivide: method must be 'midpoint' or 'loop', got {method!r}")
    f = np.asarray(faces, dtype=np.int64)
    edges, edge_of = unique_edges(f)
    ne = len(edges)
    count = np.bincount(edge_of.ravel(), minlength=ne)  # faces per edge
    if method == "loop" and (count > 2).any():
        raise ValueError(f"subdivide: Loop needs an edge-manifold mesh; {(count > 2).sum()} edges have > 2 faces")
    interior = count == 2
    ev = n_verts + np.arange(ne)  # new vertex ids

    if method == "midpoint":
        rows = [np.arange(n_verts), ev, ev]
        cols = [np.arange(n_verts), edges[:, 0], edges[:, 1]]
        vals = [np.ones(n_verts), np.full(ne, 0.5), np.full(ne, 0.5)]
    else:
        # odd (edge) vertices: 3/8 endpoints + 1/8 each opposite vertex (interior), 1/2 endpoints (boundary)
        w_end = np.where(interior, 3 / 8, 1 / 2)
        opp = np.roll(f, -2, axis=1)  # [F,3] vertex opposite edge k
        e_flat = edge_of.ravel()
        rows = [ev, ev, n_verts + e_flat]
        cols = [edges[:, 0], edges[:, 1], opp.ravel()]
        vals = [w_end, w_end, np.where(interior[e_flat], 1 / 8, 0.0)]
        # even (old) vertices
        nbr_i = np.concatenate([edges[:, 0], edges[:, 1]])
        nbr_j = np.concatenate([edges[:, 1], edges[:, 0]])
        valence = np.bincount(nbr_i, minlength=n_verts)
        bnd_e = edges[~interior]
        on_boundary = np.zeros(n_verts, bool)
        on_boundary[bnd_e.ravel()] = True
        beta = loop_beta(valence, loop_rule)
        inner_edge = ~on_boundary[nbr_i]
        diag = np.where(on_boundary, 3 / 4, 1.0 - valence * beta)
        rows += [np.arange(n_verts), nbr_i[inner_edge], bnd_e[:, 0], bnd_e[:, 1]]
        cols += [np.arange(n_verts), nbr_j[inner_edge], bnd_e[:, 1], bnd_e[:, 0]]
        vals += [diag, beta[nbr_i[inner_edge]], np.full(len(bnd_e), 1 / 8), np.full(len(bnd_e), 1 / 8)]

    s = sp.coo_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n_verts + ne, n_verts)
    ).tocsr()
    a, b, c = f[:, 0], f[:, 1], f[:, 2]
    ab, bc, ca = ev[edge_of[:, 0]], ev[edge_of[:, 1]], ev[edge_of[:, 2]]
    new_faces = np.stack(
        [np.stack([a, ab, ca], 1), np.stack([ab, b, bc], 1), np.stack([ca, bc, c], 1), np.stack([ab, bc, ca], 1)], 1
    ).reshape(-1, 3)
    return s, new_faces


def subdivide(verts, faces, levels: int = 1, method: str = "midpoint", weights=None):
    """Subdivide `levels` times. verts [n,3], faces [F,3], weights [n,J] or None.

    Returns (V [n',3] float64, F [4^levels F, 3] int64, W [n',J] (input dtype) or None). Weights go
    through the same stencil S, then are clamped to >= 0 and renormalised to sum to 1 per vertex.
    """
    v, f = check_mesh(verts, faces, "subdivide")
    if levels < 0:
        raise ValueError(f"subdivide: levels must be >= 0, got {levels}")
    w = None
    if weights is not None:
        w_dtype = np.asarray(weights).dtype
        w = np.asarray(weights, dtype=np.float64)
        if w.ndim != 2 or w.shape[0] != len(v):
            raise ValueError(f"subdivide: weights must be [{len(v)},J], got {w.shape}")
    for _ in range(levels):
        s, f = subdivision_matrix(f, len(v), method)
        v = s @ v
        if w is not None:
            w = s @ w
    if w is not None:
        w = np.clip(w, 0.0, None)
        total = w.sum(1, keepdims=True)
        if (total <= 0).any():
            raise ValueError(f"subdivide: {(total <= 0).sum()} vertices end with all-zero weights")
        w = (w / total).astype(w_dtype if w_dtype.kind == "f" else np.float32)
    return v, f, w


def mesh_quality(verts, faces, area_eps: float = 1e-12) -> dict:
    """Topology and degeneracy summary.

    degenerate_faces: repeated indices or area <= area_eps * bbox_diagonal^2; boundary_edges (1 face);
    nonmanifold_edges (> 2 faces); edge_manifold; watertight (edge-manifold, no boundary); oriented
    (no directed edge used twice); components (connected pieces of the edge graph, so faces that share
    only a vertex are one piece); unreferenced_verts.
    """
    v, f = check_mesh(verts, faces, "mesh_quality")
    edges, edge_of = unique_edges(f)
    count = np.bincount(edge_of.ravel(), minlength=len(edges))
    half = np.stack([f, np.roll(f, -1, axis=1)], axis=-1).reshape(-1, 2)
    _, dir_count = np.unique(half, axis=0, return_counts=True)
    cross = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    used = np.unique(f)
    diag = float(np.linalg.norm(v[used].max(0) - v[used].min(0)))
    repeated = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 2] == f[:, 0])
    degenerate = repeated | (0.5 * np.linalg.norm(cross, axis=1) <= area_eps * diag**2)
    adj = sp.coo_matrix(
        (np.ones(2 * len(edges)), (np.r_[edges[:, 0], edges[:, 1]], np.r_[edges[:, 1], edges[:, 0]])),
        shape=(len(v), len(v)),
    )
    _, labels = connected_components(adj, directed=False)
    nonmanifold = int((count > 2).sum())
    boundary = int((count == 1).sum())
    return {
        "n_verts": int(len(v)),
        "n_faces": int(len(f)),
        "degenerate_faces": int(degenerate.sum()),
        "boundary_edges": boundary,
        "nonmanifold_edges": nonmanifold,
        "edge_manifold": nonmanifold == 0,
        "watertight": nonmanifold == 0 and boundary == 0,
        "oriented": bool((dir_count == 1).all()),
        "components": int(len(np.unique(labels[used]))),
        "unreferenced_verts": int(len(v) - len(used)),
    }
