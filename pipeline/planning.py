"""Cells + start/goal -> via-points, auxiliary point, smooth collision-checked path.

Method
------
The local planner of the stereo rough-terrain method: the free space is cut
into convex cells (:mod:`pipeline.decomposition`); a graph search over the
cells finds a corridor from the start cell to the goal cell; one *via-point* is
placed on each border crossed; a spline through the via-points is the path.
When the goal lies in unknown space an *auxiliary point* in known, reachable
free space, ``sight_distance_m`` from the unknown frontier, replaces it.

What this module adds to the method (see PLANNING_NOTES.md for the measurements
behind each choice):

* **Search** -- A* over *borders* (states are "entered cell c through border
  e"), carrying the actual entry point: the cost of crossing a border is the
  Euclidean distance from the current entry point to the border's point
  closest to it (Kallmann's "entry point" refinement of channel search; the
  notes measured a much better worst tenth than border-midpoint costs).
* **Via-points** -- ``'greedy'``: on each border the point closest to the
  previous via-point (the method's rule).  ``'funnel'``: string pulling over the
  same border sequence, the simple stupid funnel algorithm (M. Mononen, 2010;
  Lee & Preparata 1984, "Euclidean shortest paths in the presence of
  rectilinear barriers"), which gives the shortest path inside the corridor;
  when the target is in plain sight of the start (exact rasterisation) the
  path goes straight, and the via-points are where a path crosses from one
  cell into the next.  Either way, each straight piece joins two points of one
  convex cell (or is checked exactly), so the polyline is collision-free.
  Default ``'funnel'``: on the planning benchmark (400x400 random maps) its
  mean length is 1.01-1.03x the fast-marching reference, the greedy rule's
  1.16-1.20x.  Start and target points lying in a sliver of their cell
  outside its safe trapezoid join the corridor directly when that segment is
  free; a leg running along a border line (a U-turn through a cell) is lifted
  a quarter pixel into the cell, off the pixel edge.
* **Spline** -- a cubic spline (``scipy.interpolate.CubicSpline``, chord-length
  parameter) through the via-points, starting along the robot's heading when
  that heading points less than 45 degrees away from the first leg (else
  along the first leg, after an in-place turn).  Corners turning by more than
  90 degrees split the spline: the robot arrives along one leg, turns in
  place and leaves along the next (no loops).  Samples are at most
  ``sample_spacing_m`` and 0.15 rad of heading apart.  Every sample, and every
  segment between consecutive samples, is checked exactly against the grid
  (supercover rasterisation), and so is followability: each sample's yaw must
  point along the chord to the next sample (and the chord along the yaw it
  arrives with) within 0.25 rad; a leg failing either is repaired.  A leg whose curve leaves free
  space is repaired by pinning the curve to the straight leg near its ends
  (two knots on the leg, moved closer to the corners on each retry); a leg that
  still collides becomes the straight leg, with an in-place turn at its
  corners.  A path that collides is never returned.
* **Goal** -- unknown (or poorly measured, or off the map), or occupied only
  because unknown space is within the robot radius: ``auxiliary``.  Inside a
  known obstacle's margin, or on known free ground not connected to the
  start: ``no_path``, the reason naming the nearest reachable point.  A start
  inside an obstacle's margin escapes straight to the nearest free pixel when
  that is at most ``start_escape_m`` away (said in the reason), else
  ``no_path``.
* **Unicycle** -- the path starts at the robot's position with its heading.
  When the first leg points elsewhere (or a straight leg was needed), the path
  holds two samples at the same position with different yaws: an in-place turn
  (a differential drive can do it; the reason says so).

Coordinates inside are pixel coordinates of the grid (``x`` = column, ``y`` =
row, see :mod:`pipeline.decomposition`); everything in and out is world metres.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass, field

import numpy as np
from scipy.interpolate import CubicSpline

from pipeline.decomposition import segments_hit
from pipeline.errors import InputError, check_coordinates
from pipeline.grid import distance_to, within

__all__ = ["Plan", "plan_path", "route_cells", "funnel", "auxiliary_point", "path_collides"]

_EPS = 1e-3          # pixels kept between a via-point and a border's end
_TURN_EPS = 1e-3     # radians: smaller yaw jumps are not in-place turns
_HEAD_COS = math.cos(math.radians(45.0))  # start along the heading if the first leg is this close
_BREAK_COS = 0.0     # polyline corners turning more than 90 degrees become in-place turns
_SAMPLE_TURN = 0.15  # radians of heading change allowed between consecutive spline samples
_FOLLOW_TOL = 0.25   # radians: largest sample yaw vs chord-to-next-sample difference accepted


# ------------------------------------------------------------------ result
@dataclass(frozen=True)
class Plan:
    """A planned path (CONTRACTS.md ``plan.json``).

    Attributes
    ----------
    status : str
        ``"reached"`` (path to the goal), ``"auxiliary"`` (path to an auxiliary
        point, the goal is in unknown space) or ``"no_path"``.
    start : tuple of float
        Robot pose ``(x, y, yaw)``, metres and radians, world frame.
    goal : tuple of float
        Requested goal ``(x, y)``, metres.
    target : tuple of float or None
        Where the path ends: the goal exactly, or the auxiliary point; None for no_path.  (A goal on
        the edge of a blocked cell, which :meth:`GridGeometry.world_to_index` puts in that cell, is
        reached at the point 1e-6 px inside the free cell it touches.)
    via_points : ndarray of float64, shape (K, 2)
        One point on each cell border crossed, in order, metres.
    path : ndarray of float64, shape (M, 3)
        ``x, y, yaw`` samples from start to target, at most
        ``sample_spacing_m`` apart; two samples at one position are an
        in-place turn.  Empty (0, 3) for no_path.
    length_m : float
        Length of ``path`` (sum of sample-to-sample distances).
    reason : str
        One human-readable sentence (or two) saying what was planned and why.
    cell_sequence : list of int
        Cells the polyline passes through, from the start cell to the target
        cell (one more than ``via_points``).
    curvature : ndarray of float64, shape (M,)
        Signed curvature of the path at each sample, 1/m (0 on straight legs).
    polyline : ndarray of float64, shape (P, 2)
        The collision-free straight path through the via-points (start and
        target included), metres.
    auxiliary_point : tuple of float or None
        The auxiliary point when status is ``"auxiliary"``.
    method : str
        Via-point rule used (``"greedy"`` or ``"funnel"``).
    corridor : list of int
        Cells of the corridor the graph search chose (the greedy rule's via-points
        lie on its borders; the funnel path may leave it where it shortcuts).
    goal_blocked : str or None
        For ``no_path`` only, why the goal point itself cannot end a path whatever the
        route: ``"obstacle"`` (on a known obstacle, or a known obstacle lies within the
        robot radius of it, unknown cells counting only when such an obstacle does) or
        None (the goal is unknown, cut off, or the start is blocked).  Ground near the
        goal may still be reachable (the exploration loop checks the ground within its
        arrival tolerance).  Not in ``plan.json``.
    """

    status: str
    start: tuple
    goal: tuple
    target: tuple | None
    via_points: np.ndarray
    path: np.ndarray
    length_m: float
    reason: str
    cell_sequence: list = field(default_factory=list)
    curvature: np.ndarray = field(default_factory=lambda: np.zeros(0))
    polyline: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    auxiliary_point: tuple | None = None
    method: str = "funnel"
    corridor: list = field(default_factory=list)
    goal_blocked: str | None = None

    def to_json(self) -> dict:
        """The ``plan.json`` document of CONTRACTS.md (plain Python types)."""
        return {
            "status": str(self.status),
            "start": [float(v) for v in self.start],
            "goal": [float(v) for v in self.goal],
            # the contract's target is always [x, y]: with no path and no auxiliary point, the goal
            "target": [float(v) for v in (self.goal if self.target is None else self.target)],
            "via_points": [[float(x), float(y)] for x, y in np.asarray(self.via_points).reshape(-1, 2)],
            "path": [[float(x), float(y), float(t)] for x, y, t in np.asarray(self.path).reshape(-1, 3)],
            "length_m": float(self.length_m),
            "reason": str(self.reason),
        }


# ------------------------------------------------------------ graph search
def route_cells(decomp, s_cell: int, s_pt, t_cell: int, t_pt):
    """A* over borders with the entry point carried through the search.

    Parameters
    ----------
    decomp : CellDecomposition
    s_cell, t_cell : int
        Start and target cells.
    s_pt, t_pt : tuple of float
        Start and target points, pixel coordinates, inside their cells.

    Returns
    -------
    list of (int, int) or None
        ``(edge, direction)`` per border crossed in order (direction 1: into the
        edge's upper cell ``edge_b``, 0: into its lower cell ``edge_a``); None when
        the target cell is not reachable.
    """
    if s_cell == t_cell:
        return []
    indptr, nb, ed = decomp.adjacency_lists
    lists = _portal_lists(decomp)
    ey, x0, x1, eb = lists
    gx, gy = float(t_pt[0]), float(t_pt[1])
    sx, sy = float(s_pt[0]), float(s_pt[1])
    hyp = math.hypot
    best = {}
    parent = {}
    GOAL = -2
    cnt = 0
    heap = [(hyp(gx - sx, gy - sy), 0.0, cnt, s_cell, sx, sy, -1)]
    while heap:
        f, g, _, c, x, y, st = heapq.heappop(heap)
        if st == GOAL:
            seq = []
            s = parent[GOAL]
            while s >= 0:
                seq.append((s >> 1, s & 1))
                s = parent[s]
            seq.reverse()
            return seq
        if st >= 0 and best.get(st, math.inf) < g:
            continue
        if c == t_cell:
            gg = g + hyp(gx - x, gy - y)
            if gg < best.get(GOAL, math.inf):
                best[GOAL] = gg
                parent[GOAL] = st
                cnt += 1
                heapq.heappush(heap, (gg, gg, cnt, c, gx, gy, GOAL))
            continue
        back = st ^ 1 if st >= 0 else -5
        for k in range(indptr[c], indptr[c + 1]):
            e = ed[k]
            o = nb[k]
            st2 = 2 * e + (1 if o == eb[e] else 0)
            if st2 == back:
                continue
            qx = x0[e] if x < x0[e] else (x1[e] if x > x1[e] else x)
            qy = ey[e]
            g2 = g + hyp(qx - x, qy - y)
            if g2 < best.get(st2, math.inf):
                best[st2] = g2
                parent[st2] = st
                cnt += 1
                heapq.heappush(heap, (g2 + hyp(gx - qx, gy - qy), g2, cnt, o, qx, qy, st2))
    return None


def _portal_lists(decomp):
    cache = decomp.__dict__.get("_planning_portals")
    if cache is None:
        x0 = decomp.portal_x0 + _EPS
        x1 = decomp.portal_x1 - _EPS
        mid = 0.5 * (decomp.portal_x0 + decomp.portal_x1)
        thin = x1 < x0
        x0 = np.where(thin, mid, x0)
        x1 = np.where(thin, mid, x1)
        cache = (decomp.edge_y.astype(np.float64).tolist(), x0.tolist(), x1.tolist(),
                 decomp.edge_b.tolist())
        decomp.__dict__["_planning_portals"] = cache
    return cache


def _portals(decomp, seq):
    """Left/right end points (pixel coords) of each crossed border, as seen moving along."""
    ey, x0, x1, _ = _portal_lists(decomp)
    out = []
    for e, up in seq:
        y = ey[e]
        if up:      # moving +y: left is -x
            out.append(((x0[e], y), (x1[e], y)))
        else:
            out.append(((x1[e], y), (x0[e], y)))
    return out


def _greedy(start, portals):
    """Method's rule: on each border the point closest to the previous via-point."""
    pts = []
    x, y = start
    for (lx, ly), (rx, ry) in portals:
        lo, hi = min(lx, rx), max(lx, rx)
        x = min(max(x, lo), hi)
        y = ly
        pts.append((x, y))
    return pts


def _cross(o, a, b):
    return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])


