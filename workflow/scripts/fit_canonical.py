"""Rule fit_canonical: shaped template (+ its translation corrections, and the unshaped template it is
remeshed on) + labels + poses -> fitted coarse mesh, its rig and refined poses."""

from typing import TYPE_CHECKING

from avatar.logs import stage_logging
from avatar.train.canonical import fit_canonical

if TYPE_CHECKING:
    from snakemake.script import snakemake

with stage_logging(snakemake.log[0], "fit_canonical", snakemake.threads):
    outputs = dict(snakemake.output.items())
    outputs["checkpoint"] = snakemake.params.checkpoint
    fit_canonical(
        snakemake.input.frames, snakemake.input.labels, snakemake.input.mesh, snakemake.input.rig,
        outputs, snakemake.params.options, shape_report=snakemake.input.shape_report,
        waft_model=snakemake.params.waft or None, base_mesh_path=snakemake.input.template,
    )
