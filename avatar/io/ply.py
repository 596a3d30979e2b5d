"""Binary little-endian PLY meshes and point sets (MeshLab, Blender, trimesh and 3DGS viewers open them).

Vertex element: x,y,z float; optional nx,ny,nz float; optional red,green,blue[,alpha] uchar;
optional extra per-vertex properties (`vertex_attrs`, [N] -> `name`, [N,C] -> `name_0..name_{C-1}`).
Face element (omitted when faces is None): `list uchar int vertex_indices`.
"""

import os
import re
from pathlib import Path

import numpy as np

from avatar.io.atomic import atomic_path
from avatar.io.store import MissingArtifactError, StoreError

# PLY scalar type names <-> numpy little-endian dtypes.
_PLY_TO_NP = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "<i2", "int16": "<i2", "ushort": "<u2", "uint16": "<u2",
    "int": "<i4", "int32": "<i4", "uint": "<u4", "uint32": "<u4",
    "float": "<f4", "float32": "<f4", "double": "<f8", "float64": "<f8",
}  # fmt: skip
_NP_TO_PLY = {
    "i1": "char", "u1": "uchar", "i2": "short", "u2": "ushort",
    "i4": "int", "u4": "uint", "f4": "float", "f8": "double",
}  # fmt: skip
_RESERVED = {"x", "y", "z", "nx", "ny", "nz", "red", "green", "blue", "alpha"}
_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


class PlyError(StoreError):
    """A PLY file is missing, corrupt or not what the caller asked for."""


def _attr_dtype(where: str, name: str, arr: np.ndarray) -> np.dtype:
    """PLY-storable little-endian dtype for an extra vertex property."""
    dt = arr.dtype
    if dt.kind == "b":
        return np.dtype("u1")
    if dt.kind == "f":
        return np.dtype("<f4" if dt.itemsize <= 4 else "<f8")
    if dt.kind in "iu" and dt.itemsize <= 4:
        return dt.newbyteorder("<")
    raise PlyError(f"{where}: vertex_attrs[{name!r}] has dtype {dt}, which PLY cannot store")


def _colors_u8(where: str, colors: np.ndarray, N: int) -> np.ndarray:
    colors = np.asarray(colors)
    if colors.ndim != 2 or colors.shape[0] != N or colors.shape[1] not in (3, 4):
        raise PlyError(f"{where}: vertex_colors has shape {list(colors.shape)}, expected [{N},3] or [{N},4]")
    if colors.dtype == np.uint8:
        return colors
    if colors.dtype.kind == "f":
        if not np.isfinite(colors).all():
            raise PlyError(f"{where}: vertex_colors has non-finite values")
        return np.round(np.clip(colors, 0.0, 1.0) * 255).astype(np.uint8)  # floats are [0,1]
    raise PlyError(f"{where}: vertex_colors has dtype {colors.dtype}, expected uint8 or float in [0,1]")


def write_ply(
    path: str | os.PathLike,
    verts: np.ndarray,  # [N,3]
    faces: np.ndarray | None = None,  # [F,3] integer
    vertex_colors: np.ndarray | None = None,  # [N,3|4] uint8, or float in [0,1]
    vertex_normals: np.ndarray | None = None,  # [N,3]
    vertex_attrs: dict | None = None,  # name -> [N] or [N,C]
) -> Path:
    """Write a binary little-endian PLY atomically. Returns the path."""
    path = Path(path)
    verts = np.asarray(verts)
    if verts.ndim != 2 or verts.shape[1] != 3 or verts.dtype.kind not in "fiu":
        raise PlyError(f"{path.name}: verts has shape {list(verts.shape)} dtype {verts.dtype}, expected float [N,3]")
    if not np.isfinite(verts).all():
        raise PlyError(f"{path.name}: verts has {int((~np.isfinite(verts)).sum())} non-finite values")
    N = verts.shape[0]
    cols = [("x", "<f4", verts[:, 0]), ("y", "<f4", verts[:, 1]), ("z", "<f4", verts[:, 2])]
    if vertex_normals is not None:
        n = np.asarray(vertex_normals)
        if n.shape != (N, 3) or not np.isfinite(n).all():
            raise PlyError(f"{path.name}: vertex_normals must be finite [{N},3], got shape {list(n.shape)}")
        cols += [("nx", "<f4", n[:, 0]), ("ny", "<f4", n[:, 1]), ("nz", "<f4", n[:, 2])]
    if vertex_colors is not None:
        c = _colors_u8(path.name, vertex_colors, N)
        cols += [(k, "u1", c[:, i]) for i, k in enumerate(("red", "green", "blue", "alpha")[: c.shape[1]])]
    for name, arr in (vertex_attrs or {}).items():
        arr = np.asarray(arr)
        if not _NAME.match(name) or name in _RESERVED:
            raise PlyError(f"{path.name}: vertex_attrs name {name!r} is reserved or not an identifier")
        if arr.ndim not in (1, 2) or arr.shape[0] != N:
            raise PlyError(
                f"{path.name}: vertex_attrs[{name!r}] has shape {list(arr.shape)}, expected [{N}] or [{N},C]"
            )
        dt = _attr_dtype(path.name, name, arr)
        if arr.ndim == 1:
            cols.append((name, dt, arr))
        else:
            cols += [(f"{name}_{i}", dt, arr[:, i]) for i in range(arr.shape[1])]
    names = [c[0] for c in cols]
    if len(set(names)) != len(names):
        raise PlyError(f"{path.name}: duplicate vertex property names {names}")
    vdata = np.empty(N, dtype=[(k, dt) for k, dt, _ in cols])
    for k, _, v in cols:
        vdata[k] = v

    header = ["ply", "format binary_little_endian 1.0", "comment written by avatar.io.ply", f"element vertex {N}"]
    header += [f"property {_NP_TO_PLY[np.dtype(dt).str.lstrip('<>|=')]} {k}" for k, dt, _ in cols]
    fdata = None
    if faces is not None:
        faces = np.asarray(faces)
        if faces.ndim != 2 or faces.shape[1] != 3 or (faces.size and faces.dtype.kind not in "iu"):
            raise PlyError(
                f"{path.name}: faces has shape {list(faces.shape)} dtype {faces.dtype}, expected integer [F,3]"
            )
        if faces.size and (faces.min() < 0 or faces.max() >= N):
            raise PlyError(f"{path.name}: faces index vertices outside [0,{N})")
        fdata = np.empty(len(faces), dtype=[("n", "u1"), ("v", "<i4", (3,))])
        fdata["n"] = 3
        fdata["v"] = faces
        header += [f"element face {len(faces)}", "property list uchar int vertex_indices"]
    header.append("end_header")
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(("\n".join(header) + "\n").encode("ascii"))
            fh.write(vdata.tobytes())
            if fdata is not None:
                fh.write(fdata.tobytes())
    return path


