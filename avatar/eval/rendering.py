"""Stage evaluate_rendering: PSNR, SSIM and LPIPS of a variant's images on the train and test frames.

Protocol. Each variant is driven by the poses refine_test_poses wrote for it (train rows: its train
poses; test rows: refined at test time against the labels' masks and normals, every network frozen).
`ours` (the Gaussians) has njf_fine's geometry exactly (train_gaussians freezes it), so it starts from
njf_fine's refined poses. The test rows are then refined once more, per frame, against the frame's RGB
and label mask with the variant's own renderer (refine_rgb; networks frozen), as the paper's protocol
refines against the image; the variant's pose-dependent shape is held there at the starting poses (the
images are then rendered with the full variant at the refined poses).
Images are compared over a declared background: the person composited onto the constant colour
`background`, both in the prediction (colour + (1 - alpha) * background) and in the target
(image * m + (1 - m) * background). m is the ground-truth mask where the source has one, else the
label mask (labels.zarr); the CSV's `mask_source` column and the log say which. LPIPS is the `lpips`
package's AlexNet when its weights are cached (avatar.render.image.load_lpips), else the column is empty
and the log says why. Kinds: "njf" (mesh colours from the colour fields, avatar.render.mesh) and
"gaussians" (avatar.models.gaussians on the njf model, avatar.render.gaussians).

Side-by-side PNGs of the test frames (input over the background, the variant's image, and the absolute
error x4) go to `images_dir`.
"""

import dataclasses
import logging
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from avatar.device import get_device
from avatar.eval.rgb_refine import VariantRenderer, composite, held_shapes, label_masks, level_steps, refine_rgb
from avatar.eval.stage import evaluation_frames
from avatar.io.atomic import atomic_path
from avatar.io.frames import read_frames
from avatar.io.poses import variant_poses
from avatar.io.store import read_array
from avatar.io.video import scale_intrinsics
from avatar.render.image import load_lpips, lpips_unavailable_reason, psnr, ssim
from avatar.settings import settings_from_dict
from avatar.reconstruction import RENDERED
from avatar.reconstruction.frames import scaled_images

log = logging.getLogger(__name__)

COLUMNS = ["variant", "split", "frame", "psnr", "ssim", "lpips", "mask_source"]


@dataclasses.dataclass
class RenderingConfig:
    """Settings of evaluate_rendering (config key `rendering`)."""

    background: tuple = (1.0, 1.0, 1.0)
    """Constant RGB (0..1) the person is composited onto in prediction and target alike."""
    resolution_scale: float = 1.0
    """Render and compare at this fraction of the frame resolution."""
    frame_stride: int = 1
    """Evaluate every k-th frame of each split."""
    batch_frames: int = 4
    """Frames rendered together."""
    rgb_iterations: tuple = (6, 6, 30)
    """Adam steps of the test-time pose refinement against RGB and mask (label mask) per chunk of test frames
    at each level of rgb_scales (one count for every level, or one per level), from the variant's refined
    poses (0 = measure at those poses)."""
    rgb_scales: tuple = (0.25, 0.5, 1.0)
    """Resolutions (fractions of the evaluation resolution) of that refinement's levels, coarse to fine."""
    rgb_deformation_every: int = 5
    """refinement.deformation_every of that refinement: steps between evaluations of the Gaussians'
    pose-dependent appearance (psi_G, colour field), held in between (0 = every step). The variant's
    pose-dependent shape is evaluated once, at the starting poses, and held through the refinement."""
    refine_w_rgb: float = 1.0
    """Weight of the composited-RGB L1 in that refinement."""
    refine_w_mask: float = 1.0
    """Weight of the mask L1 in that refinement."""
    save_images: bool = True
    """Write the side-by-side PNGs of the test frames (input, the variant, error)."""

    @classmethod
    def from_dict(cls, d: dict | None) -> "RenderingConfig":
        cfg = settings_from_dict(cls, d, "rendering")
        if len(cfg.background) != 3:
            raise ValueError(f"rendering.background must be 3 values in [0, 1], got {cfg.background}")
        if not cfg.rgb_scales or not all(0 < s <= 1 for s in cfg.rgb_scales):
            raise ValueError(f"rendering.rgb_scales must be a non-empty list of fractions in (0, 1], got {cfg.rgb_scales}")
        cfg.rgb_iterations = tuple(level_steps(cfg.rgb_iterations, cfg.rgb_scales, "rendering.rgb_iterations"))
        return cfg


def evaluation_masks(frames, labels_path) -> tuple[np.ndarray, str]:
    """uint8 masks [T,H,W]: the ground truth's when the frames carry it, else the labels'; and which ("gt" | "labels")."""
    if frames.gt is not None and frames.gt.masks is not None:
        return frames.gt.masks, "gt"
    return read_array(labels_path, "masks"), "labels"


def side_by_side(target: np.ndarray, pred: np.ndarray) -> np.ndarray:
    """[H,W,3] float target and prediction in [0,1] -> uint8 [H,3W,3]: input | prediction | |error| x 4."""
    err = np.clip(4.0 * np.abs(pred - target), 0.0, 1.0)
    return (np.concatenate([target, pred, err], 1) * 255.0 + 0.5).astype(np.uint8)


