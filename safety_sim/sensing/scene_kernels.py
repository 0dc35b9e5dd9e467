"""Compiled per-frame set-up of the analytic human-only capture (``PrimitiveRayScene``).

Why: around the two pixel kernels (``kernels.capsule_hits_into``, ``kernels.boxes_may_be_nearer``)
a frame spent ~0.3 ms in Python and small numpy calls: the mask's bounding box, which geoms are
live, cut off or around the camera, the rectangle intersections, the capsules' and the fallback
boxes' parameter rows. Here that bookkeeping is three kernel calls. The few reductions among
those steps (the camera-frame centres and axes, ``einsum`` dot products, ``linalg.norm``) are
numpy's calls on the very arrays the numpy formulation passes them, or ``reduction_kernels``
where a start-up probe found them equal on this host (their rounding depends on numpy's SIMD
loops and the BLAS, which a kernel cannot promise to repeat on every CPU); everything else is
element-wise and done here in the same operations and order, so the hits are bit-identical to
``PrimitiveRayScene.nearest_hits`` + ``kernels.gather_mask`` (``tests/test_scene_kernels.py``).

Caching: numba's cache of a kernel here holds the ``kernels`` functions it calls as they were
when it was compiled, and is only invalidated by a change of this file: after changing a kernel
of ``kernels`` that these call, touch this file (or clear ``__pycache__``).
"""

from __future__ import annotations

import numba
import numpy as np
import numpy.typing as npt

from safety_sim.kernel_cache import refresh_dependent_cache
from safety_sim.sensing.kernels import (
    MISS_PAD_M,
    MISS_PAD_REL,
    boxes_may_be_nearer,
    capsule_hits_into,
    gather_mask,
)

FloatArray = npt.NDArray[np.float64]

# Kernels here inline kernels of these modules: numba's cache must follow their sources too.
refresh_dependent_cache(__file__, ("kernels.py",))
IntArray = npt.NDArray[np.int64]

_INSIDE_MARGIN_M = 1e-6  # analytic_rays._INSIDE_MARGIN_M


@numba.njit(cache=True, nogil=True)
def mask_box(bounds: IntArray, n_mask: int) -> tuple[IntArray, npt.NDArray[np.bool_]]:
    """Bounding box and mask of the union of the first ``n_mask`` rectangles of ``bounds``.

    Args:
        bounds: Inclusive ``(u0, u1, v0, v1)`` rows (``geom_pixel_rects``); empty when
            u0 > u1 or v0 > v1.
        n_mask: How many of the first rows make the mask.

    Returns:
        The box, half-open ``(v0, v1, u0, u1)`` (all 0 when every rectangle is empty), and the
        mask over it, shape (v1 - v0, u1 - u0).
    """
    box = np.zeros(4, dtype=np.int64)
    first = True
    for i in range(n_mask):
        u0, u1, v0, v1 = bounds[i, 0], bounds[i, 1], bounds[i, 2], bounds[i, 3]
        if u0 <= u1 and v0 <= v1:
            if first:
                box[0], box[1], box[2], box[3] = v0, v1 + 1, u0, u1 + 1
                first = False
            else:
                box[0], box[1] = min(box[0], v0), max(box[1], v1 + 1)
                box[2], box[3] = min(box[2], u0), max(box[3], u1 + 1)
    in_box = np.zeros((box[1] - box[0], box[3] - box[2]), dtype=np.bool_)
    for i in range(n_mask):
        u0, u1, v0, v1 = bounds[i, 0], bounds[i, 1], bounds[i, 2], bounds[i, 3]
        if u0 <= u1 and v0 <= v1:
            in_box[v0 - box[0] : v1 + 1 - box[0], u0 - box[2] : u1 + 1 - box[2]] = True
    return box, in_box


@numba.njit(cache=True, nogil=True)
def _sub_rect(bounds: IntArray, row: int, box: IntArray, out: IntArray, n: int) -> bool:
    """``_intersect(box, half_open(bounds[row]))`` into ``out[n]``; False when empty."""
    u0, u1, v0, v1 = bounds[row, 0], bounds[row, 1], bounds[row, 2], bounds[row, 3]
    if not (u0 <= u1 and v0 <= v1):
        return False
    r0, r1 = max(box[0], v0), min(box[1], v1 + 1)
    r2, r3 = max(box[2], u0), min(box[3], u1 + 1)
    if not (r0 < r1 and r2 < r3):
        return False
    out[n, 0], out[n, 1], out[n, 2], out[n, 3] = r0, r1, r2, r3
    return True


