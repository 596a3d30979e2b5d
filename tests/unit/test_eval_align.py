"""Tests for avatar.eval.align: Kabsch/Umeyama, ICP, surface sampling."""

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from avatar.eval import align


def lumpy_mesh(subdiv=4):
    """An asymmetric closed blob about 1 m tall (no rotational symmetry, so ICP is well posed)."""
    m = trimesh.creation.icosphere(subdivisions=subdiv)
    v = np.asarray(m.vertices, dtype=np.float64)
    x, y, z = v.T
    r = 1.0 + 0.25 * np.sin(3 * x + 1.0) * np.cos(2 * y) + 0.15 * z + 0.1 * x * y
    v = v * r[:, None] * np.array([0.3, 0.55, 0.2]) + np.array([0.1, 0.9, -0.05])
    return v, np.asarray(m.faces, dtype=np.int64)


def rigid(deg, axis, t):
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(np.deg2rad(deg) * np.asarray(axis) / np.linalg.norm(axis)).as_matrix()
    T[:3, 3] = t
    return T


def rot_err_deg(R1, R2):
    c = (np.trace(R1.T @ R2) - 1) / 2
    return np.rad2deg(np.arccos(np.clip(c, -1, 1)))


# ----------------------------------------------------------------------------- kabsch


@pytest.mark.parametrize("n", [3, 10, 500])
def test_kabsch_matches_scipy_align_vectors(n):
    rng = np.random.default_rng(n)
    src = rng.normal(size=(n, 3))
    T_true = rigid(37.0, rng.normal(size=3), rng.normal(size=3))
    dst = align.apply_transform(T_true, src) + 1e-3 * rng.normal(size=(n, 3))
    w = rng.random(n) + 0.1
    T = align.kabsch(src, dst, weights=w)
    # reference: scipy on weighted-centred vectors, R such that dst_c ~ R src_c
    ws = w / w.sum()
    sc, dc = src - ws @ src, dst - ws @ dst
    R_ref, _ = Rotation.align_vectors(dc, sc, weights=w)
    np.testing.assert_allclose(T[:3, :3], R_ref.as_matrix(), atol=1e-9)
    np.testing.assert_allclose(T[:3, 3], ws @ dst - R_ref.as_matrix() @ (ws @ src), atol=1e-9)


def test_kabsch_exact_and_scale_and_no_reflection():
    rng = np.random.default_rng(1)
    src = rng.normal(size=(50, 3))
    T_true = rigid(120.0, [1, 2, 3], [0.3, -0.2, 1.0])
    np.testing.assert_allclose(align.kabsch(src, align.apply_transform(T_true, src)), T_true, atol=1e-10)
    S = T_true.copy()
    S[:3, :3] *= 1.3
    T_s = align.kabsch(src, align.apply_transform(S, src), with_scale=True)
    np.testing.assert_allclose(T_s, S, atol=1e-10)
    # without the scale flag the rotation stays a proper rotation
    T_r = align.kabsch(src, align.apply_transform(S, src))
    np.testing.assert_allclose(np.linalg.det(T_r[:3, :3]), 1.0, atol=1e-10)
    # a mirrored target must still give det = +1 (no reflection)
    T_m = align.kabsch(src, src * np.array([-1.0, 1.0, 1.0]))
    assert np.linalg.det(T_m[:3, :3]) == pytest.approx(1.0)


def test_kabsch_bad_input():
    with pytest.raises(ValueError, match="same shape"):
        align.kabsch(np.zeros((4, 3)), np.zeros((5, 3)))
    with pytest.raises(ValueError, match="NaN"):
        align.kabsch(np.full((4, 3), np.nan), np.zeros((4, 3)))


# ----------------------------------------------------------------------------- sampling


