"""Rules train_njf_coarse / train_njf_fine: canonical mesh + labels + poses -> one NJF variant's model."""

from typing import TYPE_CHECKING

from avatar.logs import stage_logging
from avatar.train.njf import train_njf

if TYPE_CHECKING:
    from snakemake.script import snakemake

stage = snakemake.rule.removeprefix("train_njf_")
with stage_logging(snakemake.log[0], snakemake.rule, snakemake.threads):
    inp = snakemake.input
    outputs = {**dict(snakemake.output.items()), "checkpoint": snakemake.params.checkpoint}
    coarse = {"model": inp.coarse_model, "mesh": inp.coarse_mesh, "rig": inp.coarse_rig} if "coarse_model" in inp.keys() else None
    train_njf(
        inp.frames, inp.labels, inp.mesh, inp.rig, inp.poses, inp.sdf_mesh, outputs, snakemake.params.options,
        stage=stage, coarse=coarse, waft_model=snakemake.params.waft or None, variant=snakemake.wildcards.variant,
    )
