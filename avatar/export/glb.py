"""Skinned glTF 2.0 binary (GLB) of a canonical mesh and its rig, written and checked without extra dependencies.

The rig maps onto glTF's skinning exactly (docs/architecture.md, "Exports, animation and reports"):

- one node per joint, children by `parents`; a joint's rest local transform is a pure translation
  h_j - h_parent (the root: h_root), because our rest frames carry no rotation;
- inverse bind matrices T(-h_j);
- JOINTS_0 / WEIGHTS_0: the four largest skin weights of each vertex, renormalised to sum 1;
- an optional animation: per joint a LINEAR rotation sampler (quaternions of our axis-angle rotations) and
  on the root a translation sampler h_root + translation[t].

Then glTF's joint matrix globalTransform(j) @ inverseBindMatrix(j) equals our G_j (avatar.body.lbs) with the
root translation added, so a viewer poses the mesh exactly as our LBS does on the same top-4 weights. A glTF
skin is linear blend skinning only: the pose-dependent deformation of the Jacobian fields cannot be carried
(bake it per frame: the PLY sequence of the export stage).

File layout (glTF 2.0 spec, section 4.4): 12-byte header, JSON chunk (padded with spaces), BIN chunk (padded
with zeros), every chunk and every bufferView 4-byte aligned.
"""

import json
import os
import struct
from pathlib import Path

import numpy as np

from avatar.body.rig import Rig
from avatar.geometry.validate import check_mesh
from avatar.io.atomic import atomic_path

GLB_MAGIC = 0x46546C67  # "glTF"
CHUNK_JSON = 0x4E4F534A
CHUNK_BIN = 0x004E4942
ARRAY_BUFFER = 34962
ELEMENT_ARRAY_BUFFER = 34963
FLOAT, UNSIGNED_BYTE, UNSIGNED_SHORT, UNSIGNED_INT = 5126, 5121, 5123, 5125
COMPONENT_DTYPE = {FLOAT: "<f4", UNSIGNED_BYTE: "u1", UNSIGNED_SHORT: "<u2", UNSIGNED_INT: "<u4"}
TYPE_SIZE = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}


class GlbError(ValueError):
    """A GLB file is malformed or breaks a glTF 2.0 rule that importers rely on."""