def test_sample_surface_area_weighted_on_surface_and_seeded():
    # two triangles with areas 1:3
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [3, 0, 1], [0, 2, 1]], float)
    f = np.array([[0, 1, 2], [3, 4, 5]])
    areas = align.face_areas(v, f)
    np.testing.assert_allclose(areas, [0.5, 3.0])
    p, fid = align.sample_surface(v, f, 20000, seed=3)
    share = np.mean(fid == 1)
    assert abs(share - 3.0 / 3.5) < 0.01
    # samples lie in their triangle: barycentric coordinates all in [0, 1]
    a, b, c = v[f[fid, 0]], v[f[fid, 1]], v[f[fid, 2]]
    M = np.stack([b - a, c - a], axis=-1)  # [n,3,2]
    uv = np.linalg.lstsq(M[0], (p[fid == 0] - a[fid == 0]).T, rcond=None)[0]
    assert (uv >= -1e-12).all() and (uv.sum(0) <= 1 + 1e-12).all()
    # uniform within a triangle: mean of the samples is the centroid
    np.testing.assert_allclose(p[fid == 1].mean(0), v[3:].mean(0), atol=0.03)
    p2, _ = align.sample_surface(v, f, 20000, seed=3)
    np.testing.assert_array_equal(p, p2)
    p3, _ = align.sample_surface(v, f, 20000, seed=4)
    assert not np.allclose(p, p3)


def test_sample_surface_bad_input():
    with pytest.raises(ValueError, match="faces"):
        align.sample_surface(np.zeros((3, 3)), np.array([[0, 1, 3]]), 10)
    with pytest.raises(ValueError, match="zero surface area"):
        align.sample_surface(np.zeros((3, 3)), np.array([[0, 1, 2]]), 10)


# ----------------------------------------------------------------------------- ICP


@pytest.mark.parametrize("deg,axis,t", [
    (20.0, [0, 1, 0], [0.03, -0.02, 0.04]),
    (15.0, [1, 0.5, -0.3], [-0.05, 0.01, 0.02]),
    (8.0, [0.2, -1, 0.7], [0.0, 0.05, 0.0]),
])
def test_align_mesh_recovers_rigid_motion(deg, axis, t):
    gt_v, f = lumpy_mesh()
    T_move = rigid(deg, axis, t)
    pred_v = align.apply_transform(T_move, gt_v)
    aligned, T, info = align.align_mesh(pred_v, f, gt_v, f, n_samples=3000, seed=0, return_info=True)
    T_true = np.linalg.inv(T_move)
    assert info["converged"]
    assert rot_err_deg(T[:3, :3], T_true[:3, :3]) < 0.1
    assert np.linalg.norm(T[:3, 3] - T_true[:3, 3]) < 5e-4
    assert np.abs(aligned - gt_v).max() < 5e-4
    assert info["rmse"] < 1e-4


def test_icp_point_to_point_and_point_to_plane_on_point_sets():
    gt_v, f = lumpy_mesh()
    dst, fid = align.sample_surface(gt_v, f, 4000, seed=1)
    T_move = rigid(20.0, [0.3, 1, 0.1], [0.02, 0.03, -0.01])
    src = align.apply_transform(T_move, dst)  # exact correspondences exist
    T_true = np.linalg.inv(T_move)
    T, info = align.icp(src, dst, max_iters=200, tol=1e-9)
    assert rot_err_deg(T[:3, :3], T_true[:3, :3]) < 0.1
    assert np.linalg.norm(T[:3, 3] - T_true[:3, 3]) < 5e-4
    # point-to-plane with the true face normals converges in far fewer iterations
    q = align.SurfaceQuery(gt_v, f)
    T2, info2 = align.icp(src, dst, dst_normals=q.face_normals[fid], max_iters=200, tol=1e-9)
    assert rot_err_deg(T2[:3, :3], T_true[:3, :3]) < 0.1
    assert info2["iterations"] < info["iterations"]
    # the RMSE falls
    assert info["rmse_history"][-1] < 0.1 * info["rmse_history"][0]


def test_icp_with_scale():
    gt_v, f = lumpy_mesh(3)
    dst, _ = align.sample_surface(gt_v, f, 2000, seed=2)
    S = rigid(10.0, [0, 1, 0], [0.01, 0.0, 0.02])
    S[:3, :3] *= 1.05
    src = align.apply_transform(S, dst)
    T, _ = align.icp(src, dst, with_scale=True, max_iters=300, tol=1e-10)
    np.testing.assert_allclose(T, np.linalg.inv(S), atol=1e-4)
    with pytest.raises(ValueError, match="point-to-plane"):
        align.icp(src, dst, with_scale=True, dst_normals=dst)


