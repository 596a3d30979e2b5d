"""The NJF machinery learns a known pose-dependent deformation when the labels show it.

A limb-like ellipsoid (root -> hip -> knee) whose skin bulges out around the knee by an amount that
grows with the knee's bend (the synthetic wrinkles' structure: canonical displacement along the rest
normal times a function of the pose). Exact poses, rendered mask and normal labels, the coarse
stage's Trainer and loss weights (image terms off: the labels carry the signal). On held-out poses,
the learned canonical normal displacement correlates with the truth across frames and recovers a good
part of its size; with the labels' bulges shuffled between frames (the same images, no pose
dependence) the learned slope on the truth is near 0. (Its correlation is not: any faint pose
dependence the field keeps is a clean function of the pose, so its sign follows the permutation.)
"""

import numpy as np
import pytest
import torch

from avatar.models.njf import NJFModel
from avatar.render.mesh import render_mesh, vertex_normals
from avatar.body.lbs import lbs
from avatar.train.njf import NJFConfig, Trainer, optimisers
from experiments import njf_pose_dependence, njf_pose_oracle, rig_joints
from tests.helpers.bodies import JOINTS, toy_body

H = W = 48
BULGE_M = 0.012  # at a full bend (1 rad)


def bulge(verts: np.ndarray, rig) -> torch.Tensor:
    """[N] unit bulge profile: a Gaussian band around the knee (along the limb)."""
    knee = rig.rest_joints[2]
    return torch.as_tensor(np.exp(-0.5 * ((verts[:, 1] - knee[1]) / 0.06) ** 2), dtype=torch.float32)


def scene(T: int, seed: int):
    """Knee bends about z (in the image plane) and hip swings, T frames -> rotations [T,3,3], amounts [T]."""
    g = torch.Generator().manual_seed(seed)
    rot = torch.zeros(T, 3, 3)
    rot[:, 2, 2] = 1.2 * torch.rand(T, generator=g)  # knee bend 0..1.2 rad
    rot[:, 1, 2] = 0.3 * (torch.rand(T, generator=g) - 0.5)  # hip
    return rot, rot[:, 2, 2].clone()


def camera(T: int):
    K = torch.tensor([[60.0, 0, W / 2], [0, 60.0, H / 2], [0, 0, 1]]).expand(T, 3, 3)
    w2c = torch.tensor([[1.0, 0, 0, 0], [0, -1, 0, 0.45], [0, 0, -1, 1.6], [0, 0, 0, 1]]).expand(T, 4, 4)
    return K.contiguous(), w2c.contiguous()


def labels(verts, faces, rig, rot, amount):
    """Rendered masks [T,H,W] and normals [T,H,W,3] of the bulging limb posed by rot [T,3,3]."""
    v = torch.as_tensor(verts)
    n = vertex_normals(v, torch.as_tensor(faces))
    canon = v + n * (BULGE_M * amount[:, None, None] * bulge(verts, rig)[None, :, None])  # [T,N,3]
    posed = lbs(canon, torch.as_tensor(rig.weights), rot, torch.zeros(len(rot), 3),
                torch.as_tensor(rig.rest_joints), rig.parents)
    K, w2c = camera(len(rot))
    out = render_mesh(posed, torch.as_tensor(faces), K, w2c, H, W)
    return out["mask"], out["normals"]