def top_k_weights(weights: np.ndarray, k: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """The k largest weights of each vertex, renormalised: weights [N,J] -> (joints int64 [N,k], weights float32 [N,k]).

    Sorted by decreasing weight; rows with fewer than k non-zero weights pad with zero weights on joint 0.
    """
    w = np.asarray(weights, dtype=np.float64)
    if w.ndim != 2:
        raise ValueError(f"top_k_weights: weights must be [N,J], got shape {list(w.shape)}")
    k_eff = min(k, w.shape[1])
    idx = np.argsort(-w, axis=1, kind="stable")[:, :k_eff]  # [N,k_eff]
    top = np.take_along_axis(w, idx, axis=1)
    total = top.sum(1, keepdims=True)
    if (total <= 0).any():
        raise ValueError(f"top_k_weights: vertex {int(np.argmax(total[:, 0] <= 0))} has no positive weight")
    top = top / total
    idx = np.where(top > 0, idx, 0)
    if k_eff < k:
        pad = k - k_eff
        idx = np.pad(idx, ((0, 0), (0, pad)))
        top = np.pad(top, ((0, 0), (0, pad)))
    return idx.astype(np.int64), top.astype(np.float32)


def dense_weights(joints: np.ndarray, weights: np.ndarray, num_joints: int) -> np.ndarray:
    """Scatter per-vertex (joints [N,k], weights [N,k]) back to dense [N,J] float32 weights."""
    N = len(joints)
    dense = np.zeros((N, num_joints), np.float64)
    np.add.at(dense, (np.repeat(np.arange(N), joints.shape[1]), joints.reshape(-1)), weights.reshape(-1))
    return dense.astype(np.float32)


def axis_angle_to_quaternion(aa: np.ndarray) -> np.ndarray:
    """Axis-angle [...,3] -> unit quaternions [...,4] in glTF's order (x, y, z, w)."""
    aa = np.asarray(aa, dtype=np.float64)
    angle = np.linalg.norm(aa, axis=-1, keepdims=True)  # [...,1]
    half = 0.5 * angle
    # sin(t/2)/t, with its Taylor series at small angles.
    s = np.where(angle > 1e-8, np.sin(half) / np.where(angle > 1e-8, angle, 1.0), 0.5 - angle**2 / 48.0)
    q = np.concatenate([aa * s, np.cos(half)], axis=-1)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def _rest_local_translations(rig: Rig) -> np.ndarray:
    """Rest local translation of each joint node [J,3]: h_j - h_parent (the root's is h_root)."""
    rest = np.asarray(rig.rest_joints, dtype=np.float64)
    parents = np.asarray(rig.parents)
    local = rest.copy()
    local[1:] -= rest[parents[1:]]
    return local


class _Builder:
    """Accumulates 4-byte-aligned bufferViews and their accessors in one binary buffer."""

    def __init__(self):
        self.blob = bytearray()
        self.views, self.accessors = [], []

    def add(self, arr: np.ndarray, component: int, kind: str, target: int | None = None,
            normalized: bool = False, bounds: bool = False) -> int:
        data = np.ascontiguousarray(arr, dtype=COMPONENT_DTYPE[component])
        count = data.shape[0]
        if data.reshape(count, -1).shape[1] != TYPE_SIZE[kind]:
            raise ValueError(f"glb: array of shape {list(arr.shape)} is not a {kind} accessor")
        self.blob += b"\0" * (-len(self.blob) % 4)
        view = {"buffer": 0, "byteOffset": len(self.blob), "byteLength": data.nbytes}
        if target is not None:
            view["target"] = target
        self.blob += data.tobytes()
        self.views.append(view)
        acc = {"bufferView": len(self.views) - 1, "componentType": component, "count": count, "type": kind}
        if normalized:
            acc["normalized"] = True
        if bounds:
            flat = data.reshape(count, -1)
            cast = float if component == FLOAT else int
            acc["min"] = [cast(x) for x in flat.min(0)]
            acc["max"] = [cast(x) for x in flat.max(0)]
        self.accessors.append(acc)
        return len(self.accessors) - 1


def build_gltf(
    verts: np.ndarray,  # [N,3] canonical rest pose, metres, y-up
    faces: np.ndarray,  # [F,3]
    rig: Rig,
    colors: np.ndarray | None = None,  # [N,3] float in [0,1] or uint8
    rotations: np.ndarray | None = None,  # [T,J,3] animation track (axis-angle local, relative to rest)
    translation: np.ndarray | None = None,  # [T,3]
    fps: float = 30.0,
    name: str = "avatar",
    influences: int = 4,
) -> tuple[dict, bytes]:
    """The glTF JSON document and its binary buffer (see the module docstring)."""
    verts, faces = check_mesh(verts, faces, "glb")
    verts = verts.astype(np.float32)
    N, J = len(verts), rig.num_joints
    if rig.weights.shape[0] != N:
        raise ValueError(f"glb: rig weights cover {rig.weights.shape[0]} vertices but the mesh has {N}")
    if influences != 4:
        raise ValueError(f"glb: JOINTS_0/WEIGHTS_0 hold exactly 4 influences, got influences={influences}")
    b = _Builder()
    attributes = {"POSITION": b.add(verts, FLOAT, "VEC3", ARRAY_BUFFER, bounds=True)}
    joints, weights = top_k_weights(rig.weights, influences)
    attributes["JOINTS_0"] = b.add(joints, UNSIGNED_BYTE if J <= 256 else UNSIGNED_SHORT, "VEC4", ARRAY_BUFFER)
    attributes["WEIGHTS_0"] = b.add(weights, FLOAT, "VEC4", ARRAY_BUFFER)
    if colors is not None:
        colors = np.asarray(colors)
        if colors.shape != (N, 3):
            raise ValueError(f"glb: colors must be [{N},3], got {list(colors.shape)}")
        if colors.dtype != np.uint8:
            colors = np.round(np.clip(colors, 0.0, 1.0) * 255).astype(np.uint8)
        rgba = np.concatenate([colors, np.full((N, 1), 255, np.uint8)], 1)  # VEC4 keeps 4-byte vertex strides
        attributes["COLOR_0"] = b.add(rgba, UNSIGNED_BYTE, "VEC4", ARRAY_BUFFER, normalized=True)
    index_type = UNSIGNED_SHORT if N < 65535 else UNSIGNED_INT
    indices = b.add(faces.reshape(-1), index_type, "SCALAR", ELEMENT_ARRAY_BUFFER, bounds=True)
    rest = np.asarray(rig.rest_joints, dtype=np.float64)
    ibm = np.tile(np.eye(4), (J, 1, 1))
    ibm[:, :3, 3] = -rest
    # glTF matrices are column-major: store the transpose of each row-major matrix.
    ibm_acc = b.add(ibm.transpose(0, 2, 1).reshape(J, 16), FLOAT, "MAT4")

    local = _rest_local_translations(rig)
    parents = np.asarray(rig.parents)
    children = [[] for _ in range(J)]
    for j in range(1, J):
        children[int(parents[j])].append(j)
    nodes = []
    for j in range(J):
        node = {"name": rig.joint_names[j], "translation": [float(x) for x in local[j]]}
        if children[j]:
            node["children"] = children[j]
        nodes.append(node)
    mesh_node = len(nodes)
    nodes.append({"name": name, "mesh": 0, "skin": 0})

    material = {"name": "skin", "pbrMetallicRoughness": {"baseColorFactor": [1.0, 1.0, 1.0, 1.0],
                                                         "metallicFactor": 0.0, "roughnessFactor": 0.9}}
    doc = {
        "asset": {"version": "2.0", "generator": "jacobian-avatar avatar.export.glb"},
        "scene": 0,
        "scenes": [{"name": name, "nodes": [0, mesh_node]}],
        "nodes": nodes,
        "meshes": [{"name": name, "primitives": [{"attributes": attributes, "indices": indices,
                                                   "material": 0, "mode": 4}]}],
        "materials": [material],
        "skins": [{"name": f"{name}_rig", "inverseBindMatrices": ibm_acc, "joints": list(range(J)), "skeleton": 0}],
    }
    if rotations is not None:
        doc["animations"] = [_animation(b, rig, rotations, translation, fps)]
    doc["accessors"], doc["bufferViews"] = b.accessors, b.views
    b.blob += b"\0" * (-len(b.blob) % 4)
    doc["buffers"] = [{"byteLength": len(b.blob)}]
    return doc, bytes(b.blob)


def _animation(b: _Builder, rig: Rig, rotations, translation, fps: float) -> dict:
    rotations = np.asarray(rotations, dtype=np.float64)
    J = rig.num_joints
    if rotations.ndim != 3 or rotations.shape[1:] != (J, 3) or len(rotations) < 1:
        raise ValueError(f"glb: animation rotations must be [T,{J},3], got {list(rotations.shape)}")
    T = len(rotations)
    translation = np.zeros((T, 3)) if translation is None else np.asarray(translation, dtype=np.float64)
    if translation.shape != (T, 3):
        raise ValueError(f"glb: animation translation must be [{T},3], got {list(translation.shape)}")
    if not fps > 0:
        raise ValueError(f"glb: fps must be positive, got {fps}")
    times = b.add(np.arange(T, dtype=np.float32) / np.float32(fps), FLOAT, "SCALAR", bounds=True)
    quats = axis_angle_to_quaternion(rotations)  # [T,J,4]
    samplers, channels = [], []
    for j in range(J):
        samplers.append({"input": times, "output": b.add(quats[:, j], FLOAT, "VEC4"), "interpolation": "LINEAR"})
        channels.append({"sampler": len(samplers) - 1, "target": {"node": j, "path": "rotation"}})
    root = np.asarray(rig.rest_joints, dtype=np.float64)[0] + translation  # [T,3]
    samplers.append({"input": times, "output": b.add(root, FLOAT, "VEC3"), "interpolation": "LINEAR"})
    channels.append({"sampler": len(samplers) - 1, "target": {"node": 0, "path": "translation"}})
    return {"name": "motion", "samplers": samplers, "channels": channels}


def encode_glb(doc: dict, blob: bytes) -> bytes:
    """Pack a glTF document and its buffer into GLB bytes."""
    js = json.dumps(doc, separators=(",", ":")).encode("utf-8")
    js += b" " * (-len(js) % 4)
    blob = blob + b"\0" * (-len(blob) % 4)
    total = 12 + 8 + len(js) + 8 + len(blob)
    return b"".join([
        struct.pack("<III", GLB_MAGIC, 2, total),
        struct.pack("<II", len(js), CHUNK_JSON), js,
        struct.pack("<II", len(blob), CHUNK_BIN), blob,
    ])


def write_glb(path: str | os.PathLike, *args, **kwargs) -> Path:
    """build_gltf(*args, **kwargs), validated and written atomically to `path`. Returns the path."""
    doc, blob = build_gltf(*args, **kwargs)
    data = encode_glb(doc, blob)
    validate_glb(*decode_glb(data, "glb"), where=str(path))
    path = Path(path)
    with atomic_path(path) as tmp:
        Path(tmp).write_bytes(data)
    return path


def decode_glb(data: bytes, where: str = "glb") -> tuple[dict, bytes]:
    """GLB bytes -> (JSON document, BIN chunk). Checks the header, chunk types, lengths and alignment."""
    if len(data) < 20:
        raise GlbError(f"{where}: {len(data)} bytes is too short for a GLB")
    magic, version, total = struct.unpack_from("<III", data, 0)
    if magic != GLB_MAGIC or version != 2:
        raise GlbError(f"{where}: not a glTF 2.0 binary (magic {magic:#x}, version {version})")
    if total != len(data) or total % 4:
        raise GlbError(f"{where}: header length {total} != file length {len(data)} or not 4-byte aligned")
    chunks, offset = [], 12
    while offset < total:
        length, kind = struct.unpack_from("<II", data, offset)
        if length % 4 or offset + 8 + length > total:
            raise GlbError(f"{where}: chunk at byte {offset} has length {length} (unaligned or past the end)")
        chunks.append((kind, data[offset + 8 : offset + 8 + length]))
        offset += 8 + length
    if not chunks or chunks[0][0] != CHUNK_JSON:
        raise GlbError(f"{where}: the first chunk must be JSON")
    doc = json.loads(chunks[0][1].decode("utf-8"))
    blob = chunks[1][1] if len(chunks) > 1 and chunks[1][0] == CHUNK_BIN else b""
    return doc, blob


def read_glb(path: str | os.PathLike) -> tuple[dict, bytes]:
    """Read a GLB file: (JSON document, BIN chunk)."""
    path = Path(path)
    if not path.is_file():
        raise GlbError(f"{path}: GLB file does not exist")
    return decode_glb(path.read_bytes(), str(path))


def accessor_array(doc: dict, blob: bytes, index: int) -> np.ndarray:
    """The data of accessor `index` as a numpy array [count] or [count, components] (tightly packed views)."""
    acc = doc["accessors"][index]
    view = doc["bufferViews"][acc["bufferView"]]
    dtype = np.dtype(COMPONENT_DTYPE[acc["componentType"]])
    n = TYPE_SIZE[acc["type"]]
    start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
    arr = np.frombuffer(blob, dtype=dtype, count=acc["count"] * n, offset=start)
    return arr.reshape(acc["count"], n) if n > 1 else arr


def validate_glb(doc: dict, blob: bytes, where: str = "glb") -> None:
    """Structural glTF 2.0 checks importers (Blender) rely on; raises GlbError naming what is wrong.

    Buffer and view bounds and 4-byte alignment; accessor sizes; POSITION min/max present and exact;
    vertex attributes in ARRAY_BUFFER views, indices in an ELEMENT_ARRAY_BUFFER view, skin and animation
    data in views without target; JOINTS_0 UNSIGNED_BYTE/SHORT and WEIGHTS_0 FLOAT VEC4 rows summing to 1
    with joint indices inside the skin; skin.skeleton a common root of its joints; the node graph a forest;
    animation inputs with min/max and increasing.
    """
    def fail(msg):
        raise GlbError(f"{where}: {msg}")

    if doc.get("asset", {}).get("version") != "2.0":
        fail("asset.version must be '2.0'")
    buffers = doc.get("buffers", [])
    if len(buffers) != 1 or buffers[0].get("byteLength", -1) > len(blob) or "uri" in buffers[0]:
        fail("a GLB holds exactly one buffer (the BIN chunk), of at most the chunk's length")
    views, accessors = doc.get("bufferViews", []), doc.get("accessors", [])
    for i, v in enumerate(views):
        off, length = v.get("byteOffset", 0), v["byteLength"]
        if off % 4 or off + length > buffers[0]["byteLength"]:
            fail(f"bufferViews[{i}] at {off}+{length} is unaligned or outside the buffer")
    for i, a in enumerate(accessors):
        if a.get("componentType") not in COMPONENT_DTYPE or a.get("type") not in TYPE_SIZE:
            fail(f"accessors[{i}] has componentType {a.get('componentType')} / type {a.get('type')}")
        view = views[a["bufferView"]]
        size = np.dtype(COMPONENT_DTYPE[a["componentType"]]).itemsize
        need = a.get("byteOffset", 0) + a["count"] * size * TYPE_SIZE[a["type"]]
        if need > view["byteLength"] or a.get("byteOffset", 0) % size:
            fail(f"accessors[{i}] needs {need} bytes but bufferViews[{a['bufferView']}] has {view['byteLength']}")

    def view_target(acc_index):
        return views[accessors[acc_index]["bufferView"]].get("target")

    nodes = doc.get("nodes", [])
    for m, mesh in enumerate(doc.get("meshes", [])):
        for p, prim in enumerate(mesh["primitives"]):
            at = prim["attributes"]
            if "POSITION" not in at:
                fail(f"meshes[{m}].primitives[{p}] has no POSITION")
            counts = {name: accessors[i]["count"] for name, i in at.items()}
            if len(set(counts.values())) != 1:
                fail(f"meshes[{m}].primitives[{p}] attributes have different counts {counts}")
            for name, i in at.items():
                if view_target(i) != ARRAY_BUFFER:
                    fail(f"attribute {name} (accessor {i}) is not in an ARRAY_BUFFER bufferView")
            pos = accessors[at["POSITION"]]
            if pos["componentType"] != FLOAT or pos["type"] != "VEC3" or "min" not in pos or "max" not in pos:
                fail("POSITION must be FLOAT VEC3 with min and max")
            xyz = accessor_array(doc, blob, at["POSITION"])
            if not (np.allclose(xyz.min(0), pos["min"]) and np.allclose(xyz.max(0), pos["max"])):
                fail(f"POSITION min/max {pos['min']} {pos['max']} do not bound the data")
            if "indices" in prim:
                ia = accessors[prim["indices"]]
                if view_target(prim["indices"]) != ELEMENT_ARRAY_BUFFER or ia["type"] != "SCALAR":
                    fail("indices must be a SCALAR accessor in an ELEMENT_ARRAY_BUFFER bufferView")
                if ia["componentType"] not in (UNSIGNED_BYTE, UNSIGNED_SHORT, UNSIGNED_INT) or ia["count"] % 3:
                    fail("indices must be unsigned and a multiple of 3 (triangles)")
                if int(accessor_array(doc, blob, prim["indices"]).max()) >= pos["count"]:
                    fail("indices reference vertices past POSITION's count")
            if "JOINTS_0" in at or "WEIGHTS_0" in at:
                ja, wa = accessors[at["JOINTS_0"]], accessors[at["WEIGHTS_0"]]
                if ja["componentType"] not in (UNSIGNED_BYTE, UNSIGNED_SHORT) or ja["type"] != "VEC4":
                    fail("JOINTS_0 must be UNSIGNED_BYTE or UNSIGNED_SHORT VEC4")
                if wa["componentType"] != FLOAT or wa["type"] != "VEC4":
                    fail("WEIGHTS_0 must be FLOAT VEC4 here")
                w = accessor_array(doc, blob, at["WEIGHTS_0"]).astype(np.float64)
                if (w < 0).any() or np.abs(w.sum(1) - 1).max() > 1e-5:
                    fail(f"WEIGHTS_0 rows must be non-negative and sum to 1 (worst {np.abs(w.sum(1) - 1).max():.2e})")
    skins = doc.get("skins", [])
    for s, skin in enumerate(skins):
        J = len(skin["joints"])
        ibm = skin.get("inverseBindMatrices")
        if ibm is not None and (accessors[ibm]["type"] != "MAT4" or accessors[ibm]["count"] != J
                                or view_target(ibm) is not None):
            fail(f"skins[{s}].inverseBindMatrices must be {J} MAT4 in a bufferView without target")
        users = [n for n in nodes if n.get("skin") == s]
        for n in users:
            at = doc["meshes"][n["mesh"]]["primitives"][0]["attributes"]
            if "JOINTS_0" not in at or int(accessor_array(doc, blob, at["JOINTS_0"]).max()) >= J:
                fail(f"skins[{s}]: JOINTS_0 missing or indexing past the skin's {J} joints")
        if "skeleton" in skin and not _is_ancestor_of_all(nodes, skin["skeleton"], skin["joints"]):
            fail(f"skins[{s}].skeleton (node {skin['skeleton']}) is not a common root of its joints")
    parent = {}
    for i, n in enumerate(nodes):
        for c in n.get("children", []):
            if c in parent or c == i:
                fail(f"node {c} has two parents or is its own child: the node graph must be a forest")
            parent[c] = i
    for a, anim in enumerate(doc.get("animations", [])):
        for k, sampler in enumerate(anim["samplers"]):
            inp = accessors[sampler["input"]]
            if "min" not in inp or "max" not in inp or view_target(sampler["input"]) is not None:
                fail(f"animations[{a}].samplers[{k}].input needs min/max and a bufferView without target")
            t = accessor_array(doc, blob, sampler["input"])
            if (np.diff(t) <= 0).any():
                fail(f"animations[{a}].samplers[{k}] input times must increase")
            if accessors[sampler["output"]]["count"] != inp["count"]:
                fail(f"animations[{a}].samplers[{k}]: output count != input count (LINEAR)")


def _is_ancestor_of_all(nodes: list, root: int, joints: list) -> bool:
    parent = {c: i for i, n in enumerate(nodes) for c in n.get("children", [])}
    for j in joints:
        k = j
        while k != root and k in parent:
            k = parent[k]
        if k != root:
            return False
    return True


def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    """Unit quaternions [...,4] in glTF's order (x, y, z, w) -> rotation matrices [...,3,3]."""
    x, y, z, w = np.moveaxis(np.asarray(q, dtype=np.float64), -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def skin_glb(doc: dict, blob: bytes, frame: int | None = None) -> np.ndarray:
    """POSITION of the first skinned mesh posed by glTF 2.0's skinning rules, from the file alone: float64 [N,3].

    Node local = T R S (or `matrix`), with the first animation's keyframe `frame` (None = the nodes' own,
    rest pose); global = parent global @ local; jointMatrix_k = global(joints[k]) @ inverseBindMatrix_k;
    v' = sum_i WEIGHTS_0[i] jointMatrix[JOINTS_0[i]] v. The skinned mesh node's own transform is ignored (spec).
    """
    nodes = doc["nodes"]
    n = len(nodes)
    trs = {"translation": np.zeros((n, 3)), "rotation": np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)), "scale": np.ones((n, 3))}
    for i, node in enumerate(nodes):
        for path in trs:
            if path in node:
                trs[path][i] = node[path]
    if frame is not None:
        anim = doc["animations"][0]
        for ch in anim["channels"]:
            trs[ch["target"]["path"]][ch["target"]["node"]] = accessor_array(
                doc, blob, anim["samplers"][ch["sampler"]]["output"])[frame]
    local = np.tile(np.eye(4), (n, 1, 1))
    local[:, :3, :3] = quaternion_to_matrix(trs["rotation"]) * trs["scale"][:, None, :]
    local[:, :3, 3] = trs["translation"]
    for i, node in enumerate(nodes):
        if "matrix" in node:
            local[i] = np.asarray(node["matrix"], np.float64).reshape(4, 4).T  # column-major
    parent = {c: i for i, node in enumerate(nodes) for c in node.get("children", [])}
    glob = np.zeros_like(local)
    order = [i for i in range(n) if i not in parent]  # roots first, then children (a forest)
    for i in order:
        glob[i] = glob[parent[i]] @ local[i] if i in parent else local[i]
        order += nodes[i].get("children", [])
    skin_node = next(node for node in nodes if "skin" in node and "mesh" in node)
    skin = doc["skins"][skin_node["skin"]]
    J = len(skin["joints"])
    ibm = (accessor_array(doc, blob, skin["inverseBindMatrices"]).reshape(J, 4, 4).transpose(0, 2, 1)
           if "inverseBindMatrices" in skin else np.tile(np.eye(4), (J, 1, 1)))
    joint_mats = glob[skin["joints"]] @ ibm  # [J,4,4]
    at = doc["meshes"][skin_node["mesh"]]["primitives"][0]["attributes"]
    pos = accessor_array(doc, blob, at["POSITION"]).astype(np.float64)  # [N,3]
    joints = accessor_array(doc, blob, at["JOINTS_0"]).astype(np.int64)  # [N,4]
    weights = accessor_array(doc, blob, at["WEIGHTS_0"]).astype(np.float64)  # [N,4]
    M = np.einsum("nk,nkab->nab", weights, joint_mats[joints])  # [N,4,4]
    return np.einsum("nab,nb->na", M[:, :3, :3], pos) + M[:, :3, 3]
