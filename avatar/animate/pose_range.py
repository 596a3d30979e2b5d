"""How far a motion bends the avatar's joints beyond the poses it was trained on."""

import numpy as np


def joint_angles(rotations: np.ndarray) -> np.ndarray:
    """Rotation angle of every joint from its rest orientation, degrees: [T,J,3] -> [T,J] in [0, 180]."""
    angle = np.degrees(np.linalg.norm(np.asarray(rotations, np.float64), axis=-1))
    return 180.0 - np.abs(180.0 - np.mod(angle, 360.0))


def out_of_range_frames(rotations: np.ndarray, train_rotations: np.ndarray, joint_names, margin_deg: float = 15.0,
                        skip=(0,)) -> dict[int, list[str]]:
    """Frames whose joints bend further than in training: frame -> names of the joints beyond
    max training angle + margin_deg. rotations [T,J,3], train_rotations [T',J,3]; joints in `skip`
    (the root: its global orientation is free) are not compared."""
    limit = joint_angles(train_rotations).max(0) + margin_deg  # [J]
    beyond = joint_angles(rotations) > limit[None]  # [T,J]
    beyond[:, list(skip)] = False
    return {int(t): [joint_names[j] for j in np.flatnonzero(beyond[t])] for t in np.flatnonzero(beyond.any(1))}
