"""Planar bounding geometry for the separation distance d_s (human ellipse vs. robot circle).

The human point cloud, projected to the XY plane, is bounded by its minimum-area enclosing
(Löwner-John) ellipse; the robot workspace, projected to the XY plane, is bounded by a circle.
The separation distance is the Euclidean distance between the two *filled* shapes, and 0 when
they overlap.

Everything here is conservative by construction: :func:`min_area_enclosing_ellipse` always
returns an ellipse that contains every input point (checked with the same floating-point test
that :meth:`Ellipse2D.contains` uses, with ``tol=0``), and the distances are exact up to
floating-point rounding (no boundary sampling).

Units: metres and radians throughout. Points are ``(2,)`` arrays or ``(N, 2)`` arrays of
``float64`` XY coordinates in the world frame.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from safety_sim.errors import SafetySimError
from safety_sim.sensing import fit

__all__ = [
    "Ellipse2D",
    "GeometryError",
    "SeparationGeometry",
    "ellipse_circle_distance",
    "min_area_enclosing_ellipse",
    "normalised_angle",
    "point_ellipse_distance",
]

FloatArray = NDArray[np.float64]

# Bisection on a bracket of doubles halves it until two neighbouring doubles remain; 1100 steps
# cover the full exponent range (53 mantissa bits + 1074 binades) even for roots near 0.
_MAX_BISECTIONS = 1100


class GeometryError(SafetySimError, ValueError):
    """Invalid geometric input: wrong shape, non-finite values or inconsistent axes."""


def _as_points(
    points: ArrayLike, name: str = "points_xy", finite: bool = True
) -> tuple[FloatArray, bool]:
    """``points`` as a C-contiguous ``(N, 2)`` float64 array (finite unless ``finite`` is
    False) and whether it was one ``(2,)`` point."""
    try:
        arr = np.ascontiguousarray(points, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise GeometryError(f"{name} must be an array of shape (2,) or (N, 2)") from err
    single = arr.ndim == 1 and arr.shape == (2,)
    if single:
        arr = arr.reshape(1, 2)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise GeometryError(f"{name} must have shape (2,) or (N, 2), got {arr.shape}")
    if finite and not np.all(np.isfinite(arr)):
        raise GeometryError(f"{name} must be finite")
    return arr, single


def _as_xy(point: ArrayLike, name: str) -> FloatArray:
    """Return ``point`` as a finite ``(2,)`` float64 array (a fresh copy)."""
    arr = np.array(point, dtype=np.float64)
    if arr.shape != (2,) or not (math.isfinite(arr[0]) and math.isfinite(arr[1])):
        raise GeometryError(f"{name} must be a finite array of shape (2,), got {arr!r}")
    return arr


def _readonly(arr: FloatArray) -> FloatArray:
    arr.setflags(write=False)
    return arr


def normalised_angle(angle_rad: float) -> float:
    """A finite ellipse orientation [rad] moved by multiples of pi into ``[-pi/2, pi/2)``, as
    :class:`Ellipse2D` stores it."""
    angle = angle_rad
    if not -math.pi / 2 <= angle < math.pi / 2:
        angle = (angle + math.pi / 2) % math.pi - math.pi / 2
        if angle >= math.pi / 2:  # rounding
            angle -= math.pi
    return angle


@dataclass(frozen=True)
class Ellipse2D:
    """A filled ellipse in the XY plane.

    The ellipse is ``{c + R(angle) @ diag(a, b) @ z : |z| <= 1}``: in the frame rotated by
    ``angle_rad`` about ``center_m`` it is ``(u/a)^2 + (v/b)^2 <= 1``.

    Degenerate ellipses are allowed: ``b == 0`` is the segment of half-length ``a`` along the
    major axis, ``a == b == 0`` is the single point ``center_m``.

    Attributes:
        center_m: Centre ``(x, y)`` in metres, shape ``(2,)`` (stored read-only).
        semi_axes_m: Semi-axes ``(a, b)`` in metres with ``a >= b >= 0``, shape ``(2,)``
            (stored read-only).
        angle_rad: Orientation of the major axis (counter-clockwise from +x), normalised to
            ``[-pi/2, pi/2)``.
    """

    center_m: FloatArray
    semi_axes_m: FloatArray
    angle_rad: float
    _cos: float = field(init=False, repr=False, compare=False, default=1.0)
    _sin: float = field(init=False, repr=False, compare=False, default=0.0)

    def __post_init__(self) -> None:
        center = _as_xy(self.center_m, "center_m")
        axes = _as_xy(self.semi_axes_m, "semi_axes_m")
        if not axes[0] >= axes[1] >= 0.0:
            raise GeometryError(f"semi_axes_m must satisfy a >= b >= 0, got {axes.tolist()}")
        angle = float(self.angle_rad)
        if not math.isfinite(angle):
            raise GeometryError(f"angle_rad must be finite, got {angle}")
        angle = normalised_angle(angle)
        object.__setattr__(self, "center_m", _readonly(center))
        object.__setattr__(self, "semi_axes_m", _readonly(axes))
        object.__setattr__(self, "angle_rad", angle)
        object.__setattr__(self, "_cos", math.cos(angle))
        object.__setattr__(self, "_sin", math.sin(angle))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Ellipse2D):
            return NotImplemented
        return (
            np.array_equal(self.center_m, other.center_m)
            and np.array_equal(self.semi_axes_m, other.semi_axes_m)
            and self.angle_rad == other.angle_rad
        )

    def __hash__(self) -> int:
        return hash((*self.center_m.tolist(), *self.semi_axes_m.tolist(), self.angle_rad))

    @property
    def semi_major_m(self) -> float:
        """Semi-major axis ``a`` in metres."""
        return float(self.semi_axes_m[0])

    @property
    def semi_minor_m(self) -> float:
        """Semi-minor axis ``b`` in metres."""
        return float(self.semi_axes_m[1])

    @property
    def area_m2(self) -> float:
        """Area ``pi * a * b`` in square metres (0 for degenerate ellipses)."""
        return math.pi * float(self.semi_axes_m[0]) * float(self.semi_axes_m[1])

    @property
    def is_degenerate(self) -> bool:
        """True when ``b == 0`` (a segment or a point)."""
        return bool(self.semi_axes_m[1] == 0.0)

    def _frame(self) -> tuple[float, float, float, float, float, float]:
        """(centre x, centre y, cos angle, sin angle, a, b): the kernels' view of the ellipse."""
        (cx, cy), (a, b) = self.center_m.tolist(), self.semi_axes_m.tolist()
        return cx, cy, self._cos, self._sin, a, b

    def to_local(self, points_xy: ArrayLike) -> FloatArray:
        """Coordinates ``(u, v)`` of points in the ellipse frame (major axis along ``u``).

        Args:
            points_xy: World points, shape ``(2,)`` or ``(N, 2)``, metres.

        Returns:
            Local coordinates in metres, same shape as the input.
        """
        pts, single = _as_points(points_xy)
        u, v, _, _ = fit.radii_sq(pts, *self._frame())
        out = np.stack([u, v], axis=1)
        return out[0] if single else out

    def contains(self, points_xy: ArrayLike, tol: float = 1e-9) -> bool | NDArray[np.bool_]:
        """Vectorised point-in-ellipse test (boundary counts as inside).

        A point is accepted when it lies in the ellipse with both semi-axes enlarged by ``tol``
        (:func:`safety_sim.sensing.fit.radii_sq` ``<= 1``); every accepted point is therefore
        within ``tol`` metres of this ellipse. ``tol=0`` is the exact floating-point test that
        :func:`min_area_enclosing_ellipse` guarantees for every input point (degenerate
        ellipses with ``b == 0`` only pass it for points exactly on the segment).

        Args:
            points_xy: Points, shape ``(2,)`` or ``(N, 2)``, metres.
            tol: Non-negative absolute tolerance in metres.

        Returns:
            A ``bool`` for a ``(2,)`` input, else a boolean array of shape ``(N,)``.
        """
        if not tol >= 0.0:
            raise GeometryError(f"tol must be >= 0, got {tol}")
        pts, single = _as_points(points_xy)
        cx, cy, c, s, a, b = self._frame()
        inside = fit.radii_sq(pts, cx, cy, c, s, a + tol, b + tol)[2] <= 1.0
        return bool(inside[0]) if single else inside

    def boundary(self, n: int = 128, closed: bool = False) -> FloatArray:
        """Points on the boundary, evenly spaced in the parametric angle ``t``:
        ``c + R(angle) (a cos t, b sin t)``, for plotting.

        Args:
            n: Number of points (>= 1).
            closed: If True the last point repeats the first (closed polyline).

        Returns:
            Array of shape ``(n, 2)`` in metres.
        """
        if n < 1:
            raise GeometryError(f"n must be >= 1, got {n}")
        t = np.linspace(0.0, 2.0 * math.pi, n, endpoint=closed)
        cx, cy, c, s, a, b = self._frame()
        u, v = a * np.cos(t), b * np.sin(t)
        out = np.stack([cx + c * u - s * v, cy + s * u + c * v], 1)
        if closed and n > 1:
            out[-1] = out[0]
        return out

    def shape_matrix(self) -> FloatArray:
        """The matrix ``A`` with ``(x - c)^T A (x - c) <= 1`` describing the filled ellipse.

        Returns:
            Symmetric positive-definite ``(2, 2)`` array in 1/m^2.

        Raises:
            GeometryError: For a degenerate ellipse (``b == 0``), which has no finite ``A``.
        """
        a, b = self.semi_axes_m
        if b == 0.0:
            raise GeometryError("a degenerate ellipse (b == 0) has no finite shape matrix")
        c, s = self._cos, self._sin
        rot = np.array([[c, -s], [s, c]])
        return (rot * np.array([1.0 / a**2, 1.0 / b**2])) @ rot.T

    @classmethod
    def from_shape_matrix(cls, center_m: ArrayLike, shape_matrix: ArrayLike) -> Ellipse2D:
        """Build the ellipse ``{x : (x - c)^T A (x - c) <= 1}``.

        Args:
            center_m: Centre, shape ``(2,)``, metres.
            shape_matrix: Symmetric positive-definite ``A``, shape ``(2, 2)``, 1/m^2.

        Returns:
            The ellipse (eigen-decomposition of ``A``; the smaller eigenvalue gives ``a``).
        """
        mat = np.asarray(shape_matrix, dtype=np.float64)
        if mat.shape != (2, 2) or not np.all(np.isfinite(mat)):
            raise GeometryError(f"shape_matrix must be a finite (2, 2) array, got {mat!r}")
        mat = 0.5 * (mat + mat.T)
        evals, evecs = np.linalg.eigh(mat)
        if not evals[0] > 0.0:
            raise GeometryError("shape_matrix must be positive definite")
        a, b = 1.0 / math.sqrt(evals[0]), 1.0 / math.sqrt(evals[1])
        angle = math.atan2(evecs[1, 0], evecs[0, 0])
        return cls(np.asarray(center_m, dtype=np.float64), np.array([a, max(b, 0.0)]), angle)


