"""Stage fit_body_shape: the template's body shape fitted to the train frames before the canonical fit.

The Anny template is a function of six phenotype values (gender, age, muscle, weight, height,
proportions; avatar.body.template.anny_rest_shape, differentiable). This stage fits them, a global
scale s and per-frame root translation corrections to the train frames' masks and normals, with the
input rotations held fixed:

    posed_t = s * LBS(v(p), w, R_t, 0, j(p)) + t_t + dt_t

(LBS is linear in the rest positions, so scaling the rest body and its joints scales the posed body
about the origin; the feet stay at y = 0.) The scale is first chosen by a grid search on silhouette
IoU over a few train frames (all candidates from one posed body), then everything is refined with
Adam through the differentiable renderer (by default every train frame each step, the rates falling
to 0). Rest joints and skin weights follow the shaped body: the outputs are Anny's own template at
the fitted phenotype, scaled by s.

Test frames are never read: only split["train"] frames' labels enter the fit.
"""

import dataclasses
import json
import logging
from pathlib import Path

import numpy as np
import torch

from avatar.body.lbs import lbs
from avatar.body.rig import read_rig, read_rig_attrs, write_rig
from avatar.body.template import DEFAULT_PHENOTYPE_LABELS, anny_rest_shape, build_anny_template, resolve_phenotype
from avatar.device import get_device
from avatar.io.atomic import atomic_path
from avatar.io.frames import read_frames
from avatar.io.ply import read_ply, write_ply
from avatar.render.mesh import render_mesh
from avatar.train.losses import mask_loss, normal_loss, normal_weights
from avatar.train.loop import Loop, Steps, draw
from avatar.train.schedule import LR_SCHEDULES
from avatar.train.targets import load_targets
from avatar.settings import settings_from_dict

log = logging.getLogger(__name__)


@dataclasses.dataclass
class ShapeConfig:
    """Settings of the body-shape fit (config key `body_shape`)."""

    iterations: int = 100
    """Adam steps after the scale grid search; 0 keeps the grid's scale."""
    batch_frames: int = 0
    """Train frames rendered per step; 0 renders every train frame (full-batch descent: each step
    descends one fixed loss, so the fit settles where the loss does, not where the last batches led)."""
    lr_shape: float = 0.03
    """Adam learning rate of the phenotype logits and the log scale."""
    lr_trans: float = 0.003
    """Adam learning rate of the root translation corrections (metres)."""
    lr_schedule: str = "cosine"
    """Schedule of both learning rates (avatar.train.schedule): "constant", "linear" or "cosine"."""
    adam_eps: float = 1e-4
    """Adam's epsilon: large enough that the loss's flat directions (scale against phenotype) step by their
    gradient, not by the full rate (Adam's usual 1e-8 lets a tiny label change steer them)."""
    w_mask: float = 1.0
    """Weight of the L1 silhouette loss."""
    w_normal: float = 0.5
    """Weight of the normal loss, times the labels' own recommended weight (a prior gets less)."""
    w_trans: float = 10.0
    """Weight of the L2 prior on the translation corrections (metres squared)."""
    w_phenotype: float = 0.01
    """Weight of the L2 prior that keeps the phenotype near the template's."""
    scale_min: float = 0.6
    """Smallest global scale of the grid search."""
    scale_max: float = 1.4
    """Largest global scale of the grid search."""
    scale_candidates: int = 33
    """Number of scales tried by the grid search (evenly spaced)."""
    grid_frames: int = 8
    """Train frames (evenly spaced) the grid search scores."""
    resolution_scale: float = 0.5
    """Render and compare at this fraction of the frame resolution."""
    checkpoint_every: int = 25
    """Save a resumable checkpoint every this many steps."""
    log_every: int = 10
    """Record the loss curve every this many steps."""
    seed: int = 0
    """Seed for mini-batch sampling."""

    @classmethod
    def from_dict(cls, d: dict | None) -> "ShapeConfig":
        cfg = settings_from_dict(cls, d, "body_shape")
        if cfg.lr_schedule not in LR_SCHEDULES:
            raise ValueError(f"body_shape: lr_schedule must be one of {LR_SCHEDULES}, got {cfg.lr_schedule!r}")
        if not 0 < cfg.scale_min <= cfg.scale_max or cfg.scale_candidates < 1:
            raise ValueError(f"body_shape: need 0 < scale_min <= scale_max and scale_candidates >= 1, got {d}")
        return cfg


