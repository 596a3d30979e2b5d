"""The pose code theta that conditions the Jacobian fields (paper eq. 4-5).

The code holds the major body joints' LOCAL rotations (rig pose layout: axis-angle relative to rest)
as 6D rotations (the first two columns of the rotation matrix, Zhou et al. 2019) minus the identity's
6D code, so the rest pose gives 0 and the code is continuous in the pose (axis-angle is not, near pi).

Joints (`MAJOR_JOINTS`, avatar.body.template.SEMANTIC_JOINTS names): the five spine joints, neck,
head, both clavicles, shoulders, elbows, wrists, hips, knees and ankles: 21 joints, P = 126.
- The root orientation is excluded: a global rotation moves the body rigidly and should not change
  its canonical-space shape (and including it would tie the deformation to the camera's heading).
- Fingers, toes and face joints are ignored: the garment deformation we model does not depend on
  them, they are the least reliable joints of any pose estimator, and the wrists and ankles already
  carry the hand and foot orientation for the sleeves and trouser ends.
Rigs with other joint names pass their own list (semantic or raw joint names).

Local conditioning (`joint_influence`): a vertex reads only the joints whose rotation bends the
skin it is bound to. Joint k's local rotation turns bone k against its parent bone, so its
influence on vertex v is w[v,k] + w[v,parent(k)] (clipped to 1): the elbow's code reaches the
forearm and the upper arm, not the knees. This is the synthetic wrinkles' structure and the usual
prior of pose-dependent clothing models; with the global code (126 numbers per frame, more than the
cpu preset's 38 train frames) every face could tell the train frames apart linearly and fit each
frame's own residual (pose-estimate error, label noise) as "pose dependence".
"""

import torch
from torch import nn

from avatar.body.rig import Rig
from avatar.geometry.rotations import axis_angle_to_matrix, matrix_to_rotation_6d
from avatar.body.template import joint_indices
from avatar.geometry.jacobian import IDENTITY_6D

MAJOR_JOINTS = (
    "spine", "neck", "head",
    "l_clavicle", "l_shoulder", "l_elbow", "l_wrist",
    "r_clavicle", "r_shoulder", "r_elbow", "r_wrist",
    "l_hip", "l_knee", "l_ankle",
    "r_hip", "r_knee", "r_ankle",
)  # "spine" expands to the rig's five spine joints


def major_joint_ids(rig: Rig, joints=MAJOR_JOINTS) -> list[int]:
    """Rig indices of `joints` (semantic or raw names) in order; raises KeyError naming a missing joint."""
    ids = [i for name in joints for i in joint_indices(rig, name)]
    if 0 in ids:
        raise ValueError(f"pose code: the root joint ({rig.joint_names[0]!r}) must not be in the pose code")
    if len(set(ids)) != len(ids):
        raise ValueError(f"pose code: joints {list(joints)} name a rig joint twice")
    return ids


def joint_influence(weights, parents, joint_ids) -> torch.Tensor:
    """weights [N,J] skinning weights, parents [J] (-1 at the root), joint_ids [K] -> influence [N,K] in [0, 1]:
    w[:, k] + w[:, parent(k)], clipped to 1 (module docstring)."""
    w = torch.as_tensor(weights, dtype=torch.float32)
    ids = torch.as_tensor(list(joint_ids), dtype=torch.long)
    par = torch.as_tensor([int(parents[int(k)]) for k in ids], dtype=torch.long)
    if (par < 0).any():
        raise ValueError("joint_influence: the root joint has no parent and must not be in the pose code")
    return (w[:, ids] + w[:, par]).clamp(max=1.0)


def pose_code(rotations: torch.Tensor, joint_ids: torch.Tensor) -> torch.Tensor:
    """rotations [B,J,3] axis-angle (local, relative to rest), joint_ids [K] -> code [B, 6K] (0 at rest)."""
    if rotations.ndim != 3 or rotations.shape[-1] != 3:
        raise ValueError(f"pose_code: rotations must be [B,J,3], got {tuple(rotations.shape)}")
    six = matrix_to_rotation_6d(axis_angle_to_matrix(rotations[:, joint_ids]))  # [B,K,6]
    ident = torch.tensor(IDENTITY_6D, dtype=six.dtype, device=six.device)
    return (six - ident).reshape(len(rotations), -1)


class PoseCode(nn.Module):
    """rotations [B,J,3] -> [B, dim] for the joints of `rig` named by `joints` (see module docstring)."""

    def __init__(self, rig: Rig, joints=MAJOR_JOINTS):
        super().__init__()
        ids = major_joint_ids(rig, joints)
        self.num_joints = rig.num_joints
        self.joint_names = [rig.joint_names[i] for i in ids]
        self.register_buffer("joint_ids", torch.tensor(ids, dtype=torch.long), persistent=False)

    @property
    def dim(self) -> int:
        return 6 * len(self.joint_names)

    def forward(self, rotations: torch.Tensor) -> torch.Tensor:
        if rotations.ndim != 3 or rotations.shape[1:] != (self.num_joints, 3):
            raise ValueError(f"PoseCode: rotations must be [B,{self.num_joints},3], got {tuple(rotations.shape)}")
        return pose_code(rotations, self.joint_ids)
