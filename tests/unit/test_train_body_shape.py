"""fit_body_shape: the differentiable Anny rest body, the scale grid, and the fit on a tiny child subject."""

import json

import numpy as np
import pytest
import torch

from avatar.body.lbs import lbs
from avatar.body.rig import read_rig
from avatar.body.template import anny_rest_shape, build_anny_template
from avatar.io.ply import read_ply
from avatar.io.store import write_group
from avatar.render.mesh import render_mesh
from avatar.train.body_shape import fit_body_shape, grid_scale, logits_from_phenotype, phenotype_from_logits

CHILD = {"age": 0.24}  # about 1.2 m (the template is 1.63 m)


def test_rest_shape_equals_template_and_has_gradients():
    phen = {"gender": 0.3, "age": 0.4, "muscle": 0.6, "weight": 0.7, "height": 0.55, "proportions": 0.5}
    tpl = build_anny_template(phen, dtype=np.float64)
    x = {k: torch.tensor([v], dtype=torch.float64, requires_grad=True) for k, v in phen.items()}
    v, j = anny_rest_shape(x)
    assert np.abs(v[0].detach().numpy() - tpl.verts).max() < 1e-9
    assert np.abs(j[0].detach().numpy() - tpl.rig.rest_joints).max() < 1e-9
    top = v[0, :, 1].max()  # body height (feet at y = 0)
    top.backward()
    eps = 1e-4
    hi = anny_rest_shape({**{k: t.detach() for k, t in x.items()}, "height": torch.tensor([0.55 + eps], dtype=torch.float64)})[0]
    lo = anny_rest_shape({**{k: t.detach() for k, t in x.items()}, "height": torch.tensor([0.55 - eps], dtype=torch.float64)})[0]
    fd = float(hi[0, :, 1].max() - lo[0, :, 1].max()) / (2 * eps)
    assert fd > 0.1  # taller with the height label
    assert x["height"].grad.item() == pytest.approx(fd, rel=1e-3)


def test_phenotype_logits_round_trip():
    phen = {"gender": 0.2, "age": -0.1, "muscle": 0.9, "weight": 0.5, "height": 0.05, "proportions": 0.7}
    back = phenotype_from_logits(logits_from_phenotype(phen))
    assert {k: round(float(v), 6) for k, v in back.items()} == pytest.approx(phen, abs=1e-6)


def test_grid_scale_finds_known_scale():
    tpl = build_anny_template()
    v, w = torch.as_tensor(tpl.verts), torch.as_tensor(tpl.rig.weights)
    rot = torch.zeros(2, tpl.rig.num_joints, 3)
    rot[1, 0, 1] = 1.0  # second view: turned about the vertical axis
    posed = lbs(v, w, rot, torch.zeros(2, 3), torch.as_tensor(tpl.rig.rest_joints), tpl.rig.parents)
    K = torch.tensor([[80.0, 0, 31.5], [0, 80.0, 31.5], [0, 0, 1]]).expand(2, 3, 3)
    w2c = torch.eye(4).expand(2, 4, 4).clone()
    w2c[:, 1, 1], w2c[:, 2, 2] = -1.0, -1.0  # camera looking down -z at the body, y down
    w2c[:, :3, 3] = torch.tensor([0.0, 0.8, 3.0])
    faces = torch.as_tensor(tpl.faces)
    target = render_mesh(0.8 * posed, faces, K, w2c, 64, 64, antialias=False)["mask"]
    assert target.mean() > 0.02
    best, ious = grid_scale(posed, torch.zeros(2, 3), faces, K, w2c, target, 64, 64, np.linspace(0.6, 1.4, 9))
    assert best == pytest.approx(0.8) and max(ious) == pytest.approx(1.0)


