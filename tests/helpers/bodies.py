"""A toy limb with a rig: the NJF model tests and the pose-dependence study's inputs."""

import numpy as np

import igl
from avatar.body.rig import Rig

JOINTS = ("hip", "knee")  # the toy rig's pose-code joints (raw names)


def toy_body(level: int = 2):
    """An elongated icosphere (0.2 x 0.8 x 0.2 m) with a 3-joint chain root -> hip -> knee along y."""
    v, f = igl.icosahedron()
    v, f = igl.upsample(v, f, number_of_subdivs=level)
    v = v / np.linalg.norm(v, axis=1, keepdims=True) * np.array([0.1, 0.4, 0.1]) + np.array([0.0, 0.4, 0.0])
    rest_joints = np.array([[0.0, 0.8, 0.0], [0.0, 0.5, 0.0], [0.0, 0.25, 0.0]], dtype=np.float32)
    t = np.clip((0.6 - v[:, 1]) / 0.4, 0, 1)  # 0 above the hip, 1 below the knee
    w = np.stack([1 - np.clip(2 * t, 0, 1), np.clip(2 * t, 0, 1) * (1 - t), np.clip(2 * t, 0, 1) * t], 1)
    w = w / w.sum(1, keepdims=True)
    rig = Rig(["root", "hip", "knee"], np.array([-1, 0, 1]), rest_joints, w.astype(np.float32))
    return v.astype(np.float32), f.astype(np.int64), rig
