"""Variants and test-time pose refinement on a small synthetic articulated mesh."""

import numpy as np
import pytest
import torch
import trimesh

from avatar.body.rig import Rig, write_rig
from avatar.eval.pose import rotation_errors_deg
from avatar.eval.refine import RefineConfig, flow_term, frame_losses, refine_poses, refine_test_poses
from avatar.reconstruction import LBSVariant, load_variant
from avatar.io import frames as fr
from avatar.io.ply import write_ply
from avatar.io.store import read_group, write_group
from avatar.render.camera import intrinsics, look_at
from avatar.render.mesh import render_mesh

RES = 64


def two_bone_mesh():
    """An asymmetric, lumpy 'arm' along +y from 0 to 0.8 m: root joint at 0, elbow at 0.4."""
    m = trimesh.creation.icosphere(subdivisions=3)
    v = np.asarray(m.vertices)
    x, y, z = v.T
    verts = np.stack([0.09 * x * (1.0 + 0.3 * (y > 0.2)), 0.4 + 0.4 * y, 0.06 * z * (1 + 0.4 * x)], 1)
    t = np.clip((verts[:, 1] - 0.3) / 0.2, 0.0, 1.0)  # smooth blend around the elbow
    weights = np.stack([1 - t, t], 1).astype(np.float32)
    rig = Rig(["root", "elbow"], np.array([-1, 0]), np.array([[0, 0, 0], [0, 0.4, 0]], np.float32), weights)
    return verts.astype(np.float32), np.asarray(m.faces, np.int64), rig


def cameras(B):
    eye = torch.tensor([[0.0, 0.4, 2.5]] * B)
    w2c = look_at(eye, torch.tensor([[0.0, 0.4, 0.0]] * B), (0.0, 1.0, 0.0))  # [B,4,4]
    K = intrinsics(180.0, 180.0, (RES - 1) / 2, (RES - 1) / 2)[None].expand(B, 3, 3).clone()
    return K, w2c


def true_and_perturbed(B=2):
    rng = np.random.default_rng(1)
    rot = np.zeros((B, 2, 3), np.float32)
    rot[:, 1, 2] = np.deg2rad(40.0)  # elbow bend about z (in the image plane)
    rot[:, 0, 0] = np.deg2rad(10.0)
    trans = np.tile(np.array([[0.02, -0.01, 0.0]], np.float32), (B, 1))
    noisy = rot.copy()
    noisy[:, 0, 2] += np.deg2rad(rng.uniform(4, 6, B))
    noisy[:, 1, 2] += np.deg2rad(rng.choice([-1, 1], B) * 12.0)
    noisy_t = trans + np.array([[0.03, 0.02, 0.0]], np.float32)
    return rot, trans, noisy.astype(np.float32), noisy_t.astype(np.float32)


def vertex_error(variant, rot, trans, true_rot, true_trans):
    """[B] mean distance of the variant's posed vertices from those at the true poses."""
    with torch.no_grad():
        a = variant.posed(torch.as_tensor(rot), torch.as_tensor(trans))
        b = variant.posed(torch.as_tensor(true_rot), torch.as_tensor(true_trans))
    return (a - b).norm(dim=-1).mean(-1).numpy()


def labels_of(variant, rot, trans, K, w2c):
    with torch.no_grad():
        out = render_mesh(variant.posed(torch.as_tensor(rot), torch.as_tensor(trans)), variant.faces, K, w2c, RES, RES)
    return out["mask"], out["normals"]


def test_lbs_variant_poses_like_lbs_and_is_differentiable():
    verts, faces, rig = two_bone_mesh()
    v = LBSVariant("arm", verts, faces, rig, "cpu")
    rot = torch.zeros(1, 2, 3)
    np.testing.assert_allclose(v.posed(rot, torch.zeros(1, 3))[0].numpy(), verts, atol=1e-6)
    rot = torch.zeros(1, 2, 3, dtype=torch.float32)
    rot[0, 1, 2] = np.pi / 2
    rot.requires_grad_(True)
    out = v.posed(rot, torch.zeros(1, 3))
    tip = int(np.argmax(verts[:, 1]))
    # a 90-degree elbow bend about z takes the tip (0.4 above the elbow) to x = -0.4
    assert out[0, tip, 0].item() == pytest.approx(-(verts[tip, 1] - 0.4), abs=1e-4)
    out[0, tip, 0].backward()
    assert rot.grad is not None and rot.grad[0, 1].abs().sum() > 0
    with pytest.raises(ValueError, match=r"poses must be rotations \[B,2,3\]"):
        v.posed(torch.zeros(1, 3, 3), torch.zeros(1, 3))


