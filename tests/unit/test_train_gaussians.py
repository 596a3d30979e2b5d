"""Gaussians on a frozen NJF mesh: the model's anchoring, train_gaussians beating its start on the train
frames, resume after a kill, the 3DGS PLY export, and evaluate_rendering's protocol."""

import json
import logging
import os

import numpy as np
import pandas as pd
import pytest
import torch
from plyfile import PlyData

from avatar.body.rig import Rig, read_rig, write_rig
from avatar.render.image import psnr
from avatar.eval.rendering import evaluate_rendering, evaluation_masks
from avatar.eval.rgb_refine import VariantRenderer, composite, refine_rgb
from avatar.geometry.subdivide import subdivide
from avatar.io.frames import read_frames, write_frames
from avatar.io.gaussian_ply import read_gaussian_ply
from avatar.io.ply import read_ply, write_ply
from avatar.io.store import read_group, write_group
from avatar.models.gaussians import GaussianModel, load_gaussians
from avatar.models.njf import NJFModel, load_njf, save_njf
from avatar.render.gaussians import face_scales
from avatar.train import gaussians as gtrain
from avatar.train.canonical import prepare_mesh
from avatar.render.gaussians import render_gaussians
from avatar.train.gaussians import GaussianConfig, posed_gaussians, train_gaussians

FAST = {"iterations": 24, "hidden": 16, "w_lpips": 0.0, "checkpoint_every": 8, "log_every": 4, "lr": 0.01,
        "lr_triplane": 0.05, "upsample": 2}


@pytest.fixture(scope="module")
def subject(synthetic_subject):
    """48x48 frames (0-7 train, 8-9 test), gt labels, an untrained NJF model (J = I: LBS) on a fine mesh."""
    root, frames = synthetic_subject("gs_subject", split={"train": list(range(8)), "test": [8, 9]},
                                     n_frames=10, height=48, width=48, subdivide=0)
    tv, tf = read_ply(root / "mesh.ply")
    rig = read_rig(root / "rig.zarr")
    V, F, W, _ = prepare_mesh(tv, tf, rig, 600)
    fv, ff, fw = subdivide(V, F, levels=1, weights=W)
    write_ply(root / "fine.ply", fv.astype(np.float32), ff)
    fine_rig = Rig(rig.joint_names, rig.parents, rig.rest_joints, fw.astype(np.float32))
    write_rig(root / "rig_fine.zarr", fine_rig)
    torch.manual_seed(0)
    njf = NJFModel(fv, ff, fine_rig, resolution=8, channels=4, hidden=8, color_hidden=8)
    save_njf(root / "njf.pt", njf)
    write_group(root / "poses.zarr", {"rotations": frames.rotations, "translation": frames.translation}, {})
    return root


def njf_of(subject):
    v, f = read_ply(subject / "fine.ply")
    return load_njf(subject / "njf.pt", v, f, read_rig(subject / "rig_fine.zarr"))


def outputs(d):
    d.mkdir(parents=True, exist_ok=True)
    names = {"model": "model.pt", "ply": "canonical.ply", "curves_csv": "curves.csv", "curves_png": "curves.png",
             "report": "report.json", "checkpoint": "checkpoint.pt", "poses": "poses.zarr"}
    return {k: str(d / v) for k, v in names.items()}


def run(subject, out_dir, **overrides):
    out = outputs(out_dir)
    report = train_gaussians(subject / "frames.zarr", subject / "labels.zarr", subject / "njf.pt", subject / "fine.ply",
                             subject / "rig_fine.zarr", subject / "poses.zarr", out, {**FAST, **overrides})
    return out, report


