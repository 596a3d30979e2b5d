"""Test-time pose refinement: a frozen variant's poses fitted per frame to that frame's own labels.

The paper's protocol for held-out frames: shapes and networks stay frozen; only each frame's pose
(joint rotations and root translation) is refined so that the variant's rendered mask and normals
match the frame's pseudo-labels (labels.zarr: never ground truth). Every variant is refined the
same way from the same input poses, so the variants are compared on equal terms.

The pose parameterisation is fit_canonical's (avatar.reconstruction.poses): per-frame corrections d_rot
[B,J,3] and d_trans [B,3], the root's rotation correction added to its axis-angle, other joints
turned by their swing (twist about the bone removed). Per frame t the loss is

    w_mask |M_t - M^_t|_1 + w_normal * normal_loss_weight * mean(1 - n_t . n^_t) over the
    rendered-and-labelled pixels + w_pose |d_rot_t|^2 + w_trans |d_trans_t|^2,

summed over the frames of a chunk, so each frame's gradient is its own (the frames of a chunk are
rendered in one batch, vectorised). With w_smooth > 0 the chunk's frames (taken in the given order,
consecutive ids) are also tied by fit_canonical's jitter prior (avatar.reconstruction.poses.temporal_prior:
the second differences of the poses' high-frequency part, so real fast motion is not smoothed away).

Held shape (deformation_every = k > 0): every k-th step evaluates the variant's pose-dependent
canonical shape (Variant.deformation: for NJF the Jacobian field and the Poisson solve, most of a step's
time on the fine mesh) at that step's poses, without gradient, and the steps until the next evaluation
pose it through the variant's skinning (Variant.skin): the gradient flows through LBS and rendering,
not through the pose dependence of the shape. That dependence is small over a refinement (the shape
moves far less than the pose corrections move the vertices), so a few steps' hold gives the test
metrics of the exact gradient (k = 0) within their noise at a fraction of the CPU time
(docs/notes/2026-12-25-evaluation-and-test-time-refinement.md). The losses reported before and after
are those of the full variant.

Optical flow (w_flow > 0): masks and normals see each frame alone and barely see rotations that keep
the silhouette (a limb turning about itself, the root twisting); the flow of the test video between
consecutive frames sees that motion densely. refine_test_poses builds avatar.train.pose_flow.PairFlow
over the test frames and the frame before each (the images' flow of each consecutive pair estimated
once, forwards and backwards; WAFT when configured, else OpenCV DIS), and a chunk's loss adds, for every
pair whose later frame is in the chunk, w_flow times that pair's mean L1 between the seen vertices'
projected motion and the images' flow (normalised image coordinates, as fit_canonical's). The earlier
frame of a pair is either in the chunk (both poses refined) or held at its pose: a frame refined in an
earlier chunk at its refined pose, a frame that is not refined (a train frame: the variant's train pose,
frozen with the variant) at its given pose, so the first test frame of a run is tied to the last train
frame before it. Which vertices a pair compares is decided once, at the initial poses. Nothing learned
sees a test frame: the test poses are the test-time parameters, the model and the train poses are frozen.

The refined poses of one variant are an artifact: refine_test_poses writes
results/{dataset}/{subject}/{variant}/poses.zarr (every frame; the test rows refined).
"""

import dataclasses
import logging

import numpy as np
import torch

from avatar.device import get_device
from avatar.geometry.rotations import axis_angle_to_matrix
from avatar.reconstruction import Variant, load_variant
from avatar.io.frames import read_frames
from avatar.io.store import read_group, write_group
from avatar.render.mesh import render_mesh
from avatar.train.loop import check_finite, progress as progress_bar
from avatar.train.losses import normal_weights
from avatar.reconstruction.frames import scaled_images
from avatar.train.pose_flow import PairFlow, flow_estimator
from avatar.reconstruction.poses import bone_axes, corrected_joints, corrected_rotations, temporal_prior
from avatar.train.targets import load_targets
from avatar.settings import settings_from_dict

log = logging.getLogger(__name__)


