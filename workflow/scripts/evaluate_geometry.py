"""Rule evaluate_geometry: one variant's posed meshes (its refined poses) against ground truth -> eval/geometry.csv."""

from typing import TYPE_CHECKING

from avatar.eval.stage import evaluate_geometry
from avatar.logs import stage_logging

if TYPE_CHECKING:
    from snakemake.script import snakemake

with stage_logging(snakemake.log[0], "evaluate_geometry", snakemake.threads):
    evaluate_geometry(
        frames_path=snakemake.input.frames,
        kind=snakemake.params.kind,
        variant_paths={k: snakemake.input[k] for k in ("mesh", "rig", "model") if k in snakemake.input.keys()},
        poses_path=snakemake.input.refined,
        variant=snakemake.wildcards.variant,
        out_csv=snakemake.output.csv,
        options=snakemake.params.evaluation,
    )
