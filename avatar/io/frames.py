"""The subject schema `frames.zarr`: images, cameras, initial poses, split, provenance, optional gt/.

Layout (schema_version 2, see docs/data-format.md):
  images uint8 [T,H,W,3], K float32 [T,3,3], world_to_cam float32 [T,4,4],
  rotations float32 [T,J,3], translation float32 [T,3]; optional masks uint8 [T,H,W] (shipped with a dataset);
  gt/ the posed meshes, one per frame, ragged (their counts may change per frame):
        mesh_verts float32 [V,3], mesh_vert_offsets int64 [T+1] (frame t: rows off[t]:off[t+1]),
        mesh_faces int64 [G,3] (face sets one after another, indices local to a frame),
        mesh_face_offsets int64 [S+1], mesh_face_set int64 [T] (frame t's face set; fixed topology: S = 1);
      optional: canonical_verts [N,3] + canonical_faces [F,3], masks uint8 [T,H,W], normals [T,H,W,3],
        flow [T,H,W,2], rotations [T,J,3], translation [T,3];
  attrs: schema_version, kind="frames", T, H, W, J, has_gt, split, provenance.
Schema-1 stores (fixed-topology gt/verts [T,N,3] + gt/faces [F,3]) are still read, as one shared face set.
Consumers take frame t's mesh with GroundTruth.mesh(t) -> (verts [N_t,3], faces [F_t,3]).
Validation runs on write and on read; every error names the file, the array and the problem.
read_frames keeps a schema-2 store's gt/mesh_verts and gt/mesh_faces on disk (store.LazyRows, chunked
about one frame's mesh each) and mesh(t) reads only frame t's rows, so a subject of dense scans is never
loaded whole: the offsets, counts and face sets are checked on read, each frame's values (finite
vertices, face indices inside the frame) when that frame is read.
"""

import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from avatar.io import store

SCHEMA_VERSION = 2
READABLE_VERSIONS = (1, 2)  # schema 1: fixed-topology gt/verts [T,N,3], read as one face set
KIND = "frames"

FRAME_ARRAYS = ("images", "K", "world_to_cam", "rotations", "translation")
GT_MESH_ARRAYS = ("mesh_verts", "mesh_vert_offsets", "mesh_faces", "mesh_face_offsets", "mesh_face_set")
GT_OPTIONAL = ("canonical_verts", "canonical_faces", "masks", "normals", "flow", "rotations", "translation")
GT_ARRAYS = GT_MESH_ARRAYS + GT_OPTIONAL

# Tolerances for float32 data.
_ORTHO_TOL = 1e-4  # |R^T R - I| for world_to_cam rotations
_UNIT_TOL = 1e-3  # | |n| - 1 | for normals on foreground
_MAX_LISTED = 10  # frame indices quoted in an error message


class SubjectError(store.StoreError):
    """A subject (frames.zarr, a dataset folder, a video) is missing or invalid."""


