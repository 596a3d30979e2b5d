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

Pose-linear head (`pose_rank` r > 0, `PoseBilinear`): the raw heads get a term linear in the pose
code with latent-dependent coefficients,

    heads(z, theta) = MLP(z, theta) + V((U z_f) * sum_k mask[f,k] P_k theta_k)     (* elementwise, rank r)

(U [r,D] and V [12,r] linear maps, P_k [r,6] per joint). It is part of psi(z, theta): the same inputs,
another layer shape. Why: a pose-dependent fold is a product of a function of the pose (the bend) and
a function of position (the fold pattern); the MLP, whose pose enters its first layer additively,
must build that product from ReLUs and learns it slowly (experiments/njf_pose_direct_fit.py,
docs/notes/2026-12-25-njf-training.md "What limits the pose dependence"). V is zero-initialised (J = I at step 0
still) and P starts small and random (std `POSE_INIT`), so V's first gradient (U z) * (P theta) is
not zero: two zero-initialised factors would stall at the saddle.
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


POSE_INIT = 0.1  # std of P_k at init (PoseBilinear)


class PoseBilinear(nn.Module):
    """V((U z_f) * sum_k mask[f,k] P_k p_k) -> [B,F,out] for z [F,D], p [B,6K], mask [F,K] or None (all 1); V zero at init."""

    def __init__(self, latent_dim: int, joints: int, rank: int, out: int, block: int = 6):
        super().__init__()
        self.block = block
        self.latent = nn.Linear(latent_dim, rank)
        self.pose = nn.Parameter(torch.randn(joints, rank, block) * POSE_INIT)  # P [K,r,6]
        self.out = nn.Linear(rank, out)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def forward(self, z: torch.Tensor, p: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        q = torch.einsum("krc,bkc->bkr", self.pose, p.reshape(len(p), -1, self.block))  # [B,K,r]
        q = q.sum(1, keepdim=True) if mask is None else torch.einsum("fk,bkr->bfr", mask, q)  # [B,1|F,r]
        return self.out(self.latent(z)[None] * q)  # [B,F,out]


class JacobianField(nn.Module):
    """psi(z, theta) -> J [B,F,3,3]: rotation, scale and shear MLPs composed in the face frames."""

    def __init__(self, latent_dim: int, pose_dim: int, hidden: int = 128, pose_rank: int = 0):
        super().__init__()
        if latent_dim < 1 or pose_dim < 0 or hidden < 1 or pose_rank < 0 or pose_dim % 6:
            raise ValueError(f"JacobianField: bad sizes latent_dim={latent_dim}, pose_dim={pose_dim} (6 per joint), "
                             f"hidden={hidden}, pose_rank={pose_rank}")
        self.latent_dim, self.pose_dim = latent_dim, pose_dim
        self.rotation = SplitMLP(latent_dim, pose_dim, hidden, 6)
        self.scale = SplitMLP(latent_dim, pose_dim, hidden, 3)
        self.shear = SplitMLP(latent_dim, pose_dim, hidden, 3)
        self.pose_linear = PoseBilinear(latent_dim, pose_dim // 6, pose_rank, 12) if pose_rank and pose_dim else None

    def heads(self, z: torch.Tensor, pose: torch.Tensor, mask: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Raw heads (rot6d [B,F,6], scale [B,F,3], shear [B,F,3]) for z [F,D], pose [B,P], mask [F,K] or None (SplitMLP)."""
        if z.ndim != 2 or z.shape[1] != self.latent_dim:
            raise ValueError(f"JacobianField: z must be [F,{self.latent_dim}], got {tuple(z.shape)}")
        if pose.ndim != 2 or pose.shape[1] != self.pose_dim:
            raise ValueError(f"JacobianField: pose must be [B,{self.pose_dim}], got {tuple(pose.shape)}")
        if mask is not None and (mask.shape[0] != len(z) or self.pose_dim % mask.shape[1]):
            raise ValueError(f"JacobianField: mask must be [{len(z)},K] with K dividing {self.pose_dim}, got {tuple(mask.shape)}")
        heads = self.rotation(z, pose, mask), self.scale(z, pose, mask), self.shear(z, pose, mask)
        if self.pose_linear is None:
            return heads
        extra = self.pose_linear(z, pose, mask)  # [B,F,12]
        return heads[0] + extra[..., :6], heads[1] + extra[..., 6:9], heads[2] + extra[..., 9:]

    def forward(self, z: torch.Tensor, pose: torch.Tensor, face_frames: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        """z [F,D], pose [B,P], face_frames [F,3,3] (columns t, b, n), mask [F,K] or None -> J [B,F,3,3]."""
        return jacobian_in_frame(*self.heads(z, pose, mask), face_frames)
