"""Workflow tests: dry run, DAG, lint, and a real end-to-end run of the tiny preset.

Real runs go through a subprocess with one temporary working directory per test.
"""

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
import yaml

from avatar.synth.subject import SynthConfig
from tests.helpers.workflow import REPO, TARGET, snakemake

BASE = "results/synwild/00000_random"


@pytest.fixture(scope="module")
def tiny_all_dry_run(tmp_path_factory):
    """`snakemake all -n` with the tiny preset, run once for the tests that read its plan."""
    root = tmp_path_factory.mktemp("dry_run")
    shutil.copytree(REPO / "config", root / "config")
    return snakemake(root, "all", "-n", "--configfile", "config/tiny.yaml")


@pytest.fixture(scope="module")
def metrics_dag(tmp_path_factory):
    """`snakemake TARGET --dag` with the tiny preset (one dot node per job, labelled with its rule), run once."""
    root = tmp_path_factory.mktemp("dag")
    shutil.copytree(REPO / "config", root / "config")
    return snakemake(root, TARGET, "--dag", "--configfile", "config/tiny.yaml")


def test_metrics_target_plans_every_stage(metrics_dag):
    res = metrics_dag
    assert res.returncode == 0, res.stderr
    out = res.stdout
    for rule in ["ingest_subject", "build_template", "infer_labels", "fit_body_shape", "fit_canonical",
                 "refine_test_poses", "evaluate_geometry", "align_train_poses", "train_gaussians",
                 "evaluate_rendering", "collect_metrics"]:
        assert rule in out, f"{rule} missing from the dry run"


@pytest.mark.parametrize("preset", ["tiny", "paper"])
def test_presets_validate(workdir, tiny_all_dry_run, preset):
    res = tiny_all_dry_run if preset == "tiny" else snakemake(workdir, "all", "-n", "--configfile", f"config/{preset}.yaml")
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]


def test_rule_all_includes_fine_mesh_not_flow(tiny_all_dry_run):
    """`all` builds the fine mesh and the fit-quality report; not flow.zarr, which no training or evaluation
    stage reads (the report asks for it: test_export_animation_report_are_own_targets)."""
    res = tiny_all_dry_run
    assert res.returncode == 0, res.stderr
    rules = _rules(res.stdout)
    assert {"subdivide_canonical", "evaluate_fit"} <= rules and "infer_flow" not in rules


def test_ablation_target_is_off_the_main_path(workdir, tiny_all_dry_run):
    ablation = TARGET.replace("metrics.csv", "ablation.csv")
    res = snakemake(workdir, ablation, "-n", "--configfile", "config/tiny.yaml")
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    out = res.stdout + res.stderr
    assert "collect_ablation" in out and "collect_metrics" not in out
    for variant in ["njf_fine", "njf_no_sdf", "njf_no_residual", "njf_no_screening", "njf_no_c2f"]:
        assert f"{variant}/eval/geometry.csv" in out and f"{variant}/eval/poses.zarr" in out, variant
    res = tiny_all_dry_run
    assert res.returncode == 0 and "collect_ablation" not in res.stdout + res.stderr


def _rules(out: str) -> set[str]:
    return set(re.findall(r"^(?:local)?rule (\w+):", out, re.M))


def test_export_animation_report_are_own_targets(workdir, tiny_all_dry_run):
    """`all` (the main command) does not pay for them; each target pulls in what it needs."""
    res = tiny_all_dry_run
    assert res.returncode == 0, res.stderr
    assert not _rules(res.stdout) & {"export", "animate", "report", "summary"}
    base = "results/synwild/00000_random"
    res = snakemake(workdir, f"{base}/report.html", "summary", "-n", "--configfile", "config/tiny.yaml")
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    assert {"export", "animate", "report", "summary", "collect_metrics", "infer_flow"} <= _rules(res.stdout)
    assert f"{base}/animation/turn_and_bend.mp4" in res.stdout


