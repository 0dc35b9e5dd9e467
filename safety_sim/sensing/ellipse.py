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
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import ConvexHull, QhullError

from safety_sim.errors import SafetySimError

__all__ = [
    "Ellipse2D",
    "GeometryError",
    "SeparationGeometry",
    "ellipse_circle_distance",
    "min_area_enclosing_ellipse",
    "point_ellipse_distance",
]

FloatArray = NDArray[np.float64]

# Point sets whose extent across the principal axis is at most this fraction of the extent along
# it are treated as collinear (their Löwner-John ellipse is a segment, area 0).
_COLLINEAR_REL = 1e-9
# Point sets larger than this are pre-filtered (Akl-Toussaint octagon) before Qhull.
_PREFILTER_MIN_POINTS = 64
# Bisection on a bracket of doubles halves it until two neighbouring doubles remain; 1100 steps
# cover the full exponent range (53 mantissa bits + 1074 binades) even for roots near 0.
_MAX_BISECTIONS = 1100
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


def _readonly(arr: FloatArray) -> FloatArray:
    arr.setflags(write=False)
    return arr


def _normalised_radius_sq(u: FloatArray, v: FloatArray, a: float, b: float) -> FloatArray:
    """``(u/a)^2 + (v/b)^2`` with the degenerate conventions ``0/0 = 0`` and ``x/0 = inf``."""
    with np.errstate(divide="ignore", invalid="ignore"):
        tu = np.where(u == 0.0, 0.0, np.square(u / a))
        tv = np.where(v == 0.0, 0.0, np.square(v / b))
    return tu + tv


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

    def __post_init__(self) -> None:
        center = _as_xy(self.center_m, "center_m")
        axes = _as_xy(self.semi_axes_m, "semi_axes_m")
        if not axes[0] >= axes[1] >= 0.0:
            raise GeometryError(f"semi_axes_m must satisfy a >= b >= 0, got {axes.tolist()}")
        angle = float(self.angle_rad)
        if not math.isfinite(angle):
            raise GeometryError(f"angle_rad must be finite, got {angle}")
        if not -math.pi / 2 <= angle < math.pi / 2:
            angle = (angle + math.pi / 2) % math.pi - math.pi / 2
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
        c, s = self._cos, self._sin  # type: ignore[attr-defined]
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
        t = np.linspace(0.0, 2.0 * math.pi, n, endpoint=closed)
        a, b = self.semi_axes_m
        u, v = a * np.cos(t), b * np.sin(t)
        c, s = self._cos, self._sin  # type: ignore[attr-defined]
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
        c, s = self._cos, self._sin  # type: ignore[attr-defined]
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


def _octagon_prefilter(pts: FloatArray) -> FloatArray:
    """Drop points strictly inside the octagon of extreme points (Akl-Toussaint heuristic).

    ``pts`` must be O(1)-scaled. Points strictly inside a polygon spanned by input points
    cannot be hull vertices; a margin keeps rounding from discarding a hull vertex (and the
    final containment pass checks every input point anyway).
    """
    r = math.sqrt(0.5)
    dirs = np.array([[1.0, r, 0.0, -r, -1.0, -r, 0.0, r], [0.0, r, 1.0, r, 0.0, -r, -1.0, -r]])
    idx = np.argmax(pts @ dirs, axis=0)  # extreme points in counter-clockwise order
    keep_idx = [int(idx[0])]
    for i in idx[1:]:
        if i != keep_idx[-1]:
            keep_idx.append(int(i))
    if len(keep_idx) > 1 and keep_idx[-1] == keep_idx[0]:
        keep_idx.pop()
    if len(keep_idx) < 3:
        return pts
    poly = pts[keep_idx]
    edges = np.roll(poly, -1, axis=0) - poly
    rel_x = pts[:, 0][None, :] - poly[:, 0][:, None]
    rel_y = pts[:, 1][None, :] - poly[:, 1][:, None]
    cross = edges[:, 0][:, None] * rel_y - edges[:, 1][:, None] * rel_x
    strictly_inside = np.all(cross > 1e-9, axis=0)
    return pts[~strictly_inside]


