"""Unseen space is occupied: free space from sensor rays on a floor grid, fused over sensors.

The grid: square cells of side ``s`` (5 cm) over the floor. Per sensor frame (:class:`FreeSpace`)
a cell is seen free in two tiers, as ISO 13855 treats detection zones:

- whole slab: every sample of the cell's column (0.05, 0.10, ..., 1.95 m) is free: no part of a
  person is there;
- low tier (a camera: up to ``LOW_SLAB_TOP_M``; a scanner: its scan plane, every beam crossing
  the cell): nobody *stands* there, but a person standing within the intrusion distance
  ``C = max(0.85, 1.2 - 0.4 H)`` m may reach over it.

A sample is free when its ray returns beyond it (by ``FREE_TOL_M`` plus ``NOISE_SIGMAS`` of the
noise), or when the ray shows the static scene there and the sample lies on or in that surface
(nobody is inside a wall or the floor). Out of view, out of range, behind any hit, or on a lost
return (NaN): not free. A lone not-low-free cell is no place to stand (the sensors' minimum
object size). :func:`fuse` intersects the sensors' not-free sets, each grown by v_h times its age
and one cell diagonal, lets a person stand where no low tier was seen free and reach C from
there around walls, and :func:`separation_to_occupied` gives d_s as a lower bound of the walking
distance from the workspace circle to the nearest possibly occupied cell.

Why it is conservative (the argument, with its assumptions, is in ``docs/sensing.md``; the
tests check it against the simulator's ground truth on every library cell):
- a sample inside a body part is never free, and the thinnest part (the forearm, radius 45 mm)
  always holds a sample at 5 cm spacing; every footprint point is within r + s/sqrt(2) (< 8 cm)
  of a not-free cell centre, covered by the one-diagonal growth plus the half diagonal the query
  subtracts (10.6 cm at s = 5 cm: the resolution's price, ~66 ms at v_h);
- a person's reach beyond what is seen free is ISO 13855's C (the capsule human reaches about
  1.0 m from its legs, 0.65 m beyond its pelvis);
- growth uses an 8-neighbour chamfer distance, at most 1.0824 times the Euclidean one, so radii
  are scaled by that factor;
- walls and tall obstacles are not passed, reached over or through (:mod:`safety_sim.cell`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from safety_sim.cell import Box2D
from safety_sim.sensing.sensors import DepthCamera, LaserScanner, RayFrame, RaySensor

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

CHAMFER_FACTOR = 1.0824  # max of (1, sqrt 2)-chamfer / Euclidean distance
SAMPLE_HEIGHTS_M = np.round(np.arange(0.05, 1.951, 0.05), 6)
LOW_SLAB_TOP_M = 1.0  # a camera's low tier: legs, pelvis, lower torso
STATIC_BAND_M = 0.1  # a sample this far behind a static surface is in it (walls are thinner)
NOISE_SIGMAS = 4.0  # the noise band of a return (a 4-sigma outlier: 6e-5 of the returns)
FREE_TOL_M = 0.03  # a return must lie this far beyond a sample (+ NOISE_SIGMAS of the noise)


def iso13855_intrusion_m(height_m: float) -> float:
    """ISO 13855 intrusion distance C [m] for a horizontal detection plane at ``height_m``."""
    return max(0.85, 1.2 - 0.4 * height_m)


@dataclass(frozen=True)
class FloorGrid:
    """Cells of side ``cell_m`` [m]; cell (iy, ix) spans x0 + ix s .. x0 + (ix + 1) s."""

    x0_m: float = -5.0
    y0_m: float = -5.0
    cell_m: float = 0.05
    nx: int = 200
    ny: int = 200

    @staticmethod
    def around(center_xy_m: FloatArray, half_m: float, cell_m: float = 0.05) -> FloorGrid:
        """A square grid of half side ``half_m`` [m] centred on a point."""
        n = int(math.ceil(2.0 * half_m / cell_m))
        return FloorGrid(
            float(center_xy_m[0]) - n * cell_m / 2, float(center_xy_m[1]) - n * cell_m / 2,
            cell_m, n, n,
        )  # fmt: skip

    def centers(self) -> FloatArray:
        """Cell centres [m], shape (ny * nx, 2), row-major (index iy * nx + ix)."""
        xs = self.x0_m + (np.arange(self.nx) + 0.5) * self.cell_m
        ys = self.y0_m + (np.arange(self.ny) + 0.5) * self.cell_m
        gx, gy = np.meshgrid(xs, ys)
        return np.column_stack([gx.ravel(), gy.ravel()])

    def index_of(self, xy_m: FloatArray) -> IntArray:
        """Flat indices of the cells holding points (N, 2), -1 outside."""
        p = np.atleast_2d(np.asarray(xy_m, float))
        ix = np.floor((p[:, 0] - self.x0_m) / self.cell_m).astype(np.int64)
        iy = np.floor((p[:, 1] - self.y0_m) / self.cell_m).astype(np.int64)
        ok = (ix >= 0) & (ix < self.nx) & (iy >= 0) & (iy < self.ny)
        return np.where(ok, iy * self.nx + ix, -1)


@dataclass(frozen=True)
class CellMap:
    """The static facts of a cell on the grid.

    Attributes:
        grid: the floor grid.
        ring_m: Euclidean distance of each cell centre from the workspace circle [m] (ny*nx,),
            negative inside.
        reach_m: a lower bound of the walking distance from the circle to each cell centre [m]
            (ny*nx,): the larger of ``ring_m`` and the geodesic distance around the blocking
            boxes (8-neighbour path length / 1.0824, minus one cell diagonal for the corners a
            path may cut); inf where no path leads from outside the cell or a person's start
            (behind closed walls, in a pocket between walls and the circle): a person there
            cannot reach the robot.
        accessible: cells with a finite ``reach_m``.
        passable: cells a reach may pass, not in a blocking box (grown by half a cell diagonal)
            nor in the workspace circle (reaching into it is an entry), or None when the cell
            has no blocking box.
        standable: where a person may stand (ny*nx,): accessible, outside the circle, not in a
            blocking box.
        open_floor: cells not in a blocking box (grown by half a cell diagonal) (ny*nx,).
        band: accessible cells outside the circle nearer than ``band_m`` by ``reach_m``: the
            cells d_s is read from (farther ones read as the cap).
    """

    grid: FloorGrid
    ring_m: FloatArray
    reach_m: FloatArray
    accessible: BoolArray
    passable: BoolArray | None
    standable: BoolArray
    open_floor: BoolArray
    band: BoolArray

    @staticmethod
    def build(
        grid: FloorGrid,
        circle_center_xy_m: FloatArray,
        circle_radius_m: float,
        blocking: tuple[Box2D, ...] = (),
        seeds_xy_m: FloatArray | None = None,
        band_m: float = np.inf,
    ) -> CellMap:
        xy = grid.centers()
        ring = np.linalg.norm(xy - np.asarray(circle_center_xy_m, float), axis=1) - circle_radius_m
        half_diag = grid.cell_m / math.sqrt(2.0)
        # A blocking box is grown by half a cell diagonal so that a thin fence has no diagonal
        # gaps on the grid; the path may then be longer than the truth by that much at each end
        # it turns around, covered by the one-diagonal margin.
        clearance = np.full(len(xy), np.inf)
        for box in blocking:
            clearance = np.minimum(clearance, box.signed_distance(xy))
        passable = clearance > half_diag
        # People come from outside the cell (the grid's border) or start where a script puts
        # them; a pocket closed by walls and the circle is reached by no one.
        outside = passable & (ring > 0.0)
        labels, _ = ndimage.label(outside.reshape(grid.ny, grid.nx), structure=np.ones((3, 3)))
        lab = labels.ravel()
        edge = np.zeros((grid.ny, grid.nx), dtype=bool)
        edge[0, :] = edge[-1, :] = edge[:, 0] = edge[:, -1] = True
        keep = set(lab[edge.ravel()].tolist())
        if seeds_xy_m is not None and len(seeds_xy_m):
            idx = grid.index_of(seeds_xy_m)
            keep |= set(lab[idx[idx >= 0]].tolist())
        keep.discard(0)
        reached = np.isin(lab, sorted(keep))
        seed = np.where(reached & (ring <= grid.cell_m), np.maximum(ring, 0.0), np.inf)
        geo = geodesic_distance(reached, seed, grid.ny, grid.nx, grid.cell_m)
        lower = geo / CHAMFER_FACTOR - math.sqrt(2.0) * grid.cell_m
        reach = np.where(np.isfinite(geo), np.maximum(ring, lower), np.inf)
        accessible = np.isfinite(reach)
        standable = accessible & (ring > 0.0) & passable
        reach_passable = passable & (ring > 0.0) if blocking else None
        band = accessible & (ring > 0.0) & (reach < band_m)
        return CellMap(grid, ring, reach, accessible, reach_passable, standable, passable, band)


@numba.njit(cache=True)
def _sweep(
    d: FloatArray, passable: BoolArray, ny: int, nx: int, cell_m: float, sign: int,
    both_sides: bool, cap_m: float,
) -> bool:  # fmt: skip
    """One raster sweep of ``d`` (ny*nx,) [m], forward (``sign = 1``: rows, then columns,
    ascending) or backward (-1): each ``passable`` cell takes ``min(d, d_j + w_j)`` over the
    8-neighbours j the sweep has passed (all 8 with ``both_sides``), w = ``cell_m`` straight and
    sqrt 2 ``cell_m`` diagonal, unless that exceeds ``cap_m``. Returns whether a cell changed."""
    diag = math.sqrt(2.0) * cell_m
    changed = False
    for jy in range(ny):
        iy = jy if sign > 0 else ny - 1 - jy
        for jx in range(nx):
            ix = jx if sign > 0 else nx - 1 - jx
            i = iy * nx + ix
            if not passable[i]:
                continue
            best = d[i]
            for dy in range(-1, 2):
                y = iy + dy
                if y < 0 or y >= ny:
                    continue
                for dx in range(-1, 2):
                    x = ix + dx
                    ahead = sign * (3 * dy + dx)  # > 0: not passed yet; 0: the cell itself
                    if ahead == 0 or x < 0 or x >= nx or (ahead > 0 and not both_sides):
                        continue
                    v = d[y * nx + x] + (cell_m if dx == 0 or dy == 0 else diag)
                    if v < best:
                        best = v
            if best < d[i] and best <= cap_m:
                d[i] = best
                changed = True
    return changed


@numba.njit(cache=True)
def geodesic_distance(
    passable: BoolArray, seed: FloatArray, ny: int, nx: int, cell_m: float,
    cap_m: float = np.inf,
) -> FloatArray:  # fmt: skip
    """8-neighbour path length [m] from the seeded cells (their ``seed`` value, inf elsewhere)
    through ``passable`` cells, by chamfer sweeps repeated until nothing changes; lengths over
    ``cap_m`` are not propagated (they read inf)."""
    d = seed.copy()
    changed = True
    while changed:
        changed = _sweep(d, passable, ny, nx, cell_m, 1, True, cap_m)
        changed = _sweep(d, passable, ny, nx, cell_m, -1, True, cap_m) or changed
    return d


@numba.njit(cache=True)
def chamfer_distance(occupied: BoolArray, ny: int, nx: int, cell_m: float) -> FloatArray:
    """Distance [m] from each cell centre to the nearest ``occupied`` cell centre (ny*nx,), by the
    two-pass (1, sqrt 2) chamfer: >= the Euclidean distance, <= 1.0824 times it; inf if none."""
    d = np.where(occupied, 0.0, np.inf)
    every = np.ones(ny * nx, dtype=np.bool_)
    _sweep(d, every, ny, nx, cell_m, 1, False, np.inf)
    _sweep(d, every, ny, nx, cell_m, -1, False, np.inf)
    return d


@numba.njit(cache=True)
def _sample_free(d: float, z: float, tol: float, z_static: float) -> bool:
    """A sample at depth ``z`` is free when its ray returns beyond it (``d > z + tol``), or when
    the ray shows the static scene there (``d`` within ``tol`` of its static depth) and the
    sample lies on or in that static surface (within ``STATIC_BAND_M`` behind it): nobody is
    inside a wall or the floor. NaN (a lost return) frees nothing."""
    if d > z + tol:
        return True
    return abs(d - z_static) <= tol and z_static - tol <= z <= z_static + STATIC_BAND_M


@numba.njit(cache=True)
def _camera_free(
    dist: FloatArray, which: IntArray, cells: IntArray, pix: IntArray, depth: FloatArray,
    tol: FloatArray, static: FloatArray, n_low: int, full: BoolArray, low: BoolArray,
) -> None:  # fmt: skip
    """For the candidate columns ``which``: all samples free (the whole slab) and the lowest
    ``n_low`` free, into ``full``/``low`` (ny*nx,). Samples go up from the floor; -1 marks one
    out of view or out of range (not free)."""
    for c in which:
        k_bad = pix.shape[1]
        for k in range(pix.shape[1]):
            p = pix[c, k]
            if p < 0 or not _sample_free(dist[p], depth[c, k], tol[c, k], static[p]):
                k_bad = k
                break
        full[cells[c]] = k_bad == pix.shape[1]
        low[cells[c]] = k_bad >= n_low


@numba.njit(cache=True)
def _changed_columns(
    written: IntArray, n_written: int, ptr: IntArray, cols: IntArray, mark: BoolArray
) -> IntArray:
    """The candidate columns with a sample on a ray the cast changed from the static frame
    (``ptr``/``cols``: the columns per pixel, CSR)."""
    out = []
    for j in range(n_written):
        i = written[j]
        for q in range(ptr[i], ptr[i + 1]):
            c = cols[q]
            if not mark[c]:
                mark[c] = True
                out.append(c)
    result = np.array(out, dtype=np.int64)
    for c in result:
        mark[c] = False
    return result


@numba.njit(cache=True)
def _scanner_free(
    dist: FloatArray, cells: IntArray, beam0: IntArray, beam1: IntArray, far: FloatArray,
    tol: float, static: FloatArray, n_cells: int,
) -> BoolArray:  # fmt: skip
    """Per cell: every beam beam0..beam1 (inclusive) frees the cell's far side."""
    free = np.zeros(n_cells, dtype=np.bool_)
    for c in range(cells.shape[0]):
        ok = beam1[c] >= beam0[c]
        for i in range(beam0[c], beam1[c] + 1):
            if not _sample_free(dist[i], far[c], tol, static[i]):
                ok = False
                break
        free[cells[c]] = ok
    return free


