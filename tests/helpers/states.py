"""A model-like state for the .pt file and checkpoint tests."""

import torch


def model_state():
    """A model-like state: nested dicts with int and str keys, tensors of several dtypes, plain values."""
    g = torch.Generator().manual_seed(0)
    return {"format": "test", "meta": {"stage": "fine", "lr": 0.01, "seed": (0, 1)},
            "state_dict": {"w": torch.randn(4, 3, generator=g), "n": torch.arange(5), "mask": torch.ones(2, dtype=torch.bool)},
            "opt": {"state": {0: {"step": torch.tensor(3.0)}}, "param_groups": [{"lr": 0.01, "params": [0]}]}}
