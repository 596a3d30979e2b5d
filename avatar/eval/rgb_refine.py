"""Pose refinement against RGB: a frozen variant's renderer, coarse-to-fine refinement of poses against
frames' images and label masks, and the stage align_train_poses.

Two uses, one procedure (refine_rgb):
- test time (evaluate_rendering): each variant's test poses, refined against the test frames;
- train time (align_train_poses, before train_gaussians): the train poses the canonical fit left, refined
  with an NJF variant's mesh colours (njf_coarse: the alignment then runs beside train_njf_fine) against
  the train frames, so the Gaussians learn their appearance from frames that agree with the geometry: a
  centimetre-scale texture seen at poses a few degrees off per joint is averaged away; aligned, it stays.
"""

import dataclasses
import logging

import numpy as np
import torch
from torch.nn import functional as F

from avatar.device import get_device
from avatar.eval.refine import refine_poses
from avatar.reconstruction import RENDERED, load_variant
from avatar.io.frames import read_frames
from avatar.io.poses import variant_poses
from avatar.io.store import read_array, write_group
from avatar.io.video import scale_intrinsics
from avatar.render.mesh import render_mesh
from avatar.settings import settings_from_dict
from avatar.render.gaussians import render_gaussians
from avatar.reconstruction.frames import scaled_images

log = logging.getLogger(__name__)


class VariantRenderer:
    """The frozen variant's image at given poses: rgb (premultiplied) [B,H,W,3] and coverage [B,H,W],
    differentiable in the poses. kind "njf": mesh colours from the colour fields (avatar.render.mesh);
    "gaussians": avatar.models.gaussians on the njf model (paths["gaussians"]), avatar.render.gaussians."""

    def __init__(self, kind: str, paths: dict, name: str, device):
        if kind not in RENDERED:
            raise ValueError(f"{name}: renderer kind must be one of {RENDERED}, got {kind!r}")
        self.variant = load_variant(kind, paths, name=name, device=device)
        self.gaussians = getattr(self.variant, "gaussians", None)  # GaussianVariant's

    def __call__(self, rot, trans, K, w2c, H, W, posed=None, held=None):
        """posed (optional): the variant's world vertices [B,N,3] at (rot, trans), when already computed;
        held (optional, Gaussians): appearance(...) of the same frames, reused (GaussianModel's `held`)."""
        posed = self.variant.posed(rot, trans) if posed is None else posed
        if self.gaussians is None:
            out = render_mesh(posed, self.variant.faces, K, w2c, H, W, attrs={"rgb": self.variant.colors(posed)})
            return out["rgb"], out["mask"]
        out = render_gaussians(self.gaussians(rot, posed, held=held), K, w2c, H, W, **self.gaussians.drawing)
        return out["color"], out["alpha"]

    @torch.no_grad()
    def appearance(self, rot, posed) -> dict | None:
        """The Gaussians' pose-dependent appearance (psi_G's offsets and log-scales, colours) at rotations
        [B,J,3] and posed vertices [B,N,3], to hold; None for mesh colours (they are cheap)."""
        if self.gaussians is None:
            return None
        gs = self.gaussians(rot, posed)
        return {k: gs[k] for k in ("offsets", "log_scales", "colors")}


def composite(rgb: torch.Tensor, alpha: torch.Tensor, background: torch.Tensor) -> torch.Tensor:
    """Premultiplied colour [B,H,W,3] and coverage [B,H,W] over a constant background [3] -> [B,H,W,3] in [0,1]."""
    return (rgb + (1.0 - alpha)[..., None] * background).clamp(0.0, 1.0)


def label_masks(labels_path, ids, H: int, W: int, device) -> torch.Tensor:
    """The label masks of frames ids [B] at H x W (area-resampled), floats [B,H,W] in [0,1]."""
    masks = read_array(labels_path, "masks")[ids]  # the masks alone, not the labels' normals
    return scaled_images(masks[..., None].repeat(3, -1), H, W, device)[..., 0]


@torch.no_grad()
def held_shapes(variant, rotations: torch.Tensor, chunk: int = 8) -> torch.Tensor:
    """The variant's canonical shapes [B,N,3] at rotations [B,J,3], evaluated once (`chunk` frames at a time)
    to be held while the poses are refined (refine_rgb's `shapes`)."""
    return torch.cat([variant.deformation(rotations[a : a + chunk]) for a in range(0, len(rotations), chunk)])


