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
from avatar.io.readers import VIDEO_OPTIONS

REPO = Path(__file__).resolve().parents[1]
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


def test_the_cpu_preset_is_what_config_yaml_runs():
    """config/cpu.yaml spells out config.yaml's own sizes: merged over it, it changes no value, so the main
    command (config.yaml alone) runs the cpu preset."""
    root = Path(__file__).resolve().parents[1] / "config"
    base = yaml.safe_load((root / "config.yaml").read_text())

    def differences(over, cfg, where=""):
        for key, value in over.items():
            if isinstance(value, dict):
                yield from differences(value, cfg.get(key, {}), f"{where}{key}.")
            elif cfg.get(key) != value:
                yield f"{where}{key}: config.yaml {cfg.get(key)!r}, cpu.yaml {value!r}"

    assert list(differences(yaml.safe_load((root / "cpu.yaml").read_text()), base)) == []
