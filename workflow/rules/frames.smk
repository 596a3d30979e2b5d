# Frame extraction: a dataset reader, a video or image folder, or the synthetic generator.


rule ingest_subject:
    priority: CHAIN_PRIORITY
    threads: 1
    input:
        folder=subject_folder,
        rig=subject_rig,
    output:
        frames=directory("results/{dataset}/{subject}/frames.zarr"),
    params:
        upstream=upstream("ingest_subject"),
        source=subject_source,
        rig=lambda wildcards: (subject_rig(wildcards) or [None])[0],
    log:
        "results/{dataset}/{subject}/logs/ingest_subject.log",
    benchmark:
        "results/{dataset}/{subject}/benchmarks/ingest_subject.tsv"
    conda:
        "../../envs/avatar.yaml"
    script:
        "../scripts/ingest_subject.py"
