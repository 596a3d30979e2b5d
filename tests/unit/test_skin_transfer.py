import numpy as np
import pytest
import scipy.sparse as sp

import igl
from avatar.body.skin_transfer import barycentric, transfer_skin_weights
from avatar.geometry.remesh import remesh
from tests.helpers.meshes import icosphere

DIRS = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1.0]])


def smooth_weights(points):
    """Known smooth skin weights: softmax of 3 (p . d_j) over six directions. [n,6]."""
    z = 3.0 * points @ DIRS.T
    e = np.exp(z - z.max(1, keepdims=True))
    return e / e.sum(1, keepdims=True)


def direct_interpolation(src_v, src_f, src_w, points):
    """Reference: igl closest point + igl.barycentric_coordinates, one point at a time."""
    _, fid, cp = igl.point_mesh_squared_distance(points, src_v, src_f)
    out = np.zeros((len(points), src_w.shape[1]))
    for i in range(len(points)):
        a, b, c = src_f[fid[i]]
        bc = igl.barycentric_coordinates(cp[i : i + 1], src_v[a : a + 1], src_v[b : b + 1], src_v[c : c + 1])[0]
        out[i] = bc[0] * src_w[a] + bc[1] * src_w[b] + bc[2] * src_w[c]
    return out


def ring_neighbours(faces, n):
    i = np.concatenate([faces[:, 0], faces[:, 1], faces[:, 2]])
    j = np.concatenate([faces[:, 1], faces[:, 2], faces[:, 0]])
    a = sp.coo_matrix((np.ones(len(i)), (i, j)), shape=(n, n)).tocsr()
    return ((a + a.T) > 0).tocsr()


@pytest.fixture(scope="module")
def sphere_pair():
    sv, sf = icosphere(3)
    sw = smooth_weights(sv)
    dv, df = remesh(sv * 1.001, sf, 900, "isotropic")
    return sv, sf, sw, dv, df


def test_barycentric_matches_igl():
    rng = np.random.default_rng(0)
    tri = rng.normal(size=(20, 3, 3))
    bc_true = rng.dirichlet(np.ones(3), size=20)
    p = np.einsum("nk,nkd->nd", bc_true, tri)
    np.testing.assert_allclose(barycentric(p, tri), bc_true, atol=1e-10)
    ref = igl.barycentric_coordinates(p, tri[:, 0].copy(), tri[:, 1].copy(), tri[:, 2].copy())
    np.testing.assert_allclose(barycentric(p, tri), ref, atol=1e-10)


def test_remeshed_sphere_matches_direct_interpolation(sphere_pair):
    sv, sf, sw, dv, df = sphere_pair
    w, matched = transfer_skin_weights(sv, sf, sw.astype(np.float32), dv, df)
    assert w.dtype == np.float32 and w.shape == (len(dv), 6)
    assert matched.mean() > 0.99
    assert (w >= 0).all()
    np.testing.assert_allclose(w.sum(1), 1.0, atol=1e-5)
    ref = direct_interpolation(sv, sf, sw, dv)
    np.testing.assert_allclose(w[matched], ref[matched], atol=1e-5)


def test_bump_is_inpainted_smoothly(sphere_pair):
    sv, sf, sw, dv, df = sphere_pair
    dv = dv.copy()
    up = np.array([0.3, 0.8, 0.52])
    up /= np.linalg.norm(up)
    ang = np.arccos(np.clip(dv @ up / np.linalg.norm(dv, axis=1), -1, 1))
    bump = 0.45 * np.clip(1 - ang / 0.6, 0, None) ** 2  # smooth bump, up to 0.45 out (> 0.05 diag)
    dv *= (1 + bump)[:, None]
    w, matched = transfer_skin_weights(sv, sf, sw, dv, df)
    unmatched = ~matched
    assert unmatched.sum() >= 10
    assert (ang[unmatched] < 0.6).all()  # only bump vertices fail the test
    assert (w >= 0).all()
    np.testing.assert_allclose(w.sum(1), 1.0, atol=1e-10)
    # matched vertices keep their interpolated weights
    ref = direct_interpolation(sv, sf, sw, dv)
    np.testing.assert_allclose(w[matched], ref[matched], atol=1e-8)
    # inpainted weights stay within the range of the matched ring around the bump
    adj = ring_neighbours(df, len(dv))
    region = unmatched.copy()
    for _ in range(2):
        region = region | (adj @ region > 0)
    rim = region & matched
    lo, hi = w[rim].min(0), w[rim].max(0)
    assert (w[unmatched] >= lo - 0.02).all() and (w[unmatched] <= hi + 0.02).all()
    # smooth: each inpainted vertex is close to its neighbours' mean (no spikes)
    mean_nb = (adj @ w) / np.asarray(adj.sum(1))
    assert np.abs(w[unmatched] - mean_nb[unmatched]).max() < 0.05
    # and the fill resembles what the weights would be at the bump's direction on the sphere
    on_sphere = smooth_weights(dv[unmatched] / np.linalg.norm(dv[unmatched], axis=1, keepdims=True))
    assert np.abs(w[unmatched] - on_sphere).max() < 0.15