def test_frame_losses_are_per_frame():
    masks = torch.zeros(2, 4, 4)
    masks[0, :2] = 1.0
    normals = torch.zeros(2, 4, 4, 3)
    normals[..., 2] = -1.0
    out = {"mask": torch.zeros(2, 4, 4), "face_id": torch.full((2, 4, 4), -1), "normals": torch.zeros(2, 4, 4, 3)}
    out["mask"][1] = 1.0
    out["mask"][0, 0] = 1.0
    out["face_id"][0, 0] = 0
    out["normals"][0, 0] = torch.tensor([0.0, 0.0, 1.0])  # flipped: 1 - cos = 2 on the 4 valid pixels
    m, n = frame_losses(out, masks, normals)
    np.testing.assert_allclose(m.numpy(), [0.25, 1.0])
    np.testing.assert_allclose(n.numpy(), [2.0, 0.0])
    # A pixel at the silhouette's edge (coverage 0.75) weighs half: (4 * 2 + 0.5 * 0) / 4.5.
    out["mask"][0, 1, 0] = 0.75
    out["normals"][0, 1, 0] = torch.tensor([0.0, 0.0, -1.0])
    np.testing.assert_allclose(frame_losses(out, masks, normals)[1].numpy(), [8.0 / 4.5, 0.0], rtol=1e-6)


def test_refinement_recovers_a_known_pose_perturbation():
    verts, faces, rig = two_bone_mesh()
    v = LBSVariant("arm", verts, faces, rig, "cpu")
    rot, trans, noisy, noisy_t = true_and_perturbed(B=2)
    K, w2c = cameras(2)
    masks, normals = labels_of(v, rot, trans, K, w2c)
    opts = {"iterations": 80, "lr_pose": 0.01, "w_pose": 0.0, "w_trans": 0.0, "batch_frames": 2}
    r, t, info = refine_poses(v, noisy, noisy_t, K, w2c, masks, normals, options=opts)

    before, after = vertex_error(v, noisy, noisy_t, rot, trans), vertex_error(v, r, t, rot, trans)
    assert (before > 0.02).all() and (after < 0.25 * before).all(), (before, after)
    # twist about the arm's own axis is barely visible, so the angle recovers less than the surface
    assert (rotation_errors_deg(r, rot) < 0.8 * rotation_errors_deg(noisy, rot)).all()
    xy_before = np.linalg.norm((noisy_t - trans)[:, :2], axis=1)
    xy_after = np.linalg.norm((t - trans)[:, :2], axis=1)
    assert (xy_after < 0.3 * xy_before).all(), (xy_before, xy_after)
    assert (np.array(info["loss_after"]) < 0.2 * np.array(info["loss_before"])).all()
    # the variant stayed frozen: the rest mesh is untouched
    np.testing.assert_array_equal(v.verts.numpy(), verts)


def test_frames_refine_independently_of_their_chunk():
    """Without the temporal prior a frame's result does not depend on which frames share its chunk."""
    verts, faces, rig = two_bone_mesh()
    v = LBSVariant("arm", verts, faces, rig, "cpu")
    rot, trans, noisy, noisy_t = true_and_perturbed(B=2)
    K, w2c = cameras(2)
    masks, normals = labels_of(v, rot, trans, K, w2c)
    opts = {"iterations": 5, "lr_pose": 0.01}
    together, _, _ = refine_poses(v, noisy, noisy_t, K, w2c, masks, normals, options={**opts, "batch_frames": 2})
    alone, _, _ = refine_poses(v, noisy[1:], noisy_t[1:], K[1:], w2c[1:], masks[1:], normals[1:],
                               options={**opts, "batch_frames": 1})
    np.testing.assert_allclose(together[1], alone[0], atol=1e-5)


