"""Tests for safety_sim.sensing.ellipse: enclosing ellipse, point/circle distances."""

from __future__ import annotations

import dataclasses
import math
import time
import warnings

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from scipy.optimize import minimize
from scipy.spatial import ConvexHull

from safety_sim.sensing.ellipse import (
    Ellipse2D,
    GeometryError,
    SeparationGeometry,
    ellipse_circle_distance,
    min_area_enclosing_ellipse,
    point_ellipse_distance,
)
from safety_sim.sensing.hull import convex_hull

HYP = settings(deadline=None, database=None, max_examples=150)
N_SAMPLES = 100_000


# ------------------------------------------------------------------------------------------------
# helpers
# ------------------------------------------------------------------------------------------------


def rotation(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s], [s, c]])


def make_points(kind: str, n: int, rng: np.random.Generator) -> np.ndarray:
    """Seeded point sets of various shapes (before a random similarity transform)."""
    if kind == "isotropic":
        pts = rng.normal(size=(n, 2))
    elif kind == "uniform_square":
        pts = rng.uniform(-1.0, 1.0, size=(n, 2))
    elif kind == "disk":
        t, r = rng.uniform(0, 2 * np.pi, n), np.sqrt(rng.uniform(0, 1, n))
        pts = np.c_[r * np.cos(t), r * np.sin(t)]
    elif kind == "on_ellipse":
        t = rng.uniform(0, 2 * np.pi, n)
        pts = np.c_[np.cos(t), 0.3 * np.sin(t)]
    elif kind == "elongated":
        pts = rng.normal(size=(n, 2)) * [1.0, 10.0 ** rng.uniform(-6, -1)]
    elif kind == "nearly_collinear":
        x = rng.uniform(-1, 1, n)
        pts = np.c_[x, 2 * x + 0.5 + rng.normal(size=n) * 10.0 ** rng.uniform(-13, -5)]
    elif kind == "collinear":
        x = rng.uniform(-1, 1, n)
        pts = np.c_[x, -0.7 * x + 0.25]
    elif kind == "clustered":
        centers = rng.normal(size=(rng.integers(1, 5), 2)) * 3
        pts = centers[rng.integers(0, len(centers), n)] + rng.normal(size=(n, 2)) * 1e-3
    elif kind == "grid":
        pts = rng.integers(-3, 4, size=(n, 2)).astype(float)
    elif kind == "duplicates":
        base = rng.normal(size=(min(n, 3), 2))
        pts = base[rng.integers(0, len(base), n)]
    elif kind == "arc":  # a depth camera sees the front of a torso: a thick arc from above
        t = rng.uniform(-1.2, 1.2, n)
        r = 0.25 + 0.02 * rng.normal(size=n)
        pts = np.c_[r * np.cos(t), r * np.sin(t)]
    else:
        raise AssertionError(kind)
    return pts


KINDS = [
    "isotropic",
    "uniform_square",
    "disk",
    "on_ellipse",
    "elongated",
    "nearly_collinear",
    "collinear",
    "clustered",
    "grid",
    "duplicates",
    "arc",
]


def quad_form(ellipse: Ellipse2D, pts: np.ndarray) -> np.ndarray:
    """(u/a)^2 + (v/b)^2 for a non-degenerate ellipse."""
    local = ellipse.to_local(pts).reshape(-1, 2)
    a, b = ellipse.semi_axes_m
    return (local[:, 0] / a) ** 2 + (local[:, 1] / b) ** 2


def assert_valid_enclosing(ellipse: Ellipse2D, pts: np.ndarray) -> None:
    a, b = ellipse.semi_axes_m
    assert np.all(np.isfinite(ellipse.center_m)) and np.isfinite(ellipse.angle_rad)
    assert a >= b >= 0.0
    inside = ellipse.contains(pts, tol=0.0)
    assert inside.all(), pts[~inside]


