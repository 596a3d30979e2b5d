"""The temporal prior on per-frame pose corrections (avatar.train.poses.correction_second_difference)."""

import numpy as np
import torch

from avatar.train.poses import correction_second_difference


def second_difference_reference(d_rot: np.ndarray, d_trans: np.ndarray) -> float:
    """Slow obvious version: loop over frames and joints."""
    T, J = d_rot.shape[:2]
    rot = [np.sum((d_rot[t + 1, j] - 2 * d_rot[t, j] + d_rot[t - 1, j]) ** 2) for t in range(1, T - 1) for j in range(J)]
    trans = [np.sum((d_trans[t + 1] - 2 * d_trans[t] + d_trans[t - 1]) ** 2) for t in range(1, T - 1)]
    return float(np.mean(rot) + np.mean(trans))


def test_matches_the_reference_and_ignores_linear_drift():
    rng = np.random.default_rng(0)
    d_rot, d_trans = rng.normal(size=(7, 4, 3)), rng.normal(size=(7, 3))
    got = correction_second_difference(torch.as_tensor(d_rot), torch.as_tensor(d_trans)).item()
    assert np.isclose(got, second_difference_reference(d_rot, d_trans), rtol=1e-10)
    # a correction drifting linearly over time (a steady estimator bias) costs nothing
    t = np.arange(7.0)
    ramp_rot = t[:, None, None] * rng.normal(size=(1, 4, 3)) + rng.normal(size=(1, 4, 3))
    ramp_trans = t[:, None] * rng.normal(size=(1, 3))
    assert abs(correction_second_difference(torch.as_tensor(ramp_rot), torch.as_tensor(ramp_trans)).item()) < 1e-20
    # zero corrections (a perfectly tracked motion, however fast) cost nothing and pull nowhere
    d_rot, d_trans = torch.zeros(8, 3, 3, requires_grad=True), torch.zeros(8, 3, requires_grad=True)
    prior = correction_second_difference(d_rot, d_trans)
    prior.backward()
    assert prior.item() == 0.0 and d_rot.grad.abs().max() == 0 and d_trans.grad.abs().max() == 0
    # fewer than three frames have no second difference
    assert correction_second_difference(torch.ones(2, 4, 3), torch.ones(2, 3)).item() == 0.0
