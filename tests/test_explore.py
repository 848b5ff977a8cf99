"""Closed-loop exploration (issue "Closed-loop exploration"): end-to-end runs in simulated worlds.

Kept fast: the explorer's camera is rendered at half size (320x240, same field
of view) and the hidden-goal / enclosure runs use the renderer's true disparity
(``perception="truth"``), which isolates the loop and the planner from stereo
errors; the stereo pipeline itself runs in the CLI test and in
scripts/bench_explore.py.
"""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys

import numpy as np
import pytest
from scipy import ndimage

from pipeline.errors import InputError
from pipeline.explore import ExploreState, Explorer, scaled_camera
from pipeline.grid import GridGeometry
from pipeline.params import Params
from pipeline.sim.recordings import DEFAULT_CAMERA
from pipeline.sim.world import World, make_world

HALF = scaled_camera(DEFAULT_CAMERA, 0.5)


def _enclosed_world(goal=(3.0, 0.0), half=0.7, thickness=0.2, wall_h=0.3, size=(7.0, 5.0)) -> World:
    """Gentle rough ground; the goal sits inside a closed square wall (taller than h_max)."""
    g = GridGeometry((-1.0, -size[1] / 2), 0.02, (int(round(size[1] / 0.02)), int(round(size[0] / 0.02))))
    x, y = g.cell_centers()
    rng = np.random.default_rng(3)
    ground = ndimage.gaussian_filter(0.01 * rng.standard_normal(g.shape), 2).astype(np.float32)
    cheb = np.maximum(np.abs(x - goal[0]), np.abs(y - goal[1]))
    ring = np.abs(cheb - half) <= thickness / 2
    return World(geometry=g, height=ground + wall_h * ring, obstacle=ring, scenario="enclosed", seed=0,
                 start_pose=(0.0, 0.0, 0.0), goal_xy=goal, ground=ground, texture_seed=5)


def test_hidden_goal_reached_via_an_auxiliary_point_without_collision():
    world = make_world("hidden_goal", 0)
    ex = Explorer(world, None, Params(), camera=HALF, seed=0, perception="truth")
    states = list(ex.step())
    s = ex.summary()
    assert all(isinstance(st, ExploreState) for st in states)
    assert [st.cycle for st in states] == sorted(st.cycle for st in states)
    assert states[-1].status == "reached" and s["status"] == "reached", s["reason"]
    assert s["collisions"] == 0
    # the goal starts out of sight behind the wall: at least one auxiliary point was driven to
    assert s["auxiliary_points"] >= 1
    assert any(p["adopted"] and p["plan"].get("status") == "auxiliary" for p in ex.plans)
    assert math.hypot(ex.pose[0] - ex.goal[0], ex.pose[1] - ex.goal[1]) <= Params().explore.goal_tolerance_m
    # the trajectory went around the wall, not through it (GT check at every control step)
    traj = states[-1].trajectory
    assert traj.shape[1] == 4 and not ex.safety.collides(traj[:, 1:3]).any()
    assert s["shortest_m"] is not None and s["distance_m"] <= 1.5 * s["shortest_m"]


@pytest.mark.parametrize("wall_h", [0.3, 0.6], ids=["seen-over", "taller-than-camera"])
def test_enclosed_goal_ends_no_path_with_a_reason(wall_h):
    # 0.3 m: the camera (0.5 m up) sees the enclosed ground, the planner finds it disconnected;
    # 0.6 m: the inside stays unknown, the rover works its way round until the mapped walls
    # enclose the goal on the optimistic map too
    world = _enclosed_world(wall_h=wall_h)
    p = Params()
    ex = Explorer(world, None, p, camera=HALF, seed=0, perception="truth")
    s = ex.run()
    assert s["status"] == "no_path", s
    assert any(w in s["reason"].lower() for w in ("enclose", "no path", "unreachable")), s["reason"]
    assert s["cycles"] < p.explore.max_cycles  # ended by the decision, not by the budget
    assert s["collisions"] == 0
    assert s["shortest_m"] is None  # the ground truth agrees: no path exists


def _box_world(box=(2.0, 0.0), half=0.12, h=0.3) -> World:
    """Gentle rough ground with one 0.24 m box, 0.3 m tall, straddling four chessboard cells; the goal on it."""
    w = _enclosed_world(wall_h=0.0)
    x, y = w.geometry.cell_centers()
    top = (np.abs(x - box[0]) <= half) & (np.abs(y - box[1]) <= half)
    return World(geometry=w.geometry, height=w.ground + h * top, obstacle=top, scenario="box", seed=0,
                 start_pose=(0.0, 0.0, 0.0), goal_xy=(box[0] + 0.05, box[1] + 0.05), ground=w.ground,
                 texture_seed=5)


def test_a_goal_on_an_obstacle_the_map_sees_ends_no_path_early_and_says_so():
    # the goal lies on a box the cameras measure well (red chessboard cells, obstacle points at the
    # goal's own map cell): no arrival pose within the tolerance (0.15 m) keeps the footprint (0.25 m)
    # off it, so the run ends as soon as the map has shown it for goal_obstacle_cycles cycles (it took
    # 60 cycles of approaching and looking around before)
    p = Params()
    ex = Explorer(_box_world(), None, p, camera=HALF, seed=0, perception="truth")
    s = ex.run()
    assert s["status"] == "no_path", s["reason"]
    assert "lies on an obstacle the map sees" in s["reason"]
    assert s["cycles"] <= 12 and s["collisions"] == 0
    # the summary's ground-truth note (the rover never used it) agrees, and explains the null
    assert s["shortest_m"] is None and s["goal_untraversable"] is True
    assert "Ground truth (not known to the rover): the goal lies on a placed obstacle taller than h_max" in s["reason"]


def test_a_goal_within_the_margin_of_a_measured_obstacle_is_approached_and_ends_no_path_without_a_tour():
    # the goal lies 0.22 m beside the box (its side at x = 2.12 m): within the plan's margin (robot radius +
    # safety margin, 0.33 m) of a well-measured obstacle, and so is every point within 0.10 m of it (where a
    # path may end for an arrival within the 0.15 m tolerance), so no route keeping that margin ends there
    # and no frontier can change that.  Before, the loop toured the frontiers (random goals beside rocks and walls: 37 m and 150 cycles;
    # here 79 cycles and 16.4 m), and an approach was cut after its first capture (the rover then looked
    # around 1.29 m from the goal); now it drives the approach to its end (the stand-off, 0.2 m back from the
    # nearest reachable point), looks, and ends with the planner's reason
    world = dataclasses.replace(_box_world(), goal_xy=(2.34, 0.0))
    p = Params()
    ex = Explorer(world, None, p, camera=HALF, seed=0, perception="truth")
    s = ex.run()
    assert s["status"] == "no_path", s["reason"]
    assert "is inside a known obstacle or its robot-radius margin" in s["reason"]
    assert s["cycles"] <= 30 and s["distance_m"] <= 5.0 and s["collisions"] == 0
    assert math.hypot(ex.pose[0] - 2.34, ex.pose[1]) <= 0.5
    assert any(pl["frontier"] == {"goal_blocked": "obstacle"} for pl in ex.plans)


def test_a_goal_in_a_wall_too_tall_to_measure_ends_budget_with_the_ground_truth_reason():
    # a 0.6 m wall (above the camera) is measured poorly: the map never shows the goal's cell as a
    # well-measured obstacle, so the loop runs to its budget; the summary says why it could not arrive
    world = _enclosed_world(goal=(2.0, 0.0), half=0.0, thickness=0.3, wall_h=0.6)   # a solid 0.3 m post
    p = Params()
    p = dataclasses.replace(p, explore=dataclasses.replace(p.explore, max_cycles=3))
    s = Explorer(world, None, p, camera=HALF, seed=0, perception="truth").run()
    assert s["status"] == "budget" and s["goal_untraversable"] is True and s["shortest_m"] is None
    assert s["reason"].startswith("cycle budget of 3 cycles used up")
    assert "the goal lies on a placed obstacle taller than h_max" in s["reason"]
    assert "(shortest_m is null)" in s["reason"]
    # a free goal's budget says nothing of the kind
    s = Explorer(world, (1.0, 1.0), p, camera=HALF, seed=0, perception="truth").run()
    assert s["status"] == "budget" and s["goal_untraversable"] is False and "Ground truth" not in s["reason"]
    # a goal on free ground that a closed wall encloses: no collision-free path, so shortest_m is null, and
    # the reason says why (QA: it was null without a word, the goal's own cell being traversable)
    ring = _enclosed_world(goal=(2.5, 0.0), half=0.6)
    s = Explorer(ring, None, p, camera=HALF, seed=0, perception="truth").run()
    assert s["goal_untraversable"] is False and s["shortest_m"] is None
    assert s["reason"].endswith("Ground truth (not known to the rover): no collision-free path leads from the "
                                "leg's start to the goal (shortest_m is null).")


