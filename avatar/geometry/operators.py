"""Discrete differential operators on triangle meshes (scipy sparse, optionally as torch sparse).

Conventions
- verts [n,3] float64, faces [F,3] int64, counter-clockwise seen from outside.
- Gradient G is (3F x n) with **interleaved** rows: row 3f+d is d/dx_d on face f (d = x, y, z in
  world coordinates). For per-vertex positions X [n,3], (G X).reshape(F,3,3)[f, d, c] = dX_c/dx_d,
  so the per-face Jacobian J[f, c, d] = dX_c/dx_d (rows are output coordinates) is the transpose of
  that block. libigl's `igl.grad` stacks blocks (all x rows, then y, then z) instead.
- Laplacians are returned **positive semi-definite** (L = G^T A G = -igl.cotmatrix).
"""

import warnings

import numpy as np
import scipy.sparse as sp
import torch

import igl
from avatar.geometry.validate import check_mesh


def face_normals_areas(verts, faces) -> tuple[np.ndarray, np.ndarray]:
    """Unit face normals [F,3] (zero for degenerate faces) and face areas [F]."""
    v, f = check_mesh(verts, faces)
    cross = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])  # [F,3]
    dbl = np.linalg.norm(cross, axis=1)
    normals = np.divide(cross, dbl[:, None], out=np.zeros_like(cross), where=dbl[:, None] > 0)
    return normals, 0.5 * dbl


def face_areas(verts, faces) -> np.ndarray:
    """Face areas [F] (not double areas)."""
    return face_normals_areas(verts, faces)[1]


def hat_gradients(verts, faces) -> np.ndarray:
    """Per-face gradients of the three hat functions: [F,3(i),3(d)] = d phi_{f_i} / dx_d.

    grad(phi_i) on face f = (n_f x e_i) / (2 a_f), e_i the edge opposite vertex i (ccw).
    Degenerate (zero-area) faces get zeros.
    """
    v, f = check_mesh(verts, faces)
    normals, area = face_normals_areas(v, f)
    p0, p1, p2 = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    edges = np.stack([p2 - p1, p0 - p2, p1 - p0], axis=1)  # [F,3(i),3] edge opposite vertex i
    inv = np.divide(1.0, 2.0 * area, out=np.zeros_like(area), where=area > 0)
    return np.cross(normals[:, None, :], edges) * inv[:, None, None]


def gradient(verts, faces) -> sp.csr_matrix:
    """Per-face gradient operator: csr (3F x n), interleaved rows (row 3f+d = d/dx_d on face f)."""
    v, f = check_mesh(verts, faces)
    nf = len(f)
    grads = hat_gradients(v, f)  # [F,3(i),3(d)]
    rows = np.broadcast_to(3 * np.arange(nf)[:, None, None] + np.arange(3)[None, None, :], (nf, 3, 3))
    cols = np.broadcast_to(f[:, :, None], (nf, 3, 3))
    g = sp.coo_matrix((grads.ravel(), (rows.ravel(), cols.ravel())), shape=(3 * nf, len(v)))
    return g.tocsr()


def igl_grad_interleaved(verts, faces) -> sp.csr_matrix:
    """igl.grad (stacked x/y/z blocks) permuted to the interleaved row layout used here."""
    v, f = check_mesh(verts, faces)
    nf = len(f)
    g = igl.grad(v, f).tocsr()
    perm = (np.arange(3)[None, :] * nf + np.arange(nf)[:, None]).ravel()  # row 3f+d <- d*F+f
    return g[perm]


def poisson_laplacian(grad: sp.spmatrix, areas: np.ndarray) -> sp.csr_matrix:
    """L = G^T A G with A = diag(area) repeated per row triple; equals -cotmatrix (PSD)."""
    a3 = np.repeat(np.asarray(areas, dtype=np.float64), 3)
    return (grad.T @ sp.diags(a3) @ grad).tocsr()


def cotan_laplacian(verts, faces) -> sp.csr_matrix:
    """Positive semi-definite cotangent Laplacian (n x n) = -igl.cotmatrix; rows sum to 0."""
    v, f = check_mesh(verts, faces)
    return (-igl.cotmatrix(v, f)).tocsr()


def voronoi_mass(verts, faces) -> sp.csr_matrix:
    """Diagonal Voronoi (mixed) vertex mass matrix (n x n); unreferenced vertices get 0."""
    v, f = check_mesh(verts, faces)
    return igl.massmatrix(v, f, igl.MASSMATRIX_TYPE_VORONOI).tocsr()


def vertex_adjacency(faces, n_verts: int) -> sp.csr_matrix:
    """Symmetric 0/1 vertex adjacency (n x n) from the triangle edges."""
    f = np.asarray(faces, dtype=np.int64)
    i = np.concatenate([f[:, 0], f[:, 1], f[:, 2]])
    j = np.concatenate([f[:, 1], f[:, 2], f[:, 0]])
    a = sp.coo_matrix((np.ones(len(i)), (i, j)), shape=(n_verts, n_verts)).tocsr()
    a = a + a.T
    a.data[:] = 1.0
    return a.tocsr()


