"""Benchmark the prefactored screened Poisson solve against scipy spsolve on icospheres.

    python -m benchmarks.poisson --json benchmarks/results/poisson.json [--batch 1] [--device cpu]

Per mesh (icosphere levels 4, 5, 6 = 5,120 / 20,480 / 81,920 faces), median over repeats
(and the minimum, as <key>_min_ms):
  factor_ms   ScreenedPoisson construction (operators + cholespy factorisation)
  fwd_ms      J [B,F,3,3] -> Phi [B,n,3] without autograd
  fwd_bwd_ms  the same with J requiring grad, loss = sum(Phi^2), backward (one extra solve)
  spsolve_ms  one scipy spsolve of (L + lam I) with the same right-hand side (assembly + factor + solve),
              i.e. the forward of a naive implementation; a naive differentiable step costs 2x this.
"""

import argparse
import json
import statistics
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as sla
import torch

import igl

from avatar.geometry.poisson import ScreenedPoisson


def icosphere(level: int):
    v, f = igl.icosahedron()
    v, f = igl.upsample(v, f, number_of_subdivs=level)
    return v / np.linalg.norm(v, axis=1, keepdims=True), f.astype(np.int64)


def timed(fn, repeats: int, sync) -> tuple[float, float]:
    """(median, min) wall milliseconds; the min is the better estimate on a machine shared with other jobs."""
    fn()  # warm-up
    sync()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        sync()
        times.append((time.perf_counter() - t) * 1e3)
    return statistics.median(times), min(times)


def run_case(level: int, batch: int, lam: float, device: torch.device, repeats: int) -> dict:
    v, f = icosphere(level)
    sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
    factor_ms = timed(lambda: ScreenedPoisson(v, f, lam, screen="identity", device=device), max(3, repeats // 4), sync)
    solver = ScreenedPoisson(v, f, lam, screen="identity", device=device)
    gen = torch.Generator().manual_seed(0)
    jac = (torch.eye(3) + 0.05 * torch.randn(batch, len(f), 3, 3, generator=gen)).to(device)

    def fwd():
        with torch.no_grad():
            solver(jac)

    jac_g = jac.clone().requires_grad_(True)

    def fwd_bwd():
        jac_g.grad = None
        solver(jac_g).square().sum().backward()

    grad = igl.grad(v, f)  # stacked blocks, row d*F + f
    area = 0.5 * igl.doublearea(v, f)
    system = (-igl.cotmatrix(v, f) + lam * sp.identity(len(v))).tocsc()
    j0 = jac[0].double().cpu().numpy()

    def spsolve():
        rhs = grad.T @ sp.diags(np.tile(area, 3)) @ np.transpose(j0, (2, 0, 1)).reshape(-1, 3) + lam * v
        return sla.spsolve(system, rhs)

    out = solver(jac[:1])[0].double().cpu().numpy()
    ref = spsolve()
    rel = float(np.abs(out - ref).max() / np.abs(ref).max())
    case = {"faces": int(len(f)), "verts": int(len(v)), "batch": batch, "rel_err_vs_spsolve": rel}
    timings = {
        "factor": factor_ms,
        "fwd": timed(fwd, repeats, sync),
        "fwd_bwd": timed(fwd_bwd, repeats, sync),
        "spsolve": timed(spsolve, max(3, repeats // 4), sync),
    }
    for key, (med, low) in timings.items():
        case[f"{key}_ms"] = med
        case[f"{key}_min_ms"] = low
    case["speedup_fwd"] = case["spsolve_ms"] / case["fwd_ms"]
    case["speedup_step"] = 2 * case["spsolve_ms"] / case["fwd_bwd_ms"]
    return case


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", type=Path, help="write results here")
    ap.add_argument("--batch", type=int, default=1, help="frames per solve (J is [B,F,3,3], float32)")
    ap.add_argument("--lam", type=float, default=5.0)
    ap.add_argument("--levels", type=int, nargs="+", default=[4, 5, 6])
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: torch's default)")
    ap.add_argument("--quick", action="store_true", help="small meshes only (levels 3 and 4), 3 repeats")
    args = ap.parse_args(argv)
    if args.quick:
        args.levels, args.repeats = [3, 4], 3
    device = torch.device(args.device)
    if args.threads:
        torch.set_num_threads(args.threads)
    cases = [run_case(lv, args.batch, args.lam, device, args.repeats) for lv in args.levels]
    result = {
        "device": str(device) if device.type == "cpu" else torch.cuda.get_device_name(device),
        "torch_threads": torch.get_num_threads(),
        "dtype": "float32 J, float64 factor",
        "cases": cases,
    }
    print(f"median ms (min) over {args.repeats} repeats, batch {args.batch}, {result['device']}, "
          f"{result['torch_threads']} torch threads")
    print(f"{'faces':>7} {'factor':>14} {'fwd':>14} {'fwd+bwd':>14} {'spsolve':>16} {'x fwd':>6} {'x step':>6}")
    for c in cases:
        cols = [f"{c[k + '_ms']:.1f} ({c[k + '_min_ms']:.1f})" for k in ("factor", "fwd", "fwd_bwd", "spsolve")]
        print(f"{c['faces']:>7} {cols[0]:>14} {cols[1]:>14} {cols[2]:>14} {cols[3]:>16} "
              f"{c['speedup_fwd']:>6.0f} {c['speedup_step']:>6.0f}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    main()
