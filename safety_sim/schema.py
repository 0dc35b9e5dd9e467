"""The scenario format as data: a JSON Schema and docs/scenarios.md, both generated from the typed
scenario dataclasses (:mod:`safety_sim.scenario`) that the loader itself reads, so neither can
drift from the code. ``python -m safety_sim schema`` writes both; a test checks they are current.

The schema is for editors (TOML-aware ones such as Taplo / Even Better TOML read the
``#:schema`` comment at the top of a scenario file): types, array lengths, the allowed values of
choice fields (for plug-ins: the built-in ones; a plug-in a user registers loads, but an editor
will flag it), defaults and units. Ranges and the cross-field rules (walks through walls, the
plug-ins' own parameter tables) are the loader's, which reports them in one line.
"""

from __future__ import annotations

import dataclasses
import json
import types
import typing
from pathlib import Path
from typing import Any

from safety_sim import scenario as sc
from safety_sim.expectations import BOOL_FIELDS, NUMERIC_FIELDS
from safety_sim.plugins import BRAKING_MODELS, POLICIES, REFERENCES

SCHEMA_PATH = sc.SCENARIO_DIR / "scenario.schema.json"
DOCS_PATH = sc.SCENARIO_DIR.parent / "docs" / "scenarios.md"
# Unit by a field name's suffix, longest first.
UNITS = (("_m_s2", "m/s²"), ("_m_s", "m/s"), ("_kgm2", "kg·m²"), ("_rad_s", "rad/s"),
         ("_deg", "deg"), ("_hz", "Hz"), ("_kg", "kg"), ("_px", "px"), ("_m", "m"),
         ("_s", "s"), ("_prob", "probability"))  # fmt: skip
# Fields whose string names a plug-in of a registry.
PLUGINS = {(sc.ControllerSpec, "mode"): POLICIES, (sc.ControllerSpec, "braking_model"):
           BRAKING_MODELS, (sc.TaskSpec, "kind"): REFERENCES}  # fmt: skip
FRAMES = """All positions are in the robot base frame, which is the world frame: x forward from the
robot, y to its left, z up, the base at the origin on the floor [m]. A heading is the direction
a person faces, about z: 0 deg faces +x, 90 deg faces +y. A walk target `to_m` is (x, y) on the
floor; a reach target `target_m` is (x, y, z). The camera's pose is `camera_pos_m` looking at
`camera_target_m`. `python -m safety_sim coverage SCENARIO` draws a cell from above in
this frame."""


def unit(name: str) -> str:
    return next((u for suffix, u in UNITS if name.endswith(suffix)), "")


def _type(tp: Any, owner: Any, name: str) -> dict[str, Any]:
    """The JSON Schema of a field of type ``tp`` (of dataclass ``owner``)."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        return _type(next(a for a in typing.get_args(tp) if a is not type(None)), owner, name)
    if dataclasses.is_dataclass(tp):
        return table_schema(tp)
    if origin is dict:
        return {"type": "object"}
    if origin is tuple:
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return {"type": "array", "items": _type(args[0], owner, name)}
        items = [_type(a, owner, name) for a in args]
        return {"type": "array", "items": items[0], "minItems": len(items), "maxItems": len(items)}
    out: dict[str, Any] = {
        bool: {"type": "boolean"}, int: {"type": "integer"}, float: {"type": "number"},
        str: {"type": "string"},
    }[tp]  # fmt: skip
    choices = sc.CHOICES.get((owner, name))
    registry = PLUGINS.get((owner, name))
    if choices or registry:
        out = {**out, "enum": list(choices or (registry.builtin_names() if registry else ()))}
    return dict(out)


def _fields(cls: Any) -> list[tuple[str, Any, Any]]:
    """(key in the file, type, field) of every key of ``cls``'s table, flat keys included."""
    hints = typing.get_type_hints(cls)
    out = []
    for f in dataclasses.fields(cls):
        if f.name == "source_path":
            continue
        if "keys" in f.metadata:  # a dataclass read flat from this table (the [sensing] camera)
            sub = typing.get_type_hints(hints[f.name])
            inner = {g.name: g for g in dataclasses.fields(hints[f.name])}
            out += [(key, sub[n], inner[n]) for n, key in f.metadata["keys"].items()]
        else:
            out.append((f.name, hints[f.name], f))
    return out


def _default(f: Any) -> Any:
    if f.default is not dataclasses.MISSING:
        value = f.default
    elif f.default_factory is not dataclasses.MISSING:
        value = f.default_factory()
    else:
        return dataclasses.MISSING
    return json.loads(json.dumps(value, default=lambda v: dataclasses.asdict(v)))


def table_schema(cls: Any) -> dict[str, Any]:
    props: dict[str, Any] = {}
    required = []
    for key, tp, f in _fields(cls):
        owner = next((c for c in (cls, *_flat_owners(cls)) if f in dataclasses.fields(c)), cls)
        prop = _type(tp, owner, f.name)
        if f.name == "sensors":  # [[sensing.sensors]]: a data sheet per kind
            prop = {
                "type": "array",
                "items": {"oneOf": [sensor_schema(k) for k in sc.SENSOR_KINDS]},
            }
        if (u := unit(key)) and "type" in prop:
            prop["description"] = f"[{u}]"
        default = _default(f)
        if default is dataclasses.MISSING:
            required.append(key)
        elif not dataclasses.is_dataclass(tp):
            prop["default"] = default
        props[key] = prop
    out: dict[str, Any] = {"type": "object", "properties": props, "additionalProperties": False}
    return {**out, "required": required} if required else out


