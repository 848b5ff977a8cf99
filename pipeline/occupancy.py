"""Occupancy grid: chessboard -> what the planner may drive through.

Method
------
The occupancy step of the chessboard planner (elevation map -> chessboard ->
**occupancy grid** -> convex cells -> via-points), at the elevation map's
resolution (``Chessboard.fine_geometry``: ``k = cell_size / resolution`` map
cells per chessboard cell edge, aligned to world multiples of the cell size):

1. **Raw occupancy** (``raw``): every map cell of a chessboard cell that is
   not FREE_GOOD -- obstacle or too steep, poorly measured (blue and yellow)
   or unknown.  With ``terrain.obstacle_footprint = "points"`` (default) a
   cell that is an obstacle *only* by the h_max test (not too steep, good
   measures) marks only its map cells lying h_max or more from its robust
   ground plane, plus its unknown ones: the obstacle band is then the
   obstacle itself, not the whole chessboard cell (PLANNING_NOTES.md,
   "Obstacle bands wider than the obstacle").  ``"cell"`` marks the whole cell.
2. **Connection condition** (``blocked_x``, ``blocked_y``, ``blocked``): two
   4-neighbouring ground cells (FREE_GOOD, or obstacle-by-points cells whose
   plane is the ground) are joined only if their planes, evaluated at the
   midpoint of their shared edge, differ by at most ``terrain.max_step_m``.
   A blocked border marks the one-map-cell-wide line on *both* sides of the
   shared edge (a two-map-cell-wide wall, which 4- and 8-connected paths
   alike cannot cross, and which still leaves both cells' interiors free).
   The same condition at the map resolution (``steps``, :func:`step_points`):
   free ground map cells where the height changes by more than
   ``terrain.max_step_m`` over a run of one to a few map cells (only runs over
   which a climbable slope rises less than three quarters of max_step) are
   raw-occupied too -- a kerb inside a chessboard cell tilts the cell's plane
   instead of failing the border test, and the map smooths it over two or
   three map cells.  Obstacle and unknown map cells are left out of the runs,
   so a box's edge does not widen the box.
3. **Footprint** (cold start, PLANNING_NOTES.md "The blind zone at the
   start"): when ``planning.footprint_known``, every map cell that the disk of
   ``planning.robot_radius_m`` around a visited pose overlaps is known
   traversable: it is cleared from ``raw`` and from ``unknown`` *before*
   inflation.  The robot stood there, so anything seen there is not a true
   obstacle.  Overlap (not "centre inside the disk") guarantees that the
   pose's own map cell stays free after inflation by the same radius.  The
   grid is extended by whole (unknown) chessboard cells so that it covers
   every visited pose and ``robot_xy`` with a margin of the radius plus two
   map cells: the robot never starts off the grid.
   Disks at the poses alone leave the centre no room between them (a disk
   shrunk by its own radius is its centre): with ``trail_xy``, the poses in
   driving order, the straight segments between consecutive poses that are
   close and nearly straight (``TRAIL_MAX_GAP_M``,
   ``TRAIL_MAX_DEVIATION_M``) are driven ground too: the disks along them are
   footprint, and the map cells their centre line crosses (4-connected) stay
   free after inflation, so a goal back on the driven trail is reachable.
4. **Inflation** (``inflated``): map cells whose centre is within
   ``robot_radius_m`` (``<=``) of the centre of a raw-occupied map cell, by the
   exact Euclidean distance transform (:func:`pipeline.grid.distance_to`).
   Outside the grid counts as occupied (it is unseen), so free space keeps the
   radius from the grid edge.  ``clearance_m`` is that distance field (metres
   from each map cell centre to the nearest raw-occupied centre or to the
   first centre outside the grid) for the planner's clearance checks.
5. **Hole filling** (``reachable``): free components (4-connected: the safe
   choice, regions touching only at a corner are separate) that do not hold
   the robot become occupied.  The anchor is the map cell holding
   ``robot_xy`` (else the last visited pose) when it is free; when the robot
   stands in inflated or unknown space, the anchor is the *nearest free map
   cell* (Euclidean, centre to ``robot_xy``) and ``robot_free`` is False, so
   the planner can explain.  At a cold start the robot's free component can
   lie wholly inside the footprint of its visited poses (the ground it has
   seen begins beyond the blind zone): then the nearest free component beyond
   it is kept as well (``island_ij`` set), so that the seen ground is not
   filled as a "hole"; the two are not connected, and the planner or the
   exploration loop (look-around, start apron) decides what to do.  Without
   any robot position no hole is filled.

``explain(i, j)`` says in one sentence why a map cell is free or occupied
(for the app's inspector).  Everything is vectorised: no Python loop over map
cells, chessboard cells or poses.

``unknown`` marks the map cells of UNKNOWN, FREE_POOR and OCCUPIED_POOR cells
(minus the footprint): the planner's unknown frontier is where free space
meets it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numba
import numpy as np
from scipy import ndimage

from pipeline.errors import InputError
from pipeline.grid import GridGeometry, distance_to, within
from pipeline.params import Params
from pipeline.terrain import Chessboard, TerrainClass

#: 4-connectivity used for hole filling.
FOUR_CONNECTED = ndimage.generate_binary_structure(2, 1)


@dataclass(frozen=True, eq=False)
class OccupancyGrid:
    """Binary map the planner sees, at the elevation map resolution.

    Attributes
    ----------
    geometry : GridGeometry
        Fine grid (map resolution), shape ``(H, W)``, aligned to world multiples of
        the chessboard cell size; covers the chessboard and the visited poses.
    occupied : ndarray of bool, shape (H, W)
        Final: raw, inflated by the robot radius, holes filled.
    raw : ndarray of bool, shape (H, W)
        Before inflation: occupied/poor/unknown cells, blocked borders, footprint cleared.
    unknown : ndarray of bool, shape (H, W)
        Map cells of UNKNOWN or poorly measured chessboard cells (footprint excluded).
    inflated : ndarray of bool, shape (H, W)
        ``raw`` inflated by ``robot_radius_m``, before hole filling.
    reachable : ndarray of bool, shape (H, W)
        Free map cells of the component the robot is in (or nearest to); ``~occupied``.
    clearance_m : ndarray of float32, shape (H, W)
        Distance from each map cell centre to the nearest raw-occupied centre (or the
        grid's outside), metres; 0 on raw-occupied cells, inf when nothing is occupied.
    blocked : ndarray of bool, shape (H, W)
        Map cells marked by the connection condition.
    footprint : ndarray of bool, shape (H, W)
        Map cells cleared as the footprint of visited poses.
    cell_geometry : GridGeometry
        The chessboard grid extended to this grid, shape ``(h, w)``, ``H = h*k``.
    blocked_x : ndarray of bool, shape (h, w-1)
        Border between cells [i, j] and [i, j+1] fails the connection condition.
    blocked_y : ndarray of bool, shape (h-1, w)
        Border between cells [i, j] and [i+1, j] fails the connection condition.
    cell_offset : tuple of int
        (di, dj): chessboard cell [i, j] is ``cell_geometry`` cell [i+di, j+dj].
    robot_ij : tuple of int or None
        Map cell holding the robot position used for hole filling.
    anchor_ij : tuple of int or None
        Free map cell whose component is kept (the robot's own cell when it is free).
    robot_free : bool or None
        Whether the robot's map cell is free after inflation (None without a robot).
    island_ij : tuple of int or None
        Set at a cold start: the robot's free component lies wholly in the footprint of
        visited poses (no seen ground in it); then ``anchor_ij`` is the nearest free map
        cell beyond it, whose component is kept as well, and this is the robot's own cell.
    cell_cls : ndarray of uint8, shape (h, w)
        Chessboard classes on ``cell_geometry`` (the extension is UNKNOWN).
    step_x, step_y : ndarray of float32, shapes (h, w-1) and (h-1, w)
        ``|difference|`` of the two cells' plane heights at the midpoint of their
        shared edge, metres (NaN unless both are ground cells).
    chessboard : Chessboard
        The chessboard this grid was built from (for :meth:`explain`).
    robot_radius_m, max_step_m : float
        The inflation radius and connection threshold used.
    steps : ndarray of bool, shape (H, W)
        Map cells of free ground marked by the map-resolution step test
        (:func:`step_points`; part of ``raw``).
    trail : ndarray of bool, shape (H, W)
        Map cells the centre line of the driven trail crosses (step 3): part of the
        footprint, and free after inflation however near an occupied cell they lie.
    """

    geometry: GridGeometry
    occupied: np.ndarray
    raw: np.ndarray
    unknown: np.ndarray
    inflated: np.ndarray = None
    reachable: np.ndarray = None
    clearance_m: np.ndarray = None
    blocked: np.ndarray = None
    footprint: np.ndarray = None
    cell_geometry: GridGeometry = None
    blocked_x: np.ndarray = None
    blocked_y: np.ndarray = None
    cell_offset: tuple = (0, 0)
    robot_ij: tuple | None = None
    anchor_ij: tuple | None = None
    robot_free: bool | None = None
    island_ij: tuple | None = None
    cell_cls: np.ndarray = None
    step_x: np.ndarray = None
    step_y: np.ndarray = None
    chessboard: Chessboard | None = None
    robot_radius_m: float = 0.0
    max_step_m: float = 0.0
    steps: np.ndarray = None
    trail: np.ndarray = None

    @property
    def free(self) -> np.ndarray:
        """bool (H, W): ``~occupied``."""
        return ~self.occupied

    @property
    def unseen(self) -> np.ndarray:
        """bool (H, W): map cells of UNKNOWN chessboard cells (never measured), footprint excluded.

        Unlike ``unknown`` it leaves out the poorly measured cells: they were seen, and the
        planner treats them as occupied.
        """
        if self.cell_cls is None or self.cell_geometry is None or self.cell_geometry.rows == 0:
            return np.asarray(self.unknown, bool).copy()
        k = self.geometry.rows // self.cell_geometry.rows
        out = _up(self.cell_cls == TerrainClass.UNKNOWN, k)
        if self.footprint is not None:
            out &= ~self.footprint
        return out

    def free_at(self, xy) -> np.ndarray:
        """True where world points (..., 2) fall in a free map cell (False off the grid)."""
        i, j = self.geometry.world_to_index(xy)
        inside = self.geometry.contains(i, j)
        if self.occupied.size == 0:
            return np.zeros(np.shape(inside), bool)
        ic = np.clip(i, 0, self.geometry.rows - 1)
        jc = np.clip(j, 0, self.geometry.cols - 1)
        return inside & ~self.occupied[ic, jc]

    def blocked_segments(self) -> np.ndarray:
        """World end points of every blocked border, float64 (K, 2, 2) ([[x0, y0], [x1, y1]])."""
        g = self.cell_geometry
        s = g.resolution_m
        ox, oy = g.origin_xy
        i, j = np.nonzero(self.blocked_x)
        x = ox + (j + 1) * s
        sx = np.stack([np.stack([x, oy + i * s], -1), np.stack([x, oy + (i + 1) * s], -1)], 1)
        i, j = np.nonzero(self.blocked_y)
        y = oy + (i + 1) * s
        sy = np.stack([np.stack([ox + j * s, y], -1), np.stack([ox + (j + 1) * s, y], -1)], 1)
        return np.concatenate([sx, sy]).astype(np.float64)

    def explain(self, i: int, j: int) -> str:
        """One sentence saying why map cell ``[i, j]`` is free or occupied, with the numbers.

        Raises
        ------
        InputError
            When ``(i, j)`` lies outside the grid.
        """
        i, j = int(i), int(j)
        g = self.geometry
        if not bool(g.contains(i, j)):
            raise InputError("occupancy", f"map cell ({i}, {j})",
                             f"outside the occupancy grid of {g.rows} x {g.cols} cells")
        x, y = g.index_to_world(i, j)
        where = f"Map cell ({i}, {j}) at x={x:.2f}, y={y:.2f} m"
        k = int(round(self.cell_geometry.resolution_m / g.resolution_m))
        ci, cj = i // k, j // k
        li, lj = i - ci * k, j - cj * k
        r = self.robot_radius_m
        clear = float(self.clearance_m[i, j]) if self.clearance_m is not None else float("nan")
        fp = " (inside the footprint of a visited pose: known traversable)" if self.footprint[i, j] else ""
        if self.raw[i, j]:
            if self.steps is not None and self.steps[i, j] and not self.blocked[i, j]:
                return (f"{where} is occupied: the ground here rises by more than max_step "
                        f"{self.max_step_m:.3f} m within a few map cells (a step such as a kerb, "
                        f"inside or across chessboard cells).")
            if self.blocked[i, j]:
                steps = []
                if lj == k - 1 and cj + 1 < self.cell_geometry.cols and self.blocked_x[ci, cj]:
                    steps.append(((ci, cj), (ci, cj + 1), self.step_x[ci, cj]))
                if lj == 0 and cj > 0 and self.blocked_x[ci, cj - 1]:
                    steps.append(((ci, cj - 1), (ci, cj), self.step_x[ci, cj - 1]))
                if li == k - 1 and ci + 1 < self.cell_geometry.rows and self.blocked_y[ci, cj]:
                    steps.append(((ci, cj), (ci + 1, cj), self.step_y[ci, cj]))
                if li == 0 and ci > 0 and self.blocked_y[ci - 1, cj]:
                    steps.append(((ci - 1, cj), (ci, cj), self.step_y[ci - 1, cj]))
                txt = "; ".join(f"the planes of cells {self._cb_ij(a)} and {self._cb_ij(b)} differ by {d:.3f} m "
                                f"at their shared edge" for a, b, d in steps)
                return (f"{where} is occupied: it lines a blocked border (connection condition: "
                        f"{txt}, more than max_step {self.max_step_m:.3f} m).")
            di, dj = self.cell_offset
            cb = self.chessboard
            bi, bj = ci - di, cj - dj
            if cb is not None and bool(cb.geometry.contains(bi, bj)):
                why = cb.explain(bi, bj)
                if int(cb.cls[bi, bj]) == TerrainClass.OBSTACLE_GOOD and not self.raw[ci * k:(ci + 1) * k,
                                                                                      cj * k:(cj + 1) * k].all():
                    res = cb.residual[bi * k + li, bj * k + lj] if cb.residual is not None else np.nan
                    what = ("its height is unknown" if not np.isfinite(res) else
                            f"its height lies {abs(float(res)):.3f} m from the cell's ground plane")
                    return f"{where} is an obstacle point: {what}. {why}"
                return f"{where} is occupied because its chessboard cell is. {why}"
            return f"{where} is occupied: it lies outside the mapped area (unknown)."
        if self.inflated[i, j]:
            return (f"{where} is occupied by inflation: the nearest occupied map cell is {clear:.3f} m away, "
                    f"within the robot radius {r:.3f} m{fp}.")
        if not self.reachable[i, j]:
            return (f"{where} is free ground ({clear:.3f} m clearance) but occupied by hole filling: "
                    f"it cannot be reached from the robot (4-connected).")
        if self.trail is not None and self.trail[i, j] and clear <= r + 1e-9:
            return (f"{where} is free: the robot's centre drove through it (the trail between two recorded poses), "
                    f"{clear:.3f} m from the nearest occupied map cell (robot radius {r:.3f} m).")
        return f"{where} is free: {clear:.3f} m from the nearest occupied map cell (robot radius {r:.3f} m){fp}."

    def explain_xy(self, xy) -> str:
        """:meth:`explain` of the map cell holding the world point ``xy`` (2,)."""
        i, j = self.geometry.world_to_index(np.asarray(xy, dtype=np.float64)[:2])
        return self.explain(int(i), int(j))

    def _cb_ij(self, ij) -> tuple[int, int]:
        return (int(ij[0] - self.cell_offset[0]), int(ij[1] - self.cell_offset[1]))

    def save_npz(self, path) -> None:
        """Write ``occupancy.npz`` (CONTRACTS.md).

        Fields: ``occupied`` bool (H, W); ``raw`` bool (H, W); ``origin_xy``
        float64 (2,); ``resolution_m`` float64; optional extras ``unknown``
        bool (H, W) and ``clearance_m`` float32 (H, W), NaN on ``unknown`` cells
        (the contract's "unknown is NaN"; in memory it is 0 there, as on every
        raw-occupied cell).
        """
        extra = {}
        if self.clearance_m is not None:
            extra["clearance_m"] = np.where(self.unknown, np.nan, self.clearance_m).astype(np.float32)
        np.savez_compressed(Path(path), occupied=self.occupied.astype(bool), raw=self.raw.astype(bool),
                            unknown=self.unknown.astype(bool), **extra,
                            **self.geometry.to_npz_fields("resolution_m"))


# ------------------------------------------------------------------ helpers
def _up(a: np.ndarray, k: int) -> np.ndarray:
    """Cell layer (h, w) -> map-cell layer (h*k, w*k) by repetition."""
    return np.repeat(np.repeat(a, k, axis=0), k, axis=1)


def _as_xy(v, cols: int = 2, name: str = "points") -> np.ndarray:
    """Finite world (x, y) rows (the first ``cols`` columns) of a point or an (N, >=cols) array; extra
    columns dropped."""
    if v is None:
        return np.zeros((0, cols))
    a = np.asarray(v, dtype=np.float64)
    if a.size == 0:
        return np.zeros((0, cols))
    a = np.atleast_2d(a)
    if a.shape[-1] < cols:
        raise ValueError(f"{name}: expected rows of {cols} numbers ({'x, y, yaw' if cols == 3 else 'x, y'}), "
                         f"got shape {a.shape}")
    a = a.reshape(-1, a.shape[-1])[:, :cols]
    return a[np.all(np.isfinite(a), axis=1)]


def _extension(cb: Chessboard, pts: np.ndarray, margin_m: float) -> tuple[int, int, int, int]:
    """Cells to add (top, bottom, left, right) so that ``pts`` +- margin lie on the grid."""
    g = cb.geometry
    if len(pts) == 0:
        return 0, 0, 0, 0
    s = g.resolution_m
    lo = pts.min(0) - margin_m
    hi = pts.max(0) + margin_m
    j0 = int(np.floor((lo[0] - g.origin_xy[0]) / s))
    i0 = int(np.floor((lo[1] - g.origin_xy[1]) / s))
    j1 = int(np.floor((hi[0] - g.origin_xy[0]) / s)) + 1
    i1 = int(np.floor((hi[1] - g.origin_xy[1]) / s)) + 1
    if g.rows == 0 or g.cols == 0:       # empty chessboard: the grid is just the poses' box
        return max(-i0, 0), max(i1, 0), max(-j0, 0), max(j1, 0)
    return max(-i0, 0), max(i1 - g.rows, 0), max(-j0, 0), max(j1 - g.cols, 0)


def _footprint(geo: GridGeometry, poses: np.ndarray, radius: float) -> np.ndarray:
    """Map cells whose square the disk of ``radius`` around a pose overlaps.

    A cell is in the footprint when the distance from a pose to the nearest
    point of the cell's square is ``<= radius`` (the cell holding the pose always
    is).  Since that distance never exceeds the distance between the two cells'
    centres, every raw-occupied centre left outside lies more than ``radius``
    from the centre of the pose's own cell: inflation by the same radius leaves
    the pose's cell free.  Compiled loop over poses x window offsets (a driven
    trail brings thousands of disks: 200 m of it took 170 ms in numpy).
    """
    fp = np.zeros(geo.shape, bool)
    if len(poses) == 0 or fp.size == 0:
        return fp
    res = geo.resolution_m
    n = int(np.ceil(max(radius, 0.0) / res)) + 1
    pi, pj = geo.world_to_index(poses)
    _footprint_kernel(np.ascontiguousarray(pi, np.int64), np.ascontiguousarray(pj, np.int64),
                      np.ascontiguousarray(poses[:, 0], np.float64), np.ascontiguousarray(poses[:, 1], np.float64),
                      float(geo.origin_xy[0]), float(geo.origin_xy[1]), float(res), float(radius) + 1e-9, n, fp)
    return fp


@numba.njit(cache=True, nogil=True)
def _footprint_kernel(pi, pj, px, py, ox, oy, res, radius, n, fp):  # pragma: no cover (compiled)
    H, W = fp.shape
    r2 = radius * radius
    h = 0.5 * res
    for k in range(pi.shape[0]):
        for di in range(-n, n + 1):
            i = pi[k] + di
            if i < 0 or i >= H:
                continue
            gy = max(abs(oy + (i + 0.5) * res - py[k]) - h, 0.0)
            for dj in range(-n, n + 1):
                j = pj[k] + dj
                if j < 0 or j >= W:
                    continue
                gx = max(abs(ox + (j + 0.5) * res - px[k]) - h, 0.0)
                if gx * gx + gy * gy <= r2:
                    fp[i, j] = True


#: consecutive trail poses are joined by a straight segment (the robot's centre drove along it) when at most
#: TRAIL_MAX_GAP_M apart and a smooth path between them, leaving and arriving along their headings, strays at
#: most TRAIL_MAX_DEVIATION_M from the chord: a cubic (Hermite) path with end headings at angles a, b to a chord
#: of length L strays up to (4/27) L (|sin a| + |sin b|) <= 0.3 L max(|sin a|, |sin b|) (either way along the
#: chord: a robot may reverse).  A longer gap or a sharper turn between two poses is not guessed at.
TRAIL_MAX_GAP_M = 1.0
TRAIL_MAX_DEVIATION_M = 0.025


def trail_points(poses: np.ndarray, resolution_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Points at most a quarter map cell apart along the joined segments of a driven trail.

    Parameters
    ----------
    poses : ndarray, float64 (N, 3)
        ``x, y, yaw`` of the robot's centre in driving order.
    resolution_m : float
        Map cell size.

    Returns
    -------
    points : ndarray, float64 (M, 2)
        Both ends and the samples of every joined segment (see ``TRAIL_MAX_GAP_M``).
    segment : ndarray, int64 (M,)
        Index of the segment (its first pose) of each point, non-decreasing.
    """
    if len(poses) < 2:
        return np.zeros((0, 2)), np.zeros(0, np.int64)
    a, b = poses[:-1, :2], poses[1:, :2]
    d = b - a
    L = np.hypot(d[:, 0], d[:, 1])
    phi = np.arctan2(d[:, 1], d[:, 0])
    sin_max = np.maximum(np.abs(np.sin(poses[:-1, 2] - phi)), np.abs(np.sin(poses[1:, 2] - phi)))
    cos_min = np.minimum(np.abs(np.cos(poses[:-1, 2] - phi)), np.abs(np.cos(poses[1:, 2] - phi)))
    straight = (0.3 * L * sin_max <= TRAIL_MAX_DEVIATION_M) & (cos_min >= 0.7)     # (within ~45 deg)
    seg = np.flatnonzero((L <= TRAIL_MAX_GAP_M) & (straight | (L <= resolution_m)))
    if len(seg) == 0:
        return np.zeros((0, 2)), np.zeros(0, np.int64)
    n = np.ceil(L[seg] / (0.25 * resolution_m)).astype(np.int64) + 1          # samples per segment, ends included
    sid = np.repeat(seg, n)
    start = np.repeat(np.cumsum(n) - n, n)
    t = (np.arange(int(n.sum())) - start) / np.repeat(np.maximum(n - 1, 1), n)
    return a[sid] + t[:, None] * d[sid], sid


