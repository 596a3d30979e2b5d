"""Mesh renderer timing: ms per view, forward and forward+backward, over face counts and resolutions.

    python -m benchmarks.render --json results.json [--quick] [--views 1] [--repeats 5] [--no-ref] [--ref-stride S]

Forward = render_mesh (rasterize + interpolate normals + antialias of mask and normals);
backward = gradient of a mask + normal-map loss w.r.t. the vertices. Spheres fill about half
the image width.

Reference, measured in the same run on view 0 of each case: trimesh ray casting
(trimesh.ray.ray_triangle.RayMeshIntersector, rtree broad phase, float64) of rays through the
OpenCV pixel centres (u, v) = (j, i) via K^-1, first hit -> face id and camera depth. Per case:
  ref_ms              ms for the whole view: mesh + rtree build + ray cast (timed once, no repeats)
  speedup             ref_ms / fwd_ms
  face_id_agreement   fraction of pixels covered by ours or the reference where the face ids are equal
  mismatch_edge_ties  disagreeing pixels whose two faces share an edge (a centre on that edge: a tie)
  depth_max_abs_err   largest |depth ours - depth ref| on pixels with equal face ids
  ref_stride          the reference casts every S-th row and column; when S > 1 the cast part of
                      ref_ms is extrapolated linearly from ref_rays rays (ref_cast_measured_ms) to all
                      H*W pixels, and the agreement is over the cast pixels. Default S: 1 up to 256^2
                      pixels, res // 256 above (trimesh needs minutes per 512^2 view); --ref-stride 1
                      casts every pixel.
"""

import argparse
import json
import math
import platform
import statistics
import time

import numpy as np
import torch
import trimesh
from trimesh.ray.ray_triangle import RayMeshIntersector

from avatar.render import camera
from avatar.render.mesh import render_mesh


def sphere(faces: int):
    """Icosphere (20 * 4^k faces) of the closest size, as tensors."""
    k = max(0, round(math.log(faces / 20, 4)))
    m = trimesh.creation.icosphere(subdivisions=k)
    return torch.tensor(m.vertices, dtype=torch.float32), torch.tensor(m.faces)


def ray_cast_reference(
    verts: np.ndarray,  # [N,3] world
    faces: np.ndarray,  # [F,3]
    K: np.ndarray,  # [3,3]
    w2c: np.ndarray,  # [4,4]
    H: int,
    W: int,
    stride: int = 1,
    chunk: int = 8192,
) -> dict:
    """First hits of rays through the OpenCV pixel centres (u, v) = (j, i), rows i and columns j
    taken every `stride`. Returns face_id int64 [h,w] (-1 on a miss), depth float64 [h,w] (camera z,
    0 on a miss) with h = ceil(H / stride), w = ceil(W / stride), and build_ms / cast_ms / rays."""
    t0 = time.perf_counter()
    mesh = trimesh.Trimesh(vertices=verts.astype(np.float64), faces=faces, process=False)
    caster = RayMeshIntersector(mesh)
    _ = mesh.triangles_tree  # build the rtree here so that build and cast are timed apart
    t1 = time.perf_counter()
    R, t = w2c[:3, :3].astype(np.float64), w2c[:3, 3].astype(np.float64)
    rows, cols = np.arange(0, H, stride), np.arange(0, W, stride)
    i, j = np.meshgrid(rows, cols, indexing="ij")  # [h,w]
    pix = np.stack([j, i, np.ones_like(i)], -1).reshape(-1, 3).astype(np.float64)  # [M,3] (u, v, 1)
    dirs = pix @ np.linalg.inv(K.astype(np.float64)).T @ R  # [M,3] world: R^T K^-1 [u,v,1]
    origin = -R.T @ t  # [3] camera centre in world
    face_id = np.full(len(dirs), -1, dtype=np.int64)
    depth = np.zeros(len(dirs))
    for s in range(0, len(dirs), chunk):  # chunks of rays bound trimesh's candidate arrays
        d = dirs[s : s + chunk]
        tri, ray, loc = caster.intersects_id(
            np.broadcast_to(origin, d.shape), d, multiple_hits=False, return_locations=True
        )
        if len(tri) == 0:  # trimesh returns locations of shape (0,) on a chunk of misses
            continue
        face_id[s + ray] = tri
        depth[s + ray] = (loc @ R.T + t)[:, 2]
    t2 = time.perf_counter()
    shape = (len(rows), len(cols))
    return {
        "face_id": face_id.reshape(shape),
        "depth": depth.reshape(shape),
        "build_ms": (t1 - t0) * 1e3,
        "cast_ms": (t2 - t1) * 1e3,
        "rays": len(dirs),
    }


