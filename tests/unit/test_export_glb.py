"""GLB export: structure, read-back (our decoder and trimesh), and glTF skinning == our LBS on the same weights."""

import numpy as np
import pytest
import torch

from avatar.body.lbs import lbs
from avatar.body.rig import Rig
from avatar.export.glb import (
    GlbError, accessor_array, axis_angle_to_quaternion, build_gltf, dense_weights, encode_glb, quaternion_to_matrix,
    read_glb, skin_glb, top_k_weights, validate_glb, write_glb,
)


def _rig_and_mesh(seed=0, J=6, N=300):
    """A small chain-and-branch rig with dense random weights on a random triangle soup."""
    rng = np.random.default_rng(seed)
    parents = np.array([-1, 0, 1, 2, 1, 4][:J])
    rest = rng.normal(scale=0.3, size=(J, 3)).astype(np.float32)
    w = rng.random((N, J)) ** 3
    w = (w / w.sum(1, keepdims=True)).astype(np.float32)
    rig = Rig([f"j{j}" for j in range(J)], parents, rest, w)
    verts = rng.normal(scale=0.5, size=(N, 3)).astype(np.float32)
    faces = rng.integers(0, N, size=(200, 3))
    return verts, faces, rig


def _quat_to_matrix(q):  # (x, y, z, w) -> [3,3], the textbook formula
    x, y, z, w = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def gltf_skin(doc, blob, frame=None):
    """Skinned POSITION of the first mesh by the glTF 2.0 rules, read from the file only (slow reference).

    Node local = T R S from the node (or the animation's keyframe `frame`), global = parent global @ local,
    jointMatrix = global(joint) @ inverseBindMatrix, v' = sum_k w_k jointMatrix_{j_k} v.
    """
    nodes = doc["nodes"]
    trs = [{"translation": np.array(n.get("translation", [0, 0, 0]), float),
            "rotation": np.array(n.get("rotation", [0, 0, 0, 1]), float),
            "scale": np.array(n.get("scale", [1, 1, 1]), float)} for n in nodes]
    if frame is not None:
        anim = doc["animations"][0]
        for ch in anim["channels"]:
            out = accessor_array(doc, blob, anim["samplers"][ch["sampler"]]["output"])
            trs[ch["target"]["node"]][ch["target"]["path"]] = out[frame].astype(float)
    parent = {c: i for i, n in enumerate(nodes) for c in n.get("children", [])}
    cache = {}

    def global_of(i):
        if i not in cache:
            M = np.eye(4)
            M[:3, :3] = _quat_to_matrix(trs[i]["rotation"]) * trs[i]["scale"]
            M[:3, 3] = trs[i]["translation"]
            cache[i] = (global_of(parent[i]) @ M) if i in parent else M
        return cache[i]

    skin = doc["skins"][0]
    ibm = accessor_array(doc, blob, skin["inverseBindMatrices"]).reshape(-1, 4, 4).transpose(0, 2, 1)
    joint_mats = [global_of(j) @ ibm[k] for k, j in enumerate(skin["joints"])]
    prim = doc["meshes"][0]["primitives"][0]["attributes"]
    pos = accessor_array(doc, blob, prim["POSITION"]).astype(float)
    js = accessor_array(doc, blob, prim["JOINTS_0"])
    ws = accessor_array(doc, blob, prim["WEIGHTS_0"]).astype(float)
    out = np.zeros_like(pos)
    for i in range(len(pos)):  # the slow obvious loop
        M = sum(ws[i, k] * joint_mats[js[i, k]] for k in range(4))
        out[i] = (M @ np.append(pos[i], 1.0))[:3]
    return out


def test_top_k_weights_renormalised_and_sorted():
    w = np.array([[0.1, 0.5, 0.2, 0.05, 0.15], [1.0, 0, 0, 0, 0]], np.float32)
    j, k = top_k_weights(w, 4)
    assert j[0].tolist() == [1, 2, 4, 0]
    np.testing.assert_allclose(k.sum(1), 1, atol=1e-7)
    np.testing.assert_allclose(k[0], np.array([0.5, 0.2, 0.15, 0.1]) / 0.95, rtol=1e-6)
    assert j[1].tolist() == [0, 0, 0, 0] and k[1].tolist() == [1, 0, 0, 0]
    np.testing.assert_allclose(dense_weights(j, k, 5)[1], w[1])


def test_quaternion_matches_rotation_matrix():
    from avatar.geometry.rotations import axis_angle_to_matrix

    aa = np.random.default_rng(1).normal(size=(20, 3)) * 1.5
    aa[0] = 0
    R = axis_angle_to_matrix(torch.as_tensor(aa)).numpy()
    for a, q in zip(R, axis_angle_to_quaternion(aa)):
        np.testing.assert_allclose(_quat_to_matrix(q), a, atol=1e-12)
    np.testing.assert_allclose(quaternion_to_matrix(axis_angle_to_quaternion(aa)), R, atol=1e-12)