def test_retarget_keeps_the_map_and_drives_on_from_where_the_rover_stands():
    # open rough ground (the enclosure's wall lowered to nothing): goal A, then a new goal B in
    # mid-run, then, once B is reached, a goal C; one map and one trajectory throughout
    world = _enclosed_world(wall_h=0.0)
    ex = Explorer(world, (3.0, 0.0), Params(), camera=HALF, seed=0, perception="truth")
    it = ex.step()
    for _ in range(4):
        next(it)
    assert ex.status == "running"
    mapper, n_frames, pose, dist_a = ex.mapper, len(ex.captures), ex.pose, ex.distance_m
    known_before = int(np.isfinite(mapper.snapshot().height).sum())
    with pytest.raises(InputError, match="finite"):
        ex.retarget((np.nan, 1.0))
    ex.retarget((1.5, 1.5))
    leg_a = ex.legs[-1]
    assert leg_a["status"] == "retargeted" and leg_a["goal"] == [3.0, 0.0]
    assert leg_a["distance_m"] == pytest.approx(dist_a, abs=1e-4) and "legs" not in leg_a
    states = list(ex.step())                       # a new generator continues the same run
    s = ex.summary()
    assert s["status"] == "reached", s["reason"]
    assert ex.mapper is mapper and len(ex.captures) > n_frames       # the map was kept and grew
    assert int(np.isfinite(mapper.snapshot().height).sum()) >= known_before
    assert s["start"] == pytest.approx(list(pose)) and s["goal"] == [1.5, 1.5] and s["leg"] == 2
    assert states[0].cycle == 5                                     # no cold-start scan again
    # the leg's figures are its own; the run's add up
    assert s["distance_m"] + leg_a["distance_m"] == pytest.approx(s["run_distance_m"], abs=1e-3)
    assert s["shortest_m"] == pytest.approx(math.hypot(1.5 - pose[0], 1.5 - pose[1]), rel=0.15)
    assert s["distance_m"] <= 1.5 * s["shortest_m"]
    assert math.hypot(ex.pose[0] - 1.5, ex.pose[1] - 1.5) <= Params().explore.goal_tolerance_m
    # after the goal is reached, a new goal runs again from there
    here = ex.pose
    ex.retarget((0.5, -1.0))
    assert ex.legs[-1]["status"] == "reached" and ex.status == "running"
    s3 = ex.run()
    assert s3["status"] == "reached" and s3["leg"] == 3 and s3["start"] == pytest.approx(list(here))
    assert s3["run_collisions"] == 0
    traj = np.asarray(ex.traj)
    assert not ex.safety.collides(traj[:, 1:3]).any()
    assert np.all(np.diff(traj[:, 0]) >= 0)                         # one trajectory, time increasing


def test_a_run_ends_at_its_frame_limit_over_all_legs():
    world = _enclosed_world(wall_h=0.0)
    p = Params()
    p = dataclasses.replace(p, explore=dataclasses.replace(p.explore, max_run_frames=6))
    ex = Explorer(world, (3.0, 0.0), p, camera=HALF, seed=0, perception="truth")
    s = ex.run()
    assert s["status"] == "budget" and "max_run_frames" in s["reason"] and len(ex.captures) == 6
    ex.retarget((1.0, 1.0))                  # a new goal cannot lift the run's limit: start over
    s = ex.run()
    assert s["status"] == "budget" and len(ex.captures) == 6 and s["leg"] == 2


def _run(*args):
    return subprocess.run([sys.executable, "-m", "pipeline", *args], capture_output=True, text=True, timeout=600)


def test_explore_cli_writes_a_valid_recording_and_summary(tmp_path):
    out = tmp_path / "run"
    r = _run("explore", "hidden_goal", "--goal", "5.0", "1.5", "--out", str(out), "--seed", "1", "--quiet",
             "--set", "explore.max_cycles=2", "--set", "explore.camera_scale=0.5")
    assert r.returncode == 0, r.stderr
    summ = json.loads((out / "summary.json").read_text())
    for k in ("status", "reason", "collisions", "distance_m", "shortest_m", "replans", "auxiliary_points",
              "cycle_ms_median"):
        assert k in summ
    assert summ["status"] == "budget" and summ["collisions"] == 0 and summ["cycles"] == 2
    assert summ["shortest_m"] > 0 and summ["goal"] == [5.0, 1.5]
    traj = json.loads((out / "trajectory.json").read_text())
    assert traj["columns"] == ["t", "x", "y", "yaw"] and len(traj["poses"]) > 1
    plans = json.loads((out / "plans.json").read_text())
    assert len(plans) == 2 and all("plan" in p for p in plans)
    rec = json.loads((out / "recording" / "recording.json").read_text())
    assert len(rec["frames"]) == summ["frames"] and rec["camera"]["width"] == 320
    assert (out / "recording" / "ground_truth.npz").exists()
    v = _run("validate", str(out / "recording"))
    assert v.returncode == 0, v.stderr
    # a goal outside the world is a user's mistake: exit 2, one line, no traceback
    bad = _run("explore", "field", "--goal", "50", "0", "--out", str(tmp_path / "bad"), "--quiet")
    assert bad.returncode == 2 and "--goal" in bad.stderr and "Traceback" not in bad.stderr
    # so is one on the world's edge, where the rover would overhang it (it was 'reached' with 0 collisions)
    edge = _run("explore", "field", "--goal", "0.5", "-5.0", "--out", str(tmp_path / "edge"), "--quiet")
    assert edge.returncode == 2 and "cannot stand there" in edge.stderr and "Traceback" not in edge.stderr
    assert not (tmp_path / "edge").exists()


def test_lowered_cells_mark_a_drop_not_an_upstanding_obstacle():
    from pipeline.elevation import ElevationMap
    from pipeline.explore import lowered_cells
    from pipeline.params import TerrainParams
    from pipeline.terrain import build_chessboard
    res = 0.05
    g = GridGeometry((0.0, 0.0), res, (48, 48))            # 12 x 12 chessboard cells of 0.2 m
    z = np.zeros(g.shape, np.float32)
    z[16:24, 16:24] = -0.04                                 # a shallow-looking drop, 2 x 2 cells
    z[32:40, 8:16] = 0.30                                   # a box, 2 x 2 cells
    z[32:40, 32:36] = -0.01                                 # the foot of a wall: ground 1 cm low, then
    z[32:40, 34:40] = 0.80                                  # the wall, from the middle of that cell on
    ones = np.ones(g.shape, np.float32)
    cb = build_chessboard(ElevationMap(geometry=g, height=z, variance=1e-4 * ones, veridicity=ones),
                          TerrainParams())
    low = lowered_cells(cb)
    assert low[4:6, 4:6].all()                              # the drop's cells lie below their free ring
    assert not low[8:10, 2:4].any()                         # the box stands up
    assert not low[8:10, 8:10].any()                        # so does the wall, though its plane lies low
    assert not (low & ~np.pad(np.ones((2, 2), bool), ((4, 6), (4, 6)))).any()   # nothing else, flat ground included


def test_no_collision_beside_the_end_of_a_ditch_whose_floor_is_hidden():
    """field, seed 101, full-size stereo: the rover passes the end of a ditch mapped as poorly measured
    occupied cells barely below the ground; with only the obstacle margin it grazed the true rim
    (24 ground-truth collision steps), the unknown margin keeps it clear."""
    world = make_world("field", 101)
    ex = Explorer(world, None, Params(), seed=101)          # as python -m pipeline explore field --seed 101
    ex.run()
    s = ex.summary()
    assert s["status"] == "reached", s["reason"]
    assert s["collisions"] == 0, ex.collision_steps[:3]


def test_a_goal_beside_a_drop_whose_floor_stays_unseen_ends_no_path_without_a_tour():
    """field, seed 0: the goal lies 0.16 m from a ditch whose floor no camera pose reaches (the ground
    truth has no collision-free path to it).  The mapped rim puts the goal within the plan's margin of a
    measured obstacle, so the run approaches, looks and ends no_path (27 cycles) instead of touring ever
    farther frontiers until the cycle budget (150) -- which it did with the default parameters before, and
    with explore.goal_looks = 2 ended no_path in 40 cycles only without the roomier route."""
    world = make_world("field", 0)
    ex = Explorer(world, (5.26, 0.62), Params(), seed=0)
    ex.run()
    s = ex.summary()
    assert s["shortest_m"] is None                          # truly unreachable
    assert s["status"] == "no_path" and "inside a known obstacle or its robot-radius margin" in s["reason"]
    assert s["cycles"] <= 40 and s["collisions"] == 0


def test_a_goal_hemmed_in_by_a_wall_the_map_cannot_measure_ends_no_path_after_a_close_look():
    """hidden_goal, seed 11, stereo at 320x240: a goal clicked 0.2 m from the wall, which is taller than
    the camera, so its cells stay poorly measured (unknown to the planner, an obstacle on the optimistic
    map).  The planner keeps an auxiliary point beside the goal; once the rover has looked toward the goal
    from there (0.48 m away, the wall in view) and the wall still leaves no point within 0.10 m of the goal
    the plan's margin, no frontier can help:
    the run ends no_path, saying so (before: it toured the frontiers to the cycle budget, 150 cycles, 36 m)."""
    ex = Explorer(make_world("hidden_goal", 11), (3.66, -0.19), Params(), camera=HALF, seed=11)
    s = ex.run()
    assert s["status"] == "no_path", s["reason"]
    assert "leave no point within 0.10 m of the goal (3.66, -0.19) the 0.33 m of room a plan keeps" in s["reason"]
    assert "poorly measured ones included" in s["reason"] and "operating area" not in s["reason"]
    assert s["cycles"] <= 40 and s["collisions"] == 0
    assert math.hypot(ex.pose[0] - 3.66, ex.pose[1] + 0.19) <= 0.6
    assert any(pl["frontier"] == {"goal_blocked": "hemmed"} for pl in ex.plans)


