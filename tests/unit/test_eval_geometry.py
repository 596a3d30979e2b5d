"""Tests for avatar.eval.geometry: distances, Chamfer, F1, normal error, sequences."""

import numpy as np
import pandas as pd
import pytest
import torch
import trimesh
from scipy.spatial.transform import Rotation

from avatar.eval import geometry as geo
from avatar.eval.align import apply_transform, sample_surface

has_renderer = True
try:
    import avatar.render.mesh  # noqa: F401
except ImportError:  # the renderer is another module; the NE pipeline is still tested by ray casting
    has_renderer = False
needs_renderer = pytest.mark.skipif(not has_renderer, reason="avatar.render.mesh not available")


def icosphere(radius, subdiv=4, center=(0.0, 0.0, 0.0)):
    m = trimesh.creation.icosphere(subdivisions=subdiv, radius=radius)
    return np.asarray(m.vertices) + np.asarray(center), np.asarray(m.faces, dtype=np.int64)


def split_cube(half):
    """Axis-aligned cube with 4 vertices per face, so smooth vertex normals equal face normals."""
    m = trimesh.creation.box(extents=[2 * half] * 3)
    v = np.asarray(m.vertices)[np.asarray(m.faces)].reshape(-1, 3)
    return v, np.arange(len(v)).reshape(-1, 3)


def lumpy(subdiv=4):
    m = trimesh.creation.icosphere(subdivisions=subdiv)
    v = np.asarray(m.vertices)
    x, y, z = v.T
    r = 1.0 + 0.25 * np.sin(3 * x + 1.0) * np.cos(2 * y) + 0.15 * z
    return v * r[:, None] * np.array([0.3, 0.55, 0.2]) + np.array([0.0, 0.9, 0.0]), np.asarray(m.faces, dtype=np.int64)


def rigid(deg, axis, t):
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(np.deg2rad(deg) * np.asarray(axis, float) / np.linalg.norm(axis)).as_matrix()
    T[:3, 3] = t
    return T


# ----------------------------------------------------------------------------- slow references


def brute_point_triangle_distance(P, V, F):
    """Obvious reference: for every (point, triangle) pair, the plane distance if the projection
    falls inside the triangle, else the distance to the nearest edge segment; min over triangles."""
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]  # [F,3]
    n = np.cross(b - a, c - a)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    best = np.full(len(P), np.inf)
    for i, p in enumerate(P):
        h = ((p - a) * n).sum(1)  # [F]
        q = p - h[:, None] * n
        # barycentric coordinates of q via signed sub-areas
        def area(x, y, z):
            return (np.cross(y - x, z - x) * n).sum(1)
        tot = area(a, b, c)
        inside = (area(q, b, c) / tot >= 0) & (area(a, q, c) / tot >= 0) & (area(a, b, q) / tot >= 0)
        d = np.where(inside, np.abs(h), np.inf)
        for s, e in ((a, b), (b, c), (c, a)):
            t = np.clip(((p - s) * (e - s)).sum(1) / ((e - s) ** 2).sum(1), 0, 1)
            d = np.minimum(d, np.linalg.norm(p - (s + t[:, None] * (e - s)), axis=1))
        best[i] = d.min()
    return best


def raycast_render(verts, faces, K, world_to_cam, H, W):
    """Reference renderer for NE: cast a ray through every OpenCV pixel centre (u, v) = (j, i), take
    the first hit's face normal in the camera frame. Same dict keys as avatar.render.mesh.render_mesh."""
    v = verts[0].double().cpu().numpy()
    f = faces.cpu().numpy()
    mesh = trimesh.Trimesh(v, f, process=False)
    ray = trimesh.ray.ray_triangle.RayMeshIntersector(mesh)
    normals = np.zeros((len(K), H, W, 3))
    face_id = np.full((len(K), H, W), -1, dtype=np.int64)
    jj, ii = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    for b in range(len(K)):
        Kb, M = K[b].double().numpy(), world_to_cam[b].double().numpy()
        R, t = M[:3, :3], M[:3, 3]
        d_cam = np.stack([(jj - Kb[0, 2]) / Kb[0, 0], (ii - Kb[1, 2]) / Kb[1, 1], np.ones_like(jj)], -1).reshape(-1, 3)
        d_w = d_cam @ R
        d_w /= np.linalg.norm(d_w, axis=1, keepdims=True)
        origin = np.broadcast_to(-R.T @ t, d_w.shape)
        hit = ray.intersects_first(origin, d_w)
        ok = hit >= 0
        n = np.zeros((len(hit), 3))
        n[ok] = mesh.face_normals[hit[ok]] @ R.T
        normals[b] = n.reshape(H, W, 3)
        face_id[b] = hit.reshape(H, W)
    return {"normals": torch.from_numpy(normals), "face_id": torch.from_numpy(face_id)}