def _lower(label: str) -> float:
    return -1.0 / 3.0 if label == "age" else 0.0


def phenotype_from_logits(z: torch.Tensor) -> dict[str, torch.Tensor]:
    """Six logits [6] -> Anny labels in their ranges (age in [-1/3, 1], the rest in [0, 1]), each [1]."""
    return {k: (_lower(k) + (1.0 - _lower(k)) * torch.sigmoid(z[i]))[None] for i, k in enumerate(DEFAULT_PHENOTYPE_LABELS)}


def logits_from_phenotype(phen: dict[str, float]) -> torch.Tensor:
    """Inverse of phenotype_from_logits: [6] float64 (values clipped off the range ends)."""
    u = [(phen[k] - _lower(k)) / (1.0 - _lower(k)) for k in DEFAULT_PHENOTYPE_LABELS]
    u = torch.as_tensor(u, dtype=torch.float64).clamp(1e-3, 1 - 1e-3)
    return torch.log(u) - torch.log1p(-u)


def silhouette_iou(rendered: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """IoU per view of masks [...,H,W] (> 0.5 is inside) -> [...]."""
    a, b = rendered > 0.5, target > 0.5
    return (a & b).sum((-1, -2)) / (a | b).sum((-1, -2)).clamp_min(1)


def grid_scale(posed0, trans, faces, K, w2c, masks, H, W, scales) -> tuple[float, list[float]]:
    """Best global scale by mean silhouette IoU: posed0 [F,N,3] unscaled bodies (no translation), trans [F,3],
    K [F,3,3], w2c [F,4,4], masks [F,H,W], scales [S] -> (best scale, IoU per scale)."""
    ious = []
    with torch.no_grad():
        for s in scales:  # one render of F views per candidate
            out = render_mesh(s * posed0 + trans[:, None], faces, K, w2c, H, W, antialias=False)
            ious.append(float(silhouette_iou(out["mask"], masks).mean()))
    return float(scales[int(np.argmax(ious))]), ious


class ShapeModel(torch.nn.Module):
    """The optimised quantities: phenotype logits, log global scale, per-frame translation corrections."""

    def __init__(self, phen0: dict[str, float], scale0: float, n_frames: int):
        super().__init__()
        self.logits = torch.nn.Parameter(logits_from_phenotype(phen0))
        self.log_scale = torch.nn.Parameter(torch.tensor(float(np.log(scale0)), dtype=torch.float64))
        self.d_trans = torch.nn.Parameter(torch.zeros(n_frames, 3))

    def phenotype(self) -> dict[str, torch.Tensor]:
        return phenotype_from_logits(self.logits)

    def scale(self) -> torch.Tensor:
        return self.log_scale.exp()


def batch_ids(train: np.ndarray, batch_frames: int, seed: int, iteration: int) -> np.ndarray:
    """Train frame ids of one step: all of them (batch_frames 0 or >= the count), else a draw seeded by
    (seed, iteration), so a resumed run draws the same batches."""
    if batch_frames <= 0 or batch_frames >= len(train):
        return train
    return train[draw(len(train), batch_frames, seed, iteration)]


@dataclasses.dataclass
class ShapeData:
    """fit_body_shape's tensors on the device: every frame's targets (masks [T,H,W], normals [T,H,W,3], K [T,3,3],
    world_to_cam [T,4,4]) and input poses (rot0 [T,J,3], trans0 [T,3]), the template's faces [F,3], skin
    weights [N,J] and parents [J]."""

    masks: torch.Tensor
    normals: torch.Tensor
    K: torch.Tensor
    normal_weight: float
    w2c: torch.Tensor
    rot0: torch.Tensor
    trans0: torch.Tensor
    faces: torch.Tensor
    weights: torch.Tensor
    parents: torch.Tensor

    def posed_unscaled(self, phen: dict, ids: torch.Tensor) -> torch.Tensor:
        """Anny's body at phenotype `phen` ({label: [1]}) posed at frames ids [B]: [B,N,3], no scale or translation."""
        device = self.faces.device
        v, j = anny_rest_shape({k: p.to(device) for k, p in phen.items()})
        zero = torch.zeros(len(ids), 3, device=device)
        return lbs(v[0].float(), self.weights, self.rot0[ids], zero, j[0].float(), self.parents)

    def iou(self, posed: torch.Tensor, ids: torch.Tensor) -> float:
        """Mean silhouette IoU of bodies posed [B,N,3] (world) at frames ids [B] against their masks."""
        H, W = self.masks.shape[1:]
        out = render_mesh(posed, self.faces, self.K[ids], self.w2c[ids], H, W, antialias=False)
        return float(silhouette_iou(out["mask"], self.masks[ids]).mean())


class ShapeSteps(Steps):
    """fit_body_shape's Adam steps: the batch's bodies at the model's phenotype and scale, rendered against the labels."""

    show = {"scale": ".3f"}

    def __init__(self, cfg: ShapeConfig, data: ShapeData, model: ShapeModel, opt, train: np.ndarray):
        self.cfg, self.data, self.model, self.train = cfg, data, model, train
        self.optimisers, self.rates = [opt], [(cfg.lr_shape, cfg.lr_trans)]
        self.logit0 = model.logits.detach().clone()

    def terms(self, iteration: int) -> dict[str, torch.Tensor]:
        cfg, d, model = self.cfg, self.data, self.model
        H, W = d.masks.shape[1:]
        ids = torch.as_tensor(batch_ids(self.train, cfg.batch_frames, cfg.seed, iteration), device=d.faces.device)
        posed = model.scale().float() * d.posed_unscaled(model.phenotype(), ids) + (d.trans0[ids] + model.d_trans[ids])[:, None]
        out = render_mesh(posed, d.faces, d.K[ids], d.w2c[ids], H, W)
        valid = normal_weights(out["mask"], d.masks[ids])
        return {
            "mask": cfg.w_mask * mask_loss(out["mask"], d.masks[ids]),
            "normal": cfg.w_normal * d.normal_weight * normal_loss(out["normals"], d.normals[ids], valid),
            "trans": cfg.w_trans * model.d_trans[ids].pow(2).sum(-1).mean(),
            "phenotype": cfg.w_phenotype * (torch.sigmoid(model.logits) - torch.sigmoid(self.logit0)).pow(2).sum().float(),
        }

    def save(self) -> dict:
        return {"model": self.model.state_dict(), "opt": self.optimisers[0].state_dict()}

    def row(self) -> dict:
        return {"scale": self.model.scale().item()}


def _check_template(mesh_path, rig_path, verts: np.ndarray) -> dict[str, float]:
    """The template's phenotype from its rig provenance; raises when it is not an Anny template."""
    prov = read_rig_attrs(rig_path).get("provenance", {})
    if prov.get("source") != "anny":
        raise ValueError(f"{rig_path}: fit_body_shape needs the Anny template (provenance source 'anny'), "
                         f"got {prov.get('source')!r}")
    phen = resolve_phenotype(prov.get("phenotype"))
    extra = sorted(set(phen) - set(DEFAULT_PHENOTYPE_LABELS))
    if extra:
        raise ValueError(f"{rig_path}: fit_body_shape fits the six default phenotype labels; the template also sets {extra}")
    n = build_anny_template(phen).verts.shape[0]
    if verts.shape[0] != n:
        raise ValueError(f"{mesh_path}: {verts.shape[0]} vertices, but the Anny body of its phenotype has {n}")
    return phen


def fit_body_shape(frames_path, labels_path, mesh_path, rig_path, outputs: dict, options: dict | None = None) -> dict:
    """Fit phenotype, global scale and root translations; write outputs mesh (shaped.ply), rig
    (shaped_rig.zarr) and report (shape_report.json); outputs["checkpoint"] (.pt) is kept for resuming."""
    cfg = ShapeConfig.from_dict(options)
    device = get_device()
    frames = read_frames(frames_path, gt=False)
    train = np.asarray(frames.split["train"], dtype=np.int64)
    masks, normals, K, normal_weight = load_targets(labels_path, frames, cfg.resolution_scale, device)
    H, Wd = masks.shape[1:]
    t_verts, t_faces = read_ply(mesh_path)
    rig = read_rig(rig_path)
    if frames.J != rig.num_joints:
        raise ValueError(f"{frames_path}: poses have {frames.J} joints but {rig_path} has {rig.num_joints}")
    phen0 = _check_template(mesh_path, rig_path, t_verts)
    f32 = dict(dtype=torch.float32, device=device)
    data = ShapeData(masks, normals, K, normal_weight, torch.as_tensor(frames.world_to_cam, **f32),
                     torch.as_tensor(frames.rotations, **f32), torch.as_tensor(frames.translation, **f32),
                     torch.as_tensor(t_faces, device=device), torch.as_tensor(rig.weights, **f32),
                     torch.as_tensor(rig.parents, device=device))

    # Scale grid on the template's own phenotype.
    gids = torch.as_tensor(train[np.unique(np.linspace(0, len(train) - 1, min(cfg.grid_frames, len(train))).round().astype(int))], device=device)
    phen0_t = {k: torch.tensor([v], dtype=torch.float64) for k, v in phen0.items()}
    with torch.no_grad():
        posed0 = data.posed_unscaled(phen0_t, gids)
    scales = np.linspace(cfg.scale_min, cfg.scale_max, cfg.scale_candidates)
    scale0, grid_ious = grid_scale(posed0, data.trans0[gids], data.faces, K[gids], data.w2c[gids], masks[gids], H, Wd, scales)
    iou_before = data.iou(posed0 + data.trans0[gids][:, None], gids)
    log.info("scale grid: best %.3f (IoU %.3f; template IoU at scale 1: %.3f)", scale0, max(grid_ious), iou_before)

    model = ShapeModel(phen0, scale0, frames.T).to(device)
    opt = torch.optim.Adam([{"params": [model.logits, model.log_scale], "lr": cfg.lr_shape},
                            {"params": [model.d_trans], "lr": cfg.lr_trans}], eps=cfg.adam_eps)
    steps = ShapeSteps(cfg, data, model, opt, train)  # before resuming: its phenotype prior is the template's
    loop = Loop("fit_body_shape", cfg, outputs["checkpoint"],
                {"frames": frames_path, "labels": labels_path, "mesh": mesh_path, "rig": rig_path})
    state = loop.resume()
    if state is not None:
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["opt"])
    loop.run(steps)

    with torch.no_grad():
        phen = {k: float(v) for k, v in model.phenotype().items()}
        scale = float(model.scale())
        posed = scale * data.posed_unscaled(model.phenotype(), gids) + (data.trans0[gids] + model.d_trans[gids])[:, None]
        iou_after = data.iou(posed, gids)
        d_trans = model.d_trans[torch.as_tensor(train, device=device)].cpu().numpy()
    shaped = build_anny_template(phen)  # Anny's own body, joints and weights at the fitted phenotype
    verts = shaped.verts * np.float32(scale)
    report = {
        "phenotype": phen, "template_phenotype": phen0, "global_scale": scale, "grid_scale": scale0,
        "height_m": float(verts[:, 1].max() - verts[:, 1].min()),
        "template_height_m": float(t_verts[:, 1].max() - t_verts[:, 1].min()),
        "train_frames": int(len(train)), "iterations": cfg.iterations,
        "silhouette_iou_template": iou_before, "silhouette_iou_shaped": iou_after,
        "translation_correction_cm_mean": float(100 * np.linalg.norm(d_trans, axis=1).mean()),
        "translation_correction_m": {str(int(t)): d_trans[i].tolist() for i, t in enumerate(train)},
        "final_loss": loop.final_loss,
    }
    log.info("shape report: %s", json.dumps({k: v for k, v in report.items() if k != "translation_correction_m"}))
    write_shaped(outputs, shaped, scale, report, {"config": dataclasses.asdict(cfg), "template": str(mesh_path)})
    loop.finish()
    return report


def write_shaped(outputs: dict, shaped, scale: float, report: dict, provenance: dict) -> None:
    """The shaped template (Anny's body `shaped` scaled by `scale`) -> outputs mesh and rig, and the report."""
    rig_out = dataclasses.replace(shaped.rig, rest_joints=shaped.rig.rest_joints * np.float32(scale))
    provenance = {**shaped.provenance, "stage": "fit_body_shape", "global_scale": scale, **provenance}
    write_ply(outputs["mesh"], shaped.verts * np.float32(scale), shaped.faces)
    write_rig(outputs["rig"], rig_out, attrs={"provenance": provenance})
    with atomic_path(outputs["report"]) as tmp:
        Path(tmp).write_text(json.dumps(report, indent=2))
