"""Rotation conversions in torch: axis-angle, rotation matrices and the 6D representation.

All functions are batched over any leading dims, differentiable, and run on the inputs' device.
Rotation matrices act on column vectors (x' = R x).
"""

import torch

# Below this squared angle the trigonometric ratios are evaluated by their Taylor series, which keeps
# values and gradients exact at (and near) zero angle in float32 and float64.
_SMALL_ANGLE_SQ = 1e-6


def _check_last(x: torch.Tensor, shape: tuple[int, ...], name: str) -> None:
    if not torch.is_tensor(x):
        raise TypeError(f"{name}: expected a torch.Tensor, got {type(x).__name__}")
    if tuple(x.shape[x.dim() - len(shape):]) != shape or x.dim() < len(shape):
        raise ValueError(f"{name}: expected shape [..., {', '.join(map(str, shape))}], got {tuple(x.shape)}")


def _skew(v: torch.Tensor) -> torch.Tensor:
    """Cross-product matrix [v]x with [v]x u = v x u.  v [...,3] -> [...,3,3]."""
    x, y, z = v.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack([o, -z, y, z, o, -x, -y, x, o], dim=-1).reshape(v.shape + (3,))


def axis_angle_to_matrix(aa: torch.Tensor) -> torch.Tensor:
    """Rodrigues' formula R = I + a [k]x + b [k]x^2 with a = sin(t)/t, b = (1 - cos t)/t^2 (k = aa, t = |aa|).

    aa [...,3] (rotation axis times angle in radians) -> R [...,3,3].
    Near t = 0 the ratios use their Taylor series in t^2, so the value and the gradient (dR/daa = [e]x at 0)
    are exact there; the large-angle branch never sees t = 0 (no NaN leaks through torch.where).
    """
    _check_last(aa, (3,), "axis_angle_to_matrix(aa)")
    t2 = (aa * aa).sum(-1)  # [...]
    small = t2 < _SMALL_ANGLE_SQ
    t2_safe = torch.where(small, torch.ones_like(t2), t2)
    t_safe = torch.sqrt(t2_safe)
    a = torch.where(small, 1 - t2 / 6 + t2 * t2 / 120, torch.sin(t_safe) / t_safe)
    b = torch.where(small, 0.5 - t2 / 24 + t2 * t2 / 720, (1 - torch.cos(t_safe)) / t2_safe)
    K = _skew(aa)  # [...,3,3]
    eye = torch.eye(3, dtype=aa.dtype, device=aa.device).expand(K.shape)
    return eye + a[..., None, None] * K + b[..., None, None] * (K @ K)


def _matrix_to_quaternion(R: torch.Tensor) -> torch.Tensor:
    """R [...,3,3] -> unit quaternion (w, x, y, z) [...,4] with w >= 0.

    Shepperd's method: of the four algebraically equivalent formulas, each divides by one of 4w, 4x, 4y, 4z;
    use the one with the largest divisor, so no element is ever computed from a small denominator.
    """
    m00, m01, m02 = R[..., 0, 0], R[..., 0, 1], R[..., 0, 2]
    m10, m11, m12 = R[..., 1, 0], R[..., 1, 1], R[..., 1, 2]
    m20, m21, m22 = R[..., 2, 0], R[..., 2, 1], R[..., 2, 2]
    # 4 * (w^2, x^2, y^2, z^2), clamped so sqrt is defined (and its gradient finite) for the chosen one.
    sq = torch.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1)
    r = torch.sqrt(sq.clamp_min(1e-12))  # [...,4], r_k = 2 |q_k|
    # Row k: 4 q_k q = (2 q_k) * q, expressed with off-diagonal sums/differences.
    cand = torch.stack(
        [
            torch.stack([sq[..., 0], m21 - m12, m02 - m20, m10 - m01], -1),
            torch.stack([m21 - m12, sq[..., 1], m10 + m01, m02 + m20], -1),
            torch.stack([m02 - m20, m10 + m01, sq[..., 2], m12 + m21], -1),
            torch.stack([m10 - m01, m02 + m20, m12 + m21, sq[..., 3]], -1),
        ],
        -2,
    )  # [...,4,4]
    cand = cand / (2 * r[..., :, None])
    best = sq.argmax(-1)  # [...]
    q = torch.gather(cand, -2, best[..., None, None].expand(best.shape + (1, 4))).squeeze(-2)
    q = q / torch.linalg.vector_norm(q, dim=-1, keepdim=True)
    return torch.where(q[..., :1] < 0, -q, q)


