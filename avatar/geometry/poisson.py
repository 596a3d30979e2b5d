"""Screened Poisson solve from per-face Jacobians (paper Eq. 3-4), differentiable.

    min_Phi  sum_f a_f |grad_f Phi - J_f|^2 + lam |Phi - V|_S^2
    =>  (L + lam S) Phi = G^T A J + lam S V,      L = G^T A G = -cotmatrix

Screening normalisation (`screen`):
- "normalized" (default): S = (2 pi)^2 M / A, M the Voronoi vertex mass and A the mesh's total
  area. Both terms are then areas times dimensionless quantities, so lam is a pure number that
  means the same at any face count and in any length unit: a deformation of wavelength w (a plane
  wave on a flat patch) keeps 1 / (1 + lam w^2 / A) of itself, i.e. half at w = sqrt(A / lam).
  On a body (A ~ 1.7 m^2) lam = 5 (coarse) halves a wave of about 58 cm, lam = 1 (fine) one of about
  1.3 m. Short (wrinkle) scales follow J, while the body-scale shapes that monocular images constrain
  poorly stay near the rest shape (experiments/poisson_recovery.py measures it on meshes).
- "identity": S = I (the paper taken literally). On a uniform mesh I ~ M / (mean vertex area), so
  the held wavelength scales with the edge length: finer meshes are screened more strongly and
  lam = 5 freezes body-scale deformation on our meshes.
- "mass": S = M, lam in 1/length^2 (resolution independent, unit dependent).
lam = 0 is plain (unscreened) Poisson: the translation null space of each connected component is
pinned (one vertex held by a penalty, which a translation satisfies at no cost, so the minimiser is
exact), then each component's area-weighted mean is set to the rest mean.

The system matrix is factored once per mesh with cholespy
(CHOLMOD on the CPU; CUDA triangular solves when the device is CUDA). The solve is an autograd
Function whose backward is one more solve with the same factor (the matrix is symmetric), so it
is differentiable any number of times. Frames are solved together as one multi-RHS solve.

Jacobian convention: J[..., f, c, d] = dPhi_c / dx_d (rows are output coordinates), the same as
`operators.gradient`'s interleaved layout transposed. Only the tangent part of J matters: J and
J (I - n n^T) give the same right-hand side.
"""

import numpy as np
import scipy.sparse as sp
import torch
from cholespy import CholeskySolverD, MatrixType
from scipy.sparse.csgraph import connected_components

from avatar.geometry import operators
from avatar.geometry.validate import check_mesh

# cholespy's CUDA solver handles at most this many right-hand sides per call.
CUDA_MAX_RHS = 128

# screen="normalized": S = SCREEN_SCALE * M / total area (see the module docstring).
SCREEN_SCALE = (2 * np.pi) ** 2
SCREENS = ("normalized", "identity", "mass")


