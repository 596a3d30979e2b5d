"""Can the fine Jacobian field learn the wrinkles when it is given them? (issue 9 pose dependence)

    python benchmarks/njf_pose_direct_fit.py /work/scratch/oracle/labels --iterations 600 --lr 3e-3 --lr-triplane 3e-2

Starts from a results folder's njf_fine model (e.g. benchmarks/njf_pose_oracle.py's `labels`
setting) and fits its deformation directly, without rendering, to
    Phi_t = Phi_static + n d_t
(vertex L2; Phi_static the model's own mean over the train frames, n the rest normals, d_t the
ground truth's wrinkle displacement at the true poses, centred over the train frames, at each
vertex's nearest ground-truth vertex), two random train frames per step, the fine stage's
optimisers and linear schedule. Prints njf_pose_dependence's wrinkle correlation (train, test)
every quarter of the run (cpu_s counts the evaluations too).
A diagnostic: it reads ground truth.
"""

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))
from avatar.models.njf import load_njf  # noqa: E402
from avatar.train.njf import NJFConfig, optimisers, set_learning_rates  # noqa: E402
import njf_pose_dependence as bench  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("results", type=Path)
    ap.add_argument("--iterations", type=int, default=60)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--lr-triplane", type=float, default=1e-2)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    frames = bench.read_frames(args.results / "frames.zarr", gt=True)
    gt_canon, gt_d, region, wrinkles = bench.ground_truth_wrinkles(frames)
    verts, faces = bench.read_ply(args.results / "canonical" / "fine.ply")
    model = load_njf(args.results / "njf_fine" / "model.pt", verts, faces, bench.read_rig(args.results / "canonical" / "rig_fine.zarr"))
    dist, match = bench.cKDTree(gt_canon).query(verts)
    keep = region[match] & (dist < 0.03)
    n = bench.vertex_normals(model.verts, model.faces)  # [N,3]
    rot = torch.as_tensor(frames.gt.rotations, dtype=torch.float32)  # [T,J,3]
    train, test = np.asarray(frames.split["train"]), np.asarray(frames.split["test"])
    d = torch.as_tensor(gt_d[:, match], dtype=torch.float32)  # [T,N]
    d = d - d[train].mean(0)

    def deform_all() -> torch.Tensor:  # [T,N,3]
        with torch.no_grad():
            return torch.cat([model.deform(rot[a : a + 4]) for a in range(0, frames.T, 4)])

    def correlations() -> dict:
        s = ((deform_all() - model.verts) * n).sum(-1).numpy()  # [T,N]
        return {split: bench.pooled_correlation(s[ids][:, keep], gt_d[ids][:, match[keep]]) for split, ids in (("train", train), ("test", test))}

    static = deform_all()[train].mean(0)  # [N,3]
    cfg = NJFConfig.from_dict({"lr": args.lr, "lr_triplane": args.lr_triplane, "iterations": args.iterations}, "fine")
    params = [(name, p) for name, p in model.named_parameters() if p.requires_grad]
    opts = optimisers([p for name, p in params if name.startswith("encoder.")], [p for name, p in params if not name.startswith("encoder.")], cfg)
    rng = np.random.default_rng(args.seed)
    rows = [{"iteration": 0, **correlations()}]
    print(json.dumps(rows[-1]), flush=True)
    t0 = time.process_time()
    for it in range(args.iterations):
        set_learning_rates(opts, cfg, it)
        ids = torch.as_tensor(rng.choice(train, 2, replace=False))
        loss = 1e4 * ((model.deform(rot[ids]) - static - n * d[ids][..., None]) ** 2).sum(-1).mean()  # cm^2
        for o in opts:
            o.zero_grad()
        loss.backward()
        for o in opts:
            o.step()
        if (it + 1) % max(args.iterations // 4, 1) == 0:
            rows.append({"iteration": it + 1, "loss_cm2": loss.item(), "cpu_s": time.process_time() - t0, **correlations()})
            print(json.dumps(rows[-1]), flush=True)


if __name__ == "__main__":
    main()
