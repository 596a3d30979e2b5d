"""The benchmark scripts run end to end in their quick modes and write the documented JSON."""

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def run_script(script: str, *args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    proc = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / script), *args],
        cwd=ROOT, capture_output=True, text=True, timeout=timeout,
    )
    assert proc.returncode == 0, f"{script} {args} failed:\n{proc.stdout}\n{proc.stderr}"
    return proc


def positive(x) -> bool:
    return isinstance(x, (int, float)) and math.isfinite(x) and x > 0


def test_render_benchmark_quick(tmp_path):
    out = tmp_path / "render.json"
    run_script("render.py", "--quick", "--repeats", "2", "--json", str(out))
    result = json.loads(out.read_text())
    assert {"cases", "device", "torch", "reference"} <= result.keys()
    cases = result["cases"]
    assert 1 <= len(cases) <= 2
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


def test_render_benchmark_no_ref(tmp_path):
    out = tmp_path / "render.json"
    run_script("render.py", "--quick", "--no-ref", "--repeats", "1", "--json", str(out))
    for c in json.loads(out.read_text())["cases"]:
        assert positive(c["fwd_ms"]) and positive(c["fwd_bwd_ms"])
        assert "ref_ms" not in c


def test_poisson_benchmark_quick(tmp_path):
    if "--quick" not in run_script("poisson.py", "--help").stdout:
        pytest.skip("benchmarks/poisson.py has no --quick mode")
    out = tmp_path / "poisson.json"
    run_script("poisson.py", "--quick", "--json", str(out))
    cases = json.loads(out.read_text())["cases"]
    assert cases and all(positive(c["fwd_ms"]) and positive(c["fwd_bwd_ms"]) for c in cases)
