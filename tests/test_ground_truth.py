import copy
from types import SimpleNamespace

import mujoco
import numpy as np
import pytest

from safety_sim.ground_truth import (
    C_MIN,
    CLOSING_M_PER_CALL,
    FAR_M,
    Capsules,
    ContactMonitor,
    HumanGroundTruth,
    capped_distance_kernel,
    footprint_distance,
    footprint_outline_xy,
    note_lower_bound,
)
from safety_sim.setup_ik import HOME_Q_RAD
from safety_sim.workspace import WorkspaceCircle
from tests.oracles.ground_truth_oracle import (
    HumanStepOracle,
    distance_reference,
    footprint_distance_reference,
)

DIST_TOL_M = 1e-9  # mj_geomDistance's floats, visited in another order


def _dense_footprint(caps, n=400):
    pts = []
    for a, b, r in zip(caps.a_m[:, :2], caps.b_m[:, :2], caps.radius_m, strict=True):
        for s in np.linspace(0, 1, 50):
            c = a + s * (b - a)
            ang = np.linspace(0, 2 * np.pi, n)
            pts.append(c + r * np.stack([np.cos(ang), np.sin(ang)], 1))
    return np.concatenate(pts)


def test_footprint_distance_against_sampling():
    rng = np.random.default_rng(0)
    circle = WorkspaceCircle(np.array([0.1, -0.2]), 0.7, 0.6, 0.1)
    for _ in range(10):
        a = rng.uniform(-2, 2, size=(3, 3))
        b = a + rng.normal(size=(3, 3)) * 0.4
        caps = Capsules(a, b, rng.uniform(0.03, 0.2, size=3))
        exact = footprint_distance(caps, circle)
        assert exact == pytest.approx(footprint_distance_reference(caps, circle), abs=1e-12)
        pts = _dense_footprint(caps)
        sampled = np.min(np.linalg.norm(pts - circle.center_xy_m, axis=1)) - circle.radius_m
        assert abs(exact - sampled) < 2e-3 or (exact < 0 and sampled < 0.002)


def test_outline_hull_contains_footprint():
    from scipy.spatial import Delaunay

    caps = Capsules(np.array([[0, 0, 0.0]]), np.array([[1, 0.5, 1.0]]), np.array([0.1]))
    hull = Delaunay(footprint_outline_xy(caps))
    assert np.all(hull.find_simplex(_dense_footprint(caps)) >= 0)


def test_contact_monitor_matches_every_pair(scene):
    """The monitor's distance (culled, nearest pairs first, early stop) equals the oracle's
    every pair in index order, with and without the visual margins, capped or not."""
    m, ix = scene.model, scene.index
    d = mujoco.MjData(m)
    mon = ContactMonitor(m, ix.human_geoms, ix.robot_collision_geoms)
    plain = ContactMonitor(m, ix.human_geoms, ix.robot_collision_geoms, visual=False)
    assert len(mon.robot_geoms) == len(ix.robot_collision_geoms)  # every visual mesh covered
    assert 0.006 < mon.margin_m.max() < 0.007 and np.all(mon.margin_m > 0.0)
    assert np.all(plain.margin_m == 0.0)
    for x in (3.0, 1.0, 0.6, 0.35, 0.1):
        d.mocap_pos[:, 0] = x
        mujoco.mj_kinematics(m, d)
        every = distance_reference(mon, d)
        assert mon.distance(d, FAR_M) == pytest.approx(every, abs=DIST_TOL_M)
        assert mon.distance(d, 0.3) == pytest.approx(min(every, 0.3), abs=DIST_TOL_M)
        raw = distance_reference(plain, d)
        assert plain.distance(d, FAR_M) == pytest.approx(raw, abs=DIST_TOL_M)
        # the margins lower the distance by at most the largest margin, never raise it
        assert raw - mon.margin_m.max() - 1e-9 <= every <= raw + 1e-12
    assert every <= 0.0  # the last pose is inside the robot: a contact