def test_summary_covers_every_subject(workdir):
    (workdir / "config" / "two.yaml").write_text(
        "datasets:\n  synwild:\n    root: data/synwild\n    synthetic_fallback: true\n"
        "    subjects:\n      00000_random: {}\n      00001_other: {}\n"
    )
    res = snakemake(workdir, "summary", "-n", "--configfile", "config/tiny.yaml", "config/two.yaml")
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    for s in ("00000_random", "00001_other"):
        assert f"results/synwild/{s}/metrics.csv" in res.stdout


def test_second_subject_overlay_is_a_config_only_subject(workdir):
    """config/second_subject.yaml adds 00007_fast beside the demo subject: its own target plans every
    stage for it alone, and its synthetic settings are valid and differ from the demo's where issue 9 asks."""
    target = "results/synwild/00007_fast/metrics.csv"
    res = snakemake(workdir, target, "-n", "--cores", "2", "--configfile", "config/second_subject.yaml")
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    assert {"ingest_subject", "fit_body_shape", "fit_canonical", "train_njf_fine", "collect_metrics"} <= _rules(res.stdout)
    assert "results/synwild/00007_fast/frames.zarr" in res.stdout and "00000_random" not in res.stdout
    base = yaml.safe_load((REPO / "config/config.yaml").read_text())["synthetic"]
    overlay = yaml.safe_load((REPO / "config/second_subject.yaml").read_text())
    subject = overlay["datasets"]["synwild"]["subjects"]["00007_fast"]
    assert subject["synthetic_fallback"] is True
    demo, other = SynthConfig.from_options(base), SynthConfig.from_options({**base, **subject["synthetic"]})
    for key in ("seed", "phenotype", "texture_scale_m", "wrinkle_amplitude_mm", "motion", "pose_noise_frames"):
        assert getattr(other, key) != getattr(demo, key), key


def test_dag_is_dot(metrics_dag):
    res = metrics_dag
    assert res.returncode == 0, res.stderr
    assert res.stdout.lstrip().startswith("digraph"), res.stdout[:200]
    assert "collect_metrics" in res.stdout and "ingest_subject" in res.stdout


def test_lint_is_clean(workdir):
    res = snakemake(workdir, "--lint")
    assert res.returncode == 0, res.stdout + res.stderr
    assert "Congratulations" in res.stdout + res.stderr, res.stdout + res.stderr


def test_config_schema_rejects_unknown_keys(workdir):
    (workdir / "config" / "bad.yaml").write_text("evaluation:\n  frame_strid: 2\n")
    res = snakemake(workdir, TARGET, "-n", "--configfile", "config/bad.yaml")
    assert res.returncode != 0
    assert "frame_strid" in res.stdout + res.stderr


def test_a_renamed_key_names_its_new_name(workdir):
    (workdir / "config" / "old.yaml").write_text("njf:\n  fine:\n    lam: 2.0\ncanonical:\n  joint_follow: 0.5\n")
    res = snakemake(workdir, TARGET, "-n", "--configfile", "config/old.yaml")
    assert res.returncode != 0
    out = res.stdout + res.stderr
    assert "config key njf.fine.lam is now njf.fine.screening_weight" in out
    assert "config key canonical.joint_follow is now canonical.joints_follow_fit" in out


def test_rgb_steps_that_do_not_match_the_levels_fail_before_any_job(workdir):
    (workdir / "config" / "levels.yaml").write_text("rendering:\n  rgb_scales: [0.5, 1.0]\n")
    res = snakemake(workdir, TARGET, "-n", "--configfile", "config/levels.yaml")
    assert res.returncode != 0
    assert "rendering.rgb_iterations: [6, 6, 30] must be one count, or one per level" in res.stdout + res.stderr


