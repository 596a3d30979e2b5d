"""The one place that chooses the torch device."""

import os

import torch


def get_device(prefer: str | None = None) -> torch.device:
    """CUDA when available, else CPU. `prefer` or $AVATAR_DEVICE overrides ("cpu", "cuda", "cuda:1")."""
    name = prefer or os.environ.get("AVATAR_DEVICE")
    if name:
        return torch.device(name)
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")