def test_gaussians_start_on_the_faces_and_follow_the_pose(subject):
    njf = njf_of(subject)
    model = GaussianModel(njf, hidden=8, thickness=0.2)
    frames = read_frames(subject / "frames.zarr", gt=False)
    rot, trans = torch.as_tensor(frames.rotations[:2]), torch.as_tensor(frames.translation[:2])
    posed = model.posed_mesh(rot, trans)
    gs = model(rot, posed)
    tri = posed[:, njf.faces]  # [B,F,3,3]
    assert torch.allclose(gs["means"], tri.mean(2), atol=1e-6)  # zero offsets: the posed face centres
    assert torch.allclose(gs["scales"], face_scales(posed, njf.faces, 0.2), atol=1e-7)
    # The Gaussian's local z (third rotation column) is the posed face normal, for every frame.
    from avatar.geometry.rotations import quaternion_to_matrix

    n = torch.nn.functional.normalize(torch.linalg.cross(tri[..., 1, :] - tri[..., 0, :], tri[..., 2, :] - tri[..., 0, :]), dim=-1)
    assert torch.allclose(quaternion_to_matrix(gs["quats"])[..., 2], n, atol=1e-4)
    # Offsets are expressed in the face frame, so they turn with the face.
    with torch.no_grad():
        model.head.out.bias[:3] = torch.tensor([0.0, 0.0, 1.0])
    gs = model(rot, posed)
    d = (gs["means"] - tri.mean(2)) / model.face_size[:, None]
    assert torch.allclose(d, n, atol=1e-4)
    # Colours are the colour field at the face latents, with the posed face normals.
    _, c = model.color(model.latent(), n)
    assert torch.allclose(gs["colors"], c, atol=1e-6)
    # A held appearance (test-time refinement) reproduces the Gaussians at its own pose and, at another
    # pose, keeps offsets, log-scales and colours while the Gaussians follow the mesh.
    again = model(rot, posed, held=gs)
    assert all(torch.allclose(again[k], gs[k]) for k in gs)
    moved = model(rot, posed + torch.tensor([0.1, 0.0, 0.0]), held=gs)
    assert torch.allclose(moved["means"], gs["means"] + torch.tensor([0.1, 0.0, 0.0]), atol=1e-6)
    assert moved["colors"] is gs["colors"] and moved["offsets"] is gs["offsets"]
    # Refined appearance tri-planes (3x the texels a side) hold the same features: the same colours at step 0.
    # `size` scales the in-plane extent only (the normal one stays `thickness` times the face's).
    small = GaussianModel(njf, hidden=8, thickness=0.2, size=0.5)
    assert torch.allclose(small(rot, posed)["scales"], face_scales(posed, njf.faces, 0.2) * torch.tensor([0.5, 0.5, 1.0]),
                          atol=1e-7)
    finer = GaussianModel(njf, hidden=8, thickness=0.2, upsample=3)
    assert finer.encoder.planes.shape[-1] == 3 * (njf.encoder.resolution - 1) + 1
    assert torch.allclose(finer(rot, posed)["colors"], model.color(model.latent(), n)[1], atol=1e-5)


def test_inset_sinks_the_layer_and_is_learned_from_the_silhouette(subject):
    """The inset d moves every mean by -d a_f along its face normal (0 at the start); trained on the coverage
    term alone against the coverage of the same layer sunk by 2 face sizes, it is recovered from 0."""
    from avatar.geometry.rotations import quaternion_to_matrix

    njf = njf_of(subject)
    model = GaussianModel(njf, hidden=8, supersample=2)
    frames = read_frames(subject / "frames.zarr", gt=False)
    ids = np.arange(2)
    rot, trans = torch.as_tensor(frames.rotations[ids]), torch.as_tensor(frames.translation[ids])
    posed = model.posed_mesh(rot, trans)
    assert model.inset.item() == 0.0
    with torch.no_grad():
        on_surface = model(rot, posed)
        model.inset.fill_(0.7)
        sunk = model(rot, posed)
    n = quaternion_to_matrix(on_surface["quats"])[..., 2]
    assert torch.allclose(sunk["means"], on_surface["means"] - 0.7 * model.face_size[:, None] * n, atol=1e-6)
    assert torch.equal(sunk["scales"], on_surface["scales"]) and torch.equal(sunk["colors"], on_surface["colors"])

    K, w2c = torch.as_tensor(frames.K[ids]), torch.as_tensor(frames.world_to_cam[ids])
    with torch.no_grad():
        model.inset.fill_(2.0)
        target = render_gaussians(model(rot, posed), K, w2c, frames.H, frames.W, supersample=2)["alpha"]
        model.inset.fill_(0.0)
    shape = njf.deform(rot).detach()
    poses = gtrain.TrainPoses(rot, trans, read_rig(subject / "rig_fine.zarr"))
    images = torch.as_tensor(frames.images[ids], dtype=torch.float32) / 255.0
    weights = {f"w_{t}": 0.0 for t in gtrain.TERMS if t not in ("mask", "pose")}
    trainer = gtrain.GaussianTrainer(model, gtrain.GaussianConfig(**{**weights, "w_mask": 1.0}), images, target, K, w2c,
                                     shape, poses, None)
    opt = torch.optim.Adam([model.inset], lr=0.1)
    for _ in range(60):
        opt.zero_grad()
        trainer.step(torch.tensor([[0, 1]]), torch.zeros(2, 3))["mask"].backward()
        opt.step()
    assert model.inset.item() == pytest.approx(2.0, abs=0.3)