def reference_min_area(points: np.ndarray) -> float:
    """Slow reference: minimise -log det L over {x : ||L x + q|| <= 1} with SLSQP.

    L is lower triangular with a positive diagonal (every ellipse has such a representation),
    the area is pi / det L. The optimum is then scaled to be exactly feasible.
    """
    verts = points[ConvexHull(points).vertices]
    shift = verts.mean(axis=0)
    scale = np.abs(verts - shift).max()
    v = (verts - shift) / scale
    radius = 1.05 * np.hypot(v[:, 0], v[:, 1]).max()
    z0 = np.array([1 / radius, 0.0, 1 / radius, 0.0, 0.0])

    def images(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return z[0] * v[:, 0] + z[3], z[1] * v[:, 0] + z[2] * v[:, 1] + z[4]

    def cons(z: np.ndarray) -> np.ndarray:
        yx, yy = images(z)
        return 1.0 - yx**2 - yy**2

    def cons_jac(z: np.ndarray) -> np.ndarray:
        yx, yy = images(z)
        return -2.0 * np.stack([yx * v[:, 0], yy * v[:, 0], yy * v[:, 1], yx, yy], axis=1)

    res = minimize(
        lambda z: -math.log(z[0]) - math.log(z[2]),
        z0,
        jac=lambda z: np.array([-1 / z[0], 0.0, -1 / z[2], 0.0, 0.0]),
        method="SLSQP",
        bounds=[(1e-9, None), (None, None), (1e-9, None), (None, None), (None, None)],
        constraints=[{"type": "ineq", "fun": cons, "jac": cons_jac}],
        options={"ftol": 1e-15, "maxiter": 2000},
    )
    z = res.x
    r2 = float(np.max(1.0 - cons(z)))
    return math.pi * r2 / (z[0] * z[2]) * scale**2


def sampled_distance(point: np.ndarray, ellipse: Ellipse2D, n: int = N_SAMPLES) -> float:
    """Distance to the *filled* ellipse by dense boundary sampling (0 if inside)."""
    if ellipse.contains(point, tol=0.0):
        return 0.0
    bd = ellipse.boundary(n)
    return float(np.min(np.hypot(bd[:, 0] - point[0], bd[:, 1] - point[1])))


def eberly_distance(point: np.ndarray, ellipse: Ellipse2D) -> tuple[float, np.ndarray]:
    """Oracle: distance from one point to the filled ellipse and the nearest point, plain
    Python. Eberly's bisection on the first quadrant of the local frame ("Distance from a Point
    to an Ellipse"): the root t > 0 of (a y0 / (t + a^2))^2 + (b y1 / (t + b^2))^2 = 1 gives
    x = (a^2 y0 / (t + a^2), b^2 y1 / (t + b^2)); bisected until the bracket stops shrinking."""
    a, b = ellipse.semi_axes_m.tolist()
    c, s = math.cos(ellipse.angle_rad), math.sin(ellipse.angle_rad)
    dx, dy = point[0] - ellipse.center_m[0], point[1] - ellipse.center_m[1]
    u, v = dx * c + dy * s, dy * c - dx * s

    def sq(x: float, r: float) -> float:  # (x / r)^2 with 0/0 = 0 and x/0 = inf
        return 0.0 if x == 0.0 else (math.inf if r == 0.0 else (x / r) ** 2)

    if sq(u, a) + sq(v, b) <= 1.0:
        return 0.0, np.array(point, dtype=float)
    y0, y1 = abs(u), abs(v)
    if a == 0.0:
        x0 = x1 = 0.0
    elif b == 0.0:
        x0, x1 = min(y0, a), 0.0
    elif y1 == 0.0:
        x0, x1 = a, 0.0
    elif y0 == 0.0:
        x0, x1 = 0.0, b
    else:
        lo, hi = 0.0, math.hypot(a * y0, b * y1)
        for _ in range(2000):
            t = 0.5 * (lo + hi)
            if t in (lo, hi):
                break
            f = (a * y0 / (t + a * a)) ** 2 + (b * y1 / (t + b * b)) ** 2 - 1.0
            lo, hi = (t, hi) if f > 0.0 else (lo, t)
        x0, x1 = a * a * y0 / (t + a * a), b * b * y1 / (t + b * b)
    x0, x1 = math.copysign(x0, u), math.copysign(x1, v)
    nearest = ellipse.center_m + np.array([c * x0 - s * x1, s * x0 + c * x1])
    return math.hypot(u - x0, v - x1), nearest


# ------------------------------------------------------------------------------------------------
# Ellipse2D
# ------------------------------------------------------------------------------------------------


def test_ellipse2d_basic_geometry():
    e = Ellipse2D(np.array([1.0, -2.0]), np.array([2.0, 0.5]), 0.3)
    assert e.area_m2 == pytest.approx(math.pi * 1.0)
    assert e.semi_major_m == 2.0 and e.semi_minor_m == 0.5 and not e.is_degenerate
    bd = e.boundary(257)
    assert bd.shape == (257, 2)
    a_mat = e.shape_matrix()
    d = bd - e.center_m
    np.testing.assert_allclose(np.einsum("ij,jk,ik->i", d, a_mat, d), 1.0, rtol=1e-12)
    np.testing.assert_allclose(a_mat, a_mat.T)
    closed = e.boundary(10, closed=True)
    assert np.array_equal(closed[0], closed[-1])
    # Major axis along angle: the point c + a (cos, sin) is on the boundary.
    tip = e.center_m + 2.0 * np.array([math.cos(0.3), math.sin(0.3)])
    assert quad_form(e, tip[None])[0] == pytest.approx(1.0)


def test_ellipse2d_contains_vectorised_and_tol():
    e = Ellipse2D([0.0, 0.0], [2.0, 1.0], 0.0)
    pts = np.array([[0.0, 0.0], [2.0, 0.0], [2.0 + 1e-6, 0.0], [0.0, 1.0 + 1e-6], [1.9, 0.9]])
    np.testing.assert_array_equal(e.contains(pts, tol=0.0), [True, True, False, False, False])
    np.testing.assert_array_equal(e.contains(pts, tol=1e-5), [True, True, True, True, False])
    assert e.contains([1.0, 0.5]) is True
    assert e.contains(np.array([3.0, 0.0])) is False
    assert e.contains(np.zeros((0, 2))).shape == (0,)
    # Accepted points are within tol of the ellipse (inflated semi-axes).
    rng = np.random.default_rng(3)
    q = rng.uniform(-3, 3, size=(20000, 2))
    acc = e.contains(q, tol=0.1)
    d, _ = point_ellipse_distance(q[acc], e)
    assert d.max() <= 0.1 + 1e-12
    with pytest.raises(GeometryError):
        e.contains(pts, tol=-1.0)
    with pytest.raises(ValueError):
        e.contains(np.zeros((3, 3)))


def test_ellipse2d_validation_and_immutability():
    with pytest.raises(GeometryError):
        Ellipse2D([0.0, 0.0], [1.0, 2.0], 0.0)  # a < b
    with pytest.raises(GeometryError):
        Ellipse2D([0.0, 0.0], [1.0, -0.1], 0.0)
    with pytest.raises(GeometryError):
        Ellipse2D([0.0, np.nan], [1.0, 0.5], 0.0)
    with pytest.raises(GeometryError):
        Ellipse2D([0.0, 0.0, 0.0], [1.0, 0.5], 0.0)
    e = Ellipse2D([0.0, 0.0], [1.0, 0.5], 3.0)
    assert -math.pi / 2 <= e.angle_rad < math.pi / 2
    assert e.angle_rad == pytest.approx(3.0 - math.pi)
    with pytest.raises(dataclasses.FrozenInstanceError):
        e.angle_rad = 0.0  # type: ignore[misc]
    with pytest.raises(ValueError):
        e.center_m[0] = 1.0
    assert e == Ellipse2D(np.array([0.0, 0.0]), (1.0, 0.5), 3.0)
    assert hash(e) == hash(Ellipse2D([0.0, 0.0], [1.0, 0.5], 3.0))
    seg = Ellipse2D([0.0, 0.0], [1.0, 0.0], 0.0)
    assert seg.is_degenerate and seg.area_m2 == 0.0
    with pytest.raises(GeometryError):
        seg.shape_matrix()
    assert seg.contains([0.5, 0.0], tol=0.0) and not seg.contains([0.5, 1e-12], tol=0.0)
    assert seg.contains([0.5, 1e-12], tol=1e-9)


def test_from_shape_matrix_round_trip():
    e = Ellipse2D([0.5, -1.0], [3.0, 0.2], -1.1)
    back = Ellipse2D.from_shape_matrix(e.center_m, e.shape_matrix())
    np.testing.assert_allclose(back.semi_axes_m, e.semi_axes_m, rtol=1e-12)
    assert back.angle_rad == pytest.approx(e.angle_rad, abs=1e-12)
    with pytest.raises(GeometryError):
        Ellipse2D.from_shape_matrix([0, 0], [[1.0, 0.0], [0.0, -1.0]])


# ------------------------------------------------------------------------------------------------
# min_area_enclosing_ellipse: containment
# ------------------------------------------------------------------------------------------------


@HYP
@given(
    seed=st.integers(0, 2**32 - 1),
    kind=st.sampled_from(KINDS),
    n=st.integers(1, 400),
    log_scale=st.floats(-3, 3),
    angle=st.floats(-math.pi, math.pi),
    offset=st.tuples(st.floats(-1e4, 1e4), st.floats(-1e4, 1e4)),
)
def test_contains_every_point_shapes(seed, kind, n, log_scale, angle, offset):
    rng = np.random.default_rng(seed)
    pts = make_points(kind, n, rng) * 10.0**log_scale @ rotation(angle).T + np.array(offset)
    e = min_area_enclosing_ellipse(pts)
    assert_valid_enclosing(e, pts)


@HYP
@given(
    hnp.arrays(
        np.float64,
        st.tuples(st.integers(1, 40), st.just(2)),
        elements=st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False),
    )
)
def test_contains_every_point_raw_floats(pts):
    e = min_area_enclosing_ellipse(pts)
    assert_valid_enclosing(e, pts)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 7, 50, 3000])
