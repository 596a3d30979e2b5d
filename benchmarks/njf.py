"""Benchmark one NJF training step (coarse and fine stage) at the cpu preset's sizes.

    python -m benchmarks.njf --json benchmarks/results/njf.json [--quick] [--repeats 5]

The mesh is the Anny template remeshed to canonical.target_faces (the coarse mesh) and subdivided
subdivision.levels times (the fine mesh), both read from config.yaml (with --preset's file merged over it);
images are the template rendered with a random texture at synthetic.height x width, so masks,
normals and flow have the sizes of the real run. Per stage, median over repeats (min as *_min_ms):
  field_ms          tri-plane + Jacobian MLPs + colour MLPs (forward)
  poisson_ms        screened Poisson solve (forward)
  lbs_ms            linear blend skinning (forward)
  render_ms         mesh rasteriser + interpolation + antialiasing (forward)
  residual_flow_ms  projected vertex flow and the residual flow estimator (OpenCV; no gradient)
  losses_ms         every term of L_mesh (forward)
  backward_ms       loss.backward() through all of the above
  optimizer_ms      Adam step
  step_ms           the whole step
  step_cpu_ms       the whole step's process CPU time (all threads): with 1 thread, about the wall time
                    the step takes on an idle core, even when the machine is shared
"""

import argparse
import json
import statistics
import time
from pathlib import Path

import numpy as np
import torch
import yaml

from avatar.body.template import build_anny_template
from avatar.geometry.subdivide import subdivide
from avatar.labels.residual import ResidualFlow
from avatar.models.njf import NJFModel
from avatar.render.mesh import render_mesh
from avatar.train.canonical import prepare_mesh
from avatar.train.njf import NJFConfig, Trainer, sdf_targets

ROOT = Path(__file__).resolve().parents[1]

PARTS = ("field", "poisson", "lbs", "render", "residual_flow", "losses")


def preset(name: str) -> dict:
    """config.yaml with the preset's blocks merged over it (one level deep, as Snakemake merges); "cpu" is
    config.yaml itself."""
    cfg = yaml.safe_load((ROOT / "config" / "config.yaml").read_text())
    over = {} if name == "cpu" else yaml.safe_load((ROOT / "config" / f"{name}.yaml").read_text()) or {}
    for key, value in over.items():
        cfg[key] = {**cfg.get(key, {}), **value} if isinstance(value, dict) else value
    return cfg


def camera(H: int, W: int, T: int, device):
    """T views of a body at 3 m, turning around it, so every frame differs."""
    f = 1.2 * max(H, W)
    K = torch.tensor([[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1.0]]).expand(T, 3, 3).contiguous()
    w2c = torch.eye(4).repeat(T, 1, 1)
    ang = torch.linspace(0, 0.3, T)
    c, s = torch.cos(ang), torch.sin(ang)
    # Camera looking along -z from +z (OpenCV: y down): flip y and z, then yaw the body.
    w2c[:, 0, 0], w2c[:, 0, 2], w2c[:, 2, 0], w2c[:, 2, 2] = c, s, s, -c
    w2c[:, 1, 1] = -1
    w2c[:, :3, 3] = torch.tensor([0.0, 0.9, 3.0])
    return K.to(device), w2c.to(device)


def make_trainer(stage: str, verts, faces, rig, cfg_all: dict, T: int, device, coarse_encoder=None):
    cfg = NJFConfig.from_dict({**cfg_all.get("njf", {}).get(stage, {}), "w_lpips": 0.0}, stage)
    H, W = cfg_all["synthetic"]["height"], cfg_all["synthetic"]["width"]
    H, W = int(round(H * cfg.resolution_scale)), int(round(W * cfg.resolution_scale))
    level = "fine" if coarse_encoder is not None else "coarse"
    model = NJFModel(verts, faces, rig, level=level, resolution=cfg.resolution, channels=cfg.channels,
                     hidden=cfg.hidden, color_hidden=cfg.color_hidden, lam=cfg.screening_weight, screen=cfg.screen,
                     padding=cfg.padding, coarse_encoder=coarse_encoder, device=device)
    K, w2c = camera(H, W, T, device)
    rot = torch.zeros(T, rig.num_joints, 3, device=device)
    rot[:, 1:] = 0.05 * torch.randn(T, rig.num_joints - 1, 3, generator=torch.Generator().manual_seed(0)).to(device)
    trans = torch.zeros(T, 3, device=device)
    with torch.no_grad():
        posed, _ = model.posed(rot, trans)
        out = render_mesh(posed, model.faces, K, w2c, H, W)
    gen = torch.Generator().manual_seed(1)
    images = torch.rand(T, H, W, 3, generator=gen).to(device) * out["mask"][..., None]
    trainer = Trainer(model, cfg, images, (out["mask"] > 0.5).float(), out["normals"], K, w2c, rot, trans, 1.0,
                      sdf_targets(model, verts, faces), ResidualFlow(cfg.residual_backend))
    return trainer, cfg


