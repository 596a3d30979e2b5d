"""SMPL-family readers (avatar.datasets): each writes a small subject in its format and reads it back.

The subject is the tiny synthetic one; its true template motion is written in SMPL layout
(retarget.template_to_smpl), so reading it back must give the same images, cameras within 1e-5, and the
retargeted poses (the motion's SMPL-reachable part, smpl_to_template(template_to_smpl(motion))).
"""

import pickle
import re

import cv2
import numpy as np
import pytest
import torch

import avatar.datasets
from avatar.body import retarget
from avatar.body.lbs import posed_joints
from avatar.body.smpl import SMPL_PELVIS
from avatar.body.template import build_anny_template
from avatar.datasets.common import decompose_projection, load_pickle
from avatar.io.frames import SubjectError, read_frames, write_frames
from avatar.io.readers import read_subject
from avatar.synth.subject import SynthConfig, generate_subject

CAM_TOL = 1e-5
POSE_TOL = 1e-4  # float32 storage of rotations (radians) and translations (metres)


@pytest.fixture(scope="module")
def subject():
    return generate_subject(SynthConfig(n_frames=6, height=48, width=48, subdivide=0))


@pytest.fixture(scope="module")
def rig():
    return build_anny_template().rig


@pytest.fixture(scope="module")
def rt(rig):
    return retarget.build_retargeter(rig)


def smpl_world(subject, rt, hands: bool = True):
    """The subject's true motion as SMPL parameters in its (y-up) world: pose24 [T,24,3], transl [T,3]."""
    rot = torch.as_tensor(subject.gt.rotations, dtype=torch.float64)
    pose = retarget.template_to_smpl(rt, rot)
    if not hands:  # SMPL-H/X body poses have no SMPL hand joints
        pose[:, 22:] = 0
    transl = retarget.smpl_translation(rt, pose[:, 0], torch.as_tensor(subject.gt.translation, dtype=torch.float64))
    return pose.numpy(), transl.numpy()


def expected_motion(rt, pose, transl):
    """What a reader must return for SMPL world parameters: template rotations and translation."""
    pose = torch.as_tensor(pose)
    rot = retarget.smpl_to_template(rt, pose)
    return rot.numpy(), retarget.template_translation(rt, pose[:, 0], torch.as_tensor(transl)).numpy()


def in_frame(pose, transl, S):
    """SMPL world parameters -> the same body's parameters in frame P with x_P = S x_world."""
    pose = torch.as_tensor(pose).clone()
    S_t = torch.as_tensor(S, dtype=torch.float64)
    pose[:, 0] = retarget.matrix_to_axis_angle(S_t @ retarget.axis_angle_to_matrix(pose[:, 0]))
    J0 = torch.as_tensor(SMPL_PELVIS)
    return pose.numpy(), ((torch.as_tensor(transl) + J0) @ S_t.T - J0).numpy()


def camera_joints(rig, rotations, translation, world_to_cam):
    """Posed template joints in each frame's camera frame [T,J,3]."""
    x = posed_joints(torch.as_tensor(rotations, dtype=torch.float64), torch.as_tensor(translation, dtype=torch.float64),
                     torch.as_tensor(rig.rest_joints, dtype=torch.float64), rig.parents).numpy()
    E = np.asarray(world_to_cam, np.float64)
    return np.einsum("tij,tnj->tni", E[:, :3, :3], x) + E[:, None, :3, 3]


def write_images(folder, images):
    folder.mkdir(parents=True)
    for t, img in enumerate(images):
        cv2.imwrite(str(folder / f"{t:04d}.png"), img[..., ::-1])


def check_same_body(rig, frames, rot, trans, E):
    """Same images and the same bodies in the camera frames (the world may differ by a rigid change)."""
    got = camera_joints(rig, frames.rotations, frames.translation, frames.world_to_cam)
    want = camera_joints(rig, rot, trans, E)
    err = np.abs(got - want).max()
    assert err < POSE_TOL, err
    return float(err)


def test_every_reader_is_registered():
    from avatar.io.readers import READERS

    assert avatar.datasets.RETARGETING_READERS <= set(READERS)
    text = open("workflow/rules/common.smk").read()
    for name in avatar.datasets.RETARGETING_READERS:
        assert f'"{name}"' in text  # the workflow's list of readers that need the rig