def train_and_compare(shuffle: bool, iterations: int = 50) -> tuple[float, float]:
    """Train on the bulging limb (its bulges shuffled between frames or not) -> (correlation, gain) of
    the learned centred canonical normal displacement with the truth's, over held-out frames and the
    bulge's vertices; gain = the least-squares slope of the learned displacement on the truth."""
    verts, faces, rig = toy_body(3)
    rot, amount = scene(16, seed=0)
    shown = amount[torch.randperm(len(amount), generator=torch.Generator().manual_seed(1))] if shuffle else amount
    masks, normals = labels(verts, faces, rig, rot, shown)
    torch.manual_seed(0)
    cfg = NJFConfig.from_dict({"w_rgb": 0.0, "w_ssim": 0.0, "w_lpips": 0.0, "w_residual": 0.0, "w_color_base": 0.0,
                               "w_color": 0.0, "resolution": 16, "channels": 8, "hidden": 32, "iterations": iterations})
    model = NJFModel(verts, faces, rig, resolution=cfg.resolution, channels=cfg.channels, hidden=cfg.hidden,
                     color_hidden=8, lam=cfg.screening_weight, screen=cfg.screen, joints=JOINTS)
    rest_n = vertex_normals(model.verts, model.faces)
    face_n = model.frames[:, :, 2]  # [F,3] the face normals (frame columns t, b, n)
    K, w2c = camera(len(rot))
    trainer = Trainer(model, cfg, torch.zeros(len(rot), H, W, 3), masks, normals, K, w2c, rot, torch.zeros(len(rot), 3),
                      1.0, (face_n, rest_n), None)
    planes = [p for n, p in model.named_parameters() if n.startswith("encoder.")]
    others = [p for n, p in model.named_parameters() if not n.startswith("encoder.")]
    opts = optimisers(planes, others, cfg)
    pairs = torch.arange(len(rot)).reshape(-1, 2)  # 8 (a, b) pairs: the trainer needs no consecutive frames here
    g = torch.Generator().manual_seed(2)
    for _ in range(cfg.iterations):
        terms = trainer.step(pairs[torch.randperm(len(pairs), generator=g)[:2]])
        for o in opts:
            o.zero_grad()
        sum(terms.values()).backward()
        for o in opts:
            o.step()
    test_rot, test_amount = scene(16, seed=5)  # held-out poses
    with torch.no_grad():
        s = ((model.deform(test_rot) - model.verts) * rest_n).sum(-1)  # [T,N] learned canonical normal displacement
    truth = BULGE_M * test_amount[:, None] * bulge(verts, rig)[None]  # [T,N]
    keep = bulge(verts, rig) > 0.3
    a, b = s[:, keep] - s[:, keep].mean(0), truth[:, keep] - truth[:, keep].mean(0)
    return float((a * b).sum() / (a.square().sum() * b.square().sum()).sqrt()), float((a * b).sum() / b.square().sum())


def test_learns_a_pose_dependent_bulge_and_not_a_shuffled_one():
    corr, gain = train_and_compare(shuffle=False)
    assert corr > 0.8 and gain > 0.4, (corr, gain)
    # Shuffled: any pose dependence the field picks up is a chance slope (its sign is the permutation's).
    _, control_gain = train_and_compare(shuffle=True)
    assert abs(control_gain) < 0.5 * gain, (control_gain, gain)


def test_study_unposes_a_known_displacement():
    """experiments.njf_pose_dependence.unposed_ground_truth inverts the rig's own skinning: a surface
    displaced along the rest normals by d_t and posed by the same rig comes back as d_t."""
    from types import SimpleNamespace

    bench = njf_pose_dependence
    verts, faces, rig = toy_body(2)
    rot, amount = scene(5, seed=3)
    trans = torch.tensor([[0.1, -0.2, 0.3]]).expand(5, 3)
    n = vertex_normals(torch.as_tensor(verts), torch.as_tensor(faces))
    d = 0.01 * amount[:, None] * bulge(verts, rig)[None] + 0.002  # [T,N]
    posed = lbs(torch.as_tensor(verts) + n * d[..., None], torch.as_tensor(rig.weights), rot, trans,
                torch.as_tensor(rig.rest_joints), rig.parents).double().numpy()
    gt = SimpleNamespace(rotations=rot.numpy(), translation=trans.numpy(), mesh=lambda t: (posed[t], faces))
    got = bench.unposed_ground_truth(SimpleNamespace(gt=gt, T=5), verts, n.double(), rig.weights, rig, np.arange(len(verts)), batch=2)
    np.testing.assert_allclose(got, d.numpy(), atol=1e-5)


def test_study_posed_matches_find_the_same_vertices_on_the_same_surface():
    """experiments.njf_pose_dependence.posed_matches: a mesh posed by its own rig and matched against the
    same mesh posed by the same rig (1 mm off along its normals) finds each vertex itself in every frame;
    with the knee joint moved along the limb the knee's vertices slide, and only they."""
    from types import SimpleNamespace

    bench = njf_pose_dependence
    verts, faces, rig = toy_body(2)
    rot, _ = scene(4, seed=5)
    trans = torch.zeros(4, 3)
    n = vertex_normals(torch.as_tensor(verts), torch.as_tensor(faces))
    posed = lbs(torch.as_tensor(verts) + 0.001 * n, torch.as_tensor(rig.weights), rot, trans,
                torch.as_tensor(rig.rest_joints), rig.parents).numpy()
    frames = SimpleNamespace(T=4, gt=SimpleNamespace(rotations=rot.numpy(), translation=trans.numpy(),
                                                     mesh=lambda t: (posed[t], faces)))
    got = bench.posed_matches(frames, verts, rig.weights, rig, batch=3)
    np.testing.assert_array_equal(got, np.broadcast_to(np.arange(len(verts)), (4, len(verts))))
    joints = np.asarray(rig.rest_joints).copy()
    joints[2, 1] += 0.05  # the knee 5 cm along the limb: only what it bends slides
    slid = bench.posed_matches(frames, verts, rig.weights, SimpleNamespace(rest_joints=joints, parents=rig.parents), batch=3)
    off = slid != np.arange(len(verts))
    knee = np.asarray(rig.weights)[:, 2] > 0
    assert off.any() and not off[:, ~knee].any(), (off.sum(), off[:, ~knee].sum())