def test_a_goal_beside_a_box_no_path_reaches_ends_no_path_after_a_drive_to_its_nearest_reachable_point():
    """kerb, seed 12, stereo at 320x240: a random goal (scripts/bench_explore.py --goals random) 0.4 m from
    a box's centre, which no collision-free path reaches.  The box stayed poorly measured (hemmed on the
    optimistic map) while the planner's auxiliary point was 0.87 m from the goal, too far for the close
    look that ends such a run, and the loop toured frontiers to the cycle budget, 150 cycles, 39.6 m.  It
    now drives to a place 0.63 m from the goal from which a look toward it has most of the box in view
    (the map's nearest reachable point was 0.38 m from it), looks, and the closer view measures the box
    well: the run ends no_path within 60 cycles, the goal's own cell a measured obstacle."""
    ex = Explorer(make_world("kerb", 12), (7.8704, 2.8395), Params(), camera=HALF, seed=12)
    s = ex.run()
    assert s["status"] == "no_path" and s["collisions"] == 0, s["reason"]
    assert s["cycles"] <= 60 and s["distance_m"] <= 15.0
    assert any("to look at it from close by" in (pl["plan"].get("reason") or "") for pl in ex.plans)
    # the closer view measured the box well: the goal's own cell is a measured obstacle
    assert "lies on an obstacle the map sees" in s["reason"]
    assert math.hypot(ex.pose[0] - 7.8704, ex.pose[1] - 2.8395) <= 0.75


def test_an_approach_gives_way_when_the_nearest_reachable_point_moves():
    """kerb, seed 2, the start turned by 180 deg (the 36 turned starts of scripts/bench_explore.py): at the
    cold start the planner has no path and the rover approaches the reachable point nearest to the goal; the
    next map puts that point 0.31 m elsewhere.  Driving the stale approach on (as the first version of the
    approach's continuation did) sent the run round the world, 83 cycles and 20.7 m for a 5.47 m route; the
    approach gives way to the new point, as each cycle's plan did before: 28 cycles, 6.77 m."""
    w = make_world("kerb", 2)
    x, y, h = w.start_pose
    w = dataclasses.replace(w, start_pose=(x, y, h + math.pi))
    s = Explorer(w, None, Params(), seed=2, camera=HALF).run()
    assert s["status"] == "reached" and s["collisions"] == 0, s["reason"]
    assert s["cycles"] <= 40 and s["distance_m"] <= 1.4 * s["shortest_m"]


def test_the_room_near_a_goal_and_the_camera_s_blind_zone_have_known_answers():
    from pipeline.explore import _in_view, _room_near
    g = GridGeometry((0.0, 0.0), 0.05, (60, 80))                      # 4 x 3 m
    wall = np.zeros(g.shape, bool)
    wall[:, 40:] = True                                                # x >= 2.0
    # cell centres within 0.10 m of (1.8, 1.0) reach x = 1.725 m at most: 0.30 m from the wall's first centre
    assert _room_near(g, wall, (1.8, 1.0), 0.10, 0.4) == pytest.approx(0.30)
    assert _room_near(g, wall, (1.8, 1.0), 0.0, 0.4) == pytest.approx(0.20)   # the point's own cell, centred at 1.825 m
    assert _room_near(g, np.zeros(g.shape, bool), (1.8, 1.0), 0.1, 0.4) == math.inf
    # the demo camera: 0.5 m up, pitched 20 deg down, 0.1 m ahead of the body's origin, fx 450 at 640x480:
    # its bottom row meets the ground 0.1 + 0.5 / tan(20 deg + atan(239.5 / 450)) = 0.5497 m ahead
    from pipeline.sim.recordings import DEFAULT_MOUNT
    blind = 0.1 + 0.5 / math.tan(math.radians(20) + math.atan(239.5 / 450))
    ahead = np.array([[blind + 0.005, 0.0], [blind - 0.005, 0.0], [3.0, 0.0], [0.0, 1.0], [-1.0, 0.0]])
    assert _in_view(DEFAULT_CAMERA, DEFAULT_MOUNT, (0.0, 0.0, 0.0), ahead).tolist() == [True, False, True, False,
                                                                                         False]
    # a point 1 m ahead of the camera on the ground: depth Z = 1 * cos 20 + 0.5 * sin 20; the image's edge
    # column sees y = 319.5 / 450 * Z to either side
    Z = math.cos(math.radians(20)) + 0.5 * math.sin(math.radians(20))
    edge_y = 319.5 / 450 * Z
    side = np.array([[1.1, edge_y - 0.01], [1.1, edge_y + 0.01], [1.1, -edge_y + 0.01], [1.1, -edge_y - 0.01]])
    assert _in_view(DEFAULT_CAMERA, DEFAULT_MOUNT, (0.0, 0.0, 0.0), side).tolist() == [True, False, True, False]
    # the rover turned to face +y, standing at (2, 1): the same points, turned, are seen the same way
    turned = np.stack([2.0 - side[:, 1], 1.0 + side[:, 0]], axis=1)
    assert _in_view(DEFAULT_CAMERA, DEFAULT_MOUNT, (2.0, 1.0, math.pi / 2), turned).tolist() == [True, False, True,
                                                                                                  False]


def _hemmed_explorer(occ_wall_x0: float, looks, cycle: int):
    """An Explorer's state for _goal_hemmed: goal (2.0, 1.5) on a 4 x 3 m map, a well-measured wall of
    raw cells from x = occ_wall_x0 to 2.3 m, the demo camera's view."""
    from types import SimpleNamespace
    from pipeline.sim.recordings import DEFAULT_MOUNT
    g = GridGeometry((0.0, 0.0), 0.05, (60, 80))
    raw = np.zeros(g.shape, bool)
    raw[10:50, int(round(occ_wall_x0 / 0.05)):46] = True
    occ = SimpleNamespace(geometry=g, raw=raw, unknown=np.zeros(g.shape, bool), cell_cls=None)
    p = Params()
    ex = SimpleNamespace(params=p, plan_params=dataclasses.replace(p, planning=dataclasses.replace(
        p.planning, robot_radius_m=p.planning.robot_radius_m + p.explore.safety_margin_m)),
        goal=(2.0, 1.5), world=SimpleNamespace(geometry=g), camera=DEFAULT_CAMERA, T_body_camera=DEFAULT_MOUNT,
        _look_log=list(looks), cycle=cycle, _hemmed_since=None)
    ex._goal_room = lambda o, obst: Explorer._goal_room(ex, o, obst)
    ex._hemming_cells = lambda o, obst: Explorer._hemming_cells(ex, o, obst)
    ex._look_counts = lambda g_, known, cxy, pose: Explorer._look_counts(ex, g_, known, cxy, pose)
    ex._close_reach_m = lambda: Explorer._close_reach_m(ex)
    return ex, occ


def _hemmed(ex, occ):
    """Explorer._goal_hemmed with the optimistic map's obstacle mask of ``occ``."""
    from pipeline.explore import _mapped_obstacles
    return Explorer._goal_hemmed(ex, occ, {"obstacles": _mapped_obstacles(occ, True)})


def test_a_goal_is_hemmed_in_only_after_a_look_that_had_the_hemming_cells_in_view():
    from types import SimpleNamespace
    """Known answers for _goal_hemmed: a wall 0.2 m beyond the goal leaves no cell within 0.10 m of it the
    plan's 0.33 m; a look from (1.6, 1.5) toward it, made once the wall was mapped, counts; one made before,
    one looking aside, one from inside the blind zone (the wall 0.43-0.5 m off, the camera's ground starts
    at 0.55 m) or one across a measured obstacle does not; a wall 0.45 m beyond leaves room."""
    ex, occ = _hemmed_explorer(2.2, [(1.6, 1.5, 0.0, 5)], cycle=5)
    assert _hemmed(ex, occ) is None and ex._hemmed_since == 5   # its frame comes next cycle
    ex.cycle = 6
    why = _hemmed(ex, occ)
    assert why is not None and "from 0.40 m away" in why and "0.33 m of room" in why
    early, _ = _hemmed_explorer(2.2, [(1.6, 1.5, 0.0, 3)], cycle=6)
    early._hemmed_since = 5                                            # the wall appeared after that look
    assert _hemmed(early, occ) is None
    for look in ((1.6, 1.5, math.pi / 2, 5), (1.8, 1.5, 0.0, 5)):    # aside; from the blind zone
        e, o = _hemmed_explorer(2.2, [look], cycle=6)
        e._hemmed_since = 5
        assert _hemmed(e, o) is None, look
    e, o = _hemmed_explorer(2.2, [(1.3, 1.5, 0.0, 5)], cycle=6)       # 0.7 m away: within sight + radius
    e._hemmed_since = 5
    assert _hemmed(e, o) is not None
    o.raw[28:32, 30:32] = True                                         # a measured block at x 1.5-1.6 on the line
    assert _hemmed(e, o) is None
    roomy, o2 = _hemmed_explorer(2.45, [(1.6, 1.5, 0.0, 5)], cycle=6)
    roomy._hemmed_since = 5
    assert _hemmed(roomy, o2) is None and roomy._hemmed_since is None
    # a plan that reaches the goal ends a hemming too: a later one starts afresh (review: a look made while
    # the goal had room counted for a wall that came back later)
    ex._hemmed_since, ex._steer_info = 5, None
    assert Explorer._steer(ex, SimpleNamespace(status="reached"), None).status == "reached"
    assert ex._hemmed_since is None