def _trail_cells(geo: GridGeometry, points: np.ndarray, segment: np.ndarray) -> np.ndarray:
    """Map cells a trail's segments pass through, 4-connected along each segment.

    Samples a quarter cell apart move at most one cell in each direction; where a step
    changes both (the segment crosses near a corner), the cell holding the step's midpoint
    joins them (or, for a segment through the corner itself, the cell beside the first).
    """
    out = np.zeros(geo.shape, bool)
    if len(points) == 0 or out.size == 0:
        return out
    i, j = geo.world_to_index(points)
    di, dj = i[1:] != i[:-1], j[1:] != j[:-1]
    diag = np.flatnonzero(di & dj & (segment[1:] == segment[:-1]))
    mi, mj = geo.world_to_index(0.5 * (points[diag] + points[diag + 1]))
    at_end = ((mi == i[diag]) & (mj == j[diag])) | ((mi == i[diag + 1]) & (mj == j[diag + 1]))
    mi = np.where(at_end, i[diag], mi)
    mj = np.where(at_end, j[diag + 1], mj)
    ci, cj = np.concatenate([i, mi]), np.concatenate([j, mj])
    ok = geo.contains(ci, cj)
    out[ci[ok], cj[ok]] = True
    return out


def _nearest(geo: GridGeometry, mask: np.ndarray, xy) -> tuple[int, int]:
    """Index of the ``mask`` cell whose centre is nearest to the world point ``xy``."""
    fi, fj = np.nonzero(mask)
    ctr = geo.index_to_world(fi, fj)
    n = int(np.argmin(((ctr - np.asarray(xy, dtype=np.float64)) ** 2).sum(-1)))
    return int(fi[n]), int(fj[n])


