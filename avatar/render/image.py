"""Image metrics and losses: PSNR, SSIM (differentiable) and an LPIPS loader that never substitutes.

Images are float [B,H,W,C] in [0, data_range] (channels last, the project's image layout).

SSIM follows Wang et al. 2004 as most papers compute it: an 11x11 Gaussian window with sigma 1.5,
C1 = (0.01 L)^2, C2 = (0.03 L)^2, population (not sample) statistics, and the mean of the SSIM map
over the window positions that fit inside the image ("valid"), per channel, then over channels.

LPIPS (Zhang et al. 2018) needs ImageNet backbone weights that cannot be downloaded at run time.
`load_lpips` returns the `lpips` package's AlexNet variant only when that package is installed and
torchvision's AlexNet weights are already in the torch hub cache; otherwise None with one warning.
Callers then leave the LPIPS loss at weight 0 and the LPIPS column empty: nothing else is used in
its place.
"""

import logging
from functools import lru_cache
from pathlib import Path

import torch
import torch.nn.functional as F

log = logging.getLogger(__name__)

SSIM_WINDOW = 11
SSIM_SIGMA = 1.5
# torchvision's ImageNet AlexNet weights, as the `lpips` package loads them through torch hub.
ALEXNET_WEIGHTS = "alexnet-owt-7be5be79.pth"


def _check_pair(a: torch.Tensor, b: torch.Tensor, name: str) -> None:
    if a.shape != b.shape or a.dim() != 4:
        raise ValueError(f"{name}: images must both be [B,H,W,C], got {tuple(a.shape)} and {tuple(b.shape)}")


def psnr(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor | None = None,
         data_range: float = 1.0) -> torch.Tensor:
    """Peak signal-to-noise ratio in dB per image: pred, target [B,H,W,C] -> [B].

    mask [B,H,W] (bool or 0/1) restricts the mean squared error to its pixels. Identical images give inf.
    """
    _check_pair(pred, target, "psnr")
    err = (pred - target).pow(2).mean(-1)  # [B,H,W]
    if mask is None:
        mse = err.flatten(1).mean(1)
    else:
        if mask.shape != err.shape:
            raise ValueError(f"psnr: mask {tuple(mask.shape)} must be [B,H,W] = {tuple(err.shape)}")
        m = mask.to(err.dtype)
        mse = (err * m).flatten(1).sum(1) / m.flatten(1).sum(1).clamp_min(1.0)
    return 10.0 * torch.log10(data_range**2 / mse)


@lru_cache(maxsize=8)
def _gaussian_1d(size: int, sigma: float, dtype: torch.dtype, device: str) -> torch.Tensor:
    x = torch.arange(size, dtype=torch.float64) - (size - 1) / 2
    g = torch.exp(-(x**2) / (2 * sigma**2))
    return (g / g.sum()).to(dtype=dtype, device=device)  # [size]


def _blur(x: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
    """Separable Gaussian filter, valid positions only: x [...,H,W] -> [...,H-k+1,W-k+1].

    Every leading index is one channel of a depthwise (grouped) convolution: on the CPU several
    times faster, forward and backward, than conv2d over a batch of single-channel images.
    """
    *lead, H, W = x.shape
    k, m = g.numel(), x[..., 0, 0].numel()
    y = x.reshape(1, m, H, W)
    y = F.conv2d(y, g.view(1, 1, 1, k).expand(m, 1, 1, k), groups=m)
    y = F.conv2d(y, g.view(1, 1, k, 1).expand(m, 1, k, 1), groups=m)
    return y.reshape(*lead, H - k + 1, W - k + 1)


def ssim_map(pred: torch.Tensor, target: torch.Tensor, data_range: float = 1.0,
             window: int = SSIM_WINDOW, sigma: float = SSIM_SIGMA) -> torch.Tensor:
    """Per-position SSIM [B,H-w+1,W-w+1,C] of pred, target [B,H,W,C]; differentiable."""
    _check_pair(pred, target, "ssim")
    B, H, W, C = pred.shape
    if H < window or W < window:
        raise ValueError(f"ssim: images {H}x{W} are smaller than the {window}x{window} window")
    g = _gaussian_1d(window, float(sigma), pred.dtype, str(pred.device))
    x = pred.permute(0, 3, 1, 2)  # [B,C,H,W]
    y = target.permute(0, 3, 1, 2).to(pred.dtype)
    mx, my, xx, yy, xy = _blur(torch.stack([x, y, x * x, y * y, x * y]), g).unbind(0)  # one pass for all five
    sxx, syy, sxy = xx - mx * mx, yy - my * my, xy - mx * my
    c1, c2 = (0.01 * data_range) ** 2, (0.03 * data_range) ** 2
    s = ((2 * mx * my + c1) * (2 * sxy + c2)) / ((mx * mx + my * my + c1) * (sxx + syy + c2))
    return s.permute(0, 2, 3, 1)


def ssim(pred: torch.Tensor, target: torch.Tensor, data_range: float = 1.0) -> torch.Tensor:
    """Mean SSIM per image: [B,H,W,C] pair -> [B] (1 for identical images)."""
    return ssim_map(pred, target, data_range).flatten(1).mean(1)


def dssim_loss(pred: torch.Tensor, target: torch.Tensor, data_range: float = 1.0) -> torch.Tensor:
    """Structural dissimilarity 1 - SSIM, averaged over the batch (scalar; 0 for identical images)."""
    return 1.0 - ssim(pred, target, data_range).mean()


def _hub_checkpoints() -> Path:
    return Path(torch.hub.get_dir()) / "checkpoints"


_warned: set[str] = set()


def _warn_once(msg: str) -> None:
    if msg not in _warned:
        _warned.add(msg)
        log.warning(msg)


def lpips_unavailable_reason() -> str | None:
    """Why LPIPS cannot be computed here (None when it can)."""
    try:
        import lpips  # noqa: F401
    except ImportError:
        return "the optional `lpips` package is not installed (pip install 'jacobian-avatar[lpips]')"
    weights = _hub_checkpoints() / ALEXNET_WEIGHTS
    if not weights.is_file():
        return f"AlexNet backbone weights {weights} are not in the torch hub cache (no downloads at run time)"
    return None


def load_lpips(device: torch.device | str = "cpu"):
    """The LPIPS AlexNet metric (a module: images [B,3,H,W] in [-1,1] -> [B,1,1,1]), or None.

    None comes with one warning saying why (package missing or backbone weights not cached).
    Never downloads anything and never substitutes another network.
    """
    reason = lpips_unavailable_reason()
    if reason is not None:
        _warn_once(f"LPIPS unavailable: {reason}; its loss weight is 0 and its metric is left empty")
        return None
    import lpips

    model = lpips.LPIPS(net="alex", pretrained=True, verbose=False).to(device).eval()
    for p in model.parameters():
        p.requires_grad_(False)
    return model


def lpips_loss(model, pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean LPIPS of [B,H,W,3] images in [0,1] with a model from `load_lpips` (scalar)."""
    _check_pair(pred, target, "lpips")
    to = lambda x: x.permute(0, 3, 1, 2) * 2.0 - 1.0  # noqa: E731
    return model(to(pred), to(target)).mean()
