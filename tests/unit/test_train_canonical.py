"""fit_canonical and subdivide_canonical on a tiny synthetic subject (labels taken from its ground truth)."""

import json
from pathlib import Path
import logging

import cv2

import numpy as np
import pytest
import torch

from avatar.body.rig import Rig, read_rig, write_rig
from avatar.body.template import build_anny_template
from avatar.eval.fit_quality import fit_quality
from avatar.io.frames import read_frames, write_frames
from avatar.io.ply import read_ply, write_ply
from avatar.io.store import read_group, write_group
from avatar.train import canonical
from avatar.eval.pose import rotation_error_deg, translation_error_cm
from avatar.train.canonical import fit_canonical, joint_regressor
from avatar.train.subdivision import subdivide_canonical

FIT = {"target_faces": 1500, "iterations": 8, "batch_frames": 2, "checkpoint_every": 4, "log_every": 2}


@pytest.fixture(scope="module")
def subject(synthetic_subject):
    """frames.zarr, labels.zarr (gt masks and normals) and the template of a tiny synthetic subject."""
    root, frames = synthetic_subject("subject", template=False, n_frames=48, height=128, width=128, subdivide=0)
    # The template already remeshed to the fit's face count: every fit here remeshes again (pymeshlab, the
    # costliest step of a short fit), now from 1.5k faces instead of 27k. Remeshing the full template is
    # test_geometry_remesh's and the workflow end-to-end test's.
    tpl = build_anny_template()
    V, F, W, _ = canonical.prepare_mesh(tpl.verts, tpl.faces, tpl.rig, FIT["target_faces"])
    write_ply(root / "mesh.ply", V, F)
    write_rig(root / "rig.zarr", Rig(list(tpl.rig.joint_names), tpl.rig.parents, tpl.rig.rest_joints, W))
    return root


def outputs(d):
    names = {"mesh": "coarse.ply", "rig": "rig_coarse.zarr", "poses": "poses.zarr", "report": "fit_report.json",
             "curves_csv": "curves.csv", "curves_png": "curves.png", "checkpoint": "ckpt.pt"}
    return {k: str(d / v) for k, v in names.items()}


def run_fit(subject, out_dir, **overrides):
    out = outputs(out_dir)
    report = fit_canonical(subject / "frames.zarr", subject / "labels.zarr", subject / "mesh.ply",
                           subject / "rig.zarr", out, {**FIT, **overrides})
    return out, report


def test_rotation_error_known_angle():
    a = np.zeros((2, 3, 3))
    b = a.copy()
    b[:, 1, 2] = np.deg2rad(10)
    assert rotation_error_deg(a, a, np.ones(3, bool)) == pytest.approx(0, abs=1e-6)
    assert rotation_error_deg(a, b, np.array([False, True, False])) == pytest.approx(10, abs=1e-6)
    assert rotation_error_deg(a, b) == pytest.approx(10 / 3, abs=1e-6)
    assert translation_error_cm(np.zeros((2, 3)), np.full((2, 3), 0.01)) == pytest.approx(np.sqrt(3))


def test_joint_regressor_moves_joints_with_their_vertices():
    w = np.array([[1.0, 0, 0], [0.5, 0.5, 0], [0, 1.0, 0]], np.float32)
    reg = joint_regressor(w)
    assert np.allclose(reg.sum(1), [1, 1, 0])  # the third joint has no vertex and stays put
    shift = np.array([0.1, 0.0, 0.0], np.float32)
    moved = reg @ np.tile(shift, (3, 1))
    assert np.allclose(moved[:2], shift) and np.allclose(moved[2], 0)


