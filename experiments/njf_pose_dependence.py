"""Does the learned deformation depend on the pose like the ground truth's wrinkles? (issue 9)

    python -m experiments.njf_pose_dependence results/synwild/00000_random --json experiments/results/njf_pose_dependence.json

For a synthetic subject's results folder: the ground truth's pose-dependent wrinkle displacement
d_t(x) (along the normal, metres; rebuilt from the frames' synthetic provenance with the true
poses) and each NJF variant's canonical-space displacement along its rest normal,
s_t(v) = n(v) . Phi_theta_t(v) (driven by the variant's poses: {variant}/eval/poses.zarr when
present, else canonical/poses.zarr). Both are centred per vertex over the frames (what changes with
the pose), matched vertex to nearest ground-truth vertex in canonical space, restricted to the
ground truth's elbow and knee wrinkle regions, and compared by the pooled Pearson correlation over
(frame, vertex), per split (`correlation_*`). canonical_lbs has s_t = 0: no correlation by construction.

Beside it:
- `unposed_correlation_*`: against the "un-posed" ground truth, the posed ground-truth surface taken
  back to the variant's canonical space by the variant's own rig at the true poses: everything a
  perfect field would have to learn (the wrinkles, and the difference between the fitted rig's
  skinning and the ground truth's); `unposed_vs_wrinkle_*` says how much of it the wrinkles are.
- `ceiling_*`: the ground truth's own wrinkle function driven by the variant's poses against the
  truth: what a perfect field could reach with those pose errors.
- `matching_ceiling_*`: the wrinkles read at each vertex's rest-space match against those read at the
  ground-truth vertex nearest it in each frame, the variant's mesh posed by its own rig at the true
  poses: how well this comparison can place a fitted surface's folds at all (1 on the truth's own mesh).

`results` in the JSON: the folder as experiments.paths.portable stores it (no machine path).
"""

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np
import torch
from scipy.spatial import cKDTree

from avatar.body.lbs import forward_kinematics, lbs
from avatar.body.rig import read_rig
from avatar.io.frames import read_frames
from avatar.io.ply import read_ply
from avatar.io.store import read_group
from avatar.models.njf import load_njf
from avatar.render.mesh import vertex_normals
from avatar.synth.subject import SynthConfig, clothed_body
from experiments.paths import portable, write_json

SITES = ("elbow", "knee")


def synthetic_body(frames):
    """avatar.synth.subject.clothed_body of the config the frames were generated with."""
    cfg_dict = dict(frames.provenance["config"])
    cfg_dict["light_dir"] = tuple(cfg_dict["light_dir"])
    names = {f.name for f in dataclasses.fields(SynthConfig)}
    return clothed_body(SynthConfig(**{k: v for k, v in cfg_dict.items() if k in names}))


def ground_truth_wrinkles(frames):
    """(canonical verts [N,3], wrinkle displacement [T,N] with the true poses, elbow/knee region mask [N], the WrinkleField)."""
    _, _, _, canonical, wrinkles = synthetic_body(frames)
    d = wrinkles.displacement(torch.as_tensor(frames.gt.rotations)).numpy()  # [T,N]
    sites = [i for i, n in enumerate(wrinkles.names) if n.split("_")[-1] in SITES]
    profile = wrinkles.profile[sites].abs().max(0).values.numpy()  # [N]
    return canonical.numpy(), d, profile > 0.3 * profile.max(), wrinkles


def njf_displacement(model, rotations, batch: int = 4) -> np.ndarray:
    """[T,N] displacement of Phi along the rest vertex normals."""
    n = vertex_normals(model.verts, model.faces)  # [N,3]
    out = []
    with torch.no_grad():
        for a in range(0, len(rotations), batch):
            phi = model.deform(torch.as_tensor(rotations[a : a + batch]))
            out.append(((phi - model.verts) * n).sum(-1).numpy())
    return np.concatenate(out)


def rig_tensors(frames, verts, weights, rig, dtype):
    """verts [N,3], weights [N,J], the rig's rest joints [J,3], the true rotations [T,J,3] and translations [T,3] as tensors."""
    return tuple(torch.as_tensor(np.asarray(x), dtype=dtype) for x in
                 (verts, weights, rig.rest_joints, frames.gt.rotations, frames.gt.translation))


def unposed_ground_truth(frames, verts, normals, weights, rig, match, batch: int = 8) -> np.ndarray:
    """[T,N] the ground truth's posed surface taken back to this mesh's canonical space by this rig's
    own skinning at the true poses, along the rest normals [N,3]: what a perfect field would have to
    learn (the wrinkles, the difference of the two rigs' skinning, the static shape error).

    verts [N,3], weights [N,J]: vertices of the variant's canonical mesh and their skinning weights in
    its rig (rest joints, parents); match [N]: each vertex's ground-truth vertex."""
    v, W, rest, rot, trans = rig_tensors(frames, verts, weights, rig, torch.float64)
    out = []
    for a in range(0, frames.T, batch):
        ids = range(a, min(a + batch, frames.T))
        G = forward_kinematics(rot[a : a + len(ids)], rest, rig.parents)  # [B,J,4,4]
        blend = torch.einsum("nj,bjrc->bnrc", W, G[:, :, :3, :])  # [B,N,3,4]
        p = torch.stack([torch.as_tensor(frames.gt.mesh(t)[0], dtype=torch.float64)[match] for t in ids])  # [B,N,3]
        x = torch.linalg.solve(blend[..., :3], (p - trans[a : a + len(ids), None] - blend[..., 3])[..., None])[..., 0]
        out.append(((x - v) * normals).sum(-1).numpy())
    return np.concatenate(out)


