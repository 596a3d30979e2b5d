"""Pose errors on poses with known answers, against a per-frame loop reference."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from avatar.eval.pose import rotation_error_deg, rotation_errors_deg, translation_error_cm, translation_errors_cm


def test_rotation_errors_match_scipy_loop():
    rng = np.random.default_rng(0)
    a = rng.normal(scale=0.8, size=(5, 7, 3))
    b = rng.normal(scale=0.8, size=(5, 7, 3))
    ref = np.array([
        np.mean([np.degrees((Rotation.from_rotvec(a[t, j]).inv() * Rotation.from_rotvec(b[t, j])).magnitude())
                 for j in range(7)])
        for t in range(5)
    ])
    np.testing.assert_allclose(rotation_errors_deg(a, b), ref, atol=1e-6)
    sel = np.array([True, False, True, False, False, False, True])
    assert rotation_error_deg(a, b, sel) == pytest.approx(
        np.mean([np.degrees((Rotation.from_rotvec(a[t, j]).inv() * Rotation.from_rotvec(b[t, j])).magnitude())
                 for t in range(5) for j in np.flatnonzero(sel)]), abs=1e-6)


def test_known_answers():
    zero = np.zeros((3, 2, 3))
    turned = zero.copy()
    turned[:, 0, 1] = np.pi  # a half turn about y on the first joint
    assert rotation_error_deg(zero, zero) == pytest.approx(0, abs=1e-6)
    assert rotation_error_deg(zero, turned) == pytest.approx(90, abs=1e-4)  # (180 + 0) / 2
    np.testing.assert_allclose(translation_errors_cm(np.zeros((2, 3)), [[0.03, 0.04, 0], [0, 0, 0]]), [5, 0])
    assert translation_error_cm(np.zeros((2, 3)), [[0.03, 0.04, 0], [0, 0, 0]]) == pytest.approx(2.5)
    with pytest.raises(ValueError):
        rotation_errors_deg(zero, zero[:, :1])