def level_steps(iterations, scales, name: str = "refine_rgb: iterations") -> list[int]:
    """Adam steps at each level of `scales`: iterations is one count for every level, or one per level
    (`name` names the setting in the error)."""
    steps = [int(iterations)] * len(scales) if np.ndim(iterations) == 0 else [int(n) for n in iterations]
    if len(steps) != len(scales) or min(steps, default=0) < 0:
        raise ValueError(f"{name} must be a count >= 0 or one per level of {list(scales)}, got {iterations}")
    return steps


def refine_rgb(render: VariantRenderer, frames, ids, rotations, translation, masks, H, W, background, refinement,
               iterations, scales, deformation_every: int = 5, w_rgb: float = 1.0, w_mask: float = 1.0,
               shapes: torch.Tensor | None = None):
    """Refine frames `ids`' poses against their RGB and label mask, the variant frozen.

    Starts from rotations [B,J,3] and translation [B,3]; per frame the loss is
    w_rgb |composite(render) - composite(image, mask)|_1 + w_mask |alpha - mask|_1 (means over pixels),
    through avatar.eval.refine.refine_poses (its pose priors, chunks and learning rate, `refinement`
    settings), `iterations` steps (one count, or one per level) at each resolution of `scales` (fractions of
    H, W), coarse to fine: a sharp texture's loss has a basin about as wide as its pattern, so the coarse
    levels (images and masks area-averaged) bring it within the finer levels' reach. Each level restarts
    Adam and the pose priors at the previous level's poses. `deformation_every` is refine_poses' (the
    pose-dependent shape re-evaluated on that schedule and held in between), and the Gaussians' pose-dependent appearance
    (psi_G, colour field) is held on the same schedule (re-evaluated where refine_poses refreshes the
    shape, at the poses of the time, without gradient). shapes (optional, [B,N,3]): canonical shapes
    held at every step of every level instead (refine_poses' `shapes`).
    masks [B,H,W] in [0,1] (labels). Returns refined (rotations, translation) numpy and info: per level
    (scale, per-frame loss before and after) and loss_before / loss_after, the finest level's.
    """
    dev = masks.device
    f32 = dict(dtype=torch.float32, device=dev)
    w2c = torch.as_tensor(frames.world_to_cam[ids], **f32)
    images = scaled_images(frames.images[ids], H, W, dev).permute(0, 3, 1, 2)  # [B,3,H,W]
    options = {**dict(refinement or {}), "deformation_every": deformation_every}
    rot, trans = np.asarray(rotations, np.float32), np.asarray(translation, np.float32)
    levels = []
    for scale, steps in zip(scales, level_steps(iterations, scales)):
        h, w = max(int(round(H * scale)), 1), max(int(round(W * scale)), 1)
        K = torch.as_tensor(scale_intrinsics(frames.K[ids], (frames.H, frames.W), (h, w)), **f32)
        m = F.interpolate(masks[:, None], size=(h, w), mode="area")[:, 0]  # [B,h,w]
        rgb = F.interpolate(images, size=(h, w), mode="area").permute(0, 2, 3, 1)  # [B,h,w,3]
        target = composite(rgb * m[..., None], m, background)
        normals = torch.zeros(len(ids), h, w, 3, **f32)  # unused: frame_loss replaces the mask and normal terms

        held = [None]  # this level's Gaussian appearance, refreshed on refine_poses' deformation schedule

        def frame_loss(posed, rot, trans, rows, refresh, K=K, m=m, target=target, h=h, w=w, held=held):  # [b]
            if deformation_every > 0 and refresh:
                held[0] = render.appearance(rot.detach(), posed.detach())
            app = held[0] if deformation_every > 0 else None
            out, alpha = render(rot, trans, K[rows], w2c[rows], h, w, posed=posed, held=app)
            pred = composite(out, alpha, background)
            return (w_rgb * (pred - target[rows]).abs().mean((1, 2, 3))
                    + w_mask * (alpha - m[rows]).abs().mean((1, 2)))

        rot, trans, step = refine_poses(render.variant, rot, trans, K, w2c, m, normals,
                                        options={**options, "iterations": steps},
                                        progress=f"refine rgb {render.variant.name} x{scale:g}", frame_loss=frame_loss,
                                        shapes=shapes)
        levels.append({"scale": float(scale), **step})
    return rot, trans, {"levels": levels, "loss_before": levels[-1]["loss_before"],
                        "loss_after": levels[-1]["loss_after"]}


