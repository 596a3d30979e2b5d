"""Pose-guided classical masks: trimap and colour model known answers, a still subject, the stage, warnings."""

from collections import Counter
import logging

import cv2
import numpy as np
import pytest

from avatar.body.template import build_anny_template
from avatar.io.store import read_group
from avatar.labels.classical_masks import MaskParams, classical_masks
from avatar.labels.pose_guided_masks import (
    COLOUR_LEVELS, colour_bins, colour_model, frame_seed, guided_trimap, implausible_frames, GuideParams, pose_guided_masks,
    project_silhouettes, spatial_prior,
)
from avatar.labels.stage import infer_labels
from avatar.synth.subject import SynthConfig, generate_subject


def disk(H, W, cy, cx, r):
    yy, xx = np.mgrid[:H, :W]
    return (yy - cy) ** 2 + (xx - cx) ** 2 <= r * r


def test_trimap_known_answer():
    H = W = 40
    sil, core, zone = disk(H, W, 20, 20, 10), disk(H, W, 20, 20, 6), disk(H, W, 20, 20, 14)
    p_fg = np.where(disk(H, W, 20, 20, 12), 0.9, 0.1)  # the colour model sees the body 2 px larger
    z = np.zeros((H, W))
    z[20, 33] = 10.0  # a confident background-model change in the zone
    confident = np.zeros((H, W), bool)
    confident[20, 33] = confident[20, 20] = True  # z = 0 at the centre: confident background wins over the core
    tri = guided_trimap(sil, core, zone, p_fg, z, confident, MaskParams())
    assert tri[0, 0] == cv2.GC_BGD and tri[20, 33] == cv2.GC_FGD and tri[20, 20] == cv2.GC_BGD
    assert tri[20, 22] == cv2.GC_FGD  # core
    assert tri[20, 31] == cv2.GC_PR_FGD and tri[33, 20] == cv2.GC_PR_BGD  # the colour model decides in the zone
    assert tri[20, 20 + 15] == cv2.GC_BGD  # outside the zone


def test_spatial_prior_known_answer():
    H = W = 40
    sil = disk(H, W, 20, 20, 10)
    p = spatial_prior(sil, 3.0, 0.8)
    assert p[20, 20] == pytest.approx(0.8, abs=1e-3) and p[0, 0] == pytest.approx(0.2, abs=1e-3)
    # The signed distance is -1 and +1 px on either side of the boundary: 0.5 -+ 0.3 tanh(1 / 3).
    assert p[20, 30] == pytest.approx(0.5 + 0.3 * np.tanh(1 / 3), abs=1e-3)
    assert p[20, 31] == pytest.approx(0.5 - 0.3 * np.tanh(1 / 3), abs=1e-3)
    row = p[20, 20:]
    assert np.all(np.diff(row) <= 1e-6)  # falls from the centre outwards
    assert np.all(spatial_prior(sil, 0.0, 0.8) == 0.5)


def test_prior_decides_where_the_colour_is_ambiguous():
    H = W = 40
    sil, core, zone = disk(H, W, 20, 20, 10), disk(H, W, 20, 20, 4), disk(H, W, 20, 20, 16)
    p_fg = np.full((H, W), 0.4)  # a colour seen a little more often in the background
    p_fg[20, 35] = 0.7  # a background colour a little like the person's, 5 px out
    z, confident = np.zeros((H, W)), np.zeros((H, W), bool)
    plain = guided_trimap(sil, core, zone, p_fg, z, confident, MaskParams())
    tri = guided_trimap(sil, core, zone, p_fg, z, confident, MaskParams(), spatial_prior(sil, 3.0, 0.8))
    assert plain[20, 27] == cv2.GC_PR_BGD and tri[20, 27] == cv2.GC_PR_FGD  # 3 px inside the silhouette
    assert plain[20, 35] == cv2.GC_PR_FGD and tri[20, 35] == cv2.GC_PR_BGD
    assert tri[20, 22] == cv2.GC_FGD and tri[0, 0] == cv2.GC_BGD


def turning_in_place(T=12, H=96, W=96):
    """A person who turns in place (the torso's width changes, the head stays) in front of a background disc of
    the head's colour that shows beside the head, on a noisy static background -> (uint8 images [T,H,W,3],
    bool masks [T,H,W], the disc's pixels at least 3 px from the head bool [H,W])."""
    rng = np.random.default_rng(0)
    bg = np.clip(rng.normal([60, 140, 70], 12, (H, W, 3)), 0, 255)
    head = disk(H, W, 16, 48, 8)
    disc = disk(H, W, 16, 60, 5)
    bg[disc] = [205, 150, 120]
    images, masks = [], []
    for t in range(T):
        half = int(round(8 + 6 * np.cos(np.pi * t / (T - 1))))
        torso = np.zeros((H, W), bool)
        torso[25:88, 48 - half : 48 + half + 1] = True
        img = bg.copy()
        img[torso] = [40, 40, 200]
        img[head] = [205, 150, 120]
        images.append(img.astype(np.uint8))
        masks.append(head | torso)
    away = disc & ~cv2.dilate(head.astype(np.uint8), np.ones((7, 7), np.uint8)).astype(bool)
    return np.stack(images), np.stack(masks), away


