"""Atomic artifact writes: build beside the target, then rename into place.

A killed job leaves only a hidden `.tmp-*` sibling, never an artifact that looks complete; the
next successful write of the same target removes such leftovers (`.tmp-*` and `.old-*` of that
target only).
"""

import contextlib
import os
import re
import shutil
import uuid
from pathlib import Path


def _remove_stale(target: Path) -> None:
    """Remove the `.tmp-<8 hex>-<name>` / `.old-<8 hex>-<name>` siblings of `target` that killed
    writers left behind."""
    own = re.compile(r"\.(tmp|old)-[0-9a-f]{8}-" + re.escape(target.name) + r"\Z")
    for p in target.parent.iterdir():
        if own.match(p.name):
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p, ignore_errors=True)
            else:
                p.unlink(missing_ok=True)


@contextlib.contextmanager
def atomic_path(target: str | os.PathLike):
    """Yield a temporary sibling path; on success move it onto `target` (file or directory)."""
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.parent / f".tmp-{uuid.uuid4().hex[:8]}-{target.name}"
    try:
        yield tmp
        if target.is_dir() and not target.is_symlink():
            old = target.parent / f".old-{uuid.uuid4().hex[:8]}-{target.name}"
            os.replace(target, old)
            try:
                os.replace(tmp, target)
            except BaseException:
                os.replace(old, target)  # put the previous artifact back
                raise
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, target)
        _remove_stale(target)
    finally:
        if tmp.is_dir():
            shutil.rmtree(tmp, ignore_errors=True)
        elif tmp.exists():
            tmp.unlink()
