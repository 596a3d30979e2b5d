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
        mesh=subject_path("canonical/coarse.ply"),
        rig=directory(subject_path("canonical/rig_coarse.zarr")),
        poses=directory(subject_path("canonical/poses.zarr")),
        report=subject_path("canonical/fit_report.json"),
        curves_csv=subject_path("canonical/fit_curves.csv"),
        curves_png=report(
            subject_path("canonical/fit_curves.png"),
            caption="../report/fit_curves.rst",
            category="Training",
        ),
    params:
        upstream=upstream("fit_canonical"),
        options=config["canonical"],
        waft=waft_model,
        checkpoint=subject_path("canonical/fit_checkpoint.pt"),
    log:
        subject_path("logs/fit_canonical.log"),
    benchmark:
        subject_path("benchmarks/fit_canonical.tsv")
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
        mesh=subject_path("canonical/fine.ply"),
        rig=directory(subject_path("canonical/rig_fine.zarr")),
    params:
        upstream=upstream("subdivide_canonical"),
        options=config["subdivision"],
    log:
        subject_path("logs/subdivide_canonical.log"),
    benchmark:
        subject_path("benchmarks/subdivide_canonical.tsv")
    conda:
        "../../envs/avatar.yaml"
    script:
        "../scripts/subdivide_canonical.py"