def posed_matches(frames, verts, weights, rig, batch: int = 8) -> np.ndarray:
    """[T,N] index of the ground-truth vertex nearest each of verts [N,3] posed by its own rig (weights
    [N,J]) at the true poses, per frame."""
    v, W, rest, rot, trans = rig_tensors(frames, verts, weights, rig, torch.float32)
    out = []
    for a in range(0, frames.T, batch):
        b = min(a + batch, frames.T)
        posed = lbs(v.expand(b - a, -1, -1), W, rot[a:b], trans[a:b], rest, rig.parents).numpy()
        out += [cKDTree(frames.gt.mesh(t)[0]).query(posed[t - a])[1] for t in range(a, b)]
    return np.stack(out)


def pooled_correlation(a: np.ndarray, b: np.ndarray) -> float:
    """Pearson correlation of two [T,M] signals, each column centred over T first."""
    a = a - a.mean(0, keepdims=True)
    b = b - b.mean(0, keepdims=True)
    den = np.sqrt((a**2).sum() * (b**2).sum())
    return float((a * b).sum() / den) if den > 0 else float("nan")


def measure(results: Path, variants=("njf_fine", "njf_coarse")) -> dict:
    """The pose-dependence report of one synthetic subject's results folder (module docstring).

    Per variant: vertices compared, learned pose-dependent rms (mm), the correlation per split, and
    `ceiling_{split}`: the correlation of the ground truth's own wrinkles driven by the variant's
    poses (what a perfect field could reach with those pose errors and this vertex matching)."""
    results = Path(results)
    frames = read_frames(results / "frames.zarr", gt=True)
    if frames.gt is None or "config" not in frames.provenance:
        raise SystemExit(f"{results}: not a synthetic subject with ground truth")
    gt_canon, gt_d, region, wrinkles = ground_truth_wrinkles(frames)
    tree = cKDTree(gt_canon)
    result = {"results": portable(results), "sites": list(SITES), "gt_region_vertices": int(region.sum()),
              "gt_wrinkle_rms_mm": float(1e3 * np.sqrt(((gt_d[:, region] - gt_d[:, region].mean(0)) ** 2).mean())),
              "variants": {}}
    splits = {**frames.split, "all": list(range(frames.T))}
    for variant in variants:
        level = "coarse" if variant.endswith("coarse") else "fine"
        model_path = results / variant / "model.pt"
        if not model_path.exists():
            result["variants"][variant] = "missing"
            continue
        verts, faces = read_ply(results / "canonical" / f"{level}.ply")
        model_rig = read_rig(results / "canonical" / f"rig_{level}.zarr")
        model = load_njf(model_path, verts, faces, model_rig)
        poses_path = results / variant / "eval" / "poses.zarr"
        poses, _ = read_group(poses_path if poses_path.exists() else results / "canonical" / "poses.zarr")
        s = njf_displacement(model, poses["rotations"])  # [T,N]
        dist, match = tree.query(verts)
        keep = region[match] & (dist < 0.03)
        ideal = wrinkles.displacement(torch.as_tensor(poses["rotations"])).numpy()[:, match[keep]]  # [T,M]
        truth = gt_d[:, match[keep]]  # [T,M]
        normals = vertex_normals(model.verts, model.faces).double()[keep]
        weights = np.asarray(model_rig.weights)[keep]
        full = unposed_ground_truth(frames, verts[keep], normals, weights, model_rig, match[keep])  # [T,M]
        posed_truth = np.take_along_axis(gt_d, posed_matches(frames, verts[keep], weights, model_rig), axis=1)
        centred_rms = lambda x: float(1e3 * np.sqrt(((x - x.mean(0)) ** 2).mean()))  # noqa: E731
        row = {"vertices": int(keep.sum()), "rms_mm": centred_rms(s[:, keep]), "wrinkle_rms_mm": centred_rms(truth),
               "unposed_rms_mm": centred_rms(full)}
        for split, ids in splits.items():
            if len(ids) > 1:
                row[f"correlation_{split}"] = pooled_correlation(s[ids][:, keep], truth[ids])
        for split, ids in splits.items():
            if len(ids) > 1:
                row[f"ceiling_{split}"] = pooled_correlation(ideal[ids], truth[ids])
                row[f"matching_ceiling_{split}"] = pooled_correlation(posed_truth[ids], truth[ids])
                row[f"unposed_correlation_{split}"] = pooled_correlation(s[ids][:, keep], full[ids])
                row[f"unposed_vs_wrinkle_{split}"] = pooled_correlation(full[ids], truth[ids])
        result["variants"][variant] = row
    return result


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("results", type=Path, help="results/{dataset}/{subject} of a synthetic subject")
    ap.add_argument("--variants", nargs="+", default=["njf_fine", "njf_coarse"])
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    result = measure(args.results, args.variants)
    print(json.dumps(result, indent=2))
    write_json(result, args.json)


if __name__ == "__main__":
    main()
