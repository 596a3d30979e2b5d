# Input functions, config validation and wildcard constraints shared by every rule.

import hashlib
import json
import os
import re
from pathlib import Path

from snakemake.exceptions import WorkflowError
from snakemake.io import apply_wildcards
from snakemake.iocontainers import Wildcards
from snakemake.utils import validate

from avatar.settings import renamed_keys

# A renamed key is named with its new name before the schema would call it unknown.
RENAMED_KEYS = renamed_keys(config)
if RENAMED_KEYS:
    raise WorkflowError("; ".join(RENAMED_KEYS))
validate(config, schema="../../config/schema.yaml")

# A subject's results folder: every path a rule writes for one subject (outputs, logs, benchmarks) is in it.
SUBJECT = "results/{dataset}/{subject}"


def subject_path(*parts, wildcards=None):
    """A path in a subject's results folder SUBJECT, its parts joined with "/".

    subject_path("canonical/fine.ply") is the pattern "results/{dataset}/{subject}/canonical/fine.ply" (a rule's
    output, log or benchmark); with wildcards (a job's, or anything with .dataset and .subject) it is that
    subject's path. Other wildcards in the parts ({variant}, {motion}) are left as they are.
    """
    root = SUBJECT if wildcards is None else SUBJECT.format(dataset=wildcards.dataset, subject=wildcards.subject)
    return "/".join((root, *parts))


# Every rule declares one thread and runs beside the next job. stage_logging caps torch's pool; the jobs'
# numpy (OpenBLAS) and OpenMP pools read these when they load, inherited from this process. Unset, each
# job's BLAS spun a second thread: the cpu-preset main command took ~20% longer on 2 cores (fit_canonical
# 103 -> 161 CPU s, ingest_subject 12 -> 42). A value the user exports is kept.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

# Scheduling priorities. With 2 cores the main command's time is its longest chain: frames, labels, body
# shape, canonical fit, coarse and fine NJF, Gaussians, ours' rendering evaluation. Those jobs go first
# whenever a core frees; align_train_poses ranks next, so it runs beside train_njf_fine (unranked, it
# ran before it and held it 35 s at 720c09f); the evaluations of the other variants fill the gaps.
CHAIN_PRIORITY = 50
ALIGN_PRIORITY = 40

SUBJECTS = [
    (dataset, subject)
    for dataset, dcfg in config["datasets"].items()
    for subject in dcfg["subjects"]
]
VARIANTS = list(config["evaluation"]["variants"])
MOTIONS = list(config["animation"]["motions"])
ABLATION_VARIANTS = list(config["evaluation"].get("ablation_variants", []))
NJF_VARIANTS = dict(config["njf"]["variants"])
RENDERING_VARIANTS = list(config["rendering"]["variants"])
# `ours`: Gaussians (train_gaussians) on the frozen geometry of the fine NJF variant GS_GEOMETRY; its
# geometry rows and refined poses are that variant's.
GAUSSIAN_VARIANT = "ours"
GS_GEOMETRY = config["gaussians"]["geometry"]
GS_ALIGN = config["gaussians"]["align"]["variant"]

# What each variant is made of (avatar.reconstruction.load_variant): its files (its kind:
# reconstruction_kind). "poses" are the variant's train poses (the ones fitted with the canonical
# shape); without them a variant is driven by the input poses (template_lbs: nothing was fitted). Test frames get poses refined per
# variant by refine_test_poses.
LBS_VARIANTS = {
    "template_lbs": {
        "mesh": subject_path("template/mesh.ply"),
        "rig": subject_path("template/rig.zarr"),
    },
    "canonical_lbs": {
        "mesh": subject_path("canonical/coarse.ply"),
        "rig": subject_path("canonical/rig_coarse.zarr"),
        "poses": subject_path("canonical/poses.zarr"),
    },
}