def test_contains_every_point_seeded(kind, n):
    rng = np.random.default_rng(1000 * n + KINDS.index(kind))
    for _ in range(3):
        pts = make_points(kind, n, rng) @ rotation(rng.uniform(-3, 3)).T + rng.normal(size=2) * 5
        e = min_area_enclosing_ellipse(pts)
        assert_valid_enclosing(e, pts)
        if n >= 2 and np.ptp(pts, axis=0).max() > 0:
            # tight: the minimal scaling puts at least one point on the boundary
            local = e.to_local(pts)
            a, b = e.semi_axes_m
            with np.errstate(divide="ignore", invalid="ignore"):
                q = np.where(local == 0, 0.0, (local / np.array([a, b])) ** 2).sum(axis=1)
            assert q.max() >= 1.0 - 1e-9


def test_degenerate_inputs():
    one = min_area_enclosing_ellipse(np.array([[1.5, -2.0]]))
    assert np.array_equal(one.center_m, [1.5, -2.0]) and np.array_equal(one.semi_axes_m, [0, 0])
    same = min_area_enclosing_ellipse(np.array([[0.1, 0.2]] * 4))
    assert np.array_equal(same.center_m, [0.1, 0.2]) and same.area_m2 == 0.0
    assert min_area_enclosing_ellipse([3.0, 4.0]).semi_major_m == 0.0  # a single (2,) point

    two = np.array([[0.0, 0.0], [3.0, 4.0]])
    seg = min_area_enclosing_ellipse(two)
    np.testing.assert_allclose(seg.center_m, [1.5, 2.0], atol=1e-12)
    assert seg.semi_major_m == pytest.approx(2.5, rel=1e-6)
    assert seg.semi_minor_m < 1e-9
    assert seg.angle_rad == pytest.approx(math.atan2(4, 3))
    assert_valid_enclosing(seg, two)

    col = np.array([[0.0, 1.0], [1.0, 1.0], [5.0, 1.0], [2.0, 1.0]])  # exactly collinear
    e = min_area_enclosing_ellipse(col)
    assert e.semi_axes_m.tolist() == [2.5, 0.0] and e.center_m.tolist() == [2.5, 1.0]
    assert_valid_enclosing(e, col)

    for bad in (np.zeros((0, 2)), np.zeros((3, 3)), [[0.0, np.inf]], [[0.0, 1e200]]):
        with pytest.raises(GeometryError):
            min_area_enclosing_ellipse(bad)
    with pytest.raises(GeometryError):
        min_area_enclosing_ellipse(two, tol=0.0)


