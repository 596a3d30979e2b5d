"""Stage fit_canonical: the template remeshed, then its vertices and the per-frame poses refined jointly.

Held out: only the train split is fitted (frames read without gt/). poses.zarr covers every frame:
train rows are the fitted poses, test rows the input poses (test-time refinement, per variant, is
avatar.eval.refine's). The fit's quality against ground truth is measured by avatar.eval.fit_quality.

The paper's pre-processing (Section 3): the canonical mesh is posed by LBS and rendered with the
differentiable mesh renderer; rendered masks and normals are compared with the pseudo-labels.
Vertices use the Large Steps parameterisation u = (I + lambda L) x, optimised by AdamUniform;
pose corrections (joint rotations and root translation, per frame) use Adam. Rest joints stay the
shaped template's by default; with `joints_follow_fit` > 0 each moves by that fraction of the skin-weighted
mean displacement of its vertices. While the poses are fitted,
the images' optical flow between consecutive train frames constrains their relative motion
(avatar.train.pose_flow, weight w_flow; the shape is held for that term).

The template is normally fit_body_shape's shaped body, which was fitted together with per-frame root
translation corrections; given its shape_report.json, the fit starts from those translations too (the
shaped body with the input translations is misplaced by them, and the first, shape-only phase would
bend the vertices to absorb the per-frame offsets).
"""

import dataclasses
import json
import logging
from pathlib import Path

import numpy as np
import torch

from avatar.body.lbs import lbs
from avatar.body.rig import Rig, check_pose_joints, read_rig, write_rig
from avatar.geometry.rotations import axis_angle_to_matrix
from avatar.body.skin_transfer import transfer_skin_weights
from avatar.device import get_device
from avatar.geometry.large_steps import AdamUniform, LargeSteps
from avatar.geometry.operators import to_torch_sparse, uniform_laplacian
from avatar.geometry.remesh import remesh
from avatar.geometry.sdf import closest_point_weights
from avatar.io.atomic import atomic_path
from avatar.io.frames import read_frames
from avatar.io.ply import read_ply, write_ply
from avatar.io.store import write_group
from avatar.render.mesh import render_mesh
from avatar.train.loop import Loop, Steps, draw
from avatar.train.losses import laplacian_loss, mask_loss, normal_loss, normal_weights
from avatar.reconstruction.frames import scaled_images
from avatar.train.pose_flow import PairFlow, flow_estimator
from avatar.reconstruction.poses import bone_axes, corrected_joints, corrected_rotations, step_frozen, temporal_prior
from avatar.train.targets import load_targets
from avatar.settings import settings_from_dict

log = logging.getLogger(__name__)