def test_goal_looks_takes_unseen_ground_beside_the_goal_as_unmeasurable_after_enough_clear_looks():
    """explore.goal_looks (off by default): known answers on a 4 x 3 m map of 5 cm cells, the goal at
    (2.0, 1.5) with unknown cells within the robot radius of it (a drop's floor), looked at from places
    declared out of sight."""
    from types import SimpleNamespace
    g = GridGeometry((0.0, 0.0), 0.05, (60, 80))
    unknown = np.zeros(g.shape, bool)
    unknown[30:34, 44:48] = True                            # x 2.2-2.4, y 1.5-1.7: 0.2-0.4 m from the goal
    raw = unknown.copy()
    occ = SimpleNamespace(geometry=g, unknown=unknown, raw=raw, cell_cls=None)
    p = Params().with_override("explore.goal_looks=2")
    ex = SimpleNamespace(params=p, goal=(2.0, 1.5), _exhausted=[(1.5, 1.5), (1.6, 1.0)])
    why = Explorer._goal_unseeable(ex, occ)
    assert why is not None and "from 2 places" in why and "(1.50, 1.50), (1.60, 1.00)" in why
    # one place is not enough; two places closer than 0.3 m count once; a place beyond reach does not count
    for places in ([(1.5, 1.5)], [(1.5, 1.5), (1.6, 1.6)], [(1.5, 1.5), (0.5, 1.5)]):
        assert Explorer._goal_unseeable(SimpleNamespace(params=p, goal=ex.goal, _exhausted=places), occ) is None
    # a measured obstacle on the line from a place to the goal: that look shows nothing of the goal
    wall = raw.copy()
    wall[18:22, 30:34] = True                               # x 1.5-1.7, y 0.9-1.1, on the line from (1.6, 1.0)
    assert Explorer._goal_unseeable(ex, SimpleNamespace(geometry=g, unknown=unknown, raw=wall, cell_cls=None)) is None
    # nothing unseen within the robot radius (plus a cell) of the goal, or the option off: no verdict
    far = np.zeros(g.shape, bool)
    far[30:34, 50:54] = True                                # 0.5 m and more from the goal
    assert Explorer._goal_unseeable(ex, SimpleNamespace(geometry=g, unknown=far, raw=far, cell_cls=None)) is None
    off = SimpleNamespace(params=Params(), goal=ex.goal, _exhausted=ex._exhausted)
    assert Explorer._goal_unseeable(off, occ) is None


@pytest.mark.parametrize("step", [-0.15, 0.15], ids=["drop", "box"])
def test_margin_from_a_poorly_measured_drop_is_the_unknown_margin_on_an_extended_grid(step):
    """A yellow (occupied, poor) block lying below the ground keeps explore.unknown_margin_m, one
    standing up keeps safety_margin_m, also when the occupancy grid is the chessboard extended
    to hold the rover (the usual case in a run: the start lies in the blind zone)."""
    from pipeline.elevation import ElevationMap
    from pipeline.occupancy import build_occupancy
    from pipeline.terrain import TerrainClass, build_chessboard
    p = Params()
    res = 0.05
    g = GridGeometry((0.0, 0.0), res, (60, 80))                        # 4 x 3 m, chessboard cells of 0.2 m
    z = np.zeros(g.shape, np.float32)
    ver = np.ones(g.shape, np.float32)
    blk = (slice(24, 32), slice(32, 40))                               # x 1.6-2.0, y 1.2-1.6
    z[blk] = step
    z[24:32, 32:34] = z[24:32, 36:38] = 0.0                            # part ground: the cells fail h_max
    ver[blk] = 0.1
    cb = build_chessboard(ElevationMap(geometry=g, height=z, variance=np.full(g.shape, 1e-4, np.float32),
                                       veridicity=ver), p.terrain)
    assert (cb.cls[6:8, 8:10] == TerrainClass.OCCUPIED_POOR).all()
    robot = (1.8, 0.8)
    occ = build_occupancy(cb, p, robot_xy=robot, visited_xy=np.array([[-0.6, -0.4]]))
    assert occ.cell_cls.shape != cb.cls.shape                          # extended for the footprint
    ex = Explorer(_enclosed_world(), (3.5, 2.5), p)
    ex.pose = (robot[0], robot[1], 0.0)
    m = ex._with_margin(occ)
    # a cell 0.40 m below the block's lower edge (y = 1.2): inside r + unknown margin (0.45), outside
    # r + safety margin (0.33)
    i, j = (int(v) for v in occ.geometry.world_to_index(np.array([1.8, 1.2 - 0.40])))
    assert bool(m.occupied[i, j]) == (step < 0)


@pytest.mark.parametrize("slope", [0.0, 0.25], ids=["level", "sloping"])
def test_step_cells_are_a_kerb_s_cells_not_a_box_s(slope):
    """Well-measured ground, level or rising 0.25 m per metre in x, with a 0.12 m kerb inside the
    chessboard column x 2.0-2.2 (above terrain.max_step_m = 0.08), a 0.3 x 0.3 m box and a 0.4 x 0.4 m
    box whose middle chessboard cell is its flat top: the kerb's cells hold a step between two levels
    of ground; the boxes' cells have the same ground level on either side (the small box), or only a
    top one cell wide on the high side (the large one): no step."""
    from pipeline.elevation import ElevationMap
    from pipeline.explore import step_cells
    from pipeline.terrain import TerrainClass, build_chessboard
    p = Params()
    g = GridGeometry((0.0, 0.0), 0.05, (80, 100))                      # 5 x 4 m, chessboard cells of 0.2 m
    x, y = g.cell_centers()
    z = np.where(x > 2.1, 0.12, 0.0) + slope * x
    z[(x > 0.65) & (x < 0.95) & (y > 3.05) & (y < 3.35)] += 0.3        # chessboard cells [15:17, 3:5]
    z[(x > 0.65) & (x < 1.05) & (y > 0.65) & (y < 1.05)] += 0.3        # [3:6, 3:6], its top [4, 4]
    cb = build_chessboard(ElevationMap(geometry=g, height=z.astype(np.float32),
                                       variance=np.full(g.shape, 1e-4, np.float32),
                                       veridicity=np.ones(g.shape, np.float32)), p.terrain)
    assert (cb.cls[:, 10] == TerrainClass.OBSTACLE_GOOD).all()
    assert (cb.cls[15:17, 3:5] == TerrainClass.OBSTACLE_GOOD).all() and cb.cls[4, 4] == TerrainClass.FREE_GOOD
    expected = np.zeros(cb.cls.shape, bool)
    expected[:, 10] = True
    assert np.array_equal(step_cells(cb), expected)

    def board(height):
        return build_chessboard(ElevationMap(geometry=g, height=(height + slope * x).astype(np.float32),
                                             variance=np.full(g.shape, 1e-4, np.float32),
                                             veridicity=np.ones(g.shape, np.float32)), p.terrain)

    # a 0.2 m rise over x 2.1-2.3 occupies two columns: each finds the other level's ground two cells away
    wide = board(np.clip((x - 2.1) / 0.2, 0.0, 1.0) * 0.2)
    occupied = np.isin(wide.cls, (TerrainClass.OBSTACLE_GOOD, TerrainClass.OCCUPIED_POOR))
    assert occupied[:, 10:12].all() and not occupied[:, :10].any() and not occupied[:, 12:].any()
    assert np.array_equal(step_cells(wide), occupied)
    # a kerb along a diagonal: every occupied cell with ground on both sides inside the board
    diag = board(np.where(x + y > 4.05, 0.12, 0.0))
    occupied = np.isin(diag.cls, (TerrainClass.OBSTACLE_GOOD, TerrainClass.OCCUPIED_POOR))
    inner = np.zeros(occupied.shape, bool)
    inner[2:-2, 2:-2] = True
    assert occupied[inner].sum() >= 10 and step_cells(diag)[occupied & inner].all()


@pytest.mark.parametrize("at_x", [2.03, 2.17], ids=["high_cell", "low_cell"])
def test_a_poorly_measured_kerb_cell_keeps_the_safety_margin_not_the_unknown_margin(at_x):
    """A 0.12 m kerb inside a column of poorly measured (yellow) chessboard cells, well-measured ground
    on both sides: its edge lies in those cells, so the loop keeps r + safety_margin_m (0.33 m) from them,
    not the r + unknown_margin_m (0.45 m) of unseen ground, whether the cell's plane lies above its free
    neighbours' median (kerb at x = 2.03) or below it (2.17, where the cell counts as lowered, like a
    ditch's end), which the noise decides on a real kerb (kerb seed 42: a goal 0.43 m from the kerb was
    out of reach at the unknown margin, and the rover toured frontiers for 38 m)."""
    from pipeline.elevation import ElevationMap
    from pipeline.explore import lowered_cells, step_cells
    from pipeline.occupancy import build_occupancy
    from pipeline.terrain import TerrainClass, build_chessboard
    p = Params()
    g = GridGeometry((0.0, 0.0), 0.05, (80, 100))
    x, _ = g.cell_centers()
    ver = np.where((x > 2.0) & (x < 2.2), 0.3, 1.0).astype(np.float32)
    emap = ElevationMap(geometry=g, height=np.where(x > at_x, 0.12, 0.0).astype(np.float32),
                        variance=np.full(g.shape, 1e-4, np.float32), veridicity=ver)
    cb = build_chessboard(emap, p.terrain)
    assert (cb.cls[:, 10] == TerrainClass.OCCUPIED_POOR).all() and step_cells(cb)[:, 10].all()
    assert lowered_cells(cb)[:, 10].all() == (at_x > 2.1)
    occ = build_occupancy(cb, p, robot_xy=(1.0, 1.0))
    ex = Explorer(dataclasses.replace(_enclosed_world(size=(9.0, 9.0)),
                                      geometry=GridGeometry((-2.0, -2.0), 0.02, (450, 450))), (1.0, 2.0), p)
    ex.pose = (1.0, 1.0, 0.0)
    m = ex._with_margin(occ)
    for cx, free in ((2.025 - 0.30, False), (2.025 - 0.35, True)):    # from the first yellow map cell
        i, j = (int(v) for v in occ.geometry.world_to_index(np.array([cx, 1.025])))
        assert bool(m.reachable[i, j]) == free, cx


