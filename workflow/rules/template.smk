# The body template in the canonical frame (y-up, metres): mesh and rig.


rule build_template:
    threads: 1
    output:
        mesh=subject_path("template/mesh.ply"),
        rig=directory(subject_path("template/rig.zarr")),
    params:
        upstream=upstream("build_template"),
        template=subject_template,
    log:
        subject_path("logs/build_template.log"),
    benchmark:
        subject_path("benchmarks/build_template.tsv")
    conda:
        "../../envs/avatar.yaml"
    script:
        "../scripts/build_template.py"
