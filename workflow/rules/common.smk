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


def _alternation(names):
    return "|".join(re.escape(str(n)) for n in sorted(set(names)))


# Only configured names match, and the schema admits only safe ones (no slash, no "..", no leading dot).
wildcard_constraints:
    dataset=_alternation(d for d, _ in SUBJECTS),
    subject=_alternation(s for _, s in SUBJECTS),
    variant=_alternation(VARIANTS),


def subject_source(wildcards):
    """Where a subject's frames come from: reader name, folder, options and fallback flag."""
    dcfg = config["datasets"][wildcards.dataset]
    scfg = dcfg["subjects"].get(wildcards.subject) or {}
    source = {
        "reader": dcfg.get("reader", "video"),
        "folder": str(Path(dcfg["root"]) / wildcards.subject),
        "reader_options": dict(dcfg.get("reader_options", {})),
        "synthetic_fallback": scfg.get(
            "synthetic_fallback", dcfg.get("synthetic_fallback", False)
        ),
    }
    # Only subjects that are generated depend on the synthetic settings (params trigger reruns).
    if source["reader"] == "synthetic" or not Path(source["folder"]).exists():
        source["synthetic"] = dict(config.get("synthetic", {}))
    return source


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


def _configured(paths):
    """The model paths that are set: a missing one stops the DAG (a set path is an intent)."""
    return [str(Path(p).expanduser()) for p in paths if p]


def label_model_files(wildcards):
    """The configured Sapiens model files, so a changed model reruns infer_labels."""
    models = label_models(wildcards)
    return _configured([models.get("sapiens_seg"), models.get("sapiens_normal")])


def flow_model_files(wildcards):
    """The configured WAFT model file."""
    return _configured([label_models(wildcards).get("waft")])