@dataclass
class GroundTruth:
    """Ground truth of a synthetic or captured subject: posed meshes per frame, the rest optional.

    The meshes are stored ragged, so their vertex and face counts may change from frame to frame
    (scanned sequences such as SynWild): frame t's vertices are
    mesh_verts[mesh_vert_offsets[t]:mesh_vert_offsets[t+1]] and its faces are face set s = mesh_face_set[t],
    mesh_faces[mesh_face_offsets[s]:mesh_face_offsets[s+1]], with indices local to the frame's vertices.
    A fixed topology (the synthetic subject) is one face set shared by every frame. Build with
    `from_meshes` (one face set per frame) or `from_sequence` (shared faces); read with `mesh(t)`.
    Every other field may be None (a dataset without it); consumers check.
    """

    # mesh_verts and mesh_faces are numpy, or store.LazyRows read per frame (read_frames)
    mesh_verts: np.ndarray  # float32 [V,3] posed world-space vertices of every frame, frame after frame
    mesh_vert_offsets: np.ndarray  # int64 [T+1] frame t's vertex range; [0] = 0, [T] = V
    mesh_faces: np.ndarray  # int64 [G,3] the face sets one after another, indices local to a frame
    mesh_face_offsets: np.ndarray  # int64 [S+1] face set s's row range; [0] = 0, [S] = G
    mesh_face_set: np.ndarray  # int64 [T] face set of frame t, in [0,S)
    canonical_verts: np.ndarray | None = None  # float32 [N,3] clothed rest-pose mesh
    canonical_faces: np.ndarray | None = None  # int64 [F,3] its faces (given with canonical_verts)
    masks: np.ndarray | None = None  # uint8 [T,H,W] 0/255
    normals: np.ndarray | None = None  # float32 [T,H,W,3] camera frame, unit, 0 on background
    flow: np.ndarray | None = None  # float32 [T,H,W,2] flow[t]: t-1 -> t on frame t-1's grid; flow[0] = 0
    rotations: np.ndarray | None = None  # float32 [T,J,3] true axis-angle local rotations
    translation: np.ndarray | None = None  # float32 [T,3] true root translation

    @classmethod
    def from_meshes(cls, verts: list, faces: list, **optional) -> "GroundTruth":
        """One mesh per frame, verts[t] [N_t,3] and faces[t] [F_t,3] (counts may differ); `optional`: the other fields."""
        if len(verts) != len(faces):
            raise SubjectError(f"GroundTruth.from_meshes: {len(verts)} vertex arrays but {len(faces)} face arrays")
        return cls(
            mesh_verts=np.concatenate([np.asarray(v).reshape(-1, 3) for v in verts]) if verts else np.zeros((0, 3)),
            mesh_vert_offsets=_offsets([len(v) for v in verts]),
            mesh_faces=np.concatenate([np.asarray(f).reshape(-1, 3) for f in faces]) if faces else np.zeros((0, 3)),
            mesh_face_offsets=_offsets([len(f) for f in faces]),
            mesh_face_set=np.arange(len(faces), dtype=np.int64),
            **optional,
        )

    @classmethod
    def from_sequence(cls, verts: np.ndarray, faces: np.ndarray, **optional) -> "GroundTruth":
        """A fixed-topology sequence: verts [T,N,3] sharing faces [F,3]; `optional`: the other fields."""
        verts = np.asarray(verts)
        if verts.ndim != 3 or verts.shape[2] != 3:
            raise SubjectError(f"GroundTruth.from_sequence: verts has shape {list(verts.shape)}, expected [T,N,3]")
        T, N = verts.shape[:2]
        return cls(
            mesh_verts=verts.reshape(T * N, 3),
            mesh_vert_offsets=np.arange(T + 1, dtype=np.int64) * N,
            mesh_faces=np.asarray(faces),
            mesh_face_offsets=np.array([0, len(faces)], np.int64),
            mesh_face_set=np.zeros(T, np.int64),
            **optional,
        )

    @property
    def T(self) -> int:
        return int(len(self.mesh_vert_offsets) - 1)

    def vertex_counts(self) -> np.ndarray:
        """int64 [T] vertices per frame."""
        return np.diff(self.mesh_vert_offsets)

    def mesh(self, t: int) -> tuple[np.ndarray, np.ndarray]:
        """Frame t's posed mesh: verts [N_t,3] float32 and faces [F_t,3] int64 (views of numpy arrays;
        read from the store, and checked, when the arrays are store.LazyRows)."""
        if not 0 <= t < self.T:
            raise IndexError(f"gt: frame {t} out of range [0,{self.T})")
        s = int(self.mesh_face_set[t])
        v = self.mesh_verts[self.mesh_vert_offsets[t] : self.mesh_vert_offsets[t + 1]]
        f = self.mesh_faces[self.mesh_face_offsets[s] : self.mesh_face_offsets[s + 1]]
        lazy = [a for a in (self.mesh_verts, self.mesh_faces) if isinstance(a, store.LazyRows)]
        if lazy:
            _check_frame_mesh(lazy[0].path.name, t, v, f)
        return v, f

    def meshes(self, frames) -> "FrameMeshes":
        """The meshes of `frames` [n] as a sequence read one frame at a time (item i: mesh(frames[i]))."""
        return FrameMeshes(self, frames)

    def sequence(self) -> tuple[np.ndarray, np.ndarray]:
        """The fixed-topology view: verts [T,N,3] and the shared faces [F,3]; SubjectError when the topology varies."""
        if len(np.unique(self.mesh_face_set)) != 1:
            raise SubjectError("gt: the meshes' faces change from frame to frame (no fixed-topology sequence)")
        counts = self.vertex_counts()
        if (counts != counts[0]).any():
            raise SubjectError(f"gt: vertex counts change from frame to frame ({counts.min()}..{counts.max()})")
        return np.asarray(self.mesh_verts).reshape(self.T, int(counts[0]), 3), self.mesh(0)[1]


class FrameMeshes(Sequence):
    """Frames of a GroundTruth as a sequence of (verts [N_t,3], faces [F_t,3]); each read when indexed."""

    def __init__(self, gt: GroundTruth, frames):
        self.gt, self.frames = gt, [int(t) for t in frames]

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        return self.gt.mesh(self.frames[i])


