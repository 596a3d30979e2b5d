"""The SMPL family's body layout: joint names, kinematic tree, a mean rest skeleton, and pose parsing.

No SMPL model file is needed or shipped (their licences are the user's matter). What the retargeting needs
from SMPL is its kinematic tree and the rest directions of its bones, given here as constants:

SMPL_OFFSETS: parent-relative rest joint offsets of the mean SMPL body (beta = 0), metres, in SMPL's model
    axes (y up, facing +z, the subject's left at +x: the same axes as our canonical frame), as published
    with EDGE (Tseng et al., CVPR 2023, `vis.py` `smpl_offsets`). SMPL_REST_JOINTS [24,3] are their sums
    along the tree. SMPL-H and SMPL-X share the first 22 joints; their rest directions are close to these (not measured here).

Pelvis (the point SMPL's `global_orient` rotates about and `transl` moves): J0(beta). Constants used:
    SMPL:   J0 = (-0.0018, -0.2233, 0.0282) m (the skeleton above). An SMPL neutral model's own J0 is about
            2 cm away (gender and version move it), and beta a few cm more (height). That error is a constant
            offset of the whole body in the pose frame.
    SMPL-X / SMPL-H: their J0 differs from SMPL's by an amount this code cannot know without the model; the
            SMPL value is used, so expect a constant offset of up to ~0.1 m. Configure the user's own
            SMPL-X model file (`pelvis_from_model_file`, npz read without pickle) for the exact J0(beta).

Pose layout: `pose24` [T,24,3] axis-angle, joint 0 = global_orient, 1..23 = SMPL's body_pose; SMPL-H/X
body_pose (21 joints) fills 1..21 and leaves SMPL's hand joints 22, 23 at zero.
"""

from pathlib import Path
import zipfile

import numpy as np
import torch

from avatar.geometry.rotations import axis_angle_to_matrix

SMPL_JOINTS = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2", "left_ankle",
    "right_ankle", "spine3", "left_foot", "right_foot", "neck", "left_collar", "right_collar", "head",
    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
    "left_hand", "right_hand",
)  # fmt: skip
SMPL_PARENTS = np.array([-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21])

# Body joints in the pose (global_orient + body_pose) of each family.
BODY_JOINTS = {"smpl": 24, "smplh": 22, "smplx": 22}

SMPL_OFFSETS = np.array([
    [-0.00179506, -0.22333345, 0.02821913], [0.06951974, -0.09140623, -0.00681534],
    [-0.06767048, -0.09052168, -0.00431982], [-0.00253286, 0.10896323, -0.02669631],
    [0.03427655, -0.3751986, -0.0044958], [-0.03829005, -0.38256901, -0.00885003],
    [0.00548703, 0.13518043, 0.00109247], [-0.0135957, -0.39796036, -0.04369333],
    [0.01577377, -0.39841465, -0.0423118], [0.001457, 0.05292223, 0.02542457],
    [0.02635814, -0.05579088, 0.1192884], [-0.02537175, -0.04814396, 0.12334795],
    [-0.00277839, 0.21387036, -0.04285703], [0.07884474, 0.1217493, -0.03408961],
    [-0.08175919, 0.11883283, -0.03861529], [0.00515184, 0.06496961, 0.05134897],
    [0.09097693, 0.0304689, -0.00886815], [-0.09601238, 0.03255117, -0.00914307],
    [0.25961225, -0.01277206, -0.02745644], [-0.25374196, -0.01332922, -0.02140098],
    [0.24923363, 0.00898603, -0.00117092], [-0.25529808, 0.00777229, -0.00555919],
    [0.08404218, -0.00816154, -0.01494537], [-0.08462193, -0.00611726, -0.01031508],
])  # fmt: skip


def _rest_joints(offsets: np.ndarray) -> np.ndarray:
    joints = np.zeros_like(offsets)
    for j, p in enumerate(SMPL_PARENTS):  # 24 joints, parents first
        joints[j] = offsets[j] + (joints[p] if p >= 0 else 0.0)
    return joints


SMPL_REST_JOINTS = _rest_joints(SMPL_OFFSETS)  # [24,3] metres, SMPL model axes
SMPL_PELVIS = SMPL_REST_JOINTS[0].copy()  # [3] J0 of the mean body


