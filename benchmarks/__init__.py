"""Speed measurements, run by hand from the repository root: `python -m benchmarks.<name>`.

Not part of the installed `avatar` package (pyproject's package discovery takes `avatar*` only); the
test suite imports these modules from the repository root (pyproject's pytest `pythonpath`).
See benchmarks/README.md.
"""
