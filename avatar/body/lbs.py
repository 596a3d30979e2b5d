"""Our skeleton's forward kinematics and linear blend skinning, in torch.

Pose layout (docs/interfaces.md): rotations [B,J,3] are axis-angle LOCAL rotations relative to the rest pose,
expressed in the canonical (world) axes, each about its joint's rest position and composed with the parent's
motion; translation [B,3] is added in world after skinning. The rest frames carry no rotation, so with
L_j = [A_j | h_j - A_j h_j] (A_j = exp(rotations[:, j]), h_j = rest_joints[j]):

    G_j = G_parent(j) L_j,        G_root = L_root,

which is the world transform of joint j composed with the inverse of its rest transform. LBS is
V'_i = sum_j w_ij G_j V_i + translation.

Everything is batched, differentiable and runs on the inputs' device.
"""

import functools

import numpy as np
import torch

from avatar.geometry.rotations import axis_angle_to_matrix


def _parents_list(parents) -> list[int]:
    if torch.is_tensor(parents):
        parents = parents.detach().cpu().numpy()
    p = np.asarray(parents)
    if p.ndim != 1 or not np.issubdtype(p.dtype, np.integer):
        raise ValueError(f"parents: expected a 1-D integer array [J], got shape {p.shape} dtype {p.dtype}")
    return [int(x) for x in p]


def depth_levels(parents) -> list[np.ndarray]:
    """Group joints by depth in the tree: levels[0] are the roots, levels[k] the joints whose parent is in
    levels[k-1]. parents [J] (int, -1 for a root) -> list of int64 index arrays. Raises on cycles or bad indices."""
    return list(_depth_levels(tuple(_parents_list(parents))))


@functools.lru_cache(maxsize=64)
def _depth_levels(p: tuple[int, ...]) -> tuple[np.ndarray, ...]:
    J = len(p)
    depth = [-1] * J
    for j in range(J):  # walk up, memoising depths (J ~ 100, cheap)
        chain = []
        k = j
        while k != -1 and depth[k] < 0:
            if not -1 <= p[k] < J:
                raise ValueError(f"parents[{k}] = {p[k]} is not a joint index in [-1, {J})")
            if k in chain:
                raise ValueError(f"parents has a cycle through joint {k}")
            chain.append(k)
            k = p[k]
        d = -1 if k == -1 else depth[k]
        for c in reversed(chain):
            d += 1
            depth[c] = d
    depth = np.asarray(depth, dtype=np.int64)
    return tuple(np.nonzero(depth == d)[0] for d in range(int(depth.max()) + 1)) if J else ()


def _check_pose(rotations: torch.Tensor, rest_joints: torch.Tensor, J: int) -> None:
    if rotations.dim() != 3 or rotations.shape[1:] != (J, 3):
        raise ValueError(f"rotations: expected [B,{J},3], got {tuple(rotations.shape)}")
    if rest_joints.shape != (J, 3):
        raise ValueError(f"rest_joints: expected [{J},3], got {tuple(rest_joints.shape)}")


def forward_kinematics(rotations: torch.Tensor, rest_joints: torch.Tensor, parents) -> torch.Tensor:
    """rotations [B,J,3] axis-angle, rest_joints [J,3], parents [J] (-1 root) -> G [B,J,4,4].

    G_j maps rest-pose points to posed points for joint j (see module docstring). The chain is evaluated
    one depth level at a time: each level is one batched matrix product over all its joints.
    """
    J = len(_parents_list(parents))
    rest_joints = torch.as_tensor(rest_joints, dtype=rotations.dtype, device=rotations.device)
    _check_pose(rotations, rest_joints, J)
    B = rotations.shape[0]
    A = axis_angle_to_matrix(rotations)  # [B,J,3,3]
    h = rest_joints.expand(B, J, 3)  # [B,J,3]
    t = h - (A @ h[..., None])[..., 0]  # [B,J,3], L_j = [A_j | h_j - A_j h_j]
    L = torch.cat([A, t[..., None]], dim=-1)  # [B,J,3,4]
    bottom = torch.zeros(B, J, 1, 4, dtype=A.dtype, device=A.device)
    bottom[..., 0, 3] = 1
    L = torch.cat([L, bottom], dim=-2)  # [B,J,4,4]

    p = torch.as_tensor(_parents_list(parents), dtype=torch.long, device=rotations.device)
    G = L
    for level in depth_levels(parents)[1:]:
        idx = torch.as_tensor(level, dtype=torch.long, device=rotations.device)
        # Out-of-place index_copy keeps autograd simple; the parents of this level are already final.
        G = G.index_copy(1, idx, G[:, p[idx]] @ L[:, idx])
    return G


def lbs(
    verts: torch.Tensor,
    weights: torch.Tensor,
    rotations: torch.Tensor,
    translation: torch.Tensor,
    rest_joints: torch.Tensor,
    parents,
) -> torch.Tensor:
    """Linear blend skinning V'_i = sum_j w_ij G_j V_i + translation.

    verts [N,3] or [B,N,3] rest-pose vertices; weights [N,J]; rotations [B,J,3]; translation [B,3];
    rest_joints [J,3]; parents [J]. Returns posed vertices [B,N,3].
    """
    J = len(_parents_list(parents))
    rest_joints = torch.as_tensor(rest_joints, dtype=rotations.dtype, device=rotations.device)
    _check_pose(rotations, rest_joints, J)
    B = rotations.shape[0]
    if verts.dim() == 2:
        verts = verts[None].expand(B, -1, -1)
    if verts.dim() != 3 or verts.shape[-1] != 3 or verts.shape[0] != B:
        raise ValueError(f"verts: expected [N,3] or [{B},N,3], got {tuple(verts.shape)}")
    N = verts.shape[1]
    if weights.shape != (N, J):
        raise ValueError(f"weights: expected [{N},{J}] (verts x joints), got {tuple(weights.shape)}")
    if translation.shape != (B, 3):
        raise ValueError(f"translation: expected [{B},3], got {tuple(translation.shape)}")
    G = forward_kinematics(rotations, rest_joints, parents)  # [B,J,4,4]
    # Blend the 3x4 joint transforms per vertex with one matmul, then apply them.
    blend = (weights.to(G.dtype) @ G[:, :, :3, :].reshape(B, J, 12)).view(B, N, 3, 4)  # [B,N,3,4]
    posed = (blend[..., :3] * verts.to(G.dtype)[..., None, :]).sum(-1) + blend[..., 3]  # [B,N,3]
    return posed + translation[:, None, :].to(G.dtype)


def posed_joints(
    rotations: torch.Tensor, translation: torch.Tensor, rest_joints: torch.Tensor, parents
) -> torch.Tensor:
    """World positions of the joints: G_j h_j + translation.  rotations [B,J,3], translation [B,3] -> [B,J,3]."""
    G = forward_kinematics(rotations, rest_joints, parents)  # [B,J,4,4]
    h = torch.as_tensor(rest_joints, dtype=G.dtype, device=G.device)
    if translation.shape != (rotations.shape[0], 3):
        raise ValueError(f"translation: expected [{rotations.shape[0]},3], got {tuple(translation.shape)}")
    return (G[..., :3, :3] @ h[..., None])[..., 0] + G[..., :3, 3] + translation[:, None, :].to(G.dtype)
