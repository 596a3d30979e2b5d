"""Workflow runs with SMPL-family readers and per-subject settings (subprocess snakemake, tiny sizes)."""

import json

import cv2
import numpy as np
import pytest
import torch

from tests.test_workflow import snakemake, workdir  # noqa: F401  (fixture)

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


def test_dry_run_three_formats_and_two_generated_subjects(workdir):  # noqa: F811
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


@pytest.mark.slow
def test_gvhmr_subject_fits_and_generated_subjects_run_in_parallel(workdir):  # noqa: F811
    """One real run: a GVHMR-style subject (images + hmr4d_results.pt written here) ingests, labels and fits
    on the tiny preset, while two generated subjects of one dataset (other seeds and builds) are ingested."""
    from avatar.body import retarget
    from avatar.body.smpl import SMPL_PELVIS
    from avatar.body.template import build_anny_template
    from avatar.synth.subject import SynthConfig, generate_subject

    subject = generate_subject(SynthConfig(n_frames=10, height=96, width=96, subdivide=0))  # the tiny preset size
    rt = retarget.build_retargeter(build_anny_template().rig)
    pose = retarget.template_to_smpl(rt, torch.as_tensor(subject.rotations, dtype=torch.float64))
    transl = retarget.smpl_translation(rt, pose[:, 0], torch.as_tensor(subject.translation, dtype=torch.float64))
    E = torch.as_tensor(subject.world_to_cam[0], dtype=torch.float64)
    pose[:, 0] = retarget.matrix_to_axis_angle(E[:3, :3] @ retarget.axis_angle_to_matrix(pose[:, 0]))  # incam
    J0 = torch.as_tensor(SMPL_PELVIS)
    transl_c = (transl + J0) @ E[:3, :3].T + E[:3, 3] - J0
    folder = workdir / "data/gv/clip1"
    (folder / "images").mkdir(parents=True)
    for t, img in enumerate(subject.images):
        cv2.imwrite(str(folder / "images" / f"{t:04d}.png"), img[..., ::-1])
    T = len(pose)
    incam = {"global_orient": pose[:, 0].float(), "body_pose": pose[:, 1:22].reshape(T, 63).float(),
             "betas": torch.zeros(T, 10), "transl": transl_c.float()}
    torch.save({"smpl_params_incam": incam, "smpl_params_global": incam,
                "K_fullimg": torch.as_tensor(subject.K)}, folder / "hmr4d_results.pt")
    (workdir / "config" / "three.yaml").write_text(THREE_FORMATS)
    (workdir / "config" / "fast.yaml").write_text(
        "canonical: {iterations: 6, target_faces: 800}\nsynthetic: {n_frames: 4, height: 32, width: 32, subdivide: 0}\n"
        "body_shape: {iterations: 2}\nlabels: {pose_guided: {rescale_passes: 0}}\n"  # shape fit, label rescaling: test_tiny_end_to_end
    )
    targets = ["results/gv/clip1/canonical/coarse.ply", "results/gen/a/frames.zarr", "results/gen/b/frames.zarr",
               "results/gen/b/template/rig.zarr"]
    res = snakemake(workdir, *targets, "--cores", "2", "--configfile", "config/tiny.yaml", "config/three.yaml",
                    "config/fast.yaml")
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