def test_missing_subject_without_fallback_fails_clearly(workdir):
    (workdir / "config" / "nofb.yaml").write_text(
        "datasets:\n  synwild:\n    root: data/synwild\n    subjects:\n      00000_random:\n"
        "        synthetic_fallback: false\n"
    )
    res = snakemake(workdir, "results/synwild/00000_random/frames.zarr", "--cores", "1",
                    "--configfile", "config/nofb.yaml")
    assert res.returncode != 0
    log = (workdir / "results/synwild/00000_random/logs/ingest_subject.log").read_text()
    assert "does not exist and synthetic_fallback is off" in log
    assert not (workdir / "results/synwild/00000_random/frames.zarr").exists()


# One bad subject and one bad dataset name: the schema's name patterns themselves are checked name by
# name in-process (tests/unit/test_config_schema.py::test_names_that_could_escape_results_fail).
@pytest.mark.parametrize("dataset, subject", [("synwild", "../../../escaped"), ("../up", "s1")])
def test_unsafe_names_fail_at_validation_before_any_job(workdir, dataset, subject):
    (workdir / "config" / "names.yaml").write_text(
        f"datasets:\n  '{dataset}':\n    root: data\n    subjects:\n      '{subject}':\n        synthetic_fallback: true\n")
    res = snakemake(workdir, "all", "--cores", "1", "--configfile", "config/names.yaml")
    out = res.stdout + res.stderr
    assert res.returncode != 0 and "does not match" in out and "Error validating config file" in out, out[-2000:]
    assert not (workdir / "results").exists() and not (workdir.parent / "escaped").exists()


def test_configured_model_that_is_missing_stops_the_dag(workdir):
    (workdir / "config" / "model.yaml").write_text("models:\n  sapiens_seg: models/seg.onnx\n")
    res = snakemake(workdir, TARGET, "-n", "--configfile", "config/model.yaml")
    out = res.stdout + res.stderr
    assert res.returncode != 0 and "config models: sapiens_seg = models/seg.onnx does not exist" in out, out[-2000:]


@pytest.mark.parametrize("motion", ["../../../../escape", "a/b", ".hidden"])
def test_unsafe_motion_names_fail_at_validation_before_any_job(workdir, motion):
    """A motion name is a file name under animation/ (and of the report's videos): one that could leave
    results/ stops at validation, before any job or log is written."""
    (workdir / "config" / "motion.yaml").write_text(
        f"animation:\n  motions:\n    '{motion}': {{source: builtin, motion: turn_and_bend, n_frames: 8}}\n")
    res = snakemake(workdir, f"{BASE}/report.html", "--cores", "1", "--configfile", "config/tiny.yaml",
                    "config/motion.yaml")
    out = res.stdout + res.stderr
    assert res.returncode != 0 and "does not match" in out and "Error validating config file" in out, out[-2000:]
    assert not (workdir / "results").exists() and not list(workdir.glob("**/escape*"))


def completed_run(workdir: Path, targets: list[str], *configs: str) -> None:
    """A results tree that Snakemake takes for a finished run of `targets`, without running a job: every
    output the dry run plans is made empty (a folder for a .zarr or a name without a suffix, the workflow's
    directory() outputs), then `--touch --forceall` records each job as run, with its params and inputs, as
    a real run does. A later dry run plans only what a change reruns."""
    args = ["--configfile", *configs]
    res = snakemake(workdir, *targets, "-n", *args)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    for line in re.findall(r"^    output: (.*)$", res.stdout, re.M):
        for name in line.split(", "):
            path = workdir / name
            if path.suffix in ("", ".zarr"):
                path.mkdir(parents=True, exist_ok=True)
            else:
                path.parent.mkdir(parents=True, exist_ok=True)
                path.touch()
    res = snakemake(workdir, *targets, "--touch", "--forceall", "--cores", "1", *args)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    assert "Nothing to be done" in snakemake(workdir, *targets, "-n", *args).stdout


