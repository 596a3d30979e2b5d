"""The skeleton and skin weights of a template (rig.zarr).

rig.zarr layout (a zarr v3 group written by avatar.io.store):
    arrays  parents int64 [J] (-1 for the root), rest_joints float32 [J,3] (canonical metres),
            weights float32 [N,J] (rows sum to 1)
    attrs   joint_names list[str] [J], pose_layout (see POSE_LAYOUT), plus any provenance the caller adds.
"""

import dataclasses
import os
from pathlib import Path

import numpy as np

from avatar.io.store import StoreError, read_group, write_group

POSE_LAYOUT = {
    "rotations": "[T,J,3] axis-angle local, relative to rest, canonical axes",
    "translation": "[T,3] world metres",
}

# Skin-weight rows must sum to 1 within this tolerance (float32 storage).
_WEIGHT_SUM_TOL = 1e-4


class RigError(ValueError):
    """A rig (in memory or on disk) is malformed."""


@dataclasses.dataclass
class Rig:
    joint_names: list[str]  # [J]
    parents: np.ndarray  # int64 [J], -1 for the root, parent index < own index
    rest_joints: np.ndarray  # float32 [J,3]
    weights: np.ndarray  # float32 [N,J], non-negative, rows sum to 1

    def __post_init__(self):
        self.joint_names = [str(n) for n in self.joint_names]
        self.parents = np.asarray(self.parents)
        self.rest_joints = np.asarray(self.rest_joints)
        self.weights = np.asarray(self.weights)
        self.validate()

    @property
    def num_joints(self) -> int:
        return len(self.joint_names)

    def validate(self, where: str = "rig") -> None:
        """Raise RigError naming the array and the problem."""
        J = len(self.joint_names)
        if len(set(self.joint_names)) != J:
            dup = sorted({n for n in self.joint_names if self.joint_names.count(n) > 1})
            raise RigError(f"{where}: joint_names has duplicates {dup}")
        p = self.parents
        if p.shape != (J,) or p.dtype.kind not in "iu":
            raise RigError(
                f"{where}: parents must be integer [{J}] (one per joint name), got {p.dtype} {list(p.shape)}"
            )
        if J == 0:
            raise RigError(f"{where}: rig has no joints")
        if p[0] != -1:
            raise RigError(f"{where}: parents[0] must be -1 (the root comes first), got {int(p[0])}")
        bad = np.nonzero((p[1:] < 0) | (p[1:] >= np.arange(1, J)))[0]
        if bad.size:
            j = int(bad[0]) + 1
            raise RigError(
                f"{where}: parents must be topologically ordered with a single root (0 <= parents[j] < j for j > 0); "
                f"parents[{j}] = {int(p[j])} ({self.joint_names[j]})"
            )
        if self.rest_joints.shape != (J, 3) or self.rest_joints.dtype.kind != "f":
            raise RigError(
                f"{where}: rest_joints must be float [{J},3], "
                f"got {self.rest_joints.dtype} {list(self.rest_joints.shape)}"
            )
        if not np.isfinite(self.rest_joints).all():
            raise RigError(f"{where}: rest_joints has non-finite values")
        w = self.weights
        if w.ndim != 2 or w.shape[1] != J or w.dtype.kind != "f":
            raise RigError(f"{where}: weights must be float [N,{J}], got {w.dtype} {list(w.shape)}")
        if not np.isfinite(w).all():
            raise RigError(f"{where}: weights has non-finite values")
        if (w < 0).any():
            i = int(np.nonzero((w < 0).any(1))[0][0])
            raise RigError(f"{where}: weights are negative (first at vertex {i}: min {float(w[i].min())})")
        err = np.abs(w.sum(1, dtype=np.float64) - 1)
        if w.shape[0] and err.max() > _WEIGHT_SUM_TOL:
            i = int(err.argmax())
            total = float(w[i].sum(dtype=np.float64))
            raise RigError(f"{where}: weights rows must sum to 1; vertex {i} sums to {total}")


def write_rig(path: str | os.PathLike, rig: Rig, attrs: dict | None = None) -> Path:
    """Write `rig` as a zarr group at `path` atomically. `attrs` adds provenance (anny version, phenotype, ...)."""
    rig.validate()
    extra = dict(attrs or {})
    clash = {"joint_names", "pose_layout"} & set(extra)
    if clash:
        raise RigError(f"write_rig: attrs may not override {sorted(clash)}")
    return write_group(
        path,
        {
            "parents": rig.parents.astype(np.int64),
            "rest_joints": rig.rest_joints.astype(np.float32),
            "weights": rig.weights.astype(np.float32),
        },
        {"joint_names": list(rig.joint_names), "pose_layout": POSE_LAYOUT, **extra},
    )


def read_rig_attrs(path: str | os.PathLike) -> dict:
    """The rig.zarr attrs (joint_names, pose_layout and provenance)."""
    return read_group(path)[1]


def read_rig(path: str | os.PathLike) -> Rig:
    """Load and validate a rig.zarr. Raises StoreError/RigError naming the file and what is wrong."""
    path = Path(path)
    arrays, attrs = read_group(path)
    missing = [k for k in ("parents", "rest_joints", "weights") if k not in arrays]
    if missing:
        raise StoreError(f"{path}: rig is missing arrays {missing} (has {sorted(arrays)})")
    names = attrs.get("joint_names")
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise StoreError(f"{path}: attrs['joint_names'] must be a list of strings, got {type(names).__name__}")
    layout = attrs.get("pose_layout")
    if layout != POSE_LAYOUT:
        raise StoreError(f"{path}: attrs['pose_layout'] is {layout!r}, expected {POSE_LAYOUT!r}")
    rig = Rig.__new__(Rig)  # validate with the file's name in the messages
    rig.joint_names = names
    rig.parents = np.asarray(arrays["parents"])
    rig.rest_joints = np.asarray(arrays["rest_joints"])
    rig.weights = np.asarray(arrays["weights"])
    rig.validate(where=str(path))
    return rig


def check_pose_joints(n_joints: int, joint_names: list[str] | None, rig: Rig, where: str, rig_where: str) -> None:
    """Poses with `n_joints` joints (and, when given, `joint_names` in their order) against the rig.

    Raises RigError naming both sides: a different count, names the rig does not have, or the same
    names in another order (poses must follow the rig's joint order, docs/data-format.md)."""
    if n_joints != rig.num_joints:
        raise RigError(f"{where}: poses have {n_joints} joints but the template rig {rig_where} has {rig.num_joints}")
    if joint_names is None:
        return
    names = [str(n) for n in joint_names]
    unknown = [n for n in names if n not in rig.joint_names]
    if unknown:
        raise RigError(f"{where}: joint_names {unknown[:10]} ({len(unknown)} names) are not joints of the "
                       f"template rig {rig_where}")
    moved = [i for i, (a, b) in enumerate(zip(names, rig.joint_names)) if a != b]
    if moved:
        i = moved[0]
        raise RigError(f"{where}: joint_names are not in the order of the template rig {rig_where}: "
                       f"{len(moved)} of {n_joints} positions differ, the first at {i} ({names[i]!r} where the "
                       f"rig has {rig.joint_names[i]!r}); reorder the poses' joints to the rig's order")
