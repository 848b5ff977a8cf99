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
    python scripts/bench_explore.py --goals random --legs 2   # goals a user might click, then a second one

``--goals random`` draws each leg's goal (seeded by the world's seed and the leg) anywhere in
x 1.5..8 m, |y| <= 3 m of the world, as a user clicking the terrain would: on free ground, on an
obstacle, in a ditch.  ``--legs N`` sends the rover on to N - 1 more goals from where each leg ended
(the app's click during or after a run).  Every leg is a row; a leg whose goal no collision-free path
reaches (``shortest_m`` null) counts as handled when it ends without a collision, a reachable one when
it arrives without one; collisions are counted over all legs.  The goals depend on the seed and the
leg, not the scenario.  A reachable goal with less ground-truth room within the arrival tolerance
(less the 0.05 m within which the tracker stops) than the loop's margin (``planning.robot_radius_m +
explore.safety_margin_m``; ``goal_room_m`` in each row) cannot be arrived at by a plan that keeps that
margin: the totals count such legs apart (still as misses).
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path

import numpy as np


from pipeline.explore import Explorer, arrival_reach_m, scaled_camera
from pipeline.sim.recordings import DEFAULT_CAMERA
from pipeline.params import Params
from pipeline.sim.world import SCENARIOS, make_world


#: where ``--goals random`` draws goals: x and y ranges of the world, metres
RANDOM_GOAL_X = (1.5, 8.0)
RANDOM_GOAL_Y = (-3.0, 3.0)


def random_goal(seed: int, leg: int) -> tuple[float, float]:
    """A goal a user might click: uniform over :data:`RANDOM_GOAL_X` x :data:`RANDOM_GOAL_Y`, seeded."""
    rng = np.random.default_rng([int(seed), int(leg), 7])
    return (float(rng.uniform(*RANDOM_GOAL_X)), float(rng.uniform(*RANDOM_GOAL_Y)))


def goal_room_m(ex: Explorer) -> float:
    """The most ground-truth clearance (m, centre to the nearest untraversable cell) any point within the
    arrival tolerance of the leg's goal has, less the 0.05 m within which the loop's tracker stops (the
    reach of ``Explorer._within_tolerance``): below the loop's margin (robot radius + safety margin) no
    plan of the loop can end there, though a collision-free pose may exist within the tolerance."""
    geo, dist = ex.safety.geometry, ex.safety.clearance.dist_m
    tol = arrival_reach_m(ex.params.explore)
    x, y = geo.cell_centers()
    near = np.hypot(x - ex.goal[0], y - ex.goal[1]) <= tol
    return float(dist[near].max()) if near.any() else 0.0


def error_row(e: Exception) -> dict:
    """A failed run's or leg's row."""
    return {"status": "error", "reason": f"{type(e).__name__}: {e}", "collisions": 0, "distance_m": 0.0,
            "shortest_m": None, "distance_ratio": None, "replans": 0, "auxiliary_points": 0, "cycles": 0,
            "cycle_ms_median": 0.0, "wall_s": 0.0, "error": True}


