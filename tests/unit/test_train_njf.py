"""train_njf on a tiny synthetic subject: it beats its baseline on held-out frames, resumes after a kill,
the fine stage builds on the coarse encoder, and only train frames are read."""

import json
import logging
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from avatar.body.lbs import lbs
from avatar.body.rig import Rig, read_rig, write_rig
from avatar.geometry.subdivide import subdivide
from avatar.io.frames import read_frames
from avatar.io.pt import read_pt
from avatar.io.ply import read_ply, write_ply
from avatar.io.store import read_group, write_group
from avatar.models.njf import load_njf
from avatar.render.mesh import render_mesh
from avatar.train import njf
from avatar.train.canonical import prepare_mesh
from avatar.train.losses import mask_loss, normal_loss
from avatar.reconstruction.frames import consecutive_pairs, scaled_images
from avatar.train.njf import NJFConfig, sample_pairs, train_njf

REPO = Path(__file__).resolve().parents[2]

# Small and quick: 64x64 frames, a 1500-face coarse mesh, no LPIPS. The canonical mesh here is the
# unfitted template (far from the subject), so the shape priors are weaker than the stage's defaults,
# which expect a fitted canonical mesh.
FAST = {"iterations": 40, "batch_pairs": 1, "hidden": 32, "color_hidden": 32, "resolution": 16, "channels": 8,
        "w_lpips": 0.0, "checkpoint_every": 4, "log_every": 2, "lr": 0.005, "lr_triplane": 0.05,
        "w_sdf": 0.1}


@pytest.fixture(scope="module")
def subject(synthetic_subject):
    """frames (frames 0-9 train, 10-13 test), labels from gt, the remeshed template as canonical mesh."""
    root, frames = synthetic_subject("njf_subject", split={"train": list(range(10)), "test": list(range(10, 14))},
                                     n_frames=14, height=64, width=64, subdivide=0)
    tv, tf = read_ply(root / "mesh.ply")
    rig = read_rig(root / "rig.zarr")
    V, F, W, _ = prepare_mesh(tv, tf, rig, 1500)
    write_ply(root / "coarse.ply", V, F)
    write_rig(root / "rig_coarse.zarr", Rig(rig.joint_names, rig.parents, rig.rest_joints, W))
    fv, ff, fw = subdivide(V, F, levels=1, weights=W)
    write_ply(root / "fine.ply", fv.astype(np.float32), ff)
    write_rig(root / "rig_fine.zarr", Rig(rig.joint_names, rig.parents, rig.rest_joints, fw.astype(np.float32)))
    write_group(root / "poses.zarr", {"rotations": frames.rotations, "translation": frames.translation}, {})
    return root


def outputs(d):
    d.mkdir(parents=True, exist_ok=True)
    names = {"model": "model.pt", "mesh": "mesh.ply", "curves_csv": "curves.csv", "curves_png": "curves.png",
             "report": "report.json", "checkpoint": "checkpoint.pt"}
    return {k: str(d / v) for k, v in names.items()}


def inputs(subject, stage="coarse") -> list[str]:
    """train_njf's input paths for `stage`: frames, labels, mesh, rig, poses, SDF mesh."""
    mesh = "coarse" if stage == "coarse" else "fine"
    return [str(subject / n) for n in ("frames.zarr", "labels.zarr", f"{mesh}.ply", f"rig_{mesh}.zarr", "poses.zarr",
                                       "coarse.ply")]


def run(subject, out_dir, stage="coarse", coarse=None, **overrides):
    out = outputs(out_dir)
    report = train_njf(*inputs(subject, stage), out, {**FAST, **overrides}, stage=stage, coarse=coarse,
                       variant=f"test_{stage}")
    return out, report


def held_out_losses(subject, posed_fn, faces):
    """Mean mask L1 and normal loss of posed_fn(rotations, translation) on the test frames, against the labels."""
    frames = read_frames(subject / "frames.zarr", gt=False)
    labels, _ = read_group(subject / "labels.zarr")
    ids = frames.split["test"]
    rot = torch.as_tensor(frames.rotations[ids])
    trans = torch.as_tensor(frames.translation[ids])
    with torch.no_grad():
        posed = posed_fn(rot, trans)
        out = render_mesh(posed, faces, torch.as_tensor(frames.K[ids]), torch.as_tensor(frames.world_to_cam[ids]),
                          frames.H, frames.W)
    masks = torch.as_tensor(labels["masks"][ids]).float() / 255
    normals = torch.as_tensor(labels["normals"][ids])
    valid = (masks > 0.5) & (out["face_id"] >= 0)
    return mask_loss(out["mask"], masks).item(), normal_loss(out["normals"], normals, valid).item()