def matrix_to_axis_angle(R: torch.Tensor) -> torch.Tensor:
    """R [...,3,3] (rotation matrices) -> axis-angle [...,3] with angle in [0, pi].

    Goes through the quaternion (w, v): angle = 2 atan2(|v|, w), aa = v * angle / |v|. For small |v| the ratio
    2 atan2(s, w) / s is replaced by its series 2/w (1 - s^2/(3 w^2)), exact and differentiable at zero.
    """
    _check_last(R, (3, 3), "matrix_to_axis_angle(R)")
    q = _matrix_to_quaternion(R)
    w, v = q[..., 0], q[..., 1:]
    s2 = (v * v).sum(-1)
    small = s2 < _SMALL_ANGLE_SQ
    s_safe = torch.sqrt(torch.where(small, torch.ones_like(s2), s2))
    w_safe = torch.where(small, w, torch.ones_like(w))  # w ~ 1 on the small branch
    ratio = torch.where(
        small,
        2 / w_safe * (1 - s2 / (3 * w_safe * w_safe)),
        2 * torch.atan2(s_safe, w) / s_safe,
    )
    return v * ratio[..., None]


def rotation_6d_to_matrix(d6: torch.Tensor) -> torch.Tensor:
    """6D rotation (Zhou et al. 2019) -> R.  d6 [...,6] -> [...,3,3].

    d6 holds two 3-vectors a1 = d6[..., :3], a2 = d6[..., 3:], the (unnormalised) first and second COLUMNS of R.
    Gram-Schmidt: b1 = a1/|a1|, b2 = normalise(a2 - (b1.a2) b1), b3 = b1 x b2; R = [b1 b2 b3] as columns.
    """
    _check_last(d6, (6,), "rotation_6d_to_matrix(d6)")
    a1, a2 = d6[..., :3], d6[..., 3:]
    b1 = a1 / torch.linalg.vector_norm(a1, dim=-1, keepdim=True)
    u2 = a2 - (b1 * a2).sum(-1, keepdim=True) * b1
    b2 = u2 / torch.linalg.vector_norm(u2, dim=-1, keepdim=True)
    b3 = torch.linalg.cross(b1, b2, dim=-1)
    return torch.stack([b1, b2, b3], dim=-1)


def matrix_to_rotation_6d(R: torch.Tensor) -> torch.Tensor:
    """R [...,3,3] -> its first two columns concatenated, [...,6] (inverse of rotation_6d_to_matrix on SO(3))."""
    _check_last(R, (3, 3), "matrix_to_rotation_6d(R)")
    return torch.cat([R[..., :, 0], R[..., :, 1]], dim=-1)


def matrix_to_quaternion(R: torch.Tensor) -> torch.Tensor:
    """R [...,3,3] (rotation matrices) -> unit quaternions (w, x, y, z) [...,4] with w >= 0."""
    _check_last(R, (3, 3), "matrix_to_quaternion(R)")
    return _matrix_to_quaternion(R)


def quaternion_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """Quaternions (w, x, y, z) [...,4], any non-zero norm (normalised here) -> R [...,3,3]."""
    _check_last(q, (4,), "quaternion_to_matrix(q)")
    w, x, y, z = (q / torch.linalg.vector_norm(q, dim=-1, keepdim=True)).unbind(-1)
    return torch.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        dim=-1,
    ).reshape(q.shape[:-1] + (3, 3))  # fmt: skip
