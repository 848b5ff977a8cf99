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

Tests (all per cell, vectorised over every cell at once):

* **Known**: ``known_fraction >= terrain.min_known_fraction`` and the known
  points determine a plane (at least three, not collinear); else UNKNOWN.
* **Obstacle test**: some known height lies ``terrain.h_max_m`` or more from
  the fitted plane (``residual_max_m >= h_max_m``).
* **Slope test**: the plane is steeper than ``terrain.max_slope_deg``.
* **Fidelity**: the cell's ``veridicity`` -- the *mean veridicity of its known
  map cells* (unknown map cells do not dilute it: they are accounted for by
  ``known_fraction`` and the UNKNOWN class) -- reaches
  ``terrain.min_veridicity``; else the measures are poor.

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

Numerics: the normal equations of every cell are accumulated at once with a
reshape to ``(h, w, k*k)`` and matrix products against the fixed in-cell
offsets (expressed in cell units, centred on the cell centre, which keeps the
3x3 systems well conditioned); the batched systems are solved with
``np.linalg.solve`` on ``(n, 3, 3)``.  Degenerate cells (fewer than three
points or collinear points: normalised determinant below ``_DET_EPS``) are
not solved and stay UNKNOWN.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum
from pathlib import Path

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
        X, Y = fg.cell_centers()
        pl = np.nan_to_num(np.asarray(self.plane, dtype=np.float64), nan=0.0)
        A, B, C = (np.repeat(np.repeat(pl[..., m], k, axis=0), k, axis=1) for m in range(3))
        return np.asarray(self.residual, dtype=np.float64) + A * X + B * Y + C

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
        if self.obstacle[i, j]:
            reasons.append(f"a height lies {res:.3f} m from the best-fit plane, reaching h_max "
                           f"{p.h_max_m:.3f} m")
        if self.too_steep[i, j]:
            reasons.append(f"the plane slopes {slope:.1f} deg, steeper than the {p.max_slope_deg:.1f} deg limit")
        if not reasons:
            tests = (f"it is traversable: every height is within {res:.3f} m of the plane "
                     f"(h_max {p.h_max_m:.3f} m) and the plane slopes {slope:.1f} deg "
                     f"(limit {p.max_slope_deg:.1f} deg)")
        else:
            tests = "it is occupied: " + " and ".join(reasons)
        if self.good[i, j]:
            fid = f"its measures are good (veridicity {ver:.2f} >= {p.min_veridicity:.2f})"
        else:
            fid = f"its measures are poor (veridicity {ver:.2f} < {p.min_veridicity:.2f})"
        names = {TerrainClass.FREE_GOOD: "free with good measures (green)",
                 TerrainClass.OBSTACLE_GOOD: "an obstacle with good measures (red)",
                 TerrainClass.FREE_POOR: "free with poor measures (blue)",
                 TerrainClass.OCCUPIED_POOR: "occupied with poor measures (yellow)"}
        return f"{where} is {names[c]}: {tests}; {fid}; {kf:.0%} of its {n_total} map cells are known."


# ------------------------------------------------------------------ building
def _cells(a: np.ndarray, h: int, w: int, k: int) -> np.ndarray:
    """(h*k, w*k) -> (h, w, k*k): the map cells of every chessboard cell, row-major inside."""
    return a.reshape(h, k, w, k).transpose(0, 2, 1, 3).reshape(h, w, k * k)


def _uncells(a: np.ndarray, h: int, w: int, k: int) -> np.ndarray:
    """Inverse of :func:`_cells`: (h, w, k*k) -> (h*k, w*k)."""
    return a.reshape(h, w, k, k).transpose(0, 2, 1, 3).reshape(h * k, w * k)