@dataclass(frozen=True)
class SeparationGeometry:
    """Distance between a filled ellipse and a filled circle, with the witnessing points.

    ``|nearest_on_circle_xy - nearest_on_ellipse_xy| == distance_m`` up to rounding. When the
    shapes overlap, ``distance_m == 0`` and both nearest points are the same common point.

    Attributes:
        distance_m: Separation distance in metres (>= 0).
        nearest_on_ellipse_xy: Closest point of the ellipse, shape ``(2,)``, metres.
        nearest_on_circle_xy: Closest point of the circle, shape ``(2,)``, metres.
    """

    distance_m: float
    nearest_on_ellipse_xy: FloatArray
    nearest_on_circle_xy: FloatArray

    def __post_init__(self) -> None:
        object.__setattr__(self, "distance_m", float(self.distance_m))
        for name in ("nearest_on_ellipse_xy", "nearest_on_circle_xy"):
            object.__setattr__(self, name, _readonly(_as_xy(getattr(self, name), name)))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, SeparationGeometry):
            return NotImplemented
        return (
            self.distance_m == other.distance_m
            and np.array_equal(self.nearest_on_ellipse_xy, other.nearest_on_ellipse_xy)
            and np.array_equal(self.nearest_on_circle_xy, other.nearest_on_circle_xy)
        )

    def __hash__(self) -> int:
        return hash(
            (
                self.distance_m,
                *self.nearest_on_ellipse_xy.tolist(),
                *self.nearest_on_circle_xy.tolist(),
            )
        )

    @property
    def overlapping(self) -> bool:
        """True when the ellipse and the circle intersect (``distance_m == 0``)."""
        return self.distance_m == 0.0