def test_temporal_prior_keeps_a_perfectly_tracked_fast_motion():
    """Frames that start at their true poses stay there with the temporal prior on: it penalises only
    the trajectory's high-frequency part, so a fast motion (a 15-degree turn per frame, elbow bends
    over 12 frames, 4 cm steps) is not pulled toward a smoothed trajectory."""
    verts, faces, rig = two_bone_mesh()
    v = LBSVariant("arm", verts, faces, rig, "cpu")
    B = 12
    t = np.arange(B)
    rot = np.zeros((B, 2, 3), np.float32)
    rot[:, 0, 2] = np.deg2rad(15.0 * t - 80.0)  # root turning in the image plane
    rot[:, 1, 2] = np.deg2rad(40.0 + 30.0 * np.sin(2 * np.pi * t / 12))  # elbow
    trans = np.stack([0.04 * t - 0.2, np.zeros(B), np.zeros(B)], 1).astype(np.float32)
    K, w2c = cameras(B)
    masks, normals = labels_of(v, rot, trans, K, w2c)
    opts = {"iterations": 30, "lr_pose": 0.003, "w_pose": 0.0, "w_trans": 0.0, "w_smooth": 10.0, "batch_frames": B}
    r, tr, _ = refine_poses(v, rot, trans, K, w2c, masks, normals, options=opts)
    # Adam's first steps are about lr whatever the (here ~0) image gradient: a few mm of wander; the plain
    # second difference of the poses as the prior moved them by up to 1.8 cm
    assert vertex_error(v, r, tr, rot, trans).max() < 0.01


def test_refine_test_poses_refines_only_test_frames(tmp_path):
    verts, faces, rig = two_bone_mesh()
    v = LBSVariant("arm", verts, faces, rig, "cpu")
    T = 5
    rot, trans, noisy, noisy_t = true_and_perturbed(B=T)
    K, w2c = cameras(T)
    masks, normals = labels_of(v, rot, trans, K, w2c)
    frames = fr.Frames(images=np.zeros((T, RES, RES, 3), np.uint8), K=K.numpy(), world_to_cam=w2c.numpy(),
                       rotations=noisy, translation=noisy_t, split={"train": [0, 1, 2], "test": [3, 4]})
    fr.write_frames(tmp_path / "frames.zarr", frames)
    write_group(tmp_path / "labels.zarr", {"masks": (masks.numpy() > 0.5).astype(np.uint8) * 255,
                                            "normals": normals.numpy()}, {"normal_loss_weight": 1.0})
    write_ply(tmp_path / "mesh.ply", verts, faces)
    write_rig(tmp_path / "rig.zarr", rig)
    # a fitted variant's poses.zarr: train rows fitted (here near the truth), test rows the input poses
    fitted = {"rotations": np.concatenate([rot[:3] + 0.01, noisy[3:]]),
              "translation": np.concatenate([trans[:3] + 0.001, noisy_t[3:]])}
    write_group(tmp_path / "fitted.zarr", fitted)
    paths = {"mesh": tmp_path / "mesh.ply", "rig": tmp_path / "rig.zarr", "poses": tmp_path / "fitted.zarr"}
    summary = refine_test_poses(tmp_path / "frames.zarr", tmp_path / "labels.zarr", "lbs", paths, "arm",
                                tmp_path / "poses.zarr", {"iterations": 80, "lr_pose": 0.01, "w_pose": 0.0, "w_trans": 0.0,
                                                           "resolution_scale": 1.0})
    out, attrs = read_group(tmp_path / "poses.zarr")
    np.testing.assert_array_equal(out["rotations"][:3], fitted["rotations"][:3])
    np.testing.assert_array_equal(out["translation"][:3], fitted["translation"][:3])
    assert attrs["refinement"]["refined_frames"] == [3, 4] == summary["refined_frames"]
    assert summary["flow_pairs"] == 2  # (2, 3) with train frame 2 held, and (3, 4): the flow term is on by default
    err = lambda r, t: vertex_error(v, r[3:], t[3:], rot[3:], trans[3:])  # noqa: E731
    assert (err(out["rotations"], out["translation"]) < 0.5 * err(noisy, noisy_t)).all()
    assert summary["loss_after"] < summary["loss_before"]
    with pytest.raises(ValueError, match="unknown settings"):
        RefineConfig.from_dict({"iters": 3})


def test_load_variant_checks_its_files(tmp_path):
    verts, faces, rig = two_bone_mesh()
    write_ply(tmp_path / "mesh.ply", verts, faces)
    write_rig(tmp_path / "rig.zarr", Rig(rig.joint_names, rig.parents, rig.rest_joints, rig.weights[:-1]))
    with pytest.raises(ValueError, match="weights cover"):
        load_variant("lbs", {"mesh": tmp_path / "mesh.ply", "rig": tmp_path / "rig.zarr"}, "x", "cpu")
    with pytest.raises(ValueError, match="paths lack \\['model'\\]"):
        load_variant("njf", {"mesh": tmp_path / "mesh.ply", "rig": tmp_path / "rig.zarr"}, "x", "cpu")
    with pytest.raises(ValueError, match="unknown kind"):
        load_variant("nerf", {}, "x", "cpu")


