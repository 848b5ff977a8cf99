"""Closed-loop exploration of a simulated world: see, map, plan, drive, repeat.

The loop follows the method's use of auxiliary points (a reachable known point
``planning.sight_distance_m`` from the unknown frontier, toward a goal that lies
in unknown space): drive there, turn to look toward the goal, capture, replan.
Frames are also captured while driving (every ``explore.capture_every_m``) so
the map keeps growing, and the remaining path is re-checked against every new
map.

Cycle
-----
One *cycle* is: render the stereo pair at the current pose -> disparity ->
points -> elevation fusion -> chessboard -> occupancy -> decomposition -> plan,
then one action: follow the path until the next capture point (or its end), or
an in-place turn (face the goal at an auxiliary point; look around).  The
cycle after an in-place look captures three views, at the look heading and
``explore.look_scan_deg`` to either side (like the start scan below): what the
look shows is then seen in independent agreeing frames, so it is well measured
(a single frame leaves it poorly measured: occupied in the occupancy grid).
A retry looking the same way from the same place scans one ``look_scan_deg``
wider per retry, up to three times (new side views; the same ones would add
frames from viewpoints the cells were seen from, which make no cell surer;
later retries capture once), and a kept path that has
already ended where the rover stands is not kept (it would capture the same
view again).  With
one capture per look a rover started facing away from its goal (field, seed 0,
start heading turned by pi) looked around, saw every cell once and ended
``no_path`` 0.96 m from the start.

Decisions after each plan
-------------------------
* Frontier choice (:meth:`Explorer._steer`).  Besides the planner's plan the
  loop keeps an *optimistic map*: every unknown cell counted free, mapped
  obstacles (raw occupied cells that are not unknown, blocked borders, and
  poorly measured obstacle cells) inflated by the true robot radius, the
  world's extent as the operating area (the loop's occupancy grid keeps the
  rover's centre the radius plus ``explore.safety_margin_m`` inside it too:
  the renderer continues the ground beyond it, so the map has free cells
  there).  On it, the geodesic distance to the
  goal ``d_goal``; on the planner's reachable free space, the geodesic
  distance from the rover ``d_rover``.  Frontier candidates are reachable
  cells about ``planning.sight_distance_m`` from unknown optimistic-free
  cells (nearer ones would put the unknown cell in the camera's blind zone),
  ranked by ``d_rover + d_goal``.
  - ``reached``: the plan is followed.
  - planner ``no_path`` because the goal lies on a well-measured obstacle or
    within the plan's margin of one, when well-measured obstacles leave no
    point within the arrival tolerance (less the tracker's 0.05 m) of the goal
    that margin even with every unknown cell free: no route keeping the margin
    ends there, so no frontier is explored; the ``no_path`` steps below follow
    (approach the nearest reachable point, look, look around, end).  So do
    the planner's ``auxiliary`` and ``no_path`` plans when mapped obstacles,
    poorly measured ones included, leave no such point (a wall taller than the
    camera stays poorly measured), once a look toward the goal made since then
    from within ``planning.sight_distance_m`` plus the radius had most of them
    in its field of view, beyond its blind zone, with no measured obstacle on
    the line (:meth:`Explorer._goal_hemmed`); until such a look, when the
    reachable point nearest to the goal lies within that distance less 0.1 m,
    the loop drives once to a reachable cell within that distance from which
    such a look would count (the nearest to the goal among those with the
    stand-off's room, else the nearest; where none is, the stand-off point of
    the approach below) and looks toward the goal
    (:meth:`Explorer._toward_close_look`).  So do they when the free ground
    within the arrival tolerance of the goal is cut off from the rover's at the
    plan's margin and only cells beside it could join them (unknown or poorly
    measured ones within the plan's widest margin of it), once looks toward the
    goal made since then from within the sight distance plus the radius had at
    least half of those cells in view (within twice that distance, no mapped
    obstacle on the line; the goal itself when there are none), and the
    cut-off ground lies inside the map: a frontier elsewhere only adds ground
    that does not touch it (:meth:`Explorer._goal_sealed`).
  - the rover's cell is cut off from the goal on the optimistic map (mapped
    obstacles enclose the goal): the plan becomes ``no_path`` with that reason
    at once when the planner has no path either, else after
    ``explore.enclosed_cycles`` such cycles in a row (only well-measured
    obstacles count for this test).
  - ``auxiliary``: the planner's auxiliary point is kept unless it is near an
    exhausted place or the best frontier candidate is cheaper by
    ``explore.frontier_switch_m`` (the planner ranks by straight-line distance
    to the goal, which leads into dead ends behind walls); the frontier target
    being driven to is kept while it stays within that margin of the best.
  - planner ``no_path`` while the optimistic map still connects rover and goal
    (a goal on known ground not yet connected, e.g. on top of a kerb): toward
    the best frontier candidate, unless the goal's ground is sealed as above
    (a kerb's top reaching into unmapped ground, or beyond what a look near
    the goal sees, is not).
* ``reached``/``auxiliary``: keep the current path while its remainder is free
  in the new occupancy grid and the target has not moved; otherwise adopt the
  new plan (a *replan*).
* at the end of an auxiliary path: turn toward the goal (a frontier target:
  toward its unknown cell with the smallest ``d_goal``), capture, replan.  If
  the same point is proposed again, the unknown space within
  ``explore.exhausted_radius_m`` of it is declared out of sight (for the
  planner's own auxiliary points after looking 70 deg to either side), so the
  frontier moves elsewhere.  With ``explore.goal_looks`` > 0 (off by
  default), when that many such places lie near the goal with nothing mapped
  between them and it, and ground within the robot radius (plus a map cell)
  of the goal is still unknown or poorly measured, the run ends ``no_path``:
  that ground cannot be measured from where the rover can go (a drop's floor;
  but a poorly measured patch of flat ground looks the same, which is why it
  is off).
* ``no_path``: not final at once.  The rover keeps a still-free current path
  (twice at most); drives to the reachable point nearest to the goal and looks
  at the goal from there; looks around (in-place turns, a look scan each).
  Only ``explore.max_no_path_cycles`` more ``no_path`` cycles after that end
  the run, with the reason.
* Room: the plan's route is planned again on the free space shrunk by
  ``explore.comfort_m`` (:func:`roomier_route`) and taken when that is at most
  ``explore.comfort_max_detour`` longer, so the rover passes corners with room
  to spare where there is room, and at the plain margin where there is not.
* Guard: the rover stops before a control step that would bring a mapped raw
  obstacle within the robot radius (plus half a map cell); when the next plan
  insists on the same step, it reverses up to ``explore.back_off_m`` (guarded)
  and replans.

Cold start (PLANNING_NOTES.md, "The blind zone at the start")
------------------------------------------------------------
A camera 0.5 m up, pitched 20 deg down, first sees the ground ~0.55 m ahead of
the rover's centre, so the ground between the rover and the first seen ground
is never measured before the first move.  The convention chosen here:

1. *Footprint known*: every pose the rover has occupied is passed to
   ``build_occupancy`` as ``visited_xy`` (its footprint is known traversable,
   ``planning.footprint_known``).  Not its driven trail (``trail_xy``, which
   recordings use): kept free through the safety margin, the open way back
   made the rover drive the benchmark worlds less directly.
2. *Start apron*: at a cold start the strip straight ahead of the start pose,
   up to ``explore.start_apron_m`` (default 0.6 m, the blind zone plus a
   margin) and 2 (robot_radius + 0.1) m wide, is declared traversable too, by
   adding pose centres on it to ``visited_xy``: the rover was put down facing
   clear ground by its operator.  (Footprints of single poses alone leave the
   centre no room: the free space for the centre is the footprints shrunk by
   the radius.)
   This is an assumption about the start, not a measurement; the ground-truth
   safety check below still counts any collision it causes.
3. *Start scan*: the first cycle captures three frames, at the start heading
   and ``explore.start_scan_deg`` to either side (in-place turns), so the
   first map already holds independent agreeing views (a single frame leaves
   every cell "poorly measured": occupied in the occupancy grid).

Safety
------
At every control step the rover's footprint (a disk of
``planning.robot_radius_m``) is checked against the *ground truth*: placed
obstacles taller than ``terrain.h_max_m`` above the surrounding ground, ground
steeper than ``terrain.max_slope_deg`` (plane over a fixed 0.2 m window,
``GT_SLOPE_WINDOW_M``: the judge's, not the map's ``terrain.cell_size_m``;
a steep stretch rising no more than ``terrain.max_step_m`` in all within one
window of it (a square about twice the window across) is a step, not a slope:
the window smooths a 0.075 m step into a 20.6 deg slope, yet the rover may
climb it),
and steps larger than ``terrain.max_step_m`` between neighbouring cells.  A
step where it overlaps is counted in ``summary["collisions"]``; the
simulation does not stop the rover (a real one would not know).  The rover's
own guard uses only what it mapped: it stops and replans before a step whose
footprint would overlap a mapped (raw, un-inflated) obstacle.

``shortest_m`` is the length of the shortest path on the ground truth from the
start to the goal for the centre of the disk: 16-connected Dijkstra on the GT
grid cells whose clearance from every untraversable cell is at least the robot
radius, then pulled taut (each vertex joined to the last later one before the first
out of straight sight through those cells).  A 16-connected grid path alone overestimates
Euclidean lengths by up to 1/cos(13.3 deg) - 1 = 2.7 %; pulled taut, what is left
is the bends at cell centres instead of at the corners themselves (a few tenths of
a percent); clearance is measured between cell centres.

References
----------
- J. Fernandez, A. Casals, "Autonomous navigation in ill-structured outdoor
  environments" style stereo local planning with auxiliary points (the method
  this project implements; see ARCHITECTURE.md).
- R. C. Coulter, "Implementation of the Pure Pursuit Path Tracking Algorithm",
  CMU-RI-TR-92-01, 1992 (pipeline.control).
- E. W. Dijkstra, "A note on two problems in connexion with graphs", 1959
  (scipy.sparse.csgraph.dijkstra).
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Iterator

import numpy as np
from scipy import ndimage, sparse
from scipy.sparse import csgraph

from pipeline.control import (TIE_M, ClearanceMap, PurePursuit, edge_distance, turn_command, unicycle_step,
                              wrap_angle)
from pipeline.errors import InputError, check_coordinates, check_outputs
from pipeline.grid import GridGeometry
from pipeline.occupancy import FOUR_CONNECTED, _up
from pipeline.params import Params
from pipeline.terrain import TerrainClass

__all__ = ["scaled_camera", "explore_camera", "GroundTruthSafety", "ground_truth_untraversable", "shortest_path_length", "ExploreState",
           "Explorer", "explore", "explore_cli", "roomier_route"]


def scaled_camera(camera, scale: float):
    """The same camera with ``scale`` times the pixels (image size and focal lengths scaled).

    The field of view, baseline and mount stay the same; ``scale=0.5`` turns
    640x480 into 320x480/2 (a quarter of the pixels to render and match).
    """
    if scale == 1:
        return camera
    w, h = int(round(camera.width * scale)), int(round(camera.height * scale))
    sx, sy = w / camera.width, h / camera.height
    return dataclasses.replace(camera, width=w, height=h, fx=camera.fx * sx, fy=camera.fy * sy,
                               cx=(camera.cx + 0.5) * sx - 0.5, cy=(camera.cy + 0.5) * sy - 0.5,
                               doffs_px=camera.doffs_px * sx)


def explore_camera(params: Params):
    """The simulated camera an :class:`Explorer` renders and matches with under ``params`` (the default
    640x480 camera scaled by ``explore.camera_scale``), e.g. to check the stereo search range fits it."""
    from pipeline.sim.recordings import DEFAULT_CAMERA
    return scaled_camera(DEFAULT_CAMERA, params.explore.camera_scale)


def check_explore_camera(params: Params) -> None:
    """:func:`pipeline.stereo.check_search_range` on :func:`explore_camera`, its error naming
    ``explore.camera_scale`` too (which made the images that small)."""
    from pipeline.stereo import check_search_range
    cam = explore_camera(params)
    try:
        check_search_range(params.stereo, cam.width, cam.height)
    except InputError as e:
        raise InputError(e.source, e.field, f"{e.problem} (the explore camera's {cam.width}x{cam.height} "
                                            f"images: explore.camera_scale = {params.explore.camera_scale:g})"
                         ) from None


# =========================================================== ground truth
def ground_truth_untraversable(height, geometry: GridGeometry, obstacle=None, *, h_max_m: float,
                               max_slope_deg: float, max_step_m: float, slope_window_m: float, ground=None):
    """Cells of a ground-truth heightfield the rover must not overlap.

    Parameters
    ----------
    height : float32 (H, W)
        World z of the surface, obstacles included, metres.
    geometry : GridGeometry
        Its grid.
    obstacle : bool (H, W), optional
        Cells covered by placed objects.
    h_max_m, max_slope_deg, max_step_m : float
        The rover's limits (``terrain`` parameters).
    slope_window_m : float
        Edge of the window over which the ground slope is measured.
    ground : float (H, W), optional
        The bare ground without objects; default: obstacle cells take the
        height of the nearest obstacle-free cell.

    Returns
    -------
    untraversable : bool (H, W)
        ``tall_obstacle | steep | step`` where ``tall_obstacle`` are obstacle
        cells higher than ``h_max_m`` above the nearest obstacle-free ground,
        ``steep`` ground whose slope (height smoothed over the window) exceeds
        ``max_slope_deg`` and whose height range within one window of it (a square
        of 2n + 1 cells, n = the window in cells) exceeds ``max_step_m`` (a lone
        climbable step is no slope), and ``step`` cells
        with a neighbour (8-connected) more than ``max_step_m`` higher or lower;
        slope and step are measured on the ground with obstacles replaced by
        their nearest free ground.
    parts : dict of bool (H, W)
        The three masks, keys ``"obstacle"``, ``"slope"``, ``"step"``.
    """
    h = np.asarray(height, dtype=np.float64)
    r = geometry.resolution_m
    finite = np.isfinite(h)
    if not finite.all():  # holes: nearest finite value
        idx = ndimage.distance_transform_edt(~finite, return_distances=False, return_indices=True)
        h = h[tuple(idx)]
    if obstacle is not None and np.any(obstacle):
        obstacle = np.asarray(obstacle, dtype=bool)
        if ground is None:
            idx = ndimage.distance_transform_edt(obstacle, return_distances=False, return_indices=True)
            ground = h[tuple(idx)]
        else:
            ground = np.asarray(ground, dtype=np.float64)
        tall = obstacle & (np.abs(h - ground) > h_max_m)
    else:
        ground = h if ground is None else np.asarray(ground, dtype=np.float64)
        tall = np.zeros(h.shape, dtype=bool)
    # steps between 8-neighbours on the ground surface
    hi = ndimage.maximum_filter(ground, size=3, mode="nearest")
    lo = ndimage.minimum_filter(ground, size=3, mode="nearest")
    step = np.maximum(hi - ground, ground - lo) > max_step_m
    # slope of the ground smoothed over the window (a best-fit plane's slope
    # equals the mean gradient for a box window on a plane)
    n = max(1, int(round(slope_window_m / r)))
    sm = ndimage.uniform_filter(ground, size=n, mode="nearest")
    gy, gx = np.gradient(sm, r)
    slope = np.degrees(np.arctan(np.hypot(gx, gy))) > max_slope_deg
    # ... but a steep stretch whose whole rise is no more than one climbable step is a step, which the
    # step test judges: the window smooths a 0.075 m step into a 20.6 deg slope, while the rover's limit
    # (max_step_m = 0.08) and its map let it climb the step.  The rise is the ground's height range within
    # one window of the cell (a (2n + 1)-cell square), so a long slope (rising on beyond one window) stays one.
    m = 2 * n + 1
    rise = ndimage.maximum_filter(ground, size=m, mode="nearest") - ndimage.minimum_filter(ground, size=m,
                                                                                           mode="nearest")
    slope &= rise > max_step_m
    return tall | step | slope, {"obstacle": tall, "slope": slope, "step": step}


#: edge of the window over which the ground truth measures the slope, metres.  Fixed: the rover's
#: limits (``terrain.h_max_m``, ``max_slope_deg``, ``max_step_m``, ``planning.robot_radius_m``) are
#: the user's, but ``terrain.cell_size_m`` is how the map is discretised and must not change what
#: counts as a collision (over a 0.4 m window the kerb's 0.21 m long 30 deg ramp smooths to 17 deg:
#: the judge let the rover climb it, and its shortest path took it).  0.2 m is the default
#: chessboard cell, so runs with the default cell size are judged as before.
GT_SLOPE_WINDOW_M = 0.2
#: retries of one look widen its scan up to this many more ``explore.look_scan_deg`` (to +-20 deg at 5),
#: its side views staying within ``_MAX_SCAN_HALF_DEG`` of the look; later retries capture once
_MAX_SCAN_WIDEN = 3
_MAX_SCAN_HALF_DEG = 60.0


def _world_untraversable(world, params: Params):
    """GT untraversable mask of a World and its parts (see :func:`ground_truth_untraversable`).

    Placed objects count with their exact outline (cells more than h_max above
    the bare ground); slope and step are measured on the bare ground
    (``World.ground``: relief, kerb, ramps, ditch) so that the smoothing of the
    slope estimate does not widen walls and boxes.
    """
    t = params.terrain
    ground = getattr(world, "ground", None)
    return ground_truth_untraversable(world.height, world.geometry, getattr(world, "obstacle", None),
                                      h_max_m=t.h_max_m, max_slope_deg=t.max_slope_deg,
                                      max_step_m=t.max_step_m, slope_window_m=GT_SLOPE_WINDOW_M, ground=ground)


class GroundTruthSafety:
    """Footprint collision check of the rover against a world's ground truth.

    Parameters
    ----------
    world : pipeline.sim.World
    params : Params
        ``terrain`` limits and ``planning.robot_radius_m``.

    Notes
    -----
    Leaving the world's grid counts as a collision (nothing is known there).
    """

    def __init__(self, world, params: Params):
        self.geometry = world.geometry
        self.radius_m = float(params.planning.robot_radius_m)
        self.untraversable, self.parts = _world_untraversable(world, params)
        self.clearance = ClearanceMap(self.untraversable, self.geometry, outside_blocked=True)

    def collides(self, xy) -> np.ndarray:
        """True where the footprint at the points (N, 2) overlaps untraversable ground.

        Clearance is centre-to-centre; half a cell is added for the cells' extent.
        """
        return self.clearance.collides(xy, self.radius_m + 0.5 * self.geometry.resolution_m)

    def free_for_centre(self) -> np.ndarray:
        """bool (H, W): cells where the footprint's centre may be (same test as :meth:`collides`)."""
        return self.clearance.dist_m >= self.radius_m + 0.5 * self.geometry.resolution_m - TIE_M

    def ground_z(self, world, xy) -> float:
        return float(world.height_at(np.asarray(xy, dtype=np.float64).reshape(1, 2))[0])

    def why_untraversable(self, xy) -> str | None:
        """What makes the ground-truth cell holding ``xy`` untraversable (``"a placed obstacle taller than
        h_max"``, ...), or None when it is traversable (or off the grid).  For reports only: the rover never
        sees the ground truth."""
        i, j = (int(v) for v in self.geometry.world_to_index(np.asarray(xy, dtype=np.float64)[:2]))
        if not bool(self.geometry.contains(i, j)) or not self.untraversable[i, j]:
            return None
        words = {"obstacle": "a placed obstacle taller than h_max", "slope": "ground steeper than max_slope",
                 "step": "a step higher than max_step"}
        return " and ".join(w for k, w in words.items() if self.parts[k][i, j])


