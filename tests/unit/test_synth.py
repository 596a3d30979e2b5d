"""Tests of the synthetic subject generator (avatar.synth) on a tiny config."""

import dataclasses

import numpy as np
import scipy.ndimage
import pytest
import torch

from avatar.body import lbs as lbs_mod
from avatar.body import template as template_mod
from avatar.geometry.rotations import axis_angle_to_matrix
from avatar.io.frames import SubjectError, validate_frames
from avatar.io.readers import read_subject
from avatar.render import camera as camera_mod
from avatar.render.mesh import render_mesh, vertex_normals
from avatar.synth import SynthConfig, appearance, garment, generate_subject
from avatar.synth import motion as motion_mod
from avatar.synth.subject import add_pose_noise

TINY = dict(n_frames=6, height=64, width=48)


@pytest.fixture(scope="module")
def tiny():
    return generate_subject(SynthConfig(**TINY))


@pytest.fixture(scope="module")
def template():
    return template_mod.build_anny_template(SynthConfig().phenotype)


@pytest.fixture(scope="module")
def clothed(template):
    verts = torch.as_tensor(template.verts)
    faces = torch.as_tensor(template.faces)
    canonical = garment.dress(verts, faces, template.rig, 12.0, 8.0)
    return verts, faces, canonical


def _geodesic_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    Ra = axis_angle_to_matrix(torch.as_tensor(a, dtype=torch.float64))
    Rb = axis_angle_to_matrix(torch.as_tensor(b, dtype=torch.float64))
    tr = (Ra.transpose(-1, -2) @ Rb).diagonal(dim1=-2, dim2=-1).sum(-1)
    return np.rad2deg(np.arccos(np.clip((tr.numpy() - 1.0) / 2.0, -1.0, 1.0)))


# --- the whole subject ------------------------------------------------------------------------------


def test_shapes_validate_and_split(tiny):
    f = validate_frames(tiny, cast=False)
    T, H, W = 6, 64, 48
    assert f.images.shape == (T, H, W, 3) and f.images.dtype == np.uint8
    verts, faces = f.gt.sequence()  # fixed topology: one face set shared by every frame
    assert verts.shape[0] == T and verts.shape[1] == f.gt.canonical_verts.shape[0]
    assert np.array_equal(faces, f.gt.canonical_faces) and f.gt.mesh_face_offsets.tolist() == [0, len(faces)]
    assert f.split == {"train": [0, 1, 2, 3, 4], "test": [5]}
    assert (f.K == f.K[0]).all() and (f.world_to_cam == f.world_to_cam[0]).all()  # static camera
    np.testing.assert_allclose(f.K[0, :2, 2], [(W - 1) / 2, (H - 1) / 2])  # OpenCV image centre
    p = f.provenance
    assert p["source"] == "synthetic" and p["seed"] == 0 and p["generator"] == "avatar.synth"
    assert p["config"]["n_frames"] == T and p["config"]["phenotype"] == SynthConfig().phenotype


def test_same_seed_identical_other_seed_differs(tiny):
    again = read_subject("synthetic", "/ignored/folder", dict(TINY))  # the reader, from options
    assert again.provenance["source"] == "synthetic"
    assert np.array_equal(again.images, tiny.images)
    assert np.array_equal(again.gt.sequence()[0], tiny.gt.sequence()[0])
    assert np.array_equal(again.rotations, tiny.rotations)
    assert np.array_equal(again.gt.flow, tiny.gt.flow)
    other = generate_subject(SynthConfig(**TINY, seed=1))
    assert not np.array_equal(other.images, tiny.images)
    assert np.abs(other.rotations - tiny.rotations).max() > 1e-3
    assert np.abs(other.gt.sequence()[0] - tiny.gt.sequence()[0]).max() > 1e-3


def test_phenotype_differs_from_default():
    assert any(abs(v - 0.5) > 0.1 for v in SynthConfig().phenotype.values())


