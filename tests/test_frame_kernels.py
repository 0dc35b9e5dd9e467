"""safety_sim.sensing.frame_kernels and the fast paths built on them, against their references:
the points and the outline bit for bit, the fit and d_s to rounding."""

import functools
import math
from fractions import Fraction

import mujoco
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from safety_sim.ground_truth import Capsules, footprint_outline_xy
from safety_sim.sensing import frame_kernels
from safety_sim.sensing.analytic_rays import pixel_grid
from safety_sim.sensing.camera_source import CameraSource, CameraSourceConfig, to_world
from safety_sim.sensing.depth_camera import (
    CameraIntrinsics,
    RayCastDepthCamera,
    SensorFaults,
    geom_pixel_rects,
    geom_pixel_rects_reference,
)
from safety_sim.sensing.ellipse import GeometryError, min_area_enclosing_ellipse
from safety_sim.sensing.kernels import select_human_points
from safety_sim.separation import (
    ellipse_separation,
    ellipse_separation_reference,
    grouped_separation,
    split_by_owner,
)
from safety_sim.workspace import WorkspaceCircle
from tests.test_sensing_kernels import ROBOT_REACHING, _posed

CIRCLE = WorkspaceCircle(np.array([0.05, -0.02]), 0.8, 0.7, 0.1)


@pytest.fixture(scope="module")
def cell():
    from safety_sim.scene import build_scene

    return build_scene()


def _rotation(rng: np.random.Generator) -> np.ndarray:
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return q


def _exact_fma_chain(p: np.ndarray, rot: np.ndarray, pos: np.ndarray) -> np.ndarray:
    """fl(fl(p2 r2 + fl(p1 r1 + fl(p0 r0))) + pos) per element, in exact rational arithmetic."""
    out = np.empty_like(p)
    for i in range(p.shape[0]):
        for j in range(3):
            acc = float(Fraction(p[i, 0]) * Fraction(rot[j, 0]))
            acc = float(Fraction(p[i, 1]) * Fraction(rot[j, 1]) + Fraction(acc))
            acc = float(Fraction(p[i, 2]) * Fraction(rot[j, 2]) + Fraction(acc))
            out[i, j] = acc + pos[j]
    return out


@functools.cache
def _blas_rounds_as_the_chain() -> bool:
    """Whether this host's numpy matmul (``to_world``) rounds as the kernel's FMA chain. It does
    here (OpenBLAS's kernel for this CPU); another BLAS may round a product differently, and
    there the kernel's points may differ from ``to_world``'s by an ulp (the kernel is then the
    machine-independent one: it equals the exact-arithmetic chain everywhere)."""
    rng = np.random.default_rng(123)
    p, rot, pos = rng.normal(size=(200, 3)), _rotation(rng), rng.normal(size=3)
    return bool(np.array_equal(to_world(p, rot, pos), _exact_fma_chain(p, rot, pos)))


def _assert_points_equal_to_world(points: np.ndarray, reference: np.ndarray) -> None:
    """Bit for bit where to_world rounds as the chain (this host), else within 2 ulp."""
    if _blas_rounds_as_the_chain():
        np.testing.assert_array_equal(points, reference)
    else:
        np.testing.assert_allclose(
            points,
            reference,
            rtol=0,
            atol=4.5e-16 * max(1.0, float(np.abs(reference).max(initial=0.0))),
        )


def _synthetic_hits(rng: np.random.Generator, width: int = 64, height: int = 48):
    """Random hits of a small image: geoms 0..5 (0, 1 not human), some without a return."""
    n = int(rng.integers(1, width * height))
    pixels = np.sort(rng.choice(width * height, size=n, replace=False)).astype(np.int64)
    depth = rng.uniform(0.5, 6.0, size=n)
    depth[rng.random(n) < 0.1] = np.nan
    geom = rng.integers(-1, 6, size=n).astype(np.int32)
    owner_of_geom = np.array([-1, -1, 0, 0, 1, 1], dtype=np.int64)
    grid = (rng.uniform(-0.7, 0.7, width), rng.uniform(-0.6, 0.6, height))
    return pixels, depth, geom, owner_of_geom, grid


