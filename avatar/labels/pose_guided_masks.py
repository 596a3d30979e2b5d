"""Pose-guided classical person masks: the posed template, projected with the known cameras, guides
the background model and GrabCut.

Poses and cameras are known when labels are made, so each frame has a projected body silhouette P
(LBS of the template with the input poses, rasterised). With h = the height in pixels of P's
bounding box (margins follow the silhouette's size, since the input poses are noisy and the
template is not the subject's shape):

1. Background model (classical_masks.background_model) with every sample within exclude_fraction * h
   of P excluded: a person who stands still is never taken for the background; pixels the body always
   covers get no reliable background. The exclusion is narrow (0.02 h): a pixel beside a person who
   turns in place is background in the frames the body is narrower there, so it gets a background
   model (left out up to the zone's width, a background disc of the head's colour beside the head
   is taken for the person; docs/notes/2026-12-25-pseudo-labels.md).
2. Colour model: P(foreground | RGB bin) from the histograms of the cores (P eroded by erode_fraction * h)
   and of everything outside the zones (P dilated by dilate_fraction * h) over the background frames.
   Trimap: sure foreground in the core; in the zone, probable foreground where the colour model's odds
   (3x3 averaged) times a spatial prior's (spatial_prior: from prior_confidence deep inside P to
   1 - prior_confidence far outside, over prior_width_fraction * h) favour it, probable background
   elsewhere; sure background outside.
   Where the background model is confident (reliability >= MaskParams.min_reliability) it wins in the
   zone: z > threshold is sure foreground, z < low_threshold sure background.
3. GrabCut from that trimap on the zone's box (padded by the dilation), then components and holes
   (keep_components). GrabCut's 5-component colour GMMs cannot tell multicoloured clothes from a
   background of the same colours (green trousers on a green background): it then relabels whole
   probable-foreground limbs and the head as background, while the histogram colour model, learnt on
   the same image regions, still holds them. So where GrabCut's mask agrees with the trimap's
   foreground (FGD | PR_FGD, components kept) by IoU < grabcut_min_agreement and the trimap's
   foreground is the closer (IoU) to the projected body, the trimap's foreground is the mask (frames
   listed in the provenance as "grabcut_rejected_frames").
4. template_masks adapts the template's size: after a first pass, the global scale whose projection
   best matches the masks is found by a grid search and the masks are made again with the scaled
   template (a child or a very tall subject is far outside any fixed margin). The passes that estimate
   the scale use neither the prior nor the narrow exclusion (both tie the masks to the projected body,
   so a template of the wrong size would keep its size).
5. A frame whose mask is almost empty (< warn_min_fraction of the image) or far from the projected
   body (IoU < warn_min_iou) is logged as a warning naming the frames, and listed in the provenance.
"""

import logging
from dataclasses import asdict, dataclass, replace

import cv2
import numpy as np
import torch
from tqdm import tqdm

from avatar.body.lbs import lbs
from avatar.body.rig import Rig
from avatar.device import get_device
from avatar.labels.classical_masks import (
    MaskParams, _disk, allowed_frames, background_model, foreground_score, grabcut_trimap, keep_components,
    sample_indices, static_camera_check,
)
from avatar.render.camera import world_to_camera
from avatar.render.raster import rasterize
from avatar.settings import settings_from_dict

log = logging.getLogger(__name__)

COLOUR_LEVELS = 16  # colour-model bins per RGB channel