def _check_variants():
    """Every fine NJF variant builds on a coarse one (or none); evaluated variants exist."""
    for name, v in NJF_VARIANTS.items():
        base = v.get("coarse")
        if v["stage"] == "coarse" and base:
            raise ValueError(f"config njf.variants.{name}: a coarse variant builds on nothing (coarse: {base!r})")
        if base and NJF_VARIANTS.get(base, {}).get("stage") != "coarse":
            raise ValueError(f"config njf.variants.{name}: coarse {base!r} is not a coarse-stage variant")
    unknown = [v for v in VARIANTS + ABLATION_VARIANTS
               if v not in LBS_VARIANTS and v not in NJF_VARIANTS and v != GAUSSIAN_VARIANT]
    if unknown:
        raise ValueError(f"config evaluation: variants {unknown} are neither {list(LBS_VARIANTS)}, "
                         f"{GAUSSIAN_VARIANT} nor in njf.variants")
    if GS_ALIGN not in NJF_VARIANTS:
        raise ValueError(f"config gaussians.align.variant: {GS_ALIGN!r} is not in njf.variants")
    if NJF_VARIANTS.get(GS_GEOMETRY, {}).get("stage") != "fine":
        raise ValueError(f"config gaussians.geometry: {GS_GEOMETRY!r} is not a fine-stage variant of njf.variants")
    bad = [v for v in RENDERING_VARIANTS if v not in NJF_VARIANTS and v != GAUSSIAN_VARIANT]
    if bad:
        raise ValueError(f"config rendering.variants: {bad} render no colour (NJF variants or {GAUSSIAN_VARIANT} only)")
    steps, scales = config["rendering"]["rgb_iterations"], config["rendering"]["rgb_scales"]
    if isinstance(steps, list) and len(steps) != len(scales):
        raise ValueError(f"config rendering.rgb_iterations: {steps} must be one count, or one per level of "
                         f"rendering.rgb_scales {scales}")


_check_variants()


def _check_models():
    """A model path that is set must exist: checked before the DAG, since on an existing results tree Snakemake
    would otherwise keep the labels made without it and say nothing."""
    missing = {key: path for key, path in config.get("models", {}).items()
               if path and not Path(path).expanduser().is_file()}
    if missing:
        raise WorkflowError("config models: " + "; ".join(f"{key} = {path} does not exist" for key, path in missing.items())
                            + " (leave a key empty to use the classical fallback)")


_check_models()


def report_spread(wildcards):
    """The report's spread table, experiments/sensitivity.py's JSON named by report.spread: relative to the
    repository (experiments/results/ lives there), or absolute; none when it is empty. A missing file stops
    the DAG of a report, naming the key."""
    path = config["report"]["spread"]
    if not path:
        return []
    full = Path(workflow.basedir) / Path(path).expanduser()
    if not full.is_file():
        raise WorkflowError(f"config report.spread: {full} does not exist (\"\" = no spread table; "
                            "experiments/sensitivity.py writes it)")
    return str(full)


def _check_export_motion():
    """export.motion is "" or a configured motion: checked before the DAG, so a typo stops before the chain
    upstream of export reruns (a job that fails would take the previous export with it)."""
    name = config["export"]["motion"]
    if name and name not in MOTIONS:
        raise WorkflowError(f"config export.motion: {name!r} is not in animation.motions (has {sorted(MOTIONS)}; "
                            f"\"\" exports no motion)")


_check_export_motion()


def frame_count(frames_path):
    """Frames of a frames.zarr on disk, read off its images array's zarr v3 metadata (images/zarr.json,
    shape [T,H,W,3]; avatar.io.frames); None when there is none yet, or it is unreadable."""
    try:
        return int(json.loads((Path(frames_path) / "images" / "zarr.json").read_text())["shape"][0])
    except (OSError, ValueError, KeyError, IndexError, TypeError):
        return None


