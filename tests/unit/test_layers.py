"""Library layers import only what is below them (docs/architecture.md, "Library layers").

Nodes are avatar's subpackages and top-level modules (avatar/io, ..., avatar/device.py); an edge a -> b is
any import of avatar.b in avatar/a, at module level or inside a function (a lazy import is still a
dependency). The graph must be acyclic, and every edge must point to a strictly lower layer of LAYERS.
"""

import ast
from functools import cache
from pathlib import Path

import pytest

AVATAR = Path(__file__).resolve().parents[2] / "avatar"

# Bottom to top. A package imports only packages of lower rows; packages of one row are independent.
LAYERS = [
    {"eager_optim"},  # torch.optim without torch._dynamo's import: stage_logging applies it
    {"device", "settings", "logs"},  # leaves every layer may use
    {"io", "geometry"},
    {"body"},
    {"render"},
    {"labels", "models", "synth"},
    {"reconstruction"},  # the posed-avatar seam (kinds, variants, avatars), pose corrections, frames at render size
    {"datasets", "train"},  # datasets: subject and motion readers (the builtin motions are synth's)
    {"eval", "export"},  # eval: evaluates reconstructions (still uses train's losses, flow, targets, loop);
    # export: GLB and PLY files of an avatar
    {"animate"},  # drives an exported avatar
    {"report", "ingest", "config_schema"},
]
RANK = {name: i for i, row in enumerate(LAYERS) for name in row}

# Tighter rules for the bottom rows: avatar.device is the only leaf they use.
ALLOWED = {
    "io": {"device"},
    "geometry": {"device"},  # math only: no files, no bodies
    "body": {"device", "io", "geometry"},
    "render": {"device", "io", "geometry", "body"},
}


def nodes() -> list[str]:
    """avatar's subpackages (folders of .py files) and top-level modules."""
    return sorted([p.name for p in AVATAR.iterdir() if p.is_dir() and any(p.glob("*.py"))]
                  + [p.stem for p in AVATAR.glob("*.py") if p.name != "__init__.py"])


@cache
def imported_packages(package: str) -> dict[str, set[str]]:
    """Other avatar packages imported anywhere in avatar/<package> (module level or inside functions) -> importing files."""
    root = AVATAR / package
    files = list(root.rglob("*.py")) if root.is_dir() else [AVATAR / f"{package}.py"]
    found: dict[str, set[str]] = {}
    for path in files:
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


def graph() -> dict[str, dict[str, set[str]]]:
    return {n: imported_packages(n) for n in nodes()}


def find_cycle(edges: dict[str, set[str]]) -> list[str] | None:
    """One cycle [a, b, ..., a] of the directed graph `edges` (node -> successors), or None."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(n: str) -> list[str] | None:
        state[n] = 1
        path.append(n)
        for m in sorted(edges.get(n, ())):
            if state.get(m) == 1:
                return path[path.index(m):] + [m]
            if m not in state and (cycle := visit(m)):
                return cycle
        path.pop()
        state[n] = 2
        return None

    for n in sorted(edges):
        if n not in state and (cycle := visit(n)):
            return cycle
    return None


def test_find_cycle():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"b"}}) == ["b", "c", "b"]
    assert find_cycle({"x": {"x"}}) == ["x", "x"]


def test_package_imports_are_acyclic():
    g = graph()
    cycle = find_cycle({a: set(found) for a, found in g.items()})
    assert cycle is None, "avatar packages import each other in a cycle: " + " -> ".join(
        f"{a} ({', '.join(sorted(g[a][b]))})" for a, b in zip(cycle, cycle[1:])) + f" -> {cycle[-1]}"


def test_every_package_has_a_layer():
    assert set(nodes()) == set(RANK), f"not in LAYERS: {sorted(set(nodes()) - set(RANK))}; " \
                                      f"gone: {sorted(set(RANK) - set(nodes()))}"


@pytest.mark.parametrize("package", sorted(RANK))
def test_imports_go_down_the_layers(package):
    found = imported_packages(package)
    bad = {k: sorted(v) for k, v in found.items() if RANK.get(k, len(LAYERS)) >= RANK[package]}
    assert not bad, f"avatar/{package} imports packages of its own or a higher layer: {bad}"


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_bottom_layers_import_only_lower_ones(package):
    found = imported_packages(package)
    bad = {k: sorted(v) for k, v in found.items() if k not in ALLOWED[package]}
    assert not bad, f"avatar/{package} imports higher layers: {bad}"


def test_scan_sees_imports():
    """The scan itself finds edges (guards against a scan that finds nothing): body's rig uses io, the
    eval stages use train, ingest (a module, not a package) uses datasets."""
    g = graph()
    assert {"io", "geometry"} <= set(g["body"]) and "train" in g["eval"] and "datasets" in g["ingest"]
    assert {"io", "eval", "animate", "device"} <= set(nodes())