def compare(ours_face: np.ndarray, ours_depth: np.ndarray, ref: dict, faces: np.ndarray) -> dict:
    """Face-id agreement on pixels covered by either renderer (face ids [h,w]), depth error where
    the faces agree, and how many disagreements are ties on an edge (both faces share two vertices)."""
    covered = (ours_face >= 0) | (ref["face_id"] >= 0)
    if not covered.any():
        raise RuntimeError("reference: no pixel covered by either renderer (camera set-up is wrong)")
    same = covered & (ours_face == ref["face_id"])
    both = covered & ~same & (ours_face >= 0) & (ref["face_id"] >= 0)
    fa, fb = faces[ours_face[both]], faces[ref["face_id"][both]]  # [D,3] each
    shared = (fa[:, :, None] == fb[:, None, :]).any(-1).sum(-1)  # [D] vertices in common
    return {
        "mismatch_edge_ties": int((shared == 2).sum()),
        "face_id_agreement": round(float(same.sum() / covered.sum()), 5),
        "depth_max_abs_err": float(np.abs(ours_depth - ref["depth"])[same].max()) if same.any() else float("nan"),
        "covered_pixels": int(covered.sum()),
    }


def time_case(
    n_faces: int, res: int, views: int, repeats: int, device: torch.device, ref_stride: int | None = 0
) -> dict:
    """Time our renderer; ref_stride None skips the reference, 0 picks the default stride."""
    v, f = sphere(n_faces)
    v, f = v.to(device), f.to(device)
    d = 3.0
    fx = 0.5 * res * math.sqrt(d * d - 1) / 2  # radius ~ res / 4: fills half the width
    K = camera.intrinsics(fx, fx, (res - 1) / 2, (res - 1) / 2, device=device)[None].expand(views, -1, -1)  # OpenCV centre
    eyes = torch.tensor([[math.sin(a) * d, 0.3, -math.cos(a) * d] for a in torch.linspace(0, 1, views).tolist()])
    w2c = camera.look_at(eyes, (0.0, 0.0, 0.0), (0.0, 1.0, 0.0)).to(device)
    verts = v[None].expand(views, -1, -1).contiguous()

    def sync():
        if device.type == "cuda":
            torch.cuda.synchronize()

    fwd, both, out = [], [], None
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
    case = {
        "faces": int(f.shape[0]),
        "res": res,
        "views": views,
        "fwd_ms": round(statistics.median(fwd[1:]), 2),
        "fwd_bwd_ms": round(statistics.median(both[1:]), 2),
    }
    if ref_stride is None:
        return case
    stride = ref_stride or max(1, res // 256)
    ref = ray_cast_reference(
        v.cpu().numpy(), f.cpu().numpy(), K[0].cpu().numpy(), w2c[0].cpu().numpy(), res, res, stride
    )
    ours_face = out["face_id"][0, ::stride, ::stride].cpu().numpy()  # [h,w]
    ours_depth = out["depth"][0, ::stride, ::stride].detach().double().cpu().numpy()  # [h,w]
    ref_ms = ref["build_ms"] + ref["cast_ms"] * (res * res) / ref["rays"]
    case.update(
        ref_ms=round(ref_ms, 1),
        speedup=round(ref_ms / case["fwd_ms"], 1),
        **compare(ours_face, ours_depth, ref, f.cpu().numpy()),
        ref_stride=stride,
        ref_rays=ref["rays"],
        ref_build_ms=round(ref["build_ms"], 1),
        ref_cast_measured_ms=round(ref["cast_ms"], 1),
    )
    return case


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", help="write the results here")
    ap.add_argument("--quick", action="store_true", help="only 5k faces at 128")
    ap.add_argument("--no-ref", action="store_true", help="skip the trimesh ray-casting reference")
    ap.add_argument("--ref-stride", type=int, default=0, help="reference casts every S-th row/column (0: auto)")
    ap.add_argument("--views", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--device", default=None)
    ap.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    from avatar.device import get_device

    device = get_device(args.device)
    if args.ref_stride < 0:
        raise SystemExit(f"--ref-stride: expected >= 0, got {args.ref_stride}")
    if args.quick:
        grid = [(5000, 128)]
    else:
        grid = [(nf, res) for nf in (5000, 20000, 80000) for res in (128, 256, 512)]
    cases = []
    for nf, res in grid:
        c = time_case(nf, res, args.views, args.repeats, device, None if args.no_ref else args.ref_stride)
        line = f"faces {c['faces']:6d}  res {res:4d}  fwd {c['fwd_ms']:8.2f} ms  fwd+bwd {c['fwd_bwd_ms']:8.2f} ms"
        if "ref_ms" in c:
            line += (
                f"  ref {c['ref_ms']:9.1f} ms (stride {c['ref_stride']})  speedup {c['speedup']:7.1f}"
                f"  face ids {c['face_id_agreement']:.4f}  depth err {c['depth_max_abs_err']:.1e}"
            )
        print(line, flush=True)
        cases.append(c)
    result = {
        "cases": cases,
        "reference": None if args.no_ref else "trimesh.ray.ray_triangle.RayMeshIntersector (rtree, float64), view 0, first hit per pixel-centre ray",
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