def _det3(m: FloatArray) -> float:
    """Determinant of a 3x3 matrix (cofactor expansion; cheaper than LAPACK for one 3x3)."""
    (a, b, c), (d, e, f), (g, h, i) = m.tolist()
    return a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)


def _reoptimise_on_support(
    lifted: FloatArray, support: NDArray[np.intp], u: FloatArray, max_steps: int
) -> tuple[NDArray[np.intp], FloatArray, int]:
    """Maximise ``log det M(u)`` over weights on ``support`` only (fully corrective step).

    Damped Newton on the simplex face: with ``G = Q^T M^{-1} Q`` (``Q`` the lifted support
    points), gradient ``g = diag(G)`` and Hessian ``-(G * G)``, the step ``d`` solves the
    bordered system ``[[G*G, 1], [1^T, 0]] [d; lam] = [g; 0]``. Steps are limited by a ratio
    test (weights reaching 0 are dropped: the away/drop steps of Todd-Yildirim) and an Armijo
    back-tracking line search. Stops when the Newton decrement ``g^T d`` is below 1e-14.

    Returns:
        ``(support, u, newton_steps)`` with all returned weights > 0 and summing to 1.
    """
    steps = 0
    while steps < max_steps:
        qs = lifted[:, support]
        m = support.size
        mat = (qs * u) @ qs.T
        gram = qs.T @ np.linalg.solve(mat, qs)
        g = np.diagonal(gram)
        kkt = np.zeros((m + 1, m + 1))
        kkt[:m, :m] = gram * gram
        kkt[m, :m] = 1.0
        kkt[:m, m] = 1.0
        rhs = np.zeros(m + 1)
        rhs[:m] = g
        try:
            d = np.linalg.solve(kkt, rhs)[:m]
        except np.linalg.LinAlgError:
            d = np.linalg.lstsq(kkt, rhs, rcond=None)[0][:m]
        decrement = float(g @ d)
        if not (decrement > 1e-14 and np.all(np.isfinite(d))):
            break
        steps += 1
        ratios = np.where(d < 0.0, u / np.maximum(-d, 1e-300), np.inf)
        alpha_max = float(ratios.min())
        alpha = min(1.0, alpha_max)
        f0 = math.log(_det3(mat))
        while True:
            trial = u + alpha * d
            if alpha == alpha_max:
                trial[ratios <= alpha_max] = 0.0
            trial = np.maximum(trial, 0.0)
            det = _det3((qs * trial) @ qs.T)
            if det > 0.0 and math.log(det) >= f0 + 0.1 * alpha * decrement:
                break
            alpha *= 0.5
            if alpha < 1e-12:
                return support, u, steps
        keep = trial > 0.0
        support, u = support[keep], trial[keep] / trial[keep].sum()
    return support, u, steps


