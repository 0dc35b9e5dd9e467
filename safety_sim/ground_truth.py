"""Ground truth from the simulator's geometry: what safety claims are checked against.

Never the controller's belief: the human's capsules as placed in ``MjData``, the robot's geometry
and measured joint velocities; each figure is exact or errs on the unsafe side.

- The robot: its collision geoms, each grown by a margin to contain every triangle of its body's
  visual meshes (:func:`visual_margins`). Menagerie's visual meshes stick out of the collision
  hulls by up to 6.5 mm (link5, whose three hulls cut its corners; under 1 mm elsewhere). A
  pair's distance is then ``mj_geomDistance`` − margin: at most the distance to either mesh, at
  least the distance to their union − margin. The margins cost nothing per step; distances to
  the visual meshes themselves (44k vertices, no hull) would be far dearer.
- ``capped_distance_kernel``'s ``state[C_MIN]``: the exact minimum over every step, not only
  sampled ones.
- The human's speed bounds its capsules' fastest surface point between two poses: per capsule,
  the faster end point's displacement + radius × ‖R₁ − R₀‖₂ (= 2 sin(θ/2) for a turn by θ),
  exact for a capsule spinning about its axis or swinging about an end point.
"""

from __future__ import annotations

import weakref
from typing import NamedTuple

import mujoco
import numpy as np
from numba import njit
from numpy.typing import NDArray

from safety_sim import mjc
from safety_sim.workspace import WorkspaceCircle

FloatArray = NDArray[np.float64]
# How much nearer the human and the robot can get per 1 ms step [m]: 4 m/s each, above anything
# the scenarios script (fast intrusions included); ContactMonitor skips provably far steps by it.
CLOSING_M_PER_CALL = 0.008
# Distances beyond this are reported as this [m] (the minimum's starting value).
FAR_M = 10.0


class Capsules(NamedTuple):
    """Capsule segments in the world frame: endpoints a, b [m] (k, 3), radii [m] (k,).

    A NamedTuple, as the other records built every control step (a frozen dataclass's
    generated __init__ pays an object.__setattr__ per field)."""

    a_m: FloatArray
    b_m: FloatArray
    radius_m: FloatArray

    @property
    def endpoints_m(self) -> FloatArray:
        """[a; b] [m], shape (2k, 3), a new array."""
        return np.concatenate([self.a_m, self.b_m])


def human_capsules(model: mujoco.MjModel, data: mujoco.MjData, geoms: NDArray[np.int_]) -> Capsules:
    """The human's capsules from ``MjData`` (after kinematics). Capsule axes are local z."""
    ends, radius = _capsules_kernel(data.geom_xpos, data.geom_xmat, model.geom_size, geoms)
    k = len(radius)
    return Capsules(ends[:k], ends[k:], radius)


@njit(cache=True)
def _capsules_kernel(
    xpos: FloatArray, xmat: FloatArray, size: FloatArray, geoms: NDArray[np.int_]
) -> tuple[FloatArray, FloatArray]:
    """Endpoints [a; b] [m] (2k, 3) and radii [m] (k,) of capsule ``geoms``: centre ∓ half-length
    · local z (the third column of xmat (ngeom, 9)), the arithmetic of the reference."""
    k = len(geoms)
    ends = np.empty((2 * k, 3))
    radius = np.empty(k)
    for i in range(k):
        g = geoms[i]
        half = size[g, 1]
        for c in range(3):
            h_axis = half * xmat[g, 3 * c + 2]
            ends[i, c] = xpos[g, c] - h_axis
            ends[k + i, c] = xpos[g, c] + h_axis
        radius[i] = size[g, 0]
    return ends, radius