def test_adding_a_motion_reruns_neither_export_nor_another_animation(workdir):
    """export's params hold only export.motion's entry and animation.fps, animate's only its own motion's
    entry and the render settings. So after a completed run (recorded by --touch, see completed_run), a
    second motion in animation.motions plans no job for the finished targets, and only its own animate job
    when it is asked for."""
    targets = [f"{BASE}/export/avatar.glb", f"{BASE}/animation/turn_and_bend.mp4"]
    completed_run(workdir, targets, "config/tiny.yaml")
    (workdir / "config" / "wave.yaml").write_text(
        "animation:\n  motions:\n    wave: {source: builtin, motion: turn_and_bend, n_frames: 8}\n")
    res = snakemake(workdir, *targets, "-n", "--configfile", "config/tiny.yaml", "config/wave.yaml")
    assert res.returncode == 0 and "Nothing to be done" in res.stdout, res.stdout[-3000:]
    res = snakemake(workdir, *targets, f"{BASE}/animation/wave.mp4", "-n", "--configfile", "config/tiny.yaml",
                    "config/wave.yaml")
    assert res.returncode == 0 and re.search(r"^animate +1$", res.stdout, re.M), res.stdout[-3000:]
    assert re.search(r"^total +1$", res.stdout, re.M) and "subject=00000_random, motion=wave" in res.stdout


@pytest.mark.parametrize("export_motion, planned", [("dance", {"export", "animate"}), ("turn_and_bend", {"animate"})])
def test_an_edited_motion_file_reruns_what_reads_it(workdir, export_motion, planned):
    """A motion read from a file has the file as an input of animate, and of export when it is
    export.motion: after a completed run, a rewritten file plans those jobs again, for that reason (animate
    also after export, whose mesh it reads)."""
    (workdir / "motions").mkdir()
    (workdir / "motions" / "dance.npz").write_bytes(b"first")
    (workdir / "config" / "dance.yaml").write_text(
        f"export:\n  motion: {export_motion}\n"
        "animation:\n  motions:\n    dance: {source: aist, path: motions/dance.npz}\n")
    targets = [f"{BASE}/export/avatar.glb", f"{BASE}/animation/dance.mp4"]
    completed_run(workdir, targets, "config/tiny.yaml", "config/dance.yaml")
    (workdir / "motions" / "dance.npz").write_bytes(b"second")
    res = snakemake(workdir, *targets, "-n", "--configfile", "config/tiny.yaml", "config/dance.yaml")
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    assert _rules(res.stdout) == planned, res.stdout[-3000:]
    assert "reason: Updated input files: motions/dance.npz" in res.stdout, res.stdout[-3000:]


def fails_before_any_job(workdir: Path, target: str, overlay: str, message: str) -> None:
    """The tiny preset with `overlay` (a YAML config file's text) stops with `message` before any job runs:
    no results/ folder."""
    (workdir / "config" / "overlay.yaml").write_text(overlay)
    res = snakemake(workdir, f"{BASE}/{target}", "--cores", "1", "--configfile", "config/tiny.yaml",
                    "config/overlay.yaml")
    out = res.stdout + res.stderr
    assert res.returncode != 0 and message in out, out[-2000:]
    assert not (workdir / "results").exists()


@pytest.mark.parametrize("target, overlay", [
    ("animation/dance.mp4", ""),
    ("export/avatar.glb", "export:\n  motion: dance\n"),
])
def test_a_missing_motion_file_fails_before_any_job(workdir, target, overlay):
    fails_before_any_job(workdir, target, overlay + "animation:\n  motions:\n    dance: {source: aist, path: motions/dance.npz}\n",
                         "config animation.motions.dance: path motions/dance.npz does not exist")


def test_an_unknown_export_motion_fails_before_any_job(workdir):
    fails_before_any_job(workdir, "export/avatar.glb", "export:\n  motion: nope\n",
                         "config export.motion: 'nope' is not in animation.motions (has ['turn_and_bend']")


def test_a_missing_spread_file_fails_before_any_job(workdir):
    fails_before_any_job(workdir, "report.html", "report:\n  spread: experiments/results/nope.json\n",
                         f"config report.spread: {REPO}/experiments/results/nope.json does not exist")


