"""Quality of the classical label fallbacks on the synthetic subject, against its ground truth.

    python -m experiments.labels_quality --json out.json [--frames 30 --size 256] [--masks-only]
    (experiments/results/labels_quality_masks.json: --masks-only at the defaults, idle 2-core CPU)

Masks, today's classical method ("classical", classical_masks) beside the pose-guided one
("pose_guided", template_masks: the default template projected by the noisy input poses, its scale
adapted), on the default subject and on each of --motions (default turn_and_bend, stand_still, fast_turn):
mask_iou_<method>_<motion> and mask_iou_min_<method>_<motion>, mask_seconds_<method>_<motion>,
mask_implausible_<motion> (frames the pose-guided method warned about), mask_template_scale_<motion>;
--phenotype (JSON) makes subjects of another build; --synthetic (JSON, SynthConfig keys) overrides more of
the subjects, e.g. the second demo subject (config/second_subject.yaml: seed 7, its phenotype,
texture_scale_m 0.12, wrinkle_amplitude_mm 15, pose_noise_frames 4, with --motions fast_turn).
--masks-only skips the rest.

Keys on the default subject: mask_iou (mean over frames, classical), normal_err_deg (mean angle on pixels inside both the true and
the estimated mask), flow from frames alone (t >= 1, mean end-point error per frame, averaged):
- flow_epe_<method>: on the true foreground of frame t-1 (every pixel, the original protocol);
- flow_epe_<method>_covisible: on foreground pixels whose surface point is also visible at t
  (avatar.synth.visibility.covisible, a depth test at t); _occluded on the rest of the foreground,
  whose point is hidden at t or leaves the image, so no image-based estimate can find it;
- flow_covisible_fraction, gt_flow_mag_fg / gt_flow_mag_covisible (mean true flow length);
- flow_ms_<method>: median time per pair;
- the "dis" estimator is the one infer_flow uses by default (FLOW_OPTIONS: "medium" refined to full
  resolution); flow_epe_dis_preset_covisible / flow_ms_dis_preset: the plain "medium" preset, which
  stops at half resolution;
- gt_warp_gray_err: mean |I_t(x + flow) - I_{t-1}(x)| in gray levels on covisible pixels with the
  true flow (texture interpolation and shading change; 0 would be a perfectly brightness-constant pair).
Residual: residual_ms (ResidualFlow("opencv_dis") per call at this size), residual_epe_<backend>
(seed = truth + (2, -2) px; end-point error of W + dW on the foreground, and _covisible).
"""

import argparse
import json
import time

import cv2
import numpy as np
import torch

from avatar.body.template import build_anny_template
from avatar.labels.classical_masks import classical_masks
from avatar.labels.classical_normals import classical_normals
from avatar.labels.stage import FLOW_OPTIONS
from avatar.labels.flow_cv import DisFlow, make_estimator, sample
from avatar.labels.pose_guided_masks import template_masks
from avatar.labels.residual import ResidualFlow
from avatar.synth.subject import SynthConfig, generate_subject
from avatar.synth.visibility import covisible


def flow_errors(estimate, images, gt_flow, fg, vis) -> dict:
    """Per-frame mean EPE of estimate(a, b) on fg [T,H,W] (t-1's mask), vis and fg & ~vis, plus ms per pair."""
    e_fg, e_vis, e_occ, times = [], [], [], []
    for t in range(1, len(images)):
        t0 = time.perf_counter()
        f = estimate(images[t - 1], images[t])
        times.append(time.perf_counter() - t0)
        d = np.linalg.norm(f - gt_flow[t], axis=-1)  # [H,W]
        occ = fg[t - 1] & ~vis[t]
        e_fg.append(d[fg[t - 1]].mean())
        e_vis.append(d[vis[t]].mean())
        if occ.any():
            e_occ.append(d[occ].mean())
    return {"fg": float(np.mean(e_fg)), "covisible": float(np.mean(e_vis)),
            "occluded": float(np.mean(e_occ)) if e_occ else None, "ms": float(np.median(times) * 1000)}  # fmt: skip