_OFFSETS_16 = [(0, 1), (1, 0), (1, 1), (1, -1), (1, 2), (2, 1), (1, -2), (2, -1)]


def shortest_path_length(free, geometry: GridGeometry, start_xy, goal_xy, *, taut: bool = True) -> float:
    """Length of the shortest path through free cells, metres: a 16-connected grid path, pulled taut.

    Parameters
    ----------
    free : bool (H, W)
        Cells the path may use (e.g. robot-centre free space).
    geometry : GridGeometry
    start_xy, goal_xy : (x, y)
        World metres; each snaps to the nearest free cell within 0.1 m.
    taut : bool
        False: the grid path's own length (what ``shortest_m`` was before 2026-12-24, for
        comparisons: ``scripts/bench_explore.py --shortest-only``).

    Returns
    -------
    float
        ``inf`` when no path exists.  A step to one of the 16 neighbours (king
        and knight moves) needs every cell its segment crosses to be free; the
        grid path is then pulled taut through the free cells (:func:`_taut_length`),
        which takes off most of the grid's overestimate (up to 2.7 %: a few tenths of
        a percent remain where the path bends at cell centres rather than corners).
    """
    free = np.asarray(free, dtype=bool)
    H, W = free.shape
    ids = np.arange(H * W).reshape(H, W)
    rows, cols, wts = [], [], []
    for di, dj in _OFFSETS_16:
        a = free & _shift(free, di, dj)
        if abs(dj) == 2:  # knight move: the segment crosses these two cells
            a &= _shift(free, 0, dj // 2) & _shift(free, di, dj // 2)
        elif abs(di) == 2:
            a &= _shift(free, di // 2, 0) & _shift(free, di // 2, dj)
        i0, j0 = np.nonzero(a)
        rows.append(ids[i0, j0])
        cols.append(ids[i0 + di, j0 + dj])
        wts.append(np.full(len(i0), math.hypot(di, dj) * geometry.resolution_m))
    g = sparse.coo_matrix((np.concatenate(wts), (np.concatenate(rows), np.concatenate(cols))),
                          shape=(H * W, H * W)).tocsr()
    s = _snap(free, geometry, start_xy)
    t = _snap(free, geometry, goal_xy)
    if s is None or t is None:
        return math.inf
    d, pred = csgraph.dijkstra(g, directed=False, indices=ids[s], return_predecessors=True)
    if not taut or not math.isfinite(d[ids[t]]):
        return float(d[ids[t]])
    # the grid path, pulled taut: each vertex joined to the last later one before the first out of sight
    # (exact segment rasterisation on the free cells), which takes off the grid's overestimate (up to 2.7 %)
    node, nodes = int(ids[t]), []
    while node >= 0:        # (the predecessor chain: one step per path cell, hundreds)
        nodes.append(node)
        node = int(pred[node])
    nodes = np.asarray(nodes[::-1])
    pts = np.column_stack([nodes % W + 0.5, nodes // W + 0.5]).astype(np.float64)     # pixel coords (x, y)
    return _taut_length(pts, ~free) * geometry.resolution_m


def _taut_length(pts, blocked) -> float:
    """Length (pixels) of the polyline ``pts`` (N, 2 pixel coords, a free path) with each vertex joined to
    the last later vertex before the first that a straight segment through free pixels cannot reach
    (greedy string pulling along the path: never longer than the polyline, never through a blocked
    pixel).  The segments from one vertex are tested in one batch; the number of batches is the number
    of pulled vertices."""
    from pipeline.decomposition import segments_hit
    n = len(pts)
    i, total = 0, 0.0
    while i < n - 1:
        later = np.arange(i + 1, n)
        hit = segments_hit(np.repeat(pts[i:i + 1], len(later), axis=0), pts[later], blocked)
        # the last vertex before the first one out of sight (the next vertex is always in sight)
        k = int(later[np.argmax(hit)] - 1) if hit.any() else n - 1
        k = max(k, i + 1)
        total += float(np.hypot(*(pts[k] - pts[i])))
        i = k
    return total


def _shift(mask, di, dj):
    """out[i, j] = mask[i + di, j + dj] (False outside)."""
    H, W = mask.shape
    out = np.zeros_like(mask)
    out[max(0, -di):H - max(0, di), max(0, -dj):W - max(0, dj)] = \
        mask[max(0, di):H + min(0, di), max(0, dj):W + min(0, dj)]
    return out


def _snap(free, geometry, xy, max_m: float = 0.1):
    i, j = geometry.world_to_index(np.asarray(xy, dtype=np.float64))
    i, j = int(i), int(j)
    H, W = free.shape
    if 0 <= i < H and 0 <= j < W and free[i, j]:
        return (i, j)
    n = int(math.ceil(max_m / geometry.resolution_m))
    i0, i1, j0, j1 = max(0, i - n), min(H, i + n + 1), max(0, j - n), min(W, j + n + 1)
    sub = free[i0:i1, j0:j1]
    if not sub.any():
        return None
    ii, jj = np.nonzero(sub)
    d = (ii + i0 - i) ** 2 + (jj + j0 - j) ** 2
    k = int(np.argmin(d))
    return (int(ii[k] + i0), int(jj[k] + j0))


def _geodesic(free, seeds, resolution_m: float) -> np.ndarray:
    """8-connected geodesic distance (metres) from seed cells through ``free`` cells; inf elsewhere."""
    free = np.asarray(free, dtype=bool)
    H, W = free.shape
    out = np.full((H, W), np.inf)
    seeds = [s for s in seeds if s is not None and free[s]]
    if not seeds:
        return out
    ids = np.full((H, W), -1, dtype=np.int64)
    n = int(free.sum())
    ids[free] = np.arange(n)
    rows, cols, wts = [], [], []
    for di, dj in ((0, 1), (1, 0), (1, 1), (1, -1)):
        a = free & _shift(free, di, dj)
        i0, j0 = np.nonzero(a)
        rows.append(ids[i0, j0])
        cols.append(ids[i0 + di, j0 + dj])
        wts.append(np.full(len(i0), math.hypot(di, dj) * resolution_m))
    g = sparse.coo_matrix((np.concatenate(wts), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n)).tocsr()
    d = csgraph.dijkstra(g, directed=False, indices=[int(ids[s]) for s in seeds], min_only=True)
    out[free] = d
    return out


# =========================================================== state
@dataclass
class ExploreState:
    """What the loop did in one cycle (yielded by :meth:`Explorer.step`).

    Attributes
    ----------
    cycle : int
        1-based cycle number.
    t : float
        Simulated time, seconds.
    pose : (x, y, yaw)
        Pose after the cycle's action, world metres and radians.
    status : str
        ``"running"`` or the final ``"reached" | "no_path" | "budget"`` (the explorer's
        status can also become ``"error"``, without a state: :meth:`Explorer.fail`).
    event : str
        What the cycle did, in words.
    plan : pipeline.planning.Plan or None
        The plan made this cycle.
    path : float (M, 3) or None
        The path the rover is following after this cycle.
    elevation, chessboard, occupancy
        The map products of this cycle's capture.
    trajectory : float (N, 4)
        (t, x, y, yaw) of every control step so far.
    n_frames : int
        Frames captured so far.
    collisions : int
        Ground-truth collisions so far.
    frontier : dict
        The loop's frontier choice this cycle (:meth:`Explorer._steer`):
        ``d_goal_rover`` (optimistic distance to the goal, m), ``frontier``
        (best frontier candidate (x, y) or None), ``frontier_cost``,
        ``aux_cost`` (the planner's auxiliary point's cost); empty when the plan
        reached the goal.
    look_xy : (x, y) or None
        Where the rover will look at the end of its path (frontier targets).
    decomposition : pipeline.decomposition.Decomposition or None
        The convex cells and their graph of this cycle's occupancy grid.
    stage_ms : dict
        Milliseconds per stage of this cycle's capture (render, stereo, ...).
    route_decomposition : pipeline.decomposition.Decomposition or None
        The decomposition of the narrower free space the cycle's plan was routed
        on (:func:`roomier_route`), when it was; the plan's ``cell_sequence`` and
        via-points refer to it.
    followed : pipeline.planning.Plan or None
        The plan whose path the rover is following (``path``): this cycle's plan when it was adopted, else
        the earlier one kept.
    """

    cycle: int
    t: float
    pose: tuple
    status: str
    event: str
    plan: object = None
    path: np.ndarray | None = None
    elevation: object = None
    chessboard: object = None
    occupancy: object = None
    trajectory: np.ndarray | None = None
    n_frames: int = 0
    collisions: int = 0
    frontier: dict = field(default_factory=dict)
    look_xy: tuple | None = None
    decomposition: object = None
    stage_ms: dict = field(default_factory=dict)
    route_decomposition: object = None
    followed: object = None


@dataclass
class _Capture:
    t: float
    left: np.ndarray
    right: np.ndarray
    T_world_body: np.ndarray


@dataclass
class _Products:
    emap: object
    chessboard: object
    occupancy: object
    decomposition: object
    raw_clearance: ClearanceMap | None
    ms: dict = field(default_factory=dict)
    route_decomposition: object = None   # the decomposition the cycle's route used, when not ``decomposition``


def lowered_cells(cb) -> np.ndarray:
    """bool (h, w): chessboard cells whose plane, at the cell centre, lies below the median of their
    free 8-neighbours' (good ones if any, else poor ones) and none of whose map cells stands
    ``h_max_m`` or more above that median; False where no neighbour is free.

    A drop (a ditch, a hole) whose floor the cameras cannot see often maps as poorly measured
    occupied cells only slightly below the ground around it: its rim can lie anywhere inside the
    free neighbour, unlike the edge of an obstacle that stands up, which its own points measure.
    The plane alone does not tell them apart: a cell holding the foot of a wall is refitted to its
    ground part, which lies below the neighbours or above them by the noise alone (passage, seed
    53, 320x240: such cells on both sides of the gap took the wider margin and closed it).
    """
    cx, cy = cb.geometry.cell_centers()
    pl = np.asarray(cb.plane, dtype=np.float64)
    z = pl[..., 0] * cx + pl[..., 1] * cy + pl[..., 2]
    good = _neighbour_median(z, cb.cls == TerrainClass.FREE_GOOD)
    free = _neighbour_median(z, np.isin(cb.cls, (TerrainClass.FREE_GOOD, TerrainClass.FREE_POOR)))
    ref = np.where(np.isfinite(good), good, free)
    with np.errstate(invalid="ignore"):
        low = z < ref                                    # NaN (no free neighbour, no plane): False
        low &= ~(_cell_top(cb) >= ref + float(cb.params.h_max_m))
    return low


def step_cells(cb) -> np.ndarray:
    """bool (h, w): occupied chessboard cells (obstacle or too steep, classes 2 and 4) that hold a step
    between well-measured ground at two levels: along a line through the cell (x, y or a diagonal), the
    nearest well-measured free cell (class 1) within two cells on either side, its plane extended to
    this cell's centre, differ by more than ``max_step_m``, and the higher one's ground goes on (the
    next cell beyond it on the line is well-measured free ground too).

    A kerb, a ramp's side or a ditch's wall seen from both levels: the edge lies in these cells, not
    in their well-measured neighbours, whatever their veridicity.  A rock or a wall on ground that
    slopes evenly has the same level on both sides (the planes' extensions meet), and a box's flat top one cell
    wide does not go on: neither is a step.
    """
    h, w = cb.cls.shape
    cx, cy = cb.geometry.cell_centers()
    pl = np.asarray(cb.plane, dtype=np.float64)
    good = (cb.cls == TerrainClass.FREE_GOOD) & np.isfinite(pl).all(axis=-1)
    P = 3
    pp = np.pad(np.where(good[..., None], pl, np.nan), ((P, P), (P, P), (0, 0)), constant_values=np.nan)
    gp = np.pad(good, P, constant_values=False)
    lim = float(cb.params.max_step_m)
    out = np.zeros((h, w), bool)
    for di, dj in ((0, 1), (1, 0), (1, 1), (1, -1)):
        side, goes_on = [], []
        for sgn in (1, -1):
            z = np.full((h, w), np.nan)
            on = np.zeros((h, w), bool)
            for k in (2, 1):                                   # (the nearer one, when both are ground)
                si, sj = P + sgn * k * di, P + sgn * k * dj
                nb = pp[si:si + h, sj:sj + w]
                zk = nb[..., 0] * cx + nb[..., 1] * cy + nb[..., 2]
                has = np.isfinite(zk)
                z = np.where(has, zk, z)
                on = np.where(has, gp[si + sgn * di:si + sgn * di + h, sj + sgn * dj:sj + sgn * dj + w], on)
            side.append(z)
            goes_on.append(on)
        with np.errstate(invalid="ignore"):
            d = side[0] - side[1]
            out |= ((d > lim) & goes_on[0]) | ((-d > lim) & goes_on[1])     # (the higher side goes on)
    return out & np.isin(cb.cls, (TerrainClass.OBSTACLE_GOOD, TerrainClass.OCCUPIED_POOR))


def _cell_top(cb):
    """float (h, w): the highest known map-cell height in every chessboard cell (NaN where none)."""
    h, w = cb.cls.shape
    k = cb.cell_factor
    zf = cb.map_heights()
    top = np.where(np.isfinite(zf), zf, -np.inf).reshape(h, k, w, k).max(axis=(1, 3))
    return np.where(np.isfinite(top), top, np.nan)


def _neighbour_median(z: np.ndarray, use: np.ndarray) -> np.ndarray:
    """Median of ``z`` over each cell's 8-neighbours where ``use`` (and z finite); NaN where none."""
    h, w = z.shape
    zp = np.pad(np.where(use & np.isfinite(z), z, np.nan), 1, constant_values=np.nan)
    nb = np.stack([zp[1 + di:1 + di + h, 1 + dj:1 + dj + w] for di in (-1, 0, 1) for dj in (-1, 0, 1) if di or dj])
    out = np.full((h, w), np.nan)
    has = np.isfinite(nb).any(axis=0)
    if has.any():
        out[has] = np.nanmedian(nb[:, has], axis=0)
    return out


def _cell_factor(occ) -> int | None:
    """Map cells per edge of a cell of the occupancy's cell layer (``cell_cls``), or None when there is
    no cell layer or it does not tile the map."""
    cc = getattr(occ, "cell_cls", None)
    H, W = occ.geometry.shape
    if cc is None or H % cc.shape[0] or (H // cc.shape[0]) * cc.shape[1] != W:
        return None
    return H // cc.shape[0]


def _cells_on_map(occ, cells: np.ndarray):
    """A mask over the occupancy's cell layer (``cell_cls``) on its map cells, or None when there is
    no cell layer or it does not tile the map."""
    k = _cell_factor(occ)
    if k is None or cells.shape != occ.cell_cls.shape:
        return None
    return _up(cells, k)


def _on_cell_layer(occ, of_chessboard) -> np.ndarray:
    """``of_chessboard(cb)`` (bool over the occupancy's chessboard) on its (extended) cell layer; all False
    when the grid has no chessboard."""
    out = np.zeros(occ.cell_cls.shape, bool)
    cb = getattr(occ, "chessboard", None)
    if cb is not None:
        di, dj = occ.cell_offset
        h, w = cb.cls.shape
        out[di:di + h, dj:dj + w] = of_chessboard(cb)
    return out


def _lowered_on_cells(occ) -> np.ndarray:
    """:func:`lowered_cells` of the occupancy's chessboard, on its (extended) cell layer."""
    return _on_cell_layer(occ, lowered_cells)


def roomier_route(plan, occ, pose, *, robot_radius_m: float, margin_m: float, comfort_m: float,
                  max_detour: float, planning):
    """The same plan on a route that keeps ``comfort_m`` more clearance where the map has room.

    The planner's shortest route grazes every corner at exactly the inflated
    radius plus the loop's margin, on whichever side it turns.  A step the map
    places a few centimetres off, or ground beside a step that is steep only
    over the rover's width, is then touched (kerb, seed 301: the footprint came
    within 0.05 m of a ramp's side step, 14 ground-truth collision steps).  So
    the same start and target are planned again on the free space of ``occ``
    less the cells within ``robot_radius_m + margin_m + comfort_m`` of a raw
    occupied cell (mapped obstacles and unknown space); disks of ``2 *
    comfort_m`` around the start and the target keep their free space, so a
    goal beside an obstacle is still reached.  An auxiliary point inside that
    band moves to the nearest cell outside it within ``1.5 * comfort_m``
    (kerb, seed 52, 320x240: the rover turned in place at one beside a step),
    and the route goes there.  That route replaces the plan's
    when it reaches the target, every sample of it (beyond half the radius from
    the start) is free on ``occ`` and it is at most ``max_detour`` longer.
    Status and reason (plus what changed) stay the plan's, and so does the
    target unless an auxiliary point moved.

    Parameters
    ----------
    plan : pipeline.planning.Plan
        Planned on ``occ`` from ``pose``.
    occ : OccupancyGrid
        Uses ``occupied``, ``unknown``, ``clearance_m`` and ``geometry``.
    pose : (x, y, yaw)
    robot_radius_m, margin_m, comfort_m, max_detour : float
    planning : PlanningParams

    Returns
    -------
    (Plan, CellDecomposition or None)
        The roomier plan and the decomposition its route used, or ``plan`` and None.
    """
    from pipeline.decomposition import decompose
    from pipeline.planning import plan_path
    c = float(comfort_m)
    clr = getattr(occ, "clearance_m", None)
    if c <= 0 or clr is None or plan.status not in ("reached", "auxiliary") or plan.target is None \
            or len(plan.path) < 2 or plan.length_m <= 0:
        return plan, None
    g = occ.geometry
    base_free = ~np.asarray(occ.occupied, dtype=bool)
    keep = np.asarray(clr) > robot_radius_m + margin_m + c
    target = (float(plan.target[0]), float(plan.target[1]))
    moved = _roomier_point(keep & base_free, g, target, 1.5 * c) if plan.status == "auxiliary" else None
    rho = 2.0 * c
    for x, y in ((pose[0], pose[1]),) + ((target,) if moved is None else ()):
        i0, j0 = (int(v) for v in g.world_to_index(np.array([x - rho, y - rho])))
        i1, j1 = (int(v) + 1 for v in g.world_to_index(np.array([x + rho, y + rho])))
        i0, j0, i1, j1 = max(i0, 0), max(j0, 0), min(i1, g.rows), min(j1, g.cols)
        if i0 >= i1 or j0 >= j1:
            continue
        cx = g.origin_xy[0] + (np.arange(j0, j1) + 0.5) * g.resolution_m
        cy = g.origin_xy[1] + (np.arange(i0, i1) + 0.5) * g.resolution_m
        keep[i0:i1, j0:j1] |= (cx[None, :] - x) ** 2 + (cy[:, None] - y) ** 2 <= rho * rho
    free = base_free & keep
    if np.array_equal(free, base_free):
        return plan, None
    dec = decompose(free, g)
    alt = plan_path(SimpleNamespace(occupied=~free, unknown=getattr(occ, "unknown", None)), dec, pose,
                    target if moved is None else moved, planning, beyond_unknown=False)
    if alt.status != "reached" or len(alt.path) < 2 or alt.length_m > plan.length_m * (1.0 + max_detour) + 1e-9:
        return plan, None
    pts = np.asarray(alt.path, dtype=np.float64)[:, :2]
    pts = pts[np.hypot(pts[:, 0] - pose[0], pts[:, 1] - pose[1]) > 0.5 * robot_radius_m]
    i, j = g.world_to_index(pts)
    inside = g.contains(i, j)
    if not inside.all() or not base_free[i, j].all():
        return plan, None
    extra = {}
    shift = ""
    if moved is not None:
        extra = {"target": moved, "auxiliary_point": moved if plan.auxiliary_point is not None else None}
        shift = (f" The auxiliary point moved {math.hypot(moved[0] - target[0], moved[1] - target[1]):.2f} m, "
                 f"from ({target[0]:.2f}, {target[1]:.2f}) to ({moved[0]:.2f}, {moved[1]:.2f}), out of that band.")
    return dataclasses.replace(
        plan, via_points=alt.via_points, path=alt.path, length_m=alt.length_m, cell_sequence=alt.cell_sequence,
        curvature=alt.curvature, polyline=alt.polyline, corridor=alt.corridor, **extra,
        reason=f"{plan.reason} Route taken instead, keeping {c:.2f} m more clearance where the map has room "
               f"({_lengths(alt.length_m, plan.length_m)}).{shift}"), dec


def _lengths(new_m: float, old_m: float) -> str:
    """ "1.23 m instead of 1.20 m", with a third decimal when two would print them alike, and "1.02 m, as
    long as the planner's route" when three would too. """
    for d in (2, 3):
        if f"{new_m:.{d}f}" != f"{old_m:.{d}f}":
            return f"{new_m:.{d}f} m instead of {old_m:.{d}f} m"
    return f"{new_m:.2f} m, as long as the planner's route"


def _roomier_point(ok: np.ndarray, g: GridGeometry, xy, max_m: float):
    """The centre of the ``ok`` cell nearest ``xy`` within ``max_m``; None when ``xy``'s own cell is ok
    (or outside the grid) or no ok cell is that near."""
    i, j = (int(v) for v in g.world_to_index(np.asarray(xy, dtype=np.float64)))
    if not g.contains(i, j) or ok[i, j]:
        return None
    n = int(np.ceil(max_m / g.resolution_m)) + 1
    i0, j0, i1, j1 = max(i - n, 0), max(j - n, 0), min(i + n + 1, g.rows), min(j + n + 1, g.cols)
    ii, jj = np.nonzero(ok[i0:i1, j0:j1])
    if ii.size == 0:
        return None
    cx = g.origin_xy[0] + (jj + j0 + 0.5) * g.resolution_m
    cy = g.origin_xy[1] + (ii + i0 + 0.5) * g.resolution_m
    d = np.hypot(cx - xy[0], cy - xy[1])
    k = int(np.argmin(d))
    return (float(cx[k]), float(cy[k])) if d[k] <= max_m else None


# =========================================================== explorer
#: the files :meth:`Explorer.write` puts beside ``recording/`` (CONTRACTS.md: ``summary.json``)
EXPLORE_FILES = ("trajectory.json", "plans.json", "summary.json")

#: metres: the tracker stops within this of a path's end (or within ``explore.goal_tolerance_m``, if less)
TRACKER_STOP_M = 0.05


def arrival_reach_m(ep) -> float:
    """How far from the goal the end of a path may lie for the rover to arrive: ``ep.goal_tolerance_m``
    (``ep`` the ``explore`` parameters) less the :data:`TRACKER_STOP_M` within which the tracker stops short
    of a path's end."""
    return ep.goal_tolerance_m - min(TRACKER_STOP_M, ep.goal_tolerance_m)


def _in_view(camera, T_body_camera, pose, xy) -> np.ndarray:
    """bool (N,): which ground points ``xy`` (N, 2) (world, on the plane of the rover's wheels) project
    into the image of a camera mounted at ``T_body_camera`` on a rover at ``pose`` (x, y, yaw): in front
    of it and within the image's bounds, so beyond its blind zone and inside its field of view."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    x, y, yaw = (float(v) for v in pose[:3])
    c, s_ = math.cos(yaw), math.sin(yaw)
    rx, ry = xy[:, 0] - x, xy[:, 1] - y
    body = np.stack([c * rx + s_ * ry, -s_ * rx + c * ry, np.zeros(len(xy))], axis=1)
    T = np.asarray(T_body_camera, dtype=np.float64)
    cam = (body - T[:3, 3]) @ T[:3, :3]             # R^T (p - t): body -> camera
    Z = cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = camera.fx * cam[:, 0] / Z + camera.cx
        v = camera.fy * cam[:, 1] / Z + camera.cy
    return (Z > 1e-6) & (u >= 0) & (u <= camera.width - 1) & (v >= 0) & (v <= camera.height - 1)


def _as_no_path(plan, reason: str, **kw):
    """``plan`` as a ``no_path`` plan with ``reason``: no path, target, via-points or length left over."""
    return dataclasses.replace(plan, status="no_path", path=np.zeros((0, 3)), target=None,
                               via_points=np.zeros((0, 2)), length_m=0.0, polyline=np.zeros((0, 2)),
                               curvature=np.zeros(0), auxiliary_point=None, reason=reason, **kw)


def _mapped_obstacles(occ, poor: bool) -> np.ndarray:
    """Raw-occupied map cells that are not unknown (well-measured), with the yellow cells when ``poor``
    (but not the rover's own footprint)."""
    obst = np.asarray(occ.raw, dtype=bool)
    if getattr(occ, "unknown", None) is not None:
        obst = obst & ~np.asarray(occ.unknown, dtype=bool)
    cc = getattr(occ, "cell_cls", None)
    if poor and cc is not None:
        yellow = _cells_on_map(occ, cc == TerrainClass.OCCUPIED_POOR)
        if yellow is not None:
            fp = getattr(occ, "footprint", None)
            obst = obst | (yellow & ~np.asarray(fp, dtype=bool) if fp is not None else yellow)
    return obst


def _line_clear(g: GridGeometry, obstacles: np.ndarray, p, goal, stop_m: float) -> bool:
    """True when the straight line from ``p`` toward ``goal``, up to ``stop_m`` before it, crosses no
    ``obstacles`` cell of the map (samples every half cell; off the map counts clear)."""
    return bool(_lines_clear(g, obstacles, p, goal, stop_m)[0])


def _lines_clear(g: GridGeometry, obstacles: np.ndarray, p, targets, stop_m: float) -> np.ndarray:
    """bool (N,): :func:`_line_clear` from ``p`` to each of ``targets`` (N, 2), all lines sampled at once
    (as many samples on each as the longest needs)."""
    p = np.asarray(p, dtype=np.float64)
    q = np.asarray(targets, dtype=np.float64).reshape(-1, 2)
    if len(q) == 0:
        return np.zeros(0, bool)
    v = q - p
    d = np.hypot(v[:, 0], v[:, 1])
    n = max(2, int(d.max() / (0.5 * g.resolution_m)) + 1)
    t = np.linspace(0.0, np.maximum(d - stop_m, 0.0) / np.maximum(d, 1e-9), n, axis=-1)   # (N, n)
    pi, pj = g.world_to_index(p[None, None, :] + t[..., None] * v[:, None, :])
    inside = (pi >= 0) & (pi < g.shape[0]) & (pj >= 0) & (pj < g.shape[1])
    hit = np.zeros(pi.shape, bool)
    hit[inside] = obstacles[pi[inside], pj[inside]]
    return ~hit.any(axis=1)


def _cells_within(g: GridGeometry, mask: np.ndarray, xy, radius_m: float):
    """(rows, cols, centres (N, 2), distances (N,)) of the ``mask`` cells whose centres lie within
    ``radius_m`` of ``xy`` (only the window around it is searched)."""
    n = int(math.ceil(radius_m / g.resolution_m)) + 1
    gi, gj = (int(v) for v in g.world_to_index(np.asarray(xy, dtype=np.float64)))
    i0, i1, j0, j1 = max(0, gi - n), min(g.shape[0], gi + n + 1), max(0, gj - n), min(g.shape[1], gj + n + 1)
    ii, jj = np.nonzero(mask[i0:i1, j0:j1])
    ii, jj = ii + i0, jj + j0
    cxy = g.index_to_world(ii, jj).reshape(-1, 2)
    d = np.hypot(cxy[:, 0] - xy[0], cxy[:, 1] - xy[1])
    ok = d <= radius_m
    return ii[ok], jj[ok], cxy[ok], d[ok]


def _stand_off_room_m(params: Params) -> float:
    """The clearance a stand-off point keeps (:meth:`Explorer._stand_off`): the plan's margin plus the larger
    of ``explore.unknown_margin_m`` and ``explore.comfort_m``."""
    ep = params.explore
    return params.planning.robot_radius_m + ep.safety_margin_m + max(ep.unknown_margin_m, ep.comfort_m)


def _room_near(g: GridGeometry, obstacles: np.ndarray, xy, within_m: float, need_m: float) -> float:
    """The most clearance (m, cell centre to the nearest ``obstacles`` cell centre) of a map cell whose
    centre lies within ``within_m`` of ``xy`` or that holds it; cells beyond the map count free.  Exact up
    to ``need_m`` (farther obstacles are not looked at: the result is then ``need_m`` or more)."""
    res = g.resolution_m
    n = int(math.ceil((within_m + need_m) / res)) + 2
    i, j = (int(v) for v in g.world_to_index(np.asarray(xy, dtype=np.float64)))
    H, W = g.shape
    sub = np.zeros((2 * n + 1, 2 * n + 1), bool)
    a0, a1, b0, b1 = max(0, i - n), min(H, i + n + 1), max(0, j - n), min(W, j + n + 1)
    if a0 < a1 and b0 < b1:
        sub[a0 - (i - n):a1 - (i - n), b0 - (j - n):b1 - (j - n)] = obstacles[a0:a1, b0:b1]
    if not sub.any():
        return math.inf
    clr = ndimage.distance_transform_edt(~sub) * res
    di, dj = np.mgrid[-n:n + 1, -n:n + 1]
    cx = g.origin_xy[0] + (j + dj + 0.5) * res
    cy = g.origin_xy[1] + (i + di + 0.5) * res
    near = (np.hypot(cx - xy[0], cy - xy[1]) <= within_m) | ((di == 0) & (dj == 0))   # (its own cell always)
    return float(clr[near].max())


class Explorer:
    """Closed-loop exploration of one simulated world.

    Parameters
    ----------
    world : pipeline.sim.World
        The world (ground truth, start pose, default goal).
    goal_xy : (x, y), optional
        World metres; default ``world.goal_xy``.
    params : Params, optional
    camera : CameraModel, optional
        Default ``pipeline.sim.recordings.DEFAULT_CAMERA``.
    T_body_camera : (4, 4), optional
        Default ``pipeline.sim.recordings.DEFAULT_MOUNT``.
    seed : int
        Seeds the renderer's noise.
    perception : {"stereo", "truth"}
        ``"stereo"`` matches the rendered pair (the real pipeline);
        ``"truth"`` uses the renderer's true disparity (fast tests, isolating
        the planner from stereo errors).

    Use :meth:`step` or :meth:`run`; then :meth:`summary` and :meth:`write`.

    Driving it from an app::

        ex = Explorer(world, goal_xy, params, perception="stereo")
        it = ex.step()                 # a generator; nothing runs yet
        st = next(it)                  # one cycle: capture, map, plan, one action
        ...                            # pause = simply stop calling next(it)
        st = next(it)                  # resume where it stopped
        # StopIteration after the final state (st.status != "running");
        # it.close() abandons a run.  ex.summary() / ex.write(dir) any time.
        ex.retarget((x, y))            # a new goal from where the rover stands, map kept
        it = ex.step()                 # (also after the run ended); summary() is per leg

    Every yielded :class:`ExploreState` is a snapshot (its arrays are copies or
    new objects), so it can be shown while the next cycle runs in the same
    thread afterwards.  The Explorer is not thread-safe: call ``next`` from one
    thread at a time.
    """

    def __init__(self, world, goal_xy=None, params: Params | None = None, *, camera=None,
                 T_body_camera=None, seed: int = 0, perception: str | None = None):
        self.world = world
        self.params = params or Params()
        ep = self.params.explore
        self.goal = tuple(float(v) for v in (goal_xy if goal_xy is not None else world.goal_xy))
        if camera is None or T_body_camera is None:
            from pipeline.sim.recordings import DEFAULT_MOUNT
            camera = camera or explore_camera(self.params)
            T_body_camera = DEFAULT_MOUNT if T_body_camera is None else T_body_camera
        self.camera = camera
        self.T_body_camera = np.asarray(T_body_camera, dtype=np.float64)
        self.perception = perception or getattr(ep, "perception", "stereo")
        if self.perception not in ("stereo", "truth"):
            raise InputError("explore", "perception", f"must be 'stereo' or 'truth', got {self.perception!r}")
        self.rng = np.random.default_rng(seed)
        # the loop maps and plans with the radius plus a safety margin (grazing
        # plans, PLANNING_NOTES.md); the ground-truth check uses the true radius
        pl = self.params.planning
        try:
            self.plan_params = dataclasses.replace(self.params, planning=dataclasses.replace(
                pl, robot_radius_m=pl.robot_radius_m + ep.safety_margin_m))
        except InputError as e:     # (the sum is no key of the user's: name the two they set)
            raise InputError("explore", "planning.robot_radius_m + explore.safety_margin_m",
                             f"{pl.robot_radius_m:g} + {ep.safety_margin_m:g} m: {e.problem}") from None
        self.safety = GroundTruthSafety(world, self.params)
        self.pose = tuple(float(v) for v in world.start_pose)
        self.start_pose = self.pose
        self.t = 0.0
        self.traj = [(0.0, *self.pose)]
        self.distance_m = 0.0
        self.collisions = 0
        self.collision_steps: list[tuple] = []
        self.captures: list[_Capture] = []
        self.plans: list[dict] = []
        self.cycle = 0
        self.replans = 0
        self.aux_targets: list[tuple] = []
        self.cycle_ms: list[float] = []
        self.status = "running"
        self.reason = ""
        self.mapper = None
        self._visited = [self.pose[:2]]
        self._apron = self._apron_points() if ep.start_apron_m > 0 else np.zeros((0, 2))
        self._since_capture = 0.0
        self._last_scan = None    # (x, y, centre heading) of the last scan
        self._scan_widen = 0      # retries of that scan's look so far (each scans one look_scan_deg wider)
        self.legs: list[dict] = []   # summaries of the legs before the current one (see retarget)
        self._reset_goal_state()
        self._leg = self._leg_marks()
        self._products: _Products | None = None

    # ----------------------------------------------------------- goals
    def _reset_goal_state(self) -> None:
        """Forget what the loop learnt about reaching the current goal (not what it learnt of the world).

        The map, the pose, the trajectory, the visited cells and the start apron stay; the
        plan being followed, the auxiliary points looked from, the approaches tried, the
        look-around queue, the places declared out of sight and the frontier state go.
        """
        self._path: np.ndarray | None = None
        self._plan = None
        self._tracker: PurePursuit | None = None
        self._no_path_run = 0
        self._look_log: list[tuple] = []     # (x, y, heading, cycle) of the looks toward the goal
        self._hemmed_since = None  # first cycle of the current run of cycles with the goal hemmed in
        self._sealed_since = None  # first cycle of the current run with the goal's pocket cut off
        self._approach_cycles = 0  # cycles the current approach may still take
        self._approach_guarded = False  # an approach the guard stopped was offered again
        self._stuck = 0
        self._look_queue: list[float] = []
        self._approached: list[tuple] = []
        self._close_looks: list[tuple] = []  # reachable points offered for a close look at a hemmed goal
        self._close_look_at = None  # the one driven to: (point, first cycle, last cycle, place, look counts)
        self._approach = None  # the no-path approach being driven: the nearest reachable point it heads for
        self._last_guard = None
        self._look_started = False
        self._no_path_after_look = 0
        self._exhausted: list[tuple] = []  # points whose surrounding unknown space is out of sight
        self._enclosed_run = 0  # consecutive cycles the optimistic map showed the goal enclosed
        self._goal_obstacle_run = 0  # consecutive cycles the map showed the goal's cell a measured obstacle
        self._look_xy = None  # where to look at the end of the current path (frontier targets)
        self._frontier_target = None
        self._frontier_look = None
        self._fields = None
        self._steer_info = {}
        self._scan_next = False   # a look of the last leg does not carry over

    def _leg_marks(self) -> dict:
        """The run's counters when the current leg (start or last retarget -> its goal) began."""
        return {"goal": tuple(self.goal), "start": tuple(self.pose), "cycle": self.cycle, "t": self.t,
                "distance_m": self.distance_m, "collisions": self.collisions, "replans": self.replans,
                "aux": len(self.aux_targets), "cycle_ms": len(self.cycle_ms), "plans": len(self.plans)}

    def retarget(self, goal_xy) -> None:
        """Send the rover to a new goal from where it stands, keeping everything it has mapped.

        The current leg ends (status ``retargeted`` if it was still running) and its
        :meth:`summary` goes to :attr:`legs`; the new leg starts at the current pose with
        fresh budgets (``explore.max_cycles``, ``explore.max_time_s``) and its own figures
        (distance, shortest path, replans, ...); ``explore.max_run_frames`` still counts the
        whole run.  A run that had ended (reached, no_path, budget, error) runs again.  Call :meth:`step` for a new generator afterwards (the old one
        has returned if the run had ended).
        """
        try:
            g = (float(goal_xy[0]), float(goal_xy[1]))
        except (TypeError, ValueError, IndexError):
            raise InputError("goal", None, f"expected two numbers, got {goal_xy!r}") from None
        if not all(math.isfinite(v) for v in g):
            raise InputError("goal", None, f"expected finite numbers, got {g}")
        if self.status == "running":
            d = math.hypot(self.pose[0] - self.goal[0], self.pose[1] - self.goal[1])
            self._finish("retargeted", f"a new goal was set {d:.2f} m before this one")
        leg = self.summary()
        del leg["legs"]
        leg["status"] = leg.pop("ended_by")     # a leg (an extra) keeps how it ended: retargeted, error, ...
        self.legs.append(leg)
        self.goal = g
        self.status = "running"
        self.reason = ""
        self._reset_goal_state()
        self._leg = self._leg_marks()

    # ----------------------------------------------------------- perception
    def _T_world_body(self, pose=None) -> np.ndarray:
        """Rover pose on the true ground: z at the ground, tilted with the ground plane."""
        x, y, yaw = pose or self.pose
        r = self.params.planning.robot_radius_m
        off = np.array([[0, 0], [r, 0], [-r, 0], [0, r], [0, -r]], dtype=np.float64)
        zs = np.asarray(self.world.height_at(np.array([x, y]) + off), dtype=np.float64)
        z = float(np.median(zs))
        if not np.all(np.isfinite(zs)):
            zs = np.where(np.isfinite(zs), zs, z if np.isfinite(z) else 0.0)
            z = float(np.median(zs))
        gx = (zs[1] - zs[2]) / (2 * r)
        gy = (zs[3] - zs[4]) / (2 * r)
        # keep tilt modest (a real chassis rests on its wheels, not on rocks)
        lim = math.tan(math.radians(self.params.terrain.max_slope_deg + 10))
        gx, gy = float(np.clip(gx, -lim, lim)), float(np.clip(gy, -lim, lim))
        nz = np.array([-gx, -gy, 1.0])
        nz /= np.linalg.norm(nz)
        head = np.array([math.cos(yaw), math.sin(yaw), 0.0])
        xb = head - nz * (head @ nz)
        xb /= np.linalg.norm(xb)
        yb = np.cross(nz, xb)
        T = np.eye(4)
        T[:3, :3] = np.column_stack([xb, yb, nz])
        T[:3, 3] = [x, y, z]
        return T

    def _capture(self, analyse: bool = True) -> _Products | None:
        """Render the pair at the current pose and fuse it; then (``analyse``) chessboard, occupancy and
        decomposition of the map, returned and kept as the current products (else None)."""
        from pipeline.elevation import ElevationMapper
        from pipeline.sim.render import render_stereo
        from pipeline.stereo import DisparityResult, compute_disparity, disparity_to_points

        p = self.params
        ms = {}
        t0 = time.perf_counter()
        if self.mapper is None:
            self.mapper = ElevationMapper(p.elevation)
        if self.captures and self.t <= self.captures[-1].t:
            self.t = self.captures[-1].t + p.explore.control_dt_s  # frame times strictly increase
        T_wb = self._T_world_body()
        T_wc = T_wb @ self.T_body_camera
        r = render_stereo(self.world, self.camera, T_wc, rng=self.rng, noise=True)
        ms["render"] = _ms(t0)
        t1 = time.perf_counter()
        if self.perception == "stereo":
            disp = compute_disparity(r.left, r.right, p.stereo)
        else:
            d = np.asarray(r.disparity, dtype=np.float32)
            ok = np.isfinite(d) & (d > 0)
            disp = DisparityResult(np.where(ok, d, np.nan).astype(np.float32), ok.astype(np.float32))
        pts = disparity_to_points(disp, self.camera, p.stereo)
        ms["stereo"] = _ms(t1)
        t1 = time.perf_counter()
        self.mapper.integrate(pts, T_wc, frame_index=len(self.captures), camera_position_world=T_wc[:3, 3])
        self.captures.append(_Capture(self.t, r.left, r.right, T_wb))
        self._since_capture = 0.0
        if not analyse:
            return None
        emap = self.mapper.snapshot()
        ms["elevation"] = _ms(t1)
        prod = self._analyse(emap)
        prod.ms = {**ms, **prod.ms}
        self._products = prod
        return prod

    def _visited_xy(self) -> np.ndarray:
        v = np.asarray(self._visited, dtype=np.float64).reshape(-1, 2)
        return np.concatenate([v, self._apron]) if len(self._apron) else v

    def _apron_points(self) -> np.ndarray:
        """Pose centres of the start apron: a strip 2a wide from 0.1 m behind the start to ``start_apron_m`` ahead.

        ``a = max(0.1, max(explore.safety_margin_m, explore.unknown_margin_m) + 0.05)``.  Their footprint disks
        (radius r) then cover a strip 2 (r + a) m wide, so the rover's centre,
        which keeps r + safety margin from unknown space, has a corridor at least
        0.1 m wide through the blind zone (one line of footprints alone would
        leave the centre no room at all).
        """
        x, y, yaw = self.start_pose
        s = np.arange(-0.1, self.params.explore.start_apron_m + 1e-9, 0.05)
        a = max(0.1, max(self.params.explore.safety_margin_m, self.params.explore.unknown_margin_m) + 0.05)
        lat = np.linspace(-a, a, 2 * int(math.ceil(a / 0.05)) + 1)
        S, L = np.meshgrid(s, lat)
        c, sn = math.cos(yaw), math.sin(yaw)
        return np.column_stack([x + S.ravel() * c - L.ravel() * sn, y + S.ravel() * sn + L.ravel() * c])

    def _analyse(self, emap) -> _Products:
        from pipeline.decomposition import decompose
        from pipeline.occupancy import build_occupancy
        from pipeline.terrain import build_chessboard

        p = self.params
        ms = {}
        t0 = time.perf_counter()
        cb = build_chessboard(emap, p.terrain)
        ms["terrain"] = _ms(t0)
        t0 = time.perf_counter()
        # (no trail_xy: with the driven trail kept free through the safety margin the 20 benchmark worlds
        # were driven less directly, mean 1.033 / max 1.235 x the shortest against 1.021 / 1.113)
        occ = build_occupancy(cb, p, robot_xy=self.pose[:2], visited_xy=self._visited_xy())
        occ = self._with_margin(occ)
        ms["occupancy"] = _ms(t0)
        t0 = time.perf_counter()
        dec = decompose(~occ.occupied, occ.geometry)
        ms["decomposition"] = _ms(t0)
        raw = getattr(occ, "raw", None)
        if raw is not None and getattr(occ, "unknown", None) is not None:
            raw = raw & ~occ.unknown  # the guard stops for mapped obstacles, not for unknown space
        rc = ClearanceMap(raw, occ.geometry, outside_blocked=False) if raw is not None else None
        return _Products(emap, cb, occ, dec, rc, ms)

    def _in_operating_area(self, g: GridGeometry, margin: float) -> np.ndarray:
        """bool, ``g.shape``: cells where the rover's footprint, with ``margin`` to spare, lies inside the
        operating area (the simulated world's extent, outside which the optimistic map is blocked too).

        The renderer continues the ground beyond the world's edge, so the map holds free cells there;
        without this the planner drove the rover along the edge with its footprint 0.11 m over it (field,
        seed 31, a random goal it could not reach: 33 collision steps while touring frontiers)."""
        x0, x1, y0, y1 = self.world.geometry.extent
        res = g.resolution_m
        cx = g.origin_xy[0] + (np.arange(g.cols) + 0.5) * res
        cy = g.origin_xy[1] + (np.arange(g.rows) + 0.5) * res
        need = float(self.params.planning.robot_radius_m) + max(float(margin), 0.0) - TIE_M
        return (np.minimum(cy - y0, y1 - cy) >= need)[:, None] & (np.minimum(cx - x0, x1 - cx) >= need)[None, :]

    def _with_margin(self, occ):
        """Occupancy with ``explore.safety_margin_m`` more inflation, holes filled again.

        ``build_occupancy`` inflates by the true radius (and clears visited
        footprints of the true radius); this adds the margin on top, from the
        grid's ``clearance_m`` (distance to the nearest raw-occupied cell), keeps
        the footprint and the margin inside the operating area
        (:meth:`_in_operating_area`), and keeps only the free component of the
        rover (or of its nearest free cell).
        """
        margin = self.params.explore.safety_margin_m
        um = self.params.explore.unknown_margin_m
        clr = getattr(occ, "clearance_m", None)
        if clr is None:
            return occ
        r = self.params.planning.robot_radius_m
        room = self._in_operating_area(occ.geometry, margin)     # (what the margins leave, holes not filled)
        if margin > 0:
            room &= clr > r + margin
        unk = getattr(occ, "unknown", None)
        if um > margin and unk is not None:
            # unseen ground next to a free cell may hold an edge inside that cell (a ditch rim
            # hidden from the camera is only known to the chessboard cell size): keep more room
            unk = np.asarray(unk, dtype=bool) & np.asarray(occ.raw, dtype=bool)
            cc = getattr(occ, "cell_cls", None)
            if cc is not None:
                # not poorly measured obstacles (yellow) that stand up from their free neighbours: their
                # edge is measured by their points; a yellow cell lying lower than them (the end of a
                # ditch) keeps the margin, its rim is not where its points are (field, seeds 101, 203), unless
                # well-measured ground at two levels borders it, the higher going on (a step, :func:`step_cells`:
                # a kerb's cell lies between its two levels, lowered or not by the noise alone; kerb seed 42, a
                # goal 0.43 m from the kerb was out of reach at the unknown margin, the rover toured for 38 m)
                upstanding = _cells_on_map(occ, (cc == TerrainClass.OCCUPIED_POOR)
                                           & (~_lowered_on_cells(occ) | _on_cell_layer(occ, step_cells)))
                if upstanding is not None:
                    unk &= ~upstanding
            if unk.any():
                room &= ndimage.distance_transform_edt(~unk) * occ.geometry.resolution_m > r + um
        inflated = getattr(occ, "inflated", None)
        # (before any hole filling: _goal_sealed finds the goal's pocket in it)
        self._margin_free = (occ.geometry, room & ~(occ.occupied if inflated is None else inflated))
        if margin <= 0 and um <= margin and room[~occ.occupied].all():
            return occ        # (no margin, and the operating area takes nothing: build_occupancy's grid as it is)
        free = ~occ.occupied & room
        if not free.any():
            free = ~occ.occupied
        g = occ.geometry
        i, j = g.world_to_index(np.asarray(self.pose[:2]))
        i, j = int(i), int(j)
        if not (g.contains(i, j) and free[i, j]):
            fi, fj = np.nonzero(free)
            if fi.size == 0:
                return occ
            k = int(np.argmin((fi - i) ** 2 + (fj - j) ** 2))
            i, j = int(fi[k]), int(fj[k])
        lab, _ = ndimage.label(free, structure=FOUR_CONNECTED)
        reach = lab == lab[i, j]
        # the margins stay out of ``inflated``: the planner lets a start inside the inflation escape it, so
        # counting them there let the rover plan through them (field, seed 33: 2 ground-truth collisions)
        return dataclasses.replace(occ, occupied=~reach, reachable=reach)

    def _make_plan(self, prod: _Products):
        """The planner's plan to the goal, then the loop's choice of frontier (see :meth:`_steer`)."""
        from pipeline.planning import plan_path
        t0 = time.perf_counter()
        plan = plan_path(prod.occupancy, prod.decomposition, self.pose, self.goal, self.plan_params.planning,
                         beyond_unknown=False)   # (the loop weighs those goals on its optimistic map: _steer)
        if plan.status == "no_path":
            plan = self._within_tolerance(plan, prod)
        prod.ms["planning"] = _ms(t0)
        t0 = time.perf_counter()
        plan = self._steer(plan, prod)
        if not self._is_close_target(plan.target):
            self._close_look_at = None    # (the close look is offered cycle by cycle, or not at all)
        prod.ms["frontier"] = _ms(t0)
        t0 = time.perf_counter()
        plan = self._roomier(plan, prod)
        prod.ms["comfort"] = _ms(t0)
        return plan

    def _within_tolerance(self, plan, prod: _Products):
        """A ``no_path`` plan whose goal has a reachable free cell within the arrival tolerance: a path
        there instead (status ``reached``: arriving there is arriving at the goal).

        A goal cell can be cut off from the rover's free space by a sliver of margin while ground
        0.06 m from it is reachable (hidden_goal, seed 203: the loop toured frontiers for 40 cycles,
        17.6 m for a 6.4 m route, before a later map joined them).  The tracker stops within
        0.05 m of a path's end, so the cell must lie that much inside ``explore.goal_tolerance_m``.
        """
        from pipeline.planning import plan_path
        tol = arrival_reach_m(self.params.explore)
        near = self._nearest_reachable(prod.occupancy)
        d = math.inf if near is None else math.hypot(near[0] - self.goal[0], near[1] - self.goal[1])
        if d > tol:
            return plan
        p2 = plan_path(prod.occupancy, prod.decomposition, self.pose, near, self.plan_params.planning,
                       beyond_unknown=False)
        if p2.status != "reached" or len(p2.path) == 0:
            return plan
        return dataclasses.replace(
            p2, goal=tuple(self.goal),
            reason=f"{p2.reason} It ends {d:.2f} m from the goal, within the arrival tolerance of "
                   f"{self.params.explore.goal_tolerance_m:.2f} m: the goal's own cell is cut off "
                   f"({plan.reason})")

    def _roomier(self, plan, prod: _Products):
        """``plan`` on a roomier route (:func:`roomier_route`) with ``explore.comfort_m``, or, when that route
        is refused (a passage on the way too narrow for it, or the route more than
        ``explore.comfort_max_detour`` longer), on one keeping half of it over the whole route: a passage
        with room for half the comfort (a ramp between its side steps) is then driven near its middle
        instead of along the side the planner's route keeps to (kerb seed 42: a ramp with 0.80 m of mapped
        room, too little for 2 x 0.43 m, was driven 0.1 m off its true middle, the rover's centre
        0.33-0.36 m from a side step, 4 ground-truth collision steps).  It costs one more decomposition
        and plan in the cycles where the full comfort is refused."""
        ep = self.params.explore
        old_target = plan.target
        original = plan
        dec = None
        for c in (ep.comfort_m, 0.5 * ep.comfort_m):
            plan, dec = roomier_route(plan, prod.occupancy, self.pose,
                                      robot_radius_m=self.params.planning.robot_radius_m,
                                      margin_m=ep.safety_margin_m, comfort_m=c, max_detour=ep.comfort_max_detour,
                                      planning=self.plan_params.planning)
            if dec is not None:
                break
        if dec is not None and old_target is not None and plan.target is not None \
                and self._is_close_target(old_target) \
                and math.hypot(plan.target[0] - old_target[0], plan.target[1] - old_target[1]) > 1e-6:
            return original      # a close look's place stays where its look counts (no roomier route)
        if dec is not None:
            prod.route_decomposition = dec
            ft = self._frontier_target
            if ft is not None and old_target is not None and plan.target is not None \
                    and math.hypot(ft[0] - old_target[0], ft[1] - old_target[1]) < 1e-6:
                self._frontier_target = tuple(plan.target)  # an auxiliary point moved out of the band
        return plan

    # ----------------------------------------------------------- frontier choice
    def _optimistic(self, occ, poor_obstacles: bool = True) -> dict:
        """Optimistic map: unknown space counted as free, known obstacles inflated by the true radius.

        Returns a dict with the world-covering grid ``geo`` (the occupancy grid's
        cells, extended to the world's extent: the operating area, outside it
        is blocked), ``off`` (row, col of occupancy cell [0, 0] in ``geo``),
        ``obstacles`` (:func:`_mapped_obstacles` on the occupancy grid), ``d_goal`` (geodesic
        distance of every cell centre to the goal through
        optimistic free space, metres; inf where cut off), ``d_rover`` (geodesic
        distance from the rover through the planner's reachable free space, on
        the occupancy grid), and the frontier: ``f_xy`` (unknown cells next to
        the reachable space, (N, 2)) with ``f_cost`` (rover -> frontier cell
        through known space, then -> goal through optimistic space, metres).
        """
        g = occ.geometry
        res = g.resolution_m
        r = self.params.planning.robot_radius_m
        x0, x1, y0, y1 = self.world.geometry.extent
        ox0, ox1, oy0, oy1 = g.extent
        geo = GridGeometry.covering((min(x0, ox0) + 0.5 * res, min(y0, oy0) + 0.5 * res),
                                    (max(x1, ox1) - 0.5 * res, max(y1, oy1) - 0.5 * res), res, g.origin_xy)
        oi = int(round((g.origin_xy[1] - geo.origin_xy[1]) / res))
        oj = int(round((g.origin_xy[0] - geo.origin_xy[0]) / res))
        H, W = g.shape
        sl = (slice(oi, oi + H), slice(oj, oj + W))
        unk = np.asarray(occ.unknown, dtype=bool) if getattr(occ, "unknown", None) is not None \
            else np.zeros(g.shape, bool)
        known_obst = np.zeros(geo.shape, bool)
        # poorly measured obstacle cells (yellow) are unknown to the planner but most likely
        # obstacles: the optimistic map keeps them (a wall seen only from afar is yellow)
        kobst = _mapped_obstacles(occ, poor_obstacles)
        known_obst[sl] = kobst
        unknown = np.ones(geo.shape, bool)
        unknown[sl] = unk
        cx, cy = geo.cell_centers()
        inside = self.world.geometry.contains_xy(np.stack([cx, cy], axis=-1).reshape(-1, 2)).reshape(geo.shape)
        blocked = known_obst | ~inside
        opt_free = ndimage.distance_transform_edt(~blocked) * res > r if blocked.any() \
            else np.ones(geo.shape, bool)
        gi = _snap(opt_free, geo, self.goal, max_m=r)
        d_goal = _geodesic(opt_free, [gi] if gi is not None else [], res)
        reach = getattr(occ, "reachable", None)
        reach = ~np.asarray(occ.occupied, dtype=bool) if reach is None else np.asarray(reach, dtype=bool)
        ri = _snap(reach, g, self.pose[:2], max_m=2 * r)
        d_rover = _geodesic(reach, [ri] if ri is not None else [], res)
        out = {"geo": geo, "off": (oi, oj), "d_goal": d_goal, "d_rover": d_rover, "opt_free": opt_free,
               "obstacles": kobst, "f_xy": np.zeros((0, 2)), "f_cost": np.zeros(0)}
        # frontier: unknown optimistic-free cells; candidates are the reachable cells about the sight
        # distance from them (closer ones are in the camera's blind zone), ranked by the cost to go
        R = np.zeros(geo.shape, bool)
        R[sl] = reach & np.isfinite(d_rover)
        U = unknown & opt_free & np.isfinite(d_goal)
        if not R.any() or not U.any():
            return out
        du = ndimage.distance_transform_edt(~U) * res
        sight = self.params.planning.sight_distance_m
        near = R & (du <= sight + 2 * res)
        band = near & (du >= sight)
        cand = band if band.any() else near
        if not cand.any():
            return out
        ci, cj = np.nonzero(cand)
        out["f_xy"] = geo.index_to_world(ci, cj)
        out["f_cost"] = d_rover[ci - oi, cj - oj] + d_goal[ci, cj]
        out["U"] = U
        return out

    def _goal_room(self, occ, obstacles: np.ndarray) -> float:
        """The most clearance from mapped obstacles that a map cell within the arrival tolerance of the goal
        has (the tolerance less the 0.05 m within which the tracker stops: where :meth:`_within_tolerance`
        can end a path), unknown cells counted free: at most the plan's margin
        (``planning.robot_radius_m + explore.safety_margin_m``) means no plan can arrive, whatever the
        unknown space holds.  ``obstacles``: a mask of the occupancy grid (:func:`_mapped_obstacles`)."""
        return _room_near(occ.geometry, obstacles, self.goal, arrival_reach_m(self.params.explore),
                          self.plan_params.planning.robot_radius_m + 0.05)

    def _goal_hemmed(self, occ, fields) -> str | None:
        """Why no route, even through unknown space, can end at the goal although the planner still explores,
        or None.

        Mapped obstacles, poorly measured ones included, leave no cell within the arrival tolerance of
        the goal the plan's margin (:meth:`_goal_room`), and they have stayed so since before a look of
        the rover's that had most of them in view: within ``planning.sight_distance_m`` plus the radius
        of the goal, their ground inside the camera's image (:func:`_in_view`: beyond its blind zone,
        inside its field of view), with no well-measured obstacle on the line to the goal.  A closer
        view did not clear them, and a frontier elsewhere cannot move them.  (QA: a random goal 0.2 m
        from a wall taller than the camera, whose cells stay poorly measured, hidden_goal seed 11: the
        rover looked from 0.46 m, then toured frontiers for 125 cycles, 34 m.)
        """
        if getattr(occ, "unknown", None) is None:
            return None
        plan_r = self.plan_params.planning.robot_radius_m
        obst = fields["obstacles"]          # (the optimistic map's, with the poorly measured ones)
        if self._goal_room(occ, obst) > plan_r:
            self._hemmed_since = None
            return None
        if self._hemmed_since is None:
            self._hemmed_since = self.cycle
        cxy = self._hemming_cells(occ, obst)
        if len(cxy) == 0:
            return None
        known = _mapped_obstacles(occ, poor=False)
        reach = self._close_reach_m()
        goal = np.asarray(self.goal, dtype=np.float64)
        tol = arrival_reach_m(self.params.explore)
        best = None
        for x, y, yaw, cyc in self._look_log:
            d = math.hypot(goal[0] - x, goal[1] - y)
            if cyc < self._hemmed_since or cyc >= self.cycle or d > reach:
                continue
            if not self._look_counts(occ.geometry, known, cxy, (x, y, yaw)):
                continue
            best = d if best is None else min(best, d)
        if best is None:
            return None
        gx, gy = self.goal
        return (f"No path: mapped obstacles (poorly measured ones included) leave no point within {tol:.2f} m of "
                f"the goal ({gx:.2f}, {gy:.2f}) the {plan_r:.2f} m of room a plan keeps from them, and a look toward "
                f"it from {best:.2f} m away, with them in view, did not clear them: no route, even through unknown "
                f"space, ends there.")

    def _close_reach_m(self) -> float:
        """How near to the goal a look must come to count for :meth:`_goal_hemmed`: the sight distance
        plus the radius."""
        return self.params.planning.sight_distance_m + self.params.planning.robot_radius_m

    def _hemming_cells(self, occ, obst: np.ndarray) -> np.ndarray:
        """(N, 2) centres of the ``obst`` cells of the occupancy grid within the plan's margin plus the
        arrival reach of the goal: what leaves it no room."""
        lim = self.plan_params.planning.robot_radius_m + arrival_reach_m(self.params.explore)
        return _cells_within(occ.geometry, obst, self.goal, lim)[2]

    def _look_counts(self, g: GridGeometry, known: np.ndarray, cxy: np.ndarray, pose) -> bool:
        """Whether a look from ``pose`` (x, y, heading) has most of the hemming cells ``cxy`` in its image
        (beyond the blind zone, inside the field of view) and no well-measured obstacle (``known``) on the
        line to the goal: what :meth:`_goal_hemmed` asks of a look (the distance apart)."""
        if _in_view(self.camera, self.T_body_camera, pose, cxy).mean() < 0.5:
            return False
        return _line_clear(g, known, pose[:2], self.goal, self.params.planning.robot_radius_m)

    def _goal_sealed(self, occ) -> str | None:
        """Why no frontier can open a way to the goal although the optimistic map still connects them,
        or None.

        The *pocket*: the map cells within the arrival reach of the goal and the free components (at
        the plan's margins, before hole filling) that hold them.  No reachable cell is among them.
        The pocket can join the rover's free space only when a blocked cell around it turns free,
        which needs a raw-occupied cell within the plan's widest margin (``planning.robot_radius_m``
        plus the larger of ``explore.safety_margin_m`` and ``explore.unknown_margin_m``, plus a map
        cell) of the pocket to be measured free.  The operating area's edge does not move; a
        well-measured obstacle or step is not expected to (a closer view can still re-measure it,
        and the no-path steps that follow this verdict give it those views, each replanned); the
        unknown and poorly measured ones are what a frontier could change.  The pocket is *sealed*
        when looks of the rover's toward the goal, from within ``planning.sight_distance_m`` plus
        the radius of it and made since the first cycle of the current run of cycles with it cut
        off (in practice often the leg's first), together had at least half of those cells in the
        camera's image, no farther than twice that distance from where it looked, with no mapped
        obstacle (poorly measured ones included: a wall taller than the camera stays so) on the
        line to them, so a closer view did not measure them; with no such cells, the goal itself
        in view so; and the pocket lies wholly inside the map (one reaching its edge borders
        ground not mapped yet).  A frontier elsewhere then cannot open it: it only adds ground
        that does not touch the pocket.
        (QA: a random goal 0.26 m from a rock beside a patch of ground hidden from every place the
        rover could look from, field seed 31: the optimistic map kept the goal 0.7-5 m away, and the
        rover toured frontiers for 37 m until the cycle budget ran out.)
        """
        g = occ.geometry
        fg, free = getattr(self, "_margin_free", None) or (None, None)
        reach = getattr(occ, "reachable", None)
        unk = getattr(occ, "unknown", None)
        if fg != g or reach is None or unk is None:
            return None       # (no free mask of this grid: _with_margin had no clearances)
        res = g.resolution_m
        ep = self.params.explore
        tol = arrival_reach_m(ep)
        r = self.params.planning.robot_radius_m
        R = r + max(ep.safety_margin_m, ep.unknown_margin_m) + res
        n = int(math.ceil(R / res)) + 1
        gi, gj = (int(v) for v in g.world_to_index(np.asarray(self.goal, dtype=np.float64)))
        t = int(math.ceil(tol / res)) + 1
        H, W = g.shape
        if not (t + n <= gi < H - t - n and t + n <= gj < W - t - n):
            return self._unseal()          # (the pocket's surroundings reach beyond the map)
        box = (slice(gi - t, gi + t + 1), slice(gj - t, gj + t + 1))
        bi, bj = np.mgrid[box]
        bxy = g.index_to_world(bi, bj)
        T = np.zeros(g.shape, bool)
        T[box] = np.hypot(bxy[..., 0] - self.goal[0], bxy[..., 1] - self.goal[1]) <= tol
        if not T.any():
            T[gi, gj] = True
        if (np.asarray(reach, dtype=bool) & T).any():
            return self._unseal()
        if self._sealed_since is None:
            self._sealed_since = self.cycle
        reach_m = self.params.planning.sight_distance_m + r
        looks = [(x, y, yaw) for x, y, yaw, cyc in self._look_log
                 if self._sealed_since <= cyc < self.cycle
                 and math.hypot(self.goal[0] - x, self.goal[1] - y) <= reach_m]
        if not looks:
            return None
        lab, _ = ndimage.label(free, structure=FOUR_CONNECTED)
        ids = np.unique(lab[T & free])
        Q = T | np.isin(lab, ids[ids > 0])
        qi, qj = np.nonzero(Q)
        i0, i1, j0, j1 = qi.min() - n, qi.max() + n + 1, qj.min() - n, qj.max() + n + 1
        if i0 < 0 or j0 < 0 or i1 > H or j1 > W:
            return self._unseal()          # (a pocket reaching the map's edge borders unmapped ground)
        win = (slice(i0, i1), slice(j0, j1))
        near = ndimage.distance_transform_edt(~Q[win]) * res <= R
        ci, cj = np.nonzero(near & np.asarray(occ.raw, dtype=bool)[win] & np.asarray(unk, dtype=bool)[win])
        # what a look saw: in its image, within twice reach_m, and no mapped obstacle (poorly measured ones
        # included: a wall taller than the camera stays so) on the line; with nothing unmeasured about the
        # pocket, the goal itself
        cxy = g.index_to_world(ci + i0, cj + j0).reshape(-1, 2) if len(ci) else \
            np.asarray(self.goal, dtype=np.float64).reshape(1, 2)
        stop = 1.5 * res if len(ci) else r
        known = _mapped_obstacles(occ, poor=True)
        seen = np.zeros(len(cxy), bool)
        for x, y, yaw in looks:
            k = np.flatnonzero(~seen & _in_view(self.camera, self.T_body_camera, (x, y, yaw), cxy)
                               & (np.hypot(cxy[:, 0] - x, cxy[:, 1] - y) <= 2 * reach_m))
            seen[k] = _lines_clear(g, known, (x, y), cxy[k], stop)
        if seen.mean() < 0.5:
            return None
        gx, gy = self.goal
        n_l = len(looks)
        looked = f"{n_l} look{'s' if n_l > 1 else ''} toward the goal from within {reach_m:.2f} m of it"
        what = (f"{len(ci)} unknown or poorly measured map cells beside it, {seen.mean():.0%} of them in view "
                f"of {looked}, stayed unmeasured" if len(ci) else
                f"only well-measured obstacles, steps or the operating area's edge bound it, and {looked}, "
                f"with the goal in view, did not clear them")
        return (f"No path: the free ground within {tol:.2f} m of the goal ({gx:.2f}, {gy:.2f}) is cut off from the "
                f"rover's at the plan's {r + ep.safety_margin_m:.2f} m of room, and only what lies beside it "
                f"could join them: {what}. A frontier elsewhere cannot help.")

    def _unseal(self) -> None:
        self._sealed_since = None
        return None

    @property
    def _looked_from(self) -> list[tuple]:
        """Where the rover looked toward the goal (or a frontier's look point) from, (x, y) each."""
        return [(x, y) for x, y, _, _ in self._look_log]

    def _record_look(self) -> None:
        """The rover looks toward the goal (or its frontier's look point) from here, this cycle."""
        self._look_log.append((float(self.pose[0]), float(self.pose[1]), float(self.pose[2]), self.cycle))

    def _look_point(self, fields, xy):
        """The unknown optimistic-free cell within sight distance (+0.3 m) of ``xy`` nearest the goal."""
        geo = fields["geo"]
        U = fields.get("U")
        if U is None:
            return None
        res = geo.resolution_m
        n = int(math.ceil((self.params.planning.sight_distance_m + 0.3) / res))
        i, j = geo.world_to_index(np.asarray(xy, dtype=np.float64))
        i, j = int(i), int(j)
        i0, i1, j0, j1 = max(0, i - n), min(geo.shape[0], i + n + 1), max(0, j - n), min(geo.shape[1], j + n + 1)
        sub = U[i0:i1, j0:j1]
        if not sub.any():
            return None
        ii, jj = np.nonzero(sub)
        dg = fields["d_goal"][ii + i0, jj + j0]
        k = int(np.argmin(dg))
        p = geo.index_to_world(np.array([ii[k] + i0]), np.array([jj[k] + j0]))[0]
        return (float(p[0]), float(p[1]))

    def _opt_cost(self, fields, xy) -> float:
        """rover -> xy (known space) -> goal (optimistic space), metres; inf when either part is cut off."""
        geo, (oi, oj) = fields["geo"], fields["off"]
        i, j = geo.world_to_index(np.asarray(xy, dtype=np.float64))
        i, j = int(i), int(j)
        if not (0 <= i < geo.shape[0] and 0 <= j < geo.shape[1]):
            return math.inf
        dr = fields["d_rover"]
        if not (0 <= i - oi < dr.shape[0] and 0 <= j - oj < dr.shape[1]):
            return math.inf
        return float(dr[i - oi, j - oj] + fields["d_goal"][i, j])

    def _best_frontier(self, fields):
        """(xy, cost) of the cheapest frontier cell away from exhausted places, or None."""
        xy, cost = fields["f_xy"], fields["f_cost"]
        if len(xy) == 0:
            return None
        ok = np.isfinite(cost)
        rad = self.params.explore.exhausted_radius_m
        for ex, ey in self._exhausted:
            ok &= np.hypot(xy[:, 0] - ex, xy[:, 1] - ey) > rad
        if not ok.any():
            return None
        k = int(np.flatnonzero(ok)[np.argmin(cost[ok])])
        return (float(xy[k, 0]), float(xy[k, 1])), float(cost[k])

    def _steer(self, plan, prod: _Products):
        """Which frontier to explore: the planner's auxiliary point unless the optimistic map says otherwise.

        The planner (the method) puts its auxiliary point toward the goal by
        straight-line distance.  Behind a mapped obstacle (a wall, a kerb) that
        point can be a dead end.  The loop therefore also keeps an *optimistic*
        map (unknown space free, mapped obstacles inflated by the true radius)
        and the geodesic distance to the goal on it (:meth:`_optimistic`):

        * ``reached``: kept.
        * ``no_path`` because the goal lies on a known (well-measured) obstacle or within the
          plan's margin of one (``plan.goal_blocked == "obstacle"``), and such obstacles leave no
          point within the arrival tolerance that margin (:meth:`_goal_room`): kept; no route
          through unknown space ends there (see :meth:`_on_no_path` for what follows).
        * the goal hemmed in on the optimistic map after a close look (:meth:`_goal_hemmed`),
          or its free pocket cut off by what a close look did not measure (:meth:`_goal_sealed`):
          ``no_path`` with that reason, for the same steps.
        * the rover is cut off from the goal even through unknown space (the
          goal is enclosed by well-measured mapped obstacles): ``no_path`` with
          that reason when the planner has no path either, or after
          ``explore.enclosed_cycles`` such cycles in a row.
        * ``auxiliary``: kept unless its target is near an exhausted place, or
          a frontier cell costs at least ``explore.frontier_switch_m`` less
          (rover -> frontier through known space -> goal through optimistic
          space) than the auxiliary point; then the path goes to the planner's
          auxiliary point toward that frontier cell.
        * ``no_path`` while the optimistic map still connects rover and goal
          (e.g. the goal is on known ground not connected to the rover, like
          the top of a kerb): toward the cheapest frontier cell.
        * no frontier left (all exhausted): ``no_path``.
        """
        self._steer_info = {}
        if plan.status == "reached":
            self._hemmed_since = None     # (the goal has room: a later hemming starts afresh)
            self._sealed_since = None
            return plan
        occ = prod.occupancy
        if getattr(occ, "raw", None) is None:
            return plan
        if plan.status == "no_path" and getattr(plan, "goal_blocked", None) == "obstacle" \
                and self._goal_room(occ, _mapped_obstacles(occ, poor=False)) \
                <= self.plan_params.planning.robot_radius_m:
            # well-measured obstacles leave no cell within the arrival tolerance of the goal the plan's
            # margin, even with every unknown cell free: no route ends there, so no frontier helps (QA: a
            # goal 0.3 m beside a rock that the map placed 0.15 m too near, hidden_goal seed 11: 37 m of
            # frontiers in 150 cycles); _on_no_path approaches the reachable point nearest to it and
            # looks, and a closer view is what can measure that obstacle again
            self._steer_info = {"goal_blocked": "obstacle"}
            self._enclosed_run = 0
            return plan
        ep = self.params.explore
        snap_m = 2 * self.params.planning.robot_radius_m
        ri = None
        for poor in (True, False):
            # poorly measured obstacle cells help rank frontiers (a wall seen from afar) but are
            # never what declares the goal enclosed: without them only well-measured obstacles count
            f = self._optimistic(occ, poor_obstacles=poor)
            if poor:
                blocked_by = self._goal_hemmed(occ, f)
            ri = _snap(f["opt_free"], f["geo"], self.pose[:2], max_m=snap_m)
            if ri is not None and np.isfinite(f["d_goal"][ri]):
                break
        self._fields = f
        kind = "hemmed"
        if blocked_by is None:
            blocked_by, kind = self._goal_sealed(occ), "sealed"
        if blocked_by is not None:
            self._steer_info = {"goal_blocked": kind}
            self._enclosed_run = 0
            return _as_no_path(plan, f"{blocked_by} (planner: {plan.reason})" if plan.reason else blocked_by,
                               goal_blocked="obstacle")
        close = self._toward_close_look(plan, prod)
        if close is not None:
            self._enclosed_run = 0
            return close
        if ri is None or not np.isfinite(f["d_goal"][ri]):
            self._enclosed_run += 1
            if plan.status != "no_path" and self._enclosed_run < ep.enclosed_cycles:
                return plan  # the planner still sees a way on: believe it for a few cycles
            why = ("No path: mapped obstacles enclose the goal - even counting every unknown cell as free, "
                   "no route for the rover's footprint leads from its position to the goal"
                   + (f" ({self._enclosed_run} cycles running)." if plan.status != "no_path" else "."))
            if plan.reason:
                why = f"{why} (planner: {plan.reason})"
            return _as_no_path(plan, why)
        self._enclosed_run = 0
        best = self._best_frontier(f)
        prev = self._frontier_target
        if best is not None and prev is not None and self._plan is not None and self._plan.target is not None \
                and math.hypot(self._plan.target[0] - prev[0], self._plan.target[1] - prev[1]) < 1e-6 \
                and not self._near(prev, self._exhausted, ep.exhausted_radius_m):
            # hysteresis: the frontier target being driven to stays while it is nearly as good
            c_prev = self._opt_cost(f, prev)
            if c_prev <= best[1] + ep.frontier_switch_m:
                best = (prev, c_prev)
        self._steer_info = {"d_goal_rover": round(float(f["d_goal"][ri]), 3),
                            "frontier": None if best is None else [round(best[0][0], 3), round(best[0][1], 3)],
                            "frontier_cost": None if best is None else round(best[1], 3)}
        if plan.status == "auxiliary" and plan.target is not None:
            exhausted = self._near(plan.target, self._exhausted, ep.exhausted_radius_m)
            if not exhausted:
                if best is None:
                    return plan
                c_aux = self._opt_cost(f, plan.target)
                self._steer_info["aux_cost"] = round(c_aux, 3)
                if not (c_aux > best[1] + ep.frontier_switch_m):
                    return plan
        if best is None:
            if plan.status == "no_path":
                return plan
            return _as_no_path(plan, "No path: every part of the unknown frontier reachable from the explored free "
                                     "space has been looked at from nearby, and the goal is still not reachable (it "
                                     "is enclosed or out of sight).")
        return self._toward_frontier(plan, prod, best)

    def _toward_close_look(self, plan, prod):
        """A path to a place near a hemmed goal from which a look toward it counts for
        :meth:`_goal_hemmed`, when no look has yet come that close (labelled auxiliary; the rover looks
        toward the goal at its end), or None.

        The goal is hemmed on the optimistic map (no room within its arrival tolerance, poorly measured
        obstacles included) but no look since then came from within ``planning.sight_distance_m`` plus
        the radius.  Frontiers elsewhere cannot move those obstacles, and the planner's auxiliary point
        can be farther away (QA: kerb seed 12, a random goal beside a box that no path reaches: the rover
        looked from 0.87 m, then toured frontiers to the 150-cycle budget, 39.6 m, while the map's nearest
        reachable point was 0.38 m from the goal).  Offered when the map's reachable point nearest to the
        goal lies within that distance less 0.1 m (the rover stops within 0.05 m of a path's end).  The
        place: a reachable cell within that distance less 0.1 m from which most of the hemming cells lie
        in the camera's image (beyond its blind zone) with no measured obstacle on the line to the goal,
        the nearest to the goal among those with the stand-off's room (:meth:`_stand_off`), else the
        nearest (of the 400 nearest candidates); where none is, the stand-off point itself, or the nearest
        reachable point (a closer view can still measure the obstacles well: kerb seed 12's box was).
        Each such point (within 0.3 m) is offered for the cycles its first path needs and two more, its
        place chosen again when the planner no longer reaches it or its look no longer counts; at the
        place the rover looks toward the goal (:meth:`_look_from_close_place`); if that look does not
        settle the goal, the loop steers as before.  (It comes before the enclosure
        test of :meth:`_steer`: a goal both hemmed and enclosed gets its look first.)
        """
        if self._hemmed_since is None or plan.status not in ("auxiliary", "no_path"):
            return None
        occ = prod.occupancy
        reach = self._close_reach_m()
        lim = reach - 0.1
        near = self._nearest_reachable(occ)
        if near is None or math.hypot(near[0] - self.goal[0], near[1] - self.goal[1]) > lim:
            return None
        for x, y, _, cyc in self._look_log:
            if cyc >= self._hemmed_since and math.hypot(self.goal[0] - x, self.goal[1] - y) <= reach:
                self._close_look_at = None
                return None     # looked from close enough since it was hemmed: _goal_hemmed decides
        cl = self._close_look_at
        if cl is not None and (math.hypot(near[0] - cl[0][0], near[1] - cl[0][1]) > 0.3 or self.cycle > cl[2]):
            self._close_look_at = cl = None    # (the nearest reachable point moved, or its cycles are used up)
        if cl is None and self._near(near, self._close_looks, 0.3):
            return None         # offered before, and looked from or given up: steer as before
        p2 = None
        if cl is not None:
            (px, py), cxy = cl[3], self._hemming_cells(occ, _mapped_obstacles(occ, poor=True))
            yaw = math.atan2(self.goal[1] - py, self.goal[0] - px)
            if not cl[4] or self._look_counts(occ.geometry, _mapped_obstacles(occ, poor=False), cxy, (px, py, yaw)):
                p2 = self._plan_close_look(plan, occ, prod, [cl[3]])
        if p2 is None:      # (the first offer, or the place no longer reached or its look no longer counting)
            places, counts = self._close_look_places(occ, near, lim)
            p2 = self._plan_close_look(plan, occ, prod, places)
            if p2 is None:
                self._close_look_at = None
                self._close_looks.append(near)    # (no place is reached: not offered again for this point)
                return None
            counts = counts and math.hypot(p2.target[0] - places[0][0], p2.target[1] - places[0][1]) < 1e-6
            if cl is None:
                self._close_looks.append(near)
                n = int(math.ceil(float(p2.length_m) / self.params.explore.capture_every_m)) + 2
                cl = (near, self.cycle, self.cycle + n)
            self._close_look_at = (*cl[:3], tuple(p2.target), counts)
        self._frontier_target = None
        tx, ty = p2.target
        d = math.hypot(tx - self.goal[0], ty - self.goal[1])
        was = f"the planner's {plan.status.replace('_', ' ')}: {plan.reason}"
        return dataclasses.replace(
            p2, goal=tuple(self.goal), status="auxiliary",
            reason=(f"Mapped obstacles (poorly measured ones included) leave the goal no room: toward "
                    f"({tx:.2f}, {ty:.2f}), {d:.2f} m from it, to look at it from close by (instead of {was}) "
                    f"{p2.reason}").rstrip())

    def _plan_close_look(self, plan, occ, prod, targets):
        """The path to the first of ``targets`` the planner reaches (a zero-length one where the rover
        stands), or None."""
        p2 = None
        for target in targets:
            if math.hypot(target[0] - self.pose[0], target[1] - self.pose[1]) <= 0.05:
                p2 = dataclasses.replace(   # (standing there: a zero-length path, nothing of the plan's)
                    plan, status="auxiliary", target=tuple(target), path=np.array([self.pose], dtype=np.float64),
                    length_m=0.0, via_points=np.zeros((0, 2)), polyline=np.zeros((0, 2)), curvature=np.zeros(0),
                    cell_sequence=[], corridor=[], auxiliary_point=tuple(target), goal_blocked=None, reason="")
                break
            from pipeline.planning import plan_path
            p2 = plan_path(occ, prod.decomposition, self.pose, target, self.plan_params.planning,
                           beyond_unknown=False)
            if p2.status == "reached" and len(p2.path) and p2.target is not None:
                break
            p2 = None
        return p2

    def _is_close_target(self, target) -> bool:
        """Whether ``target`` is the place of the close look being driven to (:meth:`_toward_close_look`)."""
        cl = self._close_look_at
        return cl is not None and target is not None and math.hypot(target[0] - cl[3][0],
                                                                     target[1] - cl[3][1]) < 1e-6

    def _close_look_places(self, occ, near, lim: float) -> tuple[list[tuple], bool]:
        """Where :meth:`_toward_close_look` may send the rover, best first (see there), and whether a look
        from the first counts for :meth:`_goal_hemmed` (else the list is the fallbacks alone)."""
        g = occ.geometry
        reach = getattr(occ, "reachable", None)
        reach = ~np.asarray(occ.occupied, dtype=bool) if reach is None else np.asarray(reach, dtype=bool)
        ii, jj, xy, d = _cells_within(g, reach, self.goal, lim)
        stand = self._stand_off(occ, near)
        fallback = [tuple(stand)] if math.hypot(stand[0] - self.goal[0], stand[1] - self.goal[1]) <= lim else []
        fallback.append(tuple(near))
        cxy = self._hemming_cells(occ, _mapped_obstacles(occ, poor=True))
        if len(xy) == 0 or len(cxy) == 0:
            return list(dict.fromkeys(fallback)), False
        clr = getattr(occ, "clearance_m", None)
        roomy = np.zeros(len(xy), bool) if clr is None else \
            np.asarray(clr)[ii, jj] > _stand_off_room_m(self.params)
        known = _mapped_obstacles(occ, poor=False)
        order = np.lexsort((d, ~roomy))          # roomy cells first, each group nearest the goal first
        for k in order[:400]:
            x, y = float(xy[k, 0]), float(xy[k, 1])
            yaw = math.atan2(self.goal[1] - y, self.goal[0] - x)
            if self._look_counts(g, known, cxy, (x, y, yaw)):
                return list(dict.fromkeys([(x, y), *fallback])), True
        return list(dict.fromkeys(fallback)), False

    def _toward_frontier(self, plan, prod, best):
        """A path to the frontier cell ``best`` (a reachable known cell), labelled auxiliary."""
        from pipeline.planning import plan_path
        (fx, fy), cost = best
        was = {"auxiliary": "the planner's auxiliary point", "no_path": "the planner's no_path"}.get(plan.status,
                                                                                                     plan.status)
        self._frontier_target = (fx, fy)
        self._frontier_look = self._look_point(self._fields, (fx, fy))
        if math.hypot(fx - self.pose[0], fy - self.pose[1]) <= 0.1:
            # the rover stands on it already: a zero-length path (no planner query for a
            # start that equals its target)
            return dataclasses.replace(
                plan, status="auxiliary", goal=tuple(self.goal), target=(fx, fy),
                path=np.array([self.pose], dtype=np.float64), length_m=0.0,
                reason=f"At the frontier point ({fx:.2f}, {fy:.2f}), {cost:.2f} m from the goal on the optimistic "
                       f"map (instead of {was}: {plan.reason})")
        p2 = plan_path(prod.occupancy, prod.decomposition, self.pose, (fx, fy), self.plan_params.planning,
                       beyond_unknown=False)
        if p2.status == "no_path" or len(p2.path) == 0 or p2.target is None:
            return plan
        return dataclasses.replace(
            p2, goal=tuple(self.goal), status="auxiliary",
            reason=f"Toward the frontier at ({fx:.2f}, {fy:.2f}), {cost:.2f} m from the rover to the goal on the "
                   f"optimistic map (instead of {was}: {plan.reason}) - {p2.reason}")

    # ----------------------------------------------------------- motion
    def _move(self, v: float, w: float) -> None:
        ep = self.params.explore
        new = unicycle_step(self.pose, v, w, ep.control_dt_s, max_v=ep.max_linear_speed_mps,
                            max_w=ep.max_angular_speed_radps)
        d = math.hypot(new[0] - self.pose[0], new[1] - self.pose[1])
        self.pose = new
        self.t += ep.control_dt_s
        self.distance_m += d
        self._since_capture += d
        self.traj.append((self.t, *new))
        if math.hypot(new[0] - self._visited[-1][0], new[1] - self._visited[-1][1]) >= 0.1:
            self._visited.append(new[:2])
        if bool(self.safety.collides(np.array([new[:2]]))[0]):
            self.collisions += 1
            self.collision_steps.append((self.t, *new))

    def _guard_blocks(self, v: float, w: float) -> bool:
        """True when the next step's footprint would overlap a mapped raw obstacle."""
        prod = self._products
        if prod is None or prod.raw_clearance is None or v == 0:
            return False
        ep = self.params.explore
        nxt = unicycle_step(self.pose, v, w, ep.control_dt_s, max_v=ep.max_linear_speed_mps,
                            max_w=ep.max_angular_speed_radps)
        r = self.params.planning.robot_radius_m
        c_now = float(prod.raw_clearance.clearance(np.array([self.pose[:2]]))[0])
        c_next = float(prod.raw_clearance.clearance(np.array([nxt[:2]]))[0])
        # block only a step that enters (or goes deeper into) a mapped obstacle's reach
        return c_next < r * ep.guard_fraction + 0.5 * prod.occupancy.geometry.resolution_m and c_next < c_now

    def _back_off(self) -> None:
        """Reverse straight up to ``explore.back_off_m``, stopping before a step the guard blocks."""
        ep = self.params.explore
        v = -0.5 * ep.max_linear_speed_mps
        for _ in range(int(math.ceil(ep.back_off_m / (abs(v) * ep.control_dt_s)))):
            if self._guard_blocks(v, 0.0):
                return
            self._move(v, 0.0)

    def _turn_to(self, yaw_target: float) -> None:
        ep = self.params.explore
        for _ in range(int(4 * math.pi / (ep.max_angular_speed_radps * ep.control_dt_s)) + 5):
            w, done = turn_command(self.pose[2], yaw_target, max_w=ep.max_angular_speed_radps,
                                   dt=ep.control_dt_s)
            if done:
                return
            self._move(0.0, w)

    def _look(self, yaw_target: float) -> None:
        """Turn in place to look along ``yaw_target``; the next cycle captures a look scan there.  When the
        last scan was taken from here (0.05 m) along a heading within ``explore.look_scan_deg`` of this one
        (a retry looking the same way again), the scan's side views go one ``look_scan_deg`` wider per
        retry, up to :data:`_MAX_SCAN_WIDEN` times and within :data:`_MAX_SCAN_HALF_DEG` of the look; later
        retries capture once.  The same side views again would add frames, not views (a frame from a
        viewpoint a cell has been seen from makes it no surer, :mod:`pipeline.elevation`), while new
        headings do; the centre view is captured again each time (a repeated viewpoint: it adds no
        view).  Only the last scan is compared: a look elsewhere in between starts afresh."""
        self._turn_to(yaw_target)
        last = self._last_scan
        deg = self.params.explore.look_scan_deg
        same = (last is not None and math.hypot(self.pose[0] - last[0], self.pose[1] - last[1]) <= 0.05
                and abs(wrap_angle(self.pose[2] - last[2])) <= math.radians(deg))
        if not same:
            self._scan_widen = 0
            self._scan_next = True
            return
        # side views within _MAX_SCAN_HALF_DEG of the centre, so that each wider pair is new (at 90 deg
        # they wrapped round onto each other: review); past that, one capture, as a plain retry
        most = min(_MAX_SCAN_WIDEN, int(_MAX_SCAN_HALF_DEG // deg) - 1) if deg > 0 else 0
        self._scan_next = self._scan_widen < most
        if self._scan_next:
            self._scan_widen += 1

    def _scan(self, deg: float) -> None:
        """Capture at the current heading and at ``deg`` to one side, then turn ``deg`` to the other side,
        where the cycle's own capture follows: the view is seen in three frames whose directions differ
        (independent views: agreeing cells become well measured).  The first two captures are fused
        only; the cycle's own capture is analysed."""
        yaw0 = self.pose[2]
        if not self._scan_widen:        # (a wider retry keeps the first scan's centre as the reference)
            self._last_scan = (self.pose[0], self.pose[1], yaw0)
        for dy in (deg, -deg):
            self._capture(analyse=False)
            self._turn_to(yaw0 + math.radians(dy))

    def _drive(self) -> str:
        """Follow the current path until the next capture point or its end; returns what happened."""
        ep = self.params.explore
        tr = self._tracker
        max_steps = int(10 * ep.capture_every_m / (ep.max_linear_speed_mps * ep.control_dt_s)) + 200
        for _ in range(max_steps):
            cmd = tr.command(self.pose)
            if cmd.done:
                return "end"
            if self._guard_blocks(cmd.v, cmd.w):
                if self._last_guard is not None and math.hypot(self.pose[0] - self._last_guard[0],
                                                               self.pose[1] - self._last_guard[1]) < 0.02:
                    # the new plan insists on the blocked step: back off along the heading instead
                    # (never through the guard), so the next plan starts from a freer pose
                    self._last_guard = None
                    self._back_off()
                else:
                    self._last_guard = self.pose[:2]
                return "guard"
            self._move(cmd.v, cmd.w)
            if self._since_capture >= ep.capture_every_m:
                return "capture"
            if self._at_goal():
                return "end"
        return "capture"

    def _at_goal(self) -> bool:
        return math.hypot(self.pose[0] - self.goal[0], self.pose[1] - self.goal[1]) \
            <= self.params.explore.goal_tolerance_m

    def _look_yaw(self) -> float:
        """Heading to look along at an auxiliary point: toward the goal, or for a frontier target
        toward its unknown cell nearest the goal on the optimistic map."""
        if self._look_xy is not None:
            return math.atan2(self._look_xy[1] - self.pose[1], self._look_xy[0] - self.pose[0])
        return self._goal_yaw()

    def _goal_yaw(self) -> float:
        return math.atan2(self.goal[1] - self.pose[1], self.goal[0] - self.pose[0])

    # ----------------------------------------------------------- decisions
    def _path_still_free(self, occ) -> bool:
        if self._tracker is None:
            return False
        rem = self._tracker.remaining()
        # skip the samples under the rover itself (its footprint is known free)
        d = np.linalg.norm(rem - np.asarray(self.pose[:2]), axis=1)
        rem = rem[d > self.params.planning.robot_radius_m * 0.5]
        if len(rem) == 0:
            return True
        g = occ.geometry
        i, j = g.world_to_index(rem)
        inside = g.contains(i, j)
        if not inside.all():
            return False
        return not bool(np.any(occ.occupied[i, j]))

    def _adopt(self, plan) -> None:
        if self._path is not None:
            self.replans += 1
        self._plan = plan
        self._path = np.asarray(plan.path, dtype=np.float64)
        ep = self.params.explore
        self._tracker = PurePursuit(self._path, lookahead_m=ep.lookahead_m, max_v=ep.max_linear_speed_mps,
                                    max_w=ep.max_angular_speed_radps,
                                    turn_in_place_rad=math.radians(ep.turn_in_place_deg),
                                    goal_tolerance_m=min(TRACKER_STOP_M, ep.goal_tolerance_m), dt=ep.control_dt_s)
        ft = self._frontier_target
        self._look_xy = None
        if ft is not None and plan.target is not None and math.hypot(plan.target[0] - ft[0],
                                                                     plan.target[1] - ft[1]) < 0.06:
            self._look_xy = self._frontier_look or tuple(self.goal)
        if plan.status == "auxiliary" and plan.target is not None:
            tgt = tuple(float(v) for v in plan.target)
            if all(math.hypot(tgt[0] - a[0], tgt[1] - a[1]) > 0.3 for a in self.aux_targets[self._leg["aux"]:]):
                self.aux_targets.append(tgt)

    def _near(self, xy, pts, tol) -> bool:
        return any(math.hypot(xy[0] - p[0], xy[1] - p[1]) <= tol for p in pts)

    def _look_around_headings(self) -> list[float]:
        g = self._goal_yaw()
        return [g + math.radians(a) for a in (60, -60, 120, -120, 180, 0)]

    def _record_plan(self, plan, adopted: bool, prod: _Products) -> None:
        doc = plan.to_json() if hasattr(plan, "to_json") else {}
        self.plans.append({"cycle": self.cycle, "t": round(self.t, 3), "adopted": bool(adopted),
                           "frame": len(self.captures) - 1, "pose": [float(v) for v in self.pose],
                           "ms": {k: round(v, 2) for k, v in prod.ms.items()}, "plan": doc,
                           "frontier": dict(self._steer_info)})

    def _finish(self, status: str, reason: str) -> None:
        self.status = status
        self.reason = reason

    def fail(self, reason: str) -> None:
        """End the current leg with status ``"error"`` and ``reason``: a cycle raised, so its
        generator cannot go on.  :meth:`retarget` runs the rover again from where it stands."""
        self._finish("error", reason)

    def _state(self, event: str, plan=None) -> ExploreState:
        prod = self._products
        return ExploreState(self.cycle, self.t, self.pose, self.status, event, plan,
                            None if self._path is None else self._path.copy(),
                            prod.emap if prod else None, prod.chessboard if prod else None,
                            prod.occupancy if prod else None, np.asarray(self.traj, dtype=np.float64),
                            len(self.captures), self.collisions, dict(self._steer_info or {}), self._look_xy,
                            prod.decomposition if prod else None, dict(prod.ms) if prod else {},
                            prod.route_decomposition if prod else None,
                            None if self._path is None else self._plan)

    # ----------------------------------------------------------- loop
    def step(self) -> Iterator[ExploreState]:
        """Run the loop, yielding the state after every cycle (capture + plan + action)."""
        ep = self.params.explore
        while self.status == "running":
            if self.cycle - self._leg["cycle"] >= ep.max_cycles:
                self._finish("budget", f"cycle budget of {ep.max_cycles} cycles used up "
                             f"{math.hypot(self.pose[0] - self.goal[0], self.pose[1] - self.goal[1]):.2f} m "
                             "from the goal")
                yield self._state("budget")
                return
            # three views a few degrees apart, so that what they show is seen in independent agreeing
            # frames (veridicity): at the cold start, and after an in-place look
            scan = ep.start_scan_deg if self.cycle == 0 else \
                (ep.look_scan_deg * (1 + self._scan_widen) if self._scan_next else 0.0)
            if scan > 0 and len(self.captures) + 3 > ep.max_run_frames:
                scan = 0.0                # no room left for a scan's three frames: one capture
            if len(self.captures) >= ep.max_run_frames:
                self._finish("budget", f"the run holds {len(self.captures)} frames, its limit "
                             f"(explore.max_run_frames): start over to go on")
                yield self._state("budget")
                return
            if self.t - self._leg["t"] >= ep.max_time_s:
                self._finish("budget", f"time budget of {ep.max_time_s:.0f} s (simulated) used up")
                yield self._state("budget")
                return
            self.cycle += 1
            c0 = time.perf_counter()      # the cycle's time includes its scan
            self._scan_next = False
            if scan > 0:
                self._scan(scan)
            prod = self._capture()
            if self._at_goal():
                self.cycle_ms.append(_ms(c0))
                self._finish("reached", f"arrived within {ep.goal_tolerance_m:.2f} m of the goal after "
                             f"{self.distance_m - self._leg['distance_m']:.2f} m")
                yield self._state("arrived")
                return
            plan = self._make_plan(prod)
            self.cycle_ms.append(_ms(c0))
            event, adopted = self._decide(plan, prod)
            self._record_plan(plan, adopted, prod)
            state = self._state(event, plan)
            yield state

    def _decide(self, plan, prod) -> tuple[str, bool]:
        """Choose and carry out this cycle's action; returns (event, adopted)."""
        ep = self.params.explore
        why = self._goal_on_obstacle(prod.occupancy, prod.emap)
        if why:
            self._finish("no_path", why)
            return "no_path", False
        # (after the goal-on-obstacle end above) a pending look-around turn runs first (its capture is the next cycle)
        if plan.status == "no_path":
            return self._on_no_path(plan, prod)
        self._no_path_run = 0
        self._look_started = False
        self._no_path_after_look = 0
        self._approach = None
        same_target = (self._plan is not None and self._plan.status == plan.status
                       and self._plan.target is not None and plan.target is not None
                       and math.hypot(plan.target[0] - self._plan.target[0],
                                      plan.target[1] - self._plan.target[1]) <= ep.retarget_m)
        # (a close look's path replaces another whose target lies near: that one looks elsewhere at its end)
        keep = same_target and self._path_still_free(prod.occupancy) and not self._look_queue \
            and self._is_close_target(plan.target) == self._is_close_target(self._plan.target)
        adopted = False
        if not keep:
            if len(plan.path) == 0:
                return self._on_no_path(plan, prod)
            self._adopt(plan)
            adopted = True
        if self._look_queue:
            self._look_queue = []
        # at an auxiliary point already?
        tgt = self._plan.target
        # (a close look's place is driven to its end: 0.2 m short, the look may not come near enough)
        at_target = tgt is not None and math.hypot(self.pose[0] - tgt[0], self.pose[1] - tgt[1]) <= (
            TRACKER_STOP_M + 0.01 if self._is_close_target(tgt) else 0.2)
        if self._plan.status == "auxiliary" and (at_target or self._tracker.length_m < 0.05):
            if self._is_close_target(tgt):
                return self._look_from_close_place(), adopted
            return self._at_auxiliary(adopted, prod.occupancy)
        self._stuck = 0
        what = self._drive()
        if what == "end" and self._plan.status == "auxiliary" and not self._at_goal():
            if self._is_close_target(tgt):
                return self._look_from_close_place(), adopted
            self._look(self._look_yaw())
            self._record_look()
            return "auxiliary point reached; turned toward the goal", adopted
        if what == "guard":
            self._tracker = None  # force adoption of the next plan
            self._path = self._path if self._path is not None else None
            return "stopped: a mapped obstacle ahead", adopted
        return {"end": "path end", "capture": "drove to the next capture"}.get(what, what), adopted

    def _look_from_close_place(self) -> str:
        """At the place of a close look (:meth:`_toward_close_look`): look toward the goal, and log the look
        (whatever looks were made near here before: those did not count, or no close look would be
        offered); the event."""
        self._look(self._goal_yaw())
        self._record_look()
        return "at the close-look place; turned toward the goal"

    def _at_auxiliary(self, adopted: bool, occ=None) -> tuple[str, bool]:
        """The rover stands at the proposed auxiliary point: look toward the goal, then around.

        First visit: turn toward the goal (the next capture looks that way).
        Proposed again: look 70 deg to either side of the goal; then the
        unknown space within ``explore.exhausted_radius_m`` of this point is
        declared explored (it cannot be seen from here: behind obstacles), so
        the planner's frontier moves elsewhere.  If the planner still insists
        on the same point the run ends ``no_path``.  So does a goal whose
        surroundings stay unseen from ``explore.goal_looks`` such places around
        it (:meth:`_goal_unseeable`).
        """
        ep = self.params.explore
        if not self._near(self.pose[:2], self._looked_from, 0.3):
            self._look(self._look_yaw())
            self._record_look()
            return "at the auxiliary point; turned toward the goal", adopted
        if self._look_xy is not None:
            # a frontier target looked at and proposed again: its unknown space is out of sight from here
            self._exhausted.append(self.pose[:2])
            self._stuck = 0
            why = self._goal_unseeable(occ)
            if why:
                self._finish("no_path", why)
                return "no_path", adopted
            return "at the frontier point again; the unseen space around here is out of sight", adopted
        self._stuck += 1
        if self._stuck <= 2:
            self._look(self._goal_yaw() + math.radians(70 if self._stuck == 1 else -70))
            return f"no new auxiliary point; looking aside ({self._stuck}/2)", adopted
        if self._stuck <= 4:
            self._exhausted.append(self.pose[:2])
            why = self._goal_unseeable(occ)
            if why:
                self._finish("no_path", why)
                return "no_path", adopted
            self._look(self._goal_yaw())
            return "no new auxiliary point; the unseen space around here is out of sight", adopted
        d = math.hypot(self.pose[0] - self.goal[0], self.pose[1] - self.goal[1])
        self._finish("no_path", "every auxiliary point toward the goal has been reached and looked from, and "
                     f"no known route to the goal exists (the goal is {d:.2f} m from the last auxiliary "
                     "point): it is unreachable from the explored free space")
        del ep
        return "no_path", adopted

    def _goal_on_obstacle(self, occ, emap) -> str | None:
        """Why the run must end because the goal lies on an obstacle the map sees, or None.

        The goal's own map cell is a well-measured obstacle (raw-occupied, in a red chessboard
        cell: an obstacle point or a too steep cell; not a connection-condition line, not a
        step mark, not unknown or poorly measured, with a height in the elevation map ``emap``)
        for ``explore.goal_obstacle_cycles`` cycles in a row.  Arrival means the centre within
        ``explore.goal_tolerance_m`` of the goal; when that is less than ``planning.robot_radius_m``
        the footprint of every arrival
        pose covers the goal's point, so no arrival is collision-free.  The map alone decides
        (the ground truth is never looked at).
        """
        ep = self.params.explore
        r = self.params.planning.robot_radius_m
        hit = occ is not None and ep.goal_tolerance_m < r and self._goal_cell_is_red_obstacle(occ, emap)
        self._goal_obstacle_run = self._goal_obstacle_run + 1 if hit else 0
        if self._goal_obstacle_run < ep.goal_obstacle_cycles:
            return None
        return (f"the goal ({self.goal[0]:.2f}, {self.goal[1]:.2f}) lies on an obstacle the map sees: its map cell "
                f"has been a well-measured obstacle for {self._goal_obstacle_run} cycles in a row "
                f"({occ.explain_xy(self.goal)}), and any pose within the arrival tolerance of "
                f"{ep.goal_tolerance_m:.2f} m would put the rover's footprint (radius {r:.2f} m) over it")

    def _goal_cell_is_red_obstacle(self, occ, emap) -> bool:
        """The goal's map cell is raw-occupied, known, measured in ``emap``, in a red (obstacle, good)
        chessboard cell, and not only a connection line, step mark or footprint cell."""
        g = occ.geometry
        goal = np.asarray(self.goal, dtype=np.float64)
        i, j = (int(v) for v in g.world_to_index(goal))
        ei, ej = (int(v) for v in emap.geometry.world_to_index(goal))
        k = _cell_factor(occ)
        if k is None or not g.contains(i, j):
            return False
        if occ.cell_cls[i // k, j // k] != TerrainClass.OBSTACLE_GOOD or not occ.raw[i, j] or occ.unknown[i, j]:
            return False
        if not (emap.geometry.contains(ei, ej) and np.isfinite(emap.height[ei, ej])):
            return False
        return not any(layer is not None and layer[i, j] for layer in (occ.blocked, occ.steps, occ.footprint))

    def _goal_unseeable(self, occ) -> str | None:
        """Why the goal's surroundings cannot be measured from where the rover can go, or None.

        Unseen (unknown or poorly measured) map cells within the robot radius (plus a cell) of
        the goal stop any plan from arriving; once ``explore.goal_looks`` places at least 0.3 m
        apart, each within ``sight_distance_m + exhausted_radius_m`` of the goal, were looked
        from and declared out of sight, with no mapped obstacle (measured obstacle cells, red
        or yellow) on the straight line to the goal, those cells are taken as unmeasurable (the
        floor of a drop beside the goal, say) instead of sending the rover round ever farther
        frontiers (field, seed 0, goal (5.26, 0.62): 150 cycles to the budget).
        """
        need = int(self.params.explore.goal_looks)
        if need <= 0 or occ is None or getattr(occ, "unknown", None) is None:
            return None
        g = occ.geometry
        res = g.resolution_m
        r = self.params.planning.robot_radius_m + res
        n = int(math.ceil(r / res))
        gi, gj = (int(v) for v in g.world_to_index(np.asarray(self.goal, dtype=np.float64)))
        i0, i1, j0, j1 = max(0, gi - n), min(g.shape[0], gi + n + 1), max(0, gj - n), min(g.shape[1], gj + n + 1)
        if i0 >= i1 or j0 >= j1:
            return None
        ii, jj = np.mgrid[i0:i1, j0:j1]
        cxy = g.index_to_world(ii.ravel(), jj.ravel())
        near = np.hypot(cxy[:, 0] - self.goal[0], cxy[:, 1] - self.goal[1]) <= r
        if not np.asarray(occ.unknown, dtype=bool)[ii.ravel()[near], jj.ravel()[near]].any():
            return None
        obst = _mapped_obstacles(occ, poor=True)
        reach = self.params.planning.sight_distance_m + self.params.explore.exhausted_radius_m
        goal = np.asarray(self.goal, dtype=np.float64)
        places: list[np.ndarray] = []
        for p in self._exhausted:
            p = np.asarray(p, dtype=np.float64)
            d = float(np.hypot(*(goal - p)))
            if d > reach or any(np.hypot(*(p - q)) < 0.3 for q in places):
                continue
            if not _line_clear(g, obst, p, goal, r):   # (a mapped obstacle before the goal's radius)
                continue
            places.append(p)
        if len(places) < need:
            return None
        where = ", ".join(f"({q[0]:.2f}, {q[1]:.2f})" for q in places)
        return (f"the ground within {r:.2f} m of the goal stays unseen or poorly measured after looking at it "
                f"from {len(places)} places within {reach:.2f} m of it ({where}) with nothing mapped in between: "
                "it cannot be measured from where the rover can go (a drop's floor, say), so the goal cannot be "
                "reached safely")

    def _on_no_path(self, plan, prod) -> tuple[str, bool]:
        """``no_path`` is not final at once (cold start, a goal in a false obstacle band, ...).

        In order: keep a still-free current path (twice at most; not one that has already ended where
        the rover stands, which would capture the same view again); drive to the
        reachable point nearest to the goal and look at the goal from there
        (once per such point); look around (in-place turns, a look scan each);
        only then ``explore.max_no_path_cycles`` more ``no_path`` plans end the
        run with the planner's reason.
        """
        ep = self.params.explore
        approaching = "planner found no path; approaching the reachable point nearest to the goal"
        if self._approach is not None:
            # an approach is driven to its end while it stays free and its point stays the nearest
            # reachable one (within 0.3 m; a capture every capture_every_m ends a cycle: cut after the
            # first, the rover looked around 1.3 m short of a point 0.46 m from the goal), for at most
            # the cycles its length needs and two more, then the rover looks at the goal from there
            self._approach_cycles -= 1
            now = self._nearest_reachable(prod.occupancy)
            if self._tracker is not None and self._approach_cycles >= 0 and now is not None \
                    and math.hypot(now[0] - self._approach[0], now[1] - self._approach[1]) <= 0.3 \
                    and self._path_still_free(prod.occupancy):
                return self._drive_approach(approaching), False
            # (cut: its cycles used up, its path no longer free, or the new map's nearest reachable point
            # elsewhere, which the steps below approach instead; nor is it kept as a current path)
            self._approach = None
            self._tracker = None
            self._no_path_run = max(self._no_path_run, 2)
        if self._tracker is not None and self._path_still_free(prod.occupancy) and self._no_path_run < 2:
            self._no_path_run += 1
            before = tuple(self.pose)
            what = self._drive()
            if not (what == "end" and tuple(self.pose) == before):
                return f"planner found no path; kept the current path ({what})", False
            # (the kept path had ended where the rover stands: keeping it would capture the same view
            # again, which adds a frame, not a view; go on to what can see more)
        self._no_path_run += 1
        self._tracker = None
        self._path = None
        self._plan = None
        near = self._nearest_reachable(prod.occupancy)
        if near is not None and math.hypot(near[0] - self.pose[0], near[1] - self.pose[1]) > 0.3 \
                and not self._near(near, self._approached, 0.3):
            from pipeline.planning import plan_path
            p2 = None
            for target in dict.fromkeys((self._stand_off(prod.occupancy, near), near)):   # (the point itself
                p2 = plan_path(prod.occupancy, prod.decomposition, self.pose, target,      # if the other fails)
                               self.plan_params.planning, beyond_unknown=False)
                if p2.status == "reached" and len(p2.path):
                    break
            if p2.status == "reached" and len(p2.path):
                self._approached.append(near)
                # (the planner's own target, an auxiliary point: its route keeps explore.comfort_m where the
                # map has room, as the plans' routes do)
                self._adopt(self._roomier(dataclasses.replace(p2, status="auxiliary", goal=tuple(self.goal),
                                                              reason=f"approach: {p2.reason}"), prod))
                self._approach = near
                self._approach_cycles = int(math.ceil(self._tracker.length_m / ep.capture_every_m)) + 2
                return self._drive_approach(approaching), True
        if not self._look_started:
            self._look_started = True
            self._look_queue = self._look_around_headings()
        if self._look_queue:
            self._look(self._look_queue.pop(0))
            return "planner found no path; looking around", False
        self._no_path_after_look += 1
        if self._no_path_after_look >= ep.max_no_path_cycles:
            reason = getattr(plan, "reason", "") or "no path"
            self._finish("no_path", f"no path after approaching and looking around: {reason}")
            return "no_path", False
        self._look(self._goal_yaw())
        return "planner found no path; retrying", False

    def _drive_approach(self, approaching: str) -> str:
        """Drive the approach until the next capture; at its end, look at the goal; the event."""
        what = self._drive()
        if what != "capture":
            self._approach = None
        if what == "end":
            self._look(self._goal_yaw())
            self._record_look()
        if what == "guard":
            self._tracker = None    # (as _decide does: the next plan starts afresh, no kept path)
            if not self._approach_guarded and self._approached:
                self._approach_guarded = True   # the point may be approached once more, from where it stopped
                self._approached.pop()
            return "stopped: a mapped obstacle ahead"
        return approaching

    def _stand_off(self, occ, xy):
        """Where the rover approaches the reachable point ``xy`` nearest to an unreachable goal from.

        That point lies, by construction, at the plan's margin from what the map could not resolve
        toward the goal: the rim of a ditch whose floor it never saw, which can lie anywhere in the
        neighbouring chessboard cell (the reason of ``explore.unknown_margin_m``; QA: field seed 3, a goal
        on a ditch's floor: the rover stood there 0.06 m over a rim the map placed 0.15 m off, and turned
        in place, 161 collision steps).  The rover only has to look from it, so it keeps that margin
        (or ``comfort_m``, if larger) beyond the plan's where the map has room nearby: the nearest
        reachable cell that far from any raw occupied one within that margin plus two map cells of
        ``xy`` (so it cannot hop a thin obstacle); ``xy`` itself where none is.
        """
        clr = getattr(occ, "clearance_m", None)
        reach = getattr(occ, "reachable", None)
        if clr is None or reach is None:
            return xy
        ep = self.params.explore
        extra = max(ep.unknown_margin_m, ep.comfort_m)
        room = np.asarray(reach, dtype=bool) & (np.asarray(clr) > _stand_off_room_m(self.params))
        moved = _roomier_point(room, occ.geometry, xy, extra + 2.0 * occ.geometry.resolution_m)
        return moved if moved is not None else xy


    def _nearest_reachable(self, occ):
        """The reachable free map cell nearest to the goal, (x, y), or None."""
        reach = getattr(occ, "reachable", None)
        if reach is None:
            reach = ~occ.occupied
        ii, jj = np.nonzero(reach)
        if ii.size == 0:
            return None
        xy = occ.geometry.index_to_world(ii, jj)
        k = int(np.argmin(np.hypot(xy[:, 0] - self.goal[0], xy[:, 1] - self.goal[1])))
        return (float(xy[k, 0]), float(xy[k, 1]))

    def run(self, progress=None) -> dict:
        """Run to the end; returns :meth:`summary`.  ``progress(state)`` is called per cycle."""
        for st in self.step():
            if progress is not None:
                progress(st)
        return self.summary()

    # ----------------------------------------------------------- outputs
    def shortest_m(self) -> float:
        """Ground-truth shortest collision-free path length from the leg's start to its goal, metres."""
        if "shortest_m" not in self._leg:
            self._leg["shortest_m"] = shortest_path_length(self.safety.free_for_centre(), self.safety.geometry,
                                                           self._leg["start"][:2], self.goal)
        return self._leg["shortest_m"]

    def summary(self) -> dict:
        """summary.json (CONTRACTS.md) plus a few extra fields.

        The figures are those of the current leg: the whole run unless :meth:`retarget` was
        called, else from the last new goal's pose.  ``legs`` holds the earlier legs'
        summaries; ``run_distance_m`` / ``run_collisions`` / ``frames`` count the whole run
        (the recording :meth:`write` saves is the whole run).
        """
        L = self._leg
        sp = self.shortest_m()
        dist = self.distance_m - L["distance_m"]
        cms = self.cycle_ms[L["cycle_ms"]:]
        cycles = self.cycle - L["cycle"]
        # the contract's statuses: a run stopped before its end (still running, or a cycle that raised) is
        # "budget", the reason saying why; "error" stays in the extra key "ended_by"
        reason = self.reason or "stopped before the end"
        gt_why = self.safety.why_untraversable(self.goal)
        if gt_why and self.status != "reached":
            # an evaluation note, like shortest_m: the rover never used the ground truth
            reason = (f"{reason.rstrip('.')}. Ground truth (not known to the rover): the goal lies on {gt_why}"
                      + (" (shortest_m is null)." if not math.isfinite(sp) else "."))
        elif not math.isfinite(sp) and self.status != "reached":
            # (a goal on traversable ground that no collision-free path reaches: a ditch's floor, say)
            reason = (f"{reason.rstrip('.')}. Ground truth (not known to the rover): no collision-free path "
                      f"leads from the leg's start to the goal (shortest_m is null).")
        return {"status": self.status if self.status in ("reached", "no_path", "budget") else "budget",
                "reason": reason,
                "goal_untraversable": bool(gt_why),
                "ended_by": self.status,
                "collisions": int(self.collisions - L["collisions"]),
                "distance_m": round(float(dist), 4),
                "shortest_m": round(float(sp), 4) if math.isfinite(sp) else None,
                "replans": int(self.replans - L["replans"]),
                "auxiliary_points": len(self.aux_targets) - L["aux"],
                "cycle_ms_median": round(float(np.median(cms)), 2) if cms else 0.0,
                # extras (readers ignore unknown keys)
                "success": bool(self.status == "reached" and self.collisions == L["collisions"]),
                "stage_ms_median": self._stage_ms(self.plans[L["plans"]:]),
                "camera": [int(self.camera.width), int(self.camera.height)],
                "cycles": int(cycles), "frames": len(self.captures), "sim_time_s": round(self.t - L["t"], 3),
                "goal": [float(v) for v in self.goal], "start": [float(v) for v in L["start"]],
                "final_pose": [float(v) for v in self.pose],
                "final_distance_to_goal_m": round(math.hypot(self.pose[0] - self.goal[0],
                                                             self.pose[1] - self.goal[1]), 4),
                "distance_ratio": (round(dist / sp, 4) if math.isfinite(sp) and sp > 0 else None),
                "perception": self.perception,
                "scenario": getattr(self.world, "scenario", None), "seed": getattr(self.world, "seed", None),
                "cold_start": f"footprint-known + start apron {self.params.explore.start_apron_m:.2f} m",
                "leg": len(self.legs) + 1, "legs": [dict(leg) for leg in self.legs],
                "run_distance_m": round(float(self.distance_m), 4), "run_collisions": int(self.collisions)}

    @staticmethod
    def _stage_ms(plans) -> dict:
        """Median wall milliseconds of each stage over the plans' cycles (render, stereo, ... frontier)."""
        keys = sorted({k for p in plans for k in p["ms"]})
        return {k: round(float(np.median([p["ms"][k] for p in plans if k in p["ms"]])), 1) for k in keys}

    def write(self, out_dir) -> Path:
        """Write recording/, trajectory.json, plans.json and summary.json into ``out_dir``, all or nothing
        (a failure leaves what was there: never a new recording beside an earlier run's summary)."""
        from pipeline.outputs import write_outputs
        from pipeline.recording import stage_recording
        out = Path(out_dir)
        check_outputs(out, EXPLORE_FILES, ("recording",))
        gt = self.world.ground_truth()
        traj = np.asarray(self.traj, dtype=np.float64)
        docs = {"trajectory.json": json.dumps({
                    "columns": ["t", "x", "y", "yaw"], "poses": np.round(traj, 5).tolist(),
                    "collisions": [list(map(float, c)) for c in self.collision_steps]}),
                "plans.json": json.dumps(self.plans),
                "summary.json": json.dumps(self.summary(), indent=1)}

        # the recording is written (the long part) before anything of the earlier run is set aside; only
        # its move into place happens with the earlier files aside (they come back if that fails)
        commit, discard = stage_recording(
            out / "recording", camera=self.camera, T_body_camera=self.T_body_camera,
            frames=[(c.t, c.left, c.right, c.T_world_body) for c in self.captures],
            name=f"explore {getattr(self.world, 'scenario', 'world')} seed {getattr(self.world, 'seed', 0)}",
            goal_xy=self.goal, ground_truth=gt)
        try:
            write_outputs(out, {name: (lambda p, text=text: p.write_text(text, encoding="utf-8"))
                                for name, text in docs.items()}, then=commit)
        finally:
            discard()
        return out


def _ms(t0: float) -> float:
    return (time.perf_counter() - t0) * 1000.0


# =========================================================== entry points
def explore(scenario: str, goal_xy=None, *, seed: int = 0, params: Params | None = None,
            camera=None, perception: str | None = None, progress=None) -> Explorer:
    """Make a world and run the loop to the end; returns the finished :class:`Explorer`."""
    from pipeline.sim.world import make_world
    world = make_world(scenario, seed)
    ex = Explorer(world, goal_xy, params, camera=camera, seed=seed, perception=perception)
    ex.run(progress)
    return ex


def check_goal_in_world(world, goal_xy, params: Params, name: str) -> tuple[float, float]:
    """``goal_xy`` as floats, or an :class:`InputError` naming ``name`` when it lies outside ``world`` or
    so near its edge that the rover standing on it would overhang the edge (what
    :class:`GroundTruthSafety` counts as a collision: nothing is known beyond)."""
    g = world.geometry
    x0, x1, y0, y1 = g.extent
    xy = (float(goal_xy[0]), float(goal_xy[1]))
    where = f"the simulated world [{x0:.2f}, {x1:.2f}] x [{y0:.2f}, {y1:.2f}] m"
    if not bool(g.contains_xy(np.asarray(xy))):
        raise InputError(name, None, f"({xy[0]:g}, {xy[1]:g}) is outside {where}")
    margin = float(params.planning.robot_radius_m) + 0.5 * g.resolution_m     # GroundTruthSafety.collides
    i, j = g.world_to_index(np.asarray(xy))
    if float(edge_distance(g, i, j)) < margin - TIE_M:
        raise InputError(name, None, f"({xy[0]:g}, {xy[1]:g}) is too near the edge of {where}: the rover "
                                     f"(radius {params.planning.robot_radius_m:g} m) cannot stand there without "
                                     f"overhanging it")
    return xy


def explore_cli(scenario: str, goal_xy, out_dir, *, seed: int = 0, params: Params | None = None,
                progress: bool = True) -> dict:
    """``python -m pipeline explore``: run and write the outputs into ``out_dir``."""
    from pipeline.sim.world import make_world
    if goal_xy is not None:
        goal_xy = check_coordinates(goal_xy, "--goal", None)
    check_outputs(out_dir, EXPLORE_FILES, ("recording",))        # (before the run, not after it)
    p = params if params is not None else Params()
    if getattr(p.explore, "perception", "stereo") == "stereo":
        check_explore_camera(p)         # (else every cycle fails, naming only the search range)
    world = make_world(scenario, seed)
    if goal_xy is not None:
        check_goal_in_world(world, goal_xy, p, "--goal")
    ex = Explorer(world, goal_xy, params, seed=seed)

    def show(st: ExploreState):
        if progress:
            print(f"cycle {st.cycle:3d}  t {st.t:6.1f} s  pose ({st.pose[0]:6.2f}, {st.pose[1]:6.2f}, "
                  f"{math.degrees(st.pose[2]):6.1f} deg)  {st.event}", flush=True)

    summ = ex.run(show)
    ex.write(out_dir)
    if progress:
        print(json.dumps(summ))
    return summ