def test_smpl_video_gvhmr_round_trip(tmp_path, subject, rig, rt):
    pose, transl = smpl_world(subject, rt, hands=False)
    E = subject.world_to_cam.astype(np.float64)
    # GVHMR's incam parameters: the body in the (OpenCV) camera frame, identity extrinsics.
    R_E = E[0, :3, :3]
    pose_c = pose.copy()
    pose_c[:, 0] = retarget.matrix_to_axis_angle(torch.as_tensor(R_E) @ retarget.axis_angle_to_matrix(torch.as_tensor(pose[:, 0]))).numpy()
    transl_c = (transl + SMPL_PELVIS) @ R_E.T + E[0, :3, 3] - SMPL_PELVIS
    folder = tmp_path / "gv"
    write_images(folder / "images", subject.images)
    T = len(pose)
    incam = {"global_orient": torch.as_tensor(pose_c[:, 0]), "body_pose": torch.as_tensor(pose_c[:, 1:22].reshape(T, 63)),
             "betas": torch.zeros(T, 10), "transl": torch.as_tensor(transl_c)}
    torch.save({"smpl_params_incam": incam, "smpl_params_global": incam, "K_fullimg": torch.as_tensor(subject.K),
                "net_outputs": {"x": torch.zeros(1)}}, folder / "hmr4d_results.pt")
    frames = read_subject("smpl_video", folder, {"template_rig": rig})
    assert np.array_equal(frames.images, subject.images)
    assert np.abs(frames.K - subject.K).max() < CAM_TOL
    assert np.abs(frames.world_to_cam - np.diag([1.0, -1.0, -1.0, 1.0])).max() < CAM_TOL  # y-up world for incam
    rot, trans = expected_motion(rt, pose, transl)
    err = check_same_body(rig, frames, rot, trans, subject.world_to_cam)
    # Below the root, local rotations do not depend on the frame.
    assert np.abs(frames.rotations[:, 1:] - rot[:, 1:]).max() < POSE_TOL
    print(f"smpl_video (GVHMR): images equal, K {np.abs(frames.K - subject.K).max():.1e}, camera-frame joints {err:.1e} m")
    assert frames.provenance["pose_model"] == "smplx" and "estimate" in frames.provenance["pelvis_source"]


def test_smpl_video_npz_and_amass_round_trip(tmp_path, subject, rig, rt):
    pose, transl = smpl_world(subject, rt)
    rot, trans = expected_motion(rt, pose, transl)
    T = len(pose)
    # SMPL npz in the world of cameras.npz (y up).
    a = tmp_path / "npz"
    write_images(a / "images", subject.images)
    np.savez(a / "smpl.npz", global_orient=pose[:, 0], body_pose=pose[:, 1:].reshape(T, 69), transl=transl,
             betas=np.zeros(10))
    np.savez(a / "cameras.npz", K=subject.K, world_to_cam=subject.world_to_cam)
    frames = read_subject("smpl_video", a, {"template_rig": rig})
    assert np.abs(frames.world_to_cam - subject.world_to_cam).max() < CAM_TOL
    assert np.abs(frames.rotations - rot).max() < POSE_TOL and np.abs(frames.translation - trans).max() < POSE_TOL
    # AMASS-style poses/trans in a z-up world; cameras.npz in that world too.
    S = retarget.AXES["z_up"]
    pose_z, transl_z = in_frame(pose, transl, S)
    b = tmp_path / "amass"
    write_images(b / "images", subject.images)
    np.savez(b / "smpl.npz", poses=pose_z.reshape(T, 72), trans=transl_z, gender=np.array("neutral"))
    S4 = np.eye(4)
    S4[:3, :3] = S
    np.savez(b / "cameras.npz", K=subject.K, world_to_cam=subject.world_to_cam @ S4.T)
    frames = read_subject("smpl_video", b, {"template_rig": rig, "max_frames": 4})
    assert frames.T == 4 and frames.provenance["pose_axes"] == "z_up"
    assert np.abs(frames.world_to_cam - subject.world_to_cam[:4]).max() < CAM_TOL
    assert np.abs(frames.rotations - rot[:4]).max() < POSE_TOL and np.abs(frames.translation - trans[:4]).max() < POSE_TOL


