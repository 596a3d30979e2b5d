"""Stage evaluate_rendering: PSNR, SSIM and LPIPS of a variant's images on the train and test frames.

Protocol. Each variant is driven by the poses refine_test_poses wrote for it (train rows: its train
poses; test rows: refined at test time against the labels' masks and normals, every network frozen).
`ours` (the Gaussians) has njf_fine's geometry exactly (train_gaussians freezes it), so it starts from
njf_fine's refined poses. The test rows are then refined once more, per frame, against the frame's RGB
and label mask with the variant's own renderer (refine_rgb; networks frozen), as the paper's protocol
refines against the image.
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
from torch.nn import functional as F

from avatar.device import get_device
from avatar.eval.refine import refine_poses
from avatar.eval.stage import evaluation_frames
from avatar.eval.variants import load_variant
from avatar.io.atomic import atomic_path
from avatar.io.frames import read_frames
from avatar.io.poses import variant_poses
from avatar.io.store import read_group
from avatar.io.video import scale_intrinsics
from avatar.models.gaussians import load_gaussians
from avatar.render.image import load_lpips, lpips_unavailable_reason, psnr, ssim
from avatar.render.mesh import render_mesh
from avatar.settings import settings_from_dict
from avatar.train.gaussians import render_gaussians
from avatar.train.njf import scaled_images

log = logging.getLogger(__name__)

KINDS = ("njf", "gaussians")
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
    rgb_iterations: int = 6
    """Adam steps of the test-time pose refinement against RGB and mask (label mask) per chunk of test frames
    and per level of rgb_scales, from the variant's refined poses (0 = measure at those poses)."""
    rgb_scales: tuple = (0.25, 0.5, 1.0)
    """Resolutions (fractions of the evaluation resolution) of that refinement's levels, coarse to fine."""
    rgb_deformation_every: int = 5
    """refinement.deformation_every of that refinement: steps between evaluations of the variant's
    pose-dependent shape, held in between (0 = the full variant at every step)."""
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
        return cfg


def composite(rgb: torch.Tensor, alpha: torch.Tensor, background: torch.Tensor) -> torch.Tensor:
    """Premultiplied colour [B,H,W,3] and coverage [B,H,W] over a constant background [3] -> [B,H,W,3] in [0,1]."""
    return (rgb + (1.0 - alpha)[..., None] * background).clamp(0.0, 1.0)


def evaluation_masks(frames, labels_path) -> tuple[np.ndarray, str]:
    """uint8 masks [T,H,W]: the ground truth's when the frames carry it, else the labels'; and which ("gt" | "labels")."""
    if frames.gt is not None and frames.gt.masks is not None:
        return frames.gt.masks, "gt"
    labels, _ = read_group(labels_path)
    return labels["masks"], "labels"


class _Renderer:
    """The frozen variant's image at given poses: rgb (premultiplied) [B,H,W,3] and coverage [B,H,W],
    differentiable in the poses."""

    def __init__(self, kind: str, paths: dict, name: str, device):
        self.variant = load_variant("njf", paths, name=name, device=device)
        self.gaussians = None
        if kind == "gaussians":
            self.gaussians = load_gaussians(paths["gaussians"], self.variant.model).eval().requires_grad_(False)

    def __call__(self, rot, trans, K, w2c, H, W, posed=None, held=None):
        """posed (optional): the variant's world vertices [B,N,3] at (rot, trans), when already computed;
        held (optional, Gaussians): appearance(...) of the same frames, reused (GaussianModel's `held`)."""
        posed = self.variant.posed(rot, trans) if posed is None else posed
        if self.gaussians is None:
            out = render_mesh(posed, self.variant.faces, K, w2c, H, W, attrs={"rgb": self.variant.colors(posed)})
            return out["rgb"], out["mask"]
        out = render_gaussians(self.gaussians(rot, posed, held=held), K, w2c, H, W,
                               antialiased=self.gaussians.config["antialiased"])
        return out["color"], out["alpha"]

    @torch.no_grad()
    def appearance(self, rot, posed) -> dict | None:
        """The Gaussians' pose-dependent appearance (psi_G's offsets and log-scales, colours) at rotations
        [B,J,3] and posed vertices [B,N,3], to hold; None for mesh colours (they are cheap)."""
        if self.gaussians is None:
            return None
        gs = self.gaussians(rot, posed)
        return {k: gs[k] for k in ("offsets", "log_scales", "colors")}