def funnel(start, goal, portals):
    """Simple stupid funnel algorithm (string pulling) through a portal sequence.

    Parameters
    ----------
    start, goal : tuple of float
        End points (any consistent 2-D coordinates, y up / counter-clockwise positive).
    portals : list of ((lx, ly), (rx, ry))
        Left and right end of each portal as seen travelling from start to goal.

    Returns
    -------
    corners : list of tuple
        The shortest path inside the corridor: start, bending corners, goal.
    corner_portal : list of int
        Index of the portal (``-1`` start, ``len(portals)`` goal) each corner lies on.
    """
    pts = [((start[0], start[1]), (start[0], start[1]))] + list(portals) + \
          [((goal[0], goal[1]), (goal[0], goal[1]))]
    n = len(pts)
    apex = left = right = pts[0][0]
    ai = li = ri = 0
    corners = [apex]
    cidx = [-1]
    i = 1
    while i < n:
        lp, rp = pts[i]
        # right side
        if _cross(apex, right, rp) >= 0.0:
            if apex == right or _cross(apex, left, rp) < 0.0:
                right, ri = rp, i
            else:
                apex, ai = left, li
                corners.append(apex); cidx.append(ai - 1)
                left = right = apex
                li = ri = ai
                i = ai + 1
                continue
        # left side
        if _cross(apex, left, lp) <= 0.0:
            if apex == left or _cross(apex, right, lp) > 0.0:
                left, li = lp, i
            else:
                apex, ai = right, ri
                corners.append(apex); cidx.append(ai - 1)
                left = right = apex
                li = ri = ai
                i = ai + 1
                continue
        i += 1
    g = (goal[0], goal[1])
    if corners[-1] != g:
        corners.append(g); cidx.append(len(portals))
    else:
        cidx[-1] = len(portals)
    return corners, cidx