@njit(cache=True)
def _footprint_kernel(
    a: FloatArray, b: FloatArray, radius: FloatArray, p: FloatArray, circle_radius_m: float
) -> float:
    """``footprint_distance`` [m] for segments a-b (k, >=2) of ``radius`` (k,) and the circle at
    ``p`` (2,): min over the segments of |p − clamp(t) segment| − radius, minus the circle's."""
    best = np.inf
    for i in range(len(radius)):
        ab0, ab1 = b[i, 0] - a[i, 0], b[i, 1] - a[i, 1]
        ap0, ap1 = p[0] - a[i, 0], p[1] - a[i, 1]
        den = ab0 * ab0 + ab1 * ab1
        if not den >= 1e-18:  # np.maximum(den, 1e-18), NaN kept
            den = den if den != den else 1e-18
        t = (ap0 * ab0 + ap1 * ab1) / den
        if t < 0.0:  # np.minimum(np.maximum(t, 0), 1), NaN kept
            t = 0.0
        elif t > 1.0:
            t = 1.0
        r0, r1 = ap0 - t * ab0, ap1 - t * ab1
        d = np.sqrt(r0 * r0 + r1 * r1) - radius[i]
        if d < best or d != d:
            best = d
    return best - circle_radius_m


def footprint_distance(capsules: Capsules, circle: WorkspaceCircle) -> float:
    """Exact XY distance [m] from the human's footprint (the union of the capsules' projections,
    each a 2D stadium) to the workspace circle; negative when the footprint is inside it.
    """
    return float(
        _footprint_kernel(
            capsules.a_m, capsules.b_m, capsules.radius_m, circle.center_xy_m, circle.radius_m
        )
    )


def footprint_outline_xy(capsules: Capsules, n_per_disc: int = 16) -> FloatArray:
    """Points [m] (k·2·n, 2) whose convex hull contains the footprint.

    Each capsule's projection is the hull of two discs; each disc is replaced by the regular
    n-gon circumscribing it (vertex radius r / cos(π/n)), so the hull of the points contains the
    footprint rather than cutting corners off it.
    """
    ang = np.linspace(0.0, 2 * np.pi, n_per_disc, endpoint=False)
    ring = np.stack([np.cos(ang), np.sin(ang)], axis=1) / np.cos(np.pi / n_per_disc)
    centres = np.concatenate([capsules.a_m[:, :2], capsules.b_m[:, :2]])
    radii = np.concatenate([capsules.radius_m, capsules.radius_m])
    return (centres[:, None, :] + radii[:, None, None] * ring[None]).reshape(-1, 2)


class HumanGroundTruth:
    """Per control step, from ``MjData``: the footprint distance [m] (:func:`footprint_distance`)
    and the human's speed [m/s], the fastest capsule surface point's displacement bound since
    the previous call (the module's docstring) over ``dt_s`` (0 at the first call).

    One kernel per step (capsules, footprint and speed); the step calls it directly on these
    arrays, :meth:`step` from Python.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        geoms: NDArray[np.int_],
        circle: WorkspaceCircle,
        dt_s: float,
    ) -> None:
        self.model, self.circle, self.dt_s = model, circle, dt_s
        self.geoms = np.ascontiguousarray(geoms, dtype=np.int64)
        self._centre = np.ascontiguousarray(circle.center_xy_m, dtype=float)
        self._prev_ends = np.zeros((2 * len(geoms), 3))
        self._prev_mat = np.zeros((len(geoms), 9))
        self.have_prev = np.zeros(1)  # 1 once a previous pose is in _prev_*

    def arrays(self, data: mujoco.MjData) -> tuple:
        """What :func:`human_step` takes: the geoms' poses and sizes, the human's geoms, the
        circle, the previous pose and whether there is one."""
        return (data.geom_xpos, data.geom_xmat, self.model.geom_size, self.geoms, self._centre,
                float(self.circle.radius_m), self._prev_ends, self._prev_mat,
                self.have_prev)  # fmt: skip

    def step(self, data: mujoco.MjData) -> tuple[float, float]:
        """(footprint distance [m], human speed [m/s]) at the state in ``data``."""
        return human_step(self.arrays(data), self.dt_s)  # type: ignore[no-any-return]


@njit(cache=True)
def human_step(gt, dt):  # type: ignore[no-untyped-def]
    """HumanGroundTruth.step on its :meth:`~HumanGroundTruth.arrays` ``gt``: the capsules'
    endpoints (``_capsules_kernel``), the footprint distance (``_footprint_kernel``) and the
    surface-speed bound since ``prev_ends`` (2k, 3) and ``prev_mat`` (k, 9) over ``dt`` [s] (0
    without a previous pose), which it then overwrites with the new pose: per capsule
    |Δ end point| (the faster one) + radius · ‖ΔR‖_F / √2, the squares summed left to right as
    numpy's ``(step * step).sum(1)`` does for three columns and as the reference for nine."""
    xpos, xmat, size, geoms, centre, circle_radius_m, prev_ends, prev_mat, have_prev = gt
    ends, radius = _capsules_kernel(xpos, xmat, size, geoms)
    k = len(radius)
    d_fp = _footprint_kernel(ends[:k], ends[k:], radius, centre, circle_radius_m)
    speed = 0.0
    if have_prev[0] > 0.0:
        worst = -np.inf
        for i in range(k):
            sq_a, sq_b, rot = 0.0, 0.0, 0.0
            for c in range(3):
                da, db = ends[i, c] - prev_ends[i, c], ends[k + i, c] - prev_ends[k + i, c]
                sq_a, sq_b = sq_a + da * da, sq_b + db * db
            sq = sq_a if (sq_a >= sq_b or sq_a != sq_a) else sq_b  # np.maximum keeps NaN
            for j in range(9):
                t = xmat[geoms[i], j] - prev_mat[i, j]
                rot += t * t
            s = np.sqrt(sq) + radius[i] * np.sqrt(0.5 * rot)
            if s > worst or s != s:  # np.max keeps NaN
                worst = s
        speed = worst / dt
    prev_ends[:, :] = ends
    for i in range(k):
        prev_mat[i] = xmat[geoms[i]]
    have_prev[0] = 1.0
    return d_fp, speed