def test_body_in_frame(tiny):
    m = tiny.gt.masks > 0
    assert m.any(axis=(1, 2)).all()
    # frame margin: the silhouette never touches the image border
    assert not (m[:, 0].any() or m[:, -1].any() or m[:, :, 0].any() or m[:, :, -1].any())
    uv = camera_mod.project(
        camera_mod.world_to_camera(torch.as_tensor(tiny.gt.sequence()[0]), torch.as_tensor(tiny.world_to_cam)),
        torch.as_tensor(tiny.K),
    )
    assert float(uv[..., 0].min()) > 0 and float(uv[..., 0].max()) < 48
    assert float(uv[..., 1].min()) > 0 and float(uv[..., 1].max()) < 64


def test_masks_match_normals(tiny):
    assert set(np.unique(tiny.gt.masks)) <= {0, 255}
    n = np.linalg.norm(tiny.gt.normals, axis=-1)
    fg = tiny.gt.masks == 255
    assert np.array_equal(fg, n > 0.5)
    assert np.abs(n[fg] - 1).max() < 1e-4 and n[~fg].max() == 0
    assert tiny.gt.normals[fg][:, 2].mean() < -0.4  # facing the camera: negative camera z


def test_masks_match_gt_mesh_render(tiny):
    out = render_mesh(
        torch.as_tensor(tiny.gt.sequence()[0]), torch.as_tensor(tiny.gt.sequence()[1]), torch.as_tensor(tiny.K),
        torch.as_tensor(tiny.world_to_cam), 64, 48, antialias=False,
    )
    assert np.array_equal((out["face_id"] >= 0).numpy(), tiny.gt.masks > 0)


def test_flow_matches_slow_reference(tiny):
    """flow[t] at a pixel = projection in frame t of the surface point seen there in frame t-1, minus the pixel."""
    V = torch.as_tensor(tiny.gt.sequence()[0], dtype=torch.float64)
    F = torch.as_tensor(tiny.gt.sequence()[1])
    K = torch.as_tensor(tiny.K, dtype=torch.float64)
    M = torch.as_tensor(tiny.world_to_cam, dtype=torch.float64)
    assert np.abs(tiny.gt.flow[0]).max() == 0
    rng = np.random.default_rng(0)
    ts = (1, 5)
    prev = [t - 1 for t in ts]
    out = render_mesh(V[prev], F, K[prev], M[prev], 64, 48, antialias=False)
    for n, t in enumerate(ts):
        fid = out["face_id"][n].numpy()
        bg = fid < 0
        assert np.abs(tiny.gt.flow[t][bg]).max() == 0
        rows, cols = np.nonzero(~bg)
        for k in rng.choice(len(rows), size=30, replace=False):  # slow: one pixel at a time
            i, j = rows[k], cols[k]
            tri = F[fid[i, j]]
            pc = camera_mod.world_to_camera(V[t - 1 : t, tri], M[:1])[0]  # [3,3] camera frame
            uv = camera_mod.project(pc[None], K[:1])[0]  # [3,2]
            p = torch.tensor([j, i], dtype=torch.float64)  # OpenCV centre of pixel (i, j)
            A = torch.stack([uv[0] - uv[2], uv[1] - uv[2]], 1)  # screen barycentrics
            l01 = torch.linalg.solve(A, p - uv[2])
            ls = torch.cat([l01, 1 - l01.sum()[None]])
            bw = ls / pc[:, 2]
            bw = bw / bw.sum()  # perspective-correct barycentrics
            X = (bw[:, None] * V[t, tri]).sum(0)  # the same surface point in frame t
            q = camera_mod.project(camera_mod.world_to_camera(X[None, None], M[:1]), K[:1])[0, 0]
            np.testing.assert_allclose(tiny.gt.flow[t, i, j], (q - p).numpy(), atol=0.08)


