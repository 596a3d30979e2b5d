"""Workflow runs with the subject readers (the video format, SMPL-family poses) and per-subject settings
(subprocess snakemake, tiny sizes).

The two real runs share one Snakemake invocation (`reader_runs`): a subject in the documented video format,
a GVHMR-style subject and two generated subjects, planned as one DAG on two cores; each test reads its
own subjects' results.
"""

import json
import shutil

import cv2
import numpy as np
import pandas as pd
import pytest
import torch

from tests.helpers.workflow import REPO, TARGET, snakemake

THREE_FORMATS = """
datasets:
  gv:
    root: data/gv
    reader: smpl_video
    subjects:
      clip1: {}
  v2a:
    root: data/v2a
    reader: vid2avatar
    reader_options: {stride: 2}
    subjects:
      seq1:
        reader_options: {max_frames: 5}
  gen:
    root: data/gen
    reader: synthetic
    subjects:
      a:
        synthetic: {seed: 1}
      b:
        synthetic: {seed: 2, phenotype: {height: 0.9}}
        template: {phenotype: {height: 0.8}}
"""


def test_dry_run_three_formats_and_two_generated_subjects(workdir):
    (workdir / "config" / "three.yaml").write_text(THREE_FORMATS)
    for folder in ("data/gv/clip1", "data/v2a/seq1"):
        (workdir / folder).mkdir(parents=True)
    res = snakemake(workdir, "all", "-n", "--configfile", "config/tiny.yaml", "config/three.yaml")
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    out = res.stdout + res.stderr
    for subject in ("gv/clip1", "v2a/seq1", "gen/a", "gen/b"):
        for stage in ("frames.zarr", "template/rig.zarr", "labels.zarr", "canonical/coarse.ply", "metrics.csv"):
            assert f"results/{subject}/{stage}" in out, (subject, stage)
    # The SMPL readers retarget to the subject's own template: build_template feeds their ingest.
    res = snakemake(workdir, "results/gv/clip1/frames.zarr", "-n", "--configfile", "config/tiny.yaml",
                    "config/three.yaml")
    assert "build_template" in res.stdout + res.stderr
    res = snakemake(workdir, "results/gen/a/frames.zarr", "-n", "--configfile", "config/tiny.yaml", "config/three.yaml")
    assert "build_template" not in res.stdout + res.stderr


def write_video_subject(frames, folder):
    """A subject folder in the documented input format (images/, cameras.npz, poses.npz), no ground truth."""
    (folder / "images").mkdir(parents=True)
    for t, image in enumerate(frames.images):
        cv2.imwrite(str(folder / "images" / f"{t:04d}.png"), image[..., ::-1])
    np.savez(folder / "cameras.npz", K=frames.K, world_to_cam=frames.world_to_cam)
    np.savez(folder / "poses.npz", rotations=frames.rotations, translation=frames.translation)


def write_gvhmr_subject(subject, folder):
    """Images and GVHMR's hmr4d_results.pt (SMPL-X camera-frame parameters and intrinsics) of a synthetic
    subject, its poses retargeted template -> SMPL and moved into the camera frame."""
    from avatar.body import retarget
    from avatar.body.smpl import SMPL_PELVIS
    from avatar.body.template import build_anny_template

    rt = retarget.build_retargeter(build_anny_template().rig)
    pose = retarget.template_to_smpl(rt, torch.as_tensor(subject.rotations, dtype=torch.float64))
    transl = retarget.smpl_translation(rt, pose[:, 0], torch.as_tensor(subject.translation, dtype=torch.float64))
    E = torch.as_tensor(subject.world_to_cam[0], dtype=torch.float64)
    pose[:, 0] = retarget.matrix_to_axis_angle(E[:3, :3] @ retarget.axis_angle_to_matrix(pose[:, 0]))  # incam
    J0 = torch.as_tensor(SMPL_PELVIS)
    transl_c = (transl + J0) @ E[:3, :3].T + E[:3, 3] - J0
    (folder / "images").mkdir(parents=True)
    for t, img in enumerate(subject.images):
        cv2.imwrite(str(folder / "images" / f"{t:04d}.png"), img[..., ::-1])
    T = len(pose)
    incam = {"global_orient": pose[:, 0].float(), "body_pose": pose[:, 1:22].reshape(T, 63).float(),
             "betas": torch.zeros(T, 10), "transl": transl_c.float()}
    torch.save({"smpl_params_incam": incam, "smpl_params_global": incam,
                "K_fullimg": torch.as_tensor(subject.K)}, folder / "hmr4d_results.pt")


