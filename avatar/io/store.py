"""Generic zarr v3 group store: atomic writes, eager and lazy reads.

Used for every array artifact (frames.zarr, rig.zarr, labels.zarr, flow.zarr, poses.zarr).
Layout: a zarr v3 group whose arrays are numpy arrays and whose subgroups are nested dicts;
attrs are JSON. Image-like arrays [T,H,W,...] are chunked one frame per chunk.
"""

import math
import os
import warnings
from pathlib import Path

import numpy as np
import zarr

from avatar.io.atomic import atomic_path

# Snakemake marks directory() outputs with a .snakemake_timestamp file; zarr warns about any
# non-zarr member while listing a group. That one is expected.
warnings.filterwarnings("ignore", message=r"Object at \.snakemake_timestamp is not recognized")

# Chunks of non-image arrays are split along axis 0 to stay near this size.
_TARGET_CHUNK_BYTES = 4 << 20


class StoreError(ValueError):
    """An artifact is missing, malformed or does not match its schema."""


class MissingArtifactError(StoreError, FileNotFoundError):
    """An artifact (store, array, file) does not exist."""


def json_safe(value, where: str = "attrs"):
    """Return `value` converted to plain JSON types (numpy scalars/arrays, tuples, Paths).

    Raises StoreError naming the offending key for non-finite floats and unsupported types.
    """
    if isinstance(value, dict):
        out = {}
        for k, v in value.items():
            if not isinstance(k, (str, int, np.integer)):
                raise StoreError(f"{where}: key {k!r} is not a string")
            out[str(k)] = json_safe(v, f"{where}[{str(k)!r}]")
        return out
    if isinstance(value, (list, tuple)):
        return [json_safe(v, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, np.ndarray):
        return json_safe(value.tolist(), where)
    if value is None or isinstance(value, (bool, np.bool_)):
        return None if value is None else bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        if not math.isfinite(float(value)):
            raise StoreError(f"{where}: non-finite float {float(value)} is not JSON-safe")
        return float(value)
    if isinstance(value, str):
        return value
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    raise StoreError(f"{where}: value of type {type(value).__name__} is not JSON-safe")


def is_image_like(shape: tuple) -> bool:
    """[T,H,W] or [T,H,W,C] with a real image plane (H, W > 4); not [T,N,3] or [T,4,4]."""
    return len(shape) >= 3 and shape[1] > 4 and shape[2] > 4


def default_chunks(shape: tuple, itemsize: int) -> tuple:
    """One frame per chunk for image-like arrays, else ~4 MiB slabs along axis 0."""
    shape = tuple(int(s) for s in shape)
    if len(shape) == 0:
        return ()
    rest = tuple(max(1, s) for s in shape[1:])
    if is_image_like(shape):
        return (1,) + rest
    row_bytes = max(1, itemsize * math.prod(rest))
    rows = max(1, min(max(1, shape[0]), _TARGET_CHUNK_BYTES // row_bytes))
    return (rows,) + rest


def _check_array(name: str, arr, where: str) -> np.ndarray:
    arr = np.asarray(arr)
    if arr.dtype.kind not in "biuf":
        raise StoreError(
            f"{where}: array {name!r} has dtype {arr.dtype}; only bool, integer and float arrays "
            "are stored (put strings such as joint names in attrs)"
        )
    return np.ascontiguousarray(arr)


def _write_array(group, name: str, arr: np.ndarray, chunks: tuple | None):
    """Create one array in an open zarr group (a separate function so tests can fail it)."""
    chunks = chunks if chunks is not None else default_chunks(arr.shape, arr.dtype.itemsize)
    if len(chunks) != arr.ndim:
        raise StoreError(f"array {name!r}: chunks {chunks} do not match its shape {arr.shape}")
    chunks = tuple(max(1, int(c)) for c in chunks)
    out = group.create_array(name, shape=arr.shape, dtype=arr.dtype, chunks=chunks)
    if arr.size:
        out[...] = arr


def _write_tree(group, arrays: dict, chunks: dict, prefix: str, where: str):
    for name, value in arrays.items():
        if not isinstance(name, str) or not name or "/" in name or name.startswith("."):
            raise StoreError(f"{where}: invalid array name {name!r}")
        key = f"{prefix}{name}"
        if isinstance(value, dict):
            _write_tree(group.create_group(name), value, chunks, f"{key}/", where)
        else:
            _write_array(group, name, _check_array(key, value, where), chunks.get(key))


def write_group(
    path: str | os.PathLike,
    arrays: dict,
    attrs: dict | None = None,
    chunks: dict[str, tuple] | None = None,
) -> Path:
    """Write a zarr v3 group atomically (built in a temp sibling, then renamed onto `path`).

    arrays: name -> np.ndarray, or name -> dict for a nested subgroup.
    attrs: JSON-safe root attributes (numpy scalars/arrays are converted).
    chunks: optional per-array chunk shapes, keyed by name ("gt/masks" for nested arrays).
    An existing store at `path` is replaced only once the new one is complete.
    """
    path = Path(path)
    where = path.name
    attrs = json_safe(dict(attrs or {}), f"{where}: attrs")
    chunks = dict(chunks or {})
    with atomic_path(path) as tmp:
        root = zarr.open_group(str(tmp), mode="w", zarr_format=3)
        _write_tree(root, arrays, chunks, "", where)
        root.attrs.update(attrs)
    return path


def _open_root(path: Path):
    if not path.exists():
        raise MissingArtifactError(f"{path}: store does not exist")
    try:
        return zarr.open_group(str(path), mode="r", zarr_format=3)
    except (FileNotFoundError, ValueError, KeyError, OSError) as err:  # zarr raises several kinds
        raise StoreError(f"{path}: not a readable zarr v3 group ({err})") from err


class LazyRows:
    """A stored array read by ranges of rows (axis 0) on demand: `rows[a:b]` reads only the chunks
    holding rows a..b-1, `np.asarray(rows)` reads it all. Errors name the file and the array."""

    def __init__(self, array, path: Path, name: str):
        self.array = array  # zarr array
        self.path = path
        self.name = name  # "gt/mesh_verts"

    @property
    def shape(self) -> tuple:
        return tuple(self.array.shape)

    @property
    def dtype(self) -> np.dtype:
        return np.dtype(self.array.dtype)

    @property
    def ndim(self) -> int:
        return len(self.shape)

    def __len__(self) -> int:
        return self.shape[0]

    def __getitem__(self, rows) -> np.ndarray:
        try:
            return np.asarray(self.array[rows])
        except Exception as err:  # corrupt chunk: zarr/codecs raise many kinds
            raise StoreError(f"{self.path.name}: array {self.name!r} cannot be read ({err})") from err

    def __array__(self, dtype=None, copy=None) -> np.ndarray:
        out = self[...]
        return out if dtype is None else out.astype(dtype, copy=False)


class LazyGroup:
    """Read-only lazy view of a store group: `g["images"]` is a zarr array (slice it to read),
    `g["gt"]` a LazyGroup; missing names raise MissingArtifactError naming the file and array."""

    def __init__(self, group, path: Path, prefix: str = ""):
        self._group = group
        self.path = path
        self.prefix = prefix

    @property
    def attrs(self) -> dict:
        return dict(self._group.attrs)

    def array_names(self) -> list[str]:
        return sorted(self._group.array_keys())

    def group_names(self) -> list[str]:
        return sorted(self._group.group_keys())

    def keys(self) -> list[str]:
        return sorted(self.array_names() + self.group_names())

    def __contains__(self, name: str) -> bool:
        return name in self.keys()

    def __getitem__(self, name: str):
        if name in self.group_names():
            return LazyGroup(self._group[name], self.path, f"{self.prefix}{name}/")
        if name not in self.array_names():
            have = ", ".join(self.keys()) or "nothing"
            raise MissingArtifactError(
                f"{self.path.name}: array {(self.prefix + name)!r} is missing (has: {have})"
            )
        return self._group[name]

    def rows(self, name: str) -> LazyRows:
        """One array, read by row ranges on demand."""
        return LazyRows(self[name], self.path, self.prefix + name)

    def read(self, name: str) -> np.ndarray:
        """Load one array fully into numpy."""
        arr = self[name]
        try:
            return np.asarray(arr[...])
        except Exception as err:  # corrupt chunk: zarr/codecs raise many kinds
            raise StoreError(f"{self.path.name}: array {(self.prefix + name)!r} cannot be read ({err})") from err


def open_group(path: str | os.PathLike) -> LazyGroup:
    """Open a store read-only without loading arrays."""
    path = Path(path)
    return LazyGroup(_open_root(path), path)


def _read_tree(lazy: LazyGroup) -> dict:
    out = {name: lazy.read(name) for name in lazy.array_names()}
    for name in lazy.group_names():
        out[name] = _read_tree(lazy[name])
    return out


def read_group(path: str | os.PathLike) -> tuple[dict, dict]:
    """Load a whole store: (arrays as numpy with nested dicts for subgroups, root attrs)."""
    lazy = open_group(path)
    return _read_tree(lazy), lazy.attrs


def read_array(path: str | os.PathLike, name: str) -> np.ndarray:
    """Load one array ("gt/verts" for nested) from a store."""
    node = open_group(path)
    *groups, last = name.split("/")
    for g in groups:
        node = node[g]
    return node.read(last)
