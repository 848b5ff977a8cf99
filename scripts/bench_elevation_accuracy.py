"""Elevation-map accuracy and coverage on the simulated demo recordings, against their ground truth.

For each demo recording (``pipeline.sim.recordings.DEMOS``, generated on first use by
``ensure_demo``) the script runs the real perception chain frame by frame --
``pipeline.stereo.compute_disparity`` -> ``disparity_to_points`` ->
``pipeline.elevation.ElevationMapper.integrate`` -- and compares the final map with the
recording's ``ground_truth.npz``:

* **RMSE** (metres) of ``height`` over the *known* map cells whose centre lies within
  ``--radius`` (5 m) of some camera position of the recording (horizontal distance).
  Ground truth (0.02 m) is resampled to each map cell by bilinear samples on a 5 x 5
  sub-grid of the cell reduced with the *same rule* as the map's per-frame reduction
  (:func:`pipeline.elevation.reduce_cells`: mean, or the upper cluster's mean where the
  cell holds two surfaces), so a rock edge is compared like for like.
* **coverage**: the fraction of the map cells *visible within 5 m* that are known.  A cell
  is visible when the true ray of at least one pixel of the left (reference) camera, in
  one frame, hits the true surface in it within ``--radius`` (horizontal) of that camera:
  every pixel's ray of every frame of the recording is cast into
  ``make_world(scenario, seed)`` (the world ``ground_truth.npz`` was written from) with the
  renderer's exact height-field intersection :func:`pipeline.sim.render.cast_rays`
  (obstacles occlude what is behind them).  See :func:`visible_surface`.

Also reported, to show where the error comes from (none of them replaces the figures above):

* **RMSE vis**: the same cells against the surface the cameras could see (the per-cell
  reduction of the true ray hits; it differs from the height field where the top of an
  object is never seen, e.g. a wall taller than the camera);
* **RMSE 1c**: the error measured to the range of the truth over the cell and its 8
  neighbours (a surface placed one cell off counts as right) -- the depth error of
  stereo moves points along the rays, by more than a cell beyond about 2.5 m;
* **RMSE ver**: only the cells whose veridicity reaches ``terrain.min_veridicity``;
* **seen**: only the known cells that a true ray hit (the others are known only through
  points displaced by depth error, e.g. into the hidden floor of a ditch);
* the RMSE on object cells, within 0.3 m of objects and on open ground, the 95th
  percentile error, and the known cells that no true ray hit (``unseen``);
* where the squared error is (:func:`error_shares`): the share of the total held by those
  parts, seen or unseen, split by the sign of the error (map above or below the truth).

Done-when targets: RMSE <= 0.03 m and coverage >= 80 % on every recording.

Run: ``/work/venv/bin/python scripts/bench_elevation_accuracy.py [--demos NAME ...]
[--frames N] [--set section.key=value ...] [--json OUT] [--save DIR] [--seed N]
[--disparity truth [--truth-noise-px S]]`` (all four demos: a few minutes).

``--disparity truth`` separates the stereo's share of the error from the map's: the pixels our
stereo keeps get the renderer's exact disparity (plus ``S`` px of Gaussian noise), the rest of
the chain is unchanged.
"""

from __future__ import annotations

import json
import sys
import time

import numpy as np
from scipy import ndimage

from pipeline.elevation import ElevationMap, ElevationMapper, reduce_cells
from pipeline.params import Params

RMSE_TARGET_M = 0.03
COVERAGE_TARGET = 0.80
#: distance to the nearest placed object (metres) up to which a cell counts as on it, and as near it
ON_OBJECT_M = 1e-9
NEAR_M = 0.3