def _fit(mask: np.ndarray, z0: np.ndarray, U: np.ndarray, V: np.ndarray, which: np.ndarray | None = None):
    """Batched least-squares planes ``z = al*u + be*v + ga`` over masked points.

    Parameters
    ----------
    mask : bool (h, w, n)
        Points used.
    z0 : float64 (h, w, n)
        Heights, any finite value where ``mask`` is False.
    U, V : float64 (n,)
        In-cell offsets of the points, cell units, centred on the cell centre.
    which : bool (h, w), optional
        Cells to solve (default all); the others get NaN and ``ok`` False.

    Returns
    -------
    coef : float64 (h, w, 3)
        (al, be, ga); NaN where the points do not determine a plane.
    ok : bool (h, w)
        Where a plane was solved.
    """
    shape = mask.shape[:-1]
    coef = np.full(shape + (3,), np.nan)
    ok = np.zeros(shape, bool)
    if which is None:
        which = np.ones(shape, bool)
    if not which.any():
        return coef, ok
    msk = mask[which]                                                      # (q, n)
    m = msk.astype(np.float64)
    zm = np.where(msk, z0[which], 0.0)
    n = m.sum(-1)
    su, sv = m @ U, m @ V
    suu, svv, suv = m @ (U * U), m @ (V * V), m @ (U * V)
    # determinant of the symmetric normal matrix [[suu, suv, su], [suv, svv, sv], [su, sv, n]], by cofactors
    det = suu * (svv * n - sv * sv) - suv * (suv * n - sv * su) + su * (suv * sv - svv * su)
    good = (n >= 3) & (det > _DET_EPS * np.maximum(n, 1.0) ** 3)
    if good.any():
        A = np.stack([np.stack([suu[good], suv[good], su[good]], -1),
                      np.stack([suv[good], svv[good], sv[good]], -1),
                      np.stack([su[good], sv[good], n[good]], -1)], -2)    # (g, 3, 3)
        zq = zm[good]
        rhs = np.stack([zq @ U, zq @ V, zq.sum(-1)], -1)                   # (g, 3)
        sol = np.full((len(n), 3), np.nan)
        sol[good] = np.linalg.solve(A, rhs[..., None])[..., 0]
        coef[which] = sol
        ok[which] = good
    return coef, ok


