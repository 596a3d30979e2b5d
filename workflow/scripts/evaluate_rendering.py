"""Rule evaluate_rendering: one variant's images at its refined poses -> eval/rendering.csv and side-by-side PNGs."""

from typing import TYPE_CHECKING

from avatar.eval.rendering import evaluate_rendering
from avatar.logs import stage_logging

if TYPE_CHECKING:
    from snakemake.script import snakemake

with stage_logging(snakemake.log[0], "evaluate_rendering", snakemake.threads):
    evaluate_rendering(
        frames_path=snakemake.input.frames,
        labels_path=snakemake.input.labels,
        kind=snakemake.params.kind,
        variant_paths={k: snakemake.input[k] for k in ("model", "mesh", "rig", "gaussians", "train_poses") if k in snakemake.input.keys()},
        variant=snakemake.wildcards.variant,
        poses_path=snakemake.input.poses,
        out_csv=snakemake.output.csv,
        images_dir=snakemake.output.images,
        options=snakemake.params.options,
        refinement=snakemake.params.refinement,
    )
