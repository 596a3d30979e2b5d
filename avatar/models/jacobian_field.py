"""The Jacobian field psi (paper eq. 4-5 and supplementary "Details for Network of Jacobian fields").

Three 3-layer MLPs read the face latent z and the pose code theta and output a 6D rotation, 3 scales
and 3 shears; J = Fr (R U) Fr^T in the face's own frame Fr (`avatar.geometry.jacobian.jacobian_in_frame`).
The last layer of each MLP is zero-initialised, so J = I exactly at step 0 (and Phi = V).

Each MLP is Linear(D+P, h) -> ReLU -> Linear(h, h) -> ReLU -> Linear(h, k) on concat(z, theta). The
first layer is evaluated as W_z z + W_p theta + b (the same map, split): the latent part once per
face, the pose part once per frame, so a batch of B frames costs one [F,D]x[D,h] product plus
B [F,h]x[h,h] products per MLP instead of B [F,D+P]x[D+P,h] ones.

Local pose conditioning (`mask` [F,K], avatar.models.pose_code.joint_influence): face f reads
joint k's block of the pose code scaled by mask[f,k], i.e. the first layer's pose part is
sum_k mask[f,k] W_k theta_k (W_k: joint k's columns of the same weight). mask = 1 everywhere is the
global code; the parameters are the same either way.
"""

import torch
from torch import nn

from avatar.geometry.jacobian import jacobian_in_frame


class SplitMLP(nn.Module):
    """3-layer MLP on concat(z [F,D], p [B,P]) -> [B,F,out]; last layer zero-initialised."""

    def __init__(self, latent_dim: int, pose_dim: int, hidden: int, out: int):
        super().__init__()
        self.latent = nn.Linear(latent_dim, hidden)
        self.pose = nn.Linear(pose_dim, hidden, bias=False) if pose_dim else None
        self.hidden = nn.Linear(hidden, hidden)
        self.out = nn.Linear(hidden, out)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def forward(self, z: torch.Tensor, p: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        """z [F,D], p [B,P] (K joint blocks of P/K), mask [F,K] or None (every face reads every joint) -> [B,F,out]."""
        h = self.latent(z)[None]  # [1,F,h]
        if self.pose is not None and mask is None:
            h = h + self.pose(p)[:, None]  # [B,F,h]
        elif self.pose is not None:
            k = mask.shape[1]
            w = self.pose.weight.reshape(self.pose.out_features, k, -1)  # [h,K,P/K]
            per_joint = torch.einsum("bkc,hkc->bkh", p.reshape(len(p), k, -1), w)  # [B,K,h]
            h = h + torch.einsum("fk,bkh->bfh", mask, per_joint)  # [B,F,h]
        else:
            h = h.expand(len(p), -1, -1)
        h = torch.relu(self.hidden(torch.relu(h)))
        return self.out(h)  # [B,F,out]


class JacobianField(nn.Module):
    """psi(z, theta) -> J [B,F,3,3]: rotation, scale and shear MLPs composed in the face frames."""

    def __init__(self, latent_dim: int, pose_dim: int, hidden: int = 128):
        super().__init__()
        if latent_dim < 1 or pose_dim < 0 or hidden < 1:
            raise ValueError(f"JacobianField: bad sizes latent_dim={latent_dim}, pose_dim={pose_dim}, hidden={hidden}")
        self.latent_dim, self.pose_dim = latent_dim, pose_dim
        self.rotation = SplitMLP(latent_dim, pose_dim, hidden, 6)
        self.scale = SplitMLP(latent_dim, pose_dim, hidden, 3)
        self.shear = SplitMLP(latent_dim, pose_dim, hidden, 3)

    def heads(self, z: torch.Tensor, pose: torch.Tensor, mask: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Raw heads (rot6d [B,F,6], scale [B,F,3], shear [B,F,3]) for z [F,D], pose [B,P], mask [F,K] or None (SplitMLP)."""
        if z.ndim != 2 or z.shape[1] != self.latent_dim:
            raise ValueError(f"JacobianField: z must be [F,{self.latent_dim}], got {tuple(z.shape)}")
        if pose.ndim != 2 or pose.shape[1] != self.pose_dim:
            raise ValueError(f"JacobianField: pose must be [B,{self.pose_dim}], got {tuple(pose.shape)}")
        if mask is not None and (mask.shape[0] != len(z) or self.pose_dim % mask.shape[1]):
            raise ValueError(f"JacobianField: mask must be [{len(z)},K] with K dividing {self.pose_dim}, got {tuple(mask.shape)}")
        return self.rotation(z, pose, mask), self.scale(z, pose, mask), self.shear(z, pose, mask)

    def forward(self, z: torch.Tensor, pose: torch.Tensor, face_frames: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        """z [F,D], pose [B,P], face_frames [F,3,3] (columns t, b, n), mask [F,K] or None -> J [B,F,3,3]."""
        return jacobian_in_frame(*self.heads(z, pose, mask), face_frames)
