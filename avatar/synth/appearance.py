"""Appearance of the synthetic subject: procedural body texture, Lambertian shading, textured background.

The body texture is a solid texture evaluated per pixel at the interpolated canonical position, so it is
glued to the surface and identical in every frame. Shirt: stripes crossed by a 3D checker; trousers: a
3D checker with diagonal bands; skin: a skin tone with faint bands. `scale_m` is the checker's period:
one checker cell is scale_m / 2 and a shirt stripe scale_m / 3. At the default 0.04 m and 256x256
(about 134 px per metre at the body) that is 2.7 px and 1.8 px: high contrast, but close to the
pixel size, so the texture partly aliases and sub-pixel motion changes it (warping a frame onto the
next by the true flow leaves a visible error; experiments/labels_quality.py). The background is a seeded multi-octave colour
noise with stripes and discs: colourful, but with other statistics than the body.
"""

import numpy as np
import torch

from avatar.render.mesh import shade_lambert


def _palette(rng: np.random.Generator) -> dict[str, torch.Tensor]:
    """Seeded colours (RGB in [0,1]) per region; each region gets two strongly different colours."""

    def jitter(rgb, amount=0.08):
        return np.clip(np.asarray(rgb) + rng.uniform(-amount, amount, 3), 0.0, 1.0)

    pal = {
        "shirt_a": jitter([0.85, 0.12, 0.10]),  # red
        "shirt_b": jitter([0.95, 0.90, 0.80]),  # off white
        "shirt_c": jitter([0.10, 0.20, 0.55]),  # navy (checker)
        "trousers_a": jitter([0.08, 0.35, 0.15]),  # green
        "trousers_b": jitter([0.95, 0.80, 0.20]),  # yellow
        "skin_a": jitter([0.86, 0.64, 0.52], 0.04),
        "skin_b": jitter([0.70, 0.48, 0.38], 0.04),
    }
    return {k: torch.tensor(v, dtype=torch.float32) for k, v in pal.items()}


def _square(x: torch.Tensor) -> torch.Tensor:
    """Square wave in {0, 1} of period 1."""
    return ((x - torch.floor(x)) < 0.5).to(x.dtype)


class BodyTexture:
    """Seeded procedural body texture: `albedo(canonical_xyz [...,3], region [...,3]) -> [...,3]` in [0,1]."""

    def __init__(self, seed: int, scale_m: float = 0.08):
        rng = np.random.default_rng([int(seed), 0x746578])  # "tex"
        self.colors = _palette(rng)
        self.scale = float(scale_m)
        self.offset = torch.tensor(rng.uniform(0.0, 1.0, 3), dtype=torch.float32)  # pattern phase
        d = rng.normal(size=3)
        self.band_dir = torch.tensor(d / np.linalg.norm(d), dtype=torch.float32)

    def albedo(self, xyz: torch.Tensor, region: torch.Tensor) -> torch.Tensor:
        """xyz [...,3] canonical positions (metres), region [...,3] soft (shirt, trousers, skin) -> [...,3]."""
        if xyz.shape[-1] != 3 or region.shape != xyz.shape:
            raise ValueError(f"albedo: xyz and region must both be [...,3], got {tuple(xyz.shape)}, {tuple(region.shape)}")
        c = {k: v.to(xyz) for k, v in self.colors.items()}
        q = xyz / self.scale + self.offset.to(xyz)  # [...,3] in texture cells
        checker = (_square(q[..., 0]) + _square(q[..., 1]) + _square(q[..., 2])) % 2  # [...] 3D checker
        stripes = _square(1.5 * q[..., 1])  # horizontal stripes, 2/3 cell period
        bands = _square(0.7 * (q @ self.band_dir.to(xyz)))  # oblique bands
        shirt = torch.where((stripes > 0)[..., None], c["shirt_a"], c["shirt_b"])
        shirt = torch.where((checker * (1 - bands) > 0)[..., None], c["shirt_c"], shirt)
        trousers = torch.where(((checker + bands) % 2 > 0)[..., None], c["trousers_a"], c["trousers_b"])
        soft = 0.5 + 0.5 * torch.sin(2.0 * np.pi * 0.5 * (q @ self.band_dir.to(xyz)))  # faint skin bands
        skin = c["skin_a"] + (c["skin_b"] - c["skin_a"]) * soft[..., None]
        pick = region.argmax(-1, keepdim=True)  # [...,1] hard region boundaries
        return torch.where(pick == 0, shirt, torch.where(pick == 1, trousers, skin))


def shade(albedo: torch.Tensor, normals_cam: torch.Tensor, light_dir_cam, ambient: float) -> torch.Tensor:
    """Lambertian shading of albedo [B,H,W,3] with camera-frame normals [B,H,W,3] -> [B,H,W,3]."""
    return shade_lambert(albedo, normals_cam, light_dir_cam, ambient=ambient)


def _value_noise(rng: np.random.Generator, H: int, W: int, cells: int) -> np.ndarray:
    """Smooth noise [H,W] in [0,1]: a random (cells x cells) grid upsampled bicubically."""
    import cv2

    g = rng.uniform(0.0, 1.0, (cells + 3, cells + 3)).astype(np.float32)
    big = cv2.resize(g, (W + 2 * W // cells + 1, H + 2 * H // cells + 1), interpolation=cv2.INTER_CUBIC)
    oy, ox = H // cells, W // cells
    return np.clip(big[oy : oy + H, ox : ox + W], 0.0, 1.0)


def background(H: int, W: int, seed: int) -> np.ndarray:
    """Seeded static background image, uint8 [H,W,3].

    Three octaves of colour value noise through a random palette, overlaid with soft stripes and discs.
    """
    if H < 1 or W < 1:
        raise ValueError(f"background: size must be positive, got H={H}, W={W}")
    rng = np.random.default_rng([int(seed), 0x626B67])  # "bkg"
    n = sum(a * _value_noise(rng, H, W, c) for a, c in ((0.55, 4), (0.3, 9), (0.15, 23)))  # [H,W]
    pal = rng.uniform(0.05, 0.95, (4, 3))  # colours along the noise value
    t = np.clip(n, 0.0, 1.0) * 3.0
    i = np.minimum(t.astype(np.int64), 2)
    f = (t - i)[..., None]
    img = pal[i] * (1.0 - f) + pal[i + 1] * f  # [H,W,3]
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float64) / max(H, W)
    ang = rng.uniform(0.0, np.pi)
    period = rng.uniform(0.05, 0.12)
    stripes = 0.5 + 0.5 * np.sin(2.0 * np.pi * (np.cos(ang) * xx + np.sin(ang) * yy) / period)
    img = img * (0.75 + 0.25 * stripes[..., None])
    for _ in range(6):  # a few coloured discs (6 array ops, not a pixel loop)
        cy, cx, r = rng.uniform(0, H / max(H, W)), rng.uniform(0, W / max(H, W)), rng.uniform(0.03, 0.12)
        disc = ((yy - cy) ** 2 + (xx - cx) ** 2) < r * r
        img[disc] = 0.5 * img[disc] + 0.5 * rng.uniform(0.0, 1.0, 3)
    return np.clip(np.round(img * 255.0), 0, 255).astype(np.uint8)


def to_uint8(img: torch.Tensor) -> np.ndarray:
    """Float image [...,3] in [0,1] -> uint8 numpy."""
    return (img.clamp(0.0, 1.0) * 255.0).round().to(torch.uint8).cpu().numpy()
