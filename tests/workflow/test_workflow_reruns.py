"""Results that match their inputs, on real tiny-preset runs.

- Two runs from scratch in two folders give byte-identical artifacts.
- A setting, a model, a label setting or a motion file changed, then the job that uses it killed with
  SIGKILL: the same command, with no flag, brings every result back in line with the config (the upstream
  digest in every rule's params, workflow/rules/common.smk; motion files are inputs of what reads them).

All scenarios start from copies of one finished run (module fixture), metadata included.
"""

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
import zarr

from avatar.io.compare import compare_trees

REPO = Path(__file__).resolve().parents[2]
SUBJECT = "results/synwild/00000_random"
TARGET = f"{SUBJECT}/metrics.csv"

pytestmark = pytest.mark.slow


def command(workdir: Path, *args: str, targets=(TARGET,)) -> list[str]:
    return [sys.executable, "-m", "snakemake", "--snakefile", str(REPO / "Snakefile"), "--directory", str(workdir),
            *targets, "--cores", "2", "--configfile", "config/tiny.yaml", *args]


def snakemake(workdir: Path, *args: str, targets=(TARGET,)) -> subprocess.CompletedProcess:
    return subprocess.run(command(workdir, *args, targets=targets), capture_output=True, text=True, timeout=1800,
                          cwd=workdir, env=dict(os.environ, PYTHONPATH=str(REPO)))


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("run_a")
    shutil.copytree(REPO / "config", root / "config")
    res = snakemake(root)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    return root


@pytest.fixture
def run_copy(tiny_run, tmp_path) -> Path:
    """A copy of the finished run (results, config and Snakemake's metadata, mtimes kept)."""
    shutil.copytree(tiny_run, tmp_path / "run", symlinks=True)
    return tmp_path / "run"


def test_two_clean_runs_are_byte_identical(tiny_run, tmp_path):
    other = tmp_path / "run_b"
    shutil.copytree(REPO / "config", other / "config")
    res = snakemake(other)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    result = compare_trees(tiny_run, other)
    assert {".ply", ".pt", ".csv", ".json", ".zarr"} <= result["kinds"].keys(), result["kinds"]
    assert not result["differ"], f"{len(result['differ'])} of {result['files']} artifacts differ: {result['differ'][:20]}"


