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


def smooth_over_frames(x: torch.Tensor, sigma: float) -> torch.Tensor:
    """x [T,...] smoothed along frames by a Gaussian of `sigma` frames -> [T,...] (sigma 0: x).

    The ends are padded by odd reflection (2 x_0 - x_k), so a trajectory linear in time is unchanged.
    """
    T = x.shape[0]
    r = min(int(np.ceil(3 * sigma)), T - 1)
    if sigma <= 0 or r < 1:
        return x
    flat = x.reshape(T, -1)  # [T,C]
    k = torch.arange(-r, r + 1, dtype=x.dtype, device=x.device)
    kernel = torch.exp(-0.5 * (k / sigma) ** 2)
    kernel = kernel / kernel.sum()
    padded = torch.cat([2 * flat[:1] - flat[1:r + 1].flip(0), flat, 2 * flat[-1:] - flat[-r - 1:-1].flip(0)])  # [T+2r,C]
    out = torch.nn.functional.conv1d(padded.T[:, None], kernel[None, None])[:, 0].T  # [T,C]
    return out.reshape(x.shape)


def temporal_prior(R: torch.Tensor, t: torch.Tensor, sigma: float) -> torch.Tensor:
    """Jitter prior on a pose trajectory: the mean squared second difference over frames of its
    high-frequency part, R - smooth(R) for rotation matrices R [T,J,3,3] (Frobenius) and t - smooth(t)
    for translations t [T,3] (metres), smooth = smooth_over_frames with `sigma` frames. 0 for fewer
    than 3 frames.

    Motion slower than about 1/(2 pi sigma) cycles per frame passes the smoothing and costs almost
    nothing however large it is (a steady turn, bends over 12 frames), while frame-to-frame jitter
    (an estimator's, or the corrections') is penalised in full. The plain second difference of the
    poses (sigma -> infinity) pulled real fast motion toward a smoothed trajectory.
    """
    if R.shape[0] < 3:
        return R.sum() * 0.0
    hR, ht = R - smooth_over_frames(R, sigma), t - smooth_over_frames(t, sigma)
    dR = hR[2:] - 2 * hR[1:-1] + hR[:-2]  # [T-2,J,3,3]
    dt = ht[2:] - 2 * ht[1:-1] + ht[:-2]  # [T-2,3]
    return dR.pow(2).sum((-1, -2)).mean() + dt.pow(2).sum(-1).mean()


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


