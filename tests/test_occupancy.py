"""Unseen space is occupied: the free-space rule against the simulator's ground truth.

The safety property: wherever a person really is (their capsules' footprint), the fused
possibly occupied set covers it. Checked on many poses in every library cell, with a negative
twin (frames taken without the person) that shows the check catches a missed person.
"""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np
import pytest
from scipy import ndimage

from safety_sim.cell import BODY_RADIUS_M, WallSpec, blocking_boxes, wall_box
from safety_sim.ground_truth import footprint_outline_xy, human_capsules
from safety_sim.human import HumanMotion, HumanScript, Phase
from safety_sim.runner import ClosedLoop
from safety_sim.scenario import load_scenario
from safety_sim.sensing.occupancy import (
    CHAMFER_FACTOR,
    CellMap,
    FloorGrid,
    chamfer_distance,
    fuse,
    iso13855_intrusion_m,
)
from safety_sim.sensing.rays import enclosing_capsule

CELLS = ["paper_fig5_approach", "cell_scanners", "cell_camera_scanners", "cell_two_cameras"]


def test_enclosing_capsule_contains_every_vertex():
    rng = np.random.default_rng(1)
    for _ in range(20):
        v = rng.normal(size=(200, 3)) * rng.uniform(0.02, 0.3, size=3)
        a, b, r = enclosing_capsule(v)
        ab = b - a
        t = np.clip(((v - a) @ ab) / max(ab @ ab, 1e-12), 0.0, 1.0)
        dist = np.linalg.norm(v - (a + t[:, None] * ab), axis=1)
        assert dist.max() <= r + 1e-9


def test_chamfer_distance_brackets_the_euclidean_one():
    rng = np.random.default_rng(2)
    occ = rng.random((60, 70)) < 0.01
    d = chamfer_distance(occ.ravel(), 60, 70, 0.05)
    exact = ndimage.distance_transform_edt(~occ) * 0.05
    assert np.all(d >= exact.ravel() - 1e-9)
    assert np.all(d <= CHAMFER_FACTOR * exact.ravel() + 1e-9)


