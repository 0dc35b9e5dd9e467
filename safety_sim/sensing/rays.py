"""One way to cast a sensor's rays: a cached static scene plus the moving capsules.

Every sensor (depth camera, laser scanner) is a fixed origin and a fixed bundle of rays laid out
as an (H, W) grid (a scanner is one row). A frame's hit distance per ray is

    t = min(t_static, min_k t_capsule_k)

- ``t_static``: the world's static geoms (floor, walls, obstacles: geom group 0) cast once with
  ``mujoco.mj_multiRay`` when the sensor is built; they never move.
- the moving geoms as capsules: the humans' capsules exactly (they *are* capsules), the robot's
  links as capsules that **enclose** their collision meshes (fitted once, :func:`enclosing_capsule`)
  grown by ``ROBOT_PAD_M`` so they also enclose the visual meshes, which exceed the collision
  meshes by up to 6.5 mm. A robot capsule hides at least what the real link hides, so the free
  space behind it is never larger than the truth: the sensor is conservative about the robot.

Distances are in units of the (non-normalised) ray vectors: a camera's rays ``(x_n, y_n, -1)``
give the depth along the optical axis, a scanner's unit rays the range [m]. A miss is ``inf``.
Rays that start inside a capsule report distance 0 (everything behind is hidden).

The moving capsules are only tested on the rays of their bounding rectangle (``rects``, given by
the sensor), so a frame costs the pixels the moving geoms cover, not the whole image.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numba
import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

GROUP_STATIC = 0  # scene.py: floor, walls, obstacles
ROBOT_PAD_M = 0.01  # visual meshes exceed the collision meshes by up to 6.5 mm


def enclosing_capsule(vertices_m: FloatArray) -> tuple[FloatArray, FloatArray, float]:
    """A capsule that contains every vertex (N, 3): its axis the principal direction.

    With ``t_i`` the axial and ``rho_i`` the radial coordinate of vertex i about the centroid and
    axis, radius ``r = max rho_i``; the segment ``[t_lo, t_hi]`` is the shortest for which each
    vertex lies in the cylinder or a cap: ``t_hi = max_i (t_i - sqrt(r^2 - rho_i^2))`` and
    ``t_lo = min_i (t_i + sqrt(r^2 - rho_i^2))``. Returns (a, b, r) in the vertices' frame.
    """
    v = np.asarray(vertices_m, dtype=float)
    c = v.mean(axis=0)
    _, _, vt = np.linalg.svd(v - c, full_matrices=False)
    axis = vt[0]
    t = (v - c) @ axis
    rho = np.linalg.norm((v - c) - np.outer(t, axis), axis=1)
    r = float(rho.max())
    slack = np.sqrt(np.maximum(r * r - rho * rho, 0.0))
    t_hi, t_lo = float(np.max(t - slack)), float(np.min(t + slack))
    if t_hi < t_lo:  # a sphere suffices
        t_hi = t_lo = 0.5 * (t_hi + t_lo)
        r = float(np.max(np.linalg.norm(v - (c + t_hi * axis), axis=1)))
    return c + t_lo * axis, c + t_hi * axis, r


@dataclass(frozen=True)
class MovingCapsules:
    """The moving geoms as capsules in their geoms' frames.

    Attributes:
        geom_id: the MuJoCo geom each capsule stands for, shape (K,).
        a_local_m, b_local_m: end points in the geom frame [m], shape (K, 3).
        radius_m: radii [m], shape (K,).
    """

    geom_id: IntArray
    a_local_m: FloatArray
    b_local_m: FloatArray
    radius_m: FloatArray

    @staticmethod
    def build(
        model: mujoco.MjModel, human_geoms: IntArray, robot_geoms: IntArray
    ) -> MovingCapsules:
        ids, a, b, r = [], [], [], []
        for g in human_geoms:  # MuJoCo capsules: radius size[0], half-length size[1] along z
            half = float(model.geom_size[g, 1])
            ids.append(int(g))
            a.append((0.0, 0.0, -half))
            b.append((0.0, 0.0, half))
            r.append(float(model.geom_size[g, 0]))
        for g in robot_geoms:
            ids.append(int(g))
            if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH:
                mesh = model.geom_dataid[g]
                start, n = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
                pa, pb, pr = enclosing_capsule(model.mesh_vert[start : start + n])
            else:  # any other primitive: its bounding sphere
                pa = pb = np.zeros(3)
                pr = float(model.geom_rbound[g])
            a.append(tuple(pa))
            b.append(tuple(pb))
            r.append(pr + ROBOT_PAD_M)
        return MovingCapsules(
            np.array(ids, dtype=np.int64),
            np.array(a, dtype=float).reshape(-1, 3),
            np.array(b, dtype=float).reshape(-1, 3),
            np.array(r, dtype=float),
        )

    def world(self, data: mujoco.MjData) -> tuple[FloatArray, FloatArray]:
        """End points in the world at ``data``'s geom poses [m], two arrays (K, 3)."""
        pos = data.geom_xpos[self.geom_id]
        rot = data.geom_xmat[self.geom_id].reshape(-1, 3, 3)
        a = pos + np.einsum("kij,kj->ki", rot, self.a_local_m)
        b = pos + np.einsum("kij,kj->ki", rot, self.b_local_m)
        return a, b