@pytest.fixture(scope="module")
def child(synthetic_subject):
    """A tiny synthetic child with labels from its ground truth (test frames' labels blanked out in a copy)."""
    root, frames = synthetic_subject("child", n_frames=10, height=64, width=64, subdivide=0, phenotype=CHILD)
    masks = frames.gt.masks.copy()
    masks[frames.split["test"]] = 255  # nonsense on held-out frames: must change nothing
    write_group(root / "labels_test_corrupted.zarr", {"masks": masks, "normals": frames.gt.normals}, {"normal_loss_weight": 1.0})
    normals = frames.gt.normals.astype(np.float32)  # a 1e-6 change of every normal, as experiments/sensitivity.py makes
    normals += (1e-6 * np.random.default_rng(1).standard_normal(normals.shape)).astype(np.float32)
    write_group(root / "labels_perturbed.zarr", {"masks": frames.gt.masks, "normals": normals}, {"normal_loss_weight": 1.0})
    return root, float(frames.gt.canonical_verts[:, 1].max())


def run(root, out_dir, labels="labels.zarr", **options):
    out = {k: str(out_dir / v) for k, v in
           {"mesh": "shaped.ply", "rig": "shaped_rig.zarr", "report": "shape_report.json", "checkpoint": "c.pt"}.items()}
    options = {"iterations": 3, "batch_frames": 2, "resolution_scale": 1.0, "scale_candidates": 17, "grid_frames": 3, **options}
    return out, fit_body_shape(root / "frames.zarr", root / labels, root / "mesh.ply", root / "rig.zarr", out, options)


def test_fit_reaches_a_child_and_ignores_test_frames(child, tmp_path):
    root, true_height = child
    out, report = run(root, tmp_path / "a")
    assert abs(report["template_height_m"] - true_height) > 0.35
    assert abs(report["height_m"] - true_height) < 0.1  # within 10 cm of 1.2 m
    assert report["silhouette_iou_shaped"] > report["silhouette_iou_template"] + 0.2
    assert json.loads(open(out["report"]).read())["global_scale"] == report["global_scale"]
    verts, faces = read_ply(out["mesh"])
    rig = read_rig(out["rig"])
    tv, tf = read_ply(root / "mesh.ply")
    assert verts.shape == tv.shape and np.array_equal(faces, tf)
    assert verts[:, 1].min() == pytest.approx(0.0, abs=1e-5)  # feet stay on the floor
    assert np.allclose(rig.weights.sum(1), 1, atol=1e-5)
    # Rest joints follow the shaped body (Anny's own at the fitted phenotype, scaled), not the template's.
    shaped = build_anny_template(report["phenotype"])
    assert np.abs(rig.rest_joints - report["global_scale"] * shaped.rig.rest_joints).max() < 1e-5
    head = rig.joint_names.index("head")
    assert read_rig(root / "rig.zarr").rest_joints[head, 1] > verts[:, 1].max() > rig.rest_joints[head, 1]
    assert not (tmp_path / "a" / "c.pt").exists()
    _, other = run(root, tmp_path / "b", labels="labels_test_corrupted.zarr")
    assert other["phenotype"] == report["phenotype"] and other["global_scale"] == report["global_scale"]


def test_default_fit_does_not_amplify_a_tiny_label_change(child, tmp_path):
    """With the default full-batch descent, decaying rates and Adam epsilon, a 1e-6 change of the normals
    moves the shaped body by well under a millimetre. The former default (4-frame batches, a constant
    rate, epsilon 1e-8) moved it 3.7 mm here (12.6 mm under another draw): its steps along the loss's
    flat scale-phenotype valley were the full rate whatever the gradient."""
    root, _ = child
    defaults = {"iterations": 100, "batch_frames": 0}
    out_a, a = run(root, tmp_path / "a", **defaults)
    out_b, b = run(root, tmp_path / "b", labels="labels_perturbed.zarr", **defaults)
    moved = np.abs(read_ply(out_a["mesh"])[0] - read_ply(out_b["mesh"])[0]).max()
    assert 0 < moved < 1e-3, moved
    assert a["silhouette_iou_shaped"] > a["silhouette_iou_template"] + 0.2