# ----------------------------------------------------------------------------- distances


def test_surface_distance_matches_brute_force():
    V, F = icosphere(0.3, subdiv=1)
    V = V * np.array([1.0, 1.5, 0.7])  # break the symmetry
    rng = np.random.default_rng(0)
    P = np.concatenate([rng.normal(scale=0.4, size=(150, 3)),  # inside and outside
                        sample_surface(V, F, 50, seed=1)[0] + rng.normal(scale=0.01, size=(50, 3))])
    d = geo.surface_distance(P, V, F)
    ref = brute_point_triangle_distance(P, V, F)
    np.testing.assert_allclose(d, ref, atol=1e-10, rtol=1e-10)
    # a point off a single triangle's corner (edge/vertex region, not the plane)
    tri_v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    d1 = geo.surface_distance(np.array([[2.0, 0.0, 0.0], [0.25, 0.25, 0.5], [-1, -1, 0]]), tri_v, [[0, 1, 2]])
    np.testing.assert_allclose(d1, [1.0, 0.5, np.sqrt(2)], atol=1e-12)


@pytest.mark.parametrize("r1,r2", [(0.5, 0.515), (0.4, 0.412)])
def test_concentric_spheres_analytic_chamfer_and_f1(r1, r2):
    """Every point of one sphere is |r2 - r1| from the other: chamfer_mm = gap*1000,
    chamfer_sq_cm2 = gap^2*1e4; the gap lies between 1 and 2 cm, so F1@1cm = 0 and F1@2cm = 1.
    Tessellation (subdiv 5) moves surfaces by < 0.1 mm, hence the tolerance."""
    gap = r2 - r1
    v1, f1 = icosphere(r1, subdiv=5, center=(0.1, 1.0, -0.2))
    v2, f2 = icosphere(r2, subdiv=5, center=(0.1, 1.0, -0.2))
    for pred, gt in (((v1, f1), (v2, f2)), ((v2, f2), (v1, f1))):
        m = geo.geometry_metrics(*pred, *gt, n_samples=10000, seed=0, align=False, ne_res=0)
        assert m["chamfer_mm"] == pytest.approx(gap * 1000, abs=0.1)
        assert m["chamfer_sq_cm2"] == pytest.approx(gap**2 * 1e4, rel=0.015)
        assert m["f1_1cm"] == 0.0
        assert m["f1_2cm"] == 1.0
        assert np.isnan(m["normal_error"])


def test_fscore_precision_recall_directions():
    """Prediction = GT sphere plus an equal-area far sphere: half the predicted samples are far
    (precision 1/2), every GT sample is close (recall 1), so F = 2/3."""
    gv, gf = icosphere(0.3, subdiv=4)
    far = gv + np.array([2.0, 0.0, 0.0])
    pv = np.concatenate([gv, far])
    pf = np.concatenate([gf, gf + len(gv)])
    m = geo.geometry_metrics(pv, pf, gv, gf, n_samples=10000, align=False, ne_res=0)
    assert m["f1_1cm"] == pytest.approx(2 / 3, abs=0.01)
    # the reverse roles: precision 1, recall 1/2 -> the same F
    m2 = geo.geometry_metrics(gv, gf, pv, pf, n_samples=10000, align=False, ne_res=0)
    assert m2["f1_1cm"] == pytest.approx(2 / 3, abs=0.01)
    p, r, f = geo.fscore(np.array([0.0, 0.0, 1.0, 1.0]), np.array([0.0, 0.0, 0.0, 0.0]), 0.01)
    assert (p, r) == (0.5, 1.0) and f == pytest.approx(2 / 3)
    assert geo.fscore(np.ones(3), np.ones(3), 0.01)[2] == 0.0


def test_distance_metrics_forms():
    d1, d2 = np.array([0.001, 0.003]), np.array([0.002, 0.002, 0.002, 0.010])
    m = geo.distance_metrics(d1, d2)
    assert m["chamfer_mm"] == pytest.approx((2.0 + 4.0) / 2)
    assert m["chamfer_sq_cm2"] == pytest.approx(((0.01 + 0.09) / 2 + (0.04 * 3 + 1.0) / 4) / 2)
    assert m["f1_1cm"] == 1.0


# ----------------------------------------------------------------------------- identical / moved


@needs_renderer
def test_identical_meshes_give_zero():
    v, f = lumpy(4)
    m = geo.geometry_metrics(v, f, v, f, n_samples=5000, ne_res=64)
    assert m["chamfer_mm"] < 1e-6 and m["chamfer_sq_cm2"] < 1e-10
    assert m["f1_1cm"] == 1.0 and m["f1_2cm"] == 1.0
    assert m["normal_error"] < 1e-6


