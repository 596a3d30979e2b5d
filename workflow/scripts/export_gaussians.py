"""Rule export_gaussians: the Gaussians -> export/gaussians_canonical.ply and the same posed at one frame."""

from typing import TYPE_CHECKING

from avatar.logs import stage_logging
from avatar.train.gaussians import export_gaussians

if TYPE_CHECKING:
    from snakemake.script import snakemake

with stage_logging(snakemake.log[0], "export_gaussians", snakemake.threads):
    inp = snakemake.input
    export_gaussians(inp.gaussians, inp.model, inp.mesh, inp.rig, inp.frames, inp.poses, snakemake.params.frame,
                     snakemake.output.canonical, snakemake.output.posed, train_poses_path=inp.train_poses)