def test_the_loop_keeps_the_footprint_and_its_margin_inside_the_operating_area():
    """The renderer continues the ground beyond the world's edge, so the map holds free cells there: the
    loop's occupancy keeps the rover's centre the radius plus the safety margin (0.25 + 0.08 m) inside the
    world (field seed 31 drove along its edge 0.11 m over it, 33 ground-truth collision steps)."""
    occ, p = _box_occupancy([])                                        # free ground over [0, 6] x [0, 4] m
    ex = Explorer(_enclosed_world(), (3.5, 1.0), p)                    # the world: [-1, 6] x [-2.5, 2.5] m
    ex.pose = (0.5, 1.0, 0.0)
    m = ex._with_margin(occ)
    g = occ.geometry
    for y, free in ((2.125, True), (2.175, False), (3.5, False)):      # 0.375 / 0.325 m / beyond the edge
        i, j = (int(v) for v in g.world_to_index(np.array([3.0, y])))
        assert bool(m.reachable[i, j]) == free, y
    assert not m.reachable[g.cell_centers()[1] > 2.5 - 0.33].any()
    wide = dataclasses.replace(_enclosed_world(size=(9.0, 9.0)), geometry=GridGeometry((-1.0, -2.0), 0.02,
                                                                                       (450, 450)))
    ex2 = Explorer(_enclosed_world(size=(9.0, 9.0)), (3.5, 1.0), p)
    ex2.world = wide                                                   # [-1, 8] x [-2, 7] m: holds the grid
    ex2.pose = ex.pose
    m2 = ex2._with_margin(occ)
    i, j = (int(v) for v in g.world_to_index(np.array([3.0, 3.5])))
    assert m2.reachable[i, j]


def _sealed_explorer(looks, cycle: int, patch: bool = True, east_wall: bool = True, cols: int = 80,
                     east_x: float = 2.65, east_unknown: bool = False):
    """An Explorer's state for _goal_sealed on a 4 x 3 m map of 5 cm cells: the goal (2.0, 1.5) in a box of
    well-measured walls (x 1.5-2.75, y 0.85-2.15) whose west side is a 0.5 m gap (y 1.25-1.75), too
    narrow for the plan's 0.33 m of room; an unknown patch at x 2.4-2.5, y 1.4-1.6 inside it; the rover
    at (0.5, 1.5).  ``_margin_free``: the cells 0.33 m from every raw cell.  ``cols``: the map's width in
    cells (56: it ends at x = 2.8 m); ``east_x``: where the east wall (0.1 m thick) starts, unknown ground
    instead of a wall with ``east_unknown``."""
    from types import SimpleNamespace
    from pipeline.occupancy import FOUR_CONNECTED
    from pipeline.sim.recordings import DEFAULT_MOUNT
    g = GridGeometry((0.0, 0.0), 0.05, (60, cols))
    raw = np.zeros(g.shape, bool)

    def box(x0, x1, y0, y1):
        return slice(int(round(y0 / 0.05)), int(round(y1 / 0.05))), slice(int(round(x0 / 0.05)),
                                                                          int(round(x1 / 0.05)))
    for b in ((1.3, east_x + 0.1, 2.05, 2.15), (1.3, east_x + 0.1, 0.85, 0.95), (1.5, 1.6, 0.95, 1.25),
              (1.5, 1.6, 1.75, 2.05)):
        raw[box(*b)] = True
    unknown = np.zeros(g.shape, bool)
    if east_wall:
        raw[box(east_x, east_x + 0.1, 0.85, 2.15)] = True
        unknown[box(east_x, east_x + 0.1, 0.95, 2.05)] = east_unknown
    if patch:
        unknown[box(2.4, 2.5, 1.4, 1.6)] = True
    raw |= unknown
    free = ndimage.distance_transform_edt(~raw) * 0.05 > 0.33
    lab, _ = ndimage.label(free, structure=FOUR_CONNECTED)
    reach = lab == lab[30, 10]
    occ = SimpleNamespace(geometry=g, raw=raw, unknown=unknown, reachable=reach, cell_cls=None)
    ex = SimpleNamespace(params=Params(), goal=(2.0, 1.5), camera=DEFAULT_CAMERA, T_body_camera=DEFAULT_MOUNT,
                         _look_log=list(looks), cycle=cycle, _sealed_since=None, _margin_free=(g, free))
    ex._unseal = lambda: Explorer._unseal(ex)
    return ex, occ


def test_a_goal_pocket_is_sealed_only_after_a_close_look_had_what_could_open_it_in_view():
    """Known answers for _goal_sealed: the goal's pocket is cut off from the rover by a gap narrower than
    the plan's room; what could open it is the unknown patch beside the goal.  A look from (1.35, 1.5)
    toward the goal (0.65 m from it, the patch 1.05 m ahead through the gap) once the pocket was cut off
    seals it; a look made before, one looking aside, one from 1.0 m (beyond the sight distance plus the
    radius) or one across a measured obstacle does not; nor does a pocket open to the map's edge or one
    the rover's free space reaches."""
    look = (1.35, 1.5, 0.0, 5)
    ex, occ = _sealed_explorer([look], cycle=5)
    assert not occ.reachable[30, 40] and ex._margin_free[1][30, 40]   # the goal's cell: free, cut off
    assert Explorer._goal_sealed(ex, occ) is None and ex._sealed_since == 5   # its frame comes next cycle
    ex.cycle = 6
    why = Explorer._goal_sealed(ex, occ)
    assert why is not None and "8 unknown or poorly measured map cells beside it, 100% of them in view of 1 look " in why
    early, o = _sealed_explorer([(1.35, 1.5, 0.0, 3)], cycle=6)
    early._sealed_since = 5                                            # cut off after that look
    assert Explorer._goal_sealed(early, o) is None
    for other in ((1.35, 1.5, math.pi / 2, 5), (1.0, 1.5, 0.0, 5)):   # aside; from 1.0 m
        e, o = _sealed_explorer([other], cycle=6)
        e._sealed_since = 5
        assert Explorer._goal_sealed(e, o) is None, other
    e, o = _sealed_explorer([look], cycle=6)
    e._sealed_since = 5
    o.raw[29:31, 35:37] = True                                         # a measured block at x 1.75-1.85 on the lines
    assert Explorer._goal_sealed(e, o) is None
    # only well-measured obstacles bound it: one close look with the goal in view seals it
    e, o = _sealed_explorer([look], cycle=6, patch=False)
    e._sealed_since = 5
    assert "only well-measured obstacles, steps or the operating area's edge bound it" in \
        (Explorer._goal_sealed(e, o) or "")
    e, o = _sealed_explorer([(1.35, 1.5, math.pi, 5)], cycle=6, patch=False)     # looking away
    e._sealed_since = 5
    assert Explorer._goal_sealed(e, o) is None
    # a poorly measured obstacle (yellow: a wall taller than the camera) on the lines hides the patch too
    from pipeline.terrain import TerrainClass
    e, o = _sealed_explorer([look], cycle=6)
    e._sealed_since = 5
    o.cell_cls = np.full((15, 20), TerrainClass.FREE_GOOD)
    o.cell_cls[7, 9] = TerrainClass.OCCUPIED_POOR                     # x 1.8-2.0, y 1.4-1.6
    o.footprint = np.zeros(o.geometry.shape, bool)
    assert Explorer._goal_sealed(e, o) is None
    # a long pocket (a kerb's top seen from its foot) whose only unknown ground is at its far end, in view
    # but 2.3 m from the look: too far for the look to count
    e, o = _sealed_explorer([look], cycle=6, patch=False, east_x=3.65, east_unknown=True)
    e._sealed_since = 5
    assert Explorer._goal_sealed(e, o) is None
    e, o = _sealed_explorer([(2.6, 1.5, 0.0, 5)], cycle=6, patch=False, east_x=3.65, east_unknown=True)
    e._sealed_since = 5                                                # (a look from 0.6 m past the goal sees it)
    assert "44 unknown or poorly measured map cells beside it, 100% of them in view" in (Explorer._goal_sealed(e, o) or "")
    # a pocket running to the map's edge borders ground not mapped yet
    e, o = _sealed_explorer([look], cycle=6, patch=False, east_wall=False, cols=56)
    assert not o.reachable[30, 40]
    e._sealed_since = 5
    assert Explorer._goal_sealed(e, o) is None and e._sealed_since is None
    # the rover's free space reaching the goal: not cut off, and a later cut starts afresh
    e, o = _sealed_explorer([look], cycle=6)
    e._sealed_since = 5
    o.reachable = o.reachable | e._margin_free[1]
    assert Explorer._goal_sealed(e, o) is None and e._sealed_since is None