def test_gaussian_files_round_trip_and_older_files_load_on_the_surface(subject, tmp_path):
    """save_gaussians / load_gaussians keep the learned inset; a file written before the inset existed (no
    "inset" entry) loads with the layer on the surface, as it was trained; a file with an entry the model
    does not know is refused."""
    from avatar.models.gaussians import save_gaussians

    njf = njf_of(subject)
    model = GaussianModel(njf, hidden=8)
    with torch.no_grad():
        model.inset.fill_(0.8)
    save_gaussians(tmp_path / "gs.pt", model)
    assert load_gaussians(tmp_path / "gs.pt", njf).inset.item() == pytest.approx(0.8)
    blob = torch.load(tmp_path / "gs.pt", weights_only=True)
    del blob["state_dict"]["inset"]
    torch.save(blob, tmp_path / "old.pt")
    assert load_gaussians(tmp_path / "old.pt", njf).inset.item() == 0.0
    blob["state_dict"]["unknown"] = torch.zeros(())
    torch.save(blob, tmp_path / "bad.pt")
    with pytest.raises(ValueError, match="state dict mismatch"):
        load_gaussians(tmp_path / "bad.pt", njf)


def test_canonical_and_posed_exports_are_the_model_at_rest_and_at_the_frame(subject, tmp_path):
    """export_canonical_gaussians and export_posed_gaussians (rules export_gaussians and
    export_gaussians_frame): the model at the rest pose, and at one frame's poses, in the 3DGS layout."""
    from avatar.models.gaussians import save_gaussians

    njf = njf_of(subject)
    save_gaussians(tmp_path / "gs.pt", GaussianModel(njf, hidden=8))
    args = (tmp_path / "gs.pt", subject / "njf.pt", subject / "fine.ply", subject / "rig_fine.zarr")
    gtrain.export_canonical_gaussians(*args, tmp_path / "canonical.ply")
    gtrain.export_posed_gaussians(*args, subject / "frames.zarr", subject / "poses.zarr", 3, tmp_path / "frame.ply")
    model = load_gaussians(tmp_path / "gs.pt", njf).eval()
    frames = read_frames(subject / "frames.zarr", gt=False)
    expected = {"canonical.ply": gtrain.canonical_gaussians(model),
                "frame.ply": posed_gaussians(model, torch.as_tensor(frames.rotations[3:4]),
                                             torch.as_tensor(frames.translation[3:4]))}
    for name, ref in expected.items():
        np.testing.assert_allclose(read_gaussian_ply(tmp_path / name)["means"], ref["means"], atol=1e-5, err_msg=name)


def test_posed_export_checks_the_frame_before_loading_anything(tmp_path):
    """A frame outside frames.zarr fails with the key, the frame and the count before any model file is
    read (none exists here) or the PLY is written: the job-time check, when frames.zarr was not there
    yet as the DAG was built (tests/workflow/test_workflow.py::test_export_frame_out_of_range_fails_before_any_job)."""
    from tests.helpers.frames import make_frames

    write_frames(tmp_path / "frames.zarr", make_frames(T=3, gt=False))
    missing = [tmp_path / name for name in ("gs.pt", "njf.pt", "fine.ply", "rig.zarr")]
    with pytest.raises(ValueError, match=r"gaussians.export_frame: frame 3 is outside .*frames.zarr's 3 frames"):
        gtrain.export_posed_gaussians(*missing, tmp_path / "frames.zarr", None, 3, tmp_path / "frame.ply")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["frames.zarr"]


def test_train_gaussians_beats_its_start_and_exports(subject, tmp_path):
    out, report = run(subject, tmp_path / "a")
    assert report["lpips"].startswith("off") and report["gaussians"] == len(read_ply(subject / "fine.ply")[1])
    njf = njf_of(subject)
    trained = load_gaussians(out["model"], njf)
    assert trained.config["supersample"] == GaussianConfig().supersample == 2  # drawn as trained, 2 x 2 samples
    start = GaussianModel(njf, hidden=16)
    frames = read_frames(subject / "frames.zarr", gt=True)
    ids = frames.split["train"]
    rot, trans = torch.as_tensor(frames.rotations[ids]), torch.as_tensor(frames.translation[ids])
    K, w2c = torch.as_tensor(frames.K[ids]), torch.as_tensor(frames.world_to_cam[ids])
    m = torch.as_tensor(frames.gt.masks[ids] / 255.0, dtype=torch.float32)
    target = torch.as_tensor(frames.images[ids] / 255.0, dtype=torch.float32) * m[..., None]
    scores = []
    with torch.no_grad():
        for model in (start, trained):
            posed = model.posed_mesh(rot, trans)
            o = render_gaussians(model(rot, posed), K, w2c, frames.H, frames.W, supersample=model.config["supersample"])
            scores.append(psnr(o["color"].clamp(0, 1), target).mean().item())
    assert scores[1] > scores[0] + 1.0, scores
    # The canonical PLY is the model at the rest pose, in the reference 3DGS layout.
    ply = PlyData.read(out["ply"])
    names = [p.name for p in ply["vertex"].properties]
    assert names[:9] == ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"] and names[-8:] == [
        "opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
    back = read_gaussian_ply(out["ply"])
    ref = posed_gaussians(trained, torch.zeros(1, njf.rest_joints.shape[0], 3), torch.zeros(1, 3))
    for k in ("means", "scales", "opacities", "colors"):
        assert np.allclose(back[k], ref[k], atol=1e-5, rtol=1e-4), k
    sign = np.sign((back["quats"] * ref["quats"]).sum(1, keepdims=True))  # q and -q are the same rotation
    assert np.allclose(back["quats"] * sign, ref["quats"] / np.linalg.norm(ref["quats"], axis=1, keepdims=True), atol=1e-5)
    assert not (tmp_path / "a" / "checkpoint.pt").exists()
    assert json.loads((tmp_path / "a" / "report.json").read_text())["geometry"] == "frozen njf_fine"


