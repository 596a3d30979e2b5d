"""Stage collect_metrics: the per-subject metrics table, one row per variant and split."""

import logging

import pandas as pd

from avatar.io.atomic import atomic_path
from avatar.io.frames import open_frames

log = logging.getLogger(__name__)

METRIC_COLUMNS = [
    "dataset", "subject", "variant", "split", "n_frames",
    "chamfer_mm", "chamfer_sq_cm2", "f1_1cm", "f1_2cm", "normal_error",
    "psnr", "ssim", "lpips",
    "data_source",
    "rot_err_deg", "trans_err_cm",
    "chamfer_unaligned_mm", "rot_err_major_deg",
]
RENDERING = ["psnr", "ssim", "lpips"]
MEANS = ["chamfer_mm", "chamfer_sq_cm2", "f1_1cm", "f1_2cm", "normal_error", "rot_err_deg", "trans_err_cm",
         "chamfer_unaligned_mm", "rot_err_major_deg"]


def collect_metrics(frames_path, geometry_csvs, variants, dataset, subject, out_csv,
                    rendering_csvs=(), rendering_variants=()) -> pd.DataFrame:
    """Average each variant's per-frame rows per split into `out_csv`.

    Rendering columns (psnr, ssim, lpips) come from evaluate_rendering's CSVs (`rendering_csvs`, one
    per name in `rendering_variants`) and stay empty for variants that render no colour. rot_err_deg and
    trans_err_cm are the pose errors of the poses the variant is driven by (mean geodesic angle over
    all joints in degrees, and root translation in cm) against ground truth; chamfer_unaligned_mm is
    chamfer_mm without ICP (pose errors show there); rot_err_major_deg is rot_err_deg over the
    major joints (root, spine, neck, head, limbs). The table serves metrics.csv and ablation.csv.
    """
    variants, geometry_csvs = list(variants), list(geometry_csvs)
    if len(variants) != len(geometry_csvs):
        raise ValueError(f"collect_metrics: {len(variants)} variants {variants} but {len(geometry_csvs)} geometry CSVs")
    data_source = open_frames(frames_path).provenance.get("data_source", "unknown")
    rows = []
    for variant, path in zip(variants, geometry_csvs):
        df = pd.read_csv(path)
        if df.empty:
            rows.append({"variant": variant, "split": "all", "n_frames": 0})
            continue
        for split, part in df.groupby("split", sort=False):
            row = {"variant": variant, "split": split, "n_frames": len(part)}
            row.update({c: part[c].mean() for c in MEANS if c in part})
            rows.append(row)
    table = pd.DataFrame(rows)
    rendering_variants, rendering_csvs = list(rendering_variants), list(rendering_csvs)
    if len(rendering_variants) != len(rendering_csvs):
        raise ValueError(f"collect_metrics: {len(rendering_variants)} rendering variants {rendering_variants} "
                         f"but {len(rendering_csvs)} rendering CSVs")
    if rendering_csvs:
        parts = [pd.read_csv(path).assign(variant=variant) for variant, path in zip(rendering_variants, rendering_csvs)]
        groups = pd.concat(parts).groupby(["variant", "split"], sort=False)
        means = groups[RENDERING].mean().join(groups.size().rename("n_rendered")).reset_index()
        # Outer: without ground truth (no geometry rows per split) the images are still measured (label masks).
        table = table.merge(means, on=["variant", "split"], how="outer", sort=False)
        rank = {v: i for i, v in enumerate(list(variants) + rendering_variants)}  # an outer merge sorts the keys
        table = table.sort_values("variant", key=lambda c: c.map(rank), kind="stable").reset_index(drop=True)
        table["n_frames"] = table["n_frames"].fillna(table.pop("n_rendered"))
    table["dataset"], table["subject"], table["data_source"] = dataset, subject, data_source
    table = table.reindex(columns=METRIC_COLUMNS)
    log.info("metrics:\n%s", table.to_string(index=False))
    with atomic_path(out_csv) as tmp:
        table.to_csv(tmp, index=False, float_format="%.6g")
    return table