@dataclass
class GuideParams:
    """Settings of the pose-guided masks (config key `labels.pose_guided`)."""

    enabled: bool = True
    """Use the projected template when there is no segmentation model (False: the unguided classical masks)."""
    erode_fraction: float = 0.06
    """Sure-foreground erosion of the projected silhouette, times its bounding-box height."""
    dilate_fraction: float = 0.12
    """Extent of the probable zone around the projected silhouette, times its bounding-box height."""
    prior_width_fraction: float = 0.03
    """Width of the spatial prior around the projected silhouette, times its bounding-box height: P(foreground)
    goes from prior_confidence deep inside to 1 - prior_confidence far outside, 0.5 on the silhouette (tanh of
    the signed distance over this width); 0 = no prior (the colour model alone decides the zone)."""
    prior_confidence: float = 0.8
    """The spatial prior's P(foreground) far inside the projected silhouette (and 1 - it far outside)."""
    exclude_fraction: float = 0.02
    """Background-model samples within this of the projected silhouette (times its bounding-box height) are left
    out: pixels near the body are background in the frames the body is farther away (a person who turns in place
    always keeps the zone over the same pixels). The template's scale is estimated with dilate_fraction."""
    grabcut_iters: int = 3
    """GrabCut iterations per frame."""
    grabcut_min_agreement: float = 0.8
    """IoU of GrabCut's mask with the trimap's foreground below which the trimap's foreground is kept instead,
    when it is the closer to the projected body."""
    warn_min_fraction: float = 0.002
    """A mask covering less than this fraction of the image is implausible (warned)."""
    warn_min_iou: float = 0.25
    """A mask whose IoU with the projected body is below this is implausible (warned)."""
    batch_frames: int = 8
    """Frames projected at once."""
    rescale_passes: int = 2
    """Times the template's global scale is re-estimated from the masks and the masks made again (0 = never)."""
    rescale_tolerance: float = 0.03
    """A scale within this of the current one ends the re-estimation."""
    scale_min: float = 0.6
    """Smallest template scale tried."""
    scale_max: float = 1.4
    """Largest template scale tried."""
    scale_candidates: int = 17
    """Number of evenly spaced scales tried."""
    scale_frames: int = 6
    """Frames (evenly spaced) the scale is estimated on."""

    @classmethod
    def from_dict(cls, d: dict | None) -> "GuideParams":
        return settings_from_dict(cls, d, "labels.pose_guided")


def project_silhouettes(verts, faces, rig: Rig, rotations, translation, K, world_to_cam, H: int, W: int,
                        batch: int = 8, scale: float = 1.0) -> np.ndarray:
    """bool [T,H,W]: the template verts [N,3] / faces [F,3] with rig, scaled about the canonical origin (feet
    stay on the floor), posed by LBS with rotations [T,J,3] and translation [T,3], rasterised with cameras
    K [T,3,3], world_to_cam [T,4,4]."""
    dev = get_device()
    f32 = dict(dtype=torch.float32, device=dev)
    v, w = torch.as_tensor(verts, **f32), torch.as_tensor(rig.weights, **f32)
    joints, fcs = torch.as_tensor(rig.rest_joints, **f32), torch.as_tensor(faces, device=dev)
    T = len(rotations)
    out = np.zeros((T, H, W), bool)
    with torch.no_grad():
        for a in range(0, T, batch):
            b = min(T, a + batch)
            zero = torch.zeros(b - a, 3, **f32)
            posed = scale * lbs(v, w, torch.as_tensor(rotations[a:b], **f32), zero, joints, rig.parents)
            posed = posed + torch.as_tensor(translation[a:b], **f32)[:, None]
            # Coverage only: rasterise (render_mesh would also make normals, depth and their interpolation).
            vc = world_to_camera(posed, torch.as_tensor(world_to_cam[a:b], **f32))
            out[a:b] = (rasterize(vc, fcs, torch.as_tensor(K[a:b], **f32), H, W).face_id >= 0).cpu().numpy()
    return out


def silhouette_height(sil: np.ndarray) -> int:
    """Height in pixels of the bounding box of bool sil [H,W] (0 when empty)."""
    rows = np.flatnonzero(sil.any(1))
    return int(rows[-1] - rows[0] + 1) if rows.size else 0


def colour_bins(image: np.ndarray) -> np.ndarray:
    """int64 [H,W]: the RGB colour bin (COLOUR_LEVELS per channel) of each pixel of a uint8 frame [H,W,3]."""
    q = (image.astype(np.int64) * COLOUR_LEVELS) >> 8
    return (q[..., 0] * COLOUR_LEVELS + q[..., 1]) * COLOUR_LEVELS + q[..., 2]