def test_geoms_no_margin_covers_are_judged_as_they_are(scene):
    """Given only link0's smallest visual mesh as its robot geometry, the other geoms of link0
    lie farther than MAX_MARGIN_M from it: they join the robot geoms with no margin, and the
    distance is still every pair's minimum."""
    m, ix = scene.model, scene.index
    link0 = [
        g
        for g in ix.robot_visual_geoms
        if m.geom_bodyid[g] == m.geom_bodyid[ix.robot_collision_geoms[0]]
    ]
    small = min(link0, key=lambda g: m.geom_rbound[g])
    mon = ContactMonitor(m, ix.human_geoms, np.array([small]))
    assert len(mon.robot_geoms) > 1 and len(mon.margin_m) == len(mon.robot_geoms)
    assert set(mon.robot_geoms) <= set(link0) | {ix.robot_collision_geoms[0]}
    assert np.all(mon.margin_m[1:] == 0.0)
    d = mujoco.MjData(m)
    d.mocap_pos[:, 0] = 0.45
    mujoco.mj_kinematics(m, d)
    assert mon.distance(d, FAR_M) == pytest.approx(distance_reference(mon, d), abs=DIST_TOL_M)


# -- the visual meshes --------------------------------------------------------------------


def _point_triangles(p, tris):
    """Distance from points p (n, 3) to each triangle tris (t, 3, 3): (n, t), brute force (the
    plane's foot if inside, else the nearest of the three edges)."""
    a, b, c = tris[None, :, 0], tris[None, :, 1], tris[None, :, 2]
    p = p[:, None, :]
    u, v, w = b - a, c - a, p - a
    n = np.cross(u, v)
    nn = np.maximum((n * n).sum(-1), 1e-300)
    s = (np.cross(w, v) * n).sum(-1) / nn
    t = (np.cross(u, w) * n).sum(-1) / nn
    plane = np.abs((w * n).sum(-1)) / np.sqrt(nn)
    inside = (s >= 0) & (t >= 0) & (s + t <= 1)

    def edge(x, y):
        e = y - x
        k = np.clip(((p - x) * e).sum(-1) / np.maximum((e * e).sum(-1), 1e-300), 0, 1)
        return np.linalg.norm(p - x - k[..., None] * e, axis=-1)

    return np.where(inside, plane, np.minimum(np.minimum(edge(a, b), edge(b, c)), edge(c, a)))


def _outside(points, hull):
    """How far each point is outside the hull's most violated facet plane [m] (≤ 0 inside): a
    lower bound of its distance to the hull."""
    return (points @ np.ascontiguousarray(hull.equations[:, :3].T) + hull.equations[:, 3]).max(1)


def _world_mesh(m, d, g):
    mid = m.geom_dataid[g]
    v0, f0 = m.mesh_vertadr[mid], m.mesh_faceadr[mid]
    verts = m.mesh_vert[v0 : v0 + m.mesh_vertnum[mid]].astype(float)
    faces = m.mesh_face[f0 : f0 + m.mesh_facenum[mid]]
    return d.geom_xpos[g] + verts @ d.geom_xmat[g].reshape(3, 3).T, faces