def sensor_schema(kind: str) -> dict[str, Any]:
    """A ``[[sensing.sensors]]`` table of ``kind``: its data sheet's fields, ``kind`` required."""
    out = table_schema(sc.SENSOR_KINDS[kind])
    out["properties"]["kind"] = {"type": "string", "enum": [kind]}
    return {**out, "required": ["kind"]}


def _flat_owners(cls: Any) -> list[Any]:
    hints = typing.get_type_hints(cls)
    return [hints[f.name] for f in dataclasses.fields(cls) if "keys" in f.metadata]


def json_schema() -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of a scenario file."""
    top = table_schema(sc.Scenario)
    cells = sorted(p.stem for p in sc.CELL_DIR.glob("*.toml"))  # scenarios/cells/<cell>.toml
    top["properties"]["cell"] = {"type": "string", "enum": cells}
    expect = {k: {"type": "boolean"} for k in BOOL_FIELDS}
    expect |= {f"{b}_{k}": {"type": "number"} for k in NUMERIC_FIELDS for b in ("min", "max")}
    top["properties"]["expect"] = {"type": "object", "properties": expect,
                                   "additionalProperties": False}  # fmt: skip
    return {"$schema": "https://json-schema.org/draft/2020-12/schema",
            "title": "safety_sim scenario", **top}  # fmt: skip


def markdown() -> str:
    """docs/scenarios.md: every table and key with its type, unit, default and allowed values."""
    lines = ["# The scenario format", "",
             "Generated by `python -m safety_sim schema` from `safety_sim/scenario.py`; do not "
             "edit. Editors check files against `scenarios/scenario.schema.json` (first line of "
             "a scenario: `#:schema ./scenario.schema.json`); `python -m safety_sim new NAME` "
             "writes a commented template.", "", "## Frames", "", FRAMES]  # fmt: skip
    schema = json_schema()

    def table(path: str, node: dict[str, Any], many: bool = False) -> None:
        head = "(the top level)" if not path else f"[[{path}]]" if many else f"[{path}]"
        lines.extend(["", f"## `{head}`", "", "| key | type | unit | default | allowed |",
                      "|---|---|---|---|---|"])  # fmt: skip
        nested = []
        for key, prop in node["properties"].items():
            kind, items = prop.get("type", ""), prop.get("items", {})
            if kind == "array":
                of = "tables" if "properties" in items else items.get("type", "table")
                if "minItems" in items:
                    of = f"{items['minItems']} × {items['items'].get('type')}"
                kind = f"{prop['minItems']} × {of}" if "minItems" in prop else f"list of {of}"
            sub = f"{path}.{key}" if path else key
            if "properties" in prop:
                nested.append((sub, prop, False))
            elif "properties" in items:
                nested.append((sub, items, True))
            for option in items.get("oneOf", []):  # a table per sensor kind
                nested.append(
                    (f"{sub} kind = {option['properties']['kind']['enum'][0]}", option, True)
                )
            default = "—" if "default" not in prop else json.dumps(prop["default"])
            default = "required" if key in node.get("required", []) else default
            allowed = ", ".join(map(str, prop.get("enum", []))) or "—"
            lines.append(f"| `{key}` | {kind} | {prop.get('description', '—').strip('[]')} | "
                         f"{default} | {allowed} |")  # fmt: skip
        for args in nested:
            table(*args)

    table("", schema)
    return "\n".join(lines) + "\n"


def write(schema_path: Path = SCHEMA_PATH, docs_path: Path = DOCS_PATH) -> tuple[Path, Path]:
    schema_path.write_text(json.dumps(json_schema(), indent=1) + "\n")
    docs_path.write_text(markdown())
    return schema_path, docs_path


TEMPLATE = """#:schema {schema}
# A scenario of safety_sim: every key is documented in docs/scenarios.md; run it with
#   python -m safety_sim run {path}
name = "{name}"
description = "What this run shows, in one line"
seed = 1  # every random draw of the run comes from this seed
duration_s = 8.0  # simulated time [s]
tags = []
cell = "paper"  # the paper's cell: its camera and walls (scenarios/cells/paper.toml)

[task]  # the robot's job: the paper's shuttle parallel to y
start_m = [0.45, -0.35, 0.40]
length_m = 0.7

[controller]  # the braking-aware QP of the paper (mode = "none": no safety, the negative twin)
mode = "braking_qp"

[human]  # starts 3 m in front of the robot, facing it (heading 180 deg faces -x)
start_xy_m = [3.0, 0.0]
heading_deg = 180.0

[[human.phases]]  # kinds: walk, pause, turn, reach, retract
kind = "walk"
to_m = [0.9, 0.0]
speed_m_s = 1.2

[[human.phases]]
kind = "pause"
duration_s = 2.0

[expect]  # checked by `check`; run exits 1 when one fails
stopped_before_workspace_entry = true
contact_while_moving = false
"""


def template(name: str, path: Path) -> str:
    """A commented starting scenario named ``name`` to be written at ``path``."""
    return TEMPLATE.format(name=name, path=path, schema=SCHEMA_PATH.resolve())