def test_flow_warps_canonical_positions():
    """Warping by flow carries each visible surface point of frame t-1 onto the same point in frame t."""
    f = generate_subject(SynthConfig(n_frames=6, height=128, width=96, subdivide=0, motion_params={"turns": 0.1, "bend_cycles": 0.5}))
    H, W = f.H, f.W
    canon = torch.as_tensor(f.gt.canonical_verts)
    out = render_mesh(
        torch.as_tensor(f.gt.sequence()[0]), torch.as_tensor(f.gt.sequence()[1]), torch.as_tensor(f.K),
        torch.as_tensor(f.world_to_cam), H, W, attrs={"c": canon}, antialias=False,
    )
    C = out["c"].numpy()  # [T,H,W,3]
    fg = f.gt.masks > 0
    errs, base = [], []
    for t in range(1, 6):
        rows, cols = np.nonzero(fg[t - 1])
        fl = f.gt.flow[t, rows, cols]  # [M,2]
        qi = np.floor(rows + 0.5 + fl[:, 1]).astype(int)
        qj = np.floor(cols + 0.5 + fl[:, 0]).astype(int)
        ok = (qi >= 0) & (qi < H) & (qj >= 0) & (qj < W)
        ok[ok] &= fg[t, qi[ok], qj[ok]]
        d = np.linalg.norm(C[t, qi[ok], qj[ok]] - C[t - 1, rows[ok], cols[ok]], axis=-1)
        still = fg[t, rows, cols]
        errs.append(np.median(d))
        base.append(np.median(np.linalg.norm(C[t, rows[still], cols[still]] - C[t - 1, rows[still], cols[still]], axis=-1)))
        assert np.abs(fl).max() > 0.3  # the test has motion to follow
    assert np.median(errs) < 0.02  # about the footprint of a pixel (~1.5 cm at 128 px)
    assert np.median(errs) < 0.6 * np.median(base)


def test_pose_noise_is_sigma(tiny):
    ang = _geodesic_deg(tiny.gt.rotations, tiny.rotations)  # [T,J]
    rms = np.sqrt((ang**2).mean())
    assert 2.6 < rms < 3.4, rms
    dt = tiny.translation - tiny.gt.translation
    assert 0.006 < dt.std() < 0.014
    assert not np.array_equal(tiny.rotations, tiny.gt.rotations)
    rot0, tr0 = add_pose_noise(tiny.gt.rotations, tiny.gt.translation, 0.0, 0.0, seed=0)
    assert _geodesic_deg(tiny.gt.rotations, rot0).max() < 0.05
    np.testing.assert_allclose(tr0, tiny.gt.translation, atol=1e-6)


def test_add_pose_noise_rms_large_sample():
    rot = np.random.default_rng(3).normal(size=(200, 20, 3)).astype(np.float32) * 0.5
    noisy, _ = add_pose_noise(rot, np.zeros((200, 3), np.float32), 5.0, 0.0, seed=7)
    rms = np.sqrt((_geodesic_deg(rot, noisy) ** 2).mean())
    assert abs(rms - 5.0) < 0.15, rms


def test_correlated_pose_noise_is_smooth_with_the_same_rms():
    rot = np.tile(np.random.default_rng(3).normal(size=(1, 10, 3)).astype(np.float32) * 0.5, (400, 1, 1))  # a still pose
    tr = np.zeros((400, 3), np.float32)
    iid, iid_t = add_pose_noise(rot, tr, 5.0, 0.01, seed=7)
    same, _ = add_pose_noise(rot, tr, 5.0, 0.01, seed=7, frames=1)
    np.testing.assert_array_equal(iid, same)  # the default is today's independent noise
    smooth, smooth_t = add_pose_noise(rot, tr, 5.0, 0.01, seed=7, frames=9)
    ang = _geodesic_deg(rot, smooth)
    assert abs(np.sqrt((ang**2).mean()) - 5.0) < 0.5
    assert abs(smooth_t.std() - 0.01) < 0.0015
    lag1 = lambda x: np.corrcoef(x[1:].ravel(), x[:-1].ravel())[0, 1]  # noqa: E731
    assert abs(lag1(iid_t)) < 0.1 and lag1(smooth_t) > 0.8  # neighbouring frames share the noise
    # the rotation error drifts slowly: successive frames' noise differs far less than the noise itself
    step = _geodesic_deg(smooth[1:], smooth[:-1]).mean()
    assert step < 0.35 * _geodesic_deg(iid[1:], iid[:-1]).mean()
    with pytest.raises(SubjectError, match="pose_noise_frames"):
        SynthConfig(pose_noise_frames=0)


