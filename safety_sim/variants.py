"""Seeded random variants of a scenario's human, for sweeps.

Variant ``index`` of ``seed`` draws only from ``numpy.random.default_rng([seed, index])``, so
it is the same whatever the number of variants, of jobs, or the backend. Drawn, for the
scenario's (first) human, within :class:`VariantRanges`:

- the start point, uniform in a square around the original;
- the start heading and each turn's target heading, uniform around the original;
- each walk's speed, uniform in [``speed_min_fraction`` · v_h, v_h], and its target, jittered in
  a small square, so the human still walks where the base scenario goes (up to the robot, away);
- each pause, turn, reach and retract duration, scaled uniformly by ``duration_scale``;
- each reach target, jittered in a cube.

The human's speed is the largest speed of any capsule end point (walking plus arm swing and
turning, as ``safety_sim.metrics`` measures it), so a fast reach or turn could exceed v_h even
when every walk respects it. :func:`enforce_speed_limit` predicts each phase's peak speed by
sampling the script and stretches a reach, retract or turn over ``v_h_margin`` · v_h (slows a
walk over v_h), so variants respect v_h by construction; the run's ``human_respects_v_h`` stays
the judge.

One model of the scripted body predicts for both generators: the capsules of
``assets/human.xml`` placed by ``HumanMotion.pose_blocks`` on a whole time grid at once.
:func:`phase_peak_speeds` (per phase, for the sweep), :func:`peak_speed_m_s`,
:func:`footprint_distance_m` and :func:`first_entry_s` (for ``safety_sim.approaches``) read it.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass

import mujoco
import numpy as np
from numpy.typing import NDArray

from safety_sim.errors import ScenarioError
from safety_sim.human import HumanMotion
from safety_sim.scenario import HumanSpec, PhaseSpec, Scenario
from safety_sim.scene import HUMAN_XML

FloatArray = NDArray[np.float64]
SAMPLE_DT_S = 0.002  # the sweep's speed prediction step [s]
PREDICT_DT_S = 0.001  # the acceptance generator's: the runner's control step [s]
STRETCH_PASSES = 4  # stretching a phase shifts later ones in time; a few passes settle it


@dataclass(frozen=True)
class VariantRanges:
    """How far a variant may depart from the base scenario's human.

    Attributes:
        start_jitter_m: half-width of the square around the original start point [m].
        heading_jitter_deg: half-width of the uniform jitter of the start and turn headings
            [deg], at most 180 (any heading). The heading is where the person faces; walks keep
            their targets, so it does not turn the approach's direction.
        speed_min_fraction: walk speeds are uniform in [this · v_h, v_h].
        duration_scale: (low, high) uniform factor on pause, turn, reach, retract durations.
        walk_target_jitter_m: half-width of the square around each walk target [m].
        reach_target_jitter_m: half-width of the cube around each reach target [m].
        v_h_margin: reaches, retracts and turns are slowed to at most this · v_h.
    """

    start_jitter_m: float = 0.4
    heading_jitter_deg: float = 20.0
    speed_min_fraction: float = 0.4
    duration_scale: tuple[float, float] = (0.5, 1.5)
    walk_target_jitter_m: float = 0.1
    reach_target_jitter_m: float = 0.15
    v_h_margin: float = 0.9

    def __post_init__(self) -> None:
        if not 0 <= self.heading_jitter_deg <= 180:  # the sweep's --heading-range-deg / 2
            raise ScenarioError(f"heading_jitter_deg = {self.heading_jitter_deg}: allowed [0, 180]")


def round4(x: float) -> float:
    """A generated script value rounded to 4 decimals (0.1 mm, 1e-4 deg, 0.1 ms, ...)."""
    return round(float(x), 4)


def _jitter_phase(
    p: PhaseSpec, rng: np.random.Generator, v_h_m_s: float, r: VariantRanges
) -> PhaseSpec:
    if p.kind == "walk":
        assert p.to_m is not None  # validated at scenario load
        dx, dy = rng.uniform(-r.walk_target_jitter_m, r.walk_target_jitter_m, 2)
        speed = rng.uniform(r.speed_min_fraction * v_h_m_s, v_h_m_s)
        return dataclasses.replace(
            p, to_m=(round4(p.to_m[0] + dx), round4(p.to_m[1] + dy)), speed_m_s=round4(speed)
        )
    duration = round4(p.duration_s * rng.uniform(*r.duration_scale))
    if p.kind == "turn":
        heading = p.heading_deg + rng.uniform(-r.heading_jitter_deg, r.heading_jitter_deg)
        return dataclasses.replace(p, duration_s=duration, heading_deg=round4(heading))
    if p.kind == "reach":
        assert p.target_m is not None  # validated at scenario load
        d = rng.uniform(-r.reach_target_jitter_m, r.reach_target_jitter_m, 3)
        target = (round4(p.target_m[0] + d[0]), round4(p.target_m[1] + d[1]))
        z = round4(max(0.1, p.target_m[2] + d[2]))
        return dataclasses.replace(p, duration_s=duration, target_m=(*target, z))
    return dataclasses.replace(p, duration_s=duration)  # pause, retract


def random_human(
    base: HumanSpec, v_h_m_s: float, rng: np.random.Generator, ranges: VariantRanges
) -> HumanSpec:
    """A jittered copy of ``base`` (draws in a fixed order), before the speed limit."""
    dx, dy = rng.uniform(-ranges.start_jitter_m, ranges.start_jitter_m, 2)
    heading = base.heading_deg + rng.uniform(-ranges.heading_jitter_deg, ranges.heading_jitter_deg)
    phases = tuple(_jitter_phase(p, rng, v_h_m_s, ranges) for p in base.phases)
    return HumanSpec(
        start_xy_m=(round4(base.start_xy_m[0] + dx), round4(base.start_xy_m[1] + dy)),
        heading_deg=round4(heading),
        phases=phases,
    )


def phase_peak_speeds(spec: HumanSpec, dt_s: float = SAMPLE_DT_S) -> list[float]:
    """Predicted peak speed [m/s] of any capsule end point during each phase (its start and end
    as ``HumanMotion`` times the script)."""
    ends = HumanMotion(spec.script()).ends_s
    if not len(ends):
        return []
    mid, speed = _point_speeds(spec, float(ends[-1]), dt_s)
    spans = [(mid >= t0) & (mid < t1) for t0, t1 in zip([0.0, *ends[:-1]], ends, strict=True)]
    return [float(np.max(speed[inside])) if np.any(inside) else 0.0 for inside in spans]


def enforce_speed_limit(spec: HumanSpec, v_h_m_s: float, margin: float) -> HumanSpec:
    """Slow down the phases whose predicted peak speed exceeds the limit.

    A reach, retract or turn over ``margin`` · v_h gets its duration stretched by the ratio (its
    peak speed scales with 1 / duration); a walk over v_h (an arm held out while walking) is
    slowed to ``margin`` · v_h by the same ratio.
    """
    limit = margin * v_h_m_s
    for _ in range(STRETCH_PASSES):
        phases = list(spec.phases)
        changed = False
        for i, (p, peak) in enumerate(zip(phases, phase_peak_speeds(spec), strict=True)):
            if p.kind == "walk" and peak > v_h_m_s * (1 + 1e-6):
                phases[i] = dataclasses.replace(p, speed_m_s=round4(p.speed_m_s * limit / peak))
                changed = True
            elif p.kind in ("turn", "reach", "retract") and peak > limit and p.duration_s > 0:
                stretched = np.ceil(p.duration_s * peak / limit * 1000) / 1000
                phases[i] = dataclasses.replace(p, duration_s=float(stretched))
                changed = True
        if not changed:
            break
        spec = dataclasses.replace(spec, phases=tuple(phases))
    return spec


def make_variant(
    scenario: Scenario, seed: int, index: int, ranges: VariantRanges | None = None
) -> Scenario:
    """Variant ``index`` of ``scenario`` under ``seed``: its human randomised, all else kept."""
    ranges = ranges or VariantRanges()
    v_h = scenario.controller.v_h_m_s
    rng = np.random.default_rng([seed, index])  # the variant's own stream (module docstring)
    human = random_human(scenario.human, v_h, rng, ranges)
    human = enforce_speed_limit(human, v_h, ranges.v_h_margin)
    return dataclasses.replace(scenario, name=f"{scenario.name}-v{index}", human=human)


# --- the scripted body on a time grid -------------------------------------------------------


@functools.lru_cache(maxsize=1)
def _capsules_local() -> tuple[tuple[str, ...], NDArray[np.int_], FloatArray, FloatArray]:
    """Mocap body names, per capsule its body index, its end points (k, 2, 3) in the body frame
    [m] and its radius (k,) [m], from ``assets/human.xml``."""
    model = mujoco.MjModel.from_xml_path(str(HUMAN_XML))
    names = tuple(model.body(b).name for b in range(1, model.nbody))
    body, ends, radius = [], [], []
    axis = np.zeros(3)
    for g in range(model.ngeom):
        mujoco.mju_rotVecQuat(axis, np.array([0.0, 0.0, 1.0]), model.geom_quat[g])
        half = model.geom_size[g, 1]
        body.append(names.index(model.body(model.geom_bodyid[g]).name))
        ends.append([model.geom_pos[g] - half * axis, model.geom_pos[g] + half * axis])
        radius.append(model.geom_size[g, 0])
    return names, np.array(body), np.array(ends), np.array(radius)


def _capsules_world(spec: HumanSpec, t_s: FloatArray) -> FloatArray:
    """Capsule end points [m], shape (n, k, 2, 3), at times ``t_s`` (n,)."""
    names, body, local, _ = _capsules_local()
    motion = HumanMotion(spec.script())
    order = [names.index(n) for n in motion.body_poses(0.0)]  # pose_blocks' body order
    blocks = motion.pose_blocks(t_s)  # (n, bodies, 7): x y z qw qx qy qz
    poses = np.empty_like(blocks)
    poses[:, order] = blocks
    pos, (w, x, y, z) = poses[..., :3], np.moveaxis(poses[..., 3:], -1, 0)
    rot = np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)  # fmt: skip
    out = np.empty((len(t_s), len(body), 2, 3))
    for j in range(len(names)):  # per body: its capsules' points in one batched product
        mine = body == j
        pts = local[mine].reshape(-1, 3)  # (m, 3)
        world = np.matmul(rot[:, j], pts.T).transpose(0, 2, 1) + pos[:, j, None, :]
        out[:, mine] = world.reshape(len(t_s), -1, 2, 3)
    return out


def footprint_distance_m(spec: HumanSpec, radius_m: float, t_s: FloatArray) -> FloatArray:
    """The person's predicted footprint distance to the circle of ``radius_m`` around the base
    [m] at times ``t_s`` (negative inside): the ground truth's formula on the scripted pose."""
    ends = _capsules_world(spec, t_s)[..., :2]
    a, b = ends[:, :, 0], ends[:, :, 1]
    ab = b - a
    s = np.clip(np.sum(-a * ab, -1) / np.maximum(np.sum(ab * ab, -1), 1e-18), 0.0, 1.0)
    d = np.linalg.norm(a + s[..., None] * ab, axis=-1) - _capsules_local()[3]
    return np.asarray(np.min(d, axis=1) - radius_m)


