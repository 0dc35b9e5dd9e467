"""The default viewer layout sent with every recording (rerun's ``default_blueprint()`` idiom).

Left: the 3D cell and, below it, the depth image and the event log. Right: tabs with the paper's
figures — Fig. 5 (t_col and t'_stop on top, joint 3's q̇ inside its ±|q̇_brake| envelope below),
Fig. 6 (d_s, ‖v_des‖, tracking error, joints 1 and 3 with their envelopes) — all 7 joints, and
the task signals.
"""

from __future__ import annotations

import rerun.blueprint as rrb

from safety_sim.recording import paths


def _joint_view(j: int) -> rrb.TimeSeriesView:
    return rrb.TimeSeriesView(name=f"joint {j}: q̇ and ±|q̇_brake| [rad/s]", origin=paths.joint(j))


def _plot(name: str, *entities: str) -> rrb.TimeSeriesView:
    return rrb.TimeSeriesView(name=name, origin="/", contents=list(entities))


def _trail() -> rrb.VisibleTimeRanges:
    """Everything up to the time cursor: the end-effector paths are logged in 100 ms pieces."""
    return rrb.VisibleTimeRanges(
        rrb.VisibleTimeRange(
            paths.TIMELINE,
            start=rrb.TimeRangeBoundary.infinite(),
            end=rrb.TimeRangeBoundary.cursor_relative(seconds=0.0),
        )
    )


def default_blueprint() -> rrb.Blueprint:
    """The layout described in the module docstring."""
    world = rrb.Spatial3DView(
        name="cell",
        origin=paths.WORLD,
        overrides={paths.EE_DESIRED: _trail(), paths.EE_ACTUAL: _trail()},
    )
    depth = rrb.Spatial2DView(name="depth image", origin=paths.CAMERA)
    top = rrb.Spatial3DView(  # why the robot slowed: what no sensor saw free, from above
        name="top view: possibly occupied (red), scan (green)",
        origin=paths.WORLD,
        contents=[f"{paths.SEPARATION}/**", f"{paths.SCAN}/**", f"{paths.HUMAN}/**"],
        eye_controls=rrb.EyeControls3D(
            kind=rrb.Eye3DKind.Orbital,
            position=(1.0, 0.0, 9.0),
            look_target=(1.0, 0.0, 0.0),
            eye_up=(1.0, 0.0, 0.0),
        ),
    )
    events = rrb.TextLogView(name="events", origin=paths.EVENTS)
    fig5 = rrb.Vertical(
        _plot("t_col, t'_stop and t_stop [s]", paths.T_COL, paths.T_STOP, paths.T_STOP_REQUIRED),
        _joint_view(3),
        name="Fig. 5",
    )
    fig6 = rrb.Vertical(
        _plot("separation d_s [m]", paths.D_SENSED, paths.D_TRUE),
        _plot("‖v_des‖ [m/s]", paths.V_DES),
        _plot("tracking error [m]", paths.TRACKING_ERROR),
        _joint_view(1),
        _joint_view(3),
        name="Fig. 6",
    )
    joints = rrb.Grid(
        *(_joint_view(j) for j in range(1, paths.N_JOINTS + 1)), name="joints", grid_columns=2
    )
    task = rrb.Vertical(
        _plot("time scaling α [-]", paths.ALPHA),
        _plot("events", f"{paths.EVENT_MARKERS}/**"),
        _plot("separation d_s [m]", paths.D_SENSED, paths.D_TRUE),
        name="task & events",
    )
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(world, rrb.Horizontal(depth, top, events), row_shares=[3, 1]),
            rrb.Tabs(fig5, fig6, joints, task),
            column_shares=[3, 2],
        ),
        collapse_panels=False,
    )