def _check_export_frame():
    """gaussians.export_frame is a frame of every subject whose frames.zarr is on disk: checked before the
    DAG, whatever the target. A subject without frames yet is checked by its export_gaussians_frame job,
    before it writes anything."""
    frame = config["gaussians"]["export_frame"]
    for dataset, subject in SUBJECTS:
        path = subject_path("frames.zarr").format(dataset=dataset, subject=subject)
        count = frame_count(path)
        if count is not None and frame >= count:
            raise WorkflowError(f"config gaussians.export_frame: frame {frame} is outside {path}'s {count} frames "
                                f"(0..{count - 1})")


_check_export_frame()


def _alternation(names):
    return "|".join(re.escape(str(n)) for n in sorted(set(names)))


# Only configured names match, and the schema admits only safe ones (no slash, no "..", no leading dot).
wildcard_constraints:
    dataset=_alternation(d for d, _ in SUBJECTS),
    subject=_alternation(s for _, s in SUBJECTS),
    motion=_alternation(MOTIONS) if MOTIONS else "(?!)",
    variant=_alternation([*LBS_VARIANTS, *VARIANTS, *ABLATION_VARIANTS, *NJF_VARIANTS]),


# Readers of SMPL-family poses retarget them to the template: their ingest needs the rig
# (avatar.datasets.RETARGETING_READERS; tests/unit/test_datasets.py checks the two agree).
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
        return [subject_path("template/rig.zarr", wildcards=wildcards)]
    return []


def ingest_rig(wildcards):
    """ingest_subject's rig param: the path of subject_rig's rig, or None when the reader needs none."""
    return (subject_rig(wildcards) or [None])[0]


def subject_folder(wildcards):
    """The subject's data folder when it exists; nothing when it is missing (fallback decides)."""
    folder = Path(subject_source(wildcards)["folder"])
    return [str(folder)] if folder.exists() else []


def njf_variants(stage):
    """Names of the NJF variants trained by one stage ("coarse" or "fine")."""
    return [name for name, v in NJF_VARIANTS.items() if v["stage"] == stage]


NJF_OUTPUTS = {
    "model": subject_path("{variant}/model.pt"),
    "mesh": subject_path("{variant}/mesh.ply"),
    "curves_csv": subject_path("{variant}/curves.csv"),
    "curves_png": subject_path("{variant}/curves.png"),
    "report": subject_path("{variant}/report.json"),
}
NJF_CHECKPOINT = subject_path("{variant}/checkpoint.pt")


def njf_options(wildcards):
    """A variant's stage settings: njf.{stage} with the variant's switches over it."""
    v = NJF_VARIANTS[wildcards.variant]
    return {**config["njf"][v["stage"]], **v.get("switches", {})}


def njf_coarse_inputs(wildcards):
    """The coarse model (and its mesh and rig) a fine variant builds on; nothing for njf_no_c2f."""
    base = NJF_VARIANTS[wildcards.variant].get("coarse")
    if not base:
        return {}
    return {"coarse_model": subject_path(base, "model.pt", wildcards=wildcards),
            "coarse_mesh": subject_path("canonical/coarse.ply", wildcards=wildcards),
            "coarse_rig": subject_path("canonical/rig_coarse.zarr", wildcards=wildcards)}


def njf_variant_files(variant):
    """An NJF variant's files: its model.pt (train_njf_*), the canonical mesh and rig of its stage's
    level (the mesh the model was trained on), and the fitted train poses it was trained with."""
    level = NJF_VARIANTS[variant]["stage"]  # "coarse" | "fine"
    return {
        "model": NJF_OUTPUTS["model"].replace("{variant}", variant),
        "mesh": subject_path(f"canonical/{level}.ply"),
        "rig": subject_path(f"canonical/rig_{level}.zarr"),
        "poses": subject_path("canonical/poses.zarr"),
    }


def reconstruction_kind(variant):
    """The reconstruction kind (avatar.reconstruction.KINDS) of a variant, the one place the workflow
    decides it: "gaussians" for `ours`, "lbs" for the LBS variants, "njf" for every neural Jacobian
    field variant."""
    if variant == GAUSSIAN_VARIANT:
        return "gaussians"
    return "lbs" if variant in LBS_VARIANTS else "njf"