def test_smpl_video_errors(tmp_path, subject, rig, rt):
    pose, transl = smpl_world(subject, rt)
    T = len(pose)
    folder = tmp_path / "bad"
    write_images(folder / "images", subject.images)
    with pytest.raises(SubjectError, match="no pose file.*hmr4d_results.pt.*Making a pose file"):
        read_subject("smpl_video", folder, {"template_rig": rig})
    np.savez(folder / "smpl.npz", global_orient=pose[:, 0], body_pose=pose[:, 1:].reshape(T, 69))
    with pytest.raises(SubjectError, match="smpl.npz: missing key 'transl'"):
        read_subject("smpl_video", folder, {"template_rig": rig})
    body = pose[:, 1:].reshape(T, 69).copy()
    body[2, 5] = np.nan
    np.savez(folder / "smpl.npz", global_orient=pose[:, 0], body_pose=body, transl=transl)
    with pytest.raises(SubjectError, match=r"smpl.npz: body_pose has 1 NaN values at frames \[2\]"):
        read_subject("smpl_video", folder, {"template_rig": rig})
    np.savez(folder / "smpl.npz", global_orient=pose[:-1, 0], body_pose=pose[:-1, 1:].reshape(T - 1, 69), transl=transl[:-1])
    with pytest.raises(SubjectError, match=f"smpl.npz: frame counts disagree.*{T} frames of images"):
        read_subject("smpl_video", folder, {"template_rig": rig})
    np.savez(folder / "smpl.npz", global_orient=pose[:, 0], body_pose=pose[:, 1:].reshape(T, 69), transl=transl[:-1])
    with pytest.raises(SubjectError, match="smpl.npz: frame counts disagree"):
        read_subject("smpl_video", folder, {"template_rig": rig})
    (folder / "smpl.npz").unlink()
    torch.save({"smpl_params_incam": {"global_orient": torch.zeros(T, 3)}}, folder / "hmr4d_results.pt")
    with pytest.raises(SubjectError, match="hmr4d_results.pt: smpl_params_incam: missing key 'body_pose'"):
        read_subject("smpl_video", folder, {"template_rig": rig})
    with pytest.raises(SubjectError, match="needs option 'template_rig'"):
        read_subject("smpl_video", folder, {})


def test_smpl_npz_unknown_keys_are_errors(tmp_path, subject, rig, rt):
    """A typo (`beta` for `betas`) would silently give the mean shape: every key outside the format's is an
    error naming the file, the unknown keys and the allowed ones. AMASS files keep their own metadata."""
    pose, transl = smpl_world(subject, rt)
    T = len(pose)
    folder = tmp_path / "typo"
    write_images(folder / "images", subject.images)
    np.savez(folder / "smpl.npz", global_orient=pose[:, 0], body_pose=pose[:, 1:].reshape(T, 69), transl=transl,
             beta=np.ones(10))
    with pytest.raises(SubjectError, match=rf"{re.escape(str(folder))}/smpl\.npz: unknown keys \['beta'\]; allowed: "
                                           r"\['betas', 'body_pose', 'global_orient', 'transl'\]"):
        read_subject("smpl_video", folder, {"template_rig": rig})
    np.savez(folder / "smpl.npz", poses=pose.reshape(T, 72), trans=transl, gender=np.array("neutral"),
             mocap_framerate=np.array(30.0), tran=transl)
    with pytest.raises(SubjectError, match=r"smpl\.npz: unknown keys \['tran'\]; allowed: \[.*'trans'"):
        read_subject("smpl_video", folder, {"template_rig": rig})