def test_images_textured_and_background_differs(tiny):
    fg = tiny.gt.masks > 0
    body = tiny.images[fg].astype(float)  # [M,3]
    back = tiny.images[~fg].astype(float)
    assert body.std(0).mean() > 35  # high-contrast texture
    assert back.std(0).mean() > 15  # textured background, not flat
    hist = lambda x: np.histogramdd(x, bins=(4, 4, 4), range=[(0, 256)] * 3)[0].ravel() / len(x)  # noqa: E731
    assert np.abs(hist(body) - hist(back)).sum() > 0.6  # different colour statistics
    # the background is static: pixels that are background in two frames are equal there
    # Supersampled images blend the body into pixels next to the silhouette: keep 1 px away from it.
    near = [scipy.ndimage.binary_dilation(fg[t], structure=np.ones((3, 3))) for t in (0, 3)]
    both = ~near[0] & ~near[1]
    assert np.array_equal(tiny.images[0][both], tiny.images[3][both])


def test_background_seeded():
    a, b, c = appearance.background(40, 30, 0), appearance.background(40, 30, 0), appearance.background(40, 30, 1)
    assert a.shape == (40, 30, 3) and a.dtype == np.uint8
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_texture_is_glued_to_the_surface():
    tex = appearance.BodyTexture(0)
    xyz = torch.rand(500, 3)
    region = torch.nn.functional.one_hot(torch.randint(0, 3, (500,)), 3).float()
    a = tex.albedo(xyz, region)
    assert a.shape == (500, 3) and float(a.min()) >= 0 and float(a.max()) <= 1
    assert torch.equal(a, tex.albedo(xyz.clone(), region))
    shirt = tex.albedo(xyz, torch.tensor([1.0, 0, 0]).expand(500, 3))
    trousers = tex.albedo(xyz, torch.tensor([0, 1.0, 0]).expand(500, 3))
    assert float(shirt.std(0).mean()) > 0.2 and float(trousers.std(0).mean()) > 0.2
    assert float((shirt - trousers).abs().mean()) > 0.1


# --- motion -----------------------------------------------------------------------------------------


def test_full_turn(tiny):
    root = motion_mod.root_index(template_mod.build_anny_template(SynthConfig().phenotype).rig)
    R = axis_angle_to_matrix(torch.as_tensor(tiny.gt.rotations[:, root], dtype=torch.float64)).numpy()
    yaw = np.unwrap(np.arctan2(R[:, 0, 2], R[:, 2, 2]))  # rotation about +y
    assert abs(np.rad2deg(yaw[-1] - yaw[0]) - 360.0) < 1.0
    assert np.abs(tiny.gt.rotations[:, root, [0, 2]]).max() < 1e-6  # pure yaw


def test_motion_bends_elbows_and_knees(template):
    rig = template.rig
    m = motion_mod.make_motion("turn_and_bend", rig, 48, seed=0)
    assert m.rotations.shape == (48, len(rig.joint_names), 3) and m.translation.shape == (48, 3)
    for name, lo, hi in (("l_elbow", 75, 100), ("r_elbow", 75, 100), ("l_knee", 60, 78), ("r_knee", 60, 78)):
        deg = np.rad2deg(np.linalg.norm(m.rotations[:, template_mod.joint_index(rig, name)], axis=-1))
        assert lo < deg.max() < hi and deg.min() < 15, (name, deg.min(), deg.max())
    # smooth: no joint jumps by more than 20 degrees between frames (the root yaw wraps, so skip it)
    root = motion_mod.root_index(rig)
    ang = _geodesic_deg(m.rotations[1:], m.rotations[:-1])
    ang[:, root] = 0
    assert ang.max() < 20
    # feet planted: the ankle midpoint does not move, the translation stays small
    rest = torch.as_tensor(rig.rest_joints, dtype=torch.float64)
    J = lbs_mod.posed_joints(torch.as_tensor(m.rotations, dtype=torch.float64),
                             torch.as_tensor(m.translation, dtype=torch.float64), rest, rig.parents)
    ankles = [template_mod.joint_index(rig, "l_ankle"), template_mod.joint_index(rig, "r_ankle")]
    mid = J[:, ankles].mean(1)
    assert float((mid - rest[ankles].mean(0)).norm(dim=-1).max()) < 0.01
    assert float(J[:, ankles, 1].max() - J[:, ankles, 1].min()) < 0.05
    assert np.abs(m.translation).max() < 0.3
    # seeded variation
    m1 = motion_mod.make_motion("turn_and_bend", rig, 48, seed=1)
    assert not np.array_equal(m.rotations, m1.rotations)
    assert np.array_equal(m.rotations, motion_mod.make_motion("turn_and_bend", rig, 48, seed=0).rotations)


