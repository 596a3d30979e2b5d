"""Two results trees compared file by file: do two runs agree byte for byte?

A tree is a folder with results/ inside (a run's working directory). Its artifacts are every file under
results/ but the logs, the benchmarks (wall time, memory) and Snakemake's directory markers. Two artifacts
agree when their bytes are equal; JSON reports when their content is equal without the wall-clock entries
(keys containing "second").

    python -m avatar.io.compare RUN_A RUN_B
"""

import json
import sys
from pathlib import Path


def artifacts(root) -> dict[str, Path]:
    """Every artifact under root/results/, by path relative to root, in name order."""
    root = Path(root)
    out = {}
    for p in sorted((root / "results").rglob("*")):
        rel = p.relative_to(root)
        if p.is_file() and not {"logs", "benchmarks"} & set(rel.parts) and not p.name.startswith(".snakemake"):
            out[str(rel)] = p
    return out


def without_timings(value):
    """A JSON value without its wall-clock entries (dict keys containing "second"), recursively."""
    if isinstance(value, dict):
        return {k: without_timings(v) for k, v in value.items() if "second" not in k}
    if isinstance(value, list):
        return [without_timings(v) for v in value]
    return value


def same_artifact(a: Path, b: Path) -> bool:
    if a.suffix == ".json":
        return without_timings(json.loads(a.read_text())) == without_timings(json.loads(b.read_text()))
    return a.read_bytes() == b.read_bytes()


def compare_trees(a, b) -> dict:
    """{"files": artifacts of a, "kinds": {suffix or ".zarr": count}, "differ": paths that are in one tree
    only or differ, sorted}."""
    fa, fb = artifacts(a), artifacts(b)
    differ = set(fa) ^ set(fb)
    differ |= {rel for rel in set(fa) & set(fb) if not same_artifact(fa[rel], fb[rel])}
    kinds = {}
    for rel in fa:
        kind = ".zarr" if ".zarr/" in rel else Path(rel).suffix
        kinds[kind] = kinds.get(kind, 0) + 1
    return {"files": len(fa), "kinds": kinds, "differ": sorted(differ)}


def main(argv=None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 2:
        print("usage: python -m avatar.io.compare RUN_A RUN_B", file=sys.stderr)
        return 2
    result = compare_trees(*args)
    print(f"{len(result['differ'])} of {result['files']} artifacts differ ({result['kinds']})")
    for rel in result["differ"]:
        print(f"  {rel}")
    return 1 if result["differ"] else 0


if __name__ == "__main__":
    sys.exit(main())
