"""Draw ``docs/viewer_layout.png``: a matplotlib rendering of what the rerun viewer shows for a run.

The rerun viewer needs a window and a GPU, so it cannot run on a headless machine (or in CI).
This script runs a scenario with the same ``RerunRecorder`` the CLI uses, reads the time series
back from the ``.rrd`` file with rerun's own reader (``safety_sim.recording.readback``) and lays
them out like the default blueprint (``safety_sim.recording.blueprint``): the 3D cell with the
human point cloud, circumscribed ellipse, workspace circle and nearest point (the paper's
Fig. 4) above the depth image and the event log; the "Fig. 5" tab (t_col, t'_stop, t_stop;
joint 3 inside ±|q̇_brake|) and the "Fig. 6" tab (d_s, ‖v_des‖, tracking error, joints 1 and
3). The 3D snapshot is taken from the frames the runner hands to its observers at time ``--at``;
the vertical line in every plot is the viewer's time cursor at that time.

Usage (about 1-2 min with the depth camera on a 2-core machine)::

    MENAGERIE_ROOT=/path/to/menagerie python docs/make_figures.py
    python docs/make_figures.py --scenario paper_fig5_approach --at 2.9 --out /tmp/fig5.png
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import os
import signal
import sys
import tempfile
from pathlib import Path
from types import SimpleNamespace
from typing import Any

os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("MUJOCO_GL", "disable")
if importlib.util.find_spec("safety_sim") is None:  # a checkout without `pip install -e .`
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.figure import SubFigure  # noqa: E402

from safety_sim.recording import RerunRecorder, paths  # noqa: E402
from safety_sim.recording.poses import circle_xy, quat_rotate_wxyz  # noqa: E402
from safety_sim.recording.readback import scalar_samples  # noqa: E402
from safety_sim.recording.static_scene import human_body_capsules  # noqa: E402
from safety_sim.records import Event, FrameRecord, RunInfo  # noqa: E402
from safety_sim.runner import run_scenario  # noqa: E402
from safety_sim.scenario import load_scenario  # noqa: E402

DOCS = Path(__file__).resolve().parent
BAND = {"color": "tab:red", "alpha": 0.25, "lw": 0}
CURSOR = {"color": "k", "lw": 0.8, "ls": "--"}
MAX_CLOUD_POINTS = 1500
# The recorder's colours (safety_sim.recording.static_scene), as matplotlib RGB.
ELLIPSE = (230 / 255, 60 / 255, 160 / 255)
WORKSPACE = (40 / 255, 120 / 255, 220 / 255)
NEAREST = (140 / 255, 60 / 255, 200 / 255)
EE_DESIRED = (60 / 255, 180 / 255, 75 / 255)
EE_ACTUAL = (1.0, 140 / 255, 0.0)


class Snapshot:
    """A RunObserver that keeps the frame nearest ``at_s`` and the end-effector paths."""

    def __init__(self, at_s: float) -> None:
        self.at_s = at_s
        self.frame: FrameRecord | None = None
        self.events: list[Event] = []
        self.ee: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []

    def on_start(self, info: RunInfo) -> None:
        self.info = info

    def on_steps(self, columns: dict[str, np.ndarray]) -> None:
        keep = columns["t_s"] <= self.at_s
        if keep.any():
            self.ee.append(
                (
                    columns["t_s"][keep].copy(),
                    columns["ee_des_m"][keep].copy(),
                    columns["ee_pos_m"][keep].copy(),
                )
            )

    def on_frame(self, frame: FrameRecord) -> None:
        if self.frame is None or abs(frame.t_s - self.at_s) < abs(self.frame.t_s - self.at_s):
            # the depth image is read now: a camera's buffer holds it only until its next frame
            depth = None if frame.depth_frame is None else frame.depth_frame.depth_m
            kept = None if depth is None else SimpleNamespace(depth_m=depth)
            self.frame = dataclasses.replace(frame, depth_frame=kept)

    def on_event(self, event: Event) -> None:
        self.events.append(event)

    def on_finish(self, summary: dict[str, Any]) -> None:
        pass


def _series(rrd: Path, entity: str) -> tuple[np.ndarray, np.ndarray]:
    return scalar_samples(rrd, entity)


def _plot(ax: Axes, rrd: Path, entities: list[tuple[str, str, dict[str, Any]]], title: str) -> None:
    for entity, label, style in entities:
        t, v = _series(rrd, entity)
        ax.plot(t, v, label=label, lw=1.0, **style)
    ax.set_title(title, fontsize=9, loc="left")
    ax.legend(fontsize=7, loc="upper right")
    ax.grid(alpha=0.3)
    ax.tick_params(labelsize=7)


def _joint(ax: Axes, rrd: Path, j: int) -> None:
    t, qd = _series(rrd, paths.joint_qd(j))
    tb, up = _series(rrd, paths.joint_brake_pos(j))
    tl, lo = _series(rrd, paths.joint_brake_neg(j))
    assert np.array_equal(tb, tl)
    ax.fill_between(tb, lo, up, label=f"±|q̇{j},brake|", **BAND)
    ax.plot(t, qd, color="tab:blue", lw=1.0, label=f"q̇{j}")
    ax.set_ylim(-2.4, 2.4)
    ax.set_title(f"joint {j}: q̇ and ±|q̇_brake| [rad/s]", fontsize=9, loc="left")
    ax.legend(fontsize=7, loc="lower right", ncol=2)
    ax.grid(alpha=0.3)
    ax.tick_params(labelsize=7)


def _human_segments(snap: Snapshot) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """World (start, end, radius) of every human capsule at the snapshot frame."""
    info, frame = snap.info, snap.frame
    assert frame is not None
    out = []
    for caps in human_body_capsules(info.model, info.scene_index.human_geoms):
        p, q = frame.body_pos_m[caps.body_id], frame.body_quat_wxyz[caps.body_id]
        axis = quat_rotate_wxyz(caps.quats_wxyz, np.array([0.0, 0.0, 1.0]))
        for start, ax_dir, length, radius in zip(
            caps.starts_m, axis, caps.lengths_m, caps.radii_m, strict=True
        ):
            a = p + quat_rotate_wxyz(q, start)
            b = a + quat_rotate_wxyz(q, ax_dir) * length
            out.append((a, b, float(radius)))
    return out


def _cell(ax: Any, snap: Snapshot, camera_pos_m: tuple[float, float, float]) -> None:
    """3D view of the cell: robot chain, human capsules and points, ellipse, circle, nearest."""
    info, frame = snap.info, snap.frame
    assert frame is not None
    ws = info.workspace
    circle = circle_xy(ws.center_xy_m, ws.radius_m, 0.0)
    ax.plot(*circle.T, color=WORKSPACE, lw=2.0, label="workspace circle")
    robot = frame.body_pos_m[info.scene_index.robot_bodies]
    ax.plot(*robot.T, color="0.25", lw=5.0, solid_capstyle="round", label="robot (body chain)")
    ax.scatter(*robot.T, color="0.1", s=12, depthshade=False)
    for i, (a, b, r) in enumerate(_human_segments(snap)):
        seg = np.vstack([a, b])
        ax.plot(
            *seg.T,
            color="0.6",
            lw=max(3.0, 60 * r),
            alpha=0.6,
            solid_capstyle="round",
            label="human capsules" if i == 0 else None,
        )
    if frame.human_points_m is not None and len(frame.human_points_m):
        pts = frame.human_points_m
        pts = pts[:: max(1, len(pts) // MAX_CLOUD_POINTS)]
        ax.scatter(
            *pts.T, color=ELLIPSE, s=1.5, alpha=0.6, depthshade=False, label="human point cloud"
        )
    if frame.ellipse_xy_m is not None:
        e = np.vstack([frame.ellipse_xy_m, frame.ellipse_xy_m[:1]])
        ax.plot(e[:, 0], e[:, 1], 0.0, color=ELLIPSE, lw=2.0, label="circumscribed ellipse")
    if frame.nearest_xy_m is not None:
        n = frame.nearest_xy_m
        ax.scatter(
            [n[0]], [n[1]], [0.0], color=NEAREST, s=80, depthshade=False, label="nearest point"
        )
    if snap.ee:
        des = np.concatenate([e[1] for e in snap.ee])
        act = np.concatenate([e[2] for e in snap.ee])
        ax.plot(*des[-3000:].T, color=EE_DESIRED, lw=1.0, label="end effector: desired")
        ax.plot(*act[-3000:].T, color=EE_ACTUAL, lw=1.0, ls="--", label="end effector: actual")
    ax.scatter(*camera_pos_m, color="k", marker="s", s=25, depthshade=False, label="depth camera")
    ax.set_xlim(-0.9, 1.9)
    ax.set_ylim(-1.0, 1.2)
    ax.set_zlim(0.0, 2.4)
    ax.set_box_aspect((2.8, 2.2, 2.4), zoom=1.2)
    ax.view_init(elev=42, azim=-115)
    ax.set_xlabel("x [m]", fontsize=7)
    ax.set_ylabel("y [m]", fontsize=7)
    ax.set_zlabel("z [m]", fontsize=7)
    ax.tick_params(labelsize=6)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(-0.02, 0.98))
    ax.set_title(
        f"cell at t = {frame.t_s:.2f} s (Fig. 4: points, ellipse, circle, nearest point)",
        fontsize=9,
        loc="left",
    )


def _depth(ax: Axes, frame: FrameRecord) -> None:
    if frame.depth_frame is None:
        ax.text(0.5, 0.5, "no depth image\n(ground-truth sensing)", ha="center", va="center")
        ax.set_axis_off()
    else:
        im = ax.imshow(frame.depth_frame.depth_m, cmap="viridis")
        plt.colorbar(im, ax=ax, fraction=0.04, label="depth [m]")
        ax.set_xticks([])
        ax.set_yticks([])
    ax.set_title("depth image", fontsize=9, loc="left")


def _events(ax: Axes, events: list[Event]) -> None:
    ax.set_axis_off()
    ax.set_title("events", fontsize=9, loc="left")
    lines = [f"{e.t_s:7.3f} s  {e.kind}: {e.detail}" for e in events[:14]] or ["(none)"]
    ax.text(
        0.0, 1.0, "\n".join(lines), va="top", family="monospace", fontsize=7, transform=ax.transAxes
    )


def _cursor(axes: list[Axes], t_s: float, t_end: float) -> None:
    for ax in axes:
        ax.axvline(t_s, **CURSOR)
        ax.set_xlim(0.0, t_end)


def draw(rrd: Path, snap: Snapshot, summary: dict[str, Any], camera_pos_m: Any, out: Path) -> None:
    fig = plt.figure(figsize=(17, 9.5), dpi=80, layout="constrained")
    left, mid, right = fig.subfigures(1, 3, width_ratios=[1.5, 1.0, 1.0], wspace=0.02)
    _left(left, rrd, snap, camera_pos_m)
    t_end = float(summary["sim_time_s"])
    assert snap.frame is not None
    t_cur = snap.frame.t_s

    mid.suptitle('tab "Fig. 5"', fontsize=11, x=0.02, ha="left")
    m1, m2 = mid.subplots(2, 1, sharex=True)
    _plot(
        m1,
        rrd,
        [
            (paths.T_COL, "t_col [s]", {"color": "tab:blue"}),
            (paths.T_STOP, "t'_stop available [s]", {"color": "tab:orange"}),
            (paths.T_STOP_REQUIRED, "t_stop required [s]", {"color": "tab:red"}),
        ],
        "t_col, t'_stop and t_stop [s]",
    )
    _joint(m2, rrd, 3)
    m2.set_xlabel("sim_time [s]", fontsize=8)
    _cursor([m1, m2], t_cur, t_end)

    right.suptitle('tab "Fig. 6"', fontsize=11, x=0.02, ha="left")
    r = right.subplots(5, 1, sharex=True)
    _plot(
        r[0],
        rrd,
        [
            (paths.D_SENSED, "d_s [m]", {"color": "tab:blue"}),
            (paths.D_TRUE, "d_true (footprint) [m]", {"color": "0.5"}),
        ],
        "separation d_s [m]",
    )
    _plot(r[1], rrd, [(paths.V_DES, "‖v_des‖ [m/s]", {"color": "tab:green"})], "‖v_des‖ [m/s]")
    _plot(
        r[2],
        rrd,
        [(paths.TRACKING_ERROR, "tracking error [m]", {"color": "tab:purple"})],
        "tracking error [m]",
    )
    _joint(r[3], rrd, 1)
    _joint(r[4], rrd, 3)
    r[4].set_xlabel("sim_time [s]", fontsize=8)
    _cursor(list(r), t_cur, t_end)

    fig.suptitle(
        f"matplotlib rendering of the rerun viewer's default layout for {rrd.name} "
        f"({summary['scenario']}, {summary['sensing_source']} sensing): not a viewer screenshot",
        fontsize=10,
        color="0.35",
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=80)
    plt.close(fig)


def _left(sub: SubFigure, rrd: Path, snap: Snapshot, camera_pos_m: Any) -> None:
    sub.suptitle("3D cell, depth image, events", fontsize=11, x=0.02, ha="left")
    top, bottom = sub.subfigures(2, 1, height_ratios=[2.4, 1.0])
    _cell(top.add_subplot(projection="3d"), snap, camera_pos_m)
    d, e = bottom.subplots(1, 2, width_ratios=[1.0, 1.2])
    assert snap.frame is not None
    _depth(d, snap.frame)
    _events(e, snap.events)


CHROMIUM = ("chromium", "chromium-browser", "google-chrome")
# rerun's web viewer in headless Chromium with its software rasterizer (no GPU, no display):
# the recipe of shared/notes/measurements.md; a fixed time budget, tried again while the page
# still shows the loading screen instead of the plots.


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _listening(port: int) -> bool:
    import socket

    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


def viewer_pixels(png: Path) -> dict[str, int]:
    """How many pixels of the screenshot's right half hold the q̇ line's blue and the envelope's
    red (recording/series.py's colours, within 12 per channel): what a user must see."""
    import matplotlib.image as mpimg
    import numpy as np

    img = (mpimg.imread(png)[..., :3] * 255).astype(int)
    right = img[:, img.shape[1] // 2 :]
    out = {}
    for name, rgb in (("blue", (31, 119, 180)), ("red", (214, 39, 40))):
        out[name] = int(np.all(np.abs(right - rgb) <= 12, axis=-1).sum())
    return out


def viewer_screenshot(rrd: Path, out: Path, tries: int = 4) -> Path:
    """A screenshot of the real rerun web viewer showing ``rrd`` (its default blueprint)."""
    import shutil
    import subprocess
    import time

    browser = next((b for b in CHROMIUM if shutil.which(b)), None)
    if browser is None:
        raise RuntimeError("no chromium on PATH: the viewer screenshot needs one")
    web, grpc = _free_port(), _free_port()
    server = subprocess.Popen(
        [sys.executable, "-m", "rerun", "--serve-web", "--bind", "127.0.0.1",
         "--web-viewer-port", str(web), "--port", str(grpc), str(rrd)],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
    )  # fmt: skip
    url = (f"http://127.0.0.1:{web}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc}%2Fproxy"
           "&renderer=webgl")  # fmt: skip
    try:
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and not (_listening(web) and _listening(grpc)):
            time.sleep(0.5)
        time.sleep(2.0)  # the server reads the file before it streams it
        for k in range(tries):
            budget = 40000 + 20000 * k
            subprocess.run(
                [browser, "--headless=new", "--no-sandbox", "--use-angle=swiftshader",
                 "--enable-unsafe-swiftshader", "--window-size=1600,1000",
                 f"--virtual-time-budget={budget}", f"--screenshot={out}", url],
                capture_output=True, timeout=300,
            )  # fmt: skip
            if out.exists() and min(viewer_pixels(out).values()) > 200:
                break
    finally:  # `python -m rerun` runs the viewer binary as a child: stop the whole group
        os.killpg(server.pid, signal.SIGTERM)
        server.wait(timeout=30)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="paper_fig6_work_nearby")
    p.add_argument("--duration", type=float, help="override duration_s [s]")
    p.add_argument("--at", type=float, default=7.5, help="time of the 3D snapshot [s]")
    p.add_argument("--sensing", choices=("camera", "ground_truth"), help="override the source")
    p.add_argument("--rrd", type=Path, help="where to write the recording (default: a temp dir)")
    p.add_argument("--out", type=Path, default=DOCS / "viewer_layout.png")
    shot = DOCS / "viewer_screenshot.png"
    about = "also a screenshot of the real web viewer (needs chromium) [PNG]"
    p.add_argument("--viewer", type=Path, nargs="?", const=shot, help=about)
    args = p.parse_args(argv)

    s = load_scenario(args.scenario)
    if args.duration:
        s = dataclasses.replace(s, duration_s=args.duration)
    if args.sensing:
        s = dataclasses.replace(s, sensing=dataclasses.replace(s.sensing, source=args.sensing))
    with tempfile.TemporaryDirectory() as tmp:
        rrd = args.rrd or Path(tmp) / "recording.rrd"
        snap = Snapshot(args.at)
        summary = run_scenario(s, observers=[RerunRecorder(rrd, depth_every=3), snap])
        draw(rrd, snap, summary, s.sensing.camera_pos_m, args.out)
        if args.viewer:
            viewer_screenshot(rrd, args.viewer)
            print(f"wrote {args.viewer} (rerun web viewer: {viewer_pixels(args.viewer)})")
    size_kb = args.out.stat().st_size / 1024
    print(f"wrote {args.out} ({size_kb:.0f} KB) from {summary['sim_time_s']} s of {s.name}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
