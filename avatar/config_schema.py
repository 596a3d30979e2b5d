"""The stage settings' defaults and descriptions in config/schema.yaml, generated from the dataclasses.

Each stage's settings dataclass is the one source of its defaults and of their descriptions (the
string under each field). config/schema.yaml adds what the dataclass cannot say (types, ranges,
choices); its `default` and `description` of every dataclass field are written from the dataclass:

    python -m avatar.config_schema           # report schema lines that disagree with the code
    python -m avatar.config_schema --write   # rewrite them

Only single-line flow mappings (`key: {description: ..., type: ..., default: ...}`) are generated;
a field written another way is reported.
"""

import argparse
import ast
import dataclasses
import inspect
import re
import sys
import textwrap
from pathlib import Path

import yaml

from avatar.eval.refine import RefineConfig
from avatar.eval.rendering import RenderingConfig
from avatar.eval.rgb_refine import AlignConfig
from avatar.labels.pose_guided_masks import GuideParams
from avatar.train.body_shape import ShapeConfig
from avatar.train.canonical import FitConfig
from avatar.train.gaussians import GaussianConfig
from avatar.train.njf import NJFConfig

SCHEMA = Path(__file__).resolve().parents[1] / "config" / "schema.yaml"

# Schema path (config keys) -> the dataclass instance holding that section's defaults.
SECTIONS = {
    ("labels", "pose_guided"): lambda: GuideParams(),
    ("body_shape",): lambda: ShapeConfig(),
    ("canonical",): lambda: FitConfig(),
    ("njf", "coarse"): lambda: NJFConfig.from_dict({}, "coarse"),
    ("njf", "fine"): lambda: NJFConfig.from_dict({}, "fine"),
    ("gaussians", "align"): lambda: AlignConfig(),
    ("gaussians", "train"): lambda: GaussianConfig(),
    ("rendering",): lambda: RenderingConfig(),
    ("refinement",): lambda: RefineConfig(),
}

# Keys of those sections that the workflow reads, not the stage: no dataclass field behind them.
WORKFLOW_KEYS = {("rendering", "variants")}


def field_docs(cls) -> dict[str, str]:
    """The string literal under each field of dataclass `cls`, whitespace collapsed: {field: text}."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    body = tree.body[0].body
    docs = {}
    for node, after in zip(body, body[1:]):
        if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and isinstance(after, ast.Expr)
                and isinstance(after.value, ast.Constant) and isinstance(after.value.value, str)):
            docs[node.target.id] = " ".join(after.value.value.split())
    return docs


def expected(section: tuple[str, ...]) -> dict[str, dict]:
    """{field: {"description": ..., "default": ...}} of one section, from its dataclass."""
    instance = SECTIONS[section]()
    docs = field_docs(type(instance))
    out = {}
    for f in dataclasses.fields(instance):
        value = getattr(instance, f.name)
        out[f.name] = {"description": docs.get(f.name), "default": list(value) if isinstance(value, tuple) else value}
    return out


def _section_lines(lines: list[str], section: tuple[str, ...]) -> tuple[int, int, int]:
    """(first line, end line, indent) of the `properties:` block of `section` in the schema's lines."""
    start, indent = 0, 0
    for key in ("properties",) + tuple(p for k in section for p in (k, "properties")):
        pattern = re.compile(rf"^{' ' * indent}{key}:\s*$")
        start = next(i for i in range(start, len(lines)) if pattern.match(lines[i])) + 1
        indent += 2
    end = next((i for i in range(start, len(lines)) if lines[i].strip() and not lines[i].startswith(" " * indent)), len(lines))
    return start, end, indent


def _flow(value: dict) -> str:
    return yaml.safe_dump(value, default_flow_style=True, width=10**9, sort_keys=False, allow_unicode=True).strip()


def sync(text: str) -> tuple[str, list[str]]:
    """The schema text with every dataclass field's description and default written from the code, and the
    list of disagreements found in `text` (empty when it is in sync)."""
    lines = text.splitlines()
    problems = []
    for section in SECTIONS:
        start, end, indent = _section_lines(lines, section)
        want = expected(section)
        seen = set()
        for i in range(start, end):
            m = re.match(rf"^{' ' * indent}([a-z_0-9]+):\s*(.*)$", lines[i])
            if not m:
                continue
            key, rest = m.groups()
            where = ".".join(section + (key,))
            if section + (key,) in WORKFLOW_KEYS:
                continue
            if key not in want:
                problems.append(f"{where}: in the schema, not a field of {type(SECTIONS[section]()).__name__}")
                continue
            seen.add(key)
            if not rest.startswith("{"):
                problems.append(f"{where}: not a one-line mapping; write it as key: {{...}} to generate it")
                continue
            prop = yaml.safe_load(rest)
            new = {**prop, **{k: v for k, v in want[key].items() if v is not None}}
            new = {"description": new.pop("description"), **{k: v for k, v in new.items() if k != "default"},
                   "default": new["default"]}
            for k in ("description", "default"):
                if prop.get(k) != new.get(k):
                    problems.append(f"{where}: schema {k} {prop.get(k)!r}, code {new.get(k)!r}")
            if want[key]["description"] is None:
                problems.append(f"{where}: the dataclass field has no docstring")
            lines[i] = f"{' ' * indent}{key}: {_flow(new)}"
        problems += [f"{'.'.join(section + (k,))}: a field missing from the schema" for k in sorted(set(want) - seen)]
    return "\n".join(lines) + "\n", problems


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--write", action="store_true", help="rewrite config/schema.yaml")
    ap.add_argument("--schema", type=Path, default=SCHEMA)
    args = ap.parse_args(argv)
    text, problems = sync(args.schema.read_text())
    if args.write:
        args.schema.write_text(text)
        print(f"{args.schema}: {len(problems)} lines rewritten or reported")
    for p in problems:
        print(p)
    return 0 if args.write or not problems else 1


if __name__ == "__main__":
    sys.exit(main())