@numba.njit(cache=True)
def _without_lone_cells(low: BoolArray, used: BoolArray, ny: int, nx: int) -> BoolArray:
    """``low`` (ny*nx,) with every used not-low-free cell whose four neighbours are all
    low-free (or unused) read as low-free; unused cells read low-free."""
    out = np.empty_like(low)
    for iy in range(ny):
        for ix in range(nx):
            i = iy * nx + ix
            if low[i] or not used[i]:
                out[i] = True
                continue
            evidence = 0  # not-free used neighbours
            if ix > 0:
                evidence += (not low[i - 1]) and used[i - 1]
            if ix < nx - 1:
                evidence += (not low[i + 1]) and used[i + 1]
            if iy > 0:
                evidence += (not low[i - nx]) and used[i - nx]
            if iy < ny - 1:
                evidence += (not low[i + nx]) and used[i + nx]
            out[i] = evidence == 0
    return out


class FreeSpace:
    """What one sensor's frame says about where a person may be, per cell.

    Two tiers, as ISO 13855 treats detection zones: a cell whose whole slab (0.05-1.95 m) is
    seen free holds no part of a person; a cell seen free only up to a height H holds nobody
    *standing* there, but someone standing within the intrusion distance C(H) may reach over
    it (:func:`fuse` combines the tiers of all sensors). A camera has both tiers
    (H = ``LOW_SLAB_TOP_M``: its low columns are seen where the tops are out of view); a
    scanner only the low one (H its scan height; nothing is whole-slab free).
    """

    def __init__(self, sensor: RaySensor, grid: FloorGrid, used: BoolArray | None = None) -> None:
        """``used``: the cells whose evidence the fusion reads (outside the circle, not in a
        wall; :func:`fuse` masks the others), None for all; the others read not free."""
        self.sensor, self.grid = sensor, grid
        self._used = np.ones(grid.nx * grid.ny, dtype=bool) if used is None else used
        self.n_cells = grid.nx * grid.ny
        self.static = np.ascontiguousarray(sensor.static_t)
        xy = grid.centers()
        if isinstance(sensor, DepthCamera):
            self.reach_m = iso13855_intrusion_m(LOW_SLAB_TOP_M)
            self._camera(sensor, xy)
        elif isinstance(sensor, LaserScanner):
            self.reach_m = iso13855_intrusion_m(sensor.spec.height_m)
            self._scanner(sensor, xy)
        else:
            raise TypeError(f"no free-space model for {type(sensor).__name__}")

    def _camera(self, cam: DepthCamera, xy: FloatArray) -> None:
        spec = cam.spec
        nh = len(SAMPLE_HEIGHTS_M)
        pts = np.empty((len(xy), nh, 3))
        pts[:, :, :2] = xy[:, None, :]
        pts[:, :, 2] = SAMPLE_HEIGHTS_M[None, :]
        u, v, z = cam.project(pts.reshape(-1, 3))
        w, h = spec.width_px, spec.height_px
        with np.errstate(invalid="ignore"):
            ok = (z >= spec.min_range_m) & (z <= spec.max_range_m)
            ok &= (u >= 0) & (u < w) & (v >= 0) & (v < h)
        ok = ok.reshape(len(xy), nh)
        self.n_low = int(np.sum(SAMPLE_HEIGHTS_M <= LOW_SLAB_TOP_M + 1e-9))
        cand = np.flatnonzero(ok[:, : self.n_low].all(axis=1) & self._used)
        ui = np.floor(np.nan_to_num(u.reshape(len(xy), nh)[cand])).astype(np.int64)
        vi = np.floor(np.nan_to_num(v.reshape(len(xy), nh)[cand])).astype(np.int64)
        self.cells = cand.astype(np.int64)
        self.pix = np.where(ok[cand], vi * w + ui, -1)
        self.depth = np.ascontiguousarray(z.reshape(len(xy), nh)[cand])
        sigma = spec.faults.noise_std_at_1m_m * self.depth**2
        self.tol = FREE_TOL_M + NOISE_SIGMAS * sigma
        # A frame differs from the empty cell only where the moving capsules are: the columns
        # per pixel (CSR) let a frame recompute just the columns those pixels touch.
        flat_c = np.repeat(np.arange(len(cand)), nh)[self.pix.ravel() >= 0]
        flat_p = self.pix.ravel()[self.pix.ravel() >= 0]
        order = np.argsort(flat_p, kind="stable")
        self._cols = np.ascontiguousarray(flat_c[order])
        self._ptr = np.searchsorted(flat_p[order], np.arange(w * h + 1)).astype(np.int64)
        self._mark = np.zeros(len(cand), dtype=bool)
        self._all = np.arange(len(cand), dtype=np.int64)
        self._static_full = np.zeros(self.n_cells, dtype=bool)
        self._static_low = np.zeros(self.n_cells, dtype=bool)
        _camera_free(
            self.static, self._all, self.cells, self.pix, self.depth, self.tol, self.static,
            self.n_low, self._static_full, self._static_low,
        )  # fmt: skip

    def _scanner(self, sc: LaserScanner, xy: FloatArray) -> None:
        spec = sc.spec
        d = xy - sc.origin_m[:2]
        rng = np.linalg.norm(d, axis=1)
        half_diag = self.grid.cell_m / math.sqrt(2.0)
        far = rng + half_diag
        ang = np.degrees(np.arctan2(d[:, 1], d[:, 0]))
        rel = (ang - (spec.heading_deg - spec.fov_deg / 2.0)) % 360.0
        half_w = np.degrees(np.arcsin(np.clip(half_diag / np.maximum(rng, 1e-9), 0.0, 1.0)))
        # beams that may cross the cell: within its angular half-width, one beam of slack
        i0 = np.floor((rel - half_w) / spec.resolution_deg).astype(np.int64)
        i1 = np.ceil((rel + half_w) / spec.resolution_deg).astype(np.int64)
        ok = (rng > 2.0 * half_diag) & (far <= spec.max_range_m) & self._used
        ok &= (i0 >= 0) & (i1 < sc.shape[1]) & (rel + half_w <= spec.fov_deg)
        cand = np.flatnonzero(ok)
        self.cells = cand.astype(np.int64)
        self.beam0, self.beam1 = i0[cand], i1[cand]
        self.far = far[cand]
        self.tol_m = FREE_TOL_M + NOISE_SIGMAS * spec.faults.noise_std_at_1m_m

    def view(self, frame: RayFrame) -> SensorView:
        """The frame as a :class:`SensorView`. A cell not low-free whose four neighbours all are
        counts as low-free (the sensors' minimum object size, as a safety scanner's detection
        capability): a standing person's legs are wider than a cell and hide the cells behind
        them, so their evidence is never a lone cell, while a noise outlier is. The whole-slab
        tier is not filtered, so a lone cell is still possibly occupied within reach of one."""
        full, low = self.tiers(frame)
        g = self.grid
        low = _without_lone_cells(low, self._used, g.ny, g.nx)
        return SensorView(frame.t_capture_s, full, low, self.reach_m)

    def tiers(self, frame: RayFrame) -> tuple[BoolArray, BoolArray]:
        """Cells this frame sees free over the whole slab, and up to the low tier (ny*nx,)."""
        n = self.n_cells
        if frame.dropped:
            return np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
        dist = np.ascontiguousarray(frame.dist.ravel())
        if isinstance(self.sensor, DepthCamera):
            full, low = self._static_full.copy(), self._static_low.copy()
            if np.shares_memory(frame.dist, self.sensor._t):  # no fault touched the frame
                sensor = self.sensor
                which = _changed_columns(
                    sensor.written, sensor.n_written, self._ptr, self._cols, self._mark
                )
            else:
                which = self._all
            _camera_free(
                dist, which, self.cells, self.pix, self.depth, self.tol, self.static,
                self.n_low, full, low,
            )  # fmt: skip
            return full, low
        low = _scanner_free(
            dist, self.cells, self.beam0, self.beam1, self.far, self.tol_m, self.static, n
        )
        return np.zeros(n, dtype=bool), low


