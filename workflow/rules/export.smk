# The avatar as files other tools open: skinned GLB, canonical PLY, PLY sequence of a motion
# (export/motion_frames/).


rule export:
    threads: 1
    input:
        unpack(avatar_files),
        frames=rules.ingest_subject.output.frames,
        motion_file=export_motion_file,
    output:
        glb=report(
            subject_path("export/avatar.glb"),
            caption="../report/export.rst",
            category="Avatar",
        ),
        mesh=subject_path("export/mesh_canonical.ply"),
        sequence=directory(subject_path("export/motion_frames")),
        summary=subject_path("export/export.json"),
    params:
        upstream=upstream("export"),
        kind=avatar_kind,
        avatar=config["avatar"],
        export=config["export"],
        animation=export_settings,
    log:
        subject_path("logs/export.log"),
    benchmark:
        subject_path("benchmarks/export.tsv")
    conda:
        "../../envs/avatar.yaml"
    script:
        "../scripts/export_avatar.py"


rule animate:
    threads: 1
    resources:
        gpu=1,
    input:
        unpack(avatar_files),
        colors=rules.export.output.mesh,
        frames=rules.ingest_subject.output.frames,
        motion_file=animate_motion_file,
    output:
        rgb=report(
            subject_path("animation/{motion}.mp4"),
            caption="../report/animation.rst",
            category="Animation",
            subcategory="{motion}",
        ),
        normals=report(
            subject_path("animation/{motion}_normals.mp4"),
            caption="../report/animation_normals.rst",
            category="Animation",
            subcategory="{motion}",
        ),
        summary=subject_path("animation/{motion}.json"),
    params:
        upstream=upstream("animate"),
        kind=avatar_kind,
        animation=animate_settings,
    log:
        subject_path("logs/animate_{motion}.log"),
    benchmark:
        subject_path("benchmarks/animate_{motion}.tsv")
    conda:
        "../../envs/avatar.yaml"
    script:
        "../scripts/animate.py"