class CholeskyFactor:
    """A prefactored sparse SPD matrix (cholespy CholeskySolverD) on a device.

    Not picklable (cholespy objects cannot be serialised): rebuild it where it is used.
    """

    def __init__(self, matrix: sp.spmatrix, device: torch.device | str = "cpu", name: str = "matrix"):
        m = sp.csr_matrix(matrix, dtype=np.float64)
        if m.shape[0] != m.shape[1]:
            raise ValueError(f"CholeskyFactor: {name} must be square, got {m.shape}")
        asym = abs(m - m.T).max() if m.nnz else 0.0
        scale = abs(m).max() if m.nnz else 1.0
        if asym > 1e-10 * max(scale, 1e-300):
            raise ValueError(f"CholeskyFactor: {name} is not symmetric (max |M - M^T| = {asym:.3g})")
        self.device = torch.device(device)
        if self.device.type == "cuda" and (self.device.index or 0) != 0:
            raise ValueError(
                f"CholeskyFactor: cholespy always uses CUDA device 0, got {self.device}; "
                "select the GPU with CUDA_VISIBLE_DEVICES instead"
            )
        self.n = m.shape[0]
        # CHOLMOD reads only the lower triangle (stype=-1): never pass an upper-triangle-only matrix.
        low = sp.tril(m).tocoo()
        rows = torch.from_numpy(low.row.astype(np.int32)).to(self.device)
        cols = torch.from_numpy(low.col.astype(np.int32)).to(self.device)
        vals = torch.from_numpy(low.data.astype(np.float64)).to(self.device)
        try:
            self.solver = CholeskySolverD(self.n, rows, cols, vals, MatrixType.COO)
        except ValueError as err:
            raise ValueError(f"CholeskyFactor: {name} ({self.n}x{self.n}) is not positive definite") from err

    def __reduce__(self):
        raise TypeError("CholeskyFactor cannot be pickled (cholespy factor); rebuild it from the mesh")

    def solve(self, b: torch.Tensor) -> torch.Tensor:
        """x = M^-1 b for b [n] or [n,k] (no autograd; see `cholesky_solve`). Returns b's dtype."""
        if b.ndim not in (1, 2) or b.shape[0] != self.n:
            raise ValueError(f"CholeskyFactor.solve: b must be [{self.n}] or [{self.n},k], got {tuple(b.shape)}")
        if b.device != self.device and not (b.device.type == self.device.type == "cuda"):
            raise ValueError(f"CholeskyFactor.solve: b is on {b.device}, the factor on {self.device}")
        out_dtype = b.dtype
        vec = b.ndim == 1
        if vec:
            b = b[:, None]
        k = b.shape[1]
        # One copy does the dtype conversion and makes the layout C-contiguous (cholespy needs both).
        b64 = torch.empty((self.n, k), dtype=torch.float64, device=self.device)
        b64.copy_(b.detach())
        chunk = CUDA_MAX_RHS if self.device.type == "cuda" else max(k, 1)
        x = torch.empty_like(b64)
        if k <= chunk:
            self.solver.solve(b64, x)
        else:
            for s in range(0, k, chunk):
                bc = b64[:, s : s + chunk].contiguous()
                xc = torch.empty_like(bc)
                self.solver.solve(bc, xc)
                x[:, s : s + chunk] = xc
        if vec:
            x = x[:, 0]
        return x.to(out_dtype)


class _CholeskySolve(torch.autograd.Function):
    @staticmethod
    def forward(ctx, b, factor):  # b [n,k]
        ctx.factor = factor
        return factor.solve(b)

    @staticmethod
    def backward(ctx, grad):  # grad [n,k]
        # M symmetric: d(M^-1 b)/db^T g = M^-1 g. `apply` again keeps it twice differentiable.
        return _CholeskySolve.apply(grad, ctx.factor), None


def cholesky_solve(b: torch.Tensor, factor: CholeskyFactor) -> torch.Tensor:
    """Differentiable x = M^-1 b for b [n], [n,k] or batched [B,n,k] (folded into one multi-RHS solve)."""
    if b.ndim == 3:
        bsz, n, k = b.shape
        x = _CholeskySolve.apply(b.permute(1, 0, 2).reshape(n, bsz * k), factor)  # [n,B*k]
        return x.reshape(n, bsz, k).permute(1, 0, 2)
    if b.ndim == 1:
        return _CholeskySolve.apply(b[:, None], factor)[:, 0]
    return _CholeskySolve.apply(b, factor)