@dataclasses.dataclass
class FitConfig:
    """Settings of the canonical fit (config key `canonical`)."""

    target_faces: int = 6000
    """Face count of the remeshed template (the coarse canonical mesh)."""
    iterations: int = 300
    """Optimisation steps (one mini-batch of frames each)."""
    batch_frames: int = 4
    """Frames rendered per step."""
    lr_verts: float = 3e-3
    """AdamUniform learning rate of the Large Steps variable u."""
    smooth_lambda: float = 20.0
    """Large Steps lambda in u = (I + lambda L) x (uniform Laplacian)."""
    lr_pose: float = 3e-3
    """Adam learning rate of the per-frame pose corrections (radians, metres)."""
    w_mask: float = 1.0
    """Weight of the L1 silhouette loss."""
    w_normal: float = 0.5
    """Weight of the normal loss, times the labels' own recommended weight (a prior gets less)."""
    w_laplacian: float = 10.0
    """Weight of the uniform-Laplacian regulariser on the displacement from the template."""
    w_pose: float = 1.0
    """Weight of the L2 prior that keeps rotation corrections small (radians squared)."""
    w_trans: float = 10.0
    """Weight of the L2 prior that keeps translation corrections small (metres squared)."""
    pose_start: float = 0.5
    """Fraction of the iterations during which poses stay fixed, so the shape first absorbs the
    template-subject difference instead of the poses compensating for it."""
    pose_joints: str = "all"
    """Joints whose rotations are corrected: "root" (global orientation), "major" (root, spine, neck,
    head, limbs) or "all" (joints the images barely see get no image gradient and keep their input poses)."""
    w_smooth: float = 30.0
    """Weight of the temporal jitter prior on the corrected poses (avatar.reconstruction.poses.temporal_prior:
    squared second differences over consecutive frames of the rotation matrices' and the root
    translation's high-frequency part; 0 = off)."""
    smooth_frames: float = 1.0
    """Gaussian sigma (frames) of that prior's smoothing: motion slower than about 1/(2 pi sigma)
    cycles per frame counts as real and is not penalised; faster changes count as jitter."""
    w_flow: float = 1.0
    """Weight of the optical-flow term on pairs of consecutive train frames (avatar.train.pose_flow: each
    seen vertex's projected motion t-1 -> t against the images' flow, estimated once; L1 in normalised
    image coordinates; 0 = off). Active while the poses are fitted; the shape gets no gradient from it."""
    flow_pairs: int = 8
    """Pairs of consecutive train frames the flow term compares per step, drawn from (seed, iteration); 0 = all."""
    flow_visibility_every: int = 50
    """Steps between updates of which vertices the flow term compares (z-buffer of every train frame at
    the current poses)."""
    resolution_scale: float = 1.0
    """Render and compare at this fraction of the frame resolution."""
    joints_follow_fit: float = 0.0
    """How far each rest joint follows the skin-weighted mean displacement of its vertices, in [0, 1]:
    0 keeps the shaped template's joints (fit_body_shape's body model places them), 1 moves each joint
    with its vertices. The fitted displacement is garment, pose compensation and shape correction mixed,
    so its mean is a poor joint estimate (docs/notes/2026-12-25-body-shape-and-canonical-fit.md)."""
    checkpoint_every: int = 50
    """Save a resumable checkpoint every this many steps."""
    log_every: int = 10
    """Record the loss curve every this many steps."""
    seed: int = 0
    """Seed for mini-batch sampling."""

    @classmethod
    def from_dict(cls, d: dict | None) -> "FitConfig":
        cfg = settings_from_dict(cls, d, "canonical")
        if not 0.0 <= cfg.joints_follow_fit <= 1.0:
            raise ValueError(f"canonical: joints_follow_fit must be in [0, 1], got {cfg.joints_follow_fit}")
        return cfg


def prepare_mesh(template_verts, template_faces, rig: Rig, target_faces: int, base_verts=None):
    """Remesh the template and transfer its skin weights robustly -> (V [n,3], F [m,3], W [n,J], matched [n]).

    base_verts [N,3]: the same template before fit_body_shape shaped it (one topology, template_faces). The
    remeshing and the weight transfer then run on it, and the remeshed vertices are carried onto the shaped
    template [N,3] by their closest-point barycentric coordinates on it. Remeshing decides its topology by
    discrete choices (edge flips, collapses) that a 1e-9 change of the input can turn, and the shaped
    template comes out of an optimisation against the labels; the base template is a function of the config
    alone, so the coarse mesh's topology no longer depends on the labels and the fit varies smoothly with
    them. Without base_verts the template itself is remeshed.
    """
    template_verts = np.asarray(template_verts, dtype=np.float64)
    base = template_verts if base_verts is None else np.asarray(base_verts, dtype=np.float64)
    if base.shape != template_verts.shape:
        raise ValueError(f"prepare_mesh: the base template has {len(base)} vertices, the shaped one "
                         f"{len(template_verts)} (they must share one topology)")
    V_base, F = remesh(base, template_faces, target_faces)
    W, matched = transfer_skin_weights(base, template_faces, rig.weights, V_base, F)
    V = closest_point_weights(V_base, base, template_faces) @ template_verts
    log.info("remeshed template: %d -> %d faces, %d vertices, %.1f%% matched for skin weights",
             len(template_faces), len(F), len(V), 100.0 * np.mean(matched))
    return V.astype(np.float32), F.astype(np.int64), W.astype(np.float32), matched


