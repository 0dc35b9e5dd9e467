"""``safety_sim coverage SCENARIO``: what the cell's sensors see of the empty cell; ``preview``:
the same top view with the humans' scripted paths, and where they cross unseen space.

The humans are taken out of the cell, the robot stands at the task's start, and each sensor
takes one frame. The verdict compares the distance from the workspace circle to the nearest
possibly occupied accessible cell, d_0, with what a full-speed stop needs:

    d_full = v_h (t_stop,max + dt + t_acq + T_tick)

(t_stop,max = Eq. (3) at Table I's top speeds, 0.295 s; T_tick the fusion period, the age a
reading reaches under the ``held`` rule). ``full speed``: d_0 >= d_full; ``slowed``: 0 < d_0 <
d_full (Eq. (5) lets the joints move, slower); ``stopped``: d_0 = 0, the robot cannot work in
this cell at all. The robot's own shadow moves with it, so this is the verdict at the start pose.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from safety_sim.braking import PANDA_LIMITS, stopping_time
from safety_sim.outputs import figure
from safety_sim.sensing.occupancy import fuse, separation_to_occupied


@dataclass(frozen=True)
class Coverage:
    """The empty cell's coverage: masks over the grid (ny*nx,) and the verdict."""

    possibly_occupied: np.ndarray  # accessible and not seen free, outside the circle
    inaccessible: np.ndarray
    d0_m: float
    d_full_m: float
    verdict: str
    nearest_xy_m: np.ndarray | None

    def line(self, name: str) -> str:
        return (
            f"coverage {name}: {self.verdict} (nearest possibly occupied space {self.d0_m:.2f} m "
            f"from the workspace circle; full speed needs {self.d_full_m:.2f} m)"
        )


def empty_cell_coverage(loop: Any) -> Coverage:
    """Coverage of a ClosedLoop's sensors (a SensorSuite) with every human out of the cell."""
    suite = loop.source
    sim, model = loop.sim, loop.scene.model
    sim.reset(loop.q0_rad, loop.human_poses(0.0))
    data = sim.data
    data.mocap_pos[:, 0] += 1000.0  # far outside every sensor's range
    mujoco.mj_forward(model, data)
    rng = np.random.default_rng(0)
    cells = suite.cells
    pairs = zip(suite.free_space, suite.sensors, strict=True)
    views = [fs.view(s.capture(data, rng)) for fs, s in pairs]
    c = loop.scenario.controller
    occupied = fuse(views, float(data.time), c.v_h_m_s, cells)
    d0, i = separation_to_occupied(cells, occupied, suite.config.cap_m)
    t_stop = stopping_time(PANDA_LIMITS.qd_max_rad_s, PANDA_LIMITS)
    d_full = c.v_h_m_s * (t_stop + loop.dt_s + suite.latency_s + 1.0 / suite.rate_hz)
    verdict = "full speed" if d0 >= d_full else ("slowed" if d0 > 0.0 else "stopped")
    outside = cells.ring_m > 0.0
    return Coverage(
        possibly_occupied=occupied & cells.accessible & outside,
        inaccessible=~cells.accessible & outside,
        d0_m=float(d0),
        d_full_m=float(d_full),
        verdict=verdict,
        nearest_xy_m=None if i < 0 else suite.grid.centers()[i],
    )