@pytest.fixture(scope="module")
def coarse_run(subject, tmp_path_factory):
    return run(subject, tmp_path_factory.mktemp("coarse"))


def test_coarse_stage_beats_canonical_lbs_on_held_out_frames(subject, coarse_run):
    out, report = coarse_run
    verts, faces = read_ply(subject / "coarse.ply")
    rig = read_rig(subject / "rig_coarse.zarr")
    v, f = torch.as_tensor(verts), torch.as_tensor(faces)
    w, joints = torch.as_tensor(rig.weights), torch.as_tensor(rig.rest_joints)
    baseline = held_out_losses(subject, lambda r, t: lbs(v, w, r, t, joints, rig.parents), f)
    model = load_njf(out["model"], verts, faces, rig)
    learned = held_out_losses(subject, lambda r, t: model.posed(r, t)[0], f)
    assert learned[0] < 0.97 * baseline[0], (learned, baseline)  # silhouettes of unseen frames
    assert learned[1] < baseline[1], (learned, baseline)  # normals of unseen frames
    after, before = report["train_label_losses_after"], report["train_label_losses_before"]
    assert after["mask_l1"] < before["mask_l1"]
    saved = json.loads(open(out["report"]).read())
    assert saved["train_frames"] == 10 and saved["pairs"] == 9 and saved["lpips"].startswith("off")
    mesh_v, mesh_f = read_ply(out["mesh"])
    assert mesh_v.shape == verts.shape and np.array_equal(mesh_f, faces)
    assert not np.allclose(mesh_v, verts)  # the deformed canonical mesh, not the input
    assert not Path(out["checkpoint"]).exists()  # removed once the stage is done


def test_fine_stage_builds_on_frozen_coarse_encoder(subject, coarse_run, tmp_path):
    coarse_out, _ = coarse_run
    coarse = {"model": coarse_out["model"], "mesh": str(subject / "coarse.ply"), "rig": str(subject / "rig_coarse.zarr")}
    out, report = run(subject, tmp_path, stage="fine", coarse=coarse, iterations=3)
    assert report["builds_on_coarse"] and report["faces"] == 4 * len(read_ply(subject / "coarse.ply")[1])
    fv, ff = read_ply(subject / "fine.ply")
    fine = load_njf(out["model"], fv, ff, read_rig(subject / "rig_fine.zarr"))
    cv, cf = read_ply(subject / "coarse.ply")
    coarse_model = load_njf(coarse_out["model"], cv, cf, read_rig(subject / "rig_coarse.zarr"))
    for name, p in coarse_model.encoder.state_dict().items():
        assert torch.equal(fine.coarse_encoder.state_dict()[name], p), name  # frozen: unchanged by training


def test_fine_stage_starts_from_the_coarse_deformation(subject, coarse_run):
    """psi_f starts as the trained psi_c and E_f at zero: the fine mesh starts deformed like the coarse one."""
    coarse_out, _ = coarse_run
    coarse = {"model": coarse_out["model"], "mesh": str(subject / "coarse.ply"), "rig": str(subject / "rig_coarse.zarr")}
    cfg = NJFConfig.from_dict({**FAST, "screening_weight": 5.0}, "fine")  # the coarse stage's screening, to compare like with like
    fine, _ = njf.build_model(subject / "fine.ply", subject / "rig_fine.zarr", "fine", cfg, coarse, "cpu")
    cv, cf = read_ply(subject / "coarse.ply")
    coarse_model = load_njf(coarse_out["model"], cv, cf, read_rig(subject / "rig_coarse.zarr"))
    assert not fine.encoder.planes.any()
    rot = torch.as_tensor(read_group(subject / "poses.zarr")[0]["rotations"][:4])
    with torch.no_grad():
        d_c = coarse_model.deform(rot) - coarse_model.verts  # [4,Nc,3]
        d_f = fine.deform(rot)[:, : len(cv)] - coarse_model.verts  # midpoint subdivision keeps the coarse vertices first
    assert d_c.norm(dim=-1).mean() > 1e-4  # the coarse stage did deform
    cos = (d_c * d_f).sum() / (d_c.norm() * d_f.norm())
    assert cos > 0.9 and 0.7 < d_f.norm() / d_c.norm() < 1.4, (cos, d_f.norm() / d_c.norm())
    headed, _ = njf.build_model(subject / "fine.ply", subject / "rig_fine.zarr", "fine",
                                NJFConfig.from_dict({**FAST, "screening_weight": 5.0, "pose_rank": 4}, "fine"), coarse, "cpu")
    assert headed.field.pose_linear is not None  # a fresh pose-linear head on the coarse field: J unchanged
    torch.testing.assert_close(headed.jacobians(rot), fine.jacobians(rot))
    with pytest.raises(ValueError, match="njf.fine.hidden"):
        njf.build_model(subject / "fine.ply", subject / "rig_fine.zarr", "fine",
                        NJFConfig.from_dict({**FAST, "hidden": 16}, "fine"), coarse, "cpu")