@numba.njit(cache=True, nogil=True)
def scene_setup(
    centers: FloatArray,
    axes: FloatArray,
    dots: tuple[FloatArray, FloatArray, FloatArray],
    prim: tuple[IntArray, FloatArray, npt.NDArray[np.bool_], FloatArray, FloatArray],
    other: tuple[IntArray, FloatArray, npt.NDArray[np.bool_]],
    cutoff_m: float,
    box: IntArray,
    bounds: IntArray,
    row_of_geom: IntArray,
) -> tuple[IntArray, IntArray, FloatArray, IntArray, IntArray, IntArray]:
    """``nearest_hits``' choice of geoms for a scene of capsules and spheres only.

    Args:
        centers: Primitive centres in the camera frame (k, 3) (``offset @ camera_rot``).
        axes: Their axes in the camera frame, columns (k, 3, 3).
        dots: ``|offset|^2`` per primitive (k,), the camera in each primitive's coordinates
            (k, 3) (``_camera_inside``'s ``local``) and the distance camera-centre of each
            non-primitive geom (``_live_others``' ``gap``).
        prim: Per primitive: geom id, rbound, cut-off culled (BVH body), half length, radius.
        other: Per non-primitive geom: geom id, rbound, cut-off culled.
        cutoff_m: ``mj_multiRay``'s cutoff [m].
        box: The pixels worked on, half-open (v0, v1, u0, u1).
        bounds: Inclusive pixel bounds of the scene's geoms (``geom_pixel_rects``, >= 1 px of
            inflation), one row per geom of ``PrimitiveRayScene.geoms``.
        row_of_geom: Row of ``bounds`` per geom id (-1: not in the scene).

    Returns:
        ``ks``: the primitives to intersect (live, rectangle meeting the box), ascending;
        ``subs``: their rectangles within the box (n, 4); ``wev``: per such primitive the rows
        ``w = -centre``, ``e`` (the axis), ``w x e``, ``w - h e``, ``w + h e`` (5, n, 3);
        ``fallback``: the geoms left to ``mj_multiRay``, ascending; ``fb_sel`` / ``fb_subs``:
        those whose rectangle meets the box, and that rectangle.
    """
    ids, rbound, culled, half_len, radius = prim
    o_ids, o_rbound, o_culled = other
    off_sq, local, gap = dots
    k = ids.shape[0]
    live = np.zeros(k, dtype=np.bool_)
    inside_near = np.zeros(k, dtype=np.bool_)
    for i in range(k):
        far = np.sqrt(off_sq[i]) > cutoff_m + rbound[i]
        h = half_len[i]
        l0, l1, l2 = local[i, 0], local[i, 1], local[i, 2]
        axial = min(max(l2, -h), h)  # np.clip (finite values)
        dz = l2 - axial
        gap_i = np.sqrt(l0 * l0 + l1 * l1 + dz * dz)
        inside = gap_i <= radius[i] + _INSIDE_MARGIN_M
        live[i] = not (culled[i] and far) and not inside
        inside_near[i] = inside and not far
    n_fb = 0
    fallback = np.empty(o_ids.shape[0] + k, dtype=np.int64)
    for j in range(o_ids.shape[0]):
        if not (gap[j] > cutoff_m + o_rbound[j] and o_culled[j]):
            fallback[n_fb] = o_ids[j]
            n_fb += 1
    for i in range(k):
        if inside_near[i]:
            fallback[n_fb] = ids[i]
            n_fb += 1
    fallback = np.sort(fallback[:n_fb])
    ks = np.empty(k, dtype=np.int64)
    subs = np.empty((k, 4), dtype=np.int64)
    n = 0
    for i in range(k):
        if live[i] and _sub_rect(bounds, row_of_geom[ids[i]], box, subs, n):
            ks[n] = i
            n += 1
    wev = np.empty((5, n, 3))
    for a in range(n):
        i = ks[a]
        h = half_len[i]
        w0, w1, w2 = -centers[i, 0], -centers[i, 1], -centers[i, 2]
        e0, e1, e2 = axes[i, 0, 2], axes[i, 1, 2], axes[i, 2, 2]
        wev[0, a, 0], wev[0, a, 1], wev[0, a, 2] = w0, w1, w2
        wev[1, a, 0], wev[1, a, 1], wev[1, a, 2] = e0, e1, e2
        wev[2, a, 0] = w1 * e2 - w2 * e1  # analytic_rays._cross
        wev[2, a, 1] = w2 * e0 - w0 * e2
        wev[2, a, 2] = w0 * e1 - w1 * e0
        wev[3, a, 0], wev[3, a, 1], wev[3, a, 2] = w0 - h * e0, w1 - h * e1, w2 - h * e2
        wev[4, a, 0], wev[4, a, 1], wev[4, a, 2] = w0 + h * e0, w1 + h * e1, w2 + h * e2
    fb_sel = np.empty(n_fb, dtype=np.int64)
    fb_subs = np.empty((n_fb, 4), dtype=np.int64)
    m = 0
    for j in range(n_fb):
        if _sub_rect(bounds, row_of_geom[fallback[j]], box, fb_subs, m):
            fb_sel[m] = fallback[j]
            m += 1
    return ks[:n], subs[:n], wev, fallback, fb_sel[:m], fb_subs[:m]