def test_bend_axes_are_anatomical(template):
    rig = template.rig
    rest = torch.as_tensor(rig.rest_joints, dtype=torch.float64)
    Jn = len(rig.joint_names)

    def pose(joint: int, axis: np.ndarray, deg: float) -> torch.Tensor:
        r = torch.zeros(1, Jn, 3, dtype=torch.float64)
        r[0, joint] = torch.as_tensor(axis * np.deg2rad(deg))
        return lbs_mod.posed_joints(r, torch.zeros(1, 3, dtype=torch.float64), rest, rig.parents)[0]

    for side in ("l", "r"):
        arm, leg = motion_mod.limb(rig, side, "arm"), motion_mod.limb(rig, side, "leg")
        ax = motion_mod.elbow_axis(arm)
        assert abs(ax @ arm.upper_dir) < 1e-6  # perpendicular to the upper arm
        p = pose(arm.middle, ax, 60)
        assert float(p[arm.end, 2] - rest[arm.end, 2]) > 0.03  # the hand comes forward
        ang = lambda P: float(torch.arccos(torch.nn.functional.cosine_similarity(  # noqa: E731
            P[arm.upper] - P[arm.middle], P[arm.end] - P[arm.middle], dim=0)))
        assert ang(p) < ang(rest) - 0.9  # the elbow closes by ~60 degrees
        p = pose(leg.middle, motion_mod.knee_axis(leg), 60)
        assert float(p[leg.end, 2] - rest[leg.end, 2]) < -0.1 and float(p[leg.end, 1] - rest[leg.end, 1]) > 0.05
        p = pose(leg.upper, motion_mod.bend_axis(leg.upper_dir, motion_mod.FORWARD), 45)
        assert float(p[leg.middle, 2] - rest[leg.middle, 2]) > 0.1  # the thigh swings forward


# --- garment and wrinkles ---------------------------------------------------------------------------


def test_region_weights_reference(template):
    rig = template.rig
    region = garment.region_joints(rig)
    names = {n: template_mod.joint_index(rig, n) for n in ("head", "l_wrist", "r_ankle", "l_knee", "l_elbow", "neck")}
    assert region[names["head"]] == 2 and region[names["neck"]] == 2 and region[names["l_wrist"]] == 2
    assert region[names["r_ankle"]] == 2 and region[names["l_knee"]] == 1 and region[names["l_elbow"]] == 0
    assert region[rig.joint_names.index("spine02")] == 0 and region[motion_mod.root_index(rig)] == 1
    R = garment.region_weights(rig).numpy()
    rows = np.random.default_rng(0).choice(len(R), 40, replace=False)
    for i in rows:  # slow reference: per vertex, per joint
        ref = np.zeros(3)
        for j in range(len(rig.joint_names)):
            ref[region[j]] += rig.weights[i, j]
        np.testing.assert_allclose(R[i], ref / ref.sum(), atol=1e-5)