# The largest margin [m] a robot geom grows by for a visual geom; one needing more is judged as is.
MAX_MARGIN_M = 0.02
_MARGINS: weakref.WeakKeyDictionary[mujoco.MjModel, dict] = weakref.WeakKeyDictionary()


def visual_margins(
    model: mujoco.MjModel, robot_geoms: NDArray[np.int_]
) -> tuple[FloatArray, NDArray[np.int_]]:
    """Margins e [m] (len(robot_geoms),) such that the robot geoms grown by them (K ⊕ ball(e_K))
    contain every triangle of the other geoms of their bodies (the visual meshes), and the
    other geoms no grown geom covers (not a mesh, no mesh or box geom on the body, or farther
    than ``MAX_MARGIN_M``), to be judged as they are. Cached per model.

    Per triangle T and mesh or box geom K of its body (its convex hull, as ``mj_geomDistance``
    sees it), e(T, K) = the largest distance of T's vertices to K: the convex K ⊕ ball(e)
    contains T. T goes to the K of least e(T, K); e_K = the largest e(T, K) it got + 1e-9 m.
    """
    key = tuple(int(g) for g in robot_geoms)
    if key in _MARGINS.setdefault(model, {}):
        return tuple(x.copy() for x in _MARGINS[model][key])  # type: ignore[return-value]
    import trimesh
    from scipy.spatial import ConvexHull

    bodies = model.geom_bodyid[list(key)]
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)  # any pose: a body's geoms keep their relative places

    def shape(g: int) -> tuple[FloatArray, NDArray[np.int_]] | None:  # a mesh's or a box's
        mid = model.geom_dataid[g]
        if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH:
            v0, f0 = model.mesh_vertadr[mid], model.mesh_faceadr[mid]
            local = model.mesh_vert[v0 : v0 + model.mesh_vertnum[mid]].astype(float)
            tris = model.mesh_face[f0 : f0 + model.mesh_facenum[mid]]
        elif model.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX:
            box = trimesh.creation.box(extents=2 * model.geom_size[g])
            local, tris = box.vertices, box.faces
        else:
            return None
        # distinct vertices (the meshes repeat them, 374k → 66k for the arm), triangles into them
        verts, index = np.unique(local, axis=0, return_inverse=True)
        return data.geom_xpos[g] + verts @ data.geom_xmat[g].reshape(3, 3).T, index.ravel()[tris]

    def outside(points: FloatArray, hull: ConvexHull) -> FloatArray:
        """Distance [m] of each point (n, 3) to the hull, 0 inside: the least distance to the
        facets whose planes it is outside of (the nearest point of the hull lies on one); only
        a lower bound (its farthest plane's) beyond MAX_MARGIN_M, which is all the choice
        below needs."""
        planes = points @ np.ascontiguousarray(hull.equations[:, :3].T) + hull.equations[:, 3]
        bound = planes.max(axis=1, initial=0.0)
        dist = np.where((bound > 0.0) & (bound <= MAX_MARGIN_M), np.inf, bound)
        p, f = np.nonzero((planes > 0.0) & (dist == np.inf)[:, None])
        foot = trimesh.triangles.closest_point(hull.points[hull.simplices[f]], points[p])
        np.minimum.at(dist, p, np.linalg.norm(points[p] - foot, axis=1))
        return dist

    hulls = {j: ConvexHull(got[0]) for j, g in enumerate(key) if (got := shape(g)) is not None}
    margin, extra = np.zeros(len(key)), []
    for g in (g for g in range(model.ngeom) if g not in key and model.geom_bodyid[g] in bodies):
        ks, got = [j for j in hulls if bodies[j] == model.geom_bodyid[g]], shape(g)
        verts, tris = got if got is not None else (np.zeros((0, 3)), np.zeros((0, 3), dtype=int))
        dist = [outside(verts, hulls[j]) for j in ks]
        per_tri = np.stack(dist)[:, tris].max(axis=2) if dist and len(tris) else None
        if per_tri is None or per_tri.min(axis=0).max() > MAX_MARGIN_M:  # (pieces, triangles)
            extra.append(g)
            continue
        best, need = per_tri.argmin(axis=0), per_tri.min(axis=0)
        for col, j in enumerate(ks):
            margin[j] = max(margin[j], float(need[best == col].max(initial=0.0)) + 1e-9)
    _MARGINS[model][key] = (margin, np.array(extra, dtype=int))
    return margin.copy(), np.array(extra, dtype=int)


