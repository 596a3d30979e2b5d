"""avatar.geometry.validate: the one point-set and mesh validator (numpy and torch)."""

import numpy as np
import pytest
import torch

from avatar.geometry.validate import check_mesh, check_points

TRI_V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
TRI_F = np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int32)


def test_numpy_form_from_numpy_and_torch():
    for v, f in [(TRI_V.astype(np.float32), TRI_F), (torch.from_numpy(TRI_V), torch.from_numpy(TRI_F))]:
        cv, cf = check_mesh(v, f)
        assert isinstance(cv, np.ndarray) and cv.dtype == np.float64 and cv.flags.c_contiguous
        assert isinstance(cf, np.ndarray) and cf.dtype == np.int64 and cf.flags.c_contiguous
        np.testing.assert_array_equal(cv, TRI_V)
        np.testing.assert_array_equal(cf, TRI_F)
    p = check_points(TRI_V[::2].T.copy().T)  # a non-contiguous view in
    assert p.flags.c_contiguous and p.shape == (2, 3)


@pytest.mark.parametrize("verts, faces, match", [
    (TRI_V[:, :2], TRI_F, r"m_verts must be \[N,3\] points"),
    (np.zeros((0, 3)), TRI_F, "m_verts is empty"),
    (np.where(np.eye(4, 3, dtype=bool), np.nan, TRI_V), TRI_F, "m_verts contain NaN or Inf"),
    (TRI_V.astype(str), TRI_F, "m_verts must be real numbers"),
    (TRI_V, TRI_F[:, :2], r"m_faces must be \[F,3\]"),
    (TRI_V, TRI_F.astype(float), "m_faces must be integer"),
    (TRI_V, np.zeros((0, 3), np.int64), "m_faces is empty"),
    (TRI_V, TRI_F + 2, r"m_faces index out of range \[0, 4\): min 2, max 5"),
    (TRI_V, TRI_F - 1, r"m_faces index out of range \[0, 4\): min -1, max 2"),
])
def test_numpy_errors_name_the_argument(verts, faces, match):
    with pytest.raises(ValueError, match=match):
        check_mesh(verts, faces, "m")


def test_torch_form_checks_in_place():
    v = torch.from_numpy(TRI_V).float()[None].expand(2, -1, -1).requires_grad_()
    f = torch.from_numpy(TRI_F).long()
    out_v, out_f = check_mesh(v, f, "r", numpy=False, batched=True)
    assert out_v is v and out_f is f  # no copy, the autograd graph is untouched
    check_mesh(v[0], f.int(), "r", numpy=False)
    bad = [
        (v[0], f, True, r"r_verts must be a \[B,N,3\] tensor"),
        (v, f, False, r"r_verts must be a \[N,3\] tensor"),
        (TRI_V[None], f, True, r"r_verts must be a \[B,N,3\] tensor"),
        (v.detach().double().long(), f, True, "r_verts must be floating"),
        (v.detach() * torch.tensor([1.0, float("inf"), 1.0]), f, True, "r_verts contain NaN or Inf"),
        (v, f.to(torch.uint8), True, r"r_faces must be integer \(int32 or int64\)"),
        (v, f.float(), True, "r_faces must be integer"),
        (v, TRI_F, True, r"r_faces must be a \[F,3\] tensor"),
        (v, f + 3, True, r"r_faces index out of range \[0, 4\)"),
    ]
    for verts, faces, batched, match in bad:
        with pytest.raises(ValueError, match=match):
            check_mesh(verts, faces, "r", numpy=False, batched=batched)
    with pytest.raises(ValueError, match="numpy=False"):
        check_mesh(v, f, "r", batched=True)
