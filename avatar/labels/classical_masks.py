"""Classical person masks for a static camera: background model, robust colour difference,
morphology, largest components, GrabCut refinement. (The provenance keeps the historical method
name "opencv:median_background+grabcut".)

1. Background (background_model): per pixel, over up to `max_background_frames` evenly spaced
   frames in CIE Lab, the densest colour cluster among temporally stable samples, with the
   cluster's spread as the noise scale sigma (floored at `noise_floor`).
2. Score: z = sqrt((w_L dL / s_L)^2 + (da / s_a)^2 + (db / s_b)^2); luminance is down-weighted
   (w_L < 1) so shadows count less than chroma changes.
3. z > threshold, opening then closing, components of at least `keep_fraction` x the largest,
   holes smaller than `max_hole_fraction` x the mask filled.
4. GrabCut (mask mode) on the mask's bounding box: eroded core = sure foreground, the rest of the
   mask = probable foreground, a band around it = probable background (sure background where
   z < low_threshold), outside = sure background. Then components and holes again.

Limitations:
- The camera must be static. `static_camera_check` flags a moving camera (most pixels far from
  the median in most frames, or a global shift between consecutive frames by phase correlation);
  the result is then logged as a warning and recorded in the provenance, and the masks are unusable.
- A person who stands still on the same pixels (stable there) in more sampled frames than the
  background shows through is taken for the background and those parts go missing; pass a clean
  `background` plate (uint8 [H,W,3]) in that case, or use a segmentation model.
- Foreground colours equal to the background's (within the noise) are lost unless GrabCut's
  colour model recovers them.
"""

import logging
from dataclasses import asdict, dataclass

import cv2
import numpy as np
from tqdm import tqdm

log = logging.getLogger(__name__)


@dataclass
class MaskParams:
    max_background_frames: int = 25  # frames used for the median (evenly spaced)
    threshold: float = 4.0  # robust z-score above which a pixel is foreground
    low_threshold: float = 1.5  # below: sure background in GrabCut's band
    luminance_weight: float = 0.5  # weight of dL relative to the chroma channels
    noise_floor: float = 2.0  # minimum per-pixel sigma (Lab, 0-255 units)
    cluster_radius: float = 10.0  # Lab distance (luminance weighted) of one background cluster
    min_reliability: float = 0.4  # enclosed holes whose background showed less often are filled
    open_px: int = 1  # opening radius (removes speckle)
    close_px: int = 3  # closing radius (bridges small gaps)
    keep_fraction: float = 0.1  # keep components >= this x the largest
    max_hole_fraction: float = 0.01  # fill enclosed holes smaller than this x the mask area
    grabcut_iters: int = 2  # 0 disables GrabCut
    band_px: int = 6  # width of the probable zone on each side of the boundary
    moving_fraction: float = 0.5  # static check: median foreground fraction above this -> moving
    moving_shift_px: float = 1.0  # static check: median inter-frame global shift above this -> moving


def _disk(r: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))


def to_lab(images: np.ndarray) -> np.ndarray:
    """uint8 RGB [...,W,3] -> float32 Lab of the same shape (OpenCV 8-bit scaling), one cv2 call."""
    a = np.ascontiguousarray(images)
    flat = a.reshape(-1, a.shape[-2], 3)  # [(...),W,3]: stacked frames are one tall image
    return cv2.cvtColor(flat, cv2.COLOR_RGB2Lab).reshape(a.shape).astype(np.float32)


def sample_indices(T: int, k: int) -> np.ndarray:
    """Up to k evenly spaced frame indices in [0, T)."""
    return np.unique(np.linspace(0, T - 1, min(T, max(1, k))).round().astype(int))


def allowed_frames(T: int, frames=None) -> np.ndarray:
    """The sorted frame indices [n] a label model may learn from: `frames` (e.g. the train split) or all T."""
    if frames is None:
        return np.arange(T)
    allowed = np.unique(np.asarray(frames, dtype=np.int64))
    if len(allowed) == 0 or allowed[0] < 0 or allowed[-1] >= T:
        raise ValueError(f"label models: the frames they learn from must be a non-empty subset of 0..{T - 1}, "
                         f"got {list(frames)[:10]}")
    return allowed