def test_train_pose_corrections_undo_a_known_misalignment(subject, tmp_path):
    """Train poses shifted by a different 3 cm per frame (~1.5 px): learned with the Gaussians (lr_pose > 0,
    ~6 steps per frame here), the corrections move the written train poses toward the truth and the RGB
    loss ends lower than with the shifted poses held."""
    frames = read_frames(subject / "frames.zarr", gt=False)
    train = np.asarray(frames.split["train"])
    shift = np.zeros_like(frames.translation)
    shift[train, :2] = 0.03 * np.where(np.random.default_rng(1).random((len(train), 2)) < 0.5, -1.0, 1.0)
    write_group(tmp_path / "shifted.zarr", {"rotations": frames.rotations, "translation": frames.translation + shift}, {})
    runs = {}
    for lr_pose in (0.0, 0.01):
        out = outputs(tmp_path / f"lr{lr_pose}")
        report = train_gaussians(subject / "frames.zarr", subject / "labels.zarr", subject / "njf.pt", subject / "fine.ply",
                                 subject / "rig_fine.zarr", tmp_path / "shifted.zarr", out,
                                 {**FAST, "w_residual": 0.0, "lr_pose": lr_pose, "pose_joints": "root", "w_trans": 0.0})
        fitted, _ = read_group(out["poses"])
        err = np.abs(fitted["translation"] - frames.translation)[train, :2].mean()
        rgb = pd.read_csv(out["curves_csv"])["rgb"].iloc[-3:].mean()
        runs[lr_pose] = (err, rgb, report["train_poses"])
    (err0, rgb0, how0), (err1, rgb1, how1) = runs[0.0], runs[0.01]
    assert err0 == pytest.approx(0.03, rel=1e-4) and how0 == "as given" and how1 == "corrected with the Gaussians"
    assert err1 < 0.9 * err0 and rgb1 < 0.95 * rgb0, runs


def test_align_train_poses_undoes_a_known_misalignment(subject, tmp_path):
    """Frames rendered by the frozen NJF variant's mesh colours at the true poses; the train poses
    shifted by a different 6 cm per frame (~3 px): align_train_poses (coarse to fine, root only) moves
    them toward the truth, lowers the RGB + mask loss at every level and leaves the test rows as given;
    with 0 iterations it writes the poses unchanged."""
    from dataclasses import replace

    from avatar.eval.rgb_refine import align_train_poses

    frames = read_frames(subject / "frames.zarr", gt=False)
    paths = {"model": str(subject / "njf.pt"), "mesh": str(subject / "fine.ply"), "rig": str(subject / "rig_fine.zarr")}
    render = VariantRenderer("njf", paths, "njf_fine", "cpu")
    with torch.no_grad():
        rgb, alpha = render(torch.as_tensor(frames.rotations), torch.as_tensor(frames.translation),
                            torch.as_tensor(frames.K), torch.as_tensor(frames.world_to_cam), frames.H, frames.W)
    images = (composite(rgb, alpha, torch.ones(3)).numpy() * 255 + 0.5).astype(np.uint8)
    write_frames(tmp_path / "frames.zarr", replace(frames, images=images))
    write_group(tmp_path / "labels.zarr", {"masks": (alpha.numpy() > 0.5).astype(np.uint8) * 255}, {})
    train, test = np.asarray(frames.split["train"]), np.asarray(frames.split["test"])
    shift = np.zeros_like(frames.translation)
    shift[train, :2] = 0.06 * np.where(np.random.default_rng(2).random((len(train), 2)) < 0.5, -1.0, 1.0)
    write_group(tmp_path / "shifted.zarr", {"rotations": frames.rotations, "translation": frames.translation + shift}, {})
    refinement = {"lr_pose": 0.01, "pose_joints": "root", "w_trans": 0.0, "batch_frames": 4}
    out = {}
    for iterations in (0, 10):
        out[iterations] = tmp_path / f"aligned{iterations}.zarr"
        summary = align_train_poses(tmp_path / "frames.zarr", tmp_path / "labels.zarr", paths, tmp_path / "shifted.zarr",
                                    out[iterations], {"variant": "njf_fine", "iterations": iterations,
                                                      "scales": [0.5, 1.0]}, refinement)
    off, _ = read_group(out[0])
    aligned, attrs = read_group(out[10])
    assert np.array_equal(off["translation"], frames.translation + shift) and np.array_equal(off["rotations"], frames.rotations)
    err = lambda t: np.abs(t - frames.translation)[train, :2].mean()  # noqa: E731
    assert err(aligned["translation"]) < 0.25 * err(frames.translation + shift), err(aligned["translation"])
    assert np.array_equal(aligned["translation"][test], frames.translation[test])
    assert attrs["alignment"]["aligned_frames"] == train.tolist() and len(summary["levels"]) == 2
    assert all(lv["loss_after"] < lv["loss_before"] for lv in summary["levels"]), summary


