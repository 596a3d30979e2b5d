# JacobianAvatar: one monocular video -> an animatable avatar.
# Targets: results/{dataset}/{subject}/metrics.csv, or `all` for every configured subject.

configfile: "config/config.yaml"


include: "workflow/rules/common.smk"
include: "workflow/rules/frames.smk"
include: "workflow/rules/template.smk"
include: "workflow/rules/labels.smk"
include: "workflow/rules/canonical.smk"
include: "workflow/rules/njf.smk"
include: "workflow/rules/gaussians.smk"
include: "workflow/rules/evaluate.smk"


rule all:
    default_target: True
    input:
        all_targets(),
