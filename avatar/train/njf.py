"""Stages train_njf_coarse and train_njf_fine: neural Jacobian fields and colour fields (paper Sec. 3.2-3.4).

Per train frame t (pose theta_t from canonical/poses.zarr, the refined train poses):

    J = psi(z, theta_t) -> Phi = screened Poisson(J) -> LBS(Phi, theta_t) -> mesh renderer
    (RGB from the colour fields, normals, mask)

and the loss L_mesh (eq. 7) on pairs of consecutive train frames (t-1, t):

    w_rgb L1 + w_ssim D-SSIM + w_lpips LPIPS             images over a black background (label mask)
    + w_mask |A^ - A|_1 + w_normal (1 - cos) * labels' normal_loss_weight
    + w_residual |W - stopgrad(W + dW)|_1                 W: projected vertex flow t-1 -> t rendered
                                                           on frame t-1's grid (each pixel's surface
                                                           point held fixed: losses.rendered_flow),
                                                           dW from ResidualFlow
    + w_sdf L_SDF(Phi)                                     eq. 12: normals against the initial coarse
                                                           mesh's exact SDF gradient at the rest positions
    + w_reg mean|Phi - V| + w_lap mean|U (Phi - V)|^2     pose-dependent deformation, its smoothness
    + w_color_base mean|U_dual C_b|^2 + w_color mean|U_dual C|^2   colours averaged to faces

Normalisation of the regularisers (the paper gives weights, not definitions): each is a mean over
its entries, as in the ExAvatar code the paper builds on (its LaplacianReg and offset terms): the
Laplacian terms use the umbrella operator (x_i minus the mean of its neighbours, `operators.umbrella`),
squared and averaged over vertices (faces), coordinates (channels) and frames; L_reg averages |Phi - V|
over frames, vertices and coordinates. The paper's weights (5000 / 30000 on the Laplacian) assume this
scale: the combinatorial Laplacian D - A summed over coordinates is about 3 * valence^2 ~ 100 times
larger and, at those weights, would hold Phi at V.

The SDF prior's target normals are the exact SDF gradient of the initial coarse mesh (the normal at the
closest surface point, `sdf.closest_normals`) at this level's rest face centres and vertices, computed
once. The paper samples the gradient at the deformed points; a voxel grid's gradient is blurred over a
voxel, and thin parts (fingers, ears, nose) are thinner than any grid a CPU affords, so a grid prior
disagrees with the mesh's own normals there already at Phi = V and bends those parts towards the blurred
normals. At the rest positions the exact gradient is the initial surface's own normal, so the prior is 0
at Phi = V and penalises only the normals the field turns; deformations are millimetres against
centimetre features, so the closest point at Phi(x) is that of x. Measurements:
docs/notes/2026-12-25-njf-training.md.

The coarse stage trains (E_c, psi_c, psi_b, psi_r) on M_c; the fine stage trains (E_f, psi_f,
psi_b, psi_r) on M_f with E_c frozen (z_f = E_f(x) + E_c(x), eq. 5), starting from the coarse stage's
psi_c, psi_b, psi_r and E_f = 0 (`build_model`), or alone from scratch (njf_no_c2f). With
color_init_steps > 0 its base colours are first fitted to the coarse stage's, carried to the fine
vertices (`carried_base_colors`: read at the new vertices, the coarse field is not what the coarse render
interpolated there). With color_triplane_optimizer "adam" the colour's share of the tri-plane gradient
is stepped per texel apart from the geometry's (`optimisers`, `step_optimisers`).
Only train frames are read (read_frames(gt=False), split["train"]); batches depend only on
(seed, iteration), so a killed and resumed run equals an uninterrupted one.
"""

import contextlib
import dataclasses
import json
import logging
import time
from pathlib import Path

import numpy as np
import torch

from avatar.body.lbs import lbs
from avatar.body.rig import read_rig
from avatar.device import get_device
from avatar.geometry.large_steps import AdamUniform
from avatar.geometry.operators import dual_laplacian, to_torch_sparse, umbrella, uniform_laplacian
from avatar.geometry.sdf import closest_normals, closest_point_weights
from avatar.io.atomic import atomic_path
from avatar.io.frames import read_frames
from avatar.io.ply import read_ply, write_ply
from avatar.io.poses import variant_poses
from avatar.labels.residual import ResidualFlow
from avatar.models.njf import NJFModel, load_njf, save_njf
from avatar.render.image import dssim_loss, load_lpips, lpips_loss, lpips_unavailable_reason
from avatar.reconstruction.frames import consecutive_pairs, scaled_images
from avatar.render.mesh import render_mesh
from avatar.train.loop import Loop, Steps, draw, set_rates
from avatar.train.losses import (deformation_l1_loss, laplacian_loss, mask_loss, masked_rgb, normal_loss, normal_weights,
                                 rendered_flow, residual_flow_loss, rgb_l1_loss, sdf_normal_loss)
