"""Checks on masks and normals before labels.zarr is written.

- Normals must be finite everywhere and of unit length wherever the mask is set (mask > 127):
  otherwise an error names the normal method (ONNX file or fallback) and the frames, with their count.
- A frame whose mask is empty (under MIN_FOREGROUND of its pixels: a few speckles where no person
  is) or covers almost the whole frame (more than MAX_FOREGROUND) is implausible: one warning names those frames, and they are recorded in provenance.
  Where no frame has a plausible mask (no person seen, or a mask method that marks everything),
  it is an error naming the mask method and the frames.
"""

import logging

import numpy as np

from avatar.io.frames import frame_list

log = logging.getLogger(__name__)

MIN_FOREGROUND = 0.001  # share of a frame's pixels below which a mask counts as empty
MAX_FOREGROUND = 0.95  # share of a frame's pixels above which a mask is "almost the whole frame"
UNIT_TOL = 1e-3  # | |n| - 1 | allowed on the mask


class LabelError(ValueError):
    """Masks or normals that must not be written (no person seen, broken normals)."""


def check_normals(normals: np.ndarray, masks: np.ndarray, method: str) -> None:
    """normals float32 [T,H,W,3], masks uint8 [T,H,W]; raise LabelError naming `method` and the frames."""
    T = len(normals)
    finite = np.isfinite(normals).all(-1)  # [T,H,W]
    if not finite.all():
        bad = ~finite.reshape(T, -1).all(1)
        raise LabelError(f"infer_labels: normals from {method} have {int((~finite).sum())} non-finite pixels "
                         f"in frames {frame_list(bad)}")
    norm = np.linalg.norm(normals, axis=-1)
    off = (masks > 127) & (np.abs(norm - 1.0) > UNIT_TOL)
    if off.any():
        bad = off.reshape(T, -1).any(1)
        raise LabelError(f"infer_labels: normals from {method} are not of unit length at {int(off.sum())} mask "
                         f"pixels in frames {frame_list(bad)}")


def check_masks(masks: np.ndarray, method: str) -> dict:
    """masks uint8 [T,H,W] -> provenance {"implausible_frames", "empty_frames", "full_frames",
    "min_foreground", "max_foreground"}; one warning for implausible frames, LabelError when no
    frame is plausible."""
    T = len(masks)
    share = (masks > 127).reshape(T, -1).mean(1)  # [T] foreground share of each frame
    empty, full = share < MIN_FOREGROUND, share > MAX_FOREGROUND
    implausible = empty | full
    parts = []
    if empty.any():
        parts.append(f"empty (under {MIN_FOREGROUND:.1%} of the frame) in frames {frame_list(empty)}")
    if full.any():
        parts.append(f"cover more than {MAX_FOREGROUND:.0%} of the frame in frames {frame_list(full)}")
    if implausible.all():
        raise LabelError(f"infer_labels: masks from {method} show no person in any of the {T} frames: "
                         + "; ".join(parts))
    if implausible.any():
        log.warning("infer_labels: masks from %s are implausible: %s", method, "; ".join(parts))
    return {
        "implausible_frames": np.flatnonzero(implausible).tolist(),
        "empty_frames": np.flatnonzero(empty).tolist(),
        "full_frames": np.flatnonzero(full).tolist(),
        "min_foreground": MIN_FOREGROUND,
        "max_foreground": MAX_FOREGROUND,
    }