def joint_regressor(weights: np.ndarray) -> np.ndarray:
    """[J,N] rows: each joint's skin weights normalised to sum 1 (zero rows for joints with no weight)."""
    total = weights.sum(0, keepdims=True)  # [1,J]
    return (weights / np.where(total > 0, total, 1.0)).T.astype(np.float32)


class CanonicalModel(torch.nn.Module):
    """The optimised quantities: Large Steps vertices u and per-frame pose corrections."""

    def __init__(self, verts: np.ndarray, faces: np.ndarray, n_frames: int, n_joints: int, smooth_lambda: float):
        super().__init__()
        self.steps = LargeSteps(verts, faces, smooth_lambda)
        x0 = torch.as_tensor(verts, dtype=torch.float32)
        self.u = torch.nn.Parameter(self.steps.to_differential(x0))
        self.d_rot = torch.nn.Parameter(torch.zeros(n_frames, n_joints, 3))
        self.d_trans = torch.nn.Parameter(torch.zeros(n_frames, 3))

    def verts(self) -> torch.Tensor:  # [N,3]
        return self.steps.from_differential(self.u)


def shape_translations(report_path, train: np.ndarray) -> np.ndarray:
    """fit_body_shape's root translation corrections (shape_report.json key translation_correction_m,
    metres, by frame id) of the train frames [n] -> [n,3] float32."""
    corrections = json.loads(Path(report_path).read_text()).get("translation_correction_m")
    if not isinstance(corrections, dict):
        raise ValueError(f"{report_path}: no 'translation_correction_m' (per-frame root translation corrections)")
    missing = [int(t) for t in train if str(int(t)) not in corrections]
    if missing:
        raise ValueError(f"{report_path}: 'translation_correction_m' lacks train frames {missing}")
    d = np.asarray([corrections[str(int(t))] for t in train], dtype=np.float32).reshape(len(train), 3)
    if not np.isfinite(d).all():
        raise ValueError(f"{report_path}: 'translation_correction_m' is not finite")
    return d


@dataclasses.dataclass
class CanonicalData:
    """fit_canonical's tensors on the device, rows by position in the train split: targets (masks [n,H,W],
    normals [n,H,W,3], K [n,3,3], world_to_cam [n,4,4]), start poses (rot0 [n,J,3], trans0 [n,3]), the remeshed
    template (x0 [N,3], faces [F,3], skin weights [N,J], uniform Laplacian `lap`), its rig (rest joints [J,3],
    parents [J], joint regressor [J,N]) and the pose parameterisation (pose_mask [J,1], bone axes [J,3])."""

    masks: torch.Tensor
    normals: torch.Tensor
    K: torch.Tensor
    normal_weight: float
    w2c: torch.Tensor
    rot0: torch.Tensor
    trans0: torch.Tensor
    x0: torch.Tensor
    faces: torch.Tensor
    weights: torch.Tensor
    lap: torch.Tensor
    rest_joints0: torch.Tensor
    parents: torch.Tensor
    regressor: torch.Tensor
    pose_mask: torch.Tensor
    axes: torch.Tensor
    joints_follow_fit: float

    def rest_joints(self, x: torch.Tensor) -> torch.Tensor:
        """[J,3] for vertices x [N,3] (FitConfig.joints_follow_fit)."""
        return self.rest_joints0 + self.joints_follow_fit * (self.regressor @ (x - self.x0))