# ----------------------------------------------------------- ground truth
def gt_per_cell(gt: dict, emap: ElevationMap, mask: np.ndarray, mixed_spread_m: float) -> np.ndarray:
    """Ground-truth height of the map cells in ``mask`` (float64 (M,), NaN outside the truth).

    Bilinear samples of the fine truth on a 5 x 5 sub-grid of each cell, reduced like the
    map's per-frame reduction (noise-free: tiny equal variances).
    """
    H = np.asarray(gt["height"], dtype=np.float64)
    ox, oy = (float(v) for v in gt["origin_xy"])
    r = float(gt["resolution_m"])
    X, Y = emap.geometry.cell_centers()
    cx, cy = X[mask], Y[mask]
    res = emap.geometry.resolution_m
    off = ((np.arange(5) + 0.5) / 5 - 0.5) * res
    sx, sy = np.meshgrid(off, off)
    px = (cx[:, None] + sx.ravel()[None]).ravel()
    py = (cy[:, None] + sy.ravel()[None]).ravel()
    # fractional indices of the fine grid (cell centres at origin + (k + 0.5) r)
    fj = (px - ox) / r - 0.5
    fi = (py - oy) / r - 0.5
    inside = (fi >= 0) & (fi <= H.shape[0] - 1) & (fj >= 0) & (fj <= H.shape[1] - 1)
    z = ndimage.map_coordinates(H, [np.clip(fi, 0, H.shape[0] - 1), np.clip(fj, 0, H.shape[1] - 1)],
                                order=1, mode="nearest")
    n = cx.shape[0]
    key = np.repeat(np.arange(n), 25)
    _, zc, _, _ = reduce_cells(key, z.astype(np.float32), np.full(z.shape, 1e-8, np.float32), n,
                               independent_points=1, mixed_spread_m=mixed_spread_m, min_var=0.0)
    ok = np.bincount(key, inside.astype(np.float64), minlength=n) == 25
    return np.where(ok, zc, np.nan)


def visible_surface(world, camera, T_world_cameras, emap_res: float, radius_m: float, mixed_spread_m: float,
                    stride: int = 1):
    """The ground truth as the cameras could see it: cells hit by true rays, and their visible height.

    Every ``stride``-th pixel ray of the left (reference) camera of every frame is cast into
    the true world (:func:`pipeline.sim.render.cast_rays`: exact intersection with the
    bilinear ground-truth height field, obstacles included).  Hits within ``radius_m``
    (horizontal) of that frame's camera are kept; a map cell is *visible* when at least one
    hit falls in it.  Its *visible height* is the same per-cell reduction the map uses
    (:func:`pipeline.elevation.reduce_cells`, noise-free) over all hits of all frames in the
    cell: where the top of an object is never seen (a wall taller than the camera), it is the
    highest point of the face that was seen, not the unseen top.

    Returns
    -------
    ij : int64 (K, 2)
        Unique global cell indices ``(floor(y / res), floor(x / res))`` (the map's
        world-anchored indexing).
    z : float64 (K,)
        Visible height of each cell, metres.
    """
    from pipeline.sim.render import cast_rays

    u = (np.arange(0, camera.width, stride) - camera.cx) / camera.fx
    v = (np.arange(0, camera.height, stride) - camera.cy) / camera.fy
    U, V = np.meshgrid(u, v)
    rays = np.column_stack([U.ravel(), V.ravel(), np.ones(U.size)])
    keys, zs = [], []
    for T in T_world_cameras:  # loop over frames
        T = np.asarray(T, dtype=np.float64)
        dirs = rays @ T[:3, :3].T
        depth = np.asarray(cast_rays(world, T[:3, 3], dirs), dtype=np.float64)
        ok = np.isfinite(depth)
        p = T[:3, 3] + depth[ok, None] * dirs[ok]
        p = p[np.hypot(p[:, 0] - T[0, 3], p[:, 1] - T[1, 3]) <= radius_m]
        keys.append(np.column_stack([np.floor(p[:, 1] / emap_res), np.floor(p[:, 0] / emap_res)]).astype(np.int64))
        zs.append(p[:, 2])
    if not keys:
        return np.zeros((0, 2), np.int64), np.zeros(0)
    ij, inv = np.unique(np.concatenate(keys), axis=0, return_inverse=True)
    z = np.concatenate(zs).astype(np.float32)
    _, zc, _, _ = reduce_cells(inv.ravel(), z, np.full(z.shape, 1e-8, np.float32), ij.shape[0],
                               independent_points=1, mixed_spread_m=mixed_spread_m, min_var=0.0)
    return ij, zc


# ------------------------------------------------------------- evaluation
def _rmse(e: np.ndarray) -> float:
    return float(np.sqrt(np.mean(e ** 2))) if e.size else float("nan")


