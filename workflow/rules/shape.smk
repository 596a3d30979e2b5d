# Body shape: the template's phenotype, global scale and root translations fitted to the train frames.


rule fit_body_shape:
    priority: CHAIN_PRIORITY
    threads: 1
    resources:
        gpu=1,
    input:
        frames=rules.ingest_subject.output.frames,
        labels=rules.infer_labels.output.labels,
        mesh=rules.build_template.output.mesh,
        rig=rules.build_template.output.rig,
    output:
        mesh=subject_path("template/shaped.ply"),
        rig=directory(subject_path("template/shaped_rig.zarr")),
        report=subject_path("template/shape_report.json"),
    params:
        upstream=upstream("fit_body_shape"),
        options=config["body_shape"],
        checkpoint=subject_path("template/shape_checkpoint.pt"),
    log:
        subject_path("logs/fit_body_shape.log"),
    benchmark:
        subject_path("benchmarks/fit_body_shape.tsv")
    conda:
        "../../envs/avatar.yaml"
    script:
        "../scripts/fit_body_shape.py"
