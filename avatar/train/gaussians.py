"""Stage train_gaussians: face-anchored 3D Gaussians on the frozen njf_fine geometry (paper Sec. 3.3, eq. 8).

Per train frame t (pose theta_t from poses_path: align_train_poses' aligned_poses.zarr in the workflow,
the fitted train poses aligned against the RGB) the frozen njf_fine model's canonical shape at theta_t
(Jacobian field and Poisson solve) is computed once (the geometry does not train here) and posed by its
LBS at the frame's CORRECTED pose: per-train-frame corrections d_rot, d_trans (TrainPoses,
avatar.reconstruction.poses' parameterisation, L2 priors w_pose, w_trans) learned with the Gaussians by their own
Adam (lr_pose; only the batch's frames step). Fitted train poses are still a few degrees off per joint,
and a centimetre-scale texture learned from frames that disagree by that much is averaged away; the
corrections, learned against the RGB (and through the flow map, the residual flow), keep it
(docs/notes/2026-12-25-gaussians.md). The corrected poses are written to `outputs["poses"]` and drive `ours` on the
train frames (evaluate_rendering's train_poses); the geometry rows stay njf_fine's. The
GaussianModel (avatar.models.gaussians) puts one Gaussian on each face and the rasteriser
(avatar.render.gaussians) renders colour, alpha and the flow map. The loss L_GS (eq. 8, the paper's
GS column) on pairs of consecutive train frames (t-1, t):

    w_rgb L1 + w_ssim D-SSIM + w_lpips LPIPS                 images over a random background colour per
                                                              frame and step (label mask)
    + w_mask mean |alpha - mask|                              coverage against the label mask (not in the
                                                              paper's table: keeps the interior opaque)
    + w_scale mean s^2 + w_offset mean o^2                    psi_G's log-scale changes and face-frame offsets
    + w_scale_lap mean|U s|^2 + w_offset_lap mean|U o|^2      U: the umbrella dual Laplacian (face adjacency)
    + w_residual |W - stopgrad(W + dW)|_1                     W: each Gaussian's projected displacement
                                                              t-1 -> t alpha-blended on frame t-1's grid,
                                                              dW from ResidualFlow (as the mesh stage)
    + w_pose mean |d_rot|^2 + w_trans mean |d_trans|^2        the batch's pose corrections (summed over
                                                              joints / components)

Normalisation as in the NJF stages (avatar.train.njf), the scale the paper's weights assume: every
regulariser is a mean over its entries (Gaussians, components, frames), and the flows are in normalised
image coordinates ([-1, 1] across the image), so w_residual means the same at any resolution.

Geometry frozen (documented choice): `ours` keeps njf_fine's geometry exactly, so its geometry
rows are njf_fine's and only appearance is compared; the stage is also far cheaper (no Poisson solve
per step; the pose dependence of the shape is held at the input pose, as test-time refinement's
deformation_every holds it). Only train frames are read (read_frames(gt=False), split["train"]); batches depend only on
(seed, iteration), so a killed and resumed run equals an uninterrupted one.
"""

import dataclasses
import json
import logging
from pathlib import Path

import numpy as np
import torch
from torch import nn

from avatar.body.rig import read_rig
from avatar.device import get_device
from avatar.geometry.operators import dual_laplacian, to_torch_sparse, umbrella
from avatar.io.atomic import atomic_path
from avatar.io.frames import open_frames, read_frames
from avatar.io.gaussian_ply import write_gaussian_ply
from avatar.io.ply import read_ply
from avatar.io.poses import variant_poses
from avatar.io.store import write_group
from avatar.labels.residual import ResidualFlow
from avatar.models.gaussians import GaussianModel, load_gaussians, save_gaussians
from avatar.models.njf import load_njf
from avatar.render.gaussians import render_gaussians
from avatar.render.image import dssim_loss, load_lpips, lpips_loss, lpips_unavailable_reason
from avatar.settings import settings_from_dict
from avatar.train.loop import Loop, Steps, step_rng
from avatar.train.losses import laplacian_loss, masked_rgb, projected_flow, residual_flow_loss, rgb_l1_loss
from avatar.reconstruction.frames import consecutive_pairs, scaled_images
from avatar.train.njf import sample_pairs
from avatar.reconstruction.poses import bone_axes, corrected_joints, corrected_rotations, step_frozen
from avatar.train.targets import load_targets