# --------------------------------------------------------------------------------------------
# Minimum-area enclosing ellipse
# --------------------------------------------------------------------------------------------


def min_area_enclosing_ellipse(
    points_xy: ArrayLike, tol: float = 1e-7, max_iter: int = 1000
) -> Ellipse2D:
    """Minimum-area enclosing (Löwner-John) ellipse of a planar point set.

    Algorithm (:func:`safety_sim.sensing.fit.fit_ellipse`):
        1. Normalise: translate to the bounding-box centre, rotate to the principal axes
           (covariance) and scale each axis by its extent. The Löwner-John ellipse is affinely
           equivariant, so this only improves conditioning (thin sets stay well conditioned).
        2. Convex hull (:func:`safety_sim.sensing.hull.convex_hull`): the maximum of the convex
           ``g`` below is always attained at hull vertices, so the fit needs no other points (a
           camera frame's ~15 k footprint points have ~1 k hull vertices).
        3. Khachiyan's algorithm in the Todd-Yildirim form with away/drop steps, accelerated by
           Newton re-optimisation of the weights on the core set
           (:func:`safety_sim.sensing.mvee.mvee_weights`):
           weights ``u`` on the unit simplex, lifted points ``q_i = (x_i, 1)``,
           ``M(u) = sum_i u_i q_i q_i^T``, ``g_i = q_i^T M(u)^{-1} q_i``. Convergence
           criterion: ``max_i g_i <= 3 (1 + tol)``, i.e. every point satisfies
           ``(x - c)^T A (x - c) <= 1 + 1.5 tol`` for ``c = X u``,
           ``A = (X diag(u) X^T - c c^T)^{-1} / 2``; the area of the rescaled ellipse is then
           within a factor of about ``1 + 1.5 tol`` of the optimum.
        4. Safety: Khachiyan's ellipse need not contain every point, so it is rescaled about
           its centre by the minimal factor for which :meth:`Ellipse2D.contains` with
           ``tol=0`` holds for *every input point* (not only the hull vertices), plus a few ulp
           if rounding requires it.

    Typical run time is about 0.1 ms for 5000 points (compiled kernels).

    Degenerate inputs (documented behaviour):
        * N = 1, or all points identical: the point ellipse ``a = b = 0`` at that point.
        * N = 2, or collinear points (extent across the principal axis <= 1e-10 of the extent
          along it): the segment between the extreme points, i.e. centre at its midpoint, ``a``
          = half its length, ``b = 0``. If points lie off that line (rounding, or a width
          below the threshold) by up to ``h``, ``b`` becomes a tiny positive value (about
          ``a^(1/3) h^(2/3)``) and ``a`` grows by the relative amount ``(h / a)^(2/3)``, so
          that containment still holds exactly. The area is then not minimal (but tiny).

    Args:
        points_xy: Points, shape ``(N, 2)`` (or ``(2,)`` for one point), metres, finite, N >= 1.
        tol: Relative tolerance of the stopping criterion (> 0).
        max_iter: Maximum number of Khachiyan plus Newton steps. If reached, a
            ``RuntimeWarning`` is issued; the result still contains every point but may be
            larger than optimal.

    Returns:
        The enclosing ellipse (``a >= b >= 0``, metres).

    Raises:
        GeometryError: For an empty, non-finite or wrongly shaped input, coordinates beyond
            1e100 in magnitude, or ``tol <= 0``.
    """
    if not tol > 0.0:
        raise GeometryError(f"tol must be > 0, got {tol}")
    pts, _ = _as_points(points_xy, finite=False)  # the fit checks: one pass over the points
    if pts.shape[0] == 0:
        raise GeometryError("points_xy must contain at least one point")
    status, cx, cy, a, b, angle = fit.fit_ellipse(pts, float(tol), int(max_iter)).tolist()
    if status == fit.FIT_INVALID:
        if not np.all(np.isfinite(pts)):
            raise GeometryError("points_xy must be finite")
        raise GeometryError(f"points_xy coordinates must be at most {fit.MAX_COORD:g} in magnitude")
    if status == fit.FIT_NOT_CONVERGED:
        warnings.warn(
            f"min_area_enclosing_ellipse: no convergence to tol={tol} in {max_iter} steps; "
            "the ellipse contains every point but may be larger than optimal",
            RuntimeWarning,
            stacklevel=2,
        )
    angle = normalised_angle(angle)  # the containment pass uses Ellipse2D's cos and sin
    a, b = fit.enclose_scale(pts, np.array([cx, cy, math.cos(angle), math.sin(angle), a, b]))
    if a < 0.0:
        raise RuntimeError("could not make the enclosing ellipse contain every point")
    return Ellipse2D(np.array([cx, cy]), np.array([a, b]), angle)