def static_hits(
    model: mujoco.MjModel, data: mujoco.MjData, origin_m: FloatArray, rays: FloatArray
) -> tuple[FloatArray, IntArray]:
    """Hits of the static geoms (group 0) along ``rays`` (N, 3) from ``origin_m``: distance in
    ray units (inf for none) and geom id (-1), each (N,)."""
    n = len(rays)
    dist = np.empty(n)
    geom = np.empty(n, dtype=np.int32)
    groups = np.zeros(mujoco.mjNGROUP, dtype=np.uint8)
    groups[GROUP_STATIC] = 1
    mujoco.mj_multiRay(
        model, data, np.asarray(origin_m, dtype=float), np.ascontiguousarray(rays).ravel(),
        groups, 1, -1, geom, dist, None, n, mujoco.mjMAXVAL,
    )  # fmt: skip
    miss = geom < 0
    dist[miss] = np.inf
    return dist, geom.astype(np.int64)


@numba.njit(cache=True)
def restore_written(
    t: FloatArray, g: IntArray, static_t: FloatArray, static_g: IntArray, mark: BoolArray,
    written: IntArray, n_written: int,
) -> None:  # fmt: skip
    """Put the static hits back on the rays a cast changed, and clear their marks."""
    for j in range(n_written):
        i = written[j]
        t[i] = static_t[i]
        g[i] = static_g[i]
        mark[i] = False


@numba.njit(cache=True)
def rect_points(
    t: FloatArray, g: IntArray, rays: FloatArray, origin: FloatArray, owner_of_geom: IntArray,
    rect: IntArray, width: int,
) -> tuple[FloatArray, IntArray]:  # fmt: skip
    """The hit points [m] (N, 3) of the rays in ``rect`` (v0, v1, u0, u1) whose geom has an
    owner (``owner_of_geom[geom] >= 0``: a person's), and those owners (N,)."""
    n = 0
    for v in range(rect[0], rect[1]):
        for u in range(rect[2], rect[3]):
            gi = g[v * width + u]
            if gi >= 0 and owner_of_geom[gi] >= 0:
                n += 1
    pts = np.empty((n, 3))
    owner = np.empty(n, dtype=np.int64)
    j = 0
    for v in range(rect[0], rect[1]):
        for u in range(rect[2], rect[3]):
            i = v * width + u
            gi = g[i]
            if gi >= 0 and owner_of_geom[gi] >= 0:
                for a in range(3):
                    pts[j, a] = origin[a] + t[i] * rays[i, a]
                owner[j] = owner_of_geom[gi]
                j += 1
    return pts, owner


