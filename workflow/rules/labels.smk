# Pseudo-labels: masks and normals (Sapiens ONNX or OpenCV fallbacks), and optical flow (WAFT ONNX or OpenCV).
# Both read the template rig first: the poses' joint count and order are checked before any work.


rule infer_labels:
    priority: CHAIN_PRIORITY
    threads: 1
    input:
        frames=rules.ingest_subject.output.frames,
        rig=rules.build_template.output.rig,
        models=label_model_files,
        mesh=rules.build_template.output.mesh,
    output:
        labels=directory(subject_path("labels.zarr")),
    params:
        upstream=upstream("infer_labels"),
        models=label_models,
        options=config["labels"],
    log:
        subject_path("logs/infer_labels.log"),
    benchmark:
        subject_path("benchmarks/infer_labels.tsv")
    conda:
        "../../envs/avatar.yaml"
    script:
        "../scripts/infer_labels.py"


# Not in `all`: the stages that use flow (fit_canonical, train_njf_*, train_gaussians, refine_test_poses) estimate
# their own from the frames, with the same WAFT model (their waft param). flow.zarr is its own target, and an
# input of the report, which shows its provenance.
rule infer_flow:
    threads: 1
    input:
        frames=rules.ingest_subject.output.frames,
        rig=rules.build_template.output.rig,
        models=flow_model_files,
    output:
        flow=directory(subject_path("flow.zarr")),
    params:
        upstream=upstream("infer_flow"),
        models=label_models,
        options=config["flow"],
    log:
        subject_path("logs/infer_flow.log"),
    benchmark:
        subject_path("benchmarks/infer_flow.tsv")
    conda:
        "../../envs/avatar.yaml"
    script:
        "../scripts/infer_flow.py"