def _mvee_weights(verts: FloatArray, tol: float, max_iter: int) -> tuple[FloatArray, int, bool]:
    """Khachiyan / Todd-Yildirim with fully corrective Newton re-optimisation on the core set.

    Dual problem: maximise ``log det M(u)``, ``M(u) = sum_i u_i q_i q_i^T`` over the unit
    simplex, with lifted points ``q_i = (x_i, 1)``. Each outer iteration (i) re-optimises the
    weights on the current support (:func:`_reoptimise_on_support`, which also performs the
    away/drop steps), (ii) evaluates ``g_i = q_i^T M(u)^{-1} q_i`` for every point and stops
    when ``max_i g_i <= n (1 + tol)`` with ``n = 3``, else (iii) takes Khachiyan's exact
    line-search step toward the most violating point ``j`` (step ``(g_j - n) / (n (g_j - 1))``),
    adding it to the support. Every step increases ``log det M``, so supports never repeat.

    Args:
        verts: ``(K, 2)`` well-scaled points (hull vertices), K >= 3, affinely spanning.
        tol: Relative tolerance ``epsilon`` of the stopping criterion.
        max_iter: Maximum number of steps (Khachiyan steps plus Newton steps).

    Returns:
        ``(u, steps, converged)`` with ``u`` of shape ``(K,)``.
    """
    k = verts.shape[0]
    n = 3.0
    lifted = np.empty((3, k))
    lifted[:2] = verts.T
    lifted[2] = 1.0
    # Initial core set: the extremes along the first axis and the farthest point on each side
    # of the line through them (affinely spanning for a non-degenerate hull).
    i0, i1 = int(np.argmin(verts[:, 0])), int(np.argmax(verts[:, 0]))
    edge = verts[i1] - verts[i0]
    side = edge[0] * (verts[:, 1] - verts[i0, 1]) - edge[1] * (verts[:, 0] - verts[i0, 0])
    support = np.unique(np.array([i0, i1, int(np.argmin(side)), int(np.argmax(side))]))
    u = np.full(support.size, 1.0 / support.size)
    threshold = n * (1.0 + tol)
    steps = 0
    while True:
        support, u, used = _reoptimise_on_support(lifted, support, u, max(max_iter - steps, 1))
        steps += used
        qs = lifted[:, support]
        g = np.einsum("ij,ij->j", lifted, np.linalg.solve((qs * u) @ qs.T, lifted))
        j = int(np.argmax(g))
        g_j = float(g[j])
        if g_j <= threshold or steps >= max_iter:
            break
        steps += 1
        lam = (g_j - n) / (n * (g_j - 1.0))
        u = u * (1.0 - lam)
        pos = np.flatnonzero(support == j)
        if pos.size:
            u[pos[0]] += lam
        else:
            support = np.append(support, j)
            u = np.append(u, lam)
    full = np.zeros(k)
    full[support] = u
    return full, steps, g_j <= threshold


