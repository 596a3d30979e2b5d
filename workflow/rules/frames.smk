# Frame extraction: a dataset reader, a video or image folder, or the synthetic generator.


rule ingest_subject:
    priority: CHAIN_PRIORITY
    threads: 1
    input:
        folder=subject_folder,
        rig=subject_rig,
    output:
        frames=directory(subject_path("frames.zarr")),
    params:
        upstream=upstream("ingest_subject"),
        source=subject_source,
        rig=ingest_rig,
    log:
        subject_path("logs/ingest_subject.log"),
    benchmark:
        subject_path("benchmarks/ingest_subject.tsv")
    conda:
        "../../envs/avatar.yaml"
    script:
        "../scripts/ingest_subject.py"
