"""SMPL, SMPL-H and SMPL-X poses -> the template's joints and conventions, and back.

Both conventions are local, parent-relative rotations about the rest joints, in canonical axes (y up, facing
+z, left at +x); they differ in the joints and in the rest pose (SMPL: T-pose, arms horizontal; Anny: arms
down and forward, elbows bent, other hip and foot directions).

Joints. Each SMPL joint drives a group of template joints (JOINT_MAP), either a chain (its rotation is split
evenly over the chain; every chain is one joint long today, so each SMPL bone maps to one rigid template
bone and its direction is kept exactly) or a fan (siblings that all take it: the toes for SMPL's foot, the
finger bases for SMPL's hand). Spine: SMPL spine1, spine2, spine3 -> Anny spine03, spine02, spine01 (at 21,
47, 58 % and 27, 41, 67 % of the pelvis-neck height); neck -> neck01. Template joints in
no group keep their rest (identity): Anny's twist segments (upperarm02, lowerarm02, upperleg02, lowerleg02),
spine05, spine04, neck02, neck03, pelvis.L/R, shoulder01, the metacarpals, the outer finger and toe joints, the eyes. SMPL-H/X hand
poses (MANO) are not used: fingers stay at rest.

Rest pose. For SMPL joint j with bone child c, O_j is the smallest rotation taking the template's rest bone
direction (end of j's group -> start of c's) to SMPL's (J_c - J_j, SMPL_REST_JOINTS); joints without a bone
child (pelvis: O = I; head, toes, hands: the parent's O). SMPL's world orientations Q_j = Q_parent R_j then
give the template's: W(end of j's group) = Q_j O_j, so every mapped bone points where SMPL's does. Within a
chain of n joints, joint i takes W = Q_p O_p (O_p^T R_j O_j)^(i/n). Local rotations follow, A_k =
W(mapped ancestor)^T W_k.

Translation. SMPL's `transl` moves a body whose pelvis sits at J0(beta); `global_orient` turns it about J0.
We anchor the midpoint of the hips (a point both skeletons have): template root translation
t = J0 + transl - h_root + R_root ((J_hips - J0) - (h_hips - h_root)), with J0 the configured pelvis (the
mean-body constant of avatar.body.smpl unless the user's model gives J0(beta)). A wrong J0 shifts the body by
the same constant vector in every frame (documented in avatar.body.smpl).

Axes. SMPL parameters come in some pose frame P (a camera's, OpenCV y-down; a y-up world; AMASS's z-up).
With x_P = S x_world (AXES), `to_world` rewrites them as SMPL parameters in our y-up world, and cameras
follow with world_to_cam_world = world_to_cam_P @ [S 0; 0 1].
"""

from dataclasses import dataclass

import numpy as np
import torch

from avatar.body.lbs import forward_kinematics, posed_joints
from avatar.body.rig import Rig
from avatar.geometry.rotations import axis_angle_to_matrix, matrix_to_axis_angle
from avatar.body.smpl import SMPL_JOINTS, SMPL_PARENTS, SMPL_PELVIS, SMPL_REST_JOINTS, smpl_joints, smpl_orientations

CHAIN, FAN = "chain", "fan"

# SMPL joint -> (template joints, kind). Chains list bottom to top; a fan's first joint is its representative.
_CENTRE = {
    "pelvis": (["root"], CHAIN),
    "spine1": (["spine03"], CHAIN),
    "spine2": (["spine02"], CHAIN),
    "spine3": (["spine01"], CHAIN),
    "neck": (["neck01"], CHAIN),
    "head": (["head"], CHAIN),
}
_LEFT = {
    "left_hip": (["upperleg01"], CHAIN),
    "left_knee": (["lowerleg01"], CHAIN),
    "left_ankle": (["foot"], CHAIN),
    "left_foot": (["toe3-1", "toe1-1", "toe2-1", "toe4-1", "toe5-1"], FAN),
    "left_collar": (["clavicle"], CHAIN),
    "left_shoulder": (["upperarm01"], CHAIN),
    "left_elbow": (["lowerarm01"], CHAIN),
    "left_wrist": (["wrist"], CHAIN),
    "left_hand": (["finger3-1", "finger2-1", "finger4-1", "finger5-1"], FAN),
}
JOINT_MAP = {
    **_CENTRE,
    **{k: ([f"{n}.L" for n in v[0]], v[1]) for k, v in _LEFT.items()},
    **{k.replace("left", "right"): ([f"{n}.R" for n in v[0]], v[1]) for k, v in _LEFT.items()},
}