def evaluate(emap: ElevationMap, gt: dict, cam_xy: np.ndarray, visible_ij: np.ndarray, visible_z: np.ndarray,
             params: Params, radius_m: float = 5.0, obstacle_dist=None) -> dict:
    """Figures of one final map (see the module docstring).

    ``visible_ij`` / ``visible_z`` come from :func:`visible_surface`.
    """
    g = emap.geometry
    X, Y = g.cell_centers()
    near = np.zeros(g.shape, dtype=bool)
    for x, y in cam_xy:  # loop over frames
        near |= (X - x) ** 2 + (Y - y) ** 2 <= radius_m ** 2
    mask = near & emap.known
    # truth of the evaluated cells and of their 8 neighbours (for the one-cell tolerance)
    ring = ndimage.binary_dilation(mask, np.ones((3, 3), bool))
    zfull = np.full(g.shape, np.nan)
    zfull[ring] = gt_per_cell(gt, emap, ring, params.elevation.mixed_spread_m)
    zgt = zfull[mask]
    h = emap.height[mask].astype(np.float64)
    err = h - zgt
    ok = np.isfinite(err)
    # one-cell tolerance: the error is the distance from the map height to the range of the truth over the
    # cell and its 8 neighbours (a surface placed one cell off counts as right)
    lo = ndimage.minimum_filter(np.where(np.isfinite(zfull), zfull, np.inf), size=3, mode="constant", cval=np.inf)
    hi = ndimage.maximum_filter(np.where(np.isfinite(zfull), zfull, -np.inf), size=3, mode="constant", cval=-np.inf)
    err_tol = (h - np.clip(h, lo[mask], hi[mask]))[ok]
    # the visible surface of each map cell (NaN: no true ray hit it)
    i0 = int(round(g.origin_xy[1] / g.resolution_m))
    j0 = int(round(g.origin_xy[0] / g.resolution_m))
    vi, vj = visible_ij[:, 0] - i0, visible_ij[:, 1] - j0
    inmap = g.contains(vi, vj)
    zvis = np.full(g.shape, np.nan)
    zvis[vi[inmap], vj[inmap]] = visible_z[inmap]
    zv = zvis[mask]
    # reference "as seen": the visible surface where a true ray hit the cell, else the height field
    zref = np.where(np.isfinite(zv), zv, zgt)
    err_v = (h - zref)[ok]
    err = err[ok]
    out = {"known_cells_within_radius": int(ok.sum()),
           "rmse_m": _rmse(err),
           "p95_abs_err_m": float(np.percentile(np.abs(err), 95)) if err.size else float("nan"),
           "bias_m": float(np.mean(err)) if err.size else float("nan"),
           "rmse_visible_m": _rmse(err_v),
           "rmse_one_cell_tolerance_m": _rmse(err_tol),
           "rmse_good_veridicity_m": _rmse(err[emap.veridicity[mask][ok] >= params.terrain.min_veridicity]),
           "good_veridicity_share": float(np.mean(emap.veridicity[mask][ok] >= params.terrain.min_veridicity))
           if err.size else float("nan"),
           "rmse_seen_cells_m": _rmse(err[np.isfinite(zv[ok])]),
           "known_cells_not_visible": int((~np.isfinite(zv[ok])).sum()),
           "rmse_not_visible_cells_m": _rmse(err[~np.isfinite(zv[ok])])}
    # coverage of the truly visible cells
    known_vis = np.zeros(visible_ij.shape[0], dtype=bool)
    known_vis[inmap] = emap.known[vi[inmap], vj[inmap]]
    out["visible_cells"] = int(visible_ij.shape[0])
    out["coverage"] = float(known_vis.mean()) if visible_ij.shape[0] else float("nan")
    if obstacle_dist is not None:
        d = obstacle_dist(np.column_stack([X[mask], Y[mask]]))[ok]
        for name, lo, hi in (("on_obstacles", -1, ON_OBJECT_M), ("within_0.3m_of_obstacles", ON_OBJECT_M, NEAR_M),
                             ("open_ground", NEAR_M, np.inf)):
            s_ = (d > lo) & (d <= hi) if np.isfinite(hi) else d > lo
            out[f"rmse_{name}_m"] = _rmse(err[s_])
            out[f"cells_{name}"] = int(s_.sum())
        out["error_shares"] = error_shares(err, d, np.isfinite(zv[ok]))
    return out