def _check_frame_mesh(where: str, t: int, verts: np.ndarray, faces: np.ndarray) -> None:
    """One frame's stored mesh, as read: finite vertices, face indices inside its vertices."""
    bad = int((~np.isfinite(verts).all(1)).sum())
    if bad:
        raise SubjectError(f"{where}: gt/mesh_verts has {bad} vertices with NaN or infinite values at frame {t}")
    if faces.min() < 0 or faces.max() >= len(verts):
        raise SubjectError(f"{where}: gt/mesh_faces has vertex indices outside the frame's vertices at frame {t}: "
                           f"indices {faces.min()}..{faces.max()} for {len(verts)} vertices")


def _offsets(counts) -> np.ndarray:
    """Ragged offsets int64 [n+1] of `counts` [n]."""
    return np.concatenate([[0], np.cumsum(np.asarray(counts, np.int64))]).astype(np.int64)


@dataclass
class Frames:
    """One subject's frames with cameras and initial poses."""

    images: np.ndarray  # uint8 [T,H,W,3] RGB
    K: np.ndarray  # float32 [T,3,3] OpenCV intrinsics
    world_to_cam: np.ndarray  # float32 [T,4,4] OpenCV extrinsics
    rotations: np.ndarray  # float32 [T,J,3] axis-angle local joint rotations, relative to rest
    translation: np.ndarray  # float32 [T,3] root translation in world
    split: dict = field(default_factory=dict)  # {"train": list[int], "test": list[int]}
    provenance: dict = field(default_factory=dict)
    gt: GroundTruth | None = None
    masks: np.ndarray | None = None  # uint8 [T,H,W] 0..255 masks shipped with the dataset (inputs, not ground truth)

    @property
    def T(self) -> int:
        return int(self.images.shape[0])

    @property
    def H(self) -> int:
        return int(self.images.shape[1])

    @property
    def W(self) -> int:
        return int(self.images.shape[2])

    @property
    def J(self) -> int:
        return int(self.rotations.shape[1])


def default_split(T: int, train_fraction: float = 0.8) -> dict:
    """First `train_fraction` of frames train, the rest test (MonoPerfCap / Vid2Avatar-Pro)."""
    if T < 1:
        raise SubjectError(f"default_split: need at least one frame, got T={T}")
    if not 0.0 < train_fraction <= 1.0:
        raise SubjectError(f"default_split: train_fraction must be in (0, 1], got {train_fraction}")
    n_train = min(T, max(1, int(round(T * train_fraction))))
    return {"train": list(range(n_train)), "test": list(range(n_train, T))}


# --- validation helpers ---------------------------------------------------------------------


def frame_list(mask_t: np.ndarray) -> str:
    """The frames set in bool [T], with their count: "[2, 5] (2 frames)", "[0, ..., 9] ... (30 frames)"."""
    idx = np.flatnonzero(mask_t).tolist()
    more = " ..." if len(idx) > _MAX_LISTED else ""
    return f"{idx[:_MAX_LISTED]}{more} ({len(idx)} frame{'s' if len(idx) != 1 else ''})"


def check_finite(where: str, name: str, arr: np.ndarray, per_frame: bool = True) -> list[str]:
    """Messages for NaN/inf values, quoting the frames (axis 0) that hold them."""
    bad = ~np.isfinite(arr)
    if not bad.any():
        return []
    parts = []
    for label, sel in (("NaN", np.isnan(arr)), ("infinite", np.isinf(arr))):
        n = int(sel.sum())
        if n:
            loc = f" at frames {frame_list(sel.reshape(len(arr), -1).any(1))}" if per_frame and arr.ndim else ""
            parts.append(f"{where}: {name} has {n} {label} values{loc}")
    return parts


def _check_dtype(where: str, name: str, arr, kind: str, errors: list, cast: bool) -> np.ndarray | None:
    """kind "f": any float accepted on write (stored float32); "u8"/"i64": exact integer kinds.
    A store.LazyRows stays on disk on read (its dtype checked) and is read whole on write."""
    if isinstance(arr, store.LazyRows):
        want = np.dtype({"f": np.float32, "u8": np.uint8, "i64": np.int64}[kind])
        if cast:
            arr = np.asarray(arr)
        elif arr.dtype == want:
            return arr
        else:
            errors.append(f"{where}: {name} has dtype {arr.dtype}, expected {want}")
            return None
    if not isinstance(arr, np.ndarray):
        errors.append(f"{where}: {name} must be a numpy array, got {type(arr).__name__}")
        return None
    if kind == "f":
        if arr.dtype == np.float32 or (cast and arr.dtype.kind == "f"):
            return arr.astype(np.float32, copy=False)
        errors.append(f"{where}: {name} has dtype {arr.dtype}, expected float32")
        return None
    if kind == "u8":
        if arr.dtype == np.uint8:
            return arr
        errors.append(f"{where}: {name} has dtype {arr.dtype}, expected uint8")
        return None
    if kind == "i64":
        if arr.dtype == np.int64 or (cast and arr.dtype.kind in "iu"):
            return arr.astype(np.int64, copy=False)
        errors.append(f"{where}: {name} has dtype {arr.dtype}, expected int64")
        return None
    raise AssertionError(kind)


