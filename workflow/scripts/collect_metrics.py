"""Rule collect_metrics: per-variant geometry and rendering CSVs -> metrics.csv (one row per variant and split)."""

from typing import TYPE_CHECKING

from avatar.eval.collect import collect_metrics
from avatar.logs import stage_logging

if TYPE_CHECKING:
    from snakemake.script import snakemake

with stage_logging(snakemake.log[0], "collect_metrics", snakemake.threads):
    collect_metrics(
        frames_path=snakemake.input.frames,
        geometry_csvs=list(snakemake.input.geometry),
        variants=list(snakemake.params.variants),
        dataset=snakemake.wildcards.dataset,
        subject=snakemake.wildcards.subject,
        out_csv=snakemake.output.csv,
        rendering_csvs=list(snakemake.input.rendering) if "rendering" in snakemake.input.keys() else [],
        rendering_variants=list(snakemake.params.get("rendering_variants", [])),
    )