#: the parts of the squared error reported by :func:`error_shares`: (name, place, seen by a true ray)
SHARE_PARTS = (("object, seen", "object", True), ("object, unseen", "object", False),
               ("near, seen", "near", True), ("near, unseen", "near", False), ("open", "open", None))


def error_shares(err: np.ndarray, obstacle_dist_m: np.ndarray, seen: np.ndarray) -> dict:
    """Where the squared error of the evaluated cells lies, and its sign.

    For each part of :data:`SHARE_PARTS` -- cells on objects, within 0.3 m of them, the rest
    ("open"); seen by a true ray or not -- the share of the total squared error held by its
    cells whose map height is above the truth (``above``) and below it (``below``), and its
    number of cells.  The shares of all parts add up to 1.
    """
    tot = float(np.sum(err ** 2))
    place = np.where(obstacle_dist_m <= ON_OBJECT_M, "object",
                     np.where(obstacle_dist_m <= NEAR_M, "near", "open"))
    out = {}
    for name, where, vis in SHARE_PARTS:
        m = place == where
        if vis is not None:
            m &= seen if vis else ~seen
        e = err[m]
        out[name] = {"cells": int(m.sum()),
                     "above": float(np.sum(e[e > 0] ** 2) / tot) if tot > 0 else 0.0,
                     "below": float(np.sum(e[e < 0] ** 2) / tot) if tot > 0 else 0.0}
    return out


def _obstacle_distance(world):
    """f(xy (N,2)) -> metres to the nearest placed-object cell of the world (0 on it)."""
    obs = np.asarray(world.obstacle, dtype=bool)
    if not obs.any():
        return lambda xy: np.full(len(xy), np.inf)
    dist = ndimage.distance_transform_edt(~obs) * world.geometry.resolution_m

    def f(xy):
        i, j = world.geometry.world_to_index(xy)
        inside = world.geometry.contains(i, j)
        out = np.full(len(xy), np.inf)
        out[inside] = dist[i[inside], j[inside]]
        return out
    return f


def _recording_path(name: str, seed: int | None, progress: bool):
    """(path, scenario, seed) of a demo, or of its scenario rendered with another seed (made once)."""
    from pipeline.sim.recordings import DEMOS, ensure_demo, make_recording, recordings_dir
    scenario, demo_seed, n = DEMOS[name]
    if seed is None or seed == demo_seed:
        return ensure_demo(name, progress=progress), scenario, demo_seed
    path = recordings_dir() / "seeds" / f"{scenario}_seed{seed}"
    if not (path / "recording.json").is_file():
        path.parent.mkdir(parents=True, exist_ok=True)
        make_recording(scenario, path, seed=seed, n_frames=n, progress=progress)
    return path, scenario, seed


def true_disparity(world, rec, k: int, seed: int, left: np.ndarray) -> np.ndarray:
    """The renderer's true disparity of frame ``k`` of a simulated recording (float32, NaN for sky).

    The frame is rendered again from the world it was made from, with the recording's own
    noise seed; a recording whose left image differs (another world or renderer) is refused.
    """
    from pipeline.sim.render import render_stereo
    fr = rec.frames[k]
    r = render_stereo(world, rec.camera, fr.T_world_body @ rec.T_body_camera,
                      rng=np.random.default_rng([int(seed), k, 99]))
    if not np.array_equal(r.left, left):
        raise RuntimeError(f"frame {k} of {rec.root}: the renderer no longer gives its left image "
                           f"(regenerate the demo)")
    return r.disparity


