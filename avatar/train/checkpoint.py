"""Training checkpoints that know their inputs: atomic saves, safe loads (weights_only), resume.

Every training stage uses one mechanism:

    fp = fingerprint({"frames": frames_path, "labels": labels_path, ...}, settings)
    ckpt = Checkpoint(path, fp, stage="fit_canonical")
    state = ckpt.load()          # None: start fresh (no file, unreadable, or made from other inputs)
    ...
    ckpt.save({"iteration": it + 1, "model": model.state_dict(), ...})
    ...
    ckpt.clear()                 # the artifacts are written: nothing left to resume

The fingerprint holds a content hash of every input (a `.pt` file's tensors and values; another
file's bytes; a directory's files, such as a zarr store, by relative path and bytes) and the stage's
settings. A checkpoint whose fingerprint differs is not resumed: one warning says which inputs or
settings changed. An upstream rerun that writes the same weights keeps the checkpoint.
"""

import hashlib
import json
import logging
import os
from pathlib import Path

from avatar.io.pt import PtError, pt_digest, read_pt, write_pt

log = logging.getLogger(__name__)

# Files inside input directories that carry no content (Snakemake's marker, our own temporaries).
_IGNORED_PREFIXES = (".snakemake_timestamp", ".tmp-", ".old-")
_CHUNK = 1 << 20


def _hash_file(path: Path, h) -> None:
    with open(path, "rb") as f:
        while block := f.read(_CHUNK):
            h.update(block)


def content_hash(path: str | os.PathLike) -> str:
    """sha256 of a `.pt` file's content (avatar.io.pt.pt_digest: tensors, not archive bytes), of another
    file's bytes, or of a directory's files (sorted relative paths and their bytes). A `.pt` file that
    weights_only cannot read is hashed by its bytes."""
    path = Path(path)
    h = hashlib.sha256()
    if path.is_file() and path.suffix in (".pt", ".pth"):
        try:
            h.update(b"pt\0" + pt_digest(read_pt(path)))
        except (PtError, TypeError):
            _hash_file(path, h)
    elif path.is_file():
        _hash_file(path, h)
    elif path.is_dir():
        files = sorted(
            p for p in path.rglob("*")
            if p.is_file() and not any(part.startswith(_IGNORED_PREFIXES) for part in p.relative_to(path).parts)
        )
        for p in files:  # relative path (no NUL in it) and the file's own digest: unambiguous
            inner = hashlib.sha256()
            _hash_file(p, inner)
            h.update(p.relative_to(path).as_posix().encode() + b"\0" + inner.digest())
    else:
        raise FileNotFoundError(f"checkpoint fingerprint: input {path} does not exist")
    return h.hexdigest()


def _plain(value):
    """Settings as JSON-comparable data (tuples -> lists, paths -> strings)."""
    return json.loads(json.dumps(value, sort_keys=True, default=str))


def fingerprint(inputs: dict[str, str | os.PathLike], settings: dict) -> dict:
    """{"inputs": {name: sha256}, "settings": settings} for the inputs a stage reads and its settings."""
    return {"inputs": {name: content_hash(p) for name, p in sorted(inputs.items())}, "settings": _plain(settings)}


def fingerprint_difference(old: dict | None, new: dict) -> list[str]:
    """Human-readable reasons why `old` does not match `new` (empty when they match)."""
    if not isinstance(old, dict) or "inputs" not in old or "settings" not in old:
        return ["the checkpoint has no input fingerprint (an older format)"]
    reasons = []
    for name in sorted(set(old["inputs"]) | set(new["inputs"])):
        a, b = old["inputs"].get(name), new["inputs"].get(name)
        if a != b:
            reasons.append(f"input {name!r} " + ("changed" if a and b else "was added" if b else "was removed"))
    os_, ns = old["settings"], new["settings"]
    if os_ != ns:
        if isinstance(os_, dict) and isinstance(ns, dict):
            keys = sorted(k for k in set(os_) | set(ns) if os_.get(k) != ns.get(k))
            reasons.append(f"settings changed: {keys}")
        else:
            reasons.append("settings changed")
    return reasons


class Checkpoint:
    """A resumable training state at `path`, valid only for the inputs and settings in `fp`."""

    def __init__(self, path: str | os.PathLike, fp: dict, stage: str):
        self.path = Path(path)
        self.fingerprint = fp
        self.stage = stage

    def load(self) -> dict | None:
        """The saved state, or None (start fresh) when there is none, it is unreadable, or its
        fingerprint differs; the last two log one warning saying why. Never unpickles code."""
        if not self.path.exists():
            return None
        try:
            state = read_pt(self.path)
        except (PtError, OSError) as err:  # a truncated or foreign file: start over rather than crash
            log.warning("%s: ignoring unreadable checkpoint %s (%s); starting fresh", self.stage, self.path,
                        getattr(err, "reason", err))
            return None
        reasons = fingerprint_difference(state.get("fingerprint") if isinstance(state, dict) else None,
                                         self.fingerprint)
        if reasons:
            log.warning("%s: not resuming %s: %s; starting fresh", self.stage, self.path, "; ".join(reasons))
            return None
        log.info("%s: resuming from %s at iteration %d", self.stage, self.path, state.get("iteration", 0))
        return state

    def save(self, state: dict) -> None:
        """Atomically write `state` (tensors, numbers, strings, nested dicts/lists) with the fingerprint."""
        write_pt(self.path, {**state, "fingerprint": self.fingerprint})

    def clear(self) -> None:
        """Remove the checkpoint (the stage's artifacts are written)."""
        self.path.unlink(missing_ok=True)