def test_garment_thickness(template, clothed):
    verts, faces, canonical = clothed
    rig = template.rig
    d = (canonical - verts).norm(dim=-1).numpy() * 1000  # mm
    W = np.asarray(rig.weights)
    major = lambda name: W[:, template_mod.joint_index(rig, name)] > 0.95  # noqa: E731
    assert np.allclose(d[major("head")], 0, atol=1e-3)  # skin stays bare
    assert np.allclose(d[W[:, rig.joint_names.index("spine02")] > 0.95], 12, atol=0.05)  # shirt
    thigh = W[:, rig.joint_names.index("upperleg02.L")] > 0.95
    assert np.allclose(d[thigh], 8, atol=0.05)  # trousers
    assert d.max() <= 12.0 + 1e-3
    # smooth falloff: intermediate thicknesses exist (no hard cut between skin and garment)
    assert ((d > 2) & (d < 6)).sum() > 30
    # along the outward normal: the clothed mesh is bigger
    n = torch.as_tensor(np.asarray(template.verts))
    assert float(((canonical - verts) * vertex_normals(n, faces)).sum(-1).min()) > -1e-6


def _full_bend_pose(rig, name: str, ratio: float) -> torch.Tensor:
    J = len(rig.joint_names)
    r = torch.zeros(1, J, 3)
    side = name[0]
    if name.endswith("elbow"):
        arm = motion_mod.limb(rig, side, "arm")
        r[0, arm.middle] = torch.as_tensor(motion_mod.elbow_axis(arm) * np.deg2rad(90 * ratio))
    elif name.endswith("knee"):
        leg = motion_mod.limb(rig, side, "leg")
        r[0, leg.middle] = torch.as_tensor(motion_mod.knee_axis(leg) * np.deg2rad(70 * ratio))
    return r


@pytest.mark.parametrize("site", ["l_elbow", "r_knee"])
def test_wrinkles_zero_at_rest_and_in_range_at_full_bend(template, clothed, site):
    _, _, canonical = clothed
    rig = template.rig
    wf = garment.build_wrinkles(canonical, rig, amplitude_mm=10.0, seed=0)
    rest = torch.zeros(1, len(rig.joint_names), 3)
    assert float(wf.displacement(rest).abs().max()) == 0.0
    full = wf.displacement(_full_bend_pose(rig, site, 1.0))[0]
    peak = float(full.abs().max()) * 1000
    assert 5.0 <= peak <= 15.0, peak
    half = wf.displacement(_full_bend_pose(rig, site, 0.5))[0]
    np.testing.assert_allclose(float(half.abs().max()) * 1000, peak / 2, rtol=1e-4)  # proportional to the bend
    # localised: (almost) nothing more than 25 cm from the joint
    c = torch.as_tensor(rig.rest_joints[template_mod.joint_index(rig, site)])
    far = (canonical - c).norm(dim=-1) > 0.25
    assert float(full[far].abs().max()) * 1000 < 0.05 * peak
    # deterministic in the pose; scales with the amplitude knob
    assert torch.equal(full, wf.displacement(_full_bend_pose(rig, site, 1.0))[0])
    wf5 = garment.build_wrinkles(canonical, rig, amplitude_mm=5.0, seed=0)
    np.testing.assert_allclose(wf5.displacement(_full_bend_pose(rig, site, 1.0))[0].numpy(), full.numpy() / 2, atol=1e-7)