# ------------------------------------------------------------ smoothing
def _sample_params(cs, t, spacing):
    """Parameters sampling every knot interval of a spline at most ``spacing`` apart
    and at most ``_SAMPLE_TURN`` radians of heading apart (so that each sample's yaw
    points along the chord to the next sample, within about half that angle).

    Returns the parameters (N,) and the knot interval of each sample (interval
    of the segment ending at that sample, for samples 1..N-1).
    """
    dt = np.diff(t)
    n = np.maximum(np.ceil(dt / (0.6 * spacing)), 1).astype(np.int64)
    for _ in range(8):
        iv = np.repeat(np.arange(dt.shape[0]), n)
        k = np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)
        tt = np.concatenate([t[iv] + dt[iv] * ((k + 1) / n[iv]), ]) if iv.size else np.zeros(0)
        tt = np.concatenate([t[:1], tt])
        p = cs(tt)
        step = np.hypot(*np.diff(p, axis=0).T)
        v = cs(tt, 1)
        turn = np.abs(_wrap(np.diff(np.arctan2(v[:, 1], v[:, 0]))))
        too = np.zeros(dt.shape[0], dtype=bool)
        too[iv[(step > spacing) | (turn > _SAMPLE_TURN)]] = True
        if not too.any():
            break
        n[too] *= 2
    return tt, np.concatenate([[0], iv])


def _smooth(poly, yaw0, blocked, spacing, exempt_first, max_iter=8):
    """Curve through the polyline vertices, repaired leg by leg (pixel coordinates).

    Returns (xy (M,2), yaw (M,), curvature_px (M,), n_straight_legs).
    """
    poly = np.asarray(poly, dtype=np.float64)
    n = poly.shape[0]
    if n == 1:
        return poly.copy(), np.array([yaw0]), np.zeros(1), 0
    legs = np.diff(poly, axis=0)
    L = np.hypot(legs[:, 0], legs[:, 1])
    u = legs / L[:, None]
    nl = n - 1
    delta = [None] * nl
    straight = [False] * nl
    if exempt_first:
        straight[0] = True
    head = np.array([math.cos(yaw0), math.sin(yaw0)])
    min_delta = 0.05  # pixels
    # corners turning by more than 90 degrees: stop, turn in place, go on (no loops)
    brk = set((np.nonzero(np.einsum("ij,ij->i", u[:-1], u[1:]) < _BREAK_COS)[0] + 1).tolist())

    def build():
        """Pieces: list of (kind, data, legs) with sampled xy, yaw, curvature, leg id per sample-segment."""
        pieces = []
        j = 0
        while j < nl:
            if straight[j]:
                pieces.append(("line", j))
                j += 1
                continue
            k = j + 1
            while k < nl and not straight[k] and k not in brk:
                k += 1
            pieces.append(("curve", j, k))  # legs j..k-1
            j = k
        out = []
        for pc in pieces:
            if pc[0] == "line":
                jj = pc[1]
                m = max(int(math.ceil(L[jj] / spacing)), 1)
                t = np.linspace(0.0, 1.0, m + 1)
                xy = poly[jj] + t[:, None] * legs[jj]
                yaw = np.full(m + 1, math.atan2(legs[jj, 1], legs[jj, 0]))
                out.append((xy, yaw, np.zeros(m + 1), np.full(m, jj)))
                continue
            j0, j1 = pc[1], pc[2]
            knots, kleg = [poly[j0]], []
            for jj in range(j0, j1):
                d = delta[jj]
                if d is not None:
                    if 2 * d < L[jj] - 1e-9:
                        knots += [poly[jj] + d * u[jj], poly[jj + 1] - d * u[jj]]
                        kleg += [jj, jj, jj]
                    else:
                        knots += [0.5 * (poly[jj] + poly[jj + 1])]
                        kleg += [jj, jj]
                else:
                    kleg += [jj]
                knots.append(poly[jj + 1])
            K = np.asarray(knots)
            ch = np.hypot(*np.diff(K, axis=0).T)
            t = np.concatenate([[0.0], np.cumsum(ch)])
            # end conditions: the robot's heading at the start (if it points forward), the
            # direction of the neighbouring straight leg at a junction, else natural
            if j0 == 0:
                bc0 = (1, head) if float(head @ u[0]) > _HEAD_COS else (1, u[0])
            elif j0 in brk:
                bc0 = (1, u[j0])
            else:
                bc0 = (1, u[j0 - 1]) if straight[j0 - 1] else (2, np.zeros(2))
            if j1 in brk:
                bc1 = (1, u[j1 - 1])
            else:
                bc1 = (1, u[j1]) if j1 < nl and straight[j1] else (2, np.zeros(2))
            if len(K) == 2 and bc0[0] == 2 and bc1[0] == 2:
                bc0 = bc1 = (1, u[j0])
            cs = CubicSpline(t, K, bc_type=(bc0, bc1))
            tt, iv = _sample_params(cs, t, spacing)
            p = cs(tt)
            v = cs(tt, 1)
            a = cs(tt, 2)
            sp = np.hypot(v[:, 0], v[:, 1])
            kap = (v[:, 0] * a[:, 1] - v[:, 1] * a[:, 0]) / np.maximum(sp, 1e-12) ** 3
            out.append((p, np.arctan2(v[:, 1], v[:, 0]), kap, np.asarray(kleg)[iv[1:]]))
        return out

    for it in range(max_iter + 3):
        out = build()
        bad_legs = set()
        for xy, yaw, kap, lg in out:
            if len(xy) < 2:
                continue
            hit = segments_hit(xy[:-1], xy[1:], blocked)
            # followability: each sample's yaw along the chord to the next one, and the
            # chord along the yaw it arrives with (a cusp or a too tight bend fails)
            d = np.diff(xy, axis=0)
            mv = np.hypot(d[:, 0], d[:, 1]) > 1e-9
            ch = np.arctan2(d[:, 1], d[:, 0])
            hit |= mv & ((np.abs(_wrap(yaw[:-1] - ch)) > _FOLLOW_TOL) |
                         (np.abs(_wrap(yaw[1:] - ch)) > _FOLLOW_TOL))
            if hit.any():
                bad_legs.update(int(v) for v in np.unique(lg[hit]))
        if exempt_first:
            bad_legs.discard(0)
        if not bad_legs:
            break
        if it >= max_iter:
            for jj in bad_legs:      # last resort: the straight (safe) leg
                straight[jj] = True
            if it >= max_iter + 1:
                for jj in range(nl):
                    straight[jj] = True
            continue
        grow = set()
        for jj in bad_legs:
            grow.update(x for x in (jj - 1, jj, jj + 1) if 0 <= x < nl and not straight[x])
        for jj in grow:
            if delta[jj] is None:
                delta[jj] = min(L[jj] / 3.0, 20.0)
            elif jj in bad_legs:
                delta[jj] *= 0.5
                if delta[jj] < min_delta:
                    straight[jj] = True
    xy = np.concatenate([o[0] for o in out])
    yaw = np.concatenate([o[1] for o in out])
    kap = np.concatenate([o[2] for o in out])
    # drop duplicate points whose yaw also agrees (joins between pieces)
    keep = np.ones(len(xy), dtype=bool)
    same = (np.hypot(*np.diff(xy, axis=0).T) < 1e-9) & (np.abs(_wrap(np.diff(yaw))) < _TURN_EPS)
    keep[1:] = ~same
    return xy[keep], yaw[keep], kap[keep], int(sum(straight) - (1 if exempt_first else 0))


