"""Rule summary: every configured subject's metrics.csv -> results/summary.csv and summary.html."""

from typing import TYPE_CHECKING

from avatar.logs import stage_logging
from avatar.report.summary import write_summary

if TYPE_CHECKING:
    from snakemake.script import snakemake

with stage_logging(snakemake.log[0], "summary", snakemake.threads):
    write_summary(list(snakemake.input.metrics), snakemake.output.csv, snakemake.output.html)