def _check_shape(where: str, name: str, arr: np.ndarray, expect: tuple, errors: list) -> bool:
    """expect: ints for fixed sizes, None for free sizes. Returns True when the shape fits."""
    ok = arr.ndim == len(expect) and all(e is None or s == e for s, e in zip(arr.shape, expect))
    if not ok:
        want = "[" + ",".join("*" if e is None else str(e) for e in expect) + "]"
        errors.append(f"{where}: {name} has shape {list(arr.shape)}, expected {want}")
    return ok


def _check_frame_count(where: str, name: str, arr: np.ndarray, T: int, ref: str, errors: list) -> bool:
    if arr.shape[0] != T:
        errors.append(f"{where}: {name} has {arr.shape[0]} frames but {ref} has {T}")
        return False
    return True


def check_intrinsics(where: str, name: str, K: np.ndarray) -> list[str]:
    """K [T,3,3]: finite, positive focal lengths, zero lower triangle, K[2,2] = 1."""
    errors = check_finite(where, name, K)
    if errors:
        return errors
    focal_bad = (K[:, 0, 0] <= 0) | (K[:, 1, 1] <= 0)
    if focal_bad.any():
        errors.append(f"{where}: {name} has non-positive focal length at frames {frame_list(focal_bad)}")
    lower = np.stack([K[:, 1, 0], K[:, 2, 0], K[:, 2, 1], K[:, 2, 2] - 1.0], axis=1)
    form_bad = np.abs(lower).max(1) > 1e-6
    if form_bad.any():
        errors.append(
            f"{where}: {name} is not of the form [[fx,s,cx],[0,fy,cy],[0,0,1]] at frames {frame_list(form_bad)}"
        )
    return errors


def check_extrinsics(where: str, name: str, M: np.ndarray) -> list[str]:
    """world_to_cam [T,4,4]: finite, last row [0,0,0,1], rotation orthonormal with det +1."""
    errors = check_finite(where, name, M)
    if errors:
        return errors
    row_bad = np.abs(M[:, 3, :] - np.array([0, 0, 0, 1], M.dtype)).max(1) > 1e-6
    if row_bad.any():
        errors.append(f"{where}: {name} last row is not [0,0,0,1] at frames {frame_list(row_bad)}")
    R = M[:, :3, :3].astype(np.float64)
    gram = np.einsum("tji,tjk->tik", R, R) - np.eye(3)
    rot_bad = (np.abs(gram).max((1, 2)) > _ORTHO_TOL) | (np.linalg.det(R) < 0)
    if rot_bad.any():
        errors.append(
            f"{where}: {name} rotation is not orthonormal with det +1 at frames {frame_list(rot_bad)}"
        )
    return errors


def check_split(where: str, split, T: int) -> list[str]:
    """split: dict with lists "train" and "test" (others allowed) of in-range, disjoint frame indices."""
    if not isinstance(split, dict):
        return [f"{where}: split must be a dict, got {type(split).__name__}"]
    errors = [f"{where}: split has no {k!r} list" for k in ("train", "test") if k not in split]
    parsed: dict[str, np.ndarray] = {}
    for key, idx in split.items():
        try:
            arr = np.asarray(idx)
        except ValueError:
            arr = np.zeros((0, 0))
        if arr.ndim != 1 or (arr.size and arr.dtype.kind not in "iu"):
            errors.append(f"{where}: split[{key!r}] must be a list of frame indices")
            continue
        out = arr[(arr < 0) | (arr >= T)]
        if out.size:
            errors.append(f"{where}: split[{key!r}] has indices out of range [0,{T}): {out[:_MAX_LISTED].tolist()}")
        uniq, counts = np.unique(arr, return_counts=True)
        if (counts > 1).any():
            errors.append(f"{where}: split[{key!r}] repeats indices {uniq[counts > 1][:_MAX_LISTED].tolist()}")
        parsed[key] = uniq
    keys = list(parsed)
    for i, a in enumerate(keys):
        for b in keys[i + 1 :]:
            shared = np.intersect1d(parsed[a], parsed[b])
            if shared.size:
                errors.append(f"{where}: split[{a!r}] and split[{b!r}] share frames {shared[:_MAX_LISTED].tolist()}")
    if isinstance(split.get("train"), (list, tuple, np.ndarray)) and len(split["train"]) == 0:
        errors.append(f"{where}: split['train'] is empty")
    return errors