@dataclasses.dataclass
class RefineConfig:
    """Settings of test-time pose refinement (config key `refinement`)."""

    iterations: int = 50
    """Adam steps per chunk of frames."""
    batch_frames: int = 10
    """Frames refined together in one vectorised loop (one chunk); consecutive frames."""
    lr_pose: float = 3e-3
    """Adam learning rate of the pose corrections (radians, metres)."""
    adam_eps: float = 1e-5
    """Adam's epsilon: a gradient well below it moves its pose correction proportionally less. Adam's
    usual 1e-8 gives every correction a full step from the first one, also those the images barely see
    (a tenth of the joint components have gradients below 1e-5, against a median of 4e-4): their
    direction is noise, and a 1e-6 change of the labels moved the refined rotations by 2e-4 rad."""
    w_mask: float = 1.0
    """Weight of the L1 silhouette loss."""
    w_normal: float = 0.5
    """Weight of the normal loss (1 - cos), times the labels' recommended normal weight."""
    w_pose: float = 1.0
    """Weight of the L2 prior keeping rotation corrections small (radians squared)."""
    w_trans: float = 10.0
    """Weight of the L2 prior keeping translation corrections small (metres squared)."""
    w_smooth: float = 0.0
    """Weight of the temporal jitter prior over a chunk's consecutive frames (0 = each frame alone)."""
    smooth_frames: float = 1.0
    """Gaussian sigma (frames) of that prior's smoothing (avatar.reconstruction.poses.temporal_prior)."""
    pose_joints: str = "all"
    """Joints whose rotations are refined: "root", "major" or "all" (avatar.reconstruction.poses.corrected_joints)."""
    resolution_scale: float = 0.5
    """Render and compare at this fraction of the frame resolution."""
    w_flow: float = 1.0
    """Weight of the optical-flow term over consecutive frames (module docstring; 0 = off): per pair the mean
    L1 between the seen vertices' projected motion and the images' flow, in normalised image coordinates."""
    deformation_every: int = 5
    """Steps between evaluations of the variant's pose-dependent canonical shape (Variant.deformation: NJF's
    Jacobian field and Poisson solve), evaluated at that step's poses and held until the next, with the
    gradient through the skinning only; 0 = evaluate and differentiate it at every step. LBS variants
    are the same either way."""

    @classmethod
    def from_dict(cls, d: dict | None) -> "RefineConfig":
        return settings_from_dict(cls, d, "refinement")