def _wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def path_collides(path_xy, occ_or_blocked, geometry) -> bool:
    """True when a world-metre polyline (M, 2) touches a blocked cell or leaves the grid."""
    blocked = getattr(occ_or_blocked, "occupied", occ_or_blocked)
    px = geometry.to_pixel(np.asarray(path_xy, dtype=np.float64)[:, :2])
    if len(px) == 1:
        return bool(segments_hit(px, px, blocked)[0])
    return bool(segments_hit(px[:-1], px[1:], blocked).any())


# ------------------------------------------------------------ unknown goals
def auxiliary_point(decomp, reach_px: np.ndarray, unknown: np.ndarray, goal_px, sight_px: float,
                    reach_gap_px: float):
    """Auxiliary point toward a goal in unknown space.

    The unknown frontier is the set of unknown pixels (or pixels just outside
    the grid) within ``reach_gap_px`` of reachable free space: the
    occupancy grid inflates unknown space by the robot radius, so reachable
    free space never touches unknown pixels directly.  Distances are measured
    from the frontier's edge (half a pixel from the frontier pixels' centres).
    Among the reachable pixels at least ``sight_px`` from the frontier the one
    nearest (Euclidean) to the goal is chosen; when no pixel is that far from
    the frontier, the nearest to the goal among those farthest from it.

    Parameters
    ----------
    decomp : CellDecomposition
    reach_px : ndarray of bool, shape (H, W)
        Free pixels reachable from the start.
    unknown : ndarray of bool, shape (H, W)
    goal_px : tuple of float
        Goal, pixel coordinates.
    sight_px, reach_gap_px : float
        Pixels.

    Returns
    -------
    (i, j, d_frontier_px) or None
        Chosen pixel and its distance to the frontier; None if no frontier is reachable.
    """
    H, W = reach_px.shape
    m = int(math.ceil(reach_gap_px)) + 2
    R = np.zeros((H + 2 * m, W + 2 * m), dtype=bool)
    R[m:m + H, m:m + W] = reach_px
    U = np.ones_like(R)
    U[m:m + H, m:m + W] = unknown
    near = within(distance_to(R), reach_gap_px + 1e-9)
    F = U & near
    if not F.any():
        return None
    d = distance_to(F)[m:m + H, m:m + W].astype(np.float64) - 0.5
    ii, jj = np.nonzero(reach_px)
    if ii.size == 0:
        return None
    dd = d[ii, jj]
    ok = dd >= sight_px
    if not ok.any():
        ok = dd >= dd.max() - 1e-9
    ii, jj, dd = ii[ok], jj[ok], dd[ok]
    dist = np.hypot(jj + 0.5 - goal_px[0], ii + 0.5 - goal_px[1])
    k = int(np.argmin(dist))
    return int(ii[k]), int(jj[k]), float(dd[k])


# ------------------------------------------------------------------ main
def _cold_start_note(occ) -> str:
    """A sentence for a plan at a cold start (the occupancy grid's ``island_ij``: the robot's free patch is
    only the footprint of its poses, cut off from the ground its cameras saw beyond their blind zone), or ""."""
    if getattr(occ, "island_ij", None) is None:
        return ""
    return (" The robot's own patch is cut off from the ground its cameras have seen, which begins beyond "
            "their blind zone around it (it has turned in place, not yet driven, or no earlier frame saw "
            "the ground it stands on): the ground between has never been seen, so no path leaves the patch.")


def _as_planning(params):
    return getattr(params, "planning", params)


