"""Points + pose -> a growing, fused 2.5-D elevation map (height, variance, veridicity).

References
----------
* P. Fankhauser, M. Bloesch, C. Gehring, M. Hutter, R. Siegwart, "Robot-centric
  elevation mapping with uncertainty estimates", CLAWAR 2014 (per-cell 1-D
  Kalman fusion, Mahalanobis gate, variance that grows with robot motion).
* P. Fankhauser, M. Hutter, "A universal grid map library", ROS book 2016
  (grid_map: many named float layers over one geometry, NaN = unknown).
* The veridicity of a cell ("how far its measures can be trusted") follows the
  stereo local-planning method this project implements: it grows with the
  number of independent views that agree and falls with variance and
  disagreement.

Method
------
1. **World frame.**  A frame's camera-frame points ``p_c`` go to the world with
   ``T_world_camera = T_world_body @ T_body_camera``: ``p_w = R p_c + t``.

2. **Height variance of a point.**  Stereo error lies along the viewing ray:
   ``p_c = Z * r_c`` with ``r_c = p_c / Z`` (its z component is 1), so an
   error ``dZ`` moves the world point by ``R r_c dZ``.  Its vertical part is
   ``(R r_c)_z dZ = (ray_z_world / ray_z_cam) dZ``; its horizontal part
   ``|(R r_c)_xy| dZ`` lands the point in a wrong cell, which on terrain of
   slope ``s`` (``horizontal_slope``) is a height error ``s |(R r_c)_xy| dZ``::

       var_z = depth_var * ((R r_c)_z ** 2 + s**2 * |(R r_c)_xy| ** 2)
               + min_height_sigma_m ** 2

   The second term is what makes grazing rays poor: far away, a ray that
   skims the ground has a small vertical but a large horizontal error.

3. **Free-space carving** (visibility consistency within the frame, as the
   free-space updates of OctoMap or elevation_mapping's visibility cleanup).  A
   ray from the camera to a point proves the space it crossed free.  Depth noise
   moves a point along its ray, so points of a wall face or a rim land in
   front of it (over the ground, or over the hidden floor of a ditch), where
   the rays to the lower part of the same face pass *below* them: such a point
   lies in space the frame itself saw through and is dropped before the
   reduction.  A polar sweep around the camera, O(points + bins):

   * each point gets an azimuth bin (``tan`` of its azimuth from the camera's
     heading, steps of ``_AZ_STEP``), a range bin (``resolution_m``) of its
     horizontal range ``rho`` and the descent of its ray per metre of range,
     ``D = -(z - z_cam) / rho``;
   * per bin, the *low rays* are ``min(mean(D) + carve_low_sigma * std(D),
     max(D))`` (a robust steepest ray: one stray point does not set it), for
     bins of at least ``carve_min_points`` points;
   * a point is dropped when, in one of the ``carve_reach_cells`` bins just
     beyond it in its azimuth, the low rays pass below it at its own range by
     more than ``carve_tol_m + 2 sigma_z`` -- and that bin holds at least
     ``carve_density_ratio`` times as many points as the point's own bin;
   * **hidden points**: a point is also dropped when, in one of the
     ``carve_occluded_reach_cells`` cells of range just *nearer* in its
     azimuth (in a bin holding ``1 / carve_density_ratio`` times the points of
     the point's own bin: the point lies in a thin tail behind a surface, not
     in the middle of the surface's own spread), the *high rays*
     ``max(mean(D) - carve_low_sigma * std(D), min(D))`` pass above the
     point's own ray by more than the same tolerance (compared at the nearest
     of those ranges, the most lenient): a surface in front of the point would
     have hidden it, so depth noise pushed it *behind* that surface (into a
     wall, under the top of a box taller than the camera, which no ray sees).
     Ground seen over a low rock is kept: its rays pass above the rock's top.
     Off by default (``carve_occluded_reach_cells = 0``): with 3 it lowered
     the RMSE of the demo recordings by 1-6 % (``scripts/
     bench_elevation_accuracy.py``), but in ``scripts/bench_explore.py`` the
     rover then touched an obstacle for one control step on kerb, seed 34.

   The density condition is what tells the two sides of a face apart: the
   points pushed *in front* of a face are the thin tail of its point cloud,
   and the dense bins of the face itself behind them carve them; the points
   pushed *behind* it are a thin tail too, whose rays (passing below the
   face's upper points) are too few to carve the face, and which the face's
   own high rays drop as hidden.  (Range bins of half a cell were tried:
   where the depth sigma is a cell or more, the tails of a face's spread are
   then as dense as its middle, and the face itself was carved.)  Flat
   ground is never carved (the rays beyond a ground point pass above it).
   The test is per point, at its own azimuth (~0.6 deg) and range, not per
   cell, so a ray passing beside a rock through a corner of its edge cell
   does not cut it.
   The bin statistics come from an even subsample of at most
   ``_CARVE_STATS_POINTS`` points; every point is tested (a few ms for 300k
   points).  Measured by ``scripts/bench_elevation_accuracy.py``: lower RMSE
   on the wall, box and ditch scenes of every seed tried, unchanged coverage;
   what a ray cannot prove (the floor of a ditch it never reaches, the top
   of a wall taller than the camera) stays as it was.

   Steps 1-5 run as compiled loops (:mod:`pipeline._fusion_kernels`, numba), each
   doing in one pass over the points or cells what took many full-size numpy
   temporaries: 300k points fuse in about half the time of the numpy version
   (``python -m pipeline bench elevation``).

4. **Per-frame, per-cell reduction** (one measurement per cell and frame:
   per-cell sums in one pass over the points).  For ground mapping
   the highest surface in a cell matters (a rock top must not be averaged
   with the ground beside it), yet a plain per-cell maximum is biased upward by
   noise (the max of 100 noisy samples is ~2.5 sigma too high).  So:

   * the inverse-variance weighted mean ``mu`` and weighted spread ``s`` of
     the frame's points in the cell are computed;
   * if ``s`` is no larger than ``max(2 * sigma_points, mixed_spread_m)`` the
     cell holds one surface and the measurement is ``mu`` (unbiased);
   * otherwise the cell is *mixed* (two surfaces, e.g. a rock edge): the
     points above the mid-level ``(mu + max) / 2`` form the upper cluster and
     the measurement is their weighted mean, provided the cluster holds at
     least ``max(2, 10 %)`` of the cell's points; a smaller upper cluster is
     treated as stray points and the lower points' mean is used instead.

   The measurement variance is the mean point variance divided by
   ``min(n, independent_points)`` (neighbouring stereo pixels share their
   correlation window, so their errors are not independent), floored at
   ``min_height_sigma_m ** 2``.

   **Steep relief.**  Step 2 turns the horizontal (along-ray) error of a point
   into height error with a nominal slope ``s``; next to a rock or wall edge
   the frame's own height gradient ``g`` (largest height difference to a
   4-neighbour cell of the same frame, per metre) is far steeper, and a point
   that lands one cell off is off by the whole step.  The excess is charged to
   the measurement: ``+ mean(var_h) * max(g^2 - s^2, 0) / min(n,
   independent_points)`` with ``var_h = depth_var * |(R r_c)_xy|^2``.  Edge
   cells measured from afar thus carry a large variance and are corrected by
   later, nearer frames through the Kalman update instead of being locked in
   by the gate (measured by ``scripts/bench_elevation_accuracy.py``: lower
   RMSE on all four demo recordings).

   The benchmark script resamples ground truth to map cells with the same rule
   (noise-free), so map and truth are compared like for like.

5. **Recursive fusion with motion-based filtering** (per cell, one compiled pass over
   the cells a frame touched).  The prior variance first grows with the
   distance ``d`` the camera travelled since the cell's last update,
   ``P- = P + motion_var_per_m * d`` (pose drift makes old heights less
   certain).  A measurement ``(z, R)`` is *consistent* when its Mahalanobis
   distance ``(z - h)^2 / (P- + R + min_height_sigma_m^2) <= gate_sigma^2``:

   * consistent: Kalman update ``K = P-/(P- + R)``, ``h += K (z - h)``,
     ``P = (1 - K) P-``; the agreement counters grow and the competing
     hypothesis loses one vote.  ``P`` weighs the measurements; the map's
     ``variance`` layer is the *stated* variance, which takes the same update
     from frames that count as independent (step 6) but only
     ``min(P-, R)`` from one that does not: a frame from the viewpoint of the
     last that counted shares its errors (the same pair fused ten times, or
     a rover standing still, made the cell ~3x surer in sigma with its error
     unchanged), so it makes the cell no surer than the better of the two;
   * a frame whose view did not reach above the cell (step 6: it confirms
     nothing) is consistent only if the estimate also lies within the
     measurement's own gate, ``d^2 <= gate_sigma^2 (R + min_height_sigma_m^2)``:
     it may refine an estimate but not overwrite an uncertain one.  (passage,
     seed 21: a corridor cell measured from 3.9 m, sigma 0.3 m, took 0.81 m
     from sky pixels beside a wall's edge at the top of one image, with a gain
     of 0.96; the ground later frames saw there was then rejected and the
     corridor stayed blocked.)  Such a measurement goes to the competing
     hypothesis instead, where ``switch_frames`` of them still make a taller
     surface win;
   * inconsistent: the estimate is left untouched, its variance still aged by the motion since its
     last update (so **one outlier frame
     cannot corrupt a good cell**); the measurement goes to a competing
     hypothesis ``(h_alt, P_alt, n_alt)`` (Kalman-fused into it when
     consistent with it, else restarting it) and the disagreement counter
     grows;
   * **obstacles**: when the competing hypothesis has ``switch_frames``
     agreeing frames and is *higher* than the estimate, it replaces the
     estimate (a taller consistent surface wins over time: a rock first seen
     blurred from afar); a *lower* one needs ``2 * switch_frames``;
   * **occlusions**: a cell no point of a frame fell in is not touched;
     a cell never measured stays unknown (NaN).  Nothing is interpolated.

6. **Veridicity** in [0, 1] of a cell with ``n_i`` independent agreeing frames
   (a frame counts as independent only if the camera moved at least
   ``independent_move_m`` or turned ``independent_turn_deg`` since the frame
   that last counted for this cell, and is no repeat of an earlier viewpoint of
   the drive: :class:`Viewpoints`), ``n_a`` agreeing frames, ``n_d``
   disagreeing frames and (stated) variance ``P``::

       veridicity = min(n_i, A) / A                       # A = agree_frames
                    * g^2 / (g^2 + P)                     # g = good_sigma_m
                    * n_a / (n_a + n_d)

   A cell seen once (``n_i = 1``), from far and at a grazing angle (large
   ``P``), is therefore poor (< 1/A and lower still), while a cell seen by
   ``A`` near frames that agree approaches 1.

   **The view's upper edge.**  A frame counts toward ``n_i`` only for the cells
   where the camera's view reached ``view_margin_m`` above (most of) the
   cell's points: the plane of the rays through the image's top edge
   (``PointCloud.top_edge_y_per_z``) passes at least that high over them.
   Nearer that edge, a surface rising just beyond a point is out of view: a
   long lens that sees only the bottom few centimetres of a rock's face at
   the top of its image lands those points, with their depth error, on the
   rock's flank at ground height, and frame after frame of the approach
   agreed on it (QA: a 0.44 m rock's flank mapped as flat, well-measured
   ground).  Such a measurement still sets the height (a cell is known from
   it) and is fused as any other, with the stricter gate of step 5 (it may
   refine an estimate, not overwrite an uncertain one); it confirms nothing,
   so the cell stays poor until a frame sees it with room above it.  (Letting the
   first such frame that disagrees replace it at once, as it confirmed
   nothing, left QA's long-lens case as it was and raised hidden_goal's RMSE
   0.0462 -> 0.0468 m: not kept.)  Points that do not come from a camera
   image (``top_edge_y_per_z`` None) are not tested.

Storage
-------
The map grows without bounds: cells live in square tiles of
``tile_cells x tile_cells`` allocated on first touch (a dict from tile index to
a slot of one pooled array), so memory is proportional to the area seen and
one frame's update costs O(points of the frame) (plus an amortised O(1) pool
growth).  :meth:`ElevationMapper.snapshot` copies the touched tiles into a
dense :class:`ElevationMap` cropped to the bounding box of the cells seen.
Origins are multiples of the resolution from world (0, 0).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline import _fusion_kernels as _k
from pipeline.errors import InputError
from pipeline.grid import GridGeometry
from pipeline.params import ElevationParams

__all__ = ["ElevationMap", "ElevationMapper", "MapHistory", "elevation_mesh", "mesh_file_bytes", "reduce_cells", "point_height_variance",
           "free_space_keep"]


# ------------------------------------------------------------------ the map
@dataclass(frozen=True)
class ElevationMap:
    """A dense 2.5-D elevation map (layers share one :class:`GridGeometry`).

    Attributes
    ----------
    geometry : GridGeometry
        Origin (outer corner of cell [0, 0], world metres), resolution, shape (H, W).
    height : ndarray, float32 (H, W)
        World z of the highest surface in the cell, metres; NaN unknown.
    variance : ndarray, float32 (H, W)
        Variance of ``height``, m^2; NaN unknown.
    veridicity : ndarray, float32 (H, W)
        Trust in the cell's measures, 0..1; NaN unknown.
    n_frames : ndarray, float32 (H, W) or None
        Distinct frames that measured the cell (0 unknown).
    """

    geometry: GridGeometry
    height: np.ndarray
    variance: np.ndarray
    veridicity: np.ndarray
    n_frames: np.ndarray | None = None

    def __post_init__(self):
        for name in ("height", "variance", "veridicity", "n_frames"):
            a = getattr(self, name)
            if a is None:
                continue
            if a.shape != self.geometry.shape:
                raise ValueError(f"{name} has shape {a.shape}, geometry says {self.geometry.shape}")

    @property
    def known(self) -> np.ndarray:
        """bool (H, W): cells with a height."""
        return np.isfinite(self.height)

    def save_npz(self, path: str | Path) -> None:
        """Write ``elevation.npz`` (CONTRACTS.md): height, variance, veridicity float32 (H, W),
        origin_xy float64 (2,), resolution_m; plus the optional ``n_frames`` layer (float32, NaN on
        unknown cells like every float layer of the contract's grids; 0 in memory)."""
        out = {"height": self.height.astype(np.float32, copy=False),
               "variance": self.variance.astype(np.float32, copy=False),
               "veridicity": self.veridicity.astype(np.float32, copy=False),
               **self.geometry.to_npz_fields("resolution_m")}
        if self.n_frames is not None:
            out["n_frames"] = np.where(np.isfinite(self.height), self.n_frames, np.nan).astype(np.float32)
        np.savez_compressed(path, **out)

    @classmethod
    def load_npz(cls, path: str | Path) -> "ElevationMap":
        """Read a file written by :meth:`save_npz`; a bad file raises InputError."""
        try:
            with np.load(path) as z:
                d = {k: z[k] for k in z.files}
        except Exception as e:  # noqa: BLE001 - any unreadable file is the user's
            raise InputError(path, None, f"cannot read elevation map: {e}") from None
        for k in ("height", "variance", "veridicity", "origin_xy", "resolution_m"):
            if k not in d:
                raise InputError(path, k, "missing")
        h = d["height"].astype(np.float32)
        geom = GridGeometry(tuple(d["origin_xy"]), float(d["resolution_m"]), h.shape)
        try:
            return cls(geom, h, d["variance"].astype(np.float32), d["veridicity"].astype(np.float32),
                       np.nan_to_num(d["n_frames"].astype(np.float32), nan=0.0) if "n_frames" in d else None)
        except ValueError as e:
            raise InputError(path, None, str(e)) from None


# ------------------------------------------------------------ point model
def point_height_variance(xyz_cam: np.ndarray, depth_var: np.ndarray, R_world_camera: np.ndarray,
                          min_sigma_m: float, horizontal_slope: float) -> np.ndarray:
    """Height variance of camera points once in the world frame (module docstring, step 2).

    Parameters
    ----------
    xyz_cam : ndarray, float32 (N, 3)
        Points in the camera (optical) frame, metres, z > 0.
    depth_var : ndarray, float32 (N,)
        Variance of each point's depth Z, m^2.
    R_world_camera : ndarray (3, 3)
        Rotation of ``T_world_camera``.
    min_sigma_m : float
        Floor on a point's height standard deviation, metres.
    horizontal_slope : float
        Terrain slope turning the horizontal (along-ray) error into height error.

    Returns
    -------
    ndarray, float32 (N,)
        Height variance, m^2.
    """
    xyz = np.ascontiguousarray(xyz_cam, dtype=np.float32)
    dv = np.ascontiguousarray(depth_var, dtype=np.float32)
    R = np.ascontiguousarray(R_world_camera, dtype=np.float32)
    var = _k.world_offsets(xyz, dv, R, float(horizontal_slope) ** 2, float(min_sigma_m) ** 2, np.nan, 0.0)[4]
    if var.shape[0] != xyz.shape[0]:
        raise ValueError("points need z > 0 and finite coordinates and depth variances")
    return var


def reduce_cells(key: np.ndarray, z: np.ndarray, var: np.ndarray, n_bins: int, *,
                 independent_points: int, mixed_spread_m: float, min_var: float, hvar: np.ndarray | None = None,
                 capped: np.ndarray | None = None):
    """One measurement per cell from many points (module docstring, step 4).

    Parameters
    ----------
    key : ndarray, int64 (N,)
        Cell bin of each point, in ``[0, n_bins)``.
    z : ndarray, float32 (N,)
        Point heights, metres.
    var : ndarray, float32 (N,)
        Point height variances, m^2 (> 0).
    n_bins : int
        Number of bins.
    independent_points : int
        Points counted as independent at most.
    mixed_spread_m : float
        Spread beyond which a cell holds two surfaces (also compared with 2 sigma).
    min_var : float
        Floor on the measurement variance, m^2.
    hvar : ndarray, float32 (N,), optional
        Horizontal (along-ray) variance of each point, m^2; when given, the points per occupied
        bin and the sum of their ``hvar`` are returned too (for :func:`_edge_variance`).
    capped : ndarray, uint8 (N,), optional
        Only with ``hvar``: 1 for the points the view did not reach ``view_margin_m`` above (step 6);
        their count per occupied bin is returned last.

    Returns
    -------
    bins : ndarray, int64 (M,)
        Occupied bins.
    z_m, var_m : ndarray, float64 (M,)
        Measurement height (metres) and variance (m^2) of each occupied bin.
    mixed : ndarray, bool (M,)
        Bins reduced to their upper cluster.
    counts, hvar_sums : ndarray, float64 (M,)
        Only with ``hvar``: points per occupied bin and the sum of their ``hvar``.
    n_capped : ndarray, float64 (M,)
        Only with ``hvar``: the ``capped`` points per occupied bin (zeros without ``capped``).
    """
    n_bins = int(n_bins)
    key = np.ascontiguousarray(key, dtype=np.int64)
    z = np.ascontiguousarray(z, dtype=np.float32)
    var = np.ascontiguousarray(var, dtype=np.float32)
    cnt, sw, swz, swzz, shv, ncap = _k.cell_sums(key, z, var, hvar if hvar is not None else _EMPTY_F32,
                                                 capped if capped is not None else _EMPTY_U8, n_bins)
    bins = np.flatnonzero(cnt)
    cnt_b = cnt[bins]
    sw, swz, swzz = sw[bins], swz[bins], swzz[bins]
    mu_b = swz / sw
    spread2 = np.maximum(swzz / sw - mu_b ** 2, 0.0)
    hvar_b = cnt_b / sw                    # harmonic mean of the point variances
    mixed_b = (spread2 > np.maximum(4.0 * hvar_b, mixed_spread_m ** 2)) & (cnt_b >= 3)
    z_m = mu_b
    # variance of the weighted mean (1/sw) inflated for correlated neighbours
    var_m = hvar_b / np.minimum(cnt_b, independent_points)
    if np.any(mixed_b):
        mb = bins[mixed_b]
        slot = np.full(n_bins, -1, dtype=np.int64)
        slot[mb] = np.arange(mb.shape[0])
        cu, swu, swzu = _k.upper_cluster(key, z, var, slot, mu_b[mixed_b], int(mb.shape[0]))
        cl = cnt_b[mixed_b] - cu
        swl = sw[mixed_b] - swu
        swzl = swz[mixed_b] - swzu
        big = cu >= np.maximum(2.0, 0.1 * cnt_b[mixed_b])
        with np.errstate(invalid="ignore", divide="ignore"):
            zu = np.where(big, swzu / swu, swzl / swl)
            cc = np.maximum(np.where(big, cu, cl), 1.0)
            vu = np.where(big, cu / swu, cl / swl) / np.minimum(cc, independent_points)
        z_m = z_m.copy()
        z_m[mixed_b] = zu
        var_m[mixed_b] = vu
    var_m = np.maximum(var_m, min_var)
    if hvar is not None:
        return bins, z_m, var_m, mixed_b, cnt_b, shv[bins], ncap[bins]
    return bins, z_m, var_m, mixed_b


def _neighbour_step_sorted(bins: np.ndarray, z: np.ndarray, h: int, w: int) -> np.ndarray:
    """:func:`pipeline._fusion_kernels.neighbour_step` for a few bins of a large box: ``bins`` sorted,
    their 4-neighbours found by binary search (cost ~ M log M, not the box's h * w)."""
    r, c = bins // w, bins % w
    g = np.zeros(bins.shape[0])
    for off, inside in ((-w, r > 0), (w, r < h - 1), (-1, c > 0), (1, c < w - 1)):
        nb = bins + off
        at = np.minimum(np.searchsorted(bins, nb), bins.shape[0] - 1)
        hit = inside & (bins[at] == nb)
        g[hit] = np.maximum(g[hit], np.abs(z[hit] - z[at[hit]]))
    return g


def _edge_variance(hvar_sum, cnt, bins, z_m, h, w, res, p) -> np.ndarray:
    """Extra variance of per-cell measurements on steep local relief (module docstring, step 4).

    The horizontal error of the points (along the rays) matters in proportion to the
    local slope; ``horizontal_slope`` already charges a nominal slope, this charges the
    excess of the frame's own height gradient (largest difference to a 4-neighbour, per
    metre) over it: ``mean(hvar) * (g^2 - s^2)+ / min(n, independent_points)``.

    Parameters
    ----------
    hvar_sum, cnt : float64 (M,)
        Sum of the points' horizontal position variances (m^2) and number of points per occupied bin.
    bins : int64 (M,)
        Occupied bins (sorted) of the frame's (h, w) box; ``z_m`` float64 (M,) their measurement heights.
    h, w : int
        Shape of the frame's box; ``res`` the cell size, metres; ``p`` the ElevationParams.

    Returns
    -------
    float64 (M,)
        Variance to add to each bin's measurement, m^2 (0 on gentle relief).
    """
    hv = hvar_sum / cnt
    bins = np.ascontiguousarray(bins, dtype=np.int64)
    z_m = np.ascontiguousarray(z_m, dtype=np.float64)
    if _use_dense_box(h * w, bins.shape[0]):
        g = _k.neighbour_step(bins, z_m, int(h), int(w)) / res
    else:
        g = _neighbour_step_sorted(bins, z_m, int(h), int(w)) / res
    excess = np.maximum(g * g - p.horizontal_slope ** 2, 0.0)
    return hv * excess / np.minimum(cnt, p.independent_points)


#: azimuth bin of the free-space sweep, in tan(azimuth from the camera heading) (~0.57 deg)
_AZ_STEP = 0.01
#: extent of the polar grid of the sweep: |tan(azimuth)| (~72 deg either side of the heading) and range, metres
_CARVE_MAX_TAN = 3.0
_CARVE_MAX_RANGE_M = 30.0
#: points the free-space sweep's bin statistics are taken from at most (every point is still tested;
#: the density ratio is scale-free, carve_min_points counts subsample points)
_CARVE_STATS_POINTS = 100_000


def free_space_keep(dx, dy, dz, var, res: float, heading_xy, p: ElevationParams) -> np.ndarray:
    """Points of one frame not lying in space its own rays saw through (module docstring, step 3).

    Parameters
    ----------
    dx, dy, dz : float32 (N,)
        World offsets of the points from the camera centre, metres.
    var : float32 (N,)
        Height variance of each point, m^2.
    res : float
        Range bin, metres (the map resolution).
    heading_xy : array_like (2,)
        Unit horizontal direction the azimuth is measured from (the optical axis's).
    p : ElevationParams
        ``carve_reach_cells``, ``carve_low_sigma``, ``carve_density_ratio``, ``carve_tol_m``,
        ``carve_min_points``.

    Returns
    -------
    bool (N,)
        True for the points to keep.
    """
    f32 = np.float32
    arrs = [np.ascontiguousarray(a, dtype=f32) for a in (dx, dy, dz, var)]
    return _k.carve_keep(*arrs, float(res), float(heading_xy[0]), float(heading_xy[1]),
                         int(p.carve_reach_cells), float(p.carve_low_sigma), float(p.carve_density_ratio),
                         float(p.carve_tol_m), int(p.carve_min_points), _CARVE_STATS_POINTS, _CARVE_MAX_TAN,
                         _CARVE_MAX_RANGE_M, _AZ_STEP, int(p.carve_occluded_reach_cells))


_EMPTY_F32 = np.zeros(0, np.float32)
_EMPTY_BOOL = np.zeros(0, bool)
_EMPTY_U8 = np.zeros(0, np.uint8)

# ---------------------------------------------------------------- mapper
# channels of the tile pool (all float32; counters and indices are exact integers)
_H, _P, _NA, _NI, _ND, _AH, _AP, _AN, _LC, _ODO, _NF, _PS = range(12)
_NCH = 12
#: frames a map holds: the pool's float32 "last independent camera" channel counts the cameras (one per
#: frame) exactly below 2**24 (6 days of frames at 30 Hz)
MAX_INTEGRATIONS = 2 ** 24
#: a frame's points are reduced over the dense box they span when it has at most this many cells (or 8 per
#: point), else over their sorted cell keys, so that a frame's cost follows its points, not its extent
#: (two points 100 m apart spanned 4e6 cells: 97 ms)
DENSE_BOX_CELLS = 65_536


_DEFAULTS = np.array([np.nan, np.nan, 0, 0, 0, np.nan, np.nan, 0, -1, 0, 0, np.nan], dtype=np.float32)


def _use_dense_box(cells: int, n: int) -> bool:
    """Whether ``n`` points (or bins) spanning a box of ``cells`` cells are reduced over the dense box."""
    return cells <= max(DENSE_BOX_CELLS, 8 * n)


def independent_viewpoints(T_world_cameras, params: ElevationParams) -> int:
    """The most independent views any one cell of a drive can get: the cameras (4x4 world poses, in time
    order) that :class:`Viewpoints` counts as new (the rule of the fusion, step 6, applied to the whole
    drive).  A cell's veridicity reaches at most ``min(n, agree_frames) / agree_frames``: a camera that
    never moves (or a single frame) gives 1, i.e. 1/3 by default."""
    counts = viewpoint_counts(T_world_cameras, params)
    return int(counts[-1]) if counts.size else 0


def viewpoint_counts(T_world_cameras, params: ElevationParams) -> np.ndarray:
    """int (N,): :func:`independent_viewpoints` of the first k + 1 cameras, for every k (one pass)."""
    views = Viewpoints(params)
    out = np.zeros(len(T_world_cameras), dtype=np.int64)
    for k, T in enumerate(T_world_cameras):
        T = np.asarray(T, dtype=np.float64)
        views.add(T[:3, 3], T[:3, 2])
        out[k] = views.n
    return out


class Viewpoints:
    """The distinct viewpoints of a drive.  A camera is a *new* viewpoint unless it lies within
    ``independent_move_m`` of, and its optical axis within ``independent_turn_deg`` of, one that was new
    before it: such a frame repeats that view (the same pixels see the same ground through the same
    correlation windows) and its stereo errors with it, so it cannot make a cell surer, however long
    the rover was away in between (shuttling between two places, a look repeated from the same spot).
    The fusion counts a frame as independent for a cell only when it is a new viewpoint *and* moved or
    turned that much from the cell's last counted camera (``_fusion_kernels.fuse_cells``).  A repeat does
    not count even for a cell whose measurement from the earlier viewpoint the gate rejected (it shares
    that frame's errors, not the cell's): conservative, and rare (an outlier, then a frame within 0.05 m).

    The cameras are hashed by cubes of ``independent_move_m``, so a test costs O(1), not O(frames).
    """

    def __init__(self, params: ElevationParams):
        self.move_m = float(params.independent_move_m)
        self.cos_turn = float(np.cos(np.radians(params.independent_turn_deg)))
        self._cubes: dict[tuple[int, int, int], list[tuple[np.ndarray, np.ndarray]]] = {}
        self.n = 0

    def is_new(self, position, axis) -> bool:
        """Whether the camera at ``position`` looking along ``axis`` (unit, world) is a new viewpoint
        (nothing is kept: :meth:`add` does)."""
        return not self._repeats(*self._where(position, axis))

    def add(self, position, axis) -> bool:
        """:meth:`is_new`, and a new viewpoint is kept for later tests."""
        p, a, key = self._where(position, axis)
        if self._repeats(p, a, key):
            return False
        if key is not None:
            self._cubes.setdefault(key, []).append((p, a))
        self.n += 1
        return True

    def _repeats(self, p, a, key) -> bool:
        if key is None:             # (a move of 0 makes every frame new: nothing lies closer than 0)
            return False
        move2 = self.move_m ** 2
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                for dk in (-1, 0, 1):
                    for q, e in self._cubes.get((key[0] + di, key[1] + dj, key[2] + dk), ()):
                        if float(np.sum((p - q) ** 2)) < move2 and float(a @ e) > self.cos_turn:
                            return True
        return False

    def _where(self, position, axis):
        p = np.asarray(position, dtype=np.float64).reshape(3)
        a = np.asarray(axis, dtype=np.float64).reshape(3)
        if not self.move_m > 0:
            return p, a, None
        c = np.floor(p / self.move_m).astype(np.int64)
        return p, a, (int(c[0]), int(c[1]), int(c[2]))


class ElevationMapper:
    """Recursive fusion of stereo point clouds into a growing tiled elevation map.

    Parameters
    ----------
    params : ElevationParams
        Resolution, tile size, noise floor, gate and veridicity settings.

    Notes
    -----
    See the module docstring for the measurement model, the per-cell reduction,
    the fusion rules and the veridicity formula.
    """

    def __init__(self, params: ElevationParams | None = None):
        self.params = params if params is not None else ElevationParams()
        self.res = float(self.params.resolution_m)
        self.T = int(self.params.tile_cells)
        self._slot_of: dict[tuple[int, int], int] = {}
        self._tile_ij = np.zeros((0, 2), dtype=np.int64)
        self._pool = np.empty((_NCH, 0, self.T, self.T), dtype=np.float32)
        self._n_slots = 0
        self._cam_pos = np.zeros((0, 3))
        self._cam_dir = np.zeros((0, 3))
        self._views = Viewpoints(self.params)
        self._n_cams = 0
        self._odometer = 0.0
        #: the frame indices integrated (each frame is fused once; indices may be timestamps)
        self._frames_seen: set[int] = set()
        self._bbox = None  # (i0, i1, j0, j1) inclusive, global cell indices
        self.frames_integrated = 0
        #: blocks (see :class:`MapHistory`) the last :meth:`integrate` changed, int64 ids
        self.last_touched_blocks = np.zeros(0, dtype=np.int64)
        self.block_edge = _block_edge(self.T)

    # ------------------------------------------------------------ storage
    @property
    def n_tiles(self) -> int:
        """Tiles allocated so far."""
        return self._n_slots

    @property
    def memory_bytes(self) -> int:
        """Bytes held by the tile pool (allocated capacity)."""
        return int(self._pool.nbytes)

    def _grow_pool(self, need: int) -> None:
        cap = self._pool.shape[1]
        if need <= cap:
            return
        new_cap = max(need, 2 * cap, 4)
        pool = np.empty((_NCH, new_cap, self.T, self.T), dtype=np.float32)
        pool[:, :cap] = self._pool
        pool[:, cap:] = _DEFAULTS[:, None, None, None]
        self._pool = pool
        tij = np.zeros((new_cap, 2), dtype=np.int64)
        tij[:cap] = self._tile_ij
        self._tile_ij = tij

    def _slots_for(self, ti: np.ndarray, tj: np.ndarray) -> np.ndarray:
        """Slot of each (ti, tj) tile, allocating new tiles (loop over tiles only)."""
        ti0, tj0 = int(ti.min()), int(tj.min())
        tw = int(tj.max()) - tj0 + 1
        tkey = (ti - ti0) * tw + (tj - tj0)
        uk = np.flatnonzero(np.bincount(tkey))
        table = np.empty(int(uk.max()) + 1, dtype=np.int64)
        new = []
        for k in uk.tolist():
            ij = (ti0 + k // tw, tj0 + k % tw)
            s = self._slot_of.get(ij)
            if s is None:
                s = self._n_slots + len(new)
                new.append(ij)
                self._slot_of[ij] = s
            table[k] = s
        if new:
            self._grow_pool(self._n_slots + len(new))
            self._tile_ij[self._n_slots:self._n_slots + len(new)] = new
            self._n_slots += len(new)
        return table[tkey]

    def _camera_index(self, pos: np.ndarray, direction: np.ndarray) -> int:
        if self._n_cams == self._cam_pos.shape[0]:
            cap = max(16, 2 * self._n_cams)
            p = np.zeros((cap, 3))
            d = np.zeros((cap, 3))
            p[:self._n_cams] = self._cam_pos[:self._n_cams]
            d[:self._n_cams] = self._cam_dir[:self._n_cams]
            self._cam_pos, self._cam_dir = p, d
        if self._n_cams:
            self._odometer += float(np.linalg.norm(pos - self._cam_pos[self._n_cams - 1]))
        self._cam_pos[self._n_cams] = pos
        self._cam_dir[self._n_cams] = direction
        self._n_cams += 1
        return self._n_cams - 1

    @property
    def n_viewpoints(self) -> int:
        """The drive's new viewpoints so far (:class:`Viewpoints`; frames that fused no cell left out): the
        most independent frames any cell of this map can have had."""
        return self._views.n

    # ------------------------------------------------------------ update
    def integrate(self, points, T_world_camera, frame_index: int, camera_position_world=None) -> dict:
        """Fuse one frame's points into the map.

        Parameters
        ----------
        points : PointCloud
            ``xyz`` float32 (N, 3) camera frame, metres; ``depth_var`` float32 (N,) m^2
            (``confidence`` and ``uv`` are not needed).
        T_world_camera : array_like (4, 4)
            Rigid pose of the left camera, ``T_world_body @ T_body_camera``.
        frame_index : int
            Index of the frame, any whole number below 2**62 in magnitude (e.g. a timestamp in ns).
            An index integrated before is ignored (nothing is fused, the counts are 0): a frame's
            data is fused once.  A map holds at most 2**24 frames.
        camera_position_world : array_like (3,), optional
            Camera position used for independence and odometry; default the pose's translation.

        Returns
        -------
        dict
            ``n_points`` (used), ``n_cells`` (updated), ``n_new``, ``n_fused``, ``n_inconsistent``,
            ``n_switched``, ``n_mixed``, ``n_carved`` (points dropped as lying in free space, step 3),
            ``n_capped`` (cells measured where the view did not reach ``view_margin_m`` above, step 6),
            ``n_tiles``, ``ms``.
        """
        t0 = time.perf_counter()
        p = self.params
        T = _check_pose(T_world_camera)
        xyz, dvar, top = _check_points(points)
        frame_index = _check_frame_index(frame_index)
        if camera_position_world is None:
            cam_pos = T[:3, 3].copy()
        else:
            cam_pos = np.asarray(camera_position_world, dtype=np.float64).reshape(3)
        if frame_index in self._frames_seen:      # fused already (also after other frames): not again
            self.last_touched_blocks = np.zeros(0, dtype=np.int64)
            return {**self._no_stats(), "ms": (time.perf_counter() - t0) * 1e3}
        if self._n_cams >= MAX_INTEGRATIONS:      # (each frame adds a camera)
            raise InputError("frame_index", None, f"this map has fused {self._n_cams} frames, the most its "
                                                  f"float32 camera counter holds: start a new map")
        self._frames_seen.add(frame_index)
        cam_idx = self._camera_index(cam_pos, T[:3, 2])
        # (a repeat of an earlier viewpoint counts for no cell; the view is kept once it measured a cell:
        # an unreadable pair fused as no points must not make the next frame from there a repeat)
        new_view = self._views.is_new(cam_pos, T[:3, 2])
        self.frames_integrated += 1
        self.last_touched_blocks = np.zeros(0, dtype=np.int64)
        stats = self._no_stats()

        # world offsets from the camera and the point variances (module docstring, steps 1-2)
        R = np.ascontiguousarray(T[:3, :3], dtype=np.float32)
        t = T[:3, 3]
        dx, dy, dz, hvar, var, capped = _k.world_offsets(
            np.ascontiguousarray(xyz), np.ascontiguousarray(dvar), R, p.horizontal_slope ** 2,
            p.min_height_sigma_m ** 2, top, float(p.view_margin_m))      # (capped is empty when off)
        n_ok = int(dx.shape[0])
        if n_ok > p.max_points_per_frame:
            rng = np.random.default_rng(int(frame_index) & 0xFFFFFFFF)
            sub = rng.random(n_ok) < (p.max_points_per_frame / n_ok)
            dx, dy, dz, hvar, var = dx[sub], dy[sub], dz[sub], hvar[sub], var[sub]
            if capped.shape[0]:
                capped = capped[sub]
            n_ok = int(dx.shape[0])
        if n_ok == 0:
            stats["ms"] = (time.perf_counter() - t0) * 1e3
            return stats
        keep = _EMPTY_BOOL
        if p.free_space_carving:
            head = T[:2, 2] / max(float(np.hypot(T[0, 2], T[1, 2])), 1e-9)
            keep = free_space_keep(dx, dy, dz, var, self.res, head, p)
            n_keep = int(np.count_nonzero(keep))
            stats["n_carved"] = n_ok - n_keep
            n_ok = n_keep
            if n_ok == 0:
                stats["ms"] = (time.perf_counter() - t0) * 1e3
                return stats
        if capped.shape[0] not in (0, dx.shape[0]):
            raise RuntimeError(f"{capped.shape[0]} view-margin flags for {dx.shape[0]} points")  # (a bug)
        key, wz, hvar, var, capped, i0, j0, h, w = _k.cell_keys(dx, dy, dz, hvar, var, capped, keep, float(t[0]),
                                                                float(t[1]), float(t[2]), 1.0 / self.res)
        rc = dict(independent_points=p.independent_points, mixed_spread_m=p.mixed_spread_m,
                  min_var=p.min_height_sigma_m ** 2)
        if _use_dense_box(h * w, n_ok):
            bins, z_m, var_m, mixed, n_pts, hv_sum, n_cap = reduce_cells(key, wz, var, h * w, hvar=hvar,
                                                                         capped=capped, **rc)
            var_m = var_m + _edge_variance(hv_sum, n_pts, bins, z_m, h, w, self.res, p)
            ci = bins // w + i0
            cj = bins % w + j0
        else:  # sparse frame spread over a large area: compact the keys by sorting (cost ~ its points)
            ukey, key_c = np.unique(key, return_inverse=True)
            bins, z_m, var_m, mixed, n_pts, hv_sum, n_cap = reduce_cells(key_c.ravel(), wz, var, ukey.shape[0],
                                                                         hvar=hvar, capped=capped, **rc)
            var_m = var_m + _edge_variance(hv_sum, n_pts, ukey[bins], z_m, h, w, self.res, p)
            ci = ukey[bins] // w + i0
            cj = ukey[bins] % w + j0
        stats["n_points"] = n_ok
        stats["n_mixed"] = int(np.count_nonzero(mixed))
        # a cell counts a view only where the view reached view_margin_m above most of its points (step 6)
        if capped.shape[0] not in (0, key.shape[0]):
            raise RuntimeError(f"{capped.shape[0]} view-margin flags for {key.shape[0]} points")   # (a bug)
        seen_above = (2.0 * n_cap <= n_pts).view(np.uint8) if capped.shape[0] else _EMPTY_U8
        stats["n_capped"] = int(seen_above.shape[0] - np.count_nonzero(seen_above)) if capped.shape[0] else 0
        stats.update(self._fuse(ci, cj, z_m, var_m, cam_idx, new_view, seen_above))
        if new_view:
            self._views.add(cam_pos, T[:3, 2])
        bb = (int(ci.min()), int(ci.max()), int(cj.min()), int(cj.max()))
        if self._bbox is None:
            self._bbox = bb
        else:
            a = self._bbox
            self._bbox = (min(a[0], bb[0]), max(a[1], bb[1]), min(a[2], bb[2]), max(a[3], bb[3]))
        stats["n_tiles"] = self._n_slots
        stats["ms"] = (time.perf_counter() - t0) * 1e3
        return stats

    def _no_stats(self) -> dict:
        """The counts of :meth:`integrate` for a frame that fused nothing."""
        return {"n_points": 0, "n_cells": 0, "n_new": 0, "n_fused": 0, "n_inconsistent": 0,
                "n_switched": 0, "n_mixed": 0, "n_carved": 0, "n_capped": 0, "n_tiles": self._n_slots,
                "ms": 0.0}

    def _fuse(self, ci, cj, z, R, cam_idx: int, new_view: bool, seen_above: np.ndarray) -> dict:
        p = self.params
        Tc = self.T
        ti, tj = ci // Tc, cj // Tc
        slots = self._slots_for(ti, tj)
        flat = slots * (Tc * Tc) + (ci - ti * Tc) * Tc + (cj - tj * Tc)
        pool = self._pool.reshape(_NCH, -1)
        new_n, cons_n, incon_n, switch_n = _k.fuse_cells(
            pool, np.ascontiguousarray(flat, dtype=np.int64), np.ascontiguousarray(z, dtype=np.float64),
            np.ascontiguousarray(R, dtype=np.float64), int(cam_idx), self._cam_pos,
            self._cam_dir, float(self._odometer), float(p.motion_var_per_m), float(p.gate_sigma ** 2),
            float(p.min_height_sigma_m ** 2), float(p.switch_frames), float(p.independent_move_m ** 2),
            float(np.cos(np.radians(p.independent_turn_deg))), bool(new_view), seen_above)
        self.last_touched_blocks = self._blocks_of(slots, flat)
        return {"n_cells": int(flat.shape[0]), "n_new": new_n, "n_fused": cons_n,
                "n_inconsistent": incon_n, "n_switched": switch_n}

    # ------------------------------------------------------------ output
    def snapshot(self) -> ElevationMap:
        """The fused map as a dense :class:`ElevationMap` over the bounding box of the cells seen.

        Cost is one copy of the touched tiles plus a few vectorised operations over the
        box (no per-point work).  An empty mapper gives a (0, 0) map at the world origin.
        """
        ns = self._n_slots
        return _assemble_map(self._pool[list(_SNAP_CHANNELS), :ns], self._tile_ij[:ns], self._bbox,
                             self._odometer, self.T, self.res, self.params)

    def _blocks_of(self, slots: np.ndarray, flat: np.ndarray) -> np.ndarray:
        """Sorted distinct ids of the blocks holding pool cells ``flat`` (a scatter into a mask of all
        the blocks, O(cells); a sort of the cells' block ids cost 1-2 ms on a 300k-point frame)."""
        Tc, B = self.T, self.block_edge
        nb = Tc // B
        rc = flat % (Tc * Tc)
        bid = slots * (nb * nb) + ((rc // Tc) // B) * nb + (rc % Tc) // B
        mark = np.zeros(self._n_slots * nb * nb, dtype=bool)
        mark[bid] = True
        return np.flatnonzero(mark)

    def blocks(self, ids: np.ndarray) -> np.ndarray:
        """float32 (len(ids), C, B, B) copy of the snapshot channels of blocks ``ids`` (see :class:`MapHistory`)."""
        B = self.block_edge
        nb = self.T // B
        ids = np.asarray(ids, dtype=np.int64)
        p6 = self._pool.reshape(_NCH, -1, nb, B, nb, B)
        ch = np.asarray(_SNAP_CHANNELS)[:, None]
        out = p6[ch, (ids // (nb * nb))[None], ((ids // nb) % nb)[None], :, (ids % nb)[None], :]  # (C, n, B, B)
        return np.ascontiguousarray(out.transpose(1, 0, 2, 3))


#: pool channels a snapshot reads
_SNAP_CHANNELS = (_H, _PS, _NA, _NI, _ND, _ODO, _NF)     # (the stated variance, not the fusion's weight)


def _block_edge(tile_cells: int) -> int:
    """Edge (cells) of the blocks :class:`MapHistory` versions: the largest divisor of the tile up to 8
    (measured on a 24 m drive: 8 keeps 37 % less than 16, whose blocks a view's edge only partly covers)."""
    return next(b for b in range(8, 0, -1) if tile_cells % b == 0)


def _assemble_map(src: np.ndarray, tij: np.ndarray, bbox, odometer: float, Tc: int, res: float,
                  p: ElevationParams) -> ElevationMap:
    """Dense :class:`ElevationMap` of tiles ``src`` (C, ns, T, T) (the ``_SNAP_CHANNELS``) at tile indices
    ``tij`` (ns, 2), cropped to ``bbox`` (i0, i1, j0, j1) of global cells, variances aged to ``odometer``."""
    if bbox is None:
        z = np.zeros((0, 0), dtype=np.float32)
        return ElevationMap(GridGeometry((0.0, 0.0), res, (0, 0)), z, z.copy(), z.copy(), z.copy())
    i0, i1, j0, j1 = bbox
    ti0, ti1, tj0, tj1 = i0 // Tc, i1 // Tc, j0 // Tc, j1 // Tc
    nti, ntj = ti1 - ti0 + 1, tj1 - tj0 + 1
    C = len(_SNAP_CHANNELS)
    dense = np.empty((C, nti, Tc, ntj, Tc), dtype=np.float32)
    dense[...] = _DEFAULTS[list(_SNAP_CHANNELS)][:, None, None, None, None]
    dense[:, tij[:, 0] - ti0, :, tij[:, 1] - tj0, :] = src.transpose(1, 0, 2, 3)
    dense = dense.reshape(C, nti * Tc, ntj * Tc)
    r0, c0 = i0 - ti0 * Tc, j0 - tj0 * Tc
    dense = dense[:, r0:r0 + (i1 - i0 + 1), c0:c0 + (j1 - j0 + 1)]
    h, P, na, ni, nd, odo, nf = dense
    var = P + np.float32(p.motion_var_per_m) * np.maximum(np.float32(odometer) - odo, 0)
    g2 = np.float32(p.good_sigma_m ** 2)
    A = np.float32(p.agree_frames)
    with np.errstate(invalid="ignore", divide="ignore"):
        ver = (np.minimum(ni, A) / A) * (g2 / (g2 + var)) * (na / np.maximum(na + nd, 1))
    ver = np.where(np.isfinite(h), ver, np.nan).astype(np.float32)
    geom = GridGeometry((j0 * res, i0 * res), res, h.shape)
    return ElevationMap(geom, np.ascontiguousarray(h), np.ascontiguousarray(var, dtype=np.float32),
                        ver, np.ascontiguousarray(nf))


class MapHistory:
    """The fused map after every frame, kept as the blocks each frame changed.

    :meth:`record` after each :meth:`ElevationMapper.integrate` keeps a copy of only the
    ``block_edge`` x ``block_edge`` cell blocks that frame changed (the fusion writes no other
    cell) and which blocks they were; every ``CHECKPOINT`` frames it also keeps the table of each
    block's latest version.  :meth:`snapshot` of frame k starts from the checkpoint at or before k,
    applies the changes of the frames since, gathers the versions in force and ages the variances
    to k's odometer: exactly the map :meth:`ElevationMapper.snapshot` gave after frame k.  Memory
    is the cells the frames touched (about one view's worth per frame) plus one table per
    ``CHECKPOINT`` frames, not frames x the map's area as a dense snapshot per frame would be.
    Versions live in chunks of about ``CHUNK_BYTES`` (nothing stored is reallocated).
    """

    CHECKPOINT = 32              # frames between two full tables of latest versions
    CHUNK_BYTES = 4 * 2 ** 20    # bytes of block versions per chunk

    def __init__(self, mapper: ElevationMapper):
        self.T, self.res, self.params = mapper.T, mapper.res, mapper.params
        self.B = mapper.block_edge
        self._nb2 = (self.T // self.B) ** 2           # blocks per tile
        self._vshape = (len(_SNAP_CHANNELS), self.B, self.B)
        self._chunk = max(16, self.CHUNK_BYTES // (4 * int(np.prod(self._vshape))))   # versions per chunk
        self._chunks: list[np.ndarray] = []
        self._nv = 0                                  # versions stored
        self._latest = np.zeros(0, dtype=np.int64)    # block id -> latest version (-1 none), now
        self._tile_ij = np.zeros((0, 2), dtype=np.int64)
        self._frames: list[tuple] = []                # (changed ids, their versions, n_slots, bbox, odometer)
        self._checkpoints: list[np.ndarray] = []      # latest table after frame CHECKPOINT * c

    def __len__(self) -> int:
        return len(self._frames)

    @property
    def nbytes(self) -> int:
        """Bytes held: block versions (allocated chunks), per-frame changes, checkpoints, tile indices."""
        return (sum(c.nbytes for c in self._chunks) + sum(f[0].nbytes + f[1].nbytes for f in self._frames)
                + sum(t.nbytes for t in self._checkpoints) + self._tile_ij.nbytes)

    def record(self, mapper: ElevationMapper) -> None:
        """Keep the map as ``mapper`` holds it now (call once after each integrate, in frame order)."""
        ns = mapper.n_tiles
        if ns > len(self._tile_ij):
            self._tile_ij = np.concatenate([self._tile_ij, mapper._tile_ij[len(self._tile_ij):ns]])
        if ns * self._nb2 > len(self._latest):
            self._latest = np.concatenate([self._latest,
                                           np.full(ns * self._nb2 - len(self._latest), -1, dtype=np.int64)])
        ids = np.asarray(mapper.last_touched_blocks, dtype=np.int64)
        v = np.arange(self._nv, self._nv + len(ids), dtype=np.int64)
        if len(ids):
            data = mapper.blocks(ids)
            done = 0
            while done < len(ids):
                k = self._nv % self._chunk
                if k == 0:
                    self._chunks.append(np.empty((self._chunk,) + self._vshape, dtype=np.float32))
                n = min(self._chunk - k, len(ids) - done)
                self._chunks[-1][k:k + n] = data[done:done + n]
                self._nv += n
                done += n
            self._latest[ids] = v
        if len(self._frames) % self.CHECKPOINT == 0:
            self._checkpoints.append(self._latest.copy())
        self._frames.append((ids, v, ns, mapper._bbox, float(mapper._odometer)))

    def _table(self, k: int) -> np.ndarray:
        """Latest version of every block after frame k: its checkpoint, then the changes since."""
        c = k // self.CHECKPOINT
        ns = self._frames[k][2]
        table = np.full(ns * self._nb2, -1, dtype=np.int64)
        base = self._checkpoints[c]
        table[:len(base)] = base
        for j in range(c * self.CHECKPOINT + 1, k + 1):     # at most CHECKPOINT - 1 frames (not cells)
            ids, v = self._frames[j][0], self._frames[j][1]
            table[ids] = v
        return table

    def snapshot(self, k: int) -> ElevationMap:
        """The map after the k-th recorded frame (0-based; negative counts from the end)."""
        k = range(len(self._frames))[k]          # (IndexError outside)
        _, _, ns, bbox, odo = self._frames[k]
        B, T, nb = self.B, self.T, self.T // self.B
        C = len(_SNAP_CHANNELS)
        blocks = np.empty((ns * self._nb2, C, B, B), dtype=np.float32)
        blocks[...] = _DEFAULTS[list(_SNAP_CHANNELS)][None, :, None, None]
        table = self._table(k)
        have = np.flatnonzero(table >= 0)
        v = table[have]
        chunk = v // self._chunk
        for c in np.unique(chunk).tolist():       # a loop over chunks of versions (not cells)
            m = chunk == c
            blocks[have[m]] = self._chunks[c][v[m] % self._chunk]
        src = blocks.reshape(ns, nb, nb, C, B, B).transpose(3, 0, 1, 4, 2, 5).reshape(C, ns, T, T)
        return _assemble_map(src, self._tile_ij[:ns], bbox, odo, T, self.res, self.params)


def _check_pose(T) -> np.ndarray:
    from pipeline.types import is_rigid
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not is_rigid(T, tol=1e-3):
        raise InputError("T_world_camera", None, f"expected a rigid 4x4 transform, got shape {T.shape}"
                         if T.shape != (4, 4) else "expected a rigid 4x4 transform (rotation + translation)")
    return T


def _check_frame_index(frame_index) -> int:
    """``frame_index`` as an int, or an :class:`InputError` (a bool, a string, 2.5, 1e300 are refused)."""
    if isinstance(frame_index, (bool, np.bool_)) or not isinstance(frame_index, (int, np.integer)):
        if not (isinstance(frame_index, (float, np.floating)) and float(frame_index).is_integer()):
            raise InputError("frame_index", None, f"expected a whole number, got {frame_index!r}")
    if not -2 ** 62 <= int(frame_index) < 2 ** 62:     # (a dict key; refused beyond, as a likely mistake)
        raise InputError("frame_index", None, f"expected a whole number below 2**62 in magnitude, "
                                              f"got {frame_index!r}")
    return int(frame_index)


def _check_points(points):
    try:
        xyz = np.asarray(points.xyz, dtype=np.float32)
        dvar = np.asarray(points.depth_var, dtype=np.float32)
    except AttributeError as e:
        raise InputError("points", None, f"expected a PointCloud with xyz and depth_var: {e}") from None
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise InputError("points", "xyz", f"expected shape (N, 3), got {xyz.shape}")
    if dvar.shape != (xyz.shape[0],):
        raise InputError("points", "depth_var", f"expected shape ({xyz.shape[0]},), got {dvar.shape}")
    raw = getattr(points, "top_edge_y_per_z", None)
    try:
        if isinstance(raw, bool):
            raise TypeError
        top = float(raw) if raw is not None else float("nan")
    except (TypeError, ValueError):
        raise InputError("points", "top_edge_y_per_z", f"expected a finite number or None, got {raw!r}") from None
    if raw is not None and not np.isfinite(top):
        raise InputError("points", "top_edge_y_per_z", f"expected a finite number or None, got {raw!r}")
    return xyz, dvar, top


# ------------------------------------------------------------------ mesh
def _flat_blocks(h: np.ndarray, tol: float, labels, max_block: int) -> list:
    """``[(b, mergeable bool (nb_i, nb_j)), ...]`` for b = 2, 4, ... <= max_block: the aligned blocks of
    b x b cell spans (vertices ``[bi*b, (bi+1)*b] x [bj*b, (bj+1)*b]`` of ``h``) whose vertices are all
    known, share one label, and lie within ``tol`` of the two triangles through the block's corners
    (bilinear deviation plus the corners' twist bounds that error), and whose four sub-blocks qualify."""
    from numpy.lib.stride_tricks import sliding_window_view
    H, W = h.shape
    known = np.isfinite(h)
    hz = np.where(known, h, 0.0).astype(np.float64)
    lab = None if labels is None else np.asarray(labels)
    prev = known[:-1, :-1] & known[:-1, 1:] & known[1:, :-1] & known[1:, 1:]   # single cells, all known
    out = []
    b = 2
    while b <= max_block:
        nb_i, nb_j = (H - 1) // b, (W - 1) // b
        if nb_i == 0 or nb_j == 0:
            break
        ok = prev[:2 * nb_i, :2 * nb_j].reshape(nb_i, 2, nb_j, 2).all(axis=(1, 3))
        win = sliding_window_view(hz, (b + 1, b + 1))[::b, ::b][:nb_i, :nb_j]
        t = np.linspace(0.0, 1.0, b + 1)
        h00, h01 = win[..., :1, :1], win[..., :1, -1:]
        h10, h11 = win[..., -1:, :1], win[..., -1:, -1:]
        u, v = t[None, :], t[:, None]                       # along j (columns), along i (rows)
        bil = h00 * (1 - v) * (1 - u) + h01 * (1 - v) * u + h10 * v * (1 - u) + h11 * v * u
        dev = np.abs(win - bil).max(axis=(-1, -2))
        twist = 0.25 * np.abs(h00 + h11 - h01 - h10)[..., 0, 0]
        ok &= dev + twist <= tol
        if lab is not None:
            lw = sliding_window_view(lab, (b + 1, b + 1))[::b, ::b][:nb_i, :nb_j]
            ok &= (lw == lw[..., :1, :1]).all(axis=(-1, -2))
        out.append((b, ok))
        prev = ok
        b *= 2
    return out


def elevation_mesh(emap: ElevationMap, vertex_colors=None, *, max_error_m: float = 0.0, labels=None,
                   max_block: int = 16):
    """Triangle mesh of the known surface of an elevation map.

    Vertices sit at the centres of known cells (world x, y, height); each 2x2 block of
    cells gives two triangles when all four are known, one when exactly three are, and
    none otherwise, so no face spans an unknown cell.  Faces wind counter-clockwise seen
    from above (normals up).

    With ``max_error_m`` > 0 flat ground is drawn with fewer, larger triangles: an aligned
    square block of ``2^k`` x ``2^k`` cell spans (``k >= 1``, up to ``max_block``) whose
    vertices are all known and all lie within ``max_error_m`` of the two triangles through
    its corners becomes those two triangles (the largest such block wins; where a block
    meets smaller ones the surface may crack by at most ``max_error_m`` at their shared
    edge).  ``labels`` (an (H, W) array, e.g. a class per cell) keeps cells with different
    labels out of one block.  Vertices no face uses are dropped.

    Parameters
    ----------
    emap : ElevationMap
    vertex_colors : ndarray (H, W, 3|4) uint8 or float in [0, 1], optional
        Colour of each cell.
    max_error_m : float
        Height error allowed by merging flat blocks, metres; 0 (the default): one quad per 2x2 cells.
    labels : ndarray (H, W), optional
        Cells merged into one block must share their label.
    max_block : int
        Largest block edge, in cell spans (a power of two).

    Returns
    -------
    trimesh.Trimesh
        ``vertices`` float64 (V, 3), ``faces`` int64 (F, 3); empty when nothing is known.
    """
    import trimesh

    h = emap.height
    H, W = h.shape
    if max_error_m > 0:
        if labels is not None and np.shape(labels) != (H, W):
            raise ValueError(f"labels must be (H, W) = ({H}, {W}), got {np.shape(labels)}")
        if max_block < 2 or max_block & (max_block - 1):
            raise ValueError(f"max_block must be a power of two >= 2, got {max_block}")
    known = np.isfinite(h)
    vid = np.full((H, W), -1, dtype=np.int64)
    n = int(known.sum())
    vid[known] = np.arange(n)
    ii, jj = np.nonzero(known)
    xy = emap.geometry.index_to_world(ii, jj)
    verts = np.column_stack([xy, h[known].astype(np.float64)])
    faces = np.zeros((0, 3), dtype=np.int64)
    if H >= 2 and W >= 2:
        tris = []
        done = np.zeros((H - 1, W - 1), dtype=bool)          # cells drawn by a merged block
        if max_error_m > 0:
            for bs, m in reversed(_flat_blocks(h, float(max_error_m), labels, int(max_block))):   # largest first
                nb_i, nb_j = m.shape
                m = m & ~done[:nb_i * bs, :nb_j * bs].reshape(nb_i, bs, nb_j, bs).any(axis=(1, 3))
                bi, bj = np.nonzero(m)
                A, B = vid[bi * bs, bj * bs], vid[bi * bs, (bj + 1) * bs]
                C, D = vid[(bi + 1) * bs, (bj + 1) * bs], vid[(bi + 1) * bs, bj * bs]
                tris += [np.column_stack([A, B, C]), np.column_stack([A, C, D])]
                done[:nb_i * bs, :nb_j * bs] |= np.repeat(np.repeat(m, bs, axis=0), bs, axis=1)
        free = ~done.ravel()
        a, b = vid[:-1, :-1].ravel(), vid[:-1, 1:].ravel()
        d, c = vid[1:, :-1].ravel(), vid[1:, 1:].ravel()
        ka, kb, kc, kd = a >= 0, b >= 0, c >= 0, d >= 0
        nk = ka.astype(int) + kb + kc + kd
        f4 = (nk == 4) & free
        three = (nk == 3) & free
        tris += [np.column_stack([a[f4], b[f4], c[f4]]), np.column_stack([a[f4], c[f4], d[f4]])]
        for miss, tri in ((~ka, (b, c, d)), (~kb, (a, c, d)), (~kc, (a, b, d)), (~kd, (a, b, c))):
            m = three & miss
            tris.append(np.column_stack([t[m] for t in tri]))
        faces = np.concatenate(tris, axis=0).astype(np.int64)
    colors = None
    if vertex_colors is not None:
        vc = np.asarray(vertex_colors)
        if vc.shape[:2] != (H, W) or vc.ndim != 3 or vc.shape[2] not in (3, 4):
            raise ValueError(f"vertex_colors must be (H, W, 3|4) = ({H}, {W}, 3|4), got {vc.shape}")
        vc = vc[known]
        if vc.dtype != np.uint8:
            vc = np.clip(np.round(vc.astype(np.float64) * 255), 0, 255).astype(np.uint8)
        colors = vc
    if max_error_m > 0 and len(faces):                      # drop the vertices inside merged blocks
        used = np.zeros(n, dtype=bool)
        used[faces.ravel()] = True
        remap = np.cumsum(used) - 1
        faces = remap[faces]
        verts = verts[used]
        colors = None if colors is None else colors[used]
    return trimesh.Trimesh(vertices=verts, faces=faces, vertex_colors=colors, process=False)


#: world (z up) -> glTF axes (+Y up, +Z towards the viewer): a -90 deg rotation about x, (x, y, z) -> (x, z, -y)
GLTF_FROM_WORLD = np.array([[1.0, 0, 0, 0], [0, 0, 1.0, 0], [0, -1.0, 0, 0], [0, 0, 0, 1.0]])


def mesh_file_bytes(mesh, file_type: str) -> bytes:
    """A world-frame mesh (e.g. :func:`elevation_mesh`'s, vertex colours optional) as a ``"ply"`` or ``"glb"`` file.

    Both keep world coordinates to float64 precision, which matters far from the origin (at UTM
    coordinates float32 vertices are 0.25 m apart, and 81 % of a map's faces came out upside down):

    * PLY (z up): binary, ``double`` x, y, z (trimesh writes ``float``), RGBA per vertex when the
      mesh has colours, triangles as ``int`` indices;
    * GLB (glTF is +Y up: (x, z, -y)): the float32 vertices are relative to a local origin (the
      centre of the vertices' x, y box rounded to 1 m, z = 0), which the mesh's node carries in its
      ``matrix`` (JSON, double) numbers, so a viewer places it exactly.

    Only vertex colours are written (face colours are dropped).
    """
    import trimesh
    v = np.asarray(mesh.vertices, dtype=np.float64)
    f = np.asarray(mesh.faces, dtype=np.int64)
    colors = None
    if getattr(mesh.visual, "kind", None) == "vertex":
        colors = np.asarray(mesh.visual.vertex_colors, dtype=np.uint8).reshape(len(v), -1)
    if file_type == "ply":
        vt = [("x", "<f8"), ("y", "<f8"), ("z", "<f8")]
        props = ["double x", "double y", "double z"]
        if colors is not None:
            vt += [(c, "u1") for c in ("red", "green", "blue", "alpha")]
            props += [f"uchar {c}" for c in ("red", "green", "blue", "alpha")]
        verts = np.empty(len(v), dtype=vt)
        verts["x"], verts["y"], verts["z"] = v[:, 0], v[:, 1], v[:, 2]
        if colors is not None:
            rgba = np.concatenate([colors[:, :3], colors[:, 3:4] if colors.shape[1] > 3
                                   else np.full((len(v), 1), 255, np.uint8)], axis=1)
            for k, c in enumerate(("red", "green", "blue", "alpha")):
                verts[c] = rgba[:, k]
        faces = np.empty(len(f), dtype=[("n", "u1"), ("i", "<i4", (3,))])
        faces["n"], faces["i"] = 3, f
        header = "\n".join(["ply", "format binary_little_endian 1.0", f"element vertex {len(v)}",
                            *(f"property {p}" for p in props), f"element face {len(f)}",
                            "property list uchar int vertex_indices", "end_header"]) + "\n"
        return header.encode("ascii") + verts.tobytes() + faces.tobytes()
    if file_type == "glb":
        origin = np.zeros(3)
        if len(v):
            origin[:2] = np.round((v[:, :2].min(axis=0) + v[:, :2].max(axis=0)) / 2.0)
        local = trimesh.Trimesh(v - origin, f, process=False,
                                vertex_colors=colors if colors is not None else None)
        local.apply_transform(GLTF_FROM_WORLD)
        T = np.eye(4)
        T[:3, 3] = GLTF_FROM_WORLD[:3, :3] @ origin
        scene = trimesh.Scene()
        scene.add_geometry(local, node_name="elevation_mesh", geom_name="elevation_mesh", transform=T)
        return scene.export(file_type="glb")
    raise ValueError(f"file_type must be 'ply' or 'glb', got {file_type!r}")