def _parse_header(path: Path, raw: bytes):
    end = raw.find(b"end_header")
    if not raw.startswith(b"ply") or end < 0:
        raise PlyError(f"{path}: not a PLY file (no 'ply' magic or 'end_header')")
    nl = raw.find(b"\n", end)
    body_start = nl + 1 if nl >= 0 else len(raw)
    lines = raw[:end].decode("ascii", errors="replace").splitlines()
    fmt, elements = None, []
    for line in lines[1:]:
        tok = line.split()
        if not tok or tok[0] in ("comment", "obj_info"):
            continue
        if tok[0] == "format":
            fmt = tok[1] if len(tok) > 1 else None
        elif tok[0] == "element" and len(tok) == 3:
            elements.append({"name": tok[1], "count": int(tok[2]), "props": []})
        elif tok[0] == "property" and elements:
            elements[-1]["props"].append(tok[1:])
        else:
            raise PlyError(f"{path}: malformed PLY header line {line!r}")
    return fmt, elements, body_start


def _element_dtype(path: Path, el: dict):
    """Fixed-size structured dtype for an element; list properties must be triangles (count 3)."""
    fields = []
    for prop in el["props"]:
        if prop[0] == "list":
            if len(prop) != 4 or prop[1] not in _PLY_TO_NP or prop[2] not in _PLY_TO_NP:
                raise PlyError(f"{path}: malformed list property {prop}")
            fields += [(f"_n_{prop[3]}", _PLY_TO_NP[prop[1]]), (prop[3], _PLY_TO_NP[prop[2]], (3,))]
        else:
            if len(prop) != 2 or prop[0] not in _PLY_TO_NP:
                raise PlyError(f"{path}: unknown property type {prop}")
            fields.append((prop[1], _PLY_TO_NP[prop[0]]))
    return np.dtype(fields)


def read_ply_data(path: str | os.PathLike) -> tuple[dict, np.ndarray]:
    """Read a binary little-endian triangle PLY: (vertex properties name -> [N] array, faces int64 [F,3]).

    Other PLY flavours (ascii, big-endian, polygons) are read through trimesh (positions and faces only).
    """
    path = Path(path)
    if not path.is_file():
        raise MissingArtifactError(f"{path}: PLY file does not exist")
    raw = path.read_bytes()
    fmt, elements, offset = _parse_header(path, raw)
    if fmt != "binary_little_endian":
        return _read_with_trimesh(path)
    vertex, faces = None, np.zeros((0, 3), np.int64)
    for el in elements:
        dt = _element_dtype(path, el)
        nbytes = dt.itemsize * el["count"]
        if offset + nbytes > len(raw):
            raise PlyError(
                f"{path}: truncated: element {el['name']!r} needs {nbytes} bytes at offset {offset}, "
                f"file has {len(raw)} bytes"
            )
        data = np.frombuffer(raw, dtype=dt, count=el["count"], offset=offset)
        offset += nbytes
        if el["name"] == "vertex":
            vertex = {k: np.array(data[k]) for k in dt.names}
        elif el["name"] == "face":
            lists = [k for k in dt.names if not k.startswith("_n_")]
            key = "vertex_indices" if "vertex_indices" in lists else (lists[0] if lists else None)
            if key is None:
                raise PlyError(f"{path}: face element has no vertex index list")
            if el["count"] and (data[f"_n_{key}"] != 3).any():
                return _read_with_trimesh(path)  # polygons: let trimesh triangulate
            faces = data[key].astype(np.int64)
    if vertex is None or not {"x", "y", "z"} <= set(vertex):
        raise PlyError(f"{path}: no vertex element with x, y, z")
    N = len(vertex["x"])
    if faces.size and (faces.min() < 0 or faces.max() >= N):
        raise PlyError(f"{path}: faces index vertices outside [0,{N})")
    return vertex, faces


def _read_with_trimesh(path: Path):
    import trimesh

    try:
        mesh = trimesh.load(path, file_type="ply", process=False, force="mesh")
    except Exception as err:  # trimesh raises many kinds on corrupt files
        raise PlyError(f"{path}: cannot read PLY ({err})") from err
    v = np.asarray(mesh.vertices, np.float32)
    return {"x": v[:, 0], "y": v[:, 1], "z": v[:, 2]}, np.asarray(mesh.faces, np.int64).reshape(-1, 3)


def read_ply(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read a PLY mesh: (verts float32 [N,3], faces int64 [F,3]; [0,3] for point sets)."""
    vertex, faces = read_ply_data(path)
    verts = np.stack([vertex["x"], vertex["y"], vertex["z"]], axis=1).astype(np.float32)
    return verts, faces