def test_icp_trimming_rejects_outliers():
    gt_v, f = lumpy_mesh()
    T_move = rigid(10.0, [1, 1, 0], [0.02, 0.0, 0.01])
    src, _ = align.sample_surface(align.apply_transform(T_move, gt_v), f, 3000, seed=5)
    rng = np.random.default_rng(0)
    outliers = rng.uniform(-1, 1, size=(300, 3)) + np.array([1.5, 0.9, 0.0])  # a floater blob to one side
    src_o = np.concatenate([src, outliers])
    T_true = np.linalg.inv(T_move)
    T_plain, _ = align.icp_to_mesh(src_o, gt_v, f, max_iters=10)
    T_trim, info = align.icp_to_mesh(src_o, gt_v, f, trim=0.85)
    err_plain = np.linalg.norm(T_plain[:3, 3] - T_true[:3, 3])
    err_trim = np.linalg.norm(T_trim[:3, 3] - T_true[:3, 3])
    assert err_plain > 5e-3  # the floaters drag plain ICP off
    assert err_trim < 1e-3
    assert rot_err_deg(T_trim[:3, :3], T_true[:3, :3]) < 0.1
    assert info["n_inliers"] <= int(np.ceil(0.85 * len(src_o)))
    # a max correspondence distance also removes them
    T_md, _ = align.icp_to_mesh(src_o, gt_v, f, max_distance=0.1)
    assert np.linalg.norm(T_md[:3, 3] - T_true[:3, 3]) < 1e-3


def test_icp_stops_once_the_distance_has_converged():
    """rtol: ICP of a non-rigidly different copy (a residual remains, as for a reconstruction) stops when an
    iteration improves the RMS distance by less than rtol of it, well before max_iters, at the alignment
    the full run reaches; info["rmse"] is the returned transform's."""
    gt_v, f = lumpy_mesh()
    bumps = 0.004 * np.sin(9 * gt_v[:, [1]]) * np.cos(7 * gt_v[:, [0]]) * np.array([[1.0, 0.5, -0.8]])
    pred = align.apply_transform(rigid(6.0, [0.2, 1, 0.4], [0.02, -0.01, 0.03]), gt_v + bumps)
    src, _ = align.sample_surface(pred, f, 3000, seed=3)
    T_full, full = align.icp_to_mesh(src, gt_v, f, max_iters=20, tol=0.0)
    T, info = align.icp_to_mesh(src, gt_v, f, max_iters=20, tol=0.0, rtol=1e-5)
    assert not full["converged"] and full["iterations"] == 20
    assert info["converged"] and info["iterations"] < 12
    h = info["rmse_history"]
    assert h[-2] - h[-1] < 1e-5 * h[-1] and all(a - b >= 1e-5 * b for a, b in zip(h[:-2], h[1:-1]))
    rms = np.sqrt(np.mean(align.SurfaceQuery(gt_v, f).closest(align.apply_transform(T, src))[0]))
    assert info["rmse"] == pytest.approx(rms, rel=1e-9) and rms <= min(h) + 1e-12
    assert rms == pytest.approx(full["rmse"], rel=1e-4)
    assert rot_err_deg(T[:3, :3], T_full[:3, :3]) < 0.01 and np.linalg.norm(T[:3, 3] - T_full[:3, 3]) < 1e-4
    # off by default: the same loop as before
    T0, info0 = align.icp_to_mesh(src, gt_v, f, max_iters=20, tol=0.0, rtol=0.0)
    assert info0["iterations"] == 20 and np.array_equal(T0, T_full)


def test_icp_bad_arguments():
    p = np.random.default_rng(0).normal(size=(10, 3))
    with pytest.raises(ValueError, match="trim"):
        align.icp(p, p, trim=0.0)
    with pytest.raises(ValueError, match="rtol"):
        align.icp(p, p, rtol=-1e-3)
    with pytest.raises(ValueError, match="init"):
        align.icp(p, p, init=np.eye(3))
    with pytest.raises(ValueError, match="correspondences"):
        align.icp(p, p + 10.0, max_distance=0.1)
    with pytest.raises(ValueError, match=r"\[N,3\]"):
        align.icp(p[:, :2], p)
