"""Image and mesh losses shared by the training stages."""

import torch


def mask_loss(rendered: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean L1 between rendered coverage [B,H,W] in [0,1] and target masks [B,H,W] in [0,1]."""
    if rendered.shape != target.shape:
        raise ValueError(f"mask_loss: rendered {tuple(rendered.shape)} vs target {tuple(target.shape)}")
    return (rendered - target).abs().mean()


def normal_loss(rendered: torch.Tensor, target: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Mean (1 - cos) between unit normal maps [B,H,W,3] over `valid` pixels [B,H,W] (bool)."""
    if rendered.shape != target.shape or valid.shape != rendered.shape[:-1]:
        raise ValueError(
            f"normal_loss: rendered {tuple(rendered.shape)}, target {tuple(target.shape)}, valid {tuple(valid.shape)}"
        )
    cos = (rendered * target).sum(-1)  # [B,H,W]
    n = valid.sum()
    if n == 0:
        return rendered.sum() * 0.0
    return ((1.0 - cos) * valid).sum() / n


def laplacian_loss(laplacian: torch.Tensor, displacement: torch.Tensor) -> torch.Tensor:
    """Mean squared norm of L @ d: sparse L [N,N], displacement [N,3] (e.g. verts minus rest verts)."""
    if displacement.shape != (laplacian.shape[0], 3):
        raise ValueError(f"laplacian_loss: displacement {tuple(displacement.shape)} vs L {tuple(laplacian.shape)}")
    return (laplacian @ displacement).pow(2).sum(-1).mean()
