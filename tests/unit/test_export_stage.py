"""Vertex-colour baking, the export folder (GLB, PLYs, export.json) and the avatar seam."""

import json
from functools import partial

import numpy as np
import torch

from avatar.body.rig import Rig
from avatar.datasets.motions import Clip
from avatar.reconstruction import pose_mesh
from avatar.reconstruction import Avatar, load_avatar
from avatar.reconstruction.avatar import ply_colors
from avatar.export.colors import bake_vertex_colors, fill_unseen
from avatar.export.glb import read_glb, validate_glb
from avatar.export.stage import SEQUENCE_DIR, export_avatar
from avatar.io.ply import read_ply
from avatar.render.camera import intrinsics, look_at
from avatar.render.mesh import render_mesh


def grid(n: int, z: float, size: float = 1.0):
    """An n x n vertex grid in the plane z, facing +z: verts [n*n,3], faces [2(n-1)^2,3]."""
    u = np.linspace(-size / 2, size / 2, n)
    x, y = np.meshgrid(u, u)
    verts = np.stack([x.ravel(), y.ravel(), np.full(n * n, z)], 1).astype(np.float32)
    i = np.arange(n * n).reshape(n, n)[:-1, :-1].ravel()
    faces = np.concatenate([np.stack([i, i + 1, i + n + 1], 1), np.stack([i, i + n + 1, i + n], 1)])
    return verts, faces


def test_bake_recovers_rendered_colours_and_skips_occluded():
    front, ff = grid(12, 0.0)
    back, bf = grid(12, -0.3, 0.6)  # hidden behind the front plane
    verts = np.concatenate([front, back])
    faces = np.concatenate([ff, bf + len(front)])
    truth = np.concatenate([np.stack([0.5 + front[:, 0], 0.5 + front[:, 1], np.full(len(front), 0.3)], 1),
                            np.tile([[1.0, 0.0, 0.0]], (len(back), 1))]).astype(np.float32)
    K = intrinsics(120.0, 120.0, 63.5, 63.5)[None]
    w2c = look_at(torch.tensor([0.0, 0.0, 2.0]), torch.zeros(3))[None].float()
    v = torch.as_tensor(verts)[None]
    out = render_mesh(v, torch.as_tensor(faces), K, w2c, 128, 128, attrs={"color": torch.as_tensor(truth)},
                      antialias=False)
    image = (out["color"][0].clamp(0, 1).numpy() * 255).round().astype(np.uint8)[None]
    colors, seen = bake_vertex_colors(verts[None], faces, image, K.numpy(), w2c.numpy())
    assert seen[: len(front)].all() and not seen[len(front):].any()
    interior = (np.abs(front[:, :2]) < 0.45).all(1)  # border pixels blend in the background
    assert np.abs(colors[: len(front)][interior] - truth[: len(front)][interior]).max() < 0.03
    # The back plane is never seen and shares no edge with seen vertices: it gets the mean colour, not red.
    np.testing.assert_allclose(colors[len(front):], colors[: len(front)].mean(0)[None].repeat(len(back), 0), atol=1e-5)


def test_fill_unseen_diffuses_along_edges():
    verts, faces = grid(5, 0.0)
    seen = np.zeros(25, bool)
    seen[:5] = True  # the first row
    colors = np.zeros((25, 3))
    colors[:5] = [0.2, 0.4, 0.6]
    filled = fill_unseen(colors, seen, faces)
    np.testing.assert_allclose(filled, np.tile([0.2, 0.4, 0.6], (25, 1)))