def test_njf_variant_poses_like_lbs_at_initialisation_and_stays_frozen(tmp_path):
    """A fresh NJF model has J = I, so Phi = V: its variant poses exactly like the LBS variant, and
    test-time refinement moves only the poses."""
    from avatar.models.njf import NJFModel, save_njf

    verts, faces, rig = two_bone_mesh()
    model = NJFModel(verts, faces, rig, level="coarse", resolution=8, channels=4, hidden=16, color_hidden=8,
                     joints=("elbow",))
    save_njf(tmp_path / "model.pt", model)
    write_ply(tmp_path / "mesh.ply", verts, faces)
    write_rig(tmp_path / "rig.zarr", rig)
    njf = load_variant("njf", {"model": tmp_path / "model.pt", "mesh": tmp_path / "mesh.ply",
                               "rig": tmp_path / "rig.zarr"}, "njf_coarse", "cpu")
    lbs_v = LBSVariant("arm", verts, faces, rig, "cpu")
    rot, trans, noisy, noisy_t = true_and_perturbed(B=2)
    with torch.no_grad():
        a = njf.posed(torch.as_tensor(rot), torch.as_tensor(trans))
        b = lbs_v.posed(torch.as_tensor(rot), torch.as_tensor(trans))
    np.testing.assert_allclose(a.numpy(), b.numpy(), atol=1e-4)
    assert njf.colors(a).shape == (2, len(verts), 3)
    assert not any(p.requires_grad for p in njf.model.parameters())
    state = {k: v.clone() for k, v in njf.model.state_dict().items()}
    K, w2c = cameras(2)
    masks, normals = labels_of(lbs_v, rot, trans, K, w2c)
    r, t, info = refine_poses(njf, noisy, noisy_t, K, w2c, masks, normals,
                              options={"iterations": 60, "lr_pose": 0.01, "w_pose": 0.0, "w_trans": 0.0})
    assert (vertex_error(lbs_v, r, t, rot, trans) < 0.6 * vertex_error(lbs_v, noisy, noisy_t, rot, trans)).all()
    for k, v in njf.model.state_dict().items():
        assert torch.equal(v, state[k]), k


def test_held_shape_refines_like_the_exact_gradient(tmp_path):
    """deformation_every: the variant's canonical shape is evaluated every few steps and held in between
    (no gradient through its pose-dependence). An LBS variant's shape
    does not depend on the pose: exactly the poses of the exact gradient. An NJF variant with a
    pose-dependent field (labels rendered from it at the true poses): both recover the poses, the held
    shape to nearly the exact gradient's image loss."""
    from avatar.models.njf import NJFModel, save_njf

    verts, faces, rig = two_bone_mesh()
    rot, trans, noisy, noisy_t = true_and_perturbed(B=2)
    K, w2c = cameras(2)
    lbs_v = LBSVariant("arm", verts, faces, rig, "cpu")
    masks, normals = labels_of(lbs_v, rot, trans, K, w2c)
    opts = {"iterations": 12, "lr_pose": 0.01}
    exact = refine_poses(lbs_v, noisy, noisy_t, K, w2c, masks, normals, options={**opts, "deformation_every": 0})
    held = refine_poses(lbs_v, noisy, noisy_t, K, w2c, masks, normals, options={**opts, "deformation_every": 5})
    np.testing.assert_allclose(held[0], exact[0], atol=1e-6)
    np.testing.assert_allclose(held[1], exact[1], atol=1e-6)

    torch.manual_seed(0)
    model = NJFModel(verts, faces, rig, level="coarse", resolution=8, channels=4, hidden=16, color_hidden=8,
                     joints=("elbow",))
    with torch.no_grad():  # a pose-dependent field: J != I, changing with the elbow's rotation
        for mlp in (model.field.scale, model.field.shear):
            mlp.out.weight.normal_(0.0, 0.1)
            mlp.pose.weight.mul_(3.0)
    save_njf(tmp_path / "model.pt", model)
    write_ply(tmp_path / "mesh.ply", verts, faces)
    write_rig(tmp_path / "rig.zarr", rig)
    njf = load_variant("njf", {"model": tmp_path / "model.pt", "mesh": tmp_path / "mesh.ply",
                               "rig": tmp_path / "rig.zarr"}, "njf", "cpu")
    r, t = torch.as_tensor(noisy), torch.as_tensor(noisy_t)
    with torch.no_grad():
        np.testing.assert_allclose(njf.skin(njf.deformation(r), r, t).numpy(), model.posed(r, t)[0].numpy(), atol=1e-6)
        change = (njf.deformation(r) - njf.deformation(torch.as_tensor(rot))).norm(dim=-1).max()
        assert change > 1e-3, change  # pose-dependent
    masks, normals = labels_of(njf, rot, trans, K, w2c)
    opts = {"iterations": 30, "lr_pose": 0.01, "w_pose": 0.0, "w_trans": 0.0}
    results = {every: refine_poses(njf, noisy, noisy_t, K, w2c, masks, normals, options={**opts, "deformation_every": every})
               for every in (0, 10)}
    start = vertex_error(njf, noisy, noisy_t, rot, trans)
    for every, (r, t, _) in results.items():
        assert (vertex_error(njf, r, t, rot, trans) < 0.8 * start).all(), every
    before = np.array(results[0][2]["loss_before"])
    np.testing.assert_allclose(results[10][2]["loss_before"], before, rtol=1e-5)
    exact, held = (np.array(results[s][2]["loss_after"]) for s in (0, 10))
    assert (held - exact < 0.1 * (before - exact)).all(), (before, exact, held)