def refine_rgb(render: _Renderer, frames, ids, rotations, translation, masks, H, W, background, cfg, refinement):
    """Test-time refinement of frames `ids`' poses against their RGB and label mask, the variant frozen.

    Starts from rotations [B,J,3] and translation [B,3] (the variant's refined poses); per frame the loss is
    w_rgb |composite(render) - composite(image, label mask)|_1 + w_mask |alpha - mask|_1 (means over
    pixels), through avatar.eval.refine.refine_poses (its pose priors, chunks and learning rate,
    `refinement` settings), `rgb_iterations` steps at each resolution of `rgb_scales` (fractions of H, W),
    coarse to fine: a sharp texture's loss has a basin about as wide as its pattern, so the coarse levels
    (images and masks area-averaged) bring it within the finer levels' reach. Each level restarts Adam and
    the pose priors at the previous level's poses; `rgb_deformation_every` is refine_poses' deformation_every,
    and the Gaussians' pose-dependent appearance (psi_G, colour field) is held on the same schedule (re-evaluated
    where refine_poses refreshes the shape, at the poses of the time, without gradient).
    masks [B,H,W] in [0,1] (labels). Returns refined (rotations, translation) numpy and info: per level
    (scale, per-frame loss before and after) and loss_before / loss_after, the finest level's.
    """
    dev = masks.device
    f32 = dict(dtype=torch.float32, device=dev)
    w2c = torch.as_tensor(frames.world_to_cam[ids], **f32)
    images = scaled_images(frames.images[ids], H, W, dev).permute(0, 3, 1, 2)  # [B,3,H,W]
    options = {**dict(refinement or {}), "iterations": cfg.rgb_iterations, "deformation_every": cfg.rgb_deformation_every}
    rot, trans = np.asarray(rotations, np.float32), np.asarray(translation, np.float32)
    levels = []
    for scale in cfg.rgb_scales:
        h, w = max(int(round(H * scale)), 1), max(int(round(W * scale)), 1)
        K = torch.as_tensor(scale_intrinsics(frames.K[ids], (frames.H, frames.W), (h, w)), **f32)
        m = F.interpolate(masks[:, None], size=(h, w), mode="area")[:, 0]  # [B,h,w]
        rgb = F.interpolate(images, size=(h, w), mode="area").permute(0, 2, 3, 1)  # [B,h,w,3]
        target = composite(rgb * m[..., None], m, background)
        normals = torch.zeros(len(ids), h, w, 3, **f32)  # unused: frame_loss replaces the mask and normal terms

        held = [None]  # this level's Gaussian appearance, refreshed on refine_poses' deformation schedule

        def frame_loss(posed, rot, trans, rows, refresh, K=K, m=m, target=target, h=h, w=w, held=held):  # [b]
            if cfg.rgb_deformation_every > 0 and refresh:
                held[0] = render.appearance(rot.detach(), posed.detach())
            app = held[0] if cfg.rgb_deformation_every > 0 else None
            out, alpha = render(rot, trans, K[rows], w2c[rows], h, w, posed=posed, held=app)
            pred = composite(out, alpha, background)
            return (cfg.refine_w_rgb * (pred - target[rows]).abs().mean((1, 2, 3))
                    + cfg.refine_w_mask * (alpha - m[rows]).abs().mean((1, 2)))

        rot, trans, step = refine_poses(render.variant, rot, trans, K, w2c, m, normals, options=options,
                                        progress=f"refine rgb {render.variant.name} x{scale:g}", frame_loss=frame_loss)
        levels.append({"scale": float(scale), **step})
    return rot, trans, {"levels": levels, "loss_before": levels[-1]["loss_before"],
                        "loss_after": levels[-1]["loss_after"]}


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

    if kind not in KINDS:
        raise ValueError(f"evaluate_rendering ({variant}): kind must be one of {KINDS}, got {kind!r}")
    cfg = RenderingConfig.from_dict(options)
    device = get_device()
    frames = read_frames(frames_path, gt=True)
    masks_np, mask_source = evaluation_masks(frames, labels_path)
    # ours: the train rows are the train poses corrected with the Gaussians
    rotations, translation = variant_poses(frames, poses_path, variant_paths.get("train_poses") or None)
    rotations, translation = rotations.copy(), translation.copy()
    render = _Renderer(kind, variant_paths, variant, device)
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
    if cfg.rgb_iterations > 0 and len(test):
        labels, _ = read_group(labels_path)
        label_masks = scaled_images(labels["masks"][test][..., None].repeat(3, -1), H, W, device)[..., 0]
        rot, trans, info = refine_rgb(render, frames, test, rotations[test], translation[test], label_masks, H, W, bg,
                                      cfg, refinement)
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
