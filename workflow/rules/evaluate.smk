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
        report="results/{dataset}/{subject}/canonical/eval/fit_quality.json",
    params:
        upstream=upstream("evaluate_fit"),
    log:
        "results/{dataset}/{subject}/logs/evaluate_fit.log",
    benchmark:
        "results/{dataset}/{subject}/benchmarks/evaluate_fit.tsv"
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
        poses=directory("results/{dataset}/{subject}/{variant}/eval/poses.zarr"),
    params:
        upstream=upstream("refine_test_poses"),
        kind=lambda wildcards: variant_kind(wildcards.variant),
        options=config["refinement"],
        waft=lambda wildcards: label_models(wildcards).get("waft", ""),
    log:
        "results/{dataset}/{subject}/logs/refine_test_poses_{variant}.log",
    benchmark:
        "results/{dataset}/{subject}/benchmarks/refine_test_poses_{variant}.tsv"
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
        csv="results/{dataset}/{subject}/{variant}/eval/geometry.csv",
    params:
        upstream=upstream("evaluate_geometry"),
        kind=lambda wildcards: variant_kind(wildcards.variant),
        evaluation=config["evaluation"],
    log:
        "results/{dataset}/{subject}/logs/evaluate_geometry_{variant}.log",
    benchmark:
        "results/{dataset}/{subject}/benchmarks/evaluate_geometry_{variant}.tsv"
    conda:
        "../../envs/avatar.yaml"
    script:
        "../scripts/evaluate_geometry.py"


rule evaluate_rendering:
    priority: lambda wildcards: CHAIN_PRIORITY if wildcards.variant == GAUSSIAN_VARIANT else 0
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
        csv="results/{dataset}/{subject}/{variant}/eval/rendering.csv",
        images=directory("results/{dataset}/{subject}/{variant}/eval/images"),
    params:
        upstream=upstream("evaluate_rendering"),
        kind=lambda wildcards: "gaussians" if wildcards.variant == GAUSSIAN_VARIANT else "njf",
        options={k: v for k, v in config["rendering"].items() if k != "variants"},
        refinement=config["refinement"],
    log:
        "results/{dataset}/{subject}/logs/evaluate_rendering_{variant}.log",
    benchmark:
        "results/{dataset}/{subject}/benchmarks/evaluate_rendering_{variant}.tsv"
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
            "results/{dataset}/{subject}/metrics.csv",
            caption="../report/metrics.rst",
            category="Metrics",
        ),
    params:
        upstream=upstream("collect_metrics"),
        variants=VARIANTS,
        rendering_variants=[v for v in RENDERING_VARIANTS if v in VARIANTS],
    log:
        "results/{dataset}/{subject}/logs/collect_metrics.log",
    benchmark:
        "results/{dataset}/{subject}/benchmarks/collect_metrics.tsv"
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
        csv="results/{dataset}/{subject}/ablation.csv",
    params:
        upstream=upstream("collect_ablation"),
        variants=ABLATION_VARIANTS,
    log:
        "results/{dataset}/{subject}/logs/collect_ablation.log",
    benchmark:
        "results/{dataset}/{subject}/benchmarks/collect_ablation.tsv"
    conda:
        "../../envs/avatar.yaml"
    script:
        "../scripts/collect_metrics.py"