# --------------------------------------------------------------------------------------------
# Distances
# --------------------------------------------------------------------------------------------


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _nearest_first_quadrant(a: float, b: float, y0: float, y1: float) -> tuple[float, float]:
    """Nearest boundary point to ``(y0, y1) >= 0`` lying outside the ellipse ``a >= b``,
    ``a > 0`` (local frame, metres).

    Eberly's bisection ("Distance from a Point to an Ellipse, an Ellipsoid, or a
    Hyperellipsoid"), written with the Lagrange parameter normalised by ``a^2`` so that it
    stays finite as ``b/a -> 0``: with ``w = y / a`` and ``beta = b / a`` the root
    ``sigma > 0`` of ``(w0 / (sigma + 1))^2 + (beta w1 / (sigma + beta^2))^2 - 1`` (strictly
    decreasing) gives ``x0 = a w0 / (sigma + 1)``, ``x1 = a beta^2 w1 / (sigma + beta^2)``.
    Bisected until two neighbouring doubles remain (~60 steps).
    """
    if b == 0.0:
        return min(y0, a), 0.0
    if y1 == 0.0:
        return a, 0.0
    if y0 == 0.0:
        return 0.0, b
    w0, beta = y0 / a, b / a
    bw1, beta2 = beta * (y1 / a), beta * beta
    lo = max(max(0.0, w0 - 1.0), bw1 - beta2)
    hi = max(np.sqrt(w0 * w0 + bw1 * bw1) - beta2, lo)
    sig = 0.5 * (lo + hi)
    for _ in range(_MAX_BISECTIONS):
        sig = 0.5 * (lo + hi)
        if sig == lo or sig == hi:  # noqa: SIM109 - a tuple is slower in numba
            break
        r0, r1 = w0 / (sig + 1.0), bw1 / (sig + beta2)
        f = r0 * r0 + r1 * r1 - 1.0
        if f > 0.0:
            lo = sig
        elif f < 0.0:
            hi = sig
        else:
            break
    return a * w0 / (sig + 1.0), a * beta * bw1 / (sig + beta2)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _nearest_points(
    pts: FloatArray, cx: float, cy: float, c: float, s: float, a: float, b: float
) -> tuple[FloatArray, FloatArray]:
    """Distances (N,) [m] from points (N, 2) to the filled ellipse of
    :func:`safety_sim.sensing.fit.radii_sq`'s parameters, and the nearest points (N, 2) [m]:
    points inside are their own; outside ones are mirrored to the first quadrant of the local
    frame, solved there and mirrored back (the point ``a == 0``: its centre)."""
    u, v, q, _ = fit.radii_sq(pts, cx, cy, c, s, a, b)
    dist = np.zeros(pts.shape[0])
    nearest = pts.copy()
    for i in range(pts.shape[0]):
        if not q[i] > 1.0:
            continue
        x0 = x1 = 0.0
        if a > 0.0:
            x0, x1 = _nearest_first_quadrant(a, b, abs(u[i]), abs(v[i]))
            x0, x1 = np.copysign(x0, u[i]), np.copysign(x1, v[i])
        du, dv = u[i] - x0, v[i] - x1
        dist[i] = np.sqrt(du * du + dv * dv)
        nearest[i, 0], nearest[i, 1] = cx + c * x0 - s * x1, cy + s * x0 + c * x1
    return dist, nearest


