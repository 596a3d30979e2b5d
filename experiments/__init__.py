"""Studies of the pipeline's results, run by hand from the repository root: `python -m experiments.<name>`.

Not part of the installed `avatar` package (pyproject's package discovery takes `avatar*` only); the
test suite imports these modules from the repository root (pyproject's pytest `pythonpath`).
See experiments/README.md.
"""