def test_world_points_kernel_equals_select_then_to_world_on_random_hits():
    rng = np.random.default_rng(7)
    for _ in range(40):
        pixels, depth, geom, owner_of_geom, grid = _synthetic_hits(rng)
        rot, pos = _rotation(rng), rng.normal(size=3)
        p_cam, owner = select_human_points(pixels, depth, geom, owner_of_geom, grid)
        points, xy, owner_k = frame_kernels.human_points_world(
            pixels, depth, geom, owner_of_geom, grid, rot, pos
        )
        _assert_points_equal_to_world(points, to_world(p_cam, rot, pos))  # bit for bit here
        np.testing.assert_array_equal(xy, points[:, :2])
        assert xy.flags.c_contiguous
        np.testing.assert_array_equal(owner_k, owner)
        # Machine-independent: the kernel rounds as an exact FMA chain (what to_world's BLAS
        # does on this host, checked above).
        np.testing.assert_array_equal(points[:50], _exact_fma_chain(p_cam[:50], rot, pos))
        # Pixels in any order (the kernel steps rows for ascending ones, else divides).
        order = rng.permutation(pixels.size)
        args = (pixels[order], depth[order], geom[order], owner_of_geom, grid)
        p_cam, owner = select_human_points(*args)
        points, _, owner_k = frame_kernels.human_points_world(*args, rot, pos)
        _assert_points_equal_to_world(points, to_world(p_cam, rot, pos))
        np.testing.assert_array_equal(owner_k, owner)


@pytest.mark.parametrize(
    ("human_xy", "qpos", "faults"),
    [
        ((1.5, 0.0), [0.0] * 7, SensorFaults()),
        ((1.1, -0.1), ROBOT_REACHING, SensorFaults(0.004, pixel_dropout_prob=0.2)),
    ],
)
def test_world_points_kernel_equals_reference_on_camera_frames(cell, human_xy, qpos, faults):
    intr = CameraIntrinsics()
    humans = cell.index.human_geoms
    data = _posed(cell, human_xy, qpos)
    owner_of_geom = np.full(cell.model.ngeom, -1, dtype=np.int64)
    owner_of_geom[humans] = np.arange(humans.size) % 2
    with RayCastDepthCamera(cell.model, cell.index.camera, intr) as cam:
        frame, hits = cam.capture_human_frame(data, humans, np.random.default_rng(3), faults)
    grid = pixel_grid(intr.width_px, intr.height_px, intr.fx_px, intr.fy_px, intr.cx_px, intr.cy_px)
    args = (hits.pixel_index, hits.dist_m, hits.geom_id, owner_of_geom, (grid.x_n, grid.y_n))
    p_cam, owner = select_human_points(*args)
    points, xy, owner_k = frame_kernels.human_points_world(
        *args, frame.camera_rot, frame.camera_pos_m
    )
    assert len(points) > 1000
    _assert_points_equal_to_world(points, to_world(p_cam, frame.camera_rot, frame.camera_pos_m))
    np.testing.assert_array_equal(xy, points[:, :2])
    np.testing.assert_array_equal(owner_k, owner)


def test_outline_kernel_equals_footprint_outline_xy():
    rng = np.random.default_rng(2)
    zero = np.zeros((1, 3))
    unit = footprint_outline_xy(Capsules(zero, zero, np.ones(1)))
    ring = np.ascontiguousarray(unit[: len(unit) // 2])
    for k in (1, 3, 10):
        a, b = rng.normal(size=(k, 3)), rng.normal(size=(k, 3))
        radius = rng.uniform(0.02, 0.2, size=k)
        ends = np.concatenate([a, b])
        out = frame_kernels.footprint_outline(ends, radius, ring)
        np.testing.assert_array_equal(out, footprint_outline_xy(Capsules(a, b, radius)))


def _assert_same_fit(pts: np.ndarray, circle: WorkspaceCircle = CIRCLE) -> None:
    """The fast path took its compiled route and agrees with the reference to rounding."""
    pts = np.ascontiguousarray(pts, dtype=np.float64)
    assert frame_kernels.fit_axes(pts, 1e-7, 1000)[0] == frame_kernels.FIT_OK
    d, ell, near = ellipse_separation(pts, circle)
    d_ref, ell_ref, near_ref = ellipse_separation_reference(pts, circle)
    size = float(np.max(np.abs(pts))) + 1.0
    assert abs(d - d_ref) <= 1e-12 * size
    np.testing.assert_allclose(ell.center_m, ell_ref.center_m, rtol=0, atol=1e-12 * size)
    np.testing.assert_allclose(ell.semi_axes_m, ell_ref.semi_axes_m, rtol=1e-10, atol=0)
    if ell_ref.semi_minor_m < 0.999 * ell_ref.semi_major_m:  # the angle is defined
        turn = (ell.angle_rad - ell_ref.angle_rad + math.pi / 2) % math.pi - math.pi / 2
        assert abs(turn) <= 1e-8
    np.testing.assert_allclose(near, near_ref, rtol=0, atol=1e-10 * size)
    assert np.all(ell.contains(pts, tol=0.0))  # the fast path's containment pass is exact too


def _cloud(rng: np.random.Generator, kind: str, n: int) -> np.ndarray:
    if kind == "gauss":
        pts = rng.normal(size=(n, 2)) * [0.3, 0.1]
    elif kind == "disc":
        r, t = np.sqrt(rng.random(n)), rng.uniform(0, 2 * np.pi, n)
        pts = np.stack([r * np.cos(t), r * np.sin(t)], axis=1) * 0.25
    elif kind == "thin":
        pts = rng.normal(size=(n, 2)) * [1.0, 1e-4]
    else:  # a body-sized blob of depth points on a grid, many on the hull
        pts = np.round(rng.normal(size=(n, 2)) * [0.2, 0.12], 3)
    t = rng.uniform(-np.pi, np.pi)
    rot = np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])
    return pts @ rot.T + rng.uniform(-3, 3, size=2)


