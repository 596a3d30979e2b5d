"""Classical masks (static-camera background model + GrabCut) and the silhouette-inflation prior."""

import logging

import cv2
import numpy as np
import pytest

from avatar.labels.classical_masks import MaskParams, background_model, classical_masks, to_lab
from avatar.labels.classical_normals import DEFAULT_WEIGHT, classical_normals, inflation_normals, local_radius


def texture(H, W, seed, scale=3.0):
    rng = np.random.default_rng(seed)
    t = cv2.GaussianBlur(rng.random((H, W, 3)).astype(np.float32), (0, 0), scale)
    t = (t - t.min()) / (t.max() - t.min())
    return (t * 255).astype(np.uint8)


def blob_scene(T=14, H=96, W=128, path=None, seed=0, shift_camera=False):
    """Textured static background and a textured ellipse 'person' moving along `path(t) -> (cx, cy)`.
    Its texture moves inside it (a turning body), so covered pixels change from frame to frame."""
    bg = texture(H + 40, W + 3 * T + 40, seed)
    person = texture(H * 2, W * 2, seed + 1, scale=1.0)
    yy, xx = np.mgrid[:H, :W]
    images = np.zeros((T, H, W, 3), np.uint8)
    masks = np.zeros((T, H, W), bool)
    path = path or (lambda t: (20 + 88 * t / (T - 1), 48))
    for t in range(T):
        o = 3 * t if shift_camera else 0
        frame = bg[20 : 20 + H, 20 + o : 20 + o + W].copy()
        cx, cy = path(t)
        m = ((xx - cx) / 14) ** 2 + ((yy - cy) / 30) ** 2 < 1
        tex = person[5 * t : 5 * t + H, 7 * t : 7 * t + W]
        frame[m] = tex[m]
        images[t], masks[t] = frame, m
    return images, masks


def iou(a, b):
    return (a & b).sum((-2, -1)) / np.maximum((a | b).sum((-2, -1)), 1)


def test_background_model_matches_per_pixel_reference():
    rng = np.random.default_rng(0)
    T, H, W = 6, 5, 4
    images = rng.integers(0, 256, (T, H, W, 3), dtype=np.uint8)
    images[:, :2] = images[0, :2]  # rows 0-1: a perfectly static background
    images[1:3, 1] = rng.integers(0, 256, (2, W, 3), dtype=np.uint8)  # row 1 covered in frames 1-2
    p = MaskParams(max_background_frames=T, cluster_radius=12.0)
    bg, sigma, share, idx = background_model(images, p)
    lab = to_lab(images)
    wl = np.array([p.luminance_weight, 1, 1])
    S = len(idx)
    for y in range(H):
        for x in range(W):
            c = [lab[i, y, x] for i in idx]
            n = [lab[min(i + 1, T - 1), y, x] for i in idx]
            dist = lambda u, v: np.sqrt((((u - v) * wl) ** 2).sum())  # noqa: E731
            stable = [dist(c[s], n[s]) < p.cluster_radius / 2 for s in range(S)]
            cand = [s for s in range(S) if stable[s]] or list(range(S))
            pool = cand if any(stable) else list(range(S))
            counts = [sum(dist(c[s], c[k]) < p.cluster_radius for k in pool) for s in cand]
            best = cand[int(np.argmax(counts))]
            inl = [k for k in pool if dist(c[best], c[k]) < p.cluster_radius]
            np.testing.assert_allclose(bg[y, x], np.mean([c[k] for k in inl], 0), atol=1e-3)
            assert share[y, x] == pytest.approx(len(inl) / S if any(stable) else 0.0)
    assert (share[0] == 1).all() and np.allclose(bg[:2], lab[0, :2], atol=1e-3)


def test_masks_on_moving_blob():
    images, truth = blob_scene()
    masks, prov = classical_masks(images, progress=False)
    assert masks.shape == truth.shape and masks.dtype == np.uint8 and set(np.unique(masks)) <= {0, 255}
    assert iou(masks > 0, truth).mean() > 0.93 and iou(masks > 0, truth).min() > 0.85
    assert prov["method"] == "opencv:median_background+grabcut" and prov["static_camera"]["static"]
    assert prov["kind"] == "classical" and prov["warnings"] == []