def _run_and_kill(workdir: Path, script: str, *args: str, targets=(TARGET,)) -> None:
    """Start the command, SIGKILL the job running workflow/scripts/{script} as soon as it starts, and wait
    for Snakemake to give up."""
    proc = subprocess.Popen(command(workdir, *args, targets=targets), cwd=workdir, env=dict(os.environ, PYTHONPATH=str(REPO)),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    marker = f"{workdir}/.snakemake/scripts/"
    deadline, victim = time.time() + 900, None
    while victim is None and time.time() < deadline and proc.poll() is None:
        for pid in os.listdir("/proc"):
            try:
                cmdline = Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace")
            except (OSError, ValueError):
                continue
            if pid.isdigit() and marker in cmdline and cmdline.rstrip("\0").endswith(f".{script}"):
                victim = int(pid)
                break
        time.sleep(0.1)
    assert victim is not None, f"no {script} job started"
    time.sleep(1.0)  # into its imports or its work, before its outputs
    os.kill(victim, signal.SIGKILL)
    assert proc.wait(timeout=900) != 0


def _planned(workdir: Path, *args: str, targets=(TARGET,)) -> set[str]:
    res = snakemake(workdir, "-n", *args, targets=targets)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    return set(re.findall(r"^(?:local)?rule (\w+):", res.stdout, re.M))


# Every rule the main target runs, and those downstream of the labels (everything after ingest and templates).
MAIN_RULES = {"ingest_subject", "build_template", "infer_labels", "fit_body_shape", "fit_canonical",
              "subdivide_canonical", "train_njf_coarse", "train_njf_fine", "refine_test_poses", "evaluate_geometry",
              "align_train_poses", "train_gaussians", "evaluate_rendering", "collect_metrics"}
AFTER_LABELS = MAIN_RULES - {"ingest_subject", "build_template"}


def test_changed_setting_survives_a_kill(run_copy):
    """The issue's probe: njf.fine.iterations changed, train_njf killed, the same command again."""
    (run_copy / "config" / "change.yaml").write_text("njf:\n  fine:\n    iterations: 12\n")
    args = ("--configfile", "config/tiny.yaml", "config/change.yaml")
    _run_and_kill(run_copy, "train_njf.py", *args)
    base = run_copy / SUBJECT
    assert not (base / "njf_fine" / "model.pt").exists()  # Snakemake removed the killed job's outputs
    assert _planned(run_copy, *args) >= {"train_njf_fine", "refine_test_poses", "evaluate_geometry",
                                         "train_gaussians", "evaluate_rendering", "collect_metrics"}
    res = snakemake(run_copy, *args)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    assert json.loads((base / "njf_fine" / "report.json").read_text())["iterations"] == 12
    model = (base / "njf_fine" / "model.pt").stat().st_mtime
    for later in ("metrics.csv", "gaussians/model.pt", "njf_fine/eval/geometry.csv", "ours/eval/rendering.csv"):
        assert (base / later).stat().st_mtime > model, later
    assert _planned(run_copy, *args) == set()


def test_changed_label_setting_survives_a_kill(run_copy):
    (run_copy / "config" / "change.yaml").write_text("labels:\n  normals:\n    smooth_sigma: 2.5\n")
    args = ("--configfile", "config/tiny.yaml", "config/change.yaml")
    _run_and_kill(run_copy, "infer_labels.py", *args)
    assert _planned(run_copy, *args) == AFTER_LABELS
    res = snakemake(run_copy, *args)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    assert _normals_provenance(run_copy)["params"]["smooth_sigma"] == 2.5
    assert _planned(run_copy, *args) == set()


def _normals_provenance(workdir: Path) -> dict:
    return zarr.open_group(str(workdir / SUBJECT / "labels.zarr"), mode="r").attrs["provenance"]["normals"]


def _normal_model(path: Path) -> Path:
    """A Sapiens-like normal model of dynamic size: every pixel faces the camera (Sapiens' +z)."""

    class Frontal(torch.nn.Module):
        def forward(self, x):  # [B,3,H,W] -> [B,3,H/2,W/2]
            half = x[:, :, ::2, ::2] * 0.0
            return torch.cat([half[:, :2], half[:, 2:] + 1.0], 1)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(Frontal().eval(), (torch.zeros(1, 3, 96, 96),), str(path), input_names=["input"],
                          output_names=["output"], dynamic_axes={"input": {0: "b", 2: "h", 3: "w"},
                                                                 "output": {0: "b", 2: "h", 3: "w"}},
                          dynamo=False, opset_version=17)
    return path


def test_changed_model_survives_a_kill(run_copy):
    """A normal model configured on a finished run: after a kill of the label job, the same command reruns
    every stage from the labels on, with the model's normals; a missing model path stops before any job."""
    model = _normal_model(run_copy / "normal.onnx")
    (run_copy / "config" / "change.yaml").write_text(
        f"models:\n  sapiens_normal: {model}\nlabels:\n  sapiens_input_hw: [96, 96]\n")
    args = ("--configfile", "config/tiny.yaml", "config/change.yaml")
    _run_and_kill(run_copy, "infer_labels.py", *args)
    assert _planned(run_copy, *args) == AFTER_LABELS
    res = snakemake(run_copy, *args)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    assert _normals_provenance(run_copy)["kind"] == "model"  # the model's normals, not the fallback's
    assert _planned(run_copy, *args) == set()
    model.rename(run_copy / "moved.onnx")
    res = snakemake(run_copy, "-n", *args)
    assert res.returncode != 0 and f"sapiens_normal = {model} does not exist" in res.stdout + res.stderr



def _aist(path: Path, frames: int, seed: int) -> None:
    """An AIST++ motion file (60 fps): small random SMPL poses, no translation."""
    rng = np.random.default_rng(seed)
    np.savez(path, poses=rng.normal(scale=0.2, size=(frames, 72)), trans=np.zeros((frames, 3)))


def test_edited_motion_file_survives_a_kill(run_copy):
    """The export's motion read from a file: after a finished export and animation, the file is rewritten
    with more frames and the export job killed. The same command rebuilds the export and the animation
    from the new file, then has nothing to do."""
    (run_copy / "motions").mkdir()
    _aist(run_copy / "motions" / "dance.npz", 16, seed=0)
    (run_copy / "config" / "dance.yaml").write_text(
        "export:\n  motion: dance\n  ply_stride: 4\n"
        "animation:\n  motions:\n    dance: {source: aist, path: motions/dance.npz}\n")
    args = ("--configfile", "config/tiny.yaml", "config/dance.yaml")
    targets = (f"{SUBJECT}/export/avatar.glb", f"{SUBJECT}/animation/dance.mp4")
    res = snakemake(run_copy, *args, targets=targets)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    base = run_copy / SUBJECT
    assert json.loads((base / "animation" / "dance.json").read_text())["frames"] == 8  # 60 fps -> 30
    _aist(run_copy / "motions" / "dance.npz", 24, seed=1)
    _run_and_kill(run_copy, "export_avatar.py", *args, targets=targets)
    assert _planned(run_copy, *args, targets=targets) == {"export", "animate"}
    res = snakemake(run_copy, *args, targets=targets)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    assert json.loads((base / "export" / "export.json").read_text())["motion_frames"] == 12
    assert json.loads((base / "animation" / "dance.json").read_text())["frames"] == 12
    assert sorted(p.name for p in (base / "export" / "motion_frames").glob("mesh_frame_*")) == [
        "mesh_frame_0000.ply", "mesh_frame_0004.ply", "mesh_frame_0008.ply"]
    assert _planned(run_copy, *args, targets=targets) == set()