@pytest.mark.parametrize("kind", ["gauss", "disc", "thin", "grid"])
@pytest.mark.parametrize("n", [3, 7, 200, 12000])
def test_fast_separation_equals_reference(kind, n):
    rng = np.random.default_rng(n + len(kind))
    for _ in range(3 if n > 1000 else 10):
        _assert_same_fit(_cloud(rng, kind, n))


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.tuples(st.floats(-5.0, 5.0), st.floats(-5.0, 5.0)), min_size=3, max_size=60).filter(
        lambda p: len(set(p)) >= 3
    ),
    st.floats(0.0, 2.0),
)
def test_fast_separation_equals_reference_property(points, radius):
    pts = np.array(points)
    circle = WorkspaceCircle(np.array([0.3, -0.1]), radius, radius, 0.0)
    fit = frame_kernels.fit_axes(np.ascontiguousarray(pts), 1e-7, 1000)
    if fit[0] != frame_kernels.FIT_OK:  # collinear or so: the reference itself runs
        d, ell, _ = ellipse_separation(pts, circle)
        d_ref, ell_ref, _ = ellipse_separation_reference(pts, circle)
        assert d == d_ref and ell == ell_ref
        return
    _assert_same_fit(pts, circle)


def test_fast_separation_defers_to_the_reference_off_the_main_path():
    for pts in (
        np.array([[1.5, -2.0]]),
        np.array([[0.1, 0.2]] * 4),
        np.array([[0.0, 0.0], [1.0, 2.0]]),
        np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0], [3.0, 3.0]]),
    ):
        assert frame_kernels.fit_axes(pts, 1e-7, 1000)[0] == frame_kernels.FIT_USE_REFERENCE
        d, ell, near = ellipse_separation(pts, CIRCLE)
        d_ref, ell_ref, near_ref = ellipse_separation_reference(pts, CIRCLE)
        assert d == d_ref and ell == ell_ref
        np.testing.assert_array_equal(near, near_ref)
    for bad in (np.array([[0.0, np.nan], [1.0, 0.0], [0.0, 1.0]]), np.zeros((0, 2)), [[1e200] * 2]):
        with pytest.raises(GeometryError):
            ellipse_separation(np.asarray(bad), CIRCLE)
    with pytest.raises(GeometryError):
        ellipse_separation(np.eye(3)[:, :2], WorkspaceCircle(np.zeros(2), -1.0, 0.0, 0.0))


def test_fit_axes_refuses_any_non_finite_coordinate():
    # The finiteness check runs over the flat coordinates without branches: one nan or inf in
    # either column, at any position (SIMD head, body and tail), still sends it to the reference.
    pts = np.ascontiguousarray(_cloud(np.random.default_rng(6), "grid", 37))
    ok = frame_kernels.fit_axes(pts, 1e-7, 1000)
    assert ok[0] == frame_kernels.FIT_OK
    for bad in (np.nan, np.inf, -np.inf):
        for i in range(pts.shape[0]):
            for j in (0, 1):
                p = pts.copy()
                p[i, j] = bad
                assert frame_kernels.fit_axes(p, 1e-7, 1000)[0] == frame_kernels.FIT_USE_REFERENCE
    strided = np.zeros((pts.shape[0], 3))
    strided[:, :2] = pts
    assert np.array_equal(frame_kernels.fit_axes(strided[:, :2], 1e-7, 1000), ok)