class ContactMonitor:
    """Human-robot distance [m]: ``mj_geomDistance`` − the robot geom's margin per pair (``visual``:
    :func:`visual_margins`, the other geoms of the bodies that no margin covers as extra robot
    geoms), culled by bounding spheres (grown by the margins).

    Exact distances are computed only for pairs whose bounding spheres come closer than the cap,
    so a far human costs a few microseconds per step. Among those, pairs are visited nearest
    first by a tighter bound (the human capsule's segment against the robot geom's bounding
    sphere), and once that bound is not below the best distance so far the rest are skipped:
    they cannot lower the minimum. ``mj_geomDistance``'s result does not depend on its
    ``distmax`` when the distance is below it, so the order does not change the floats either
    (the tests check both against every pair in index order).

    The step's :func:`capped_distance_kernel` keeps the exact minimum over every call (one a
    step) in its state's ``C_MIN`` slot, at most ``FAR_M``.
    """

    # Skip a pair only when its bound exceeds the best distance by this much [m]: covers
    # mj_geomDistance's own error (GJK tolerance ~1e-6 m) so skipping never changes the minimum.
    SKIP_SLACK_M = 1e-4

    def __init__(
        self,
        model: mujoco.MjModel,
        human_geoms: NDArray[np.int_],
        robot_geoms: NDArray[np.int_],
        visual: bool = True,
    ) -> None:
        self.model = model
        margin = np.zeros(len(robot_geoms))
        if visual:
            margin, extra = visual_margins(model, robot_geoms)
            robot_geoms = np.concatenate([np.asarray(robot_geoms), extra]).astype(int)
            margin = np.concatenate([margin, np.zeros(len(extra))])  # extras: as they are
        self.margin_m, self.human_geoms, self.robot_geoms = margin, human_geoms, robot_geoms
        rh = model.geom_rbound[human_geoms][:, None]
        rr = (model.geom_rbound[robot_geoms] + margin)[None, :]
        self._rhr = rh + rr
        self._hg = np.ascontiguousarray(human_geoms, dtype=np.int64)
        self._rg = np.ascontiguousarray(robot_geoms, dtype=np.int64)
        # geom ids and margins of the pairs in the sphere bounds' flattened (h, r) order
        nh, nr = len(self._hg), len(self._rg)
        self._pairs = (np.repeat(self._hg, nr), np.tile(self._rg, nh), np.tile(margin, nh))
        # The tighter bound's shapes: per human geom (half-length, radius) of its segment (a
        # capsule's own; a point of radius rbound for any other type), per robot geom rbound.
        capsule = model.geom_type[human_geoms] == mujoco.mjtGeom.mjGEOM_CAPSULE
        half = np.where(capsule, model.geom_size[human_geoms, 1], 0.0)
        radius = np.where(capsule, model.geom_size[human_geoms, 0], rh[:, 0])
        self._hseg = np.stack([half, radius], axis=1)
        self._rrad, self._fromto = np.ascontiguousarray(rr[0]), np.zeros(6)

    def arrays(self) -> tuple:
        """What the step's kernels (:func:`capped_distance_kernel`) read of this monitor."""
        return (self._hg, self._rg, self._rhr, self._hseg, self._rrad, *self._pairs, self._fromto,
                float(self.SKIP_SLACK_M))  # fmt: skip

    def distance(self, data: mujoco.MjData, cap_m: float = FAR_M) -> float:
        """min(cap_m, the true distance now) [m] (``exact_kernel`` from Python)."""
        lb, _ = _sphere_bounds_kernel(data.geom_xpos, self._hg, self._rg, self._rhr)
        return float(
            exact_kernel(self.model._address, data._address, data.geom_xpos, data.geom_xmat,
                         self.arrays(), lb, cap_m)
        )  # fmt: skip