def _point_speeds(spec: HumanSpec, end_s: float, dt_s: float) -> tuple[FloatArray, FloatArray]:
    """The fastest capsule end point's speed [m/s] over each step of the grid 0, dt, ... past
    ``end_s`` by 2 dt [s] (the displacement over the step / dt, as the runner measures it), and
    the steps' mid times [s]."""
    t = np.arange(0.0, end_s + 2 * dt_s, dt_s)
    step = np.linalg.norm(np.diff(_capsules_world(spec, t), axis=0), axis=-1)
    return t[:-1] + dt_s / 2, np.max(step, axis=(1, 2)) / dt_s


def peak_speed_m_s(spec: HumanSpec, dt_s: float = PREDICT_DT_S) -> float:
    """The fastest capsule end point over the script [m/s], as the runner measures it."""
    return float(np.max(_point_speeds(spec, HumanMotion(spec.script()).duration_s, dt_s)[1]))


def first_entry_s(spec: HumanSpec, radius_m: float) -> float | None:
    """When the predicted footprint first enters the circle [s] (None: it never does)."""
    t = np.arange(0.0, HumanMotion(spec.script()).duration_s + PREDICT_DT_S, PREDICT_DT_S)
    inside = np.flatnonzero(footprint_distance_m(spec, radius_m, t) <= 0.0)
    return float(t[inside[0]]) if inside.size else None
