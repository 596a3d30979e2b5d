"""Training checkpoints: atomic saves, safe loads (weights_only), resume."""

import logging
from pathlib import Path

import torch

from avatar.io.atomic import atomic_path

log = logging.getLogger(__name__)


def save_checkpoint(path: str | Path, state: dict) -> None:
    """Atomically write `state` (tensors, numbers, strings, nested dicts/lists; no objects)."""
    with atomic_path(path) as tmp:
        torch.save(state, tmp)


def load_checkpoint(path: str | Path, fingerprint: str | None = None) -> dict | None:
    """The saved state, or None when there is no checkpoint or it belongs to another configuration.

    Loaded with weights_only=True: a checkpoint is never unpickled as code.
    """
    path = Path(path)
    if not path.exists():
        return None
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # a truncated or foreign file: start over rather than crash
        log.warning("ignoring unreadable checkpoint %s (%s); starting from scratch", path, err)
        return None
    if fingerprint is not None and state.get("fingerprint") != fingerprint:
        log.warning("checkpoint %s was made with another configuration; starting from scratch", path)
        return None
    log.info("resuming from %s at iteration %d", path, state.get("iteration", 0))
    return state