def evaluate_rendering(frames_path, labels_path, kind: str, variant_paths: dict, variant: str, poses_path,
                       out_csv, images_dir=None, options: dict | None = None,
                       refinement: dict | None = None) -> pd.DataFrame:
    """One row per evaluated frame (variant, split, frame, psnr, ssim, lpips, mask_source) -> out_csv.

    kind: "njf" or "gaussians"; variant_paths: model, mesh, rig (the NJF model; njf_fine's for the
    gaussians kind) and, for the gaussians kind, gaussians (its model.pt) and optionally train_poses
    (train_gaussians' poses.zarr, whose train rows replace poses_path's); poses_path: the poses.zarr
    the variant is driven by (refine_test_poses); its test rows are refined further against the test
    frames' RGB and label masks (refine_rgb, `refinement`: the config's test-time refinement settings).
    images_dir: where the test frames' side-by-side PNGs go.
    """
    import cv2

    if kind not in RENDERED:
        raise ValueError(f"evaluate_rendering ({variant}): kind must be one of {RENDERED}, got {kind!r}")
    cfg = RenderingConfig.from_dict(options)
    device = get_device()
    frames = read_frames(frames_path, gt=True)
    masks_np, mask_source = evaluation_masks(frames, labels_path)
    # ours: the train rows are the train poses corrected with the Gaussians
    rotations, translation = variant_poses(frames, poses_path, variant_paths.get("train_poses") or None)
    rotations, translation = rotations.copy(), translation.copy()
    render = VariantRenderer(kind, variant_paths, variant, device)
    lpips_model = load_lpips(device)
    if lpips_model is None:
        log.warning("%s: LPIPS column left empty: %s", variant, lpips_unavailable_reason())
    H, W = int(round(frames.H * cfg.resolution_scale)), int(round(frames.W * cfg.resolution_scale))
    bg = torch.as_tensor(cfg.background, dtype=torch.float32, device=device)
    if images_dir is not None:
        Path(images_dir).mkdir(parents=True, exist_ok=True)
    f32 = dict(dtype=torch.float32, device=device)
    splits = evaluation_frames(frames.split, cfg.frame_stride)
    test = np.asarray(splits.get("test", []), dtype=np.int64)
    if any(cfg.rgb_iterations) and len(test):
        rot, trans, info = refine_rgb(render, frames, test, rotations[test], translation[test],
                                      label_masks(labels_path, test, H, W, device), H, W, bg, refinement,
                                      cfg.rgb_iterations, cfg.rgb_scales, cfg.rgb_deformation_every, cfg.refine_w_rgb,
                                      cfg.refine_w_mask, shapes=held_shapes(render.variant, torch.as_tensor(rotations[test], **f32)))
        rotations[test], translation[test] = rot, trans
        log.info("%s: test poses refined against RGB and label masks: loss %.4g -> %.4g", variant,
                 np.mean(info["loss_before"]), np.mean(info["loss_after"]))
    rows = []
    for split, ids in splits.items():
        for a in range(0, len(ids), cfg.batch_frames):
            b = np.asarray(ids[a : a + cfg.batch_frames], dtype=np.int64)
            K = torch.as_tensor(scale_intrinsics(frames.K[b], (frames.H, frames.W), (H, W)), **f32)
            with torch.no_grad():
                rgb, alpha = render(torch.as_tensor(rotations[b], **f32), torch.as_tensor(translation[b], **f32), K,
                                    torch.as_tensor(frames.world_to_cam[b], **f32), H, W)
            pred = composite(rgb, alpha, bg)
            m = scaled_images(masks_np[b][..., None].repeat(3, -1), H, W, device)[..., 0]
            target = composite(scaled_images(frames.images[b], H, W, device) * m[..., None], m, bg)
            p, s = psnr(pred, target), ssim(pred, target)
            lp = lpips_model(pred.permute(0, 3, 1, 2) * 2 - 1, target.permute(0, 3, 1, 2) * 2 - 1).flatten() \
                if lpips_model is not None else torch.full_like(p, float("nan"))
            for i, t in enumerate(b):
                rows.append({"variant": variant, "split": split, "frame": int(t), "psnr": float(p[i]),
                             "ssim": float(s[i]), "lpips": float(lp[i]), "mask_source": mask_source})
                if images_dir is not None and cfg.save_images and split == "test":
                    img = side_by_side(target[i].cpu().numpy(), pred[i].cpu().numpy())
                    cv2.imwrite(str(Path(images_dir) / f"{int(t):04d}.png"), img[..., ::-1])
    table = pd.DataFrame(rows, columns=COLUMNS)
    for split, part in table.groupby("split", sort=False):
        log.info("%s/%s (%d frames, masks: %s): psnr %.3f, ssim %.4f, lpips %s", variant, split, len(part), mask_source,
                 part["psnr"].mean(), part["ssim"].mean(), f"{part['lpips'].mean():.4f}" if lpips_model else "n/a")
    with atomic_path(out_csv) as tmp:
        table.to_csv(tmp, index=False)
    return table
