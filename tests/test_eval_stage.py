"""Evaluation stage helpers and the metrics table: frame selection, variant poses, per-split means."""

import numpy as np
import pandas as pd
import pytest

from avatar.eval.collect import METRIC_COLUMNS, collect_metrics
from avatar.eval.stage import evaluation_frames, variant_poses
from avatar.io import frames as fr
from avatar.io.store import MissingArtifactError, write_group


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