def test_wrinkles_vectorised_match_slow_reference(template, clothed):
    """Rebuild d(theta, x) from the module docstring, site by site and vertex by vertex."""
    _, _, canonical = clothed
    rig = template.rig
    wf = garment.build_wrinkles(canonical, rig, amplitude_mm=10.0, seed=4)
    rot = torch.as_tensor(np.random.default_rng(1).normal(size=(2, len(rig.joint_names), 3)) * 0.4, dtype=torch.float32)
    fast = wf.displacement(rot).numpy()  # [2,N]
    V = canonical.numpy().astype(np.float64)
    rest = np.asarray(rig.rest_joints, dtype=np.float64)
    W = np.asarray(rig.weights, dtype=np.float64)
    clothed_w = garment.smoothstep(1.0 - garment.region_weights(rig)[:, 2].double()).numpy()
    rng = np.random.default_rng([4, 0x77726B])
    smooth = lambda x: np.clip(x, 0, 1) ** 2 * (3 - 2 * np.clip(x, 0, 1))  # noqa: E731
    idx = np.random.default_rng(2).choice(len(V), 300, replace=False)
    ref = np.zeros((2, len(idx)))
    for site in garment._sites(rig):
        k = garment.SITE_KINDS[site["kind"]]
        phi, psi = rng.uniform(0.0, 2.0 * np.pi, size=2)
        c = rest[site["centre"]]
        e = rest[site["end"]] - c
        e /= np.linalg.norm(e)
        ref_dir = np.array([0.0, 0, 1]) if abs(e[2]) <= 0.9 else np.array([1.0, 0, 0])
        p1 = np.cross(e, ref_dir)
        p1 /= np.linalg.norm(p1)
        p2 = np.cross(e, p1)
        for b in range(2):
            w = rot[b, site["joints"]].double().sum(0).numpy()
            ratio = min(np.linalg.norm(w) / np.deg2rad(k["full_deg"]), garment.MAX_BEND_RATIO)
            bend = np.cross(w, e)
            bend /= max(np.linalg.norm(bend), 1e-8)
            for n, i in enumerate(idx):
                x = V[i] - c
                s = x @ e
                perp = x - s * e
                radial = perp / max(np.linalg.norm(perp), 1e-8)
                beta = np.arctan2(perp @ p2, perp @ p1)
                m = smooth(W[i, site["region"]].sum()) * np.exp(-0.5 * (s / k["sigma"]) ** 2) * clothed_w[i]
                pattern = np.sin(2 * np.pi * s / k["wavelength"] + phi) * (0.75 + 0.25 * np.cos(2 * beta + psi))
                ref[b, n] += 0.01 * ratio * m * pattern * (0.5 + 0.5 * max(0.0, radial @ bend))
    np.testing.assert_allclose(fast[:, idx], ref, atol=2e-6)
    assert np.abs(ref).max() > 1e-3  # the sample sees wrinkles


def test_wrinkles_independent_of_default_dtype(template, clothed):
    _, _, canonical = clothed
    rot = torch.as_tensor(np.random.default_rng(3).normal(size=(1, len(template.rig.joint_names), 3)) * 0.4,
                          dtype=torch.float32)
    ref = garment.build_wrinkles(canonical, template.rig, amplitude_mm=10.0, seed=0).displacement(rot)
    old = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    try:
        got = garment.build_wrinkles(canonical, template.rig, amplitude_mm=10.0, seed=0).displacement(rot)
    finally:
        torch.set_default_dtype(old)
    assert got.dtype == torch.float32
    torch.testing.assert_close(got, ref, rtol=0, atol=0)


def test_pose_clothed_is_lbs_plus_normal_wrinkles(template, clothed):
    _, faces, canonical = clothed
    rig = template.rig
    wf = garment.build_wrinkles(canonical, rig, amplitude_mm=10.0, seed=0)
    rot = _full_bend_pose(rig, "l_elbow", 1.0)
    tr = torch.tensor([[0.1, 0.0, -0.2]])
    posed = garment.pose_clothed(canonical, faces, rig, wf, rot, tr)
    plain = lbs_mod.lbs(canonical, torch.as_tensor(rig.weights), rot, tr, torch.as_tensor(rig.rest_joints), rig.parents)
    n = vertex_normals(plain, faces)
    off = posed - plain
    d = wf.displacement(rot)
    np.testing.assert_allclose(off.numpy(), (n * d[..., None]).numpy(), atol=1e-6)
    posed_rest = garment.pose_clothed(canonical, faces, rig, wf, torch.zeros_like(rot), torch.zeros(1, 3))
    np.testing.assert_allclose(posed_rest[0].numpy(), canonical.numpy(), atol=1e-5)


# --- config and reader ------------------------------------------------------------------------------


