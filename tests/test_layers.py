"""The bottom library layers import only what is below them (docs/architecture.md, "Library layers")."""

import ast
from pathlib import Path

import pytest

AVATAR = Path(__file__).resolve().parents[1] / "avatar"

# package -> the avatar packages it may import (avatar.device is a leaf every layer may use)
ALLOWED = {
    "io": {"device"},
    "geometry": {"device"},  # math only: no files, no bodies
    "body": {"device", "io", "geometry"},
    "render": {"device", "io", "geometry", "body"},
}


def imported_packages(package: str) -> dict[str, set[str]]:
    """Other avatar packages imported anywhere in avatar/<package> (module level or inside functions) -> importing files."""
    found: dict[str, set[str]] = {}
    for path in (AVATAR / package).rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module] + [f"{node.module}.{a.name}" for a in node.names if node.module == "avatar"]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            else:
                continue
            for name in names:
                parts = name.split(".")
                if parts[0] == "avatar" and len(parts) > 1 and parts[1] != package:
                    found.setdefault(parts[1], set()).add(path.name)
    return found


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_bottom_layers_import_only_lower_ones(package):
    found = imported_packages(package)
    bad = {k: sorted(v) for k, v in found.items() if k not in ALLOWED[package]}
    assert not bad, f"avatar/{package} imports higher layers: {bad}"


def test_scan_sees_imports():
    """The scan itself: body's rig uses io, so it must be found (guards against a scan that finds nothing)."""
    assert "io" in imported_packages("body") and "geometry" in imported_packages("body")