@dataclasses.dataclass
class AlignConfig:
    """Settings of align_train_poses (config key `gaussians.align`)."""

    variant: str = "njf_coarse"
    """The NJF variant (njf.variants) whose frozen mesh colours the frames are compared with."""
    iterations: int = 6
    """Adam steps per chunk of train frames and per level of `scales` (0 = off: the train poses as fitted)."""
    scales: tuple = (0.25, 0.5)
    """Resolutions of the levels (fractions of the frame resolution), coarse to fine."""
    w_rgb: float = 1.0
    """Weight of the composited-RGB L1."""
    w_mask: float = 1.0
    """Weight of the mask L1 (label masks)."""
    background: tuple = (1.0, 1.0, 1.0)
    """Constant RGB (0..1) both the render and the masked frame are composited onto."""

    @classmethod
    def from_dict(cls, d: dict | None) -> "AlignConfig":
        cfg = settings_from_dict(cls, d, "gaussians.align")
        if len(cfg.background) != 3:
            raise ValueError(f"gaussians.align.background must be 3 values in [0, 1], got {cfg.background}")
        if cfg.iterations > 0 and (not cfg.scales or not all(0 < s <= 1 for s in cfg.scales)):
            raise ValueError(f"gaussians.align.scales must be a non-empty list of fractions in (0, 1], got {cfg.scales}")
        return cfg


def align_train_poses(frames_path, labels_path, variant_paths: dict, poses_path, out_poses,
                      options: dict | None = None, refinement: dict | None = None) -> dict:
    """The train poses of poses_path aligned against the train frames' RGB and label masks -> out_poses.

    variant_paths: model, mesh, rig of the frozen NJF variant (`options` variant) whose mesh colours are
    compared with the frames; its canonical shape is evaluated once per train frame at the fitted pose and held
    (as train_gaussians holds it), the poses refined around it by refine_rgb (`options`: AlignConfig;
    learning rate, chunks, joints and priors from `refinement`). Reads frames without ground truth.
    out_poses (poses.zarr, every frame): train rows aligned, the others as in poses_path. Returns a
    summary (frames, per-level mean loss before and after).
    """
    cfg = AlignConfig.from_dict(options)
    variant = cfg.variant
    device = get_device()
    frames = read_frames(frames_path, gt=False)
    rotations, translation = variant_poses(frames, poses_path)
    rotations, translation = rotations.astype(np.float32).copy(), translation.astype(np.float32).copy()
    train = np.sort(np.asarray(frames.split["train"], dtype=np.int64))
    summary = {"variant": variant, "poses": str(poses_path), "aligned_frames": train.tolist() if cfg.iterations else []}
    if cfg.iterations > 0 and len(train):
        render = VariantRenderer("njf", variant_paths, variant, device)
        f32 = dict(dtype=torch.float32, device=device)
        shapes = held_shapes(render.variant, torch.as_tensor(rotations[train], **f32))
        masks = label_masks(labels_path, train, frames.H, frames.W, device)
        rot, trans, info = refine_rgb(render, frames, train, rotations[train], translation[train], masks, frames.H,
                                      frames.W, torch.as_tensor(cfg.background, **f32), refinement, cfg.iterations,
                                      cfg.scales, w_rgb=cfg.w_rgb, w_mask=cfg.w_mask, shapes=shapes)
        rotations[train], translation[train] = rot, trans
        summary["levels"] = [{"scale": lv["scale"], "loss_before": float(np.mean(lv["loss_before"])),
                              "loss_after": float(np.mean(lv["loss_after"]))} for lv in info["levels"]]
        for lv in summary["levels"]:
            log.info("align_train_poses x%g: RGB + mask loss %.4g -> %.4g over %d train frames", lv["scale"],
                     lv["loss_before"], lv["loss_after"], len(train))
    else:
        log.info("align_train_poses: off (iterations 0): the train poses as fitted")
    write_group(out_poses, {"rotations": rotations, "translation": translation}, attrs={
        "provenance": {"stage": "align_train_poses", "variant": variant, "poses": str(poses_path),
                       "config": dataclasses.asdict(cfg), "refinement": dict(refinement or {})},
        "alignment": summary,
        "layout": "rotations [T,J,3] axis-angle local; translation [T,3] metres; train rows aligned against the "
                  "train frames' RGB, the others as in the input poses",
    })
    return summary