def test_a_goal_pocket_in_a_real_occupancy_grid_is_sealed_through_the_loop_s_margins():
    """_with_margin then _goal_sealed on build_occupancy's grid of a map: 0.3 m walls box the goal (1.9,
    1.5) in, with a 0.6 m gap on the west (the plan's 0.33 m needs 0.66 m) and an unmeasured chessboard
    cell 0.5 m east of the goal.  A look from (1.35, 1.5) seals it; with that cell measured the gap alone
    does; with a 1.0 m gap and the cell measured the rover reaches the goal."""
    from pipeline.elevation import ElevationMap
    from pipeline.occupancy import build_occupancy
    from pipeline.terrain import build_chessboard
    p = Params()
    g = GridGeometry((0.0, 0.0), 0.05, (60, 80))

    def box(x0, x1, y0, y1):
        return slice(int(round(y0 / 0.05)), int(round(y1 / 0.05))), slice(int(round(x0 / 0.05)),
                                                                          int(round(x1 / 0.05)))

    def sealed(gap_half: float, patch: bool):
        z = np.zeros(g.shape, np.float32)
        ver = np.ones(g.shape, np.float32)
        for b in ((1.2, 3.0, 2.2, 2.4), (1.2, 3.0, 0.6, 0.8), (2.8, 3.0, 0.6, 2.4),
                  (1.4, 1.6, 0.8, 1.5 - gap_half), (1.4, 1.6, 1.5 + gap_half, 2.2)):
            z[box(*b)] = 0.3
        if patch:
            z[box(2.4, 2.6, 1.4, 1.6)] = ver[box(2.4, 2.6, 1.4, 1.6)] = np.nan
        cb = build_chessboard(ElevationMap(geometry=g, height=z, variance=np.full(g.shape, 1e-4, np.float32),
                                           veridicity=ver), p.terrain)
        ex = Explorer(_enclosed_world(), (1.9, 1.5), p)
        ex.pose = (0.5, 1.5, 0.0)
        m = ex._with_margin(build_occupancy(cb, p, robot_xy=ex.pose[:2]))
        ex._look_log, ex.cycle = [(1.35, 1.5, 0.0, 5)], 5
        assert ex._goal_sealed(m) is None                              # (its frame comes next cycle)
        ex.cycle = 6
        return ex._goal_sealed(m), bool(m.reachable[30, 38]), bool(ex._margin_free[1][30, 38])

    why, reached, free = sealed(0.3, True)
    assert not reached and free and "unknown or poorly measured map cells beside it, 100% of them" in why
    why, reached, free = sealed(0.3, False)
    assert not reached and free and "only well-measured obstacles" in why
    why, reached, _ = sealed(0.5, False)
    assert reached and why is None


def _box_occupancy(boxes, size=(6.0, 4.0)):
    """Occupancy (radius-inflated, no loop margin) of flat well-measured ground with 0.3 m boxes."""
    from pipeline.elevation import ElevationMap
    from pipeline.occupancy import build_occupancy
    from pipeline.terrain import build_chessboard
    p = Params()
    res = 0.05
    g = GridGeometry((0.0, 0.0), res, (int(round(size[1] / res)), int(round(size[0] / res))))
    z = np.zeros(g.shape, np.float32)
    for x0, x1, y0, y1 in boxes:
        z[int(round(y0 / res)):int(round(y1 / res)), int(round(x0 / res)):int(round(x1 / res))] = 0.3
    emap = ElevationMap(geometry=g, height=z, variance=np.full(g.shape, 1e-4, np.float32),
                        veridicity=np.ones(g.shape, np.float32))
    cb = build_chessboard(emap, p.terrain)
    return build_occupancy(cb, p, robot_xy=(0.5, 1.0)), p


def _plan(occ, p, start, goal):
    from pipeline.decomposition import decompose
    from pipeline.planning import plan_path
    return plan_path(occ, decompose(~occ.occupied, occ.geometry), start, goal, p.planning)


def _clearance_along(occ, path, ends, away):
    xy = np.asarray(path)[:, :2]
    far = np.all([np.hypot(xy[:, 0] - e[0], xy[:, 1] - e[1]) > away for e in ends], axis=0)
    i, j = occ.geometry.world_to_index(xy[far])
    return float(occ.clearance_m[i, j].min())


def test_roomier_route_passes_a_corner_with_the_comfort_clearance_and_keeps_the_plan():
    """The shortest route grazes a box at the robot radius; the roomier one keeps radius + comfort
    from it over the whole route beyond the exempt disks around its ends, and reaches the same target."""
    from pipeline.explore import roomier_route
    occ, p = _box_occupancy([(2.8, 3.2, 1.2, 1.6)])
    r, c, res = p.planning.robot_radius_m, 0.1, occ.geometry.resolution_m
    start, goal = (0.5, 1.0, 0.0), (5.5, 1.0)
    base = _plan(occ, p, start, goal)
    assert base.status == "reached"
    assert _clearance_along(occ, base.path, (start, goal), 2 * c) < r + 0.5 * c     # it grazes the box
    room, dec = roomier_route(base, occ, start, robot_radius_m=r, margin_m=0.0, comfort_m=c, max_detour=0.25,
                              planning=p.planning)
    assert dec is not None and room is not base
    assert room.status == base.status and room.target == base.target and room.goal == base.goal
    assert np.allclose(room.path[-1, :2], goal, atol=1e-6)
    assert _clearance_along(occ, room.path, (start, goal), 2 * c) >= r + c - res
    assert base.length_m < room.length_m <= 1.25 * base.length_m
    i, j = occ.geometry.world_to_index(room.path[:, :2])
    assert not occ.occupied[i, j].any()
    assert "more clearance" in room.reason


def test_roomier_route_falls_back_to_the_plan_in_a_gap_too_narrow_for_the_comfort():
    """A 0.7 m gap leaves the centre about 0.2 m of room at the robot radius and none at radius + 0.1 m:
    the plan comes back unchanged."""
    from pipeline.explore import roomier_route
    occ, p = _box_occupancy([(2.8, 3.2, 0.0, 1.6), (2.8, 3.2, 2.3, 4.0)])     # wall across, gap y 1.6-2.3
    r = p.planning.robot_radius_m
    start, goal = (0.8, 1.95, 0.0), (5.2, 1.95)
    base = _plan(occ, p, start, goal)
    assert base.status == "reached"
    room, dec = roomier_route(base, occ, start, robot_radius_m=r, margin_m=0.0, comfort_m=0.1, max_detour=0.25,
                              planning=p.planning)
    assert room is base and dec is None
    off, dec = roomier_route(base, occ, start, robot_radius_m=r, margin_m=0.0, comfort_m=0.0, max_detour=0.25,
                             planning=p.planning)
    assert off is base and dec is None


def test_the_loop_drives_a_gap_too_narrow_for_the_full_comfort_near_its_middle_with_half_of_it():
    """A gap between two boxes whose raw cells end at y = 1.625 and start at 2.475 (the lower box's flat
    top is a step: the ground cells beside it are raw too): its middle, y = 2.05, has 0.40 m of
    clearance, less than r + safety margin + comfort (0.25 + 0.08 + 0.1 m) but more than with half the
    comfort (0.38 m).  The planner's route keeps to one side of the gap; the loop's route passes within
    0.05 m of the middle, where roomier_route with the full comfort alone gives the plan back (kerb
    seed 42: a ramp 0.9 m wide driven 0.08 m off its middle, 4 ground-truth collision steps)."""
    from types import SimpleNamespace
    from pipeline.explore import roomier_route
    occ, p = _box_occupancy([(2.8, 3.2, 0.0, 1.6), (2.8, 3.2, 2.45, 4.0)])
    ep = p.explore
    start, goal = (0.8, 1.75, 0.0), (5.2, 1.75)
    base = _plan(occ, p, start, goal)
    assert base.status == "reached"

    def y_in_gap(path):
        xy = np.asarray(path)[:, :2]
        return xy[(xy[:, 0] > 2.8) & (xy[:, 0] < 3.2), 1]

    assert np.abs(y_in_gap(base.path) - 2.05).min() > 0.1                 # it keeps to one side
    full, dec = roomier_route(base, occ, start, robot_radius_m=p.planning.robot_radius_m, margin_m=ep.safety_margin_m,
                              comfort_m=ep.comfort_m, max_detour=ep.comfort_max_detour, planning=p.planning)
    assert full is base and dec is None
    ex = Explorer(_enclosed_world(), goal, p)
    ex.pose = start
    prod = SimpleNamespace(occupancy=occ, route_decomposition=None)
    room = ex._roomier(base, prod)
    assert room is not base and prod.route_decomposition is not None
    assert np.abs(y_in_gap(room.path) - 2.05).max() <= 0.05
    assert "keeping 0.05 m more clearance" in room.reason
    assert np.allclose(room.path[-1, :2], goal, atol=1e-6)
    i, j = occ.geometry.world_to_index(room.path[:, :2])
    assert not occ.occupied[i, j].any()


