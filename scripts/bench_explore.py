"""Closed-loop exploration benchmark over seeded simulated worlds.

For every (scenario, seed) the rover starts cold at the world's start pose and
explores toward the world's default goal (pipeline.explore.Explorer).  The
table reports per run: status, ground-truth collisions, distance driven, the
ground-truth shortest path (16-connected Dijkstra on the robot-centre free
space, <= 2.7 % above Euclidean), their ratio, replans, auxiliary points,
cycles and the median wall time of one cycle (render + stereo + fusion +
terrain + occupancy + decomposition + planning + frontier choice); the totals
also give per-stage medians, since the simulator's ray-marched render is most
of a cycle and is not part of the method.  Totals: success rate
(arrived with zero ground-truth collisions), collisions, mean distance ratio
over successful runs, median cycle time.

Targets (issue "Closed-loop exploration"): >= 90 % success, zero collisions,
distance <= 1.3 x shortest on average.

Usage::

    python scripts/bench_explore.py                       # 4 kinds x 5 seeds, stereo perception, 640x480
    python scripts/bench_explore.py --first-seed 5        # unseen seeds 5..9
    python scripts/bench_explore.py --camera-scale 0.5    # 320x240 renders (4x faster), same field of view
    python scripts/bench_explore.py --seeds 2 --scenarios hidden_goal kerb
    python scripts/bench_explore.py --perception truth    # renderer's true disparity
    python scripts/bench_explore.py --start-yaw 180 90 -90   # each world with the start turned away from its goal
    python scripts/bench_explore.py --out bench.json --write runs/   # figures + each run's files
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path

import numpy as np


from pipeline.explore import Explorer, scaled_camera
from pipeline.sim.recordings import DEFAULT_CAMERA
from pipeline.params import Params
from pipeline.sim.world import SCENARIOS, make_world


def run_one(scenario: str, seed: int, params: Params, perception: str, write: Path | None,
            camera_scale: float = 1.0, start_yaw_deg: float = 0.0) -> dict:
    world = make_world(scenario, seed)
    if start_yaw_deg:
        x, y, yaw = world.start_pose
        world = dataclasses.replace(world, start_pose=(x, y, yaw + math.radians(start_yaw_deg)))
    t0 = time.perf_counter()
    ex = Explorer(world, None, params, seed=seed, perception=perception,
                  camera=scaled_camera(DEFAULT_CAMERA, camera_scale))  # same as explore.camera_scale
    s = ex.run()
    s["wall_s"] = round(time.perf_counter() - t0, 2)
    if write is not None:
        ex.write(write / (f"{scenario}_{seed}" + (f"_yaw{start_yaw_deg:g}" if start_yaw_deg else "")))
    s["scenario"], s["seed"], s["start_yaw_deg"] = scenario, seed, start_yaw_deg
    return s


def _compare_shortest(args, params: Params) -> int:
    """``--shortest-only``: the taut and the grid shortest path of every world, and their ratio."""
    from pipeline.explore import shortest_path_length
    print(f"{'scenario':<12}{'seed':>5}{'yaw':>5}{'taut_m':>9}{'grid_m':>9}{'grid/taut':>11}")
    ratios = []
    for sc in args.scenarios:
        for seed in range(args.first_seed, args.first_seed + args.seeds):
            for yaw in args.start_yaw:
                world = make_world(sc, seed)
                if yaw:
                    x, y, h = world.start_pose
                    world = dataclasses.replace(world, start_pose=(x, y, h + math.radians(yaw)))
                ex = Explorer(world, None, params, seed=seed)
                free, geo = ex.safety.free_for_centre(), ex.safety.geometry
                taut = ex.shortest_m()
                grid = shortest_path_length(free, geo, world.start_pose[:2], ex.goal, taut=False)
                if math.isfinite(taut) and taut > 0:
                    ratios.append(grid / taut)
                print(f"{sc:<12}{seed:>5}{yaw:>5g}{taut:>9.3f}{grid:>9.3f}{grid / taut if taut else math.nan:>11.4f}",
                      flush=True)
    if ratios:
        print(f"grid / taut: mean {np.mean(ratios):.4f}, min {np.min(ratios):.4f}, max {np.max(ratios):.4f} "
              f"({len(ratios)} worlds)")
    return 0


def main(argv=None) -> int:
    from pipeline.errors import ArgumentParser, number_in, whole_number
    ap = ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", nargs="*", default=list(SCENARIOS), choices=list(SCENARIOS), metavar="SCENARIO",
                    help=f"scenarios to run (default: all of {', '.join(SCENARIOS)})")
    ap.add_argument("--seeds", type=whole_number(1), default=5, help="seeds per scenario (0..N-1)")
    ap.add_argument("--first-seed", type=whole_number(0), default=0)
    ap.add_argument("--perception", choices=("stereo", "truth"), default="stereo")
    ap.add_argument("--camera-scale", type=number_in(0.1, 2.0), default=1.0,
                    help="render the explorer's camera at this fraction of 640x480 (focal lengths scaled too)")
    ap.add_argument("--start-yaw", type=float, nargs="+", default=[0.0], metavar="DEG",
                    help="turn each world's start heading by these angles, degrees (one run per angle; the "
                         "worlds' goals lie ahead of their start: 180 puts the goal behind the rover)")
    ap.add_argument("--set", action="append", default=[], metavar="section.key=value")
    ap.add_argument("--out", metavar="FILE.json")
    ap.add_argument("--write", metavar="DIR", help="write each run's explore outputs under DIR")
    ap.add_argument("--shortest-only", action="store_true",
                    help="no runs: print each world's shortest_m beside the 16-connected grid path's length it "
                         "was before 2026-12-24 (the ratios above 1 are how much the grid length overestimated)")
    args = ap.parse_args(argv)
    params = Params.load(None, args.set)
    if args.shortest_only:
        return _compare_shortest(args, params)
    write = Path(args.write) if args.write else None

    hdr = (f"{'scenario':<12}{'seed':>5}{'yaw':>5} {'status':<8}{'coll':>5}{'dist_m':>8}{'short_m':>8}{'ratio':>7}"
           f"{'replan':>7}{'aux':>4}{'cyc':>5}{'ms/cyc':>8}{'wall_s':>8}  reason")
    print(hdr)
    print("-" * len(hdr))
    rows = []
    runs = [(sc, seed, yaw) for sc in args.scenarios for seed in range(args.first_seed, args.first_seed + args.seeds)
            for yaw in args.start_yaw]
    for sc, seed, yaw in runs:
        try:
            s = run_one(sc, seed, params, args.perception, write, args.camera_scale, yaw)
        except Exception as e:  # a crash is a failed run, reported, never hidden
            s = {"status": "error", "reason": f"{type(e).__name__}: {e}", "collisions": 0, "distance_m": 0.0,
                 "shortest_m": None, "distance_ratio": None, "replans": 0, "auxiliary_points": 0, "cycles": 0,
                 "cycle_ms_median": 0.0, "wall_s": 0.0, "scenario": sc, "seed": seed, "start_yaw_deg": yaw}
        rows.append(s)
        ratio = s.get("distance_ratio")
        print(f"{sc:<12}{seed:>5}{yaw:>5g} {s['status']:<8}{s['collisions']:>5}{s['distance_m']:>8.2f}"
              f"{(s['shortest_m'] or float('nan')):>8.2f}{(ratio or float('nan')):>7.2f}{s['replans']:>7}"
              f"{s['auxiliary_points']:>4}{s['cycles']:>5}{s['cycle_ms_median']:>8.0f}{s['wall_s']:>8.1f}  "
              f"{s['reason'][:70]}", flush=True)
    n = len(rows)
    # success: arrived with no ground-truth collision (a collision is a failure, never ignored)
    ok = [r for r in rows if r["status"] == "reached" and r["collisions"] == 0]
    ratios = [r["distance_ratio"] for r in ok if r.get("distance_ratio")]
    totals = {
        "runs": n,
        "kinds": sorted({r["scenario"] for r in rows}),
        "perception": args.perception,
        "camera": f"{scaled_camera(DEFAULT_CAMERA, args.camera_scale).width}x"
                  f"{scaled_camera(DEFAULT_CAMERA, args.camera_scale).height}",
        "success_rate": len(ok) / n if n else 0.0,
        "collisions": int(sum(r["collisions"] for r in rows)),
        "runs_with_collisions": int(sum(r["collisions"] > 0 for r in rows)),
        "distance_ratio_mean": float(np.mean(ratios)) if ratios else math.nan,
        "distance_ratio_max": float(np.max(ratios)) if ratios else math.nan,
        "replans_mean": float(np.mean([r["replans"] for r in rows])) if rows else 0.0,
        "auxiliary_points_mean": float(np.mean([r["auxiliary_points"] for r in rows])) if rows else 0.0,
        "cycle_ms_median": float(np.median([r["cycle_ms_median"] for r in rows])) if rows else 0.0,
        "stage_ms_median": {k: float(np.median([r["stage_ms_median"][k] for r in rows
                                                if k in r.get("stage_ms_median", {})]))
                            for k in sorted({k for r in rows for k in r.get("stage_ms_median", {})})},
        "wall_s_total": float(sum(r["wall_s"] for r in rows)),
    }
    print("-" * len(hdr))
    print(f"success {len(ok)}/{n} = {100 * totals['success_rate']:.0f} % (target >= 90 %)   "
          f"collisions {totals['collisions']} in {totals['runs_with_collisions']} runs (target 0)   "
          f"distance/shortest mean {totals['distance_ratio_mean']:.3f} max {totals['distance_ratio_max']:.3f} "
          f"(target <= 1.3)")
    print(f"replans/run {totals['replans_mean']:.1f}   auxiliary points/run {totals['auxiliary_points_mean']:.1f}   "
          f"cycle median {totals['cycle_ms_median']:.0f} ms   wall {totals['wall_s_total']:.0f} s")
    print("stage medians (ms): " + "  ".join(f"{k} {v:.0f}" for k, v in totals["stage_ms_median"].items()))
    by = {}
    for r in rows:
        by.setdefault(r["scenario"], []).append(r)
    for sc, rs in by.items():
        okk = [r for r in rs if r["status"] == "reached" and r["collisions"] == 0]
        rr = [r["distance_ratio"] for r in okk if r.get("distance_ratio")]
        print(f"  {sc:<12} success {len(okk)}/{len(rs)}  collisions {sum(r['collisions'] for r in rs)}  "
              f"ratio {np.mean(rr) if rr else float('nan'):.3f}")
    if args.out:
        Path(args.out).write_text(json.dumps({"totals": totals, "runs": rows}, indent=1))
    return 0


if __name__ == "__main__":
    from pipeline.errors import run_main
    run_main(main, "bench_explore")
