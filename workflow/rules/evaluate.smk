# Geometry evaluation of each variant against ground truth, and the per-subject metrics table.


rule evaluate_geometry:
    threads: 2
    resources:
        gpu=1,
    input:
        unpack(variant_model),
        frames=rules.ingest_subject.output.frames,
    output:
        csv="results/{dataset}/{subject}/{variant}/eval/geometry.csv",
    params:
        evaluation=config["evaluation"],
    log:
        "results/{dataset}/{subject}/logs/evaluate_geometry_{variant}.log",
    benchmark:
        "results/{dataset}/{subject}/benchmarks/evaluate_geometry_{variant}.tsv"
    conda:
        "../../envs/avatar.yaml"
    script:
        "../scripts/evaluate_geometry.py"


rule collect_metrics:
    threads: 1
    input:
        frames=rules.ingest_subject.output.frames,
        geometry=variant_geometry_csvs,
    output:
        csv=report(
            "results/{dataset}/{subject}/metrics.csv",
            caption="../report/metrics.rst",
            category="Metrics",
        ),
    params:
        variants=VARIANTS,
    log:
        "results/{dataset}/{subject}/logs/collect_metrics.log",
    benchmark:
        "results/{dataset}/{subject}/benchmarks/collect_metrics.tsv"
    conda:
        "../../envs/avatar.yaml"
    script:
        "../scripts/collect_metrics.py"