#: the longest run (metres) :func:`step_points` compares the ends of (a kerb's smoothed face is 0.1-0.15 m)
STEP_RUN_MAX_M = 0.2


def step_points(z: np.ndarray, resolution_m: float, max_step_m: float, max_slope_deg: float) -> np.ndarray:
    """Map cells where the known ground rises by more than ``max_step_m`` over a short run.

    The connection condition compares neighbouring chessboard cells' planes at
    their shared edge; a kerb *inside* a cell escapes it (the plane tilts across
    the step) and, smoothed by the map over two or three map cells, it may also
    pass the cell's slope test.  This test works at the map resolution: along
    rows and columns, for runs of ``n = 1, 2, ...`` map cells as long as a
    climbable slope rises less than ``0.75 * max_step_m`` over the run
    (``n * res * tan(max_slope) <= 0.75 max_step``), a height difference of more
    than ``max_step_m`` between the run's two ends is a step (runs at most
    :data:`STEP_RUN_MAX_M` long: 4 cells at 0.05 m, 10 at 0.02 m).  For ``n = 1`` both
    cells are marked, for longer runs the cells strictly inside the run (the
    step's smoothed face).  Every cell of a run must be known (NaN excludes it:
    callers set obstacle, unknown and already-occupied cells to NaN, so steps
    into an obstacle do not widen the obstacle).

    Parameters
    ----------
    z : ndarray of float, shape (H, W)
        Ground heights, NaN where not free known ground.
    resolution_m, max_step_m, max_slope_deg : float

    Returns
    -------
    ndarray of bool, shape (H, W)
    """
    z = np.ascontiguousarray(z, dtype=np.float64)
    out = np.zeros(z.shape, bool)
    rise = resolution_m * np.tan(np.radians(max_slope_deg))
    n_max = max(1, int(np.floor(0.75 * max_step_m / max(rise, 1e-12))))
    # runs at most STEP_RUN_MAX_M long, whatever the resolution (a cap of 4 cells made a kerb's 0.10 m
    # face at 0.02 m cells, 5 cells, no step, though at 0.05 m it was one)
    n_cap = max(1, int(np.floor(STEP_RUN_MAX_M / resolution_m + 1e-9)))
    _step_kernel(z, float(max_step_m), min(n_max, n_cap), out)
    return out


