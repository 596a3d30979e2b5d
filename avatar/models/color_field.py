"""Vertex colours c = psi_b(z) + psi_r(z, n) (paper eq. 6, after ExAvatar).

psi_b (isotropic, base colour) reads the vertex latent only; psi_r (the normal-dependent residual:
shading and anything else that changes with the surface orientation) also reads the posed vertex
normal n. n is the unit area-weighted vertex normal of the POSED mesh in WORLD coordinates (the
frame the light lives in for a static light, so shading follows the body's orientation). Both are
shallow MLPs: Linear -> ReLU -> Linear. c_b = sigmoid(.) lies in [0, 1]; psi_r's last layer is
zero-initialised, so c = c_b at step 0. c itself is not clamped (clamp where images are compared).
"""

import torch
from torch import nn


class ColorField(nn.Module):
    """(z [N,D], normals [B,N,3]) -> (c_b [N,3], c [B,N,3])."""

    def __init__(self, latent_dim: int, hidden: int = 64):
        super().__init__()
        self.latent_dim = latent_dim
        self.base = nn.Sequential(nn.Linear(latent_dim, hidden), nn.ReLU(), nn.Linear(hidden, 3))
        self.residual_latent = nn.Linear(latent_dim, hidden)
        self.residual_normal = nn.Linear(3, hidden, bias=False)
        self.residual_out = nn.Linear(hidden, 3)
        nn.init.zeros_(self.residual_out.weight)
        nn.init.zeros_(self.residual_out.bias)

    def forward(self, z: torch.Tensor, normals: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if z.ndim != 2 or z.shape[1] != self.latent_dim:
            raise ValueError(f"ColorField: z must be [N,{self.latent_dim}], got {tuple(z.shape)}")
        if normals.ndim != 3 or normals.shape[1:] != (len(z), 3):
            raise ValueError(f"ColorField: normals must be [B,{len(z)},3], got {tuple(normals.shape)}")
        c_b = torch.sigmoid(self.base(z))  # [N,3]
        # psi_r on concat(z, n), first layer split as in jacobian_field.SplitMLP.
        h = torch.relu(self.residual_latent(z)[None] + self.residual_normal(normals))  # [B,N,h]
        return c_b, c_b[None] + self.residual_out(h)
