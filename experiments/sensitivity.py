"""How much metrics.csv moves under a 1e-6 perturbation of the labels and under a change of seeds.

One base run of the demo subject at a preset, then two families of reruns from copies of it:

- perturbed: labels.zarr's normals get N(0, eps^2) noise on the mask (renormalised), one draw per run,
  and every stage that reads the labels reruns;
- seeds: every training stage's seed (body_shape, canonical, njf coarse and fine, gaussians.train) is set
  to s, and the same stages rerun.

Frames, templates, masks and flow are shared by all runs. For every numeric column of metrics.csv and
every (variant, split) row it reports the base value and, per family, the spread (max - min over the base
and the reruns) and the standard deviation. A comparison of two variants whose difference is inside the
seed spread is not a result.

With --twin, a second base run from scratch in another folder is compared with the first, file by file
(every artifact under results/ but logs and benchmarks; JSON without its wall-clock entries).

    python experiments/sensitivity.py --preset tiny --runs 3
    python experiments/sensitivity.py --preset cpu --runs 3 --twin --work /tmp/sensitivity
    python experiments/sensitivity.py --compare before=old.json after=experiments/results/sensitivity_tiny.json

Writes experiments/results/sensitivity_{preset}.json and prints a markdown table.
"""

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import yaml
import zarr

from avatar.io.compare import compare_trees

REPO = Path(__file__).resolve().parents[1]
SUBJECT = "results/synwild/00000_random"
TARGET = f"{SUBJECT}/metrics.csv"
SEED_KEYS = ("body_shape", "canonical", "njf.coarse", "njf.fine", "gaussians.train")
PRESETS = {"tiny": ["config/tiny.yaml"], "cpu": []}  # cpu: config.yaml's own sizes
KEYS = ["variant", "split"]


def snakemake(workdir: Path, configfiles: list[str], *args: str) -> float:
    """Run the main command in `workdir`; returns its wall time in seconds."""
    cmd = [sys.executable, "-m", "snakemake", "--snakefile", str(REPO / "Snakefile"), "--directory", str(workdir),
           TARGET, "--cores", "2", *(["--configfile", *configfiles] if configfiles else []), *args]
    start = time.time()
    res = subprocess.run(cmd, cwd=workdir, env=dict(os.environ, PYTHONPATH=str(REPO)), capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"snakemake failed in {workdir}:\n{res.stdout[-3000:]}\n{res.stderr[-3000:]}")
    return time.time() - start


def perturb_normals(labels: Path, eps: float, seed: int) -> float:
    """Add N(0, eps^2) to every normal on the mask and renormalise; returns the largest change."""
    group = zarr.open_group(str(labels), mode="r+")
    normals = group["normals"]
    rng = np.random.default_rng(seed)
    largest = 0.0
    for t in range(normals.shape[0]):
        n = np.asarray(normals[t])
        on = np.linalg.norm(n, axis=-1) > 0
        moved = n[on] + eps * rng.standard_normal(n[on].shape).astype(np.float32)
        moved /= np.linalg.norm(moved, axis=-1, keepdims=True)
        largest = max(largest, float(np.abs(moved - n[on]).max()))
        n[on] = moved
        normals[t] = n
    # Snakemake dates a directory() output by its marker file: touched, every stage that reads the labels
    # (also template_lbs's test-time refinement, which no trained stage is upstream of) reruns.
    marker = labels / ".snakemake_timestamp"
    if marker.exists():
        os.utime(marker)
    return largest


def seed_config(path: Path, seed: int) -> Path:
    """A config file that sets every training stage's seed to `seed`."""
    tree = {}
    for key in SEED_KEYS:
        node = tree
        for part in key.split("."):
            node = node.setdefault(part, {})
        node["seed"] = seed
    path.write_text(yaml.safe_dump(tree))
    return path


def metrics(workdir: Path) -> pd.DataFrame:
    return pd.read_csv(workdir / TARGET).set_index(KEYS)


def spread(tables: list[pd.DataFrame]) -> dict:
    """Per (variant, split) and numeric column: max - min and std (ddof 0) over the tables."""
    stacked = np.stack([t.select_dtypes("number").to_numpy(np.float64) for t in tables])  # [R, rows, cols]
    cols = list(tables[0].select_dtypes("number").columns)
    with np.errstate(invalid="ignore"):
        rng, std = np.nanmax(stacked, 0) - np.nanmin(stacked, 0), np.nanstd(stacked, 0)
    out = {}
    for i, key in enumerate(tables[0].index):
        out["/".join(key)] = {c: {"range": float(rng[i, j]), "std": float(std[i, j])}
                             for j, c in enumerate(cols) if np.isfinite(rng[i, j])}
    return out


def fresh_run(folder: Path, configs: list[str]) -> float:
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir(parents=True)
    shutil.copytree(REPO / "config", folder / "config")
    return snakemake(folder, configs)


