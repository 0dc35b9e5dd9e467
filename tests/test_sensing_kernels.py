"""The compiled kernels of safety_sim.sensing.kernels against their numpy / Python formulations."""

import functools

import mujoco
import numba
import numpy as np
import pytest
from scipy.spatial import ConvexHull

from safety_sim.sensing import ellipse as ell
from safety_sim.sensing import kernels
from safety_sim.sensing.analytic_rays import PrimitiveRayScene, pixel_grid
from safety_sim.sensing.camera_source import to_world
from safety_sim.sensing.depth_camera import (
    CameraIntrinsics,
    RayCastDepthCamera,
    SensorFaults,
    camera_pose,
    max_ray_length_m,
    pixel_rays_camera,
    sphere_pixel_bounds,
    world_rays,
)
from safety_sim.sensing.kernels import mvee_weights, select_human_points
from safety_sim.sensing.point_cloud import deproject, human_label_mask
from tests.test_analytic_rays import _SCENE, _look_at

ROBOT_REACHING = [0.5, 0.6, 0.0, -1.4, 0.0, 2.0, 0.8]


@pytest.fixture(scope="module")
def cell():
    from safety_sim.scene import build_scene

    return build_scene()


def _posed(scene, human_xy, qpos) -> mujoco.MjData:
    model = scene.model
    data = mujoco.MjData(model)
    root = scene.index.human_mocap["human_root"]
    delta = np.array([*human_xy, 0.0]) - data.mocap_pos[root]
    delta[2] = 0.0
    data.mocap_pos[:] += delta
    data.qpos[scene.index.robot_qpos_adr] = qpos
    mujoco.mj_kinematics(model, data)
    return data


@pytest.mark.parametrize(
    ("human_xy", "qpos", "faults"),
    [
        ((1.5, 0.0), [0.0] * 7, SensorFaults()),
        ((0.75, 0.45), [0.6, 0.3, 0.0, -1.2, 0.0, 1.5, 0.0], SensorFaults()),  # arm occludes
        ((1.1, -0.1), ROBOT_REACHING, SensorFaults(0.004, pixel_dropout_prob=0.2)),
    ],
)
def test_human_points_from_hits_equal_deprojected_frame(cell, human_xy, qpos, faults):
    intr = CameraIntrinsics()
    humans = cell.index.human_geoms
    data = _posed(cell, human_xy, qpos)
    owner_of_geom = np.full(cell.model.ngeom, -1, dtype=np.int64)
    owner_of_geom[humans] = np.arange(humans.size) % 2  # two "people", to check the labels
    with RayCastDepthCamera(cell.model, cell.index.camera, intr) as cam:
        frame, hits = cam.capture_human_frame(data, humans, np.random.default_rng(3), faults)
    cloud = deproject(frame, pixel_mask=human_label_mask(frame, humans))
    assert len(cloud) > 1000
    grid = pixel_grid(intr.width_px, intr.height_px, intr.fx_px, intr.fy_px, intr.cx_px, intr.cy_px)
    rays = np.stack(np.broadcast_arrays(grid.x_n, grid.y_n[:, None], -1.0), axis=-1)
    np.testing.assert_array_equal(rays.reshape(-1, 3), pixel_rays_camera(intr))  # same rays
    p_cam, owner = select_human_points(
        hits.pixel_index, hits.dist_m, hits.geom_id, owner_of_geom, (grid.x_n, grid.y_n)
    )
    points = to_world(p_cam, frame.camera_rot, frame.camera_pos_m)
    np.testing.assert_array_equal(points, cloud.points_m)  # bit for bit, same order
    np.testing.assert_array_equal(owner, owner_of_geom[cloud.geom_id])


def _scaled_hull(points: np.ndarray) -> np.ndarray:
    verts = points[:, ConvexHull(points.T).vertices]
    verts = verts - verts.mean(axis=1, keepdims=True)
    return verts / np.abs(verts).max()