def colour_model(images, cores: np.ndarray, zones: np.ndarray, frames: np.ndarray) -> np.ndarray:
    """P(foreground | colour bin) [COLOUR_LEVELS^3] from the sure-foreground cores (bool [T,H,W]) and everything
    outside the zones (bool [T,H,W]) of the given frames, each class's histogram normalised (equal priors)."""
    n = COLOUR_LEVELS**3
    fg, bg = np.zeros(n), np.zeros(n)
    for t in frames:
        b = colour_bins(np.asarray(images[int(t)]))
        fg += np.bincount(b[cores[t]], minlength=n)
        bg += np.bincount(b[~zones[t]], minlength=n)
    fg = (fg + 0.5) / (fg.sum() + 0.5 * n)
    bg = (bg + 0.5) / (bg.sum() + 0.5 * n)
    return fg / (fg + bg)


def spatial_prior(sil: np.ndarray, width: float, confidence: float) -> np.ndarray:
    """P(foreground) float [H,W] from the projected silhouette bool [H,W]: 0.5 - (confidence - 0.5) tanh(d / width)
    with d the signed distance in pixels to the nearest pixel of the other side (positive outside, so +-1 on
    either side of the boundary); 0.5 everywhere for width <= 0."""
    if width <= 0:
        return np.full(sil.shape, 0.5, np.float32)
    s = sil.astype(np.uint8)
    d = cv2.distanceTransform(1 - s, cv2.DIST_L2, 5) - cv2.distanceTransform(s, cv2.DIST_L2, 5)
    return (0.5 - (confidence - 0.5) * np.tanh(d / width)).astype(np.float32)


def guided_trimap(sil: np.ndarray, core: np.ndarray, zone: np.ndarray, p_fg: np.ndarray, z: np.ndarray,
                  confident: np.ndarray, params: MaskParams, prior: np.ndarray | None = None) -> np.ndarray:
    """GrabCut trimap uint8 [H,W] (cv2.GC_*) from the projected silhouette sil, its eroded core and dilated zone
    (bool [H,W]), the colour model's P(foreground) per pixel p_fg (float [H,W], equal class priors), the
    background model's score z (float [H,W]) and confidence (bool [H,W]), and the spatial prior P(foreground)
    (float [H,W], `spatial_prior`; None = 0.5); see the module docstring, step 2."""
    fg = confident & (z > params.threshold)
    bg = confident & (z < params.low_threshold)
    post = p_fg if prior is None else p_fg * prior / np.maximum(p_fg * prior + (1 - p_fg) * (1 - prior), 1e-12)
    tri = np.full(sil.shape, cv2.GC_BGD, np.uint8)
    tri[zone] = np.where(post[zone] > 0.5, cv2.GC_PR_FGD, cv2.GC_PR_BGD)
    tri[core] = cv2.GC_FGD
    tri[zone & bg] = cv2.GC_BGD
    tri[zone & fg] = cv2.GC_FGD
    return tri


def mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    """IoU of two bool masks [H,W] (1 when both are empty)."""
    union = (a | b).sum()
    return float((a & b).sum() / union) if union else 1.0


def implausible_frames(masks: np.ndarray, silhouettes: np.ndarray, guide: GuideParams) -> dict[str, list[int]]:
    """Frames whose mask (bool [T,H,W]) is almost empty or far (IoU) from the projected body (bool [T,H,W])."""
    inter = (masks & silhouettes).sum((1, 2))
    union = np.maximum((masks | silhouettes).sum((1, 2)), 1)
    empty = masks.mean((1, 2)) < guide.warn_min_fraction
    far = ~empty & (inter / union < guide.warn_min_iou)
    return {"almost_empty": np.flatnonzero(empty).tolist(), "far_from_body": np.flatnonzero(far).tolist()}


