"""Rule align_train_poses: the fitted train poses aligned against the train frames' RGB with a frozen NJF
variant's mesh colours -> gaussians/aligned_poses.zarr (train_gaussians' poses)."""

from typing import TYPE_CHECKING

from avatar.eval.rgb_refine import align_train_poses
from avatar.logs import stage_logging

if TYPE_CHECKING:
    from snakemake.script import snakemake

with stage_logging(snakemake.log[0], "align_train_poses", snakemake.threads):
    inp = snakemake.input
    align_train_poses(
        inp.frames, inp.labels, {"model": inp.model, "mesh": inp.mesh, "rig": inp.rig}, inp.poses, snakemake.output.poses, options=snakemake.params.options, refinement=snakemake.params.refinement,
    )