# ------------------------------------------------------------------------------------------------
# min_area_enclosing_ellipse: optimality
# ------------------------------------------------------------------------------------------------


def test_known_optima():
    # Triangle: the Steiner circumellipse, area 4 pi / (3 sqrt 3) * triangle area, centroid.
    tri = np.array([[0.0, 0.0], [4.0, 0.5], [1.0, 3.0]])
    e = min_area_enclosing_ellipse(tri)
    tri_area = 0.5 * abs(4.0 * 3.0 - 0.5 * 1.0)
    assert e.area_m2 == pytest.approx(4 * math.pi / (3 * math.sqrt(3)) * tri_area, rel=1e-6)
    np.testing.assert_allclose(e.center_m, tri.mean(axis=0), atol=1e-7)
    # Rectangle: semi-axes sqrt(2) times the half-sides.
    rect = np.array([[-3.0, -1.0], [3.0, -1.0], [3.0, 1.0], [-3.0, 1.0], [0.0, 0.2]])
    e = min_area_enclosing_ellipse(rect @ rotation(0.4).T + [2.0, 1.0])
    np.testing.assert_allclose(e.semi_axes_m, [3 * math.sqrt(2), math.sqrt(2)], rtol=1e-6)
    np.testing.assert_allclose(e.center_m, [2.0, 1.0], atol=1e-6)
    assert math.cos(2 * (e.angle_rad - 0.4)) == pytest.approx(1.0, abs=1e-9)
    # Regular polygons: the circumcircle.
    for k in (3, 5, 8, 13):
        t = 2 * np.pi * np.arange(k) / k + 0.1
        e = min_area_enclosing_ellipse(np.c_[np.cos(t), np.sin(t)] * 2.0)
        np.testing.assert_allclose(e.semi_axes_m, [2.0, 2.0], rtol=1e-6)


