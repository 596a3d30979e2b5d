"""SMPL-family poses -> the template (avatar.body.retarget): round trips and bone directions."""

import numpy as np
import pytest
import torch

from avatar.body import retarget as rt_mod
from avatar.body.lbs import posed_joints
from avatar.geometry.rotations import axis_angle_to_matrix
from avatar.body.smpl import SMPL_JOINTS, SMPL_PELVIS, SMPL_REST_JOINTS, pelvis_from_model_file, pose24, smpl_joints
from avatar.body.template import build_anny_template

# Limbs, neck and the three spine segments map to rigid template bones: they agree to round-off.
EXACT_DEG = 1e-4  # arccos near 0 resolves ~1e-6 degrees in float64
# The spine chord (spine1 -> neck) bends over segments whose lengths differ between SMPL and Anny
# (measured: 6.6 deg mean, 11.6 max over 500 poses; about 5 deg already at rest).
SPINE_CHORD_DEG = 15.0


@pytest.fixture(scope="module")
def rig():
    return build_anny_template().rig


@pytest.fixture(scope="module")
def rt(rig):
    return rt_mod.build_retargeter(rig)


def plausible_poses(T: int, seed: int) -> torch.Tensor:
    """Random plausible SMPL poses [T,24,3]: any root orientation, each body joint within +-0.4 rad per component."""
    g = torch.Generator().manual_seed(seed)
    pose = (torch.rand(T, 24, 3, generator=g, dtype=torch.float64) - 0.5) * 0.8
    root = torch.randn(T, 3, generator=g, dtype=torch.float64)
    pose[:, 0] = root / root.norm(dim=-1, keepdim=True) * torch.rand(T, 1, generator=g, dtype=torch.float64) * np.pi
    return pose


def test_zero_pose_puts_the_template_in_smpl_t_pose(rt, rig):
    """SMPL's zero pose is its T-pose: the retargeted template's arms become horizontal, its legs straight down."""
    rot = rt_mod.smpl_to_template(rt, torch.zeros(1, 24, 3, dtype=torch.float64))
    x = posed_joints(rot, torch.zeros(1, 3, dtype=torch.float64), torch.as_tensor(rig.rest_joints, dtype=torch.float64),
                     rig.parents)[0].numpy()
    i = {n: rig.joint_names.index(n) for n in ("upperarm01.L", "lowerarm01.L", "wrist.L", "upperleg01.R", "lowerleg01.R")}
    arm = x[i["wrist.L"]] - x[i["lowerarm01.L"]]
    smpl_arm = SMPL_REST_JOINTS[20] - SMPL_REST_JOINTS[18]
    cos = arm @ smpl_arm / np.linalg.norm(arm) / np.linalg.norm(smpl_arm)
    assert cos > 1 - 1e-9
    assert abs(arm[1]) / np.linalg.norm(arm) < 0.05  # horizontal, as in SMPL's T-pose (Anny's rest: down, forward)
    rest = np.asarray(rig.rest_joints, np.float64)
    assert abs((rest[i["wrist.L"]] - rest[i["lowerarm01.L"]])[1]) / np.linalg.norm(rest[i["wrist.L"]] - rest[i["lowerarm01.L"]]) > 0.4
    thigh = x[i["lowerleg01.R"]] - x[i["upperleg01.R"]]
    assert thigh[1] / np.linalg.norm(thigh) < -0.98


def test_round_trips_are_exact(rt):
    pose = plausible_poses(64, seed=1)
    rot = rt_mod.smpl_to_template(rt, pose)
    back = rt_mod.template_to_smpl(rt, rot)
    assert (axis_angle_to_matrix(back) - axis_angle_to_matrix(pose)).abs().max() < 1e-12
    # A template motion in the SMPL layout's reach (this one) -> SMPL -> template is the same motion.
    again = rt_mod.smpl_to_template(rt, back)
    assert (again - rot).abs().max() < 1e-12
    # Joints SMPL lacks (twist segments, spine05, ...) stay at rest.
    driven = rt.drive >= 0
    assert (rot[:, ~torch.as_tensor(driven)] == 0).all()