class ScreenedPoisson:
    """Prefactored screened Poisson system of one mesh: J [B,F,3,3] -> Phi [B,n,3].

    verts [n,3] rest positions V, faces [F,3], lam >= 0 the screening weight lambda_Phi
    (paper: 5 coarse, 1 fine; 0 = plain Poisson with the translations pinned), screen the
    normalisation of S (module docstring). device: where the factor and the per-face operators
    live; inputs must be on it. Output dtype follows J.
    """

    def __init__(
        self,
        verts,
        faces,
        lam: float,
        screen: str = "normalized",
        device: torch.device | str | None = None,
    ):
        v, f = check_mesh(verts, faces, "ScreenedPoisson")
        if not (np.isfinite(lam) and lam >= 0):
            raise ValueError(f"ScreenedPoisson: lam must be >= 0 (0 = plain Poisson), got {lam}")
        if screen not in SCREENS:
            raise ValueError(f"ScreenedPoisson: screen must be one of {SCREENS}, got {screen!r}")
        if device is None:
            device = verts.device if isinstance(verts, torch.Tensor) else "cpu"
        self.device = torch.device(device)
        self.lam = float(lam)
        self.screen = screen
        self.n_verts, self.n_faces = len(v), len(f)

        self.grad = operators.gradient(v, f)  # csr [3F,n], interleaved rows
        self.areas = operators.face_areas(v, f)  # [F]
        self.laplacian = operators.poisson_laplacian(self.grad, self.areas)  # [n,n] PSD
        mass = operators.voronoi_mass(v, f).diagonal()  # [n]
        self._mean_weights = None
        if self.lam == 0:
            # Plain Poisson: pin one vertex per connected component (diag weight ~ L's scale).
            n_comp, label = connected_components(operators.vertex_adjacency(f, len(v)), directed=False)
            pins = np.unique(label, return_index=True)[1]
            weights = np.zeros(len(v))
            weights[pins] = self.laplacian.diagonal().mean()
            self._component = torch.from_numpy(label.astype(np.int64)).to(self.device)  # [n]
            self._n_components = n_comp
            self._mean_weights = mass
        elif screen == "identity":
            weights = self.lam * np.ones(len(v))
        else:
            if (mass <= 0).any():
                raise ValueError(
                    f"ScreenedPoisson: {(mass <= 0).sum()} vertices have zero mass (unreferenced?); "
                    "remove them or use screen='identity'"
                )
            scale = SCREEN_SCALE / self.areas.sum() if screen == "normalized" else 1.0
            weights = self.lam * scale * mass
        self.screen_weights = weights  # [n] the diagonal of lam S (or the pins)
        self.system = (self.laplacian + sp.diags(weights)).tocsr()
        self.factor = CholeskyFactor(self.system, self.device, "L + lam*S")

        # Per-face hat-function gradients grads[f,i,d] = d phi_{f_i} / dx_d, and area-weighted copy.
        grads = operators.hat_gradients(v, f)  # [F,3(i),3(d)]
        self._grads64 = torch.from_numpy(grads).to(self.device)  # [F,3(i),3(d)]
        self.faces = torch.from_numpy(f).to(self.device)  # [F,3]
        self.rest_verts = torch.from_numpy(v).to(self.device)  # [n,3] float64
        self._screen_rhs_np = weights[:, None] * v  # [n,3] float64
        if self._mean_weights is not None:  # plain Poisson: per-component area-weighted rest means
            w = torch.from_numpy(self._mean_weights).to(self.device)  # [n]
            totals = torch.zeros(self._n_components, dtype=w.dtype, device=self.device).index_add(0, self._component, w)
            self._mean_weights64 = (w / totals[self._component])[:, None]  # [n,1], sums to 1 per component
        self._screen_rhs64 = torch.from_numpy(self._screen_rhs_np).to(self.device)
        self._cache: dict = {}
        if self._mean_weights is not None:
            self._rest_means64 = self._component_means(self.rest_verts[None])[0]  # [C,3]
        # G^T A as one sparse operator D (3n x 9F) acting on flattened Jacobians: for one frame,
        # D @ J.reshape(9F) = (G^T A J).reshape(3n), i.e. D[3v+c, 9f+3c+d] = (G^T A)[v, 3f+d].
        # J's own memory order is the input and the solve's order the output: no strided copies.
        r = (self.grad.T @ sp.diags(np.repeat(self.areas, 3))).tocoo()
        fi, di = r.col // 3, r.col % 3
        rows = np.concatenate([3 * r.row + c for c in range(3)])
        cols = np.concatenate([9 * fi + 3 * c + di for c in range(3)])
        d_mat = sp.coo_matrix((np.tile(r.data, 3), (rows, cols)), shape=(3 * len(v), 9 * len(f)))
        self.divergence_op = operators.SparseOperator(d_mat, self.device)

    def _component_means(self, phi: torch.Tensor) -> torch.Tensor:
        """Area-weighted mean per connected component [B,C,3] of phi [B,n,3] (plain Poisson only)."""
        w = self._const("mean_weights", phi.dtype)  # [n,1]
        out = phi.new_zeros(len(phi), self._n_components, 3)
        return out.index_add(1, self._component, phi * w)

    def _const(self, name: str, dtype: torch.dtype) -> torch.Tensor:
        key = (name, dtype)
        if key not in self._cache:
            self._cache[key] = getattr(self, f"_{name}64").to(dtype)
        return self._cache[key]

    def _numpy_op(self, name: str, dtype: torch.dtype):
        """Cached scipy copy of D ("div") or D^T ("div_t") in the dtype of a CPU tensor."""
        key = (name, dtype)
        if key not in self._cache:
            op = self.divergence_op if name == "div" else self.divergence_op.T
            self._cache[key] = op.matrix.astype(torch.empty(0, dtype=dtype).numpy().dtype)
        return self._cache[key]

    def _check_jacobians(self, jac: torch.Tensor) -> torch.Tensor:
        if not isinstance(jac, torch.Tensor):
            raise TypeError(f"ScreenedPoisson: J must be a torch tensor, got {type(jac).__name__}")
        if jac.ndim != 4 or jac.shape[1:] != (self.n_faces, 3, 3):
            raise ValueError(
                f"ScreenedPoisson: J must be [B,{self.n_faces},3,3], got {tuple(jac.shape)}"
            )
        if jac.device != self.device and not (jac.device.type == self.device.type == "cuda"):
            raise ValueError(f"ScreenedPoisson: J is on {jac.device}, the solver on {self.device}")
        return jac

    def divergence_folded(self, jac: torch.Tensor) -> torch.Tensor:
        """G^T A J folded for the solve: [n, 3B] with column b*3+c. jac [B,F,3,3]. Differentiable."""
        jac = self._check_jacobians(jac)
        bsz = jac.shape[0]
        out = self.divergence_op(jac.reshape(bsz, 9 * self.n_faces).T)  # [3n,B], row 3v+c
        if bsz == 1:
            return out.reshape(self.n_verts, 3)
        return out.reshape(self.n_verts, 3, bsz).transpose(1, 2).reshape(self.n_verts, 3 * bsz)

    def divergence(self, jac: torch.Tensor) -> torch.Tensor:
        """G^T A J: [B,n,3] for J [B,F,3,3]."""
        bsz = jac.shape[0]
        return self.divergence_folded(jac).reshape(self.n_verts, bsz, 3).permute(1, 0, 2)

    def _solve_nograd(self, jac: torch.Tensor) -> torch.Tensor:
        """(L + lam S)^-1 (G^T A J + lam S V) folded [n,3B] (column b*3+c), no autograd. jac [B,F,3,3].

        On the CPU everything stays in numpy (scipy CSR product, in-place add, one float64 buffer
        for cholespy); elsewhere the torch path of `divergence_folded` and `CholeskyFactor.solve`.
        """
        bsz, n = jac.shape[0], self.n_verts
        jac = jac.detach()
        if jac.device.type != "cpu":
            rhs = self.divergence_op._apply_nograd(jac.reshape(bsz, 9 * self.n_faces).T)  # [3n,B]
            rhs = rhs.reshape(n, 3, bsz).transpose(1, 2).reshape(n, 3 * bsz)
            return self.factor.solve(rhs + self._const("screen_rhs", jac.dtype).repeat(1, bsz))
        flat = jac.reshape(bsz, 9 * self.n_faces).numpy()  # [B,9F]
        div = self._numpy_op("div", jac.dtype) @ flat.T  # [3n,B], row 3v+c
        b64 = np.empty((n, bsz, 3))
        np.add(div.reshape(n, 3, bsz).transpose(0, 2, 1), self._screen_rhs_np[:, None, :], out=b64)
        # Outputs live in torch-allocated memory: freeing large numpy-owned buffers behind torch
        # tensors made the following torch ops ~5x slower here (80k faces, fresh pages every step).
        x64 = torch.empty((n, 3 * bsz), dtype=torch.float64)
        self.factor.solver.solve(b64.reshape(n, 3 * bsz), x64.numpy())
        return x64.to(jac.dtype)

    def _adjoint(self, grad: torch.Tensor, bsz: int, differentiable: bool) -> torch.Tensor:
        """dLoss/dJ [B,F,3,3] = D^T (L + lam S)^-1 grad for grad [n,3B] (the folded solve's gradient)."""
        n, nf = self.n_verts, self.n_faces
        if differentiable or grad.device.type != "cpu":
            if differentiable:  # create_graph: build the graph from differentiable pieces
                y = _CholeskySolve.apply(grad, self.factor)
            else:
                y = self.factor.solve(grad)
            y = y.reshape(n, bsz, 3).transpose(1, 2).reshape(3 * n, bsz)  # row 3v+c
            op = self.divergence_op.T
            gj = op(y) if differentiable else op._apply_nograd(y)  # [9F,B]
            return gj.T.reshape(bsz, nf, 3, 3)
        g64 = np.ascontiguousarray(grad.detach().numpy(), dtype=np.float64)  # [n,3B]
        y64 = np.empty_like(g64)
        self.factor.solver.solve(g64, y64)
        y = y64.reshape(n, bsz, 3).transpose(0, 2, 1).reshape(3 * n, bsz)  # row 3v+c
        np_dtype = torch.empty(0, dtype=grad.dtype).numpy().dtype
        gj = self._numpy_op("div_t", grad.dtype) @ y.astype(np_dtype, copy=False)  # [9F,B]
        out = torch.empty((bsz, nf, 3, 3), dtype=grad.dtype)  # torch-owned, as in _solve_nograd
        out.numpy().reshape(bsz, 9 * nf)[...] = gj.T
        return out

    def __call__(self, jac: torch.Tensor) -> torch.Tensor:
        """Phi [B,n,3] for J [B,F,3,3] (or [F,3,3] -> [n,3])."""
        single = isinstance(jac, torch.Tensor) and jac.ndim == 3
        if single:
            jac = jac[None]
        jac = self._check_jacobians(jac)
        bsz = jac.shape[0]
        x = _PoissonSolve.apply(jac, self)  # [n,3B]
        phi = x.reshape(self.n_verts, bsz, 3).permute(1, 0, 2)  # [B,n,3]
        if self._mean_weights is not None:  # plain Poisson: fix each component's mean at the rest mean
            shift = self._const("rest_means", phi.dtype)[None] - self._component_means(phi)  # [B,C,3]
            phi = phi + shift[:, self._component]
        return phi[0] if single else phi

    def jacobians_of(self, verts: torch.Tensor) -> torch.Tensor:
        """Per-face Jacobians of a vertex map X: J[b,f,c,d] = dX_c/dx_d. verts [B,n,3] -> [B,F,3,3].

        The normal column is zero (J n = 0): only the tangent part is defined.
        """
        if verts.ndim != 3 or verts.shape[1:] != (self.n_verts, 3):
            raise ValueError(f"ScreenedPoisson.jacobians_of: verts must be [B,{self.n_verts},3], got {tuple(verts.shape)}")
        g = self._const("grads", verts.dtype)  # [F,3(i),3(d)]
        corners = verts[:, self.faces]  # [B,F,3(i),3(c)]
        return corners.transpose(2, 3) @ g  # [B,F,3(c),3(d)]


class _PoissonSolve(torch.autograd.Function):
    """J [B,F,3,3] -> folded Phi [n,3B] as one autograd node (divergence, screening and solve fused).

    The first-order backward runs without building a graph; with create_graph it is assembled from
    the differentiable `_CholeskySolve` and `SparseOperator` pieces, so higher orders still work.
    """

    @staticmethod
    def forward(ctx, jac, poisson):  # jac [B,F,3,3]
        ctx.poisson = poisson
        ctx.bsz = jac.shape[0]
        return poisson._solve_nograd(jac)

    @staticmethod
    def backward(ctx, grad):  # grad [n,3B]
        return ctx.poisson._adjoint(grad, ctx.bsz, torch.is_grad_enabled()), None