def test_gvhmr_errors_name_the_file_in_its_folder(tmp_path, subject, rig):
    """Every hmr4d_results.pt error names the file by its path in the subject folder; a body_pose of SMPL's
    23 joints [T,69] is not GVHMR's SMPL-X [T,63]."""
    T = len(subject.images)
    folder = tmp_path / "alice"
    write_images(folder / "images", subject.images)
    path = folder / "hmr4d_results.pt"
    good = {"global_orient": torch.zeros(T, 3), "body_pose": torch.zeros(T, 63), "transl": torch.zeros(T, 3)}
    K = torch.as_tensor(subject.K)
    cases = [
        ({"smpl_params_incam": {**good, "body_pose": torch.zeros(T, 69)}, "K_fullimg": K},
         r"smpl_params_incam: body_pose has shape \[6, 69\], expected \[T,63\] \(SMPL-X's 21 body joints"),
        ({"smpl_params": good, "K_fullimg": K}, r"missing key 'smpl_params_incam'"),
        ({"smpl_params_incam": torch.zeros(3), "K_fullimg": K}, r"smpl_params_incam: expected a dict of arrays"),
        ({"smpl_params_incam": {**good, "transl": torch.zeros(T, 2)}, "K_fullimg": K}, r"transl has shape \[6, 2\]"),
        ({"smpl_params_incam": good}, r"missing key 'K_fullimg'"),
        ({"smpl_params_incam": good, "K_fullimg": K[:, :2]}, r"K_fullimg has shape \[6, 2, 3\]"),
        ({"smpl_params_incam": good, "K_fullimg": K[:-1]}, r"frame counts disagree"),
        ({k: {n: v[:-1] for n, v in good.items()} if k == "smpl_params_incam" else v[:-1]
          for k, v in {"smpl_params_incam": good, "K_fullimg": K}.items()}, r"frame counts disagree.*6 frames of images"),
        ({"smpl_params_incam": {**good, "global_orient": torch.full((T, 3), float("nan"))}, "K_fullimg": K},
         r"global_orient has 18 NaN values"),
    ]
    for blob, msg in cases:
        torch.save(blob, path)
        with pytest.raises(SubjectError, match=msg) as info:
            read_subject("smpl_video", folder, {"template_rig": rig})
        assert str(info.value).startswith(f"{path}: "), str(info.value)
    path.write_bytes(b"not a torch file")
    with pytest.raises(SubjectError, match=rf"^{re.escape(str(path))}: cannot load with torch.load\(weights_only=True\)"):
        read_subject("smpl_video", folder, {"template_rig": rig})
    with pytest.raises(SubjectError, match=rf"^{re.escape(str(folder))}: reader 'smpl_video': option pelvis must be 3 finite"):
        read_subject("smpl_video", folder, {"template_rig": rig, "pelvis": [0.0, 1.0]})


class Evil:
    def __reduce__(self):
        return (print, ("unpickled!",))


def test_pickles_are_never_unpickled(tmp_path):
    good = {"transl": np.zeros((2, 3)), "names": ["a"]}
    (tmp_path / "ok.pkl").write_bytes(pickle.dumps(good))
    assert np.array_equal(load_pickle(tmp_path / "ok.pkl")["transl"], good["transl"])
    (tmp_path / "evil.pkl").write_bytes(pickle.dumps({"x": Evil()}))
    with pytest.raises(SubjectError, match="refusing to load builtins.print"):
        load_pickle(tmp_path / "evil.pkl")
    torch.save({"x": Evil()}, tmp_path / "evil.pt")
    from avatar.datasets.common import load_torch

    with pytest.raises(SubjectError, match="weights_only=True") as info:
        load_torch(tmp_path / "evil.pt")
    msg = str(info.value)  # torch's own message has ANSI escape codes and advice to turn weights_only off
    assert msg.endswith("(refused by weights_only: Unsupported global: GLOBAL print was not an allowed global "
                        "by default.)") and "\x1b" not in msg, msg


def test_decompose_projection_known_answer():
    K = np.array([[500.0, 0.5, 30.0], [0, 480.0, 20.0], [0, 0, 1]])
    R = retarget.axis_angle_to_matrix(torch.tensor([0.3, -1.2, 2.0], dtype=torch.float64)).numpy()
    E = np.eye(4)
    E[:3, :3], E[:3, 3] = R, [0.1, -0.2, 3.0]
    for scale in (1.0, -2.5):  # P is defined up to scale, sign included
        K2, E2 = decompose_projection(scale * (K @ E[:3]), "P")
        assert np.abs(K2 - K).max() < 1e-9 and np.abs(E2 - E).max() < 1e-12