def test_rest_joints_follow_their_vertices_as_far_as_joints_follow_fit_says(subject, tmp_path):
    tpl_verts, tpl_faces = read_ply(subject / "mesh.ply")
    rig = read_rig(subject / "rig.zarr")
    x0, _, W, _ = canonical.prepare_mesh(tpl_verts, tpl_faces, rig, FIT["target_faces"])  # what the fit starts from
    fitted = {}
    for follow in (0.0, 1.0):
        (tmp_path / str(follow)).mkdir()
        out, _ = run_fit(subject, tmp_path / str(follow), iterations=4, joints_follow_fit=follow)
        fitted[follow] = read_ply(out["mesh"])[0], read_rig(out["rig"]).rest_joints
    np.testing.assert_array_equal(fitted[0.0][1], rig.rest_joints)  # the shaped template's joints, untouched
    verts, joints = fitted[1.0]
    moved = joint_regressor(W) @ (verts - x0)  # [J,3] each joint's skin-weighted mean vertex displacement
    assert np.abs(moved).max() > 1e-3
    np.testing.assert_allclose(joints, rig.rest_joints + moved, atol=1e-5)
    with pytest.raises(ValueError, match="joints_follow_fit"):
        canonical.FitConfig.from_dict({"joints_follow_fit": 1.5})


def test_fit_reduces_loss_and_improves_shape_and_poses(subject, tmp_path, monkeypatch):
    real_read = canonical.read_frames

    def read_without_gt(path, gt=True):
        assert gt is False, "fit_canonical must not read ground truth"
        return real_read(path, gt=gt)

    monkeypatch.setattr(canonical, "read_frames", read_without_gt)
    # The fixture's template is Anny's default body, not fit_body_shape's shaped one: its joints must
    # follow the fitted vertices (joints_follow_fit 1) for the root translation to come out right.
    out, report = run_fit(subject, tmp_path, iterations=150, joints_follow_fit=1.0)
    curves = np.genfromtxt(out["curves_csv"], delimiter=",", names=True)
    assert curves["mask"][-1] < 0.7 * curves["mask"][0]
    assert json.loads(open(out["report"]).read())["faces"] == report["faces"]
    assert "chamfer_fitted_mm" not in report  # ground truth is evaluation's business
    verts, faces = read_ply(out["mesh"])
    rig = read_rig(out["rig"])
    assert len(rig.weights) == len(verts) and abs(len(faces) - 1500) < 300
    assert np.allclose(rig.weights.sum(1), 1, atol=1e-5)
    poses, attrs = read_group(out["poses"])
    frames = read_frames(subject / "frames.zarr")
    train, test = frames.split["train"], frames.split["test"]
    assert attrs["fitted_frames"] == train and report["fitted_frames"] == len(train) == 38
    assert poses["rotations"].shape[0] == 48 and np.isfinite(poses["rotations"]).all()
    # held out: the test frames keep their input poses, the train frames moved
    np.testing.assert_array_equal(poses["rotations"][test], frames.rotations[test])
    np.testing.assert_array_equal(poses["translation"][test], frames.translation[test])
    assert np.abs(poses["translation"][train] - frames.translation[train]).max() > 1e-4
    assert not (tmp_path / "ckpt.pt").exists()  # removed once the stage is done

    q = fit_quality(subject / "frames.zarr", subject / "mesh.ply", out["mesh"], out["rig"], out["poses"],
                    tmp_path / "fit_quality.json")
    assert json.loads((tmp_path / "fit_quality.json").read_text()) == pytest.approx(q)
    assert q["chamfer_fitted_mm"] < q["chamfer_template_mm"]
    assert q["rot_err_deg_after"] <= q["rot_err_deg_before"] + 1e-3
    assert q["rot_err_deg_major_after"] <= q["rot_err_deg_major_before"] + 1e-3
    assert q["trans_err_cm_after"] < q["trans_err_cm_before"]


def test_shape_fit_ignores_test_frames(subject, tmp_path):
    """Spoiling the labels of test frames changes nothing: only the train split is fitted."""
    arrays, attrs = read_group(subject / "labels.zarr")
    test = read_frames(subject / "frames.zarr").split["test"]
    arrays["masks"][test] = 255 - arrays["masks"][test]
    write_group(tmp_path / "spoiled.zarr", arrays, attrs)
    a = outputs(tmp_path / "a")
    b = outputs(tmp_path / "b")
    for out, labels in ((a, subject / "labels.zarr"), (b, tmp_path / "spoiled.zarr")):
        (tmp_path / Path(out["mesh"]).parent.name).mkdir(exist_ok=True)
        fit_canonical(subject / "frames.zarr", labels, subject / "mesh.ply", subject / "rig.zarr", out,
                      {**FIT, "iterations": 4})
    np.testing.assert_array_equal(read_ply(a["mesh"])[0], read_ply(b["mesh"])[0])


