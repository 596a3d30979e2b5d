"""Does the learned deformation depend on the pose like the ground truth's wrinkles? (issue 9)

    python benchmarks/njf_pose_dependence.py results/synwild/00000_random --json benchmarks/results/njf_pose_dependence.json

For a synthetic subject's results folder: the ground truth's pose-dependent wrinkle displacement
d_t(x) (along the normal, metres; rebuilt from the frames' synthetic provenance with the true
poses) and each NJF variant's canonical-space displacement along its rest normal,
s_t(v) = n(v) . Phi_theta_t(v) (driven by the variant's poses: {variant}/eval/poses.zarr when
present, else canonical/poses.zarr). Both are centred per vertex over the frames (what changes with
the pose), matched vertex to nearest ground-truth vertex in canonical space, restricted to the
ground truth's elbow and knee wrinkle regions, and compared by the pooled Pearson correlation over
(frame, vertex), per split. canonical_lbs has s_t = 0: no correlation by construction.
"""

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np
import torch
from scipy.spatial import cKDTree

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from avatar.body.rig import read_rig  # noqa: E402
from avatar.io.frames import read_frames  # noqa: E402
from avatar.io.ply import read_ply  # noqa: E402
from avatar.io.store import read_group  # noqa: E402
from avatar.models.njf import load_njf  # noqa: E402
from avatar.render.mesh import vertex_normals  # noqa: E402
from avatar.synth.subject import SynthConfig, clothed_body  # noqa: E402

SITES = ("elbow", "knee")


def ground_truth_wrinkles(frames):
    """(canonical verts [N,3], wrinkle displacement [T,N] with the true poses, elbow/knee region mask [N])."""
    cfg_dict = dict(frames.provenance["config"])
    cfg_dict["light_dir"] = tuple(cfg_dict["light_dir"])
    names = {f.name for f in dataclasses.fields(SynthConfig)}
    cfg = SynthConfig(**{k: v for k, v in cfg_dict.items() if k in names})
    _, _, _, canonical, wrinkles = clothed_body(cfg)
    d = wrinkles.displacement(torch.as_tensor(frames.gt.rotations)).numpy()  # [T,N]
    sites = [i for i, n in enumerate(wrinkles.names) if n.split("_")[-1] in SITES]
    profile = wrinkles.profile[sites].abs().max(0).values.numpy()  # [N]
    return canonical.numpy(), d, profile > 0.3 * profile.max()


def njf_displacement(model, rotations, batch: int = 4) -> np.ndarray:
    """[T,N] displacement of Phi along the rest vertex normals."""
    n = vertex_normals(model.verts, model.faces)
    out = []
    with torch.no_grad():
        for a in range(0, len(rotations), batch):
            phi = model.deform(torch.as_tensor(rotations[a : a + batch]))
            out.append(((phi - model.verts) * n).sum(-1).numpy())
    return np.concatenate(out)


def pooled_correlation(a: np.ndarray, b: np.ndarray) -> float:
    """Pearson correlation of two [T,M] signals, each column centred over T first."""
    a = a - a.mean(0, keepdims=True)
    b = b - b.mean(0, keepdims=True)
    den = np.sqrt((a**2).sum() * (b**2).sum())
    return float((a * b).sum() / den) if den > 0 else float("nan")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("results", type=Path, help="results/{dataset}/{subject} of a synthetic subject")
    ap.add_argument("--variants", nargs="+", default=["njf_fine", "njf_coarse"])
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    frames = read_frames(args.results / "frames.zarr", gt=True)
    if frames.gt is None or "config" not in frames.provenance:
        raise SystemExit(f"{args.results}: not a synthetic subject with ground truth")
    gt_canon, gt_d, region = ground_truth_wrinkles(frames)
    tree = cKDTree(gt_canon)
    result = {"results": str(args.results), "sites": list(SITES), "gt_region_vertices": int(region.sum()),
              "gt_wrinkle_rms_mm": float(1e3 * np.sqrt(((gt_d[:, region] - gt_d[:, region].mean(0)) ** 2).mean())),
              "variants": {}}
    for variant in args.variants:
        level = "coarse" if variant.endswith("coarse") else "fine"
        model_path = args.results / variant / "model.pt"
        if not model_path.exists():
            result["variants"][variant] = "missing"
            continue
        verts, faces = read_ply(args.results / "canonical" / f"{level}.ply")
        model = load_njf(model_path, verts, faces, read_rig(args.results / "canonical" / f"rig_{level}.zarr"))
        poses_path = args.results / variant / "eval" / "poses.zarr"
        poses, _ = read_group(poses_path if poses_path.exists() else args.results / "canonical" / "poses.zarr")
        s = njf_displacement(model, poses["rotations"])  # [T,N]
        dist, match = tree.query(verts)
        keep = region[match] & (dist < 0.03)
        row = {"vertices": int(keep.sum()),
               "rms_mm": float(1e3 * np.sqrt(((s[:, keep] - s[:, keep].mean(0)) ** 2).mean()))}
        for split, ids in {**frames.split, "all": list(range(frames.T))}.items():
            if len(ids) > 1:
                row[f"correlation_{split}"] = pooled_correlation(s[ids][:, keep], gt_d[ids][:, match[keep]])
        result["variants"][variant] = row
    print(json.dumps(result, indent=2))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