def test_oracle_truth_settings_swap_in_what_they_name(tmp_path):
    """experiments.njf_pose_oracle.prepare: truth_* put the ground truth's clothed rest mesh and rig in
    place of the fitted ones, and each swaps in the true poses and labels exactly as its name says."""
    from avatar.body.rig import read_rig
    from avatar.io.frames import write_frames
    from avatar.io.ply import read_ply
    from avatar.io.store import read_group, write_group
    from avatar.synth.subject import SynthConfig, generate_subject

    oracle = njf_pose_oracle
    src = tmp_path / "src"
    subject = generate_subject(SynthConfig(n_frames=4, height=32, width=32, subdivide=0))
    write_frames(src / "frames.zarr", subject)
    fitted = {"rotations": subject.gt.rotations.astype(np.float32) + 0.01,
              "translation": subject.gt.translation.astype(np.float32) + 0.02}
    write_group(src / "canonical" / "poses.zarr", fitted, {})
    inferred = {"masks": np.full_like(subject.gt.masks, 7), "normals": np.zeros_like(subject.gt.normals, dtype=np.float32)}
    write_group(src / "labels.zarr", inferred, {"normal_loss_weight": 0.1})
    _, rig, faces, canonical, _ = oracle.njf_pose_dependence.synthetic_body(subject)
    for setting, true_poses, true_labels in (("truth_all", True, True), ("truth_inferred", True, False),
                                             ("truth_fitted", False, False)):
        dst = tmp_path / setting
        oracle.prepare(src, dst, setting)
        for level in ("fine", "coarse"):
            v, f = read_ply(dst / "canonical" / f"{level}.ply")
            np.testing.assert_allclose(v, canonical.numpy(), atol=1e-6)
            np.testing.assert_array_equal(f, faces.numpy())
        np.testing.assert_allclose(read_rig(dst / "canonical" / "rig_fine.zarr").weights, rig.weights, atol=1e-6)
        poses, _ = read_group(dst / "canonical" / "poses.zarr")
        want = subject.gt.rotations if true_poses else fitted["rotations"]
        np.testing.assert_allclose(poses["rotations"], want, atol=1e-6)
        labels, attrs = read_group(dst / "labels.zarr")
        np.testing.assert_array_equal(labels["masks"], subject.gt.masks if true_labels else inferred["masks"])
        assert attrs["normal_loss_weight"] == (1.0 if true_labels else 0.1)


def test_rig_joints_study_finds_a_moved_joint(tmp_path):
    """experiments.rig_joints.measure: the true rig scores 0 mm; one major joint moved 5 cm is the
    worst major joint, at 50 mm, and the median over all joints stays 0."""
    from avatar.body.rig import Rig, write_rig
    from avatar.io.frames import write_frames
    from avatar.synth.subject import SynthConfig, generate_subject

    bench = rig_joints
    subject = generate_subject(SynthConfig(n_frames=2, height=32, width=32, subdivide=0))
    write_frames(tmp_path / "frames.zarr", subject)
    truth = bench.synthetic_body(subject)[1]
    write_rig(tmp_path / "template" / "shaped_rig.zarr", truth)
    elbow = list(truth.joint_names).index("lowerarm01.L")
    joints = np.asarray(truth.rest_joints).copy()
    joints[elbow] += [0.0, 0.03, 0.04]
    write_rig(tmp_path / "canonical" / "rig_coarse.zarr", Rig(list(truth.joint_names), truth.parents, joints, truth.weights))
    got = bench.measure(tmp_path)
    assert got["shaped"]["major_max_mm"] == pytest.approx(0, abs=1e-3)
    assert got["canonical"]["worst_major_joint"] == "lowerarm01.L"
    assert got["canonical"]["major_max_mm"] == pytest.approx(50, abs=1e-3)
    assert got["canonical"]["median_mm"] == pytest.approx(0, abs=1e-3)