def kill_fit(subject, out_dir, monkeypatch, after_renders=6, checkpoint=4, **overrides):
    """Run the fit and kill it (KeyboardInterrupt) at render call `after_renders` + 1 (one render per
    iteration: two iterations past the checkpoint at `checkpoint`, which the resumed run must redo)."""
    calls = {"n": 0}
    real = canonical.render_mesh

    def dying_render(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] > after_renders:
            raise KeyboardInterrupt("killed")
        return real(*args, **kwargs)

    out_dir.mkdir(exist_ok=True)
    monkeypatch.setattr(canonical, "render_mesh", dying_render)
    with pytest.raises(KeyboardInterrupt):
        run_fit(subject, out_dir, **overrides)
    monkeypatch.setattr(canonical, "render_mesh", real)
    assert torch.load(out_dir / "ckpt.pt", weights_only=True)["iteration"] == checkpoint
    assert not (out_dir / "coarse.ply").exists()


def assert_same_curves(a_csv, b_csv):
    """Same columns and rows; values equal up to float round-off (thread scheduling can flip the last digit)."""
    a = np.genfromtxt(a_csv, delimiter=",", names=True)
    b = np.genfromtxt(b_csv, delimiter=",", names=True)
    assert a.dtype.names == b.dtype.names and a.shape == b.shape
    for name in a.dtype.names:
        np.testing.assert_allclose(a[name], b[name], rtol=1e-5, atol=1e-8, err_msg=name)


def test_killed_fit_resumes_from_checkpoint(subject, tmp_path, monkeypatch, caplog):
    full_out, _ = run_fit(subject, tmp_path / "full")
    kill_fit(subject, tmp_path / "resumed", monkeypatch)
    with caplog.at_level(logging.INFO, logger="avatar.train.checkpoint"):
        resumed_out, _ = run_fit(subject, tmp_path / "resumed")
    messages = [r.getMessage() for r in caplog.records if r.name == "avatar.train.checkpoint"]
    assert len(messages) == 1 and "resuming from" in messages[0] and "at iteration 4" in messages[0]
    a, _ = read_ply(full_out["mesh"])
    b, _ = read_ply(resumed_out["mesh"])
    assert np.allclose(a, b, atol=1e-5)
    assert_same_curves(full_out["curves_csv"], resumed_out["curves_csv"])


def test_killed_fit_with_the_flow_term_resumes(subject, tmp_path, monkeypatch):
    """Poses are fitted from step 6, the flow term's visibility set there and held (updates every 50 steps);
    killed at step 10, the run resumes from the checkpoint at 8 with that visibility, as if uninterrupted."""
    flow = {"w_flow": 3.0, "flow_pairs": 4, "iterations": 12}
    full_out, _ = run_fit(subject, tmp_path / "full", **flow)
    kill_fit(subject, tmp_path / "resumed", monkeypatch, after_renders=10, checkpoint=8, **flow)
    resumed_out, _ = run_fit(subject, tmp_path / "resumed", **flow)
    curves = np.genfromtxt(full_out["curves_csv"], delimiter=",", names=True)
    assert (curves["flow"][curves["iteration"] >= 6] > 0).all() and (curves["flow"][curves["iteration"] < 6] == 0).all()
    assert_same_curves(full_out["curves_csv"], resumed_out["curves_csv"])
    a, b = read_group(full_out["poses"])[0], read_group(resumed_out["poses"])[0]
    np.testing.assert_allclose(a["rotations"], b["rotations"], atol=1e-6)


