"""A weak normal prior from the silhouette alone ("inflation"): a prior, not a measurement.

Each body part is treated as a tube whose cross-section is a circle of the local radius R:
- d: distance to the mask boundary (the exact Euclidean distance transform, minus half a pixel);
- R: local radius, the ridge height of d reached from each pixel. Because d is 1-Lipschitz,
  the max of d within a disk of radius k is d + k until the disk reaches the ridge; R is that max
  at the first k (1, 2, 4, ...) where it falls short of d + k (a few dilations, vectorised);
- height h = sqrt(2 R d - d^2) (a circle of radius R at distance d from its rim), Gaussian smoothed;
- normal n ~ (-dh/dx, -dh/dy, -1), unit, in our OpenCV camera frame (x right, y down, z forward):
  the surface faces the camera (z < 0) and tilts outward at the silhouette (horizontal at the rim).
Background normals are 0.

It knows nothing about the interior (faces, folds, a bent arm in front of the body), so use it
with a low loss weight: DEFAULT_WEIGHT relative to a measured (Sapiens) normal map.
"""

from dataclasses import asdict, dataclass

import cv2
import numpy as np
from scipy import ndimage
from tqdm import tqdm

DEFAULT_WEIGHT = 0.1  # recommended normal-loss weight relative to a measured normal map


@dataclass
class InflationParams:
    smooth_sigma: float = 1.5  # Gaussian sigma (px) on the height field
    max_radius_px: int = 512  # largest disk tried for the local radius


def _disk(r: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))


def local_radius(d: np.ndarray, max_radius_px: int = 512) -> np.ndarray:
    """Local tube radius R [H,W] from the boundary distance d [H,W] (float32, 0 outside)."""
    R = np.zeros_like(d)
    done = d <= 0
    k = 1
    while not done.all() and k <= max_radius_px:
        m = cv2.dilate(d, _disk(k))
        stop = ~done & (m < d + 0.75 * k - 0.5)  # short of d + k: the disk reached the ridge
        R[stop] = m[stop]
        done |= stop
        k *= 2
    R[~done] = cv2.dilate(d, _disk(k // 2))[~done]
    return np.maximum(R, d)


def inflate_height(mask: np.ndarray, params: InflationParams | None = None) -> np.ndarray:
    """bool/uint8 mask [H,W] -> float32 height field h [H,W] in pixels (0 outside)."""
    params = params or InflationParams()
    m = (np.asarray(mask) > 0).astype(np.uint8)
    if not m.any():
        return np.zeros(m.shape, np.float32)
    # scipy, not cv2.distanceTransform(DIST_MASK_PRECISE): OpenCV's vectorised path returns one of two
    # results (1e-6 apart) from call to call on the same mask, which made runs irreproducible.
    d = ndimage.distance_transform_edt(m)
    d = np.where(m > 0, np.maximum(d - 0.5, 0.25), 0).astype(np.float32)
    R = local_radius(d, params.max_radius_px)
    h = np.sqrt(np.maximum(2.0 * R * d - d * d, 0.0)).astype(np.float32)
    if params.smooth_sigma > 0:
        h = cv2.GaussianBlur(h, (0, 0), params.smooth_sigma)
    return h * (m > 0)


def inflation_normals(mask: np.ndarray, params: InflationParams | None = None) -> np.ndarray:
    """One mask [H,W] -> float32 unit normals [H,W,3] (OpenCV camera frame, z < 0), 0 outside."""
    m = np.asarray(mask) > (127 if np.asarray(mask).dtype == np.uint8 else 0)
    h = inflate_height(m, params)
    hy, hx = np.gradient(h)
    n = np.stack([-hx, -hy, -np.ones_like(h)], -1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    n[~m] = 0.0
    return n.astype(np.float32)


def classical_normals(masks: np.ndarray, params: InflationParams | None = None, progress: bool = True):
    """uint8 masks [T,H,W] (0-255) -> (float32 normals [T,H,W,3], provenance)."""
    params = params or InflationParams()
    masks = np.asarray(masks)
    if masks.ndim != 3:
        raise ValueError(f"silhouette inflation: masks must be [T,H,W], got {list(masks.shape)}")
    out = np.zeros(masks.shape + (3,), np.float32)
    for t in tqdm(range(len(masks)), desc="inflation normals", unit="frame", disable=not progress):
        out[t] = inflation_normals(masks[t], params)
    return out, provenance(params)


def provenance(params: InflationParams | None = None) -> dict:
    return {
        "method": "opencv:silhouette_inflation",
        "kind": "prior",
        "note": "a weak prior inflated from the silhouette, not a measurement",
        "params": asdict(params or InflationParams()),
        "recommended_weight": DEFAULT_WEIGHT,
    }