def test_killed_fine_run_resumes_to_the_same_result(subject, coarse_run, tmp_path, monkeypatch):
    """The fine stage (three optimisers, base colours first fitted to the coarse stage's), killed in step 4:
    the rerun resumes from the checkpoint at step 3 without refitting the colours, and ends where an
    uninterrupted run ends, with the same report."""
    coarse = {"model": coarse_run[0]["model"], "mesh": str(subject / "coarse.ply"), "rig": str(subject / "rig_coarse.zarr")}
    settings = {"iterations": 6, "checkpoint_every": 3, "color_init_steps": 3}
    fits = {"n": 0}
    real_fit = njf.fit_base_colors

    def counted_fit(*args, **kwargs):
        fits["n"] += 1
        return real_fit(*args, **kwargs)

    monkeypatch.setattr(njf, "fit_base_colors", counted_fit)
    full, full_report = run(subject, tmp_path / "full", stage="fine", coarse=coarse, **settings)
    assert set(full_report["color_init"]) == {"l1_before", "l1_after"}
    calls = {"n": 0}
    real = njf.render_mesh

    def dying_render(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] > 6:  # 3 renders of the 10 train frames' label losses, then one per step: dies in step 4
            raise KeyboardInterrupt("killed")
        return real(*args, **kwargs)

    monkeypatch.setattr(njf, "render_mesh", dying_render)
    with pytest.raises(KeyboardInterrupt):
        run(subject, tmp_path / "resumed", stage="fine", coarse=coarse, **settings)
    state = torch.load(tmp_path / "resumed" / "checkpoint.pt", weights_only=True)
    assert state["iteration"] == 3 and len(state["opt"]) == 3
    assert not (tmp_path / "resumed" / "mesh.ply").exists()
    monkeypatch.setattr(njf, "render_mesh", real)
    assert fits["n"] == 2
    resumed, resumed_report = run(subject, tmp_path / "resumed", stage="fine", coarse=coarse, **settings)
    assert fits["n"] == 2  # resumed: the colour fit is in the checkpoint
    a, _ = read_ply(full["mesh"])
    b, _ = read_ply(resumed["mesh"])
    assert np.allclose(a, b, atol=1e-6)
    ca = np.genfromtxt(full["curves_csv"], delimiter=",", names=True)
    cb = np.genfromtxt(resumed["curves_csv"], delimiter=",", names=True)
    assert np.allclose(ca["total"], cb["total"], rtol=1e-5)
    for key in ("color_init", "train_label_losses_before"):
        assert resumed_report[key] == pytest.approx(full_report[key], rel=1e-6), key


# A stage process that dies by kill -9 right after it wrote its first checkpoint.
KILLED_AFTER_CHECKPOINT = """
import json, os, signal, sys
import torch
from avatar.train import checkpoint, njf

args = json.loads(sys.argv[1])
torch.set_num_threads(1)  # as the test process (one_torch_thread)
save = checkpoint.Checkpoint.save

def save_then_die(self, state):
    save(self, state)
    os.kill(os.getpid(), signal.SIGKILL)

checkpoint.Checkpoint.save = save_then_die
njf.train_njf(*args["inputs"], args["outputs"], args["options"], stage=args["stage"], coarse=args["coarse"],
              variant=args["variant"])
"""


