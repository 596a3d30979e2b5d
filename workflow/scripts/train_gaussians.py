"""Rule train_gaussians: frozen njf_fine geometry + train frames -> gaussians/ (model.pt, canonical 3DGS PLY)."""

from typing import TYPE_CHECKING

from avatar.logs import stage_logging
from avatar.train.gaussians import train_gaussians

if TYPE_CHECKING:
    from snakemake.script import snakemake

with stage_logging(snakemake.log[0], "train_gaussians", snakemake.threads):
    inp = snakemake.input
    train_gaussians(
        inp.frames, inp.labels, inp.model, inp.mesh, inp.rig, inp.poses,
        outputs={**dict(snakemake.output.items()), "checkpoint": snakemake.params.checkpoint},
        options=snakemake.params.options, waft_model=snakemake.params.waft or None,
    )