def _split_as_lists(split: dict) -> dict:
    return {str(k): [int(i) for i in np.asarray(v).reshape(-1)] for k, v in split.items()}


def _check_offsets(where: str, name: str, off: np.ndarray, n: int, total: int, total_name: str, errors: list) -> bool:
    """Ragged offsets [n+1]: start 0, end `total`, non-decreasing. Returns True when they fit."""
    if off.shape != (n + 1,):
        errors.append(f"{where}: gt/{name} has shape {list(off.shape)}, expected [{n + 1}]")
        return False
    if off[0] != 0 or off[-1] != total or (np.diff(off) < 0).any():
        errors.append(f"{where}: gt/{name} must rise from 0 to {total} (the rows of gt/{total_name}), "
                      f"got {off[0]}..{off[-1]}")
        return False
    return True


def _check_meshes(where: str, v: dict, T: int, errors: list) -> None:
    """The ragged posed meshes: one per image frame, finite, non-empty, face indices inside their frame."""
    verts, faces = v["mesh_verts"], v["mesh_faces"]
    ok = _check_shape(where, "gt/mesh_verts", verts, (None, 3), errors)
    ok &= _check_shape(where, "gt/mesh_faces", faces, (None, 3), errors)
    for name in ("mesh_vert_offsets", "mesh_face_offsets", "mesh_face_set"):
        ok &= _check_shape(where, f"gt/{name}", v[name], (None,), errors)
    if not ok:
        return
    if len(v["mesh_face_set"]) != T or len(v["mesh_vert_offsets"]) != T + 1:
        errors.append(f"{where}: gt/ holds {len(v['mesh_vert_offsets']) - 1} meshes (gt/mesh_vert_offsets) and "
                      f"{len(v['mesh_face_set'])} face-set entries (gt/mesh_face_set) but images has {T} frames")
        return
    S = len(v["mesh_face_offsets"]) - 1
    if not (_check_offsets(where, "mesh_vert_offsets", v["mesh_vert_offsets"], T, len(verts), "mesh_verts", errors)
            & _check_offsets(where, "mesh_face_offsets", v["mesh_face_offsets"], S, len(faces), "mesh_faces", errors)):
        return
    face_set = v["mesh_face_set"]
    if S < 1 or face_set.min() < 0 or face_set.max() >= S:
        errors.append(f"{where}: gt/mesh_face_set has face sets outside [0,{S})")
        return
    n_verts = np.diff(v["mesh_vert_offsets"])  # [T]
    n_faces = np.diff(v["mesh_face_offsets"])[face_set]  # [T]
    if (n_verts == 0).any() or (n_faces == 0).any():
        errors.append(f"{where}: gt/ has no mesh (no vertices or no faces) at frames "
                      f"{frame_list((n_verts == 0) | (n_faces == 0))}")
        return
    if isinstance(verts, store.LazyRows) or isinstance(faces, store.LazyRows):
        return  # values on disk: GroundTruth.mesh checks each frame as it reads it
    bad_v = ~np.isfinite(verts).all(1)  # [V]
    if bad_v.any():
        frame_of = np.repeat(np.arange(T), n_verts)  # [V]
        errors.append(f"{where}: gt/mesh_verts has {int(bad_v.sum())} vertices with NaN or infinite values at "
                      f"frames {frame_list(np.bincount(frame_of[bad_v], minlength=T) > 0)}")
    starts = v["mesh_face_offsets"][:-1]
    used = np.diff(v["mesh_face_offsets"]) > 0
    lo, hi = np.full(S, -1, np.int64), np.zeros(S, np.int64)
    lo[used] = np.minimum.reduceat(faces.min(1), starts[used])  # [S] smallest index per face set
    hi[used] = np.maximum.reduceat(faces.max(1), starts[used])  # [S] largest
    bad_f = (lo[face_set] < 0) | (hi[face_set] >= n_verts)
    if bad_f.any():
        t = int(np.flatnonzero(bad_f)[0])
        errors.append(f"{where}: gt/mesh_faces has vertex indices outside the frame's vertices at frames "
                      f"{frame_list(bad_f)}; frame {t} has indices {lo[face_set[t]]}..{hi[face_set[t]]} "
                      f"for {n_verts[t]} vertices")