log = logging.getLogger(__name__)

TERMS = ("rgb", "ssim", "lpips", "mask", "scale", "offset", "scale_lap", "offset_lap", "residual", "pose")


@dataclasses.dataclass
class GaussianConfig:
    """Settings of train_gaussians (config key `gaussians`). Loss weights: the paper's GS column."""

    iterations: int = 100
    """Optimisation steps (one mini-batch of consecutive train-frame pairs each)."""
    batch_pairs: int = 1
    """Pairs (t-1, t) of consecutive train frames per step (2 frames rendered per pair)."""
    lr: float = 5e-3
    """Adam learning rate of psi_G and the colour field."""
    lr_triplane: float = 5e-2
    """Adam learning rate of the appearance tri-plane features."""
    lr_opacity: float = 0.03
    """Adam learning rate of the opacity logits."""
    lr_inset: float = 0.03
    """Adam learning rate of the layer's inset below the mesh surface (face sizes; 0 = the layer stays on it)."""
    hidden: int = 64
    """Hidden width of psi_G."""
    opacity: float = 0.99
    """Initial opacity of every Gaussian."""
    thickness: float = 0.1
    """Initial normal-direction scale as a fraction of the face's in-plane scales."""
    size: float = 1.5
    """Initial in-plane scales as a fraction of the face's (the triangle's second moments)."""
    supersample: int = 2
    """Samples per pixel side the Gaussians are rendered with and averaged, in training and wherever they are
    drawn (1 = one at each pixel centre): the 0.3 px^2 dilation then acts at the samples' size."""
    antialiased: bool = True
    """Render with the opacity-compensated low-pass filter (Mip-Splatting, gsplat's "antialiased" mode):
    sub-pixel Gaussians do not grow to the dilation's size, so silhouettes stay as sharp as the mesh's."""
    upsample: int = 2
    """Refinement factor of the appearance tri-planes copied from njf_fine (1 = their resolution)."""
    w_rgb: float = 10.0
    """RGB L1 weight (paper 10)."""
    w_ssim: float = 2.0
    """D-SSIM weight (paper 2)."""
    w_lpips: float = 2.0
    """LPIPS weight (paper 2); 0 with one warning when the AlexNet weights are not on the machine."""
    w_mask: float = 10.0
    """Weight of the coverage term: mean |alpha - label mask|_1 over the rendered train frames (0 = off):
    opaque splats inside the silhouette, whatever the background colour."""
    w_scale: float = 10.0
    """L2 weight on psi_G's log-scale changes s, a mean over entries (paper 10)."""
    w_offset: float = 1.0
    """L2 weight on psi_G's offsets o, in face sizes, a mean over entries (paper 1)."""
    w_scale_lap: float = 5000.0
    """Weight of the umbrella dual Laplacian of s, squared and averaged over entries (paper 5000)."""
    w_offset_lap: float = 10.0
    """Weight of the umbrella dual Laplacian of o, squared and averaged over entries (paper 10)."""
    w_residual: float = 20.0
    """Residual flow weight on the Gaussian flow map (paper 20); flows in normalised image coordinates."""
    residual_backend: str = "opencv_dis"
    """Residual flow estimator when no WAFT model is configured: "opencv_dis" or "opencv_farneback"."""
    resolution_scale: float = 1.0
    """Render and compare at this fraction of the frame resolution."""
    lr_pose: float = 3e-3
    """Adam learning rate of per-train-frame pose corrections learned with the Gaussians (radians, metres;
    0 = the train poses as given)."""
    w_pose: float = 1.0
    """L2 prior on those rotation corrections (radians squared, summed over joints, mean over frames)."""
    w_trans: float = 10.0
    """L2 prior on those translation corrections (metres squared, mean over frames)."""
    pose_joints: str = "all"
    """Joints whose train rotations are corrected: "root", "major" or "all" (avatar.reconstruction.poses)."""
    checkpoint_every: int = 50
    """Save a resumable checkpoint every this many steps."""
    log_every: int = 10
    """Record the loss curve every this many steps."""
    seed: int = 0
    """Seed of the pair sampling."""

    @classmethod
    def from_dict(cls, d: dict | None) -> "GaussianConfig":
        return settings_from_dict(cls, d, "gaussians")