class _ConstantResidual:
    """A residual flow estimator stub: the same fraction `c` of the image width everywhere (pixels [P,H,W,2])."""

    def __init__(self, c: float):
        self.c = c

    def residual_batch(self, prev, nxt, flow):
        return torch.full_like(flow, self.c * flow.shape[2])


def test_residual_flow_term_is_resolution_independent(subject):
    """The residual flow is measured in normalised image coordinates (as the NJF stages): a residual of the
    same fraction of the image weighs the same at 48 and 24 pixels, w * 2c per component."""
    from avatar.io.video import scale_intrinsics
    from avatar.reconstruction.frames import scaled_images

    njf = njf_of(subject)
    model = GaussianModel(njf, hidden=8)
    frames = read_frames(subject / "frames.zarr", gt=False)
    ids = np.arange(4)
    rot, trans = torch.as_tensor(frames.rotations[ids]), torch.as_tensor(frames.translation[ids])
    shape = njf.deform(rot).detach()
    poses = gtrain.TrainPoses(rot, trans, read_rig(subject / "rig_fine.zarr"))
    w2c = torch.as_tensor(frames.world_to_cam[ids])
    cfg = gtrain.GaussianConfig(w_residual=20.0, w_lpips=0.0)
    pairs = torch.tensor([[0, 1], [2, 3]])
    terms = []
    for size in (48, 24):
        K = torch.as_tensor(scale_intrinsics(frames.K[ids], (frames.H, frames.W), (size, size)), dtype=torch.float32)
        images = scaled_images(frames.images[ids], size, size, "cpu")
        masks = torch.ones(len(ids), size, size)
        trainer = gtrain.GaussianTrainer(model, cfg, images, masks, K, w2c, shape, poses, _ConstantResidual(0.01))
        with torch.no_grad():
            terms.append(trainer.step(pairs, torch.zeros(4, 3))["residual"].item())
    assert terms[0] == pytest.approx(terms[1], rel=1e-5) and terms[0] == pytest.approx(20.0 * 2 * 0.02, rel=1e-5), terms


def test_coverage_term_is_the_alpha_mask_l1(subject):
    """w_mask |alpha - mask|_1 (mean over pixels): against an empty mask it is w_mask times the mean coverage
    and pushes every opacity down; against a full mask, w_mask times the mean uncovered fraction."""
    njf = njf_of(subject)
    model = GaussianModel(njf, hidden=8, opacity=0.5)
    frames = read_frames(subject / "frames.zarr", gt=False)
    ids = np.arange(2)
    rot, trans = torch.as_tensor(frames.rotations[ids]), torch.as_tensor(frames.translation[ids])
    shape = njf.deform(rot).detach()
    poses = gtrain.TrainPoses(rot, trans, read_rig(subject / "rig_fine.zarr"))
    K, w2c = torch.as_tensor(frames.K[ids]), torch.as_tensor(frames.world_to_cam[ids])
    images = torch.as_tensor(frames.images[ids], dtype=torch.float32) / 255.0
    cfg = gtrain.GaussianConfig(w_mask=3.0, w_lpips=0.0, w_residual=0.0)
    with torch.no_grad():
        alpha = render_gaussians(model(rot, njf.skin(shape, rot, trans)), K, w2c, frames.H, frames.W)["alpha"]
    assert 0.01 < alpha.mean() < 0.99
    pairs = torch.tensor([[0, 1]])
    for fill, expected in ((0.0, alpha.mean()), (1.0, (1.0 - alpha).mean())):
        masks = torch.full((2, frames.H, frames.W), fill)
        trainer = gtrain.GaussianTrainer(model, cfg, images, masks, K, w2c, shape, poses, None)
        model.zero_grad()
        term = trainer.step(pairs, torch.zeros(2, 3))["mask"]
        assert term.item() == pytest.approx(3.0 * expected.item(), rel=1e-4)
        term.backward()
        grad = model.opacity_logit.grad[model.opacity_logit.grad != 0]
        assert len(grad) > 0 and bool((grad > 0).all() if fill == 0.0 else (grad < 0).all())