def run_one(scenario: str, seed: int, params: Params, perception: str, write: Path | None,
            camera_scale: float = 1.0, start_yaw_deg: float = 0.0, goals: str = "world",
            legs: int = 1) -> list[dict]:
    """The summaries of a run's legs (one per goal), each with ``wall_s``, ``scenario``, ``seed``,
    ``start_yaw_deg`` and ``leg`` added."""
    world = make_world(scenario, seed)
    if start_yaw_deg:
        x, y, yaw = world.start_pose
        world = dataclasses.replace(world, start_pose=(x, y, yaw + math.radians(start_yaw_deg)))
    first = random_goal(seed, 0) if goals == "random" else None
    ex = Explorer(world, first, params, seed=seed, perception=perception,
                  camera=scaled_camera(DEFAULT_CAMERA, camera_scale))  # same as explore.camera_scale
    out = []
    for leg in range(legs):
        t0 = time.perf_counter()
        try:
            if leg:
                ex.retarget(random_goal(seed, leg))
            s = ex.run()
            s.pop("legs", None)
            s["goal_room_m"] = round(goal_room_m(ex), 3)
        except Exception as e:  # a crash is a failed leg, reported, never hidden; the legs before it stay
            s = error_row(e)
        s["wall_s"] = round(time.perf_counter() - t0, 2)
        s["scenario"], s["seed"], s["start_yaw_deg"], s["leg"] = scenario, seed, start_yaw_deg, leg + 1
        out.append(s)
        if s.get("error"):
            break
    if write is not None:
        ex.write(write / (f"{scenario}_{seed}" + (f"_yaw{start_yaw_deg:g}" if start_yaw_deg else "")))
    return out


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
    ap.add_argument("--goals", choices=("world", "random"), default="world",
                    help="each world's own goal, or goals drawn as a user's clicks (see the module docstring)")
    ap.add_argument("--legs", type=whole_number(1), default=1,
                    help="goals per run: after each leg the rover is sent on to a new random goal")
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

    hdr = (f"{'scenario':<12}{'seed':>5}{'yaw':>5}{'leg':>4} {'status':<8}{'coll':>5}{'dist_m':>8}{'short_m':>8}"
           f"{'ratio':>7}{'replan':>7}{'aux':>4}{'cyc':>5}{'ms/cyc':>8}{'wall_s':>8}  reason")
    print(hdr)
    print("-" * len(hdr))
    rows = []
    runs = [(sc, seed, yaw) for sc in args.scenarios for seed in range(args.first_seed, args.first_seed + args.seeds)
            for yaw in args.start_yaw]
    for sc, seed, yaw in runs:
        try:
            legs = run_one(sc, seed, params, args.perception, write, args.camera_scale, yaw, args.goals,
                           args.legs)
        except Exception as e:  # a crash is a failed run, reported, never hidden
            legs = [{**error_row(e), "scenario": sc, "seed": seed, "start_yaw_deg": yaw, "leg": 1}]
        for s in legs:
            rows.append(s)
            ratio = s.get("distance_ratio")
            print(f"{sc:<12}{seed:>5}{yaw:>5g}{s['leg']:>4} {s['status']:<8}{s['collisions']:>5}"
                  f"{s['distance_m']:>8.2f}{(s['shortest_m'] or float('nan')):>8.2f}{(ratio or float('nan')):>7.2f}"
                  f"{s['replans']:>7}{s['auxiliary_points']:>4}{s['cycles']:>5}{s['cycle_ms_median']:>8.0f}"
                  f"{s['wall_s']:>8.1f}  {s['reason'][:70]}", flush=True)
    n = len(rows)
    # success: arrived with no ground-truth collision (a collision is a failure, never ignored); with random
    # goals, one no collision-free path reaches is handled when its leg ends without one, short of it (or
    # within the arrival tolerance: the shortest path snaps the goal to a free cell within 0.1 m only)
    unreachable = [r for r in rows if args.goals == "random" and r.get("shortest_m") is None
                   and not r.get("error")]
    handled = [r for r in unreachable if r["status"] in ("no_path", "budget", "reached") and r["collisions"] == 0]
    skip = {id(r) for r in unreachable}
    rows_r = [r for r in rows if id(r) not in skip]
    ok = [r for r in rows_r if r["status"] == "reached" and r["collisions"] == 0]
    ratios = [r["distance_ratio"] for r in ok if r.get("distance_ratio")]
    totals = {
        "runs": n,
        "kinds": sorted({r["scenario"] for r in rows}),
        "perception": args.perception,
        "camera": f"{scaled_camera(DEFAULT_CAMERA, args.camera_scale).width}x"
                  f"{scaled_camera(DEFAULT_CAMERA, args.camera_scale).height}",
        "goals": args.goals,
        "legs": args.legs,
        "success_rate": len(ok) / len(rows_r) if rows_r else 0.0,
        "reachable_legs": len(rows_r),
        "unreachable_legs": len(unreachable),
        "unreachable_handled": len(handled),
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
    if unreachable:
        print(f"goals no collision-free path reaches: {len(unreachable)} legs, {len(handled)} ended short of "
              f"them without a collision")
    margin = params.planning.robot_radius_m + params.explore.safety_margin_m
    tight = [r for r in rows_r if r.get("goal_room_m") is not None and r["goal_room_m"] < margin]
    ok_ids = {id(r) for r in ok}
    totals["tight_legs"] = len(tight)
    totals["tight_ended_short_clean"] = sum(r["status"] != "reached" and r["collisions"] == 0 for r in tight)
    if tight:
        tol = arrival_reach_m(params.explore)
        print(f"reachable goals with less ground-truth room than the loop's margin ({margin:.2f} m) within {tol:.2f} m "
              f"of them: {len(tight)} legs; arrived {sum(id(r) in ok_ids for r in tight)}, ended short without a "
              f"collision {totals['tight_ended_short_clean']} (they count as misses above)")
    print(f"success {len(ok)}/{len(rows_r)} = {100 * totals['success_rate']:.0f} % (target >= 90 %)   "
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
        rs_r = [r for r in rs if id(r) not in skip]
        okk = [r for r in rs_r if r["status"] == "reached" and r["collisions"] == 0]
        rr = [r["distance_ratio"] for r in okk if r.get("distance_ratio")]
        print(f"  {sc:<12} success {len(okk)}/{len(rs_r)}  collisions {sum(r['collisions'] for r in rs)}  "
              f"ratio {np.mean(rr) if rr else float('nan'):.3f}")
    if args.out:
        Path(args.out).write_text(json.dumps({"totals": totals, "runs": rows}, indent=1))
    return 0


if __name__ == "__main__":
    from pipeline.errors import run_main
    run_main(main, "bench_explore")