@pytest.mark.parametrize("aspect", [1.0, 0.5, 1e-2, 1e-4, 1e-6])
def test_points_on_an_ellipse_recover_it(aspect):
    # Affine image of a regular 24-gon: its Löwner-John ellipse is the ellipse it lies on.
    t = 2 * np.pi * np.arange(24) / 24
    truth = Ellipse2D([3.0, -1.0], [1.5, 1.5 * aspect], 0.7)
    c, s = math.cos(0.7), math.sin(0.7)
    u, v = 1.5 * np.cos(t), 1.5 * aspect * np.sin(t)
    pts = np.c_[3.0 + c * u - s * v, -1.0 + s * u + c * v]
    e = min_area_enclosing_ellipse(pts)
    assert_valid_enclosing(e, pts)
    np.testing.assert_allclose(e.semi_axes_m, truth.semi_axes_m, rtol=1e-6)
    np.testing.assert_allclose(e.center_m, truth.center_m, atol=1e-6 * 1.5)
    if aspect < 1.0:
        assert math.cos(2 * (e.angle_rad - truth.angle_rad)) == pytest.approx(1.0, abs=1e-9)


@pytest.mark.parametrize("seed", range(20))
def test_area_matches_slow_reference(seed):
    rng = np.random.default_rng(seed)
    kind = ["isotropic", "uniform_square", "disk", "arc", "clustered"][seed % 5]
    n = int(rng.integers(5, 200))
    pts = make_points(kind, n, rng) * [1.0, rng.uniform(0.2, 1.0)] @ rotation(seed).T
    if kind == "clustered":
        pts += rng.normal(size=pts.shape) * 0.3
    e = min_area_enclosing_ellipse(pts)
    assert_valid_enclosing(e, pts)
    ref = reference_min_area(pts)
    assert abs(e.area_m2 / ref - 1.0) <= 1e-3, (e.area_m2, ref)


@HYP
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(3, 60),
    mat=st.tuples(*[st.floats(-3, 3)] * 4),
    shift=st.tuples(st.floats(-10, 10), st.floats(-10, 10)),
)
def test_affine_equivariance(seed, n, mat, shift):
    rng = np.random.default_rng(seed)
    pts = rng.normal(size=(n, 2))
    t = np.array(mat).reshape(2, 2)
    det = abs(np.linalg.det(t))
    if det < 1e-2 or np.linalg.cond(t) > 1e3:
        return
    base = min_area_enclosing_ellipse(pts)
    moved = min_area_enclosing_ellipse(pts @ t.T + np.array(shift))
    assert moved.area_m2 == pytest.approx(base.area_m2 * det, rel=1e-5)
    np.testing.assert_allclose(
        moved.center_m, t @ base.center_m + np.array(shift), atol=1e-5 * (1 + np.abs(shift).max())
    )


def test_tolerance_controls_optimality():
    rng = np.random.default_rng(7)
    pts = make_points("disk", 2000, rng)
    tight = min_area_enclosing_ellipse(pts, tol=1e-10)
    loose = min_area_enclosing_ellipse(pts, tol=1e-2)
    assert_valid_enclosing(loose, pts)
    assert tight.area_m2 <= loose.area_m2 * (1 + 1e-12) <= tight.area_m2 * (1 + 1.5e-2) ** 1.5


def test_non_convergence_warns_but_still_contains():
    rng = np.random.default_rng(8)
    pts = make_points("disk", 500, rng)
    with pytest.warns(RuntimeWarning, match="no convergence"):
        e = min_area_enclosing_ellipse(pts, max_iter=1)
    assert_valid_enclosing(e, pts)