from avatar.train.targets import load_targets
from avatar.settings import settings_from_dict

log = logging.getLogger(__name__)

STAGES = ("coarse", "fine")
TRIPLANE_OPTIMIZERS = ("adam_uniform", "adam")
COLOR_TRIPLANE_OPTIMIZERS = ("shared", "adam")
TERMS = ("rgb", "ssim", "lpips", "mask", "normal", "residual", "sdf", "reg", "laplacian", "color_base", "color")


@dataclasses.dataclass
class NJFConfig:
    """Settings of one NJF stage (config keys `njf.coarse` and `njf.fine`; a variant's switches override them).

    Loss weights default to the paper's supplementary table for the coarse stage; `STAGE_DEFAULTS`
    holds the fine stage's. The paper leaves the mask and normal weights unstated: ours are below.
    Sizes and step counts default to the cpu preset (config/config.yaml); config/paper.yaml has the paper's.
    """

    iterations: int = 150
    """Optimisation steps (one mini-batch of consecutive train-frame pairs each)."""
    batch_pairs: int = 1
    """Pairs (t-1, t) of consecutive train frames per step (2 frames rendered per pair)."""
    lr: float = 3e-3
    """Adam learning rate of the MLPs (Jacobian and colour fields)."""
    lr_triplane: float = 3e-2
    """Learning rate of the tri-plane features (see `triplane_optimizer`)."""
    lr_schedule: str = "constant"
    """Learning-rate schedule of both optimisers: "constant", "linear" or "cosine" (both to 0 at the last step)."""
    triplane_optimizer: str = "adam"
    """Optimiser of the tri-plane features: "adam_uniform" (Adam with one second-moment scale per plane
    tensor, avatar.geometry.large_steps.AdamUniform: each texel moves in proportion to its gradient, at
    most lr_triplane per step) or "adam" (torch Adam: every texel with any gradient moves about
    lr_triplane per step, however few faces read it)."""
    color_triplane_optimizer: str = "shared"
    """How the colour's share of the tri-plane gradient (through the colour field's vertex latents) steps:
    "shared" (summed with the geometry's share and stepped by `triplane_optimizer`) or "adam" (stepped apart
    by per-texel torch Adam at lr_triplane, the geometry's share by `triplane_optimizer`): a texture texel's
    evidence is its own pixels, while AdamUniform's one scale per tensor, set by the largest gradient,
    left the fine tri-plane's colour texels almost still."""
    color_init_steps: int = 0
    """A fine stage built on a coarse one first fits its base colours c_b (E_f at lr_triplane, psi_b at lr:
    Adam, L1) to the coarse stage's base colours carried to the fine vertices (`carried_base_colors`) for
    this many steps, before the image steps; 0 = off. The coarse colour field was only seen at the coarse
    vertices; read at the fine mesh's new vertices it is not what the coarse render interpolated there."""
    resolution: int = 64
    """Tri-plane resolution (paper: 64 coarse, 128 fine)."""
    channels: int = 32
    """Tri-plane channels per plane (paper: 32)."""
    hidden: int = 64
    """Hidden width of the Jacobian-field MLPs."""
    color_hidden: int = 64
    """Hidden width of the colour MLPs."""
    screening_weight: float = 5.0
    """Poisson screening weight lambda_Phi (paper: 5 coarse, 1 fine); 0 = plain Poisson (translation pinned)."""
    screen: str = "normalized"
    """Screening matrix S (avatar.geometry.poisson): "normalized" (resolution- and unit-independent), "mass" or "identity"."""
    padding: float = 0.1
    """Tri-plane box padding, as a fraction of the mesh's extent per side."""
    pose_conditioning: str = "local"
    """What each face's Jacobian field reads of the pose code: "local" (the joints that bend its skin, by
    the skinning weights: avatar.models.pose_code.joint_influence) or "global" (all 21 major joints)."""
    lr_pose: float = 1e-2
    """Adam learning rate of the pose-linear head (`pose_rank`; falls with the schedule like `lr`)."""
    pose_rank: int = 0
    """Rank of the Jacobian field's pose-linear head (avatar.models.jacobian_field.PoseBilinear: coefficients
    from the latent times the pose code, added to the MLPs' heads); 0 = none. A fine stage built on a coarse
    one without the head starts its head at its own initialisation (J unchanged at step 0)."""
    w_rgb: float = 10.0
    """RGB L1 weight (paper 10)."""
    w_ssim: float = 2.0
    """D-SSIM (1 - SSIM) weight (paper 2)."""
    w_lpips: float = 2.0
    """LPIPS weight (paper 2); 0 with one warning when the AlexNet weights are not on the machine."""
    w_mask: float = 10.0
    """Mask L1 weight (unstated in the paper; chosen so the silhouette error weighs like the RGB L1)."""
    w_normal: float = 2.0
    """Normal (1 - cos) weight times the labels' normal_loss_weight (unstated in the paper; like D-SSIM)."""
    w_residual: float = 10.0
    """Residual flow weight (paper 10 coarse, 20 fine). The flows are measured in normalised image
    coordinates ([-1, 1] across the image), so the weight means the same at any resolution (in pixels,
    a 2 px error at 128 px weighed as much as 16 px at 1024 px)."""
    w_sdf: float = 1.0
    """SDF normal prior weight (paper 1 coarse, 0.1 fine)."""
    sdf_face: float = 1.0
    """lambda_face inside L_SDF (eq. 12)."""
    sdf_vertex: float = 1.0
    """lambda_vertex inside L_SDF (eq. 12)."""
    w_reg: float = 1.0
    """Weight of L_reg, the mean over frames, vertices and coordinates of |Phi - V| in metres (paper 1)."""
    w_laplacian: float = 5000.0
    """Weight of the Laplacian smoothness of Phi - V: the umbrella operator (a vertex minus its neighbours'
    mean) squared, averaged over vertices, coordinates and frames (paper 5000 coarse, 30000 fine)."""
    w_color_base: float = 1.0
    """Dual-Laplacian weight on the base colours C_b (face umbrella squared, averaged; paper 1 coarse, 0.1 fine)."""
    w_color: float = 1.0
    """Dual-Laplacian weight on the colours C (face umbrella squared, averaged; paper 1 coarse, 0.1 fine)."""
    residual_backend: str = "opencv_dis"
    """Residual flow estimator when no WAFT model is configured: "opencv_dis" or "opencv_farneback"."""
    resolution_scale: float = 0.5
    """Render and compare at this fraction of the frame resolution."""
    checkpoint_every: int = 50
    """Save a resumable checkpoint every this many steps."""
    log_every: int = 10
    """Record the loss curve every this many steps."""
    seed: int = 0
    """Seed of the pair sampling."""

    @classmethod
    def from_dict(cls, d: dict | None, stage: str = "coarse") -> "NJFConfig":
        if stage not in STAGES:
            raise ValueError(f"njf: stage must be one of {STAGES}, got {stage!r}")
        return settings_from_dict(cls, {**STAGE_DEFAULTS[stage], **dict(d or {})}, f"njf.{stage}")