def write_vid2avatar(folder, subject, rt, scale: float | None = None) -> tuple[np.ndarray, np.ndarray, dict]:
    """A Vid2Avatar folder of `subject`: image/, poses.npy, mean_shape.npy, normalize_trans.npy and
    cameras_normalize.npz (world_mat_t, and scale_mat_t when `scale` is given). Returns the SMPL pose,
    translation and the cameras written."""
    pose, transl = smpl_world(subject, rt)
    write_images(folder / "image", subject.images)
    T = len(pose)
    np.save(folder / "poses.npy", pose.reshape(T, 72))
    np.save(folder / "mean_shape.npy", np.zeros(10))
    np.save(folder / "normalize_trans.npy", transl)
    cams = {f"world_mat_{t}": np.vstack([subject.K[t] @ subject.world_to_cam[t, :3], [0, 0, 0, 1]]) for t in range(T)}
    if scale is not None:
        cams.update({f"scale_mat_{t}": np.diag([scale, scale, scale, 1.0]) for t in range(T)})
    np.savez(folder / "cameras_normalize.npz", **cams)
    return pose, transl, cams


def test_vid2avatar_round_trip(tmp_path, subject, rig, rt):
    folder = tmp_path / "v2a"
    pose, transl, cams = write_vid2avatar(folder, subject, rt, scale=1.5)
    (folder / "mask").mkdir()
    for t, m in enumerate(subject.gt.masks):
        cv2.imwrite(str(folder / "mask" / f"{t:04d}.png"), m)
    frames = read_subject("vid2avatar", folder, {"template_rig": rig})
    assert np.array_equal(frames.images, subject.images) and np.array_equal(frames.masks, subject.gt.masks)
    k_err, e_err = np.abs(frames.K - subject.K).max(), np.abs(frames.world_to_cam - subject.world_to_cam).max()
    assert k_err < CAM_TOL and e_err < CAM_TOL
    rot, trans = expected_motion(rt, pose, transl)
    assert np.abs(frames.rotations - rot).max() < POSE_TOL and np.abs(frames.translation - trans).max() < POSE_TOL
    print(f"vid2avatar: images and masks equal, K {k_err:.1e}, world_to_cam {e_err:.1e}")
    np.save(folder / "normalize_trans.npy", transl[:-1])
    with pytest.raises(SubjectError, match="frame counts disagree"):
        read_subject("vid2avatar", folder, {"template_rig": rig})
    np.save(folder / "normalize_trans.npy", transl)
    del cams["world_mat_3"]
    np.savez(folder / "cameras_normalize.npz", **cams)
    with pytest.raises(SubjectError, match="cameras_normalize.npz: missing key 'world_mat_3'"):
        read_subject("vid2avatar", folder, {"template_rig": rig})


def test_vid2avatar_degenerate_camera_names_the_file_and_frames(tmp_path, subject, rig, rt):
    """A world_mat_i with no K E split (a zero focal length, an all-zero matrix) is an error naming
    cameras_normalize.npz, the frames and the rank, not numpy's bare LinAlgError."""
    folder = tmp_path / "v2a"
    _, _, cams = write_vid2avatar(folder, subject, rt)
    flat = subject.K[2].copy()
    flat[0, 0] = 0.0  # no horizontal focal length: K R has rank 2
    cams["world_mat_2"] = np.vstack([flat @ subject.world_to_cam[2, :3], [0, 0, 0, 1]])
    cams["world_mat_4"] = np.zeros((4, 4))
    np.savez(folder / "cameras_normalize.npz", **cams)
    msg = (rf"^{re.escape(str(folder))}/cameras_normalize\.npz: world_mat_i cannot be split into K E at frames "
           r"\[2, 4\] \(2 frames\); world_mat_2: projection matrix is degenerate: its 3x3 part K R has rank 2")
    with pytest.raises(SubjectError, match=msg):
        read_subject("vid2avatar", folder, {"template_rig": rig})
    with pytest.raises(SubjectError, match=r"^P: projection matrix is degenerate: its 3x3 part K R has rank 0"):
        decompose_projection(np.zeros((3, 4)), "P")


