"""The avatar a user drives: a canonical mesh, its rig, and a posed-mesh function.

Exports and animation only need `Avatar.posed(rotations, translation)`; each kind of avatar supplies it.
"lbs" (template_lbs, canonical_lbs) poses the canonical mesh by linear blend skinning. A variant with a
pose-dependent deformation (njf_fine, issue 9) adds its kind to AVATAR_KINDS with a loader that returns
the same Avatar, its `posed` applying the deformation before skinning.
"""

from collections.abc import Callable
from dataclasses import dataclass
from functools import partial

import numpy as np

from avatar.body.rig import Rig, read_rig
from avatar.eval.stage import pose_mesh
from avatar.io.ply import read_ply, read_ply_data


@dataclass
class Avatar:
    verts: np.ndarray  # float32 [N,3] canonical rest-pose mesh (what a glTF skin binds)
    faces: np.ndarray  # int64 [F,3]
    rig: Rig  # weights [N,J]
    posed: Callable[[np.ndarray, np.ndarray], np.ndarray]  # rotations [T,J,3], translation [T,3] -> [T,N,3]
    colors: np.ndarray | None = None  # float32 [N,3] in [0,1], when the mesh file has vertex colours
    kind: str = "lbs"


def ply_colors(path) -> np.ndarray | None:
    """Vertex colours float32 [N,3] in [0,1] of a PLY, or None when it has none."""
    vertex, _ = read_ply_data(path)
    if not {"red", "green", "blue"} <= set(vertex):
        return None
    return np.stack([vertex["red"], vertex["green"], vertex["blue"]], 1).astype(np.float32) / 255.0


def load_lbs_avatar(mesh, rig) -> Avatar:
    """A canonical mesh (PLY, colours kept when present) posed by LBS with a rig.zarr."""
    verts, faces = read_ply(mesh)
    r = read_rig(rig)
    if len(r.weights) != len(verts):
        raise ValueError(f"{rig}: weights cover {len(r.weights)} vertices but {mesh} has {len(verts)}")
    return Avatar(verts, faces, r, partial(pose_mesh, verts, r), ply_colors(mesh), "lbs")


AVATAR_KINDS = {"lbs": load_lbs_avatar}


def load_avatar(kind: str, **paths) -> Avatar:
    """The avatar of kind `kind` from its files (for "lbs": mesh=..., rig=...)."""
    if kind not in AVATAR_KINDS:
        raise ValueError(f"avatar kind {kind!r} is not one of {sorted(AVATAR_KINDS)}")
    return AVATAR_KINDS[kind](**paths)
