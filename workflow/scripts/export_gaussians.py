"""Rule export_gaussians: the Gaussians at the rest pose -> export/gaussians_canonical.ply."""

from typing import TYPE_CHECKING

from avatar.logs import stage_logging
from avatar.train.gaussians import export_canonical_gaussians

if TYPE_CHECKING:
    from snakemake.script import snakemake

with stage_logging(snakemake.log[0], "export_gaussians", snakemake.threads):
    inp = snakemake.input
    export_canonical_gaussians(inp.gaussians, inp.model, inp.mesh, inp.rig, snakemake.output.ply)
