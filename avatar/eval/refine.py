"""Test-time pose refinement: a frozen variant's poses fitted per frame to that frame's own labels.

The paper's protocol for held-out frames: shapes and networks stay frozen; only each frame's pose
(joint rotations and root translation) is refined so that the variant's rendered mask and normals
match the frame's pseudo-labels (labels.zarr: never ground truth). Every variant is refined the
same way from the same input poses, so the variants are compared on equal terms.

The pose parameterisation is fit_canonical's (avatar.train.poses): per-frame corrections d_rot
[B,J,3] and d_trans [B,3], the root's rotation correction added to its axis-angle, other joints
turned by their swing (twist about the bone removed). Per frame t the loss is

    w_mask |M_t - M^_t|_1 + w_normal * normal_loss_weight * mean(1 - n_t . n^_t) over the
    rendered-and-labelled pixels + w_pose |d_rot_t|^2 + w_trans |d_trans_t|^2,

summed over the frames of a chunk, so each frame's gradient is its own (the frames of a chunk are
rendered in one batch, vectorised). With w_smooth > 0 the chunk's frames (taken in the given order,
consecutive ids) are also tied by fit_canonical's jitter prior (avatar.train.poses.temporal_prior:
the second differences of the poses' high-frequency part, so real fast motion is not smoothed away).

Held shape (deformation_every = k > 0): every k-th step evaluates the variant's pose-dependent
canonical shape (Variant.deformation: for NJF the Jacobian field and the Poisson solve, ~80% of a step's
time on the fine mesh) at that step's poses, without gradient, and the steps until the next evaluation
pose it through the variant's skinning (Variant.skin): the gradient flows through LBS and rendering,
not through the pose dependence of the shape. That dependence is small over a refinement (njf_fine,
cpu preset: the shape moves 0.3 mm mean, 1.5 mm max, against the 27 mm mean vertex motion of the pose
corrections). On that subject's test frames k = 5 gives the test metrics of the exact gradient (k = 0)
within their own noise (Chamfer 8.128 vs 8.130 mm, NE 0.0485 vs 0.0486, PSNR 21.19 vs 21.20 dB; 50 vs
60 steps of one protocol differ as much) at ~40% of the CPU time (k = 10: ~1/3, PSNR -0.05 dB).
The losses reported before and after are those of the full variant.

The refined poses of one variant are an artifact: refine_test_poses writes
results/{dataset}/{subject}/{variant}/poses.zarr (every frame; the test rows refined).
"""

import dataclasses
import logging

import numpy as np
import torch
from tqdm import tqdm