def test_a_hemmed_goal_no_look_came_close_to_gets_one_drive_to_its_nearest_reachable_point():
    """Known answers for Explorer._toward_close_look on 0.3 m boxes (5 cm cells, the radius-inflated grid),
    the goal on the box: x 2.8-3.2, y 1.2-1.6 m, goal (3.0, 1.4): the reachable cells come within 0.526 m
    of it, within sight distance + radius less 0.1 m (0.65 m).  Hemmed with no look since: an auxiliary
    path to within 0.65 m of the goal, clear of occupied cells, offered again while it is driven; not once
    a look came from within 0.75 m, nor a second time after its cycles were used up, nor when the goal is
    not hemmed, nor on a larger box (x 2.6-3.4, y 0.6-2.2), whose reachable cells come within 0.725 m.
    Where a look from some reachable cell within 0.65 m counts for _goal_hemmed (a goal beside the box),
    the path ends at such a cell (checked against a brute force over the cells), the roomier route keeps
    it, and once there the path has zero length."""
    from types import SimpleNamespace
    from pipeline.decomposition import decompose

    def setting(boxes, goal):
        occ, p = _box_occupancy(boxes)
        prod = SimpleNamespace(occupancy=occ, decomposition=decompose(~occ.occupied, occ.geometry))
        ii, jj = np.nonzero(occ.reachable)
        xy = occ.geometry.index_to_world(ii, jj)
        return occ, p, prod, float(np.hypot(xy[:, 0] - goal[0], xy[:, 1] - goal[1]).min())

    goal, start = (3.0, 1.4), (0.5, 1.0, 0.0)
    occ, p, prod, d_near = setting([(2.8, 3.2, 1.2, 1.6)], goal)
    assert d_near == pytest.approx(0.5256, abs=1e-3)
    base = _plan(occ, p, start, goal)
    assert base.status == "no_path"

    def explorer(hemmed_since=5, cycle=6, at=None):
        ex = Explorer(_enclosed_world(), at or goal, p)
        ex.pose, ex._hemmed_since, ex.cycle = start, hemmed_since, cycle
        return ex

    def counting_places(occ, at):
        """Brute force: the reachable cells within 0.65 m of ``at`` from which a look toward it has most
        of the hemming cells in view with no measured obstacle on the line."""
        from pipeline.explore import _in_view, _line_clear, _mapped_obstacles
        e = explorer(at=at)
        cxy = e._hemming_cells(occ, _mapped_obstacles(occ, True))
        known = _mapped_obstacles(occ, False)
        band = p.planning.robot_radius_m + p.explore.safety_margin_m + max(p.explore.unknown_margin_m,
                                                                            p.explore.comfort_m)
        out = []
        for i, j in zip(*np.nonzero(occ.reachable)):
            x, y = occ.geometry.index_to_world(np.array([i]), np.array([j]))[0]
            d = math.hypot(x - at[0], y - at[1])
            if d > 0.65:
                continue
            yaw = math.atan2(at[1] - y, at[0] - x)
            if _in_view(e.camera, e.T_body_camera, (x, y, yaw), cxy).mean() >= 0.5 \
                    and _line_clear(occ.geometry, known, (x, y), at, p.planning.robot_radius_m):
                out.append((not occ.clearance_m[i, j] > band, d, float(x), float(y)))   # roomy first, then nearest
        return [(x, y) for _, _, x, y in sorted(out)]

    assert explorer(None)._toward_close_look(base, prod) is None
    ex = explorer()
    close = ex._toward_close_look(base, prod)
    assert close is not None and close.status == "auxiliary" and "to look at it from close by" in close.reason
    end = close.path[-1, :2]
    assert d_near - 1e-6 <= math.hypot(end[0] - goal[0], end[1] - goal[1]) <= 0.65
    i, j = occ.geometry.world_to_index(close.path[:, :2])
    assert not occ.occupied[i, j].any()
    # the goal is on the (well-measured) box, so from no reachable cell within 0.65 m does a look count
    # for _goal_hemmed (the box lies on every line to it): the place is the stand-off point or the
    # nearest reachable one, whichever the planner reaches
    assert counting_places(occ, goal) == []
    assert min(math.hypot(end[0] - q[0], end[1] - q[1])
               for q in (ex._stand_off(occ, ex._nearest_reachable(occ)), ex._nearest_reachable(occ))) <= 0.05
    ex.cycle = 7
    again = ex._toward_close_look(base, prod)                      # being driven: offered again
    assert again is not None and np.allclose(again.target, close.target)
    ex._look_log.append((3.0, 2.1, -math.pi / 2, 7))               # looked from 0.70 m
    ex.cycle = 8
    assert ex._toward_close_look(base, prod) is None
    late = explorer()
    assert late._toward_close_look(base, prod) is not None
    late.cycle = late._close_look_at[2] + 1                        # its cycles used up, no look made
    assert late._toward_close_look(base, prod) is None
    # the goal 0.15 m beside the box (the nearest reachable cell 0.18 m from it): from there the box lies
    # in the camera's blind zone; the place is a cell from which the look counts (0.43 m north of it)
    beside = (3.0, 1.75)
    ok = counting_places(occ, beside)
    assert ok
    eb = explorer(at=beside)
    cb = eb._toward_close_look(base, prod)
    assert cb is not None
    end_b = tuple(cb.path[-1, :2])
    assert np.allclose(cb.target, ok[0]) and np.allclose(end_b, ok[0], atol=0.05)    # the best of them
    assert math.hypot(end_b[0] - beside[0], end_b[1] - beside[1]) > 0.3
    stand = explorer(at=beside)                                    # standing there: a zero-length path
    stand.pose = (end_b[0], end_b[1], 0.0)
    here = stand._toward_close_look(base, prod)
    assert here is not None and len(here.path) == 1 and len(here.via_points) == 0 and here.length_m == 0.0
    assert np.allclose(here.target, end_b)
    stand._adopt(here)
    stand._goal_on_obstacle = lambda o, emap: None                # (this test's map has no elevation layer)
    assert stand._decide(here, SimpleNamespace(occupancy=occ, emap=None))[0].startswith("at the close-look place")
    x, y, h, _ = stand._look_log[-1]                               # it looked toward the goal from there
    assert math.hypot(x - end_b[0], y - end_b[1]) < 0.01
    assert abs(math.remainder(h - math.atan2(beside[1] - y, beside[0] - x), 2 * math.pi)) < math.radians(3)
    # the loop's roomier route moves an auxiliary point 0.3 m south of the box out of the band beside it, but
    # not the place of a close look
    inner = (3.0, 0.85)
    aux = dataclasses.replace(_plan(occ, p, start, inner), status="auxiliary")
    free = explorer(at=beside)
    moved = free._roomier(aux, SimpleNamespace(occupancy=occ, route_decomposition=None))
    assert not np.allclose(moved.target, inner)
    free._close_look_at = (inner, 0, 99, inner, False)
    kept = free._roomier(aux, SimpleNamespace(occupancy=occ, route_decomposition=None))
    assert np.allclose(kept.target, inner)
    big, p2, prod2, d_big = setting([(2.6, 3.4, 0.6, 2.2)], goal)
    assert d_big == pytest.approx(0.7254, abs=1e-3)
    ex2 = Explorer(_enclosed_world(), goal, p2)
    ex2.pose, ex2._hemmed_since, ex2.cycle = start, 5, 6
    assert ex2._toward_close_look(_plan(big, p2, start, goal), prod2) is None


def test_roomier_route_moves_an_auxiliary_point_out_of_the_band_beside_an_obstacle():
    """An auxiliary point at the robot radius from a box moves (at most 1.5 comfort) to where it has the
    comfort clearance, and the route ends there; a goal at the same place does not move."""
    from pipeline.explore import roomier_route
    occ, p = _box_occupancy([(2.8, 3.2, 1.2, 1.6)])
    r, c = p.planning.robot_radius_m, 0.1
    start, tgt = (0.5, 1.0, 0.0), (3.0, 0.85)                          # 0.30 m from the box's mapped cells
    i, j = occ.geometry.world_to_index(np.array(tgt))
    assert r < occ.clearance_m[i, j] < r + c
    reached = _plan(occ, p, start, tgt)
    assert reached.status == "reached"
    aux = dataclasses.replace(reached, status="auxiliary", auxiliary_point=tgt)
    room, dec = roomier_route(aux, occ, start, robot_radius_m=r, margin_m=0.0, comfort_m=c, max_detour=0.25,
                              planning=p.planning)
    assert dec is not None and room.status == "auxiliary"
    moved = np.asarray(room.target)
    assert 0 < np.hypot(*(moved - tgt)) <= 1.5 * c + 1e-9
    i, j = occ.geometry.world_to_index(moved)
    assert occ.clearance_m[i, j] > r + c
    assert np.allclose(room.path[-1, :2], moved) and tuple(room.auxiliary_point) == tuple(room.target)
    goal, _ = roomier_route(reached, occ, start, robot_radius_m=r, margin_m=0.0, comfort_m=c, max_detour=0.25,
                            planning=p.planning)
    assert goal.target == reached.target


@pytest.mark.parametrize("scenario, seed, camera", [
    # the shortest route up the 7 deg ramp and round the kerb's corner grazed the side step at the
    # plain margin (14 ground-truth collision steps: the footprint within 0.05 m of a 0.1 m step);
    # the roomier route keeps clear
    ("kerb", 301, None),
    # the cells holding the feet of the walls beside the gap are refitted to their ground, slightly
    # below their neighbours by noise; counted as lowered cells they took the unknown margin on both
    # sides, closed the gap and the run ran out of cycles
    ("passage", 53, HALF),
    # the goal's own cell was cut off by a sliver of margin, ground 0.06 m from it reachable: the loop
    # toured frontiers for 40 cycles (17.56 m for a 6.37 m route)
    ("hidden_goal", 203, None),
], ids=["ramp-side-step", "walls-feet-in-a-gap", "goal-cell-cut-off"])
def test_closed_loop_runs_that_failed_arrive_clean(scenario, seed, camera):
    """Full closed loop with stereo, as scripts/bench_explore.py (``--camera-scale 0.5`` for HALF)."""
    ex = Explorer(make_world(scenario, seed), None, Params(), seed=seed, camera=camera)
    ex.run()
    s = ex.summary()
    assert s["status"] == "reached", s["reason"]
    assert s["collisions"] == 0, ex.collision_steps[:3]
    assert s["distance_m"] <= 1.3 * s["shortest_m"]


def _capture_yaws(ex) -> np.ndarray:
    R = np.array([c.T_world_body for c in ex.captures])
    return np.arctan2(R[:, 1, 0], R[:, 0, 0])


