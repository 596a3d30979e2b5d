"""Quality of the classical label fallbacks on the synthetic subject, against its ground truth.

    python benchmarks/labels_quality.py --json out.json [--frames 30 --size 256]

Keys: mask_iou (mean over frames), normal_err_deg (mean angle on pixels inside both the true and
the estimated mask), flow_epe_dis / flow_epe_farneback (mean end-point error on the true
foreground of frame t-1, t >= 1, from frames alone), residual_ms (ResidualFlow("opencv_dis") per
call at this size, seeded with the true flow), plus residual_epe_* (seed = truth + (2, -2) px;
end-point error of W + dW).
"""

import argparse
import json
import time

import numpy as np

from avatar.labels.classical_masks import classical_masks
from avatar.labels.classical_normals import classical_normals
from avatar.labels.flow_cv import make_estimator
from avatar.labels.residual import ResidualFlow
from avatar.synth.subject import SynthConfig, generate_subject


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", required=True, help="output JSON path")
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    frames = generate_subject(SynthConfig(seed=args.seed, n_frames=args.frames, height=args.size, width=args.size))
    images, gt = frames.images, frames.gt
    truth = gt.masks > 127
    out = {"frames": args.frames, "size": args.size, "seed": args.seed}

    t0 = time.perf_counter()
    masks, mprov = classical_masks(images, progress=False)
    out["mask_seconds"] = time.perf_counter() - t0
    est = masks > 127
    iou = (est & truth).sum((1, 2)) / np.maximum((est | truth).sum((1, 2)), 1)
    out["mask_iou"], out["mask_iou_min"] = float(iou.mean()), float(iou.min())
    out["static_camera"] = mprov["static_camera"]["static"]

    normals, _ = classical_normals(masks, progress=False)
    both = est & truth
    cos = np.clip((normals * gt.normals).sum(-1), -1, 1)
    out["normal_err_deg"] = float(np.degrees(np.arccos(cos[both])).mean())

    for method in ("dis", "farneback"):
        flow_est = make_estimator(method, **({"preset": "medium"} if method == "dis" else {}))
        errs = [np.linalg.norm(flow_est(images[t - 1], images[t]) - gt.flow[t], axis=-1)[truth[t - 1]].mean() for t in range(1, len(images))]
        out[f"flow_epe_{method}"] = float(np.mean(errs))
    out["gt_flow_mag_fg"] = float(np.mean([np.linalg.norm(gt.flow[t], axis=-1)[truth[t - 1]].mean() for t in range(1, len(images))]))

    for backend in ("opencv_dis", "opencv_farneback"):
        rf = ResidualFlow(backend)
        errs, times = [], []
        for t in range(1, len(images)):
            w = gt.flow[t] + np.float32([2.0, -2.0])
            t1 = time.perf_counter()
            dw = rf.residual(images[t - 1], images[t], w)
            times.append(time.perf_counter() - t1)
            errs.append(np.linalg.norm(w + dw - gt.flow[t], axis=-1)[truth[t - 1]].mean())
        out[f"residual_epe_{backend}"] = float(np.mean(errs))
        out[f"residual_ms_{backend}"] = float(np.median(times) * 1000)
    out["residual_ms"] = out["residual_ms_opencv_dis"]
    out["residual_seed_epe"] = float(np.hypot(2.0, 2.0))

    with open(args.json, "w") as f:
        json.dump(out, f, indent=2)
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
