"""Rule fit_body_shape: template + labels + poses -> shaped template mesh, its rig and the shape report."""

from typing import TYPE_CHECKING

from avatar.logs import stage_logging
from avatar.train.body_shape import fit_body_shape

if TYPE_CHECKING:
    from snakemake.script import snakemake

with stage_logging(snakemake.log[0], "fit_body_shape", snakemake.threads):
    outputs = dict(snakemake.output.items())
    outputs["checkpoint"] = snakemake.params.checkpoint
    fit_body_shape(
        snakemake.input.frames, snakemake.input.labels, snakemake.input.mesh, snakemake.input.rig,
        outputs, snakemake.params.options,
    )
