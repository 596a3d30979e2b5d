# The body template in the canonical frame (y-up, metres): mesh and rig.


rule build_template:
    threads: 1
    output:
        mesh="results/{dataset}/{subject}/template/mesh.ply",
        rig=directory("results/{dataset}/{subject}/template/rig.zarr"),
    params:
        upstream=upstream("build_template"),
        template=subject_template,
    log:
        "results/{dataset}/{subject}/logs/build_template.log",
    benchmark:
        "results/{dataset}/{subject}/benchmarks/build_template.tsv"
    conda:
        "../../envs/avatar.yaml"
    script:
        "../scripts/build_template.py"