def _grid_dijkstra(passable, seed, ny, nx, cell_m):
    """Oracle: the 8-neighbour shortest path length [m] from the seeded cells (their seed
    values, inf elsewhere) into ``passable`` cells (scipy's Dijkstra on the grid graph: a
    source node, an edge to each seeded cell, edges into passable cells from any neighbour)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    n = ny * nx
    seeded = np.isfinite(seed)
    iy, ix = np.divmod(np.arange(n), nx)
    rows, cols, w = [np.full(int(seeded.sum()), n)], [np.flatnonzero(seeded)], [seed[seeded]]
    for dy, dx in [(dy, dx) for dy in (-1, 0, 1) for dx in (-1, 0, 1) if dy or dx]:
        y, x = iy + dy, ix + dx
        ok = (y >= 0) & (y < ny) & (x >= 0) & (x < nx)
        j, i = np.flatnonzero(ok), (y * nx + x)[ok]
        ok = passable[i] & (passable[j] | seeded[j])  # j -> i
        rows, cols = rows + [j[ok]], cols + [i[ok]]
        w += [np.full(int(ok.sum()), math.hypot(dy, dx) * cell_m)]
    w[0] = w[0] + 1e-300  # a 0-weight entry would be no edge
    graph = coo_matrix((np.concatenate(w), (np.concatenate(rows), np.concatenate(cols))),
                       shape=(n + 1, n + 1)).tocsr()  # fmt: skip
    return dijkstra(graph, indices=n)[:n]


def test_geodesic_and_chamfer_distances_are_grid_shortest_paths():
    from safety_sim.sensing.occupancy import geodesic_distance

    rng = np.random.default_rng(4)
    ny, nx = 40, 50
    passable = rng.random(ny * nx) > 0.25
    seed = np.where(rng.random(ny * nx) < 0.01, rng.uniform(0, 0.1, ny * nx), np.inf)
    ref = _grid_dijkstra(passable, seed, ny, nx, 0.05)
    got = geodesic_distance(passable, seed, ny, nx, 0.05)
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12)
    capped = geodesic_distance(passable, seed, ny, nx, 0.05, 0.3)
    np.testing.assert_array_equal(capped[ref <= 0.3 - 1e-9], got[ref <= 0.3 - 1e-9])
    assert np.all(np.isinf(capped[ref > 0.3 + 1e-9]))
    occ = rng.random(ny * nx) < 0.01
    every = np.ones(ny * nx, dtype=bool)
    ref = _grid_dijkstra(every, np.where(occ, 0.0, np.inf), ny, nx, 0.05)
    np.testing.assert_allclose(chamfer_distance(occ, ny, nx, 0.05), ref, rtol=1e-12, atol=1e-12)


def test_walking_distance_goes_around_a_wall():
    grid = FloorGrid.around(np.zeros(2), 3.0)
    wall = WallSpec((1.0, -2.0), (1.0, 2.0))
    cells = CellMap.build(grid, np.zeros(2), 0.5, blocking_boxes((wall,), ()))
    behind = grid.index_of(np.array([[1.3, 0.0]]))[0]
    # straight: 0.8 m; around the wall's end: at least 2 * sqrt(1^2 + 2^2) - 0.5 - slack
    assert cells.ring_m[behind] == pytest.approx(0.8, abs=0.04)
    assert cells.reach_m[behind] > 3.0
    # a closed fence: nothing behind it can reach the robot
    box = [WallSpec((-1.0, -1.0), (1.0, -1.0)), WallSpec((1.0, -1.0), (1.0, 1.0)),
           WallSpec((1.0, 1.0), (-1.0, 1.0)), WallSpec((-1.0, 1.0), (-1.0, -1.0))]  # fmt: skip
    closed = CellMap.build(grid, np.zeros(2), 0.5, blocking_boxes(tuple(box), ()))
    inside, outside = grid.index_of(np.array([[0.7, 0.0], [2.0, 0.0]]))
    assert not closed.accessible[outside]
    assert not closed.accessible[inside]  # nobody comes in: the room is the robot's
    # ... unless a person starts in it
    seeded = CellMap.build(grid, np.zeros(2), 0.5, blocking_boxes(tuple(box), ()),
                           np.array([[0.7, 0.2]]))  # fmt: skip
    assert seeded.accessible[inside] and not seeded.accessible[outside]


def test_iso13855_intrusion_distance():
    assert iso13855_intrusion_m(0.2) == pytest.approx(1.12)
    assert iso13855_intrusion_m(1.0) == pytest.approx(0.85)


@pytest.fixture(scope="module", params=CELLS)
def loop(request):
    return ClosedLoop(load_scenario(request.param))


def test_cast_agrees_with_mj_multiray(loop):
    """The one ray caster against MuJoCo's own on the whole frame: exact on the static scene
    and the humans, never farther on the robot (its capsules enclose its meshes)."""
    model, data = loop.scene.model, loop.sim.data
    ix = loop.scene.index
    for sensor in loop.source.sensors:  # a first frame elsewhere: the next must not keep it
        loop.sim.reset(loop.q0_rad + 0.3, _poses(0.9, -0.9, 100.0, (0.5, -0.5, 0.6)))
        mujoco.mj_forward(model, data)
        sensor.cast(data)
    loop.sim.reset(loop.q0_rad, _poses(1.6, 0.2, 200.0, (0.9, 0.3, 1.0)))
    mujoco.mj_forward(model, data)
    for sensor in loop.source.sensors:
        t, g = sensor.cast(data)
        n = len(sensor.rays)
        dist, gid = np.empty(n), np.empty(n, dtype=np.int32)
        groups = np.array([1, 1, 1, 1, 0, 0], dtype=np.uint8)  # world, human, robot visual+coll.
        mujoco.mj_multiRay(model, data, sensor.origin_m, sensor.rays.ravel(), groups, 1, -1,
                           gid, dist, None, n, mujoco.mjMAXVAL)  # fmt: skip
        dist[(gid < 0) | (dist > sensor.max_range_m)] = np.inf
        assert np.all(t <= dist + 1e-9), sensor.spec.name
        robot = np.isin(gid, ix.robot_collision_geoms) | np.isin(gid, ix.robot_visual_geoms)
        robot |= np.isin(g, ix.robot_collision_geoms)
        same = ~robot & np.isfinite(dist)
        assert np.allclose(t[same], dist[same], rtol=0, atol=1e-7), sensor.spec.name


def _poses(x: float, y: float, heading_deg: float, target) -> dict:
    script = HumanScript(
        start_xy_m=(x, y),
        heading_deg=heading_deg,
        phases=(Phase(kind="reach", target_m=target, duration_s=1.0, arm="right"),),
    )
    return HumanMotion(script).body_poses(0.9, "human_")


def _coverage_misses(loop, poses: dict, without_person: bool) -> tuple[int, int]:
    """(outline points a person could be at, those not in the fused possibly occupied set)."""
    suite, model, data = loop.source, loop.scene.model, loop.sim.data
    loop.sim.reset(loop.q0_rad, poses)
    mujoco.mj_forward(model, data)
    caps = human_capsules(model, data, loop.scene.index.human_geoms[:11])
    pts = np.concatenate([footprint_outline_xy(caps), caps.a_m[:, :2], caps.b_m[:, :2]])
    if without_person:
        data.mocap_pos[:, 0] += 1000.0
        mujoco.mj_forward(model, data)
    rng = np.random.default_rng(0)
    pairs = zip(suite.free_space, suite.sensors, strict=True)
    views = [fs.view(s.capture(data, rng)) for fs, s in pairs]
    fused = fuse(views, float(data.time), 1.6, suite.cells)
    idx = suite.grid.index_of(pts)
    idx = idx[idx >= 0]
    relevant = suite.cells.accessible[idx] & (suite.cells.ring_m[idx] > 0.0)
    return int(relevant.sum()), int((relevant & ~fused[idx]).sum())


def _sample_poses(loop, n: int, seed: int) -> list[dict]:
    """Standing poses around the robot, reaching somewhere, clear of walls and the circle."""
    rng = np.random.default_rng(seed)
    boxes = blocking_boxes(loop.scenario.walls, ())
    r0 = loop.workspace.radius_m
    out = []
    while len(out) < n:
        ang = rng.uniform(0, 2 * math.pi)
        rad = rng.uniform(r0 + 0.35, 3.2)
        x, y = rad * math.cos(ang), rad * math.sin(ang)
        if any(b.signed_distance(np.array([[x, y]]))[0] < BODY_RADIUS_M + 0.1 for b in boxes):
            continue
        heading = math.degrees(ang) + 180.0 + rng.uniform(-90, 90)
        reach = (x - 0.6 * math.cos(ang), y - 0.6 * math.sin(ang), rng.uniform(0.5, 1.5))
        out.append(_poses(x, y, heading, reach))
    return out


def test_a_person_is_always_possibly_occupied(loop):
    """Ground truth: every point of every sampled person's footprint (where a person can be)
    lies in the fused possibly occupied set; negative twin: frames taken without the person
    miss most of them in the seen space, so the check can fail."""
    total = missed = total_twin = missed_twin = 0
    for poses in _sample_poses(loop, 25, seed=11):
        n, m = _coverage_misses(loop, poses, without_person=False)
        total, missed = total + n, missed + m
        n, m = _coverage_misses(loop, poses, without_person=True)
        total_twin, missed_twin = total_twin + n, missed_twin + m
    assert total > 200
    assert missed == 0
    assert missed_twin > 0.05 * total_twin


def test_behind_the_paper_cells_fences_is_far_by_walking():
    loop = ClosedLoop(load_scenario("paper_fig5_approach"))
    cells = loop.source.cells
    behind = loop.source.grid.index_of(np.array([[-1.5, 0.0], [-0.5, 1.5]]))
    assert np.all(cells.ring_m[behind] < 1.0)  # near as the crow flies ...
    assert np.all(cells.reach_m[behind] > 3.0)  # ... but a walk around the fences away
    front = loop.source.grid.index_of(np.array([[2.0, 0.0]]))
    assert cells.reach_m[front] == pytest.approx(cells.ring_m[front], abs=1e-9)
    assert wall_box(loop.scenario.walls[0]).top_m == 2.0


def test_a_frame_recomputes_only_the_columns_its_moving_geoms_touch(loop):
    """The incremental tiers (static result + the columns the capsules' pixels touch) equal a
    recomputation of every column."""
    from safety_sim.sensing import occupancy
    from safety_sim.sensing.sensors import DepthCamera

    data = loop.sim.data
    for t_s in (0.5, 2.0):
        poses = _poses(1.2 + t_s, -0.4, 160.0, (0.9, -0.2, 1.0))
        loop.sim.reset(loop.q0_rad + 0.2 * t_s, poses)
        mujoco.mj_forward(loop.scene.model, data)
        for fs, sensor in zip(loop.source.free_space, loop.source.sensors, strict=True):
            if not isinstance(sensor, DepthCamera):
                continue
            frame = sensor.capture(data, np.random.default_rng(0))
            full, low = fs.tiers(frame)
            full_all, low_all = np.zeros_like(full), np.zeros_like(low)
            occupancy._camera_free(
                np.ascontiguousarray(frame.dist.ravel()), fs._all, fs.cells, fs.pix, fs.depth,
                fs.tol, fs.static, fs.n_low, full_all, low_all,
            )  # fmt: skip
            np.testing.assert_array_equal(full, full_all)
            np.testing.assert_array_equal(low, low_all)


def test_a_fused_reading_is_usable_only_when_every_frame_in_it_is():
    """A slow sensor's frame (latency 0.1 s) delays the fused reading: no frame is used before
    its own latency is over."""
    from safety_sim.sensing.specs import ScannerSpec

    base = load_scenario("paper_fig5_approach")
    slow = tuple(
        dataclasses.replace(s, latency_s=0.1) if isinstance(s, ScannerSpec) else s
        for s in base.sensing.sensors
    )
    sc = dataclasses.replace(base, sensing=dataclasses.replace(base.sensing, sensors=slow))
    loop = ClosedLoop(sc)
    loop.sim.reset(loop.q0_rad, loop.human_poses(0.0))
    mujoco.mj_forward(loop.scene.model, loop.sim.data)
    reading = loop.source.capture(loop.sim.data, np.random.default_rng(0))
    assert not reading.dropped
    assert reading.latency_s == pytest.approx(0.1)


def test_the_summarys_true_distance_is_the_exact_footprints(loop):
    """Against a dense outline of every capsule's footprint (discs sampled at 1° on their
    boundary, the segments between)."""
    from safety_sim.ground_truth import human_capsules

    model, data = loop.scene.model, loop.sim.data
    loop.sim.reset(loop.q0_rad, _poses(1.5, 0.6, 200.0, (0.8, 0.3, 0.9)))
    mujoco.mj_forward(model, data)
    caps = human_capsules(model, data, loop.scene.index.human_geoms)
    ang = np.radians(np.arange(360))
    ring = np.column_stack([np.cos(ang), np.sin(ang)])
    pts = []
    for a, b, r in zip(caps.a_m[:, :2], caps.b_m[:, :2], caps.radius_m, strict=True):
        for s in np.linspace(0.0, 1.0, 50):
            pts.append(a + s * (b - a) + r * ring)
    pts = np.concatenate(pts)
    ws = loop.workspace
    brute = np.min(np.linalg.norm(pts - ws.center_xy_m, axis=1)) - ws.radius_m
    assert loop.source._true_distance(data) == pytest.approx(max(brute, 0.0), abs=2e-4)


def test_the_bounded_geodesic_gives_the_full_ones_band():
    """fuse runs the reach's geodesic only around the band cells the straight chamfer would
    make possibly occupied; on the band it equals a geodesic over the whole grid."""
    import math

    from safety_sim.sensing.occupancy import geodesic_distance

    loop = ClosedLoop(load_scenario("paper_fig6_work_nearby"))
    suite, data, cells = loop.source, loop.sim.data, loop.source.cells
    g = suite.grid
    for t_s in (1.0, 4.0, 12.0):
        loop.sim.reset(loop.q0_rad, loop.human_poses(t_s))
        mujoco.mj_forward(loop.scene.model, data)
        pairs = zip(suite.free_space, suite.sensors, strict=True)
        views = [fs.view(s.capture(data, np.random.default_rng(0))) for fs, s in pairs]
        fused = fuse(views, float(data.time), 1.6, cells)
        # the reference: the same rule with the geodesic over the whole grid
        standing = cells.standable.copy()
        not_full = np.ones(g.nx * g.ny, dtype=bool)
        reach = np.full(g.nx * g.ny, max(v.reach_m for v in views))
        outside = (cells.ring_m > 0.0) & cells.open_floor
        for v in views:
            not_low = occupancy_grow(~v.low & outside, g)
            standing &= not_low
            not_full &= occupancy_grow(~v.full & outside, g)
            reach = np.where(not_low, reach, np.minimum(reach, v.reach_m))
        near = geodesic_distance(cells.passable, np.where(standing, 0.0, np.inf), g.ny, g.nx,
                                 g.cell_m)  # fmt: skip
        ref = not_full & (near <= CHAMFER_FACTOR * reach + math.sqrt(2.0) * g.cell_m + 1e-9)
        np.testing.assert_array_equal(fused[cells.band], ref[cells.band])


def occupancy_grow(mask, grid):
    from safety_sim.sensing.occupancy import grow_by_one

    return grow_by_one(mask, grid.ny, grid.nx)


def test_lone_not_free_cells_read_free_and_others_stay():
    from safety_sim.sensing.occupancy import _without_lone_cells

    rng = np.random.default_rng(3)
    low = rng.random((40, 50)) > 0.1
    used = rng.random((40, 50)) > 0.05
    got = _without_lone_cells(low.ravel(), used.ravel(), 40, 50).reshape(40, 50)
    not_low = ~low & used
    nb = np.zeros_like(not_low)
    nb[1:, :] |= not_low[:-1, :]
    nb[:-1, :] |= not_low[1:, :]
    nb[:, 1:] |= not_low[:, :-1]
    nb[:, :-1] |= not_low[:, 1:]
    np.testing.assert_array_equal(got, ~(not_low & nb))
    assert (~got).sum() > 0 and (not_low & ~nb).sum() > 0  # both cases occur