def build_chessboard(emap, params: TerrainParams) -> Chessboard:
    """Fit, test and classify every chessboard cell of an elevation map.

    Parameters
    ----------
    emap : pipeline.elevation.ElevationMap
        ``geometry`` (origin a multiple of its resolution), ``height`` float32
        (H, W) metres NaN unknown, ``veridicity`` float32 (H, W) 0..1.
    params : TerrainParams
        ``cell_size_m`` (a whole multiple of the map resolution), ``h_max_m``,
        ``max_slope_deg``, ``min_veridicity``, ``min_known_fraction``,
        ``robust_fit``.

    Returns
    -------
    Chessboard

    Raises
    ------
    InputError
        When ``cell_size_m`` is not a whole multiple of the map resolution.
    """
    geo = emap.geometry
    res = geo.resolution_m
    cs = float(params.cell_size_m)
    ratio = cs / res
    k = int(round(ratio))
    if k < 1 or abs(ratio - k) > 1e-6:
        raise InputError("parameters", "terrain.cell_size_m",
                         f"{cs} m is not a whole multiple of the elevation map resolution {res} m")
    height = np.asarray(emap.height, dtype=np.float64)
    ver_in = np.asarray(emap.veridicity, dtype=np.float64)
    H, W = geo.shape
    if height.shape != (H, W) or ver_in.shape != (H, W):
        raise ValueError(f"height {height.shape} / veridicity {ver_in.shape} do not match geometry {geo.shape}")

    # ---- align to world multiples of the cell size, pad with unknown
    nx = int(round(geo.origin_xy[0] / res))
    ny = int(round(geo.origin_xy[1] / res))
    cj0, ci0 = nx // k, ny // k
    oj, oi = nx - cj0 * k, ny - ci0 * k
    h = -(-(oi + H) // k) if H > 0 else 0
    w = -(-(oj + W) // k) if W > 0 else 0
    cgeo = GridGeometry((cj0 * cs, ci0 * cs), cs, (h, w))
    fgeo = GridGeometry((cj0 * cs, ci0 * cs), res, (h * k, w * k))
    z = np.full((h * k, w * k), np.nan)
    v = np.full((h * k, w * k), np.nan)
    z[oi:oi + H, oj:oj + W] = height
    v[oi:oi + H, oj:oj + W] = ver_in

    zc = _cells(z, h, w, k)
    vc = _cells(v, h, w, k)
    known = np.isfinite(zc)
    z0 = np.where(known, zc, 0.0)
    off = (np.arange(k) + 0.5) / k - 0.5                 # cell units, centred
    U = np.tile(off, k)                                  # column offset -> x
    V = np.repeat(off, k)                                # row offset -> y

    # ---- plane fit (robust: refit to the lower part, starting from the lowest height)
    coef, fitted = _fit(known, z0, U, V)
    if params.robust_fit and h * w > 0:
        tau = ROBUST_EXCLUDE_FRACTION * params.h_max_m
        with np.errstate(invalid="ignore"):
            pred = coef[..., 0:1] * U + coef[..., 1:2] * V + coef[..., 2:3]
            ls_is_plane = np.where(known, np.abs(zc - pred), 0.0).max(-1, initial=0.0) < tau
        zmin = np.where(known, zc, np.inf).min(-1)
        ref = np.stack([np.zeros_like(zmin), np.zeros_like(zmin), zmin], -1)   # level plane at the lowest point
        prev_mask, prev_ref = known, coef
        for _ in range(ROBUST_ITERATIONS):
            pred = ref[..., 0:1] * U + ref[..., 1:2] * V + ref[..., 2:3]
            with np.errstate(invalid="ignore"):
                inl = known & ((zc - pred) < tau)
            # the next plane depends only on the point set: solve only the cells whose set changed
            changed = np.any(inl != prev_mask, axis=-1)
            new, ok = _fit(inl, z0, U, V, which=changed)
            # a degenerate lower part (one line of ground beside a box): the level plane through it,
            # unless the whole cell is a plane anyway (a steep ramp whose lowest band is one row)
            cnt = inl.sum(-1)
            with np.errstate(invalid="ignore", divide="ignore"):
                lvl = np.where(inl, zc, 0.0).sum(-1) / cnt
            level = np.stack([np.zeros_like(lvl), np.zeros_like(lvl), lvl], -1)
            fallback = np.where(ls_is_plane[..., None], coef, level)
            new = np.where(ok[..., None], new, fallback)
            ref = np.where(changed[..., None], new, prev_ref)
            prev_mask, prev_ref = inl, ref
        coef = np.where(fitted[..., None], ref, coef)
    pred = coef[..., 0:1] * U + coef[..., 1:2] * V + coef[..., 2:3]
    r = np.where(known, zc - pred, np.nan)               # (h, w, n)
    with np.errstate(invalid="ignore"):
        rmax = np.where(known, np.abs(r), -np.inf).max(-1, initial=-np.inf)
    rmax = np.where(fitted, rmax, np.nan)

    # ---- per-cell measures
    n_known = known.sum(-1)
    kfrac = n_known / float(k * k)
    with np.errstate(invalid="ignore", divide="ignore"):
        ver = np.where(known, np.nan_to_num(vc, nan=0.0), 0.0).sum(-1) / n_known
    ver = np.where(n_known > 0, ver, np.nan)
    a = coef[..., 0] / cs
    b = coef[..., 1] / cs
    xc = cgeo.origin_xy[0] + (np.arange(w) + 0.5) * cs
    yc = cgeo.origin_xy[1] + (np.arange(h) + 0.5) * cs
    c = coef[..., 2] - a * xc[None, :] - b * yc[:, None]
    slope = np.degrees(np.arctan(np.hypot(a, b)))

    # ---- tests and classes
    is_known = fitted & (kfrac >= params.min_known_fraction)
    with np.errstate(invalid="ignore"):
        obstacle = is_known & (rmax >= params.h_max_m)
        too_steep = is_known & (slope > params.max_slope_deg)
        good = is_known & (ver >= params.min_veridicity)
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
    with np.errstate(invalid="ignore"):
        pts = obstacle[..., None] & known & (np.abs(np.nan_to_num(r, nan=0.0)) >= params.h_max_m)
    residual = _uncells(np.where(is_known[..., None], r, np.nan), h, w, k)
    obstacle_points = _uncells(pts, h, w, k)

    return Chessboard(
        geometry=cgeo, cls=cls, plane=plane, slope_deg=slope.astype(np.float32),
        residual_max_m=rmax.astype(np.float32), known_fraction=kfrac.astype(np.float32),
        veridicity=ver.astype(np.float32), obstacle=obstacle, too_steep=too_steep, good=good,
        fitted=fitted, fine_geometry=fgeo, residual=residual.astype(np.float32),
        obstacle_points=obstacle_points, params=params,
    )