def kill_after_renders(monkeypatch, n: int):
    """Make train_gaussians die (KeyboardInterrupt, as a kill) at its (n+1)-th render; returns the real
    render_gaussians to put back."""
    calls = {"n": 0}
    real = gtrain.render_gaussians

    def dying(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] > n:
            raise KeyboardInterrupt("killed")
        return real(*args, **kwargs)

    monkeypatch.setattr(gtrain, "render_gaussians", dying)
    return real


def test_killed_training_resumes_from_checkpoint(subject, tmp_path, monkeypatch):
    full, _ = run(subject, tmp_path / "full", iterations=12, w_residual=0.0, lr_pose=0.01)
    real = kill_after_renders(monkeypatch, 10)
    with pytest.raises(KeyboardInterrupt):
        run(subject, tmp_path / "resumed", iterations=12, w_residual=0.0, lr_pose=0.01)
    assert torch.load(tmp_path / "resumed" / "checkpoint.pt", weights_only=True)["iteration"] == 8
    assert not (tmp_path / "resumed" / "model.pt").exists()
    monkeypatch.setattr(gtrain, "render_gaussians", real)
    resumed, _ = run(subject, tmp_path / "resumed", iterations=12, w_residual=0.0, lr_pose=0.01)
    a, b = read_gaussian_ply(full["ply"]), read_gaussian_ply(resumed["ply"])
    for k in a:
        assert np.allclose(a[k], b[k], atol=1e-5), k
    pa, pb = read_group(full["poses"])[0], read_group(resumed["poses"])[0]
    assert np.allclose(pa["rotations"], pb["rotations"], atol=1e-6) and np.allclose(pa["translation"], pb["translation"], atol=1e-6)


def test_checkpoint_is_kept_when_the_njf_model_is_rewritten_with_identical_weights(subject, tmp_path, monkeypatch,
                                                                                   caplog):
    """Killed after its checkpoint at step 8; then an upstream rerun writes the same NJF weights again (a new
    save to another path, moved onto the input: a new file and mtime, the same content). The rerun resumes
    at step 8 instead of starting over."""
    njf_path = tmp_path / "njf_fine" / "model.pt"
    njf_path.parent.mkdir()
    save_njf(njf_path, njf_of(subject))
    out = outputs(tmp_path / "gaussians")

    def train():
        return train_gaussians(subject / "frames.zarr", subject / "labels.zarr", njf_path, subject / "fine.ply",
                               subject / "rig_fine.zarr", subject / "poses.zarr", out,
                               {**FAST, "iterations": 12, "w_residual": 0.0})

    real = kill_after_renders(monkeypatch, 10)
    with pytest.raises(KeyboardInterrupt):
        train()
    monkeypatch.setattr(gtrain, "render_gaussians", real)
    before = njf_path.read_bytes(), njf_path.stat().st_mtime_ns
    rerun = tmp_path / "rerun" / "model.pt"
    save_njf(rerun, njf_of(subject))
    os.utime(rerun, ns=(before[1] + 10**9, before[1] + 10**9))
    os.replace(rerun, njf_path)
    assert njf_path.stat().st_mtime_ns != before[1] and njf_path.read_bytes() == before[0]  # byte-stable writer

    with caplog.at_level(logging.INFO, logger="avatar.train.checkpoint"):
        train()
    said = [r.getMessage() for r in caplog.records]
    assert any(m.startswith("train_gaussians: resuming from") and m.endswith("at iteration 8") for m in said), said
    assert not any("not resuming" in m for m in said), said


def test_composite_over_the_background():
    rgb = torch.tensor([[[[0.5, 0.0, 0.0]]]])  # premultiplied by alpha 0.5
    out = composite(rgb, torch.tensor([[[0.5]]]), torch.tensor([0.0, 1.0, 1.0]))
    assert torch.allclose(out, torch.tensor([[[[0.5, 0.5, 0.5]]]]))