def test_vid2avatar_ground_truth_meshes(tmp_path, subject, rig, rt):
    """SynWild's meshes/*.npz (a different vertex count per frame) -> gt/, matched by frame number, exactly."""
    folder = tmp_path / "v2a"
    pose, transl, _ = write_vid2avatar(folder, subject, rt)
    T = len(pose)
    (folder / "meshes").mkdir()
    rng = np.random.default_rng(0)
    meshes = {}
    for t in range(T + 1):  # mesh numbers 2..T+2 (a SynWild-style offset of 2), one more than needed
        n = 30 + 7 * t
        meshes[t + 2] = (rng.normal(size=(n, 3)), rng.integers(0, n, (2 * n, 3), dtype=np.int32))
        v, f = meshes[t + 2]
        np.savez(folder / "meshes" / f"mesh-f{t + 2:05d}.npz", vertices=v, faces=f, uvs=rng.random((n, 2)))
    opts = {"template_rig": rig, "stride": 2, "mesh_frame_offset": 2}
    frames = read_subject("vid2avatar", folder, opts)
    idx = frames.provenance["frame_indices"]
    assert idx == [0, 2, 4]
    write_frames(tmp_path / "frames.zarr", frames)
    gt = read_frames(tmp_path / "frames.zarr").gt
    assert gt.vertex_counts().tolist() == [30 + 7 * i for i in idx]
    for k, i in enumerate(idx):
        v, f = gt.mesh(k)
        assert v.dtype == np.float32 and f.dtype == np.int64
        assert np.array_equal(v, meshes[i + 2][0].astype(np.float32)) and np.array_equal(f, meshes[i + 2][1])
    assert gt.masks is None and gt.rotations is None and gt.canonical_verts is None  # SynWild has no other gt
    assert "mesh number i + 2" in frames.provenance["gt"]

    def fails(match, **extra):
        with pytest.raises(SubjectError, match=match):
            read_subject("vid2avatar", folder, {**opts, **extra})

    fails(r"meshes: no mesh for image frames \[5\] .*mesh_frame_offset 4, present: 2\.\.8", mesh_frame_offset=4, stride=1)
    bad = folder / "meshes" / "mesh-f00004.npz"
    v, f = meshes[4]
    np.savez(bad, vertices=np.where(np.arange(len(v))[:, None] == 3, np.nan, v), faces=f)
    fails(r"mesh-f00004\.npz: vertices has 1 rows with NaN or infinite values \(first: vertex 3\)")
    np.savez(bad, vertices=v, faces=np.where(f == f.max(), len(v), f))
    fails(rf"mesh-f00004\.npz: faces has vertex indices 0\.\.{len(v)} outside \[0,{len(v)}\)")
    np.savez(bad, vertices=v)
    fails(r"mesh-f00004\.npz: missing keys \['faces'\]")
    np.savez(bad, vertices=v, faces=np.array([f], dtype=object))
    fails(r"mesh-f00004\.npz: cannot read npz without pickle")
    np.savez(folder / "meshes" / "copy-0004.npz", vertices=v, faces=f)
    fails(r"mesh-f00004\.npz and copy-0004\.npz both hold frame number 4|copy-0004\.npz and mesh-f00004\.npz both")


def test_instant_avatar_round_trip(tmp_path, subject, rig, rt):
    pose, transl = smpl_world(subject, rt)
    S = retarget.AXES["opencv"]
    pose_p, transl_p = in_frame(pose, transl, S)
    folder = tmp_path / "ia"
    write_images(folder / "images", subject.images)
    (folder / "masks").mkdir()
    for t, m in enumerate(subject.gt.masks):
        np.save(folder / "masks" / f"{t:04d}.npy", (m >= 128).astype(np.float32))
    S4 = np.eye(4)
    S4[:3, :3] = S
    H, W = subject.images.shape[1:3]
    np.savez(folder / "cameras.npz", intrinsic=subject.K[0], extrinsic=subject.world_to_cam[0] @ S4.T, height=H, width=W)
    (folder / "poses").mkdir()
    for split, sl in (("train", slice(0, 4)), ("test", slice(4, None))):
        n = len(pose_p[sl])
        np.savez(folder / "poses" / f"anim_nerf_{split}.npz", betas=np.zeros((1, 10)), global_orient=pose_p[sl, 0],
                 body_pose=pose_p[sl, 1:].reshape(n, 69), transl=transl_p[sl])
    frames = read_subject("instant_avatar", folder, {"template_rig": rig})
    assert frames.split == {"train": [0, 1, 2, 3], "test": [4, 5]}
    assert np.array_equal(frames.images, subject.images) and np.array_equal(frames.masks, subject.gt.masks)
    k_err, e_err = np.abs(frames.K - subject.K).max(), np.abs(frames.world_to_cam - subject.world_to_cam).max()
    assert k_err < CAM_TOL and e_err < CAM_TOL
    rot, trans = expected_motion(rt, pose, transl)
    assert np.abs(frames.rotations - rot).max() < POSE_TOL and np.abs(frames.translation - trans).max() < POSE_TOL
    print(f"instant_avatar: images and masks equal, K {k_err:.1e}, world_to_cam {e_err:.1e}")
    (folder / "poses" / "anim_nerf_test.npz").unlink()
    with pytest.raises(SubjectError, match="holds 6 images but the pose files have"):
        read_subject("instant_avatar", folder, {"template_rig": rig})


