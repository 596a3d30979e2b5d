"""The studies in experiments/ (run as `python -m experiments.<name>`): the quick one end to end, and the
committed result files of experiments/ and benchmarks/ free of machine paths."""

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from experiments.paths import ROOT, portable


def test_poisson_recovery_quick(tmp_path):
    """Default screening: a 10 cm wavelength (rings along the body axis) recovers >= 90% on both meshes."""
    out = tmp_path / "poisson_recovery.json"
    proc = subprocess.run([sys.executable, "-m", "experiments.poisson_recovery", "--quick", "--json", str(out)],
                          cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    levels = json.loads(out.read_text())["levels"]
    assert set(levels) == {"coarse", "fine"} and levels["coarse"]["lam"] == 5.0 and levels["fine"]["lam"] == 1.0
    for e in levels.values():
        assert e["normalized"]["y"]["10"] >= 0.9
        assert e["normalized"]["y"]["100"] < 0.8  # long wavelengths are still held in part
        assert all(abs(e["plain"][a][w] - 1) < 1e-6 for a in "xyz" for w in e["plain"][a])
        assert e["identity"]["y"]["10"] < 0.5  # S = I at the paper's lambda freezes them


@pytest.mark.parametrize("path, stored", [
    (ROOT / "results" / "synwild" / "00000_random", "results/synwild/00000_random"),  # inside the repository
    (Path("/elsewhere/run/results/synwild/00007_fast"), "results/synwild/00007_fast"),  # a results folder outside it
    (Path("/elsewhere/scratch/poses"), "poses"),  # any other folder: its name
])
def test_portable_paths(path, stored):
    assert portable(path) == stored


def test_result_files_hold_no_machine_paths():
    files = sorted((ROOT / "experiments" / "results").rglob("*.json")) + sorted((ROOT / "benchmarks" / "results").rglob("*.json"))
    assert files
    found = {f.relative_to(ROOT).as_posix() for f in files if re.search(r'"(/tmp/|/work/|/home/|/Users/)', f.read_text())}
    assert not found, found


def test_the_library_imports_no_study():
    """avatar/ never imports experiments or benchmarks: the studies use the library, not the other way."""
    import ast

    found = []
    for f in sorted((ROOT / "avatar").rglob("*.py")):
        for node in ast.walk(ast.parse(f.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module or ""] if isinstance(node, ast.ImportFrom) and not node.level else []
            found += [f"{f.relative_to(ROOT)}: {n}" for n in names if n.split(".")[0] in ("experiments", "benchmarks")]
    assert not found, found