def _shape(verts: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Centre and scatter matrix of the weights: the ellipse they define."""
    c = verts @ u
    d = verts - c[:, None]
    return np.concatenate([c, ((d * u) @ d.T).ravel()])


def test_mvee_kernel_follows_the_python_iterates():
    rng = np.random.default_rng(0)
    for trial in range(150):
        n = int(rng.integers(5, 400))
        if trial % 2:
            points = rng.normal(size=(2, n)) * np.array([[1.0], [rng.uniform(0.05, 1.0)]])
        else:
            points = rng.uniform(-1.0, 1.0, size=(2, n))
        verts = _scaled_hull(points)
        u_ref, steps_ref, ok_ref = ell._mvee_weights_py(verts, 1e-7, 1000)
        u, steps, ok = mvee_weights(verts, 1e-7, 1000)
        assert ok and ok_ref and steps == steps_ref
        np.testing.assert_allclose(u, u_ref, rtol=0.0, atol=1e-9)


def test_mvee_kernel_on_points_of_one_ellipse_reaches_the_same_optimum():
    # Every point on the optimum's boundary: many weight vectors are optimal, so rounding (the
    # LAPACK solves) may pick another one; the ellipse they define is the same.
    rng = np.random.default_rng(1)
    for _ in range(40):
        t = rng.uniform(0.0, 2.0 * np.pi, int(rng.integers(8, 300)))
        verts = _scaled_hull(np.stack([np.cos(t), rng.uniform(0.1, 1.0) * np.sin(t)]))
        u_ref, _, ok_ref = ell._mvee_weights_py(verts, 1e-7, 1000)
        u, _, ok = mvee_weights(verts, 1e-7, 1000)
        assert ok and ok_ref
        assert abs(u.sum() - 1.0) < 1e-12 and u.min() >= 0.0
        np.testing.assert_allclose(_shape(verts, u), _shape(verts, u_ref), rtol=0.0, atol=1e-6)


def test_mvee_kernel_reports_no_convergence():
    verts = _scaled_hull(np.random.default_rng(2).normal(size=(2, 200)))
    u_ref, steps_ref, ok_ref = ell._mvee_weights_py(verts, 1e-7, 1)
    u, steps, ok = mvee_weights(verts, 1e-7, 1)
    assert (steps, ok) == (steps_ref, ok_ref) == (1, False)
    np.testing.assert_allclose(u, u_ref, rtol=0.0, atol=1e-12)


def _same_primitive_hits(a, b) -> None:
    np.testing.assert_array_equal(a.dist, b.dist)  # bit for bit (inf where no hit)
    np.testing.assert_array_equal(a.geom_id, b.geom_id)
    np.testing.assert_array_equal(a.cast_mask, b.cast_mask)
    np.testing.assert_array_equal(a.fallback_geoms, b.fallback_geoms)


def test_compiled_scene_hits_equal_numpy_on_every_primitive_kind():
    # Planes, boxes, capsules and spheres interleaved in geom order: the compiled capsule runs
    # must merge in the numpy order. One pose puts a capsule's axis along a pixel ray (the
    # cross-product branch of |d x e|^2) and one puts a capsule behind the camera.
    quat = _look_at(np.array([-1.2, -0.4, 1.6]), (0.8, 0.0, 0.7))
    model = mujoco.MjModel.from_xml_string(_SCENE.format(quat=quat))
    data = mujoco.MjData(model)
    intr = CameraIntrinsics().scaled(120, 100)
    geomgroup, body = (1, 1, 0, 1, 0, 0), int(model.cam_bodyid[0])
    fast = PrimitiveRayScene(model, geomgroup, body)
    slow = PrimitiveRayScene(model, geomgroup, body, compiled=False)
    grid = pixel_grid(intr.width_px, intr.height_px, intr.fx_px, intr.fy_px, intr.cx_px, intr.cy_px)
    project = functools.partial(sphere_pixel_bounds, intrinsics=intr, inflate_px=1)
    rect = (0, intr.height_px, 0, intr.width_px)
    rng = np.random.default_rng(5)
    axis_rays = 0
    for trial in range(10):
        mujoco.mj_kinematics(model, data)
        pos, rot = camera_pose(model, data, 0)
        if trial == 1:  # capsule a along the ray of pixel (60, 40)
            ray = world_rays(pixel_rays_camera(intr)[[40 * 120 + 60]], rot)[0]
            data.mocap_pos[0] = pos + 1.5 * ray
            z = ray / np.linalg.norm(ray)
            x = np.cross(z, [0.0, 0.0, 1.0])
            x /= np.linalg.norm(x)
            q = np.zeros(4)
            mujoco.mju_mat2Quat(q, np.column_stack([x, np.cross(z, x), z]).ravel())
            data.mocap_quat[0] = q / np.linalg.norm(q)
        elif trial == 2:  # capsule a through the image plane beside the camera, b behind it
            data.mocap_pos[0] = pos + 0.15 * rot[:, 0]
            q = np.zeros(4)
            mujoco.mju_mat2Quat(q, rot.ravel())
            data.mocap_quat[0] = q
            data.mocap_pos[1] = pos + 0.6 * rot[:, 2]
        elif trial:
            for b in (0, 1):
                data.mocap_pos[b] = rng.uniform([0.0, -0.8, 0.3], [1.5, 0.8, 1.3])
                q = rng.normal(size=4)
                data.mocap_quat[b] = q / np.linalg.norm(q)
        mujoco.mj_kinematics(model, data)
        cutoff = max_ray_length_m(intr)
        a = fast.nearest_hits(data, pos, rot, grid, rect, project, cutoff)
        b = slow.nearest_hits(data, pos, rot, grid, rect, project, cutoff)
        _same_primitive_hits(a, b)
        if trial == 1:
            e = data.geom_xmat[model.geom("cap_a").id].reshape(3, 3)[:, 2] @ rot
            d = pixel_rays_camera(intr)
            cross = np.cross(d, e)
            axis_rays = int(np.sum(np.einsum("ij,ij->i", cross, cross) < 1e-6 * np.sum(d * d, 1)))
    assert axis_rays >= 1


@pytest.mark.parametrize(
    ("human_xy", "qpos", "occluded"),
    [
        ((0.9, 0.2), [0.0] * 7, False),
        ((0.75, 0.45), [0.6, 0.3, 0.0, -1.2, 0.0, 1.5, 0.0], True),  # the arm's meshes in front
        ((1.1, -0.1), ROBOT_REACHING, False),
    ],
)
def test_compiled_human_hits_equal_numpy_in_the_cell(cell, human_xy, qpos, occluded):
    data = _posed(cell, human_xy, qpos)
    humans = cell.index.human_geoms
    with RayCastDepthCamera(cell.model, cell.index.camera, CameraIntrinsics()) as cam:
        scene = cam._primitives
        fused = cam.human_hits(data, humans)  # scene_kernels' set-up (cam.fused)
        cam.fused = False  # the nearest_hits formulation, compiled and then numpy
        seen = []
        nearest_hits = scene.nearest_hits
        scene.nearest_hits = lambda *a, **k: seen.append(nearest_hits(*a, **k)) or seen[-1]
        fast = cam.human_hits(data, humans)
        scene.compiled = False
        slow = cam.human_hits(data, humans)
    _same_primitive_hits(*seen)  # the cast mask too, not only the hits it leads to
    assert seen[0].cast_mask.any() == occluded  # rays that may meet a link are cast
    for hits in (fast, fused):
        np.testing.assert_array_equal(hits.pixel_index, slow.pixel_index)
        np.testing.assert_array_equal(hits.dist_m, slow.dist_m)
        np.testing.assert_array_equal(hits.geom_id, slow.geom_id)
        assert hits.n_cast == slow.n_cast


def _capsule_params(center, axis, half_len, radius):
    """``kernels.CAPSULE_PARAMS`` rows of capsules in the camera frame (as ``_merge_compiled``)."""
    w, e = -center, axis
    h, r = half_len, radius
    w_top, w_bottom = w - h[:, None] * e, w + h[:, None] * e
    wxe = np.cross(w, e)
    bound = (h + r) * (1.0 + kernels.MISS_PAD_REL) + kernels.MISS_PAD_M
    cols = [
        *e.T,
        *w.T,
        np.einsum("ij,ij->i", w, e),
        np.einsum("ij,ij->i", wxe, wxe) - r * r,
        np.einsum("ij,ij->i", w_top, w_top) - r * r,
        np.einsum("ij,ij->i", w_bottom, w_bottom) - r * r,
        h,
        np.einsum("ij,ij->i", w, w) - bound * bound,
    ]
    return np.ascontiguousarray(np.stack(cols, axis=1))


def test_simd_capsule_kernel_equals_the_scalar_kernel_bit_for_bit():
    # Capsules and spheres in front of, around and behind the camera, one axis along a pixel
    # ray (the cross-product branch of |d x e|^2), rectangles of every width (the vector loop's
    # remainders), a base image with nearer and farther hits: the same distances and geom ids
    # as the branching kernel, for both check_behind.
    intr = CameraIntrinsics().scaled(96, 80)
    grid = pixel_grid(intr.width_px, intr.height_px, intr.fx_px, intr.fy_px, intr.cx_px, intr.cy_px)
    grid_xy = (grid.x_n, grid.y_n)
    rng = np.random.default_rng(11)
    origin = np.array([3, 77, 2, 93], dtype=np.int64)
    shape = (origin[1] - origin[0], origin[3] - origin[2])
    n_hits = n_axis = 0
    for trial in range(40):
        k = int(rng.integers(1, 7))
        center = rng.uniform([-0.6, -0.5, -2.5], [0.6, 0.5, 0.3], size=(k, 3))
        axis = rng.normal(size=(k, 3))
        if trial % 4 == 1:  # the first axis along the ray of a pixel, the capsule on that ray
            u, v = int(rng.integers(10, 80)), int(rng.integers(10, 70))
            ray = np.array([grid.x_n[u], grid.y_n[v], -1.0])
            axis[0] = ray
            center[0] = 1.7 * ray
            n_axis += 1
        axis /= np.linalg.norm(axis, axis=1)[:, None]
        half_len = np.where(rng.random(k) < 0.3, 0.0, rng.uniform(0.02, 0.4, k))
        radius = rng.uniform(0.01, 0.15, k)
        params = _capsule_params(center, axis, half_len, radius)
        rects = np.empty((k, 4), dtype=np.int64)
        for i in range(k):
            v0 = int(rng.integers(origin[0], origin[1]))
            u0 = int(rng.integers(origin[2], origin[3]))
            rects[i] = (v0, int(rng.integers(v0 + 1, origin[1] + 1)), u0, 0)
            rects[i, 3] = int(rng.integers(u0 + 1, origin[3] + 1))
        base = np.where(rng.random(shape) < 0.5, np.inf, rng.uniform(0.5, 3.0, shape))
        base_geom = np.where(np.isinf(base), -1, 7).astype(np.int32)
        ids = rng.integers(0, 30, k).astype(np.int64)
        for check_behind in (False, True):
            results = []
            for kernel in (kernels.capsule_hits_into_scalar, kernels.capsule_hits_into):
                dist, geom = base.copy(), base_geom.copy()
                kernel(dist, geom, origin, grid_xy, rects, params, ids, check_behind)
                results.append((dist, geom))
            (d_ref, g_ref), (d_new, g_new) = results
            assert np.array_equal(d_ref.view(np.int64), d_new.view(np.int64))
            np.testing.assert_array_equal(g_ref, g_new)
            n_hits += int(np.sum(g_ref != base_geom))
    assert n_hits > 1000 and n_axis >= 5


def test_hull_kernel_finds_the_qhull_vertices():
    rng = np.random.default_rng(3)
    for trial in range(90):
        n = int(rng.integers(3, 3000))
        if trial % 3 == 0:  # every point a vertex
            t = rng.uniform(0.0, 2.0 * np.pi, n)
            pts = np.stack([np.cos(t), 0.3 * np.sin(t)], axis=1) + 1.5
        elif trial % 3 == 1:  # pixel-like: coordinates on a grid, with ties and collinear runs
            pts = rng.integers(0, 40, size=(n, 2)) * 0.01
        else:
            pts = rng.normal(size=(n, 2))
        hull = pts[kernels.convex_hull(pts)]
        qhull = ConvexHull(pts)
        assert set(map(tuple, pts[qhull.vertices])) <= set(map(tuple, hull))
        # Any other point kept lies on an edge (to rounding: collinear grid points).
        gap = (hull @ qhull.equations[:, :2].T + qhull.equations[:, 2]).max(axis=1)
        assert np.all(np.abs(gap) <= 1e-12)
        x, y = hull.T
        assert np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) > 0.0  # counter-clockwise
    collinear = np.outer(np.linspace(0.0, 1.0, 7), [1.0, 2.0])
    np.testing.assert_array_equal(kernels.convex_hull(collinear), np.arange(7))


def _pixel_blob(rng, n_rows=120):
    """A frame-like cloud: rows of a rounded body's surface seen from above at an angle, in
    row-major order (dense hull, most points deep inside)."""
    rows = []
    for v in range(n_rows):
        s = -1.0 + 2.0 * v / (n_rows - 1)
        half = np.sqrt(max(1.0 - s * s, 0.0)) * (0.25 + 0.05 * np.sin(3.0 * s))
        u = np.linspace(-half, half, int(rng.integers(20, 90)))
        rows.append(np.stack([u + 0.1 * s * s, 0.3 * s + 0.02 * u * u], axis=1))
    pts = np.concatenate(rows) + rng.normal(scale=1e-4, size=(sum(map(len, rows)), 2))
    return pts @ np.array([[0.8, 0.6], [-0.6, 0.8]]) + np.array([1.2, 0.4])


def test_pruned_hull_returns_the_full_hull_indices_exactly():
    rng = np.random.default_rng(8)
    pruned = 0
    for trial in range(60):
        kind = trial % 4
        if kind == 0:
            pts = _pixel_blob(rng)
        elif kind == 1:  # pixel-like grid: ties, duplicates, collinear runs
            pts = rng.integers(0, 60, size=(int(rng.integers(300, 6000)), 2)) * 0.01
        elif kind == 2:
            pts = rng.normal(size=(int(rng.integers(300, 6000)), 2)) * [1.0, 0.05]
        else:  # every point a vertex, then the interior
            t = rng.uniform(0.0, 2.0 * np.pi, 400)
            ring = np.stack([np.cos(t), 0.3 * np.sin(t)], axis=1)
            pts = np.concatenate([ring, 0.9 * ring[rng.permutation(400)] * rng.random((400, 1))])
        pts = np.ascontiguousarray(pts)
        np.testing.assert_array_equal(kernels.convex_hull_pruned(pts), kernels.convex_hull(pts))
        keep, witness, m, extent = kernels._hull_prune(pts)
        if witness.shape[0]:
            pruned += 1
            assert keep.size < 0.75 * len(pts)
            sub = np.ascontiguousarray(pts[keep])
            hull, certified = kernels._quickhull(sub, witness, m, extent)
            assert certified
            np.testing.assert_array_equal(keep[hull], kernels.convex_hull(pts))
    assert pruned >= 30
    # The certificate is not a formality: with a pruning margin claimed far larger than the
    # octagon allows, some task's farthest point could be a pruned one and the run is refused.
    pts = np.ascontiguousarray(_pixel_blob(rng))
    keep, witness, m, extent = kernels._hull_prune(pts)
    sub = np.ascontiguousarray(pts[keep])
    assert not kernels._quickhull(sub, witness, -extent, extent)[1]


@numba.njit(error_model="numpy")
def _quickhull_one_cross_call(pts, witness, m, extent):
    """kernels._quickhull as it was written before its crosses were hoisted."""
    n = pts.shape[0]
    geo = np.array([m, extent])
    a = b = 0
    for i in range(1, n):  # leftmost (lowest on ties) and rightmost (highest on ties)
        if pts[i, 0] < pts[a, 0] or (pts[i, 0] == pts[a, 0] and pts[i, 1] < pts[a, 1]):
            a = i
        if pts[i, 0] > pts[b, 0] or (pts[i, 0] == pts[b, 0] and pts[i, 1] > pts[b, 1]):
            b = i
    buf = np.empty(n, dtype=np.int64)
    scratch = np.empty(n, dtype=np.int64)
    n_below = 0  # right of a -> b: buf[:n_below]; right of b -> a: from the end down
    n_above = 0
    far_below = far_above = -1  # the farthest point of each side (first of the farthest)
    best_below = best_above = 0.0
    for i in range(n):
        c = kernels._cross(pts, a, b, i)
        if c < 0.0:
            buf[n_below] = i
            n_below += 1
            if -c > best_below:
                far_below, best_below = i, -c
        elif c > 0.0:
            n_above += 1
            buf[n - n_above] = i
            if c > best_above:
                far_above, best_above = i, c
    # Tasks (kind, p, q, start, stop, far, clean): kind 0 = the hull between p and q among the
    # points buf[start:stop] (all right of p -> q; far the farthest of them, found while they
    # were sorted out), kind 1 = emit p; clean: no pruned point can be in the task's set.
    # Popped in counter-clockwise order.
    clean_above = clean_below = 2  # _witness_check's verdicts
    if witness.shape[0]:
        clean_above = kernels._witness_check(pts, a, b, 1.0, best_above, witness, geo)
        clean_below = kernels._witness_check(pts, a, b, -1.0, best_below, witness, geo)
        if clean_above == 0 or clean_below == 0:
            return np.empty(0, dtype=np.int64), False
    tasks = np.empty((256, 7), dtype=np.int64)  # grown on demand (a stack of segments)
    tasks[0] = (0, b, a, n - n_above, n, far_above, int(clean_above == 2))
    tasks[1] = (1, b, 0, 0, 0, 0, 0)
    tasks[2] = (0, a, b, 0, n_below, far_below, int(clean_below == 2))
    tasks[3] = (1, a, 0, 0, 0, 0, 0)
    n_tasks = 4
    hull = np.empty(n, dtype=np.int64)
    k = 0
    while n_tasks > 0:
        n_tasks -= 1
        kind, p, q, start, stop, far, clean = tasks[n_tasks]
        if kind == 1:
            hull[k] = p
            k += 1
            continue
        if stop <= start:
            continue
        n1 = n2 = 0  # right of p -> far, then right of far -> q, compacted into the range
        far1 = far2 = -1
        best1 = best2 = 0.0
        for r in range(start, stop):
            i = buf[r]
            c = kernels._cross(pts, p, far, i)
            if c < 0.0:
                buf[start + n1] = i
                n1 += 1
                if -c > best1:
                    far1, best1 = i, -c
                continue
            c = kernels._cross(pts, far, q, i)
            if c < 0.0:
                scratch[n2] = i
                n2 += 1
                if -c > best2:
                    far2, best2 = i, -c
        buf[start + n1 : start + n1 + n2] = scratch[:n2]
        clean1 = clean2 = clean
        if not clean:
            check1 = kernels._witness_check(pts, p, far, -1.0, best1, witness, geo)
            check2 = kernels._witness_check(pts, far, q, -1.0, best2, witness, geo)
            if check1 == 0 or check2 == 0:
                return np.empty(0, dtype=np.int64), False
            clean1, clean2 = int(check1 == 2), int(check2 == 2)
        if n_tasks + 3 > tasks.shape[0]:
            grown = np.empty((2 * tasks.shape[0], 7), dtype=np.int64)
            grown[:n_tasks] = tasks[:n_tasks]
            tasks = grown
        tasks[n_tasks] = (0, far, q, start + n1, start + n1 + n2, far2, clean2)
        tasks[n_tasks + 1] = (1, far, 0, 0, 0, 0, 0)
        tasks[n_tasks + 2] = (0, p, far, start, start + n1, far1, clean1)
        n_tasks += 3
    if k < 3:
        return np.arange(n), witness.shape[0] == 0
    return hull[:k].copy(), True


def test_hoisted_quickhull_equals_the_cross_call_kernel_bit_for_bit():
    # The hull's partition passes with the edges in locals: the same crosses, so the same
    # indices, order and certificate, with and without the pruning octagon.
    rng = np.random.default_rng(12)
    none = np.empty((0, 2))
    for trial in range(40):
        kind = trial % 4
        if kind == 0:
            pts = _pixel_blob(rng)
        elif kind == 1:
            pts = rng.integers(0, 60, size=(int(rng.integers(3, 6000)), 2)) * 0.01
        elif kind == 2:
            pts = rng.normal(size=(int(rng.integers(3, 6000)), 2)) * [1.0, 0.05]
        else:
            t = rng.uniform(0.0, 2.0 * np.pi, 400)
            pts = np.stack([np.cos(t), 0.3 * np.sin(t)], axis=1)
        pts = np.ascontiguousarray(pts)
        hull, ok = kernels._quickhull(pts, none, 0.0, 0.0)
        ref, ref_ok = _quickhull_one_cross_call(pts, none, 0.0, 0.0)
        assert ok == ref_ok
        np.testing.assert_array_equal(hull, ref)
        keep, witness, m, extent = kernels._hull_prune(pts)
        if witness.shape[0]:
            sub = np.ascontiguousarray(pts[keep])
            for margin in (m, -extent):  # certified, and refused
                hull, ok = kernels._quickhull(sub, witness, margin, extent)
                ref, ref_ok = _quickhull_one_cross_call(sub, witness, margin, extent)
                assert ok == ref_ok
                np.testing.assert_array_equal(hull, ref)


def test_enclose_kernel_equals_numpy_rescaling():
    # The exact containment step: same semi-axes to the bit, for ellipses too small, too large
    # and touching (points on the boundary, where rounding decides).
    rng = np.random.default_rng(4)
    for trial in range(80):
        pts = rng.normal(size=(int(rng.integers(3, 2000)), 2)) * rng.uniform(0.1, 2.0, 2)
        center = rng.normal(size=2) * 0.1
        a = rng.uniform(0.5, 3.0)
        b = a * rng.uniform(0.1, 1.0)
        angle = rng.uniform(-3.0, 3.0)
        if trial % 4 == 0:  # points exactly on the ellipse
            t = rng.uniform(0.0, 2.0 * np.pi, pts.shape[0])
            c, s = np.cos(angle), np.sin(angle)
            u, v = a * np.cos(t), b * np.sin(t)
            pts = center + np.stack([c * u - s * v, s * u + c * v], axis=1)
        fast = ell._enclose_all(pts, center, a, b, angle)
        assert fast == ell._enclose_all_py(pts, center, a, b, angle)
        assert np.all(fast.contains(pts, tol=0.0))


def test_principal_frame_kernel_matches_numpy():
    rng = np.random.default_rng(5)
    for _ in range(30):
        pts = rng.normal(size=(int(rng.integers(3, 5000)), 2)) @ rng.normal(size=(2, 2)) + 3.0
        frame, y = kernels.principal_frame(pts)
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        origin, scale = 0.5 * lo + 0.5 * hi, np.max(0.5 * hi - 0.5 * lo)
        x = (pts - origin).T / scale
        cov = np.cov(x, bias=True)
        theta = 0.5 * np.arctan2(2.0 * cov[0, 1], cov[0, 0] - cov[1, 1])
        c, s = np.cos(theta), np.sin(theta)
        loc = np.array([[c, s], [-s, c]]) @ x
        mid, ext = 0.5 * (loc.min(1) + loc.max(1)), 0.5 * (loc.max(1) - loc.min(1))
        np.testing.assert_array_equal(frame[:3], [*origin, scale])
        np.testing.assert_allclose(frame[4:], [c, s, *mid, *ext, theta], rtol=0.0, atol=1e-12)
        np.testing.assert_allclose(y, (loc - mid[:, None]) / ext[:, None], rtol=0, atol=1e-11)


@numba.njit(error_model="numpy")
def _principal_frame_one_pass(pts):
    """kernels.principal_frame as it was written before its loops were split for SIMD."""
    n = pts.shape[0]
    frame = np.zeros(11)
    lo0, lo1 = pts[0, 0], pts[0, 1]
    hi0, hi1 = lo0, lo1
    for i in range(1, n):
        lo0, hi0 = min(lo0, pts[i, 0]), max(hi0, pts[i, 0])
        lo1, hi1 = min(lo1, pts[i, 1]), max(hi1, pts[i, 1])
    o0, o1 = 0.5 * lo0 + 0.5 * hi0, 0.5 * lo1 + 0.5 * hi1
    scale = max(0.5 * hi0 - 0.5 * lo0, 0.5 * hi1 - 0.5 * lo1)
    frame[0], frame[1], frame[2] = o0, o1, scale
    frame[3] = max(max(abs(lo0), abs(lo1)), max(abs(hi0), abs(hi1)))
    y = np.empty((2, n))
    if scale == 0.0:
        return frame, y
    s0 = s1 = s00 = s01 = s11 = 0.0
    for i in range(n):
        x0, x1 = (pts[i, 0] - o0) / scale, (pts[i, 1] - o1) / scale
        y[0, i], y[1, i] = x0, x1
        s0 += x0
        s1 += x1
        s00 += x0 * x0
        s01 += x0 * x1
        s11 += x1 * x1
    m0, m1 = s0 / n, s1 / n
    c00, c01, c11 = s00 - n * (m0 * m0), s01 - n * (m0 * m1), s11 - n * (m1 * m1)
    theta = 0.5 * np.arctan2(2.0 * c01, c00 - c11)
    c, s = np.cos(theta), np.sin(theta)
    u_lo = v_lo = np.inf
    u_hi = v_hi = -np.inf
    for i in range(n):
        x0, x1 = y[0, i], y[1, i]
        u, v = c * x0 + s * x1, -s * x0 + c * x1
        y[0, i], y[1, i] = u, v
        u_lo, u_hi = min(u_lo, u), max(u_hi, u)
        v_lo, v_hi = min(v_lo, v), max(v_hi, v)
    mid_u, mid_v = 0.5 * (u_lo + u_hi), 0.5 * (v_lo + v_hi)
    ext_u, ext_v = 0.5 * (u_hi - u_lo), 0.5 * (v_hi - v_lo)
    frame[4:] = (c, s, mid_u, mid_v, ext_u, ext_v, theta)
    for i in range(n):
        y[0, i] = (y[0, i] - mid_u) / ext_u
        y[1, i] = (y[1, i] - mid_v) / ext_v
    return frame, y


def test_split_principal_frame_equals_the_one_pass_kernel_bit_for_bit():
    rng = np.random.default_rng(6)
    for trial in range(40):
        n = int(rng.integers(1, 5000))
        pts = rng.normal(size=(n, 2)) @ rng.normal(size=(2, 2)) + rng.normal(size=2) * 3.0
        if trial % 5 == 0:
            pts = np.round(pts, 2)  # ties and repeated coordinates
        pts = np.ascontiguousarray(pts)
        ref_frame, ref_y = _principal_frame_one_pass(pts)
        frame, y = kernels.principal_frame(pts)
        assert np.array_equal(frame.view(np.int64), ref_frame.view(np.int64))
        if ref_frame[2] != 0.0:
            assert np.array_equal(y.view(np.int64), ref_y.view(np.int64))
            frame_uv, uv = kernels.principal_uv(pts)  # fit_axes scales the hull's points
            assert np.array_equal(frame_uv.view(np.int64), ref_frame.view(np.int64))
            scaled = (uv - frame_uv[6:8, None]) / frame_uv[8:10, None]
            assert np.array_equal(scaled.view(np.int64), ref_y.view(np.int64))
            strided = np.zeros((n, 3))
            strided[:, :2] = pts
            frame_s, uv_s = kernels.principal_uv(strided[:, :2])  # copied to one run first
            assert np.array_equal(frame_s.view(np.int64), ref_frame.view(np.int64))
            assert np.array_equal(uv_s.view(np.int64), uv.view(np.int64))


def test_gather_and_scatter_kernels_equal_numpy_indexing():
    rng = np.random.default_rng(6)
    h, w, box = 40, 60, np.array([100, 140, 200, 260])
    in_box = rng.random((h, w)) < 0.6
    dist = np.where(rng.random((h, w)) < 0.3, np.inf, rng.uniform(0.5, 5.0, (h, w)))
    geom = rng.integers(-1, 30, (h, w)).astype(np.int32)
    cast_box = rng.random((h, w)) < 0.1
    pixels, d, g, cast = kernels.gather_mask(in_box, (dist, geom, cast_box), box, 512)
    rows = np.arange(box[0], box[1]) * 512
    np.testing.assert_array_equal(pixels, (rows[:, None] + np.arange(box[2], box[3]))[in_box])
    np.testing.assert_array_equal(d, dist[in_box])
    np.testing.assert_array_equal(g, geom[in_box])
    np.testing.assert_array_equal(cast, np.flatnonzero(cast_box[in_box]))

    depth_c = np.where(np.isinf(d), np.nan, d + 1e-9 * rng.random(d.size))  # float32 rounding
    g_ref = g.copy()
    g_ref[~np.isfinite(depth_c)] = -1
    depth_ref = np.full(512 * 424, np.nan, dtype=np.float32)
    geom_ref = np.full(512 * 424, -1, dtype=np.int32)
    depth_ref[pixels], geom_ref[pixels] = depth_c, g_ref
    depth, geom_full = kernels.scatter_frame(512 * 424, pixels, depth_c, g)
    np.testing.assert_array_equal(depth, depth_ref)
    np.testing.assert_array_equal(geom_full, geom_ref)
    np.testing.assert_array_equal(g, g_ref)


def test_point_ellipse_bisection_kernel_equals_python():
    rng = np.random.default_rng(7)
    for _ in range(3000):
        a = float(rng.uniform(0.01, 3.0))
        b = a * float(rng.choice([0.0, 1e-9, rng.uniform(0.0, 1.0), 1.0]))
        y0, y1 = (float(v) for v in np.abs(rng.normal(size=2)) * rng.choice([0.0, 1.0, 5.0], 2))
        assert kernels.nearest_first_quadrant(a, b, y0, y1) == ell._nearest_first_quadrant_py(
            a, b, y0, y1
        )