def test_flipped_normals_patch_is_unmatched_and_filled(sphere_pair):
    sv, sf, sw, dv, df = sphere_pair
    centroid = dv[df].mean(1)
    patch = centroid @ np.array([0.0, 0.0, 1.0]) > 0.85
    df2 = df.copy()
    df2[patch] = df2[patch][:, ::-1]
    w, matched = transfer_skin_weights(sv, sf, sw, dv, df2)
    assert (~matched).sum() >= 5
    assert (dv[~matched, 2] > 0.8).all()
    np.testing.assert_allclose(w.sum(1), 1.0, atol=1e-10)
    ref = direct_interpolation(sv, sf, sw, dv)
    assert np.abs(w[~matched] - ref[~matched]).max() < 0.05  # inpainted close to the smooth truth


def test_component_without_matches_falls_back_and_smoothing_runs(sphere_pair):
    sv, sf, sw, dv, df = sphere_pair
    far_v, far_f = icosphere(1)
    v = np.concatenate([dv, 0.2 * far_v + np.array([0.0, 3.0, 0.0])])
    f = np.concatenate([df, far_f + len(dv)])
    w, matched = transfer_skin_weights(sv, sf, sw, v, f, smooth=True)
    assert not matched[len(dv):].any()
    assert np.isfinite(w).all() and (w >= 0).all()
    np.testing.assert_allclose(w.sum(1), 1.0, atol=1e-10)
    ref = direct_interpolation(sv, sf, sw, v[len(dv):])
    np.testing.assert_allclose(w[len(dv):], ref, atol=0.05)  # closest-point fallback (then smoothed)


def test_bad_input():
    sv, sf = icosphere(1)
    with pytest.raises(ValueError, match=r"src_weights must be \[42,J\]"):
        transfer_skin_weights(sv, sf, np.ones((10, 2)), sv, sf)
    with pytest.raises(ValueError, match="dst_faces index out of range"):
        transfer_skin_weights(sv, sf, np.ones((len(sv), 2)) / 2, sv, sf + 1000)
    with pytest.raises(ValueError, match="unreferenced"):
        transfer_skin_weights(sv, sf, np.ones((len(sv), 2)) / 2, np.vstack([sv, [[5, 5, 5]]]), sf)
    bad = sv.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="dst_verts contain NaN"):
        transfer_skin_weights(sv, sf, np.ones((len(sv), 2)) / 2, bad, sf)


def test_anny_body_remeshed_matches_direct_interpolation():
    template = pytest.importorskip("avatar.body.template", reason="avatar.body.template (build_anny_template) is absent")
    try:
        tpl = template.build_anny_template()
    except Exception as err:  # the anny package or its assets are unavailable
        pytest.skip(f"build_anny_template failed: {err}")
    sv, sf = np.asarray(tpl.verts, np.float64), np.asarray(tpl.faces)
    sw = np.asarray(tpl.rig.weights, np.float64)
    dv, df = remesh(sv, sf, 6000, "isotropic")
    w, matched = transfer_skin_weights(sv, sf, sw, dv, df)
    assert matched.mean() > 0.95
    assert (w >= 0).all()
    np.testing.assert_allclose(w.sum(1), 1.0, atol=1e-5)
    ref = direct_interpolation(sv, sf, sw / sw.sum(1, keepdims=True), dv)
    np.testing.assert_allclose(w[matched], ref[matched], atol=1e-5)