def test_rendering_masks_fall_back_to_the_labels(subject):
    """Without ground truth (a real video) images are measured inside the label masks, and the table says so."""
    gt_masks, source = evaluation_masks(read_frames(subject / "frames.zarr", gt=True), subject / "labels.zarr")
    assert source == "gt"
    masks, source = evaluation_masks(read_frames(subject / "frames.zarr", gt=False), subject / "labels.zarr")
    labels, _ = read_group(subject / "labels.zarr")
    assert source == "labels" and np.array_equal(masks, labels["masks"])
    assert masks.shape == gt_masks.shape


def test_evaluate_rendering_rows_and_images(subject, tmp_path):
    out, _ = run(subject, tmp_path / "gs", iterations=2)
    paths = {"model": str(subject / "njf.pt"), "mesh": str(subject / "fine.ply"), "rig": str(subject / "rig_fine.zarr")}
    mesh = evaluate_rendering(subject / "frames.zarr", subject / "labels.zarr", "njf", paths, "njf_fine",
                              subject / "poses.zarr", tmp_path / "mesh.csv", options={"rgb_iterations": 2})
    ours = evaluate_rendering(subject / "frames.zarr", subject / "labels.zarr", "gaussians",
                              {**paths, "gaussians": out["model"]}, "ours", subject / "poses.zarr",
                              tmp_path / "ours.csv", tmp_path / "images", options={"rgb_iterations": 2})
    for table in (mesh, ours):
        assert list(table["split"]) == ["train"] * 8 + ["test"] * 2
        assert (table["mask_source"] == "gt").all() and table["lpips"].isna().all()
        assert np.isfinite(table["psnr"]).all() and table["ssim"].between(-1, 1).all()
    assert pd.read_csv(tmp_path / "ours.csv").shape == (10, 7)
    assert sorted(p.name for p in (tmp_path / "images").iterdir()) == ["0008.png", "0009.png"]
    # The same model as the animation avatar `ours`: njf_fine's posing, these Gaussians.
    from avatar.reconstruction import load_avatar

    avatar = load_avatar("gaussians", **paths, gaussians=out["model"])
    frames = read_frames(subject / "frames.zarr", gt=False)
    rot, trans = frames.rotations[:2], frames.translation[:2]
    splats = avatar.splats(rot, torch.as_tensor(avatar.posed(rot, trans)))
    ref = posed_gaussians(load_gaussians(out["model"], njf_of(subject)), torch.as_tensor(rot[1:2]), torch.as_tensor(trans[1:2]))
    assert avatar.kind == "gaussians" and splats["means"].shape == (2, len(avatar.faces), 3)
    for k in ("means", "scales", "opacities"):
        assert np.allclose(splats[k][1].numpy() if k != "opacities" else splats[k].numpy(), ref[k], atol=1e-5), k


def test_rgb_refinement_recovers_a_shifted_pose(subject, tmp_path):
    out, _ = run(subject, tmp_path / "gs", iterations=2)
    paths = {"model": str(subject / "njf.pt"), "mesh": str(subject / "fine.ply"), "rig": str(subject / "rig_fine.zarr"),
             "gaussians": out["model"]}
    render = VariantRenderer("gaussians", paths, "ours", "cpu")
    frames = read_frames(subject / "frames.zarr", gt=True)
    ids = np.array([8, 9])
    masks = torch.as_tensor(frames.gt.masks[ids] / 255.0, dtype=torch.float32)
    shifted = frames.translation[ids] + np.array([0.04, 0.0, 0.0], np.float32)
    rot, trans, info = refine_rgb(render, frames, ids, frames.rotations[ids], shifted, masks, frames.H, frames.W,
                                  torch.ones(3), {"lr_pose": 0.005, "pose_joints": "root", "w_trans": 0.0}, 15,
                                  (0.25, 0.5, 1.0))
    err_before = np.abs(shifted - frames.translation[ids])[:, 0]
    err_after = np.abs(trans - frames.translation[ids])[:, 0]
    assert np.all(np.array(info["loss_after"]) < np.array(info["loss_before"])), info
    assert np.all(err_after < 0.6 * err_before), (err_before, err_after)