def test_glb_round_trip_and_skinning_matches_lbs(tmp_path):
    verts, faces, rig = _rig_and_mesh()
    rng = np.random.default_rng(2)
    T = 5
    rot = rng.normal(scale=0.6, size=(T, rig.num_joints, 3))
    trans = rng.normal(scale=0.2, size=(T, 3))
    colors = rng.random((len(verts), 3))
    path = write_glb(tmp_path / "a.glb", verts, faces, rig, colors=colors, rotations=rot, translation=trans, fps=30)
    doc, blob = read_glb(path)
    validate_glb(doc, blob)
    assert len(doc["skins"][0]["joints"]) == rig.num_joints == 6
    prim = doc["meshes"][0]["primitives"][0]["attributes"]
    w = accessor_array(doc, blob, prim["WEIGHTS_0"])
    np.testing.assert_allclose(w.sum(1), 1, atol=1e-6)
    np.testing.assert_array_equal(accessor_array(doc, blob, prim["POSITION"]), verts)
    np.testing.assert_array_equal(accessor_array(doc, blob, doc["meshes"][0]["primitives"][0]["indices"]),
                                  faces.reshape(-1))
    # Same top-4 weights through our LBS vs glTF's rules from the file: equal to float32 precision.
    top4 = dense_weights(*top_k_weights(rig.weights), rig.num_joints)
    ours = lbs(torch.as_tensor(verts, dtype=torch.float64), torch.as_tensor(top4, dtype=torch.float64),
               torch.as_tensor(rot), torch.as_tensor(trans), torch.as_tensor(rig.rest_joints), rig.parents).numpy()
    for t in range(T):
        reference = gltf_skin(doc, blob, frame=t)
        assert np.abs(reference - ours[t]).max() < 1e-4
        # The vectorised glTF skinning the export stage checks its file with is the slow loop's.
        np.testing.assert_allclose(skin_glb(doc, blob, frame=t), reference, atol=1e-9)
    # The rest pose (no animation applied) is the canonical mesh itself.
    np.testing.assert_allclose(gltf_skin(doc, blob), verts, atol=1e-5)
    np.testing.assert_allclose(skin_glb(doc, blob), verts, atol=1e-5)
    # Dense weights differ: the top-4 truncation is what a viewer shows (this rig's weights are dense).
    full = lbs(torch.as_tensor(verts, dtype=torch.float64), torch.as_tensor(rig.weights, dtype=torch.float64),
               torch.as_tensor(rot), torch.as_tensor(trans), torch.as_tensor(rig.rest_joints), rig.parents).numpy()
    assert np.abs(full - ours).max() > 1e-3


def test_trimesh_reads_the_glb(tmp_path):
    trimesh = pytest.importorskip("trimesh")
    verts, faces, rig = _rig_and_mesh()
    colors = np.tile(np.array([[200, 100, 50]], np.uint8), (len(verts), 1))
    path = write_glb(tmp_path / "a.glb", verts, faces, rig, colors=colors)
    scene = trimesh.load(path, process=False)
    mesh = next(iter(scene.geometry.values()))
    assert mesh.vertices.shape == verts.shape and mesh.faces.shape == faces.shape
    np.testing.assert_allclose(mesh.vertices, verts, atol=1e-6)
    # With a material, trimesh keeps COLOR_0 as a vertex attribute beside the material.
    assert (np.asarray(mesh.visual.vertex_attributes["color"])[:, :3] == colors).all()


def test_validator_catches_broken_files():
    verts, faces, rig = _rig_and_mesh()
    doc, blob = build_gltf(verts, faces, rig)
    validate_glb(doc, blob)
    prim = doc["meshes"][0]["primitives"][0]["attributes"]
    for breakage, message in [
        (lambda d: d["accessors"][prim["POSITION"]].pop("max"), "min and max"),
        (lambda d: d["accessors"][prim["JOINTS_0"]].update(type="VEC3"), "JOINTS_0"),
        (lambda d: d["bufferViews"][d["accessors"][prim["WEIGHTS_0"]]["bufferView"]].pop("target"), "ARRAY_BUFFER"),
        (lambda d: d["skins"][0].update(skeleton=3), "common root"),
    ]:
        import copy

        broken = copy.deepcopy(doc)
        breakage(broken)
        with pytest.raises(GlbError, match=message):
            validate_glb(broken, blob)
    with pytest.raises(GlbError, match="magic"):
        from avatar.export.glb import decode_glb

        decode_glb(b"PK" + encode_glb(doc, blob)[2:])


def test_many_joints_use_unsigned_short_indices():
    J, N = 300, 40
    rng = np.random.default_rng(4)
    parents = np.arange(-1, J - 1)
    rest = np.cumsum(rng.normal(scale=0.01, size=(J, 3)), 0).astype(np.float32)
    w = np.zeros((N, J), np.float32)
    w[np.arange(N), rng.integers(250, J, N)] = 1.0
    rig = Rig([f"j{j}" for j in range(J)], parents, rest, w)
    verts = rng.normal(size=(N, 3)).astype(np.float32)
    doc, blob = build_gltf(verts, rng.integers(0, N, (10, 3)), rig)
    validate_glb(doc, blob)
    acc = doc["accessors"][doc["meshes"][0]["primitives"][0]["attributes"]["JOINTS_0"]]
    assert acc["componentType"] == 5123  # UNSIGNED_SHORT
    assert accessor_array(doc, blob, doc["meshes"][0]["primitives"][0]["attributes"]["JOINTS_0"])[:, 0].min() >= 250
