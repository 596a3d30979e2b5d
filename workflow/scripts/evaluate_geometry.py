"""Rule evaluate_geometry: one variant's posed meshes against ground truth -> eval/geometry.csv."""

from typing import TYPE_CHECKING

from avatar.eval.stage import evaluate_geometry
from avatar.logs import stage_logging

if TYPE_CHECKING:
    from snakemake.script import snakemake

with stage_logging(snakemake.log[0], "evaluate_geometry", snakemake.threads):
    evaluate_geometry(
        frames_path=snakemake.input.frames,
        mesh_path=snakemake.input.mesh,
        rig_path=snakemake.input.rig,
        poses_path=snakemake.input.get("poses"),
        variant=snakemake.wildcards.variant,
        out_csv=snakemake.output.csv,
        options=snakemake.params.evaluation,
    )
