"""avatar.geometry.rotations against scipy's Rotation, plus float64 gradchecks (also at and near zero angle)."""

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from avatar.geometry.rotations import (
    axis_angle_to_matrix,
    matrix_to_axis_angle,
    matrix_to_rotation_6d,
    rotation_6d_to_matrix,
)


def _random_aa(n, rng, max_angle=np.pi):
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    return axis * rng.uniform(0, max_angle, size=(n, 1))


@pytest.mark.parametrize("batch", [(), (7,), (2, 5)])
def test_axis_angle_to_matrix_matches_scipy(batch):
    rng = np.random.default_rng(0)
    n = int(np.prod(batch)) if batch else 1
    aa = _random_aa(n, rng)
    aa[0] = 0.0  # exact zero
    if n > 1:
        aa[1] *= 1e-5 / np.linalg.norm(aa[1])  # tiny angle, series branch
    R = axis_angle_to_matrix(torch.tensor(aa.reshape(batch + (3,))))
    assert R.shape == batch + (3, 3)
    np.testing.assert_allclose(R.reshape(-1, 3, 3).numpy(), Rotation.from_rotvec(aa).as_matrix(), atol=1e-12)


def test_axis_angle_to_matrix_float32_values():
    rng = np.random.default_rng(1)
    aa = _random_aa(100, rng)
    R = axis_angle_to_matrix(torch.tensor(aa, dtype=torch.float32))
    assert R.dtype == torch.float32
    np.testing.assert_allclose(R.numpy(), Rotation.from_rotvec(aa).as_matrix(), atol=2e-6)


def test_matrix_to_axis_angle_matches_scipy():
    rng = np.random.default_rng(2)
    aa = _random_aa(500, rng, max_angle=np.pi - 1e-3)
    aa[:3] = 0.0
    aa[3] = [1e-7, -2e-7, 3e-7]
    # angles near pi and rotations about each coordinate axis exercise every Shepperd branch
    aa[4:7] = np.eye(3) * (np.pi - 1e-6)
    aa[7] = np.array([1.0, 1.0, 0.0]) / np.sqrt(2) * 3.1
    out = matrix_to_axis_angle(torch.tensor(Rotation.from_rotvec(aa).as_matrix())).numpy()
    np.testing.assert_allclose(out, Rotation.from_matrix(Rotation.from_rotvec(aa).as_matrix()).as_rotvec(), atol=1e-9)
    np.testing.assert_allclose(out, aa, atol=1e-9)


def test_matrix_to_axis_angle_batch_shape_and_angle_range():
    R = torch.tensor(Rotation.random(24, random_state=3).as_matrix()).reshape(2, 3, 4, 3, 3)
    aa = matrix_to_axis_angle(R)
    assert aa.shape == (2, 3, 4, 3)
    assert (aa.norm(dim=-1) <= np.pi + 1e-9).all()
    torch.testing.assert_close(axis_angle_to_matrix(aa), R, atol=1e-12, rtol=0)


def test_6d_round_trip_and_gram_schmidt():
    rng = np.random.default_rng(4)
    R = torch.tensor(Rotation.random(50, random_state=4).as_matrix())
    d6 = matrix_to_rotation_6d(R)
    assert d6.shape == (50, 6)
    torch.testing.assert_close(d6[:, :3], R[:, :, 0])  # first column
    torch.testing.assert_close(d6[:, 3:], R[:, :, 1])  # second column
    torch.testing.assert_close(rotation_6d_to_matrix(d6), R, atol=1e-12, rtol=0)
    # Unnormalised, non-orthogonal input: result is a rotation whose first column is a1's direction and
    # whose second column lies in span(a1, a2) on a2's side.
    x = torch.tensor(rng.normal(size=(50, 6)))
    M = rotation_6d_to_matrix(x)
    torch.testing.assert_close(M.transpose(-1, -2) @ M, torch.eye(3, dtype=M.dtype).expand(50, 3, 3), atol=1e-12, rtol=0)
    torch.testing.assert_close(torch.linalg.det(M), torch.ones(50, dtype=M.dtype))
    torch.testing.assert_close(M[:, :, 0], x[:, :3] / x[:, :3].norm(dim=-1, keepdim=True))
    assert ((M[:, :, 1] * x[:, 3:]).sum(-1) > 0).all()
    assert (torch.linalg.cross(x[:, :3], x[:, 3:], dim=-1) * M[:, :, 2]).sum(-1).gt(0).all()


def _aa_inputs():
    rng = np.random.default_rng(5)
    return [
        torch.zeros(2, 3, dtype=torch.float64),  # exactly zero
        torch.tensor(rng.normal(size=(2, 3)) * 1e-5),  # series branch
        torch.tensor(rng.normal(size=(2, 3)) * 2e-3),  # just above the series threshold
        torch.tensor(_random_aa(4, rng, max_angle=3.0)),
    ]


@pytest.mark.parametrize("case", range(4))
def test_axis_angle_to_matrix_gradcheck(case):
    aa = _aa_inputs()[case].requires_grad_(True)
    assert torch.autograd.gradcheck(axis_angle_to_matrix, (aa,), eps=1e-7, atol=1e-7)


def test_axis_angle_gradient_at_zero_is_skew_basis():
    aa = torch.zeros(3, dtype=torch.float64, requires_grad=True)
    J = torch.autograd.functional.jacobian(axis_angle_to_matrix, aa)  # [3,3,3]
    basis = torch.tensor(
        [[[0, 0, 0], [0, 0, -1], [0, 1, 0]], [[0, 0, 1], [0, 0, 0], [-1, 0, 0]], [[0, -1, 0], [1, 0, 0], [0, 0, 0]]],
        dtype=torch.float64,
    )
    torch.testing.assert_close(J.permute(2, 0, 1), basis)


@pytest.mark.parametrize("case", range(4))
def test_matrix_to_axis_angle_gradcheck_on_round_trip(case):
    # Differentiating through aa -> R -> aa exercises matrix_to_axis_angle's backward on SO(3); the
    # composite is the identity (angles < pi), so its Jacobian must also be I.
    aa = _aa_inputs()[case].requires_grad_(True)
    f = lambda x: matrix_to_axis_angle(axis_angle_to_matrix(x))
    assert torch.autograd.gradcheck(f, (aa,), eps=1e-7, atol=1e-7)
    J = torch.autograd.functional.jacobian(f, aa)  # [n,3,n,3]
    n = aa.shape[0]
    torch.testing.assert_close(J.reshape(3 * n, 3 * n), torch.eye(3 * n, dtype=torch.float64), atol=1e-8, rtol=0)


def test_6d_gradcheck():
    rng = np.random.default_rng(6)
    x = torch.tensor(rng.normal(size=(3, 6)), requires_grad=True)
    assert torch.autograd.gradcheck(rotation_6d_to_matrix, (x,))
    R = torch.tensor(Rotation.random(3, random_state=6).as_matrix(), requires_grad=True)
    assert torch.autograd.gradcheck(matrix_to_rotation_6d, (R,))


def test_bad_shapes_raise():
    with pytest.raises(ValueError, match="aa"):
        axis_angle_to_matrix(torch.zeros(4, 2))
    with pytest.raises(ValueError, match="R"):
        matrix_to_axis_angle(torch.zeros(4, 3))
    with pytest.raises(ValueError, match="d6"):
        rotation_6d_to_matrix(torch.zeros(4, 5))
