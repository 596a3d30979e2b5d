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
        labels=directory("results/{dataset}/{subject}/labels.zarr"),
    params:
        upstream=upstream("infer_labels"),
        models=label_models,
        options=config["labels"],
    log:
        "results/{dataset}/{subject}/logs/infer_labels.log",
    benchmark:
        "results/{dataset}/{subject}/benchmarks/infer_labels.tsv"
    conda:
        "../../envs/avatar.yaml"
    script:
        "../scripts/infer_labels.py"


rule infer_flow:
    threads: 1
    input:
        frames=rules.ingest_subject.output.frames,
        rig=rules.build_template.output.rig,
        models=flow_model_files,
    output:
        flow=directory("results/{dataset}/{subject}/flow.zarr"),
    params:
        upstream=upstream("infer_flow"),
        models=label_models,
        options=config["flow"],
    log:
        "results/{dataset}/{subject}/logs/infer_flow.log",
    benchmark:
        "results/{dataset}/{subject}/benchmarks/infer_flow.tsv"
    conda:
        "../../envs/avatar.yaml"
    script:
        "../scripts/infer_flow.py"
