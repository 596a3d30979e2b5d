"""Can the fine Jacobian field learn the wrinkles when it is given them? (issue 9 pose dependence)

    python -m experiments.njf_pose_direct_fit SCRATCH/labels --iterations 600 --lr 3e-3 --lr-triplane 3e-2
    python -m experiments.njf_pose_direct_fit results/synwild/00000_random --loss gradient --pose-rank 16

Starts from a results folder's njf_fine model (e.g. the `labels` setting's folder
SCRATCH/labels of experiments.njf_pose_oracle) and fits its deformation directly, without rendering, to
    Phi_t = Phi_static + n d_t
(Phi_static the model's own mean over the train frames, n the rest normals, d_t the ground truth's
wrinkle displacement at the true poses, centred over the train frames, at each vertex's nearest
ground-truth vertex), two random train frames per step, the fine stage's optimisers and linear
schedule. --loss vertex: L2 on the vertices; gradient: L2 on the faces' edge vectors (what normals
and shading see). Through the Poisson solve a vertex loss reaches the Jacobians low-passed (a
5 cm fold's gradient is attenuated against the body-scale residual's), an edge loss does not.
--pose-rank R gives a model without a pose-linear head a fresh one of rank R (seeded, J unchanged). Prints njf_pose_dependence's wrinkle correlation (train, test)
every quarter of the run (cpu_s counts the evaluations too).
A diagnostic: it reads ground truth.
"""

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
from scipy.spatial import cKDTree

from avatar.body.rig import read_rig
from avatar.io.frames import read_frames
from avatar.io.ply import read_ply
from avatar.models.njf import load_njf
from avatar.models.jacobian_field import PoseBilinear
from avatar.render.mesh import vertex_normals
from avatar.train.njf import NJFConfig, optimisers, set_learning_rates, trainable
from experiments.njf_pose_dependence import ground_truth_wrinkles, pooled_correlation


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("results", type=Path)
    ap.add_argument("--iterations", type=int, default=60)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--lr-triplane", type=float, default=1e-2)
    ap.add_argument("--lr-pose", type=float, default=1e-2)
    ap.add_argument("--loss", choices=("vertex", "gradient"), default="vertex")
    ap.add_argument("--pose-rank", type=int, default=0)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    frames = read_frames(args.results / "frames.zarr", gt=True)
    gt_canon, gt_d, region, wrinkles = ground_truth_wrinkles(frames)
    verts, faces = read_ply(args.results / "canonical" / "fine.ply")
    model = load_njf(args.results / "njf_fine" / "model.pt", verts, faces, read_rig(args.results / "canonical" / "rig_fine.zarr"))
    if args.pose_rank and model.field.pose_linear is None:
        torch.manual_seed(args.seed)
        model.field.pose_linear = PoseBilinear(model.field.latent_dim, model.field.pose_dim // 6, args.pose_rank, 12)
    dist, match = cKDTree(gt_canon).query(verts)
    keep = region[match] & (dist < 0.03)
    n = vertex_normals(model.verts, model.faces)  # [N,3]
    rot = torch.as_tensor(frames.gt.rotations, dtype=torch.float32)  # [T,J,3]
    train, test = np.asarray(frames.split["train"]), np.asarray(frames.split["test"])
    d = torch.as_tensor(gt_d[:, match], dtype=torch.float32)  # [T,N]
    d = d - d[train].mean(0)

    def deform_all() -> torch.Tensor:  # [T,N,3]
        with torch.no_grad():
            return torch.cat([model.deform(rot[a : a + 4]) for a in range(0, frames.T, 4)])

    def correlations() -> dict:
        s = ((deform_all() - model.verts) * n).sum(-1).numpy()  # [T,N]
        return {split: pooled_correlation(s[ids][:, keep], gt_d[ids][:, match[keep]]) for split, ids in (("train", train), ("test", test))}

    static = deform_all()[train].mean(0)  # [N,3]
    cfg = NJFConfig.from_dict({"lr": args.lr, "lr_triplane": args.lr_triplane, "lr_pose": args.lr_pose, "iterations": args.iterations}, "fine")
    planes, others, pose_head = trainable(model)
    opts = optimisers(planes, others, cfg, pose_head)
    f = model.faces

    def edges(x: torch.Tensor) -> torch.Tensor:  # [B,N,3] -> [B,F,2,3]
        return torch.stack([x[:, f[:, 1]] - x[:, f[:, 0]], x[:, f[:, 2]] - x[:, f[:, 0]]], 2)

    rng = np.random.default_rng(args.seed)
    rows = [{"iteration": 0, **correlations()}]
    print(json.dumps(rows[-1]), flush=True)
    t0 = time.process_time()
    for it in range(args.iterations):
        set_learning_rates(opts, cfg, it)
        ids = torch.as_tensor(rng.choice(train, 2, replace=False))
        phi, target = model.deform(rot[ids]), static + n * d[ids][..., None]
        if args.loss == "vertex":
            loss = 1e4 * ((phi - target) ** 2).sum(-1).mean()  # cm^2
        else:
            loss = 3e5 * ((edges(phi) - edges(target)) ** 2).sum(-1).mean()  # cm^2 x 30 (1 cm edges)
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