def test_pixels_near_a_body_that_turns_in_place_get_a_background_model():
    """A background disc coloured like the head, always inside the probable zone: with samples near the body left
    out of the background model (exclude_fraction = the zone's 0.12) nothing says it is background, and the
    colour model (the head's colour is the person's) takes it; with the narrow exclusion it is background."""
    images, truth, disc = turning_in_place()
    wide, _ = pose_guided_masks(images, truth, guide=GuideParams(exclude_fraction=0.12, prior_width_fraction=0.0),
                                progress=False)
    narrow, _ = pose_guided_masks(images, truth, progress=False)
    assert (wide > 127)[:, disc].mean() > 0.5  # the failure this guards against
    assert (narrow > 127)[:, disc].mean() < 0.05
    assert iou(narrow, truth).mean() > 0.95 and iou(narrow, truth).mean() > iou(wide, truth).mean()


def test_colour_model_separates_two_colours():
    H = W = 32
    body = disk(H, W, 16, 16, 8)
    img = np.where(body[..., None], np.uint8([200, 30, 30]), np.uint8([30, 200, 200])).astype(np.uint8)
    images = np.stack([img, img])
    cores = np.stack([disk(H, W, 16, 16, 5)] * 2)
    zones = np.stack([disk(H, W, 16, 16, 11)] * 2)
    p = colour_model(images, cores, zones, np.arange(2))
    assert p.shape == (COLOUR_LEVELS**3,)
    assert p[colour_bins(img[16:17, 16:17])[0, 0]] > 0.99 and p[colour_bins(img[:1, :1])[0, 0]] < 0.01


def test_implausible_frames_are_named():
    sil = np.stack([disk(32, 32, 16, 16, 8)] * 3)
    masks = sil.copy()
    masks[1] = False  # empty
    masks[2] = np.roll(sil[2], 16, axis=1)  # far from the body
    bad = implausible_frames(masks, sil, GuideParams())
    assert bad == {"almost_empty": [1], "far_from_body": [2]}


@pytest.fixture(scope="module")
def still(synthetic_subject):
    """A tiny subject who stands almost still, written as frames.zarr, with the default template."""
    return synthetic_subject("still", labels=False, n_frames=10, height=96, width=96, subdivide=0, motion="stand_still")


def iou(masks, truth):
    m = masks > 127
    return (m & truth).sum((1, 2)) / np.maximum((m | truth).sum((1, 2)), 1)


def test_still_subject_guided_beats_unguided_and_stage_uses_it(still, tmp_path, caplog):
    root, frames = still
    truth = frames.gt.masks > 127
    unguided, _ = classical_masks(frames.images, progress=False, frames=frames.split["train"])
    out = infer_labels(root / "frames.zarr", tmp_path / "labels.zarr", {}, {"progress": False},
                       template={"mesh": root / "mesh.ply", "rig": root / "rig.zarr"})
    arrays, attrs = read_group(out)
    prov = attrs["provenance"]["masks"]
    assert prov["method"] == "opencv:pose_guided_trimap+background+grabcut"
    assert prov["model_frames"] == "train split (8 of 10 frames)" and prov["background_frames"] == list(range(7))
    assert 1.0 <= prov["template_scale"] <= 1.15  # the subject is 1.75 m, the template 1.63 m
    guided = iou(arrays["masks"], truth)
    assert iou(unguided, truth).mean() < 0.5  # the background model absorbs a still person
    assert guided.mean() > 0.75 and guided.min() > 0.65  # (about 0.92 at 128 px and 24 frames: experiments/labels_quality.py)
    # Unguided, the still person is absorbed by the background: every frame but a speck or two is empty, and the
    # check names them (all empty would be an error: test_labels_stage::test_no_person_and_all_foreground_masks_are_errors).
    with caplog.at_level(logging.WARNING, logger="avatar.labels.checks"):
        off = infer_labels(root / "frames.zarr", tmp_path / "off.zarr", {}, {"progress": False, "pose_guided": {"enabled": False}},
                           template={"mesh": root / "mesh.ply", "rig": root / "rig.zarr"})
    empty = read_group(off)[1]["provenance"]["mask_check"]["empty_frames"]
    assert len(empty) >= 8 and any("empty (under 0.1% of the frame)" in r.getMessage() for r in caplog.records)


