"""Terrain analysis: the elevation map cut into a *chessboard* of classified cells.

Method
------
The chessboard of the stereo-vision local path planner (elevation map ->
chessboard -> occupancy grid -> convex cells -> via-points): the map is cut into
square cells of ``terrain.cell_size_m``; each cell gets a least-squares
best-fit plane ``z = a*x + b*y + c`` (world metres) of its known heights, the
plane's slope, the largest distance of a height from the plane, the fraction
of known map cells and a veridicity.  Two traversability tests and one
fidelity test then give one of five classes (CONTRACTS.md, ``chessboard.npz``):

====  ===================  ======  ===========================================
cls   TerrainClass         colour  meaning
====  ===================  ======  ===========================================
0     UNKNOWN                      too few known heights to fit a plane
1     FREE_GOOD            green   passes both tests, measures good
2     OBSTACLE_GOOD        red     obstacle or too steep, measures good
3     FREE_POOR            blue    passes both tests, measures poor
4     OCCUPIED_POOR        yellow  obstacle or too steep, measures poor
====  ===================  ======  ===========================================

Tests (all per cell):

* **Known**: ``known_fraction >= terrain.min_known_fraction`` and the known
  points determine a plane (at least three, not collinear); else UNKNOWN.
* **Obstacle test**: some known height lies ``terrain.h_max_m`` or more from
  the fitted plane (``residual_max_m >= h_max_m``).
* **Slope test**: the plane is steeper than ``terrain.max_slope_deg``.
* **Fidelity**: the cell's ``veridicity`` -- the *mean veridicity of its known
  map cells* (unknown map cells do not dilute it: they are accounted for by
  ``known_fraction`` and the UNKNOWN class) -- reaches
  ``terrain.min_veridicity``; else the measures are poor.

At a threshold: a residual within the float32 rounding of the cell's heights
(``2**-22 * max |z|``) of h_max reaches it, and the slope and veridicity are
compared as ``chessboard.npz`` stores them (float32), so the saved layers give
the same classes.

Robust plane ("obstacle bands wider than the obstacle", PLANNING_NOTES.md)
--------------------------------------------------------------------------
A plain least-squares plane through a cell holding a box edge tilts toward
the box: the residual then under-states the box (a 0.2 m box over half a
0.2 m cell leaves every residual under 0.06 m and turns the cell into a 55 deg
"ramp"; a 0.15 m box in a chequer pattern leaves a level plane at 0.075 m and
residuals of 0.075 m) and the plane no longer represents the ground.  With
``terrain.robust_fit`` (default) the plane is fitted to the *lower part* of the
cell instead (a positive obstacle is what sticks up from the ground): starting
from the level plane through the cell's lowest known height, the plane is
refitted ``ROBUST_ITERATIONS`` times to the points lying less than
``h_max_m / 2`` above the current plane.  A true plane (ramp) is recovered
exactly, because any non-collinear subset of a plane gives that plane, and
the later iterations take back all its points.  When the lower part is
degenerate (fewer than three points, or all on one line), the plane is the
plain least-squares plane if every point lies within ``h_max_m / 2`` of it
(a steep ramp whose lowest band is one row), else the level plane through
the lower part's mean height (one line of ground beside a box).  The final residual
is then measured over *all* known points, so it is the obstacle's height
above the ground plane.  Side effect, documented: in a ditch covering most of
a cell the plane follows the ditch floor and the rim is what exceeds h_max;
the cell is an obstacle either way.

Because the plane is the ground, the chessboard also records *which* map
cells make a cell an obstacle (``obstacle_points``, fine grid): the occupancy
grid can mark only those (``terrain.obstacle_footprint = "points"``) instead
of the whole cell, which keeps the band around a box no wider than the box
plus the inflation radius.

Grid alignment
--------------
Cells are aligned to world multiples of ``cell_size_m`` (chessboard origin =
``floor(map origin / cell_size) * cell_size``); the map is padded with unknown
(NaN) map cells so that it fills whole cells.  ``fine_geometry`` is that
padded map-resolution grid; the occupancy grid uses it.

Numerics: one compiled pass (numba) over the chessboard cells, each cell's
points read in place from the map; in-cell offsets are expressed in cell units,
centred on the cell centre, which keeps the 3x3 normal equations well
conditioned, and they are solved by Cramer's rule.  Degenerate cells (fewer
than three points or collinear points: normalised determinant below
``_DET_EPS``) are not solved and stay UNKNOWN.  On the map at the end of a
simulated 100 m drive (364 x 2144 map cells; ``scripts/make_long_drive.py``,
``scripts/bench_analysis.py``) this takes 17-19 ms where the batched numpy
version it replaced took 126-131 ms on the same map, run alternately, with
identical classes.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum
from pathlib import Path

import numba
import numpy as np

from pipeline.errors import InputError
from pipeline.grid import GridGeometry
from pipeline.params import TerrainParams

#: Refits of the plane to the lower part of the cell (``terrain.robust_fit``).
ROBUST_ITERATIONS = 3
#: A point more than this fraction of h_max above the plane is left out of the refit.
ROBUST_EXCLUDE_FRACTION = 0.5
#: Normalised determinant det(A)/n^3 below which a cell's points do not determine a plane.
_DET_EPS = 1e-9


class TerrainClass(IntEnum):
    """Chessboard cell classes, numbered exactly as ``chessboard.npz`` ``cls``."""

    UNKNOWN = 0
    FREE_GOOD = 1        # green
    OBSTACLE_GOOD = 2    # red
    FREE_POOR = 3        # blue
    OCCUPIED_POOR = 4    # yellow


#: Display colours (RGB 0..255) of the classes, for viewers.
CLASS_COLORS = {
    TerrainClass.UNKNOWN: (128, 128, 128),
    TerrainClass.FREE_GOOD: (40, 180, 60),
    TerrainClass.OBSTACLE_GOOD: (220, 40, 40),
    TerrainClass.FREE_POOR: (50, 90, 230),
    TerrainClass.OCCUPIED_POOR: (235, 200, 30),
}


@dataclass(frozen=True, eq=False)
class Chessboard:
    """Classified cells of an elevation map (one geometry, many layers).

    Attributes
    ----------
    geometry : GridGeometry
        Coarse grid, ``resolution_m == cell_size_m``, origin at world multiples
        of ``cell_size_m``; shape ``(h, w)``.
    cls : ndarray of uint8, shape (h, w)
        :class:`TerrainClass` of every cell.
    plane : ndarray of float64, shape (h, w, 3)
        ``a, b, c`` of ``z = a*x + b*y + c`` (world metres); NaN for UNKNOWN.  Float64: with
        large world coordinates (UTM-style poses) a float32 ``a`` or ``b`` times ``x`` is off by
        millimetres (``chessboard.npz`` stores float32, as the contract says).
    slope_deg : ndarray of float32, shape (h, w)
        Plane inclination, degrees; NaN for UNKNOWN.
    residual_max_m : ndarray of float32, shape (h, w)
        Largest ``|z - plane|`` over the cell's known heights, metres; NaN for UNKNOWN.
    known_fraction : ndarray of float32, shape (h, w)
        Fraction (0..1) of the cell's map cells with a known height (padding counts as unknown).
    veridicity : ndarray of float32, shape (h, w)
        Mean veridicity (0..1) of the cell's known map cells; NaN where none is known.
    obstacle, too_steep, good : ndarray of bool, shape (h, w)
        Obstacle test failed / slope test failed / measures good (all False for UNKNOWN).
    fitted : ndarray of bool, shape (h, w)
        The known points determine a plane.
    fine_geometry : GridGeometry
        The padded map-resolution grid covering the chessboard exactly,
        shape ``(h*k, w*k)`` with ``k = cell_size_m / map resolution``.
    residual : ndarray of float32, shape (h*k, w*k)
        Signed ``z - plane`` of every map cell against its own cell's plane, metres; NaN unknown.
    obstacle_points : ndarray of bool, shape (h*k, w*k)
        Known map cells of obstacle cells lying ``h_max_m`` or more from the plane.
    params : TerrainParams
        The thresholds used (for :meth:`explain`).
    """

    geometry: GridGeometry
    cls: np.ndarray
    plane: np.ndarray
    slope_deg: np.ndarray
    residual_max_m: np.ndarray
    known_fraction: np.ndarray
    veridicity: np.ndarray
    obstacle: np.ndarray
    too_steep: np.ndarray
    good: np.ndarray
    fitted: np.ndarray = None
    fine_geometry: GridGeometry = None
    residual: np.ndarray = None
    obstacle_points: np.ndarray = None
    params: TerrainParams = field(default_factory=TerrainParams)

    # ---------------------------------------------------------------- helpers
    @property
    def cell_factor(self) -> int:
        """Map cells along one edge of a chessboard cell."""
        if self.fine_geometry is None:
            return 1
        return int(round(self.geometry.resolution_m / self.fine_geometry.resolution_m))

    def map_heights(self) -> np.ndarray:
        """float64 (h*k, w*k): every known map cell's height, its cell's plane plus its residual
        (NaN where the cell is unknown, or everywhere without residuals)."""
        h, w = self.cls.shape
        k = self.cell_factor
        if self.residual is None:
            return np.full((h * k, w * k), np.nan)
        fg = self.fine_geometry if self.fine_geometry is not None else self.geometry
        X = (fg.origin_xy[0] + (np.arange(w * k) + 0.5) * fg.resolution_m).reshape(1, 1, w, k)
        Y = (fg.origin_xy[1] + (np.arange(h * k) + 0.5) * fg.resolution_m).reshape(h, k, 1, 1)
        pl = np.nan_to_num(np.asarray(self.plane, dtype=np.float64), nan=0.0)[:, None, :, None, :]
        r = np.asarray(self.residual, dtype=np.float64).reshape(h, k, w, k)   # (cell row, row in it, ...)
        return (r + pl[..., 0] * X + pl[..., 1] * Y + pl[..., 2]).reshape(h * k, w * k)

    @property
    def occupied(self) -> np.ndarray:
        """bool (h, w): obstacle or too steep (classes 2 and 4)."""
        return (self.cls == TerrainClass.OBSTACLE_GOOD) | (self.cls == TerrainClass.OCCUPIED_POOR)

    def height_at(self, xy) -> np.ndarray:
        """Plane height of the cell containing each world point.

        Parameters
        ----------
        xy : array_like, shape (..., 2)
            World x, y, metres.

        Returns
        -------
        ndarray of float64, shape (...)
            ``a*x + b*y + c`` of the containing cell; NaN outside or UNKNOWN.
        """
        xy = np.asarray(xy, dtype=np.float64)
        i, j = self.geometry.world_to_index(xy)
        inside = self.geometry.contains(i, j)
        ic = np.clip(i, 0, max(self.geometry.rows - 1, 0))
        jc = np.clip(j, 0, max(self.geometry.cols - 1, 0))
        if self.geometry.rows == 0 or self.geometry.cols == 0:
            return np.full(xy.shape[:-1], np.nan)
        p = self.plane[ic, jc].astype(np.float64)
        z = p[..., 0] * xy[..., 0] + p[..., 1] * xy[..., 1] + p[..., 2]
        return np.where(inside, z, np.nan)

    # -------------------------------------------------------------- contract
    def save_npz(self, path) -> None:
        """Write ``chessboard.npz`` (CONTRACTS.md).

        Fields: ``cls`` uint8 (h, w); ``plane`` float32 (h, w, 3); ``slope_deg``
        float32 (h, w); ``origin_xy`` float64 (2,); ``cell_size_m`` float64;
        optional extras ``residual_max_m``, ``known_fraction``, ``veridicity``
        float32 (h, w).  Every float layer is NaN on UNKNOWN cells (the contract's
        "unknown is NaN"; in memory ``known_fraction`` and ``veridicity`` keep their
        values there, which say why the cell is unknown).
        """
        unknown = self.cls == TerrainClass.UNKNOWN
        np.savez_compressed(
            Path(path),
            cls=self.cls.astype(np.uint8),
            plane=self.plane.astype(np.float32),
            slope_deg=self.slope_deg.astype(np.float32),
            residual_max_m=self.residual_max_m.astype(np.float32),
            known_fraction=np.where(unknown, np.nan, self.known_fraction).astype(np.float32),
            veridicity=np.where(unknown, np.nan, self.veridicity).astype(np.float32),
            **self.geometry.to_npz_fields("cell_size_m"),
        )

    # -------------------------------------------------------------- inspector
    def explain(self, i: int, j: int) -> str:
        """One sentence saying why cell ``[i, j]`` got its class, with the numbers.

        Raises
        ------
        InputError
            When ``(i, j)`` lies outside the chessboard.
        """
        i, j = int(i), int(j)
        if not bool(self.geometry.contains(i, j)):
            raise InputError("chessboard", f"cell ({i}, {j})",
                             f"outside the chessboard of {self.geometry.rows} x {self.geometry.cols} cells")
        p = self.params
        x, y = self.geometry.index_to_world(i, j)
        where = f"Cell ({i}, {j}) at x={x:.2f}, y={y:.2f} m"
        c = TerrainClass(int(self.cls[i, j]))
        kf = float(self.known_fraction[i, j])
        n_total = self.cell_factor ** 2
        if c == TerrainClass.UNKNOWN:
            if kf < p.min_known_fraction:
                return (f"{where} is unknown: only {kf:.0%} of its {n_total} map cells are known "
                        f"(at least {p.min_known_fraction:.0%} needed).")
            return (f"{where} is unknown: its {kf:.0%} known map cells do not determine a plane "
                    f"(fewer than three, or all on one line).")
        slope = float(self.slope_deg[i, j])
        res = float(self.residual_max_m[i, j])
        ver = float(self.veridicity[i, j])
        reasons = []
        # only a strict claim ("within" h_max, "steeper than", "<") needs more digits when the two print
        # alike; "reaching", ">=" and "limit" are true of equal values (an obstacle's residual reaches h_max
        # within the rounding of its heights, and would read 0.099998 against 0.100000)
        r_s, hmax_s = ((f"{res:.3f}", f"{p.h_max_m:.3f}") if self.obstacle[i, j] else
                       _told_apart(res, p.h_max_m, 3))
        sl_s, lim_s = (_told_apart(slope, p.max_slope_deg, 1) if self.too_steep[i, j] else
                       (f"{slope:.1f}", f"{p.max_slope_deg:.1f}"))
        if self.obstacle[i, j]:
            reasons.append(f"a height lies {r_s} m from the best-fit plane, reaching h_max {hmax_s} m")
        if self.too_steep[i, j]:
            reasons.append(f"the plane slopes {sl_s} deg, steeper than the {lim_s} deg limit")
        if not reasons:
            tests = (f"it is traversable: every height is within {r_s} m of the plane "
                     f"(h_max {hmax_s} m) and the plane slopes {sl_s} deg (limit {lim_s} deg)")
        else:
            tests = "it is occupied: " + " and ".join(reasons)
        v_s, mv_s = ((f"{ver:.2f}", f"{p.min_veridicity:.2f}") if self.good[i, j] else
                     _told_apart(ver, p.min_veridicity, 2))
        if self.good[i, j]:
            fid = f"its measures are good (veridicity {v_s} >= {mv_s})"
        else:
            fid = f"its measures are poor (veridicity {v_s} < {mv_s})"
        names = {TerrainClass.FREE_GOOD: "free with good measures (green)",
                 TerrainClass.OBSTACLE_GOOD: "an obstacle with good measures (red)",
                 TerrainClass.FREE_POOR: "free with poor measures (blue)",
                 TerrainClass.OCCUPIED_POOR: "occupied with poor measures (yellow)"}
        return f"{where} is {names[c]}: {tests}; {fid}; {kf:.0%} of its {n_total} map cells are known."


# ------------------------------------------------------------------ building
@numba.njit(cache=True, nogil=True)
def _plane(use, z, U, V, det_eps):  # pragma: no cover (compiled)
    """Least-squares plane ``z = al*u + be*v + ga`` over the points ``use``: (ok, al, be, ga).

    Normal equations by sums, solved by Cramer's rule when the normalised determinant of
    the symmetric matrix [[suu, suv, su], [suv, svv, sv], [su, sv, n]] exceeds ``det_eps``
    (fewer than three points, or collinear ones, do not determine a plane).
    """
    n = su = sv = suu = svv = suv = sz = szu = szv = 0.0
    for p in range(z.size):
        if use[p]:
            u, v, zp = U[p], V[p], z[p]
            n += 1.0
            su += u
            sv += v
            suu += u * u
            svv += v * v
            suv += u * v
            sz += zp
            szu += zp * u
            szv += zp * v
    det = suu * (svv * n - sv * sv) - suv * (suv * n - sv * su) + su * (suv * sv - svv * su)
    if not (n >= 3.0 and det > det_eps * max(n, 1.0) ** 3):
        return False, np.nan, np.nan, np.nan
    al = (szu * (svv * n - sv * sv) - suv * (szv * n - sv * sz) + su * (szv * sv - svv * sz)) / det
    be = (suu * (szv * n - sz * sv) - szu * (suv * n - sv * su) + su * (suv * sz - szv * su)) / det
    ga = (suu * (svv * sz - szv * sv) - suv * (suv * sz - szv * su) + szu * (suv * sv - svv * su)) / det
    return True, al, be, ga


@numba.njit(cache=True, nogil=True)
def _fit_cells(z, ver_in, oi, oj, k, U, V, tau, robust, iterations, det_eps, h_max, min_known_fraction,
               coef, fitted, rmax, rtol, n_known, ver, resid, opts):  # pragma: no cover (compiled)
    """Plane, largest residual, known count and mean veridicity of every k x k cell.

    ``z``, ``ver_in`` (H, W), NaN unknown: the map, whose cell [0, 0] is map cell (oi, oj) of
    the chessboard's fine grid (cells beyond the map are unknown).  Writes ``coef`` (h, w, 3),
    ``fitted``, ``rmax`` (NaN where not fitted), ``n_known``, ``ver`` (NaN where nothing is
    known), the signed residuals ``resid`` (h*k, w*k; NaN where unknown or the cell is not
    known: not fitted or under ``min_known_fraction``) and ``opts``, the known map cells of
    obstacle cells lying ``h_max`` or more from the plane.  With ``robust`` the plane is
    refitted to the lower part (module docstring, "Robust plane").  A residual counts as reaching
    ``h_max`` within ``rtol`` (written per cell): the float32 rounding of the cell's heights,
    ``2**-22 * max |z|``, so a step of exactly h_max is an obstacle at any ground height (on ground
    at z = 0.3 m a 0.10 m step measured 0.0999999 m).
    """
    h, w = fitted.shape
    H, W = z.shape
    nn = k * k
    zz = np.zeros(nn)
    kn = np.zeros(nn, np.bool_)
    inl = np.zeros(nn, np.bool_)
    prev = np.zeros(nn, np.bool_)
    for ci in range(h):
        for cj in range(w):
            cnt = 0
            vs = 0.0
            zmin = np.inf
            zabs = 0.0
            for a in range(k):
                for b in range(k):
                    p = a * k + b
                    mi, mj = ci * k + a - oi, cj * k + b - oj
                    val = np.float64(z[mi, mj]) if 0 <= mi < H and 0 <= mj < W else np.nan
                    good = np.isfinite(val)
                    kn[p] = good
                    zz[p] = val if good else 0.0
                    if good:
                        cnt += 1
                        vv = np.float64(ver_in[mi, mj])
                        if np.isfinite(vv):
                            vs += vv
                        zmin = min(zmin, val)
                        zabs = max(zabs, abs(val))
            n_known[ci, cj] = cnt
            ver[ci, cj] = vs / cnt if cnt > 0 else np.nan
            ok, al, be, ga = _plane(kn, zz, U, V, det_eps)
            fitted[ci, cj] = ok
            if ok and robust:
                dev = 0.0
                for p in range(nn):
                    if kn[p]:
                        dev = max(dev, abs(zz[p] - (al * U[p] + be * V[p] + ga)))
                ls_is_plane = dev < tau
                r_al, r_be, r_ga = 0.0, 0.0, zmin          # level plane at the lowest point
                p_al, p_be, p_ga = al, be, ga             # the plane of the previous point set
                for p in range(nn):
                    prev[p] = kn[p]
                for _ in range(iterations):
                    changed = False
                    c2 = 0
                    s2 = 0.0
                    for p in range(nn):
                        inl[p] = kn[p] and (zz[p] - (r_al * U[p] + r_be * V[p] + r_ga)) < tau
                        if inl[p] != prev[p]:
                            changed = True
                        if inl[p]:
                            c2 += 1
                            s2 += zz[p]
                    if changed:      # the next plane depends only on the point set
                        ok2, n_al, n_be, n_ga = _plane(inl, zz, U, V, det_eps)
                        if not ok2:  # a degenerate lower part: the LS plane if the cell is one, else level
                            if ls_is_plane:
                                n_al, n_be, n_ga = al, be, ga
                            else:
                                n_al, n_be, n_ga = 0.0, 0.0, (s2 / c2 if c2 > 0 else np.nan)
                        r_al, r_be, r_ga = n_al, n_be, n_ga
                    else:
                        r_al, r_be, r_ga = p_al, p_be, p_ga
                    for p in range(nn):
                        prev[p] = inl[p]
                    p_al, p_be, p_ga = r_al, r_be, r_ga
                al, be, ga = r_al, r_be, r_ga
            coef[ci, cj, 0] = al
            coef[ci, cj, 1] = be
            coef[ci, cj, 2] = ga
            m = -np.inf
            if ok:
                for p in range(nn):
                    if kn[p]:
                        m = max(m, abs(zz[p] - (al * U[p] + be * V[p] + ga)))
            rmax[ci, cj] = m if ok else np.nan
            tol = zabs * 2.0 ** -22
            rtol[ci, cj] = tol
            is_known = ok and cnt / float(nn) >= min_known_fraction
            obstacle = is_known and m >= h_max - tol
            for a in range(k):
                for b in range(k):
                    p = a * k + b
                    d = zz[p] - (al * U[p] + be * V[p] + ga) if is_known and kn[p] else np.nan
                    resid[ci * k + a, cj * k + b] = d
                    opts[ci * k + a, cj * k + b] = obstacle and abs(d) >= h_max - tol


def _told_apart(value: float, limit: float, digits: int) -> tuple[str, str]:
    """``value`` and ``limit`` printed with ``digits`` decimals, or more (up to 6) when those would print
    them alike although they differ (a veridicity of 0.4999 against 0.5 read "0.50 < 0.50").  Values
    equal in float32, as the chessboard stores and compares them, are alike."""
    same = value == limit or np.float32(value) == np.float32(limit)
    for d in range(digits, 7):
        a, b = f"{value:.{d}f}", f"{limit:.{d}f}"
        if a != b or same:
            break
    return a, b


#: the ``terrain`` parameters :func:`build_chessboard` reads (the others, ``max_step_m`` and
#: ``obstacle_footprint``, are the occupancy grid's): a cache of chessboards keys on these alone
CHESSBOARD_FIELDS = ("cell_size_m", "h_max_m", "max_slope_deg", "min_veridicity", "min_known_fraction",
                     "robust_fit")


def chessboard_key(params: TerrainParams) -> tuple:
    """The values of :data:`CHESSBOARD_FIELDS`: two parameter sets with equal keys build the same
    chessboard of a map."""
    return tuple(getattr(params, f) for f in CHESSBOARD_FIELDS)


def build_chessboard(emap, params: TerrainParams) -> Chessboard:
    """Fit, test and classify every chessboard cell of an elevation map.

    Parameters
    ----------
    emap : pipeline.elevation.ElevationMap
        ``geometry`` (origin a multiple of its resolution), ``height`` float32
        (H, W) metres NaN unknown, ``veridicity`` float32 (H, W) 0..1.
    params : TerrainParams or Params
        ``cell_size_m`` (a whole multiple of the map resolution), ``h_max_m``,
        ``max_slope_deg``, ``min_veridicity``, ``min_known_fraction``,
        ``robust_fit`` (of ``params.terrain`` when given the whole parameters,
        as :func:`pipeline.planning.plan_path` takes them).

    Returns
    -------
    Chessboard

    Raises
    ------
    InputError
        When ``cell_size_m`` is not a whole multiple of the map resolution.
    """
    params = getattr(params, "terrain", params)
    geo = emap.geometry
    res = geo.resolution_m
    cs = float(params.cell_size_m)
    ratio = cs / res
    k = int(round(ratio))
    if k < 1 or abs(ratio - k) > 1e-6:
        raise InputError("parameters", "terrain.cell_size_m",
                         f"{cs} m is not a whole multiple of the elevation map resolution {res} m")
    if k < 2:
        raise InputError("parameters", "terrain.cell_size_m",
                         f"{cs} m holds one cell of the elevation map ({res} m), too few for a plane: at least "
                         f"2 a side")
    height = np.asarray(emap.height)
    ver_in = np.asarray(emap.veridicity)
    H, W = geo.shape
    if height.shape != (H, W) or ver_in.shape != (H, W):
        raise ValueError(f"height {height.shape} / veridicity {ver_in.shape} do not match geometry {geo.shape}")

    # ---- align to world multiples of the cell size (beyond the map: unknown)
    fx, fy = geo.origin_xy[0] / res, geo.origin_xy[1] / res
    nx, ny = int(round(fx)), int(round(fy))
    if max(abs(fx - nx), abs(fy - ny)) > 1e-6:      # (rounding it moved the map by up to half a cell)
        raise InputError("elevation map", "origin_xy",
                         f"({geo.origin_xy[0]:.6g}, {geo.origin_xy[1]:.6g}) m is not a whole multiple of the map "
                         f"resolution {res:g} m, which the chessboard's world-aligned cells need")
    cj0, ci0 = nx // k, ny // k
    oj, oi = nx - cj0 * k, ny - ci0 * k
    h = -(-(oi + H) // k) if H > 0 else 0
    w = -(-(oj + W) // k) if W > 0 else 0
    cgeo = GridGeometry((cj0 * cs, ci0 * cs), cs, (h, w))
    fgeo = GridGeometry((cj0 * cs, ci0 * cs), res, (h * k, w * k))

    off = (np.arange(k) + 0.5) / k - 0.5                 # cell units, centred
    U = np.tile(off, k)                                  # column offset -> x
    V = np.repeat(off, k)                                # row offset -> y
    coef = np.empty((h, w, 3))
    fitted = np.zeros((h, w), bool)
    rmax = np.empty((h, w))
    rtol = np.empty((h, w))
    n_known = np.zeros((h, w), np.int64)
    ver = np.empty((h, w))
    residual = np.empty((h * k, w * k), np.float32)
    obstacle_points = np.empty((h * k, w * k), bool)
    _fit_cells(np.ascontiguousarray(height), np.ascontiguousarray(ver_in), oi, oj, k, U, V,
               ROBUST_EXCLUDE_FRACTION * params.h_max_m, bool(params.robust_fit), ROBUST_ITERATIONS, _DET_EPS,
               float(params.h_max_m), float(params.min_known_fraction),
               coef, fitted, rmax, rtol, n_known, ver, residual, obstacle_points)

    # ---- per-cell measures
    kfrac = n_known / float(k * k)
    a = coef[..., 0] / cs
    b = coef[..., 1] / cs
    xc = cgeo.origin_xy[0] + (np.arange(w) + 0.5) * cs
    yc = cgeo.origin_xy[1] + (np.arange(h) + 0.5) * cs
    c = coef[..., 2] - a * xc[None, :] - b * yc[:, None]
    slope = np.degrees(np.arctan(np.hypot(a, b)))

    # ---- tests and classes (the slope and the veridicity as chessboard.npz stores them, float32, so the
    # saved layers and the explanations give the same classes: a 20 deg ramp fitted at 20.0000001 deg was
    # "steeper than the 20.0 deg limit", a veridicity of 0.7 in the map's float32 poor against 0.7)
    is_known = fitted & (kfrac >= params.min_known_fraction)
    with np.errstate(invalid="ignore"):
        obstacle = is_known & (rmax >= params.h_max_m - rtol)
        too_steep = is_known & (slope.astype(np.float32) > np.float32(params.max_slope_deg))
        good = is_known & (ver.astype(np.float32) >= np.float32(params.min_veridicity))
    occ = obstacle | too_steep
    cls = np.zeros((h, w), np.uint8)
    cls[is_known & ~occ & good] = TerrainClass.FREE_GOOD
    cls[occ & good] = TerrainClass.OBSTACLE_GOOD
    cls[is_known & ~occ & ~good] = TerrainClass.FREE_POOR
    cls[occ & ~good] = TerrainClass.OCCUPIED_POOR

    unk = ~is_known
    plane = np.stack([a, b, c], -1)
    plane[unk] = np.nan
    slope[unk] = np.nan
    rmax = np.where(unk, np.nan, rmax)

    return Chessboard(
        geometry=cgeo, cls=cls, plane=plane, slope_deg=slope.astype(np.float32),
        residual_max_m=rmax.astype(np.float32), known_fraction=kfrac.astype(np.float32),
        veridicity=ver.astype(np.float32), obstacle=obstacle, too_steep=too_steep, good=good,
        fitted=fitted, fine_geometry=fgeo, residual=residual,
        obstacle_points=obstacle_points, params=params,
    )