def _finite(v, n, name):
    try:
        a = np.asarray(v, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise InputError("plan", name, f"expected {n} numbers, got {v!r}") from None
    if a.shape[0] != n or not np.all(np.isfinite(a)):
        raise InputError("plan", name, f"expected {n} finite numbers, got {v!r}")
    check_coordinates(a[:2], "plan", name)       # (a goal of 1e308 m overflows the cell indices)
    return a


def _fmt(p):
    return f"({p[0]:.2f}, {p[1]:.2f})"


def plan_path(occ, decomp, start_xyyaw, goal_xy, params, *, beyond_unknown: bool = True) -> "Plan":
    """Plan from the robot's pose to a goal over the cell decomposition.

    Parameters
    ----------
    occ : OccupancyGrid
        Only ``occupied`` (bool (H, W), final) and optionally ``unknown``
        (bool (H, W)) are used (duck typing).
    decomp : CellDecomposition
        Decomposition of the free space of ``occ`` (``decompose(~occ.occupied, ...)``).
    start_xyyaw : sequence of 3 float
        Robot pose, world metres and radians.
    goal_xy : sequence of 2 float
        Goal, world metres.
    params : PlanningParams or Params
        Uses ``via_points``, ``sight_distance_m``, ``robot_radius_m``,
        ``sample_spacing_m``, ``start_escape_m``.
    beyond_unknown : bool
        A goal on known free ground that the start cannot reach through known
        free space, but could through unknown space (only unknown or poorly
        measured ground, no known obstacle, between them), gets an auxiliary
        point toward it, like a goal in unknown space (default); with False it is
        ``no_path`` (the exploration loop weighs such goals on its own
        optimistic map).

    Returns
    -------
    Plan
        ``reached``: a path to the goal.  ``auxiliary``: the goal is unknown,
        poorly measured or outside the map, or beyond unknown space (above); the
        path ends at an auxiliary point.  ``no_path``: the goal is in an obstacle
        (or its robot-radius margin) or in known space cut off from the start by
        known obstacles, or the start is stuck; the reason names the nearest
        reachable point.
    """
    P = _as_planning(params)
    start = _finite(start_xyyaw, 3, "start").copy()            # (a view of the caller's array otherwise)
    start[2] = (start[2] + np.pi) % (2 * np.pi) - np.pi        # a yaw of 100 rad is that of 100 - 32 pi
    goal = _finite(goal_xy, 2, "goal")
    geo = decomp.geometry
    res = geo.resolution_m
    occupied = np.asarray(occ.occupied, dtype=bool)
    if occupied.shape != decomp.labels.shape:
        raise ValueError(f"occupancy shape {occupied.shape} differs from decomposition {decomp.labels.shape}")
    unknown = getattr(occ, "unknown", None)
    unknown = np.zeros_like(occupied) if unknown is None else np.asarray(unknown, dtype=bool)
    if unknown.shape != occupied.shape:
        raise ValueError(f"unknown mask shape {unknown.shape} differs from occupancy {occupied.shape}")
    blocked = occupied | (decomp.labels < 0)
    H, W = occupied.shape
    start_t = (float(start[0]), float(start[1]), float(start[2]))
    goal_t = (float(goal[0]), float(goal[1]))
    method = getattr(P, "via_points", "funnel")
    spacing_px = float(getattr(P, "sample_spacing_m", 0.05)) / res * 0.999

    def fail(reason, cells=(), goal_blocked=None):
        return Plan("no_path", start_t, goal_t, None, np.zeros((0, 2)), np.zeros((0, 3)), 0.0, reason,
                    list(cells), method=method, goal_blocked=goal_blocked)

    # (a point on a pixel edge or corner: in a free pixel it touches, if any; see _pixels_of)
    s_cands = _pixels_of(decomp.to_pixel(start[:2]), blocked)
    g_cands = _pixels_of(decomp.to_pixel(goal), blocked)
    if len(s_cands) > 1:    # (on a corner of free pixels that touch only there: one joined to the goal)
        comp_of = decomp.components
        g_comp = {int(comp_of[decomp.labels[a, b]]) for a, b, _ in g_cands
                  if 0 <= a < H and 0 <= b < W and decomp.labels[a, b] >= 0}
        s_cands = sorted(s_cands, key=lambda c: int(comp_of[decomp.labels[c[0], c[1]]]) not in g_comp)
    si, sj, s_px = s_cands[0]
    notes = []

    # ---------------- start: the cell under the robot, or a short escape
    escape = None
    s_ij = (si, sj)     # the start's free pixel (the escape's end when it has to escape)
    if 0 <= si < H and 0 <= sj < W and not blocked[si, sj]:
        s_cell = int(decomp.labels[si, sj])
        s_in = s_px.copy()
    else:
        fi, fj = np.nonzero(~blocked)
        if fi.size == 0:
            return fail("No path: the map holds no free space.")
        cx, cy = fj + 0.5, fi + 0.5
        dd = np.hypot(cx - s_px[0], cy - s_px[1])
        k = int(np.argmin(dd))
        esc_m = float(dd[k]) * res
        limit = float(getattr(P, "start_escape_m", 0.5))
        where = ("outside the map" if not (0 <= si < H and 0 <= sj < W) else
                 "in unknown or poorly measured space" if unknown[si, sj] else
                 "inside an obstacle or its robot-radius margin")
        near = decomp.to_world([cx[k], cy[k]])
        if esc_m > limit:
            return fail(f"No path: the start {_fmt(start)} lies {where}, and the nearest free cell "
                        f"{_fmt(near)} is {esc_m:.2f} m away (more than start_escape_m = {limit:.2f} m).")
        s_cell = int(decomp.labels[fi[k], fj[k]])
        s_ij = (int(fi[k]), int(fj[k]))
        s_in = np.array([cx[k], cy[k]])
        escape = s_in.copy()
        notes.append(f"The start lies {where}; the path begins with a {esc_m:.2f} m straight escape "
                     f"to the nearest free cell {_fmt(near)}.")
    comp = decomp.components
    reach_cells = comp == comp[s_cell]
    lab = decomp.labels

    def reach_mask():
        return (lab >= 0) & reach_cells[np.maximum(lab, 0)]

    def nearest_reachable(px):
        ri, rj = np.nonzero(reach_mask())
        d = np.hypot(rj + 0.5 - px[0], ri + 0.5 - px[1])
        k = int(np.argmin(d))
        return decomp.to_world([rj[k] + 0.5, ri[k] + 0.5]), float(d[k]) * res

    # ---------------- goal: known free and reachable / unknown / obstacle / cut off
    # (on an edge or corner of several free pixels: one the start reaches, if any)
    gi, gj, g_px = next((c for c in g_cands if reach_cells[int(lab[c[0], c[1]])]), g_cands[0]) \
        if len(g_cands) > 1 else g_cands[0]
    in_map = 0 <= gi < H and 0 <= gj < W
    status = "reached"
    radius_px = float(getattr(P, "robot_radius_m", 0.25)) / res
    why_blocked = None
    if in_map and not unknown[gi, gj] and blocked[gi, gj]:
        why_blocked = _why_goal_blocked(occ, gi, gj, unknown, radius_px)
    linked = False      # known free goal, cut off from the start only by unknown space
    if beyond_unknown and in_map and not unknown[gi, gj] and (why_blocked == "cut_off" or
                                           (not blocked[gi, gj] and not reach_cells[int(lab[gi, gj])])):
        linked = _linked_through_unknown(occ, unknown, s_ij, (gi, gj), radius_px)
    if not in_map or unknown[gi, gj] or why_blocked == "unknown" or linked:
        sight_px = float(P.sight_distance_m) / res
        gap_px = radius_px + 1.5
        aux = auxiliary_point(decomp, reach_mask(), unknown, g_px, sight_px, gap_px)
        what = ("outside the map" if not in_map else
                "in unknown or poorly measured space" if unknown[gi, gj] else
                "on known free ground that only unknown or poorly measured space separates from the start"
                if linked else
                "within the robot radius of unknown or poorly measured space (no known obstacle is that close)")
        if aux is None:
            near, dist = nearest_reachable(g_px)
            return fail(f"No path: the goal {_fmt(goal)} is {what} and no frontier to unknown space is "
                        f"reachable from the start; the nearest reachable point is {_fmt(near)}, "
                        f"{dist:.2f} m from the goal.{_cold_start_note(occ)}")
        ai, aj, dfr = aux
        t_px = np.array([aj + 0.5, ai + 0.5])
        t_cell = int(lab[ai, aj])
        status = "auxiliary"
        tw = decomp.to_world(t_px)
        far = dfr * res
        if far + 1e-9 >= P.sight_distance_m:
            notes.insert(0, f"The goal {_fmt(goal)} is {what}; planning to the auxiliary point {_fmt(tw)}, "
                            f"{far:.2f} m from the unknown frontier (sight distance "
                            f"{P.sight_distance_m:.2f} m), the reachable known point nearest the goal.")
        else:
            notes.insert(0, f"The goal {_fmt(goal)} is {what}; no reachable known point is "
                            f"{P.sight_distance_m:.2f} m from the unknown frontier, so the auxiliary point "
                            f"{_fmt(tw)} is the one nearest the goal among the farthest ({far:.2f} m)."
                            f"{_cold_start_note(occ)}")
    elif blocked[gi, gj] and why_blocked == "cut_off":
        near, dist = nearest_reachable(g_px)
        return fail(f"No path: the goal {_fmt(goal)} is on known free ground that is not connected to "
                    f"the start (a step, a wall or an enclosed pocket is in between); the nearest reachable point is {_fmt(near)}, "
                    f"{dist:.2f} m away.{_cold_start_note(occ)}")
    elif blocked[gi, gj]:
        near, dist = nearest_reachable(g_px)
        return fail(f"No path: the goal {_fmt(goal)} is inside a known obstacle or its robot-radius margin; "
                    f"the nearest reachable point is {_fmt(near)}, {dist:.2f} m away.", goal_blocked="obstacle")
    else:
        t_cell = int(lab[gi, gj])
        t_px = g_px.copy()
        if not reach_cells[t_cell]:
            near, dist = nearest_reachable(g_px)
            return fail(f"No path: the goal {_fmt(goal)} is in known free space that is not connected to "
                        f"the start; the nearest reachable point is {_fmt(near)}, {dist:.2f} m away."
                        f"{_cold_start_note(occ)}")

    # ---------------- corridor
    s_pt = _clamp_into(decomp, s_cell, s_in)
    t_pt = _clamp_into(decomp, t_cell, t_px)
    # two searches, start -> target and target -> start: the entry-point costs are
    # estimates that depend on the direction; the corridor whose funnel path is
    # shorter is kept (on the planning benchmark: mean 1.016 -> 1.007x the
    # fast-marching reference inside the corridor, worst 1.16 -> 1.12x)
    seq = route_cells(decomp, s_cell, s_pt, t_cell, t_pt)
    if seq is None:  # cannot happen for connected cells; kept as a guard
        return fail("No path: the cell graph search found no corridor to the target.")
    ports = _portals(decomp, seq)
    fun = funnel(tuple(s_pt), tuple(t_pt), ports)
    back = route_cells(decomp, t_cell, t_pt, s_cell, s_pt)
    if back is not None and back != [] and [(e, u ^ 1) for e, u in reversed(back)] != seq:
        seq_b = [(e, u ^ 1) for e, u in reversed(back)]
        ports_b = _portals(decomp, seq_b)
        fun_b = funnel(tuple(s_pt), tuple(t_pt), ports_b)
        if _length(fun_b[0]) < _length(fun[0]) - 1e-9:
            seq, ports, fun = seq_b, ports_b, fun_b
    cells = [s_cell] + [int(decomp.edge_b[e]) if up else int(decomp.edge_a[e]) for e, up in seq]
    # The start and target points may lie in a sliver of their cell's pixels outside its
    # safe trapezoid; they join the corridor through s_pt / t_pt (moved along their row
    # into the trapezoid) unless the direct segment is free (checked exactly).
    s_from = tuple(s_in)
    if method == "greedy":
        vias = _greedy(s_from, ports)        # the method's rule, from the robot's position
        inner = list(vias)
        first = inner[0] if inner else tuple(t_pt)
        direct_s = _free_segment(s_from, first, blocked)
        last = inner[-1] if inner else (s_from if direct_s else tuple(s_pt))
        direct_t = _free_segment(last, tuple(t_px), blocked)
    else:
        corners = list(fun[0])
        if len(corners) == 1:          # start and target points coincide
            corners.append(corners[0])
        direct_s = _free_segment(s_from, corners[1], blocked)
        if direct_s:
            corners[0] = s_from
        direct_t = _free_segment(corners[-2], tuple(t_px), blocked)
        if direct_t:
            corners[-1] = tuple(t_px)
        inner = corners[1:-1]          # via-points: the refined path's border crossings, below
    poly = [tuple(s_px)]
    if escape is not None:
        poly.append(tuple(escape))
    if not direct_s:
        poly.append(tuple(s_pt))
    poly += [tuple(p) for p in inner]
    if not direct_t:
        poly.append(tuple(t_pt))
    poly.append(tuple(t_px))
    poly = _lift_edge_legs(_dedupe(np.asarray(poly, dtype=np.float64)), blocked)
    corridor = cells
    k0 = 1 if escape is not None else 0
    if method != "greedy":
        # the funnel gives the shortest path inside the corridor; when the target is in
        # plain sight the corridor was a detour: go straight.  Via-points are the
        # path's border crossings (on the corridor's borders unless it went straight).
        poly = _shortcut(poly, blocked, k0)
        vias, cells = _border_crossings(poly[k0:], lab)
        if not cells:      # cannot happen: the path starts on a free pixel
            cells = corridor

    # ---------------- smooth, check, repair
    exempt = escape is not None and len(poly) > 1
    xy, yaw, kap, n_straight = _smooth(poly, float(start[2]), blocked, spacing_px, exempt)
    check_from = 0
    if exempt:
        check_from = int(np.argmin(np.hypot(xy[:, 0] - poly[1, 0], xy[:, 1] - poly[1, 1])))
    tail = xy[check_from:]
    bad = len(tail) > 1 and segments_hit(tail[:-1], tail[1:], blocked).any()
    if not bad and len(tail) == 1:
        bad = bool(segments_hit(tail, tail, blocked)[0])
    if bad:  # never expected: the polyline is safe by construction
        return fail("No path: the path through the cells failed the collision check (internal error).", cells)
    # the path begins at the robot's pose: an in-place turn first when needed
    turn0 = abs(float(_wrap(yaw[0] - start[2]))) > _TURN_EPS
    if turn0:
        xy = np.vstack([xy[:1], xy])
        yaw = np.concatenate([[start[2]], yaw])
        kap = np.concatenate([[0.0], kap])
    else:
        yaw = yaw.copy()
        yaw[0] = start[2]
    path = np.column_stack([decomp.to_world(xy), yaw])
    # the samples at the robot (an in-place turn repeats the first) are the robot's own position, not its
    # snapped or nudged pixel point (at most 1e-6 px off: _pixels_of), unless the grid puts that position
    # in a blocked pixel (on the edge of one: then the nudged point, 1e-6 px inside the free one)
    # Likewise the samples at a goal reached are the goal itself, so that ``target`` is the goal as given
    # (a goal on a cell edge was 5e-8 m off: QA)
    def free_exactly(pt) -> bool:       # (both the cell and the collision check's pixels, which agree)
        pi, pj = (int(v) for v in geo.world_to_index(np.asarray(pt, dtype=np.float64)))
        exact = decomp.to_pixel(pt).reshape(1, 2)
        return 0 <= pi < H and 0 <= pj < W and not blocked[pi, pj] and not segments_hit(exact, exact, blocked)[0]

    if escape is None and free_exactly(start[:2]):
        n_at = int(np.argmax(np.hypot(xy[:, 0] - xy[0, 0], xy[:, 1] - xy[0, 1]) > 1e-9)) or len(xy)
        path[:n_at, :2] = start[:2]
    target = tuple(float(v) for v in decomp.to_world(t_px))
    if status == "reached" and free_exactly(goal):
        n_at = int(np.argmax(np.hypot(xy[::-1, 0] - xy[-1, 0], xy[::-1, 1] - xy[-1, 1]) > 1e-9)) or len(xy)
        path[len(path) - n_at:, :2] = goal
        target = tuple(float(v) for v in goal)
    length = float(np.hypot(*np.diff(path[:, :2], axis=0).T).sum()) if len(path) > 1 else 0.0
    n_turns = int(np.count_nonzero((np.hypot(*np.diff(xy, axis=0).T) < 1e-9)))
    head = (f"Path of {length:.2f} m to the goal {_fmt(goal)}" if status == "reached"
            else f"Path of {length:.2f} m to the auxiliary point {_fmt(target)}")
    head += f" through {len(cells)} cells, {len(vias)} via-points ({method})"
    if n_straight:
        head += f"; {n_straight} leg(s) kept straight where the spline left free space"
    if n_turns:
        head += f"; {n_turns} in-place turn(s) (differential drive)"
    reason = " ".join(notes + [head + "."])
    return Plan(status, start_t, goal_t, target,
                decomp.to_world(np.asarray(vias, dtype=np.float64).reshape(-1, 2)),
                path, length, reason, cells, kap / res, decomp.to_world(poly),
                target if status == "auxiliary" else None, method, corridor)


def _pixels_of(px, blocked) -> list:
    """The pixels ``(i, j, q)`` a point (pixel coords) may be taken to lie in, with ``q`` the point as the
    path will use it there: the free pixels it touches, the one that owns it first (else the owner alone).

    The point is snapped to 1e-9 px like :func:`pipeline.decomposition.segments_hit`, which
    counts a point on a pixel edge in the pixel above / right of it; without the snap, a
    goal typed on a cell edge (0.1 m at 0.05 m cells) could be 1e-14 px inside a free pixel
    by round-off, pass as free, and then fail the path's collision check on the blocked
    pixel beyond the edge.  A point on an edge or corner touches the pixels on both sides;
    ``q`` is the point moved at least 1e-6 px inside its pixel, so that no round trip through
    world metres (``GridGeometry.world_to_index``) puts it in a neighbour.
    """
    p = np.round(np.asarray(px, dtype=np.float64).reshape(2), 9)
    H, W = blocked.shape
    i, j = int(math.floor(p[1])), int(math.floor(p[0]))

    def inside(a, b):
        q = p.copy()
        q[1] = min(max(q[1], a + 1e-6), a + 1 - 1e-6)
        q[0] = min(max(q[0], b + 1e-6), b + 1 - 1e-6)
        return a, b, q

    out = [inside(a, b) for a in ((i, i - 1) if p[1] == i else (i,)) for b in ((j, j - 1) if p[0] == j else (j,))
           if 0 <= a < H and 0 <= b < W and not blocked[a, b]]
    return out or [(i, j, p)]


def _linked_through_unknown(occ, unknown, s_ij, g_ij, radius_px) -> bool:
    """Whether the start and goal pixels are joined when unknown space is taken as passable: only known
    obstacles (``raw`` and not ``unknown``; steps and blocked borders are raw), widened by the robot
    radius, stand between them.  Then the goal, on known ground the map cannot reach yet, is a goal
    behind unseen ground, not behind a wall (the exploration's case: an auxiliary point toward it)."""
    from scipy import ndimage
    raw = getattr(occ, "raw", None)
    if raw is None or not np.asarray(unknown).any():
        return False
    known_obstacle = np.asarray(raw, dtype=bool) & ~np.asarray(unknown, dtype=bool)
    passable = ~within(distance_to(known_obstacle), radius_px) if known_obstacle.any() else \
        np.ones(known_obstacle.shape, bool)
    H, W = passable.shape
    si, sj = s_ij
    if not (0 <= si < H and 0 <= sj < W) or not passable[si, sj] or not passable[g_ij]:
        return False
    lab, _ = ndimage.label(passable)
    return bool(lab[si, sj] == lab[g_ij])


def _why_goal_blocked(occ, gi, gj, unknown, radius_px):
    """Why a known (not unknown) goal pixel is occupied: ``"obstacle"``, ``"unknown"`` or ``"cut_off"``.

    Uses the occupancy layers when the grid has them (``raw``, ``inflated``):
    free before hole filling -> ``"cut_off"``; no known raw-occupied pixel (raw
    and not unknown) within the robot radius -> it is occupied only because
    unknown space is that close -> ``"unknown"``; else ``"obstacle"``.
    """
    inflated = getattr(occ, "inflated", None)
    if inflated is not None and not bool(np.asarray(inflated)[gi, gj]):
        return "cut_off"
    raw = getattr(occ, "raw", None)
    if raw is None:
        return "obstacle"
    raw = np.asarray(raw, dtype=bool)
    if raw is np.asarray(occ.occupied) or not raw[gi, gj] and not unknown.any():
        return "obstacle"
    if raw[gi, gj] and not unknown[gi, gj]:
        return "obstacle"
    r = int(math.ceil(radius_px)) + 1
    H, W = raw.shape
    i0, i1, j0, j1 = max(gi - r, 0), min(gi + r + 1, H), max(gj - r, 0), min(gj + r + 1, W)
    ki, kj = np.nonzero(raw[i0:i1, j0:j1] & ~unknown[i0:i1, j0:j1])
    if ki.size and (np.hypot(ki + i0 - gi, kj + j0 - gj) <= radius_px + 1e-9).any():
        return "obstacle"
    return "unknown"


def _clamp_into(decomp, cell, p):
    """Move a point of a cell's pixels horizontally into the cell's safe trapezoid (pixel coords)."""
    x, y = float(p[0]), float(p[1])
    y = min(max(y, float(decomp.row0[cell])), float(decomp.row1[cell]) + 1.0)
    L, R = decomp.sides_at(cell, y)
    L, R = float(L) + _EPS, float(R) - _EPS
    if L > R:
        L = R = 0.5 * (L + R)
    return np.array([min(max(x, L), R), y])


def _lift_edge_legs(poly, blocked, h=0.25):
    """Legs running along a border line (a pixel edge) moved into the cell they cross.

    When a corridor enters and leaves a cell through borders on the same line
    (a U-turn), two consecutive path points lie on that pixel edge; the segment
    between them is inside the cell's safe trapezoid, but the exact rasterisation
    reports the pixels on the far side of the edge, which may be blocked.  Such
    a leg, when the pixels on either side of it hold a blocked one, gets a middle
    vertex ``h`` pixels off the line, on the side where both halves are free (the
    cell's side, by convexity of its trapezoid).
    """
    if len(poly) < 2:
        return poly
    d = np.diff(poly, axis=0)
    y = poly[:-1, 1]
    cand = np.nonzero((np.abs(d[:, 1]) < 1e-9) & (np.abs(y - np.round(y)) < 1e-9) & (np.abs(d[:, 0]) > 1e-9))[0]
    if cand.size == 0:
        return poly
    # either side of the line: the rasterisation counts a point on the edge in the pixel above it, so a
    # blocked pixel below was never seen, yet a sample on the edge lands in it after a round trip through
    # world metres (a UTM origin, or 4.3 / 0.1 = 42.999...)
    up = np.array([0.0, 1e-6])
    hit = (segments_hit(poly[cand] + up, poly[cand + 1] + up, blocked)
           | segments_hit(poly[cand] - up, poly[cand + 1] - up, blocked))
    out = list(poly)
    for k in cand[hit][::-1]:
        a, b = poly[k], poly[k + 1]
        for dy in (-h, h):
            q = np.array([0.5 * (a[0] + b[0]), a[1] + dy])
            if not segments_hit(np.stack([a, q]), np.stack([q, b]), blocked).any():
                out.insert(int(k) + 1, q)
                break
    return np.asarray(out)


def _shortcut(poly, blocked, k0=0):
    """The straight segment from vertex ``k0`` to the target when it touches no blocked pixel.

    The funnel path is the shortest inside the corridor the graph search chose;
    when that corridor bends although the target is in plain sight (the search's
    entry-point costs are estimates), the straight segment is shorter and safe
    (exact rasterisation).  Skipping only some corners gains little for its cost
    (measured on the planning benchmark: 0.3 % of length for twice the query time).
    """
    n = len(poly)
    if n - k0 < 3 or segments_hit(poly[k0], poly[n - 1], blocked)[0]:
        return poly
    return poly[list(range(k0 + 1)) + [n - 1]]


def _border_crossings(poly, labels):
    """Where a free polyline (pixel coordinates) crosses from one cell into another.

    Cells change only across the horizontal lines between rows (runs of one row
    are separated by blocked pixels), so every crossing of a line ``y = k`` is
    looked up in the labels just below and above it.

    Returns
    -------
    vias : list of (x, y)
        Crossing points, in order.
    cells : list of int
        Cells passed through, from the first vertex's cell (``len(vias) + 1``).
    """
    H, W = labels.shape
    p = np.asarray(poly, dtype=np.float64)
    r0 = int(np.clip(math.floor(p[0, 1]), 0, H - 1))
    c0 = int(np.clip(math.floor(p[0, 0]), 0, W - 1))
    if labels[r0, c0] < 0:
        return [], []
    if len(p) < 2:
        return [], [int(labels[r0, c0])]
    a, b = p[:-1], p[1:]
    fa, fb = np.floor(a[:, 1]).astype(np.int64), np.floor(b[:, 1]).astype(np.int64)
    up = fb >= fa
    n = np.abs(fb - fa)
    leg = np.repeat(np.arange(len(a)), n)
    k = np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)
    line = np.where(up[leg], fa[leg] + 1 + k, fa[leg] - k)      # y of each line crossed, in order
    dy = b[leg, 1] - a[leg, 1]
    x = a[leg, 0] + (b[leg, 0] - a[leg, 0]) * (line - a[leg, 1]) / np.where(dy == 0, 1.0, dy)
    jj = np.clip(np.floor(x).astype(np.int64), 0, W - 1)
    jl = np.clip(np.floor(x - 1e-7).astype(np.int64), 0, W - 1)
    lo = np.clip(line - 1, 0, H - 1)
    hi = np.clip(line, 0, H - 1)
    below = np.where(labels[lo, jj] >= 0, labels[lo, jj], labels[lo, jl])
    above = np.where(labels[hi, jj] >= 0, labels[hi, jj], labels[hi, jl])
    frm, to = np.where(up[leg], below, above), np.where(up[leg], above, below)
    cross = (frm != to) & (frm >= 0) & (to >= 0)
    vias = [(float(xx), float(yy)) for xx, yy in zip(x[cross], line[cross])]
    cells = [int(labels[r0, c0])] + to[cross].astype(int).tolist()
    return vias, cells


def _length(pts) -> float:
    return float(sum(math.dist(a, b) for a, b in zip(pts, pts[1:])))


def _free_segment(p, q, blocked) -> bool:
    """True when the straight segment p-q (pixel coords) touches no blocked pixel."""
    return not bool(segments_hit(np.asarray(p, dtype=np.float64), np.asarray(q, dtype=np.float64),
                                 blocked)[0])


def _dedupe(poly):
    keep = np.ones(len(poly), dtype=bool)
    keep[1:] = np.hypot(*np.diff(poly, axis=0).T) > 1e-9
    return poly[keep]
