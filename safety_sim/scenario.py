"""Scenario files (TOML) validated once at load into typed, frozen objects.

Every error names the field (``controller.mode``) and what is allowed, as one line.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import tomllib
import types
import typing
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from safety_sim.cell import WallSpec, blocking_boxes, check_path
from safety_sim.errors import ScenarioError
from safety_sim.plugins import BRAKING_MODELS, POLICIES, REFERENCES
from safety_sim.script import ARMS, PHASE_KINDS, HumanScript, Phase
from safety_sim.sensing.specs import CameraSpec, Faults, SensorSpec

SENSOR_KINDS = {spec.kind: spec for spec in typing.get_args(SensorSpec)}
NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.+-]*")  # a scenario's name (a folder name)
TIMING_RULES = ("held", "conservative", "paper")  # the frame timing rules (safety_sim.timing)
PLANTS = ("franka", "torque_limited")  # the robot interfaces (safety_sim.robot)
V_HUMAN_M_S = 1.6  # ISO/TS 15066 walking speed used by the paper
MAX_REACH_Z_M = 1.8  # the hand stays inside the slab the sensors see (up to 1.95 m)

SCENARIO_DIR = Path(__file__).resolve().parent.parent / "scenarios"
CONTROLLER_MODES = ("braking_qp", "none", "zones", "iso_ssm")  # the built-in policies
SENSING_SOURCES = ("ground_truth", "camera", "sensors")


@dataclass(frozen=True)
class RobotSpec:
    """``plant``: ``franka`` (the command rate-limited to Table I, as libfranka does) or
    ``torque_limited`` (tracked as well as the torques and torque rates allow, no Table I
    clamp: :mod:`safety_sim.robot`). A payload on the flange: ``payload_kg`` (0 to 3, the
    Panda's rated payload) at ``payload_com_m`` in the flange frame, with the diagonal inertia
    ``payload_inertia_kgm2`` [kg·m²] (empty: a solid sphere of radius 5 cm)."""

    variant: str = "panda_nohand"
    plant: str = "franka"
    payload_kg: float = 0.0
    payload_com_m: tuple[float, float, float] = (0.0, 0.0, 0.05)
    payload_inertia_kgm2: tuple[float, ...] = ()


@dataclass(frozen=True)
class TaskSpec:
    """``shuttle``: the paper's two segments parallel to Y from ``start_m`` over ``length_m``;
    ``pick_place``: a cycle through ``waypoints_m`` with ``dwell_s`` at each; ``teleop``: an
    operator moves the target online inside ``teleop_box_min_m``..``teleop_box_max_m``."""

    kind: str = "shuttle"  # a name in plugins.REFERENCES (checked in _validate)
    start_m: tuple[float, float, float] = (0.45, -0.35, 0.40)
    length_m: float = 0.7
    v_max_m_s: float = 0.6
    a_max_m_s2: float = 0.8
    dwell_s: float = 0.0
    waypoints_m: tuple[tuple[float, float, float], ...] = ()
    teleop_box_min_m: tuple[float, float, float] = (0.35, -0.35, 0.25)
    teleop_box_max_m: tuple[float, float, float] = (0.6, 0.35, 0.55)
    teleop_speed_m_s: float = 0.4


@dataclass(frozen=True)
class ControllerSpec:
    """``mode`` names the safety policy (``plugins.POLICIES``: braking_qp, none, zones, iso_ssm
    built in) and ``braking_model`` the braking model (``plugins.BRAKING_MODELS``: constant);
    ``params`` / ``braking_params`` are their parameter tables (``[controller.params]``),
    validated against the plug-in's parameter dataclass."""

    mode: str = "braking_qp"
    v_h_m_s: float = V_HUMAN_M_S
    t_acq_s: float = 0.03
    timing_rule: str = "held"
    stale_timeout_s: float = 0.2
    modulate_trajectory: bool = True
    workspace_margin_m: float = 0.10
    braking_model: str = "constant"
    params: dict[str, Any] = field(default_factory=dict)
    braking_params: dict[str, Any] = field(default_factory=dict)


def _parse_sensors(entries: Any, path: str) -> tuple[SensorSpec, ...]:
    """``[[sensing.sensors]]``: each table's ``kind`` picks its data sheet class (default name
    ``<kind><index>``)."""
    if not isinstance(entries, list):
        raise ScenarioError(f"{path}: expected an array of tables ([[{path}]])")
    out = []
    for i, entry in enumerate(entries):
        where = f"{path}[{i}]"
        if not isinstance(entry, dict):
            raise ScenarioError(f"{where}: expected a table")
        table = {"name": f"{entry.get('kind')}{i}", **entry}
        kind = table.pop("kind", None)
        if kind not in SENSOR_KINDS:
            raise ScenarioError(f"{where}.kind = {kind!r}: allowed {', '.join(SENSOR_KINDS)}")
        out.append(_build(SENSOR_KINDS[kind], table, where))
    return tuple(out)


# The [sensing] keys of the one camera of ``source = "camera"``: CameraSpec's own fields, its pose
# with a ``camera_`` prefix (its rate is ``rate_hz``, its latency ``controller.t_acq_s``, its faults
# the fault keys). The fault keys are Faults' fields, ``dropout_prob`` spelt ``pixel_dropout_prob``.
CAMERA_KEYS = {
    f.name: f"camera_{f.name}" if f.name in ("pos_m", "target_m") else f.name
    for f in dataclasses.fields(CameraSpec)
    if f.name not in ("name", "rate_hz", "latency_s", "faults")
}
FAULT_KEYS = {"dropout_prob": "pixel_dropout_prob"}


@dataclass(frozen=True)
class SensingSpec:
    """Where d_s comes from.

    ``ground_truth``: the human's exact capsules (no sensor). ``camera``: one depth camera,
    ``camera``, whose fields are flat keys of ``[sensing]`` (``CAMERA_KEYS``; a Kinect v2 at the
    paper's pose by default). ``sensors``: the list ``[[sensing.sensors]]`` (``kind = "camera"``
    or ``"scanner"``, each with its pose, optics, rate, latency and ``faults``). With
    ``occupancy`` (default) whatever no sensor has seen free counts as possibly occupied
    (:mod:`safety_sim.sensing.occupancy`); ``occupancy = false`` reads only the human points (the
    negative twin of the coverage tests). ``rate_hz`` is the fusion's tick: the sensors' frames
    are fused at this rate."""

    source: str = "ground_truth"
    occupancy: bool = True
    sensors: tuple[SensorSpec, ...] = field(default=(), metadata={"parse": _parse_sensors})
    rate_hz: float = CameraSpec.rate_hz
    camera: CameraSpec = field(default_factory=CameraSpec, metadata={"keys": CAMERA_KEYS})
    classifier: str = "ideal"
    noise_std_at_1m_m: float = 0.0
    pixel_dropout_prob: float = 0.0
    frame_drop_prob: float = 0.0
    latency_jitter_s: float = 0.0
    outages_s: tuple[tuple[float, float], ...] = ()

    @property
    def camera_pos_m(self) -> tuple[float, float, float]:
        return self.camera.pos_m

    @property
    def camera_target_m(self) -> tuple[float, float, float]:
        return self.camera.target_m

    @property
    def faults(self) -> Faults:
        """The fault keys of ``[sensing]`` as :class:`Faults`."""
        names = (f.name for f in dataclasses.fields(Faults))
        return Faults(**{n: getattr(self, FAULT_KEYS.get(n, n)) for n in names})

    def sensor_specs(self, t_acq_s: float) -> tuple[SensorSpec, ...]:
        """The sensors this spec describes (``camera``: its one camera, latency ``t_acq_s`` [s]).
        With ``sensors``, fault fields set here apply to every sensor that sets none of its own (a
        cell's sensors in a scenario that adds, e.g., a sensing outage)."""
        faults = self.faults
        if self.source == "sensors":
            return tuple(
                dataclasses.replace(s, faults=faults) if s.faults == Faults() else s
                for s in self.sensors
            )
        camera = dataclasses.replace(self.camera, faults=faults, latency_s=t_acq_s)
        return (dataclasses.replace(camera, rate_hz=self.rate_hz),)


@dataclass(frozen=True)
class ObstacleSpec:
    pos_m: tuple[float, float, float]
    half_size_m: tuple[float, float, float]


PhaseSpec = Phase  # a step of a human's script, as the file writes it


@dataclass(frozen=True)
class HumanSpec:
    start_xy_m: tuple[float, float] = (3.0, 0.0)
    heading_deg: float = 180.0
    phases: tuple[PhaseSpec, ...] = ()

    def script(self) -> HumanScript:
        return HumanScript(self.start_xy_m, self.heading_deg, self.phases)


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    seed: int
    duration_s: float
    tags: tuple[str, ...] = ()
    robot: RobotSpec = field(default_factory=RobotSpec)
    task: TaskSpec = field(default_factory=TaskSpec)
    controller: ControllerSpec = field(default_factory=ControllerSpec)
    sensing: SensingSpec = field(default_factory=SensingSpec)
    human: HumanSpec = field(default_factory=HumanSpec)
    other_humans: tuple[HumanSpec, ...] = ()
    obstacles: tuple[ObstacleSpec, ...] = ()
    walls: tuple[WallSpec, ...] = ()
    expect: dict[str, float | bool] = field(default_factory=dict)
    source_path: str = ""


# The string fields that take one of a few values: (class, field) -> the values allowed.
CHOICES = {
    (RobotSpec, "variant"): ("panda_nohand", "panda"),
    (RobotSpec, "plant"): PLANTS,
    (ControllerSpec, "timing_rule"): TIMING_RULES,
    (SensingSpec, "source"): SENSING_SOURCES,
    (SensingSpec, "classifier"): ("ideal", "realistic"),
    (PhaseSpec, "kind"): PHASE_KINDS,
    (PhaseSpec, "arm"): ARMS,
}
# A scalar field's type: what the error says is expected, and the TOML values it accepts.
SCALARS = {
    bool: ("true or false", bool),
    float: ("a number", int | float),
    int: ("an integer", int),
    str: ("a string", str),
}


def _convert(value: Any, tp: Any, path: str, meta: dict[str, Any]) -> Any:
    """``value`` of the TOML file at ``path`` as a ``tp`` (``meta``: the field's metadata)."""
    if "parse" in meta:
        return meta["parse"](value, path)
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        options = [a for a in typing.get_args(tp) if a is not type(None)]
        return _convert(value, options[0], path, meta)
    if dataclasses.is_dataclass(tp) or origin is dict:
        if not isinstance(value, dict):
            raise ScenarioError(f"{path}: expected a table, got {value!r}")
        return _build(tp, value, path) if origin is None else dict(value)
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, list):
            raise ScenarioError(f"{path}: expected an array, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], f"{path}[{i}]", {}) for i, v in enumerate(value))
        if len(value) != len(args):
            raise ScenarioError(f"{path}: expected {len(args)} numbers, got {len(value)}")
        pairs = enumerate(zip(value, args, strict=True))
        return tuple(_convert(v, a, f"{path}[{i}]", {}) for i, (v, a) in pairs)
    if tp in SCALARS:
        what, types_ = SCALARS[tp]
        if not isinstance(value, types_) or (isinstance(value, bool) and tp is not bool):
            raise ScenarioError(f"{path}: expected {what}, got {value!r}")
        choices = meta.get("choices")
        if choices and value not in choices:
            raise ScenarioError(f"{path} = {value!r}: allowed {', '.join(choices)}")
        if tp is float and not math.isfinite(float(value)):  # TOML has inf and nan: none fits
            raise ScenarioError(f"{path} = {value!r}: must be a finite number")
        return float(value) if tp is float else value
    return value


def _build(cls: Any, table: dict[str, Any], path: str, keys: dict[str, str] | None = None) -> Any:
    """``cls`` from the TOML ``table`` at ``path``, each field read under its key in ``keys``
    (default: every field under its own name); a dataclass field with ``metadata["keys"]`` is read
    from this same table, flat, under those keys (the ``[sensing]`` camera)."""
    hints = typing.get_type_hints(cls)
    key = keys or {f.name: f.name for f in dataclasses.fields(cls) if f.name != "source_path"}
    read = [f for f in dataclasses.fields(cls) if f.name in key]
    allowed = [k for f in read for k in (f.metadata.get("keys") or {f.name: key[f.name]}).values()]
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        raise ScenarioError(
            f"{path + '.' if path else ''}{unknown[0]}: unknown field; allowed {', '.join(allowed)}"
        )
    kwargs = {}
    for f in read:
        fpath = f"{path}.{key[f.name]}" if path else key[f.name]
        if "keys" in f.metadata:
            flat = {k: table[k] for k in f.metadata["keys"].values() if k in table}
            kwargs[f.name] = _build(hints[f.name], flat, path, f.metadata["keys"])
        elif key[f.name] in table:
            meta = {"choices": CHOICES.get((cls, f.name)), **f.metadata}
            kwargs[f.name] = _convert(table[key[f.name]], hints[f.name], fpath, meta)
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ScenarioError(f"{fpath}: missing (required)")
    return cls(**kwargs)


def _known(registry: Any, name: str) -> None:
    if name not in registry:
        raise ScenarioError(f"{registry.kind} = {name!r}: allowed {', '.join(registry.names())}")


def plugin_params(registry: Any, name: str, table: dict[str, Any], path: str) -> Any:
    """The parameter dataclass of plug-in ``name`` of ``registry`` built from ``table``
    (a one-line ScenarioError naming the field otherwise)."""
    _known(registry, name)
    return _build(registry.get(name).params, table, path)


def task_params(task: TaskSpec) -> Any:
    """The reference plug-in's parameters from ``[task]`` (its fields by name, ``teleop_*``
    fields for the teleop reference's)."""
    cls = REFERENCES.get(task.kind).params
    names = {f.name for f in dataclasses.fields(cls)}
    values = {n: getattr(task, n) for n in names if hasattr(task, n)}
    values |= {n: getattr(task, "teleop_" + n) for n in names if hasattr(task, "teleop_" + n)}
    return cls(**values)


# A rule on a numeric field: (test of its value, what the error says is allowed).
Rule = tuple[Callable[[Any], bool], str]
POSITIVE: Rule = (lambda v: v > 0, "must be > 0")
NON_NEGATIVE: Rule = (lambda v: v >= 0, "must be >= 0")
PROBABILITY: Rule = (lambda v: 0 <= v <= 1, "allowed [0, 1]")
PIXELS: Rule = (lambda v: 8 <= v <= 4096, "allowed 8 to 4096")
# The fields of the sensors' data sheets (specs.py) and of their faults, by name.
SENSOR_RULES: dict[str, Rule] = {
    "rate_hz": POSITIVE,
    "latency_s": NON_NEGATIVE,
    "max_range_m": (lambda v: 0 < v < 100, "allowed 0 < max_range_m < 100"),
    "width_px": PIXELS,
    "height_px": PIXELS,
    "fov_x_deg": (lambda v: 0 < v < 180, "allowed 0 < fov_x_deg < 180"),
    "fov_y_deg": (lambda v: 0 < v < 180, "allowed 0 < fov_y_deg < 180"),
    "fov_deg": (lambda v: 0 < v <= 360, "allowed 0 < fov_deg <= 360"),
    "resolution_deg": (lambda v: 0.05 <= v <= 2, "allowed 0.05 to 2"),
    "height_m": (lambda v: 0.05 <= v <= 1.0, "allowed 0.05 to 1.0"),
    "noise_std_at_1m_m": NON_NEGATIVE,
    "latency_jitter_s": NON_NEGATIVE,
    "dropout_prob": PROBABILITY,
    "frame_drop_prob": PROBABILITY,
}


def _check(
    obj: Any, where: str, rules: dict[str, Rule], keys: dict[str, str] | None = None
) -> None:
    """The one-line ScenarioError ``<where><key> = <value>: <rule>`` for the first field of
    ``obj`` named in ``rules`` that breaks its rule (``keys``: a field's key in the file where it
    is not the field's name)."""
    for name, (ok, rule) in rules.items():
        if hasattr(obj, name) and not ok(value := getattr(obj, name)):
            raise ScenarioError(f"{where}{(keys or {}).get(name, name)} = {value}: {rule}")


def _validate(s: Scenario) -> None:
    """The checks of a loaded scenario beyond the fields' types: ranges, plug-in names and
    parameters, the fields each kind needs, the humans' paths against walls, the expectations."""
    c, sn, task = s.controller, s.sensing, s.task
    if not NAME.fullmatch(s.name):  # it names the run's folder under runs/
        allowed = "letters, digits and _ . + - (a letter, digit or _ first)"
        raise ScenarioError(f"name = {s.name!r}: allowed {allowed}")
    plugin_params(POLICIES, c.mode, c.params, "controller.params")
    plugin_params(BRAKING_MODELS, c.braking_model, c.braking_params, "controller.braking_params")
    _known(REFERENCES, task.kind)
    _check(s, "", {"duration_s": POSITIVE, "seed": NON_NEGATIVE})
    _check(c, "controller.", {"v_h_m_s": POSITIVE, "t_acq_s": NON_NEGATIVE})
    _check(task, "task.", {"v_max_m_s": POSITIVE, "a_max_m_s2": POSITIVE, "length_m": POSITIVE})
    _check(s.robot, "robot.", {"payload_kg": (lambda v: 0 <= v <= 3, "allowed 0 to 3")})
    if c.braking_model == "dynamic" and s.robot.plant != "torque_limited":
        raise ScenarioError("controller.braking_model = 'dynamic' bounds the stop of robot.plant "
                            "= 'torque_limited' (set it, or use 'constant')")  # fmt: skip
    if len(s.robot.payload_inertia_kgm2) not in (0, 3) or min(s.robot.payload_inertia_kgm2,
                                                               default=1.0) <= 0:  # fmt: skip
        raise ScenarioError("robot.payload_inertia_kgm2: allowed [] or 3 numbers > 0")
    _validate_sensor(dataclasses.replace(sn.camera, rate_hz=sn.rate_hz), "sensing.", CAMERA_KEYS)
    _validate_faults(sn.faults, "sensing.", FAULT_KEYS)
    for i, sensor in enumerate(sn.sensors):
        _validate_sensor(sensor, f"sensing.sensors[{i}].")
    names = [sensor.name for sensor in sn.sensors]
    if len(set(names)) != len(names):
        raise ScenarioError(f"sensing.sensors: sensor names must differ, got {names}")
    if task.kind == "pick_place" and len(task.waypoints_m) < 2:
        raise ScenarioError("task.waypoints_m: pick_place needs at least 2 waypoints")
    if sn.source == "sensors" and not sn.sensors:
        raise ScenarioError("sensing.sensors: source = 'sensors' needs at least one sensor")
    if sn.sensors and sn.source != "sensors":
        raise ScenarioError("sensing.source: set 'sensors' to use the [[sensing.sensors]] list")
    for i, w in enumerate(s.walls):
        if not (w.height_m > 0 and w.thickness_m > 0 and w.from_m != w.to_m):
            raise ScenarioError(f"walls[{i}]: need height_m > 0, thickness_m > 0, from_m != to_m")
    boxes = blocking_boxes(s.walls, tuple((o.pos_m, o.half_size_m) for o in s.obstacles))
    humans = [("human", s.human)]
    humans += [(f"other_humans[{k}]", h) for k, h in enumerate(s.other_humans)]
    for label, spec in humans:
        _validate_phases(label, spec)
        points = [spec.start_xy_m] + [p.to_m for p in spec.phases if p.kind == "walk" and p.to_m]
        check_path(label, points, boxes)
    from safety_sim.expectations import validate_expectations

    validate_expectations(s.expect)


def _validate_phases(label: str, spec: HumanSpec) -> None:
    for i, p in enumerate(spec.phases):
        where = f"{label}.phases[{i}]"
        if p.kind == "walk":
            if p.to_m is None:
                raise ScenarioError(f"{where}.to_m: required for kind = 'walk'")
            _check(p, f"{where}.", {"speed_m_s": POSITIVE})
        elif p.kind == "reach" and p.target_m is None:
            raise ScenarioError(f"{where}.target_m: required for kind = 'reach'")
        elif p.kind == "reach" and p.target_m and not p.target_m[2] <= MAX_REACH_Z_M:
            # above the sensed slab (occupancy.SAMPLE_HEIGHTS_M ends at 1.95 m) a hand is unseen
            raise ScenarioError(
                f"{where}.target_m[2] = {p.target_m[2]}: must be <= {MAX_REACH_Z_M} m"
            )
        elif p.kind in ("pause", "turn", "reach", "retract"):
            _check(p, f"{where}.", {"duration_s": NON_NEGATIVE})


def _validate_sensor(spec: SensorSpec, where: str, keys: dict[str, str] | None = None) -> None:
    """A sensor's data sheet and faults against ``SENSOR_RULES`` (``where``: its path, dot
    included; ``keys``: a field's key in the file where it is not the field's name)."""
    _check(spec, where, SENSOR_RULES, keys)
    if isinstance(spec, CameraSpec) and not 0 < spec.min_range_m < spec.max_range_m:
        key = (keys or {}).get("min_range_m", "min_range_m")
        raise ScenarioError(f"{where}{key} = {spec.min_range_m}: need 0 < min < max_range_m")
    _validate_faults(spec.faults, f"{where}faults.")


def _validate_faults(faults: Faults, where: str, keys: dict[str, str] | None = None) -> None:
    _check(faults, where, SENSOR_RULES, keys)
    for i, (t0, t1) in enumerate(faults.outages_s):
        if not 0 <= t0 < t1:
            raise ScenarioError(f"{where}outages_s[{i}] = [{t0}, {t1}]: need 0 <= start < end")


CELL_DIR = SCENARIO_DIR / "cells"
CELL_KEYS = ("sensing", "walls", "obstacles", "description")


def _with_cell(table: dict[str, Any]) -> dict[str, Any]:
    """A scenario naming ``cell = "<name>"`` takes the cell's sensors, walls and obstacles from
    ``scenarios/cells/<name>.toml``; its own ``[sensing]`` keys override the cell's."""
    name = table.pop("cell")
    path = CELL_DIR / f"{name}.toml"
    if not isinstance(name, str) or not path.exists():
        names = ", ".join(sorted(p.stem for p in CELL_DIR.glob("*.toml")))
        raise ScenarioError(f"cell = {name!r}: no such cell; available: {names}")
    cell = _read_toml(path, f"cells/{path.name}")
    for key in cell:
        if key not in CELL_KEYS:
            allowed = ", ".join(CELL_KEYS)
            raise ScenarioError(f"cells/{path.name}: {key}: unknown key; allowed {allowed}")
    out = dict(table)
    sensing = {**cell.get("sensing", {}), **table.get("sensing", {})}
    if sensing:
        out["sensing"] = sensing
    for key in ("walls", "obstacles"):
        out[key] = list(cell.get(key, [])) + list(table.get(key, []))
    return out


def parse_scenario(table: dict[str, Any], source: str = "") -> Scenario:
    """The scenario of a TOML table (``source``: its file); raises a one-line ScenarioError."""
    scenario = _build(Scenario, _with_cell(dict(table)) if "cell" in table else table, "")
    scenario = dataclasses.replace(scenario, source_path=source)
    _validate(scenario)
    return scenario


def _read_toml(path: Path, label: str) -> dict[str, Any]:
    try:
        return tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as err:
        raise ScenarioError(f"{label}: invalid TOML ({err})") from err


def resolve_path(name_or_path: str) -> Path:
    """A path (it holds a separator or ends in ``.toml``) is that file and nothing else; a bare
    name is the library's ``scenarios/<name>.toml``."""
    if "/" in name_or_path or os.sep in name_or_path or name_or_path.endswith(".toml"):
        if Path(name_or_path).is_file():
            return Path(name_or_path)
        stem = Path(name_or_path).stem
        in_library = (SCENARIO_DIR / f"{stem}.toml").is_file()
        hint = f" (the library's is the bare name {stem!r})" if in_library else ""
        raise ScenarioError(f"scenario file {name_or_path!r}: no such file{hint}")
    if (SCENARIO_DIR / f"{name_or_path}.toml").is_file():
        return SCENARIO_DIR / f"{name_or_path}.toml"
    names = ", ".join(sorted(q.stem for q in SCENARIO_DIR.glob("*.toml")))
    raise ScenarioError(f"scenario {name_or_path!r}: no such name; available: {names}")


def load_scenario(name_or_path: str) -> Scenario:
    path = resolve_path(name_or_path)
    return parse_scenario(_read_toml(path, path.name), str(path))


def list_scenarios() -> list[Scenario]:
    return [load_scenario(str(p)) for p in sorted(SCENARIO_DIR.glob("*.toml"))]
