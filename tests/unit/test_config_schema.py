"""config/schema.yaml on its own (no workflow run): safe names, the override sections' keys and ranges."""

import copy
import dataclasses
import re
from pathlib import Path

import pytest
import yaml
from snakemake.utils import validate

from avatar.labels.classical_masks import MaskParams
from avatar.labels.classical_normals import InflationParams
from avatar.labels.flow_cv import DisFlow, FarnebackParams
from avatar.config_schema import SECTIONS, expected, sync
from avatar.io.readers import VIDEO_OPTIONS

REPO = Path(__file__).resolve().parents[2]
SCHEMA = str(REPO / "config" / "schema.yaml")
BASE = yaml.safe_load((REPO / "config" / "config.yaml").read_text())


def check(update=None, subject="00000_random", dataset="synwild", motion=None):
    """Validate config.yaml with `update` merged into it ({section: {key: value}}), the subject and dataset
    renamed, and a motion named `motion` added."""
    cfg = copy.deepcopy(BASE)
    if (dataset, subject) != ("synwild", "00000_random"):
        cfg["datasets"] = {dataset: {"root": "data", "subjects": {subject: None}}}
    if motion is not None:
        cfg["animation"]["motions"][motion] = {"source": "builtin", "motion": "turn_and_bend"}
    for section, values in (update or {}).items():
        cfg[section] = {**cfg.get(section, {}), **values}
    validate(cfg, SCHEMA)
    return cfg


@pytest.mark.parametrize("name", ["00000_random", "a.b", "S1-take_2", "x"])
def test_safe_names_pass(name):
    check(subject=name)
    check(dataset=name)
    check(motion=name)


@pytest.mark.parametrize("name", ["../../../../tmp/x", "a/b", "..", ".hidden", "a..b", "a.", "a b", "a\\b", ""])
def test_names_that_could_escape_results_fail(name):
    for where in ("subject", "dataset", "motion"):
        with pytest.raises(Exception, match=re.escape(repr(name)) + " does not match"):
            check(**{where: name})


@pytest.mark.parametrize("section, key, value, message", [
    ("labels", "masks", {"treshold": 3.0}, r"'treshold' was unexpected"),
    ("labels", "masks", {"threshold": -1.0}, r"-1\.0 is less than or equal to the minimum of 0"),
    ("labels", "masks", {"grabcut_iters": 1.5}, r"1\.5 is not of type 'integer'"),
    ("labels", "normals", {"smooth_sigmaa": 1.0}, r"'smooth_sigmaa' was unexpected"),
    ("labels", "seed", -1, r"-1 is less than the minimum of 0"),
    ("flow", "dis", {"finest_scal": 1}, r"'finest_scal' was unexpected"),
    ("flow", "dis", {"patch_size": 0}, r"0 is less than the minimum of 1"),
    ("flow", "farneback", {"pyr_scale": 1.5}, r"1\.5 is greater than or equal to the maximum of 1"),
])
def test_override_sections_name_the_bad_key(section, key, value, message):
    with pytest.raises(Exception, match=message):
        check({section: {key: value}})


def test_video_reader_options_are_closed():
    cfg = copy.deepcopy(BASE)
    cfg["datasets"]["synwild"]["reader_options"]["strde"] = 2
    with pytest.raises(Exception, match=r"'strde' is not one of \['stride'"):
        validate(cfg, SCHEMA)
    cfg["datasets"]["synwild"]["reader"] = "my_reader"  # another reader takes its own options
    validate(cfg, SCHEMA)


def test_schema_keys_and_defaults_follow_the_code():
    """Every parameter of the override sections is in the schema, with the code's own default."""
    props = yaml.safe_load(Path(SCHEMA).read_text())["properties"]
    sections = {
        "masks": (props["labels"]["properties"]["masks"], MaskParams),
        "normals": (props["labels"]["properties"]["normals"], InflationParams),
        "farneback": (props["flow"]["properties"]["farneback"], FarnebackParams),
    }
    for name, (schema, cls) in sections.items():
        fields = {f.name: f.default for f in dataclasses.fields(cls)}
        assert set(schema["properties"]) == set(fields), name
        for key, default in fields.items():
            stated = re.search(r"\(default ([^)]+)\)\.$", schema["properties"][key]["description"]).group(1)
            assert yaml.safe_load(stated) == default, (name, key)
    dis = props["flow"]["properties"]["dis"]["properties"]
    for key in dis:
        DisFlow("medium", **{key: {"integer": 1, "number": 1.0, "boolean": True}[dis[key]["type"]]})
    with pytest.raises(ValueError, match="unknown parameter"):
        DisFlow("medium", bogus=1)
    reader = yaml.safe_load(Path(SCHEMA).read_text())["properties"]["datasets"]["additionalProperties"]
    assert set(reader["then"]["properties"]["reader_options"]["propertyNames"]["enum"]) == set(VIDEO_OPTIONS)


def test_defaults_of_the_sections_leave_the_config_unchanged():
    cfg = check()
    assert cfg["labels"]["masks"] == {} and cfg["labels"]["normals"] == {} and cfg["labels"]["seed"] == 0
    assert cfg["flow"]["dis"] == {"finest_scale": 0}


def test_schema_defaults_and_descriptions_are_the_dataclasses():
    """config/schema.yaml's default and description of every stage setting are its dataclass's
    (`python -m avatar.config_schema --write` rewrites them), and config/config.yaml sets each to its default."""
    text = Path(SCHEMA).read_text()
    assert sync(text) == (text, [])
    for section in SECTIONS:
        values = BASE
        for key in section:
            values = values.get(key, {})
        for key, want in expected(section).items():
            assert values.get(key, want["default"]) == want["default"], (section, key)


def test_schema_sync_reports_drift():
    text = Path(SCHEMA).read_text()
    line = next(x for x in text.splitlines() if x.startswith("      checkpoint_every:") and "default: 25}" in x)
    drifted = text.replace(line, line.replace("default: 25}", "default: 26}").replace("Save a", "Saves a"), 1)
    fixed, problems = sync(drifted)
    assert fixed == text and len(problems) == 2, problems
    assert any("body_shape.checkpoint_every: schema default 26, code 25" in p for p in problems), problems
    seed = next(x for x in text.splitlines() if x.startswith("      seed: {description: Seed for mini-batch"))
    _, problems = sync(text.replace(seed, seed.replace("seed:", "sed:"), 1))
    assert any("body_shape.sed: in the schema, not a field" in p for p in problems), problems
    assert any("body_shape.seed: a field missing from the schema" in p for p in problems), problems


def test_renamed_keys_point_to_their_new_names():
    from avatar.settings import renamed_keys
    from avatar.train.njf import NJFConfig
    from avatar.train.canonical import FitConfig

    with pytest.raises(ValueError, match="'lam' is now 'screening_weight'"):
        NJFConfig.from_dict({"lam": 1.0}, "fine")
    with pytest.raises(ValueError, match="'joint_follow' is now 'joints_follow_fit'"):
        FitConfig.from_dict({"joint_follow": 0.5})
    cfg = {"njf": {"coarse": {"lam": 1.0}, "variants": {"v": {"switches": {"lam": 0.0}}}}, "canonical": {"joint_follow": 1}}
    assert renamed_keys(cfg) == ["config key njf.coarse.lam is now njf.coarse.screening_weight",
                                 "config key njf.variants.v.switches.lam is now njf.variants.v.switches.screening_weight",
                                 "config key canonical.joint_follow is now canonical.joints_follow_fit"]
    assert renamed_keys(BASE) == []