def twist_scene(angles_deg):
    """A textured tube along x (an avatar of one root joint on its axis), seen side-on, turned about its own
    axis by angles_deg [T] at frames 0..T-1: the silhouette and the normals barely change, the texture
    moves (20 degrees: about 10 px). Returns the LBS variant, the true rotations [T,1,3], translation
    [T,3], K [T,3,3], w2c [T,4,4], images [T,H,W,3], masks [T,H,W] and normals [T,H,W,3]."""
    from tests.helpers.meshes import tube

    verts, faces, colours = tube(n_along=30, n_around=24, length=0.36, radius=0.1)
    rig = Rig(["root"], np.array([-1]), np.zeros((1, 3), np.float32), np.ones((len(verts), 1), np.float32))
    variant = LBSVariant("tube", verts.numpy(), faces.numpy(), rig, "cpu")
    T, res = len(angles_deg), 2 * RES  # DIS needs the texture's blocks a few pixels wide
    K = intrinsics(300.0, 300.0, (res - 1) / 2, (res - 1) / 2)[None].expand(T, 3, 3).clone()
    w2c = torch.eye(4).expand(T, 4, 4).clone()
    w2c[:, 2, 3] = 1.0
    rot = np.zeros((T, 1, 3), np.float32)
    rot[:, 0, 0] = np.deg2rad(angles_deg)
    trans = np.zeros((T, 3), np.float32)
    with torch.no_grad():
        out = render_mesh(variant.posed(torch.as_tensor(rot), torch.as_tensor(trans)), variant.faces, K, w2c, res, res,
                          attrs={"rgb": colours.expand(T, -1, -1)})
    images = (out["rgb"] * out["mask"][..., None]).clamp(0, 1)
    return variant, rot, trans, K, w2c, images, out["mask"], out["normals"]


def test_flow_term_recovers_a_twist_the_masks_leave_ambiguous():
    """Frame 0 held at its (true) pose, frame 1 refined from a 10-degree twist about the tube's axis: masks
    and normals leave it, the images' flow from frame 0 (OpenCV DIS, as refine_test_poses without WAFT)
    turns it back."""
    from avatar.train.pose_flow import flow_estimator

    variant, rot, trans, K, w2c, images, masks, normals = twist_scene([0.0, 20.0])
    start = rot.copy()
    start[1, 0, 0] += np.deg2rad(10.0)
    opts = {"iterations": 30, "lr_pose": 0.02, "w_pose": 0.0}

    def twist_error(options, flow=None):
        r, _, _ = refine_poses(variant, start[1:], trans[1:], K[1:], w2c[1:], masks[1:], normals[1:], 1.0, options, flow=flow)
        return abs(np.rad2deg(r[0, 0, 0] - rot[1, 0, 0]))

    flow = flow_term(variant, [0, 1], [1], images, masks, start, trans, K, w2c, flow_estimator(None))
    assert flow.pairs.pairs.tolist() == [[0, 1]] and flow.pairs.visible.sum() > 30
    assert twist_error({**opts, "w_flow": 0.0}, flow) > 8.0  # masks and normals alone (w_flow 0) leave the twist
    assert twist_error({**opts, "w_flow": 1.0}, flow) < 2.0