# The fine stage's defaults where they differ from the coarse stage's: the paper's table and Sec. 4.1
# (tri-plane, lambda, loss weights), and the CPU sizes: fewer steps at the learning rates of a long run,
# since the fine stage starts from the coarse stage's networks (Adam's first steps move each parameter by
# about lr whatever its gradient, so the coarse stage's larger rates would scramble the inherited solution).
# The fine tri-plane steps with AdamUniform (each texel by its evidence; per-texel Adam moved every read
# texel by about lr and added high-frequency noise) and both rates fall linearly to 0, so the last
# pairs' residuals do not stay in the weights (docs/notes/2026-12-25-njf-training.md, "Pose dependence and
# the fine stage"). Its colour starts from the coarse render (color_init_steps) and its share of the tri-plane
# gradient steps per texel (color_triplane_optimizer), so the fine tri-plane learns appearance (same note,
# "The fine stage's mesh colours").
STAGE_DEFAULTS = {
    "coarse": {},
    "fine": {"resolution": 128, "screening_weight": 1.0, "w_residual": 20.0, "w_sdf": 0.1, "w_laplacian": 30000.0,
             "w_color_base": 0.1, "w_color": 0.1, "iterations": 60, "lr": 1e-3, "lr_triplane": 1e-2,
             "checkpoint_every": 20, "triplane_optimizer": "adam_uniform", "lr_schedule": "linear",
             "color_triplane_optimizer": "adam", "color_init_steps": 30},
}


@contextlib.contextmanager
def _timed(timer: dict | None, name: str, device: torch.device):
    """Add the wall time of the block to timer[name] (seconds; CUDA synchronised); no-op for None."""
    if timer is None:
        yield
        return
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    t0 = time.perf_counter()
    yield
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    timer[name] = timer.get(name, 0.0) + time.perf_counter() - t0


def sample_pairs(pairs: np.ndarray, n: int, seed: int, iteration: int) -> np.ndarray:
    """n pairs (without repetition when there are enough) drawn from (seed, iteration) alone -> [n,2]."""
    return pairs[draw(len(pairs), n, seed, iteration)]