def test_export_frame_out_of_range_fails_before_any_job(workdir):
    """With the subject's frames.zarr on disk, gaussians.export_frame is checked against its frame count
    before the DAG, whatever the target; without it, the dry run plans the frame export (its job checks,
    tests/unit/test_train_gaussians.py::test_posed_export_checks_the_frame_before_loading_anything)."""
    from tests.helpers.frames import make_frames

    from avatar.io.frames import write_frames

    (workdir / "config" / "frame.yaml").write_text("gaussians:\n  export_frame: 99\n")
    res = snakemake(workdir, "all", "-n", "--configfile", "config/tiny.yaml", "config/frame.yaml")
    assert res.returncode == 0 and "export_gaussians_frame" in res.stdout, res.stdout[-2000:] + res.stderr[-2000:]
    write_frames(workdir / BASE / "frames.zarr", make_frames(T=3, gt=False))
    res = snakemake(workdir, TARGET, "--cores", "1", "--configfile", "config/tiny.yaml", "config/frame.yaml")
    out = res.stdout + res.stderr
    assert res.returncode != 0, out[-2000:]
    assert f"config gaussians.export_frame: frame 99 is outside {BASE}/frames.zarr's 3 frames (0..2)" in out, out[-2000:]
    assert sorted(p.name for p in (workdir / BASE).iterdir()) == ["frames.zarr"]


def test_a_failed_frame_export_keeps_the_canonical_ply(workdir):
    """The canonical and the posed Gaussian PLYs are separate jobs: a new export_frame plans only the posed
    one, and when that job fails (here on the empty inputs completed_run leaves) Snakemake removes its
    output only; the canonical PLY stays as it was."""
    ply = [f"{BASE}/export/gaussians_canonical.ply", f"{BASE}/export/gaussians_frame_0.ply"]
    completed_run(workdir, ply, "config/tiny.yaml")
    (workdir / ply[0]).write_text("canonical")
    (workdir / "config" / "frame.yaml").write_text("gaussians:\n  export_frame: 1\n")
    posed = f"{BASE}/export/gaussians_frame_1.ply"
    res = snakemake(workdir, ply[0], posed, "-n", "--configfile", "config/tiny.yaml", "config/frame.yaml")
    assert res.returncode == 0 and _rules(res.stdout) == {"export_gaussians_frame"}, res.stdout[-3000:]
    res = snakemake(workdir, ply[0], posed, "--cores", "1", "--configfile", "config/tiny.yaml", "config/frame.yaml")
    assert res.returncode != 0 and "export_gaussians_frame" in res.stdout + res.stderr
    assert (workdir / ply[0]).read_text() == "canonical" and not (workdir / posed).exists()


def test_export_declares_its_ply_sequence(workdir):
    """Every file export writes is a declared output: the PLY sequence is the directory() output
    export/motion_frames/ (tests/unit/test_export_stage.py::test_export_folder checks that the library writes
    nothing else)."""
    from avatar.export.stage import SEQUENCE_DIR

    res = snakemake(workdir, f"{BASE}/export/avatar.glb", "-n", "--configfile", "config/tiny.yaml")
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    job = res.stdout.split("rule export:", 1)[1]
    outputs = re.search(r"^    output: (.*)$", job, re.M).group(1).split(", ")
    assert {Path(p).name for p in outputs} == {"avatar.glb", "mesh_canonical.ply", SEQUENCE_DIR, "export.json"}
    assert all(Path(p).parent.name == "export" for p in outputs)