def run(preset: str, runs: int, eps: float, work: Path, twin: bool = False, reuse_base: bool = False) -> dict:
    configs = PRESETS[preset]
    work.mkdir(parents=True, exist_ok=True)
    base = work / f"{preset}_base"
    if reuse_base and (base / TARGET).exists():  # a finished base run of this code, kept from before
        times = {"base_s": None}
    else:
        times = {"base_s": fresh_run(base, configs)}
    twins = None
    if twin:
        times["twin_s"] = fresh_run(work / f"{preset}_twin", configs)
        twins = compare_trees(base, work / f"{preset}_twin")
        print(f"two clean runs: {len(twins['differ'])} of {twins['files']} artifacts differ {twins['differ'][:10]}",
              flush=True)
    tables = {"base": metrics(base)}
    families = {"perturbed": [], "seeds": []}
    largest = []
    for k in range(1, runs + 1):
        for family in families:
            folder = work / f"{preset}_{family}_{k}"
            shutil.rmtree(folder, ignore_errors=True)
            shutil.copytree(base, folder, symlinks=True)
            if family == "perturbed":
                largest.append(perturb_normals(folder / SUBJECT / "labels.zarr", eps, seed=k))
                times[f"{family}_{k}_s"] = snakemake(folder, configs)
            else:
                extra = str(seed_config(folder / "config" / "seeds.yaml", k).relative_to(folder))
                times[f"{family}_{k}_s"] = snakemake(folder, [*configs, extra])
            families[family].append(metrics(folder))
            print(f"{family} {k}: {times[f'{family}_{k}_s']:.0f} s", flush=True)
            shutil.rmtree(folder)
    base_values = {"/".join(key): {c: float(v) for c, v in row.items() if np.isfinite(v)}
                   for key, row in tables["base"].select_dtypes("number").iterrows()}
    return {
        "preset": preset, "runs": runs, "eps": eps, "largest_normal_change": max(largest, default=0.0),
        "base": base_values,
        "perturbed": spread([tables["base"], *families["perturbed"]]),
        "seeds": spread([tables["base"], *families["seeds"]]),
        "twin": twins,
        "wall_s": times,
    }


def markdown(result: dict, columns=("chamfer_mm", "f1_1cm", "normal_error", "psnr", "ssim")) -> str:
    """One row per (variant, split): base value, and the range under perturbation / under seeds."""
    head = "| variant/split | " + " | ".join(columns) + " |"
    lines = [head, "|" + " --- |" * (len(columns) + 1)]
    for key, base in result["base"].items():
        cells = []
        for c in columns:
            if c not in base:
                cells.append("")
                continue
            p, s = result["perturbed"][key].get(c, {}), result["seeds"][key].get(c, {})
            cells.append(f"{base[c]:.4g} ± {p.get('range', 0):.2g} / {s.get('range', 0):.2g}")
        lines.append(f"| {key} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def compare(results: dict[str, dict], columns=("chamfer_mm", "normal_error", "psnr"), split="test") -> str:
    """One row per variant of `split`, per labelled result (e.g. before / after a change) and column the
    range under perturbation / under seeds."""
    names = list(results)
    head = "| variant | " + " | ".join(f"{c} {n}" for c in columns for n in names) + " |"
    lines = [head, "|" + " --- |" * (len(columns) * len(names) + 1)]
    keys = [k for k in results[names[0]]["base"] if k.endswith("/" + split)]
    for key in keys:
        cells = []
        for c in columns:
            for n in names:
                r = results[n]
                p, s = r["perturbed"].get(key, {}).get(c), r["seeds"].get(key, {}).get(c)
                cells.append("" if p is None or s is None else f"{p['range']:.2g} / {s['range']:.2g}")
        lines.append(f"| {key.split('/')[0]} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--preset", choices=sorted(PRESETS), default="tiny")
    ap.add_argument("--runs", type=int, default=3, help="perturbed runs, and seed runs (seeds 1..runs)")
    ap.add_argument("--eps", type=float, default=1e-6, help="standard deviation of the normal perturbation")
    ap.add_argument("--work", type=Path, default=Path("/tmp/avatar_sensitivity"), help="scratch folder")
    ap.add_argument("--out", type=Path, help="JSON result (default experiments/results/sensitivity_{preset}.json)")
    ap.add_argument("--twin", action="store_true", help="also compare two clean base runs file by file")
    ap.add_argument("--reuse-base", action="store_true",
                    help="keep a finished {preset}_base run in --work instead of running it again (same code only)")
    ap.add_argument("--compare", nargs="+", metavar="LABEL=JSON",
                    help="only print the test rows' ranges of earlier results side by side, e.g. before=a.json after=b.json")
    args = ap.parse_args(argv)
    if args.compare:
        results = {label: json.loads(Path(path).read_text()) for label, path in (a.split("=", 1) for a in args.compare)}
        print(compare(results))
        return
    result = run(args.preset, args.runs, args.eps, args.work, args.twin, args.reuse_base)
    out = args.out or REPO / "experiments" / "results" / f"sensitivity_{args.preset}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"cells: base value ± range over {args.runs} perturbed runs (eps {args.eps:g}) / over seeds 0..{args.runs}")
    print(markdown(result))


if __name__ == "__main__":
    main()