def test_rigidly_moved_copy_with_alignment():
    v, f = lumpy(4)
    moved = apply_transform(rigid(12.0, [0.2, 1.0, 0.1], [0.03, -0.01, 0.02]), v)
    m = geo.geometry_metrics(moved, f, v, f, n_samples=5000, align=True, ne_res=64, render=raycast_render,
                             return_transform=True)
    assert m["chamfer_mm"] < 0.01
    assert m["f1_1cm"] == 1.0
    assert m["normal_error"] < 1e-4
    un = geo.geometry_metrics(moved, f, v, f, n_samples=5000, align=False, ne_res=0)
    assert un["chamfer_mm"] > 10 and un["f1_1cm"] < 0.9
    np.testing.assert_allclose(apply_transform(m["transform"], moved), v, atol=1e-5)
    # the unaligned column is the Chamfer before ICP, on the same samples
    assert m["chamfer_unaligned_mm"] == pytest.approx(un["chamfer_mm"], rel=1e-9)
    assert un["chamfer_unaligned_mm"] == pytest.approx(un["chamfer_mm"], rel=1e-9)


def test_icp_is_fitted_on_samples_apart_from_the_measured_ones(monkeypatch):
    v, f = lumpy(3)
    moved = apply_transform(rigid(5.0, [0.0, 1.0, 0.0], [0.01, 0.0, 0.0]), v)
    seen = []
    real = geo.icp_to_mesh

    def spy(src, *args, **kwargs):
        seen.append(np.array(src))
        return real(src, *args, **kwargs)

    monkeypatch.setattr(geo, "icp_to_mesh", spy)
    m = geo.geometry_metrics(moved, f, v, f, n_samples=2000, seed=3, align=True, ne_res=0, icp_samples=1000)
    measured, _ = sample_surface(moved, f, 2000, 3)
    assert len(seen) == 1 and len(seen[0]) == 1000
    d = np.linalg.norm(seen[0][:, None] - measured[None], axis=-1).min(1)  # [1000] to the nearest measured sample
    assert d.min() > 1e-9  # no measured sample is an ICP sample
    assert m["chamfer_mm"] < 0.05 < m["chamfer_unaligned_mm"]


# ----------------------------------------------------------------------------- normal error


def test_view_cameras_frame_the_sphere():
    c, r, res = np.array([0.1, 0.9, -0.3]), 0.8, 64
    K, w2c, names = geo.view_cameras(c, r, res)
    assert names == ["front", "back", "left", "right"]
    assert K.shape == (4, 3, 3) and w2c.shape == (4, 4, 4)
    R = w2c[:, :3, :3].numpy()
    eyes = np.stack([-R[b].T @ w2c[b, :3, 3].numpy() for b in range(4)])
    dirs = (eyes - c) / np.linalg.norm(eyes - c, axis=1, keepdims=True)
    np.testing.assert_allclose(dirs, [[0, 0, 1], [0, 0, -1], [1, 0, 0], [-1, 0, 0]], atol=1e-12)
    np.testing.assert_allclose(R[:, 1], np.tile([0, -1, 0], (4, 1)), atol=1e-12)  # image y = world down
    np.testing.assert_allclose(np.linalg.norm(eyes - c, axis=1), 100 * r)
    for b in range(4):
        # the centre projects to the image centre; points on the sphere's silhouette stay inside
        pc = R[b] @ c + w2c[b, :3, 3].numpy()
        uv = (K[b].numpy() @ pc)[:2] / pc[2]
        np.testing.assert_allclose(uv, [(res - 1) / 2, (res - 1) / 2], atol=1e-9)  # OpenCV centre
        ang = np.linspace(0, 2 * np.pi, 50)
        rim = c + r * (np.cos(ang)[:, None] * R[b, 0] + np.sin(ang)[:, None] * R[b, 1])
        pr = rim @ R[b].T + w2c[b, :3, 3].numpy()
        uvr = (pr @ K[b].numpy().T)[:, :2] / pr[:, 2:]
        assert (uvr > -0.5).all() and (uvr < res - 0.5).all()
        assert np.abs(uvr - (res - 1) / 2).max() > 0.85 * res / 2  # ...and fill most of it
    with pytest.raises(ValueError, match="radius"):
        geo.view_cameras(c, 0.0, res)


def test_normal_map_error_matches_pixel_loop():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(2, 5, 6, 3))
    b = rng.normal(size=(2, 5, 6, 3))
    a /= np.linalg.norm(a, axis=-1, keepdims=True)
    b /= np.linalg.norm(b, axis=-1, keepdims=True)
    ca, cb = rng.random((2, 5, 6)) > 0.3, rng.random((2, 5, 6)) > 0.3
    total, count = geo.normal_map_error(*(torch.from_numpy(x) for x in (a, b, ca, cb)))
    ref_t, ref_n = 0.0, 0
    for v in range(2):
        for i in range(5):
            for j in range(6):
                if ca[v, i, j] and cb[v, i, j]:
                    ref_t += 1.0 - float(a[v, i, j] @ b[v, i, j])
                    ref_n += 1
    assert count == ref_n
    assert total == pytest.approx(ref_t, rel=1e-10)


