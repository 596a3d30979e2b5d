import math

import pytest
import torch

from avatar.geometry.jacobian import jacobian_from_params, rotation_from_head, upper_triangular


def slow_jacobian(rot6d, scale, shear):
    """Reference for one face: Gram-Schmidt on the offset 6D code, U written out entry by entry."""
    a1 = [rot6d[0] + 1.0, rot6d[1], rot6d[2]]
    a2 = [rot6d[3], rot6d[4] + 1.0, rot6d[5]]
    n1 = math.sqrt(sum(x * x for x in a1))
    b1 = [x / n1 for x in a1]
    d = sum(x * y for x, y in zip(b1, a2))
    u2 = [y - d * x for x, y in zip(b1, a2)]
    n2 = math.sqrt(sum(x * x for x in u2))
    b2 = [x / n2 for x in u2]
    b3 = [b1[1] * b2[2] - b1[2] * b2[1], b1[2] * b2[0] - b1[0] * b2[2], b1[0] * b2[1] - b1[1] * b2[0]]
    r = [[b1[i], b2[i], b3[i]] for i in range(3)]
    u = [
        [math.exp(scale[0]), shear[0], shear[1]],
        [0.0, math.exp(scale[1]), shear[2]],
        [0.0, 0.0, math.exp(scale[2])],
    ]
    return [[sum(r[i][k] * u[k][j] for k in range(3)) for j in range(3)] for i in range(3)]


@pytest.mark.parametrize("shape", [(), (5,), (2, 7)])
def test_zero_heads_give_identity_exactly(shape):
    for dtype in (torch.float32, torch.float64):
        j = jacobian_from_params(torch.zeros(*shape, 6, dtype=dtype), torch.zeros(*shape, 3, dtype=dtype), torch.zeros(*shape, 3, dtype=dtype))
        assert j.shape == (*shape, 3, 3)
        assert torch.equal(j, torch.eye(3, dtype=dtype).expand(*shape, 3, 3))


@pytest.mark.parametrize("shape", [(4,), (2, 3)])
def test_matches_slow_reference(shape):
    g = torch.Generator().manual_seed(0)
    r6 = 0.5 * torch.randn(*shape, 6, generator=g, dtype=torch.float64)
    sc = 0.3 * torch.randn(*shape, 3, generator=g, dtype=torch.float64)
    sh = 0.3 * torch.randn(*shape, 3, generator=g, dtype=torch.float64)
    j = jacobian_from_params(r6, sc, sh)
    flat_r6, flat_sc, flat_sh = r6.reshape(-1, 6), sc.reshape(-1, 3), sh.reshape(-1, 3)
    ref = torch.tensor([slow_jacobian(a.tolist(), b.tolist(), c.tolist()) for a, b, c in zip(flat_r6, flat_sc, flat_sh)], dtype=torch.float64)
    torch.testing.assert_close(j.reshape(-1, 3, 3), ref, atol=1e-12, rtol=1e-12)


def test_rotation_orthonormal_and_u_upper_triangular():
    g = torch.Generator().manual_seed(1)
    r = rotation_from_head(2.0 * torch.randn(100, 6, generator=g, dtype=torch.float64))
    torch.testing.assert_close(r.transpose(-1, -2) @ r, torch.eye(3, dtype=torch.float64).expand(100, 3, 3), atol=1e-12, rtol=0)
    torch.testing.assert_close(torch.linalg.det(r), torch.ones(100, dtype=torch.float64), atol=1e-12, rtol=0)
    u = upper_triangular(torch.randn(100, 3, generator=g), torch.randn(100, 3, generator=g))
    assert torch.equal(torch.tril(u, diagonal=-1), torch.zeros_like(u))
    assert (torch.diagonal(u, dim1=-2, dim2=-1) > 0).all()


def test_gradients_finite_and_correct():
    g = torch.Generator().manual_seed(2)
    args = [0.1 * torch.randn(6, n, generator=g, dtype=torch.float64).requires_grad_(True) for n in (6, 3, 3)]
    assert torch.autograd.gradcheck(jacobian_from_params, args)
    zeros = [torch.zeros(10, n, requires_grad=True) for n in (6, 3, 3)]
    jacobian_from_params(*zeros).square().sum().backward()
    assert all(torch.isfinite(z.grad).all() for z in zeros)
    assert zeros[1].grad.abs().sum() > 0  # scale head is live at initialisation


def test_shape_mismatch_raises():
    with pytest.raises(ValueError, match="rot6d must be"):
        jacobian_from_params(torch.zeros(3, 5), torch.zeros(3, 3), torch.zeros(3, 3))
    with pytest.raises(ValueError, match="leading shapes differ"):
        jacobian_from_params(torch.zeros(3, 6), torch.zeros(4, 3), torch.zeros(3, 3))
