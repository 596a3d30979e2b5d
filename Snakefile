# JacobianAvatar: one monocular video -> an animatable avatar.
# Targets: results/{dataset}/{subject}/metrics.csv, or `all` for every configured subject.
# Own targets (not in `all`): export (export/avatar.glb), animate (animation/{motion}.mp4),
# report (report.html), summary (results/summary.csv), infer_flow (flow.zarr, which the report reads; no training
# or evaluation stage does); `snakemake --report report.zip <targets>` after a run.

configfile: "config/config.yaml"


report: "workflow/report/workflow.rst"


include: "workflow/rules/common.smk"
include: "workflow/rules/frames.smk"
include: "workflow/rules/template.smk"
include: "workflow/rules/labels.smk"
include: "workflow/rules/shape.smk"
include: "workflow/rules/canonical.smk"
include: "workflow/rules/njf.smk"
include: "workflow/rules/gaussians.smk"
include: "workflow/rules/evaluate.smk"
include: "workflow/rules/export.smk"
include: "workflow/rules/report.smk"


rule all:
    default_target: True
    input:
        all_targets(),
