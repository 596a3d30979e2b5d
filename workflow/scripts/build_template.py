"""Rule build_template: the body template in the canonical frame -> mesh.ply and rig.zarr."""

from typing import TYPE_CHECKING

from avatar.body.template import export_template
from avatar.logs import stage_logging

if TYPE_CHECKING:
    from snakemake.script import snakemake

with stage_logging(snakemake.log[0], "build_template", snakemake.threads):
    phenotype = dict(snakemake.params.template.get("phenotype") or {}) or None
    export_template(snakemake.output.mesh, snakemake.output.rig, phenotype=phenotype)
