"""avatar.io.compare: two results trees compared file by file."""

import json

from avatar.io.compare import compare_trees, main


def tree(root, files: dict):
    for rel, content in files.items():
        path = root / "results" / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(content if isinstance(content, bytes) else content.encode())
    return root


def test_compare_finds_every_difference_but_timings_logs_and_benchmarks(tmp_path):
    same = {"s/metrics.csv": "a,b\n1,2\n", "s/labels.zarr/c/0": b"\x00\x01", "s/logs/fit.log": "took 3 s",
            "s/benchmarks/fit.tsv": "s\n3.0\n", "s/x/report.json": json.dumps({"loss": 1.0, "seconds_per_step": 2.0})}
    a = tree(tmp_path / "a", same)
    b = tree(tmp_path / "b", {**same, "s/logs/fit.log": "took 4 s", "s/benchmarks/fit.tsv": "s\n4.0\n",
                              "s/x/report.json": json.dumps({"loss": 1.0, "seconds_per_step": 9.0})})
    result = compare_trees(a, b)
    assert result == {"files": 3, "kinds": {".csv": 1, ".zarr": 1, ".json": 1}, "differ": []}
    assert main([str(a), str(b)]) == 0
    tree(b, {"s/labels.zarr/c/0": b"\x00\x02", "s/x/report.json": json.dumps({"loss": 1.5, "seconds_per_step": 9.0}),
             "s/only_b.ply": "ply"})
    assert compare_trees(a, b)["differ"] == ["results/s/labels.zarr/c/0", "results/s/only_b.ply", "results/s/x/report.json"]
    assert main([str(a), str(b)]) == 1
