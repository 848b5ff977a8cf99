"""Free space -> convex trapezoid cells + connectivity graph (a sweep-line decomposition).

Algorithm
---------
A boustrophedon / trapezoidal cell decomposition (Choset & Pignon, "Coverage path
planning: the boustrophedon cellular decomposition", 1997; the trapezoidal
decomposition of de Berg et al., *Computational Geometry*, ch. 6) adapted to a
raster, as the stereo local-planning method asks: the grid is scanned row by
row; wherever the pattern of free runs changes a new horizontal frontier starts
a new cell.  Identical-run merging gives mostly one-row cells on cluttered maps
(PLANNING_NOTES.md), so a run continues a cell while

1. it is the only run of its row overlapping the cell's last run, and that run
   is the only run of the previous row overlapping it (no split, no merge), and
2. the run's left ends ``a_r`` and right ends ``b_r`` stay *linear in the row*:
   a slope ``s`` exists with ``|a_r - a_r0 - s (r - r0)| <= tol_px`` for every
   row (likewise for ``b``), and ``|s| <= max_slope_px``.

Coordinates are *pixel coordinates*: ``x = column``, ``y = row``; pixel [r, c]
is the closed square ``[c, c+1] x [r, r+1]``; a point belongs to the pixel
``(floor(y), floor(x))``.  World coordinates are ``origin + resolution * (x, y)``.

What "convex cell" means here (and what the tests check)
-------------------------------------------------------
Every cell ``k`` (rows ``r0..r1``, one run ``[a_r, b_r]`` per row) carries a
*safe trapezoid* ``T_k = {(x, y): r0 <= y <= r1 + 1, L(y) <= x <= R(y)}`` with
straight sides ``L(y) = cL + sL (y - r0)`` and ``R(y) = cR + sR (y - r0)``.
``cL`` is the smallest offset with ``L(y) >= a_r`` on every row's whole
height ``[r, r+1]`` and ``cR`` the largest with ``R(y) <= b_r + 1``, so

* ``T_k`` is convex and lies inside the union of the cell's pixel squares: every
  straight segment between two points of ``T_k`` rasterises to pixels of cell
  ``k`` only (exact supercover), which is what makes a straight path segment
  from one border of a cell to another safe;
* ``T_k`` spans the whole height of the cell and has a width of at least
  ``min_width_px`` everywhere;
* the pixels of the cell are exactly the pixels of its runs; ``T_k`` misses only
  thin slivers along the staircase sides (at most ``|s|/2 + 2 tol_px`` wide).

Cells that would violate the width bound, and cells whose border with a
neighbour would keep less than ``min_portal_px`` of safe width, are split back
into one-row cells (a one-row cell's trapezoid is its whole run rectangle).

Graph
-----
Two cells are neighbours when a run of one and a run of the other lie in
consecutive rows with overlapping column intervals (4-connectivity: touching
corners do not connect).  With the rule above such a pair always meets at one
border only (the top row of the lower cell and the bottom row of the upper
cell).  Each edge stores that border: the horizontal line ``y`` between the two
rows and the x-interval of the overlap (world coordinates), plus the *portal*,
the part of the border inside both safe trapezoids, which the planner crosses.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from pipeline.grid import GridGeometry

__all__ = ["Cell", "Edge", "CellDecomposition", "decompose", "extract_runs"]


@dataclass(frozen=True)
class Cell:
    """One convex cell, for display and inspection.

    Attributes
    ----------
    id : int
        Cell id (the value in ``CellDecomposition.labels``).
    rows : tuple of int
        First and last grid row ``(r0, r1)``.
    polygon : ndarray of float64, shape (4, 2)
        Safe trapezoid in world metres, counter-clockwise: bottom-left,
        bottom-right, top-right, top-left.
    n_pixels : int
        Free pixels labelled with this cell.
    """

    id: int
    rows: tuple[int, int]
    polygon: np.ndarray
    n_pixels: int


@dataclass(frozen=True)
class Edge:
    """A border between two cells.

    Attributes
    ----------
    a, b : int
        Lower cell (rows below ``y``) and upper cell.
    segment : ndarray of float64, shape (2, 2)
        The shared border, world metres: ``[[x0, y], [x1, y]]`` (the overlap of
        the two runs on the line between their rows).
    portal : ndarray of float64, shape (2, 2)
        The part of ``segment`` inside both cells' safe trapezoids.
    """

    a: int
    b: int
    segment: np.ndarray
    portal: np.ndarray


@dataclass(frozen=True, eq=False)
class CellDecomposition:
    """Convex cells covering the free pixels, and their connectivity graph.

    All per-cell arrays have length ``n_cells``; geometry in *pixel
    coordinates* (``x`` = column, ``y`` = row; see the module docstring).

    Attributes
    ----------
    geometry : GridGeometry
        The grid decomposed, shape ``(H, W)``.
    labels : ndarray of int32, shape (H, W)
        Cell id of each free pixel, -1 elsewhere.
    row0, row1 : ndarray of int32, shape (n_cells,)
        First and last row of each cell.
    left_c, left_s, right_c, right_s : ndarray of float64, shape (n_cells,)
        Safe trapezoid sides ``L(y) = left_c + left_s (y - row0)``,
        ``R(y) = right_c + right_s (y - row0)``, pixel units.
    n_pixels : ndarray of int64, shape (n_cells,)
        Free pixels per cell.
    edge_a, edge_b : ndarray of int32, shape (n_edges,)
        Lower and upper cell of each border (``edge_a < edge_b`` is not implied).
    edge_y : ndarray of int32, shape (n_edges,)
        The border line (pixel ``y``, the first row of ``edge_b``).
    edge_x0, edge_x1 : ndarray of float64, shape (n_edges,)
        Overlap of the two runs, pixel ``x`` (``x1 - x0 >= 1``).
    portal_x0, portal_x1 : ndarray of float64, shape (n_edges,)
        Part of the border inside both safe trapezoids, pixel ``x``.
    n_split : int
        Cells that were split back into one-row cells by the width rules.
    """

    geometry: GridGeometry
    labels: np.ndarray
    row0: np.ndarray
    row1: np.ndarray
    left_c: np.ndarray
    left_s: np.ndarray
    right_c: np.ndarray
    right_s: np.ndarray
    n_pixels: np.ndarray
    edge_a: np.ndarray
    edge_b: np.ndarray
    edge_y: np.ndarray
    edge_x0: np.ndarray
    edge_x1: np.ndarray
    portal_x0: np.ndarray
    portal_x1: np.ndarray
    n_split: int = 0
    params: dict = field(default_factory=dict)

    # ------------------------------------------------------------- sizes
    @property
    def n_cells(self) -> int:
        return int(self.row0.shape[0])

    @property
    def n_edges(self) -> int:
        return int(self.edge_a.shape[0])

    # ---------------------------------------------------------- geometry
    def to_world(self, xy_px) -> np.ndarray:
        """Pixel coordinates (..., 2) -> world metres (..., 2), float64."""
        xy = np.asarray(xy_px, dtype=np.float64)
        g = self.geometry
        return np.asarray(g.origin_xy) + g.resolution_m * xy

    def to_pixel(self, xy_world) -> np.ndarray:
        """World metres (..., 2) -> pixel coordinates (..., 2), float64 (:meth:`GridGeometry.to_pixel`: a point
        on a pixel edge up to its coordinates' round-off is put on it)."""
        return self.geometry.to_pixel(xy_world)

    def sides_at(self, cell, y_px):
        """Safe x-interval ``(L(y), R(y))`` of cells at pixel rows ``y`` (broadcasting)."""
        cell = np.asarray(cell)
        dy = np.asarray(y_px, dtype=np.float64) - self.row0[cell]
        return self.left_c[cell] + self.left_s[cell] * dy, self.right_c[cell] + self.right_s[cell] * dy

    def polygon_px(self, k: int) -> np.ndarray:
        """Safe trapezoid of cell ``k``, pixel coordinates, (4, 2) counter-clockwise."""
        y0, y1 = float(self.row0[k]), float(self.row1[k] + 1)
        l0, r0 = self.sides_at(k, y0)
        l1, r1 = self.sides_at(k, y1)
        return np.array([[l0, y0], [r0, y0], [r1, y1], [l1, y1]], dtype=np.float64)

    def polygon(self, k: int) -> np.ndarray:
        """Safe trapezoid of cell ``k`` in world metres, (4, 2) counter-clockwise."""
        return self.to_world(self.polygon_px(k))

    def polygons(self) -> np.ndarray:
        """All safe trapezoids in world metres, float64 (n_cells, 4, 2)."""
        y0 = self.row0.astype(np.float64)
        y1 = self.row1.astype(np.float64) + 1
        idx = np.arange(self.n_cells)
        l0, r0 = self.sides_at(idx, y0)
        l1, r1 = self.sides_at(idx, y1)
        px = np.stack([np.stack([l0, y0], -1), np.stack([r0, y0], -1),
                       np.stack([r1, y1], -1), np.stack([l1, y1], -1)], axis=1)
        return self.to_world(px)

    @cached_property
    def cells(self) -> list[Cell]:
        """Every cell as a :class:`Cell` (built on first use)."""
        polys = self.polygons()
        return [Cell(k, (int(self.row0[k]), int(self.row1[k])), polys[k], int(self.n_pixels[k]))
                for k in range(self.n_cells)]

    @cached_property
    def edges(self) -> list[Edge]:
        """Every border as an :class:`Edge` (built on first use), world metres."""
        out = []
        for e in range(self.n_edges):
            y = float(self.edge_y[e])
            seg = self.to_world([[self.edge_x0[e], y], [self.edge_x1[e], y]])
            por = self.to_world([[self.portal_x0[e], y], [self.portal_x1[e], y]])
            out.append(Edge(int(self.edge_a[e]), int(self.edge_b[e]), seg, por))
        return out

    def edge_segments(self) -> np.ndarray:
        """Shared borders in world metres, float64 (n_edges, 2, 2)."""
        y = self.edge_y.astype(np.float64)
        px = np.stack([np.stack([self.edge_x0, y], -1), np.stack([self.edge_x1, y], -1)], axis=1)
        return self.to_world(px)

    def centroids(self) -> np.ndarray:
        """Centre of each safe trapezoid (mean of its corners), world metres (n_cells, 2)."""
        return self.polygons().mean(axis=1)

    # ------------------------------------------------------------- graph
    @cached_property
    def _adjacency(self):
        n = self.n_cells
        a = np.concatenate([self.edge_a, self.edge_b]).astype(np.int64)
        b = np.concatenate([self.edge_b, self.edge_a]).astype(np.int64)
        e = np.concatenate([np.arange(self.n_edges), np.arange(self.n_edges)])
        order = np.argsort(a, kind="stable")
        indptr = np.zeros(n + 1, dtype=np.int64)
        np.cumsum(np.bincount(a, minlength=n), out=indptr[1:])
        return indptr, b[order], e[order]

    def neighbours(self, cell_id: int) -> list[int]:
        """Ids of the cells sharing a border with ``cell_id``."""
        indptr, nb, _ = self._adjacency
        return nb[indptr[cell_id]:indptr[cell_id + 1]].tolist()

    def incident_edges(self, cell_id: int) -> list[int]:
        """Indices of the edges of ``cell_id`` (same order as :meth:`neighbours`)."""
        indptr, _, ed = self._adjacency
        return ed[indptr[cell_id]:indptr[cell_id + 1]].tolist()

    @cached_property
    def adjacency_lists(self):
        """``(indptr, neighbour, edge)`` as Python lists, for graph searches."""
        indptr, nb, ed = self._adjacency
        return indptr.tolist(), nb.tolist(), ed.tolist()

    @cached_property
    def components(self) -> np.ndarray:
        """Connected-component id of each cell, int32 (n_cells,)."""
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import connected_components
        n = self.n_cells
        if n == 0:
            return np.zeros(0, dtype=np.int32)
        m = coo_matrix((np.ones(self.n_edges), (self.edge_a, self.edge_b)), shape=(n, n))
        _, lab = connected_components(m, directed=False)
        return lab.astype(np.int32)

    def cell_at(self, xy_world) -> np.ndarray:
        """Cell id under world points (..., 2); -1 outside the grid or on non-free pixels."""
        i, j = self.geometry.world_to_index(xy_world)
        inside = self.geometry.contains(i, j)
        out = np.full(np.shape(i), -1, dtype=np.int32)
        out[inside] = self.labels[i[inside], j[inside]]
        return out


# ------------------------------------------------------------------ runs
def extract_runs(free: np.ndarray):
    """Maximal horizontal runs of True, row-major order.

    Parameters
    ----------
    free : ndarray of bool, shape (H, W)

    Returns
    -------
    row, a, b : ndarray of int64, shape (n_runs,)
        Row and first/last column (inclusive) of each run, sorted by row then column.
    """
    free = np.asarray(free, dtype=bool)
    H, W = free.shape
    pad = np.zeros((H, W + 2), dtype=np.int8)
    pad[:, 1:-1] = free
    d = np.diff(pad, axis=1)
    rs, a = np.nonzero(d == 1)
    re, e = np.nonzero(d == -1)
    return rs.astype(np.int64), a.astype(np.int64), (e - 1).astype(np.int64)


def _overlap_pairs(row, a, b, W):
    """All pairs (i, j) of runs in rows r-1 and r with overlapping columns (vectorised).

    Runs are keyed ``row * K + column`` (``K > W``) so one global ``searchsorted``
    finds, for each run ``j``, the runs of the previous row that overlap it.
    """
    K = W + 2
    ka = row * K + a
    kb = row * K + b
    q0 = (row - 1) * K + a
    q1 = (row - 1) * K + b
    lo = np.searchsorted(kb, q0, "left")     # first run with key(b) >= (r-1, a_j)
    hi = np.searchsorted(ka, q1, "right")    # runs with key(a) <= (r-1, b_j)
    cnt = np.maximum(hi - lo, 0)
    tot = int(cnt.sum())
    if tot == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    j = np.repeat(np.arange(row.shape[0]), cnt)
    off = np.arange(tot) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    return np.repeat(lo, cnt) + off, j


# ------------------------------------------------------------- the sweep
def decompose(free, geometry: GridGeometry, *, tol_px: float = 1.0, max_slope_px: float = 2.0,
              min_width_px: float = 0.5, min_portal_px: float = 0.5) -> CellDecomposition:
    """Decompose free pixels into convex trapezoid cells and build their graph.

    Parameters
    ----------
    free : ndarray of bool, shape (H, W)
        True where the robot centre may be (e.g. ``~occupancy.occupied``).
    geometry : GridGeometry
        Geometry of ``free``.
    tol_px : float
        Largest deviation of a cell's run ends from a straight line through its
        first run's ends, pixels.
    max_slope_px : float
        Steepest side of a multi-row cell, columns per row.
    min_width_px : float
        Narrowest safe trapezoid allowed (else the cell is split into rows), pixels.
    min_portal_px : float
        Narrowest safe portal allowed on a border (else both cells are split), pixels.

    Returns
    -------
    CellDecomposition
    """
    free = np.asarray(free)
    if free.dtype != bool and np.issubdtype(free.dtype, np.floating) and np.isnan(free).any():
        raise ValueError("free holds NaN, which would count as free (give a bool mask)")
    free = free.astype(bool, copy=False)
    if free.ndim != 2:
        raise ValueError(f"free must be 2-D, got shape {free.shape}")
    if tuple(free.shape) != tuple(geometry.shape):
        raise ValueError(f"free has shape {free.shape} but geometry has {geometry.shape}")
    H, W = free.shape
    row, a, b = extract_runs(free)
    n_runs = row.shape[0]
    pi, pj = _overlap_pairs(row, a, b, W)

    # unique-continuation candidates: run j's only overlap is i, and i's only overlap is j
    cnt_up = np.bincount(pi, minlength=n_runs)      # overlaps of run i in the next row
    cnt_dn = np.bincount(pj, minlength=n_runs)      # overlaps of run j in the previous row
    one = (cnt_up[pi] == 1) & (cnt_dn[pj] == 1)
    cont_prev = np.full(n_runs, -1, dtype=np.int64)
    cont_prev[pj[one]] = pi[one]

    # sweep: loop over runs (not pixels) with the slope-interval test
    cell_of = np.empty(n_runs, dtype=np.int64)
    cp = cont_prev.tolist()
    al, bl, rl = a.tolist(), b.tolist(), row.tolist()
    c_r0, c_a0, c_b0 = [], [], []
    c_llo, c_lhi, c_rlo, c_rhi = [], [], [], []
    cell_list = [0] * n_runs
    tol, smax = float(tol_px), float(max_slope_px)
    for k in range(n_runs):
        p = cp[k]
        if p >= 0:
            c = cell_list[p]
            dr = rl[k] - c_r0[c]
            da = al[k] - c_a0[c]
            db = bl[k] - c_b0[c]
            llo = max(c_llo[c], (da - tol) / dr)
            lhi = min(c_lhi[c], (da + tol) / dr)
            if llo <= lhi:
                rlo = max(c_rlo[c], (db - tol) / dr)
                rhi = min(c_rhi[c], (db + tol) / dr)
                if rlo <= rhi:
                    c_llo[c], c_lhi[c], c_rlo[c], c_rhi[c] = llo, lhi, rlo, rhi
                    cell_list[k] = c
                    continue
        c = len(c_r0)
        c_r0.append(rl[k]); c_a0.append(al[k]); c_b0.append(bl[k])
        c_llo.append(-smax); c_lhi.append(smax); c_rlo.append(-smax); c_rhi.append(smax)
        cell_list[k] = c
    cell_of[:] = cell_list
    sl = 0.5 * (np.asarray(c_llo) + np.asarray(c_lhi)) if c_r0 else np.zeros(0)
    sr = 0.5 * (np.asarray(c_rlo) + np.asarray(c_rhi)) if c_r0 else np.zeros(0)

    n_split = 0
    while True:
        geo = _cell_geometry(cell_of, row, a, b, sl, sr)
        bad = _bad_cells(geo, cell_of, row, a, b, pi, pj, sl, sr, min_width_px, min_portal_px)
        if not bad.any():
            break
        n_split += int(bad.sum())
        cell_of, sl, sr = _split_rows(cell_of, bad, sl, sr)

    r0, r1, cl, cr, npx, _ = geo
    labels = np.full((H, W), -1, dtype=np.int32)
    if n_runs:
        starts = np.zeros(H * W + 1, dtype=np.int64)
        flat_start = row * W + a
        starts[flat_start] = 1
        run_id = np.cumsum(starts[:-1]) - 1
        fr = free.ravel()
        labels.ravel()[fr] = cell_of[run_id[fr]].astype(np.int32)

    # edges: touching run pairs in different cells (one border per cell pair)
    ca, cb = cell_of[pi], cell_of[pj]
    diff = ca != cb
    ei, ej = pi[diff], pj[diff]
    ea, eb = ca[diff], cb[diff]
    ey = row[ej]
    ex0 = np.maximum(a[ei], a[ej]).astype(np.float64)
    ex1 = (np.minimum(b[ei], b[ej]) + 1).astype(np.float64)
    la, ra = _sides(ea, ey, r0, cl, sl, cr, sr)
    lb, rb = _sides(eb, ey, r0, cl, sl, cr, sr)
    px0 = np.maximum(np.maximum(la, lb), ex0)
    px1 = np.minimum(np.minimum(ra, rb), ex1)
    return CellDecomposition(
        geometry=geometry, labels=labels,
        row0=r0.astype(np.int32), row1=r1.astype(np.int32),
        left_c=cl, left_s=sl.astype(np.float64), right_c=cr, right_s=sr.astype(np.float64),
        n_pixels=npx, edge_a=ea.astype(np.int32), edge_b=eb.astype(np.int32), edge_y=ey.astype(np.int32),
        edge_x0=ex0, edge_x1=ex1, portal_x0=px0, portal_x1=px1, n_split=n_split,
        params=dict(tol_px=tol_px, max_slope_px=max_slope_px, min_width_px=min_width_px,
                    min_portal_px=min_portal_px))


def _sides(cell, y, r0, cl, sl, cr, sr):
    dy = y - r0[cell]
    return cl[cell] + sl[cell] * dy, cr[cell] + sr[cell] * dy


def _cell_geometry(cell_of, row, a, b, sl, sr):
    """Rows, safe offsets and pixel counts per cell (vectorised over runs)."""
    n = sl.shape[0]
    if n == 0:
        z = np.zeros(0)
        return z.astype(np.int64), z.astype(np.int64), z, z, z.astype(np.int64), z
    r0 = np.full(n, np.iinfo(np.int64).max, dtype=np.int64)
    np.minimum.at(r0, cell_of, row)
    r1 = np.full(n, -1, dtype=np.int64)
    np.maximum.at(r1, cell_of, row)
    k = (row - r0[cell_of]).astype(np.float64)
    s_l = sl[cell_of]
    s_r = sr[cell_of]
    vl = a - s_l * k + np.maximum(0.0, -s_l)
    vr = b + 1 - s_r * k - np.maximum(0.0, s_r)
    cl = np.full(n, -np.inf)
    np.maximum.at(cl, cell_of, vl)
    cr = np.full(n, np.inf)
    np.minimum.at(cr, cell_of, vr)
    npx = np.bincount(cell_of, weights=(b - a + 1), minlength=n).astype(np.int64)
    h = (r1 - r0 + 1).astype(np.float64)
    w0 = cr - cl
    w1 = w0 + (sr - sl) * h
    return r0, r1, cl, cr, npx, np.minimum(w0, w1)


def _bad_cells(geo, cell_of, row, a, b, pi, pj, sl, sr, min_width, min_portal):
    """Multi-row cells too narrow somewhere, or on a border with too little safe portal."""
    r0, r1, cl, cr, npx, wmin = geo
    multi = r1 > r0
    bad = multi & (wmin < min_width)
    ca, cb = cell_of[pi], cell_of[pj]
    diff = ca != cb
    if diff.any():
        ei, ej = pi[diff], pj[diff]
        ea, eb = ca[diff], cb[diff]
        ey = row[ej]
        la, ra = _sides(ea, ey, r0, cl, sl, cr, sr)
        lb, rb = _sides(eb, ey, r0, cl, sl, cr, sr)
        ex0 = np.maximum(a[ei], a[ej])
        ex1 = np.minimum(b[ei], b[ej]) + 1
        w = np.minimum(np.minimum(ra, rb), ex1) - np.maximum(np.maximum(la, lb), ex0)
        narrow = w < min(min_portal, 1.0)
        bad[ea[narrow & multi[ea]]] = True
        bad[eb[narrow & multi[eb]]] = True
    return bad


def _split_rows(cell_of, bad, sl, sr):
    """Give every run of a bad cell its own one-row cell (slopes 0)."""
    n = sl.shape[0]
    in_bad = bad[cell_of]
    n_new = int(in_bad.sum())
    keep = ~bad
    remap = np.full(n, -1, dtype=np.int64)
    remap[keep] = np.arange(int(keep.sum()))
    new = remap[cell_of]
    base = int(keep.sum())
    new[in_bad] = base + np.arange(n_new)
    sl2 = np.concatenate([sl[keep], np.zeros(n_new)])
    sr2 = np.concatenate([sr[keep], np.zeros(n_new)])
    return new, sl2, sr2


# ------------------------------------------------------------- rasterising
def segment_pixels(p0, p1):
    """Exact supercover of straight segments on the pixel lattice (vectorised).

    Each segment is cut into pieces with ``|dx|, |dy| <= 1``; on every piece the
    parameters where it crosses a grid line are found, and the pixels of the end
    points, of the crossing points and of the mid-points between consecutive
    crossings are reported (``floor`` convention).  Every pixel whose interior
    the segment enters is reported; a segment through a pixel corner also
    reports the pixel above-right of the corner, so squeezing diagonally
    between two corner-touching pixels is never missed.  A segment lying on a
    pixel edge is reported on the pixel above (or right of) that edge.

    Parameters
    ----------
    p0, p1 : array_like of float, shape (N, 2)
        Segment end points in pixel coordinates ``(x = column, y = row)``.

    Returns
    -------
    seg, i, j : ndarray of int64, shape (P,)
        Segment index, row and column of each touched pixel (with repeats).
    """
    # snap to 1e-9 px so that points on a pixel edge (borders lie on edges) do not
    # flip to the other side by round-off of a world <-> pixel conversion
    p0 = np.round(np.asarray(p0, dtype=np.float64).reshape(-1, 2), 9)
    p1 = np.round(np.asarray(p1, dtype=np.float64).reshape(-1, 2), 9)
    d = p1 - p0
    n_sub = np.maximum(np.ceil(np.abs(d).max(axis=1)), 1).astype(np.int64)
    seg = np.repeat(np.arange(p0.shape[0]), n_sub)
    k = np.arange(int(n_sub.sum())) - np.repeat(np.cumsum(n_sub) - n_sub, n_sub)
    f0 = (k / n_sub[seg])[:, None]
    f1 = ((k + 1) / n_sub[seg])[:, None]
    a = p0[seg] + f0 * d[seg]
    b = np.where(((k + 1) == n_sub[seg])[:, None], p1[seg], p0[seg] + f1 * d[seg])
    db = b - a
    lo = np.minimum(a, b)
    hi = np.maximum(a, b)
    kk = np.floor(lo) + 1.0                       # the only grid line strictly inside, if any
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(kk < hi, (kk - a) / db, 1.0)  # (M, 2): crossing of an x line, a y line
    t = np.clip(np.nan_to_num(t, nan=1.0), 0.0, 1.0)
    t.sort(axis=1)
    ts = np.concatenate([np.zeros((t.shape[0], 1)), t, np.ones((t.shape[0], 1))], axis=1)  # (M,4)
    mids = 0.5 * (ts[:, 1:] + ts[:, :-1])                                                  # (M,3)
    allt = np.concatenate([ts, mids], axis=1)                                               # (M,7)
    pts = a[:, None, :] + allt[:, :, None] * db[:, None, :]
    pts[:, 0] = a
    pts[:, 3] = b
    jj = np.floor(pts[..., 0]).astype(np.int64).ravel()
    ii = np.floor(pts[..., 1]).astype(np.int64).ravel()
    return np.repeat(seg, allt.shape[1]), ii, jj


def segments_hit(p0, p1, blocked) -> np.ndarray:
    """Which segments touch a blocked pixel or leave the grid.

    Parameters
    ----------
    p0, p1 : array_like of float, shape (N, 2)
        Pixel coordinates ``(x, y)``.
    blocked : ndarray of bool, shape (H, W)

    Returns
    -------
    ndarray of bool, shape (N,)
    """
    p0 = np.asarray(p0, dtype=np.float64).reshape(-1, 2)
    n = p0.shape[0]
    if n == 0:
        return np.zeros(0, dtype=bool)
    seg, i, j = segment_pixels(p0, p1)
    H, W = blocked.shape
    inside = (i >= 0) & (i < H) & (j >= 0) & (j < W)
    hit = ~inside
    hit[inside] = blocked[i[inside], j[inside]]
    out = np.zeros(n, dtype=bool)
    out[seg[hit]] = True
    return out
