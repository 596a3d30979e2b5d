"""Rule subdivide_canonical: coarse canonical mesh -> fine mesh with interpolated skin weights."""

from typing import TYPE_CHECKING

from avatar.logs import stage_logging
from avatar.train.subdivision import subdivide_canonical

if TYPE_CHECKING:
    from snakemake.script import snakemake

with stage_logging(snakemake.log[0], "subdivide_canonical", snakemake.threads):
    opts = snakemake.params.options
    subdivide_canonical(
        snakemake.input.mesh, snakemake.input.rig, snakemake.output.mesh, snakemake.output.rig,
        levels=opts["levels"], method=opts["method"],
    )