def _axes_from_factor(h: FloatArray, det: float) -> tuple[float, float, float]:
    """Semi-axes and angle of ``{H z : |z| <= 1}`` (closed-form 2x2 SVD).

    ``det = |det H|`` is passed separately so that it can be computed as a product without
    cancellation; the small singular value is then ``det / sigma_1`` to full relative accuracy.
    """
    fro2 = float(np.sum(h * h))
    disc = math.sqrt(max((fro2 - 2.0 * det) * (fro2 + 2.0 * det), 0.0))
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
    (``tol=0``); rounding is absorbed by a few ulp-sized extra enlargements. A segment
    (``b == 0``) that misses points off its line by ``h`` (rounding, or a genuinely tiny
    width) is replaced by an ellipse around the ``2a0 x 2h`` rectangle with ``a = a0 (1 + d)``,
    ``b = h / sqrt(1 - (1 + d)^-2)`` and ``d = (h / a0)^(2/3)``, which lengthens it negligibly.
    """
    ell = Ellipse2D(center, np.array([a, b]), angle)
    u, v = ell._local(pts)
    if b == 0.0:
        h = float(np.max(np.abs(v)))
        m = float(np.max(np.abs(u)))
        a0 = max(a, m)
        if a0 == 0.0:
            # All points at the centre (q == 0) or only off the (meaningless) axis direction.
            a = b = h
        elif h > 0.0:
            d = max((h / a0) ** (2.0 / 3.0), 4.0 * _EPS)
            a, b = a0 * (1.0 + d), h / math.sqrt(1.0 - (1.0 + d) ** -2)
            if b > a:
                a = b = math.hypot(a0, h)
        else:
            a = a0
        ell = Ellipse2D(center, np.array([a, b]), ell.angle_rad)
        u, v = ell._local(pts)
    q = float(np.max(_normalised_radius_sq(u, v, a, b)))
    if q > 0.0 and math.isfinite(q):
        f = math.sqrt(q)
        a, b = a * f, b * f
    for attempt in range(1, 64):
        ell = Ellipse2D(center, np.array([a, b]), ell.angle_rad)
        u, v = ell._local(pts)
        q = float(np.max(_normalised_radius_sq(u, v, a, b)))
        if q <= 1.0:
            return ell
        f = math.sqrt(q) * (1.0 + attempt * _EPS) if math.isfinite(q) else 1.0 + attempt * _EPS
        a, b = a * f, b * f
    raise RuntimeError("could not make the enclosing ellipse contain every point")  # unreachable


def min_area_enclosing_ellipse(
    points_xy: ArrayLike, tol: float = 1e-7, max_iter: int = 20_000
) -> Ellipse2D:
    """Minimum-area enclosing (Löwner-John) ellipse of a planar point set.

    Algorithm:
        1. Normalise: translate to the bounding-box centre, rotate to the principal axes
           (covariance) and scale each axis by its extent. The Löwner-John ellipse is affinely
           equivariant, so this only improves conditioning (thin sets stay well conditioned).
        2. Convex hull (Akl-Toussaint octagon pre-filter for N > 64, then Qhull); only hull
           vertices can touch the ellipse.
        3. Khachiyan's algorithm with Todd-Yildirim away/drop steps (Wolfe-Atwood) on the hull
           vertices ``x_i``: weights ``u`` on the simplex, lifted points ``q_i = (x_i, 1)``,
           ``M(u) = sum_i u_i q_i q_i^T``, ``g_i = q_i^T M(u)^{-1} q_i`` (Sherman-Morrison
           rank-one updates, refreshed every 64 steps). Convergence criterion:
           ``max_i g_i <= 3 (1 + tol)``, i.e. every vertex satisfies
           ``(x - c)^T A (x - c) <= 1 + 1.5 tol`` for ``c = X u``,
           ``A = (X diag(u) X^T - c c^T)^{-1} / 2``; the resulting area is within a factor of
           about ``1 + 1.5 tol`` of the optimum.
        4. Safety: Khachiyan's ellipse need not contain every point, so it is rescaled about
           its centre by the minimal factor for which :meth:`Ellipse2D.contains` with
           ``tol=0`` holds for *every input point* (not only the hull vertices), plus a few ulp
           if rounding requires it.

    Degenerate inputs (documented behaviour):
        * N = 1, or all points identical: the point ellipse ``a = b = 0`` at that point.
        * N = 2, or collinear points (extent across the principal axis <= 1e-9 of the extent
          along it, or a flat Qhull hull): the segment between the extreme points, i.e. centre
          at its midpoint, ``a`` = half its length, ``b = 0``. If points lie off that line
          (rounding, or a width below the threshold) ``b`` becomes a tiny positive value
          (about ``a^(1/3) h^(2/3)`` for an off-line distance ``h``) and ``a`` grows by the
          relative amount ``(h / a)^(2/3)``, so that containment still holds exactly.

    Args:
        points_xy: Points, shape ``(N, 2)`` (or ``(2,)`` for one point), metres, finite, N >= 1.
        tol: Relative tolerance of the Khachiyan stopping criterion (> 0).
        max_iter: Maximum number of Khachiyan/away steps. If reached, a ``RuntimeWarning`` is
            issued; the result still contains every point but may be slightly larger than
            optimal.

    Returns:
        The enclosing ellipse (``a >= b >= 0``, metres).

    Raises:
        GeometryError: For an empty, non-finite or wrongly shaped input or ``tol <= 0``.
    """
    if not tol > 0.0:
        raise GeometryError(f"tol must be > 0, got {tol}")
    pts, _ = _as_points(points_xy)
    if pts.shape[0] == 0:
        raise GeometryError("points_xy must contain at least one point")
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    origin = 0.5 * (lo + hi)
    half = 0.5 * (hi - lo)
    scale = float(max(half[0], half[1]))
    if scale == 0.0:
        return _enclose_all(pts, origin, 0.0, 0.0, 0.0)

    x = (pts - origin) / scale  # in [-1, 1]^2
    xc = x - x.mean(axis=0)
    c00, c11 = float(xc[:, 0] @ xc[:, 0]), float(xc[:, 1] @ xc[:, 1])
    c01 = float(xc[:, 0] @ xc[:, 1])
    theta = 0.5 * math.atan2(2.0 * c01, c00 - c11)
    cos_t, sin_t = math.cos(theta), math.sin(theta)
    loc_u = x[:, 0] * cos_t + x[:, 1] * sin_t
    loc_v = x[:, 1] * cos_t - x[:, 0] * sin_t
    u_lo, u_hi, v_lo, v_hi = loc_u.min(), loc_u.max(), loc_v.min(), loc_v.max()
    mid = np.array([0.5 * (u_lo + u_hi), 0.5 * (v_lo + v_hi)])
    ext = np.array([0.5 * (u_hi - u_lo), 0.5 * (v_hi - v_lo)])

    def to_world(local: FloatArray) -> FloatArray:
        return origin + scale * np.array(
            [cos_t * local[0] - sin_t * local[1], sin_t * local[0] + cos_t * local[1]]
        )

    def segment() -> Ellipse2D:
        major = 0 if ext[0] >= ext[1] else 1
        angle = theta + (0.0 if major == 0 else math.pi / 2)
        return _enclose_all(pts, to_world(mid), scale * float(ext[major]), 0.0, angle)

    if pts.shape[0] < 3 or min(ext) <= _COLLINEAR_REL * max(ext):
        return segment()

    y = (np.stack([loc_u, loc_v], axis=1) - mid) / ext  # principal frame, in [-1, 1]^2
    cand = _octagon_prefilter(y) if y.shape[0] > _PREFILTER_MIN_POINTS else y
    try:
        verts = cand[ConvexHull(cand).vertices]
    except QhullError:
        return segment()

    u, iterations, converged = _mvee_weights(verts, tol, max_iter)
    if not converged:
        warnings.warn(
            f"min_area_enclosing_ellipse: no convergence to tol={tol} in {iterations} steps; "
            "the ellipse contains every point but may be larger than optimal",
            RuntimeWarning,
            stacklevel=2,
        )
    c_y = verts.T @ u
    d = verts - c_y
    sigma = (d.T * u) @ d
    factor = np.linalg.cholesky(2.0 * sigma)  # ellipse = {c_y + factor @ z : |z| <= 1}
    h = scale * (ext[:, None] * factor)  # same ellipse in the unscaled principal frame
    det = scale * scale * float(ext[0] * ext[1] * factor[0, 0] * factor[1, 1])
    a, b, angle_local = _axes_from_factor(h, det)
    center = to_world(mid + ext * c_y)
    return _enclose_all(pts, center, a, b, theta + angle_local)


# --------------------------------------------------------------------------------------------
# Distances
# --------------------------------------------------------------------------------------------


def _nearest_first_quadrant(a: float, b: float, y0: float, y1: float) -> tuple[float, float]:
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
    hi = max(math.hypot(w0, bw1) - beta2, lo)
    sig = 0.5 * (lo + hi)
    for _ in range(_MAX_BISECTIONS):
        sig = 0.5 * (lo + hi)
        if sig == lo or sig == hi:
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
    hi = np.maximum(np.hypot(w0, bw1) - beta2, lo)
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
    a, b = float(ellipse.semi_axes_m[0]), float(ellipse.semi_axes_m[1])
    u, v = ellipse._local(pts)
    outside = _normalised_radius_sq(u, v, a, b) > 1.0
    c, s = ellipse._cos, ellipse._sin  # type: ignore[attr-defined]
    cx, cy = float(ellipse.center_m[0]), float(ellipse.center_m[1])
    if single:
        if not outside[0]:
            return 0.0, pts[0].copy()
        uu, vv = float(u[0]), float(v[0])
        if a == 0.0:
            x0 = x1 = 0.0
        else:
            x0, x1 = _nearest_first_quadrant(a, b, abs(uu), abs(vv))
            x0, x1 = math.copysign(x0, uu), math.copysign(x1, vv)
        nearest = np.array([cx + c * x0 - s * x1, cy + s * x0 + c * x1])
        return math.hypot(uu - x0, vv - x1), nearest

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
        dist[idx] = np.hypot(uo - x0, vo - x1)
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
