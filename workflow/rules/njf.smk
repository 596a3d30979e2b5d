# Neural Jacobian fields: the coarse stage on the coarse canonical mesh, the fine stage on the fine one.
# Each variant (config njf.variants) is one stage with its switches; a fine variant names the coarse
# variant whose encoder it builds on (or none: njf_no_c2f).


rule train_njf_coarse:
    priority: CHAIN_PRIORITY
    threads: 1
    resources:
        gpu=1,
    wildcard_constraints:
        variant=_alternation(njf_variants("coarse")),
    input:
        frames=rules.ingest_subject.output.frames,
        labels=rules.infer_labels.output.labels,
        mesh=rules.fit_canonical.output.mesh,
        rig=rules.fit_canonical.output.rig,
        poses=rules.fit_canonical.output.poses,
        sdf_mesh=rules.fit_canonical.output.mesh,
        models=flow_model_files,
    output:
        **NJF_OUTPUTS,
    params:
        upstream=upstream("train_njf_coarse"),
        options=njf_options,
        waft=waft_model,
        checkpoint=NJF_CHECKPOINT,
    log:
        subject_path("logs/train_njf_coarse_{variant}.log"),
    benchmark:
        subject_path("benchmarks/train_njf_coarse_{variant}.tsv")
    conda:
        "../../envs/avatar.yaml"
    script:
        "../scripts/train_njf.py"


rule train_njf_fine:
    priority: CHAIN_PRIORITY
    threads: 1
    resources:
        gpu=1,
    wildcard_constraints:
        variant=_alternation(njf_variants("fine")),
    input:
        unpack(njf_coarse_inputs),
        frames=rules.ingest_subject.output.frames,
        labels=rules.infer_labels.output.labels,
        mesh=rules.subdivide_canonical.output.mesh,
        rig=rules.subdivide_canonical.output.rig,
        poses=rules.fit_canonical.output.poses,
        sdf_mesh=rules.fit_canonical.output.mesh,
        models=flow_model_files,
    output:
        **NJF_OUTPUTS,
    params:
        upstream=upstream("train_njf_fine"),
        options=njf_options,
        waft=waft_model,
        checkpoint=NJF_CHECKPOINT,
    log:
        subject_path("logs/train_njf_fine_{variant}.log"),
    benchmark:
        subject_path("benchmarks/train_njf_fine_{variant}.tsv")
    conda:
        "../../envs/avatar.yaml"
    script:
        "../scripts/train_njf.py"
