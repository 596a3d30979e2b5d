"""Dataset reader registry: `read_subject(reader_name, folder, options) -> Frames`.

A reader is `fn(folder: Path | None, options: dict) -> Frames`, registered by name with
`@register_reader("name")`. The ingest rule only passes the configured name, so adding a reader
needs no workflow change. Higher layers register their own (avatar.synth registers "synthetic");
this module must not import them.

Built in: "video" (alias "folder"), a subject folder with a video or images plus cameras/poses npz.
The SMPL-family readers ("smpl_video", "vid2avatar", "instant_avatar", "dna_rendering") register from
avatar.datasets, which sits above avatar.body (they retarget SMPL poses to the template).
"""

import json
import os
import zipfile
from pathlib import Path
from typing import Callable

import numpy as np

from avatar.io.frames import (Frames, SubjectError, check_extrinsics, check_finite, check_intrinsics, default_split,
                              validate_frames)
from avatar.io.video import extract_frames, scale_intrinsics

READERS: dict[str, Callable] = {}


def register_reader(name: str, *aliases: str):
    """Decorator registering `fn(folder, options) -> Frames` under `name` (and aliases).

    Re-registering the same function (module reload) is allowed; a different one is an error.
    """

    def deco(fn: Callable) -> Callable:
        for key in (name, *aliases):
            old = READERS.get(key)
            if old is not None and (old.__module__, old.__qualname__) != (fn.__module__, fn.__qualname__):
                raise ValueError(f"reader {key!r} is already registered by {old.__module__}.{old.__qualname__}")
            READERS[key] = fn
        return fn

    return deco


def read_subject(reader_name: str, folder: str | os.PathLike | None, options: dict | None = None) -> Frames:
    """Run the named reader and validate what it returns."""
    if reader_name not in READERS:
        hint = " ('synthetic' is registered by importing avatar.synth)" if reader_name == "synthetic" else ""
        raise SubjectError(f"unknown dataset reader {reader_name!r}; registered: {sorted(READERS)}{hint}")
    frames = READERS[reader_name](Path(folder) if folder is not None else None, dict(options or {}))
    where = Path(folder).name if folder is not None else reader_name
    return validate_frames(frames, where=f"{where} (reader {reader_name!r})", cast=True)


# --- "video" / "folder" reader ----------------------------------------------------------------

VIDEO_OPTIONS = {
    "stride": 1,  # keep every stride-th source frame
    "max_frames": None,  # at most this many kept frames; None or 0 = all (the config's 0)
    "resize": None,  # None or 0 = native size (the config's 0), target long side (int) or [H, W]
    "train_fraction": 0.8,  # default split when there is no split.json
    "source": None,  # "video.mp4", "video.avi" or "images"; None picks the one present
}
_SOURCES = ("video.mp4", "video.avi", "images")
_CAMERA_KEYS = {"K", "world_to_cam"}
_POSE_KEYS = {"rotations", "translation", "joint_names"}


def _load_npz(path: Path, allowed: set[str], required: set[str]) -> dict:
    try:
        with np.load(path, allow_pickle=False) as z:  # never unpickle user files
            data = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as err:  # BadZipFile: truncated or corrupt
        raise SubjectError(f"{path}: cannot read npz ({err})") from err
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise SubjectError(f"{path}: unknown arrays {unknown}; allowed: {sorted(allowed)}")
    missing = sorted(required - set(data))
    if missing:
        raise SubjectError(f"{path}: missing arrays {missing}")
    for k, v in data.items():
        if k != "joint_names" and v.dtype.kind not in "fiu":
            raise SubjectError(f"{path}: {k} has dtype {v.dtype}, expected float")
    return data


def _per_frame(where: str, name: str, arr: np.ndarray, single: tuple, n_source: int, src: str) -> np.ndarray:
    """Broadcast a single [*single] array to all frames, or check a [n_source,*single] one."""
    if arr.shape == single:
        return np.broadcast_to(arr, (n_source, *single))
    if arr.shape[1:] != single or arr.ndim != len(single) + 1:
        per_frame = "[T," + ",".join(map(str, single)) + "]"
        raise SubjectError(f"{where}: {name} has shape {list(arr.shape)}, expected {list(single)} or {per_frame}")
    if arr.shape[0] != n_source:
        raise SubjectError(
            f"{where}: {name} has {arr.shape[0]} frames but {src} has {n_source} "
            "(give one value per source frame; stride and max_frames are applied to it)"
        )
    return arr


