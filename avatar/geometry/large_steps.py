"""Large Steps in inverse rendering (Nicolet et al. 2021): optimise u = M x, M = I + lam L.

x = M^-1 u is a prefactored Cholesky solve (differentiable; the backward is the same solve because M
is symmetric), so a gradient step on u is a smoothed, preconditioned step on the vertices x.
L is the uniform (combinatorial) Laplacian by default, the cotangent one with `cotan=True`.
With `alpha` given, M = (1 - alpha) I + alpha L instead (alpha in [0, 1)).
`AdamUniform` is Adam with one scalar second-moment scale per parameter tensor (its max entry).

Own implementation: the `largesteps` package hard-codes CUDA.
"""

import scipy.sparse as sp
import torch

from avatar.geometry import operators
from avatar.geometry.validate import check_mesh
from avatar.geometry.poisson import CholeskyFactor, cholesky_solve


def large_steps_matrix(verts, faces, lam: float = 10.0, alpha: float | None = None, cotan: bool = False) -> sp.csr_matrix:
    """M (n x n) SPD: I + lam L, or (1 - alpha) I + alpha L when alpha is given."""
    v, f = check_mesh(verts, faces, "large_steps_matrix")
    lap = operators.cotan_laplacian(v, f) if cotan else operators.uniform_laplacian(f, len(v))
    eye = sp.identity(len(v), format="csr")
    if alpha is not None:
        if not 0.0 <= alpha < 1.0:
            raise ValueError(f"large_steps_matrix: alpha must be in [0, 1), got {alpha}")
        return ((1.0 - alpha) * eye + alpha * lap).tocsr()
    if lam < 0:
        raise ValueError(f"large_steps_matrix: lam must be >= 0, got {lam}")
    return (eye + lam * lap).tocsr()


class LargeSteps:
    """Prefactored Large Steps parameterisation of one mesh (verts [n,3], faces [F,3])."""

    def __init__(self, verts, faces, lam: float = 10.0, alpha: float | None = None, cotan: bool = False,
                 device: torch.device | str | None = None):
        if device is None:
            device = verts.device if isinstance(verts, torch.Tensor) else "cpu"
        self.device = torch.device(device)
        self.matrix = large_steps_matrix(verts, faces, lam, alpha, cotan)
        self.n_verts = self.matrix.shape[0]
        self.factor = CholeskyFactor(self.matrix, self.device, "large-steps M")
        self._m64 = operators.to_torch_sparse(self.matrix, self.device, torch.float64, layout="coo")

    def _check(self, x: torch.Tensor, name: str):
        if not isinstance(x, torch.Tensor) or x.ndim != 2 or x.shape[0] != self.n_verts:
            raise ValueError(f"LargeSteps.{name}: input must be [{self.n_verts},k], got {getattr(x, 'shape', type(x))}")

    def to_differential(self, x: torch.Tensor) -> torch.Tensor:
        """u = M x for x [n,k] -> [n,k] (x's dtype)."""
        self._check(x, "to_differential")
        return torch.sparse.mm(self._m64, x.to(torch.float64)).to(x.dtype)

    def from_differential(self, u: torch.Tensor) -> torch.Tensor:
        """x = M^-1 u for u [n,k] -> [n,k] (u's dtype), differentiable."""
        self._check(u, "from_differential")
        return cholesky_solve(u, self.factor)


class AdamUniform(torch.optim.Optimizer):
    """Adam whose denominator is the max over all entries of sqrt(bias-corrected second moment)."""

    def __init__(self, params, lr: float = 0.1, betas: tuple[float, float] = (0.9, 0.999), eps: float = 1e-8):
        if lr <= 0:
            raise ValueError(f"AdamUniform: lr must be > 0, got {lr}")
        super().__init__(params, dict(lr=lr, betas=betas, eps=eps))

    @torch.no_grad()
    def step(self, closure=None):
        loss = None
        if closure is not None:
            with torch.enable_grad():
                loss = closure()
        for group in self.param_groups:
            b1, b2 = group["betas"]
            for p in group["params"]:
                if p.grad is None:
                    continue
                state = self.state[p]
                if not state:
                    state["step"] = 0
                    state["exp_avg"] = torch.zeros_like(p)
                    state["exp_avg_sq"] = torch.zeros_like(p)
                state["step"] += 1
                t = state["step"]
                state["exp_avg"].mul_(b1).add_(p.grad, alpha=1 - b1)
                state["exp_avg_sq"].mul_(b2).addcmul_(p.grad, p.grad, value=1 - b2)
                m_hat = state["exp_avg"] / (1 - b1**t)
                denom = (state["exp_avg_sq"] / (1 - b2**t)).sqrt().max() + group["eps"]
                p.sub_(m_hat / denom, alpha=group["lr"])
        return loss