def variant_kind(wildcards):
    """A job's reconstruction kind (the kind param of refine_test_poses, evaluate_geometry and
    evaluate_rendering)."""
    return reconstruction_kind(wildcards.variant)


def variant_files(wildcards, with_poses=True):
    """Named inputs (mesh, rig, model, poses) of one variant."""
    if wildcards.variant in LBS_VARIANTS:
        files = dict(LBS_VARIANTS[wildcards.variant])
    else:
        files = njf_variant_files(wildcards.variant)
    if not with_poses:
        files.pop("poses", None)
    return {k: p.format(dataset=wildcards.dataset, subject=wildcards.subject) for k, p in files.items()}


def variant_model_files(wildcards):
    """The files that make a variant's mesh (no poses): evaluate_geometry's inputs."""
    return variant_files(wildcards, with_poses=False)


def geometry_variant(variant):
    """The variant whose mesh and poses a variant has: itself, or GS_GEOMETRY for the Gaussians."""
    return GS_GEOMETRY if variant == GAUSSIAN_VARIANT else variant


def variant_geometry_csvs(wildcards):
    """Per-variant geometry CSVs collected into metrics.csv (`ours`: its geometry variant's)."""
    return [
        subject_path(geometry_variant(variant), "eval/geometry.csv", wildcards=wildcards)
        for variant in VARIANTS
    ]


GAUSSIAN_OUTPUTS = {
    "model": subject_path("gaussians/model.pt"),
    "ply": subject_path("gaussians/canonical.ply"),
    "curves_csv": subject_path("gaussians/curves.csv"),
    "curves_png": subject_path("gaussians/curves.png"),
    "report": subject_path("gaussians/report.json"),
}
# Every frame's poses as train_gaussians leaves them: the train rows corrected with the Gaussians
# (gaussians.train.lr_pose > 0, else as given); they drive `ours` on the train frames.
GAUSSIAN_POSES = subject_path("gaussians/poses.zarr")


def njf_model_files(variant, wildcards):
    """An NJF variant's model, canonical mesh and rig."""
    files = njf_variant_files(variant)
    files.pop("poses")
    return {k: p.format(dataset=wildcards.dataset, subject=wildcards.subject) for k, p in files.items()}


def gaussian_geometry_files(wildcards):
    """The frozen NJF model (GS_GEOMETRY) the Gaussians sit on: model, fine mesh and rig."""
    return njf_model_files(GS_GEOMETRY, wildcards)


def align_variant_files(wildcards):
    """The NJF variant (GS_ALIGN) whose mesh colours align_train_poses compares with the train frames."""
    return njf_model_files(GS_ALIGN, wildcards)


def rendering_files(wildcards):
    """evaluate_rendering's variant inputs: the NJF model files, the Gaussians and their train poses for
    `ours`, and the refined poses of the variant's geometry."""
    base = geometry_variant(wildcards.variant)
    files = {k: p.format(dataset=wildcards.dataset, subject=wildcards.subject)
             for k, p in njf_variant_files(base).items() if k != "poses"}
    files["poses"] = subject_path(base, "eval/poses.zarr", wildcards=wildcards)
    if wildcards.variant == GAUSSIAN_VARIANT:
        files["gaussians"] = GAUSSIAN_OUTPUTS["model"].format(dataset=wildcards.dataset, subject=wildcards.subject)
        files["train_poses"] = GAUSSIAN_POSES.format(dataset=wildcards.dataset, subject=wildcards.subject)
    return files


def rendering_priority(wildcards):
    """evaluate_rendering's priority: `ours`' evaluation ends the main command's longest chain
    (CHAIN_PRIORITY); the other variants' fill the gaps."""
    return CHAIN_PRIORITY if wildcards.variant == GAUSSIAN_VARIANT else 0