def _pick_source(folder: Path, choice) -> Path:
    if choice is not None:
        if choice not in _SOURCES:
            raise SubjectError(f"{folder}: option source must be one of {list(_SOURCES)}, got {choice!r}")
        p = folder / choice
        if not p.exists():
            raise SubjectError(f"{p}: does not exist")
        return p
    present = [folder / s for s in _SOURCES if (folder / s).exists()]
    if not present:
        raise SubjectError(f"{folder}: holds none of {list(_SOURCES)}")
    if len(present) > 1:
        raise SubjectError(f"{folder}: holds several sources {[p.name for p in present]}; set option 'source'")
    return present[0]


def _remap_split(where: str, split: dict, indices: np.ndarray, n_source: int) -> dict:
    """split.json holds source frame indices; keep those extracted, renumbered 0..T-1."""
    if not isinstance(split, dict) or not {"train", "test"} <= set(split):
        raise SubjectError(f"{where}: must be an object with 'train' and 'test' lists")
    pos = np.full(n_source, -1, np.int64)
    pos[indices] = np.arange(len(indices))
    out = {}
    for key, idx in split.items():
        arr = np.asarray(idx)
        if arr.ndim != 1 or (arr.size and arr.dtype.kind not in "iu"):
            raise SubjectError(f"{where}: {key!r} must be a list of frame indices")
        bad = arr[(arr < 0) | (arr >= n_source)]
        if bad.size:
            raise SubjectError(
                f"{where}: {key!r} has indices outside the {n_source} source frames: {bad[:10].tolist()}"
            )
        kept = pos[arr.astype(np.int64)]
        out[str(key)] = kept[kept >= 0].tolist()
    if not out["train"]:
        raise SubjectError(f"{where}: no train frame survives stride/max_frames")
    return out


def sampling(opt: dict) -> tuple[int | None, int | tuple | None]:
    """(max_frames, resize) for extract_frames: the config spells "all frames" and "native size" as 0."""
    max_frames = None if opt["max_frames"] == 0 else opt["max_frames"]
    resize = None if opt["resize"] == 0 else opt["resize"]
    return max_frames, tuple(resize) if isinstance(resize, list) else resize


def source_frames(folder: Path, opt: dict):
    """The frames of a subject folder's video or images/ (option source), sampled by stride, max_frames,
    resize -> (source path, ExtractedFrames)."""
    src = _pick_source(folder, opt["source"])
    max_frames, resize = sampling(opt)
    return src, extract_frames(src, stride=opt["stride"], max_frames=max_frames, resize=resize)


def folder_cameras(folder: Path, ex, src: Path) -> tuple[np.ndarray, np.ndarray, str]:
    """cameras.npz of a subject folder, or the default camera, at the source resolution:
    (K [T0,3,3], world_to_cam [T0,4,4], description) for the T0 source frames."""
    T0, (H0, W0) = ex.n_source, ex.source_hw
    cam_path = folder / "cameras.npz"
    cams = _load_npz(cam_path, _CAMERA_KEYS, set()) if cam_path.is_file() else {}
    f0 = float(max(H0, W0))
    K_default = np.array([[f0, 0, (W0 - 1) / 2], [0, f0, (H0 - 1) / 2], [0, 0, 1]])
    K0 = _per_frame(str(cam_path), "K", cams.get("K", K_default).astype(np.float64), (3, 3), T0, src.name)
    M_given = cams.get("world_to_cam", np.eye(4)).astype(np.float64)
    M0 = _per_frame(str(cam_path), "world_to_cam", M_given, (4, 4), T0, src.name)
    errors = check_intrinsics(str(cam_path), "K", K0) + check_extrinsics(str(cam_path), "world_to_cam", M0)
    if errors:  # checked at the source resolution, before resizing and striding, so the message names cameras.npz
        raise SubjectError("\n".join(errors))
    return K0, M0, "cameras.npz" if cams else "default: f=max(H,W), centred principal point, identity extrinsics"


