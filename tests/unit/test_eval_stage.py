"""Evaluation stage helpers and the metrics table: frame selection, the driving poses (avatar.io.poses), per-split means."""

import numpy as np
import pandas as pd
import pytest

from avatar.eval.collect import METRIC_COLUMNS, collect_metrics
from avatar.eval.stage import evaluation_frames
from avatar.io import frames as fr
from avatar.io.poses import variant_poses
from avatar.io.store import MissingArtifactError, read_group, write_group


def _frames(T=5, J=3, source="synthetic_fallback"):
    rng = np.random.default_rng(0)
    return fr.Frames(
        images=np.zeros((T, 8, 8, 3), np.uint8),
        K=np.tile(np.array([[10.0, 0, 3.5], [0, 10.0, 3.5], [0, 0, 1]], np.float32), (T, 1, 1)),
        world_to_cam=np.tile(np.eye(4, dtype=np.float32), (T, 1, 1)),
        rotations=rng.normal(size=(T, J, 3)).astype(np.float32),
        translation=rng.normal(size=(T, 3)).astype(np.float32),
        split=fr.default_split(T),
        provenance={"data_source": source},
    )


def test_evaluation_frames_stride_and_empty_splits():
    split = {"train": [0, 1, 2, 3, 4, 5, 6], "test": [7, 8, 9], "val": []}
    assert evaluation_frames(split, 1) == {"train": [0, 1, 2, 3, 4, 5, 6], "test": [7, 8, 9]}
    assert evaluation_frames(split, 3) == {"train": [0, 3, 6], "test": [7]}
    # train_stride thins the train split only, after frame_stride
    assert evaluation_frames(split, 1, 2) == {"train": [0, 2, 4, 6], "test": [7, 8, 9]}
    assert evaluation_frames(split, 3, 2) == {"train": [0, 6], "test": [7]}


def test_variant_poses_input_refined_and_bad(tmp_path):
    f = _frames()
    rot, trans = variant_poses(f)
    assert rot is f.rotations and trans is f.translation
    refined = {"rotations": f.rotations + 0.1, "translation": f.translation - 0.2}
    write_group(tmp_path / "poses.zarr", refined)
    rot, trans = variant_poses(f, tmp_path / "poses.zarr")
    np.testing.assert_array_equal(rot, refined["rotations"])
    np.testing.assert_array_equal(trans, refined["translation"])
    # ours: the train rows come from the corrected train poses, the test rows from the refined ones
    corrected = {"rotations": f.rotations - 0.3, "translation": f.translation + 0.4}
    write_group(tmp_path / "train_poses.zarr", corrected)
    rot, trans = variant_poses(f, tmp_path / "poses.zarr", tmp_path / "train_poses.zarr")
    train, test = f.split["train"], f.split["test"]
    assert len(train) and len(test)
    np.testing.assert_array_equal(rot[train], corrected["rotations"][train])
    np.testing.assert_array_equal(trans[train], corrected["translation"][train])
    np.testing.assert_array_equal(rot[test], refined["rotations"][test])
    np.testing.assert_array_equal(trans[test], refined["translation"][test])
    np.testing.assert_array_equal(read_group(tmp_path / "poses.zarr")[0]["rotations"], refined["rotations"])  # not written into
    write_group(tmp_path / "short.zarr", {"rotations": f.rotations[:4], "translation": f.translation[:4]})
    with pytest.raises(ValueError, match=r"short\.zarr: rotations \[4, 3, 3\] / translation \[4, 3\] do not match"):
        variant_poses(f, tmp_path / "short.zarr")
    write_group(tmp_path / "half.zarr", {"rotations": f.rotations})
    with pytest.raises(MissingArtifactError, match=r"half\.zarr: array 'translation' is missing"):
        variant_poses(f, tmp_path / "half.zarr")


