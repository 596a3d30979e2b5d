"""Image metrics: PSNR and SSIM against known answers and a slow reference; the LPIPS loader."""

import logging

import numpy as np
import pytest
import torch

from avatar.render import image
from avatar.render.image import dssim_loss, load_lpips, psnr, ssim, ssim_map


def slow_ssim(x: np.ndarray, y: np.ndarray, window: int = 11, sigma: float = 1.5, L: float = 1.0) -> float:
    """SSIM of two [H,W] images: a Python loop over every window position (the obvious definition)."""
    r = np.arange(window) - (window - 1) / 2
    g = np.exp(-(r**2) / (2 * sigma**2))
    w = np.outer(g, g) / np.outer(g, g).sum()
    c1, c2 = (0.01 * L) ** 2, (0.03 * L) ** 2
    vals = []
    for i in range(x.shape[0] - window + 1):
        for j in range(x.shape[1] - window + 1):
            a, b = x[i : i + window, j : j + window], y[i : i + window, j : j + window]
            ma, mb = (w * a).sum(), (w * b).sum()
            va, vb = (w * (a - ma) ** 2).sum(), (w * (b - mb) ** 2).sum()
            cov = (w * (a - ma) * (b - mb)).sum()
            vals.append((2 * ma * mb + c1) * (2 * cov + c2) / ((ma**2 + mb**2 + c1) * (va + vb + c2)))
    return float(np.mean(vals))


def test_psnr_known_answer_and_mask():
    a = torch.zeros(2, 4, 4, 3)
    b = a + 0.1  # mse 0.01 -> 20 dB
    assert torch.allclose(psnr(b, a), torch.full((2,), 20.0), atol=1e-4)
    b2 = b.clone()
    b2[:, :2] = 0.0  # half the pixels exact; the mask keeps only the others
    mask = torch.zeros(2, 4, 4, dtype=torch.bool)
    mask[:, 2:] = True
    assert torch.allclose(psnr(b2, a, mask), torch.full((2,), 20.0), atol=1e-4)
    assert torch.allclose(psnr(b2, a), torch.full((2,), 23.0103), atol=1e-3)  # mse 0.005


def test_ssim_identical_and_constant_images():
    x = torch.rand(1, 16, 16, 3, generator=torch.Generator().manual_seed(0))
    assert torch.allclose(ssim(x, x), torch.ones(1), atol=1e-5)
    assert dssim_loss(x, x).abs() < 1e-5
    a, b = torch.full((1, 12, 12, 1), 0.5), torch.full((1, 12, 12, 1), 0.25)
    c1 = 1e-4  # (0.01 * 1)^2; variances are 0, so only the luminance term remains
    expect = (2 * 0.5 * 0.25 + c1) / (0.5**2 + 0.25**2 + c1)
    assert ssim(a, b).item() == pytest.approx(expect, rel=1e-5)


def test_ssim_matches_slow_reference():
    rng = np.random.default_rng(1)
    x = rng.random((2, 17, 19, 2))
    y = np.clip(x + 0.2 * rng.standard_normal(x.shape), 0, 1)
    got = ssim_map(torch.from_numpy(x), torch.from_numpy(y))
    assert got.shape == (2, 7, 9, 2)
    fast = ssim(torch.from_numpy(x), torch.from_numpy(y)).numpy()
    for b in range(2):
        ref = np.mean([slow_ssim(x[b, ..., c], y[b, ..., c]) for c in range(2)])
        assert fast[b] == pytest.approx(ref, abs=1e-10)


def test_ssim_gradient_matches_finite_differences():
    g = torch.Generator().manual_seed(2)
    x = torch.rand(1, 12, 12, 1, generator=g, dtype=torch.float64, requires_grad=True)
    y = torch.rand(1, 12, 12, 1, generator=g, dtype=torch.float64)
    assert torch.autograd.gradcheck(lambda a: dssim_loss(a, y), (x,))


def test_ssim_rejects_small_or_mismatched_images():
    with pytest.raises(ValueError, match="smaller than"):
        ssim(torch.zeros(1, 8, 8, 3), torch.zeros(1, 8, 8, 3))
    with pytest.raises(ValueError, match="\\[B,H,W,C\\]"):
        ssim(torch.zeros(1, 16, 16, 3), torch.zeros(1, 16, 16, 1))


def test_lpips_without_weights_is_none_with_one_warning(monkeypatch, tmp_path, caplog):
    monkeypatch.setattr(torch.hub, "get_dir", lambda: str(tmp_path / "hub"))
    monkeypatch.setattr(image, "_warned", set())
    with caplog.at_level(logging.WARNING, logger="avatar.render.image"):
        assert load_lpips() is None
        assert load_lpips() is None
    warnings = [r for r in caplog.records if "LPIPS unavailable" in r.getMessage()]
    assert len(warnings) == 1
    assert image.lpips_unavailable_reason() is not None
