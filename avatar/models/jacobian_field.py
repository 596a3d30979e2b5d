"""The Jacobian field psi (paper eq. 4-5 and supplementary "Details for Network of Jacobian fields").

Three 3-layer MLPs read the face latent z and the pose code theta and output a 6D rotation, 3 scales
and 3 shears; J = Fr (R U) Fr^T in the face's own frame Fr (`avatar.geometry.jacobian.jacobian_in_frame`).
The last layer of each MLP is zero-initialised, so J = I exactly at step 0 (and Phi = V).

Each MLP is Linear(D+P, h) -> ReLU -> Linear(h, h) -> ReLU -> Linear(h, k) on concat(z, theta). The
first layer is evaluated as W_z z + W_p theta + b (the same map, split): the latent part once per
face, the pose part once per frame, so a batch of B frames costs one [F,D]x[D,h] product plus
B [F,h]x[h,h] products per MLP instead of B [F,D+P]x[D+P,h] ones.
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

    def forward(self, z: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
        h = self.latent(z)[None]  # [1,F,h]
        if self.pose is not None:
            h = h + self.pose(p)[:, None]  # [B,F,h]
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

    def heads(self, z: torch.Tensor, pose: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Raw heads (rot6d [B,F,6], scale [B,F,3], shear [B,F,3]) for z [F,D], pose [B,P]."""
        if z.ndim != 2 or z.shape[1] != self.latent_dim:
            raise ValueError(f"JacobianField: z must be [F,{self.latent_dim}], got {tuple(z.shape)}")
        if pose.ndim != 2 or pose.shape[1] != self.pose_dim:
            raise ValueError(f"JacobianField: pose must be [B,{self.pose_dim}], got {tuple(pose.shape)}")
        return self.rotation(z, pose), self.scale(z, pose), self.shear(z, pose)

    def forward(self, z: torch.Tensor, pose: torch.Tensor, face_frames: torch.Tensor) -> torch.Tensor:
        """z [F,D], pose [B,P], face_frames [F,3,3] (columns t, b, n) -> J [B,F,3,3]."""
        return jacobian_in_frame(*self.heads(z, pose), face_frames)
