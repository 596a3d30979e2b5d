"""Oracle diagnosis of the pose dependence (issue 9): retrain the NJF stages on copies of a finished
synthetic subject's artifacts with ground truth swapped in, then measure njf_pose_dependence.

    python -m experiments.njf_pose_oracle results/synwild/00000_random SCRATCH \
        --oracle poses labels --json experiments/results/njf_pose_oracle.json

Settings (each a fresh coarse + fine training with the cpu preset's njf options, config/config.yaml,
plus --set overrides):
  fitted: the pipeline's own inputs (fitted train poses, inferred labels): the real method.
  poses:  the true poses (gt/rotations, gt/translation) instead of the fitted ones.
  labels: the true poses and the ground truth's masks and normals as labels (normal_loss_weight 1).
  normals: the fitted poses and inferred masks, the ground truth's normals (normal_loss_weight 1): the
          method with a normal estimator that sees the folds (the cpu preset's silhouette-inflation
          prior knows nothing inside the silhouette, avatar.labels.classical_normals).
  truth_all, truth_inferred, truth_fitted: the ground truth's own canonical mesh and rig (the
          wrinkles' own vertices, so no matching) and only the fine stage, alone (no coarse stage), with
          the true poses and labels / the true poses and the inferred labels / the fitted poses and the
          inferred labels: does the field learn the folds from images once the canonical surface is right,
          and which of labels and poses then stops it.
--reuse-coarse copies the results folder's njf_coarse instead of training it (only the fine stage runs).
Except in the truth_* settings the fitted canonical meshes and rigs are kept (so shape error remains).
Only this diagnostic reads ground truth; the method's stages are called exactly as the rules call them.
In the JSON, `results` is the source folder as experiments.paths.portable stores it (no machine path) and
each setting's `results` its folder under SCRATCH (`{setting}{tag}`).
"""

import argparse
import json
import shutil
import time
from pathlib import Path

import numpy as np
import yaml

from avatar.body.rig import write_rig
from avatar.io.frames import read_frames
from avatar.io.ply import write_ply
from avatar.io.store import read_group, write_group
from avatar.train.njf import train_njf
from experiments import njf_pose_dependence
from experiments.paths import portable, write_json

ROOT = Path(__file__).resolve().parents[1]

SETTINGS = ("fitted", "poses", "labels", "normals", "truth_all", "truth_inferred", "truth_fitted")
TRUE_POSES = ("poses", "labels", "truth_all", "truth_inferred")
TRUE_LABELS = ("labels", "truth_all")


def write_true_geometry(frames, dst: Path) -> None:
    """The ground truth's clothed rest mesh and rig as dst's canonical fine (and SDF prior) mesh and fine rig."""
    _, rig, faces, canonical, _ = njf_pose_dependence.synthetic_body(frames)
    for name in ("fine.ply", "coarse.ply"):
        write_ply(dst / "canonical" / name, canonical.numpy(), faces.numpy())
    write_rig(dst / "canonical" / "rig_fine.zarr", rig)


def prepare(src: Path, dst: Path, setting: str) -> None:
    """dst: a results folder with src's frames, canonical meshes and rigs, and this setting's poses and labels."""
    (dst / "canonical").mkdir(parents=True, exist_ok=True)
    frames = read_frames(src / "frames.zarr", gt=True)
    if setting.startswith("truth"):
        write_true_geometry(frames, dst)
    else:
        for name in ("coarse.ply", "fine.ply", "rig_coarse.zarr", "rig_fine.zarr"):
            target = dst / "canonical" / name
            if not target.exists():
                (shutil.copytree if (src / "canonical" / name).is_dir() else shutil.copy2)(src / "canonical" / name, target)
    if not (dst / "frames.zarr").exists():
        (dst / "frames.zarr").symlink_to((src / "frames.zarr").resolve())
    poses, attrs = read_group(src / "canonical" / "poses.zarr")
    if setting in TRUE_POSES:
        poses = {"rotations": frames.gt.rotations.astype(np.float32), "translation": frames.gt.translation.astype(np.float32)}
        attrs = {"provenance": {"stage": "njf_pose_oracle", "poses": "ground truth"}}
    write_group(dst / "canonical" / "poses.zarr", poses, attrs)
    labels, lattrs = read_group(src / "labels.zarr")
    if setting in TRUE_LABELS:
        labels = {"masks": frames.gt.masks, "normals": frames.gt.normals.astype(np.float32)}
        lattrs = {"normal_loss_weight": 1.0, "provenance": {"stage": "njf_pose_oracle", "labels": "ground truth"}}
    if setting == "normals":
        labels = {**labels, "normals": frames.gt.normals.astype(np.float32)}
        lattrs = {**lattrs, "normal_loss_weight": 1.0, "provenance": {"stage": "njf_pose_oracle", "labels": "ground-truth normals"}}
    write_group(dst / "labels.zarr", labels, lattrs)