def variant_rendering_csvs(wildcards):
    """Per-variant rendering CSVs collected into metrics.csv (the RENDERING_VARIANTS that metrics.csv lists)."""
    return [
        subject_path(variant, "eval/rendering.csv", wildcards=wildcards)
        for variant in RENDERING_VARIANTS if variant in VARIANTS
    ]


def ablation_geometry_csvs(wildcards):
    """Per-variant geometry CSVs collected into ablation.csv."""
    return [
        subject_path(variant, "eval/geometry.csv", wildcards=wildcards)
        for variant in ABLATION_VARIANTS
    ]


def all_targets():
    """Every configured subject's metrics.csv, fine canonical mesh, fit-quality report and Gaussian export.
    Not flow.zarr: no training or evaluation stage reads it (they estimate their flow themselves); the
    report, which shows its provenance, asks for it, and it is a target of its own."""
    return [
        subject_path(name).format(dataset=d, subject=s)
        for d, s in SUBJECTS
        for name in ("metrics.csv", "canonical/fine.ply", "canonical/eval/fit_quality.json",
                     "export/gaussians_canonical.ply", f"export/gaussians_frame_{config['gaussians']['export_frame']}.ply")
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
    return _configured([waft_model(wildcards)])


def waft_model(wildcards):
    """The waft param of the stages that estimate flow: the configured WAFT model path ("" = not
    configured, the OpenCV fallback)."""
    return label_models(wildcards).get("waft", "")


# The avatar that export, animate and report use (config avatar.variant): its files (its kind:
# reconstruction_kind). njf_fine joins once its training stage lands: files mesh (the fine canonical
# mesh it was trained on), rig, poses and model (its model.pt).
AVATAR_MODELS = {
    "canonical_lbs": {
        "mesh": subject_path("canonical/fine.ply"),
        "rig": subject_path("canonical/rig_fine.zarr"),
        "poses": subject_path("canonical/poses.zarr"),
    },
    # The full method: GS_GEOMETRY's NJF mesh (exports, normal maps) with the trained Gaussians (RGB).
    GAUSSIAN_VARIANT: {
        **njf_variant_files(GS_GEOMETRY),
        "gaussians": GAUSSIAN_OUTPUTS["model"],
    },
}


def avatar_files(wildcards):
    """Named input files (mesh, rig, poses) of the configured avatar."""
    spec = AVATAR_MODELS[config["avatar"]["variant"]]
    return {
        key: path.format(dataset=wildcards.dataset, subject=wildcards.subject)
        for key, path in spec.items()
    }


def avatar_test_poses(wildcards):
    """The configured avatar's refined test poses (refine_test_poses of its geometry variant)."""
    variant = geometry_variant(config["avatar"]["variant"])
    return subject_path(variant, "eval/poses.zarr", wildcards=wildcards)


def avatar_kind(wildcards):
    """Kind of the configured avatar (export, animate and report's kind param)."""
    return reconstruction_kind(config["avatar"]["variant"])


# Motion sources that read a file (avatar.datasets.motions.READERS). The file is an input of the jobs that
# load the motion, so an edited file reruns them.
MOTION_FILE_SOURCES = ("aist", "amass", "gvhmr")


def motion_file(name):
    """The file of motion `name` of animation.motions ([] for a builtin one). A missing file stops the DAG,
    naming the motion and the path."""
    spec = config["animation"]["motions"][name]
    source = spec.get("source", "builtin")
    if source not in MOTION_FILE_SOURCES:
        return []
    path = spec.get("path")
    if not path:
        raise WorkflowError(f"config animation.motions.{name}: source {source!r} needs a 'path'")
    if not Path(path).is_file():
        raise WorkflowError(f"config animation.motions.{name}: path {path} does not exist")
    return [path]


def animate_motion_file(wildcards):
    """animate's motion file (its {motion}'s, if it reads one)."""
    return motion_file(wildcards.motion)


def export_motion_file(wildcards):
    """export's motion file (export.motion's, if it reads one; none when export.motion is "")."""
    name = config["export"]["motion"]
    return motion_file(name) if name else []


def animate_settings(wildcards):
    """animate's animation params: the render settings and its own motion's entry, so that adding or
    changing another motion reruns no other animation."""
    section = config["animation"]
    settings = {key: value for key, value in section.items() if key != "motions"}
    return {**settings, "motions": {wildcards.motion: section["motions"][wildcards.motion]}}


def export_settings(wildcards):
    """export's animation params: what avatar.datasets.motions.clip_for reads for export.motion (its entry
    and animation.fps; nothing when export.motion is "")."""
    name = config["export"]["motion"]
    if not name:
        return {}
    return {"fps": config["animation"]["fps"], "motions": {name: config["animation"]["motions"][name]}}


def subject_animations(wildcards):
    """Every configured motion's video of one subject."""
    return [
        subject_path(f"animation/{m}.mp4", wildcards=wildcards)
        for m in MOTIONS
    ]


# Rerun triggers that reach every result. Snakemake reruns a job whose params changed, but a job whose
# output is missing (the outputs of a killed job are deleted) runs again only when a consumer has to run:
# after a changed setting and a kill, the consumers, still older than nothing, kept the old results. So
# every rule's params carry `upstream`, a digest of what its inputs are made of: the params of every rule
# upstream of it, and the size and mtime of the files from outside results/ (subject data, models,
# motions). A changed setting changes the recorded params of every result downstream of it, and the same
# command brings them all back in line, killed or not. The digest is read off the rules' own input and
# params declarations (Snakemake's Rule.expand_input and Rule.is_producer), so it cannot drift from them.

_DIGESTS = {}


def upstream(rule_name):
    """The `upstream` params function of rule `rule_name` (see above)."""

    def upstream_digest(wildcards):
        return _upstream_digest(rule_name, dict(wildcards.items()))

    return upstream_digest


def _digest(value):
    return hashlib.sha256(json.dumps(value, sort_keys=True, default=str).encode()).hexdigest()[:20]


def _rule_digest(rule_name, wildcards):
    """Digest of one job: its own params (but `upstream`) and the digest of its inputs."""
    spec = workflow.get_rule(rule_name)
    wc = Wildcards(fromdict=wildcards)
    own = {}
    for name, value in spec.params.items():
        if name == "upstream":
            continue
        if callable(value):
            value = value(wc)
        elif isinstance(value, str):
            value = apply_wildcards(value, wildcards)
        own[name] = value
    return _digest([rule_name, own, _upstream_digest(rule_name, wildcards)])


def _upstream_digest(rule_name, wildcards):
    key = (rule_name, tuple(sorted(wildcards.items())))
    if key not in _DIGESTS:
        inputs = workflow.get_rule(rule_name).expand_input(Wildcards(fromdict=wildcards))[0]
        parts = []
        for path in sorted(set(map(str, inputs))):
            producers = [r for r in workflow.rules if r.is_producer(path)]
            if len(producers) > 1:
                raise WorkflowError(f"{path}: made by several rules {[r.name for r in producers]}")
            if producers:
                parts.append([path, _rule_digest(producers[0].name, producers[0].get_wildcards(path))])
            else:
                parts.append([path, _file_identity(Path(path))])
        _DIGESTS[key] = _digest(parts)
    return _DIGESTS[key]


def _file_identity(path):
    """Size and mtime of a file from outside results/, or of every file in a folder (sorted)."""
    if path.is_file():
        st = path.stat()
        return [st.st_size, st.st_mtime_ns]
    if path.is_dir():
        return [[str(p.relative_to(path)), *_file_identity(p)] for p in sorted(path.rglob("*")) if p.is_file()]
    return "missing"


def all_metrics():
    """metrics.csv of every configured subject (the batch summary's input)."""
    return [subject_path("metrics.csv").format(dataset=d, subject=s) for d, s in SUBJECTS]