def test_visual_margins_contain_the_visual_triangles(scene):
    """Brute force: each triangle of each visual mesh (the worst ones and a sample) lies within
    its margin of some collision hull of its body."""
    from scipy.spatial import ConvexHull

    m, ix = scene.model, scene.index
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    mon = ContactMonitor(m, ix.human_geoms, ix.robot_collision_geoms)
    rng = np.random.default_rng(3)
    worst = 0.0
    for g in ix.robot_visual_geoms:
        pieces = [j for j, r in enumerate(mon.robot_geoms) if m.geom_bodyid[r] == m.geom_bodyid[g]]
        hulls = [ConvexHull(_world_mesh(m, d, mon.robot_geoms[j])[0]) for j in pieces]
        verts, faces = _world_mesh(m, d, g)
        out = np.array([_outside(verts, h) for h in hulls])
        far = np.argsort(-out.min(axis=0)[faces].max(axis=1))[:40]
        pick = np.unique(np.r_[far, rng.choice(len(faces), min(60, len(faces)), replace=False)])
        ok, least = np.zeros(len(pick), dtype=bool), np.full(len(pick), np.inf)
        for j, h in zip(pieces, hulls, strict=True):
            tri_v = verts[faces[pick]].reshape(-1, 3)
            dist = _point_triangles(tri_v, h.points[h.simplices]).min(axis=1)
            dist[_outside(tri_v, h) <= 0] = 0.0
            need = dist.reshape(-1, 3).max(axis=1)  # the triangle's farthest vertex
            ok |= need <= mon.margin_m[j]
            least = np.minimum(least, need)
        assert ok.all(), m.geom(g).name
        worst = max(worst, float(least.max()))
    assert worst > 0.005  # the sample reached link5's corners, where the 6.5 mm come from


def _probe(m, d, arm, r, half, tip, axis):
    """Shrink the right lower arm to a capsule of radius r, half-length half, its end at ``tip``
    along ``axis`` (pointing away from it); the rest of the human far away."""
    m.geom_size[arm, :2], m.geom_rbound[arm], m.geom_pos[arm] = (r, half), r + half, 0.0
    d.mocap_pos[:] = [6.0, 6.0, 0.0]
    quat = np.zeros(4)
    mujoco.mju_quatZ2Vec(quat, axis)
    d.mocap_quat[m.body_mocapid[m.geom_bodyid[arm]]] = quat
    d.mocap_pos[m.body_mocapid[m.geom_bodyid[arm]]] = tip + axis * (r + half)
    mujoco.mj_kinematics(m, d)


def test_contact_is_judged_on_the_visual_mesh_where_it_sticks_out(scene):
    """A small capsule (the right lower arm shrunk to r = 5 mm, 2 cm long) 1 cm off the visual
    vertex farthest out of every collision hull, pointing away from the nearest (its body's):
    the brute-force distance to the visual triangles is over 4 mm below the collision meshes'
    (what was reported before), and the monitor's distance is not above it."""
    from scipy.spatial import ConvexHull

    m, ix = copy.copy(scene.model), scene.index
    d = mujoco.MjData(m)
    d.qpos[:7] = HOME_Q_RAD
    mujoco.mj_kinematics(m, d)
    hulls_g = ix.robot_collision_geoms
    hulls = [ConvexHull(_world_mesh(m, d, g)[0]) for g in hulls_g]
    meshes = [(_world_mesh(m, d, g)[0], m.geom_bodyid[g]) for g in ix.robot_visual_geoms]
    verts = np.concatenate([v for v, _ in meshes])
    body = np.concatenate([np.full(len(v), b) for v, b in meshes])
    own = [m.geom_bodyid[g] for g in hulls_g]
    out = np.full(len(verts), np.inf)  # outside its own body's hulls (a lower bound)
    for h, b in zip(hulls, own, strict=True):
        out[body == b] = np.minimum(out[body == b], _outside(verts[body == b], h))
    arm = next(g for g in ix.human_geoms if m.geom(g).name.endswith("lower_arm_r"))
    r, half = 0.005, 0.01
    best = (0.0, None, None)
    for k in np.argsort(-out)[:400:4]:  # by the lower bound, then by the probe
        _probe(m, d, arm, 1e-6, 1e-6, verts[k], np.array([0.0, 0.0, 1.0]))
        fromto = np.zeros(6)
        gaps = []
        for g in ix.robot_collision_geoms:
            gap = mujoco.mj_geomDistance(m, d, arm, int(g), 10.0, fromto)
            gaps.append((gap, fromto[3:].copy(), m.geom_bodyid[g]))
        gap, nearest, owner = min(gaps, key=lambda x: x[0])
        if owner != body[k]:  # pointing away from another body: into its own
            continue
        normal = (verts[k] - nearest) / np.linalg.norm(verts[k] - nearest)
        _probe(m, d, arm, r, half, verts[k] + 0.01 * normal, normal)
        clear = min(mujoco.mj_geomDistance(m, d, arm, int(g), 1.0, None) for g in hulls_g)
        if clear > best[0]:
            best = (clear, verts[k], normal)
    _, vertex, normal = best
    _probe(m, d, arm, r, half, vertex + 0.01 * normal, normal)
    axis_pts = d.geom_xpos[arm] + np.linspace(-half, half, 201)[:, None] * normal
    near = []
    for g in ix.robot_visual_geoms:  # the triangles with a vertex within 3 cm of the capsule
        gv, gf = _world_mesh(m, d, g)
        w = gv - d.geom_xpos[arm]
        along = np.clip(w @ normal, -half, half)
        close = np.linalg.norm(w - along[:, None] * normal, axis=1) < r + 0.03
        near.append(gv[gf[close[gf].any(axis=1)]])
    visual_brute = float(_point_triangles(axis_pts, np.concatenate(near)).min()) - r
    collision = min(
        mujoco.mj_geomDistance(m, d, arm, int(g), 10.0, None) for g in ix.robot_collision_geoms
    )
    judged = ContactMonitor(m, ix.human_geoms, ix.robot_collision_geoms).distance(d, 10.0)
    assert 0.0 < visual_brute <= 0.0101
    assert collision - visual_brute > 0.004  # the collision meshes alone read high here
    assert visual_brute - 0.0066 <= judged <= visual_brute + 1e-6


