"""Rule animate: the configured avatar driven by one motion -> animation/{motion}.mp4 and _normals.mp4."""

from typing import TYPE_CHECKING

from avatar.animate.stage import run_animate
from avatar.logs import stage_logging

if TYPE_CHECKING:
    from snakemake.script import snakemake

with stage_logging(snakemake.log[0], f"animate_{snakemake.wildcards.motion}", snakemake.threads):
    run_animate(
        kind=snakemake.params.kind,
        files={k: snakemake.input[k] for k in ("mesh", "rig", "poses", "model", "gaussians") if k in snakemake.input.keys()},
        frames_path=snakemake.input.frames,
        colors_path=snakemake.input.colors,
        motion=snakemake.wildcards.motion,
        out_rgb=snakemake.output.rgb,
        out_normals=snakemake.output.normals,
        out_json=snakemake.output.summary,
        animation=dict(snakemake.params.animation),
    )