# SMPL joint -> the child whose direction defines its rest offset O (joints absent take their parent's O).
BONE_CHILD = {
    "spine1": "spine2", "spine2": "spine3", "spine3": "neck", "neck": "head",
    **{f"{s}_{a}": f"{s}_{b}" for s in ("left", "right") for a, b in (
        ("hip", "knee"), ("knee", "ankle"), ("ankle", "foot"), ("collar", "shoulder"),
        ("shoulder", "elbow"), ("elbow", "wrist"), ("wrist", "hand"))},
}  # fmt: skip

# The major bones compared in tests and reports: name -> (SMPL start joint, SMPL end joint).
MAJOR_BONES = {
    "spine": ("spine1", "neck"),  # the chord over SMPL's spine2 and spine3 (their lengths differ from Anny's)
    "lower_spine": ("spine1", "spine2"),
    "middle_spine": ("spine2", "spine3"),
    "upper_spine": ("spine3", "neck"),
    "neck": ("neck", "head"),
    **{f"{s}_{bone}": (f"{s}_{a}", f"{s}_{b}") for s in ("left", "right") for bone, a, b in (
        ("upper_arm", "shoulder", "elbow"), ("lower_arm", "elbow", "wrist"),
        ("upper_leg", "hip", "knee"), ("lower_leg", "knee", "ankle"))},
}  # fmt: skip

# x_P = S x_world for the pose frames we read (our world: y up).
AXES = {
    "y_up": np.eye(3),
    "opencv": np.diag([1.0, -1.0, -1.0]),  # a camera frame: x right, y down, z forward
    "z_up": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]),  # AMASS
}


def _min_rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Smallest rotation [3,3] taking direction a [3] to direction b [3]."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    axis = np.cross(a, b)
    s, c = np.linalg.norm(axis), float(a @ b)
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        raise ValueError("retarget: a template bone points opposite to SMPL's")
    aa = axis / s * np.arctan2(s, c)
    return axis_angle_to_matrix(torch.as_tensor(aa)).numpy()


@dataclass
class Retargeter:
    """The correspondence between SMPL's 24 joints and one template rig (see the module docstring)."""

    parents: np.ndarray  # [J] template parents
    rest_joints: np.ndarray  # [J,3] template rest joints, float64
    drive: np.ndarray  # [J] SMPL joint driving each template joint, -1 = none (stays at rest)
    fraction: np.ndarray  # [J] share i/n of its SMPL rotation that template joint k carries (1 in fans)
    anchor: np.ndarray  # [J] nearest driven strict ancestor of each template joint, -1 for the root
    end: np.ndarray  # [24] template joint whose world orientation is Q_j O_j
    start: np.ndarray  # [24] template joint where SMPL joint j's bone starts (first of its group)
    O: np.ndarray  # [24,3,3] rest offsets, template rest bone -> SMPL rest bone
    hips_template: np.ndarray  # [3] h_hips - h_root
    hips_smpl: np.ndarray  # [3] J_hips - J0 (SMPL mean skeleton)

    @property
    def root_rest(self) -> np.ndarray:
        return self.rest_joints[0]


