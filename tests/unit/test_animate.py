"""Motions (built-in and SMPL-family files), out-of-range detection, and the animate stage's videos."""

import json
import logging
from functools import partial

import cv2
import numpy as np
import pytest
import torch

from avatar.animate.pose_range import joint_angles, out_of_range_frames
from avatar.animate.stage import animate, frame_ranges
from avatar.body.rig import Rig
from avatar.datasets.motions import MotionError, load_motion, read_aist, read_amass, read_gvhmr, resample
from avatar.reconstruction import pose_mesh
from avatar.reconstruction import Avatar

# A stick figure with the Anny joint names the procedural motions look up (canonical: y-up, facing +z).
STICK = {
    "root": (-1, (0.0, 1.0, 0.0)), "spine03": (0, (0.0, 1.25, 0.0)), "neck01": (1, (0.0, 1.5, 0.0)),
    "head": (2, (0.0, 1.6, 0.0)),
    "clavicle.L": (1, (0.05, 1.45, 0.0)), "upperarm01.L": (4, (0.18, 1.45, 0.0)),
    "lowerarm01.L": (5, (0.35, 1.3, 0.0)), "wrist.L": (6, (0.5, 1.15, 0.02)),
    "clavicle.R": (1, (-0.05, 1.45, 0.0)), "upperarm01.R": (8, (-0.18, 1.45, 0.0)),
    "lowerarm01.R": (9, (-0.35, 1.3, 0.0)), "wrist.R": (10, (-0.5, 1.15, 0.02)),
    "upperleg01.L": (0, (0.1, 0.95, 0.0)), "lowerleg01.L": (12, (0.1, 0.5, 0.01)), "foot.L": (13, (0.1, 0.08, 0.0)),
    "upperleg01.R": (0, (-0.1, 0.95, 0.0)), "lowerleg01.R": (15, (-0.1, 0.5, 0.01)), "foot.R": (16, (-0.1, 0.08, 0.0)),
}