def frame_losses(out: dict, masks: torch.Tensor, normals: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-frame mask L1 [B] and normal (1 - cos) [B] of a render_mesh output against the labels.

    masks [B,H,W] in [0,1], normals [B,H,W,3] unit; the normal term averages over pixels both
    rendered and labelled foreground, each weighted by losses.normal_weights (0 for a frame without such
    pixels).
    """
    mask = (out["mask"] - masks).abs().mean((1, 2))  # [B]
    valid = normal_weights(out["mask"], masks)  # [B,H,W]
    cos = (out["normals"] * normals).sum(-1)  # [B,H,W]
    total = valid.sum((1, 2))  # [B]
    normal = ((1.0 - cos) * valid).sum((1, 2)) / torch.where(total > 0, total, torch.ones_like(total))  # [B]
    return mask, normal


@dataclasses.dataclass
class FlowTerm:
    """The optical-flow term of a refinement over frames E (time order; see the module docstring).

    pairs: PairFlow over E (its visibility set); rows [B]: the positions in E of the B refined frames, in
    refine_poses' order; rotations [E,J,3], translation [E,3], K [E,3,3], world_to_cam [E,4,4]: every E
    frame's initial pose and camera (a frame that is not refined is held at its pose).
    """

    pairs: PairFlow
    rows: np.ndarray
    rotations: torch.Tensor
    translation: torch.Tensor
    K: torch.Tensor
    world_to_cam: torch.Tensor


def flow_term(variant: Variant, frame_ids, refined, images, masks, rotations, translation, K, world_to_cam,
              estimator, batch: int = 10) -> FlowTerm:
    """The FlowTerm of refining frames `refined` (ids, a subset of frame_ids) among frame_ids [E] (time order).

    images [E,H,W,3] in [0,1], masks [E,H,W] (labels) at the refinement's resolution, K [E,3,3] for it,
    world_to_cam [E,4,4], rotations [E,J,3], translation [E,3]: the initial poses. The images' flow is
    estimated once per consecutive pair (`estimator`: a ResidualFlow); the vertices each pair compares
    are those seen at its earlier frame, posed at the initial poses (variant posed `batch` frames at a time).
    """
    frame_ids = np.asarray(frame_ids, dtype=np.int64)
    if np.any(np.diff(frame_ids) <= 0):
        raise ValueError(f"flow_term: frame ids must increase, got {frame_ids.tolist()}")
    rows = np.searchsorted(frame_ids, np.asarray(refined, dtype=np.int64))
    if np.any(rows >= len(frame_ids)) or np.any(frame_ids[np.minimum(rows, len(frame_ids) - 1)] != np.asarray(refined)):
        raise ValueError(f"flow_term: refined frames {list(refined)} are not all among {frame_ids.tolist()}")
    f32 = dict(dtype=torch.float32, device=variant.device)
    rot, trans = torch.as_tensor(np.asarray(rotations), **f32), torch.as_tensor(np.asarray(translation), **f32)
    K, w2c = torch.as_tensor(K, **f32), torch.as_tensor(world_to_cam, **f32)
    pairs = PairFlow(frame_ids, torch.as_tensor(images, **f32), torch.as_tensor(masks, **f32), estimator)
    if len(pairs):
        with torch.no_grad():
            posed = torch.cat([variant.posed(rot[a : a + batch], trans[a : a + batch]) for a in range(0, len(rot), batch)])
        pairs.update_visibility(posed, variant.faces, K, w2c)
    return FlowTerm(pairs, rows, rot, trans, K, w2c)


class ChunkRefiner:
    """refine_poses' frames on the device and their losses; `refine(idx, bar)` refines the frames at rows idx.

    rot0 [B,J,3], trans0 [B,3]: the initial poses; K [B,3,3], w2c [B,4,4], masks [B,H,W], normals [B,H,W,3];
    frame_loss, flow, shapes: refine_poses' arguments (flow None when its term is off). With the flow term,
    held_rot [E,J,3], held_trans [E,3] are every flow frame's poses, the refined ones updated chunk by chunk.
    """

    def __init__(self, variant: Variant, cfg: RefineConfig, rot0, trans0, K, w2c, masks, normals,
                 normal_weight: float, frame_loss, flow: FlowTerm | None, shapes: torch.Tensor | None):
        f32 = dict(dtype=torch.float32, device=variant.device)
        self.variant, self.cfg, self.frame_loss, self.flow, self.shapes = variant, cfg, frame_loss, flow, shapes
        self.rot0, self.trans0, self.K, self.w2c, self.masks, self.normals = rot0, trans0, K, w2c, masks, normals
        self.pose_mask = torch.as_tensor(corrected_joints(variant.rig, cfg.pose_joints), **f32)[:, None]  # [J,1]
        self.axes = torch.as_tensor(bone_axes(variant.rig), **f32)  # [J,3]
        self.w_normal = cfg.w_normal * normal_weight
        if flow is not None:
            self.held_rot, self.held_trans = flow.rotations.clone(), flow.translation.clone()  # refined as they go

    def flow_pairs(self, idx: np.ndarray) -> dict:
        """The flow pairs whose later frame is in the chunk idx [b]; their earlier frame in the chunk or held."""
        flow, dev = self.flow, self.variant.device
        e_idx = flow.rows[idx]
        pair_rows = np.nonzero(np.isin(flow.pairs.pairs[:, 1], e_idx))[0]
        prev_e, next_e = flow.pairs.pairs[pair_rows, 0], flow.pairs.pairs[pair_rows, 1]
        held = np.unique(prev_e[~np.isin(prev_e, e_idx)])
        in_chunk = {int(e): k for k, e in enumerate(e_idx)}
        in_chunk.update({int(e): len(idx) + k for k, e in enumerate(held)})
        with torch.no_grad():
            held_posed = self.variant.posed(self.held_rot[held], self.held_trans[held]) if len(held) else None
        return {"rows": pair_rows, "prev_e": prev_e, "next_e": next_e, "held_posed": held_posed,
                "prev_at": torch.as_tensor([in_chunk[int(e)] for e in prev_e], dtype=torch.long, device=dev),
                "next_at": torch.as_tensor([in_chunk[int(e)] for e in next_e], dtype=torch.long, device=dev)}

    def flow_loss(self, posed: torch.Tensor, p: dict) -> torch.Tensor:
        """[k] per pair of the chunk (`flow_pairs`' p), the chunk's frames posed [b,N,3]."""
        f = self.flow
        both = posed if p["held_posed"] is None else torch.cat([posed, p["held_posed"]])
        return f.pairs.pair_losses(p["rows"], both[p["prev_at"]], posed[p["next_at"]], f.K[p["prev_e"]],
                                   f.K[p["next_e"]], f.world_to_cam[p["prev_e"]], f.world_to_cam[p["next_e"]])

    def image_loss(self, posed, rot, trans, idx_t, refresh=True) -> torch.Tensor:
        """Per frame [b]: frame_loss's, or the weighted mask and normal terms."""
        if self.frame_loss is not None:
            return self.frame_loss(posed, rot, trans, idx_t, refresh)
        H, W = self.masks.shape[1:]
        out = render_mesh(posed, self.variant.faces, self.K[idx_t], self.w2c[idx_t], H, W)
        m, n = frame_losses(out, self.masks[idx_t], self.normals[idx_t])
        return self.cfg.w_mask * m + self.w_normal * n

    def pose(self, rot, trans, idx_t) -> torch.Tensor:
        """Posed world vertices [b,N,3], the chunk's shapes held when given."""
        return self.variant.posed(rot, trans) if self.shapes is None else self.variant.skin(self.shapes[idx_t], rot, trans)

    def refine(self, idx: np.ndarray, bar) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Refine the frames at rows idx [b] -> (rotations [b,J,3], translation [b,3], image loss before [b]
        and after [b], on the CPU)."""
        cfg, variant = self.cfg, self.variant
        idx_t = torch.as_tensor(idx, device=variant.device)
        rot0, trans0 = self.rot0[idx_t], self.trans0[idx_t]
        d_rot = torch.zeros(len(idx), rot0.shape[1], 3, dtype=torch.float32, device=variant.device, requires_grad=True)
        d_trans = torch.zeros(len(idx), 3, dtype=torch.float32, device=variant.device, requires_grad=True)
        opt = torch.optim.Adam([d_rot, d_trans], lr=cfg.lr_pose, eps=cfg.adam_eps)
        pairs = self.flow_pairs(idx) if self.flow is not None else None
        before = None
        for it in range(cfg.iterations):
            rot = corrected_rotations(rot0, d_rot, self.pose_mask, self.axes)
            trans = trans0 + d_trans
            refresh = cfg.deformation_every == 0 or it % cfg.deformation_every == 0
            if cfg.deformation_every == 0 or self.shapes is not None:
                posed = self.pose(rot, trans, idx_t)
            else:
                if refresh:
                    with torch.no_grad():
                        shape = variant.deformation(rot)  # [b,N,3] at this step's poses, then held
                posed = variant.skin(shape, rot, trans)
            image = self.image_loss(posed, rot, trans, idx_t, refresh)
            if it == 0:  # at the initial poses (d_rot = d_trans = 0)
                before = image.detach().cpu()
            per_frame = image + cfg.w_pose * d_rot.pow(2).sum((1, 2)) + cfg.w_trans * d_trans.pow(2).sum(1)
            loss = per_frame.sum()
            if pairs is not None and len(pairs["rows"]):
                loss = loss + cfg.w_flow * self.flow_loss(posed, pairs).sum()
            if cfg.w_smooth > 0:
                loss = loss + cfg.w_smooth * temporal_prior(axis_angle_to_matrix(rot), trans, cfg.smooth_frames)
            check_finite(f"refine_poses ({variant.name})", loss)
            opt.zero_grad()
            loss.backward()
            opt.step()
            bar.update(1)
        with torch.no_grad():
            rot = corrected_rotations(rot0, d_rot, self.pose_mask, self.axes)
            trans = trans0 + d_trans
            if cfg.iterations == 0:
                before = self.image_loss(self.pose(rot0, trans0, idx_t), rot0, trans0, idx_t).cpu()
            after = self.image_loss(self.pose(rot, trans, idx_t), rot, trans, idx_t).cpu()
            if self.flow is not None:
                self.held_rot[self.flow.rows[idx]], self.held_trans[self.flow.rows[idx]] = rot, trans
        return rot, trans, before, after


def refine_poses(variant: Variant, rotations, translation, K, world_to_cam, masks, normals,
                 normal_weight: float = 1.0, options: dict | None = None, progress: str | None = None,
                 frame_loss=None, flow: FlowTerm | None = None,
                 shapes: torch.Tensor | None = None) -> tuple[np.ndarray, np.ndarray, dict]:
    """Refine the poses of B frames against their labels with the variant frozen.

    rotations [B,J,3] and translation [B,3]: the initial poses; K [B,3,3] (at the labels'
    resolution), world_to_cam [B,4,4], masks [B,H,W] in [0,1], normals [B,H,W,3] (camera frame).
    Frames are refined in chunks of `batch_frames`, each chunk in one vectorised loop (ChunkRefiner).
    Returns (rotations [B,J,3], translation [B,3] float32 numpy, info) with info["loss_before"],
    info["loss_after"]: the per-frame image loss (mask + weighted normal terms) [B] lists.
    frame_loss (optional): callable (posed world vertices [b,N,3], rotations [b,J,3], translation [b,3],
    rows [b] into the B frames, refresh: bool) -> per-frame image loss [b], used instead of the mask and normal
    terms (e.g. RGB and mask for the rendering evaluation); the pose priors and chunking stay as they are.
    refresh is True where the deformation is re-evaluated (every `deformation_every` steps of a chunk, and
    for the before / after losses): what frame_loss holds between steps, it recomputes then.
    flow (optional, `flow_term`; used when w_flow > 0): the optical-flow term over the refined frames and
    the frames before them; the frames must then be in time order, so an earlier chunk is refined first.
    """
    cfg = RefineConfig.from_dict(options)
    f32 = dict(dtype=torch.float32, device=variant.device)
    rot0 = torch.as_tensor(np.asarray(rotations), **f32)
    trans0 = torch.as_tensor(np.asarray(translation), **f32)
    K, w2c = torch.as_tensor(K, **f32), torch.as_tensor(world_to_cam, **f32)
    masks, normals = torch.as_tensor(masks, **f32), torch.as_tensor(normals, **f32)
    B = rot0.shape[0]
    if not (K.shape[0] == w2c.shape[0] == masks.shape[0] == normals.shape[0] == trans0.shape[0] == B):
        raise ValueError(f"refine_poses: {B} poses but K {tuple(K.shape)}, world_to_cam {tuple(w2c.shape)}, "
                         f"masks {tuple(masks.shape)}, normals {tuple(normals.shape)}, translation {tuple(trans0.shape)}")
    if shapes is not None and shapes.shape != (B, variant.num_verts, 3):
        raise ValueError(f"refine_poses: shapes must be [{B},{variant.num_verts},3], got {tuple(shapes.shape)}")
    use_flow = flow is not None and cfg.w_flow > 0 and len(flow.pairs) > 0
    if use_flow and len(flow.rows) != B:
        raise ValueError(f"refine_poses: the flow term has {len(flow.rows)} refined frames, the poses {B}")
    refiner = ChunkRefiner(variant, cfg, rot0, trans0, K, w2c, masks, normals, normal_weight, frame_loss,
                           flow if use_flow else None, shapes)

    out_rot, out_trans = rot0.clone(), trans0.clone()
    before, after = torch.zeros(B), torch.zeros(B)
    chunks = [np.arange(a, min(a + cfg.batch_frames, B)) for a in range(0, B, cfg.batch_frames)]
    bar = progress_bar(progress, len(chunks) * cfg.iterations)
    for idx in chunks:
        idx_t = torch.as_tensor(idx, device=variant.device)
        out_rot[idx_t], out_trans[idx_t], before[idx], after[idx] = refiner.refine(idx, bar)
    bar.close()
    info = {"loss_before": before.tolist(), "loss_after": after.tolist()}
    return out_rot.cpu().numpy(), out_trans.cpu().numpy(), info


def refine_test_poses(frames_path, labels_path, kind: str, variant_paths: dict, variant: str, out_poses,
                      options: dict | None = None, waft_model: str | None = None) -> dict:
    """The poses variant `variant` is evaluated with -> out_poses (poses.zarr, every frame).

    Train rows: the variant's train poses, variant_paths["poses"] when given (the poses fitted with
    the canonical shape), else the input poses (template_lbs has no fit). Test rows: those poses
    refined by `refine_poses` against the test frames' labels, the variant frozen, and with w_flow > 0
    against the images' flow between consecutive frames (the test frames and the frame before each;
    waft_model: a WAFT ONNX file, else OpenCV DIS). Reads frames without ground truth. Returns a summary (frames refined, mean image loss before and after).
    """
    cfg = RefineConfig.from_dict(options)
    frames = read_frames(frames_path, gt=False)
    model = load_variant(kind, variant_paths, name=variant, device=get_device())
    if frames.J != model.rig.num_joints:
        raise ValueError(f"{frames_path}: poses have {frames.J} joints but variant {variant}'s rig has {model.rig.num_joints}")
    rotations, translation = frames.rotations.astype(np.float32), frames.translation.astype(np.float32)
    source = "input"
    if variant_paths.get("poses"):
        fitted, _ = read_group(variant_paths["poses"])
        rotations, translation, source = fitted["rotations"].copy(), fitted["translation"].copy(), str(variant_paths["poses"])
        if rotations.shape != frames.rotations.shape or translation.shape != frames.translation.shape:
            raise ValueError(f"{variant_paths['poses']}: rotations {list(rotations.shape)} / translation "
                             f"{list(translation.shape)} do not match the frames' {list(frames.rotations.shape)}")
    test = np.sort(np.asarray(frames.split.get("test", []), dtype=np.int64))  # time order (the flow's chunks)
    summary = {"variant": variant, "train_poses": source, "refined_frames": test.tolist()}
    if len(test):
        # The test frames' targets and, for the flow term, those of the frame before each (held at its pose
        # when not refined), read once.
        ids = np.union1d(test, test[test > 0] - 1) if cfg.w_flow > 0 else test
        all_masks, all_normals, all_K, normal_weight = load_targets(labels_path, frames, cfg.resolution_scale,
                                                                    model.device, ids)
        at = torch.as_tensor(np.searchsorted(ids, test), device=model.device)
        masks, normals, K = all_masks[at], all_normals[at], all_K[at]
        w2c = frames.world_to_cam[test]
        flow = None
        if cfg.w_flow > 0:
            H, W = all_masks.shape[1:]
            flow = flow_term(model, ids, test, scaled_images(frames.images[ids], H, W, model.device), all_masks,
                             rotations[ids], translation[ids], all_K, frames.world_to_cam[ids],
                             flow_estimator(waft_model), cfg.batch_frames)
            summary["flow_pairs"] = int(len(flow.pairs))
        rot, trans, info = refine_poses(model, rotations[test], translation[test], K, w2c, masks, normals,
                                        normal_weight, options, progress=f"refine {variant}", flow=flow)
        rotations[test], translation[test] = rot, trans
        summary["loss_before"] = float(np.mean(info["loss_before"]))
        summary["loss_after"] = float(np.mean(info["loss_after"]))
        summary["per_frame"] = info
    log.info("%s: refined %d test frames, image loss %.4g -> %.4g", variant, len(test),
             summary.get("loss_before", float("nan")), summary.get("loss_after", float("nan")))
    write_group(out_poses, {"rotations": rotations, "translation": translation}, attrs={
        "provenance": {"stage": "refine_test_poses", "variant": variant, "config": dataclasses.asdict(cfg)},
        "refinement": summary,
        "layout": "rotations [T,J,3] axis-angle local; translation [T,3] metres; rows refined_frames "
                  "refined at test time, the others are the variant's train poses",
    })
    return summary