def build_retargeter(rig: Rig) -> Retargeter:
    """The Retargeter for `rig` (Anny's joint names). Raises ValueError naming missing joints."""
    names = list(rig.joint_names)
    missing = sorted({n for names_, _ in JOINT_MAP.values() for n in names_} - set(names))
    if missing:
        raise ValueError(f"retarget: the template rig lacks joints {missing} (expected Anny's default rig)")
    index = {n: i for i, n in enumerate(names)}
    J = len(names)
    parents = np.asarray(rig.parents, dtype=np.int64)
    rest = np.asarray(rig.rest_joints, dtype=np.float64)
    drive = np.full(J, -1, np.int64)
    fraction = np.zeros(J)
    end = np.zeros(24, np.int64)
    start = np.zeros(24, np.int64)
    for j, smpl_name in enumerate(SMPL_JOINTS):
        group, kind = JOINT_MAP[smpl_name]
        ids = [index[n] for n in group]
        drive[ids] = j
        fraction[ids] = np.arange(1, len(ids) + 1) / len(ids) if kind == CHAIN else 1.0
        end[j] = ids[-1] if kind == CHAIN else ids[0]
        start[j] = ids[0]
    anchor = np.full(J, -1, np.int64)
    for k in range(1, J):  # parents come first (Rig.validate)
        p = parents[k]
        anchor[k] = p if drive[p] >= 0 else anchor[p]
    O = np.zeros((24, 3, 3))
    for j, smpl_name in enumerate(SMPL_JOINTS):
        child = BONE_CHILD.get(smpl_name)
        if child is None:
            O[j] = np.eye(3) if j == 0 else O[SMPL_PARENTS[j]]
            continue
        c = SMPL_JOINTS.index(child)
        O[j] = _min_rotation(rest[start[c]] - rest[end[j]], SMPL_REST_JOINTS[c] - SMPL_REST_JOINTS[j])
    hips_t = 0.5 * (rest[index["upperleg01.L"]] + rest[index["upperleg01.R"]]) - rest[0]
    hips_s = 0.5 * (SMPL_REST_JOINTS[1] + SMPL_REST_JOINTS[2]) - SMPL_REST_JOINTS[0]
    return Retargeter(parents, rest, drive, fraction, anchor, end, start, O, hips_t, hips_s)


def _t(x, like: torch.Tensor | None = None) -> torch.Tensor:
    return torch.as_tensor(x, dtype=torch.float64, device=None if like is None else like.device)


def smpl_to_template(rt: Retargeter, pose: torch.Tensor) -> torch.Tensor:
    """SMPL pose24 [T,24,3] (axis-angle, world axes) -> template rotations [T,J,3] (float64)."""
    pose = _t(pose)
    T = pose.shape[0]
    R = axis_angle_to_matrix(pose)  # [T,24,3,3]
    Q = smpl_orientations(pose)  # [T,24,3,3]
    O = _t(rt.O)
    par = torch.as_tensor(np.maximum(SMPL_PARENTS, 0))
    base = Q[:, par] @ O[par]  # [T,24,3,3] W at the end of the parent's group
    base[:, 0] = torch.eye(3, dtype=torch.float64)
    M = O[par].transpose(-1, -2) @ R @ O  # [T,24,3,3] the group's total local rotation
    M[:, 0] = R[:, 0] @ O[0]
    log_M = matrix_to_axis_angle(M)  # [T,24,3]

    driven = np.flatnonzero(rt.drive >= 0)
    j = torch.as_tensor(rt.drive[driven])
    frac = _t(rt.fraction[driven])[None, :, None]
    W = base[:, j] @ axis_angle_to_matrix(log_M[:, j] * frac)  # [T,D,3,3] world orientation of driven joints
    J = len(rt.parents)
    W_all = torch.eye(3, dtype=torch.float64).repeat(T, J, 1, 1)
    W_all[:, driven] = W
    anchor = rt.anchor[driven]
    W_anchor = torch.eye(3, dtype=torch.float64).repeat(T, len(driven), 1, 1)
    has = anchor >= 0
    W_anchor[:, torch.as_tensor(np.flatnonzero(has))] = W_all[:, torch.as_tensor(anchor[has])]
    rot = torch.zeros(T, J, 3, dtype=torch.float64)
    rot[:, driven] = matrix_to_axis_angle(W_anchor.transpose(-1, -2) @ W)
    return rot