@pytest.fixture(scope="module")
def stick():
    """(Avatar of small boxes around every joint, skinned one-hot to it)."""
    names = list(STICK)
    parents = np.array([STICK[n][0] for n in names])
    rest = np.array([STICK[n][1] for n in names], np.float32)
    cube = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], np.float32) * 0.04
    cube_faces = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                           [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    J = len(names)
    verts = (rest[:, None] + cube[None]).reshape(-1, 3)
    faces = (cube_faces[None] + 8 * np.arange(J)[:, None, None]).reshape(-1, 3)
    weights = np.repeat(np.eye(J, dtype=np.float32), 8, axis=0)
    rig = Rig(names, parents, rest, weights)
    colors = np.repeat(np.random.default_rng(0).random((J, 3)).astype(np.float32), 8, axis=0)
    return Avatar(verts, faces, rig, partial(pose_mesh, verts, rig), colors, "lbs")


ANIM = {"height": 48, "width": 40, "camera": "fixed", "fov_deg": 30.0, "elevation_deg": 5.0, "orbit_turns": 1.0,
        "background": [1.0, 1.0, 1.0], "antialias": False, "batch_frames": 3, "range_margin_deg": 15.0, "fps": 30}


def test_builtin_motion_on_the_rig(stick):
    clip = load_motion("turn_and_bend", {"source": "builtin", "n_frames": 7}, stick.rig, fps=24)
    assert clip.rotations.shape == (7, stick.rig.num_joints, 3) and clip.translation.shape == (7, 3)
    assert clip.fps == 24 and clip.source == "builtin:turn_and_bend"
    again = load_motion("turn_and_bend", {"n_frames": 7}, stick.rig, fps=24)
    np.testing.assert_array_equal(clip.rotations, again.rotations)
    with pytest.raises(MotionError, match="unknown motion"):
        load_motion("moonwalk", {"source": "builtin"}, stick.rig, fps=24)
    with pytest.raises(MotionError, match="needs a 'path'"):
        load_motion("dance", {"source": "aist"}, stick.rig, fps=24)


def test_smpl_file_readers(tmp_path):
    rng = np.random.default_rng(0)
    np.savez(tmp_path / "aist.npz", poses=rng.normal(size=(12, 72)).astype(np.float32), trans=np.zeros((12, 3)))
    a = read_aist(tmp_path / "aist.npz")
    assert a.poses.shape == (12, 24, 3) and a.fps == 60.0
    poses = rng.normal(size=(9, 156))
    np.savez(tmp_path / "amass.npz", poses=poses, trans=np.ones((9, 3)), mocap_framerate=np.array(120.0),
             gender=np.array("female"), betas=np.zeros(16))
    m = read_amass(tmp_path / "amass.npz")
    assert m.poses.shape == (9, 24, 3) and m.fps == 120.0
    np.testing.assert_allclose(m.poses[:, :22].reshape(9, 66), poses[:, :66])
    assert (m.poses[:, 22:] == 0).all()  # SMPL-H hands dropped, SMPL's hand joints at rest
    res = {"smpl_params_global": {"global_orient": torch.zeros(5, 3), "body_pose": torch.ones(5, 63) * 0.1,
                                  "transl": torch.zeros(5, 3), "betas": torch.zeros(5, 10)},
           "smpl_params_incam": {"global_orient": torch.zeros(5, 3)}, "K_fullimg": torch.eye(3).expand(5, 3, 3)}
    torch.save(res, tmp_path / "hmr4d_results.pt")
    g = read_gvhmr(tmp_path / "hmr4d_results.pt")
    assert g.poses.shape == (5, 24, 3) and g.fps == 30.0 and np.allclose(g.poses[:, 1:22], 0.1)


def test_smpl_file_errors_name_the_file_and_key(tmp_path):
    np.savez(tmp_path / "short.npz", poses=np.zeros((4, 72)), trans=np.zeros((3, 3)))
    with pytest.raises(MotionError, match="short.npz.*'poses' has 4 frames but 'trans' has 3"):
        read_aist(tmp_path / "short.npz")
    bad = np.zeros((4, 72))
    bad[2, 5] = np.nan
    np.savez(tmp_path / "nan.npz", poses=bad, trans=np.zeros((4, 3)))
    with pytest.raises(MotionError, match=r"nan.npz: poses has 1 NaN values at frames \[2\]"):
        read_aist(tmp_path / "nan.npz")
    np.savez(tmp_path / "nokey.npz", poses=np.zeros((4, 156)))
    with pytest.raises(MotionError, match="missing key 'trans'"):
        read_amass(tmp_path / "nokey.npz")
    np.savez(tmp_path / "pickled.npz", poses=np.array([{"a": 1}], dtype=object), trans=np.zeros((1, 3)))
    with pytest.raises(MotionError, match="without pickle"):
        read_aist(tmp_path / "pickled.npz")
    with pytest.raises(MotionError, match="does not exist"):
        read_gvhmr(tmp_path / "missing.pt")


@pytest.fixture(scope="module")
def anny_rig():
    from avatar.body.template import build_anny_template

    return build_anny_template().rig


def test_smpl_files_retarget_alike_in_any_axes(anny_rig, tmp_path):
    """The same SMPL motion as an AIST++ file (y-up, 60 fps) and as an AMASS file (z-up, 120 fps)
    gives the same clip on the template; both equal the retargeting called directly."""
    from avatar.body import retarget
    from avatar.geometry.rotations import axis_angle_to_matrix, matrix_to_axis_angle
    from avatar.body.smpl import SMPL_PELVIS

    rng = np.random.default_rng(3)
    T = 8
    pose = rng.normal(scale=0.3, size=(T, 24, 3))
    pose[:, 22:] = 0  # SMPL-H has no SMPL hand joints
    transl = rng.normal(scale=0.2, size=(T, 3))
    np.savez(tmp_path / "aist.npz", poses=pose.reshape(T, 72), trans=transl)
    S = retarget.AXES["z_up"]
    go_z = matrix_to_axis_angle(torch.as_tensor(S) @ axis_angle_to_matrix(torch.as_tensor(pose[:, 0]))).numpy()
    amass = np.zeros((2 * T, 156))
    amass[::2, :3], amass[::2, 3:66] = go_z, pose[:, 1:22].reshape(T, 63)
    amass[1::2] = amass[::2]  # every frame twice: 120 fps resampled to 60 keeps the even ones
    trans_z = np.repeat((transl + SMPL_PELVIS) @ S.T - SMPL_PELVIS, 2, axis=0)
    np.savez(tmp_path / "amass.npz", poses=amass, trans=trans_z, mocap_framerate=np.array(120.0))
    a = load_motion("a", {"source": "aist", "path": str(tmp_path / "aist.npz")}, anny_rig, fps=60)
    b = load_motion("b", {"source": "amass", "path": str(tmp_path / "amass.npz")}, anny_rig, fps=60)
    assert a.rotations.shape == (T, anny_rig.num_joints, 3) and len(b.rotations) == T
    np.testing.assert_allclose(b.rotations, a.rotations, atol=1e-5)
    np.testing.assert_allclose(b.translation, a.translation, atol=1e-5)
    rt = retarget.build_retargeter(anny_rig)
    direct = retarget.smpl_to_template(rt, torch.as_tensor(pose)).numpy()
    np.testing.assert_allclose(a.rotations, direct, atol=1e-5)


def test_resample_nearest_frames():
    rot = np.arange(10, dtype=np.float64)[:, None, None] * np.ones((1, 2, 3))
    r, t = resample(rot, rot[:, 0], src_fps=60, fps=30)
    assert r[:, 0, 0].tolist() == [0, 2, 4, 6, 8]
    r, _ = resample(rot, rot[:, 0], src_fps=60, fps=30, max_frames=2)
    assert len(r) == 2


def test_out_of_range_frames_names_frames_and_joints():
    train = np.zeros((5, 3, 3))
    train[:, 1, 0] = np.deg2rad(40)  # joint 1 trained up to 40 degrees
    motion = np.zeros((6, 3, 3))
    motion[:, 0, 1] = np.pi  # the root may turn freely
    motion[2, 1, 0] = np.deg2rad(50)  # within 40 + 15
    motion[3:5, 1, 0] = np.deg2rad(70)
    motion[5, 2, 2] = np.deg2rad(20)
    out = out_of_range_frames(motion, train, ["root", "elbow", "knee"], margin_deg=15)
    assert out == {3: ["elbow"], 4: ["elbow"], 5: ["knee"]}
    assert frame_ranges(out) == "3-5"
    np.testing.assert_allclose(joint_angles(np.array([[[0, 0, 2 * np.pi - 0.1]]])), np.degrees(0.1))


def test_animate_writes_videos_and_flags_out_of_range(stick, tmp_path, caplog):
    clip = load_motion("turn_and_bend", {"n_frames": 7, "options": {"elbow_deg": 150.0}}, stick.rig, fps=30)
    train = load_motion("turn_and_bend", {"n_frames": 7, "options": {"elbow_deg": 30.0}}, stick.rig, fps=30)
    out = tmp_path / "anim"
    with caplog.at_level(logging.WARNING):
        summary = animate(stick, clip, out / "m.mp4", out / "m_normals.mp4", out / "m.json", ANIM, train.rotations)
    assert "beyond the training range" in caplog.text and "lowerarm01" in caplog.text
    assert summary["out_of_range_frames"] and json.loads((out / "m.json").read_text())["frames"] == 7
    for name in ("m.mp4", "m_normals.mp4"):
        cap = cv2.VideoCapture(str(out / name))
        frames = []
        while True:
            ok, img = cap.read()
            if not ok:
                break
            frames.append(img)
        assert len(frames) == 7 and frames[0].shape == (48, 40, 3)
        # The avatar is in the picture (not background-coloured pixels), the corner is background.
        assert (frames[0].min(-1) < 200).mean() > 0.01 and frames[0][0:3, 0:3].mean() > 240
    assert not list(out.glob(".tmp-*"))


def test_animate_rgb_comes_from_the_gaussians_when_the_avatar_has_them(stick, tmp_path):
    """An avatar with Gaussians (here: one pure-red, opaque splat per vertex) is filmed through them; the
    normal video stays the mesh's."""
    def red_splats(rotations, posed):  # [B,N,3] -> isotropic 3 cm splats at the posed vertices
        B, N = posed.shape[:2]
        return {"means": posed, "quats": torch.tensor([1.0, 0, 0, 0]).expand(B, N, 4),
                "scales": torch.full((B, N, 3), 0.03), "opacities": torch.full((B, N), 0.99),
                "colors": torch.tensor([1.0, 0.0, 0.0]).expand(B, N, 3)}

    splatted = Avatar(stick.verts, stick.faces, stick.rig, stick.posed, stick.colors, "gaussians", red_splats)
    clip = load_motion("turn_and_bend", {"n_frames": 3}, stick.rig, fps=30)
    summaries, videos = [], []
    for name, avatar in (("mesh", stick), ("gs", splatted)):
        out = tmp_path / name
        summaries.append(animate(avatar, clip, out / "m.mp4", out / "m_n.mp4", out / "m.json", ANIM))
        videos.append([cv2.VideoCapture(str(out / f)).read()[1].astype(int) for f in ("m.mp4", "m_n.mp4")])
    assert [s["rgb"] for s in summaries] == ["mesh colours", "gaussians"]
    (mesh_rgb, mesh_n), (gs_rgb, gs_n) = videos
    def redness(img):  # mean R - max(G, B) over the pixels that are not background (BGR frames)
        body = img.min(-1) < 200
        assert body.mean() > 0.01
        return (img[body][:, 2] - img[body][:, :2].max(-1)).mean()

    assert redness(gs_rgb) > 100 and redness(mesh_rgb) < 50, (redness(gs_rgb), redness(mesh_rgb))
    assert not np.allclose(gs_rgb, mesh_rgb, atol=30) and np.abs(gs_n - mesh_n).mean() < 1.0


def test_camera_orbit_keeps_the_motion_in_view(stick):
    from avatar.animate.camera import motion_cameras
    from avatar.render.camera import project, world_to_camera

    lo, hi = stick.verts.min(0), stick.verts.max(0)
    K, w2c = motion_cameras(lo, hi, 8, 64, 48, "orbit")
    pts = torch.as_tensor(stick.verts, dtype=torch.float32).expand(8, -1, -1)
    uv = project(world_to_camera(pts, w2c), K)
    assert (uv[..., 0] > 0).all() and (uv[..., 0] < 47).all() and (uv[..., 1] > 0).all() and (uv[..., 1] < 63).all()
    eyes = torch.linalg.inv(w2c)[:, :3, 3]
    assert eyes[:, 0].abs().max() > 0.5 * eyes[:, 2].abs().max()  # it does go round


def test_fixed_camera_fills_the_frame_with_the_motion(stick):
    """The fixed camera frames the box tightly: every vertex inside the image, and the body spans at least
    85% of the image along one axis (a bounding-sphere distance left it at 76%)."""
    from avatar.animate.camera import motion_cameras
    from avatar.render.camera import project, world_to_camera

    lo, hi = stick.verts.min(0), stick.verts.max(0)
    H, W = 64, 64
    K, w2c = motion_cameras(lo, hi, 1, H, W, "fixed", elevation_deg=5.0)
    uv = project(world_to_camera(torch.as_tensor(stick.verts, dtype=torch.float32)[None], w2c), K)[0]
    assert (uv > -0.5).all() and (uv[:, 0] < W - 0.5).all() and (uv[:, 1] < H - 0.5).all()
    span = (uv.max(0).values - uv.min(0).values) / torch.tensor([W, H])
    assert span.max() > 0.85, span


def test_animate_poses_each_frame_once_and_equals_posing_twice(stick, tmp_path, monkeypatch):
    """The posed frames of the bounds pass are rendered (each frame posed once); without that cache (a clip
    too large to keep) every frame is posed again, with the same videos."""
    import avatar.animate.stage as stage

    clip = load_motion("turn_and_bend", {"n_frames": 6}, stick.rig, fps=30)
    posed_frames = []

    def counting(rotations, translation):
        posed_frames.append(len(rotations))
        return stick.posed(rotations, translation)

    counted = Avatar(stick.verts, stick.faces, stick.rig, counting, stick.colors)
    videos = []
    for cache in (stage.POSED_CACHE_BYTES, 0):
        monkeypatch.setattr(stage, "POSED_CACHE_BYTES", cache)
        posed_frames.clear()
        out = tmp_path / str(cache)
        summary = animate(counted, clip, out / "m.mp4", out / "m_n.mp4", out / "m.json", ANIM)
        assert sum(posed_frames) == (6 if cache else 12) and summary["cpu_seconds_per_frame"] > 0
        cap = cv2.VideoCapture(str(out / "m.mp4"))
        videos.append([cap.read()[1] for _ in range(6)])
    np.testing.assert_array_equal(np.stack(videos[0]), np.stack(videos[1]))
