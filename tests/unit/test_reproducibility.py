"""Bit-reproducibility of the calls that once varied from call to call in one process.

Each is called repeatedly with allocations of varying sizes in between (buffer alignment changes which
vectorised path a library takes), and every result must be byte-identical.
"""

import hashlib

import cv2
import numpy as np

from avatar.labels.classical_normals import inflate_height, inflation_normals


def _digests(fn, calls: int = 40) -> set[str]:
    rng = np.random.default_rng(0)
    keep, out = [], set()
    for i in range(calls):
        keep.append(np.empty(int(rng.integers(1, 20000)), np.uint8))  # shifts the next buffers' alignment
        out.add(hashlib.sha256(np.ascontiguousarray(fn()).tobytes()).hexdigest())
        if i % 7 == 6:
            keep.clear()
    return out


def _body_mask(h: int = 96, w: int = 96) -> np.ndarray:
    m = np.zeros((h, w), np.uint8)
    cv2.ellipse(m, (w // 2, h // 2), (w // 5, int(h * 0.42)), 0, 0, 360, 1, -1)
    cv2.rectangle(m, (w // 10, int(h * 0.42)), (w - w // 10, int(h * 0.52)), 1, -1)  # arms
    return m


def test_inflation_is_bit_reproducible():
    """cv2.distanceTransform(DIST_MASK_PRECISE) returned one of two results here; the inflation prior
    (every subject's normals without a normal model) must not."""
    mask = _body_mask()
    assert len(_digests(lambda: inflate_height(mask))) == 1
    assert len(_digests(lambda: inflation_normals(mask * 255))) == 1