def test_wrong_pose_is_warned_with_its_frame(still, caplog):
    _, frames = still
    tpl = build_anny_template()
    trans = frames.translation.copy()
    trans[3, 0] += 1.0  # frame 3's input pose puts the body a metre to the side
    sil = project_silhouettes(tpl.verts, tpl.faces, tpl.rig, frames.rotations, trans, frames.K, frames.world_to_cam,
                              frames.H, frames.W)
    with caplog.at_level(logging.WARNING, logger="avatar.labels.pose_guided_masks"):
        _, prov = pose_guided_masks(frames.images, sil, progress=False)
    bad = prov["implausible_frames"]["almost_empty"] + prov["implausible_frames"]["far_from_body"]
    assert 3 in bad and len(bad) <= 2
    assert any("frames [3" in r.message for r in caplog.records)


def test_clothes_coloured_like_the_background_keep_the_body():
    """The second demo subject (config/second_subject.yaml: green/yellow trousers and a striped shirt on a
    green-red background, fast turns): GrabCut's colour mixtures relabel the legs and the head as background
    (IoU about 0.4 here); the trimap's colour model still holds them, so its foreground replaces GrabCut's."""
    phenotype = dict(gender=0.6, age=0.6, muscle=0.4, weight=0.9, height=0.35, proportions=0.4)
    frames = generate_subject(SynthConfig(seed=7, n_frames=6, height=96, width=96, subdivide=0, motion="fast_turn",
                                          phenotype=phenotype, texture_scale_m=0.12, wrinkle_amplitude_mm=15.0,
                                          pose_noise_frames=4))
    truth = frames.gt.masks > 127
    tpl = build_anny_template()
    sil = project_silhouettes(tpl.verts, tpl.faces, tpl.rig, frames.rotations, frames.translation, frames.K,
                              frames.world_to_cam, frames.H, frames.W)
    masks, prov = pose_guided_masks(frames.images, sil, progress=False)
    grabcut_only, _ = pose_guided_masks(frames.images, sil, guide=GuideParams(grabcut_min_agreement=0.0), progress=False)
    guided, plain = iou(masks, truth), iou(grabcut_only, truth)
    assert plain.mean() < 0.7  # the failure this guards against
    assert guided.mean() > 0.8 and guided.min() > 0.7
    body = sil & truth  # the projected body where the person is
    covered, lost = (((m > 127) & body).sum((1, 2)) / body.sum((1, 2)) for m in (masks, grabcut_only))
    assert covered.min() > 0.88 and lost.mean() < 0.8  # (about 0.92-1.0 against 0.42-0.75)
    assert prov["grabcut_rejected_frames"]


def test_a_frame_mask_does_not_depend_on_the_other_frames_segmented():
    images, truth, _ = turning_in_place(T=6)
    full, _ = pose_guided_masks(images, truth, progress=False)
    part, _ = pose_guided_masks(images, truth, progress=False, frames=[4, 1])
    np.testing.assert_array_equal(part[[1, 4]], full[[1, 4]])
    assert not part[[0, 2, 3, 5]].any()


class ReadLog:
    """A lazy frame array (as FramesReader.images) that records which frames are read."""

    def __init__(self, images):
        self.images, self.reads = images, Counter()
        self.shape, self.dtype = images.shape, images.dtype

    def __getitem__(self, t):
        self.reads[int(t)] += 1
        return self.images[t]

    @property
    def read(self) -> set:
        return set(self.reads)


def test_label_models_read_only_their_frames():
    """infer_labels' held-out protocol: the background and colour models (and the static-camera check) read only
    model_frames (the train split), so segmenting the train frames reads no test image at all; with every frame
    feeding the models, they are read. The masks stay as good."""
    images, truth, _ = turning_in_place(T=10)
    train = np.arange(8)
    held = ReadLog(images)
    masks, _ = pose_guided_masks(held, truth, progress=False, frames=train, model_frames=train)
    assert held.read == set(train.tolist())
    shared = ReadLog(images)
    pose_guided_masks(shared, truth, progress=False, frames=train)
    assert {8, 9} <= shared.read
    assert iou(masks[train], truth[train]).mean() > 0.95
    # The unguided masks segment every frame: a test frame is read once, for its own mask.
    held, shared = ReadLog(images), ReadLog(images)
    classical_masks(held, progress=False, frames=train)
    classical_masks(shared, progress=False)
    assert held.reads[8] == held.reads[9] == 1 and shared.reads[8] > 1


def test_labels_seed_reaches_each_frames_grabcut(monkeypatch):
    """labels.seed moves every frame's GrabCut start (seed 0: the frame index, as before), per frame."""
    images, truth, _ = turning_in_place(T=6)
    seeds = []
    monkeypatch.setattr(cv2, "setRNGSeed", seeds.append)
    _, prov = pose_guided_masks(images, truth, progress=False, frames=[1, 4], seed=2)
    assert seeds == [frame_seed(2, 1), frame_seed(2, 4)] == [2_000_007, 2_000_010] and prov["seed"] == 2
