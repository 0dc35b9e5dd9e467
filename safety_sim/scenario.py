"""Scenario files (TOML) validated once at load into typed, frozen objects.

Every error names the field (``controller.mode``) and what is allowed, as one line.
"""

from __future__ import annotations

import dataclasses
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from safety_sim.cell import WallSpec, blocking_boxes, check_path
from safety_sim.errors import ScenarioError
from safety_sim.human import ARMS, PHASE_KINDS, HumanScript, Phase
from safety_sim.plugins import BRAKING_MODELS, POLICIES, REFERENCES
from safety_sim.sensing.specs import CameraSpec, Faults, ScannerSpec, SensorSpec
from safety_sim.timing import TIMING_RULES, V_HUMAN_M_S

KINECT_V2 = CameraSpec()
SENSOR_KINDS = {"camera": CameraSpec, "scanner": ScannerSpec}
MAX_REACH_Z_M = 1.8  # the hand stays inside the slab the sensors see (up to 1.95 m)

SCENARIO_DIR = Path(__file__).resolve().parent.parent / "scenarios"
CONTROLLER_MODES = ("braking_qp", "none", "zones", "iso_ssm")  # the built-in policies
SENSING_SOURCES = ("ground_truth", "camera", "sensors")


def _choices(*values: str) -> dict[str, tuple[str, ...]]:
    return {"choices": values}


@dataclass(frozen=True)
class RobotSpec:
    variant: str = field(default="panda_nohand", metadata=_choices("panda_nohand", "panda"))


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
    timing_rule: str = field(default="held", metadata=_choices(*TIMING_RULES))
    stale_timeout_s: float = 0.2
    modulate_trajectory: bool = True
    workspace_margin_m: float = 0.10
    braking_model: str = "constant"
    params: dict[str, Any] = field(default_factory=dict)
    braking_params: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class SensingSpec:
    """Where d_s comes from.

    ``ground_truth``: the human's exact capsules (no sensor). ``camera``: one depth camera
    described by the flat fields below (a Kinect v2 at the paper's pose by default).
    ``sensors``: the list ``[[sensing.sensors]]`` (``kind = "camera"`` or ``"scanner"``, each with
    its pose, optics, rate, latency and ``faults``). With ``occupancy`` (default) whatever no
    sensor has seen free counts as possibly occupied (:mod:`safety_sim.sensing.occupancy`);
    ``occupancy = false`` reads only the human points (the negative twin of the coverage tests).
    ``rate_hz`` is the fusion's tick: the sensors' frames are fused at this rate."""

    source: str = field(default="ground_truth", metadata=_choices(*SENSING_SOURCES))
    occupancy: bool = True
    sensors: tuple[SensorSpec, ...] = ()
    # The Kinect v2 data-sheet values are written once, in sensing.specs.CameraSpec.
    rate_hz: float = KINECT_V2.rate_hz
    width_px: int = KINECT_V2.width_px
    height_px: int = KINECT_V2.height_px
    fov_x_deg: float = KINECT_V2.fov_x_deg
    fov_y_deg: float = KINECT_V2.fov_y_deg
    min_range_m: float = KINECT_V2.min_range_m
    max_range_m: float = KINECT_V2.max_range_m
    camera_pos_m: tuple[float, float, float] = KINECT_V2.pos_m
    camera_target_m: tuple[float, float, float] = KINECT_V2.target_m
    classifier: str = field(default="ideal", metadata=_choices("ideal", "realistic"))
    noise_std_at_1m_m: float = 0.0
    pixel_dropout_prob: float = 0.0
    frame_drop_prob: float = 0.0
    latency_jitter_s: float = 0.0
    outages_s: tuple[tuple[float, float], ...] = ()

    def sensor_specs(self, t_acq_s: float) -> tuple[SensorSpec, ...]:
        """The sensors this spec describes (``camera``: one from the flat fields). With
        ``sensors``, fault fields set here apply to every sensor that sets none of its own (a
        cell's sensors in a scenario that adds, e.g., a sensing outage)."""
        faults = Faults(
            noise_std_at_1m_m=self.noise_std_at_1m_m,
            dropout_prob=self.pixel_dropout_prob,
            frame_drop_prob=self.frame_drop_prob,
            latency_jitter_s=self.latency_jitter_s,
            outages_s=self.outages_s,
        )
        if self.source == "sensors":
            return tuple(
                dataclasses.replace(s, faults=faults) if s.faults == Faults() else s
                for s in self.sensors
            )
        return (
            CameraSpec(
                pos_m=self.camera_pos_m, target_m=self.camera_target_m, width_px=self.width_px,
                height_px=self.height_px, fov_x_deg=self.fov_x_deg, fov_y_deg=self.fov_y_deg,
                min_range_m=self.min_range_m, max_range_m=self.max_range_m,
                rate_hz=self.rate_hz, latency_s=t_acq_s, faults=faults,
            ),
        )  # fmt: skip