@numba.njit(cache=True, nogil=True)
def _step_kernel(z, max_step, n_max, out):  # pragma: no cover (compiled)
    """:func:`step_points` along rows, then along columns: runs of 1..n_max cells from every known cell."""
    H, W = z.shape
    for i in range(H):
        for x in range(W):
            z0 = z[i, x]
            if not np.isfinite(z0):
                continue
            for n in range(1, n_max + 1):              # along the row
                if x + n >= W or not np.isfinite(z[i, x + n]):
                    break                              # (a longer run holds this cell too)
                if abs(z[i, x + n] - z0) > max_step:
                    if n == 1:
                        out[i, x] = True
                        out[i, x + 1] = True
                    for m in range(1, n):
                        out[i, x + m] = True
            for n in range(1, n_max + 1):              # along the column
                if i + n >= H or not np.isfinite(z[i + n, x]):
                    break
                if abs(z[i + n, x] - z0) > max_step:
                    if n == 1:
                        out[i, x] = True
                        out[i + 1, x] = True
                    for m in range(1, n):
                        out[i + m, x] = True


def inflate(raw: np.ndarray, resolution_m: float, radius_m: float, *, outside_occupied: bool = True):
    """Exact Euclidean inflation of an occupancy mask.

    Parameters
    ----------
    raw : ndarray of bool, shape (H, W)
        Occupied map cells.
    resolution_m : float
        Map cell edge, metres.
    radius_m : float
        Inflation radius, metres: a cell is inflated when its centre is within
        ``radius_m`` (``<=``) of an occupied cell's centre.
    outside_occupied : bool
        Treat the ring of cells just outside the grid as occupied.

    Returns
    -------
    inflated : ndarray of bool, shape (H, W)
    clearance_m : ndarray of float32, shape (H, W)
        Distance to the nearest occupied centre, metres (inf when there is none).
    """
    raw = np.asarray(raw, bool)
    if raw.ndim != 2:
        raise ValueError(f"raw must be 2-D, got shape {raw.shape}")
    if not (np.isfinite(resolution_m) and resolution_m > 0):
        raise ValueError(f"resolution_m must be a positive number of metres, got {resolution_m!r}")
    if not (np.isfinite(radius_m) and radius_m >= 0):     # (NaN or < 0 inflated nothing, silently)
        raise ValueError(f"radius_m must be a finite number of metres >= 0, got {radius_m!r}")
    if raw.size == 0:
        return raw.copy(), np.zeros(raw.shape, np.float32)
    src = np.pad(raw, 1, constant_values=True) if outside_occupied else raw
    if not src.any():
        return raw.copy(), np.full(raw.shape, np.inf, np.float32)
    d = distance_to(src)
    if outside_occupied:
        d = d[1:-1, 1:-1]
    return within(d, (radius_m + 1e-9) / resolution_m) | raw, d * np.float32(resolution_m)