def test_rgb_refinement_takes_its_steps_per_level(subject):
    from avatar.eval.rendering import RenderingConfig

    paths = {"model": str(subject / "njf.pt"), "mesh": str(subject / "fine.ply"), "rig": str(subject / "rig_fine.zarr")}
    render = VariantRenderer("njf", paths, "njf_fine", "cpu")
    frames = read_frames(subject / "frames.zarr", gt=True)
    ids = np.array([8, 9])
    masks = torch.as_tensor(frames.gt.masks[ids] / 255.0, dtype=torch.float32)
    shifted = frames.translation[ids] + np.array([0.04, 0.0, 0.0], np.float32)
    refinement = {"lr_pose": 0.005, "pose_joints": "root", "w_trans": 0.0}
    _, trans, info = refine_rgb(render, frames, ids, frames.rotations[ids], shifted, masks, frames.H, frames.W,
                                torch.ones(3), refinement, [0, 8], (0.5, 1.0))
    coarse, fine = info["levels"]
    assert np.allclose(coarse["loss_after"], coarse["loss_before"], rtol=1e-5)  # no step at the first level
    assert np.all(np.array(fine["loss_after"]) < np.array(fine["loss_before"]))
    assert np.all(np.abs(trans - frames.translation[ids])[:, 0] < 0.04)
    with pytest.raises(ValueError, match="one per level"):
        refine_rgb(render, frames, ids, frames.rotations[ids], shifted, masks, frames.H, frames.W, torch.ones(3),
                   refinement, [4], (0.5, 1.0))
    assert RenderingConfig.from_dict({"rgb_iterations": 4}).rgb_iterations == (4, 4, 4)
    assert RenderingConfig.from_dict({"rgb_iterations": [0, 0, 0]}).rgb_iterations == (0, 0, 0)
    with pytest.raises(ValueError, match="rendering.rgb_iterations"):
        RenderingConfig.from_dict({"rgb_iterations": [6, 30]})


def test_coarse_to_fine_rgb_refinement_beats_one_scale(subject, tmp_path):
    """Gaussians with a random colour per face (texture as fine as the faces) render the target at the true
    pose; from a root shifted by ~5 pixels, 3 levels x 4 steps (images area-averaged at the coarse levels)
    end closer to the truth than 12 steps at the full resolution, whose RGB loss is dominated by the
    texture's pixel-scale ripples."""
    from types import SimpleNamespace

    from avatar.io.video import scale_intrinsics
    from avatar.models.gaussians import save_gaussians

    class RandomColors(torch.nn.Module):  # a colour field with an independent random colour per face
        def __init__(self, n):
            super().__init__()
            self.register_buffer("c", torch.rand(n, 3, generator=torch.Generator().manual_seed(0)))

        def forward(self, z, normals):  # [F,D], [B,F,3] -> c_b [F,3], c [B,F,3]
            return self.c, self.c.expand(normals.shape[0], -1, -1)

    save_gaussians(tmp_path / "gs.pt", GaussianModel(njf_of(subject), hidden=8, antialiased=True))
    paths = {"model": str(subject / "njf.pt"), "mesh": str(subject / "fine.ply"), "rig": str(subject / "rig_fine.zarr"),
             "gaussians": str(tmp_path / "gs.pt")}
    render = VariantRenderer("gaussians", paths, "ours", "cpu")
    render.gaussians.color = RandomColors(len(render.gaussians.faces))
    frames = read_frames(subject / "frames.zarr", gt=False)
    ids, H, W = np.array([8, 9]), 96, 96
    K = scale_intrinsics(frames.K, (frames.H, frames.W), (H, W)).astype(np.float32)
    rot, trans = frames.rotations[ids], frames.translation[ids]
    f32 = dict(dtype=torch.float32)
    with torch.no_grad():
        rgb, alpha = render(torch.as_tensor(rot), torch.as_tensor(trans), torch.as_tensor(K[ids]),
                            torch.as_tensor(frames.world_to_cam[ids], **f32), H, W)
    images = np.zeros((frames.T, H, W, 3), np.uint8)
    images[ids] = (composite(rgb, alpha, torch.ones(3)).numpy() * 255 + 0.5).astype(np.uint8)
    target = SimpleNamespace(images=images, K=K, world_to_cam=frames.world_to_cam, H=H, W=W)
    shifted = trans + np.array([0.08, -0.06, 0.0], np.float32)  # ~ 5 px at 96 px
    refinement = {"lr_pose": 0.01, "pose_joints": "root", "w_trans": 0.0, "w_pose": 0.0}
    errors = {}
    for scales in ([1.0], [0.25, 0.5, 1.0]):
        _, out, info = refine_rgb(render, target, ids, rot, shifted, alpha.clamp(0, 1), H, W, torch.ones(3), refinement,
                                  12 if len(scales) == 1 else 4, scales, w_mask=0.0)
        errors[len(scales)] = np.linalg.norm((out - trans)[:, :2], axis=1).mean()
        assert len(info["levels"]) == len(scales)
    start = np.linalg.norm((shifted - trans)[:, :2], axis=1).mean()
    assert errors[3] < 0.5 * start and errors[3] < 0.6 * errors[1], (start, errors)


def test_unknown_gaussian_settings_are_rejected():
    from avatar.train.gaussians import GaussianConfig

    with pytest.raises(ValueError, match=r"unknown settings \['w_rbg'\]"):
        GaussianConfig.from_dict({"w_rbg": 1.0})