def validate_ground_truth(where: str, gt: GroundTruth, T: int, H: int, W: int, J: int | None, cast: bool = True):
    """Validate (and on write cast) a GroundTruth; returns (gt, errors). Absent optional fields are not checked."""
    errors: list[str] = []
    if not isinstance(gt, GroundTruth):
        return gt, [f"{where}: gt must be a GroundTruth, got {type(gt).__name__}"]
    kinds = {"mesh_vert_offsets": "i64", "mesh_faces": "i64", "mesh_face_offsets": "i64", "mesh_face_set": "i64",
             "canonical_faces": "i64", "masks": "u8"}
    v = {}
    for name in GT_ARRAYS:
        arr = getattr(gt, name)
        if arr is None and name in GT_OPTIONAL:
            v[name] = None
        elif arr is None:
            errors.append(f"{where}: gt/{name} is missing (the posed meshes are required)")
        else:
            v[name] = _check_dtype(where, f"gt/{name}", arr, kinds.get(name, "f"), errors, cast)
    if errors:
        return gt, errors
    _check_meshes(where, v, T, errors)
    if (v["canonical_verts"] is None) != (v["canonical_faces"] is None):
        errors.append(f"{where}: gt/canonical_verts and gt/canonical_faces come together (one is missing)")
    elif v["canonical_verts"] is not None:
        cv, cf = v["canonical_verts"], v["canonical_faces"]
        if _check_shape(where, "gt/canonical_verts", cv, (None, 3), errors):
            errors += check_finite(where, "gt/canonical_verts", cv, per_frame=False)
        if _check_shape(where, "gt/canonical_faces", cf, (None, 3), errors) and cf.size:
            if cf.min() < 0 or cf.max() >= len(cv):
                errors.append(f"{where}: gt/canonical_faces has vertex indices outside [0,{len(cv)})")
    shapes = {"masks": (None, H, W), "normals": (None, H, W, 3), "flow": (None, H, W, 2), "rotations": (None, J, 3),
              "translation": (None, 3)}
    shape_ok = {}
    for n, s in shapes.items():
        shape_ok[n] = (v[n] is not None and _check_shape(where, f"gt/{n}", v[n], s, errors)
                       and _check_frame_count(where, f"gt/{n}", v[n], T, "images", errors))
        if shape_ok[n] and n != "masks":
            errors += check_finite(where, f"gt/{n}", v[n])
    if shape_ok["normals"] and not errors:
        norm = np.linalg.norm(v["normals"], axis=-1)  # [T,H,W]
        zero_or_unit = (norm <= _UNIT_TOL) | (np.abs(norm - 1) <= _UNIT_TOL)
        bad = ~zero_or_unit
        if shape_ok["masks"]:
            bad |= (v["masks"] >= 128) & (np.abs(norm - 1) > _UNIT_TOL)
        if bad.any():
            errors.append(
                f"{where}: gt/normals are not unit on foreground (or 0/unit on background) at "
                f"{int(bad.sum())} pixels in frames {frame_list(bad.reshape(T, -1).any(1))}"
            )
    if shape_ok["flow"] and T and np.abs(v["flow"][0]).max(initial=0) > 0:
        errors.append(f"{where}: gt/flow[0] must be 0 (flow[t] is from frame t-1 to t)")
    return GroundTruth(**v), errors