def test_collect_metrics_means_per_variant_and_split(tmp_path):
    fr.write_frames(tmp_path / "frames.zarr", _frames())
    a = pd.DataFrame({
        "variant": "a", "split": ["train", "train", "test"], "frame": [0, 2, 4],
        "chamfer_mm": [1.0, 3.0, 10.0], "chamfer_sq_cm2": [0.1, 0.3, 1.0], "f1_1cm": [0.5, 0.7, 0.2],
        "f1_2cm": [0.6, 0.8, 0.3], "normal_error": [0.1, np.nan, 0.4],
        "rot_err_deg": [1.0, 2.0, 3.0], "trans_err_cm": [4.0, 6.0, 8.0],
    })
    a.to_csv(tmp_path / "a.csv", index=False)
    pd.DataFrame(columns=a.columns).to_csv(tmp_path / "b.csv", index=False)  # a subject without gt
    out = tmp_path / "metrics.csv"
    collect_metrics(tmp_path / "frames.zarr", [tmp_path / "a.csv", tmp_path / "b.csv"], ["a", "b"],
                    "ds", "subj", out)
    m = pd.read_csv(out)
    assert list(m.columns) == METRIC_COLUMNS
    assert m[["variant", "split", "n_frames"]].values.tolist() == [["a", "train", 2], ["a", "test", 1], ["b", "all", 0]]
    train = m.iloc[0]
    assert train["chamfer_mm"] == pytest.approx(2.0) and train["f1_1cm"] == pytest.approx(0.6)
    assert train["normal_error"] == pytest.approx(0.1)  # NaN frames are left out of the mean
    assert train["rot_err_deg"] == pytest.approx(1.5) and train["trans_err_cm"] == pytest.approx(5.0)
    assert m.iloc[1]["chamfer_mm"] == pytest.approx(10.0)
    assert (m["dataset"] == "ds").all() and (m["subject"] == "subj").all()
    assert (m["data_source"] == "synthetic_fallback").all()
    assert m["psnr"].isna().all() and np.isnan(m.iloc[2]["chamfer_mm"])
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".tmp-")]
    with pytest.raises(ValueError, match=r"2 variants \['a', 'b'\] but 1 geometry CSVs"):
        collect_metrics(tmp_path / "frames.zarr", [tmp_path / "a.csv"], ["a", "b"], "ds", "subj", out)


def test_collect_metrics_adds_rendering_means(tmp_path):
    fr.write_frames(tmp_path / "frames.zarr", _frames())
    geometry = pd.DataFrame({"variant": "a", "split": ["train", "test"], "frame": [0, 4], "chamfer_mm": [1.0, 2.0]})
    geometry.to_csv(tmp_path / "a.csv", index=False)
    pd.DataFrame(columns=geometry.columns).to_csv(tmp_path / "b.csv", index=False)  # no gt: no geometry rows
    for name in ("a", "b"):
        pd.DataFrame({"variant": name, "split": ["train", "train", "test"], "frame": [0, 2, 4], "psnr": [20.0, 22.0, 18.0],
                      "ssim": [0.8, 0.9, 0.7], "lpips": np.nan, "mask_source": "gt"}).to_csv(tmp_path / f"r{name}.csv", index=False)
    out = tmp_path / "metrics.csv"
    collect_metrics(tmp_path / "frames.zarr", [tmp_path / "a.csv", tmp_path / "b.csv"], ["a", "b"], "ds", "subj", out,
                    rendering_csvs=[tmp_path / "ra.csv", tmp_path / "rb.csv"], rendering_variants=["a", "b"])
    m = pd.read_csv(out).set_index(["variant", "split"])
    assert m.loc[("a", "train"), "psnr"] == pytest.approx(21.0) and m.loc[("a", "train"), "ssim"] == pytest.approx(0.85)
    assert m.loc[("a", "train"), "n_frames"] == 1 and m.loc[("a", "test"), "psnr"] == pytest.approx(18.0)
    assert m.loc[("b", "train"), "n_frames"] == 2 and np.isnan(m.loc[("b", "all"), "psnr"])
    assert m["lpips"].isna().all()
    with pytest.raises(ValueError, match=r"1 rendering variants \['a'\] but 2 rendering CSVs"):
        collect_metrics(tmp_path / "frames.zarr", [tmp_path / "a.csv"], ["a"], "ds", "subj", out,
                        rendering_csvs=[tmp_path / "ra.csv", tmp_path / "rb.csv"], rendering_variants=["a"])


# --- evaluate_geometry on scanned ground truth (meshes whose size changes per frame) -------------------------