def mask_iou(masks: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Per-frame IoU of uint8 masks [T,H,W] against bool truth [T,H,W]."""
    est = masks > 127
    return (est & truth).sum((1, 2)) / np.maximum((est | truth).sum((1, 2)), 1)


def compare_masks(frames, template, motion: str) -> dict:
    """Classical vs pose-guided mask IoU on one synthetic subject (keys suffixed with the motion)."""
    truth = frames.gt.masks > 127
    out = {}
    train = frames.split["train"]  # the label models learn from the train split, as infer_labels' do
    t0 = time.perf_counter()
    classical, _ = classical_masks(frames.images, progress=False, frames=train)
    out[f"mask_seconds_classical_{motion}"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    guided, prov = template_masks(frames.images, template.verts, template.faces, template.rig, frames.rotations,
                                  frames.translation, frames.K, frames.world_to_cam, progress=False, model_frames=train)
    out[f"mask_seconds_pose_guided_{motion}"] = time.perf_counter() - t0
    for name, m in (("classical", classical), ("pose_guided", guided)):
        iou = mask_iou(m, truth)
        out[f"mask_iou_{name}_{motion}"], out[f"mask_iou_min_{name}_{motion}"] = float(iou.mean()), float(iou.min())
    out[f"mask_implausible_{motion}"] = prov["implausible_frames"]
    out[f"mask_template_scale_{motion}"] = prov["template_scale"]
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", required=True, help="output JSON path")
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--motions", default="turn_and_bend,stand_still,fast_turn", help="comma-separated synthetic motions")
    ap.add_argument("--masks-only", action="store_true", help="only the mask comparison")
    ap.add_argument("--phenotype", default=None, help="JSON Anny phenotype of the subjects (default: the synthetic default)")
    ap.add_argument("--synthetic", default=None, help="JSON SynthConfig overrides of the subjects (beside --seed, --phenotype)")
    args = ap.parse_args()

    template = build_anny_template()
    out = {"frames": args.frames, "size": args.size, "seed": args.seed, "phenotype": args.phenotype,
           "synthetic": args.synthetic}
    subjects = {}
    for motion in args.motions.split(","):
        build = json.loads(args.synthetic) if args.synthetic else {}
        build.update({"phenotype": json.loads(args.phenotype)} if args.phenotype else {})
        subjects[motion] = generate_subject(SynthConfig(seed=args.seed, n_frames=args.frames, height=args.size,
                                                        width=args.size, motion=motion, **build))
        out.update(compare_masks(subjects[motion], template, motion))
    if args.masks_only:
        write(out, args.json)
        return

    frames = subjects.get("turn_and_bend") or generate_subject(
        SynthConfig(seed=args.seed, n_frames=args.frames, height=args.size, width=args.size))
    images, gt = frames.images, frames.gt
    truth = gt.masks > 127

    t0 = time.perf_counter()
    masks, mprov = classical_masks(images, progress=False, frames=frames.split["train"])
    out["mask_seconds"] = time.perf_counter() - t0
    est = masks > 127
    iou = mask_iou(masks, truth)
    out["mask_iou"], out["mask_iou_min"] = float(iou.mean()), float(iou.min())
    out["static_camera"] = mprov["static_camera"]["static"]

    normals, _ = classical_normals(masks, progress=False)
    both = est & truth
    cos = np.clip((normals * gt.normals).sum(-1), -1, 1)
    out["normal_err_deg"] = float(np.degrees(np.arccos(cos[both])).mean())

    gt_verts, gt_faces = gt.sequence()  # [T,N,3], [F,3]: the synthetic subject's fixed topology
    vis = covisible(torch.as_tensor(gt_verts), torch.as_tensor(gt_faces), torch.as_tensor(frames.K),
                    torch.as_tensor(frames.world_to_cam), frames.H, frames.W).numpy()  # fmt: skip
    pairs = range(1, len(images))
    out["flow_covisible_fraction"] = float(sum(vis[t].sum() for t in pairs) / sum(truth[t - 1].sum() for t in pairs))
    dis = make_estimator("dis", preset=FLOW_OPTIONS["dis_preset"], **FLOW_OPTIONS["dis"])
    for name, estimator in (("dis", dis), ("farneback", make_estimator("farneback"))):
        r = flow_errors(estimator, images, gt.flow, truth, vis)
        out[f"flow_epe_{name}"], out[f"flow_epe_{name}_covisible"] = r["fg"], r["covisible"]
        out[f"flow_epe_{name}_occluded"], out[f"flow_ms_{name}"] = r["occluded"], r["ms"]
    r = flow_errors(DisFlow("medium"), images, gt.flow, truth, vis)
    out["flow_epe_dis_preset_covisible"], out["flow_ms_dis_preset"] = r["covisible"], r["ms"]
    mag = np.linalg.norm(gt.flow, axis=-1)  # [T,H,W]
    out["gt_flow_mag_fg"] = float(np.mean([mag[t][truth[t - 1]].mean() for t in pairs]))
    out["gt_flow_mag_covisible"] = float(np.mean([mag[t][vis[t]].mean() for t in pairs]))
    gray = np.stack([cv2.cvtColor(im, cv2.COLOR_RGB2GRAY) for im in images]).astype(np.float32)  # [T,H,W]
    out["gt_warp_gray_err"] = float(np.mean([np.abs(sample(gray[t], gt.flow[t]) - gray[t - 1])[vis[t]].mean() for t in pairs]))

    for backend in ("opencv_dis", "opencv_farneback"):
        rf = ResidualFlow(backend)
        errs, errs_vis, times = [], [], []
        for t in pairs:
            w = gt.flow[t] + np.float32([2.0, -2.0])
            t1 = time.perf_counter()
            dw = rf.residual(images[t - 1], images[t], w)
            times.append(time.perf_counter() - t1)
            d = np.linalg.norm(w + dw - gt.flow[t], axis=-1)
            errs.append(d[truth[t - 1]].mean())
            errs_vis.append(d[vis[t]].mean())
        out[f"residual_epe_{backend}"] = float(np.mean(errs))
        out[f"residual_epe_{backend}_covisible"] = float(np.mean(errs_vis))
        out[f"residual_ms_{backend}"] = float(np.median(times) * 1000)
    out["residual_ms"] = out["residual_ms_opencv_dis"]
    out["residual_seed_epe"] = float(np.hypot(2.0, 2.0))

    write(out, args.json)


def write(out: dict, path: str) -> None:
    with open(path, "w") as f:
        json.dump(out, f, indent=2)
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