def run_recording(name: str, params: Params, *, radius_m: float = 5.0, n_frames: int | None = None,
                  progress: bool = True, save_dir=None, seed: int | None = None, disparity: str = "stereo",
                  truth_noise_px: float = 0.0) -> dict:
    from pipeline.recording import open_recording
    from pipeline.sim.world import make_world
    from pipeline.stereo import DisparityResult, compute_disparity, disparity_to_points

    path, scenario, seed = _recording_path(name, seed, progress)
    truth_rng = np.random.default_rng(12345)
    rec = open_recording(path)
    world = make_world(scenario, seed)
    gt = rec.load_ground_truth()
    if gt is None:
        gt = world.ground_truth()
    frames = rec.frames[:n_frames] if n_frames else rec.frames
    mapper = ElevationMapper(params.elevation)
    Ts, t_stereo, t_fuse = [], [], []
    for k, fr in enumerate(frames):
        T = fr.T_world_body @ rec.T_body_camera
        left, right = fr.load_pair(grey=True)
        t0 = time.perf_counter()
        disp = compute_disparity(left, right, params.stereo)
        if disparity == "truth":   # what the map would be with exact stereo on the pixels ours keeps
            d = disp.disparity
            tr = time.perf_counter()
            t = true_disparity(world, rec, k, seed, left)
            t0 += time.perf_counter() - tr            # (the render is not the stereo's time)
            ok = np.isfinite(d) & np.isfinite(t)
            d = np.where(ok, t + truth_rng.normal(0.0, truth_noise_px, t.shape), np.nan).astype(np.float32)
            disp = DisparityResult(disparity=d, confidence=np.where(ok, disp.confidence, 0).astype(np.float32))
        pts = disparity_to_points(disp, rec.camera, params.stereo)
        t1 = time.perf_counter()
        mapper.integrate(pts, T, frame_index=k)
        t2 = time.perf_counter()
        t_stereo.append(t1 - t0)
        t_fuse.append(t2 - t1)
        Ts.append(T)
        if progress:
            print(f"\r  {name}: frame {k + 1}/{len(frames)}", end="", file=sys.stderr, flush=True)
    if progress:
        print(file=sys.stderr)
    emap = mapper.snapshot()
    vis_ij, vis_z = visible_surface(world, rec.camera, Ts, emap.geometry.resolution_m, radius_m,
                                    params.elevation.mixed_spread_m)
    cam_xy = np.array([T[:2, 3] for T in Ts])
    out = evaluate(emap, gt, cam_xy, vis_ij, vis_z, params, radius_m, obstacle_dist=_obstacle_distance(world))
    if save_dir is not None:
        from pathlib import Path
        Path(save_dir).mkdir(parents=True, exist_ok=True)
        emap.save_npz(Path(save_dir) / f"{name}_elevation.npz")
    out.update({"recording": name, "scenario": scenario, "seed": int(seed), "frames": len(frames),
                "disparity": disparity, "truth_noise_px": float(truth_noise_px),
                "stereo_ms_median": 1e3 * float(np.median(t_stereo)),
                "fusion_ms_median": 1e3 * float(np.median(t_fuse)),
                "map_shape": list(emap.geometry.shape)})
    return out