def _split_faces(verts, faces):
    """Each triangle cut into 4 at its edge midpoints (new vertices per face, not shared): the same surface
    with more vertices and faces -> verts [N+3F,3], faces [4F,3]."""
    a, b, c = (verts[faces[:, i]] for i in range(3))  # [F,3] each
    mids = np.stack([(a + b) / 2, (b + c) / 2, (c + a) / 2], 1).reshape(-1, 3)  # [3F,3]
    m = len(verts) + 3 * np.arange(len(faces))[:, None] + np.arange(3)  # [F,3] indices of ab, bc, ca
    i, j, k = faces.T
    new = np.stack([np.stack([i, m[:, 0], m[:, 2]], 1), np.stack([m[:, 0], j, m[:, 1]], 1),
                    np.stack([m[:, 2], m[:, 1], k], 1), m], 1).reshape(-1, 3)
    return np.concatenate([verts, mids]), new


def _scanned_subject(tmp_path, scale: float, true_poses: bool):
    """A one-joint sphere subject: the variant (mesh.ply + rig.zarr) translated per frame, and gt meshes of the
    same sphere scaled by `scale` about its centre, with a different vertex count in every frame."""
    import trimesh

    from avatar.body.rig import Rig, write_rig
    from avatar.io.ply import write_ply

    r = 0.3
    m = trimesh.creation.icosphere(subdivisions=3, radius=r)
    v, f = np.asarray(m.vertices), np.asarray(m.faces, np.int64)
    write_ply(tmp_path / "mesh.ply", v, f)
    write_rig(tmp_path / "rig.zarr", Rig(["root"], np.array([-1]), np.zeros((1, 3), np.float32),
                                         np.ones((len(v), 1), np.float32)))
    T = 4
    frames = _frames(T=T, J=1)
    frames.rotations[:] = 0
    meshes = [(v, f), _split_faces(v, f), (np.concatenate([v, np.ones((5, 3))]), f), _split_faces(*_split_faces(v, f))]
    gv = [mv * scale + frames.translation[t] for t, (mv, _) in enumerate(meshes)]  # about the sphere's centre
    extra = dict(rotations=frames.rotations.copy(), translation=frames.translation.copy()) if true_poses else {}
    frames.gt = fr.GroundTruth.from_meshes(gv, [mf for _, mf in meshes], **extra)
    fr.write_frames(tmp_path / "frames.zarr", frames)
    return {"mesh": tmp_path / "mesh.ply", "rig": tmp_path / "rig.zarr"}, [len(x) for x in gv]


@pytest.mark.parametrize("scale, true_poses", [(1.0, True), (1.05, False)])
def test_evaluate_geometry_on_meshes_of_changing_size(tmp_path, scale, true_poses):
    from avatar.eval.stage import evaluate_geometry

    paths, counts = _scanned_subject(tmp_path, scale, true_poses)
    assert len(set(counts)) == 4  # every frame's gt mesh has its own vertex count
    options = {"frame_stride": 1, "n_samples": 4000, "seed": 0, "icp": False, "ne_resolution": 32}
    table = evaluate_geometry(tmp_path / "frames.zarr", "lbs", paths, "v", tmp_path / "g.csv", options)
    assert table["frame"].tolist() == [0, 1, 2, 3] and table["split"].tolist() == ["train"] * 3 + ["test"]
    # identical surfaces -> 0; the sphere scaled by 1.05 -> 0.05 r = 15 mm (within the icosphere's facets)
    np.testing.assert_allclose(table["chamfer_mm"], (scale - 1) * 300, atol=0.4)
    if true_poses:  # the variant is driven by the true poses
        assert (table["rot_err_deg"] < 1e-3).all() and (table["trans_err_cm"] < 1e-4).all()
    else:
        assert table[["rot_err_deg", "trans_err_cm", "rot_err_major_deg"]].isna().all().all()
    assert pd.read_csv(tmp_path / "g.csv")["chamfer_mm"].tolist() == pytest.approx(table["chamfer_mm"].tolist())