def canonical_data(frames, train: np.ndarray, targets: tuple, trans_start: np.ndarray, rig: Rig, V0, F, W,
                   cfg: FitConfig, device) -> CanonicalData:
    """CanonicalData of the train frames `train` [n]: targets = load_targets' (masks, normals, K, normal weight),
    trans_start [n,3] their start translations, V0 [N,3], F [F,3], W [N,J] the remeshed template."""
    masks, normals, K, normal_weight = targets
    f32 = dict(dtype=torch.float32, device=device)
    return CanonicalData(
        masks, normals, K, normal_weight, torch.as_tensor(frames.world_to_cam[train], **f32),
        torch.as_tensor(frames.rotations[train], **f32), torch.as_tensor(trans_start, device=device),
        torch.as_tensor(V0, device=device), torch.as_tensor(F, device=device), torch.as_tensor(W, device=device),
        to_torch_sparse(uniform_laplacian(F, len(V0)), device=device, dtype=torch.float32),
        torch.as_tensor(rig.rest_joints, **f32), torch.as_tensor(rig.parents, device=device),
        torch.as_tensor(joint_regressor(W), device=device),
        torch.as_tensor(corrected_joints(rig, cfg.pose_joints), **f32)[:, None],
        torch.as_tensor(bone_axes(rig), device=device), cfg.joints_follow_fit)