@dataclass(frozen=True)
class ObstacleSpec:
    pos_m: tuple[float, float, float]
    half_size_m: tuple[float, float, float]


@dataclass(frozen=True)
class PhaseSpec:
    kind: str = field(metadata=_choices(*PHASE_KINDS))
    to_m: tuple[float, float] | None = None
    speed_m_s: float = 1.0
    duration_s: float = 1.0
    heading_deg: float = 0.0
    arm: str = field(default="right", metadata=_choices(*ARMS))
    target_m: tuple[float, float, float] | None = None


@dataclass(frozen=True)
class HumanSpec:
    start_xy_m: tuple[float, float] = (3.0, 0.0)
    heading_deg: float = 180.0
    phases: tuple[PhaseSpec, ...] = ()

    def script(self) -> HumanScript:
        return HumanScript(
            start_xy_m=self.start_xy_m,
            heading_deg=self.heading_deg,
            phases=tuple(Phase(**dataclasses.asdict(p)) for p in self.phases),
        )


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


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", str(tp))


def _convert(value: Any, tp: Any, path: str, meta: dict[str, Any]) -> Any:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        options = [a for a in typing.get_args(tp) if a is not type(None)]
        return _convert(value, options[0], path, meta)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ScenarioError(f"{path}: expected a table")
        return _build(tp, value, path)
    if origin is dict and not isinstance(value, dict):
        raise ScenarioError(f"{path}: expected a table, got {value!r}")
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
    if tp is bool:
        if not isinstance(value, bool):
            raise ScenarioError(f"{path}: expected true or false, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ScenarioError(f"{path}: expected a number, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ScenarioError(f"{path}: expected an integer, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ScenarioError(f"{path}: expected a string, got {value!r}")
        choices = meta.get("choices")
        if choices and value not in choices:
            raise ScenarioError(f"{path} = {value!r}: allowed {', '.join(choices)}")
        return value
    return value


def _build(cls: Any, table: dict[str, Any], path: str) -> Any:
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.name != "source_path"}
    unknown = set(table) - set(fields)
    if unknown:
        key = sorted(unknown)[0]
        raise ScenarioError(
            f"{path + '.' if path else ''}{key}: unknown field; allowed {', '.join(fields)}"
        )
    kwargs = {}
    for name, f in fields.items():
        fpath = f"{path}.{name}" if path else name
        if name not in table:
            no_default = (
                f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
            )
            if no_default:
                raise ScenarioError(f"{fpath}: missing (required)")
            continue
        kwargs[name] = _convert(table[name], hints[name], fpath, dict(f.metadata))
    return cls(**kwargs)


def plugin_params(registry: Any, name: str, table: dict[str, Any], path: str) -> Any:
    """The parameter dataclass of plug-in ``name`` of ``registry`` built from ``table``
    (a one-line ScenarioError naming the field otherwise)."""
    if name not in registry:
        raise ScenarioError(f"{registry.kind} = {name!r}: allowed {', '.join(registry.names())}")
    return _build(registry.get(name).params, table, path)


def task_params(task: TaskSpec) -> Any:
    """The reference plug-in's parameters from ``[task]`` (its fields by name, ``teleop_*``
    fields for the teleop reference's)."""
    cls = REFERENCES.get(task.kind).params
    names = {f.name for f in dataclasses.fields(cls)}
    values = {n: getattr(task, n) for n in names if hasattr(task, n)}
    values |= {n: getattr(task, "teleop_" + n) for n in names if hasattr(task, "teleop_" + n)}
    return cls(**values)


def _validate(s: Scenario) -> None:
    def positive(value: float, name: str) -> None:
        if not value > 0:
            raise ScenarioError(f"{name} = {value}: must be > 0")

    c = s.controller
    plugin_params(POLICIES, c.mode, c.params, "controller.params")
    plugin_params(BRAKING_MODELS, c.braking_model, c.braking_params, "controller.braking_params")
    if s.task.kind not in REFERENCES:
        raise ScenarioError(f"task.kind = {s.task.kind!r}: allowed {', '.join(REFERENCES.names())}")

    positive(s.duration_s, "duration_s")
    positive(s.controller.v_h_m_s, "controller.v_h_m_s")
    positive(s.sensing.rate_hz, "sensing.rate_hz")
    positive(s.task.v_max_m_s, "task.v_max_m_s")
    positive(s.task.a_max_m_s2, "task.a_max_m_s2")
    sn = s.sensing
    for name in ("noise_std_at_1m_m", "latency_jitter_s"):
        if getattr(sn, name) < 0:
            raise ScenarioError(f"sensing.{name} = {getattr(sn, name)}: must be >= 0")
    for name in ("pixel_dropout_prob", "frame_drop_prob"):
        if not 0 <= getattr(sn, name) <= 1:
            raise ScenarioError(f"sensing.{name} = {getattr(sn, name)}: allowed [0, 1]")
    for name in ("width_px", "height_px"):
        if not 8 <= getattr(sn, name) <= 4096:
            raise ScenarioError(f"sensing.{name} = {getattr(sn, name)}: allowed 8 to 4096")
    if not 0 < sn.min_range_m < sn.max_range_m:
        raise ScenarioError("sensing.min_range_m: must be > 0 and below sensing.max_range_m")
    for i, (t0, t1) in enumerate(sn.outages_s):
        if not 0 <= t0 < t1:
            raise ScenarioError(f"sensing.outages_s[{i}] = [{t0}, {t1}]: need 0 <= start < end")
    if s.task.kind == "pick_place" and len(s.task.waypoints_m) < 2:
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
    if s.controller.t_acq_s < 0:
        raise ScenarioError(f"controller.t_acq_s = {s.controller.t_acq_s}: must be >= 0")
    from safety_sim.expectations import validate_expectations

    validate_expectations(s.expect)


def _validate_phases(label: str, spec: HumanSpec) -> None:
    def positive(value: float, name: str) -> None:
        if not value > 0:
            raise ScenarioError(f"{name} = {value}: must be > 0")

    for i, p in enumerate(spec.phases):
        where = f"{label}.phases[{i}]"
        if p.kind == "walk":
            if p.to_m is None:
                raise ScenarioError(f"{where}.to_m: required for kind = 'walk'")
            positive(p.speed_m_s, f"{where}.speed_m_s")
        elif p.kind == "reach" and p.target_m is None:
            raise ScenarioError(f"{where}.target_m: required for kind = 'reach'")
        elif p.kind == "reach" and p.target_m and not p.target_m[2] <= MAX_REACH_Z_M:
            # above the sensed slab (occupancy.SAMPLE_HEIGHTS_M ends at 1.95 m) a hand is unseen
            raise ScenarioError(
                f"{where}.target_m[2] = {p.target_m[2]}: must be <= {MAX_REACH_Z_M} m"
            )
        elif p.kind in ("pause", "turn", "reach", "retract") and p.duration_s < 0:
            raise ScenarioError(f"{where}.duration_s = {p.duration_s}: must be >= 0")


def _parse_sensors(entries: Any, path: str) -> tuple[SensorSpec, ...]:
    if not isinstance(entries, list):
        raise ScenarioError(f"{path}: expected an array of tables ([[{path}]])")
    out = []
    for i, entry in enumerate(entries):
        where = f"{path}[{i}]"
        if not isinstance(entry, dict):
            raise ScenarioError(f"{where}: expected a table")
        table = dict(entry)
        kind = table.pop("kind", None)
        if kind not in SENSOR_KINDS:
            raise ScenarioError(f"{where}.kind = {kind!r}: allowed {', '.join(SENSOR_KINDS)}")
        table.setdefault("name", f"{kind}{i}")
        spec = _build(SENSOR_KINDS[kind], table, where)
        _validate_sensor(spec, where)
        out.append(spec)
    names = [s.name for s in out]
    if len(set(names)) != len(names):
        raise ScenarioError(f"{path}: sensor names must differ, got {names}")
    return tuple(out)


def _validate_sensor(spec: SensorSpec, where: str) -> None:
    def check(ok: bool, name: str, rule: str) -> None:
        if not ok:
            raise ScenarioError(f"{where}.{name} = {getattr(spec, name)}: {rule}")

    check(spec.rate_hz > 0, "rate_hz", "must be > 0")
    check(spec.latency_s >= 0, "latency_s", "must be >= 0")
    check(0 < spec.max_range_m < 100, "max_range_m", "allowed 0 < max_range_m < 100")
    f = spec.faults
    for name in ("dropout_prob", "frame_drop_prob"):
        if not 0 <= getattr(f, name) <= 1:
            raise ScenarioError(f"{where}.faults.{name} = {getattr(f, name)}: allowed [0, 1]")
    if isinstance(spec, CameraSpec):
        check(8 <= spec.width_px <= 4096, "width_px", "allowed 8 to 4096")
        check(8 <= spec.height_px <= 4096, "height_px", "allowed 8 to 4096")
        check(0 < spec.fov_x_deg < 180, "fov_x_deg", "allowed 0 < fov_x_deg < 180")
        check(0 < spec.fov_y_deg < 180, "fov_y_deg", "allowed 0 < fov_y_deg < 180")
        check(0 < spec.min_range_m < spec.max_range_m, "min_range_m", "need 0 < min < max_range_m")
    else:
        check(0 < spec.fov_deg <= 360, "fov_deg", "allowed 0 < fov_deg <= 360")
        check(0.05 <= spec.resolution_deg <= 2, "resolution_deg", "allowed 0.05 to 2")
        check(0.05 <= spec.height_m <= 1.0, "height_m", "allowed 0.05 to 1.0")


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
    try:
        cell = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as err:
        raise ScenarioError(f"cells/{path.name}: invalid TOML ({err})") from err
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
    table = dict(table)
    if "cell" in table:
        table = _with_cell(table)
    expect = table.pop("expect", {})
    if not isinstance(expect, dict):
        raise ScenarioError("expect: expected a table")
    sensors: tuple[SensorSpec, ...] = ()
    if isinstance(table.get("sensing"), dict) and "sensors" in table["sensing"]:
        table["sensing"] = dict(table["sensing"])
        sensors = _parse_sensors(table["sensing"].pop("sensors"), "sensing.sensors")
    scenario = _build(Scenario, {**table}, "")
    sensing = dataclasses.replace(scenario.sensing, sensors=sensors)
    scenario = dataclasses.replace(
        scenario, sensing=sensing, expect=dict(expect), source_path=source
    )
    _validate(scenario)
    return scenario


def resolve_path(name_or_path: str) -> Path:
    p = Path(name_or_path)
    if p.suffix == ".toml" and p.exists():
        return p
    candidate = SCENARIO_DIR / f"{p.stem}.toml"
    if candidate.exists():
        return candidate
    names = ", ".join(sorted(q.stem for q in SCENARIO_DIR.glob("*.toml")))
    raise ScenarioError(f"scenario {name_or_path!r}: no such file or name; available: {names}")


def load_scenario(name_or_path: str) -> Scenario:
    path = resolve_path(name_or_path)
    try:
        table = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as err:
        raise ScenarioError(f"{path.name}: invalid TOML ({err})") from err
    return parse_scenario(table, str(path))


def list_scenarios() -> list[Scenario]:
    return [load_scenario(str(p)) for p in sorted(SCENARIO_DIR.glob("*.toml"))]