def grow_by_one(mask: BoolArray, ny: int, nx: int) -> BoolArray:
    """The cells within one cell (8-neighbourhood) of ``mask`` (ny*nx,)."""
    m = mask.reshape(ny, nx)
    out = m.copy()
    out[1:, :] |= m[:-1, :]
    out[:-1, :] |= m[1:, :]
    rows = out.copy()
    out[:, 1:] |= rows[:, :-1]
    out[:, :-1] |= rows[:, 1:]
    return out.ravel()


@dataclass(frozen=True)
class SensorView:
    """One sensor's newest frame as free space: captured at ``t_s`` [s], the cells seen free
    over the whole slab and up to its low tier (ny*nx,), and that tier's reach C [m]."""

    t_s: float
    full: BoolArray
    low: BoolArray
    reach_m: float


def _grow(mask: BoolArray, radius_m: float, grid: FloorGrid) -> BoolArray:
    """``mask`` grown by ``radius_m`` plus one cell diagonal (the resolution's rounding)."""
    if radius_m <= 0.0:
        return grow_by_one(mask, grid.ny, grid.nx)
    d = chamfer_distance(mask, grid.ny, grid.nx, grid.cell_m)
    return d <= CHAMFER_FACTOR * radius_m + math.sqrt(2.0) * grid.cell_m + 1e-9