# -- the human's speed ----------------------------------------------------------------------


def _surface_points(radius, half, n=60):
    """Points on a capsule's surface in its frame (axis z): rings over the cylinder and caps."""
    ang = np.linspace(0, 2 * np.pi, n, endpoint=False)
    pts = [np.c_[radius * np.cos(ang), radius * np.sin(ang), np.full(n, z)] for z in
           np.linspace(-half, half, 9)]  # fmt: skip
    for sgn in (-1.0, 1.0):
        for el in np.linspace(0, np.pi / 2, 12):
            ring = radius * np.c_[np.cos(el) * np.cos(ang), np.cos(el) * np.sin(ang),
                                  np.full(n, sgn * np.sin(el))]  # fmt: skip
            pts.append(ring + [0.0, 0.0, sgn * half])
    return np.concatenate(pts)


def _rot(axis, angle):
    q = np.zeros(4)
    mujoco.mju_axisAngle2Quat(q, np.asarray(axis, float) / np.linalg.norm(axis), angle)
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, q)
    return mat.reshape(3, 3)


def _speeds(motions, radius=0.05, half=0.15, dt=1e-3):
    """(HumanGroundTruth's speed, brute-force fastest surface point, fastest end point) [m/s]
    for one capsule moving from pose 0 to pose 1 in ``dt``; the kernel and the oracle agree."""
    model = SimpleNamespace(geom_size=np.array([[radius, half, 0.0]]))
    circle = WorkspaceCircle(np.zeros(2), 0.5, 0.0, 0.0)
    truth = HumanGroundTruth(model, np.array([0]), circle, dt_s=dt)
    oracle = HumanStepOracle(model, np.array([0]), circle, dt_s=dt)
    pts = _surface_points(radius, half)
    tips = np.array([[0.0, 0.0, -half], [0.0, 0.0, half]])
    out = []
    for (x0, r0), (x1, r1) in motions:
        for x, r in ((x0, r0), (x1, r1)):
            data = SimpleNamespace(geom_xpos=np.array([x], float), geom_xmat=r.reshape(1, 9))
            fast, ref = truth.step(data), oracle.step(data)
            assert fast == pytest.approx(ref, rel=1e-9, abs=1e-9)
        brute = np.linalg.norm((x1 + pts @ r1.T) - (x0 + pts @ r0.T), axis=1).max() / dt
        ends = np.linalg.norm((x1 + tips @ r1.T) - (x0 + tips @ r0.T), axis=1).max() / dt
        out.append((fast[1], brute, ends))
        truth.have_prev[0] = 0.0  # the next motion starts afresh
        oracle.prev = None
    return out