# Slots of the contact state (owned by the step): calls left to skip while provably farther
# than the cap, calls left that cannot lower the minimum, the exact minimum so far [m].
C_SKIP, C_SKIP_MIN, C_MIN = range(3)


@njit(cache=True)
def capped_distance_kernel(m, d, xpos, xmat, contact, state, cap_m):  # type: ignore[no-untyped-def]
    """min(true distance, cap_m) [m] for a call every step, skipping provably-far steps, and the
    exact minimum over every call in ``state[C_MIN]`` (at most FAR_M). While the sphere bounds
    say every pair is at least cap_m + k·closing apart, the next k calls return ``cap_m``
    without work (``C_SKIP``); at least min + k·closing, the next k calls cannot lower the
    minimum (``C_SKIP_MIN``). ``CLOSING_M_PER_CALL`` bounds how much nearer human and robot get
    per call (8 mm per 1 ms step: 4 m/s each, above anything the scenarios script)."""
    low = state[C_MIN]
    need_cap, need_min = state[C_SKIP] <= 0.0, state[C_SKIP_MIN] <= 0.0
    if not need_cap:
        state[C_SKIP] -= 1.0
        need_min = need_min and low > cap_m  # else the distance is ≥ cap_m ≥ the minimum
    if not need_min and state[C_SKIP_MIN] > 0.0:
        state[C_SKIP_MIN] -= 1.0
    if not (need_cap or need_min):
        return cap_m
    lb, bound = _sphere_bounds_kernel(xpos, contact[0], contact[1], contact[2])
    limit = ((low if low > cap_m else cap_m) if need_min else cap_m) if need_cap else low
    if bound < limit:
        bound = exact_kernel(m, d, xpos, xmat, contact, lb, limit)
        if need_min:
            state[C_MIN] = min(low, bound)
    if need_cap and bound >= cap_m:
        state[C_SKIP] = float(int((bound - cap_m) / CLOSING_M_PER_CALL))
    if need_min and bound >= state[C_MIN]:
        state[C_SKIP_MIN] = float(int((bound - state[C_MIN]) / CLOSING_M_PER_CALL))
    return min(bound, cap_m) if need_cap else cap_m


@njit(cache=True)
def note_lower_bound(state, distance_m, cap_m):  # type: ignore[no-untyped-def]
    """A known lower bound [m] of the true distance lets the next calls skip more."""
    state[C_SKIP] = max(state[C_SKIP], float(int((distance_m - cap_m) / CLOSING_M_PER_CALL)))
    v = float(int((distance_m - state[C_MIN]) / CLOSING_M_PER_CALL))
    state[C_SKIP_MIN] = max(state[C_SKIP_MIN], v)