class CanonicalSteps(Steps):
    """fit_canonical's steps: a batch of frames rendered against the labels; the poses fitted from step start_pose
    on, with the temporal prior and the flow term (PairFlow or None) over every train frame."""

    show = {"mask": ".4f"}

    def __init__(self, cfg: FitConfig, data: CanonicalData, model: CanonicalModel, opt_verts, opt_pose,
                 flow: PairFlow | None):
        self.cfg, self.data, self.model, self.flow = cfg, data, model, flow
        self.opt_verts, self.opt_pose = opt_verts, opt_pose
        self.optimisers = [opt_verts, opt_pose]
        self.n = len(data.rot0)
        self.start_pose = int(np.ceil(cfg.pose_start * cfg.iterations))  # the first step that fits poses

    def terms(self, iteration: int) -> dict[str, torch.Tensor]:
        cfg, d, model, it = self.cfg, self.data, self.model, iteration
        # Batches depend only on (seed, iteration), so a resumed run repeats an uninterrupted one.
        ids = self.ids = torch.as_tensor(draw(self.n, cfg.batch_frames, cfg.seed, it), device=d.faces.device)
        self.posing = it >= self.start_pose
        self.flowing = flowing = self.flow is not None and self.posing
        H, Wd = d.masks.shape[1:]
        x = model.verts()
        joints = d.rest_joints(x)
        smooth = x.sum() * 0.0
        if cfg.w_smooth > 0 or flowing:  # these terms need every train frame's pose; the batch takes its rows
            rot_all = corrected_rotations(d.rot0, model.d_rot, d.pose_mask, d.axes)
            if cfg.w_smooth > 0:
                smooth = temporal_prior(axis_angle_to_matrix(rot_all), d.trans0 + model.d_trans, cfg.smooth_frames)
            rot = rot_all[ids]
        else:
            rot = corrected_rotations(d.rot0[ids], model.d_rot[ids], d.pose_mask, d.axes)
        posed = lbs(x, d.weights, rot, d.trans0[ids] + model.d_trans[ids], joints, d.parents)
        out = render_mesh(posed, d.faces, d.K[ids], d.w2c[ids], H, Wd)
        valid = normal_weights(out["mask"], d.masks[ids])
        terms = {
            "mask": cfg.w_mask * mask_loss(out["mask"], d.masks[ids]),
            "normal": cfg.w_normal * d.normal_weight * normal_loss(out["normals"], d.normals[ids], valid),
            "laplacian": cfg.w_laplacian * laplacian_loss(d.lap, x - d.x0),
            "pose": cfg.w_pose * model.d_rot[ids].pow(2).sum(-1).mean() + cfg.w_trans * model.d_trans[ids].pow(2).sum(-1).mean(),
            "smooth": cfg.w_smooth * smooth,
            "flow": x.sum() * 0.0,
        }
        if flowing:
            terms["flow"] = self.flow_term(it, x, joints, rot_all)
        return terms

    def flow_term(self, it: int, x: torch.Tensor, joints: torch.Tensor, rot_all: torch.Tensor) -> torch.Tensor:
        """The weighted flow term of step `it`: the shape held, the flow observes the motion (a pose term)."""
        cfg, d, flow = self.cfg, self.data, self.flow
        trans_all = d.trans0 + self.model.d_trans
        if flow.visible is None or (it - self.start_pose) % cfg.flow_visibility_every == 0:
            with torch.no_grad():
                flow.update_visibility(lbs(x, d.weights, rot_all, trans_all, joints, d.parents), d.faces, d.K, d.w2c)
        rows = flow.batch(cfg.flow_pairs, cfg.seed, it)
        pair_ids = torch.as_tensor(flow.pairs[rows].T.reshape(-1), device=x.device)  # [2k]: the t-1 frames, then the t frames
        k = len(rows)
        posed_pairs = lbs(x.detach(), d.weights, rot_all[pair_ids], trans_all[pair_ids], joints.detach(), d.parents)
        prev, nxt = pair_ids[:k], pair_ids[k:]
        return cfg.w_flow * flow.loss(rows, posed_pairs[:k], posed_pairs[k:], d.K[prev], d.K[nxt], d.w2c[prev], d.w2c[nxt])

    def update(self, iteration: int) -> None:
        self.opt_verts.step()
        if self.posing:
            # Without the temporal prior and the flow term only the batch's frames have a gradient: Adam's
            # momentum must not push the others, so they are put back.
            frozen = None if self.cfg.w_smooth > 0 or self.flowing else np.setdiff1d(np.arange(self.n), self.ids.cpu().numpy())
            step_frozen(self.opt_pose, [self.model.d_rot, self.model.d_trans], frozen)

    def save(self) -> dict:
        return {"model": self.model.state_dict(), "opt_verts": self.opt_verts.state_dict(),
                "opt_pose": self.opt_pose.state_dict(), "flow_visible": None if self.flow is None else self.flow.visible}

    def load(self, state: dict) -> None:
        """Back to a checkpoint's state (`save`'s entries)."""
        self.model.load_state_dict(state["model"])
        self.opt_verts.load_state_dict(state["opt_verts"])
        self.opt_pose.load_state_dict(state["opt_pose"])
        if self.flow is not None and state.get("flow_visible") is not None:
            self.flow.visible = state["flow_visible"].to(self.data.faces.device, torch.float32)

    @torch.no_grad()
    def fitted(self, rotations: np.ndarray, translation: np.ndarray, train: np.ndarray):
        """(vertices [N,3], rest joints [J,3], rotations [T,J,3], translation [T,3]) as numpy float32: the fitted
        shape, and every frame's input poses [T,J,3], [T,3] with the train rows replaced by the fitted ones."""
        d, model = self.data, self.model
        x = model.verts()
        joints = d.rest_joints(x)
        rotations = rotations.astype(np.float32).copy()  # [T,J,3]: test rows keep the input poses
        translation = translation.astype(np.float32).copy()  # [T,3]
        rotations[train] = corrected_rotations(d.rot0, model.d_rot, d.pose_mask, d.axes).cpu().numpy()
        translation[train] = (d.trans0 + model.d_trans).cpu().numpy()
        return x.cpu().numpy(), joints.cpu().numpy(), rotations, translation