def test_dna_rendering_round_trip(tmp_path, subject, rig, rt):
    import h5py
    pose, transl = smpl_world(subject, rt, hands=False)
    T = len(pose)
    folder = tmp_path / "dna"
    folder.mkdir()
    K1 = subject.K[0].copy()
    K1[0, 0] *= 1.1
    Ks = {"0": subject.K[0], "1": K1}
    with h5py.File(folder / "0007_01.smc", "w") as f:
        for c in Ks:
            for t, img in enumerate(subject.images):
                ok, buf = cv2.imencode(".png", img[..., ::-1])
                f.create_dataset(f"Camera_5mp/{c}/color/{t}", data=buf.reshape(-1))
    with h5py.File(folder / "0007_01_annots.smc", "w") as f:
        for c, K in Ks.items():
            f[f"Camera_Parameter/{int(c):02d}/K"] = K
            f[f"Camera_Parameter/{int(c):02d}/D"] = np.zeros(5)
            f[f"Camera_Parameter/{int(c):02d}/RT"] = np.linalg.inv(subject.world_to_cam[0].astype(np.float64))
        fullpose = np.zeros((T, 55, 3))
        fullpose[:, :22] = pose[:, :22]
        f["SMPLx/fullpose"] = fullpose
        f["SMPLx/transl"] = transl
        f["SMPLx/betas"] = np.zeros((1, 10))
    frames = read_subject("dna_rendering", folder, {"template_rig": rig, "seed": 3})
    drawn = frames.provenance["frame_cameras"]
    assert drawn == [str(c) for c in np.random.default_rng(3).choice(2, size=T)] and len(set(drawn)) == 2
    assert np.array_equal(frames.images, subject.images)
    K_want = np.stack([Ks[c] for c in drawn])
    k_err, e_err = np.abs(frames.K - K_want).max(), np.abs(frames.world_to_cam - subject.world_to_cam).max()
    assert k_err < CAM_TOL and e_err < CAM_TOL
    rot, trans = expected_motion(rt, pose, transl)
    assert np.abs(frames.rotations - rot).max() < POSE_TOL and np.abs(frames.translation - trans).max() < POSE_TOL
    print(f"dna_rendering: cameras drawn {drawn}, K {k_err:.1e}, world_to_cam {e_err:.1e}")
    again = read_subject("dna_rendering", folder, {"template_rig": rig, "seed": 3})
    assert again.provenance["frame_cameras"] == drawn  # the draw is seeded


def test_dataset_masks_survive_frames_zarr(tmp_path, subject):
    from dataclasses import replace

    f = replace(subject, gt=None, masks=subject.gt.masks)
    write_frames(tmp_path / "frames.zarr", f)
    back = read_frames(tmp_path / "frames.zarr", gt=False)
    assert np.array_equal(back.masks, subject.gt.masks)
    with pytest.raises(SubjectError, match="masks has 5 frames but images has 6"):
        write_frames(tmp_path / "bad.zarr", replace(f, masks=subject.gt.masks[:5]))


def test_dataset_masks_replace_label_masks(tmp_path, subject):
    from dataclasses import replace

    from avatar.io.store import read_group
    from avatar.labels.stage import infer_labels

    write_frames(tmp_path / "frames.zarr", replace(subject, gt=None, masks=subject.gt.masks))
    infer_labels(tmp_path / "frames.zarr", tmp_path / "labels.zarr", options={"dataset_masks": True, "progress": False})
    arrays, attrs = read_group(tmp_path / "labels.zarr")
    assert np.array_equal(arrays["masks"], subject.gt.masks)
    assert attrs["provenance"]["masks"]["method"] == "dataset"
    write_frames(tmp_path / "plain.zarr", replace(subject, gt=None))
    with pytest.raises(SubjectError, match="holds no dataset masks"):
        infer_labels(tmp_path / "plain.zarr", tmp_path / "l2.zarr", options={"dataset_masks": True, "progress": False})
