"""Gaussian rasteriser timing: fwd+bwd ms at 256^2 for 5k, 30k and 100k Gaussians (100k at 512^2), peak memory.

    python -m benchmarks.gaussians --json results.json [--quick] [--repeats 3] [--res 256] [--no-ref]

Scene: G Gaussians spread uniformly over a body-sized capsule (radius 0.2 m, 1.7 m tall), each lying on the
surface (rotation from the tangent frame, in-plane standard deviation half the mean spacing, 0.1 of that
along the normal), opacity U(0.5, 1), random colours, seen from 3 m by a camera whose image the capsule fills
to 90% of the height. Forward = rasterize_gaussians (colour, alpha, depth); backward = gradient of a loss on
colour and alpha w.r.t. means, quaternions, scales, opacities and colours.

Reference, in the same run: the per-pixel Python loop of avatar.render.gaussians_reference (autograd
backward) on a small scene (--ref-gaussians Gaussians on the same capsule at --ref-res^2); ours renders the
same small scene, giving `ref_ratio` = ref ms / ours ms and the largest colour difference.
Load: the 1-minute load average before and after the cases is recorded (the machine may be shared), and
fwd_bwd_cpu_ms, this process's CPU time, beside the wall-clock times.
Peak memory: tracemalloc's peak of Python-visible allocations does not see torch's CPU allocator, so the
process's peak resident set (ru_maxrss) is recorded after each case, with the rise over the previous peak.
"""

import argparse
import json
import math
import os
import platform
import resource
import statistics
import time

import torch

from avatar.geometry.rotations import matrix_to_quaternion
from avatar.render import camera
from avatar.render.gaussians import rasterize_gaussians
from avatar.render.gaussians_reference import reference_render


def capsule_scene(G: int, res: int, seed: int = 0, device=None) -> dict:
    """G Gaussians on a capsule (radius 0.2, 1.7 m tall, axis y) and one camera at 3 m: tensors in a dict."""
    g = torch.Generator().manual_seed(seed)
    r, L = 0.2, 1.3
    area_side, area_caps = 2 * math.pi * r * L, 4 * math.pi * r * r
    on_side = torch.rand(G, generator=g) < area_side / (area_side + area_caps)
    phi = 2 * math.pi * torch.rand(G, generator=g)
    y_side = (torch.rand(G, generator=g) - 0.5) * L
    u = torch.nn.functional.normalize(torch.randn(G, 3, generator=g), dim=-1)  # on the caps: a unit sphere
    normal = torch.where(on_side[:, None], torch.stack([phi.cos(), torch.zeros(G), phi.sin()], -1), u)
    centre = torch.where(on_side[:, None], torch.stack([torch.zeros(G), y_side, torch.zeros(G)], -1),
                         torch.stack([torch.zeros(G), torch.sign(u[:, 1]) * L / 2, torch.zeros(G)], -1))  # fmt: skip
    means = centre + r * normal + torch.tensor([0.0, 0.85, 0.0])
    t = torch.nn.functional.normalize(torch.linalg.cross(normal, torch.randn(G, 3, generator=g), dim=-1), dim=-1)
    frame = torch.stack([t, torch.linalg.cross(normal, t, dim=-1), normal], -1)
    sd = 0.5 * math.sqrt((area_side + area_caps) / G)
    scales = torch.tensor([sd, sd, 0.1 * sd]).expand(G, 3) * (0.75 + 0.5 * torch.rand(G, 3, generator=g))
    d = 3.0
    f = 0.9 * res * d / 1.7
    K = camera.intrinsics(f, f, (res - 1) / 2, (res - 1) / 2)[None]
    w2c = camera.look_at(torch.tensor([[0.0, 0.85, d]]), torch.tensor([0.0, 0.85, 0.0]), (0.0, 1.0, 0.0))
    out = {
        "means": means, "quats": matrix_to_quaternion(frame), "scales": scales.contiguous(),
        "opacities": 0.5 + 0.5 * torch.rand(G, generator=g), "colors": torch.rand(G, 3, generator=g),
        "K": K, "world_to_cam": w2c,
    }  # fmt: skip
    return {k: v.to(device) for k, v in out.items()}


def _leaves(scene: dict) -> dict:
    return {k: (v.clone().requires_grad_(k not in ("K", "world_to_cam"))) for k, v in scene.items()}


def _loss(out: dict) -> torch.Tensor:
    return out["color"].square().mean() + out["alpha"].mean()


