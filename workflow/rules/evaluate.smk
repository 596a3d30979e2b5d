# Evaluation against ground truth: the canonical fit's quality, test-time pose refinement of each
# variant, its geometry and images, and the per-subject tables (metrics.csv; ablation.csv on request).


rule evaluate_fit:
    threads: 1
    input:
        frames=rules.ingest_subject.output.frames,
        template=rules.build_template.output.mesh,
        mesh=rules.fit_canonical.output.mesh,
        rig=rules.fit_canonical.output.rig,
        poses=rules.fit_canonical.output.poses,
    output:
        report=subject_path("canonical/eval/fit_quality.json"),
    params:
        upstream=upstream("evaluate_fit"),
    log:
        subject_path("logs/evaluate_fit.log"),
    benchmark:
        subject_path("benchmarks/evaluate_fit.tsv")
    conda:
        "../../envs/avatar.yaml"
    script:
        "../scripts/evaluate_fit.py"


rule refine_test_poses:
    threads: 1
    resources:
        gpu=1,
    input:
        unpack(variant_files),
        frames=rules.ingest_subject.output.frames,
        labels=rules.infer_labels.output.labels,
        models=flow_model_files,
    output:
        poses=directory(subject_path("{variant}/eval/poses.zarr")),
    params:
        upstream=upstream("refine_test_poses"),
        kind=variant_kind,
        options=config["refinement"],
        waft=waft_model,
    log:
        subject_path("logs/refine_test_poses_{variant}.log"),
    benchmark:
        subject_path("benchmarks/refine_test_poses_{variant}.tsv")
    conda:
        "../../envs/avatar.yaml"
    script:
        "../scripts/refine_test_poses.py"


rule evaluate_geometry:
    threads: 1
    resources:
        gpu=1,
    input:
        unpack(variant_model_files),
        frames=rules.ingest_subject.output.frames,
        refined=rules.refine_test_poses.output.poses,
    output:
        csv=subject_path("{variant}/eval/geometry.csv"),
    params:
        upstream=upstream("evaluate_geometry"),
        kind=variant_kind,
        evaluation=config["evaluation"],
    log:
        subject_path("logs/evaluate_geometry_{variant}.log"),
    benchmark:
        subject_path("benchmarks/evaluate_geometry_{variant}.tsv")
    conda:
        "../../envs/avatar.yaml"
    script:
        "../scripts/evaluate_geometry.py"


rule evaluate_rendering:
    priority: rendering_priority
    threads: 1
    resources:
        gpu=1,
    wildcard_constraints:
        variant=_alternation(RENDERING_VARIANTS),
    input:
        unpack(rendering_files),
        frames=rules.ingest_subject.output.frames,
        labels=rules.infer_labels.output.labels,
    output:
        csv=subject_path("{variant}/eval/rendering.csv"),
        images=directory(subject_path("{variant}/eval/images")),
    params:
        upstream=upstream("evaluate_rendering"),
        kind=variant_kind,
        options={k: v for k, v in config["rendering"].items() if k != "variants"},
        refinement=config["refinement"],
    log:
        subject_path("logs/evaluate_rendering_{variant}.log"),
    benchmark:
        subject_path("benchmarks/evaluate_rendering_{variant}.tsv")
    conda:
        "../../envs/avatar.yaml"
    script:
        "../scripts/evaluate_rendering.py"


rule collect_metrics:
    threads: 1
    input:
        frames=rules.ingest_subject.output.frames,
        geometry=variant_geometry_csvs,
        rendering=variant_rendering_csvs,
    output:
        csv=report(
            subject_path("metrics.csv"),
            caption="../report/metrics.rst",
            category="Metrics",
        ),
    params:
        upstream=upstream("collect_metrics"),
        variants=VARIANTS,
        rendering_variants=[v for v in RENDERING_VARIANTS if v in VARIANTS],
    log:
        subject_path("logs/collect_metrics.log"),
    benchmark:
        subject_path("benchmarks/collect_metrics.tsv")
    conda:
        "../../envs/avatar.yaml"
    script:
        "../scripts/collect_metrics.py"


rule collect_ablation:
    threads: 1
    input:
        frames=rules.ingest_subject.output.frames,
        geometry=ablation_geometry_csvs,
    output:
        csv=subject_path("ablation.csv"),
    params:
        upstream=upstream("collect_ablation"),
        variants=ABLATION_VARIANTS,
    log:
        subject_path("logs/collect_ablation.log"),
    benchmark:
        subject_path("benchmarks/collect_ablation.tsv")
    conda:
        "../../envs/avatar.yaml"
    script:
        "../scripts/collect_metrics.py"
