"""Suite-wide settings: one torch thread per xdist worker, and the slow files first.

The suite runs on two xdist workers (pyproject's addopts: `-n 2 --dist loadfile`, one file per
worker at a time, so module fixtures are built once). Each worker keeps to one thread, so the two
never oversubscribe two cores. The files with end-to-end runs (marked slow) go first, so the two
workers start on them together and the short files fill in behind, instead of one long run
holding up the end of the suite.

Layout, by kind: unit/ tests avatar/ in process (its shared fixtures in unit/conftest.py); workflow/ runs
the Snakefile in subprocesses (dry runs, DAGs, lint, and the slow end-to-end runs); studies/ tests the
code of benchmarks/ and experiments/. Builders that several test files use live in helpers/ (imported as
tests.helpers.*; the repository root is on sys.path, pyproject's pythonpath): no test file imports another.
"""

import os

if os.environ.get("PYTEST_XDIST_WORKER"):  # before torch is imported by any test module
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("MKL_NUM_THREADS", "1")


def pytest_collection_modifyitems(config, items):
    slow_files = {item.path for item in items if item.get_closest_marker("slow")}
    items.sort(key=lambda item: item.path not in slow_files)  # stable: each file keeps its order
