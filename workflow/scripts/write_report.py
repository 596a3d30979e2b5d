"""Rule report: everything a subject has -> results/{dataset}/{subject}/report.html."""

from pathlib import Path
from typing import TYPE_CHECKING

from avatar.logs import stage_logging
from avatar.report.subject import run_report

if TYPE_CHECKING:
    from snakemake.script import snakemake

with stage_logging(snakemake.log[0], "report", snakemake.threads):
    run_report(
        subject_dir=Path(snakemake.input.metrics).parent,
        out_html=snakemake.output.html,
        dataset=snakemake.wildcards.dataset,
        subject=snakemake.wildcards.subject,
        options=dict(snakemake.params.options),
        kind=snakemake.params.kind,
        files={k: snakemake.input[k] for k in ("mesh", "rig", "model", "gaussians") if k in snakemake.input.keys()},
        frames_path=snakemake.input.frames,
        colors_path=snakemake.input.colors,
        poses_path=snakemake.input.test_poses,
        spread_path=snakemake.input.spread or None,
    )