def bench_stage(trainer: Trainer, cfg: NJFConfig, repeats: int) -> dict:
    model = trainer.model
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.Adam(params, lr=cfg.lr)
    T = trainer.images.shape[0]
    pairs_all = np.stack([np.arange(T - 1), np.arange(1, T)], 1)
    records = []
    for r in range(repeats + 1):  # the first is a warm-up
        pairs = torch.as_tensor(pairs_all[np.random.default_rng(r).choice(len(pairs_all), cfg.batch_pairs, replace=False)])
        timer: dict = {}
        c0 = time.process_time()
        t0 = time.perf_counter()
        terms = trainer.step(pairs, timer)
        loss = sum(terms.values())
        t1 = time.perf_counter()
        opt.zero_grad()
        loss.backward()
        t2 = time.perf_counter()
        opt.step()
        t3 = time.perf_counter()
        timer.update(backward=t2 - t1, optimizer=t3 - t2, step=t3 - t0, step_cpu=time.process_time() - c0)
        if r:
            records.append(timer)
    out = {"faces": int(model.faces.shape[0]), "vertices": int(model.verts.shape[0]), "frames_per_step": 2 * cfg.batch_pairs,
           "resolution": list(trainer.masks.shape[1:]), "triplane": cfg.resolution, "hidden": cfg.hidden}
    for key in (*PARTS, "backward", "optimizer", "step", "step_cpu"):
        vals = [1e3 * rec.get(key, 0.0) for rec in records]
        out[f"{key}_ms"] = round(statistics.median(vals), 2)
        out[f"{key}_min_ms"] = round(min(vals), 2)
    out["forward_share"] = {k: round(out[f"{k}_ms"] / max(out["step_ms"], 1e-9), 3) for k in PARTS}
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", type=Path, help="write results here")
    ap.add_argument("--preset", default="cpu", help="config preset whose sizes are measured (default cpu)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--quick", action="store_true", help="the tiny preset's sizes, 1 repeat (for the test suite)")
    args = ap.parse_args(argv)
    name, repeats = ("tiny", 1) if args.quick else (args.preset, args.repeats)
    cfg_all = preset(name)
    device = torch.device("cpu")  # the cpu preset's sizes are for the CPU; see README for GPUs
    torch.manual_seed(0)
    tmpl = build_anny_template()
    verts, faces, weights, _ = prepare_mesh(tmpl.verts, tmpl.faces, tmpl.rig, cfg_all["canonical"]["target_faces"])
    rig = type(tmpl.rig)(tmpl.rig.joint_names, tmpl.rig.parents, tmpl.rig.rest_joints, weights)
    T = 4 * max(cfg_all.get("njf", {}).get(s, {}).get("batch_pairs", NJFConfig.batch_pairs) for s in ("coarse", "fine"))
    result = {"preset": name, "device": str(device), "torch": torch.__version__, "threads": torch.get_num_threads(),
              "note": "CPU wall times on a machine shared with other jobs; compare within one run"}
    coarse, cfg = make_trainer("coarse", verts, faces, rig, cfg_all, T, device)
    result["coarse"] = bench_stage(coarse, cfg, repeats)
    fv, ff, fw = subdivide(verts, faces, levels=cfg_all["subdivision"]["levels"], method=cfg_all["subdivision"]["method"],
                           weights=weights)
    frig = type(rig)(rig.joint_names, rig.parents, rig.rest_joints, fw.astype(np.float32))
    fine, cfg = make_trainer("fine", fv.astype(np.float32), ff, frig, cfg_all, T, device, coarse.model.encoder)
    result["fine"] = bench_stage(fine, cfg, repeats)
    print(json.dumps(result, indent=2))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