@pytest.mark.slow
def test_hard_kill_recovery(workdir):
    """Snakemake killed hard (kill -9) mid-job: the next run asks for --unlock (README); after it,
    the default profile's rerun-incomplete redoes the output without a flag, and the atomic writer
    removes the temporaries the killed job left behind."""
    import signal
    import time

    target = "results/synwild/00000_random/frames.zarr"
    cmd = [sys.executable, "-m", "snakemake", "--snakefile", str(REPO / "Snakefile"), "--directory", str(workdir),
           target, "--cores", "1", "--configfile", "config/tiny.yaml"]
    proc = subprocess.Popen(cmd, cwd=workdir, env=dict(os.environ, PYTHONPATH=str(REPO)), start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    marker = workdir / ".snakemake" / "incomplete"
    deadline = time.time() + 600
    while not (marker.is_dir() and any(marker.iterdir())) and time.time() < deadline and proc.poll() is None:
        time.sleep(0.2)
    assert proc.poll() is None, "the job finished before it could be killed"
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    base = workdir / "results/synwild/00000_random"
    # What a kill during output writing leaves: a half-written temporary, or an output Snakemake never
    # marked complete (a writer killed right after its rename).
    (base / ".tmp-0123abcd-frames.zarr").mkdir(parents=True)
    (base / "frames.zarr").mkdir(exist_ok=True)
    res = snakemake(workdir, target, "--cores", "1", "--configfile", "config/tiny.yaml")
    assert res.returncode != 0 and "--unlock" in res.stdout + res.stderr
    assert snakemake(workdir, "--unlock", "--configfile", "config/tiny.yaml").returncode == 0
    res = snakemake(workdir, target, "--cores", "1", "--configfile", "config/tiny.yaml")
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    assert re.search(r"Using workflow specific profile \S*profiles/default", res.stdout + res.stderr)
    assert (base / "frames.zarr" / "zarr.json").exists()
    assert not [p.name for p in base.iterdir() if p.name.startswith((".tmp-", ".old-"))]


@pytest.mark.slow
def test_tiny_end_to_end(workdir):
    res = snakemake(workdir, TARGET, "all", "--cores", "2", "--configfile", "config/tiny.yaml")
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    metrics = pd.read_csv(workdir / TARGET)
    expected = ["dataset", "subject", "variant", "split", "n_frames", "chamfer_mm", "chamfer_sq_cm2",
                "f1_1cm", "f1_2cm", "normal_error", "psnr", "ssim", "lpips", "data_source",
                "rot_err_deg", "trans_err_cm", "chamfer_unaligned_mm", "rot_err_major_deg"]
    assert list(metrics.columns) == expected
    assert set(metrics["split"]) == {"train", "test"}
    variants = list(metrics["variant"].unique())
    assert variants[:2] == ["template_lbs", "canonical_lbs"]
    assert (metrics["data_source"] == "synthetic_fallback").all()
    # The unfitted template is a different body without clothes: clearly off, but not absurd.
    assert (metrics["chamfer_mm"] > 1).all() and (metrics["chamfer_mm"] < 100).all()
    assert metrics[["f1_1cm", "f1_2cm"]].apply(lambda c: c.between(0, 1)).all().all()
    assert (metrics["f1_2cm"] >= metrics["f1_1cm"]).all()
    assert (metrics["chamfer_unaligned_mm"] >= 0.98 * metrics["chamfer_mm"]).all()  # ICP (nearly) only helps
    assert variants[-1] == "ours"  # the Gaussians on njf_fine's frozen geometry: its geometry rows
    by = metrics.set_index(["variant", "split"])
    geometry = ["chamfer_mm", "f1_1cm", "normal_error", "rot_err_deg"]
    assert by.loc["ours", geometry].equals(by.loc["njf_fine", geometry])
    # Every learned variant beats the template on the held-out frames, each with its own refined poses.
    test = metrics[metrics["split"] == "test"].set_index("variant")
    for variant in variants[1:]:
        for column in ("chamfer_mm", "chamfer_unaligned_mm"):
            assert test.loc[variant, column] < test.loc["template_lbs", column], (variant, column, test)
        assert test.loc[variant, "f1_1cm"] > test.loc["template_lbs", "f1_1cm"], (variant, test)
    # Images: the variants that render colour have PSNR and SSIM, the LBS ones none; the Gaussians beat
    # the coarse mesh colours on the train frames.
    rendered = ["njf_coarse", "njf_fine", "ours"]
    assert metrics.set_index("variant").loc[rendered, ["psnr", "ssim"]].notna().all().all()
    assert metrics.set_index("variant").loc[["template_lbs", "canonical_lbs"], "psnr"].isna().all()
    train = metrics[metrics["split"] == "train"].set_index("variant")
    assert train.loc["ours", "psnr"] > train.loc["njf_coarse", "psnr"], train[["psnr", "ssim"]]
    base = workdir / "results/synwild/00000_random"
    for name in ["frames.zarr", "labels.zarr", "canonical/coarse.ply", "canonical/poses.zarr",
                 "canonical/fine.ply", "canonical/rig_fine.zarr", "canonical/fit_report.json",
                 "canonical/fit_curves.png", "canonical/eval/fit_quality.json",
                 "template/shaped.ply", "template/shape_report.json",
                 *(f"{v}/eval/poses.zarr" for v in variants if v != "ours"),
                 *(f"{v}/eval/rendering.csv" for v in rendered), "ours/eval/images",
                 "gaussians/aligned_poses.zarr", "gaussians/model.pt", "gaussians/canonical.ply",
                 "gaussians/curves.png", "gaussians/report.json", "export/gaussians_canonical.ply", "export/gaussians_frame_0.ply"]:
        assert (base / name).exists(), name
    assert not (base / "flow.zarr").exists()  # no stage of the main command reads it; the report asks for it
    assert not (base / "canonical/fit_checkpoint.pt").exists()
    assert not (base / "template/shape_checkpoint.pt").exists()
    assert not (base / "gaussians/checkpoint.pt").exists()
    assert len(list((base / "ours/eval/images").glob("*.png"))) == len(pd.read_csv(base / "ours/eval/rendering.csv")
                                                                       .query("split == 'test'"))
    quality = json.loads((base / "canonical/eval/fit_quality.json").read_text())
    assert quality["chamfer_fitted_mm"] < quality["chamfer_template_mm"]
    for rule in ["ingest_subject", "build_template", "infer_labels", "fit_body_shape", "fit_canonical",
                 "subdivide_canonical", "evaluate_fit", "collect_metrics",
                 "align_train_poses", "train_gaussians", "export_gaussians", "export_gaussians_frame",
                 *(f"evaluate_rendering_{v}" for v in rendered),
                 *(f"{r}_{v}" for v in variants[:-1] for r in ("refine_test_poses", "evaluate_geometry"))]:
        assert (base / "benchmarks" / f"{rule}.tsv").exists()
        assert (base / "logs" / f"{rule}.log").stat().st_size > 0
    assert "SYNTHETIC" in (base / "logs/ingest_subject.log").read_text()
    # Nothing left to do: a rerun is a no-op.
    res = snakemake(workdir, TARGET, "all", "-n", "--configfile", "config/tiny.yaml")
    assert "Nothing to be done" in res.stdout + res.stderr
    # Using the avatar: export, animation, report and summary are their own targets, run after it.
    res = snakemake(workdir, "results/synwild/00000_random/report.html", "summary", "--cores", "2",
                    "--configfile", "config/tiny.yaml")
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    for name in ["export/avatar.glb", "export/mesh_canonical.ply", "export/motion_frames/mesh_frame_0004.ply",
                 "animation/turn_and_bend.mp4", "animation/turn_and_bend_normals.mp4", "report.html",
                 "logs/infer_flow.log", "benchmarks/infer_flow.tsv"]:
        assert (base / name).stat().st_size > 0, name
    assert (base / "flow.zarr").is_dir()
    import cv2

    assert int(cv2.VideoCapture(str(base / "animation/turn_and_bend.mp4")).get(cv2.CAP_PROP_FRAME_COUNT)) == 8
    html = (base / "report.html").read_text()
    assert "SYNTHETIC" in html and "Test renders (gaussians avatar)" in html  # the full method, by default
    assert "flow.zarr: flow" in html and "flow.zarr not found" not in html  # the flow's provenance
    summary = pd.read_csv(workdir / "results/summary.csv")
    assert set(summary["statistic"]) == {"mean", "std", "value"}