from avatar.device import get_device
from avatar.geometry.rotations import axis_angle_to_matrix
from avatar.eval.variants import Variant, load_variant
from avatar.io.frames import read_frames
from avatar.io.store import read_group, write_group
from avatar.render.mesh import render_mesh
from avatar.train.poses import bone_axes, corrected_joints, corrected_rotations, temporal_prior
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
    """Gaussian sigma (frames) of that prior's smoothing (avatar.train.poses.temporal_prior)."""
    pose_joints: str = "all"
    """Joints whose rotations are refined: "root", "major" or "all" (avatar.train.poses.corrected_joints)."""
    resolution_scale: float = 0.5
    """Render and compare at this fraction of the frame resolution."""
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
    rendered and labelled foreground (0 for a frame without such pixels).
    """
    mask = (out["mask"] - masks).abs().mean((1, 2))  # [B]
    valid = ((masks > 0.5) & (out["face_id"] >= 0)).to(normals.dtype)  # [B,H,W]
    cos = (out["normals"] * normals).sum(-1)  # [B,H,W]
    normal = ((1.0 - cos) * valid).sum((1, 2)) / valid.sum((1, 2)).clamp_min(1.0)  # [B]
    return mask, normal


def refine_poses(variant: Variant, rotations, translation, K, world_to_cam, masks, normals,
                 normal_weight: float = 1.0, options: dict | None = None, progress: str | None = None,
                 frame_loss=None) -> tuple[np.ndarray, np.ndarray, dict]:
    """Refine the poses of B frames against their labels with the variant frozen.

    rotations [B,J,3] and translation [B,3]: the initial poses; K [B,3,3] (at the labels'
    resolution), world_to_cam [B,4,4], masks [B,H,W] in [0,1], normals [B,H,W,3] (camera frame).
    Frames are refined in chunks of `batch_frames`, each chunk in one vectorised loop.
    Returns (rotations [B,J,3], translation [B,3] float32 numpy, info) with info["loss_before"],
    info["loss_after"]: the per-frame image loss (mask + weighted normal terms) [B] lists.
    frame_loss (optional): callable (posed world vertices [b,N,3], rotations [b,J,3], translation [b,3],
    rows [b] into the B frames) -> per-frame image loss [b], used instead of the mask and normal terms
    (e.g. RGB and mask for the rendering evaluation); the pose priors and chunking stay as they are.
    """
    cfg = RefineConfig.from_dict(options)
    dev = variant.device
    f32 = dict(dtype=torch.float32, device=dev)
    rot0 = torch.as_tensor(np.asarray(rotations), **f32)
    trans0 = torch.as_tensor(np.asarray(translation), **f32)
    K, w2c = torch.as_tensor(K, **f32), torch.as_tensor(world_to_cam, **f32)
    masks, normals = torch.as_tensor(masks, **f32), torch.as_tensor(normals, **f32)
    B = rot0.shape[0]
    if not (K.shape[0] == w2c.shape[0] == masks.shape[0] == normals.shape[0] == trans0.shape[0] == B):
        raise ValueError(f"refine_poses: {B} poses but K {tuple(K.shape)}, world_to_cam {tuple(w2c.shape)}, "
                         f"masks {tuple(masks.shape)}, normals {tuple(normals.shape)}, translation {tuple(trans0.shape)}")
    H, W = masks.shape[1:]
    pose_mask = torch.as_tensor(corrected_joints(variant.rig, cfg.pose_joints), **f32)[:, None]  # [J,1]
    axes = torch.as_tensor(bone_axes(variant.rig), **f32)  # [J,3]
    w_normal = cfg.w_normal * normal_weight

    out_rot, out_trans = rot0.clone(), trans0.clone()
    before, after = torch.zeros(B), torch.zeros(B)
    chunks = [np.arange(a, min(a + cfg.batch_frames, B)) for a in range(0, B, cfg.batch_frames)]
    bar = tqdm(total=len(chunks) * cfg.iterations, desc=progress, disable=progress is None)
    for idx in chunks:
        idx_t = torch.as_tensor(idx, device=dev)
        d_rot = torch.zeros(len(idx), rot0.shape[1], 3, **f32, requires_grad=True)
        d_trans = torch.zeros(len(idx), 3, **f32, requires_grad=True)
        opt = torch.optim.Adam([d_rot, d_trans], lr=cfg.lr_pose)

        def image_loss(posed, rot, trans):  # per frame [b]
            if frame_loss is not None:
                return frame_loss(posed, rot, trans, idx_t)
            out = render_mesh(posed, variant.faces, K[idx_t], w2c[idx_t], H, W)
            m, n = frame_losses(out, masks[idx_t], normals[idx_t])
            return cfg.w_mask * m + w_normal * n

        for it in range(cfg.iterations):
            rot = corrected_rotations(rot0[idx_t], d_rot, pose_mask, axes)
            trans = trans0[idx_t] + d_trans
            if cfg.deformation_every == 0:
                posed = variant.posed(rot, trans)
            else:
                if it % cfg.deformation_every == 0:
                    with torch.no_grad():
                        shape = variant.deformation(rot)  # [b,N,3] at this step's poses, then held
                posed = variant.skin(shape, rot, trans)
            image = image_loss(posed, rot, trans)
            if it == 0:  # at the initial poses (d_rot = d_trans = 0)
                before[idx] = image.detach().cpu()
            per_frame = image + cfg.w_pose * d_rot.pow(2).sum((1, 2)) + cfg.w_trans * d_trans.pow(2).sum(1)
            loss = per_frame.sum()
            if cfg.w_smooth > 0:
                loss = loss + cfg.w_smooth * temporal_prior(axis_angle_to_matrix(rot), trans, cfg.smooth_frames)
            if not torch.isfinite(loss):
                raise FloatingPointError(f"refine_poses ({variant.name}): loss became {loss.item()}")
            opt.zero_grad()
            loss.backward()
            opt.step()
            bar.update(1)
        with torch.no_grad():
            rot = corrected_rotations(rot0[idx_t], d_rot, pose_mask, axes)
            trans = trans0[idx_t] + d_trans
            if cfg.iterations == 0:
                before[idx] = image_loss(variant.posed(rot0[idx_t], trans0[idx_t]), rot0[idx_t], trans0[idx_t]).cpu()
            after[idx] = image_loss(variant.posed(rot, trans), rot, trans).cpu()
            out_rot[idx_t], out_trans[idx_t] = rot, trans
    bar.close()
    info = {"loss_before": before.tolist(), "loss_after": after.tolist()}
    return out_rot.cpu().numpy(), out_trans.cpu().numpy(), info


def refine_test_poses(frames_path, labels_path, kind: str, variant_paths: dict, variant: str, out_poses,
                      options: dict | None = None) -> dict:
    """The poses variant `variant` is evaluated with -> out_poses (poses.zarr, every frame).

    Train rows: the variant's train poses, variant_paths["poses"] when given (the poses fitted with
    the canonical shape), else the input poses (template_lbs has no fit). Test rows: those poses
    refined by `refine_poses` against the test frames' labels, the variant frozen. Reads frames
    without ground truth. Returns a summary (frames refined, mean image loss before and after).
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
    test = np.asarray(frames.split.get("test", []), dtype=np.int64)
    summary = {"variant": variant, "train_poses": source, "refined_frames": test.tolist()}
    if len(test):
        masks, normals, K, normal_weight = load_targets(labels_path, frames, cfg.resolution_scale, model.device, test)
        w2c = frames.world_to_cam[test]
        rot, trans, info = refine_poses(model, rotations[test], translation[test], K, w2c, masks, normals,
                                        normal_weight, options, progress=f"refine {variant}")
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
