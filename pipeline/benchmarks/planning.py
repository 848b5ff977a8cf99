"""Cell decomposition + planning: speed, cell counts and path length against peers, in one run.

Maps: 400 x 400 grids at 0.05 m (20 m x 20 m) of random axis-aligned rectangles
and discs, grown until the raw obstacles cover 10 / 20 / 30 % of the grid, then
inflated by the robot radius (0.25 m) with a Euclidean distance transform, as in
PLANNING_NOTES.md.  Queries: random start/goal pixel centres in the largest
free component, random start heading.

For every query, in the same process:

- **ours**, both via-point rules (``greedy``: the method's closest-point rule;
  ``funnel``: string pulling), the full ``plan_path`` (search, via-points,
  spline, collision check and repair) -- time and length of the returned path;
  plus the length of the straight polyline through the via-points;
- **FMM**: scikit-fmm (second-order fast marching) geodesic distance from the
  goal in the same free space -- the any-angle near-optimal reference (within
  about 0.5-3 % of the exact shortest path; pixel centres cannot hug a corner as
  closely as a continuous path, so ratios slightly below 1 are possible);
- **grid A***: 8-connected shortest path on the free pixels (costs 1 and
  sqrt 2), by scipy's Dijkstra from the goal (the length the optimal grid A*
  returns).

Collisions: every returned path is checked against the final occupancy grid
(``path_collides``: exact rasterisation of every sample-to-sample segment).

Run: ``python -m pipeline bench planning [--quick]``.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
from scipy import ndimage as ndi

from pipeline.decomposition import decompose
from pipeline.grid import GridGeometry
from pipeline.params import PlanningParams
from pipeline.planning import path_collides, plan_path

__all__ = ["random_obstacles", "inflate", "SimpleOccupancy", "run"]


class SimpleOccupancy:
    """The three fields ``plan_path`` reads from an OccupancyGrid (for tests and benchmarks)."""

    def __init__(self, geometry, occupied, unknown=None, raw=None):
        self.geometry = geometry
        self.occupied = np.asarray(occupied, dtype=bool)
        self.unknown = np.zeros_like(self.occupied) if unknown is None else np.asarray(unknown, dtype=bool)
        self.raw = self.occupied if raw is None else raw


def random_obstacles(shape, density, rng, *, max_rect_px=30, max_disc_px=15) -> np.ndarray:
    """Random rectangles and discs until ``density`` of the grid is covered.

    Parameters
    ----------
    shape : tuple of int
        (H, W).
    density : float
        Target covered fraction in [0, 1).
    rng : numpy.random.Generator

    Returns
    -------
    ndarray of bool, shape (H, W)
    """
    H, W = shape
    raw = np.zeros(shape, dtype=bool)
    while raw.mean() < density:
        batch = []
        for _ in range(8):
            if rng.random() < 0.5:
                h, w = rng.integers(3, max_rect_px, 2)
                i, j = rng.integers(0, H), rng.integers(0, W)
                batch.append(("r", i, j, h, w))
            else:
                batch.append(("d", rng.uniform(0, H), rng.uniform(0, W), rng.uniform(2, max_disc_px)))
        for b in batch:
            if b[0] == "r":
                _, i, j, h, w = b
                raw[i:i + h, j:j + w] = True
            else:
                _, ci, cj, r = b
                i0, i1 = max(int(ci - r) - 1, 0), min(int(ci + r) + 2, H)
                j0, j1 = max(int(cj - r) - 1, 0), min(int(cj + r) + 2, W)
                yy, xx = np.mgrid[i0:i1, j0:j1]
                raw[i0:i1, j0:j1] |= (yy + 0.5 - ci) ** 2 + (xx + 0.5 - cj) ** 2 <= r * r
            if raw.mean() >= density:
                break
    return raw


def inflate(raw, radius_px) -> np.ndarray:
    """Cells whose centre is within ``radius_px`` of a raw-occupied centre (bool (H, W))."""
    if not raw.any():
        return raw.copy()
    return ndi.distance_transform_edt(~raw) <= radius_px


def _grid_graph(free):
    """8-connected sparse graph of free pixels (costs 1 / sqrt 2), no corner cutting."""
    from scipy.sparse import coo_matrix
    H, W = free.shape
    F = np.zeros((H + 2, W + 2), dtype=bool)
    F[1:-1, 1:-1] = free
    idx = np.full((H + 2, W + 2), -1, dtype=np.int64)
    idx[1:-1, 1:-1] = np.arange(H * W).reshape(H, W)

    def sh(A, di, dj):
        return A[1 + di:H + 1 + di, 1 + dj:W + 1 + dj]

    rows, cols, w = [], [], []
    for di, dj in ((0, 1), (1, 0), (1, 1), (1, -1)):
        ok = free & sh(F, di, dj)
        if di and dj:  # diagonal: both side pixels free (no squeezing through a corner)
            ok &= sh(F, di, 0) & sh(F, 0, dj)
        rows.append(idx[1:-1, 1:-1][ok]); cols.append(sh(idx, di, dj)[ok])
        w.append(np.full(int(ok.sum()), float(np.hypot(di, dj))))
    r = np.concatenate(rows); c = np.concatenate(cols); ww = np.concatenate(w)
    return coo_matrix((np.concatenate([ww, ww]), (np.concatenate([r, c]), np.concatenate([c, r]))),
                      shape=(H * W, H * W)).tocsr()


def _queries(free, n, rng):
    lab, nl = ndi.label(free)
    if nl == 0:
        return []
    big = np.argmax(np.bincount(lab.ravel())[1:]) + 1
    ii, jj = np.nonzero(lab == big)
    out = []
    while len(out) < n:
        a, b = rng.integers(0, ii.size, 2)
        if np.hypot(ii[a] - ii[b], jj[a] - jj[b]) < 40:   # at least 2 m apart
            continue
        out.append(((int(ii[a]), int(jj[a])), (int(ii[b]), int(jj[b])), float(rng.uniform(-np.pi, np.pi))))
    return out


def run(quick: bool = False) -> dict:
    """Run the benchmark, print a table, return the figures.

    Returns ``{"densities": {"10%": row, ...}, "target": {"what", "met", "parts"}}``.
    """
    try:
        import skfmm
    except ImportError:  # pragma: no cover
        skfmm = None
        print("scikit-fmm is not installed (pip install scikit-fmm): no any-angle reference, "
              "lengths are given against 8-connected grid A* only")
    from scipy.sparse.csgraph import dijkstra
    rng = np.random.default_rng(2026)
    n_q = 6 if quick else 20
    densities = (0.1, 0.2, 0.3)
    res = 0.05
    radius_m = 0.25
    params = PlanningParams(robot_radius_m=radius_m)
    results = {}
    print(f"{'density':>7} {'cells':>5} {'cells/free':>10} {'decomp':>8} | {'method':>6} {'query med':>9} "
          f"{'p90':>7} {'dec+q med':>9} | {'L/FMM med':>9} {'mean':>6} {'p90':>6} {'max':>6} | "
          f"{'poly/FMM':>8} {'L/A*8':>6} {'A*8/FMM':>7} {'straight legs':>13} {'coll':>4}")
    for dens in densities:
        raw = random_obstacles((400, 400), dens, rng)
        occ = inflate(raw, radius_m / res)
        geo = GridGeometry((0.0, 0.0), res, occ.shape)
        O = SimpleOccupancy(geo, occ, raw=raw)
        free = ~occ
        td = []
        for _ in range(3 if quick else 5):
            t0 = time.perf_counter()
            dec = decompose(free, geo)
            td.append(time.perf_counter() - t0)
        t_dec = float(np.median(td)) * 1e3
        graph = _grid_graph(free)
        qs = _queries(free, n_q, rng)
        ref_fmm, ref_astar, t_fmm, t_astar = [], [], [], []
        for (si, sj), (gi, gj), _ in qs:
            t0 = time.perf_counter()
            dist = dijkstra(graph, indices=gi * 400 + gj)
            t_astar.append(time.perf_counter() - t0)
            ref_astar.append(float(dist[si * 400 + sj]) * res)
            if skfmm is not None:
                phi = np.ones(occ.shape)
                phi[gi, gj] = -1.0
                t0 = time.perf_counter()
                d = skfmm.distance(np.ma.MaskedArray(phi, occ), dx=res, order=2)
                t_fmm.append(time.perf_counter() - t0)
                ref_fmm.append(float(d[si, sj]) + 0.5 * res)
            else:
                ref_fmm.append(np.nan)
        ref_fmm = np.asarray(ref_fmm)
        ref_astar = np.asarray(ref_astar)
        row = {"density": dens, "cells": dec.n_cells, "free_pixels": int(free.sum()),
               "decomposition_ms": t_dec, "fmm_ms_median": float(np.median(t_fmm) * 1e3) if t_fmm else None,
               "grid_dijkstra_ms_median": float(np.median(t_astar) * 1e3),
               "astar8_over_fmm_median": float(np.median(ref_astar / ref_fmm)), "methods": {}}
        for method in ("greedy", "funnel"):
            P = replace(params, via_points=method)
            tq, L, Lp, coll, nst, status = [], [], [], 0, 0, []
            for (si, sj), (gi, gj), yaw in qs:
                s = ((sj + 0.5) * res, (si + 0.5) * res, yaw)
                g = ((gj + 0.5) * res, (gi + 0.5) * res)
                t0 = time.perf_counter()
                p = plan_path(O, dec, s, g, P)
                tq.append(time.perf_counter() - t0)
                status.append(p.status)
                if p.status == "no_path":
                    L.append(np.nan); Lp.append(np.nan)
                    continue
                coll += int(path_collides(p.path, occ, geo))
                L.append(p.length_m)
                Lp.append(float(np.hypot(*np.diff(p.polyline, axis=0).T).sum()))
                nst += p.reason.count("kept straight")
            L, Lp, tq = np.asarray(L), np.asarray(Lp), np.asarray(tq) * 1e3
            rat = L / ref_fmm
            prat = Lp / ref_fmm
            m = {"query_ms_median": float(np.median(tq)), "query_ms_p90": float(np.percentile(tq, 90)),
                 "query_ms_max": float(tq.max()),
                 "decomp_plus_query_ms_median": t_dec + float(np.median(tq)),
                 "decomp_plus_query_ms_p90": t_dec + float(np.percentile(tq, 90)),
                 "length_over_fmm_median": float(np.nanmedian(rat)), "length_over_fmm_mean": float(np.nanmean(rat)),
                 "length_over_fmm_p90": float(np.nanpercentile(rat, 90)), "length_over_fmm_max": float(np.nanmax(rat)),
                 "polyline_over_fmm_mean": float(np.nanmean(prat)),
                 "length_over_astar8_mean": float(np.nanmean(L / ref_astar)),
                 "collisions": coll, "no_path": status.count("no_path"), "queries": len(qs),
                 "queries_with_straight_legs": nst}
            row["methods"][method] = m
            print(f"{dens:>7.0%} {dec.n_cells:>5d} {dec.n_cells / free.sum():>10.2%} {t_dec:>6.1f}ms | "
                  f"{method:>6} {m['query_ms_median']:>7.1f}ms {m['query_ms_p90']:>5.1f}ms "
                  f"{m['decomp_plus_query_ms_median']:>7.1f}ms | {m['length_over_fmm_median']:>9.3f} "
                  f"{m['length_over_fmm_mean']:>6.3f} {m['length_over_fmm_p90']:>6.3f} "
                  f"{m['length_over_fmm_max']:>6.3f} | {m['polyline_over_fmm_mean']:>8.3f} "
                  f"{m['length_over_astar8_mean']:>6.3f} {row['astar8_over_fmm_median']:>7.3f} "
                  f"{nst:>13d} {coll:>4d}")
        results[f"{int(dens * 100)}%"] = row
    print(f"(peers per query: FMM {np.median([r['fmm_ms_median'] or np.nan for r in results.values()]):.1f} ms, "
          f"grid Dijkstra {np.median([r['grid_dijkstra_ms_median'] for r in results.values()]):.1f} ms; "
          f"lengths relative to scikit-fmm order-2 geodesic distance)")
    rows = [r["methods"]["funnel"] for r in results.values()]      # the default via-points
    worst_ms = max(m["decomp_plus_query_ms_median"] for m in rows)
    lens = [m["length_over_fmm_mean"] for m in rows]
    worst_len = None if any(not np.isfinite(v) for v in lens) else max(lens)    # None: no FMM reference
    coll = sum(m["collisions"] for m in rows)
    fails = sum(m["no_path"] for m in rows)        # (queries are drawn in one free component: all reachable)
    met = {"ms": worst_ms < 20, "length": None if worst_len is None else bool(worst_len <= 1.05),
           "collisions": coll == 0, "no_path": fails == 0}
    verdict = {True: "met", False: "NOT met", None: "not measured (no scikit-fmm)"}
    print(f"targets (funnel, every density): decomposition + one query < 20 ms: {worst_ms:.1f} ms "
          f"{verdict[met['ms']]}; mean length / geodesic <= 1.05: "
          f"{'-' if worst_len is None else f'{worst_len:.3f}'} {verdict[met['length']]}; collisions 0: {coll} "
          f"{verdict[met['collisions']]}; queries without a path 0: {fails} {verdict[met['no_path']]}")
    target = {"what": "funnel at every density: decomposition + query median < 20 ms, mean length / "
                      "geodesic <= 1.05, no collision, every query planned",
              "met": all(v is not False for v in met.values()) and met["length"] is not None,
              "parts": met}
    return {"densities": results, "target": target}    # (the densities apart, so a reader can iterate them)


if __name__ == "__main__":  # pragma: no cover
    run(quick=False)