def test_flow_term_holds_the_frame_before_and_chains_chunks():
    """Frames 1 and 2 refined in chunks of one from the truth: frame 1's pair uses frame 0 at its given pose,
    frame 2's pair frame 1's refined pose; the flow term keeps both at the truth (nothing drifts), and a
    wrong held pose of frame 0 pulls frame 1 along (the held frame is used, not refined)."""
    from avatar.train.pose_flow import flow_estimator

    variant, rot, trans, K, w2c, images, masks, normals = twist_scene([0.0, 20.0, 40.0])
    opts = {"iterations": 30, "batch_frames": 1, "lr_pose": 0.02, "w_pose": 0.0, "w_flow": 1.0}
    flow = flow_term(variant, [0, 1, 2], [1, 2], images, masks, rot, trans, K, w2c, flow_estimator(None))
    assert flow.pairs.pairs.tolist() == [[0, 1], [1, 2]]
    r, _, info = refine_poses(variant, rot[1:], trans[1:], K[1:], w2c[1:], masks[1:], normals[1:], 1.0, opts, flow=flow)
    assert len(info["loss_after"]) == 2
    np.testing.assert_allclose(np.rad2deg(r[:, 0, 0]), [20.0, 40.0], atol=2.5)  # DIS: within its own bias
    held = rot.copy()
    held[0, 0, 0] = np.deg2rad(-8.0)  # frame 0 held 8 degrees off: frame 1 follows it, frame 2 frame 1
    flow = flow_term(variant, [0, 1, 2], [1, 2], images, masks, held, trans, K, w2c, flow_estimator(None))
    r, _, _ = refine_poses(variant, rot[1:], trans[1:], K[1:], w2c[1:], masks[1:], normals[1:], 1.0, opts, flow=flow)
    assert np.all(np.rad2deg(r[:, 0, 0]) < [20.0, 40.0] - np.array([4.0, 2.0])), np.rad2deg(r[:, 0, 0])


def test_refinement_is_stable_under_a_tiny_label_change_with_a_barely_seen_joint():
    """A third joint at the arm's tip with skinning weight 1e-5: its gradient is near zero, so Adam's
    usual epsilon (1e-8) gives it full steps in the direction of noise, and a 1e-6 change of the normal
    labels moves the refined rotations by ~1e-4. With refinement.adam_eps (1e-5) they move by ~1e-7."""
    from avatar.body.rig import Rig

    verts, faces, two = two_bone_mesh()
    weights = np.concatenate([two.weights, np.zeros((len(verts), 1), np.float32)], 1)
    weights[verts[:, 1] > 0.7, 2] = 1e-5
    weights /= weights.sum(1, keepdims=True)
    rig = Rig(["root", "elbow", "tip"], np.array([-1, 0, 1]), np.array([[0, 0, 0], [0, 0.4, 0], [0, 0.75, 0]], np.float32),
              weights.astype(np.float32))
    v = LBSVariant("arm", verts, faces, rig, "cpu")
    rot, trans, noisy, noisy_t = true_and_perturbed(B=2)
    rot, noisy = (np.concatenate([r, np.zeros((len(r), 1, 3), np.float32)], 1) for r in (rot, noisy))
    K, w2c = cameras(2)
    masks, normals = labels_of(v, rot, trans, K, w2c)
    noise = 1e-6 * torch.randn(normals.shape, generator=torch.Generator().manual_seed(0))
    moved = torch.nn.functional.normalize(normals + noise, dim=-1) * (normals.norm(dim=-1, keepdim=True) > 0)

    def change(**options):
        opts = {"iterations": 30, "lr_pose": 0.01, **options}
        a = refine_poses(v, noisy, noisy_t, K, w2c, masks, normals, options=opts)[0]
        b = refine_poses(v, noisy, noisy_t, K, w2c, masks, moved, options=opts)[0]
        return float(np.abs(a - b).max())

    assert change() < 1e-6
    assert change(adam_eps=1e-8) > 1e-5