@njit(cache=True)
def exact_kernel(m, d, xpos, xmat, contact, lb, cap_m):  # type: ignore[no-untyped-def]
    """min(cap_m, ``mj_geomDistance`` − margin over every pair whose sphere bound ``lb`` is
    below cap_m) [m], visiting the pairs nearest first by the segment bound and stopping once
    that bound is not below the best distance (+ SKIP_SLACK_M)."""
    hg, rg, _, hseg, rrad, pair_h, pair_r, pair_e, fromto, slack = contact
    cand, tight = _candidates_kernel(xpos, xmat, hg, rg, hseg, rrad, lb, cap_m)
    best = cap_m
    for k in range(len(cand)):
        if tight[k] >= best + slack:
            break
        p = cand[k]
        e = pair_e[p]
        dist = mjc.mj_geomDistance(
            mjc.ptr(m), mjc.ptr(d), pair_h[p], pair_r[p], best + e, mjc.ptr(fromto.ctypes.data)
        )
        if dist < best + e:  # else dist = distmax: not nearer
            best = min(best, dist - e)
    return best


@njit(cache=True)
def _sphere_bounds_kernel(
    xpos: FloatArray, hg: NDArray[np.int64], rg: NDArray[np.int64], rhr: FloatArray
) -> tuple[FloatArray, float]:
    """Bounds |c_h − c_r| − (ρ_h + ρ_r) [m] (h, r) of geoms ``hg`` × ``rg`` with centres ``xpos``
    and summed bounding radii ``rhr`` (h, r), and their minimum: numpy's operations in numpy's
    order (the squares summed left to right)."""
    lb = np.empty((len(hg), len(rg)))
    lb_min = np.inf
    for i in range(len(hg)):
        h = hg[i]
        for j in range(len(rg)):
            r = rg[j]
            d0 = xpos[h, 0] - xpos[r, 0]
            d1 = xpos[h, 1] - xpos[r, 1]
            d2 = xpos[h, 2] - xpos[r, 2]
            v = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2) - rhr[i, j]
            lb[i, j] = v
            if v < lb_min or v != v:
                lb_min = v
    return lb, lb_min


@njit(cache=True)
def _candidates_kernel(
    xpos: FloatArray,
    xmat: FloatArray,
    hg: NDArray[np.int64],
    rg: NDArray[np.int64],
    hseg: FloatArray,
    rrad: FloatArray,
    lb: FloatArray,
    cap_m: float,
) -> tuple[NDArray[np.int64], FloatArray]:
    """The flat indices (h·r) of the pairs with ``lb`` (h, r) < cap_m, sorted by the bound
    |c_r − seg_h| − radius_h − rrad_r [m], and those bounds: seg_h the segment centre ±
    half-length · local z (xmat (ngeom, 9)'s third column), (half-length, radius) = hseg (h, 2)."""
    nr = len(rg)
    idx = np.empty(lb.size, dtype=np.int64)
    bound = np.empty(lb.size)
    n = 0
    for i in range(len(hg)):
        h = hg[i]
        half, radius = hseg[i, 0], hseg[i, 1]
        z0, z1, z2 = xmat[h, 2], xmat[h, 5], xmat[h, 8]
        for j in range(nr):
            if not lb[i, j] < cap_m:
                continue
            r = rg[j]
            p0 = xpos[r, 0] - xpos[h, 0]
            p1 = xpos[r, 1] - xpos[h, 1]
            p2 = xpos[r, 2] - xpos[h, 2]
            t = p0 * z0 + p1 * z1 + p2 * z2
            t = min(max(t, -half), half)
            q0, q1, q2 = p0 - t * z0, p1 - t * z1, p2 - t * z2
            b = np.sqrt(q0 * q0 + q1 * q1 + q2 * q2) - radius - rrad[j]
            # stable insertion sort (few candidates; np.argsort triples the compile time)
            k = n
            while k > 0 and bound[k - 1] > b:
                bound[k], idx[k] = bound[k - 1], idx[k - 1]
                k -= 1
            bound[k], idx[k] = b, i * nr + j
            n += 1
    return idx[:n], bound[:n]
