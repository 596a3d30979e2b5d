"""Per-face Jacobian parameterisation J = R U (paper supplementary, "Details for Network of Jacobian fields").

R comes from a 6D rotation (Zhou et al. 2019, `avatar.body.rotations.rotation_6d_to_matrix`), U is
upper triangular with 3 scales on the diagonal and 3 shears above it. The inputs are the raw network
heads, offset so that all-zero heads give J = I exactly (zero-initialised last layers => Phi = V):

    R = rot6d_to_matrix(IDENTITY_6D + rot6d)
    U = [[exp(s0), h0, h1],
         [0,  exp(s1), h2],
         [0,  0,  exp(s2)]]

exp keeps the scales positive, so det J > 0 (no inverted faces from the parameterisation itself).
"""

import torch

from avatar.body.rotations import rotation_6d_to_matrix

# First two columns of the identity, concatenated (the 6D code of R = I).
IDENTITY_6D = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0)


def _check(x: torch.Tensor, size: int, name: str) -> None:
    if not isinstance(x, torch.Tensor) or x.shape[-1:] != (size,):
        shape = tuple(x.shape) if isinstance(x, torch.Tensor) else type(x).__name__
        raise ValueError(f"jacobian_from_params: {name} must be [...,{size}], got {shape}")


def upper_triangular(scale: torch.Tensor, shear: torch.Tensor) -> torch.Tensor:
    """U [...,3,3] from scale heads [...,3] (diagonal exp(scale)) and shear heads [...,3] (U01, U02, U12)."""
    _check(scale, 3, "scale")
    _check(shear, 3, "shear")
    diag = torch.exp(scale)
    zero = torch.zeros_like(diag[..., 0])
    rows = [
        torch.stack([diag[..., 0], shear[..., 0], shear[..., 1]], dim=-1),
        torch.stack([zero, diag[..., 1], shear[..., 2]], dim=-1),
        torch.stack([zero, zero, diag[..., 2]], dim=-1),
    ]
    return torch.stack(rows, dim=-2)


def rotation_from_head(rot6d: torch.Tensor) -> torch.Tensor:
    """R [...,3,3] from a 6D head [...,6] offset by the identity code (zero head -> I exactly)."""
    _check(rot6d, 6, "rot6d")
    ident = torch.tensor(IDENTITY_6D, dtype=rot6d.dtype, device=rot6d.device)
    return rotation_6d_to_matrix(rot6d + ident)


def jacobian_from_params(rot6d: torch.Tensor, scale: torch.Tensor, shear: torch.Tensor) -> torch.Tensor:
    """J = R U [...,3,3] from heads rot6d [...,6], scale [...,3], shear [...,3]; zeros give I."""
    if not (rot6d.shape[:-1] == scale.shape[:-1] == shear.shape[:-1]):
        raise ValueError(
            "jacobian_from_params: leading shapes differ: "
            f"rot6d {tuple(rot6d.shape)}, scale {tuple(scale.shape)}, shear {tuple(shear.shape)}"
        )
    return rotation_from_head(rot6d) @ upper_triangular(scale, shear)