def validate_frames(frames: Frames, where: str = "frames", cast: bool = True) -> Frames:
    """Check every schema rule; raise one SubjectError listing all problems.

    cast=True (write side) stores any float array as float32 and integer faces as int64;
    cast=False (read side) requires the stored dtypes exactly. Returns the (cast) Frames.
    """
    if not isinstance(frames, Frames):
        raise SubjectError(f"{where}: expected a Frames, got {type(frames).__name__}")
    errors: list[str] = []
    kinds = {"images": "u8"}
    v = {n: _check_dtype(where, n, getattr(frames, n), kinds.get(n, "f"), errors, cast) for n in FRAME_ARRAYS}
    if errors:
        raise SubjectError("\n".join(errors))
    ok = _check_shape(where, "images", v["images"], (None, None, None, 3), errors)
    if ok and v["images"].shape[0] < 1:
        errors.append(f"{where}: images has no frames")
        ok = False
    if not ok:
        raise SubjectError("\n".join(errors))
    T, H, W = v["images"].shape[:3]
    shapes = {"K": (None, 3, 3), "world_to_cam": (None, 4, 4), "rotations": (None, None, 3), "translation": (None, 3)}
    shape_ok = {n: _check_shape(where, n, v[n], s, errors) for n, s in shapes.items()}
    for n in shapes:
        if shape_ok[n] and not _check_frame_count(where, n, v[n], T, "images", errors):
            shape_ok[n] = False
    if shape_ok["K"]:
        errors += check_intrinsics(where, "K", v["K"])
    if shape_ok["world_to_cam"]:
        errors += check_extrinsics(where, "world_to_cam", v["world_to_cam"])
    for n in ("rotations", "translation"):
        if shape_ok[n]:
            errors += check_finite(where, n, v[n])
    if shape_ok["rotations"] and v["rotations"].shape[1] < 1:
        errors.append(f"{where}: rotations has no joints")
    masks = frames.masks
    if masks is not None:
        masks = _check_dtype(where, "masks", masks, "u8", errors, cast)
        if masks is not None and _check_shape(where, "masks", masks, (None, H, W), errors):
            _check_frame_count(where, "masks", masks, T, "images", errors)
    errors += check_split(where, frames.split, T)
    if not isinstance(frames.provenance, dict):
        errors.append(f"{where}: provenance must be a dict, got {type(frames.provenance).__name__}")
    else:
        try:
            store.json_safe(frames.provenance, f"{where}: provenance")
        except store.StoreError as err:
            errors.append(str(err))
    gt = frames.gt
    if gt is not None:
        J = v["rotations"].shape[1] if shape_ok["rotations"] else None
        gt, gt_errors = validate_ground_truth(where, gt, T, H, W, J, cast)
        errors += gt_errors
    if errors:
        raise SubjectError("\n".join(errors))
    split = _split_as_lists(frames.split)
    return Frames(**v, split=split, provenance=dict(frames.provenance), gt=gt, masks=masks)


# --- write / read ---------------------------------------------------------------------------


def write_frames(path: str | os.PathLike, frames: Frames) -> Path:
    """Validate and write `frames.zarr` atomically. Returns the path."""
    path = Path(path)
    f = validate_frames(frames, where=path.name, cast=True)
    arrays: dict = {n: getattr(f, n) for n in FRAME_ARRAYS}
    chunks = {"images": (1, f.H, f.W, 3)}
    if f.masks is not None:
        arrays["masks"] = f.masks
        chunks["masks"] = (1, f.H, f.W)
    if f.gt is not None:
        arrays["gt"] = {n: getattr(f.gt, n) for n in GT_ARRAYS if getattr(f.gt, n) is not None}
        chunks.update({"gt/masks": (1, f.H, f.W), "gt/normals": (1, f.H, f.W, 3), "gt/flow": (1, f.H, f.W, 2)})
        # about one mesh per chunk, so reading one frame's rows touches at most two chunks
        chunks["gt/mesh_verts"] = (max(1, int(f.gt.vertex_counts().max())), 3)
        chunks["gt/mesh_faces"] = (max(1, int(np.diff(f.gt.mesh_face_offsets).max())), 3)
    attrs = {
        "schema_version": SCHEMA_VERSION,
        "kind": KIND,
        "T": f.T,
        "H": f.H,
        "W": f.W,
        "J": f.J,
        "has_gt": f.gt is not None,
        "has_masks": f.masks is not None,
        "split": f.split,
        "provenance": f.provenance,
    }
    return store.write_group(path, arrays, attrs, chunks)


def _open_checked(path: Path) -> store.LazyGroup:
    try:
        g = store.open_group(path)
    except store.MissingArtifactError as err:
        raise SubjectError(f"{path}: frames store does not exist") from err
    except store.StoreError as err:
        raise SubjectError(str(err)) from err
    attrs = g.attrs
    where = path.name
    if attrs.get("kind") != KIND:
        raise SubjectError(f"{where}: attrs kind is {attrs.get('kind')!r}, expected {KIND!r} (not a frames store)")
    if attrs.get("schema_version") not in READABLE_VERSIONS:
        raise SubjectError(
            f"{where}: schema_version is {attrs.get('schema_version')!r}, this code reads {list(READABLE_VERSIONS)}"
        )
    missing = [n for n in FRAME_ARRAYS if n not in g.array_names()]
    if missing:
        raise SubjectError(f"{where}: arrays {missing} are missing")
    return g


