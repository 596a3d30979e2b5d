"""The speed benchmarks (benchmarks/, run as `python -m benchmarks.<name>`) run end to end in their quick
modes and write the documented JSON."""

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def run_module(module: str, *args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    """`python -m <module> <args>` from the repository root, as the scripts' docstrings run them."""
    proc = subprocess.run([sys.executable, "-m", module, *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, f"{module} {args} failed:\n{proc.stdout}\n{proc.stderr}"
    return proc


def positive(x) -> bool:
    return isinstance(x, (int, float)) and math.isfinite(x) and x > 0


def test_render_benchmark_quick(tmp_path):
    out = tmp_path / "render.json"
    run_module("benchmarks.render", "--quick", "--repeats", "2", "--json", str(out), timeout=180)
    result = json.loads(out.read_text())
    assert {"cases", "device", "torch", "reference"} <= result.keys()
    cases = result["cases"]
    assert len(cases) == 1
    for c in cases:
        for key in ("faces", "res", "views", "fwd_ms", "fwd_bwd_ms", "ref_ms", "speedup", "face_id_agreement"):
            assert key in c, f"case {c.get('faces')}x{c.get('res')}: missing {key}"
        for key in ("fwd_ms", "fwd_bwd_ms", "ref_ms", "speedup"):
            assert positive(c[key]), f"{key} = {c[key]!r}"
        assert c["fwd_bwd_ms"] >= c["fwd_ms"] * 0.9  # backward adds work (allowing for timing noise)
        assert c["speedup"] == pytest.approx(c["ref_ms"] / c["fwd_ms"], rel=0.02, abs=0.1)
        assert 0.99 <= c["face_id_agreement"] <= 1.0
        assert c["covered_pixels"] > 0.1 * c["res"] ** 2  # the sphere is in view: agreement is not vacuous
        assert c["depth_max_abs_err"] < 1e-3


@pytest.fixture(scope="module")
def bench_render():
    """benchmarks.render, for its pieces."""
    from benchmarks import render

    return render


def test_render_case_without_reference(bench_render):
    """--no-ref (ref_stride None) times our renderer only: no reference keys. In process, on a small case:
    the script's quick mode runs once, in test_render_benchmark_quick."""
    import torch

    c = bench_render.time_case(500, 32, 1, 1, torch.device("cpu"), ref_stride=None)
    assert positive(c["fwd_ms"]) and positive(c["fwd_bwd_ms"])
    assert "ref_ms" not in c and "face_id_agreement" not in c


def test_ray_cast_reference_misses_and_hits(bench_render):
    """Chunks without any hit (the sphere is behind the camera) give -1, a view of it gives hits."""
    import numpy as np
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=2)
    K = np.array([[20.0, 0, 16], [0, 20.0, 16], [0, 0, 1]])
    w2c = np.eye(4)
    w2c[2, 3] = -3.0  # sphere at z = -3: behind the camera
    miss = bench_render.ray_cast_reference(m.vertices, m.faces, K, w2c, 32, 32, chunk=100)
    assert (miss["face_id"] == -1).all() and (miss["depth"] == 0).all()
    w2c[2, 3] = 3.0  # in front: the centre pixel sees the near pole at depth 2
    hit = bench_render.ray_cast_reference(m.vertices, m.faces, K, w2c, 32, 32, chunk=100)
    assert hit["face_id"][16, 16] >= 0 and abs(hit["depth"][16, 16] - 2.0) < 0.02
    assert (hit["face_id"][0] == -1).all()  # top row: outside the sphere's image (radius ~7 px)


def test_poisson_benchmark_quick(tmp_path):
    out = tmp_path / "poisson.json"
    run_module("benchmarks.poisson", "--quick", "--json", str(out))
    cases = json.loads(out.read_text())["cases"]
    assert cases and all(positive(c["fwd_ms"]) and positive(c["fwd_bwd_ms"]) for c in cases)


def test_gaussians_benchmark_quick(tmp_path):
    out = tmp_path / "gaussians.json"
    run_module("benchmarks.gaussians", "--quick", "--repeats", "1", "--json", str(out), timeout=120)
    result = json.loads(out.read_text())
    assert {"cases", "device", "torch", "reference"} <= result.keys()
    for c in result["cases"]:
        for key in ("fwd_ms", "fwd_bwd_ms", "peak_rss_mb"):
            assert positive(c[key]), f"{key} = {c[key]!r}"
        assert c["covered_pixels"] > 0.05 * c["res"] ** 2  # the capsule is in view
    ref = result["reference"]
    assert positive(ref["ref_fwd_bwd_ms"]) and positive(ref["ours_fwd_bwd_ms"])
    assert ref["ref_ratio"] == pytest.approx(ref["ref_fwd_bwd_ms"] / ref["ours_fwd_bwd_ms"], rel=0.02, abs=0.1)
    assert ref["covered_pixels"] > 0 and ref["color_max_abs_diff"] < 1e-4  # same image as the reference


def test_njf_benchmark_quick(tmp_path):
    out = tmp_path / "njf.json"
    run_module("benchmarks.njf", "--quick", "--json", str(out), timeout=600)
    result = json.loads(out.read_text())
    assert result["preset"] == "tiny"
    for stage in ("coarse", "fine"):
        case = result[stage]
        for part in ("field", "poisson", "lbs", "render", "residual_flow", "losses", "backward", "step"):
            assert positive(case[f"{part}_ms"]), (stage, part, case[f"{part}_ms"])
        parts = sum(case[f"{p}_ms"] for p in ("field", "poisson", "lbs", "render", "residual_flow", "losses", "backward", "optimizer"))
        assert parts <= case["step_ms"] * 1.05  # the parts are disjoint pieces of the step
    assert result["fine"]["faces"] > result["coarse"]["faces"]
