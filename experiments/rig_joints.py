"""How far the fitted rigs' rest joints are from a synthetic subject's true ones.

    python -m experiments.rig_joints results/synwild/00000_random [more results folders] --json experiments/results/rig_joints.json

For each results folder of a synthetic subject (its frames carry the generator's config): the true
clothed body's rig, rebuilt from that config (experiments.njf_pose_dependence.synthetic_body), against
template/shaped_rig.zarr (fit_body_shape: the body model's joints at the fitted phenotype) and
canonical/rig_coarse.zarr (fit_canonical: those joints moved by `canonical.joint_follow` times the
skin-weighted mean displacement of their vertices). Rest-joint distances in mm: the median over all
joints, and the median, p90 and largest over the major joints (avatar.body.template.major_joints:
no fingers, toes, face or twist segments), with the worst major joint's name. The JSON's keys are the
folders as experiments.paths.portable stores them (results/{dataset}/{subject}, no machine path).
"""

import argparse
import json
from pathlib import Path

import numpy as np

from avatar.body.rig import read_rig
from avatar.body.template import major_joints
from avatar.io.frames import read_frames
from experiments.njf_pose_dependence import synthetic_body
from experiments.paths import portable, write_json

RIGS = {"shaped": "template/shaped_rig.zarr", "canonical": "canonical/rig_coarse.zarr"}


def joint_errors_mm(truth, rig) -> np.ndarray:
    """[J] distance (mm) between the rest joints of two rigs with the same joints, in the same order."""
    if list(truth.joint_names) != list(rig.joint_names):
        raise ValueError("rig_joints: the fitted rig's joints are not the true rig's (another template?)")
    return 1e3 * np.linalg.norm(np.asarray(rig.rest_joints, np.float64) - np.asarray(truth.rest_joints, np.float64), axis=1)


def summary(err: np.ndarray, truth) -> dict:
    """err [J] mm -> the module docstring's statistics."""
    major = major_joints(truth)
    m = err[major]
    return {"median_mm": float(np.median(err)), "major_median_mm": float(np.median(m)),
            "major_p90_mm": float(np.percentile(m, 90)), "major_max_mm": float(m.max()),
            "worst_major_joint": str(np.asarray(truth.joint_names)[major][int(np.argmax(m))])}


def measure(results: Path) -> dict:
    """{rig name: summary} for one synthetic subject's results folder; a rig not yet written is "missing"."""
    frames = read_frames(Path(results) / "frames.zarr")
    if "config" not in frames.provenance:
        raise SystemExit(f"{results}: not a synthetic subject (its frames carry no generator config)")
    truth = synthetic_body(frames)[1]
    out = {}
    for name, rel in RIGS.items():
        path = Path(results) / rel
        out[name] = summary(joint_errors_mm(truth, read_rig(path)), truth) if path.exists() else "missing"
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("results", type=Path, nargs="+", help="results/{dataset}/{subject} folders of synthetic subjects")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    names = [portable(r) for r in args.results]
    if len(set(names)) < len(names):
        raise SystemExit(f"rig_joints: two folders are stored under one name: {names}")
    result = {name: measure(r) for name, r in zip(names, args.results)}
    print(json.dumps(result, indent=2))
    write_json(result, args.json)


if __name__ == "__main__":
    main()