def template_to_smpl(rt: Retargeter, rotations: torch.Tensor) -> torch.Tensor:
    """Template rotations [T,J,3] -> SMPL pose24 [T,24,3] (exact inverse on smpl_to_template's image)."""
    rotations = _t(rotations)
    W = forward_kinematics(rotations, _t(rt.rest_joints), rt.parents)[..., :3, :3]  # [T,J,3,3]
    Q = W[:, torch.as_tensor(rt.end)] @ _t(rt.O).transpose(-1, -2)  # [T,24,3,3]
    par = torch.as_tensor(np.maximum(SMPL_PARENTS, 0))
    R = Q[:, par].transpose(-1, -2) @ Q
    R[:, 0] = Q[:, 0]
    return matrix_to_axis_angle(R)


def template_translation(rt: Retargeter, global_orient: torch.Tensor, transl: torch.Tensor,
                         pelvis=SMPL_PELVIS) -> torch.Tensor:
    """SMPL world global_orient [T,3], transl [T,3] -> template root translation [T,3] (hip midpoints agree)."""
    R0 = axis_angle_to_matrix(_t(global_orient))  # [T,3,3]
    lever = _t(rt.hips_smpl - rt.hips_template)  # [3]
    return _t(transl) + _t(pelvis - rt.root_rest) + (R0 @ lever)


def smpl_translation(rt: Retargeter, global_orient: torch.Tensor, translation: torch.Tensor,
                     pelvis=SMPL_PELVIS) -> torch.Tensor:
    """Inverse of template_translation: template root translation [T,3] -> SMPL transl [T,3]."""
    R0 = axis_angle_to_matrix(_t(global_orient))
    lever = _t(rt.hips_smpl - rt.hips_template)
    return _t(translation) - _t(pelvis - rt.root_rest) - (R0 @ lever)


def to_world(pose: np.ndarray, transl: np.ndarray, axes: str, pelvis=SMPL_PELVIS):
    """SMPL parameters in pose frame P (AXES[axes]) -> the same body's SMPL parameters in our y-up world.

    pose [T,24,3], transl [T,3] -> (pose [T,24,3], transl [T,3]); only global_orient and transl change:
    R_w = S^T R_P and J0 + transl_w = S^T (J0 + transl_P).
    """
    S = _t(AXES[axes])
    pose = _t(pose).clone()
    pose[:, 0] = matrix_to_axis_angle(S.T @ axis_angle_to_matrix(pose[:, 0]))
    J0 = _t(pelvis)
    transl_w = (_t(transl) + J0) @ S - J0  # row vectors: (S^T x)^T = x^T S
    return pose, transl_w


def camera_to_world_axes(world_to_cam: np.ndarray, axes: str) -> np.ndarray:
    """Extrinsics [T,4,4] of pose frame P -> extrinsics of our world (x_P = S x_world)."""
    S4 = np.eye(4)
    S4[:3, :3] = AXES[axes]
    return np.asarray(world_to_cam, np.float64) @ S4


def bone_agreement(rt: Retargeter, pose: torch.Tensor) -> dict[str, np.ndarray]:
    """Angle (degrees) per frame between each MAJOR_BONES bone of the SMPL mean skeleton posed by `pose`
    [T,24,3] and the same bone of the template posed by smpl_to_template(pose): {bone: [T]}."""
    pose = _t(pose)
    x_smpl = smpl_joints(pose)  # [T,24,3]
    rot = smpl_to_template(rt, pose)
    zeros = torch.zeros(pose.shape[0], 3, dtype=torch.float64)
    x_tpl = posed_joints(rot, zeros, _t(rt.rest_joints), rt.parents)  # [T,J,3]
    out = {}
    for name, (a, b) in MAJOR_BONES.items():
        ia, ib = SMPL_JOINTS.index(a), SMPL_JOINTS.index(b)
        d_s = x_smpl[:, ib] - x_smpl[:, ia]
        d_t = x_tpl[:, rt.start[ib]] - x_tpl[:, rt.start[ia]]
        cos = (d_s * d_t).sum(-1) / (d_s.norm(dim=-1) * d_t.norm(dim=-1))
        out[name] = np.degrees(np.arccos(cos.clamp(-1.0, 1.0).numpy()))
    return out