def load_geometry(njf_model, mesh_path, rig_path, device):
    """The frozen njf_fine model on its canonical fine mesh and rig."""
    verts, faces = read_ply(mesh_path)
    return load_njf(njf_model, verts, faces, read_rig(rig_path), device=device)


class TrainPoses(nn.Module):
    """Per-train-frame pose corrections around the input poses (avatar.reconstruction.poses' parameterisation:
    rotations [T',J,3], translation [T',3]; corrected joints per `joints`, "root" | "major" | "all")."""

    def __init__(self, rotations: torch.Tensor, translation: torch.Tensor, rig, joints: str = "all"):
        super().__init__()
        f32 = dict(dtype=torch.float32, device=rotations.device)
        self.register_buffer("rot0", rotations)
        self.register_buffer("trans0", translation)
        self.register_buffer("mask", torch.as_tensor(corrected_joints(rig, joints), **f32)[:, None])  # [J,1]
        self.register_buffer("axes", torch.as_tensor(bone_axes(rig), **f32))  # [J,3]
        self.d_rot = nn.Parameter(torch.zeros_like(rotations))
        self.d_trans = nn.Parameter(torch.zeros_like(translation))

    def forward(self, ids: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Corrected poses of rows ids [b]: rotations [b,J,3], translation [b,3]."""
        rot = corrected_rotations(self.rot0[ids], self.d_rot[ids], self.mask, self.axes)
        return rot, self.trans0[ids] + self.d_trans[ids]

    def prior(self, ids: torch.Tensor, w_pose: float, w_trans: float) -> torch.Tensor:
        """w_pose |d_rot|^2 (summed over joints) + w_trans |d_trans|^2, means over the rows ids."""
        return w_pose * self.d_rot[ids].pow(2).sum((1, 2)).mean() + w_trans * self.d_trans[ids].pow(2).sum(1).mean()


class GaussianTrainer:
    """Data and loss of the stage; `step(pairs)` is one differentiable evaluation of L_GS.

    images [T',H,W,3] in [0,1], masks [T',H,W], K [T',3,3], w2c [T',4,4]: the train frames' rows at the
    training resolution; shape [T',N,3]: the frozen model's canonical shape at each frame's input pose
    (NJFModel.deform, held), posed by the njf skinning at the TrainPoses' corrected poses `poses`.
    """

    def __init__(self, model: GaussianModel, cfg: GaussianConfig, images, masks, K, w2c, shape, poses: TrainPoses,
                 residual: ResidualFlow | None, lpips_model=None):
        self.model, self.cfg = model, cfg
        self.images, self.masks, self.K, self.w2c, self.shape, self.poses = images, masks, K, w2c, shape, poses
        self.residual, self.lpips = residual, lpips_model
        self.H, self.W = masks.shape[1:]
        dev = model.faces.device
        # The umbrella dual Laplacian (a face minus its neighbours' mean), each regulariser a mean over its
        # entries: the NJF stages' normalisation (avatar.train.njf), which the paper's weights assume.
        self.dual = to_torch_sparse(umbrella(dual_laplacian(model.faces.cpu().numpy())), device=dev)
        # Residual flow in normalised image coordinates ([-1, 1] across the image), as the NJF stages.
        self.flow_unit = torch.tensor([2.0 / self.W, 2.0 / self.H], device=dev)
        self.weights = {t: getattr(cfg, f"w_{t}") for t in TERMS}
        if lpips_model is None:
            self.weights["lpips"] = 0.0
        if residual is None:
            self.weights["residual"] = 0.0
        self.weights["pose"] = 1.0  # TrainPoses.prior carries w_pose and w_trans

    def step(self, pairs: torch.Tensor, background: torch.Tensor) -> dict[str, torch.Tensor]:
        """pairs [P,2] rows of the data tensors holding frames (t-1, t), background [2P,3] one colour per
        rendered frame (t-1 frames first) -> weighted loss terms (scalars)."""
        ids = torch.cat([pairs[:, 0], pairs[:, 1]])  # [2P]: all t-1 frames, then all t frames
        P = len(pairs)
        rot, trans = self.poses(ids)
        gs = self.model(rot, self.model.njf.skin(self.shape[ids], rot, trans))
        du = projected_flow(gs["means"][:P], gs["means"][P:], self.K[pairs[:, 0]], self.K[pairs[:, 1]],
                            self.w2c[pairs[:, 0]], self.w2c[pairs[:, 1]])  # [P,F,2]
        flow_attr = torch.cat([du, torch.zeros_like(du)])  # rendered on the t-1 frames only
        out = render_gaussians(gs, self.K[ids], self.w2c[ids], self.H, self.W, attrs=flow_attr, **self.model.drawing)
        bg = background[:, None, None, :]  # [2P,1,1,3]
        rgb = (out["color"] + (1.0 - out["alpha"])[..., None] * bg).clamp(0.0, 1.0)
        m = self.masks[ids][..., None]
        target = masked_rgb(self.images[ids], self.masks[ids]) + (1.0 - m) * bg
        s, o = gs["log_scales"], gs["offsets"]  # [2P,F,3]
        per_face = lambda x: x.permute(1, 0, 2).reshape(x.shape[1], -1)  # noqa: E731  [F, 2P*3]
        terms = {
            "rgb": rgb_l1_loss(rgb, target),
            "ssim": dssim_loss(rgb, target),
            "lpips": lpips_loss(self.lpips, rgb, target) if self.weights["lpips"] > 0 else rgb.sum() * 0.0,
            "mask": (out["alpha"] - self.masks[ids]).abs().mean(),
            "scale": s.pow(2).mean(),
            "offset": o.pow(2).mean(),
            # laplacian_loss sums over its columns: divide by their count for a mean over entries.
            "scale_lap": laplacian_loss(self.dual, per_face(s)) / (3 * len(ids)),
            "offset_lap": laplacian_loss(self.dual, per_face(o)) / (3 * len(ids)),
            "pose": self.poses.prior(ids, self.cfg.w_pose, self.cfg.w_trans),
        }
        if self.weights["residual"] > 0:
            W = out["attrs"][:P]  # [P,H,W,2] on frame t-1's grid
            dW = self.residual.residual_batch(self.images[pairs[:, 0]], self.images[pairs[:, 1]], W.detach())
            fg = (self.masks[pairs[:, 0]] > 0.5) & (out["alpha"][:P].detach() > 0.5)
            unit = self.flow_unit.to(W)  # pixels -> normalised image coordinates
            terms["residual"] = residual_flow_loss(W * unit, dW * unit, fg)
        else:
            terms["residual"] = rgb.sum() * 0.0
        return {k: self.weights[k] * terms[k] for k in TERMS}


def step_backgrounds(n: int, seed: int, iteration: int, device) -> torch.Tensor:
    """n random background colours [n,3] in [0,1] drawn from (seed, iteration) alone. A new colour behind
    every rendered frame makes the coverage match the mask (a fixed black one would let dark regions
    stay half transparent, which shows over any other background)."""
    return torch.as_tensor(step_rng(seed, iteration, 1).random((n, 3)), dtype=torch.float32, device=device)


def canonical_gaussians(model: GaussianModel) -> dict:
    """The Gaussians at the rest pose (zero rotations and translation), as numpy arrays for the PLY."""
    dev = model.faces.device
    J = model.njf.rest_joints.shape[0]
    return posed_gaussians(model, torch.zeros(1, J, 3, device=dev), torch.zeros(1, 3, device=dev))


@torch.no_grad()
def posed_gaussians(model: GaussianModel, rotations: torch.Tensor, translation: torch.Tensor) -> dict:
    """One frame's Gaussians (rotations [1,J,3], translation [1,3]) as numpy: means, quats, scales, opacities, colors."""
    gs = model(rotations, model.posed_mesh(rotations, translation))
    return {"means": gs["means"][0].cpu().numpy(), "quats": gs["quats"][0].cpu().numpy(),
            "scales": gs["scales"][0].cpu().numpy(), "opacities": gs["opacities"].cpu().numpy(),
            "colors": gs["colors"][0].clamp(0, 1).cpu().numpy()}


def write_gaussians_ply(path, gaussians: dict) -> None:
    """posed_gaussians' dict -> the reference 3DGS PLY (avatar.io.gaussian_ply)."""
    write_gaussian_ply(path, gaussians["means"], gaussians["quats"], gaussians["scales"], gaussians["opacities"],
                       gaussians["colors"])


def gaussian_optimisers(model: GaussianModel, poses: TrainPoses, cfg: GaussianConfig):
    """(Adam of the Gaussians: tri-plane features, MLPs, opacity logits, inset, each at its rate; Adam of the
    train pose corrections, or None when lr_pose is 0)."""
    groups = {"planes": [], "opacity": [model.opacity_logit], "mlp": []}
    for n, p in model.named_parameters():
        if p.requires_grad and n not in ("opacity_logit", "inset"):
            groups["planes" if "encoder." in n else "mlp"].append(p)
    opt = torch.optim.Adam([{"params": groups["planes"], "lr": cfg.lr_triplane},
                            {"params": groups["mlp"], "lr": cfg.lr},
                            {"params": groups["opacity"], "lr": cfg.lr_opacity},
                            {"params": [model.inset], "lr": cfg.lr_inset}])
    opt_pose = torch.optim.Adam(poses.parameters(), lr=cfg.lr_pose) if cfg.lr_pose > 0 else None
    return opt, opt_pose


class GaussianSteps(Steps):
    """train_gaussians' steps: a batch of consecutive train-frame pairs (positions [P,2]) over random
    backgrounds through the trainer's L_GS; the pose corrections (opt_pose, or None) step for the batch's frames."""

    show = {"rgb": ".4f"}

    def __init__(self, cfg: GaussianConfig, trainer: GaussianTrainer, pairs: np.ndarray, opt, opt_pose):
        self.cfg, self.trainer, self.pairs, self.opt, self.opt_pose = cfg, trainer, pairs, opt, opt_pose
        self.optimisers = [opt] + ([opt_pose] if opt_pose is not None else [])

    def terms(self, iteration: int) -> dict[str, torch.Tensor]:
        cfg, device = self.cfg, self.trainer.K.device
        self.batch = torch.as_tensor(sample_pairs(self.pairs, cfg.batch_pairs, cfg.seed, iteration), device=device)
        return self.trainer.step(self.batch, step_backgrounds(2 * len(self.batch), cfg.seed, iteration, device))

    def update(self, iteration: int) -> None:
        self.opt.step()
        if self.opt_pose is not None:
            # Only the batch's frames have a gradient: Adam's momentum must not move the others.
            poses = self.trainer.poses
            frozen = np.setdiff1d(np.arange(len(poses.rot0)), self.batch.cpu().numpy())
            step_frozen(self.opt_pose, [poses.d_rot, poses.d_trans], frozen)

    def save(self) -> dict:
        return {"model": self.trainer.model.trainable_state(), "opt": self.opt.state_dict(),
                "poses": self.trainer.poses.state_dict(),
                "opt_pose": self.opt_pose.state_dict() if self.opt_pose is not None else None}

    def load(self, state: dict) -> None:
        """Back to a checkpoint's state (`save`'s entries)."""
        self.trainer.model.load_state_dict(state["model"], strict=False)
        self.opt.load_state_dict(state["opt"])
        self.trainer.poses.load_state_dict(state["poses"])
        if self.opt_pose is not None:
            self.opt_pose.load_state_dict(state["opt_pose"])


def train_gaussians(frames_path, labels_path, njf_model, mesh_path, rig_path, poses_path, outputs: dict,
                    options: dict | None = None, waft_model: str | None = None) -> dict:
    """Train the Gaussians on the train frames; write every artifact named in `outputs`.

    njf_model, mesh_path, rig_path: njf_fine's model.pt and its canonical fine mesh and rig;
    poses_path: the train poses (align_train_poses' aligned_poses.zarr, or canonical/poses.zarr).
    outputs keys: model (model.pt), ply (canonical Gaussians, 3DGS PLY), poses (poses.zarr: every frame,
    the train rows corrected when lr_pose > 0), curves_csv, curves_png, report (report.json), checkpoint
    (kept only while unfinished).
    """
    cfg = GaussianConfig.from_dict(options)
    device = get_device()
    frames = read_frames(frames_path, gt=False)
    train = np.asarray(sorted(int(t) for t in frames.split["train"]), dtype=np.int64)
    masks, _, K, _ = load_targets(labels_path, frames, cfg.resolution_scale, device, train)
    H, W = masks.shape[1:]
    rot_np, trans_np = variant_poses(frames, poses_path)
    pairs = np.searchsorted(train, consecutive_pairs(train))  # [P,2] positions of (t-1, t)
    if len(pairs) == 0:
        raise ValueError(f"{frames_path}: the train split {train[:10].tolist()} has no two consecutive frames")

    njf = load_geometry(njf_model, mesh_path, rig_path, device)
    rotations = torch.as_tensor(rot_np[train], dtype=torch.float32, device=device)
    translation = torch.as_tensor(trans_np[train], dtype=torch.float32, device=device)
    with torch.no_grad():  # the frozen geometry's canonical shape at each train frame's input pose, held
        shape = torch.cat([njf.deform(rotations[a : a + 8]) for a in range(0, len(train), 8)])
    poses = TrainPoses(rotations, translation, read_rig(rig_path), cfg.pose_joints).requires_grad_(cfg.lr_pose > 0)
    torch.manual_seed(cfg.seed)
    model = GaussianModel(njf, hidden=cfg.hidden, opacity=cfg.opacity, thickness=cfg.thickness, upsample=cfg.upsample,
                          size=cfg.size, antialiased=cfg.antialiased, supersample=cfg.supersample)
    lpips_model = load_lpips(device) if cfg.w_lpips > 0 else None
    residual = None
    if cfg.w_residual > 0:
        residual = ResidualFlow("onnx", model=waft_model) if waft_model else ResidualFlow(cfg.residual_backend)
    trainer = GaussianTrainer(
        model, cfg, scaled_images(frames.images[train], H, W, device), masks, K,
        torch.as_tensor(frames.world_to_cam[train], dtype=torch.float32, device=device), shape, poses,
        residual, lpips_model)

    opt, opt_pose = gaussian_optimisers(model, poses, cfg)
    steps = GaussianSteps(cfg, trainer, pairs, opt, opt_pose)
    inputs = {"frames": frames_path, "labels": labels_path, "njf_model": njf_model, "mesh": mesh_path,
              "rig": rig_path, "poses": poses_path}
    if waft_model:
        inputs["waft"] = waft_model
    loop = Loop("train_gaussians", cfg, outputs["checkpoint"], inputs)
    state = loop.resume()
    if state is not None:
        steps.load(state)
    loop.run(steps)

    canonical = canonical_gaussians(model)
    lpips_reason = lpips_unavailable_reason() if cfg.w_lpips > 0 else "weight 0"
    report = {
        "stage": "train_gaussians", "geometry": "frozen njf_fine", "gaussians": int(model.faces.shape[0]),
        "iterations": cfg.iterations, "train_frames": len(train), "pairs": int(len(pairs)), "resolution": [H, W],
        "lpips": "used" if lpips_model is not None else f"off: {lpips_reason}",
        "residual_flow": residual.provenance() if residual is not None else "off",
        "seconds_per_step": loop.seconds_per_step,
        "mean_opacity": float(canonical["opacities"].mean()),
        "inset_face_sizes": model.inset.item(),
        "inset_mm": (model.inset * model.face_size.mean()).item() * 1000.0,
        "train_poses": "corrected with the Gaussians" if opt_pose is not None else "as given",
        "pose_correction_deg": float(torch.rad2deg(poses.d_rot.detach().norm(dim=-1)).mean()),
        "translation_correction_cm": float(100 * poses.d_trans.detach().norm(dim=-1).mean()),
        "final_loss": loop.final_loss,
    }
    log.info("train_gaussians report: %s", json.dumps(report))
    meta = {"config": dataclasses.asdict(cfg), "njf_model": str(njf_model), "mesh": str(mesh_path), "poses": str(poses_path)}
    save_gaussians(outputs["model"], model, meta)
    write_gaussians_ply(outputs["ply"], canonical)
    write_train_poses(outputs["poses"], poses, rot_np, trans_np, train,
                      {"stage": "train_gaussians", "poses": str(poses_path), "config": dataclasses.asdict(cfg)})
    with atomic_path(outputs["report"]) as tmp:
        Path(tmp).write_text(json.dumps(report, indent=2))
    loop.finish(outputs["curves_csv"], outputs["curves_png"])
    return report


def write_train_poses(path, poses: TrainPoses, rotations: np.ndarray, translation: np.ndarray, train: np.ndarray,
                      provenance: dict) -> None:
    """Every frame's poses (rotations [T,J,3], translation [T,3]) with the train rows `train` [n] replaced by
    the corrected ones (`poses`, rows by position in train) -> poses.zarr at `path`."""
    with torch.no_grad():
        rot_fit, trans_fit = poses(torch.arange(len(train), device=poses.rot0.device))
    rotations, translation = rotations.astype(np.float32).copy(), translation.astype(np.float32).copy()
    rotations[train], translation[train] = rot_fit.cpu().numpy(), trans_fit.cpu().numpy()
    write_group(path, {"rotations": rotations, "translation": translation}, attrs={
        "provenance": provenance,
        "layout": "rotations [T,J,3] axis-angle local; translation [T,3] metres; train rows corrected with the "
                  "Gaussians (lr_pose > 0), the others as in the input poses"})


def export_canonical_gaussians(gaussians_model, njf_model, mesh_path, rig_path, out_ply) -> dict:
    """The trained Gaussians at the rest pose as a reference 3DGS PLY. Returns a summary."""
    model = load_gaussians(gaussians_model, load_geometry(njf_model, mesh_path, rig_path, get_device())).eval()
    gaussians = canonical_gaussians(model)
    write_gaussians_ply(out_ply, gaussians)
    log.info("exported %d Gaussians at the rest pose: %s", len(gaussians["means"]), out_ply)
    return {"gaussians": len(gaussians["means"])}


def export_posed_gaussians(gaussians_model, njf_model, mesh_path, rig_path, frames_path, poses_path, frame: int,
                           out_ply, train_poses_path=None) -> dict:
    """The trained Gaussians posed at `frame` as a reference 3DGS PLY, with the poses `ours` is evaluated
    with: poses_path's (the geometry variant's refined poses), their train rows replaced by
    train_poses_path's (train_gaussians' corrected train poses), if given. The frame is checked against
    frames.zarr before anything is loaded or written. Returns a summary."""
    frames = open_frames(frames_path)
    if not 0 <= frame < frames.T:
        raise ValueError(f"gaussians.export_frame: frame {frame} is outside {frames_path}'s {frames.T} frames")
    device = get_device()
    model = load_gaussians(gaussians_model, load_geometry(njf_model, mesh_path, rig_path, device)).eval()
    rot, trans = variant_poses(frames, poses_path, train_poses_path)
    f32 = dict(dtype=torch.float32, device=device)
    posed = posed_gaussians(model, torch.as_tensor(rot[frame : frame + 1], **f32), torch.as_tensor(trans[frame : frame + 1], **f32))
    write_gaussians_ply(out_ply, posed)
    log.info("exported %d Gaussians at frame %d: %s", len(posed["means"]), frame, out_ply)
    return {"gaussians": len(posed["means"]), "frame": frame}