def test_speed_5000_points():
    rng = np.random.default_rng(9)
    for kind in ("isotropic", "disk", "arc", "on_ellipse"):
        pts = make_points(kind, 5000, rng)
        min_area_enclosing_ellipse(pts)
        times = []
        for _ in range(5):
            t0 = time.process_time()
            min_area_enclosing_ellipse(pts)
            times.append(time.process_time() - t0)
        # Typically 1-3 ms; the bound only catches pathological regressions (e.g. first-order
        # Khachiyan needs ~250 ms on the disk).
        assert np.median(times) < 0.03, (kind, times)


# ------------------------------------------------------------------------------------------------
# point_ellipse_distance
# ------------------------------------------------------------------------------------------------


def check_distance(point: np.ndarray, e: Ellipse2D, rel_spacing_tol: float = 1e-4) -> float:
    d, nearest = point_ellipse_distance(point, e)
    assert isinstance(d, float) and nearest.shape == (2,)
    samp = sampled_distance(point, e)
    assert samp >= d - 1e-9
    assert samp - d <= rel_spacing_tol * max(1.0, e.semi_major_m)
    assert math.hypot(*(nearest - point)) == pytest.approx(d, rel=1e-12, abs=1e-12)
    if d <= 1e-12:  # inside, or on the boundary up to rounding
        np.testing.assert_allclose(nearest, point, rtol=0, atol=1e-12)
        if e.contains(point, tol=0.0):
            assert d == 0.0 and np.array_equal(nearest, point)
    elif e.semi_minor_m > 0 and e.semi_major_m / e.semi_minor_m <= 1e6:
        # The nearest point is on the boundary and p - x is along the outward normal. (World
        # to local rounding grows like (a / b)^k for flat ellipses, hence the loose bounds.)
        flat = e.semi_major_m / e.semi_minor_m
        assert quad_form(e, nearest[None])[0] == pytest.approx(1.0, abs=1e-9 + 1e-14 * flat)
        normal = e.shape_matrix() @ (nearest - e.center_m)
        gap = point - nearest
        cross = normal[0] * gap[1] - normal[1] * gap[0]
        # (1e-13 · flat²: hypothesis found a/b = 3.7e4 at 1.1e-13 · flat², see the example)
        assert abs(cross) <= (1e-7 + 1e-13 * flat**2) * np.linalg.norm(normal) * d + 1e-12
        assert normal @ gap > 0
    return d


ELLIPSES = [
    Ellipse2D([0.0, 0.0], [1.0, 1.0], 0.0),
    Ellipse2D([0.3, -0.2], [1.5, 0.6], 0.5),
    Ellipse2D([-1.0, 2.0], [1.2, 1e-3], -1.0),
    Ellipse2D([0.0, 0.0], [1.0, 1e-6], 0.25),
    Ellipse2D([0.0, 0.0], [1.0, 1e-12], 1.2),
    Ellipse2D([0.5, 0.5], [0.8, 0.0], 0.7),  # a segment
]


@pytest.mark.parametrize("e", ELLIPSES, ids=lambda e: f"b/a={e.semi_minor_m / e.semi_major_m:g}")
def test_distance_special_points(e):
    a, b = e.semi_axes_m
    c, s = math.cos(e.angle_rad), math.sin(e.angle_rad)

    def world(u, v):
        return e.center_m + np.array([c * u - s * v, s * u + c * v])

    pts = [
        world(0, 0),  # centre
        world(1e-9, -1e-9),  # near the centre
        world(0.5 * a, 0),  # inside on the major axis, beyond the evolute for flat ones
        world(a * 1.5, 0),
        world(-a * 3, 0),  # on the major axis, outside
        world(0, b + 0.3),
        world(0, -b - 2.0),  # on the minor axis, outside
        world(0, b + 1e-7),
        world(a + 1e-7, 0),  # just outside
        world(0.7 * a, 0.05),
        world(-0.99 * a, -1e-4),  # above a flat ellipse, near its tip
        world(1e3, -2e3),
        world(-5e4, 1e4),  # far away
    ]
    for p in pts:
        check_distance(p, e)
    # exact values on the axes
    assert point_ellipse_distance(world(a * 1.5, 0), e)[0] == pytest.approx(0.5 * a, rel=1e-12)
    assert point_ellipse_distance(world(0, -b - 2.0), e)[0] == pytest.approx(2.0, rel=1e-12)
    assert point_ellipse_distance(world(0, 0), e)[0] == 0.0


