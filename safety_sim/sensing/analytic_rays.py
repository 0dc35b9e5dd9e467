"""Analytic ray casting of MuJoCo primitives (plane, sphere, capsule, box), vectorised in numpy.

Why: ``mj_multiRay`` spends 0.1-0.25 us per ray, mostly on per-ray bookkeeping (two atan2 and a
bounding-sphere test per body, whatever the geom groups) rather than on the intersection maths,
so a human-only depth frame (10-20 k rays) costs several ms. For the rays of a pinhole camera the
dot product of a pixel ray ``d = (x_n, y_n, -1)`` (camera frame) with any fixed vector ``q`` is an
outer sum, ``x_n[u] q_x + (y_n[v] q_y - q_z)``: over a pixel rectangle it is one numpy operation.
Every primitive test reduces to a few such dot products plus element-wise arithmetic on the
rectangle the geom can be seen in, and all capsules of a frame share one batch of that arithmetic.

Distances are in units of the (non-normalised) ray vector, as ``mj_multiRay`` returns them; for the
camera rays that is the depth along the optical axis. A miss is NaN in the kernels.

What is reproduced of ``mj_multiRay`` (MuJoCo 4.0.1; ``tests/test_analytic_rays.py`` checks it):

- a geom is skipped when its body is ``bodyexclude``, its rgba (or its material's) alpha is 0 or
  its group is off (``flg_static`` = 1: static geoms are seen);
- the geoms of a body that has a bounding-volume hierarchy (``body_bvhadr != -1``: the bodies with
  a collidable geom, e.g. the world with its floor) are skipped whole when
  ``|geom_xpos - pnt| > cutoff + geom_rbound``; the geoms of other bodies never are, so their hits
  beyond the cutoff are still reported;
- a plane is one-sided (seen from its +z side) and only within its rendered ``size`` rectangle;
- the nearest hit wins.

The formulas are MuJoCo's in substance, not operation by operation: distances agree to ~1e-15
relative (median 6e-15 m, worst seen 4e-11 m on the cell's human-only frames). Tie rule: a ray
that grazes a surface (tangent to a capsule or sphere, along a box edge, on the border of a
plane's rectangle) to within ~1e-9 m may count as a hit or a miss, and where two surfaces are hit
at distances within ~1e-12 relative (a ray through the seam of two touching geoms) either geom may
be reported: MuJoCo itself decides such rays by rounding (it discards quadratic discriminants
below 1e-15 and keeps the lower geom id on exact ties). Rays from inside a geom are not handled:
:class:`PrimitiveRayScene` reports such geoms as fallbacks, to be ray cast by MuJoCo.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np
import numpy.typing as npt

from safety_sim.sensing import kernels, reduction_kernels, scene_kernels

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
#: Inclusive pixel bounds (u0, u1, v0, v1) per sphere from camera-frame centres (K, 3) and radii
#: (K,), empty when u0 > u1 or v0 > v1 (``depth_camera.sphere_pixel_bounds`` with its intrinsics).
SphereProjector = Callable[[FloatArray, FloatArray], IntArray]
#: Half-open pixel rectangle (v0, v1, u0, u1): rows v0..v1-1, columns u0..u1-1.
Rect = tuple[int, int, int, int]

MJ_MINVAL = 1e-15  # mjMINVAL: MuJoCo's threshold for a ray parallel to a plane
_GEOM = mujoco.mjtGeom
PRIMITIVE_TYPES: tuple[int, ...] = (
    int(_GEOM.mjGEOM_PLANE),
    int(_GEOM.mjGEOM_SPHERE),
    int(_GEOM.mjGEOM_CAPSULE),
    int(_GEOM.mjGEOM_BOX),
)
# A camera nearer than this to a geom's surface counts as inside it (left to mj_multiRay) [m].
_INSIDE_MARGIN_M = 1e-6
# Plane-rectangle test skipped for a pixel rectangle whose corner hits are this far inside [m].
_PLANE_EDGE_MARGIN_M = 1e-9


# ----------------------------------------------------------------------------------- kernels
# Inputs are dot products of the rays d with fixed vectors (any broadcastable arrays; per-geom
# constants may be arrays too, for many geoms at once); outputs are the nearest non-negative hit
# distance, NaN for a miss. The caller silences numpy's invalid/divide warnings (a miss is a NaN
# from the square root of a negative discriminant).


def capsule_hit(
    dd: FloatArray,
    da: FloatArray,
    dw: FloatArray,
    a: FloatArray,
    wa: FloatArray | float,
    cp: FloatArray | float,
    c_top: FloatArray | float,
    c_bottom: FloatArray | float,
    half_len: FloatArray | float,
    check_behind: bool = True,
) -> FloatArray:
    """Nearest hit of rays from ``pnt`` with a capsule (a sphere when ``half_len`` = 0).

    The capsule has unit axis ``e`` through its centre ``x``, radius r and half length h;
    ``w = pnt - x`` (pnt outside the capsule).

    Args:
        dd: ``|d|^2``.
        da: ``d . e``.
        dw: ``d . w``.
        a: ``|d x e|^2``, the squared ray component across the axis.
        wa: ``w . e``.
        cp: ``|w x e|^2 - r^2`` (< 0: pnt inside the infinite cylinder).
        c_top: ``|w - h e|^2 - r^2`` (pnt against the top cap's sphere, > 0).
        c_bottom: ``|w + h e|^2 - r^2``.
        half_len: h.
        check_behind: Reject hits behind the origin. Not needed (and skipped by the caller)
            when the capsule lies wholly in front of the camera's image plane and ``|wa| > h``.

    Method: the ray meets the infinite cylinder in one interval [x0, x1]. If its axial coordinate
    z at max(x0, 0) lies within [-h, h], x0 is on the wall and is the hit; if z > h (or < -h),
    the part of the ray inside the cylinder starts past that end, where the capsule is the end
    cap's sphere, so the hit is that sphere's entry (or none).
    """
    b = dw - wa * da  # d . (w - (w . e) e): the across-axis parts
    x0n = b * b
    x0n -= a * cp
    np.sqrt(x0n, out=x0n)
    x0n += b
    x0n /= a  # -x0
    # Axial coordinate at max(x0, 0). fmin ignores a NaN x0 (no cylinder entry, or 0/0 for a ray
    # exactly along the axis): the ray is then routed by the origin's own axial coordinate, which
    # gives a miss (the wall test fails on NaN, the caps lie inside the cylinder) or, for an
    # origin inside the infinite cylinder, the nearer cap.
    zs = np.fmin(x0n, 0.0, out=b)
    zs *= da
    np.subtract(wa, zs, out=zs)
    bc = np.copysign(half_len, zs)  # +h: past the top (+e) end, -h: past the bottom
    bc *= da
    np.subtract(dw, bc, out=bc)  # d . (pnt - cap centre)
    xcn = np.where(zs > 0.0, c_top, c_bottom)
    xcn *= dd
    np.subtract(bc * bc, xcn, out=xcn)
    np.sqrt(xcn, out=xcn)
    xcn += bc
    xcn /= dd  # -(cap sphere entry)
    np.abs(zs, out=zs)
    t = np.where(zs <= half_len, x0n, xcn)
    np.negative(t, out=t)
    if check_behind:
        np.putmask(t, t < 0.0, np.nan)
    return t


def box_slab(lv: Sequence[FloatArray] | FloatArray, lp: FloatArray, half: FloatArray) -> FloatArray:
    """Slab test of a box: ``lv[j]`` = d . axis_j, ``lp`` (3,) origin in box coordinates."""
    near, far = _slab(lv, -half - lp, half - lp)
    return np.where((near <= far) & (near >= 0.0), near, np.nan)


def _slab(
    lv: Sequence[FloatArray] | FloatArray,
    lo_off: Sequence[FloatArray] | FloatArray,
    hi_off: Sequence[FloatArray] | FloatArray,
) -> tuple[FloatArray, FloatArray]:
    """Entry and exit of the slabs ``lo_off[j] <= t lv[j] <= hi_off[j]`` (j = 0, 1, 2)."""
    ts = []
    for j in range(3):
        inv = 1.0 / lv[j]
        t1, t2 = lo_off[j] * inv, hi_off[j] * inv
        ts.append((np.minimum(t1, t2), np.maximum(t1, t2)))
    near = np.maximum(np.maximum(ts[0][0], ts[1][0]), ts[2][0])
    far = np.minimum(np.minimum(ts[0][1], ts[1][1]), ts[2][1])
    return near, far


def plane_hit(
    lvz: FloatArray,
    lvx: FloatArray | None,
    lvy: FloatArray | None,
    lp: FloatArray,
    size: FloatArray,
) -> FloatArray:
    """One-sided plane (``lv*`` = d . plane axes, ``lp`` (3,) origin in plane coordinates).

    Hit where the ray points at the +z face (``lvz < -mjMINVAL``), ahead of the origin and, for
    ``size[k] > 0``, inside ``|p_k| <= size[k]``; ``lvx``/``lvy`` may be None when the rectangle
    test is known to pass.
    """
    t = -lp[2] / lvz
    ok = (lvz < -MJ_MINVAL) & (t >= 0.0)
    for k, lvk in ((0, lvx), (1, lvy)):
        if lvk is not None and size[k] > 0.0:
            ok &= np.abs(lp[k] + t * lvk) <= size[k]
    return np.where(ok, t, np.nan)


# ------------------------------------------------------------------------ arbitrary rays (N, 3)


def ray_primitive(
    pnt: npt.ArrayLike,
    vec: npt.ArrayLike,
    pos: npt.ArrayLike,
    mat: npt.ArrayLike,
    size: npt.ArrayLike,
    geom_type: int,
) -> FloatArray:
    """Distances of rays ``pnt + t vec`` (vec (N, 3)) to one primitive, NaN for a miss.

    The kernels of the pixel-grid path, for arbitrary rays (``mju_rayGeom`` semantics, origin
    outside the geom; ``mat`` is the geom's world rotation, row-major 9 or 3x3).
    """
    p = np.asarray(pnt, dtype=np.float64)
    d = np.asarray(vec, dtype=np.float64).reshape(-1, 3)
    rot = np.asarray(mat, dtype=np.float64).reshape(3, 3)
    s = np.asarray(size, dtype=np.float64)
    w = p - np.asarray(pos, dtype=np.float64)  # from the geom centre to the ray origin
    with np.errstate(invalid="ignore", divide="ignore"):
        if geom_type == int(_GEOM.mjGEOM_PLANE):
            lv = d @ rot
            return plane_hit(lv[:, 2], lv[:, 0], lv[:, 1], w @ rot, s)
        if geom_type == int(_GEOM.mjGEOM_BOX):
            lv = d @ rot
            return box_slab([lv[:, 0], lv[:, 1], lv[:, 2]], w @ rot, s)
        if geom_type in (int(_GEOM.mjGEOM_CAPSULE), int(_GEOM.mjGEOM_SPHERE)):
            e = rot[:, 2]
            r = float(s[0])
            h = float(s[1]) if geom_type == int(_GEOM.mjGEOM_CAPSULE) else 0.0
            cross = np.cross(d, e)
            w_top, w_bottom = w - h * e, w + h * e
            return capsule_hit(
                np.einsum("ij,ij->i", d, d),
                d @ e,
                d @ w,
                np.einsum("ij,ij->i", cross, cross),
                float(w @ e),
                float(np.sum(np.cross(w, e) ** 2) - r * r),
                float(w_top @ w_top - r * r),
                float(w_bottom @ w_bottom - r * r),
                h,
            )
    raise ValueError(f"geom type {geom_type}: analytic rays handle {PRIMITIVE_TYPES}")


# --------------------------------------------------------------------------- pixel-grid rays


@dataclass(frozen=True)
class PixelGrid:
    """Camera-frame pixel rays ``(x_n[u], y_n[v], -1)`` as separable coordinates.

    Attributes:
        x_n: Normalised x of each column, shape (W,).
        y_n: Normalised y of each row, shape (H,) (row 0 at the top: largest y_n).
        dd: Squared ray length ``x_n^2 + y_n^2 + 1``, shape (H, W).
    """

    x_n: FloatArray
    y_n: FloatArray
    dd: FloatArray

    @staticmethod
    def from_normalised(x_n: FloatArray, y_n: FloatArray) -> PixelGrid:
        x = np.ascontiguousarray(x_n, dtype=np.float64)
        y = np.ascontiguousarray(y_n, dtype=np.float64)
        dd = (y * y + 1.0)[:, None] + (x * x)[None, :]
        for array in (x, y, dd):
            array.flags.writeable = False
        return PixelGrid(x, y, dd)

    def dot(self, q: FloatArray, rect: Rect) -> FloatArray:
        """``d . q`` over ``rect`` for a camera-frame vector q (3,), shape (v1 - v0, u1 - u0)."""
        v0, v1, u0, u1 = rect
        col = self.y_n[v0:v1] * q[1] - q[2]
        return col[:, None] + (self.x_n[u0:u1] * q[0])[None, :]


def _cross(a: FloatArray, b: FloatArray) -> FloatArray:
    """Row-wise cross product of (n, 3) arrays (np.cross is slow on small arrays)."""
    return np.stack(
        [
            a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1],
            a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
            a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0],
        ],
        axis=1,
    )


def _exact_cross_sq(batch: _RectBatch, a: FloatArray, dd: FloatArray, e: FloatArray) -> None:
    """Replace ``a = dd - (d . e)^2`` by ``|d x e|^2`` where the difference cancels.

    Below ``sin^2`` = 1e-6 (rays within 0.06 deg of a capsule axis) the subtraction would lose
    more than 1e-10 of relative accuracy; those (rare) rays get the cross product.
    """
    risky = np.flatnonzero(a < 1e-6 * dd)
    if risky.size == 0:
        return
    block = np.searchsorted(batch.starts, risky, side="right") - 1
    rects = np.asarray(batch.rects)[block]
    row, col = np.divmod(risky - batch.starts[block], rects[:, 3] - rects[:, 2])
    d = np.stack(
        [
            batch.grid.x_n[rects[:, 2] + col],
            batch.grid.y_n[rects[:, 0] + row],
            -np.ones(risky.size),
        ],
        axis=1,
    )
    cross = _cross(d, e[block])
    a[risky] = np.einsum("ij,ij->i", cross, cross)


def _intersect(a: Rect, b: Rect) -> Rect | None:
    r = (max(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), min(a[3], b[3]))
    return r if r[0] < r[1] and r[2] < r[3] else None


def half_open(bounds: IntArray | Sequence[int]) -> Rect | None:
    """Half-open (v0, v1, u0, u1) of inclusive (u0, u1, v0, v1) bounds; None when empty."""
    u0, u1, v0, v1 = map(int, bounds.tolist() if isinstance(bounds, np.ndarray) else bounds)
    return (v0, v1 + 1, u0, u1 + 1) if u0 <= u1 and v0 <= v1 else None


def _sub(rect: Rect, within: Rect) -> tuple[slice, slice]:
    """Slices of ``rect`` inside an array covering ``within``."""
    return (
        slice(rect[0] - within[0], rect[1] - within[0]),
        slice(rect[2] - within[2], rect[3] - within[2]),
    )


def _merge_into(
    dist: FloatArray,
    geom: npt.NDArray[np.int32],
    rect: Rect,
    sub: Rect,
    t: FloatArray,
    geom_id: int,
) -> None:
    """Keep the hits ``t`` over ``sub`` that are strictly nearer than ``dist`` (over ``rect``)."""
    v, u = _sub(sub, rect)
    view_t, view_g = dist[v, u], geom[v, u]
    nearer = t < view_t
    np.copyto(view_t, t, where=nearer)
    np.copyto(view_g, np.int32(geom_id), where=nearer)


def box_on_grid(
    grid: PixelGrid, rect: Rect, center: FloatArray, axes: FloatArray, half: FloatArray
) -> FloatArray:
    """Box hits over ``rect``; ``axes`` (3, 3) has the box axes (camera frame) as columns."""
    lv = [grid.dot(axes[:, j], rect) for j in range(3)]
    return box_slab(lv, -center @ axes, half)


def plane_on_grid(
    grid: PixelGrid, rect: Rect, center: FloatArray, axes: FloatArray, size: FloatArray
) -> FloatArray:
    """Plane hits over ``rect``; ``axes`` (3, 3) has the plane axes (camera frame) as columns.

    Along a pixel row the hit point moves on a straight line (the map from image to plane is
    projective), so when both end rays of a row hit the plane's rectangle (a convex set) with a
    margin, every ray in between does too: such rows need only ``t``; the others get the full
    test.
    """
    lp = -center @ axes
    v0, v1, u0, u1 = rect
    lvz = grid.dot(axes[:, 2], rect)
    t = -lp[2] / lvz
    ends = np.empty((v1 - v0, 2, 3))
    ends[:, :, 0] = grid.x_n[[u0, u1 - 1]]
    ends[:, :, 1] = grid.y_n[v0:v1, None]
    ends[:, :, 2] = -1.0
    lv = ends @ axes
    t_end = -lp[2] / lv[:, :, 2]
    p_end = lp[:2] + t_end[:, :, None] * lv[:, :, :2]
    margin = np.where(size[:2] > 0.0, size[:2] - _PLANE_EDGE_MARGIN_M, np.inf)
    ok = (lv[:, :, 2] < -1e3 * MJ_MINVAL) & (t_end >= 0.0) & np.all(np.abs(p_end) <= margin, axis=2)
    bad = np.flatnonzero(~ok.all(axis=1))
    if bad.size:
        span = (v0 + int(bad[0]), v0 + int(bad[-1]) + 1, u0, u1)
        rows = slice(int(bad[0]), int(bad[-1]) + 1)
        t[rows] = plane_hit(
            lvz[rows], grid.dot(axes[:, 0], span), grid.dot(axes[:, 1], span), lp, size
        )
    return t


# ------------------------------------------------------------------------------ scene level


@dataclass(frozen=True)
class PrimitiveHits:
    """Nearest primitive hit per pixel of a rectangle, and where other geoms may be nearer.

    Attributes:
        rect: The pixel rectangle (v0, v1, u0, u1), half-open.
        dist: Ray distance of the nearest hit (units of the ray vector), shape (v1-v0, u1-u0);
            +inf where no primitive is hit.
        geom_id: Its geom id (int32), -1 where none.
        fallback_geoms: Visible geoms not handled here (non-primitive types such as meshes, or
            primitives the camera is inside this frame), to be ray cast by MuJoCo.
        cast_mask: Pixels (same shape as ``dist``) whose ray may hit a fallback geom at or before
            ``dist``: its bounding box (``geom_aabb``, padded) is entered by then. Elsewhere
            ``dist``/``geom_id`` are final.
    """

    rect: Rect
    dist: FloatArray
    geom_id: npt.NDArray[np.int32]
    fallback_geoms: IntArray
    cast_mask: npt.NDArray[np.bool_]


class _RectBatch:
    """Many geoms' pixel rectangles laid end to end in flat buffers (one block per rectangle).

    Per-geom quantities that are outer sums over a rectangle are filled block by block; the
    element-wise maths then runs once over the whole buffer.
    """

    def __init__(self, grid: PixelGrid, rects: Sequence[Rect]) -> None:
        self.grid, self.rects = grid, list(rects)
        self.counts = np.array([(v1 - v0) * (u1 - u0) for v0, v1, u0, u1 in self.rects])
        self.starts = np.concatenate([[0], np.cumsum(self.counts)]).astype(int)
        self.size = int(self.starts[-1])
        # Outer-sum tables only span the rows and columns the rectangles cover.
        self.v_lo = min(r[0] for r in self.rects)
        self.v_hi = max(r[1] for r in self.rects)
        self.u_lo = min(r[2] for r in self.rects)
        self.u_hi = max(r[3] for r in self.rects)

    def block(self, flat: npt.NDArray[Any], i: int) -> npt.NDArray[Any]:
        v0, v1, u0, u1 = self.rects[i]
        return flat[self.starts[i] : self.starts[i + 1]].reshape(v1 - v0, u1 - u0)

    def sums(self, col: FloatArray, row: FloatArray) -> FloatArray:
        """``col[c, v, i] + row[c, u, i]`` over rectangle i, for c channels, shape (C, size).

        Tables (C, v_hi - v_lo, n) and (C, u_hi - u_lo, n) over the covered rows / columns; one
        numpy call per rectangle fills every channel.
        """
        n_ch = col.shape[0]
        out = np.empty((n_ch, self.size))
        for i, (v0, v1, u0, u1) in enumerate(self.rects):
            block = out[:, self.starts[i] : self.starts[i + 1]].reshape(n_ch, v1 - v0, u1 - u0)
            rows = slice(v0 - self.v_lo, v1 - self.v_lo)
            cols = slice(u0 - self.u_lo, u1 - self.u_lo)
            np.add(col[:, rows, i, None], row[:, None, cols, i], out=block)
        return out

    def dots(self, q: FloatArray, with_dd: bool = False) -> FloatArray:
        """``d . q[c, i]`` over rectangle i for camera-frame vectors q (C, n, 3), shape (C, size).

        ``with_dd`` appends the channel ``|d|^2``.
        """
        y = self.grid.y_n[self.v_lo : self.v_hi, None]
        x = self.grid.x_n[self.u_lo : self.u_hi, None]
        n_ch, n = q.shape[0], q.shape[1]
        col = np.empty((n_ch + with_dd, y.shape[0], n))
        row = np.empty((n_ch + with_dd, x.shape[0], n))
        np.multiply(y[None], q[:, None, :, 1], out=col[:n_ch])
        col[:n_ch] -= q[:, None, :, 2]
        np.multiply(x[None], q[:, None, :, 0], out=row[:n_ch])
        if with_dd:
            col[n_ch] = y * y + 1.0
            row[n_ch] = x * x
        return self.sums(col, row)

    def take(self, image: FloatArray, origin: Rect) -> FloatArray:
        """Values of ``image`` (an array over ``origin``) on each rectangle."""
        out = np.empty(self.size)
        for i, r in enumerate(self.rects):
            v, u = _sub(r, origin)
            self.block(out, i)[...] = image[v, u]
        return out

    def repeat(self, values: FloatArray) -> FloatArray:
        """One value per rectangle, spread over its block."""
        return np.repeat(values, self.counts)


def ray_visible_geoms(
    model: mujoco.MjModel, geomgroup: Sequence[int], body_exclude: int
) -> npt.NDArray[np.bool_]:
    """Geoms ``mj_multiRay`` tests with ``geomgroup``, ``flg_static`` = 1 and ``bodyexclude``."""
    group = np.clip(model.geom_group, 0, mujoco.mjNGROUP - 1)
    on = np.asarray([bool(g) for g in geomgroup])[group]
    alpha = np.asarray(model.geom_rgba[:, 3], dtype=np.float64)
    matid = model.geom_matid
    if model.nmat:
        alpha = np.where(matid >= 0, model.mat_rgba[np.maximum(matid, 0), 3], alpha)
    return on & (alpha != 0.0) & (model.geom_bodyid != body_exclude)


class PrimitiveRayScene:
    """Nearest hits of camera rays with a model's primitive geoms, ``mj_multiRay``-compatible.

    Capsules and spheres (a sphere is a capsule of zero length) are computed together: each
    geom's dot products are outer sums written into one flat buffer, then the rest of the maths
    runs once over all of them, so a frame costs a few dozen numpy calls rather than a few dozen
    per geom. Boxes and planes are computed geom by geom.

    Args:
        model: Compiled model.
        geomgroup: Six 0/1 geom-group flags of the camera.
        body_exclude: Body whose geoms are not seen (the camera's).
        geoms: Only these geoms (e.g. the moving ones, when the static ones' hits are cached and
            passed as ``base`` to :meth:`nearest_hits`); default every visible geom.
        compiled: Capsule, sphere and fallback-box tests by the compiled kernels
            (:mod:`safety_sim.sensing.kernels`, the same operations pixel by pixel: identical
            hits); False runs the numpy formulation, the reference the tests compare with.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        geomgroup: Sequence[int],
        body_exclude: int,
        geoms: npt.ArrayLike | None = None,
        compiled: bool = True,
    ) -> None:
        self.model = model
        self.compiled = compiled
        visible = ray_visible_geoms(model, geomgroup, body_exclude)
        if geoms is not None:
            chosen = np.zeros(model.ngeom, dtype=bool)
            chosen[np.asarray(geoms, dtype=np.int64)] = True
            visible &= chosen
        primitive = np.isin(model.geom_type, PRIMITIVE_TYPES)
        self.primitive_geoms: IntArray = np.flatnonzero(visible & primitive)
        self.other_geoms: IntArray = np.flatnonzero(visible & ~primitive)
        #: Every geom whose pixel rectangle :meth:`nearest_hits` may need (``known_rects``).
        self.geoms: IntArray = np.flatnonzero(visible)
        ids = self.primitive_geoms
        gtype = model.geom_type[ids].astype(int)
        self._is_plane = gtype == int(_GEOM.mjGEOM_PLANE)
        self._is_box = gtype == int(_GEOM.mjGEOM_BOX)
        self._is_round = np.isin(gtype, [int(_GEOM.mjGEOM_CAPSULE), int(_GEOM.mjGEOM_SPHERE)])
        size = np.asarray(model.geom_size[ids], dtype=np.float64)
        self._size = size
        self._radius = size[:, 0]
        self._half_len = np.where(gtype == int(_GEOM.mjGEOM_CAPSULE), size[:, 1], 0.0)
        self._rbound = np.asarray(model.geom_rbound[ids], dtype=np.float64)
        self._cutoff_culled = model.body_bvhadr[model.geom_bodyid[ids]] != -1
        # mask_hits' constants: the scene of capsules and spheres only, in three kernels.
        self._all_round = bool(np.all(self._is_round))
        self._prim_consts = (
            np.ascontiguousarray(ids, dtype=np.int64),
            np.ascontiguousarray(self._rbound),
            np.ascontiguousarray(self._cutoff_culled),
            np.ascontiguousarray(self._half_len, dtype=np.float64),
            np.ascontiguousarray(self._radius, dtype=np.float64),
        )
        others = self.other_geoms
        self._other_consts = (
            np.ascontiguousarray(others, dtype=np.int64),
            np.asarray(model.geom_rbound[others], dtype=np.float64),
            np.ascontiguousarray(model.body_bvhadr[model.geom_bodyid[others]] != -1),
        )
        self._row_of_geom = np.full(model.ngeom, -1, dtype=np.int64)
        self._row_of_geom[self.geoms] = np.arange(self.geoms.size)
        self._no_boxes = (np.empty((0, 3, 3)), np.empty((0, 3)), np.empty((0, 6)))
        exact = self.fused and reduction_kernels.kernels_match(ids.size, others.size)
        self._camera_frame = (
            reduction_kernels.camera_frame if exact else reduction_kernels.camera_frame_numpy
        )
        self._row_sums = reduction_kernels.row_sums if exact else reduction_kernels.row_sums_numpy

    @property
    def fused(self) -> bool:
        """:meth:`mask_hits` applies: compiled, and every primitive a capsule or sphere."""
        return self.compiled and self._all_round

    def mask_hits(
        self,
        data: mujoco.MjData,
        camera_pos_m: FloatArray,
        camera_rot: FloatArray,
        grid_xy: tuple[FloatArray, FloatArray],
        box: IntArray,
        cutoff_m: float,
        base: tuple[FloatArray, npt.NDArray[np.int32]] | None,
        bounds: IntArray,
        in_box: npt.NDArray[np.bool_],
    ) -> tuple[IntArray, FloatArray, npt.NDArray[np.int32], IntArray, IntArray]:
        """:meth:`nearest_hits` over ``box`` followed by ``kernels.gather_mask`` of ``in_box``,
        for a :attr:`fused` scene, with the Python and element-wise numpy glue in
        :mod:`~safety_sim.sensing.scene_kernels` (the same hits, bit for bit).

        Args:
            data, camera_pos_m, camera_rot, cutoff_m, base: As :meth:`nearest_hits`.
            grid_xy: The pixel grid's ``(x_n, y_n)``.
            box: The pixels worked on, half-open (v0, v1, u0, u1), int64 (4,).
            bounds: ``depth_camera.geom_pixel_rects`` of :attr:`geoms` (>= 1 px inflation),
                the ``known_rects`` of :meth:`nearest_hits` as one array.
            in_box: The mask over ``box``.

        Returns:
            ``gather_mask``'s pixels, distances (+inf: no hit), geom ids and cast positions, and
            the fallback geoms (``PrimitiveHits.fallback_geoms``).
        """
        if base is None:
            shape = (int(box[1] - box[0]), int(box[3] - box[2]))
            dist = np.full(shape, np.inf)
            geom = np.full(shape, -1, dtype=np.int32)
        else:
            dist, geom = base[0].copy(), base[1].copy()
        # The reductions: numpy's (same calls on the same arrays as nearest_hits), or kernels
        # probed equal to them on this host (reduction_kernels.kernels_match).
        centers, axes, off_sq, local, gap = self._camera_frame(
            data.geom_xpos,
            data.geom_xmat,
            self._prim_consts[0],
            self._other_consts[0],
            camera_pos_m,
            camera_rot,
        )
        ks, subs, wev, fallback, fb_sel, fb_subs = scene_kernels.scene_setup(
            centers,
            axes,
            (off_sq, local, gap),
            self._prim_consts,
            self._other_consts,
            float(cutoff_m),
            box,
            bounds,
            self._row_of_geom,
        )
        if ks.size:
            sums = self._row_sums(wev)
            scene_kernels.capsules_into(
                dist, geom, box, grid_xy, subs, ks, self._prim_consts, wev, sums
            )
        frame = self._no_boxes
        if fb_sel.size:
            aabb = self.model.geom_aabb[fb_sel]
            xmat = data.geom_xmat[fb_sel].reshape(-1, 3, 3)
            box_axes = np.einsum("ji,kjl->kil", camera_rot, xmat)
            box_pos = data.geom_xpos[fb_sel] + np.einsum("kij,kj->ki", xmat, aabb[:, :3])
            lp = -np.einsum("kj,kji->ki", (box_pos - camera_pos_m) @ camera_rot, box_axes)
            frame = (box_axes, lp, aabb)
        pixels, dist_px, geom_px, cast = scene_kernels.boxes_and_gather(
            dist, geom, box, grid_xy, fb_subs, frame, in_box, grid_xy[0].shape[0]
        )
        return pixels, dist_px, geom_px, cast, fallback

    def nearest_hits(
        self,
        data: mujoco.MjData,
        camera_pos_m: FloatArray,
        camera_rot: FloatArray,
        grid: PixelGrid,
        rect: Rect,
        project: SphereProjector,
        cutoff_m: float,
        base: tuple[FloatArray, npt.NDArray[np.int32]] | None = None,
        known_rects: Mapping[int, Rect | None] | None = None,
    ) -> PrimitiveHits:
        """Nearest primitive hit of every pixel ray in ``rect`` (half-open v0, v1, u0, u1).

        Args:
            data: Poses (``geom_xpos``/``geom_xmat`` current).
            camera_pos_m: Ray origin (3,) [m].
            camera_rot: World-from-camera rotation (3, 3).
            grid: The camera's pixel rays.
            rect: Pixels to compute.
            project: Conservative pixel bounds of spheres (camera frame), see
                :data:`SphereProjector`; a geom is only tested on the pixels of its bounding
                sphere (a capsule wholly in front: of its two end caps).
            cutoff_m: ``mj_multiRay``'s cutoff [m] (drops whole geoms of BVH bodies).
            base: Hits of the geoms not in this scene over ``rect`` (distance, +inf for none;
                geom id), e.g. the cached static hits; a hit here replaces one only if nearer.
            known_rects: Conservative pixel rectangles (half-open; None: not visible) the caller
                already has for some geoms, e.g. from ``depth_camera.geom_pixel_rects`` with at
                least 1 px of inflation; only the other geoms are projected here.
        """
        shape = (rect[1] - rect[0], rect[3] - rect[2])
        if base is None:
            dist = np.full(shape, np.inf)
            geom = np.full(shape, -1, dtype=np.int32)
        else:
            dist, geom = base[0].copy(), base[1].copy()
        ids = self.primitive_geoms
        xpos = np.asarray(data.geom_xpos[ids], dtype=np.float64)
        offset = xpos - camera_pos_m
        centers = offset @ camera_rot  # camera frame (k, 3); the camera is the origin
        axes = np.einsum("ji,kjl->kil", camera_rot, data.geom_xmat[ids].reshape(-1, 3, 3))
        far = np.sqrt(np.einsum("ij,ij->i", offset, offset)) > cutoff_m + self._rbound
        inside = self._camera_inside(centers, axes)
        live = ~(self._cutoff_culled & far) & ~inside
        fallback = self._live_others(data, camera_pos_m, cutoff_m)
        fallback = np.sort(np.concatenate([fallback, ids[inside & ~far]]))
        prim_rects, fb_rects = self._pixel_rects(
            data, camera_pos_m, camera_rot, centers, axes[:, :, 2], fallback, project, known_rects
        )
        todo: list[tuple[int, Rect]] = []
        for k in np.flatnonzero(live).tolist():
            g_rect = rect if self._is_plane[k] else prim_rects[k]
            sub = _intersect(rect, g_rect) if g_rect is not None else None
            if sub is not None:
                todo.append((k, sub))
        with np.errstate(invalid="ignore", divide="ignore"):
            if self.compiled:
                self._merge_compiled(todo, grid, rect, centers, axes, dist, geom)
            else:
                round_hits = self._round_on_grid(
                    [(k, r) for k, r in todo if self._is_round[k]], grid, centers, axes[:, :, 2]
                )
                for k, sub in todo:  # ascending ids; only a strictly nearer hit replaces one
                    if self._is_round[k]:
                        t = round_hits[k]
                    else:
                        t = self._box_or_plane(k, sub, grid, centers, axes)
                    _merge_into(dist, geom, rect, sub, t, ids[k])
            cast = self._may_be_nearer(
                data, camera_pos_m, camera_rot, grid, rect, dist, fallback, fb_rects
            )
        return PrimitiveHits(rect, dist, geom, fallback, cast)

    def _live_others(
        self, data: mujoco.MjData, camera_pos_m: FloatArray, cutoff_m: float
    ) -> IntArray:
        """The non-primitive visible geoms that ``mj_multiRay`` does not drop by the cutoff."""
        ids = self.other_geoms
        if ids.size == 0:
            return ids
        gap = np.linalg.norm(data.geom_xpos[ids] - camera_pos_m, axis=1)
        far = gap > cutoff_m + self.model.geom_rbound[ids]
        culled = self.model.body_bvhadr[self.model.geom_bodyid[ids]] != -1
        return ids[~(far & culled)]

    def _pixel_rects(
        self,
        data: mujoco.MjData,
        camera_pos_m: FloatArray,
        camera_rot: FloatArray,
        centers: FloatArray,
        axis: FloatArray,
        fallback: IntArray,
        project: SphereProjector,
        known: Mapping[int, Rect | None] | None,
    ) -> tuple[list[Rect | None], list[Rect | None]]:
        """Pixels each primitive's rays can hit (bounding sphere; capsule in front: end caps) and
        the fallback geoms' bounding-sphere pixels; geoms in ``known`` are not projected again."""
        known = known or {}
        ids = self.primitive_geoms
        prim: list[Rect | None] = [known.get(int(g)) for g in ids]
        todo = np.array([int(g) not in known for g in ids], dtype=bool)
        fb: list[Rect | None] = [known.get(int(g)) for g in fallback]
        fb_todo = np.array([int(g) not in known for g in fallback], dtype=bool)
        if not (todo.any() or fb_todo.any()):
            return prim, fb
        h, r = self._half_len[todo], self._radius[todo]
        c, e = centers[todo], axis[todo]
        ends = np.concatenate([c + h[:, None] * e, c - h[:, None] * e])
        fb_ids = fallback[fb_todo]
        fb_c = (np.asarray(data.geom_xpos[fb_ids], dtype=np.float64) - camera_pos_m) @ camera_rot
        bounds = project(
            np.concatenate([c, ends, fb_c]),
            np.concatenate([self._rbound[todo], r, r, self.model.geom_rbound[fb_ids]]),
        )
        k = len(c)
        sphere_b, top_b, bottom_b = bounds[:k], bounds[k : 2 * k], bounds[2 * k : 3 * k]
        z_ends = np.stack([ends[:k, 2], ends[k:, 2]], axis=1)
        caps = self._is_round[todo] & (h > 0.0) & np.all(-z_ends - r[:, None] > 1e-6, axis=1)
        union = np.empty_like(top_b)
        union[:, 0::2] = np.minimum(top_b[:, 0::2], bottom_b[:, 0::2])
        union[:, 1::2] = np.maximum(top_b[:, 1::2], bottom_b[:, 1::2])
        chosen = np.where(caps[:, None], union, sphere_b)
        for i, b in zip(np.flatnonzero(todo), chosen, strict=True):
            prim[i] = half_open(b)
        for i, b in zip(np.flatnonzero(fb_todo), bounds[3 * k :], strict=True):
            fb[i] = half_open(b)
        return prim, fb

    def _box_or_plane(
        self, k: int, sub: Rect, grid: PixelGrid, centers: FloatArray, axes: FloatArray
    ) -> FloatArray:
        """Hits of box or plane k over ``sub``."""
        if self._is_box[k]:
            return box_on_grid(grid, sub, centers[k], axes[k], self._size[k])
        return plane_on_grid(grid, sub, centers[k], axes[k], self._size[k])

    def _merge_compiled(
        self,
        todo: list[tuple[int, Rect]],
        grid: PixelGrid,
        rect: Rect,
        centers: FloatArray,
        axes: FloatArray,
        dist: FloatArray,
        geom: npt.NDArray[np.int32],
    ) -> None:
        """The merge loop of :meth:`nearest_hits` with :meth:`_round_on_grid` compiled.

        Consecutive capsules and spheres go to :func:`kernels.capsule_hits_into` in one call,
        boxes and planes to numpy in between, so the merge order (ascending geom ids, only a
        strictly nearer hit replaces one) is that of the numpy path.
        """
        rounds = [k for k, _ in todo if self._is_round[k]]
        if rounds:
            ks = np.array(rounds)
            e, w = axes[ks, :, 2], -centers[ks]
            h, r = self._half_len[ks], self._radius[ks]
            wa = np.einsum("ij,ij->i", w, e)
            wxe = _cross(w, e)
            w_top, w_bottom = w - h[:, None] * e, w + h[:, None] * e
            params = np.empty((ks.size, len(kernels.CAPSULE_PARAMS)))
            params[:, 0:3], params[:, 3:6], params[:, 6] = e, w, wa
            params[:, 7] = np.einsum("ij,ij->i", wxe, wxe) - r * r
            params[:, 8] = np.einsum("ij,ij->i", w_top, w_top) - r * r
            params[:, 9] = np.einsum("ij,ij->i", w_bottom, w_bottom) - r * r
            params[:, 10] = h
            bound = (h + r) * (1.0 + kernels.MISS_PAD_REL) + kernels.MISS_PAD_M
            params[:, 11] = np.einsum("ij,ij->i", w, w) - bound * bound
            ahead = centers[ks, 2] + np.abs(e[:, 2]) * h + r < 0.0
            check_behind = not bool(np.all(ahead & (np.abs(wa) > h)))
            row = {k: i for i, k in enumerate(rounds)}
        origin = np.array(rect, dtype=np.int64)
        run: list[tuple[int, Rect]] = []
        for k, sub in [*todo, (-1, rect)]:  # -1: the end, flushes the last run
            if k >= 0 and self._is_round[k]:
                run.append((k, sub))
                continue
            if run:
                kernels.capsule_hits_into(
                    dist,
                    geom,
                    origin,
                    (grid.x_n, grid.y_n),
                    np.array([r for _, r in run], dtype=np.int64),
                    params[[row[i] for i, _ in run]],
                    self.primitive_geoms[[i for i, _ in run]],
                    check_behind,
                )
                run = []
            if k >= 0:
                t = self._box_or_plane(k, sub, grid, centers, axes)
                _merge_into(dist, geom, rect, sub, t, self.primitive_geoms[k])

    def _round_on_grid(
        self,
        todo: list[tuple[int, Rect]],
        grid: PixelGrid,
        centers: FloatArray,
        axis: FloatArray,
    ) -> dict[int, FloatArray]:
        """Capsule and sphere hits over their rectangles, all geoms in one batch."""
        if not todo:
            return {}
        ks = np.array([k for k, _ in todo])
        batch = _RectBatch(grid, [r for _, r in todo])
        e, w = axis[ks], -centers[ks]
        h, r = self._half_len[ks], self._radius[ks]
        wa = np.einsum("ij,ij->i", w, e)
        wxe = _cross(w, e)
        w_top, w_bottom = w - h[:, None] * e, w + h[:, None] * e
        da, dw, dd = batch.dots(np.stack([e, w]), with_dd=True)
        a = dd - da * da  # |d x e|^2; recomputed below where it cancels
        _exact_cross_sq(batch, a, dd, e)
        ahead = centers[ks, 2] + np.abs(e[:, 2]) * h + r < 0.0
        t = capsule_hit(
            dd,
            da,
            dw,
            a,
            batch.repeat(wa),
            batch.repeat(np.einsum("ij,ij->i", wxe, wxe) - r * r),
            batch.repeat(np.einsum("ij,ij->i", w_top, w_top) - r * r),
            batch.repeat(np.einsum("ij,ij->i", w_bottom, w_bottom) - r * r),
            batch.repeat(h),
            check_behind=not bool(np.all(ahead & (np.abs(wa) > h))),
        )
        return {int(k): batch.block(t, i) for i, k in enumerate(ks)}

    def _may_be_nearer(
        self,
        data: mujoco.MjData,
        camera_pos_m: FloatArray,
        camera_rot: FloatArray,
        grid: PixelGrid,
        rect: Rect,
        dist: FloatArray,
        geoms: IntArray,
        geom_rects: Sequence[Rect | None],
    ) -> npt.NDArray[np.bool_]:
        """Pixels of ``rect`` whose ray enters a fallback geom's box no later than ``dist``.

        A geom's surface lies inside its ``geom_aabb`` box (geom frame, padded by
        ``_INSIDE_MARGIN_M``), so a ray can only hit the geom at or after entering the box: a
        slab test against the box, batched over the geoms, bounds where the geom can win.
        Unresolved cases (NaN from a ray parallel to a face) count as "may be nearer".
        """
        cast = np.zeros(dist.shape, dtype=bool)
        picked = []
        for i, g_rect in enumerate(geom_rects):
            sub = _intersect(rect, g_rect) if g_rect is not None else None
            if sub is not None:
                picked.append((i, sub))
        if not picked:
            return cast
        sel = geoms[[i for i, _ in picked]]
        aabb = self.model.geom_aabb[sel]
        xmat = data.geom_xmat[sel].reshape(-1, 3, 3)
        box_axes = np.einsum("ji,kjl->kil", camera_rot, xmat)  # camera frame, columns
        box_pos = data.geom_xpos[sel] + np.einsum("kij,kj->ki", xmat, aabb[:, :3])
        lp = -np.einsum("kj,kji->ki", (box_pos - camera_pos_m) @ camera_rot, box_axes)
        half = aabb[:, 3:] + _INSIDE_MARGIN_M
        if self.compiled:
            params = np.empty((sel.size, 15))
            params[:, 0:9] = np.moveaxis(box_axes, 2, 1).reshape(-1, 9)  # axis j at 3j..3j+2
            params[:, 9:12] = -half - lp
            params[:, 12:15] = half - lp
            kernels.boxes_may_be_nearer(
                cast,
                dist,
                np.array(rect, dtype=np.int64),
                (grid.x_n, grid.y_n),
                np.array([sub for _, sub in picked], dtype=np.int64),
                params,
            )
            return cast
        batch = _RectBatch(grid, [sub for _, sub in picked])
        lv = batch.dots(np.moveaxis(box_axes, 2, 0))  # d . box axis j, (3, size)
        near, far = _slab(
            lv,
            [batch.repeat(-half[:, j] - lp[:, j]) for j in range(3)],
            [batch.repeat(half[:, j] - lp[:, j]) for j in range(3)],
        )
        miss = (near > far) | (far < 0.0) | (near > batch.take(dist, rect))
        for i, (_, sub) in enumerate(picked):
            v, u = _sub(sub, rect)
            cast[v, u] |= ~batch.block(miss, i)
        return cast

    def _camera_inside(self, centers: FloatArray, axes: FloatArray) -> npt.NDArray[np.bool_]:
        """Per primitive: the camera (origin) is inside it or within the margin of its surface."""
        local = np.einsum("kj,kji->ki", -centers, axes)  # camera in geom coordinates
        h = self._half_len
        axial = np.clip(local[:, 2], -h, h)
        gap = np.sqrt(local[:, 0] ** 2 + local[:, 1] ** 2 + (local[:, 2] - axial) ** 2)
        round_in = self._is_round & (gap <= self._radius + _INSIDE_MARGIN_M)
        box_in = self._is_box & np.all(np.abs(local) <= self._size + _INSIDE_MARGIN_M, axis=1)
        return round_in | box_in


@functools.lru_cache(maxsize=16)
def pixel_grid(
    width_px: int, height_px: int, fx: float, fy: float, cx: float, cy: float
) -> PixelGrid:
    """The :class:`PixelGrid` of a pinhole camera (pixel centres, as ``pixel_rays_camera``)."""
    x_n = (np.arange(width_px, dtype=np.float64) + 0.5 - cx) / fx
    y_n = (cy - np.arange(height_px, dtype=np.float64) - 0.5) / fy
    return PixelGrid.from_normalised(x_n, y_n)
