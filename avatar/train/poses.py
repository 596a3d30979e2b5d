"""Per-frame pose corrections shared by fit_canonical and test-time pose refinement.

A pose is corrected by per-frame parameters d_rot [T,J,3] and d_trans [T,3]: the root's rotation
correction is added to its axis-angle, every other corrected joint turns by exp(swing) after its
input rotation (twist about its own bone removed), and the root translation gets d_trans added.
"""

import numpy as np
import torch

from avatar.body.rig import Rig
from avatar.geometry.rotations import axis_angle_to_matrix, matrix_to_axis_angle
from avatar.body.template import major_joints


def corrected_joints(rig: Rig, which: str) -> np.ndarray:
    """[J] bool: the joints whose rotations are corrected.

    "root" corrects the global orientation only; "major" keeps to the joints images can resolve
    (avatar.body.template.major_joints); "all" corrects every joint.
    """
    if which == "all":
        return np.ones(rig.num_joints, bool)
    if which == "root":
        return np.asarray(rig.parents) < 0
    if which == "major":
        return major_joints(rig)
    raise ValueError(f"pose_joints must be 'root', 'major' or 'all', got {which!r}")


def bone_axes(rig: Rig) -> np.ndarray:
    """[J,3] unit rest direction from each joint to the mean of its children (0 for leaves)."""
    J = rig.num_joints
    child_sum = np.zeros((J, 3))
    count = np.zeros(J)
    for j, p in enumerate(rig.parents):  # one pass over the J joints of the skeleton
        if p >= 0:
            child_sum[p] += rig.rest_joints[j]
            count[p] += 1
    d = np.where(count[:, None] > 0, child_sum / np.maximum(count, 1)[:, None] - rig.rest_joints, 0.0)
    n = np.linalg.norm(d, axis=1, keepdims=True)
    return np.where(n > 1e-6, d / np.maximum(n, 1e-12), 0.0).astype(np.float32)


def corrected_rotations(rot0: torch.Tensor, d_rot: torch.Tensor, mask: torch.Tensor, axes: torch.Tensor) -> torch.Tensor:
    """Input poses with their corrections: [B,J,3] axis-angle.

    The root's correction is added to its axis-angle. Every other corrected joint is turned by
    exp(delta) after its input rotation, with the twist about its own bone removed: silhouettes and
    normals of limbs barely see twist, and unconstrained twist only drifts. mask [J,1], axes [J,3].
    """
    swing = d_rot - (d_rot * axes).sum(-1, keepdim=True) * axes  # [B,J,3]
    R = axis_angle_to_matrix(rot0) @ axis_angle_to_matrix(mask * swing)
    out = matrix_to_axis_angle(R)
    return torch.cat([rot0[:, :1] + mask[:1] * d_rot[:, :1], out[:, 1:]], dim=1)


def correction_second_difference(d_rot: torch.Tensor, d_trans: torch.Tensor) -> torch.Tensor:
    """Temporal prior on per-frame pose corrections: the mean squared second difference over frames
    of d_rot [T,J,3] (radians; summed over components, averaged over frames and joints) plus that
    of d_trans [T,3] (metres; summed over axes). 0 for fewer than 3 frames.

    On the corrections, not the corrected poses: a perfectly tracked motion (zero corrections) costs
    nothing however fast it is, while a correction that jumps between neighbouring frames is
    penalised. Estimator errors drift over frames, so a frame borrows its neighbours' corrections.
    A prior on the absolute poses would instead pull every frame toward a smoothed trajectory and
    fight real fast motion (a turn of 15 degrees per frame, bends with a 12-frame period).
    """
    if d_rot.shape[0] < 3:
        return d_rot.sum() * 0.0
    ddr = d_rot[2:] - 2 * d_rot[1:-1] + d_rot[:-2]  # [T-2,J,3]
    ddt = d_trans[2:] - 2 * d_trans[1:-1] + d_trans[:-2]  # [T-2,3]
    return ddr.pow(2).sum(-1).mean() + ddt.pow(2).sum(-1).mean()


def step_frozen(optimizer, params: list[torch.Tensor], frozen: np.ndarray | None) -> None:
    """optimizer.step(), then put rows `frozen` (indices along dim 0) of each param back."""
    if frozen is None or len(frozen) == 0:
        optimizer.step()
        return
    idx = torch.as_tensor(frozen, device=params[0].device)
    saved = [p.detach()[idx].clone() for p in params]
    optimizer.step()
    with torch.no_grad():
        for p, v in zip(params, saved):
            p[idx] = v