def fuse(views: list[SensorView], t_new_s: float, v_h_m_s: float, cells: CellMap) -> BoolArray:
    """The possibly occupied cells (ny*nx,) given every sensor's newest view.

    A place is free if some sensor saw it free recently enough: each sensor's not-free sets are
    grown by ``v_h (t_new - t_k)`` (a person may have walked that far into its free space since)
    and one cell diagonal, then intersected over the sensors:

    - a person may *stand* where no sensor saw the low tier free (and a person can stand:
      :attr:`CellMap.accessible`, outside the circle);
    - a cell no sensor saw free over the whole slab is possibly occupied if it lies within
      reach C of such a standing place, C being the smallest reach among the sensors that saw
      the cell's low tier free (the higher the tier seen free, the less a person can reach over
      it), around walls, not through them; a cell no sensor saw free at all is a standing place.
    """
    grid = cells.grid
    n = grid.nx * grid.ny
    standing = cells.standable.copy()
    not_full = np.ones(n, dtype=bool)
    # where no sensor saw the low tier free the cell is a standing place if it is standable; if
    # not (next to a wall), the standing evidence of whoever is there lies within the wall band
    # (CellMap.standable), and any sensor's reach covers it
    reach = np.full(n, max(v.reach_m for v in views))
    # Evidence inside the circle (the robot hiding its own space) or inside a wall does not
    # spread out of it: a body part whose only evidence lies inside the circle already crosses
    # it (and the frames before showed it outside, near the boundary); nobody is in a wall.
    outside = (cells.ring_m > 0.0) & cells.open_floor
    for v in views:
        age_m = v_h_m_s * max(t_new_s - v.t_s, 0.0)
        not_low = _grow(~v.low & outside, age_m, grid)
        standing &= not_low
        if v.full.any():  # a scanner sees no cell whole-slab free: its not-free set is all
            not_full &= _grow(~v.full & outside, age_m, grid)
        reach = np.where(not_low, reach, np.minimum(reach, v.reach_m))
    threshold = CHAMFER_FACTOR * reach + math.sqrt(2.0) * grid.cell_m + 1e-9
    near = chamfer_distance(standing, grid.ny, grid.nx, grid.cell_m)
    if cells.passable is not None:
        # Around walls the reach is the geodesic, never shorter than the straight chamfer: it
        # is needed only where the chamfer alone would make a cell of the band possibly
        # occupied, within the longest reach of such cells (a longer path cannot matter).
        cand = not_full & (near <= threshold) & cells.band
        if cand.any():
            cap = float(np.max(threshold))
            pad = int(math.ceil(cap / grid.cell_m)) + 1
            iy, ix = np.divmod(np.flatnonzero(cand), grid.nx)
            y0, y1 = max(iy.min() - pad, 0), min(iy.max() + pad + 1, grid.ny)
            x0, x1 = max(ix.min() - pad, 0), min(ix.max() + pad + 1, grid.nx)
            box = (slice(y0, y1), slice(x0, x1))
            sub = np.ascontiguousarray(np.where(standing, 0.0, np.inf).reshape(grid.ny, -1)[box])
            passable = np.ascontiguousarray(cells.passable.reshape(grid.ny, -1)[box])
            geo = geodesic_distance(
                passable.ravel(), sub.ravel(), y1 - y0, x1 - x0, grid.cell_m, cap
            )
            near2 = near.reshape(grid.ny, grid.nx).copy()
            near2[box] = geo.reshape(y1 - y0, x1 - x0)
            near = near2.ravel()
    return not_full & (near <= threshold)


def separation_to_occupied(cells: CellMap, occupied: BoolArray, cap_m: float) -> tuple[float, int]:
    """d_s [m]: from the workspace circle to the nearest possibly occupied accessible cell
    outside it (the walking distance's lower bound ``reach_m``), minus half a cell diagonal
    (a cell's points lie that far from its centre),
    clipped to [0, cap_m]; and that cell's flat index (-1 if none within the cap)."""
    mask = occupied & cells.accessible & (cells.ring_m > 0.0)
    if not mask.any():
        return cap_m, -1
    ring = np.where(mask, cells.reach_m, np.inf)
    i = int(np.argmin(ring))
    d = float(ring[i]) - cells.grid.cell_m / math.sqrt(2.0)
    return min(max(d, 0.0), cap_m), i