# ------------------------------------------------------------------ building
def build_occupancy(cb: Chessboard, params: Params, *, robot_xy=None, visited_xy=None,
                    trail_xy=None) -> OccupancyGrid:
    """Occupancy grid of a chessboard: raw, connection condition, footprint, inflation, holes.

    Parameters
    ----------
    cb : Chessboard
        From :func:`pipeline.terrain.build_chessboard`.
    params : Params
        Uses ``terrain.max_step_m``, ``terrain.obstacle_footprint``,
        ``planning.robot_radius_m``, ``planning.footprint_known``.
    robot_xy : array_like (2,), optional
        World position of the robot: anchor of hole filling.
    visited_xy : array_like (N, 2), optional
        Poses the robot has occupied (x, y first; extra columns such as yaw ignored).
    trail_xy : array_like (N, 3), optional
        ``x, y, yaw`` of the robot in driving order (e.g. a recording's frames): with
        ``planning.footprint_known``, the straight segments between consecutive poses
        (see ``TRAIL_MAX_GAP_M``) are driven ground too, their swept footprint known
        traversable, and the map cells their centre line crosses stay free after
        inflation (step 3), so that the trail back to an earlier pose is connected.

    Returns
    -------
    OccupancyGrid
    """
    radius = float(params.planning.robot_radius_m)
    k = cb.cell_factor
    if robot_xy is not None and np.size(robot_xy):
        r = np.atleast_2d(np.asarray(robot_xy, np.float64))
        if not np.all(np.isfinite(r[0, :2])):      # (the x, y used: was taken for "no robot")
            raise ValueError(f"robot_xy must be finite, got {robot_xy!r}")
    robot = _as_xy(robot_xy, 2, "robot_xy")[:1]
    visited = _as_xy(visited_xy, 2, "visited_xy")
    cs = cb.geometry.resolution_m
    res_map = cs / k if cb.fine_geometry is None else cb.fine_geometry.resolution_m
    if not params.planning.footprint_known:
        visited_fp = np.zeros((0, 2))
        t_pts, t_seg = np.zeros((0, 2)), np.zeros(0, np.int64)
    else:
        t_pts, t_seg = trail_points(_as_xy(trail_xy, 3, "trail_xy"), res_map)
        # the body swept along the segments: disks half a cell apart (their scallops are < 2 mm deep)
        visited_fp = np.concatenate([visited, t_pts[::2], t_pts[-1:]])

    # ---- cell layers, extended by unknown cells to hold the robot and its footprints
    top, bottom, left, right = _extension(cb, np.concatenate([robot, visited_fp]), radius + 2 * res_map)
    pad = ((top, bottom), (left, right))
    cls = np.pad(cb.cls, pad, constant_values=TerrainClass.UNKNOWN)
    plane = np.pad(cb.plane.astype(np.float64), pad + ((0, 0),), constant_values=np.nan)
    obstacle = np.pad(cb.obstacle, pad, constant_values=False)
    too_steep = np.pad(cb.too_steep, pad, constant_values=False)
    fpad = ((top * k, bottom * k), (left * k, right * k))
    opts = cb.obstacle_points if cb.obstacle_points is not None else np.zeros(_up(cb.cls, k).shape, bool)
    opts = np.pad(opts, fpad, constant_values=False)
    resid = cb.residual if cb.residual is not None else np.full(opts.shape, np.nan, np.float32)
    resid = np.pad(resid, fpad, constant_values=np.nan)
    h, w = cls.shape
    cgeo = GridGeometry((cb.geometry.origin_xy[0] - left * cs, cb.geometry.origin_xy[1] - top * cs), cs, (h, w))
    res = res_map
    fgeo = GridGeometry(cgeo.origin_xy, res, (h * k, w * k))

    # ---- 1. raw occupancy from the classes
    free_cell = cls == TerrainClass.FREE_GOOD
    if params.terrain.obstacle_footprint == "points":
        pts_cell = (cls == TerrainClass.OBSTACLE_GOOD) & obstacle & ~too_steep
    else:
        pts_cell = np.zeros_like(free_cell)
    raw = _up(~free_cell & ~pts_cell, k)
    raw |= _up(pts_cell, k) & (opts | np.isnan(resid))
    unknown = _up((cls == TerrainClass.UNKNOWN) | (cls == TerrainClass.FREE_POOR)
                  | (cls == TerrainClass.OCCUPIED_POOR), k)

    # ---- 2. connection condition at the midpoints of shared edges
    ground = free_cell | pts_cell
    a, b, c = plane[..., 0], plane[..., 1], plane[..., 2]
    xe = cgeo.origin_xy[0] + np.arange(1, w) * cs               # x of vertical edges (w-1,)
    yc = cgeo.origin_xy[1] + (np.arange(h) + 0.5) * cs          # (h,)
    zl = a[:, :-1] * xe + b[:, :-1] * yc[:, None] + c[:, :-1]
    zr = a[:, 1:] * xe + b[:, 1:] * yc[:, None] + c[:, 1:]
    ye = cgeo.origin_xy[1] + np.arange(1, h) * cs               # y of horizontal edges (h-1,)
    xc = cgeo.origin_xy[0] + (np.arange(w) + 0.5) * cs          # (w,)
    zb = a[:-1] * xc + b[:-1] * ye[:, None] + c[:-1]
    zt = a[1:] * xc + b[1:] * ye[:, None] + c[1:]
    step_x = np.where(ground[:, :-1] & ground[:, 1:], np.abs(zl - zr), np.nan)
    step_y = np.where(ground[:-1] & ground[1:], np.abs(zb - zt), np.nan)
    with np.errstate(invalid="ignore"):
        blocked_x = step_x > params.terrain.max_step_m
        blocked_y = step_y > params.terrain.max_step_m
    F = np.zeros((h, k, w, k), bool)
    if w > 1:
        F[:, :, :-1, k - 1] |= blocked_x[:, None, :]   # right column of the left cell
        F[:, :, 1:, 0] |= blocked_x[:, None, :]        # left column of the right cell
    if h > 1:
        F[:-1, k - 1, :, :] |= blocked_y[:, :, None]   # top row of the lower cell
        F[1:, 0, :, :] |= blocked_y[:, :, None]        # bottom row of the upper cell
    blocked = F.reshape(h * k, w * k)
    raw |= blocked

    # ---- 2b. steps between free ground map cells (inside cells too)
    zf = np.pad(cb.map_heights(), fpad, constant_values=np.nan)
    zf[raw] = np.nan                                # raw holds every non-ground cell already
    steps = step_points(zf, res, params.terrain.max_step_m, params.terrain.max_slope_deg)
    raw |= steps

    # ---- 3. footprint of visited poses is known traversable
    footprint = _footprint(fgeo, visited_fp, radius)
    trail = _trail_cells(fgeo, t_pts, t_seg)
    footprint |= trail
    raw &= ~footprint
    unknown &= ~footprint

    # ---- 4. inflation (exact EDT); the robot's centre drove through the trail's cells
    inflated, clearance = inflate(raw, res, radius)
    inflated &= ~trail

    # ---- 5. hole filling from the robot (or the last visited pose)
    free = ~inflated
    anchor_xy = robot[0] if len(robot) else (visited[-1] if len(visited) else None)
    robot_ij = anchor_ij = robot_free = None
    island_ij = None
    if anchor_xy is None or not free.any():
        reachable = free.copy() if anchor_xy is None else np.zeros_like(free)
        if anchor_xy is not None:
            i, j = fgeo.world_to_index(anchor_xy)
            robot_ij, robot_free = (int(i), int(j)), False
    else:
        i, j = fgeo.world_to_index(anchor_xy)
        robot_ij = (int(i), int(j))
        robot_free = bool(fgeo.contains(i, j) and free[i, j])
        labels, _ = ndimage.label(free, structure=FOUR_CONNECTED)
        if robot_free:
            anchor_ij = robot_ij
        else:
            anchor_ij = _nearest(fgeo, free, anchor_xy)
        reachable = labels == labels[anchor_ij]
        # cold start: a component lying wholly in the footprint of visited poses holds no seen ground;
        # keep the nearest component beyond it too, instead of filling every seen free cell
        if robot_free and not (reachable & ~footprint).any():
            beyond = free & ~reachable
            if beyond.any():
                island_ij = anchor_ij
                anchor_ij = _nearest(fgeo, beyond, anchor_xy)
                reachable |= labels == labels[anchor_ij]
    occupied = ~reachable

    return OccupancyGrid(
        geometry=fgeo, occupied=occupied, raw=raw, unknown=unknown, inflated=inflated,
        reachable=reachable, clearance_m=clearance, blocked=blocked, footprint=footprint,
        cell_geometry=cgeo, blocked_x=blocked_x, blocked_y=blocked_y, cell_offset=(top, left),
        robot_ij=robot_ij, anchor_ij=anchor_ij, robot_free=robot_free, island_ij=island_ij, cell_cls=cls,
        step_x=step_x.astype(np.float32), step_y=step_y.astype(np.float32), chessboard=cb,
        robot_radius_m=radius, max_step_m=float(params.terrain.max_step_m), steps=steps, trail=trail,
    )
