"""Rule ingest_subject: a subject folder (or the synthetic stand-in) -> frames.zarr."""

from typing import TYPE_CHECKING

from avatar.ingest import ingest_subject
from avatar.logs import stage_logging

if TYPE_CHECKING:
    from snakemake.script import snakemake

with stage_logging(snakemake.log[0], "ingest_subject", snakemake.threads):
    ingest_subject(snakemake.params.source, snakemake.output.frames, snakemake.params.rig)