def fit_canonical(frames_path, labels_path, mesh_path, rig_path, outputs: dict, options: dict | None = None,
                  shape_report=None, waft_model: str | None = None, base_mesh_path=None) -> dict:
    """Fit the canonical mesh and poses; write every artifact named in `outputs`.

    shape_report: fit_body_shape's shape_report.json when mesh/rig are its shaped body (the fit then
    starts from its translation corrections), or None. waft_model: a WAFT ONNX file for the flow term
    (canonical.w_flow > 0), or None (OpenCV DIS). base_mesh_path: the template before it was shaped
    (build_template's mesh.ply), remeshed in its place (prepare_mesh), or None.

    outputs keys: mesh (coarse.ply), rig (rig_coarse.zarr), poses (poses.zarr), report (fit_report.json),
    curves_csv, curves_png, checkpoint (.pt, kept for resuming).
    """
    cfg = FitConfig.from_dict(options)
    device = get_device()
    frames = read_frames(frames_path, gt=False)
    train = np.asarray(frames.split["train"], dtype=np.int64)  # [n] fitted frames, in time order
    targets = load_targets(labels_path, frames, cfg.resolution_scale, device, train)
    H, Wd = targets[0].shape[1:]
    n = len(train)

    t_verts, t_faces = read_ply(mesh_path)
    rig = read_rig(rig_path)
    check_pose_joints(frames.J, frames.provenance.get("joint_names"), rig, f"{frames_path} (poses)", str(rig_path))
    base_verts = None
    if base_mesh_path is not None:
        base_verts, base_faces = read_ply(base_mesh_path)
        if not np.array_equal(base_faces, t_faces):
            raise ValueError(f"{base_mesh_path}: not the topology of {mesh_path} (the template before and after "
                             "fit_body_shape must share one)")
    V0, F, W, matched = prepare_mesh(t_verts, t_faces, rig, cfg.target_faces, base_verts)

    # Everything below is indexed by position in `train`, not by frame id.
    trans_start = frames.translation[train].astype(np.float32)  # [n,3]
    if shape_report is not None:
        trans_start = trans_start + shape_translations(shape_report, train)
    data = canonical_data(frames, train, targets, trans_start, rig, V0, F, W, cfg, device)
    model = CanonicalModel(V0, F, n, frames.J, cfg.smooth_lambda).to(device)
    opt_verts = AdamUniform([model.u], lr=cfg.lr_verts)
    opt_pose = torch.optim.Adam([model.d_rot, model.d_trans], lr=cfg.lr_pose)

    flow = None
    if cfg.w_flow > 0:
        flow = PairFlow(train, scaled_images(frames.images[train], H, Wd, device), data.masks, flow_estimator(waft_model))
        if len(flow) == 0:
            raise ValueError(f"{frames_path}: canonical.w_flow > 0 but the train split {train[:10].tolist()} has no "
                             "two consecutive frames")

    steps = CanonicalSteps(cfg, data, model, opt_verts, opt_pose, flow)
    loop = Loop("fit_canonical", cfg, outputs["checkpoint"], {
        "frames": frames_path, "labels": labels_path, "mesh": mesh_path, "rig": rig_path,
        **({"base_mesh": base_mesh_path} if base_mesh_path is not None else {}),
        **({"shape_report": shape_report} if shape_report is not None else {}),
        **({"waft": waft_model} if waft_model and flow is not None else {})})
    state = loop.resume()
    if state is not None:
        steps.load(state)
    loop.run(steps)

    verts, joints, rotations, translation = steps.fitted(frames.rotations, frames.translation, train)
    report = {"faces": int(len(F)), "vertices": int(len(V0)), "iterations": cfg.iterations,
              "fitted_frames": int(n), "skin_weights_matched": float(np.mean(matched)),
              "final_loss": loop.final_loss}
    log.info("fit report: %s", json.dumps(report))
    provenance = {"stage": "fit_canonical", "config": dataclasses.asdict(cfg), "template": str(mesh_path),
                  "shape_report": None if shape_report is None else str(shape_report)}
    write_ply(outputs["mesh"], verts, F)
    write_rig(outputs["rig"], Rig(list(rig.joint_names), rig.parents.copy(), joints, W), attrs={"provenance": provenance})
    write_group(outputs["poses"], {"rotations": rotations, "translation": translation},
                attrs={"provenance": provenance, "fitted_frames": train.tolist(),
                       "layout": "rotations [T,J,3] axis-angle local; translation [T,3] metres; "
                                 "rows fitted_frames (the train split) are fitted, the others are the input poses"})
    with atomic_path(outputs["report"]) as tmp:
        Path(tmp).write_text(json.dumps(report, indent=2))
    loop.finish(outputs["curves_csv"], outputs["curves_png"])  # curves written; nothing left to resume
    return report