# Few iterations: the fits and refinement run, their quality is test_tiny_end_to_end's. Only the LBS variants
# are evaluated (the NJF stages read frames without ground truth whatever the source, and
# test_tiny_end_to_end runs them); the generated subjects are small (their ingest is what is tested).
FAST = """
evaluation: {variants: [template_lbs, canonical_lbs]}
body_shape: {iterations: 2}
canonical: {iterations: 6, target_faces: 800}
refinement: {iterations: 2}
synthetic: {n_frames: 4, height: 32, width: 32, subdivide: 0}
"""
VIDEO = "results/synwild/00000_random"  # the tiny preset's demo subject, read from data/ in the video format


@pytest.fixture(scope="module")
def reader_runs(tmp_path_factory):
    """One Snakemake run, on two cores, of: the video-format subject (metrics.csv), the GVHMR-style subject
    (through the fit), the two generated subjects of one dataset (ingest, and b's own template)."""
    root = tmp_path_factory.mktemp("readers")
    shutil.copytree(REPO / "config", root / "config")
    from avatar.synth.subject import SynthConfig, generate_subject

    subject = generate_subject(SynthConfig(n_frames=10, height=96, width=96, subdivide=0))  # the tiny preset size
    write_video_subject(subject, root / "data/synwild/00000_random")
    write_gvhmr_subject(subject, root / "data/gv/clip1")
    (root / "config" / "three.yaml").write_text(THREE_FORMATS)
    (root / "config" / "fast.yaml").write_text(FAST)
    targets = [TARGET, "results/gv/clip1/canonical/coarse.ply", "results/gen/a/frames.zarr",
               "results/gen/b/frames.zarr", "results/gen/b/template/rig.zarr"]
    res = snakemake(root, *targets, "--cores", "2", "--configfile", "config/tiny.yaml", "config/three.yaml",
                    "config/fast.yaml")
    return root, res


@pytest.mark.slow
def test_tiny_end_to_end_on_real_format_data(reader_runs):
    """A subject folder in the documented input format (images/, cameras.npz, poses.npz), no ground
    truth: the video reader, the classical labels, the fits, refinement and evaluation run; geometry
    metrics stay empty. Only the LBS variants, at few iterations: the NJF stages read frames without
    ground truth whatever the source, and test_tiny_end_to_end runs them."""
    workdir, res = reader_runs
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    metrics = pd.read_csv(workdir / TARGET)
    assert list(metrics["variant"].unique()) == ["template_lbs", "canonical_lbs"]
    assert metrics["data_source"].str.startswith("video:").all()
    assert metrics["chamfer_mm"].isna().all()
    geometry_rows = metrics[metrics["split"] == "all"]  # no ground truth: no geometry per split
    assert (geometry_rows["n_frames"] == 0).all() and geometry_rows["psnr"].isna().all()
    # Rendering metrics (NJF and Gaussian variants, not run here) use the label masks without ground
    # truth: tests/unit/test_train_gaussians.py::test_rendering_masks_fall_back_to_the_labels.
    base = workdir / VIDEO
    assert (base / "canonical/coarse.ply").exists()
    report = (base / "canonical/fit_report.json").read_text()
    assert "chamfer_fitted_mm" not in report  # nothing to measure against without ground truth
    assert "SYNTHETIC" not in (base / "logs/ingest_subject.log").read_text()


@pytest.mark.slow
def test_gvhmr_subject_fits_and_generated_subjects_run_in_parallel(reader_runs):
    """One real run: a GVHMR-style subject (images + hmr4d_results.pt written here) ingests, labels and fits
    on the tiny preset, while two generated subjects of one dataset (other seeds and builds) are ingested."""
    workdir, res = reader_runs
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    base = workdir / "results/gv/clip1"
    report = json.loads((base / "canonical/fit_report.json").read_text())
    assert report
    from avatar.io.frames import read_frames

    frames = read_frames(base / "frames.zarr")
    assert frames.provenance["source"] == "smpl_video" and frames.provenance["pose_model"] == "smplx"
    assert np.abs(frames.world_to_cam - np.diag([1.0, -1.0, -1.0, 1.0])).max() < 1e-6

    from avatar.body.rig import read_rig_attrs

    a, b = (read_frames(workdir / f"results/gen/{s}/frames.zarr") for s in "ab")
    assert a.provenance["seed"] == 1 and b.provenance["seed"] == 2
    pa, pb = a.provenance["config"]["phenotype"], b.provenance["config"]["phenotype"]
    assert pa["height"] == 0.6 and pb["height"] == 0.9 and pb["gender"] == pa["gender"] == 0.3  # merged label by label
    assert not np.array_equal(a.images, b.images)
    assert read_rig_attrs(workdir / "results/gen/b/template/rig.zarr")["provenance"]["phenotype"]["height"] == 0.8