@numba.njit(cache=True)
def cast_capsules(
    origin: FloatArray,
    rays: FloatArray,
    width: int,
    rects: IntArray,
    a: FloatArray,
    b: FloatArray,
    radius: FloatArray,
    geom: IntArray,
    max_t: float,
    t_out: FloatArray,
    id_out: IntArray,
    mark: BoolArray,
    written: IntArray,
    n_written: int,
) -> int:
    """Lower ``t_out``/``id_out`` (N,) where capsule k (a[k]→b[k], radius[k], geom[k]) is hit
    first and no farther than ``max_t`` (the sensor's range), testing only the rays of its
    rectangle ``rects[k] = (v0, v1, u0, u1)`` (half-open rows
    and columns of the (N / width, width) ray grid). Rays are (N, 3), not necessarily unit.
    Every ray it changes is listed once in ``written[n_written:]`` (``mark`` (N,) says which
    are listed); returns the new count.

    A ray from outside a (convex) capsule hits it at the first root >= 0 of the infinite
    cylinder within the segment's span, else at the nearer end sphere; from inside, at 0."""
    # nearest capsules first: a farther one skips the rays a nearer hit already ends before it
    order = np.empty(a.shape[0])
    for k in range(a.shape[0]):
        cx = 0.5 * (a[k, 0] + b[k, 0]) - origin[0]
        cy = 0.5 * (a[k, 1] + b[k, 1]) - origin[1]
        cz = 0.5 * (a[k, 2] + b[k, 2]) - origin[2]
        half = 0.5 * np.sqrt((b[k, 0] - a[k, 0]) ** 2 + (b[k, 1] - a[k, 1]) ** 2
                             + (b[k, 2] - a[k, 2]) ** 2)  # fmt: skip
        order[k] = np.sqrt(cx * cx + cy * cy + cz * cz) - half - radius[k]
    for k in np.argsort(order):
        near_k = order[k]  # no point of capsule k is nearer the origin than this [m]
        v0, v1, u0, u1 = rects[k, 0], rects[k, 1], rects[k, 2], rects[k, 3]
        bax, bay, baz = b[k, 0] - a[k, 0], b[k, 1] - a[k, 1], b[k, 2] - a[k, 2]
        oax, oay, oaz = origin[0] - a[k, 0], origin[1] - a[k, 1], origin[2] - a[k, 2]
        obx, oby, obz = origin[0] - b[k, 0], origin[1] - b[k, 1], origin[2] - b[k, 2]
        baba = bax * bax + bay * bay + baz * baz
        baoa = bax * oax + bay * oay + baz * oaz
        oaoa = oax * oax + oay * oay + oaz * oaz
        obob = obx * obx + oby * oby + obz * obz
        rr = radius[k] * radius[k]
        # Is the origin inside the capsule? (distance from the segment <= r)
        y0 = baoa / baba if baba > 0.0 else 0.0
        if y0 <= 0.0:
            inside = oaoa <= rr
        elif y0 >= 1.0:
            inside = obob <= rr
        else:
            inside = oaoa - y0 * baoa <= rr
        for v in range(v0, v1):
            for u in range(u0, u1):
                i = v * width + u
                if inside:
                    if t_out[i] > 0.0:
                        t_out[i] = 0.0
                        id_out[i] = geom[k]
                        if not mark[i]:
                            mark[i] = True
                            written[n_written] = i
                            n_written += 1
                    continue
                dx, dy, dz = rays[i, 0], rays[i, 1], rays[i, 2]
                dd = dx * dx + dy * dy + dz * dz
                if t_out[i] * t_out[i] * dd <= near_k * near_k and near_k > 0.0:
                    continue  # the ray already ends before the capsule begins
                bard = bax * dx + bay * dy + baz * dz
                rdoa = dx * oax + dy * oay + dz * oaz
                t = np.inf
                body = False
                qa = baba * dd - bard * bard
                if qa > 1e-12 * baba * dd:
                    qb = baba * rdoa - baoa * bard
                    qc = baba * oaoa - baoa * baoa - rr * baba
                    h = qb * qb - qa * qc
                    if h < 0.0:
                        continue  # misses the infinite cylinder, so the capsule
                    tc = (-qb - np.sqrt(h)) / qa
                    y = baoa + tc * bard
                    if 0.0 < y < baba:
                        if tc < 0.0:
                            continue  # the body entry behind an origin outside: no hit ahead
                        t = tc
                        body = True
                if not body:
                    for s in range(2):
                        if s == 0:
                            ocx, ocy, ocz, ococ = oax, oay, oaz, oaoa
                        else:
                            ocx, ocy, ocz, ococ = obx, oby, obz, obob
                        sb = dx * ocx + dy * ocy + dz * ocz
                        h = sb * sb - dd * (ococ - rr)
                        if h >= 0.0:
                            ts = (-sb - np.sqrt(h)) / dd
                            if 0.0 <= ts < t:
                                t = ts
                if t < t_out[i] and t <= max_t:
                    t_out[i] = t
                    id_out[i] = geom[k]
                    if not mark[i]:
                        mark[i] = True
                        written[n_written] = i
                        n_written += 1
    return n_written