class Trainer:
    """One NJF stage's data, model and loss; `step(pairs)` is one differentiable evaluation of L_mesh.

    images [T',H,W,3] in [0,1], masks [T',H,W], normals [T',H,W,3], K [T',3,3], w2c [T',4,4],
    rotations [T',J,3], translation [T',3]: the training frames' rows, at the training resolution.
    """

    def __init__(self, model: NJFModel, cfg: NJFConfig, images, masks, normals, K, w2c, rotations, translation,
                 normal_weight: float, sdf_targets: tuple, residual: ResidualFlow | None, lpips_model=None):
        self.model, self.cfg = model, cfg
        self.images, self.masks, self.normals, self.K, self.w2c = images, masks, normals, K, w2c
        self.rotations, self.translation = rotations, translation
        self.normal_weight = normal_weight
        self.sdf_targets, self.residual, self.lpips = sdf_targets, residual, lpips_model
        self.H, self.W = masks.shape[1:]
        device = model.verts.device
        faces = model.faces.cpu().numpy()
        # Umbrella operators (x_i minus its neighbours' mean); each loss is a mean over entries (module docstring).
        self.lap = to_torch_sparse(umbrella(uniform_laplacian(faces, model.verts.shape[0])), device=device)
        self.dual = to_torch_sparse(umbrella(dual_laplacian(faces)), device=device)
        # The residual flow loss is measured in normalised image coordinates (x, y in [-1, 1] across the
        # image, grid_sample's convention), so w_residual means the same at any resolution.
        self.flow_unit = torch.tensor([2.0 / self.W, 2.0 / self.H], device=device)
        self.weights = {t: getattr(cfg, f"w_{t}") for t in TERMS}
        self.color_planes = None  # the last step's detached copy of E's planes (colour's gradient share), if any
        if lpips_model is None:
            self.weights["lpips"] = 0.0

    def step(self, pairs: torch.Tensor, timer: dict | None = None) -> dict[str, torch.Tensor]:
        """pairs [P,2] rows of the data tensors holding frames (t-1, t) -> weighted loss terms (scalars,
        differentiable). `timer` (optional) accumulates seconds per part of the step."""
        m, cfg, dev = self.model, self.cfg, self.model.verts.device
        ids = torch.cat([pairs[:, 0], pairs[:, 1]])  # [2P]: all t-1 frames, then all t frames
        P = len(pairs)
        with _timed(timer, "field", dev):
            jac = m.jacobians(self.rotations[ids])  # [2P,F,3,3]
        with _timed(timer, "poisson", dev):
            phi = m.poisson(jac)  # [2P,N,3]
        with _timed(timer, "lbs", dev):
            posed = lbs(phi, m.weights, self.rotations[ids], self.translation[ids], m.rest_joints, m.parents)
        with _timed(timer, "field", dev):
            # The colour's share of E's gradient collects in a detached copy when it steps apart (optimisers).
            self.color_planes = (m.encoder.planes.detach().requires_grad_(True)
                                 if cfg.color_triplane_optimizer == "adam" else None)
            c_b, c = m.colors(posed, self.color_planes)
        with _timed(timer, "render", dev):
            out = render_mesh(posed, m.faces, self.K[ids], self.w2c[ids], self.H, self.W, attrs={"rgb": c})
        with _timed(timer, "losses", dev):
            target_mask = self.masks[ids]
            rgb = out["rgb"].clamp(0.0, 1.0)
            target = masked_rgb(self.images[ids], target_mask)
            valid = normal_weights(out["mask"], target_mask)
            terms = {
                "rgb": rgb_l1_loss(rgb, target),
                "ssim": dssim_loss(rgb, target),
                "lpips": lpips_loss(self.lpips, rgb, target) if self.weights["lpips"] > 0 else rgb.sum() * 0.0,
                "mask": mask_loss(out["mask"], target_mask),
                "normal": self.normal_weight * normal_loss(out["normals"], self.normals[ids], valid),
                "sdf": sdf_normal_loss(phi, m.faces, *self.sdf_targets, cfg.sdf_face, cfg.sdf_vertex),
                "reg": deformation_l1_loss(phi, m.verts),
                # laplacian_loss sums over its columns: divide by their count for a mean over entries.
                "laplacian": laplacian_loss(self.lap, (phi - m.verts).permute(1, 0, 2).reshape(len(m.verts), -1)) / (3 * len(ids)),
                "color_base": laplacian_loss(self.dual, c_b[m.faces].mean(1)) / 3,
                "color": laplacian_loss(self.dual, c[:, m.faces].mean(2).permute(1, 0, 2).reshape(len(m.faces), -1)) / (3 * len(ids)),
            }
        with _timed(timer, "residual_flow", dev):
            if self.weights["residual"] > 0 and self.residual is not None:
                prev, nxt = pairs[:, 0], pairs[:, 1]
                W = rendered_flow(posed[:P], posed[P:], m.faces, self.K[prev], self.K[nxt], self.w2c[prev], self.w2c[nxt],
                                  self.H, self.W)  # [P,H,W,2] on frame t-1's grid, surface points held fixed
                dW = self.residual.residual_batch(self.images[prev], self.images[nxt], W.detach())
                fg = valid[:P]
                unit = self.flow_unit.to(W)  # pixels -> normalised image coordinates
                terms["residual"] = residual_flow_loss(W * unit, dW * unit, fg)
            else:
                terms["residual"] = phi.sum() * 0.0
        return {k: self.weights[k] * terms[k] for k in TERMS}

    @torch.no_grad()
    def label_losses(self, rows, batch: int = 4) -> dict[str, float]:
        """Mean unweighted mask L1 and normal (1 - cos) over the frames at positions `rows` against the labels."""
        mask_sum, normal_sum, n = 0.0, 0.0, 0
        for s in range(0, len(rows), batch):
            ids = torch.as_tensor(rows[s : s + batch], device=self.model.verts.device)
            posed, _ = self.model.posed(self.rotations[ids], self.translation[ids])
            out = render_mesh(posed, self.model.faces, self.K[ids], self.w2c[ids], self.H, self.W)
            valid = normal_weights(out["mask"], self.masks[ids])
            mask_sum += mask_loss(out["mask"], self.masks[ids]).item() * len(ids)
            normal_sum += normal_loss(out["normals"], self.normals[ids], valid).item() * len(ids)
            n += len(ids)
        return {"mask_l1": mask_sum / max(n, 1), "normal_cos": normal_sum / max(n, 1)}