def test_fit_axes_is_the_unscaled_reference_fit():
    """Before the containment pass the kernel's ellipse is the reference's up to rounding: the
    pass rescales it by less than the fit's tolerance."""
    pts = _cloud(np.random.default_rng(5), "grid", 3000)
    fit = frame_kernels.fit_axes(np.ascontiguousarray(pts), 1e-7, 1000)
    ref = min_area_enclosing_ellipse(pts)
    assert fit[0] == frame_kernels.FIT_OK
    np.testing.assert_allclose(fit[1:3], ref.center_m, rtol=0, atol=1e-12)
    np.testing.assert_allclose(fit[3:5], ref.semi_axes_m, rtol=2e-7)


def _camera_source(cell, owner=None) -> CameraSource:
    ix = cell.index
    config = CameraSourceConfig(intrinsics=CameraIntrinsics())
    return CameraSource(cell.model, ix.camera, ix.human_geoms, CIRCLE, config, 0.03, owner=owner)


@pytest.mark.parametrize("two_people", [False, True])
def test_camera_source_equals_its_reference_composition(cell, two_people):
    humans = cell.index.human_geoms
    owner = np.arange(humans.size) % 2 if two_people else None
    src = _camera_source(cell, owner)
    for human_xy, qpos in (((1.5, 0.0), [0.0] * 7), ((1.1, -0.1), ROBOT_REACHING)):
        data = _posed(cell, human_xy, qpos)
        reading = src.capture(data, np.random.default_rng(0))
        assert reading.human_seen
        frame, hits = src.camera.capture_human_frame(data, humans, np.random.default_rng(0))
        p_cam, own = select_human_points(
            hits.pixel_index, hits.dist_m, hits.geom_id, src._owner_of_geom, src._grid_xy
        )
        points = to_world(p_cam, frame.camera_rot, frame.camera_pos_m)
        _assert_points_equal_to_world(reading.points_m, points)
        xy = np.ascontiguousarray(points[:, :2])
        groups = [xy] if not two_people else split_by_owner(xy, own)
        d_ref, ell_ref, _ = grouped_separation(groups, CIRCLE, ellipse_separation_reference)
        assert abs(reading.distance_m - d_ref) <= 1e-12
        np.testing.assert_allclose(reading.ellipse.semi_axes_m, ell_ref.semi_axes_m, rtol=1e-10)
        true_ref = src._true_distance_reference(data)
        assert abs(src.stats.true_m[-1] - true_ref) <= 1e-12
        assert abs(src._true_distance(data) - true_ref) <= 1e-12


def test_true_distance_moves_with_the_human(cell):
    """A negative twin for the comparison above: the fast and reference true distances differ
    once the human moves, so their agreement is not vacuous."""
    src = _camera_source(cell)
    near = _posed(cell, (1.1, 0.0), [0.0] * 7)
    far = _posed(cell, (1.6, 0.0), [0.0] * 7)
    mujoco.mj_kinematics(cell.model, far)
    d_near, d_far = src._true_distance(near), src._true_distance_reference(far)
    assert d_far - d_near == pytest.approx(0.5, abs=0.05)


def test_rect_kernels_equal_the_numpy_geom_pixel_rects(cell):
    """Every geom of the cell from cameras all around it (geoms behind, beside and in front,
    capsules near the camera plane), with mixed inflation: the same rectangles."""
    model = cell.model
    rng = np.random.default_rng(11)
    intr = CameraIntrinsics()
    ids = np.arange(model.ngeom)
    n_visible = 0
    for _ in range(60):
        data = _posed(cell, rng.uniform(-2.0, 2.0, 2), rng.uniform(-1.0, 1.0, 7))
        pos, rot = rng.normal(size=3) * 1.5 + [0.0, 0.0, 1.0], _rotation(rng)
        pads = rng.integers(0, 3, size=ids.size)
        fast = geom_pixel_rects(model, data, ids, pos, rot, intr, pads)
        ref = geom_pixel_rects_reference(model, data, ids, pos, rot, intr, pads)
        np.testing.assert_array_equal(fast, ref)
        n_visible += int(np.sum(ref[:, 0] <= ref[:, 1]))
        np.testing.assert_array_equal(
            geom_pixel_rects(model, data, ids[::3], pos, rot, intr),
            geom_pixel_rects_reference(model, data, ids[::3], pos, rot, intr),
        )
    assert 0 < n_visible < 60 * ids.size  # both visible and hidden geoms were exercised
