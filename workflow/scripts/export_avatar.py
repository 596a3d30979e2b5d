"""Rule export: the configured avatar -> export/ (avatar.glb, mesh_canonical.ply, motion_frames/, export.json)."""

from pathlib import Path
from typing import TYPE_CHECKING

from avatar.export.stage import run_export
from avatar.logs import stage_logging

if TYPE_CHECKING:
    from snakemake.script import snakemake

with stage_logging(snakemake.log[0], "export", snakemake.threads):
    run_export(
        kind=snakemake.params.kind,
        files={k: snakemake.input[k] for k in ("mesh", "rig", "poses", "model", "gaussians") if k in snakemake.input.keys()},
        frames_path=snakemake.input.frames,
        out_dir=Path(snakemake.output.glb).parent,
        avatar_options=dict(snakemake.params.avatar),
        export_options=dict(snakemake.params.export),
        animation=dict(snakemake.params.animation),
    )