@numba.njit(cache=True, nogil=True, error_model="numpy")
def capsules_into(
    dist: FloatArray,
    geom: npt.NDArray[np.int32],
    box: IntArray,
    grid_xy: tuple[FloatArray, FloatArray],
    subs: IntArray,
    ks: IntArray,
    prim: tuple[IntArray, FloatArray, npt.NDArray[np.bool_], FloatArray, FloatArray],
    wev: FloatArray,
    sums: tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray],
) -> None:
    """``_merge_compiled`` for capsules and spheres only: their parameter rows from
    :func:`scene_setup`'s ``wev`` and the numpy dot products ``sums`` (``w . e``,
    ``|w x e|^2``, ``|w - h e|^2``, ``|w + h e|^2``, ``|w|^2``), then one
    ``kernels.capsule_hits_into`` call."""
    n = ks.shape[0]
    if n == 0:
        return
    ids, _, _, half_len, radius = prim
    wa, s_wxe, s_top, s_bottom, s_w = sums
    params = np.empty((n, 12))
    geom_ids = np.empty(n, dtype=np.int64)
    all_ahead = True
    for a in range(n):
        i = ks[a]
        h, r = half_len[i], radius[i]
        for j in range(3):
            params[a, j] = wev[1, a, j]
            params[a, 3 + j] = wev[0, a, j]
        params[a, 6] = wa[a]
        params[a, 7] = s_wxe[a] - r * r
        params[a, 8] = s_top[a] - r * r
        params[a, 9] = s_bottom[a] - r * r
        params[a, 10] = h
        bound = (h + r) * (1.0 + MISS_PAD_REL) + MISS_PAD_M
        params[a, 11] = s_w[a] - bound * bound
        ahead = -wev[0, a, 2] + abs(wev[1, a, 2]) * h + r < 0.0  # centres z = -w z
        all_ahead = all_ahead and ahead and abs(wa[a]) > h
        geom_ids[a] = ids[i]
    capsule_hits_into(dist, geom, box, grid_xy, subs, params, geom_ids, not all_ahead)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def boxes_and_gather(
    dist: FloatArray,
    geom: npt.NDArray[np.int32],
    box: IntArray,
    grid_xy: tuple[FloatArray, FloatArray],
    fb_subs: IntArray,
    box_frame: tuple[FloatArray, FloatArray, FloatArray],
    in_box: npt.NDArray[np.bool_],
    width_px: int,
) -> tuple[IntArray, FloatArray, npt.NDArray[np.int32], IntArray]:
    """``_may_be_nearer`` (compiled branch) and ``kernels.gather_mask`` in one call.

    Args:
        box_frame: Per fallback geom of ``fb_subs``: its ``geom_aabb`` box's axes in the camera
            frame (m, 3, 3), the camera in box coordinates ``lp`` (m, 3) and ``geom_aabb``
            (m, 6), as ``_may_be_nearer`` computes them.
    """
    cast = np.zeros(dist.shape, dtype=np.bool_)
    m = fb_subs.shape[0]
    if m:
        box_axes, lp, aabb = box_frame
        params = np.empty((m, 15))
        for k in range(m):
            for j in range(3):
                for i in range(3):
                    params[k, 3 * j + i] = box_axes[k, i, j]
                half = aabb[k, 3 + j] + _INSIDE_MARGIN_M
                params[k, 9 + j] = -half - lp[k, j]
                params[k, 12 + j] = half - lp[k, j]
        boxes_may_be_nearer(cast, dist, box, grid_xy, fb_subs, params)
    return gather_mask(in_box, (dist, geom, cast), box, width_px)
