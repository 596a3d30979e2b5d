# Canonical mesh: the shaped template remeshed and fitted with the poses to the labels, then subdivided.


rule fit_canonical:
    priority: CHAIN_PRIORITY
    threads: 1
    resources:
        gpu=1,
    input:
        frames=rules.ingest_subject.output.frames,
        labels=rules.infer_labels.output.labels,
        mesh=rules.fit_body_shape.output.mesh,
        rig=rules.fit_body_shape.output.rig,
        shape_report=rules.fit_body_shape.output.report,
        template=rules.build_template.output.mesh,
        models=flow_model_files,
    output:
        mesh="results/{dataset}/{subject}/canonical/coarse.ply",
        rig=directory("results/{dataset}/{subject}/canonical/rig_coarse.zarr"),
        poses=directory("results/{dataset}/{subject}/canonical/poses.zarr"),
        report="results/{dataset}/{subject}/canonical/fit_report.json",
        curves_csv="results/{dataset}/{subject}/canonical/fit_curves.csv",
        curves_png=report(
            "results/{dataset}/{subject}/canonical/fit_curves.png",
            caption="../report/fit_curves.rst",
            category="Training",
        ),
    params:
        upstream=upstream("fit_canonical"),
        options=config["canonical"],
        waft=lambda wildcards: label_models(wildcards).get("waft", ""),
        checkpoint="results/{dataset}/{subject}/canonical/fit_checkpoint.pt",
    log:
        "results/{dataset}/{subject}/logs/fit_canonical.log",
    benchmark:
        "results/{dataset}/{subject}/benchmarks/fit_canonical.tsv"
    conda:
        "../../envs/avatar.yaml"
    script:
        "../scripts/fit_canonical.py"


rule subdivide_canonical:
    threads: 1
    input:
        mesh=rules.fit_canonical.output.mesh,
        rig=rules.fit_canonical.output.rig,
    output:
        mesh="results/{dataset}/{subject}/canonical/fine.ply",
        rig=directory("results/{dataset}/{subject}/canonical/rig_fine.zarr"),
    params:
        upstream=upstream("subdivide_canonical"),
        options=config["subdivision"],
    log:
        "results/{dataset}/{subject}/logs/subdivide_canonical.log",
    benchmark:
        "results/{dataset}/{subject}/benchmarks/subdivide_canonical.tsv"
    conda:
        "../../envs/avatar.yaml"
    script:
        "../scripts/subdivide_canonical.py"