def sphere_in_cube_ne():
    """Pred: sphere of radius r inside a GT cube of half side a >= r, seen face-on in all four views.
    Orthographically the sphere's normal at radial offset rho has cos = sqrt(1 - rho^2/r^2) against
    the face's normal, and the disk mean of 1 - cos is 1 - 2/3 = 1/3."""
    return 1.0 / 3.0


@pytest.mark.parametrize("use_renderer", [False, pytest.param(True, marks=needs_renderer)])
def test_normal_error_known_answers(use_renderer):
    render = None if use_renderer else raycast_render
    res = 96 if use_renderer else 64
    sv, sf = icosphere(0.3, subdiv=4 if use_renderer else 3)
    cv, cf = split_cube(0.35)
    ne_cube = geo.normal_error(sv, sf, cv, cf, res=res, render=render)
    assert ne_cube == pytest.approx(sphere_in_cube_ne(), abs=0.01)
    # a slightly rotated and inflated sphere has nearly the same normals
    rot = Rotation.from_rotvec([0.05, 0.1, 0.0]).as_matrix()
    ne_close = geo.normal_error(sv @ rot.T * 1.02, sf, sv, sf, res=res, render=render)
    assert ne_close < 0.02
    assert ne_cube > 10 * ne_close
    # inward winding flips the predicted normals: cos -> -1
    ne_flip = geo.normal_error(sv, sf[:, ::-1].copy(), sv, sf, res=res, render=render)
    assert ne_flip > 1.9
    # no overlap (moved far along the up axis, out of every view) -> NaN
    assert np.isnan(geo.normal_error(sv + np.array([0.0, 50.0, 0.0]), sf, sv, sf, res=32, render=render))


@needs_renderer
def test_renderer_normal_error_matches_raycast_reference():
    v, f = lumpy(4)
    x, y, _ = v.T
    wavy = v + 0.03 * np.stack([np.sin(5 * y), np.cos(4 * x), np.sin(6 * y + 1)], 1)  # smooth, low frequency
    ne = geo.normal_error(wavy, f, v, f, res=96)
    ne_ref = geo.normal_error(wavy, f, v, f, res=96, render=raycast_render)
    assert ne > 0.01  # the deformation is visible
    # smooth interpolated normals (renderer) vs flat facets (reference) agree for a smooth change
    assert ne == pytest.approx(ne_ref, rel=0.2)


# ----------------------------------------------------------------------------- sequences


def test_evaluate_sequence_and_summarise():
    gv, gf = icosphere(0.4, subdiv=3)
    scales = [1.0, 1.02, 1.05]
    gt = [(gv, gf)] * 3
    pred = torch.from_numpy(np.stack([gv * s for s in scales])).float()
    df = geo.evaluate_sequence(pred, torch.from_numpy(gf), gt, [10, 12, 14], n_samples=3000,
                               align=False, ne_res=32, render=raycast_render)
    assert isinstance(df, pd.DataFrame)
    assert list(df.columns) == ["frame", *geo.METRIC_COLUMNS]
    assert df["frame"].tolist() == [10, 12, 14]
    np.testing.assert_allclose(df["chamfer_mm"], [(s - 1) * 400 for s in scales], atol=0.2)
    assert df["chamfer_mm"].is_monotonic_increasing
    # each row equals the single-frame call
    one = geo.geometry_metrics(pred[1], gf, gv, gf, n_samples=3000, align=False, ne_res=32, render=raycast_render)
    assert df.loc[1, "chamfer_mm"] == pytest.approx(one["chamfer_mm"])
    s = geo.summarise(df)
    assert s["n_frames"] == 3
    for c in geo.METRIC_COLUMNS:
        assert s[c] == pytest.approx(df[c].mean())
    with pytest.raises(ValueError, match="frames"):
        geo.evaluate_sequence(pred, gf, gt[:2], [0, 1])
    with pytest.raises(ValueError, match="frame_ids"):
        geo.evaluate_sequence(pred, gf, gt, [0, 1])
    with pytest.raises(ValueError, match="lacks columns"):
        geo.summarise(df.drop(columns=["f1_1cm"]))


def test_bad_mesh_input_named():
    v, f = icosphere(0.3, subdiv=1)
    with pytest.raises(ValueError, match="gt_faces"):
        geo.geometry_metrics(v, f, v, f + 1000, ne_res=0)
    with pytest.raises(ValueError, match="pred_verts"):
        geo.geometry_metrics(v[:, :2], f, v, f, ne_res=0)