def uniform_laplacian(faces, n_verts: int) -> sp.csr_matrix:
    """Combinatorial (graph) Laplacian D - Adj (n x n), PSD, rows sum to 0."""
    a = vertex_adjacency(faces, n_verts)
    return (sp.diags(np.asarray(a.sum(axis=1)).ravel()) - a).tocsr()


def face_adjacency(faces) -> sp.csr_matrix:
    """Symmetric 0/1 face adjacency (F x F): faces sharing an (undirected) edge."""
    f = np.asarray(faces, dtype=np.int64)
    nf = len(f)
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)  # [3F,2]
    face_of = np.tile(np.arange(nf), 3)
    _, edge_id = np.unique(e, axis=0, return_inverse=True)
    edge_id = edge_id.ravel()
    inc = sp.coo_matrix((np.ones(3 * nf), (face_of, edge_id)), shape=(nf, edge_id.max() + 1)).tocsr()
    adj = (inc @ inc.T).tocsr()
    adj.setdiag(0)
    adj.eliminate_zeros()
    adj.data[:] = 1.0
    return adj


def dual_laplacian(faces) -> sp.csr_matrix:
    """Graph Laplacian of the face adjacency (F x F), PSD: for per-face attributes (colours)."""
    a = face_adjacency(faces)
    return (sp.diags(np.asarray(a.sum(axis=1)).ravel()) - a).tocsr()


def to_torch_sparse(
    matrix: sp.spmatrix,
    device: torch.device | str = "cpu",
    dtype: torch.dtype = torch.float32,
    layout: str = "csr",
) -> torch.Tensor:
    """scipy sparse -> torch sparse ("csr" default, or "coo" coalesced) on `device` with `dtype`."""
    if layout == "csr":
        m = sp.csr_matrix(matrix)
        m.sum_duplicates()
        m.sort_indices()
        with warnings.catch_warnings():  # "Sparse CSR tensor support is in beta state"
            warnings.simplefilter("ignore", UserWarning)
            t = torch.sparse_csr_tensor(
                torch.from_numpy(m.indptr.astype(np.int64)),
                torch.from_numpy(m.indices.astype(np.int64)),
                torch.from_numpy(m.data.astype(np.float64)),
                size=m.shape,
                check_invariants=False,
            )
            return t.to(device=device, dtype=dtype)
    if layout == "coo":
        m = sp.coo_matrix(matrix)
        m.sum_duplicates()
        idx = torch.from_numpy(np.stack([m.row, m.col]).astype(np.int64))
        t = torch.sparse_coo_tensor(
            idx, torch.from_numpy(m.data.astype(np.float64)), size=m.shape, check_invariants=False
        )
        return t.coalesce().to(device=device, dtype=dtype)
    raise ValueError(f"to_torch_sparse: layout must be 'csr' or 'coo', got {layout!r}")


class SparseOperator:
    """A fixed sparse matrix M (m x n) applied to dense tensors, differentiable: x [n,k] -> M x [m,k].

    CPU tensors go through scipy CSR (much faster than torch's CPU sparse kernels); CUDA tensors through
    torch CSR. The backward applies the prebuilt transpose (itself a SparseOperator), so it is
    differentiable any number of times. No gradient flows to M.
    """

    def __init__(self, matrix: sp.spmatrix, device: torch.device | str = "cpu", _transpose=None):
        self.matrix = sp.csr_matrix(matrix, dtype=np.float64)
        self.matrix.sum_duplicates()
        self.matrix.sort_indices()
        self.shape = self.matrix.shape
        self.device = torch.device(device)
        self._cache: dict = {}
        self._transpose = _transpose

    @property
    def T(self) -> "SparseOperator":
        if self._transpose is None:
            self._transpose = SparseOperator(self.matrix.T.tocsr(), self.device, _transpose=self)
        return self._transpose

    def _apply_nograd(self, x: torch.Tensor) -> torch.Tensor:
        key = (x.device.type, x.dtype)
        if x.device.type == "cpu":
            if key not in self._cache:
                self._cache[key] = self.matrix.astype(torch.empty(0, dtype=x.dtype).numpy().dtype)
            out = self._cache[key] @ x.detach().numpy()
            return torch.from_numpy(np.ascontiguousarray(out))
        if key not in self._cache:
            self._cache[key] = to_torch_sparse(self.matrix, x.device, x.dtype, layout="csr")
        return self._cache[key] @ x.detach()

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        """M x for x [n,k] (or [n]) -> [m,k] (or [m]), same dtype and device."""
        if not isinstance(x, torch.Tensor) or x.ndim not in (1, 2) or x.shape[0] != self.shape[1]:
            raise ValueError(f"SparseOperator: x must be [{self.shape[1]},k], got {getattr(x, 'shape', type(x))}")
        if x.ndim == 1:
            return _SparseApply.apply(x[:, None], self)[:, 0]
        return _SparseApply.apply(x, self)


class _SparseApply(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x, op):  # x [n,k]
        ctx.op = op
        return op._apply_nograd(x)

    @staticmethod
    def backward(ctx, grad):  # grad [m,k]
        return _SparseApply.apply(grad.contiguous(), ctx.op.T), None