def train(dst: Path, options: dict, reuse_coarse: Path | None = None, fine_alone: bool = False) -> dict:
    """Train njf_coarse (or copy reuse_coarse/njf_coarse) then njf_fine into dst (the rules' inputs), or only
    njf_fine without a coarse stage (fine_alone); -> seconds per stage."""
    seconds = {}
    if reuse_coarse is not None and not fine_alone:
        shutil.copytree(reuse_coarse / "njf_coarse", dst / "njf_coarse", dirs_exist_ok=True)
    stages = [("fine", None)] if fine_alone else [("coarse", None), ("fine", "njf_coarse")][reuse_coarse is not None:]
    for stage, coarse in stages:
        out = dst / f"njf_{stage}"
        out.mkdir(exist_ok=True)
        outputs = {"model": out / "model.pt", "mesh": out / "mesh.ply", "curves_csv": out / "curves.csv",
                   "curves_png": out / "curves.png", "report": out / "report.json", "checkpoint": out / "checkpoint.pt"}
        c = None if coarse is None else {"model": dst / coarse / "model.pt", "mesh": dst / "canonical" / "coarse.ply",
                                         "rig": dst / "canonical" / "rig_coarse.zarr"}
        t0 = time.process_time()
        train_njf(dst / "frames.zarr", dst / "labels.zarr", dst / "canonical" / f"{stage}.ply",
                  dst / "canonical" / f"rig_{stage}.zarr", dst / "canonical" / "poses.zarr", dst / "canonical" / "coarse.ply",
                  outputs, options[stage], stage=stage, coarse=c, variant=f"njf_{stage}")
        seconds[stage] = time.process_time() - t0
    return seconds


def parse_set(items) -> dict:
    """["fine.w_laplacian=3000", ...] -> {"fine": {"w_laplacian": 3000.0}} (values parsed as YAML)."""
    out = {"coarse": {}, "fine": {}}
    for item in items or []:
        key, value = item.split("=", 1)
        stage, name = key.split(".", 1)
        out[stage][name] = yaml.safe_load(value)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("results", type=Path, help="a finished synthetic subject's results/{dataset}/{subject}")
    ap.add_argument("scratch", type=Path, help="folder for the retrained copies (one subfolder per setting)")
    ap.add_argument("--oracle", nargs="+", default=list(SETTINGS), choices=SETTINGS)
    ap.add_argument("--config", type=Path, nargs="+", default=[ROOT / "config" / "config.yaml"])
    ap.add_argument("--set", nargs="*", help="njf option overrides, e.g. fine.iterations=120")
    ap.add_argument("--tag", default="", help="suffix of the subfolders (to keep several override sets)")
    ap.add_argument("--reuse-coarse", action="store_true", help="copy the results folder's njf_coarse, train only the fine stage")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    options = {"coarse": {}, "fine": {}}
    for path in args.config:  # later files override earlier ones, key by key
        njf = (yaml.safe_load(path.read_text()) or {}).get("njf", {})
        for stage in options:
            options[stage].update(njf.get(stage) or {})
    extra = parse_set(args.set)
    for stage in options:
        options[stage].update(extra[stage])
    result = {"results": portable(args.results), "overrides": extra, "settings": {}}
    for setting in args.oracle:
        dst = args.scratch / f"{setting}{args.tag}"
        prepare(args.results, dst, setting)
        seconds = train(dst, options, args.results if args.reuse_coarse else None, fine_alone=setting.startswith("truth"))
        bench = {**njf_pose_dependence.measure(dst), "results": dst.name}  # the folder under SCRATCH
        result["settings"][setting] = {"cpu_seconds": seconds, **bench}
        print(json.dumps({setting: result["settings"][setting]}, indent=1), flush=True)
    write_json(result, args.json)


if __name__ == "__main__":
    main()