def mean_pose(rotations: np.ndarray, ids) -> np.ndarray:
    """[1,J,3]: the per-joint mean of the axis-angle rotations of frames `ids` (the pose mesh.ply is written at)."""
    return rotations[np.asarray(ids)].mean(0, keepdims=True)


def build_model(mesh_path, rig_path, stage: str, cfg: NJFConfig, coarse: dict | None,
                device) -> tuple[NJFModel, NJFModel | None]:
    """(the NJFModel this stage starts from, on its mesh (initialised from cfg.seed), the trained coarse model
    it builds on or None).

    coarse = {"model", "mesh", "rig"} paths of the trained coarse stage the fine stage builds on, or
    None (the coarse stage; njf_no_c2f: the fine mesh alone, initialised like a coarse stage).
    Building on a coarse stage, the fine model gets its encoder E_c (frozen, eq. 5) and starts where
    the coarse stage ended: psi_f, psi_b and psi_r start from the coarse stage's trained weights (the
    paper: "the network structure is same as the coarse MLP") and E_f from zero, so z_f = E_c(x) and
    J_f = psi_c(E_c(x), theta) at the fine face centroids: Phi_f is the coarse deformation resolved on
    M_f. The paper leaves this initialisation open; a zero-initialised psi_f would discard the coarse
    stage's deformation (Phi_f = V_f) and spend the fine stage's steps learning it again. A pose-linear
    head the coarse field lacks (njf.fine.pose_rank > njf.coarse.pose_rank = 0) keeps its own initialisation,
    whose zero last layer leaves J unchanged.
    """
    verts, faces = read_ply(mesh_path)
    rig = read_rig(rig_path)
    trained = None
    if coarse is not None:
        if stage != "fine":
            raise ValueError("train_njf: only the fine stage builds on a coarse model")
        cv, cf = read_ply(coarse["mesh"])
        trained = load_njf(coarse["model"], cv, cf, read_rig(coarse["rig"]), device=device)
        for key in ("channels", "hidden", "color_hidden"):
            if trained.config[key] != getattr(cfg, key):
                raise ValueError(f"train_njf: the fine stage starts from the coarse model {coarse['model']}, whose {key} "
                                 f"is {trained.config[key]}; njf.fine.{key} is {getattr(cfg, key)}: set them equal")
    level = "fine" if trained is not None else "coarse"  # njf_no_c2f: the fine mesh without E_c
    with torch.random.fork_rng(devices=[]):  # the tri-plane's random init from the seed alone
        torch.manual_seed(cfg.seed)
        model = NJFModel(verts, faces, rig, level=level, resolution=cfg.resolution, channels=cfg.channels,
                         hidden=cfg.hidden, color_hidden=cfg.color_hidden, lam=cfg.screening_weight, screen=cfg.screen,
                         padding=cfg.padding, pose_conditioning=cfg.pose_conditioning, pose_rank=cfg.pose_rank,
                         coarse_encoder=trained.encoder if trained is not None else None, device=device)
    if trained is not None:
        missing, unexpected = model.field.load_state_dict(trained.field.state_dict(), strict=False)
        if unexpected or any(not k.startswith("pose_linear.") for k in missing):
            raise ValueError(f"train_njf: the coarse model {coarse['model']}'s Jacobian field does not match the fine one's "
                             f"(missing {missing}, unexpected {unexpected}): njf.fine.pose_rank must equal "
                             "njf.coarse.pose_rank where the coarse field has a pose-linear head")
        model.color.load_state_dict(trained.color.state_dict())
        with torch.no_grad():
            model.encoder.planes.zero_()
    return model, trained