@pytest.fixture
def one_torch_thread():
    """One torch thread for the test: with several, two identical CPU runs of a stage already differ after a
    few steps (torch's multi-threaded CPU kernels; OpenCV's flow is not the cause), so bit for bit needs one."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def test_fine_stage_killed_by_sigkill_resumes_bit_for_bit(subject, coarse_run, tmp_path, caplog, one_torch_thread):
    """The fine stage with a checkpoint halfway (as in the tiny preset), its process killed by SIGKILL right
    after writing it: the rerun logs that it resumed, and its model.pt and mesh equal an uninterrupted run's
    exactly (every tensor, and the file's bytes)."""
    coarse = {"model": coarse_run[0]["model"], "mesh": str(subject / "coarse.ply"), "rig": str(subject / "rig_coarse.zarr")}
    settings = {"iterations": 6, "checkpoint_every": 3, "color_init_steps": 3}
    full, _ = run(subject, tmp_path / "full", stage="fine", coarse=coarse, **settings)
    killed = outputs(tmp_path / "killed")
    args = {"inputs": inputs(subject, "fine"), "outputs": killed,
            "options": {**FAST, **settings}, "stage": "fine", "coarse": coarse, "variant": "test_fine"}
    res = subprocess.run([sys.executable, "-c", KILLED_AFTER_CHECKPOINT, json.dumps(args)], capture_output=True,
                         text=True, cwd=tmp_path, env=dict(os.environ, PYTHONPATH=str(REPO)), timeout=300)
    assert res.returncode == -signal.SIGKILL, res.stderr[-3000:]
    assert read_pt(killed["checkpoint"])["iteration"] == 3
    assert not Path(killed["model"]).exists() and not Path(killed["mesh"]).exists()

    with caplog.at_level(logging.INFO, logger="avatar.train.checkpoint"):
        resumed, _ = run(subject, tmp_path / "killed", stage="fine", coarse=coarse, **settings)
    said = [r.getMessage() for r in caplog.records]
    assert any(m.startswith("train_njf_fine: resuming from") and m.endswith("at iteration 3") for m in said), said
    a, b = read_pt(full["model"])["state_dict"], read_pt(resumed["model"])["state_dict"]
    assert a.keys() == b.keys()
    for key in a:
        assert torch.equal(a[key], b[key]), key
    assert Path(full["model"]).read_bytes() == Path(resumed["model"]).read_bytes()
    for x, y in zip(read_ply(full["mesh"]), read_ply(resumed["mesh"])):
        assert np.array_equal(x, y)
    assert not Path(resumed["checkpoint"]).exists()


def test_tiny_preset_writes_a_checkpoint_in_both_stages():
    """Each NJF stage of the tiny preset saves a checkpoint before its last step (checkpoint_every < iterations)."""
    import yaml

    base = yaml.safe_load((REPO / "config" / "config.yaml").read_text())["njf"]
    tiny = yaml.safe_load((REPO / "config" / "tiny.yaml").read_text())["njf"]
    for stage in ("coarse", "fine"):
        cfg = NJFConfig.from_dict({**base[stage], **tiny.get(stage, {})}, stage)
        assert cfg.checkpoint_every < cfg.iterations, stage


def test_pairs_come_from_consecutive_train_frames_only():
    pairs = consecutive_pairs([0, 1, 2, 5, 6, 9])
    assert pairs.tolist() == [[0, 1], [1, 2], [5, 6]]
    a = sample_pairs(pairs, 2, seed=3, iteration=7)
    assert np.array_equal(a, sample_pairs(pairs, 2, seed=3, iteration=7))  # depends on (seed, iteration) only
    assert len({tuple(p) for p in a}) == 2 and all(tuple(p) in {(0, 1), (1, 2), (5, 6)} for p in a)


def test_triplane_optimiser_moves_texels_by_their_evidence():
    """adam_uniform: a texel with a 100x weaker gradient (read by fewer faces) moves 100x less and an
    unread texel not at all; per-texel Adam moves the weak texel as far as the strong one."""
    grad = torch.zeros(3, 2, 4, 4)
    grad[0, 0, 1, 1], grad[1, 1, 2, 3] = 1.0, 0.01  # strong, weak; every other texel is read by no face
    moved = {}
    for kind in ("adam_uniform", "adam"):
        planes, other = torch.nn.Parameter(torch.zeros(3, 2, 4, 4)), torch.nn.Parameter(torch.zeros(2))
        opts = njf.optimisers([planes], [other], NJFConfig.from_dict({"triplane_optimizer": kind, "color_triplane_optimizer": "shared",
                                                                          "lr_triplane": 0.01}, "fine"))
        for _ in range(5):
            planes.grad, other.grad = grad.clone(), torch.ones(2)
            for o in opts:
                o.step()
        moved[kind] = -planes.detach()
        assert torch.allclose(other.detach(), torch.full((2,), -5 * 1e-3), rtol=1e-4)  # the MLPs' Adam at lr
    strong, weak = (0, 0, 1, 1), (1, 1, 2, 3)
    for kind, ratio in (("adam_uniform", 0.01), ("adam", 1.0)):
        m = moved[kind]
        assert m[strong].item() == pytest.approx(0.05, rel=1e-4)
        assert m[weak].item() == pytest.approx(0.05 * ratio, rel=1e-3)
        assert (m != 0).sum() == 2
    with pytest.raises(ValueError, match="triplane_optimizer"):
        njf.optimisers([planes], [other], NJFConfig.from_dict({"triplane_optimizer": "sgd"}, "fine"))


def test_colour_share_of_the_triplane_gradient_is_stepped_per_texel():
    """color_triplane_optimizer "adam": the geometry's share of the gradient keeps AdamUniform, the colour's
    share is stepped by per-texel Adam, so a colour texel with a 100x weaker gradient than the strongest
    geometry texel still moves by lr; shared, AdamUniform's one scale moves it 100x less."""
    geo, col = torch.zeros(3, 2, 4, 4), torch.zeros(3, 2, 4, 4)
    geo[0, 0, 1, 1], col[1, 1, 2, 3] = 1.0, 0.01
    moved = {}
    for kind in ("shared", "adam"):
        cfg = NJFConfig.from_dict({"triplane_optimizer": "adam_uniform", "color_triplane_optimizer": kind, "lr_triplane": 0.01}, "fine")
        planes, other = torch.nn.Parameter(torch.zeros(3, 2, 4, 4)), torch.nn.Parameter(torch.zeros(2))
        opts = njf.optimisers([planes], [other], cfg)
        assert len(opts) == (3 if kind == "adam" else 2)
        for it in range(5):
            njf.set_learning_rates(opts, cfg, 0)
            other.grad = torch.ones(2)
            planes.grad = geo.clone() if kind == "adam" else geo + col
            njf.step_optimisers(opts, [planes], col.clone() if kind == "adam" else None)
        moved[kind] = -planes.detach()
    assert moved["shared"][1, 1, 2, 3].item() == pytest.approx(0.05 * 0.01, rel=1e-3)
    assert moved["adam"][1, 1, 2, 3].item() == pytest.approx(0.05, rel=1e-3)
    assert moved["adam"][0, 0, 1, 1].item() == pytest.approx(0.05, rel=1e-4)  # the geometry texel as before
    with pytest.raises(ValueError, match="color_triplane_optimizer"):
        njf.optimisers([planes], [other], NJFConfig.from_dict({"color_triplane_optimizer": "sgd"}, "fine"))


def test_trainer_splits_the_triplane_gradient_into_geometry_and_colour(subject, coarse_run):
    """With the colour's share apart, E_f's gradient of the fine stage's loss is the geometry's share (planes.grad)
    plus the colour's (the detached copy the colour field read); both are non-zero."""
    from avatar.train.targets import load_targets

    coarse_out, _ = coarse_run
    coarse = {"model": coarse_out["model"], "mesh": str(subject / "coarse.ply"), "rig": str(subject / "rig_coarse.zarr")}
    frames = read_frames(subject / "frames.zarr", gt=False)
    train = np.arange(10)
    masks, normals, K, nw = load_targets(subject / "labels.zarr", frames, 1.0, "cpu", train)
    grads = {}
    for kind in ("shared", "adam"):
        cfg = NJFConfig.from_dict({**FAST, "color_triplane_optimizer": kind}, "fine")
        model, _ = njf.build_model(subject / "fine.ply", subject / "rig_fine.zarr", "fine", cfg, coarse, "cpu")
        with torch.no_grad():
            model.encoder.planes.normal_(0.0, 0.01, generator=torch.Generator().manual_seed(0))  # as after a few steps
        trainer = njf.Trainer(model, cfg, scaled_images(frames.images[train], 64, 64, "cpu"), masks, normals, K,
                              torch.as_tensor(frames.world_to_cam[train], dtype=torch.float32),
                              torch.as_tensor(frames.rotations[train]), torch.as_tensor(frames.translation[train]),
                              nw, njf.sdf_targets(model, *read_ply(subject / "coarse.ply")), None)
        sum(trainer.step(torch.tensor([[2, 3]])).values()).backward()
        grads[kind] = (model.encoder.planes.grad.clone(),
                       None if trainer.color_planes is None else trainer.color_planes.grad.clone())
    total, _ = grads["shared"]
    geometry, colour = grads["adam"]
    assert geometry.abs().sum() > 0 and colour.abs().sum() > 0
    torch.testing.assert_close(geometry + colour, total, rtol=1e-4, atol=1e-9)


def test_fine_colours_start_from_the_coarse_render(subject, coarse_run):
    """color_init_steps: the carried targets are the coarse base colours at the coarse vertices and their edge's
    mean at the new ones; fitting moves the fine base colours towards a target (through E_f and psi_b only)."""
    coarse_out, _ = coarse_run
    coarse = {"model": coarse_out["model"], "mesh": str(subject / "coarse.ply"), "rig": str(subject / "rig_coarse.zarr")}
    cfg = NJFConfig.from_dict({**FAST, "color_init_steps": 20}, "fine")
    fine, _ = njf.build_model(subject / "fine.ply", subject / "rig_fine.zarr", "fine", cfg, coarse, "cpu")
    cv, cf = read_ply(subject / "coarse.ply")
    trained = load_njf(coarse_out["model"], cv, cf, read_rig(subject / "rig_coarse.zarr"))
    target = njf.carried_base_colors(fine, trained)  # [Nf,3]
    with torch.no_grad():
        z = trained.vertex_latent()
        c_coarse, _ = trained.color(z, torch.zeros(1, len(z), 3))
    torch.testing.assert_close(target[: len(cv)], c_coarse, atol=1e-5, rtol=0)  # midpoint subdivision: coarse vertices first
    field = {k: p.clone() for k, p in fine.field.state_dict().items()}
    fit = njf.fit_base_colors(fine, target.flip(-1), cfg)  # a target far from the start (channels swapped)
    assert fit["l1_after"] < 0.7 * fit["l1_before"], fit
    assert all(torch.equal(p, field[k]) for k, p in fine.field.state_dict().items())  # the Jacobian field untouched


def test_linear_schedule_falls_to_zero_and_sets_both_optimisers():
    cfg = NJFConfig.from_dict({"lr_schedule": "linear", "iterations": 10, "lr": 1e-3, "lr_triplane": 1e-2}, "fine")
    opts = njf.optimisers([torch.nn.Parameter(torch.zeros(3, 1, 2, 2))], [torch.nn.Parameter(torch.zeros(1))], cfg,
                          [torch.nn.Parameter(torch.zeros(2))])
    njf.set_learning_rates(opts, cfg, 5)
    assert opts[0].param_groups[0]["lr"] == pytest.approx(5e-3) and opts[1].param_groups[0]["lr"] == pytest.approx(5e-4)
    assert opts[1].param_groups[1]["lr"] == pytest.approx(0.5 * cfg.lr_pose)  # the pose-linear head's group
    with pytest.raises(ValueError, match="lr_schedule"):
        njf.set_learning_rates(opts, NJFConfig.from_dict({"lr_schedule": "exponential"}, "fine"), 0)


def test_stage_defaults_and_unknown_settings():
    coarse, fine = NJFConfig.from_dict({}, "coarse"), NJFConfig.from_dict({}, "fine")
    assert (coarse.screening_weight, coarse.resolution, coarse.w_sdf, coarse.w_laplacian) == (5.0, 64, 1.0, 5000.0)
    assert (fine.screening_weight, fine.resolution, fine.w_sdf, fine.w_laplacian, fine.w_residual) == (1.0, 128, 0.1, 30000.0, 20.0)
    assert NJFConfig.from_dict({"w_sdf": 0.0}, "fine").w_sdf == 0.0
    with pytest.raises(ValueError, match="unknown settings \\['w_sfd'\\]"):
        NJFConfig.from_dict({"w_sfd": 0.0}, "coarse")


def test_variants_default_and_unknown_settings():
    import yaml

    root = Path(__file__).resolve().parents[2] / "config"
    schema = yaml.safe_load((root / "schema.yaml").read_text())["properties"]["njf"]["properties"]
    config = yaml.safe_load((root / "config.yaml").read_text())["njf"]
    assert schema["variants"]["default"] == config["variants"]
    with pytest.raises(ValueError, match="unknown settings \\['w_sfd'\\]"):
        NJFConfig.from_dict({"w_sfd": 0.0}, "coarse")