def point_ellipse_distance(
    point_xy: ArrayLike, ellipse: Ellipse2D
) -> tuple[float, FloatArray] | tuple[FloatArray, FloatArray]:
    """Exact Euclidean distance from point(s) to a filled ellipse, and the nearest point(s).

    Points inside the ellipse or on its boundary (the exact test of
    :meth:`Ellipse2D.contains` with ``tol=0``) are at distance 0 and are their own nearest
    point. For outside points the nearest boundary point is found by Eberly's robust bisection
    (:func:`_nearest_first_quadrant`), run to adjacent doubles, so the result is exact up
    to rounding (no sampling). Points on the axes and flat ellipses (``b -> 0``, including the
    segment ``b == 0`` and the point ``a == b == 0``) are handled exactly.

    Args:
        point_xy: One point, shape ``(2,)``, or a batch, shape ``(N, 2)``, metres.
        ellipse: The ellipse.

    Returns:
        ``(distance_m, nearest_point_xy)``: a ``float`` and a ``(2,)`` array for a single point,
        or arrays of shapes ``(N,)`` and ``(N, 2)`` for a batch.
    """
    pts, single = _as_points(point_xy, "point_xy")
    dist, nearest = _nearest_points(pts, *ellipse._frame())
    if single:
        return float(dist[0]), nearest[0]
    return dist, nearest


