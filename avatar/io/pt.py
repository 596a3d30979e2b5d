"""torch `.pt` files: byte-stable atomic writes, safe reads (weights_only), and a digest of their content.

`torch.save` to a path names the zip archive's records after that path (`<stem>/data.pkl`), so the
temporary file of an atomic write would leave its random name inside and no two saves be byte-identical.
Saved through an open file, the records are always `archive/...`: equal objects give equal bytes,
whatever the target's name.

`pt_digest` hashes what a file holds, not how the archive lays it out: nested dicts (keys sorted),
lists and tuples, plain values, and tensors by dtype, shape and bytes.
"""

import hashlib
import os
import re

import torch

from avatar.io.atomic import atomic_path
from avatar.io.store import StoreError

_ANSI = re.compile(r"\x1b\[[0-9;?]*[ -/]*[@-~]")  # terminal colour and style codes
_REASON_CHARS = 300


class PtError(StoreError):
    """A `.pt` file cannot be read with torch.load(weights_only=True)."""

    def __init__(self, path, reason: str):
        super().__init__(f"{path}: cannot load with torch.load(weights_only=True) ({reason})")
        self.path, self.reason = path, reason


def error_reason(err: BaseException) -> str:
    """torch.load's error as one short plain sentence: no ANSI codes, and of a weights_only refusal only
    the refusal (not torch's advice to load with weights_only=False)."""
    text = _ANSI.sub("", str(err))
    refusal = re.search(r"WeightsUnpickler error:\s*([^\n]*)", text)
    if refusal:
        text = "refused by weights_only: " + refusal.group(1)
    text = " ".join(text.split())
    sentence = re.match(r"(.*?\.)(\s|$)", text)
    if sentence:
        text = sentence.group(1)
    if isinstance(err, (KeyError, EOFError)) or not text:  # what junk bytes and empty files give
        text = f"not a torch file ({type(err).__name__}{': ' + text if text else ''})"
    return text if len(text) <= _REASON_CHARS else text[: _REASON_CHARS - 1] + "…"


def write_pt(path: str | os.PathLike, obj) -> None:
    """torch.save `obj` atomically to `path`; equal objects give byte-identical files."""
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        torch.save(obj, f)


def read_pt(path: str | os.PathLike, map_location="cpu"):
    """torch.load(weights_only=True): never unpickles code. PtError names the file and says why it is
    unreadable; a missing file stays FileNotFoundError."""
    try:
        return torch.load(path, map_location=map_location, weights_only=True)
    except OSError:
        raise
    except Exception as err:  # a truncated zip, junk bytes, a pickled object: all mean "not readable"
        raise PtError(path, error_reason(err)) from err


def pt_digest(obj) -> bytes:
    """sha256 of a loaded `.pt` object's content: dict items by sorted key digest, sequences in order,
    plain values by type and repr, tensors by dtype, shape and bytes. TypeError for anything else."""
    h = hashlib.sha256()
    if torch.is_tensor(obj):
        t = obj.detach().cpu().contiguous()
        h.update(f"tensor:{t.dtype}:{list(t.shape)}:".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
    elif isinstance(obj, dict):
        h.update(b"dict:")
        for item in sorted(pt_digest(k) + pt_digest(v) for k, v in obj.items()):
            h.update(item)
    elif isinstance(obj, (list, tuple)):
        h.update(f"{type(obj).__name__}:{len(obj)}:".encode())  # torch.Size is a tuple
        for v in obj:
            h.update(pt_digest(v))
    elif obj is None or isinstance(obj, (bool, int, float, complex, str, bytes, torch.dtype, torch.device)):
        h.update(f"{type(obj).__name__}:{obj!r}".encode())
    else:
        raise TypeError(f"pt_digest: cannot digest a {type(obj).__name__}")
    return h.digest()