def carried_base_colors(model: NJFModel, coarse: NJFModel) -> torch.Tensor:
    """[N,3]: the coarse model's base colours c_b at its vertices, interpolated at each of `model`'s rest vertices'
    closest point on the coarse canonical mesh (coarse.verts, coarse.faces): the colours the coarse render
    showed there (at the coarse vertices themselves, theirs; at a midpoint, its edge's mean)."""
    weights = closest_point_weights(model.verts.double().cpu().numpy(), coarse.verts.double().cpu().numpy(),
                                    coarse.faces.cpu().numpy())  # [N,Nc]
    with torch.no_grad():
        z = coarse.vertex_latent()
        c_b, _ = coarse.color(z, torch.zeros(1, len(z), 3, device=z.device))
    return torch.as_tensor(weights @ c_b.double().cpu().numpy(), dtype=torch.float32, device=model.verts.device)


def fit_base_colors(model: NJFModel, target: torch.Tensor, cfg: NJFConfig) -> dict:
    """cfg.color_init_steps Adam steps of model's base colours c_b [N,3] towards target [N,3] (mean L1) through
    E_f (lr_triplane) and psi_b (lr) alone. Returns {"l1_before", "l1_after"}."""
    planes, base = model.encoder.planes, list(model.color.base.parameters())
    opts = [torch.optim.Adam([planes], lr=cfg.lr_triplane), torch.optim.Adam(base, lr=cfg.lr)]
    zero = torch.zeros(1, len(target), 3, device=target.device)
    out = {}
    for it in range(cfg.color_init_steps + 1):
        c_b, _ = model.color(model.vertex_latent(), zero)
        loss = (c_b - target).abs().mean()
        if it == 0:
            out["l1_before"] = loss.item()
        if it == cfg.color_init_steps:
            out["l1_after"] = loss.item()
            break
        for o in opts:
            o.zero_grad()
        loss.backward()
        for o in opts:
            o.step()
    model.zero_grad(set_to_none=True)
    return out


def sdf_targets(model: NJFModel, sdf_verts, sdf_faces) -> tuple[torch.Tensor, torch.Tensor]:
    """The SDF prior's unit normals (face [F,3], vertex [N,3]) at the model's rest face centres and
    vertices: the exact SDF gradient of the initial coarse mesh (sdf_verts, sdf_faces) there."""
    pts = torch.cat([model.centroids, model.verts]).double().cpu().numpy()
    n = torch.as_tensor(closest_normals(pts, sdf_verts, sdf_faces), dtype=torch.float32, device=model.verts.device)
    return n[: len(model.centroids)], n[len(model.centroids):]


def trainable(model: NJFModel) -> tuple[list, list, list]:
    """model's trainable parameters as (tri-plane features, MLPs, pose-linear head): `optimisers`' groups."""
    groups = ([], [], [])
    for name, p in model.named_parameters():
        if p.requires_grad:
            groups[0 if name.startswith("encoder.") else 2 if name.startswith("field.pose_linear.") else 1].append(p)
    return groups


