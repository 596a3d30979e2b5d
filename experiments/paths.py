"""Paths as the experiments' JSON stores them: never a machine's absolute path.

A folder inside the repository is stored relative to it. A folder outside it is stored from its last
`results` component on (the pipeline's results/{dataset}/{subject}, relative to the folder the
pipeline ran in), and any other folder (a scratch subfolder) by its name alone.
"""

import json
import os
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def portable(path) -> str:
    """The stored form of `path` (module docstring), as a POSIX string."""
    given = Path(os.path.abspath(path))  # as named (symlinks kept), then as resolved
    for p in (given, Path(path).resolve()):
        if p.is_relative_to(ROOT):
            return p.relative_to(ROOT).as_posix()
    parts = given.parts
    if "results" in parts:
        return Path(*parts[len(parts) - 1 - parts[::-1].index("results"):]).as_posix()
    return given.name


def write_json(result: dict, path) -> None:
    """`result` as indented JSON at `path` (its folder made); nothing when `path` is None."""
    if path is not None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(json.dumps(result, indent=2))
