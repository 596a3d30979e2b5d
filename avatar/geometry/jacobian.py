"""Per-face Jacobian parameterisation J = R U (paper supplementary, "Details for Network of Jacobian fields").

R comes from a 6D rotation (Zhou et al. 2019, `avatar.geometry.rotations.rotation_6d_to_matrix`), U is
upper triangular with 3 scales on the diagonal and 3 shears above it. The inputs are the raw network
heads, offset so that all-zero heads give J = I exactly (zero-initialised last layers => Phi = V):

    R = rot6d_to_matrix(IDENTITY_6D + rot6d)
    U = [[exp(s0), h0, h1],
         [0,  exp(s1), h2],
         [0,  0,  exp(s2)]]

exp keeps the scales positive, so det J > 0 (no inverted faces from the parameterisation itself).

Per-face frame. `jacobian_in_frame` expresses R U in a per-face orthonormal frame Fr = [t b n]
(columns: tangent, bitangent, normal; `face_frames`): J = Fr (R U) Fr^T. Scale 0 then always
stretches along the tangent t, scale 1 along b, shear 0 shears b toward t, and the rotation's
axes are the face's own, so the same heads mean the same deformation on every face, whatever its
orientation, and rotating the mesh with its frames rotates J (J -> Q J Q^T).
Only J t and J b reach the Poisson solve (G^T A J sees the tangent columns): those are
Fr R [exp(s0) e0, h0 e0 + exp(s1) e1], the QR factorisation of an arbitrary orientation-preserving
3x2 tangent map, so R, s0, s1, h0 span every such map once. s2, h1, h2 act on the normal only
and never change Phi (their gradient through the solve is zero).
"""

import torch

from avatar.geometry.rotations import rotation_6d_to_matrix
from avatar.geometry.validate import check_mesh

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


def face_frames(verts: torch.Tensor, faces: torch.Tensor, up=(0.0, 1.0, 0.0)) -> torch.Tensor:
    """Per-face orthonormal frames [F,3,3], columns (tangent, bitangent, normal), det +1.

    verts [N,3], faces [F,3] (counter-clockwise from outside). n is the unit face normal,
    t the `up` axis projected onto the face plane (canonical y: along the torso and legs, so the
    frames vary smoothly over the body; where n is within about 1e-3 rad of +-up, the world axis
    least aligned with `up` is projected instead), b = n x t.
    Rotating verts and `up` by Q rotates every frame by Q.
    """
    check_mesh(verts, faces, "face_frames", numpy=False)
    tri = verts[faces.long()]  # [F,3,3]
    n = torch.linalg.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # [F,3]
    n = n / n.norm(dim=-1, keepdim=True).clamp_min(1e-30)
    up = torch.as_tensor(up, dtype=verts.dtype, device=verts.device).expand_as(n)
    t = up - (n * up).sum(-1, keepdim=True) * n  # [F,3]
    bad = t.norm(dim=-1) < 1e-3 * up.norm(dim=-1)
    if bad.any():  # any axis not parallel to up: the world axis least aligned with it
        alt = torch.zeros_like(up[:1])
        alt[0, up[0].abs().argmin()] = 1.0
        alt = alt.expand_as(n)
        t = torch.where(bad[:, None], alt - (n * alt).sum(-1, keepdim=True) * n, t)
    t = t / t.norm(dim=-1, keepdim=True).clamp_min(1e-30)
    b = torch.linalg.cross(n, t)
    return torch.stack([t, b, n], dim=-1)


def jacobian_in_frame(
    rot6d: torch.Tensor, scale: torch.Tensor, shear: torch.Tensor, frames: torch.Tensor
) -> torch.Tensor:
    """J = Fr (R U) Fr^T [...,F,3,3] from heads [...,F,6|3|3] and frames [F,3,3] (`face_frames`).

    Computed as I + Fr (R U - I) Fr^T, so all-zero heads give I exactly (not Fr Fr^T rounded).
    """
    if frames.ndim != 3 or frames.shape[-2:] != (3, 3) or frames.shape[0] != rot6d.shape[-2]:
        raise ValueError(
            f"jacobian_in_frame: frames must be [F,3,3] with F = {rot6d.shape[-2] if rot6d.ndim > 1 else '?'}, "
            f"got {tuple(frames.shape)}"
        )
    eye = torch.eye(3, dtype=rot6d.dtype, device=rot6d.device)
    local = jacobian_from_params(rot6d, scale, shear) - eye  # [...,F,3,3]
    return eye + frames @ local @ frames.transpose(-1, -2)


def jacobian_from_params(rot6d: torch.Tensor, scale: torch.Tensor, shear: torch.Tensor) -> torch.Tensor:
    """J = R U [...,3,3] from heads rot6d [...,6], scale [...,3], shear [...,3]; zeros give I."""
    if not (rot6d.shape[:-1] == scale.shape[:-1] == shear.shape[:-1]):
        raise ValueError(
            "jacobian_from_params: leading shapes differ: "
            f"rot6d {tuple(rot6d.shape)}, scale {tuple(scale.shape)}, shear {tuple(shear.shape)}"
        )
    return rotation_from_head(rot6d) @ upper_triangular(scale, shear)