def sampled_pairs(T: int, frames, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Up to k evenly spaced pairs (t, next) of consecutive frames among allowed_frames(T, frames): ([n], [n]);
    one frame pairs with itself."""
    allowed = allowed_frames(T, frames)
    pick = sample_indices(max(1, len(allowed) - 1), k)
    return allowed[pick], allowed[np.minimum(pick + 1, len(allowed) - 1)]


def background_model(images: np.ndarray, params: MaskParams, background: np.ndarray | None = None,
                     exclude: np.ndarray | None = None, frames=None):
    """-> (background Lab [H,W,3], sigma [H,W,3], reliability [H,W], sampled frame indices).

    `frames`: the frames the model may read (default all; the train split keeps test images out of
    every frame's labels). Per pixel, over sampled frames t whose next frame t+1 among them is also read:
    - a sample is *stable* when the pixel keeps its colour from t to t+1 (within half of
      `cluster_radius`); a moving, textured person changes a pixel from frame to frame, the
      background does not;
    - among the stable samples, the densest colour cluster (the sample with the most others within
      `cluster_radius`, luminance weighted) is the background: its inliers' mean, and their spread
      as sigma (floored at `noise_floor`);
    - reliability = the cluster's share of the samples; 0 where the pixel was never stable
      (a person covering it in every sampled frame), and the plain densest cluster is used there.
    A median needs the background visible in over half of the frames; this needs it in a few.
    With a `background` plate (uint8 [H,W,3]) the plate is the background. `exclude` (bool [T,H,W], e.g.
    where a projected body may be) marks samples that never count as stable: a person who stands still
    there is not taken for the background."""
    idx, after = sampled_pairs(int(images.shape[0]), frames, params.max_background_frames)  # t, the next frame read
    paired = bool((idx != after).any())  # else one frame: every sample is stable
    lab = to_lab(np.stack([np.asarray(images[int(i)]) for i in idx]))  # [S,H,W,3]; images may be lazy
    nxt = to_lab(np.stack([np.asarray(images[int(i)]) for i in after]))
    S, H, W, _ = lab.shape
    if exclude is not None:
        ex = np.stack([np.asarray(exclude[int(i)]) | np.asarray(exclude[int(j)]) for i, j in zip(idx, after)]).reshape(S, H * W)
    wl = np.float32([params.luminance_weight, 1.0, 1.0])
    x, y = lab.reshape(S, H * W, 3), nxt.reshape(S, H * W, 3)
    r2 = params.cluster_radius**2
    bg = np.empty((H * W, 3), np.float32)
    sigma = np.empty((H * W, 3), np.float32)
    share = np.empty(H * W, np.float32)
    plate = None if background is None else to_lab(np.asarray(background)[None])[0].reshape(H * W, 3)
    step = max(1, (1 << 22) // (S * S))  # pixels per chunk: the [S,S,P] test stays ~4 M entries
    for a in range(0, H * W, step):
        c = x[:, a : a + step]  # [S,P,3]
        stable = (((c - y[:, a : a + step]) * wl) ** 2).sum(-1) < r2 / 4 if paired else np.ones(c.shape[:2], bool)
        if exclude is not None:
            stable &= ~ex[:, a : a + step]
        if plate is None:
            d = (((c[:, None] - c[None]) * wl) ** 2).sum(-1) < r2  # [S,S,P]
            dens = (d & stable[None]).sum(1)  # [S,P] stable neighbours of each sample
            any_stable = stable.any(0)  # [P]
            dens = np.where(stable | ~any_stable[None], dens + (~any_stable[None]) * d.sum(1), -1)
            best = dens.argmax(0)  # [P]
            inl = np.take_along_axis(d, best[None, None], 0)[0] & (stable | ~any_stable[None])  # [S,P]
        else:
            inl = (((c - plate[a : a + step]) * wl) ** 2).sum(-1) < r2
            any_stable = np.ones(c.shape[1], bool)
        w = inl.astype(np.float32)
        n = np.maximum(w.sum(0), 1.0)  # [P]
        mean = (c * w[..., None]).sum(0) / n[:, None]
        bg[a : a + step] = mean if plate is None else plate[a : a + step]
        sigma[a : a + step] = np.sqrt((((c - mean) ** 2) * w[..., None]).sum(0) / n[:, None])
        share[a : a + step] = np.where(any_stable, w.sum(0) / S, 0.0)
    sigma = np.maximum(sigma, params.noise_floor)
    return bg.reshape(H, W, 3), sigma.reshape(H, W, 3), share.reshape(H, W), idx


def foreground_score(image: np.ndarray, med: np.ndarray, sigma: np.ndarray, params: MaskParams) -> np.ndarray:
    """Robust colour-difference z-score of one uint8 RGB frame [H,W,3] -> float32 [H,W]."""
    d = (to_lab(image[None])[0] - med) / sigma
    d[..., 0] *= params.luminance_weight
    return np.sqrt((d * d).sum(-1))


def keep_components(mask: np.ndarray, params: MaskParams, unreliable: np.ndarray | None = None) -> np.ndarray:
    """bool [H,W]: components >= keep_fraction x the largest; enclosed holes filled when small
    (< max_hole_fraction x the mask) or mostly `unreliable` (bool [H,W]: no stable background seen)."""
    n, lab, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if n <= 1:
        return np.zeros(mask.shape, bool)
    area = stats[1:, cv2.CC_STAT_AREA]
    keep = np.zeros(n, bool)
    keep[1:] = area >= params.keep_fraction * area.max()
    out = keep[lab]
    # holes: components of the complement that do not touch the border
    n2, lab2, stats2, _ = cv2.connectedComponentsWithStats((~out).astype(np.uint8), connectivity=4)
    x, y, w, h = (stats2[:, k] for k in (cv2.CC_STAT_LEFT, cv2.CC_STAT_TOP, cv2.CC_STAT_WIDTH, cv2.CC_STAT_HEIGHT))
    H, W = mask.shape
    inner = (x > 0) & (y > 0) & (x + w < W) & (y + h < H)
    hole_area = stats2[:, cv2.CC_STAT_AREA]
    fill = hole_area < params.max_hole_fraction * max(1, out.sum())
    if unreliable is not None:
        bad = np.bincount(lab2.ravel(), weights=unreliable.ravel().astype(np.float64), minlength=n2)
        fill |= bad > 0.5 * hole_area
    fill &= inner
    fill[0] = False  # label 0 of the complement is the kept mask itself
    return out | fill[lab2]


def grabcut_refine(image: np.ndarray, mask: np.ndarray, score: np.ndarray, params: MaskParams) -> np.ndarray:
    """Refine a bool mask [H,W] of one uint8 RGB frame with cv2.grabCut on its bounding box."""
    if params.grabcut_iters <= 0 or not mask.any():
        return mask
    b = params.band_px
    m8 = mask.astype(np.uint8)
    core = cv2.erode(m8, _disk(b)).astype(bool)
    ring = cv2.dilate(m8, _disk(b)).astype(bool) & ~mask
    tri = np.full(mask.shape, cv2.GC_BGD, np.uint8)
    tri[ring] = cv2.GC_PR_BGD
    tri[ring & (score < params.low_threshold)] = cv2.GC_BGD
    tri[mask] = cv2.GC_PR_FGD
    tri[core] = cv2.GC_FGD
    out = grabcut_trimap(image, tri, mask, 3 * b, params.grabcut_iters)
    return mask if out is None else out


def grabcut_trimap(image: np.ndarray, tri: np.ndarray, region: np.ndarray, pad: int, iters: int) -> np.ndarray | None:
    """cv2.grabCut (mask mode) of one uint8 RGB frame [H,W,3] from a trimap tri (uint8 [H,W] of cv2.GC_*), on the
    bounding box of bool `region` [H,W] padded by `pad` px -> bool foreground [H,W]; None when the box lacks
    either side."""
    ys, xs = np.nonzero(region)
    H, W = region.shape
    y0, y1 = max(0, ys.min() - pad), min(H, ys.max() + pad + 1)
    x0, x1 = max(0, xs.min() - pad), min(W, xs.max() + pad + 1)
    roi = np.ascontiguousarray(tri[y0:y1, x0:x1])
    if not (np.isin(roi, (cv2.GC_BGD, cv2.GC_PR_BGD)).any() and np.isin(roi, (cv2.GC_FGD, cv2.GC_PR_FGD)).any()):
        return None
    bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
    bgr = cv2.cvtColor(np.ascontiguousarray(image[y0:y1, x0:x1]), cv2.COLOR_RGB2BGR)
    cv2.grabCut(bgr, roi, None, bgd, fgd, iters, cv2.GC_INIT_WITH_MASK)
    out = np.zeros(region.shape, bool)
    out[y0:y1, x0:x1] = (roi == cv2.GC_FGD) | (roi == cv2.GC_PR_FGD)
    return out


def global_shift(a: np.ndarray, b: np.ndarray, max_side: int = 256) -> float:
    """Camera-motion proxy between two uint8 RGB frames: |median| of the dense DIS flow (px at
    full size). The median over all pixels follows the background while the person covers less
    than half the frame (phase correlation does not: it whitens the spectrum, and a fine texture
    on the person outweighs a smooth background)."""
    H, W = a.shape[:2]
    s = min(1.0, max_side / max(H, W))
    ga, gb = (cv2.resize(cv2.cvtColor(np.asarray(im), cv2.COLOR_RGB2GRAY), None, fx=s, fy=s, interpolation=cv2.INTER_AREA) for im in (a, b))
    flow = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST).calc(ga, gb, None)
    return float(np.hypot(*np.median(flow.reshape(-1, 2), 0)) / s)


def static_camera_check(images: np.ndarray, fg_fraction: np.ndarray, params: MaskParams, frames=None) -> dict:
    """Does a static background model hold? fg_fraction: per-frame fraction of pixels with z > threshold.

    Also measures the global shift (global_shift) between consecutive frames of `frames` (default all; the
    frames the background model learns from) at up to `max_background_frames` evenly spaced positions."""
    pairs = zip(*sampled_pairs(int(images.shape[0]), frames, params.max_background_frames))
    shifts = [global_shift(images[int(t)], images[int(u)]) for t, u in pairs if t != u]
    frac = float(np.median(fg_fraction)) if len(fg_fraction) else 0.0
    shift = float(np.median(shifts)) if shifts else 0.0
    reasons = []
    if frac > params.moving_fraction:
        reasons.append(f"median foreground fraction {frac:.2f} > {params.moving_fraction}")
    if shift > params.moving_shift_px:
        reasons.append(f"median global shift between consecutive frames {shift:.2f} px > {params.moving_shift_px}")
    return {"static": not reasons, "foreground_fraction_median": frac, "global_shift_px_median": shift, "reasons": reasons}


def classical_masks(
    images: np.ndarray, params: MaskParams | None = None, background: np.ndarray | None = None, progress: bool = True,
    seed: int = 0, frames=None,
) -> tuple[np.ndarray, dict]:
    """uint8 RGB frames [T,H,W,3] (numpy or a lazy array) -> (uint8 masks [T,H,W] 0/255, provenance).
    `frames`: the frames the background model learns from (default all; infer_labels: the train split).

    GrabCut draws from OpenCV's global random state: it is seeded with `seed` first, so two calls
    in one process give the same masks (seed 0 is the state of a fresh process)."""
    params = params or MaskParams()
    shape = tuple(images.shape)
    if len(shape) != 4 or shape[-1] != 3 or images.dtype != np.uint8:
        raise ValueError(f"classical masks: frames must be uint8 RGB [T,H,W,3], got {images.dtype} {list(shape)}")
    if background is not None and (background.shape != shape[1:] or background.dtype != np.uint8):
        raise ValueError(f"classical masks: background plate must be uint8 {list(shape[1:])}, got {background.dtype} {list(background.shape)}")
    cv2.setRNGSeed(int(seed))
    med, sigma, share, idx = background_model(images, params, background, frames=frames)
    unreliable = share < params.min_reliability
    masks = np.zeros(shape[:3], np.uint8)
    fg_fraction = np.zeros(shape[0], np.float64)
    for t in tqdm(range(shape[0]), desc="classical masks", unit="frame", disable=not progress):
        image = np.asarray(images[t])
        z = foreground_score(image, med, sigma, params)
        raw = z > params.threshold
        fg_fraction[t] = raw.mean()
        m = cv2.morphologyEx(raw.astype(np.uint8), cv2.MORPH_OPEN, _disk(params.open_px))
        m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, _disk(params.close_px))
        m = keep_components(m.astype(bool), params, unreliable)
        m = grabcut_refine(image, m, z, params)
        m = keep_components(m, params, unreliable)
        masks[t] = np.where(m, 255, 0)
    check = static_camera_check(images, fg_fraction, params, frames)
    warnings = []
    if not check["static"]:
        msg = (
            "classical masks: the static-camera background model does not hold ("
            + "; ".join(check["reasons"])
            + "): the camera seems to move, so these masks are unreliable. "
            "Configure a segmentation model (models.sapiens_seg) for this subject."
        )
        log.warning(msg)
        warnings.append(msg)
    prov = {
        "method": "opencv:median_background+grabcut",
        "kind": "classical",
        "params": asdict(params),
        "seed": int(seed),
        "background_frames": [int(i) for i in idx],
        "background": "plate" if background is not None else "densest_stable_colour",
        "static_camera": check,
        "warnings": warnings,
    }
    return masks, prov