def test_translation_round_trip_and_hip_anchor(rt, rig):
    pose = plausible_poses(16, seed=2)
    transl = torch.randn(16, 3, dtype=torch.float64)
    t = rt_mod.template_translation(rt, pose[:, 0], transl)
    back = rt_mod.smpl_translation(rt, pose[:, 0], t)
    assert (back - transl).abs().max() < 1e-12
    # The hip midpoints of both posed skeletons coincide in the world.
    x_s = smpl_joints(pose) + transl[:, None]
    hips_s = 0.5 * (x_s[:, 1] + x_s[:, 2])
    rot = rt_mod.smpl_to_template(rt, pose)
    x_t = posed_joints(rot, t, torch.as_tensor(rig.rest_joints, dtype=torch.float64), rig.parents)
    li, ri = rig.joint_names.index("upperleg01.L"), rig.joint_names.index("upperleg01.R")
    assert (0.5 * (x_t[:, li] + x_t[:, ri]) - hips_s).abs().max() < 1e-9


def test_bone_directions_agree_with_the_smpl_tree(rt):
    """FK of the SMPL mean skeleton vs the retargeted template: world directions of the major bones."""
    agreement = rt_mod.bone_agreement(rt, plausible_poses(500, seed=3))
    report = {k: (round(float(v.mean()), 6), round(float(v.max()), 6)) for k, v in agreement.items()}
    print("bone direction error (mean, max) degrees:", report)
    for name, deg in agreement.items():
        limit = SPINE_CHORD_DEG if name == "spine" else EXACT_DEG
        assert deg.max() < limit, (name, report[name])
    assert agreement["spine"].max() > EXACT_DEG  # the chord is a real comparison, not a copy


def test_to_world_moves_the_body_not_its_shape(rt):
    """Parameters in a y-down camera frame and their y-up world version pose the same body up to S."""
    pose = plausible_poses(8, seed=4)
    transl = torch.randn(8, 3, dtype=torch.float64)
    S = torch.as_tensor(rt_mod.AXES["opencv"])
    pw, tw = rt_mod.to_world(pose, transl, "opencv")
    x_cam = smpl_joints(pose) + transl[:, None]  # [T,24,3] in the camera frame
    x_world = smpl_joints(pw) + tw[:, None]
    assert (x_world @ S.T - x_cam).abs().max() < 1e-12  # x_P = S x_world
    assert (pw[:, 1:] == pose[:, 1:]).all()


def test_pose24_layouts_and_errors():
    go = np.zeros((3, 3))
    assert pose24(go, np.ones((3, 63))).shape == (3, 24, 3)
    full = pose24(go, np.ones((3, 63)))
    assert (full[:, 22:] == 0).all() and (full[:, 1:22] == 1).all()
    assert (pose24(go, np.ones((3, 69)))[:, 22:] == 1).all()
    with pytest.raises(ValueError, match="body_pose has shape"):
        pose24(go, np.ones((3, 60)))
    with pytest.raises(ValueError, match="body_pose has 2 frames"):
        pose24(go, np.ones((2, 63)))


def test_pelvis_from_user_model_file(tmp_path):
    """J0(beta) = J_regressor[0] (v_template + shapedirs beta), read without pickle."""
    rng = np.random.default_rng(0)
    v = rng.normal(size=(50, 3))
    dirs = rng.normal(size=(50, 3, 10))
    reg = np.abs(rng.normal(size=(24, 50)))
    reg /= reg.sum(1, keepdims=True)
    np.savez(tmp_path / "SMPLX_NEUTRAL.npz", v_template=v, shapedirs=dirs, J_regressor=reg)
    betas = rng.normal(size=10)
    j0 = pelvis_from_model_file(tmp_path / "SMPLX_NEUTRAL.npz", betas)
    assert np.allclose(j0, reg[0] @ (v + dirs @ betas))
    np.savez(tmp_path / "bad.npz", v_template=v)
    with pytest.raises(ValueError, match="missing arrays"):
        pelvis_from_model_file(tmp_path / "bad.npz", None)
    assert SMPL_PELVIS.shape == (3,) and SMPL_JOINTS[0] == "pelvis"