def test_export_folder(tmp_path):
    verts, faces = grid(6, 0.0)
    J = 3
    weights = np.zeros((len(verts), J), np.float32)
    weights[np.arange(len(verts)), (verts[:, 0] > 0).astype(int) + (verts[:, 1] > 0.2)] = 1.0
    rig = Rig(["root", "a", "b"], np.array([-1, 0, 1]), np.array([[0, 0, 0], [0.1, 0, 0], [0.2, 0.1, 0]], np.float32),
              weights)
    avatar = Avatar(verts, faces, rig, partial(pose_mesh, verts, rig))
    rng = np.random.default_rng(0)
    clip = Clip(rng.normal(scale=0.3, size=(9, J, 3)).astype(np.float32), np.zeros((9, 3), np.float32), 30.0, "test")
    colors = rng.random((len(verts), 3)).astype(np.float32)
    # Stale frames of an earlier motion, in the folder and beside avatar.glb (the layout before motion_frames/).
    (tmp_path / "motion_frames").mkdir()
    (tmp_path / "motion_frames" / "mesh_frame_0099.ply").write_text("stale")
    (tmp_path / "mesh_frame_0099.ply").write_text("stale")
    report = export_avatar(avatar, tmp_path, colors, clip, ply_stride=4)
    # Only what rule export declares (tests/workflow/test_workflow.py::test_export_declares_its_ply_sequence).
    written = sorted(p.name for p in tmp_path.iterdir())
    assert written == ["avatar.glb", "export.json", "mesh_canonical.ply", SEQUENCE_DIR]
    assert sorted(p.name for p in (tmp_path / SEQUENCE_DIR).iterdir()) == [
        "mesh_frame_0000.ply", "mesh_frame_0004.ply", "mesh_frame_0008.ply"]
    assert report["ply_sequence"][1] == "motion_frames/mesh_frame_0004.ply"
    np.testing.assert_allclose(read_ply(tmp_path / report["ply_sequence"][1])[0],
                               pose_mesh(verts, rig, clip.rotations[4:5], clip.translation[4:5])[0], atol=1e-6)
    np.testing.assert_allclose(ply_colors(tmp_path / "mesh_canonical.ply"), colors, atol=1 / 255)
    doc, blob = read_glb(tmp_path / "avatar.glb")
    validate_glb(doc, blob)
    assert len(doc["animations"][0]["channels"]) == J + 1
    # One-hot weights: the GLB's top-4 skinning is exact.
    assert report["glb_vs_full_lbs"]["max_mm"] == 0.0
    # The file read back: every joint, weights summing to 1, glTF's skinning of it = our LBS on every frame.
    rt = report["glb_round_trip"]
    assert rt["joints"] == J and rt["frames"] == 9 and rt["weight_sum_max_dev"] < 1e-6 and rt["max_err_m"] < 1e-5
    assert json.loads((tmp_path / "export.json").read_text())["ply_sequence"] == report["ply_sequence"]
    # The canonical PLY with the rig is an avatar again, with the colours (what animate and report load).
    from avatar.body.rig import write_rig

    write_rig(tmp_path / "rig.zarr", rig)
    again = load_avatar("lbs", mesh=tmp_path / "mesh_canonical.ply", rig=tmp_path / "rig.zarr")
    np.testing.assert_allclose(again.colors, colors, atol=1 / 255)
    # An uncoloured mesh takes the export's colours (what animate and report do).
    from avatar.io.ply import write_ply

    write_ply(tmp_path / "plain.ply", verts, faces)
    plain = load_avatar("lbs", tmp_path / "mesh_canonical.ply", mesh=tmp_path / "plain.ply", rig=tmp_path / "rig.zarr")
    np.testing.assert_allclose(plain.colors, colors, atol=1 / 255)
    np.testing.assert_allclose(again.posed(clip.rotations[:2], clip.translation[:2]),
                               avatar.posed(clip.rotations[:2], clip.translation[:2]), atol=1e-6)
    # Without a motion the declared folder is there, empty.
    still = export_avatar(avatar, tmp_path / "still", colors, None, ply_stride=4)
    assert still["ply_sequence"] == [] and list((tmp_path / "still" / SEQUENCE_DIR).iterdir()) == []


def test_njf_avatar_poses_with_the_model(tmp_path):
    """kind "njf": posed() is the model's own posing (deformation + LBS), colours are its base colours."""
    from avatar.body.rig import write_rig
    from avatar.io.ply import write_ply
    from avatar.models.njf import NJFModel, save_njf

    verts, faces = grid(5, 0.0)
    verts[:, 1] += 0.5
    w = np.stack([1 - (verts[:, 1] - 0.0), verts[:, 1] - 0.0], 1).clip(0, 1).astype(np.float32)
    w /= w.sum(1, keepdims=True)
    rig = Rig(["root", "hip"], np.array([-1, 0]), np.array([[0, 1, 0], [0, 0.5, 0]], np.float32), w)
    torch.manual_seed(0)
    model = NJFModel(verts, faces, rig, resolution=4, channels=2, hidden=8, color_hidden=4, joints=("hip",))
    with torch.no_grad():  # a non-identity field, so the deformation shows
        for p in model.field.parameters():
            p.add_(0.1 * torch.randn_like(p))
    save_njf(tmp_path / "model.pt", model)
    write_ply(tmp_path / "mesh.ply", verts, faces)
    write_rig(tmp_path / "rig.zarr", rig)
    avatar = load_avatar("njf", model=tmp_path / "model.pt", mesh=tmp_path / "mesh.ply", rig=tmp_path / "rig.zarr")
    rot = torch.as_tensor(np.random.default_rng(0).normal(scale=0.3, size=(5, 2, 3)), dtype=torch.float32)
    trans = torch.zeros(5, 3)
    expected = model.posed(rot, trans)[0].detach().numpy()
    np.testing.assert_allclose(avatar.posed(rot.numpy(), trans.numpy()), expected, atol=1e-5)
    assert np.abs(expected - pose_mesh(verts, rig, rot.numpy(), trans.numpy())).max() > 1e-4  # not plain LBS
    assert avatar.colors.shape == (25, 3) and ((avatar.colors > 0) & (avatar.colors < 1)).all()