def test_human_speed_bounds_the_fastest_surface_point():
    """Spinning about its axis (end points still) and swinging about an end point: the speed
    is the fastest surface point's (brute force over the surface), which the end points'
    displacement (the former figure) misses; random rigid motions: never below it."""
    eye, o = np.eye(3), np.zeros(3)
    spin = ((o, eye), (o, _rot([0, 0, 1], 2e-3)))  # 2 rad/s about its own axis
    swing_r = _rot([1, 0, 0], 4e-3)  # about the end point (0, 0, 0.15), 4 rad/s
    tip = np.array([0.0, 0.0, 0.15])
    swing = ((o, eye), (tip - swing_r @ tip, swing_r))
    (s_spin, b_spin, e_spin), (s_swing, b_swing, e_swing) = _speeds([spin, swing])
    assert e_spin < 1e-12 and b_spin == pytest.approx(0.1, rel=1e-3)  # r·ω = 0.05 · 2
    assert s_spin == pytest.approx(b_spin, rel=1e-3)
    assert b_swing == pytest.approx(4 * (0.30 + 0.05), rel=1e-3) and e_swing < b_swing - 0.15
    assert s_swing >= b_swing - 1e-9 and s_swing == pytest.approx(b_swing, rel=1e-3)
    rng = np.random.default_rng(5)
    motions = []
    for _ in range(40):
        r0 = _rot(rng.normal(size=3), rng.uniform(0, np.pi))
        step = _rot(rng.normal(size=3), rng.uniform(0, 5e-3))
        x0 = rng.normal(size=3)
        motions.append(((x0, r0), (x0 + rng.normal(size=3) * 1e-3, step @ r0)))
    for speed, brute, _ in _speeds(motions):
        assert brute - 1e-9 <= speed <= 1.5 * brute


def test_human_speed_of_the_scene_human_swinging_an_arm(scene):
    """The scene's human, its right arm swung forward by 3 mrad between two steps."""
    m, ix = scene.model, scene.index
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    truth = HumanGroundTruth(m, ix.human_geoms, WorkspaceCircle(np.zeros(2), 0.5, 0.0, 0.0), 1e-3)
    truth.step(d)
    before = {
        g: (d.geom_xpos[g].copy(), d.geom_xmat[g].reshape(3, 3).copy()) for g in ix.human_geoms
    }
    shoulder = d.xpos[m.body("human_upper_arm_r").id].copy()
    turn = _rot([0, 1, 0], -3e-3)
    for name in ("human_upper_arm_r", "human_lower_arm_r"):
        b = m.body(name).id
        k = m.body_mocapid[b]
        d.mocap_pos[k] = shoulder + turn @ (d.mocap_pos[k] - shoulder)
        q = np.zeros(4)
        mujoco.mju_mat2Quat(q, (turn @ d.xmat[b].reshape(3, 3)).ravel())
        d.mocap_quat[k] = q
    mujoco.mj_kinematics(m, d)
    speed = truth.step(d)[1]
    brute = ends = 0.0
    for g in ix.human_geoms:
        (x0, r0), x1, r1 = before[g], d.geom_xpos[g], d.geom_xmat[g].reshape(3, 3)
        pts = _surface_points(*m.geom_size[g, :2])
        brute = max(brute, np.linalg.norm(x1 + pts @ r1.T - x0 - pts @ r0.T, axis=1).max() / 1e-3)
        tips = np.array([[0, 0, -m.geom_size[g, 1]], [0, 0, m.geom_size[g, 1]]])
        ends = max(ends, np.linalg.norm(x1 + tips @ r1.T - x0 - tips @ r0.T, axis=1).max() / 1e-3)
    assert brute == pytest.approx(3.0 * (0.30 + 0.38 + 0.045), rel=1e-3)  # the hand's tip
    assert ends < brute - 0.1  # the former figure
    assert brute - 1e-9 <= speed <= brute * 1.001