class SmplError(ValueError):
    """SMPL-family parameters that do not fit the layout (shapes, NaN, model file)."""


def pose24(global_orient: np.ndarray, body_pose: np.ndarray, where: str = "pose") -> np.ndarray:
    """global_orient [T,3], body_pose [T,63|69] or [T,21|23,3] -> pose24 [T,24,3] float64 (hands 22, 23 zero for 21)."""
    go = np.asarray(global_orient, dtype=np.float64)
    bp = np.asarray(body_pose, dtype=np.float64)
    if go.ndim != 2 or go.shape[1] != 3:
        raise SmplError(f"{where}: global_orient has shape {list(go.shape)}, expected [T,3]")
    T = go.shape[0]
    if bp.ndim == 2 and bp.shape[1] in (63, 69):
        bp = bp.reshape(bp.shape[0], -1, 3)
    if bp.ndim != 3 or bp.shape[1:] not in ((21, 3), (23, 3)):
        raise SmplError(f"{where}: body_pose has shape {list(np.shape(body_pose))}, expected [T,63] (SMPL-H/X) or [T,69] (SMPL)")
    if bp.shape[0] != T:
        raise SmplError(f"{where}: body_pose has {bp.shape[0]} frames but global_orient has {T}")
    out = np.zeros((T, 24, 3))
    out[:, 0] = go
    out[:, 1 : 1 + bp.shape[1]] = bp
    return out


def smpl_orientations(pose: torch.Tensor) -> torch.Tensor:
    """World orientations of SMPL's joints, Q_j = Q_parent R_j.  pose [T,24,3] axis-angle -> [T,24,3,3]."""
    R = axis_angle_to_matrix(pose)  # [T,24,3,3]
    Q = [R[:, 0]]
    for j in range(1, 24):  # 24 joints: a fixed, tiny chain
        Q.append(Q[SMPL_PARENTS[j]] @ R[:, j])
    return torch.stack(Q, dim=1)


def smpl_joints(pose: torch.Tensor, rest_joints: np.ndarray = SMPL_REST_JOINTS) -> torch.Tensor:
    """Posed joints of the SMPL skeleton about its own pelvis (no transl).  pose [T,24,3] -> [T,24,3].

    x_j = x_parent + Q_parent (J_j - J_parent); the pelvis stays at J0.
    """
    Q = smpl_orientations(pose)
    rest = torch.as_tensor(rest_joints, dtype=pose.dtype, device=pose.device)
    x = [rest[0].expand(pose.shape[0], 3)]
    for j in range(1, 24):
        p = SMPL_PARENTS[j]
        x.append(x[p] + (Q[:, p] @ (rest[j] - rest[p])[:, None])[..., 0])
    return torch.stack(x, dim=1)


def pelvis_from_model_file(path: str | Path, betas: np.ndarray | None) -> np.ndarray:
    """Exact J0(beta) [3] from the user's own SMPL/SMPL-X model file (npz, read without pickle).

    Uses `v_template` [V,3], `shapedirs` [V,3,S] and the first row of `J_regressor` [J,V]:
    J0 = J_regressor[0] (v_template + shapedirs[..., :B] beta).
    """
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in ("v_template", "shapedirs", "J_regressor") if k not in z.files]
            if missing:
                raise SmplError(f"{path}: model file is missing arrays {missing}")
            v = np.asarray(z["v_template"], np.float64)
            dirs = np.asarray(z["shapedirs"], np.float64)
            reg = z["J_regressor"]
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as err:
        raise SmplError(f"{path}: cannot read the SMPL model npz without pickle ({err})") from err
    reg0 = np.asarray(reg[0].toarray() if hasattr(reg[0], "toarray") else reg[0], np.float64).reshape(-1)
    if v.ndim != 2 or v.shape[1] != 3 or dirs.shape[:2] != v.shape or reg0.shape[0] != v.shape[0]:
        raise SmplError(
            f"{path}: v_template {list(v.shape)}, shapedirs {list(dirs.shape)} and J_regressor rows "
            f"{reg0.shape[0]} do not agree"
        )
    shaped = v
    if betas is not None:
        b = np.asarray(betas, np.float64).reshape(-1)
        n = min(b.size, dirs.shape[2])
        shaped = v + dirs[..., :n] @ b[:n]
    return reg0 @ shaped