def template_masks(images, verts, faces, rig: Rig, rotations, translation, K, world_to_cam,
                   params: MaskParams | None = None, guide: GuideParams | None = None,
                   progress: bool = True, model_frames=None, seed: int = 0) -> tuple[np.ndarray, dict]:
    """Pose-guided masks from the template (verts [N,3], faces [F,3], rig) posed with rotations [T,J,3] and
    translation [T,3], with its size adapted to the subject: after a pass with the template as it is, the
    global scale whose projection best matches the masks (IoU, grid over [scale_min, scale_max] on
    scale_frames frames) is taken and the masks are made again, up to rescale_passes times, until the scale
    changes by less than rescale_tolerance. `model_frames`: the frames the scale and the colour and
    background models learn from (default all; infer_labels: the train split); every frame is segmented.
    `seed`: pose_guided_masks' GrabCut seed.
    -> (uint8 masks [T,H,W], provenance with "template_scale")."""
    guide = guide or GuideParams()
    T, H, W = (int(n) for n in images.shape[:3])
    allowed = allowed_frames(T, model_frames)
    ids = allowed[sample_indices(len(allowed), guide.scale_frames)]
    scales = np.linspace(guide.scale_min, guide.scale_max, guide.scale_candidates)

    def project(idx, s):
        return project_silhouettes(verts, faces, rig, rotations[idx], translation[idx], K[idx], world_to_cam[idx],
                                   H, W, guide.batch_frames, s)

    # The spatial prior and the narrow exclusion tie the masks to the projected body, so the scale is
    # estimated from masks made without them (else a template of the wrong size keeps its size).
    # Those passes segment only the frames the scale is estimated on.
    unbiased = replace(guide, prior_width_fraction=0.0, exclude_fraction=guide.dilate_fraction)
    scale, tried = 1.0, [1.0]
    sil = project(np.arange(T), scale)  # every frame's silhouette at the current scale, projected once per scale
    for n in range(guide.rescale_passes):
        masks, _ = pose_guided_masks(images, sil, params, unbiased, False, warn=False, frames=ids,
                                     model_frames=allowed, seed=seed)
        m = masks[ids] > 127
        ious = [float(np.mean([(a & b).sum() / max(1, (a | b).sum()) for a, b in zip(m, project(ids, s))])) for s in scales]
        best = float(scales[int(np.argmax(ious))])
        log.info("pose-guided masks: template scale %.3f fits the pass-%d masks best (IoU %.3f)", best, n + 1, max(ious))
        if abs(best - scale) < guide.rescale_tolerance:
            break
        scale = best
        tried.append(scale)
        sil = project(np.arange(T), scale)
    masks, prov = pose_guided_masks(images, sil, params, guide, progress, warn=False, model_frames=allowed, seed=seed)
    for msg in prov["warnings"]:
        log.warning(msg)
    prov["template_scale"], prov["template_scales_tried"] = scale, tried
    return masks, prov


def implausible_messages(bad: dict[str, list[int]], T: int) -> list[str]:
    """One warning per kind of implausible frames (implausible_frames' dict), naming the frames."""
    return [f"pose-guided masks: {len(frames)} of {T} frames have implausible masks ({kind.replace('_', ' ')}): "
            f"frames {frames[:20]}{' ...' if len(frames) > 20 else ''}; check the poses and cameras of these frames"
            for kind, frames in bad.items() if frames]


def frame_seed(seed: int, t: int) -> int:
    """OpenCV's RNG state for frame t's GrabCut under the labels' seed (seed 0: the frame index)."""
    return int(seed) * 1_000_003 + int(t)