def test_evaluate_geometry_reads_one_gt_mesh_at_a_time(tmp_path, monkeypatch):
    """The gt meshes stay on disk: each evaluated frame's rows are read once, alone, and the metrics
    equal those of the same meshes held in memory."""
    from avatar.eval import stage
    from avatar.io import store

    paths, _ = _scanned_subject(tmp_path, 1.05, true_poses=False)
    options = {"frame_stride": 1, "n_samples": 2000, "seed": 0, "icp": False, "ne_resolution": 16}
    eager = fr.read_frames(tmp_path / "frames.zarr")
    eager.gt.mesh_verts, eager.gt.mesh_faces = np.asarray(eager.gt.mesh_verts), np.asarray(eager.gt.mesh_faces)
    reads = []
    real = store.LazyRows.__getitem__

    def recording(self, rows):
        reads.append((self.name, rows))
        return real(self, rows)

    monkeypatch.setattr(store.LazyRows, "__getitem__", recording)
    lazy = stage.evaluate_geometry(tmp_path / "frames.zarr", "lbs", paths, "v", tmp_path / "lazy.csv", options)
    vo, fo = eager.gt.mesh_vert_offsets, eager.gt.mesh_face_offsets
    assert [r for n, r in reads if n == "gt/mesh_verts"] == [slice(vo[t], vo[t + 1]) for t in range(4)]
    assert [r for n, r in reads if n == "gt/mesh_faces"] == [slice(fo[t], fo[t + 1]) for t in range(4)]
    monkeypatch.setattr(stage, "read_frames", lambda path, gt=True: eager)
    table = stage.evaluate_geometry(tmp_path / "frames.zarr", "lbs", paths, "v", tmp_path / "eager.csv", options)
    assert len(reads) == 8  # the in-memory meshes read nothing from disk
    pd.testing.assert_frame_equal(lazy, table)
    assert (lazy["chamfer_mm"] > 5).all()  # the scaled sphere: a real difference measured alike


def test_fit_quality_reports_only_what_the_ground_truth_holds(tmp_path):
    """Shape part needs gt/canonical_*, pose part the true poses; a scanned subject (meshes only) gets {}."""
    import json

    from avatar.eval.fit_quality import fit_quality
    from avatar.io.ply import read_ply

    paths, _ = _scanned_subject(tmp_path, 1.0, true_poses=True)
    full = fr.read_frames(tmp_path / "frames.zarr")
    write_group(tmp_path / "fitted_poses.zarr", {"rotations": full.rotations, "translation": full.translation + 0.01},
                {"fitted_frames": [0, 1, 2]})
    v, f = read_ply(paths["mesh"])
    mesh_only = {n: getattr(full.gt, n) for n in fr.GT_MESH_ARRAYS}
    cases = {
        "shape": dict(canonical_verts=v, canonical_faces=f),
        "poses": dict(rotations=full.gt.rotations, translation=full.gt.translation),
        "none": {},
    }
    reports = {}
    for name, extra in cases.items():
        frames = fr.read_frames(tmp_path / "frames.zarr")
        frames.gt = fr.GroundTruth(**mesh_only, **extra)
        fr.write_frames(tmp_path / f"frames_{name}.zarr", frames)
        reports[name] = fit_quality(tmp_path / f"frames_{name}.zarr", paths["mesh"], paths["mesh"], paths["rig"],
                                    tmp_path / "fitted_poses.zarr", tmp_path / f"{name}.json")
        assert json.loads((tmp_path / f"{name}.json").read_text()) == pytest.approx(reports[name])
    assert set(reports["shape"]) == {"chamfer_template_mm", "chamfer_fitted_mm", "normal_error_template",
                                     "normal_error_fitted"}
    assert reports["shape"]["chamfer_fitted_mm"] < 0.1  # the same sphere
    assert reports["poses"]["fitted_frames"] == 3 and "chamfer_fitted_mm" not in reports["poses"]
    assert reports["poses"]["trans_err_cm_after"] == pytest.approx(np.sqrt(3), rel=1e-4)  # 1 cm on each axis
    assert reports["none"] == {}


def test_rendering_masks_without_gt_masks_are_the_labels(tmp_path):
    """A scanned subject's gt/ holds meshes but no masks: the rendering metrics composite with the label masks."""
    from avatar.eval.rendering import evaluation_masks

    _scanned_subject(tmp_path, 1.0, true_poses=False)
    labels = np.random.default_rng(0).integers(0, 256, (4, 8, 8), dtype=np.uint8)
    write_group(tmp_path / "labels.zarr", {"masks": labels})
    frames = fr.read_frames(tmp_path / "frames.zarr")
    assert frames.gt is not None and frames.gt.masks is None
    masks, source = evaluation_masks(frames, tmp_path / "labels.zarr")
    assert source == "labels" and np.array_equal(masks, labels)
    frames.gt.masks = 255 - labels
    masks, source = evaluation_masks(frames, tmp_path / "labels.zarr")
    assert source == "gt" and np.array_equal(masks, 255 - labels)
