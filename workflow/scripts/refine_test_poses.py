"""Rule refine_test_poses: a frozen variant's test-frame poses refined against their labels -> eval/poses.zarr."""

from typing import TYPE_CHECKING

from avatar.eval.refine import refine_test_poses
from avatar.logs import stage_logging

if TYPE_CHECKING:
    from snakemake.script import snakemake

with stage_logging(snakemake.log[0], "refine_test_poses", snakemake.threads):
    refine_test_poses(
        frames_path=snakemake.input.frames,
        labels_path=snakemake.input.labels,
        kind=snakemake.params.kind,
        variant_paths={k: snakemake.input[k] for k in ("mesh", "rig", "model", "poses") if k in snakemake.input.keys()},
        variant=snakemake.wildcards.variant,
        out_poses=snakemake.output.poses,
        options=snakemake.params.options,
        waft_model=snakemake.params.waft or None,
    )