def plot_coverage(loop: Any, cov: Coverage | None, path: Path, draw: Any = None) -> Path:
    """Top view PNG: seen free (white), possibly occupied accessible (red), inaccessible
    (grey), the workspace circle, the walls, the sensors and the nearest possibly occupied
    point; then ``draw(ax)`` if given. ``cov`` None (a scenario without sensors): the circle,
    the walls and obstacles only."""
    from matplotlib.patches import Circle, Rectangle

    with figure(path, figsize=(7, 7), dpi=110) as (_, ax):
        ws = loop.workspace
        if cov is not None:
            suite = loop.source
            g = suite.grid
            img = np.ones((g.ny * g.nx, 3))
            img[cov.inaccessible] = (0.6, 0.6, 0.6)
            img[cov.possibly_occupied] = (0.9, 0.3, 0.3)
            img[suite.cells.ring_m <= 0.0] = (0.85, 0.9, 1.0)
            extent = (g.x0_m, g.x0_m + g.nx * g.cell_m, g.y0_m, g.y0_m + g.ny * g.cell_m)
            ax.imshow(img.reshape(g.ny, g.nx, 3), origin="lower", extent=extent,
                      interpolation="nearest")  # fmt: skip
            for k, s in enumerate(suite.sensors):  # labels stacked: sensors may share a point
                ax.plot(s.origin_m[0], s.origin_m[1], "g^" if s.spec.kind == "camera" else "gs",
                        ms=10)  # fmt: skip
                ax.annotate(s.spec.name, s.origin_m[:2], textcoords="offset points",
                            xytext=(6, 6 - 12 * k), fontsize=8)  # fmt: skip
        else:
            for o in loop.scenario.obstacles:
                corner = (o.pos_m[0] - o.half_size_m[0], o.pos_m[1] - o.half_size_m[1])
                ax.add_patch(Rectangle(corner, 2 * o.half_size_m[0], 2 * o.half_size_m[1],
                                       color=(0.6, 0.6, 0.6)))  # fmt: skip
            ax.set_aspect("equal")
        ax.add_patch(Circle(tuple(ws.center_xy_m), ws.radius_m, fill=False, color="b", lw=1.5))
        ax.plot(0.0, 0.0, "ks", ms=9)  # the robot's base: the frame's origin
        ax.annotate("robot", (0.0, 0.0), textcoords="offset points", xytext=(-12, -14), fontsize=8)
        for w in loop.scenario.walls:
            ax.plot([w.from_m[0], w.to_m[0]], [w.from_m[1], w.to_m[1]], "k-", lw=3)
        if cov is not None and cov.nearest_xy_m is not None:
            ax.plot(*cov.nearest_xy_m, "mo", ms=8)
            c = np.asarray(ws.center_xy_m)
            u = (cov.nearest_xy_m - c) / max(np.linalg.norm(cov.nearest_xy_m - c), 1e-9)
            p0 = c + u * ws.radius_m
            ax.plot([p0[0], cov.nearest_xy_m[0]], [p0[1], cov.nearest_xy_m[1]], "m--")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        title = f"{loop.scenario.name}: sensing.source = {loop.scenario.sensing.source!r}"
        if cov is not None:
            legend = "red: possibly occupied, grey: inaccessible"
            title = (f"{loop.scenario.name}: {cov.verdict}\nd0 = {cov.d0_m:.2f} m (full speed "
                     f"needs {cov.d_full_m:.2f} m); {legend}")  # fmt: skip
        ax.set_title(title, fontsize=9)
        if draw is not None:
            draw(ax)
    return path


PATH_DT_S = 0.05  # the scripted paths are sampled this often [s]


def scripted_paths(loop: Any) -> list[tuple[np.ndarray, np.ndarray]]:
    """Each human's root over the run: (times [s] (k,), floor positions [m] (k, 2))."""
    t = np.arange(0.0, loop.scenario.duration_s + 1e-9, PATH_DT_S)
    return [(t, motion.pose_blocks(t)[:, 0, :2]) for _, motion in loop.humans]  # 0: the root


def unseen_near_workspace(loop: Any, cov: Coverage) -> list[str]:
    """One warning per human whose script takes them through space no sensor sees (possibly
    occupied in the empty cell) closer to the workspace circle than a full-speed stop needs:
    there the robot slows for space it cannot see, and the person appears only late."""
    g, ring = loop.source.grid, loop.source.cells.ring_m
    lines = []
    for k, (t, xy) in enumerate(scripted_paths(loop)):
        ix = np.clip(((xy[:, 0] - g.x0_m) / g.cell_m).astype(int), 0, g.nx - 1)
        iy = np.clip(((xy[:, 1] - g.y0_m) / g.cell_m).astype(int), 0, g.ny - 1)
        cell = iy * g.nx + ix
        hidden = cov.possibly_occupied[cell] & (ring[cell] < cov.d_full_m)
        if hidden.any():
            i = int(np.argmax(hidden))
            who = "human" if k == 0 else f"other_humans[{k - 1}]"
            where = f"({xy[i, 0]:.2f}, {xy[i, 1]:.2f})"
            lines.append(f"warning: {who} walks where no sensor sees, {ring[cell[i]]:.2f} m from "
                         f"the workspace, at t = {t[i]:.1f} s {where}")  # fmt: skip
    return lines


def plot_preview(loop: Any, cov: Coverage | None, path: Path) -> Path:
    """:func:`plot_coverage` with each human's scripted path, a dot per second labelled with
    the time, the walks' speeds, and the task's points."""

    def paths(ax: Any) -> None:
        every = int(round(1.0 / PATH_DT_S))
        specs = (loop.scenario.human, *loop.scenario.other_humans)
        for k, ((t, xy), spec) in enumerate(zip(scripted_paths(loop), specs, strict=True)):
            ax.plot(xy[:, 0], xy[:, 1], "-", color=f"C{k + 1}", lw=1.5, label=f"human {k}")
            for phase in (p for p in spec.phases if p.kind == "walk" and p.to_m):
                ax.annotate(f"{phase.speed_m_s:g} m/s", phase.to_m, textcoords="offset points",
                            xytext=(4, -10), fontsize=7, color=f"C{k + 1}")  # fmt: skip
            for ti, p in zip(t[::every], xy[::every], strict=True):
                ax.plot(*p, "o", color=f"C{k + 1}", ms=3)
                ax.annotate(f"{ti:.0f}s", p, textcoords="offset points", xytext=(3, 3),
                            fontsize=7)  # fmt: skip
        pts = np.asarray(loop.task.points_m)
        ax.plot(pts[:, 0], pts[:, 1], "b.-", label="task points")
        ax.legend(loc="lower left", fontsize=8)

    return plot_coverage(loop, cov, path, draw=paths)
