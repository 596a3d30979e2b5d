"""Pose accuracy against ground truth: joint-rotation and root-translation errors."""

import numpy as np
import torch

from avatar.geometry.rotations import axis_angle_to_matrix


def rotation_errors_deg(rot_a, rot_b, joints: np.ndarray | None = None) -> np.ndarray:
    """Per-frame mean geodesic angle (degrees) between axis-angle poses [T,J,3] -> [T].

    Over every joint, or over the `joints` [J] bool selection.
    """
    rot_a, rot_b = np.asarray(rot_a), np.asarray(rot_b)
    if rot_a.shape != rot_b.shape:
        raise ValueError(f"rotation_errors_deg: poses {rot_a.shape} vs {rot_b.shape}")
    if joints is not None:
        rot_a, rot_b = rot_a[:, joints], rot_b[:, joints]
    Ra = axis_angle_to_matrix(torch.as_tensor(rot_a, dtype=torch.float64))
    Rb = axis_angle_to_matrix(torch.as_tensor(rot_b, dtype=torch.float64))
    trace = (Ra.transpose(-1, -2) @ Rb).diagonal(dim1=-2, dim2=-1).sum(-1)  # [T,J']
    angle = torch.arccos(((trace - 1) / 2).clamp(-1, 1))
    return torch.rad2deg(angle).mean(-1).numpy()


def rotation_error_deg(rot_a, rot_b, joints: np.ndarray | None = None) -> float:
    """Mean over frames and joints (all, or the selection) of the geodesic angle in degrees."""
    return float(rotation_errors_deg(rot_a, rot_b, joints).mean())


def translation_errors_cm(trans_a, trans_b) -> np.ndarray:
    """Per-frame Euclidean distance in cm between translations [T,3] -> [T]."""
    return np.linalg.norm(np.asarray(trans_a, np.float64) - np.asarray(trans_b, np.float64), axis=-1) * 100


def translation_error_cm(trans_a, trans_b) -> float:
    """Mean Euclidean distance in cm between translations [T,3]."""
    return float(translation_errors_cm(trans_a, trans_b).mean())