def time_ours(scene: dict, res: int, repeats: int, device) -> tuple[float, float, float, dict]:
    """Median fwd ms, fwd+bwd ms and fwd+bwd CPU ms of this process over repeats (after one warm-up), and the
    last output. On a loaded machine the CPU time is the closer estimate of the unloaded wall time."""
    fwd, both, cpu, out = [], [], [], None

    def sync():
        if device.type == "cuda":
            torch.cuda.synchronize()

    for _ in range(repeats + 1):
        x = _leaves(scene)
        sync()
        t0, c0 = time.perf_counter(), time.process_time()
        out = rasterize_gaussians(**x, H=res, W=res)
        sync()
        t1 = time.perf_counter()
        _loss(out).backward()
        sync()
        t2, c2 = time.perf_counter(), time.process_time()
        fwd.append((t1 - t0) * 1e3)
        both.append((t2 - t0) * 1e3)
        cpu.append((c2 - c0) * 1e3)
    return statistics.median(fwd[1:]), statistics.median(both[1:]), statistics.median(cpu[1:]), out


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # Linux: kilobytes


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", help="write the results here")
    ap.add_argument("--quick", action="store_true", help="only 2k Gaussians at 64^2, small reference")
    ap.add_argument("--no-ref", action="store_true", help="skip the per-pixel reference")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--ref-gaussians", type=int, default=150)
    ap.add_argument("--ref-res", type=int, default=16)
    ap.add_argument("--device", default=None)
    ap.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    from avatar.device import get_device

    device = get_device(args.device)
    # The last full case shows the memory bound at 512^2.
    grid = [(2000, 64)] if args.quick else [(5000, args.res), (30000, args.res), (100000, args.res), (100000, 512)]
    ref_g, ref_res = (30, 8) if args.quick else (args.ref_gaussians, args.ref_res)
    cases, rss, load = [], peak_rss_mb(), os.getloadavg()[0]
    for G, res in grid:
        scene = capsule_scene(G, res, device=device)
        fwd, both, cpu, out = time_ours(scene, res, args.repeats, device)
        now = peak_rss_mb()
        case = {
            "gaussians": G, "res": res, "fwd_ms": round(fwd, 1), "fwd_bwd_ms": round(both, 1),
            "fwd_bwd_cpu_ms": round(cpu, 1),
            "covered_pixels": int((out["alpha"] > 0.5).sum()), "peak_rss_mb": round(now, 1),
            "peak_rss_rise_mb": round(now - rss, 1),
        }  # fmt: skip
        if device.type == "cuda":
            case["cuda_peak_mb"] = round(torch.cuda.max_memory_allocated(device) / 2**20, 1)
        rss = now
        print(f"G {G:6d}  res {res}  fwd {fwd:8.1f} ms  fwd+bwd {both:8.1f} ms (CPU {cpu:8.1f} ms)  "
              f"peak RSS {now:7.1f} MB", flush=True)  # fmt: skip
        cases.append(case)
    result = {"cases": cases, "torch": torch.__version__,
              "load_average_1min": [round(load, 1), round(os.getloadavg()[0], 1)],
              "device": torch.cuda.get_device_name(device) if device.type == "cuda"
              else f"cpu ({platform.processor() or platform.machine()}, {torch.get_num_threads()} threads)"}  # fmt: skip
    if not args.no_ref:
        scene = {k: v.cpu() for k, v in capsule_scene(ref_g, ref_res).items()}
        _, ours_ms, _, ours = time_ours(scene, ref_res, args.repeats, torch.device("cpu"))
        x = _leaves(scene)
        t0 = time.perf_counter()
        ref = reference_render(**x, H=ref_res, W=ref_res)
        _loss(ref).backward()
        ref_ms = (time.perf_counter() - t0) * 1e3
        result["reference"] = {
            "gaussians": ref_g, "res": ref_res, "ref_fwd_bwd_ms": round(ref_ms, 1), "ours_fwd_bwd_ms": round(ours_ms, 2),
            "ref_ratio": round(ref_ms / ours_ms, 1),
            "color_max_abs_diff": float((ref["color"] - ours["color"]).detach().abs().max()),
            "covered_pixels": int((ref["alpha"] > 0.5).sum()),
        }  # fmt: skip
        print(f"reference {ref_g} Gaussians at {ref_res}^2: {ref_ms:.0f} ms vs ours {ours_ms:.1f} ms "
              f"(x{ref_ms / ours_ms:.0f}), colour diff {result['reference']['color_max_abs_diff']:.1e}")  # fmt: skip
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(result, fh, indent=2)


if __name__ == "__main__":
    main()