def test_masks_when_the_person_stays_in_place():
    """The blob sways in place: its centre is covered in every frame and its sides in most.
    A median background absorbs it; the stable-cluster background does not."""
    T = 16
    images, truth = blob_scene(T=T, path=lambda t: (64 + 12 * np.sin(2 * np.pi * t / T), 48))
    masks, prov = classical_masks(images, progress=False)
    ours = iou(masks > 0, truth)
    med = np.median(to_lab(images), 0)  # reference: the plain median background
    naive = np.stack([np.sqrt((((to_lab(images[t]) - med) * [0.5, 1, 1]) ** 2).sum(-1)) > 8 for t in range(T)])
    assert ours.mean() > 0.9 and ours.min() > 0.85 and ours.mean() > iou(naive, truth).mean() + 0.05


def test_moving_camera_is_detected_and_recorded(caplog):
    images, _ = blob_scene(shift_camera=True)
    with caplog.at_level(logging.WARNING, logger="avatar.labels.classical_masks"):
        _, prov = classical_masks(images, MaskParams(grabcut_iters=0), progress=False)
    check = prov["static_camera"]
    assert not check["static"] and check["global_shift_px_median"] == pytest.approx(3.0, abs=0.5)
    assert prov["warnings"] and "camera seems to move" in prov["warnings"][0]
    assert any("camera seems to move" in r.message for r in caplog.records)


def test_masks_reject_bad_input():
    with pytest.raises(ValueError, match=r"uint8 RGB \[T,H,W,3\]"):
        classical_masks(np.zeros((3, 8, 8), np.uint8), progress=False)


# ---------------------------------------------------------------- inflation prior


def _sphere_scene(H=128, W=160):
    yy, xx = np.mgrid[:H, :W] + 0.5
    cx, cy, r = 60, 60, 40
    mask = np.zeros((H, W), np.uint8)
    mask[(xx - cx) ** 2 + (yy - cy) ** 2 < r * r] = 255
    mask[20:100, 130:142] = 255  # a vertical tube ("arm") of radius 6
    sphere = np.stack([xx - cx, yy - cy, -np.sqrt(np.maximum(r * r - (xx - cx) ** 2 - (yy - cy) ** 2, 0))], -1) / r
    return mask, sphere, (xx, yy, cx, cy, r)


def test_inflation_is_exact_for_a_sphere_and_a_tube():
    mask, sphere, (xx, yy, cx, cy, r) = _sphere_scene()
    n = inflation_normals(mask)
    ang = np.degrees(np.arccos(np.clip((n * sphere).sum(-1), -1, 1)))
    inner = (xx - cx) ** 2 + (yy - cy) ** 2 < (0.9 * r) ** 2
    assert ang[inner].mean() < 3 and ang[inner].max() < 8
    tx = xx[40:80, 131:141] - 136  # tube interior columns, centre x = 136
    tube = np.stack([tx / 6, 0 * tx, -np.sqrt(np.maximum(1 - (tx / 6) ** 2, 0))], -1)
    a2 = np.degrees(np.arccos(np.clip((n[40:80, 131:141] * tube).sum(-1), -1, 1)))
    assert a2.mean() < 4
    # convention: faces the camera (z < 0); left rim points left (x < 0), top rim points up (y < 0)
    fg = mask > 0
    assert (n[fg][:, 2] < 0).all() and (n[~fg] == 0).all()
    assert n[60, cx - 35, 0] < -0.5 and n[cy - 35, 60, 1] < -0.5


def test_local_radius_matches_reference():
    mask, _, _ = _sphere_scene(64, 80)
    d = cv2.distanceTransform((mask > 0).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    d = np.where(mask > 0, np.maximum(d - 0.5, 0.25), 0).astype(np.float32)
    R = local_radius(d)
    ys, xs = np.nonzero(mask)
    for y, x in list(zip(ys, xs))[::37]:  # reference: growing disks until the max falls short
        k = 1
        while True:
            yy, xx = np.mgrid[: d.shape[0], : d.shape[1]]
            m = d[(yy - y) ** 2 + (xx - x) ** 2 <= k * k].max()
            if m < d[y, x] + 0.75 * k - 0.5:
                break
            k *= 2
        assert R[y, x] == pytest.approx(max(m, d[y, x]), abs=0.05)


def test_classical_normals_provenance_says_prior():
    mask, _, _ = _sphere_scene()
    normals, prov = classical_normals(np.stack([mask, mask * 0]), progress=False)
    assert normals.shape == (2,) + mask.shape + (3,) and (normals[1] == 0).all()
    assert prov["method"] == "opencv:silhouette_inflation" and prov["kind"] == "prior"
    assert prov["recommended_weight"] == DEFAULT_WEIGHT < 1