def test_killed_fit_starts_fresh_when_labels_changed(subject, tmp_path, monkeypatch, caplog):
    """Kill, change the labels (same frame count), rerun: one warning naming the labels, and the run
    starts at iteration 0 on the new labels (not four steps on the old ones)."""
    arrays, attrs = read_group(subject / "labels.zarr")
    own_subject = tmp_path / "own"
    own_subject.mkdir()
    for name in ("frames.zarr", "mesh.ply", "rig.zarr"):
        (own_subject / name).symlink_to(subject / name)
    write_group(own_subject / "labels.zarr", arrays, attrs)
    kill_fit(own_subject, tmp_path / "killed", monkeypatch)
    old_first = torch.load(tmp_path / "killed" / "ckpt.pt", weights_only=True)["curves"][0]
    arrays["masks"] = np.stack([cv2.erode(m, np.ones((5, 5), np.uint8)) for m in arrays["masks"]])
    write_group(own_subject / "labels.zarr", arrays, attrs)  # e.g. another mask threshold
    with caplog.at_level(logging.INFO, logger="avatar.train.checkpoint"):
        rerun_out, _ = run_fit(own_subject, tmp_path / "killed")
    messages = [(r.levelno, r.getMessage()) for r in caplog.records if r.name == "avatar.train.checkpoint"]
    assert len(messages) == 1 and messages[0][0] == logging.WARNING
    assert "not resuming" in messages[0][1] and "input 'labels' changed" in messages[0][1]
    assert "starting fresh" in messages[0][1]
    # The first recorded loss is that of a fresh run on the new labels, not the killed run's.
    first_out, _ = run_fit(own_subject, tmp_path / "first", iterations=1)
    rerun_first = np.genfromtxt(rerun_out["curves_csv"], delimiter=",", names=True)[0]
    fresh_first = np.genfromtxt(first_out["curves_csv"], delimiter=",", names=True)
    assert rerun_first["iteration"] == 0 and rerun_first["mask"] == pytest.approx(float(fresh_first["mask"]), rel=1e-6)
    assert abs(old_first["mask"] - float(fresh_first["mask"])) > 1e-3
    assert not (tmp_path / "killed" / "ckpt.pt").exists()


def test_fit_rejects_empty_masks(subject, tmp_path):
    arrays, attrs = read_group(subject / "labels.zarr")
    arrays["masks"][2] = 0
    write_group(tmp_path / "labels.zarr", arrays, attrs)
    with pytest.raises(ValueError, match="empty in frames \\[2\\]"):
        fit_canonical(subject / "frames.zarr", tmp_path / "labels.zarr", subject / "mesh.ply",
                      subject / "rig.zarr", outputs(tmp_path), FIT)


def test_subdivide_canonical(subject, tmp_path):
    out, _ = run_fit(subject, tmp_path, iterations=2)
    info = subdivide_canonical(out["mesh"], out["rig"], tmp_path / "fine.ply", tmp_path / "rig_fine.zarr", levels=2)
    coarse_v, coarse_f = read_ply(out["mesh"])
    fine_v, fine_f = read_ply(tmp_path / "fine.ply")
    assert len(fine_f) == 16 * len(coarse_f)
    assert info["degenerate_faces"] == 0 and info["edge_manifold"]
    rig = read_rig(tmp_path / "rig_fine.zarr")
    assert rig.weights.shape[0] == len(fine_v)
    assert (rig.weights >= 0).all() and np.allclose(rig.weights.sum(1), 1, atol=1e-5)


def test_fit_at_half_resolution(subject, tmp_path):
    out, report = run_fit(subject, tmp_path, iterations=3, resolution_scale=0.5)
    assert report["iterations"] == 3 and np.isfinite(report["final_loss"]["total"])
    assert (tmp_path / "coarse.ply").exists()


def test_unknown_setting_is_rejected(subject, tmp_path):
    with pytest.raises(ValueError, match="unknown settings \\['iters'\\]"):
        run_fit(subject, tmp_path, iters=3)