def optimisers(planes: list, others: list, cfg: NJFConfig, pose_head: list = ()) -> list[torch.optim.Optimizer]:
    """The tri-plane features' optimiser (cfg.triplane_optimizer, lr_triplane), the MLPs' Adam (lr; the
    pose-linear head `pose_head` in a second group at lr_pose) and, with color_triplane_optimizer "adam", a
    per-texel Adam (lr_triplane) of the same planes for the colour's share of their gradient (`step_optimisers`)."""
    if cfg.triplane_optimizer not in TRIPLANE_OPTIMIZERS:
        raise ValueError(f"njf: triplane_optimizer must be one of {TRIPLANE_OPTIMIZERS}, got {cfg.triplane_optimizer!r}")
    if cfg.color_triplane_optimizer not in COLOR_TRIPLANE_OPTIMIZERS:
        raise ValueError(f"njf: color_triplane_optimizer must be one of {COLOR_TRIPLANE_OPTIMIZERS}, "
                         f"got {cfg.color_triplane_optimizer!r}")
    kind = AdamUniform if cfg.triplane_optimizer == "adam_uniform" else torch.optim.Adam
    groups = [{"params": list(others), "lr": cfg.lr}] + ([{"params": list(pose_head), "lr": cfg.lr_pose}] if pose_head else [])
    opts = [kind(planes, lr=cfg.lr_triplane), torch.optim.Adam(groups)]
    if cfg.color_triplane_optimizer == "adam":
        opts.append(torch.optim.Adam(planes, lr=cfg.lr_triplane))
    return opts


def step_optimisers(opts: list[torch.optim.Optimizer], planes: list, color_grad: torch.Tensor | None) -> None:
    """One step of `optimisers` after backward: planes' .grad holds the geometry's share of their gradient,
    color_grad (None when shared) the colour's share, stepped by the third optimiser (planes: one tensor)."""
    for o in opts[:2]:
        o.step()
    if len(opts) > 2:
        if len(planes) != 1:
            raise ValueError(f"njf: the colour's tri-plane optimiser steps one plane tensor, got {len(planes)}")
        planes[0].grad = color_grad
        opts[2].step()


def set_learning_rates(opts: list[torch.optim.Optimizer], cfg: NJFConfig, iteration: int) -> None:
    """Set the tri-plane, MLP (and colour tri-plane) learning rates (the order of `optimisers`) for `iteration`: a function of
    the iteration alone, so a resumed run has the same rates."""
    set_rates(opts, base_rates(cfg), cfg.lr_schedule, iteration, cfg.iterations)


def base_rates(cfg: NJFConfig) -> list[tuple[float, ...]]:
    """The base learning rates of `optimisers`' param groups, one tuple per optimiser."""
    return [(cfg.lr_triplane,), (cfg.lr, cfg.lr_pose), (cfg.lr_triplane,)]


def residual_estimator(cfg: NJFConfig, waft_model: str | None) -> ResidualFlow:
    """WAFT (ONNX) when a model file is configured, else the configured OpenCV backend."""
    if waft_model:
        return ResidualFlow("onnx", model=waft_model)
    return ResidualFlow(cfg.residual_backend)


class NJFSteps(Steps):
    """train_njf's steps: a batch of consecutive train-frame pairs (positions [P,2]) through the Trainer's
    L_mesh; color_init and before (the colour fit's and the starting losses' summaries) go in the checkpoint."""

    show = {"mask": ".4f"}

    def __init__(self, cfg: NJFConfig, trainer: Trainer, pairs: np.ndarray, opts: list, planes: list):
        self.cfg, self.trainer, self.pairs, self.planes = cfg, trainer, pairs, planes
        self.optimisers, self.rates = opts, base_rates(cfg)
        self.color_init, self.before = "off", None

    def terms(self, iteration: int) -> dict[str, torch.Tensor]:
        cfg = self.cfg
        batch = torch.as_tensor(sample_pairs(self.pairs, cfg.batch_pairs, cfg.seed, iteration), device=self.trainer.K.device)
        return self.trainer.step(batch)

    def update(self, iteration: int) -> None:
        color = self.trainer.color_planes
        step_optimisers(self.optimisers, self.planes, None if color is None else color.grad)

    def save(self) -> dict:
        return {"color_init": self.color_init, "before": self.before, "model": self.trainer.model.state_dict(),
                "opt": [o.state_dict() for o in self.optimisers]}

    def load(self, state: dict) -> None:
        """Back to a checkpoint's state (`save`'s entries)."""
        self.trainer.model.load_state_dict(state["model"])
        for o, o_state in zip(self.optimisers, state["opt"]):
            o.load_state_dict(o_state)
        self.color_init, self.before = state["color_init"], state["before"]


