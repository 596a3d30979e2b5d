# Input functions, config validation and wildcard constraints shared by every rule.

import re
from pathlib import Path

from snakemake.utils import validate


validate(config, schema="../../config/schema.yaml")

SUBJECTS = [
    (dataset, subject)
    for dataset, dcfg in config["datasets"].items()
    for subject in dcfg["subjects"]
]
VARIANTS = list(config["evaluation"]["variants"])
MOTIONS = list(config["animation"]["motions"])


def _alternation(names):
    return "|".join(re.escape(str(n)) for n in sorted(set(names)))


wildcard_constraints:
    dataset=_alternation(d for d, _ in SUBJECTS),
    subject=_alternation(s for _, s in SUBJECTS),
    variant=_alternation(VARIANTS),
    motion=_alternation(MOTIONS) if MOTIONS else "(?!)",


# Readers of SMPL-family poses retarget them to the template: their ingest needs the rig
# (avatar.datasets.RETARGETING_READERS; tests/test_datasets.py checks the two agree).
RETARGETING_READERS = ("smpl_video", "vid2avatar", "instant_avatar", "dna_rendering")


def _merged(base, override):
    """base updated by override, one level deep for dict values (a phenotype overrides label by label)."""
    out = dict(base or {})
    for key, value in (override or {}).items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = {**out[key], **value}
        else:
            out[key] = value
    return out


def _subject_config(wildcards):
    dcfg = config["datasets"][wildcards.dataset]
    return dcfg, dcfg["subjects"].get(wildcards.subject) or {}


def subject_source(wildcards):
    """Where a subject's frames come from: reader name, folder, options and fallback flag.

    A subject entry overrides the dataset's reader_options and the global synthetic settings.
    """
    dcfg, scfg = _subject_config(wildcards)
    source = {
        "reader": dcfg.get("reader", "video"),
        "folder": str(Path(dcfg["root"]) / wildcards.subject),
        "reader_options": _merged(dcfg.get("reader_options", {}), scfg.get("reader_options")),
        "synthetic_fallback": scfg.get(
            "synthetic_fallback", dcfg.get("synthetic_fallback", False)
        ),
    }
    # Only subjects that are generated depend on the synthetic settings (params trigger reruns).
    if source["reader"] == "synthetic" or not Path(source["folder"]).exists():
        source["synthetic"] = _merged(config.get("synthetic", {}), scfg.get("synthetic"))
    return source


def subject_template(wildcards):
    """The template settings of a subject: the global ones with the subject's overrides."""
    _, scfg = _subject_config(wildcards)
    return _merged(config["template"], scfg.get("template"))


def subject_rig(wildcards):
    """The template rig, for subjects whose reader retargets SMPL poses to it (else nothing)."""
    source = subject_source(wildcards)
    if source["reader"] in RETARGETING_READERS and Path(source["folder"]).exists():
        return [f"results/{wildcards.dataset}/{wildcards.subject}/template/rig.zarr"]
    return []


def subject_folder(wildcards):
    """The subject's data folder when it exists; nothing when it is missing (fallback decides)."""
    folder = Path(subject_source(wildcards)["folder"])
    return [str(folder)] if folder.exists() else []


# What each variant is made of: its canonical mesh, rig and (optionally) refined poses.
VARIANT_MODELS = {
    "template_lbs": {
        "mesh": "results/{dataset}/{subject}/template/mesh.ply",
        "rig": "results/{dataset}/{subject}/template/rig.zarr",
    },
    "canonical_lbs": {
        "mesh": "results/{dataset}/{subject}/canonical/coarse.ply",
        "rig": "results/{dataset}/{subject}/canonical/rig_coarse.zarr",
        "poses": "results/{dataset}/{subject}/canonical/poses.zarr",
    },
}


def variant_model(wildcards):
    """Named inputs (mesh, rig, poses) of one variant."""
    return {
        key: path.format(dataset=wildcards.dataset, subject=wildcards.subject)
        for key, path in VARIANT_MODELS[wildcards.variant].items()
    }


def variant_geometry_csvs(wildcards):
    """Per-variant geometry CSVs collected into metrics.csv."""
    return [
        f"results/{wildcards.dataset}/{wildcards.subject}/{variant}/eval/geometry.csv"
        for variant in VARIANTS
    ]


def all_targets():
    """Every configured subject's metrics.csv, fine canonical mesh and flow."""
    return [
        f"results/{d}/{s}/{name}"
        for d, s in SUBJECTS
        for name in ("metrics.csv", "canonical/fine.ply", "flow.zarr")
    ]


def label_models(wildcards):
    """Configured ONNX model paths (empty string = not configured, use the OpenCV fallback)."""
    return {k: str(v or "") for k, v in config.get("models", {}).items()}


def _existing(paths):
    return [p for p in paths if p and Path(p).is_file()]


def label_model_files(wildcards):
    """Sapiens model files that exist, so a changed model reruns infer_labels."""
    models = label_models(wildcards)
    return _existing([models.get("sapiens_seg"), models.get("sapiens_normal")])


def flow_model_files(wildcards):
    """The WAFT model file when it exists."""
    return _existing([label_models(wildcards).get("waft")])


# The avatar that export, animate and report use (config avatar.variant): its kind (avatar.export.avatar)
# and files. njf_fine joins once its training stage lands: kind "njf", files mesh (the fine canonical
# mesh it was trained on), rig, poses and model (its model.pt).
AVATAR_MODELS = {
    "canonical_lbs": {
        "kind": "lbs",
        "mesh": "results/{dataset}/{subject}/canonical/fine.ply",
        "rig": "results/{dataset}/{subject}/canonical/rig_fine.zarr",
        "poses": "results/{dataset}/{subject}/canonical/poses.zarr",
    },
}


def avatar_files(wildcards):
    """Named input files (mesh, rig, poses) of the configured avatar."""
    spec = AVATAR_MODELS[config["avatar"]["variant"]]
    return {
        key: path.format(dataset=wildcards.dataset, subject=wildcards.subject)
        for key, path in spec.items()
        if key != "kind"
    }


def avatar_kind(wildcards):
    """Kind of the configured avatar (the loader in avatar.export.avatar)."""
    return AVATAR_MODELS[config["avatar"]["variant"]]["kind"]


def subject_animations(wildcards):
    """Every configured motion's video of one subject."""
    return [
        f"results/{wildcards.dataset}/{wildcards.subject}/animation/{m}.mp4"
        for m in MOTIONS
    ]


def all_metrics():
    """metrics.csv of every configured subject (the batch summary's input)."""
    return [f"results/{d}/{s}/metrics.csv" for d, s in SUBJECTS]
