# Reports: one HTML page per subject, and the batch summary over every configured subject.


rule report:
    threads: 1
    input:
        unpack(avatar_files),
        test_poses=avatar_test_poses,
        colors=rules.export.output.mesh,
        export=rules.export.output.summary,
        frames=rules.ingest_subject.output.frames,
        labels=rules.infer_labels.output.labels,
        flow=rules.infer_flow.output.flow,
        metrics=rules.collect_metrics.output.csv,
        curves=rules.fit_canonical.output.curves_csv,
        animations=subject_animations,
        spread=report_spread,
    output:
        html=report(
            subject_path("report.html"),
            caption="../report/report.rst",
            category="Reports",
        ),
    params:
        upstream=upstream("report"),
        kind=avatar_kind,
        options={k: v for k, v in config["report"].items() if k != "spread"},
    log:
        subject_path("logs/report.log"),
    benchmark:
        subject_path("benchmarks/report.tsv")
    conda:
        "../../envs/avatar.yaml"
    script:
        "../scripts/write_report.py"


rule summary:
    threads: 1
    input:
        metrics=all_metrics(),
    output:
        csv="results/summary.csv",
        html=report("results/summary.html", caption="../report/summary.rst", category="Reports"),
    params:
        upstream=upstream("summary"),
    log:
        "results/logs/summary.log",
    benchmark:
        "results/benchmarks/summary.tsv"
    conda:
        "../../envs/avatar.yaml"
    script:
        "../scripts/write_summary.py"