def test_a_goal_behind_the_start_is_reached_after_looking_toward_it():
    """The rover starts facing away from its goal (field, seed 0, turned by pi): it must turn in place
    to see toward the goal.  Each in-place look captures three views ``explore.look_scan_deg`` apart,
    so what it shows is seen in agreeing independent frames; with one capture per look every cell
    looked at was poorly measured (one frame), which the planner treats as occupied, and the run
    ended ``no_path`` 0.96 m from the start (measured before the look scan)."""
    world = dataclasses.replace(make_world("field", 0), start_pose=(0.0, 0.0, math.pi))
    ex = Explorer(world, None, Params(), seed=0, camera=HALF)
    ex.run()
    s = ex.summary()
    assert s["status"] == "reached", s["reason"]
    assert s["collisions"] == 0, ex.collision_steps[:3]
    assert s["distance_m"] <= 1.3 * s["shortest_m"]
    # the first look toward the goal was a scan: three captures at one position, 5 deg apart
    yaw = _capture_yaws(ex)
    xy = np.array([c.T_world_body[:2, 3] for c in ex.captures])
    d = np.degrees(np.abs(np.angle(np.exp(1j * (yaw[4:6] - yaw[3])))))
    assert np.allclose(xy[3:6], xy[3], atol=1e-6)
    assert np.allclose(d, Params().explore.look_scan_deg, atol=1.0)


def test_a_look_scans_three_views_and_without_it_captures_one():
    """After ``_look`` the next cycle captures at the look heading and ``look_scan_deg`` to either side
    (like the cold start's scan); a plain turn, or ``look_scan_deg = 0``, gives one capture; a look the
    same way from the same place again (a retry) scans one ``look_scan_deg`` wider, so that it adds new
    views, not the same frames again (which make no cell surer)."""
    for deg, n_new in ((5.0, 3), (0.0, 1)):
        p = Params.load(None, [f"explore.look_scan_deg={deg}"])
        ex = Explorer(_enclosed_world(), (3.0, 0.0), p, camera=HALF, perception="truth")
        it = ex.step()
        next(it)                               # cycle 1: the start scan (three captures)
        assert len(ex.captures) == 3
        ex._tracker = None
        ex._scan_next = False                  # (cycle 1 may itself have ended in a look)
        ex._turn_to(-0.8)                      # a plain turn: one capture
        n0 = len(ex.captures)
        next(it)
        assert len(ex.captures) - n0 == 1      # a cycle captures only at its start (its action does not)
        ex._tracker = None
        ex._look(1.0)
        n0 = len(ex.captures)
        next(it)
        new = _capture_yaws(ex)[n0:]
        assert len(new) == n_new
        want = [1.0, 1.0 + math.radians(deg), 1.0 - math.radians(deg)][:n_new]
        assert np.allclose(new, want, atol=math.radians(1.0)), np.degrees(new)
        if deg:
            sx, sy, syaw = ex._last_scan       # where and along what the scan looked
            assert abs(syaw - 1.0) < math.radians(1.0)
            ex.pose = (sx, sy, ex.pose[2])     # (the cycle's action may have driven on) back there
            ex._tracker = None
            y1 = 1.0 + math.radians(0.6 * deg)   # the same look again (within look_scan_deg), from the same place
            ex._look(y1)                       # a wider scan
            assert ex._scan_next and ex._scan_widen == 1
            n0 = len(ex.captures)
            next(it)
            new = _capture_yaws(ex)[n0:]
            c = new[0]                         # (the turn stops within its tolerance of y1)
            assert abs(c - y1) < math.radians(2.0)
            want = [c, c + math.radians(2 * deg), c - math.radians(2 * deg)]
            assert np.allclose(new, want, atol=math.radians(1.0)), np.degrees(new)
            assert abs(ex._last_scan[2] - 1.0) < math.radians(0.2 * deg)   # (still the first scan's centre)
            for k in (2, 3):                   # two more retries, each wider
                ex.pose = (sx, sy, ex.pose[2])
                ex._look(1.0)
                assert ex._scan_next and ex._scan_widen == k
            ex._look(1.0)                      # then no scan: its side views would repeat
            assert not ex._scan_next
            ex._look(1.0 + math.radians(3 * deg))
            assert ex._scan_next and ex._scan_widen == 0   # another heading: a plain scan
        it.close()


def test_a_wide_look_scan_is_not_widened_past_its_side_limit():
    """At look_scan_deg = 90 the widened side views wrapped round onto each other and onto the first scan's
    (review): a retry then captures once.  At 20 deg one wider retry fits within 60 deg."""
    for deg, widen in ((90.0, 0), (30.0, 1), (20.0, 2), (5.0, 3)):
        p = Params.load(None, [f"explore.look_scan_deg={deg}"])
        ex = Explorer(_enclosed_world(), (3.0, 0.0), p, camera=HALF, perception="truth")
        ex._last_scan = (ex.pose[0], ex.pose[1], 1.0)
        n = 0
        for _ in range(5):
            ex._look(1.0)
            n += ex._scan_next
        assert n == widen and ex._scan_widen == widen, deg


def test_a_goal_cut_off_by_a_sliver_of_margin_is_reached_within_the_arrival_tolerance():
    """A goal 0.06 m inside a box's radius margin has no path, but free ground within the arrival
    tolerance of it does: the loop plans there (status reached) instead of touring frontiers; a goal
    farther inside keeps the planner's no_path."""
    from types import SimpleNamespace
    from pipeline.decomposition import decompose
    occ, p = _box_occupancy([(2.8, 3.2, 1.2, 1.6)])
    dec = decompose(~occ.occupied, occ.geometry)
    prod = SimpleNamespace(occupancy=occ, decomposition=dec)
    ex = Explorer(_enclosed_world(), (3.0, 0.0), p)
    ex.pose = (0.5, 1.0, 0.0)
    r = p.planning.robot_radius_m
    for gap, ok in ((0.06, True), (0.2, False)):
        goal = (3.0, 1.15 - r + gap)                        # the box's mapped cells start at y = 1.15
        ex.goal = goal
        plan = _plan(occ, p, ex.pose, goal)
        assert plan.status == "no_path"
        got = ex._within_tolerance(plan, prod)
        if not ok:
            assert got is plan
            continue
        assert got.status == "reached" and tuple(got.goal) == goal
        end = got.path[-1, :2]
        assert np.hypot(*(end - goal)) <= p.explore.goal_tolerance_m - 0.05
        i, j = occ.geometry.world_to_index(got.path[:, :2])
        assert not occ.occupied[i, j].any()
        assert "within the arrival tolerance" in got.reason


def test_an_explore_camera_too_small_for_the_search_range_names_explore_camera_scale(tmp_path):
    """The error named only stereo.num_disparities, not the explore.camera_scale that made 64 px images."""
    r = _run("explore", "field", "--goal", "2", "0", "--out", str(tmp_path / "o"), "--quiet",
             "--set", "explore.camera_scale=0.1")
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert "128 px does not fit an image 64 px wide" in r.stderr and "explore.camera_scale = 0.1" in r.stderr
    assert not (tmp_path / "o").exists()


def test_a_radius_whose_safety_margin_passes_the_planner_s_limit_names_both_keys():
    """The loop plans with robot_radius_m + safety_margin_m: beyond planning.robot_radius_m's largest value
    (5 m) the refusal names the two keys the user set, not a value of its own (review)."""
    p = Params().set("planning", "robot_radius_m", 4.95)
    with pytest.raises(InputError, match=r"^explore: planning\.robot_radius_m \+ explore\.safety_margin_m: "
                                         r"4\.95 \+ 0\.08 m: must be at most 5\.0"):
        Explorer(_enclosed_world(), None, p, camera=HALF, seed=0, perception="truth")


def test_the_approach_to_an_unreachable_goal_stands_off_the_margin_where_there_is_room():
    """With no path, the rover approaches the reachable point nearest the goal and looks from there; that
    point lies at the plan's margin from what the map could not resolve toward the goal (a ditch's rim:
    QA, field seed 3, a goal on the floor: the rover stood 6 cm over the true rim and turned in place,
    161 collision steps).  Known answers on a wall of raw-occupied cells at x >= 2 m (5 cm cells): the
    nearest reachable point (clearance > 0.33 m) is the cell centred at x = 1.675 m; the stand-off keeps
    unknown_margin_m (0.2 m) more, the nearest cell with clearance > 0.53 m: x = 1.475 m; with no such
    cell within sight_distance_m it stays where it was."""
    from types import SimpleNamespace
    from pipeline.grid import distance_to
    g = GridGeometry((0.0, -1.0), 0.05, (40, 60))                     # x 0..3, y -1..1
    raw = np.zeros(g.shape, bool)
    raw[:, 40:] = True                                                 # x >= 2.0
    clr = distance_to(raw) * g.resolution_m
    p = Params()
    r = p.planning.robot_radius_m + p.explore.safety_margin_m
    occ = SimpleNamespace(geometry=g, reachable=clr > r, clearance_m=clr, occupied=~(clr > r))
    ex = SimpleNamespace(params=p, goal=(2.5, 0.025))
    near = Explorer._nearest_reachable(ex, occ)
    assert near == pytest.approx((1.675, 0.025))
    assert Explorer._stand_off(ex, occ, near) == pytest.approx((1.475, 0.025))
    narrow = SimpleNamespace(geometry=g, reachable=occ.reachable, clearance_m=np.minimum(clr, 0.5),
                             occupied=occ.occupied)                    # nowhere 0.53 m of room
    assert Explorer._stand_off(ex, narrow, near) == near
