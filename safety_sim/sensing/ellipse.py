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

import numpy as np
from numpy.typing import ArrayLike, NDArray

from safety_sim.errors import SafetySimError
from safety_sim.sensing import kernels
from safety_sim.sensing.kernels import mvee_weights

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

# Point sets whose extent across the principal axis is at most this fraction of the extent along
# it are treated as collinear (their Löwner-John ellipse is a segment, area 0).
_COLLINEAR_REL = 1e-10
# Coordinates beyond this magnitude (metres!) are rejected: squares of them would overflow.
_MAX_COORD = 1e100
# Bisection on a bracket of doubles halves it until two neighbouring doubles remain; 1100 steps
# cover the full exponent range (53 mantissa bits + 1074 binades) even for roots near 0.
_MAX_BISECTIONS = 1100
# Newton re-optimisation is used on supports up to this size (the optimum needs at most 5).
_NEWTON_MAX_SUPPORT = 12
_EPS = float(np.finfo(np.float64).eps)


class GeometryError(SafetySimError, ValueError):
    """Invalid geometric input: wrong shape, non-finite values or inconsistent axes."""


def _as_points(points: ArrayLike, name: str = "points_xy") -> tuple[FloatArray, bool]:
    """Return ``points`` as a finite ``(N, 2)`` float64 array and whether it was one ``(2,)``."""
    arr = np.asarray(points, dtype=np.float64)
    single = arr.ndim == 1
    if single:
        if arr.shape != (2,):
            raise GeometryError(f"{name} must have shape (2,) or (N, 2), got {arr.shape}")
        arr = arr.reshape(1, 2)
    elif arr.ndim != 2 or arr.shape[1] != 2:
        raise GeometryError(f"{name} must have shape (2,) or (N, 2), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise GeometryError(f"{name} must be finite")
    return arr, single


def _as_xy(point: ArrayLike, name: str) -> FloatArray:
    """Return ``point`` as a finite ``(2,)`` float64 array (a fresh copy)."""
    arr = np.array(point, dtype=np.float64)
    if arr.shape != (2,) or not np.all(np.isfinite(arr)):
        raise GeometryError(f"{name} must be a finite array of shape (2,), got {arr!r}")
    return arr


# cos and sin of boundary()'s parametric angles per (n, closed): the same values every call.
_BOUNDARY_TRIG: dict[tuple[int, bool], tuple[FloatArray, FloatArray]] = {}


def _readonly(arr: FloatArray) -> FloatArray:
    arr.setflags(write=False)
    return arr


def _normalised_radius_sq(u: FloatArray, v: FloatArray, a: float, b: float) -> FloatArray:
    """``(u/a)^2 + (v/b)^2`` with the degenerate conventions ``0/0 = 0`` and ``x/0 = inf``."""
    if a > 0.0 and b > 0.0:  # same values as the general branch, without its overhead
        return np.square(u / a) + np.square(v / b)
    with np.errstate(divide="ignore", invalid="ignore"):
        tu = np.where(u == 0.0, 0.0, np.square(u / a))
        tv = np.where(v == 0.0, 0.0, np.square(v / b))
    return tu + tv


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

    @classmethod
    def _checked_floats(cls, cx: float, cy: float, a: float, b: float, angle: float) -> Ellipse2D:
        """``Ellipse2D((cx, cy), (a, b), angle)`` from Python floats (the fit kernels' output)
        without the array conversions: the same checks, the same stored values."""
        finite = math.isfinite(cx) and math.isfinite(cy) and math.isfinite(a)
        if not (finite and math.isfinite(b) and math.isfinite(angle) and a >= b >= 0.0):
            return cls(np.array([cx, cy]), np.array([a, b]), angle)  # raises as documented
        angle = normalised_angle(angle)
        ellipse = object.__new__(cls)
        values = (
            ("center_m", _readonly(np.array([cx, cy]))),
            ("semi_axes_m", _readonly(np.array([a, b]))),
            ("angle_rad", angle),
            ("_cos", math.cos(angle)),
            ("_sin", math.sin(angle)),
        )
        for name, value in values:
            object.__setattr__(ellipse, name, value)
        return ellipse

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

    def to_local(self, points_xy: ArrayLike) -> FloatArray:
        """Coordinates ``(u, v)`` of points in the ellipse frame (major axis along ``u``).

        Args:
            points_xy: World points, shape ``(2,)`` or ``(N, 2)``, metres.

        Returns:
            Local coordinates in metres, same shape as the input.
        """
        pts, single = _as_points(points_xy)
        u, v = self._local(pts)
        out = np.stack([u, v], axis=1)
        return out[0] if single else out

    def _local(self, pts: FloatArray) -> tuple[FloatArray, FloatArray]:
        c, s = self._cos, self._sin
        dx = pts[:, 0] - self.center_m[0]
        dy = pts[:, 1] - self.center_m[1]
        return dx * c + dy * s, dy * c - dx * s

    def contains(self, points_xy: ArrayLike, tol: float = 1e-9) -> bool | NDArray[np.bool_]:
        """Vectorised point-in-ellipse test (boundary counts as inside).

        A point is accepted when it lies in the ellipse with both semi-axes enlarged by ``tol``;
        every accepted point is therefore within ``tol`` metres of this ellipse. ``tol=0`` is
        the exact floating-point test (which degenerate ellipses with ``b == 0`` only pass for
        points exactly on the segment).

        Args:
            points_xy: Points, shape ``(2,)`` or ``(N, 2)``, metres.
            tol: Non-negative absolute tolerance in metres.

        Returns:
            A ``bool`` for a ``(2,)`` input, else a boolean array of shape ``(N,)``.
        """
        if not tol >= 0.0:
            raise GeometryError(f"tol must be >= 0, got {tol}")
        pts, single = _as_points(points_xy)
        u, v = self._local(pts)
        a, b = self.semi_axes_m
        inside = _normalised_radius_sq(u, v, float(a) + tol, float(b) + tol) <= 1.0
        return bool(inside[0]) if single else inside

    def boundary(self, n: int = 128, closed: bool = False) -> FloatArray:
        """Points on the boundary, evenly spaced in the parametric angle, for plotting.

        Args:
            n: Number of points (>= 1).
            closed: If True the last point repeats the first (closed polyline).

        Returns:
            Array of shape ``(n, 2)`` in metres.
        """
        if n < 1:
            raise GeometryError(f"n must be >= 1, got {n}")
        key = (int(n), bool(closed))
        trig = _BOUNDARY_TRIG.get(key)
        if trig is None:
            t = np.linspace(0.0, 2.0 * math.pi, n, endpoint=closed)
            trig = _BOUNDARY_TRIG[key] = (_readonly(np.cos(t)), _readonly(np.sin(t)))
        a, b = self.semi_axes_m.tolist()
        cx, cy = self.center_m.tolist()
        return kernels.ellipse_boundary(trig, cx, cy, a, b, self._cos, self._sin, closed)

    def _boundary_reference(self, n: int = 128, closed: bool = False) -> FloatArray:
        """:meth:`boundary` as numpy calls (the tests' reference: the same points, bit for
        bit)."""
        t = np.linspace(0.0, 2.0 * math.pi, n, endpoint=closed)
        a, b = self.semi_axes_m
        u, v = a * np.cos(t), b * np.sin(t)
        c, s = self._cos, self._sin
        out = np.stack([self.center_m[0] + c * u - s * v, self.center_m[1] + s * u + c * v], 1)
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


# The weight optimisation works on a handful of support points, where numpy's per-call overhead
# dominates: the small linear algebra below is plain Python on floats; numpy is used for the
# one O(K) operation per step (g for every candidate point).

_Moments = tuple[float, float, float, float, float, float]


def _moments(xs: list[float], ys: list[float], idx: list[int], u: list[float]) -> _Moments:
    """Entries ``(Sxx, Sxy, Syy, Sx, Sy, S1)`` of ``M(u) = sum_i u_i q_i q_i^T``."""
    sxx = sxy = syy = sx = sy = s1 = 0.0
    for i, ui in zip(idx, u, strict=True):
        x, y = xs[i], ys[i]
        ux, uy = ui * x, ui * y
        sxx += ux * x
        sxy += ux * y
        syy += uy * y
        sx += ux
        sy += uy
        s1 += ui
    return sxx, sxy, syy, sx, sy, s1


def _det_moments(m: _Moments) -> float:
    a, b, d, c, e, f = m  # M = [[a, b, c], [b, d, e], [c, e, f]]
    return a * (d * f - e * e) + b * (c * e - b * f) + c * (b * e - c * d)


def _inv_moments(m: _Moments) -> tuple[float, _Moments]:
    """Determinant of ``M`` and the entries ``(i00, i01, i11, i02, i12, i22)`` of ``M^{-1}``."""
    a, b, d, c, e, f = m
    c00, c01, c02 = d * f - e * e, c * e - b * f, b * e - c * d
    c11, c12, c22 = a * f - c * c, b * c - a * e, a * d - b * b
    det = a * c00 + b * c01 + c * c02
    if not det > 0.0:
        return det, (math.nan,) * 6
    r = 1.0 / det
    return det, (c00 * r, c01 * r, c11 * r, c02 * r, c12 * r, c22 * r)


def _newton_step(
    xs: list[float], ys: list[float], idx: list[int], u: list[float], m_inv: _Moments, det: float
) -> tuple[list[int], list[float]] | None:
    """One damped Newton step of ``f = log det M(u)`` on the simplex face of the support ``idx``.

    Gradient ``g_i = q_i^T M^{-1} q_i``, Hessian ``-(G * G)`` with ``G_ij = q_i^T M^{-1} q_j``;
    the step ``d`` solves the bordered system ``[[G*G, 1], [1^T, 0]] [d; lam] = [g; 0]``
    (``sum d = 0``). Weights that are (nearly) zero and would decrease are fixed at 0 and the
    step recomputed without them (active set); a ratio test drops weights reaching 0 and Armijo
    back-tracking ensures ascent.

    Returns:
        The new support and its weights (all > 0, summing to 1), or None when no ascent is
        possible (converged or stalled).
    """
    i00, i01, i11, i02, i12, i22 = m_inv
    m = len(idx)
    px = [xs[i] for i in idx]
    py = [ys[i] for i in idx]
    w0 = [i00 * x + i01 * y + i02 for x, y in zip(px, py, strict=True)]
    w1 = [i01 * x + i11 * y + i12 for x, y in zip(px, py, strict=True)]
    w2 = [i02 * x + i12 * y + i22 for x, y in zip(px, py, strict=True)]
    gram = [
        [px[r] * w0[s] + py[r] * w1[s] + w2[s] for s in range(m)] for r in range(m)
    ]  # symmetric up to rounding
    g = [gram[r][r] for r in range(m)]
    u = list(u)
    free = list(range(m))
    d = [0.0] * m
    while True:
        size = len(free)
        kkt = [[gram[r][s] * gram[r][s] for s in free] + [1.0] for r in free]
        kkt.append([1.0] * size + [0.0])
        rhs = np.array([g[r] for r in free] + [0.0])
        try:
            sol = np.linalg.solve(np.array(kkt), rhs).tolist()
        except np.linalg.LinAlgError:
            sol = np.linalg.lstsq(np.array(kkt), rhs, rcond=None)[0].tolist()
        # Enforce sum(d) = 0 exactly (a least-squares solution of a singular system, e.g. six
        # support points on one conic, need not satisfy it).
        shift = math.fsum(sol[:size]) / size
        d = [0.0] * m
        for r, dr in zip(free, sol, strict=False):
            d[r] = dr - shift
        decrement = math.fsum(gr * dr for gr, dr in zip(g, d, strict=True))  # = d^T (G*G) d
        if not (decrement > 1e-15 and math.isfinite(decrement)):
            return None
        blocking = [r for r in free if d[r] < 0.0 and u[r] <= 1e-9 * -d[r]]
        if not blocking:
            break
        if len(blocking) == len(free):
            return None
        for r in blocking:
            u[r] = 0.0
        free = [r for r in free if r not in blocking]
        total = math.fsum(u)
        u = [ur / total for ur in u]
        det = _det_moments(_moments(xs, ys, idx, u))
        if not det > 0.0:
            return None
    ratios = [ur / -dr if dr < 0.0 else math.inf for ur, dr in zip(u, d, strict=True)]
    alpha_max = min(ratios)
    alpha = min(1.0, alpha_max)
    f0 = math.log(det)
    while alpha > 1e-12:
        trial = [max(ur + alpha * dr, 0.0) for ur, dr in zip(u, d, strict=True)]
        if alpha == alpha_max:
            trial = [0.0 if rt <= alpha_max else t for rt, t in zip(ratios, trial, strict=True)]
        total = math.fsum(trial)
        trial = [t / total for t in trial]  # (clipping at 0 may change the sum)
        det_t = _det_moments(_moments(xs, ys, idx, trial))
        if det_t > 0.0 and math.log(det_t) >= f0 + 0.1 * alpha * decrement:
            kept = [(i, t) for i, t in zip(idx, trial, strict=True) if t > 0.0]
            return [i for i, _ in kept], [t for _, t in kept]
        alpha *= 0.5
    return None


def _mvee_weights_py(verts: FloatArray, tol: float, max_iter: int) -> tuple[FloatArray, int, bool]:
    """Khachiyan / Todd-Yildirim iterations with Newton re-optimisation on the core set.

    The readable reference of the compiled ``kernels.mvee_weights`` that the fit runs (the same
    iterates; the tests compare the two).

    Dual problem: maximise ``f(u) = log det M(u)``, ``M(u) = sum_i u_i q_i q_i^T``, over the
    unit simplex, with lifted points ``q_i = (x_i, 1)``. With ``g_i = q_i^T M(u)^{-1} q_i``,
    ``sum_i u_i g_i = n = 3`` and ``u`` is optimal iff ``max_i g_i <= n``; the iteration stops
    when ``max_i g_i <= n (1 + tol)``. Two kinds of step, each increasing ``f``:

    * Khachiyan step toward the most violating point ``j`` (exact line search,
      ``u <- (1 - lam) u + lam e_j``, ``lam = (g_j - n) / (n (g_j - 1))``); it adds ``j`` to
      the support (core set).
    * Newton step on the support (fully corrective, as in Todd-Yildirim's away steps but on
      all support weights at once), see :func:`_newton_step`; weights reaching 0 are dropped
      (the drop steps).

    Each step first tries Newton on the support plus the most violating point ``j`` (entering
    with weight 0); if that cannot increase ``u_j`` or stalls, Khachiyan's step toward ``j`` is
    taken instead. Plain first-order Khachiyan/Todd-Yildirim needs thousands of iterations for
    round point clouds (many nearly active points); this variant typically needs 5-15 steps.

    Args:
        verts: ``(2, K)`` well-scaled points (hull vertices) in columns, K >= 3, affinely
            spanning.
        tol: Relative tolerance ``epsilon`` of the stopping criterion.
        max_iter: Maximum number of steps (Khachiyan steps plus Newton steps).

    Returns:
        ``(u, steps, converged)`` with ``u`` of shape ``(K,)`` on the unit simplex.
    """
    k = verts.shape[1]
    n = 3.0
    xs, ys = verts[0].tolist(), verts[1].tolist()
    # g(x, y) = [x y 1] M^{-1} [x y 1]^T as a linear form in quadratic features.
    feats = np.empty((6, k))
    feats[0] = verts[0] * verts[0]
    feats[1] = 2.0 * verts[0] * verts[1]
    feats[2] = verts[1] * verts[1]
    feats[3] = 2.0 * verts[0]
    feats[4] = 2.0 * verts[1]
    feats[5] = 1.0
    # Initial core set: the extremes along the first axis and the farthest point on each side
    # of the line through them (affinely spanning for a non-degenerate point set).
    i0, i1 = int(np.argmin(verts[0])), int(np.argmax(verts[0]))
    ex, ey = xs[i1] - xs[i0], ys[i1] - ys[i0]
    side = ex * (verts[1] - ys[i0]) - ey * (verts[0] - xs[i0])
    support = sorted({i0, i1, int(np.argmin(side)), int(np.argmax(side))})
    u = [1.0 / len(support)] * len(support)
    threshold = n * (1.0 + tol)
    steps = 0
    while True:
        det, m_inv = _inv_moments(_moments(xs, ys, support, u))
        if not det > 0.0:  # numerically singular core set (not expected): give up safely
            return np.full(k, 1.0 / k), steps, False
        i00, i01, i11, i02, i12, i22 = m_inv
        g = np.array([i00, i01, i11, i02, i12, i22]) @ feats
        j = int(np.argmax(g))
        g_j = float(g[j])
        if g_j <= threshold or steps >= max_iter:
            break
        steps += 1
        trial_support, trial_u = (support, u) if j in support else (support + [j], u + [0.0])
        result = None
        if len(trial_support) <= _NEWTON_MAX_SUPPORT:
            result = _newton_step(xs, ys, trial_support, trial_u, m_inv, det)
        if result is not None:
            support, u = result
            continue
        # Newton could not use j (or stalled): Khachiyan's step toward j always increases f.
        lam = (g_j - n) / (n * (g_j - 1.0))
        support = trial_support
        u = [
            ui * (1.0 - lam) + (lam if i == j else 0.0)
            for i, ui in zip(support, trial_u, strict=True)
        ]
    full = np.zeros(k)
    full[support] = u
    return full, steps, g_j <= threshold


def _axes_from_factor(h: FloatArray, det: float) -> tuple[float, float, float]:
    """Semi-axes and angle of ``{H z : |z| <= 1}`` (closed-form 2x2 SVD).

    ``det = |det H|`` is passed separately so that it can be computed as a product without
    cancellation; the small singular value is then ``det / sigma_1`` to full relative accuracy.
    """
    fro2 = float(np.sum(h * h))
    disc = math.sqrt(max(fro2 - 2.0 * det, 0.0)) * math.sqrt(fro2 + 2.0 * det)
    sigma1 = math.sqrt(0.5 * (fro2 + disc))
    sigma2 = min(det / sigma1, sigma1) if sigma1 > 0.0 else 0.0
    hht = h @ h.T
    angle = 0.5 * math.atan2(2.0 * hht[0, 1], hht[0, 0] - hht[1, 1])
    return sigma1, sigma2, angle


def _enclose_all(
    pts: FloatArray, center: FloatArray, a: float, b: float, angle: float
) -> Ellipse2D:
    """Rescale the ellipse by the minimal factor so that it contains every point exactly.

    Containment is verified with the exact floating-point test of :meth:`Ellipse2D.contains`
    (``tol=0``); rounding is absorbed by ulp-sized extra enlargements. A segment (``b == 0``)
    that misses points off its line by ``h`` (rounding, or a genuinely tiny width) is replaced
    by an ellipse around the ``2 a0 x 2 h`` rectangle with ``a = a0 (1 + d)``,
    ``b = h / sqrt(1 - (1 + d)^-2)`` and ``d = (h / a0)^(2/3)``, which lengthens it negligibly.
    """
    ell = Ellipse2D(center, np.array([a, b]), angle)
    angle = ell.angle_rad  # normalised; centre and angle stay fixed
    if b == 0.0:
        u, v = ell._local(pts)
        h = float(np.max(np.abs(v)))
        a0 = max(a, float(np.max(np.abs(u))))
        if a0 == 0.0:
            a = b = h  # all points on the (then arbitrary) minor axis, or all at the centre
        elif h > 0.0:
            d = max((h / a0) ** (2.0 / 3.0), 4.0 * _EPS)
            a, b = a0 * (1.0 + d), h / math.sqrt(1.0 - (1.0 + d) ** -2)
            if b > a:
                a = b = math.hypot(a0, h)
        else:
            a = a0
    a, b = kernels.enclose_scale(
        np.ascontiguousarray(pts), np.array([*center[:2], ell._cos, ell._sin, a, b])
    )
    if a < 0.0:
        raise RuntimeError("could not make the enclosing ellipse contain every point")
    return Ellipse2D(center, np.array([a, b]), angle)


def _enclose_all_py(
    pts: FloatArray, center: FloatArray, a: float, b: float, angle: float
) -> Ellipse2D:
    """:func:`_enclose_all` in numpy: the reference of ``kernels.enclose_scale`` (tests)."""
    ell = Ellipse2D(center, np.array([a, b]), angle)
    angle = ell.angle_rad
    u, v = ell._local(pts)
    q = _normalised_radius_sq(u, v, a, b)
    q_max = float(q.max())
    if q_max == 0.0:
        return Ellipse2D(center, np.array([a, b]), angle)
    f = math.sqrt(q_max)
    a, b = a * f, b * f
    # In exact arithmetic every point now has q <= 1; only points with q close to q_max can be
    # pushed above 1 by rounding (relative error ~1e-15), so only those are re-checked.
    near = q >= q_max * (1.0 - 1e-9)
    u_near, v_near = u[near], v[near]
    for attempt in range(1, 200):
        q_near = float(_normalised_radius_sq(u_near, v_near, a, b).max())
        if q_near <= 1.0:
            return Ellipse2D(center, np.array([a, b]), angle)
        f = math.sqrt(q_near) * (1.0 + attempt * _EPS)
        a = max(a * f, math.nextafter(a, math.inf))
        b = max(b * f, math.nextafter(b, math.inf)) if b > 0.0 else 0.0
    raise RuntimeError("could not make the enclosing ellipse contain every point")  # unreachable


def min_area_enclosing_ellipse(
    points_xy: ArrayLike, tol: float = 1e-7, max_iter: int = 1000
) -> Ellipse2D:
    """Minimum-area enclosing (Löwner-John) ellipse of a planar point set.

    Algorithm:
        1. Normalise: translate to the bounding-box centre, rotate to the principal axes
           (covariance) and scale each axis by its extent. The Löwner-John ellipse is affinely
           equivariant, so this only improves conditioning (thin sets stay well conditioned).
        2. Convex hull (quickhull, ``kernels.convex_hull``): the maximum of the convex ``g``
           below is always attained at hull vertices, so the fit needs no other points (a
           camera frame's ~15 k footprint points have ~1 k hull vertices).
        3. Khachiyan's algorithm in the Todd-Yildirim form with away/drop steps, accelerated by
           Newton re-optimisation of the weights on the core set (see ``_mvee_weights_py``):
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

    Typical run time is about 0.3 ms for 5000 points (compiled kernels, ``kernels``).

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
    pts, _ = _as_points(points_xy)
    if pts.shape[0] == 0:
        raise GeometryError("points_xy must contain at least one point")
    if not float(np.max(np.abs(pts))) <= _MAX_COORD:
        raise GeometryError(f"points_xy coordinates must be at most {_MAX_COORD:g} in magnitude")
    pts = np.ascontiguousarray(pts)
    frame, y = kernels.principal_frame(pts)
    origin, scale = frame[0:2], float(frame[2])
    if scale == 0.0:
        return _enclose_all(pts, origin, 0.0, 0.0, 0.0)
    cos_t, sin_t = float(frame[4]), float(frame[5])
    theta = float(frame[10])
    rot = np.array([[cos_t, -sin_t], [sin_t, cos_t]])
    mid, ext = frame[6:8], frame[8:10]

    if pts.shape[0] < 3 or min(ext) <= _COLLINEAR_REL * max(ext):
        major = 0 if ext[0] >= ext[1] else 1
        angle = theta + (0.0 if major == 0 else math.pi / 2)
        center = origin + scale * (rot @ mid)
        return _enclose_all(pts, center, scale * float(ext[major]), 0.0, angle)

    # Only hull vertices matter (the fit's g is convex): y's columns there, the principal frame
    # scaled to [-1, 1]^2 (the frame of every point: the weights' iterates do not depend on
    # which other points there are, up to rounding).
    verts = y[:, kernels.convex_hull(pts)]
    u, steps, converged = mvee_weights(np.ascontiguousarray(verts), float(tol), int(max_iter))
    if not converged:
        warnings.warn(
            f"min_area_enclosing_ellipse: no convergence to tol={tol} in {steps} steps; "
            "the ellipse contains every point but may be larger than optimal",
            RuntimeWarning,
            stacklevel=2,
        )
    c_y = verts @ u
    d = verts - c_y[:, None]
    factor = np.linalg.cholesky(2.0 * ((d * u) @ d.T))  # ellipse = {c_y + factor z : |z| <= 1}
    h = scale * (ext[:, None] * factor)  # the same ellipse in the unscaled principal frame
    det = scale * scale * float(ext[0] * ext[1] * factor[0, 0] * factor[1, 1])
    a, b, angle_local = _axes_from_factor(h, det)
    center = origin + scale * (rot @ (mid + ext * c_y))
    return _enclose_all(pts, center, a, b, theta + angle_local)


# --------------------------------------------------------------------------------------------
# Distances
# --------------------------------------------------------------------------------------------


def _nearest_first_quadrant(a: float, b: float, y0: float, y1: float) -> tuple[float, float]:
    """:func:`_nearest_first_quadrant_py`, compiled (``kernels.nearest_first_quadrant``)."""
    return kernels.nearest_first_quadrant(a, b, y0, y1)


def _nearest_first_quadrant_py(a: float, b: float, y0: float, y1: float) -> tuple[float, float]:
    """Nearest boundary point to ``(y0, y1) >= 0`` lying strictly outside the ellipse.

    Eberly's bisection ("Distance from a Point to an Ellipse, an Ellipsoid, or a
    Hyperellipsoid"), written with the Lagrange parameter normalised by ``a^2`` so that it
    stays finite as ``b/a -> 0``: with ``w = y / a`` and ``beta = b / a`` the root
    ``sigma > 0`` of ``(w0 / (sigma + 1))^2 + (beta w1 / (sigma + beta^2))^2 - 1`` (strictly
    decreasing) gives ``x0 = a w0 / (sigma + 1)``, ``x1 = a beta^2 w1 / (sigma + beta^2)``.
    """
    if b == 0.0:
        return min(y0, a), 0.0
    if y1 == 0.0:
        return a, 0.0
    if y0 == 0.0:
        return 0.0, b
    w0, beta = y0 / a, b / a
    bw1, beta2 = beta * (y1 / a), beta * beta
    lo = max(0.0, w0 - 1.0, bw1 - beta2)
    hi = max(math.sqrt(w0 * w0 + bw1 * bw1) - beta2, lo)
    sig = 0.5 * (lo + hi)
    for _ in range(_MAX_BISECTIONS):
        sig = 0.5 * (lo + hi)
        if sig in (lo, hi):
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


def _nearest_first_quadrant_vec(
    a: float, b: float, y0: FloatArray, y1: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Vectorised :func:`_nearest_first_quadrant` (same iterates, element by element)."""
    if b == 0.0:
        return np.minimum(y0, a), np.zeros_like(y1)
    x0, x1 = np.empty_like(y0), np.empty_like(y1)
    on_major = y1 == 0.0
    on_minor = (y0 == 0.0) & ~on_major
    gen = ~(on_major | on_minor)
    x0[on_major], x1[on_major] = a, 0.0
    x0[on_minor], x1[on_minor] = 0.0, b
    beta = b / a
    beta2 = beta * beta
    w0, bw1 = y0[gen] / a, beta * (y1[gen] / a)
    lo = np.maximum(np.maximum(w0 - 1.0, bw1 - beta2), 0.0)
    hi = np.maximum(np.sqrt(w0 * w0 + bw1 * bw1) - beta2, lo)
    sig = 0.5 * (lo + hi)
    active = np.flatnonzero((sig != lo) & (sig != hi))
    for _ in range(_MAX_BISECTIONS):
        if active.size == 0:
            break
        s = sig[active]
        r0, r1 = w0[active] / (s + 1.0), bw1[active] / (s + beta2)
        f = r0 * r0 + r1 * r1 - 1.0
        lo_a = np.where(f > 0.0, s, lo[active])
        hi_a = np.where(f < 0.0, s, hi[active])
        lo[active], hi[active] = lo_a, hi_a
        new = np.where(f == 0.0, s, 0.5 * (lo_a + hi_a))
        sig[active] = new
        active = active[(f != 0.0) & (new != lo_a) & (new != hi_a)]
    x0[gen] = a * w0 / (sig + 1.0)
    x1[gen] = a * beta * bw1 / (sig + beta2)
    return x0, x1


def _point_distance_scalar(point: FloatArray, ellipse: Ellipse2D) -> tuple[float, FloatArray]:
    """:func:`point_ellipse_distance` for one point, operation for operation as the batch code."""
    a, b = ellipse.semi_axes_m.tolist()
    c, s = ellipse._cos, ellipse._sin
    cx, cy = ellipse.center_m.tolist()
    px, py = point.tolist()
    dx, dy = px - cx, py - cy
    u, v = dx * c + dy * s, dy * c - dx * s
    ru = 0.0 if u == 0.0 else (math.inf if a == 0.0 else u / a)
    rv = 0.0 if v == 0.0 else (math.inf if b == 0.0 else v / b)
    if ru * ru + rv * rv <= 1.0:
        return 0.0, point.copy()
    x0 = x1 = 0.0
    if a > 0.0:
        x0, x1 = _nearest_first_quadrant(a, b, abs(u), abs(v))
        x0, x1 = math.copysign(x0, u), math.copysign(x1, v)
    du, dv = u - x0, v - x1
    return math.sqrt(du * du + dv * dv), np.array([cx + c * x0 - s * x1, cy + s * x0 + c * x1])


def point_ellipse_distance(
    point_xy: ArrayLike, ellipse: Ellipse2D
) -> tuple[float, FloatArray] | tuple[FloatArray, FloatArray]:
    """Exact Euclidean distance from point(s) to a filled ellipse, and the nearest point(s).

    Points inside the ellipse or on its boundary (the exact test of
    :meth:`Ellipse2D.contains` with ``tol=0``) are at distance 0 and are their own nearest
    point. For outside points the nearest boundary point is found by Eberly's robust bisection
    (see :func:`_nearest_first_quadrant`), run to adjacent doubles, so the result is exact up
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
    if single:
        return _point_distance_scalar(pts[0], ellipse)
    a, b = ellipse.semi_axes_m.tolist()
    c, s = ellipse._cos, ellipse._sin
    cx, cy = ellipse.center_m.tolist()
    u, v = ellipse._local(pts)
    outside = _normalised_radius_sq(u, v, a, b) > 1.0
    dist = np.zeros(pts.shape[0])
    nearest = pts.copy()
    idx = np.flatnonzero(outside)
    if idx.size:
        uo, vo = u[idx], v[idx]
        if a == 0.0:
            x0, x1 = np.zeros_like(uo), np.zeros_like(vo)
        else:
            x0, x1 = _nearest_first_quadrant_vec(a, b, np.abs(uo), np.abs(vo))
            x0, x1 = np.copysign(x0, uo), np.copysign(x1, vo)
        du, dv = uo - x0, vo - x1
        dist[idx] = np.sqrt(du * du + dv * dv)
        nearest[idx, 0] = cx + c * x0 - s * x1
        nearest[idx, 1] = cy + s * x0 + c * x1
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