@HYP
@given(
    a=st.floats(0.05, 1.5),
    log_ratio=st.floats(-12, 0),
    angle=st.floats(-math.pi, math.pi),
    center=st.tuples(st.floats(-5, 5), st.floats(-5, 5)),
    r=st.floats(0, 4),
    phi=st.floats(-math.pi, math.pi),
)
@example(a=0.0625, log_ratio=-4.5625, angle=-3.0, center=(0.0, 4.0), r=1.0, phi=0.0)
def test_distance_against_sampling(a, log_ratio, angle, center, r, phi):
    e = Ellipse2D(center, [a, a * 10.0**log_ratio], angle)
    p = np.array(center) + r * np.array([math.cos(phi), math.sin(phi)])
    check_distance(p, e)


def test_distance_batch_matches_scalar_and_sampling():
    rng = np.random.default_rng(11)
    for e in ELLIPSES + [Ellipse2D([1.0, 1.0], [0.0, 0.0], 0.0)]:
        a = max(e.semi_major_m, 0.1)
        pts = np.vstack(
            [
                e.center_m + rng.normal(size=(200, 2)) * a * 2,
                e.boundary(50),
                e.center_m + (e.boundary(30) - e.center_m) * 1.001,
                e.center_m,
            ]
        )
        d, nearest = point_ellipse_distance(pts, e)
        assert d.shape == (len(pts),) and nearest.shape == (len(pts), 2)
        assert np.all(d >= 0)
        inside = e.contains(pts, tol=0.0)
        assert np.all(d[inside] == 0) and np.array_equal(nearest[inside], pts[inside])
        for i in range(0, len(pts), 7):
            ds, ns = point_ellipse_distance(pts[i], e)
            assert ds == d[i] and np.array_equal(ns, nearest[i])
        bd = e.boundary(N_SAMPLES)
        for i in range(0, 200, 10):
            if not inside[i]:
                samp = np.min(np.hypot(bd[:, 0] - pts[i, 0], bd[:, 1] - pts[i, 1]))
                assert d[i] - 1e-9 <= samp <= d[i] + 1e-4


def test_point_ellipse_degenerate_point():
    e = Ellipse2D([1.0, 1.0], [0.0, 0.0], 0.0)
    d, n = point_ellipse_distance([4.0, 5.0], e)
    assert d == 5.0 and np.array_equal(n, [1.0, 1.0])
    assert point_ellipse_distance([1.0, 1.0], e)[0] == 0.0


# ------------------------------------------------------------------------------------------------
# ellipse_circle_distance
# ------------------------------------------------------------------------------------------------


def test_circle_overlapping_gives_zero():
    e = Ellipse2D([0.0, 0.0], [2.0, 1.0], 0.3)
    # centre inside the ellipse
    g = ellipse_circle_distance(e, [0.5, 0.1], 0.2)
    assert isinstance(g, SeparationGeometry) and g.overlapping and g.distance_m == 0.0
    np.testing.assert_array_equal(g.nearest_on_ellipse_xy, [0.5, 0.1])
    np.testing.assert_array_equal(g.nearest_on_circle_xy, [0.5, 0.1])
    # centre outside, but the disc reaches into the ellipse
    far = np.array([3.0, 2.0])
    d_c, _ = point_ellipse_distance(far, e)
    for r in (d_c, d_c + 1e-9, d_c + 1.0, 100.0):
        g = ellipse_circle_distance(e, far, r)
        assert g.distance_m == 0.0
        np.testing.assert_array_equal(g.nearest_on_ellipse_xy, g.nearest_on_circle_xy)
        assert np.hypot(*(g.nearest_on_circle_xy - far)) <= r + 1e-12
        assert e.contains(g.nearest_on_ellipse_xy, tol=1e-9)
    # a huge circle containing the ellipse
    assert ellipse_circle_distance(e, [0.0, 0.0], 10.0).distance_m == 0.0


