"""Rule export_gaussians_frame: the Gaussians posed at gaussians.export_frame -> export/gaussians_frame_{t}.ply."""

from typing import TYPE_CHECKING

from avatar.logs import stage_logging
from avatar.train.gaussians import export_posed_gaussians

if TYPE_CHECKING:
    from snakemake.script import snakemake

with stage_logging(snakemake.log[0], "export_gaussians_frame", snakemake.threads):
    inp = snakemake.input
    export_posed_gaussians(inp.gaussians, inp.model, inp.mesh, inp.rig, inp.frames, inp.poses, snakemake.params.frame,
                           snakemake.output.ply, train_poses_path=inp.train_poses)
