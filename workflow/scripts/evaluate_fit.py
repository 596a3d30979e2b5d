"""Rule evaluate_fit: the canonical fit's shape and train-pose errors against ground truth -> fit_quality.json."""

from typing import TYPE_CHECKING

from avatar.eval.fit_quality import fit_quality
from avatar.logs import stage_logging

if TYPE_CHECKING:
    from snakemake.script import snakemake

with stage_logging(snakemake.log[0], "evaluate_fit", snakemake.threads):
    fit_quality(
        frames_path=snakemake.input.frames,
        template_path=snakemake.input.template,
        mesh_path=snakemake.input.mesh,
        rig_path=snakemake.input.rig,
        poses_path=snakemake.input.poses,
        out_json=snakemake.output.report,
    )