@HYP
@given(
    a=st.floats(0.1, 1.5),
    log_ratio=st.floats(-9, 0),
    angle=st.floats(-math.pi, math.pi),
    r_center=st.floats(0, 5),
    phi=st.floats(-math.pi, math.pi),
    radius=st.floats(0, 2),
)
def test_circle_distance_matches_sampling(a, log_ratio, angle, r_center, phi, radius):
    e = Ellipse2D([0.2, -0.1], [a, a * 10.0**log_ratio], angle)
    center = np.array([0.2, -0.1]) + r_center * np.array([math.cos(phi), math.sin(phi)])
    g = ellipse_circle_distance(e, center, radius)
    bd = e.boundary(N_SAMPLES)
    sampled = max(0.0, float(np.min(np.hypot(*(bd - center).T))) - radius)
    if e.contains(center, tol=0.0):
        sampled = 0.0
    assert sampled >= g.distance_m - 1e-9
    assert sampled - g.distance_m <= 1e-4
    gap = float(np.hypot(*(g.nearest_on_circle_xy - g.nearest_on_ellipse_xy)))
    assert gap == pytest.approx(g.distance_m, abs=1e-9)
    if g.distance_m > 0:
        assert np.hypot(*(g.nearest_on_circle_xy - center)) == pytest.approx(radius, abs=1e-9)
        assert e.contains(g.nearest_on_ellipse_xy, tol=1e-9)
        assert not e.contains(g.nearest_on_circle_xy, tol=0.0) or g.distance_m < 1e-9


def test_circle_distance_disjoint_known_value_and_validation():
    e = Ellipse2D([0.0, 0.0], [2.0, 1.0], 0.0)
    g = ellipse_circle_distance(e, [5.0, 0.0], 1.0)
    assert g.distance_m == pytest.approx(2.0, rel=1e-12)
    np.testing.assert_allclose(g.nearest_on_ellipse_xy, [2.0, 0.0])
    np.testing.assert_allclose(g.nearest_on_circle_xy, [4.0, 0.0])
    seg = Ellipse2D([0.0, 0.0], [1.0, 0.0], math.pi / 2)  # vertical segment
    g = ellipse_circle_distance(seg, [3.0, 0.5], 0.5)
    assert g.distance_m == pytest.approx(2.5) and np.allclose(g.nearest_on_ellipse_xy, [0, 0.5])
    assert ellipse_circle_distance(e, [5.0, 0.0], 0.0).distance_m == pytest.approx(3.0)
    for bad_r in (-0.1, math.nan, math.inf):
        with pytest.raises(GeometryError):
            ellipse_circle_distance(e, [5.0, 0.0], bad_r)
    with pytest.raises(GeometryError):
        ellipse_circle_distance(e, [5.0, 0.0, 0.0], 1.0)


def test_human_robot_pipeline_is_conservative():
    """End to end: the distance to the fitted ellipse never exceeds the true point distance."""
    rng = np.random.default_rng(12)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for _ in range(20):
            cloud = make_points("arc", 3000, rng) + rng.uniform(-2, 2, size=2)
            center, radius = rng.uniform(-3, 3, size=2), rng.uniform(0.1, 0.8)
            e = min_area_enclosing_ellipse(cloud)
            g = ellipse_circle_distance(e, center, radius)
            true_gap = max(0.0, np.hypot(*(cloud - center).T).min() - radius)
            assert g.distance_m <= true_gap + 1e-12


# ------------------------------------------------------------------------------------------------
# oracles: the plain formulations
# ------------------------------------------------------------------------------------------------


def test_distance_matches_the_plain_bisection():
    rng = np.random.default_rng(13)
    for trial in range(200):
        a = float(rng.uniform(0.05, 2.0))
        b = a * 10.0 ** float(rng.uniform(-6, 0)) if trial % 9 else 0.0
        e = Ellipse2D(rng.normal(size=2), [a, b], float(rng.uniform(-3, 3)))
        pts = e.center_m + rng.normal(size=(20, 2)) * a * 2
        d, nearest = point_ellipse_distance(pts, e)
        for p, dp, n_p in zip(pts, d, nearest, strict=True):
            d_ref, n_ref = eberly_distance(p, e)
            assert dp == pytest.approx(d_ref, rel=1e-10, abs=1e-12)
            np.testing.assert_allclose(n_p, n_ref, rtol=0, atol=1e-9 * max(1.0, a))


@pytest.mark.parametrize("n", [3, 10, 255, 256, 5000, 20000])
def test_hull_matches_scipy(n):
    rng = np.random.default_rng(n)
    for kind in ("isotropic", "disk", "arc", "uniform_square"):
        pts = make_points(kind, n, rng) @ rotation(rng.uniform(-3, 3)).T + rng.normal(size=2)
        hull = convex_hull(pts)
        assert set(hull.tolist()) == set(ConvexHull(pts).vertices.tolist()), kind
        ring = pts[hull]
        edge, nxt = np.roll(ring, -1, axis=0) - ring, np.roll(ring, -2, axis=0) - ring
        assert np.all(edge[:, 0] * nxt[:, 1] - edge[:, 1] * nxt[:, 0] > 0)  # counter-clockwise