def ellipse_circle_distance(
    ellipse: Ellipse2D, circle_center_xy: ArrayLike, circle_radius_m: float
) -> SeparationGeometry:
    """Distance between a filled ellipse and a filled circle (disc).

    ``d_s = max(0, dist(circle_center, ellipse) - r)``, which is exact for a disc. When the
    shapes overlap (including the circle centre lying inside the ellipse) ``d_s = 0`` and both
    nearest points are the ellipse point nearest to the circle centre (the centre itself when it
    is inside the ellipse), which lies in both shapes. Otherwise the nearest circle point is on
    the segment from the circle centre to the nearest ellipse point, at distance ``r``.

    Args:
        ellipse: The (human) ellipse.
        circle_center_xy: Circle centre, shape ``(2,)``, metres.
        circle_radius_m: Circle radius in metres (finite, >= 0).

    Returns:
        The separation distance and the two witnessing points.
    """
    center = _as_xy(circle_center_xy, "circle_center_xy")
    radius = float(circle_radius_m)
    if not (math.isfinite(radius) and radius >= 0.0):
        raise GeometryError(f"circle_radius_m must be finite and >= 0, got {circle_radius_m}")
    d_center, on_ellipse = point_ellipse_distance(center, ellipse)
    d_center = float(d_center)
    if d_center <= radius:
        return SeparationGeometry(0.0, on_ellipse, on_ellipse.copy())
    on_circle = center + (radius / d_center) * (on_ellipse - center)
    return SeparationGeometry(d_center - radius, on_ellipse, on_circle)
