"""Import an exported avatar.glb in real Blender and compare its skinning with the glTF rules.

    python -m experiments.blender_import results/synwild/00000_random/export/avatar.glb \
        --blender-python /path/to/venv-with-bpy/bin/python --json experiments/results/blender_import.json

Not part of the test suite: Blender comes as the `bpy` wheel (pip install bpy==4.2.0 in a separate
Python 3.11 venv, about 520 MB). The Blender side imports the file with its own glTF importer, reports
the armature, the mesh, its vertex groups and colours, and writes the armature-deformed vertices at
the first keyframes of the animation track. This side poses the same vertices by the glTF 2.0 skinning
rules, read from the file alone, and reports the largest difference (metres, glTF's y-up frame).
"""

import argparse
import json
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from avatar.export.glb import accessor_array, read_glb
from experiments.paths import portable, write_json

BLENDER_SIDE = r'''
import os, sys, json, bpy, numpy as np
path, out, n_frames = sys.argv[-3], sys.argv[-2], int(sys.argv[-1])
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_scene.gltf(filepath=path)
arm = next(o for o in bpy.data.objects if o.type == "ARMATURE")
mesh = next(o for o in bpy.data.objects if o.type == "MESH" and o.vertex_groups)
me = mesh.data
sums = np.array([sum(g.weight for g in v.groups) for v in me.vertices])
frames = sorted({round(float(k.co[0]), 4) for fc in (arm.animation_data.action.fcurves if arm.animation_data else [])
                 for k in fc.keyframe_points})[:n_frames]
posed = []
for f in frames:
    bpy.context.scene.frame_set(int(f), subframe=f - int(f))  # keys sit at t * fps, often between frames
    ev = mesh.evaluated_get(bpy.context.evaluated_depsgraph_get())
    M = np.array(ev.matrix_world)
    co = np.array([v.co[:] for v in ev.to_mesh().vertices])
    posed.append(co @ M[:3, :3].T + M[:3, 3])
np.savez(out, posed=np.array(posed).reshape(len(frames), len(me.vertices), 3), frames=np.array(frames))
print(json.dumps({"blender": bpy.app.version_string, "bones": len(arm.data.bones), "vertices": len(me.vertices),
                  "faces": len(me.polygons), "vertex_groups": len(mesh.vertex_groups),
                  "color_attributes": [a.name for a in me.color_attributes],
                  "modifiers": [m.type for m in mesh.modifiers], "weight_sum_min": float(sums.min()),
                  "weight_sum_max": float(sums.max()), "keyframes": frames}), flush=True)
os._exit(0)  # bpy 4.2 as a module can crash while the interpreter shuts down
'''


def quat_matrices(q: np.ndarray) -> np.ndarray:
    """Unit quaternions [K,4] (x, y, z, w) -> rotation matrices [K,3,3]."""
    x, y, z, w = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def gltf_posed(doc: dict, blob: bytes, key: int) -> np.ndarray:
    """POSITION of the skinned mesh [N,3] at keyframe `key` of the first animation, by the glTF rules."""
    nodes = doc["nodes"]
    t = np.array([n.get("translation", [0, 0, 0]) for n in nodes], float)
    r = np.array([n.get("rotation", [0, 0, 0, 1]) for n in nodes], float)
    s = np.array([n.get("scale", [1, 1, 1]) for n in nodes], float)
    anim = doc["animations"][0]
    for ch in anim["channels"]:
        value = accessor_array(doc, blob, anim["samplers"][ch["sampler"]]["output"])[key]
        {"translation": t, "rotation": r, "scale": s}[ch["target"]["path"]][ch["target"]["node"]] = value
    local = np.tile(np.eye(4), (len(nodes), 1, 1))
    local[:, :3, :3] = quat_matrices(r / np.linalg.norm(r, axis=1, keepdims=True)) * s[:, None, :]
    local[:, :3, 3] = t
    parent = {c: i for i, n in enumerate(nodes) for c in n.get("children", [])}
    world = {}

    def world_of(i):  # a loop over the ~100 nodes, not over vertices
        if i not in world:
            world[i] = world_of(parent[i]) @ local[i] if i in parent else local[i]
        return world[i]

    skin = doc["skins"][0]
    ibm = accessor_array(doc, blob, skin["inverseBindMatrices"]).reshape(-1, 4, 4).transpose(0, 2, 1)
    mats = np.stack([world_of(j) for j in skin["joints"]]) @ ibm  # [J,4,4]
    mesh_node = next(i for i, n in enumerate(nodes) if "skin" in n)
    prim = doc["meshes"][nodes[mesh_node]["mesh"]]["primitives"][0]["attributes"]
    pos = accessor_array(doc, blob, prim["POSITION"]).astype(float)
    js = accessor_array(doc, blob, prim["JOINTS_0"]).astype(np.int64)
    ws = accessor_array(doc, blob, prim["WEIGHTS_0"]).astype(float)
    M = np.einsum("nk,nkij->nij", ws, mats[js])  # [N,4,4]
    return np.einsum("nij,nj->ni", M[:, :3, :3], pos) + M[:, :3, 3]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("glb", type=Path)
    ap.add_argument("--blender-python", required=True, help="a Python with the bpy module")
    ap.add_argument("--frames", type=int, default=4, help="keyframes compared")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    doc, blob = read_glb(args.glb)
    with tempfile.TemporaryDirectory() as tmp:
        script, out = Path(tmp) / "blender_side.py", Path(tmp) / "posed.npz"
        script.write_text(BLENDER_SIDE)
        run = subprocess.run([args.blender_python, str(script), str(args.glb), str(out), str(args.frames)],
                             capture_output=True, text=True)
        if run.returncode:
            raise SystemExit(f"Blender side failed:\n{run.stderr[-2000:]}")
        report = json.loads(run.stdout.strip().splitlines()[-1])
        data = np.load(out)
        posed, frames = data["posed"], data["frames"]
    # Blender's importer turns glTF's y-up into z-up: (x, y, z)_gltf = (x, z, -y)_blender.
    posed = np.stack([posed[..., 0], posed[..., 2], -posed[..., 1]], -1)
    # glTF keyframe k sits at Blender frame t_k * fps; the importer keeps the order.
    errors = []
    for k in range(len(frames)):
        ref = gltf_posed(doc, blob, k)
        if ref.shape != posed[k].shape:
            raise SystemExit(f"Blender has {posed[k].shape[0]} vertices, the file {ref.shape[0]}")
        errors.append(float(np.linalg.norm(posed[k] - ref, axis=1).max()))
    report.update(glb=portable(args.glb), max_error_m_per_keyframe=errors, max_error_m=max(errors) if errors else None)
    print(json.dumps(report, indent=2))
    write_json(report, args.json)


if __name__ == "__main__":
    main()