def _read_ground_truth(sub: store.LazyGroup, where: str, version: int) -> GroundTruth:
    """gt/ as stored; a schema-1 store's fixed-topology gt/verts [T,N,3] + gt/faces become one shared face set."""
    names = set(sub.array_names())
    optional = {n: sub.read(n) for n in GT_OPTIONAL if n in names}
    if version == 1:
        missing = [n for n in ("verts", "faces") if n not in names]
        if missing:
            raise SubjectError(f"{where}: gt arrays {missing} are missing")
        faces = sub.read("faces")
        if "canonical_verts" in optional:
            optional["canonical_faces"] = faces
        try:
            return GroundTruth.from_sequence(sub.read("verts"), faces, **optional)
        except SubjectError as err:
            raise SubjectError(f"{where}: {err}") from err
    missing = [n for n in GT_MESH_ARRAYS if n not in names]
    if missing:
        raise SubjectError(f"{where}: gt arrays {missing} are missing")
    lazy = ("mesh_verts", "mesh_faces")  # read per frame by GroundTruth.mesh
    return GroundTruth(**{n: sub.rows(n) if n in lazy else sub.read(n) for n in GT_MESH_ARRAYS}, **optional)


def read_frames(path: str | os.PathLike, gt: bool = True) -> Frames:
    """Load and validate `frames.zarr`. gt=False skips the gt/ subgroup (faster).

    gt/mesh_verts and gt/mesh_faces stay on disk (store.LazyRows): gt.mesh(t) reads frame t's mesh."""
    path = Path(path)
    g = _open_checked(path)
    attrs = g.attrs
    arrays = {n: g.read(n) for n in FRAME_ARRAYS}
    truth = None
    if gt and "gt" in g.group_names():
        truth = _read_ground_truth(g["gt"], path.name, attrs["schema_version"])
    masks = g.read("masks") if "masks" in g.array_names() else None
    frames = Frames(**arrays, split=attrs.get("split"), provenance=attrs.get("provenance"), gt=truth, masks=masks)
    return validate_frames(frames, where=path.name, cast=False)


class FramesReader:
    """Lazy view of `frames.zarr`: metadata and small arrays loaded, images read per frame.

    `reader.image(t)` -> uint8 [H,W,3]; `reader.images[a:b]` slices the zarr array lazily.
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self._group = _open_checked(self.path)
        attrs = self._group.attrs
        where = self.path.name
        self.images = self._group["images"]  # zarr array [T,H,W,3], lazy
        self.T, self.H, self.W = (int(s) for s in self.images.shape[:3])
        if self.images.dtype != np.uint8 or self.images.ndim != 4 or self.images.shape[3] != 3:
            raise SubjectError(
                f"{where}: images has shape {list(self.images.shape)} dtype {self.images.dtype}, "
                "expected uint8 [T,H,W,3]"
            )
        small = Frames(
            images=np.zeros((self.T, 1, 1, 3), np.uint8),  # stand-in: only the frame count is checked
            **{n: self._group.read(n) for n in FRAME_ARRAYS[1:]},
            split=attrs.get("split"),
            provenance=attrs.get("provenance"),
        )
        small = validate_frames(small, where=where, cast=False)
        self.K, self.world_to_cam = small.K, small.world_to_cam  # [T,3,3], [T,4,4]
        self.rotations, self.translation = small.rotations, small.translation  # [T,J,3], [T,3]
        self.J = small.J
        self.split, self.provenance = small.split, small.provenance
        self.has_gt = "gt" in self._group.group_names()
        self.has_masks = "masks" in self._group.array_names()
        self.attrs = attrs

    def __len__(self) -> int:
        return self.T

    def image(self, t: int) -> np.ndarray:
        """One frame, uint8 [H,W,3]."""
        if not -self.T <= t < self.T:
            raise IndexError(f"{self.path.name}: frame {t} out of range [0,{self.T})")
        return np.asarray(self.images[t])

    def dataset_masks(self) -> np.ndarray:
        """The dataset's own masks, uint8 [T,H,W] (frames written with Frames.masks)."""
        if not self.has_masks:
            raise SubjectError(f"{self.path.name}: holds no dataset masks (its reader shipped none)")
        masks = np.asarray(self._group["masks"])
        if masks.dtype != np.uint8 or masks.shape != (self.T, self.H, self.W):
            raise SubjectError(f"{self.path.name}: masks has shape {list(masks.shape)} dtype {masks.dtype}, "
                               f"expected uint8 [{self.T},{self.H},{self.W}]")
        return masks

    def gt_array(self, name: str):
        """Lazy zarr array of gt/<name> (e.g. "masks"), without validation."""
        if not self.has_gt:
            raise SubjectError(f"{self.path.name}: has no gt/ group")
        return self._group["gt"][name]


def open_frames(path: str | os.PathLike) -> FramesReader:
    """Open `frames.zarr` lazily (metadata validated, images not loaded)."""
    return FramesReader(path)