def test_config_errors():
    with pytest.raises(SubjectError, match="n_frames"):
        SynthConfig(n_frames=1)
    with pytest.raises(SubjectError, match="pose_noise_deg"):
        SynthConfig(pose_noise_deg=-1.0)
    with pytest.raises(SubjectError, match="unknown options"):
        SynthConfig.from_options({"frames": 3})
    with pytest.raises(SubjectError, match="motion"):
        SynthConfig(motion="moonwalk")
    with pytest.raises(SubjectError, match="phenotype"):
        SynthConfig(phenotype={"weight": 2.0})
    with pytest.raises(SubjectError, match="subdivide"):
        SynthConfig(subdivide=3)
    with pytest.raises(SubjectError, match="unknown keys"):
        SynthConfig(motion_params={"elbows": 3})
    for name, bad in (("frame_margin", "x"), ("ambient", None), ("train_fraction", "0.8"), ("texture_scale_m", [1]),
                      ("camera_distance_m", float("nan")), ("pose_noise_deg", True)):  # fmt: skip
        with pytest.raises(SubjectError, match=f"{name} must be"):  # not a TypeError from a comparison
            SynthConfig(**{name: bad})
    cfg = SynthConfig.from_options({"seed": 3, "light_dir": [0, 1, 0], "height": 32})
    assert cfg.light_dir == (0, 1, 0) and cfg.height == 32
    assert dataclasses.asdict(cfg)["seed"] == 3


def _quad(x0, x1, y0, y1, z):
    v = torch.tensor([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]], dtype=torch.float32)
    return v, torch.tensor([[0, 1, 2], [0, 2, 3]])  # facing the camera (-z) in OpenCV axes


def test_covisible_two_planes_against_loop_reference():
    """A front square (z = 2 m) slides right over a static back plane (z = 4 m): back-plane pixels it
    covers at t are hidden, square pixels pushed out of the image are lost, the rest stay visible."""
    from avatar.synth.visibility import covisible

    H = W = 32
    f = 32.0
    back_v, back_f = _quad(-3.0, 3.0, -3.0, 3.0, 4.0)
    shifts_m = [0.0, 0.125, 0.625]  # square x offset per frame (2 px, then 8 px more at z = 2)
    verts = []
    for s in shifts_m:
        fv, _ = _quad(-0.5 + s, 0.5 + s, -0.25, 0.25, 2.0)
        verts.append(torch.cat([back_v, fv]))
    verts = torch.stack(verts)  # [3,8,3]
    faces = torch.cat([back_f, back_f + 4])
    K = camera_mod.intrinsics(f, f, (W - 1) / 2, (H - 1) / 2)[None].expand(3, 3, 3)
    w2c = torch.eye(4)[None].expand(3, 4, 4)
    vis = covisible(verts, faces, K, w2c, H, W).numpy()
    assert vis.shape == (3, H, W) and not vis[0].any()

    def in_square(j, i, s):  # pixel centre (u, v) = (j, i) inside the square's image at offset s
        u0, u1 = f * (-0.5 + s) / 2.0 + (W - 1) / 2, f * (0.5 + s) / 2.0 + (W - 1) / 2
        v0, v1 = f * -0.25 / 2.0 + (H - 1) / 2, f * 0.25 / 2.0 + (H - 1) / 2
        return u0 <= j < u1 and v0 <= i < v1

    ref = np.zeros((3, H, W), bool)
    for t in (1, 2):
        px = f * (shifts_m[t] - shifts_m[t - 1]) / 2.0  # square motion in pixels
        for i in range(H):
            for j in range(W):
                if in_square(j, i, shifts_m[t - 1]):  # the square: visible unless it leaves the image
                    ref[t, i, j] = j + px < W - 0.5
                else:  # the static back plane: hidden where the square is at t
                    ref[t, i, j] = not in_square(j, i, shifts_m[t])
    np.testing.assert_array_equal(vis, ref)
    # t=1: 2 back-plane columns newly covered; t=2: 6 covered columns and 2 square columns leaving (8 rows)
    assert (~ref[1]).sum() == 2 * 8 and (~ref[2]).sum() == (6 + 2) * 8
