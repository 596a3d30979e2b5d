"""How much of a known deformation the screened Poisson solve recovers, per wavelength and mesh.

    python -m experiments.poisson_recovery [--quick] [--json experiments/results/poisson_recovery.json]

A bump field D = a sin(2 pi (u . x) / w) n(x) (amplitude a = 2 cm along the rest vertex normals,
u = the x, y and z axes in turn) is applied to the mesh, the solver gets the exact per-face
Jacobians of the deformed copy, and the recovered fraction is the mass-weighted projection
<Phi - V, D'>_M / <D', D'>_M (1 = followed J fully, 0 = held at the rest shape), averaged over u,
where D' = D minus its mass-weighted mean: a translation has no Jacobian, so no solve can recover
it, and plain Poisson pins it at the rest mean.
The solve is linear, so the fraction depends on the pattern and wavelength, not on a.

Meshes (full run): the Anny body remeshed to ~6,000 faces (the cpu preset's coarse canonical
mesh) and that mesh midpoint-subdivided twice (~95,000 faces, the fine mesh), at the default
lambdas (5 coarse, 1 fine) with screen="normalized" (the default), beside screen="identity" (the
paper's S = I taken literally) and plain Poisson (lam = 0). --quick: a body-scale capsule along y
(radius 15 cm, 1.2 m long) at ~6,000 faces and one subdivision (~24,000 faces) instead.
"""

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from avatar.geometry import operators
from avatar.geometry.poisson import ScreenedPoisson
from avatar.geometry.subdivide import subdivide
from avatar.render.mesh import vertex_normals

AMPLITUDE = 0.02  # metres
WAVELENGTHS_CM = (2, 5, 10, 30, 100)
DEFAULT_LAMBDAS = {"coarse": 5.0, "fine": 1.0}


def capsule(radius: float, length: float, edge: float) -> tuple[np.ndarray, np.ndarray]:
    """A closed capsule along y (V [n,3], F [F,3], counter-clockwise from outside) with ~`edge` spacing.

    Rings are spaced evenly in arc length along the profile (cap, cylinder, cap), each with the same
    number of vertices, plus one vertex at each pole.
    """
    cyl = length - 2 * radius
    total = np.pi * radius + cyl  # profile arc length
    n_seg = int(round(2 * np.pi * radius / edge))
    n_rings = int(round(total / edge)) - 1
    t = np.linspace(0, total, n_rings + 2)[1:-1]  # [R] arc length from the bottom pole
    cap = np.pi * radius / 2
    ang = np.clip(np.minimum(t, total - t) / radius, 0, np.pi / 2)  # polar angle on the caps
    rho = np.where((t > cap) & (t < total - cap), radius, radius * np.sin(ang))  # [R]
    y = np.where(t <= cap, radius * (1 - np.cos(ang)), np.where(t >= total - cap, length - radius * (1 - np.cos(ang)), t - cap + radius))
    phi = 2 * np.pi * np.arange(n_seg) / n_seg
    ring = np.stack([rho[:, None] * np.cos(phi), np.broadcast_to(y[:, None], (n_rings, n_seg)), -rho[:, None] * np.sin(phi)], -1)
    v = np.concatenate([[[0.0, 0.0, 0.0]], ring.reshape(-1, 3), [[0.0, length, 0.0]]]) - [0.0, length / 2, 0.0]
    idx = 1 + np.arange(n_rings * n_seg).reshape(n_rings, n_seg)
    nxt = np.roll(idx, -1, axis=1)
    quads_a = np.stack([idx[:-1], nxt[:-1], nxt[1:]], -1).reshape(-1, 3)
    quads_b = np.stack([idx[:-1], nxt[1:], idx[1:]], -1).reshape(-1, 3)
    bottom = np.stack([np.zeros(n_seg, dtype=np.int64), nxt[0], idx[0]], -1)
    top = np.stack([np.full(n_seg, len(v) - 1), idx[-1], nxt[-1]], -1)
    return v, np.concatenate([bottom, quads_a, quads_b, top]).astype(np.int64)


def body_meshes(quick: bool) -> tuple[dict, str]:
    """{"coarse": (V, F), "fine": (V, F)} and a description."""
    if quick:
        v, f = capsule(0.15, 1.2, 0.021)
        desc = "capsule along y, r = 0.15 m, 1.2 m long, ~2.1 cm edges; fine = 1 midpoint subdivision"
        levels = 1
    else:
        from avatar.body.template import build_anny_template
        from avatar.geometry.remesh import remesh

        tpl = build_anny_template()
        v, f = remesh(tpl.verts, tpl.faces, 6000)
        desc = "Anny default body remeshed to ~6k faces; fine = 2 midpoint subdivisions"
        levels = 2
    fv, ff, _ = subdivide(v, f, levels, "midpoint")
    return {"coarse": (v, f), "fine": (fv, ff)}, desc


def recovered_fractions(verts, faces, lam: float, screen: str) -> dict[str, dict[str, float]]:
    """{"x"|"y"|"z": {wavelength cm: recovered fraction}} for the bump fields of the module docstring."""
    solver = ScreenedPoisson(verts, faces, lam, screen=screen)
    mass = operators.voronoi_mass(verts, faces).diagonal()[:, None]  # [n,1]
    normals = vertex_normals(torch.from_numpy(verts), torch.from_numpy(faces)).numpy()  # [n,3]
    out = {axis: {} for axis in "xyz"}
    for w_cm in WAVELENGTHS_CM:
        for axis in range(3):
            disp = AMPLITUDE * np.sin(2 * np.pi * verts[:, axis] / (w_cm / 100))[:, None] * normals  # [n,3]
            jac = solver.jacobians_of(torch.from_numpy(verts + disp)[None])  # [1,F,3,3]
            phi = solver(jac)[0].numpy()
            shape = disp - (mass * disp).sum(0) / mass.sum()  # D' [n,3]
            out["xyz"[axis]][str(w_cm)] = float((mass * (phi - verts) * shape).sum() / (mass * shape * shape).sum())
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="body-scale capsule instead of Anny, one subdivision")
    ap.add_argument("--json", default=str(Path(__file__).parent / "results" / "poisson_recovery.json"))
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    meshes, desc = body_meshes(args.quick)
    result = {"meshes": desc, "amplitude_m": AMPLITUDE, "wavelengths_cm": list(WAVELENGTHS_CM), "levels": {}}
    for level, (v, f) in meshes.items():
        lam = DEFAULT_LAMBDAS[level]
        area = float(operators.face_areas(v, f).sum())
        entry = {"faces": len(f), "verts": len(v), "area_m2": area, "lam": lam}
        entry["normalized"] = recovered_fractions(v, f, lam, "normalized")
        entry["identity"] = recovered_fractions(v, f, lam, "identity")
        entry["plain"] = recovered_fractions(v, f, 0.0, "normalized")
        result["levels"][level] = entry
    result["seconds"] = time.perf_counter() - t0
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    print(desc)
    print("level   faces   lam  screen      u   " + "  ".join(f"{w:>5} cm" for w in WAVELENGTHS_CM))
    for level, e in result["levels"].items():
        for screen in ("normalized", "identity", "plain"):
            for axis in "yxz":
                row = "  ".join(f"{100 * e[screen][axis][str(w)]:7.1f}%" for w in WAVELENGTHS_CM)
                lam = 0.0 if screen == "plain" else e["lam"]
                print(f"{level:7s} {e['faces']:6d}  {lam:3.0f}  {screen:10s}  {axis}  {row}")
    return result


if __name__ == "__main__":
    main()
