# Face-anchored 3D Gaussians (the variant `ours`) on the frozen fine NJF geometry, and their export
# as reference-layout 3DGS PLY files.


rule align_train_poses:
    priority: ALIGN_PRIORITY
    threads: 1
    resources:
        gpu=1,
    input:
        unpack(align_variant_files),
        frames=rules.ingest_subject.output.frames,
        labels=rules.infer_labels.output.labels,
        poses=rules.fit_canonical.output.poses,
    output:
        poses=directory(subject_path("gaussians/aligned_poses.zarr")),
    params:
        upstream=upstream("align_train_poses"),
        options=config["gaussians"]["align"],
        refinement=config["refinement"],
    log:
        subject_path("logs/align_train_poses.log"),
    benchmark:
        subject_path("benchmarks/align_train_poses.tsv")
    conda:
        "../../envs/avatar.yaml"
    script:
        "../scripts/align_train_poses.py"


rule train_gaussians:
    priority: CHAIN_PRIORITY
    threads: 1
    resources:
        gpu=1,
    input:
        unpack(gaussian_geometry_files),
        frames=rules.ingest_subject.output.frames,
        labels=rules.infer_labels.output.labels,
        poses=rules.align_train_poses.output.poses,
        models=flow_model_files,
    output:
        **GAUSSIAN_OUTPUTS,
        poses=directory(GAUSSIAN_POSES),
    params:
        upstream=upstream("train_gaussians"),
        options=config["gaussians"]["train"],
        waft=waft_model,
        checkpoint=subject_path("gaussians/checkpoint.pt"),
    log:
        subject_path("logs/train_gaussians.log"),
    benchmark:
        subject_path("benchmarks/train_gaussians.tsv")
    conda:
        "../../envs/avatar.yaml"
    script:
        "../scripts/train_gaussians.py"


rule export_gaussians:
    threads: 1
    input:
        unpack(gaussian_geometry_files),
        gaussians=rules.train_gaussians.output.model,
    output:
        ply=subject_path("export/gaussians_canonical.ply"),
    params:
        upstream=upstream("export_gaussians"),
    log:
        subject_path("logs/export_gaussians.log"),
    benchmark:
        subject_path("benchmarks/export_gaussians.tsv")
    conda:
        "../../envs/avatar.yaml"
    script:
        "../scripts/export_gaussians.py"


# Its own job, so that a failed frame (out of range) leaves the canonical PLY in place.
rule export_gaussians_frame:
    threads: 1
    input:
        unpack(gaussian_geometry_files),
        gaussians=rules.train_gaussians.output.model,
        frames=rules.ingest_subject.output.frames,
        poses=subject_path(GS_GEOMETRY, "eval/poses.zarr"),
        train_poses=rules.train_gaussians.output.poses,
    output:
        ply=subject_path(f"export/gaussians_frame_{config['gaussians']['export_frame']}.ply"),
    params:
        upstream=upstream("export_gaussians_frame"),
        frame=config["gaussians"]["export_frame"],
    log:
        subject_path("logs/export_gaussians_frame.log"),
    benchmark:
        subject_path("benchmarks/export_gaussians_frame.tsv")
    conda:
        "../../envs/avatar.yaml"
    script:
        "../scripts/export_gaussians_frame.py"