def train_njf(frames_path, labels_path, mesh_path, rig_path, poses_path, sdf_mesh_path, outputs: dict,
              options: dict | None = None, stage: str = "coarse", coarse: dict | None = None,
              waft_model: str | None = None, variant: str = "") -> dict:
    """Train one NJF stage on the train frames; write every artifact named in `outputs`.

    mesh_path, rig_path: this stage's canonical mesh and rig (coarse.ply or fine.ply);
    poses_path: canonical/poses.zarr; sdf_mesh_path: the initial coarse mesh (SDF prior, eq. 12);
    coarse: {"model", "mesh", "rig"} of the coarse variant the fine stage builds on (None: alone).
    outputs keys: model (model.pt), mesh (mesh.ply, Phi at the mean train pose with base colours),
    curves_csv, curves_png, report (report.json), checkpoint (.pt, kept only while unfinished).
    """
    cfg = NJFConfig.from_dict(options, stage)
    device = get_device()
    frames = read_frames(frames_path, gt=False)
    train = np.asarray(sorted(int(t) for t in frames.split["train"]), dtype=np.int64)
    # Only train rows are loaded; the trainer's tensors are indexed by position in `train`.
    masks, normals, K, normal_weight = load_targets(labels_path, frames, cfg.resolution_scale, device, train)
    H, W = masks.shape[1:]
    rot_np, trans_np = variant_poses(frames, poses_path)
    pairs = np.searchsorted(train, consecutive_pairs(train))  # [P,2] positions of (t-1, t)
    if len(pairs) == 0:
        raise ValueError(f"{frames_path}: the train split {train[:10].tolist()} has no two consecutive frames")

    model, trained = build_model(mesh_path, rig_path, stage, cfg, coarse, device)
    lpips_model = load_lpips(device) if cfg.w_lpips > 0 else None
    trainer = Trainer(
        model, cfg, scaled_images(frames.images[train], H, W, device), masks, normals, K,
        torch.as_tensor(frames.world_to_cam[train], dtype=torch.float32, device=device),
        torch.as_tensor(rot_np[train], dtype=torch.float32, device=device),
        torch.as_tensor(trans_np[train], dtype=torch.float32, device=device),
        normal_weight, sdf_targets(model, *read_ply(sdf_mesh_path)), residual_estimator(cfg, waft_model) if cfg.w_residual > 0 else None, lpips_model)

    planes, others, pose_head = trainable(model)
    steps = NJFSteps(cfg, trainer, pairs, optimisers(planes, others, cfg, pose_head), planes)
    inputs = {"frames": frames_path, "labels": labels_path, "mesh": mesh_path, "rig": rig_path,
              "poses": poses_path, "sdf_mesh": sdf_mesh_path}
    if coarse is not None:
        inputs.update({f"coarse_{k}": v for k, v in coarse.items()})
    if waft_model:
        inputs["waft"] = waft_model
    loop = Loop(f"train_njf_{stage}", cfg, outputs["checkpoint"], inputs, {"stage": stage, **dataclasses.asdict(cfg)})
    state = loop.resume()
    if state is not None:  # the colour fit and the starting losses were done before its first step
        steps.load(state)
    else:
        if trained is not None and cfg.color_init_steps > 0:  # deterministic, from the seed and the coarse model
            steps.color_init = fit_base_colors(model, carried_base_colors(model, trained), cfg)
        steps.before = trainer.label_losses(np.arange(len(train)))  # the model the steps start from
    loop.run(steps)

    after = trainer.label_losses(np.arange(len(train)))
    with torch.no_grad():
        rest = torch.as_tensor(mean_pose(rot_np, train), device=device)
        posed_rest, phi = model.posed(rest, torch.zeros(1, 3, device=device))
        c_b, _ = model.colors(posed_rest)
    lpips_reason = lpips_unavailable_reason() if cfg.w_lpips > 0 else "weight 0"
    report = {
        "stage": stage, "variant": variant, "iterations": cfg.iterations, "faces": int(model.faces.shape[0]),
        "vertices": int(model.verts.shape[0]), "train_frames": len(train), "pairs": int(len(pairs)),
        "builds_on_coarse": coarse is not None, "color_init": steps.color_init, "lpips": "used" if lpips_model is not None else f"off: {lpips_reason}",
        "residual_flow": trainer.residual.provenance() if trainer.residual is not None else "off",
        "seconds_per_step": loop.seconds_per_step,
        "train_label_losses_before": steps.before, "train_label_losses_after": after,
        "mean_abs_deformation_mm": float(1000 * (phi[0] - model.verts).norm(dim=-1).mean()),
        "final_loss": loop.final_loss,
    }
    log.info("train_njf_%s report: %s", stage, json.dumps(report))
    meta = {"stage": stage, "variant": variant, "config": dataclasses.asdict(cfg),
            "mesh": str(mesh_path), "poses": str(poses_path)}
    save_njf(outputs["model"], model, meta)
    write_ply(outputs["mesh"], phi[0].cpu().numpy(), model.faces.cpu().numpy(),
              vertex_colors=c_b.clamp(0, 1).cpu().numpy())
    with atomic_path(outputs["report"]) as tmp:
        Path(tmp).write_text(json.dumps(report, indent=2))
    loop.finish(outputs["curves_csv"], outputs["curves_png"], f"train_njf_{stage} ({variant})")
    return report