# -- the minimum separation -----------------------------------------------------------------


def _runner_pattern(m, d, mon, poses, every=20, near=0.05):
    """The step's ground-truth calls (``step._part_a``): the capped distance every step; every
    ``every`` steps, when that is not near, the exact distance below the minimum so far and
    the lower-bound note. Returns (its minimum, the contact state's exact minimum, the oracle's
    distance at every step, at the samples)."""
    contact, state = mon.arrays(), np.array([0.0, 0.0, FAR_M])
    min_sep, brute, sampled = np.inf, [], []
    for i, (x, q) in enumerate(poses):
        d.mocap_pos[:, 0], d.qpos[:7] = x, q
        mujoco.mj_kinematics(m, d)
        d3 = capped_distance_kernel(
            m._address, d._address, d.geom_xpos, d.geom_xmat, contact, state, near
        )
        if i % every == 0 and d3 >= near:
            d_far = mon.distance(d, min(min_sep, FAR_M, state[C_MIN]))
            min_sep = min(min_sep, d_far)
            note_lower_bound(state, d_far, near)
        if d3 < near:
            min_sep = min(min_sep, d3)
        brute.append(distance_reference(mon, d))
        assert d3 == pytest.approx(min(brute[-1], near), abs=DIST_TOL_M)
        if i % every == 0:
            sampled.append(brute[-1])
    return min(min_sep, state[C_MIN]), state[C_MIN], np.array(brute), np.array(sampled)


def test_min_separation_is_exact_between_samples(scene):
    """The human steps 7 cm nearer and back between two samples 20 steps apart (7 mm a step,
    within CLOSING_M_PER_CALL), then walks away and back (the monitor skips those steps): the
    minimum over the samples reads 7 cm high, the runner's reading is the minimum of every
    step (brute force)."""
    m, ix = scene.model, scene.index
    d = mujoco.MjData(m)
    mon = ContactMonitor(m, ix.human_geoms, ix.robot_collision_geoms)
    dip = 0.9 - 0.007 * np.r_[np.arange(11), np.arange(9, -1, -1)]  # steps 0..19, back at 20
    away = np.r_[np.linspace(0.9, 2.5, 250), np.linspace(2.5, 0.9, 250)]
    xs = np.r_[np.full(20, 0.9), dip, 0.9, away, dip]
    assert np.abs(np.diff(xs)).max() <= CLOSING_M_PER_CALL
    min_sep, exact_min, brute, sampled = _runner_pattern(m, d, mon, [(x, HOME_Q_RAD) for x in xs])
    assert sampled.min() > brute.min() + 0.05  # what sampling alone reported
    assert min_sep == pytest.approx(brute.min(), abs=DIST_TOL_M)
    assert exact_min == pytest.approx(brute.min(), abs=DIST_TOL_M)


def test_min_separation_is_exact_while_the_robot_moves(scene):
    """The robot swings its first joint back and forth by the human (up to 1.5 rad/s): the
    runner's reading equals the brute-force minimum of every step."""
    m, ix = scene.model, scene.index
    d = mujoco.MjData(m)
    mon = ContactMonitor(m, ix.human_geoms, ix.robot_collision_geoms)
    poses = []
    for i in range(600):
        q = np.array(HOME_Q_RAD, dtype=float)
        q[0] = 0.6 * np.sin(2.5 * i * 1e-3)
        poses.append((0.75, q))
    min_sep, _, brute, sampled = _runner_pattern(m, d, mon, poses)
    assert min_sep == pytest.approx(brute.min(), abs=DIST_TOL_M)
    assert sampled.min() >= brute.min()