def pose_guided_masks(images, silhouettes: np.ndarray, params: MaskParams | None = None,
                      guide: GuideParams | None = None, progress: bool = True, warn: bool = True,
                      frames=None, model_frames=None, seed: int = 0) -> tuple[np.ndarray, dict]:
    """uint8 RGB frames [T,H,W,3] (numpy or lazy) and projected silhouettes bool [T,H,W] -> (uint8 masks [T,H,W]
    0/255, provenance with "warnings" and "implausible_frames"; logged when `warn`). `frames`: the indices of
    the frames to segment (default all; the others stay empty). The background and colour models learn
    from `model_frames` (default all), and frame t's GrabCut is seeded by frame_seed(seed, t), so a frame's
    mask depends on no other frame outside `model_frames`."""
    params, guide = params or MaskParams(), guide or GuideParams()
    shape = tuple(images.shape)
    if len(shape) != 4 or shape[-1] != 3 or images.dtype != np.uint8:
        raise ValueError(f"pose-guided masks: frames must be uint8 RGB [T,H,W,3], got {images.dtype} {list(shape)}")
    if silhouettes.shape != shape[:3]:
        raise ValueError(f"pose-guided masks: silhouettes {list(silhouettes.shape)} do not match frames {list(shape[:3])}")
    T = shape[0]
    heights = np.array([silhouette_height(s) for s in silhouettes])  # [T]

    def radii(fraction: float, at_least: int) -> np.ndarray:  # [T] pixels, relative to each silhouette's height
        return np.maximum(at_least, np.round(fraction * heights)).astype(int)

    def grown(op, r: np.ndarray) -> np.ndarray:  # bool [T,H,W]: each silhouette dilated or eroded by r[t]
        return np.stack([op(s.astype(np.uint8), _disk(int(k))).astype(bool) for s, k in zip(silhouettes, r)])

    dilate = radii(guide.dilate_fraction, 2)
    zone, core = grown(cv2.dilate, dilate), grown(cv2.erode, radii(guide.erode_fraction, 1))
    exclude = (zone if guide.exclude_fraction == guide.dilate_fraction
               else grown(cv2.dilate, radii(guide.exclude_fraction, 1)))
    med, sigma, share, idx = background_model(images, params, exclude=exclude, frames=model_frames)
    confident = share >= params.min_reliability
    p_fg = colour_model(images, core, zone, idx)  # [COLOUR_LEVELS^3]
    masks = np.zeros(shape[:3], np.uint8)
    fg_fraction = np.zeros(T)
    rejected = []  # frames whose GrabCut mask was replaced by the trimap's foreground
    todo = np.arange(T) if frames is None else np.asarray(frames, dtype=np.int64)
    for t in tqdm(todo.tolist(), desc="pose-guided masks", unit="frame", disable=not progress):
        if heights[t] == 0:
            continue
        cv2.setRNGSeed(frame_seed(seed, t))  # GrabCut's GMM initialisation draws from OpenCV's RNG
        image = np.asarray(images[t])
        z = foreground_score(image, med, sigma, params)
        fg_fraction[t] = (z > params.threshold).mean()
        prob = cv2.blur(p_fg[colour_bins(image)].astype(np.float32), (3, 3))
        prior = spatial_prior(silhouettes[t], guide.prior_width_fraction * heights[t], guide.prior_confidence)
        tri = guided_trimap(silhouettes[t], core[t], zone[t], prob, z, confident, params, prior)
        trimap_fg = keep_components(np.isin(tri, (cv2.GC_FGD, cv2.GC_PR_FGD)), params)
        m = grabcut_trimap(image, tri, zone[t], int(dilate[t]), guide.grabcut_iters)
        m = None if m is None else keep_components(m, params)
        if m is None or (mask_iou(m, trimap_fg) < guide.grabcut_min_agreement
                         and mask_iou(trimap_fg, silhouettes[t]) > mask_iou(m, silhouettes[t])):
            rejected.append(t)
            m = trimap_fg
        masks[t] = np.where(m, 255, 0)
    bad = implausible_frames(masks > 127, silhouettes, guide)
    warnings = implausible_messages(bad, T)
    check = static_camera_check(images, fg_fraction, params, model_frames)
    if not check["static"]:
        warnings.append("pose-guided masks: the static-camera background model does not hold ("
                        + "; ".join(check["reasons"]) + "): only the projected body and GrabCut guide these masks.")
    prov = {
        "method": "opencv:pose_guided_trimap+background+grabcut",
        "seed": int(seed),
        "kind": "classical",
        "params": asdict(params),
        "guide": asdict(guide),
        "background_frames": [int(i) for i in idx],
        "background": "densest_stable_colour outside the dilated projected body",
        "static_camera": check,
        "implausible_frames": bad,
        "grabcut_rejected_frames": rejected,
        "warnings": warnings,
    }
    for msg in warnings if warn else []:
        log.warning(msg)
    return masks, prov