def test_fit_starts_from_the_shape_fits_translations(subject, tmp_path):
    """fit_body_shape fits the shaped body together with per-frame root translation corrections
    (shape_report.json); the fit starts from them. Input translations off by 4 cm per frame, with the
    report holding the corrections back: the fitted translations of the shape-only phase are the true
    ones and the silhouettes match better throughout. (Chamfer after 12 steps is not asserted: with or
    without the report it stays within noise of the other, about 25 mm, on this small subject.)"""
    frames = read_frames(subject / "frames.zarr", gt=True)
    train = np.asarray(frames.split["train"])
    offset = np.random.default_rng(0).normal(size=(frames.T, 3)).astype(np.float32)
    offset *= 0.04 / np.linalg.norm(offset, axis=1, keepdims=True)
    true_translation = frames.translation.copy()
    frames.translation = true_translation + offset
    own = tmp_path / "own"
    own.mkdir()
    write_frames(own / "frames.zarr", frames)
    for name in ("labels.zarr", "mesh.ply", "rig.zarr"):
        (own / name).symlink_to(subject / name)
    report = own / "shape_report.json"
    report.write_text(json.dumps({"translation_correction_m": {str(int(t)): (-offset[t]).tolist() for t in train}}))
    options = {**FIT, "iterations": 12, "pose_start": 1.0}  # poses fixed throughout: the shape absorbs what they miss
    mask = {}
    for name, shape_report in (("with", report), ("without", None)):
        out = outputs(tmp_path / name)
        fit_canonical(own / "frames.zarr", own / "labels.zarr", own / "mesh.ply", own / "rig.zarr", out, options,
                      shape_report=shape_report)
        poses, _ = read_group(out["poses"])
        start = true_translation[train] if shape_report else frames.translation[train]
        np.testing.assert_allclose(poses["translation"][train], start, atol=1e-6)
        mask[name] = np.genfromtxt(out["curves_csv"], delimiter=",", names=True)["mask"].mean()
    assert mask["with"] < 0.95 * mask["without"], mask
    report.write_text(json.dumps({"translation_correction_m": {str(int(t)): [0.0, 0.0, 0.0] for t in train[1:]}}))
    with pytest.raises(ValueError, match=f"shape_report.json: 'translation_correction_m' lacks train frames \\[{train[0]}\\]"):
        fit_canonical(own / "frames.zarr", own / "labels.zarr", own / "mesh.ply", own / "rig.zarr",
                      outputs(tmp_path / "bad"), options, shape_report=report)


def test_remeshing_on_the_base_template_is_stable_under_tiny_changes(subject):
    """The shaped template is an optimiser's output: remeshing it directly turned a 1e-9 change of its
    vertices into another topology (and millimetres downstream). Remeshed on the base template and carried
    over, the coarse mesh keeps its faces and moves by about the change."""
    base, faces = read_ply(subject / "mesh.ply")
    rig = read_rig(subject / "rig.zarr")
    shaped = 1.05 * base + np.array([0.0, 0.01, 0.0])  # a shape change: scaled and lifted
    V0, F0, W0, _ = canonical.prepare_mesh(shaped, faces, rig, 800, base_verts=base)
    rng = np.random.default_rng(0)
    for eps in (1e-9, 1e-6):
        V, F, W, _ = canonical.prepare_mesh(shaped + eps * rng.standard_normal(shaped.shape), faces, rig, 800,
                                            base_verts=base)
        assert np.array_equal(F, F0) and np.array_equal(W, W0)
        assert np.abs(V - V0).max() <= 5 * eps + 2.5e-7  # float32 output: 1.2e-7 is one step at 1.6 m
    # The carried vertices lie on the shaped surface, as the remeshed base does on the base.
    import igl

    dist = np.sqrt(igl.point_mesh_squared_distance(V0.astype(np.float64), shaped.astype(np.float64), faces)[0])
    assert dist.max() < 1e-5
    with pytest.raises(ValueError, match="share one topology"):
        canonical.prepare_mesh(shaped[:-1], faces, rig, 800, base_verts=base)