def folder_split(folder: Path, ex, train_fraction: float) -> tuple[dict, str]:
    """split.json of a subject folder (source indices, remapped to the kept frames) or the default split."""
    split_path = folder / "split.json"
    if not split_path.is_file():
        return default_split(len(ex.indices), train_fraction), f"default: first {train_fraction:.0%} train"
    try:
        raw_split = json.loads(split_path.read_text())
    except json.JSONDecodeError as err:
        raise SubjectError(f"{split_path}: invalid JSON ({err})") from err
    return _remap_split(str(split_path), raw_split, ex.indices, ex.n_source), "split.json"


def frames_provenance(reader: str, folder: Path, src: Path, ex, opt: dict) -> dict:
    """Provenance of frames read from a subject folder's video or images/."""
    max_frames, resize = sampling(opt)
    return {
        "source": reader,
        "path": str(folder),
        "input": src.name,
        "stride": int(opt["stride"]),
        "max_frames": max_frames,
        "resize": list(resize) if isinstance(resize, tuple) else resize,
        "source_frames": int(ex.n_source),
        "source_hw": [int(h) for h in ex.source_hw],
        "frame_indices": ex.indices.tolist(),
        "fps": ex.fps,
    }


@register_reader("video", "folder")
def read_video_folder(folder: Path, options: dict) -> Frames:
    """Subject folder: video.mp4 | video.avi | images/, poses.npz, optional cameras.npz, split.json.

    See docs/data-format.md. Cameras are given for the source resolution and scaled with resize.
    """
    if folder is None or not Path(folder).is_dir():
        raise SubjectError(f"{folder}: subject folder does not exist")
    folder = Path(folder)
    unknown = sorted(set(options) - set(VIDEO_OPTIONS))
    if unknown:
        raise SubjectError(f"reader 'video': unknown options {unknown}; allowed: {sorted(VIDEO_OPTIONS)}")
    opt = {**VIDEO_OPTIONS, **options}
    src, ex = source_frames(folder, opt)
    T0, idx = ex.n_source, ex.indices

    pose_path = folder / "poses.npz"
    if not pose_path.is_file():
        raise SubjectError(f"{pose_path}: missing (rotations [T,J,3] axis-angle, translation [T,3])")
    poses = _load_npz(pose_path, _POSE_KEYS, {"rotations", "translation"})
    rot, trans = poses["rotations"], poses["translation"]
    if rot.ndim != 3 or rot.shape[2] != 3:
        raise SubjectError(f"{pose_path}: rotations has shape {list(rot.shape)}, expected [T,J,3]")
    if trans.ndim != 2 or trans.shape[1] != 3:
        raise SubjectError(f"{pose_path}: translation has shape {list(trans.shape)}, expected [T,3]")
    for name, arr in (("rotations", rot), ("translation", trans)):
        if arr.shape[0] != T0:
            raise SubjectError(
                f"{pose_path}: {name} has {arr.shape[0]} frames but {src.name} has {T0} "
                "(give one pose per source frame; stride and max_frames are applied to poses)"
            )
        errors = check_finite(str(pose_path), name, arr.astype(np.float64))
        if errors:
            raise SubjectError("\n".join(errors))

    K0, M0, cameras = folder_cameras(folder, ex, src)
    split, split_source = folder_split(folder, ex, opt["train_fraction"])
    provenance = {**frames_provenance("video", folder, src, ex, opt), "cameras": cameras, "split": split_source}
    if "joint_names" in poses:
        if poses["joint_names"].shape != (rot.shape[1],):
            raise SubjectError(
                f"{pose_path}: joint_names has shape {list(poses['joint_names'].shape)} "
                f"but rotations has {rot.shape[1]} joints"
            )
        provenance["joint_names"] = [str(n) for n in poses["joint_names"].tolist()]
    return Frames(
        images=ex.images,
        K=scale_intrinsics(K0[idx], ex.source_hw, ex.images.shape[1:3]).astype(np.float32),
        world_to_cam=np.ascontiguousarray(M0[idx], dtype=np.float32),
        rotations=rot[idx].astype(np.float32),
        translation=trans[idx].astype(np.float32),
        split=split,
        provenance=provenance,
    )
