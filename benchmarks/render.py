"""Mesh renderer timing: ms per view, forward and forward+backward, over face counts and resolutions.

    python benchmarks/render.py --json results.json [--quick] [--views 1] [--repeats 5]

Forward = render_mesh (rasterize + interpolate normals + antialias of mask and normals);
backward = gradient of a mask + normal-map loss w.r.t. the vertices. Spheres fill about half
the image width.
"""

import argparse
import json
import math
import platform
import statistics
import time

import torch
import trimesh

from avatar.render import camera
from avatar.render.mesh import render_mesh


def sphere(faces: int):
    """Icosphere (20 * 4^k faces) of the closest size, as tensors."""
    k = max(0, round(math.log(faces / 20, 4)))
    m = trimesh.creation.icosphere(subdivisions=k)
    return torch.tensor(m.vertices, dtype=torch.float32), torch.tensor(m.faces)


def time_case(n_faces: int, res: int, views: int, repeats: int, device: torch.device) -> dict:
    v, f = sphere(n_faces)
    v, f = v.to(device), f.to(device)
    d = 3.0
    fx = 0.5 * res * math.sqrt(d * d - 1) / 2  # radius ~ res / 4: fills half the width
    K = camera.intrinsics(fx, fx, res / 2, res / 2, device=device)[None].expand(views, -1, -1)
    eyes = torch.tensor([[math.sin(a) * d, 0.3, -math.cos(a) * d] for a in torch.linspace(0, 1, views).tolist()])
    w2c = camera.look_at(eyes, (0.0, 0.0, 0.0), (0.0, 1.0, 0.0)).to(device)
    verts = v[None].expand(views, -1, -1).contiguous()

    def sync():
        if device.type == "cuda":
            torch.cuda.synchronize()

    fwd, both = [], []
    for _ in range(repeats + 1):  # the first is a warm-up
        x = verts.clone().requires_grad_(True)
        sync()
        t0 = time.perf_counter()
        out = render_mesh(x, f, K, w2c, res, res)
        loss = out["mask"].mean() + out["normals"].square().mean()
        sync()
        t1 = time.perf_counter()
        loss.backward()
        sync()
        t2 = time.perf_counter()
        fwd.append((t1 - t0) * 1e3 / views)
        both.append((t2 - t0) * 1e3 / views)
    return {
        "faces": int(f.shape[0]),
        "res": res,
        "views": views,
        "fwd_ms": round(statistics.median(fwd[1:]), 2),
        "fwd_bwd_ms": round(statistics.median(both[1:]), 2),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", help="write the results here")
    ap.add_argument("--quick", action="store_true", help="only 20k faces at 128 and 256")
    ap.add_argument("--views", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--device", default=None)
    ap.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    from avatar.device import get_device

    device = get_device(args.device)
    faces = [20000] if args.quick else [5000, 20000, 80000]
    resolutions = [128, 256] if args.quick else [128, 256, 512]
    cases = []
    for nf in faces:
        for res in resolutions:
            c = time_case(nf, res, args.views, args.repeats, device)
            print(f"faces {c['faces']:6d}  res {res:4d}  fwd {c['fwd_ms']:8.2f} ms  fwd+bwd {c['fwd_bwd_ms']:8.2f} ms", flush=True)
            cases.append(c)
    result = {
        "cases": cases,
        "device": str(device) if device.type != "cpu" else f"cpu ({platform.processor() or platform.machine()}, {torch.get_num_threads()} threads)",
        "torch": torch.__version__,
    }
    if device.type == "cuda":
        result["device"] = torch.cuda.get_device_name(device)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(result, fh, indent=2)


if __name__ == "__main__":
    main()