def main(argv=None) -> int:
    from pipeline.errors import ArgumentParser, whole_number
    ap = ArgumentParser(description=__doc__.split("\n\n")[0])
    from pipeline.sim.recordings import DEMOS
    ap.add_argument("--demos", nargs="*", choices=list(DEMOS), metavar="DEMO",
                    help=f"demo names (default: all of {', '.join(DEMOS)})")
    ap.add_argument("--frames", type=whole_number(1), default=None, help="use only the first N frames of each")
    ap.add_argument("--radius", type=float, default=5.0, help="evaluation radius around the cameras, metres")
    ap.add_argument("--config", default=None, help="parameters TOML")
    ap.add_argument("--set", action="append", default=[], help="section.key=value override")
    ap.add_argument("--json", default=None, help="write the figures to this file")
    ap.add_argument("--quiet", action="store_true")
    ap.add_argument("--save", default=None, help="write each final map to DIR/<recording>_elevation.npz")
    ap.add_argument("--seed", type=int, default=None,
                    help="render each demo's scenario with this world seed instead (made once under "
                         "recordings/seeds/; worlds the method was not developed on)")
    ap.add_argument("--disparity", choices=("stereo", "truth"), default="stereo",
                    help="'truth': the pixels our stereo keeps get the renderer's true disparity (plus "
                         "--truth-noise-px of Gaussian noise) -- what the map would be with exact stereo")
    ap.add_argument("--truth-noise-px", type=float, default=0.0, help="noise added in --disparity truth, px")
    a = ap.parse_args(argv)
    if a.truth_noise_px < 0:
        ap.error(f"--truth-noise-px must be >= 0, got {a.truth_noise_px}")
    params = Params.load(a.config, a.set)
    names = a.demos or list(DEMOS)
    rows = []
    for n in names:
        rows.append(run_recording(n, params, radius_m=a.radius, n_frames=a.frames, progress=not a.quiet,
                                  save_dir=a.save, seed=a.seed, disparity=a.disparity,
                                  truth_noise_px=a.truth_noise_px))
    print(f"{'recording':<12} {'frames':>6} {'RMSE m':>7} {'RMSE vis':>8} {'RMSE 1c':>7} {'RMSE ver':>8} {'seen':>6} {'p95 m':>6} {'coverage':>8} "
          f"{'obst.':>6} {'near':>6} {'open':>6} {'cells':>6} {'unseen':>6}  verdict")
    for r in rows:
        verdict = ", ".join([
            f"RMSE {'ok' if r['rmse_m'] <= RMSE_TARGET_M else 'MISSED'}",
            f"RMSE vis {'ok' if r['rmse_visible_m'] <= RMSE_TARGET_M else 'MISSED'}",
            f"coverage {'ok' if r['coverage'] >= COVERAGE_TARGET else 'MISSED'}"])
        print(f"{r['recording']:<12} {r['frames']:>6} {r['rmse_m']:>7.4f} {r['rmse_visible_m']:>8.4f} "
              f"{r['rmse_one_cell_tolerance_m']:>7.4f} {r['rmse_good_veridicity_m']:>8.4f} "
              f"{r['rmse_seen_cells_m']:>6.4f} "
              f"{r['p95_abs_err_m']:>6.3f} {100 * r['coverage']:>7.1f}% {r.get('rmse_on_obstacles_m', np.nan):>6.3f} "
              f"{r.get('rmse_within_0.3m_of_obstacles_m', np.nan):>6.3f} {r.get('rmse_open_ground_m', np.nan):>6.4f} "
              f"{r['known_cells_within_radius']:>6} {r['known_cells_not_visible']:>6}  {verdict}")
    print(f"RMSE: heights of the known cells within {a.radius} m (horizontal) of a camera position against "
          f"ground_truth.npz resampled per cell;\nRMSE vis: the same cells against the surface the cameras could see "
          f"(ray-cast truth; differs where an object's top is never visible);\nRMSE 1c: error measured to the range of the truth over the cell and its 8 neighbours (a surface one cell off counts as right);\nRMSE ver: the cells with veridicity >= terrain.min_veridicity only; seen: the known cells a true ray hit only;\nobst./near/open: RMSE on object cells, "
          f"within 0.3 m of objects, elsewhere; unseen: known cells no true ray hit;\ncoverage: known share of the "
          f"cells a true ray hits within {a.radius} m of its camera.  Targets: RMSE <= {RMSE_TARGET_M} m, "
          f"coverage >= {100 * COVERAGE_TARGET:.0f}%.")
    if any("error_shares" in r for r in rows):
        print("\nwhere the squared error is: share of each recording's total held by cells whose map height is "
              "above / below the truth\n(object: cells on placed objects; near: within 0.3 m of one; "
              "seen / unseen: a true ray hit the cell or none did)")
        print(f"{'recording':<12} " + " ".join(f"{name:>15}" for name, _, _ in SHARE_PARTS))
        for r in rows:
            sh = r.get("error_shares", {})
            print(f"{r['recording']:<12} " + " ".join(
                f"{100 * sh[n]['above']:>6.1f}/{100 * sh[n]['below']:>5.1f} %" if n in sh else f"{'-':>15}"
                for n, _, _ in SHARE_PARTS))
    if a.json:
        with open(a.json, "w") as f:
            json.dump(rows, f, indent=1)
    return 0


if __name__ == "__main__":
    from pipeline.errors import run_main
    run_main(main, "bench_elevation_accuracy")
