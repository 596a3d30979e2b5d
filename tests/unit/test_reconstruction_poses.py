"""The temporal jitter prior on pose trajectories (avatar.reconstruction.poses.smooth_over_frames, temporal_prior)."""

import numpy as np
import torch

from avatar.geometry.rotations import axis_angle_to_matrix
from avatar.reconstruction.poses import smooth_over_frames, temporal_prior


def smooth_reference(x: np.ndarray, sigma: float) -> np.ndarray:
    """Slow obvious version: a loop over frames, the ends extended by odd reflection."""
    T, r = len(x), min(int(np.ceil(3 * sigma)), len(x) - 1)
    w = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma) ** 2)
    w /= w.sum()

    def at(i):
        if i < 0:
            return 2 * x[0] - x[-i]
        if i >= T:
            return 2 * x[-1] - x[2 * (T - 1) - i]
        return x[i]

    return np.stack([sum(w[k + r] * at(t + k) for k in range(-r, r + 1)) for t in range(T)])


def test_smoothing_matches_the_reference_and_keeps_linear_motion():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(9, 2, 3))
    np.testing.assert_allclose(smooth_over_frames(torch.as_tensor(x), 1.3).numpy(), smooth_reference(x, 1.3), atol=1e-12)
    ramp = np.arange(9.0)[:, None] * rng.normal(size=(1, 3)) + rng.normal(size=(1, 3))
    np.testing.assert_allclose(smooth_over_frames(torch.as_tensor(ramp), 1.0).numpy(), ramp, atol=1e-12)
    np.testing.assert_array_equal(smooth_over_frames(torch.as_tensor(x), 0.0).numpy(), x)


def trajectory(T, deg_per_frame, bend_period, jitter_deg=0.0, seed=0):
    """Rotation matrices [T,2,3,3] (a steady turn; a +-30 degree bend) and translations [T,3] (4 cm a frame)."""
    t = np.arange(T)
    aa = np.zeros((T, 2, 3))
    aa[:, 0, 1] = np.deg2rad(deg_per_frame * t)
    aa[:, 1, 2] = np.deg2rad(40 + 30 * np.sin(2 * np.pi * t / bend_period))
    aa += np.deg2rad(jitter_deg) * np.random.default_rng(seed).normal(size=aa.shape)
    trans = np.stack([0.04 * t, np.zeros(T), np.zeros(T)], 1)
    return axis_angle_to_matrix(torch.as_tensor(aa)), torch.as_tensor(trans)


def plain_second_difference(R, t):
    """The old prior: mean squared second difference of the poses themselves."""
    dR, dt = R[2:] - 2 * R[1:-1] + R[:-2], t[2:] - 2 * t[1:-1] + t[:-2]
    return (dR.pow(2).sum((-1, -2)).mean() + dt.pow(2).sum(-1).mean()).item()


def test_prior_spares_fast_motion_and_penalises_jitter():
    """A 15-degree turn per frame with bends over 12 frames costs a small fraction of what the plain
    second difference charged it, and far less than 3 degrees of frame-to-frame jitter costs."""
    R, t = trajectory(24, 15.0, 12)
    fast = temporal_prior(R, t, 1.0).item()
    Rj, tj = trajectory(24, 0.0, 1e9, jitter_deg=3.0)
    jitter = temporal_prior(Rj, tj, 1.0).item()
    assert fast < 0.1 * plain_second_difference(R, t), (fast, plain_second_difference(R, t))  # 4.5%
    assert fast < 0.1 * jitter, (fast, jitter)  # 1%
    assert temporal_prior(R[:2], t[:2], 1.0).item() == 0.0
