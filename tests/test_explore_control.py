"""Known-answer tests of the rover's motion pieces and the ground-truth checks.

Unicycle arcs against closed forms, pure pursuit on straight and L-shaped
paths, footprint clearance against hand-computed distances, the ground-truth
untraversable mask on synthetic heightfields, and the 16-connected shortest
path against Euclidean lengths.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.control import ClearanceMap, PurePursuit, turn_command, unicycle_step, wrap_angle
from pipeline.explore import ground_truth_untraversable, shortest_path_length
from pipeline.grid import GridGeometry


def test_unicycle_straight_and_arc():
    p = unicycle_step((1.0, 2.0, 0.0), 0.4, 0.0, 0.5, max_v=1, max_w=1)
    assert p == pytest.approx((1.2, 2.0, 0.0))
    # quarter circle of radius 1: v = 1, w = 1 for pi/2 seconds -> (1, 1, pi/2)
    pose = (0.0, 0.0, 0.0)
    n = 100
    for _ in range(n):
        pose = unicycle_step(pose, 1.0, 1.0, (math.pi / 2) / n, max_v=2, max_w=2)
    assert pose == pytest.approx((1.0, 1.0, math.pi / 2), abs=1e-9)


def test_unicycle_speed_limits():
    p = unicycle_step((0, 0, 0), 5.0, 0.0, 1.0, max_v=0.4, max_w=1)
    assert p[0] == pytest.approx(0.4)
    p = unicycle_step((0, 0, 0), 0.0, -9.0, 1.0, max_v=0.4, max_w=1)
    assert p == pytest.approx((0, 0, -1.0))


def test_wrap_and_turn_command():
    assert float(wrap_angle(3 * math.pi / 2)) == pytest.approx(-math.pi / 2)
    w, done = turn_command(0.0, math.radians(170), max_w=1.0, dt=0.1)
    assert w == 1.0 and not done
    w, done = turn_command(0.0, math.radians(-0.5), max_w=1.0, dt=0.1)
    assert done and w == 0.0
    w, _ = turn_command(0.0, math.radians(-3), max_w=1.0, dt=0.1)  # no overshoot within a step
    assert w == pytest.approx(math.radians(-3) / 0.1)


def _drive(path, pose, steps=2000, dt=0.1, max_v=0.4, max_w=1.0):
    tr = PurePursuit(path, lookahead_m=0.3, max_v=max_v, max_w=max_w, goal_tolerance_m=0.05, dt=dt)
    traj = [pose]
    for _ in range(steps):
        c = tr.command(pose)
        if c.done:
            break
        assert abs(c.v) <= max_v + 1e-12 and abs(c.w) <= max_w + 1e-12
        pose = unicycle_step(pose, c.v, c.w, dt, max_v=max_v, max_w=max_w)
        traj.append(pose)
    return np.array(traj), c


def test_pure_pursuit_straight_line_converges():
    xs = np.arange(0, 3.0001, 0.05)
    path = np.column_stack([xs, np.zeros_like(xs)])
    traj, c = _drive(path, (0.0, 0.2, 0.0))
    assert c.done
    assert np.hypot(traj[-1, 0] - 3.0, traj[-1, 1]) <= 0.05
    assert np.abs(traj[len(traj) // 2:, 1]).max() < 0.03  # settled on the line
    # driving 3 m at <= 0.4 m/s takes at least 7.5 s
    assert len(traj) - 1 >= 75


def test_pure_pursuit_turns_in_place_when_facing_away():
    xs = np.arange(0, 2.0001, 0.05)
    path = np.column_stack([xs, np.zeros_like(xs)])
    tr = PurePursuit(path, lookahead_m=0.3, max_v=0.4, max_w=1.0)
    c = tr.command((0.0, 0.0, math.pi))  # facing backwards
    assert c.turning_in_place and c.v == 0.0 and abs(c.w) == 1.0
    traj, c = _drive(path, (0.0, 0.0, math.pi))
    assert c.done
    # the in-place turn keeps the rover near the start instead of a wide loop
    assert np.abs(traj[:, 1]).max() < 0.1
    assert traj[:, 0].min() > -0.1


def test_a_planned_in_place_turn_is_turned_in_place_before_the_rover_drives_on():
    """The planner turns the path in place where the first leg points 45 deg or more from the heading; the
    tracker's own threshold is 50 deg, so a 46 deg turn was arced instead, 0.08 m off the checked path and
    into an obstacle's margin (QA, field seed 3).  Known answers: a path north from the origin after a
    planned turn from 0.8 rad, and a sharp corner turned in place: the rover turns without moving (v = 0
    until within 2 deg) and stays within 1 cm of the path; a path without yaws is tracked as before."""
    ys = np.arange(0, 1.5001, 0.03)
    north = np.column_stack([np.zeros_like(ys), ys, np.full_like(ys, math.pi / 2)])
    path = np.vstack([[0.0, 0.0, 0.8], north])                        # (the planner's in-place turn)
    tr = PurePursuit(path, lookahead_m=0.3, max_v=0.4, max_w=1.0, turn_in_place_rad=math.radians(50))
    pose, cmds = (0.0, 0.0, 0.8), []
    for _ in range(400):
        c = tr.command(pose)
        if c.done:
            break
        cmds.append(c)
        pose = unicycle_step(pose, c.v, c.w, 0.1, max_v=0.4, max_w=1.0)
        if c.v == 0.0:
            assert pose[:2] == (0.0, 0.0)
    assert c.done and abs(pose[1] - 1.5) <= 0.05
    first_move = next(k for k, c in enumerate(cmds) if c.v > 0)
    assert first_move >= 1 and all(c.turning_in_place for c in cmds[:first_move])
    traj, _ = _drive(path, (0.0, 0.0, 0.8))
    assert np.abs(traj[:, 0]).max() < 0.01                           # was 0.08 m, arcing from 0.8 rad
    # a corner of 120 deg the planner turns in place: arrive, turn, leave along the next leg
    a = np.linspace(0.0, 1.0, 34)                                    # (both legs hold the corner)
    leg2 = np.column_stack([1.0 + a * math.cos(2.1), a * math.sin(2.1), np.full_like(a, 2.1)])
    corner = np.vstack([np.column_stack([a, 0 * a, 0 * a]), leg2])
    traj, c = _drive(corner, (0.0, 0.0, 0.0))
    assert c.done
    d = np.min(np.linalg.norm(traj[:, None, :2] - corner[None, :, :2], axis=2), axis=1)
    assert d.max() < 0.06
    # a U-turn the planner turns in place, the rover starting 4 cm off the path: the nearest sample must
    # not jump past the turn (review: it did, and the rover turned back 0.52 m before the corner)
    a = np.linspace(0.0, 1.0, 34)
    back = np.column_stack([1.0 - a, 0.02 * a, np.full_like(a, math.pi)])
    uturn = np.vstack([np.column_stack([a, 0 * a, 0 * a]), back])
    traj, c = _drive(uturn, (0.0, 0.04, 0.0))
    assert c.done and traj[:, 0].max() > 0.95                          # it went to the corner
    # no yaws: no planned turn, pure pursuit arcs from the heading as before
    traj, _ = _drive(path[:, :2], (0.0, 0.0, 0.8))
    assert np.abs(traj[:, 0]).max() > 0.03


def test_pure_pursuit_l_path_stays_close():
    a = np.arange(0, 2.0001, 0.05)
    path = np.concatenate([np.column_stack([a, 0 * a]), np.column_stack([2 + 0 * a[1:], a[1:]])])
    traj, c = _drive(path, (0.0, 0.0, 0.0))
    assert c.done and np.hypot(traj[-1, 0] - 2, traj[-1, 1] - 2) <= 0.05
    # corner cutting is bounded by the look-ahead: distance from path < 0.15 m
    d = np.min(np.linalg.norm(traj[:, None, :2] - path[None], axis=2), axis=1)
    assert d.max() < 0.15


def test_clearance_map_known_distances():
    g = GridGeometry((0.0, 0.0), 0.1, (50, 50))
    blocked = np.zeros(g.shape, bool)
    blocked[25, 25] = True  # cell centre (2.55, 2.55)
    cm = ClearanceMap(blocked, g)
    c = cm.clearance([[2.55, 2.55], [2.55 + 0.5, 2.55], [2.55 + 0.3, 2.55 + 0.4]])
    assert c == pytest.approx([0.0, 0.5, 0.5])
    assert cm.collides([[2.95, 2.55]], 0.5).tolist() == [True]  # 0.4 m away
    assert cm.collides([[3.15, 2.55]], 0.5).tolist() == [False]  # 0.6 m away
    # outside the grid counts as blocked
    assert cm.collides([[-1.0, 0.0]], 0.1).tolist() == [True]
    assert ClearanceMap(blocked, g, outside_blocked=False).collides([[-1.0, 0.0]], 0.1).tolist() == [False]
    # and a footprint overhanging the edge overlaps it: the first cell centre beyond is (j + 1) cells away
    near_edge = [[0.05, 2.55], [0.15, 2.55], [2.55, 4.95], [0.05, 0.05]]
    assert cm.clearance(near_edge) == pytest.approx([0.1, 0.2, 0.1, 0.1])
    assert cm.collides(near_edge, 0.15).tolist() == [True, False, True, True]
    assert ClearanceMap(blocked, g, outside_blocked=False).collides(near_edge, 0.15).tolist() == [False] * 4
    assert ClearanceMap(np.zeros(g.shape, bool), g).clearance([[2.55, 2.55]]) == pytest.approx([2.5])   # to 5.05


def test_a_footprint_at_exactly_the_clearance_limit_does_not_collide():
    """13 cells of 0.02 m are 0.26 m, a 0.25 m radius plus half a cell: not an overlap.  In float32 the
    distance was 0.2599999905 and the judge counted such runs as colliding (kerb seed 3 started turned
    by -90 deg at 320x240; field seed 0 with truth perception at a ditch's end)."""
    g = GridGeometry((0.0, 0.0), 0.02, (60, 60))
    blocked = np.zeros(g.shape, bool)
    blocked[30, 10] = True
    cm = ClearanceMap(blocked, g)
    at = [[(10 + 13 + 0.5) * 0.02, 30.5 * 0.02], [(10 + 5 + 0.5) * 0.02, (30 + 12 + 0.5) * 0.02]]   # 13 = |(5, 12)|
    nearer = [[(10 + 12 + 0.5) * 0.02, 30.5 * 0.02]]
    assert cm.clearance(at).tolist() == [0.26, 0.26]
    assert cm.collides(at, 0.25 + 0.5 * 0.02).tolist() == [False, False]
    assert cm.collides(nearer, 0.25 + 0.5 * 0.02).tolist() == [True]
    edge = [[12.5 * 0.02, 30.5 * 0.02]]            # 13 cells from the first centre beyond the left edge
    assert ClearanceMap(np.zeros(g.shape, bool), g).collides(edge, 0.25 + 0.5 * 0.02).tolist() == [False]
    # whatever the radius: 0.23 + 0.01 is 0.24000000000000002 in float64, 12 cells 0.24 (review)
    for cells in range(1, 25):
        r = (cells - 0.5) * 0.02
        at = [[(10 + cells + 0.5) * 0.02, 30.5 * 0.02]]
        assert cm.collides(at, r + 0.5 * 0.02).tolist() == [False], cells
        assert cm.collides(at, r + 0.5 * 0.02 + 1e-6).tolist() == [True], cells


def test_goals_the_rover_cannot_stand_on_at_the_world_s_edge_are_refused():
    from pipeline.errors import InputError
    from pipeline.explore import check_goal_in_world
    from pipeline.params import Params
    from pipeline.sim.world import make_world
    w = make_world("field", 0)
    x0, x1, y0, y1 = w.geometry.extent
    p = Params()
    assert check_goal_in_world(w, (x0 + 1.0, y0 + 1.0), p, "--goal") == (x0 + 1.0, y0 + 1.0)
    for xy in ((x0 + 0.1, 0.0), (1.0, y1 - 0.01), (x1 - 0.2, y0 + 2.0)):
        with pytest.raises(InputError, match="cannot stand there"):
            check_goal_in_world(w, xy, p, "--goal")
    with pytest.raises(InputError, match="outside the simulated world"):
        check_goal_in_world(w, (x1 + 1.0, 0.0), p, "--goal")


def test_ground_truth_untraversable_parts():
    r = 0.02
    g = GridGeometry((0.0, 0.0), r, (100, 300))  # 2 m x 6 m
    x, y = g.cell_centers()
    h = np.zeros(g.shape)
    # ramp 10 deg from x = 1 to 2 (climbable), then 30 deg from 3 to 4 (not)
    h += np.clip(x - 1, 0, 1) * math.tan(math.radians(10))
    h += np.clip(x - 3, 0, 1) * math.tan(math.radians(30))
    # kerb step of 0.15 m at x = 5
    h += np.where(x >= 5, 0.15, 0.0)
    obstacle = np.zeros(g.shape, bool)
    # a small rock (0.06 m, passable) and a box (0.3 m) on the flat start
    rock = (np.hypot(x - 0.3, y - 0.5) < 0.08)
    box = (np.abs(x - 0.5) < 0.1) & (np.abs(y - 1.5) < 0.1)
    h = h + 0.06 * rock + 0.3 * box
    obstacle |= rock | box
    un, parts = ground_truth_untraversable(h, g, obstacle, h_max_m=0.1, max_slope_deg=20,
                                           max_step_m=0.08, slope_window_m=0.2)
    def at(px, py):
        i, j = g.world_to_index(np.array([px, py]))
        return bool(un[i, j])
    assert at(0.5, 1.5) and parts["obstacle"][g.world_to_index(np.array([0.5, 1.5]))]
    assert not at(0.3, 0.5)          # small rock: passable
    assert not at(1.5, 1.0)          # 10 deg ramp
    assert at(3.5, 1.0) and not parts["step"][g.world_to_index(np.array([3.5, 1.0]))]
    assert at(5.0, 1.0)              # the kerb
    assert parts["step"][g.world_to_index(np.array([5.0, 1.0]))]
    assert not at(5.5, 1.0) and not at(2.5, 1.0)



@pytest.mark.parametrize("rise_m, judged", [(0.06, False), (0.075, False), (0.079, False), (0.085, True),
                                             (0.12, True)])
def test_a_step_the_rover_may_climb_is_no_slope_to_the_judge(rise_m, judged):
    """A lone step is untraversable when it exceeds max_step_m (0.08), whatever the slope the judge's
    0.2 m window smooths it into (0.075 m: 20.6 deg, over max_slope_deg = 20); long slopes of 21 deg
    and more stay untraversable, 19 deg does not."""
    r = 0.02
    g = GridGeometry((0.0, 0.0), r, (50, 300))  # 1 m x 6 m
    x, _ = g.cell_centers()
    ground = np.where(x >= 1.0, rise_m, 0.0)                                          # the step, at x = 1
    ground += np.clip(x - 2.5, 0, 1) * math.tan(math.radians(19))                     # x in [2.5, 3.5]
    ground += np.clip(x - 4.0, 0, 1) * math.tan(math.radians(21))                     # x in [4, 5]
    un, parts = ground_truth_untraversable(ground, g, None, h_max_m=0.1, max_slope_deg=20, max_step_m=0.08,
                                           slope_window_m=0.2)
    near_step = un[:, np.abs(x[0] - 1.0) < 0.3]
    assert near_step.any() == judged
    if judged:
        assert parts["step"][:, np.abs(x[0] - 1.0) < 0.05].any(axis=1).all()   # every row, at the edge
    assert not un[:, (x[0] > 2.7) & (x[0] < 3.3)].any()                             # 19 deg
    assert parts["slope"][:, (x[0] > 4.2) & (x[0] < 4.8)].all()                      # 21 deg
    assert not un[:, (x[0] > 1.5) & (x[0] < 2.3)].any() and not un[:, x[0] > 5.3].any()


def test_short_steep_rises_beyond_one_step_stay_slopes_to_the_judge():
    """What the step exemption must not free: a 45 deg ramp rising 0.10 m over 0.10 m, and a 0.15 m
    wall built of two 0.075 m one-cell steps (each under max_step_m, so the step test alone misses it)."""
    r = 0.02
    g = GridGeometry((0.0, 0.0), r, (50, 200))  # 1 m x 4 m
    x, _ = g.cell_centers()
    ground = np.clip((x - 1.0) / 0.10, 0, 1) * 0.10                                  # ramp, x in [1, 1.1]
    ground += np.where(x >= 2.5, 0.075, 0.0) + np.where(x >= 2.5 + r, 0.075, 0.0)    # two steps at 2.5
    un, parts = ground_truth_untraversable(ground, g, None, h_max_m=0.1, max_slope_deg=20, max_step_m=0.08,
                                           slope_window_m=0.2)
    assert not parts["step"].any()
    assert parts["slope"][:, np.abs(x[0] - 1.05) < 0.03].all()
    assert parts["slope"][:, np.abs(x[0] - 2.51) < 0.03].all()
    assert not un[:, (x[0] > 0.2) & (x[0] < 0.7)].any() and not un[:, (x[0] > 1.6) & (x[0] < 2.0)].any()


@pytest.mark.parametrize("cell_size_m", [0.2, 0.4, 0.1])
def test_ground_truth_judge_does_not_depend_on_the_chessboard_cell(cell_size_m):
    """The rover's limits decide what a collision is; the map's cell size does not.

    A 30 deg ramp rising 0.12 m over 0.21 m (the kerb world's steep ramp) is
    steeper than max_slope_deg = 20 whatever ``terrain.cell_size_m`` the rover maps
    with (a 0.4 m window smoothed it to 17 deg and the judge let the rover climb it);
    flat ground and a 10 deg ramp stay traversable.
    """
    from types import SimpleNamespace

    from pipeline.explore import GroundTruthSafety, GT_SLOPE_WINDOW_M
    from pipeline.params import Params

    r = 0.02
    g = GridGeometry((0.0, 0.0), r, (100, 250))  # 2 m x 5 m
    x, _ = g.cell_centers()
    run = 0.12 / math.tan(math.radians(30))
    ground = np.clip((x - 1.0) / run, 0, 1) * 0.12                                  # steep, x in [1, 1.21]
    ground += np.clip(x - 3.0, 0, 1) * math.tan(math.radians(10))                    # gentle, x in [3, 4]
    world = SimpleNamespace(height=ground, ground=ground, geometry=g, obstacle=np.zeros(g.shape, bool))
    p = Params.load(None, [f"terrain.cell_size_m={cell_size_m}"])
    un = GroundTruthSafety(world, p).untraversable
    ref, _ = ground_truth_untraversable(ground, g, None, h_max_m=0.1, max_slope_deg=20, max_step_m=0.08,
                                        slope_window_m=GT_SLOPE_WINDOW_M)

    def at(px):
        i, j = g.world_to_index(np.array([px, 1.0]))
        return bool(un[int(i), int(j)])

    assert at(1.0 + run / 2)                      # the 30 deg ramp
    assert not at(0.5) and not at(2.5) and not at(3.5) and not at(4.7)
    assert np.array_equal(un, ref)


def test_shortest_path_open_and_around_a_wall():
    g = GridGeometry((0.0, 0.0), 0.05, (80, 120))  # 4 m x 6 m
    free = np.ones(g.shape, bool)
    # open space: a diagonal of (5, 3) m is Euclidean (the 16-connected grid path alone was up to 2.7 %
    # longer, which made distance / shortest ratios look better than they were: QA)
    d = shortest_path_length(free, g, (0.5, 0.5), (5.5, 3.5))
    e = math.hypot(5.0, 3.0)
    assert d == pytest.approx(e, rel=1e-9)
    # a straight line along a knight direction is exact
    d = shortest_path_length(free, g, (0.525, 0.525), (0.525 + 2 * 0.05 * 20, 0.525 + 0.05 * 20))
    assert d == pytest.approx(math.hypot(2.0, 1.0), rel=1e-9)
    # a wall at x = 3 from y = 0 to 3.5 m: path goes around its top end (x=3, y=3.5)
    x, y = g.cell_centers()
    free &= ~((np.abs(x - 3.0) < 0.05) & (y < 3.5))
    d = shortest_path_length(free, g, (1.0, 1.0), (5.0, 1.0))
    corner = (3.0, 3.55)
    expect = math.dist((1.0, 1.0), corner) + math.dist(corner, (5.0, 1.0))
    assert expect * 0.99 <= d <= expect * 1.002
    # enclosed goal: no path
    free2 = np.ones(g.shape, bool)
    free2 &= ~((np.abs(np.hypot(x - 4, y - 2) - 0.6)) < 0.06)
    assert shortest_path_length(free2, g, (1.0, 1.0), (4.0, 2.0)) == math.inf


def test_bench_explore_compares_the_taut_shortest_path_with_the_grid_one(capsys):
    """`scripts/bench_explore.py --shortest-only`: no rover runs; the grid length is never below the taut one
    (the taut path is the grid path pulled straight) and the straight-line distance bounds both from below."""
    from script_helpers import load_script
    bench = load_script("bench_explore")
    assert bench.main(["--shortest-only", "--scenarios", "kerb", "--seeds", "1"]) == 0
    out = capsys.readouterr().out.splitlines()
    row = next(line.split() for line in out if line.startswith("kerb"))
    taut, grid = float(row[3]), float(row[4])
    w = __import__("pipeline.sim.world", fromlist=["make_world"]).make_world("kerb", 0)
    assert math.dist(w.start_pose[:2], w.goal_xy) - 0.15 <= taut <= grid <= taut * 1.027
    assert out[-1].startswith("grid / taut: mean ")


def test_the_roomier_route_s_lengths_are_told_apart_or_said_equal():
    """The reason read "(0.37 m instead of 0.37 m)" (QA)."""
    from pipeline.explore import _lengths
    assert _lengths(1.25, 1.20) == "1.25 m instead of 1.20 m"
    assert _lengths(0.3712, 0.3689) == "0.371 m instead of 0.369 m"
    assert _lengths(1.0152, 1.0151) == "1.02 m, as long as the planner's route"


def test_bench_explore_sends_the_rover_on_to_random_goals_leg_by_leg(tmp_path):
    """`--goals random --legs 2`: goals a user might click (seeded, inside the stated ranges), one row per
    leg, the second leg starting where the first ended (the app's click after a run)."""
    from script_helpers import load_script
    bench = load_script("bench_explore")
    g = [bench.random_goal(3, k) for k in range(50)]
    assert g[0] == bench.random_goal(3, 0) and len(set(g)) == 50
    assert all(bench.RANDOM_GOAL_X[0] <= x <= bench.RANDOM_GOAL_X[1] and
               bench.RANDOM_GOAL_Y[0] <= y <= bench.RANDOM_GOAL_Y[1] for x, y in g)
    from pipeline.params import Params
    p = Params.load(None, ["explore.max_cycles=2"])
    legs = bench.run_one("kerb", 3, p, "truth", None, camera_scale=0.25, goals="random", legs=2)
    assert [s["leg"] for s in legs] == [1, 2]
    assert legs[0]["goal"] == list(bench.random_goal(3, 0)) and legs[1]["goal"] == list(bench.random_goal(3, 1))
    assert legs[1]["start"][:2] == legs[0]["final_pose"][:2]


def test_bench_explore_keeps_the_legs_before_a_crash_and_scores_an_arrival_at_an_unsnapped_goal(monkeypatch,
                                                                                                 capsys):
    """Review: a crash in leg 2 dropped leg 1's row; a leg that arrives at a goal the shortest path could
    not snap to (within 0.1 m) was neither a success nor handled."""
    from script_helpers import load_script
    bench = load_script("bench_explore")

    class FakeExplorer:
        def __init__(self, *a, **k):
            self.n = 0

        def run(self):
            self.n += 1
            if self.n == 2:
                raise RuntimeError("boom")
            return {"status": "reached", "reason": "arrived", "collisions": 0, "distance_m": 1.0,
                    "shortest_m": None, "distance_ratio": None, "replans": 0, "auxiliary_points": 0,
                    "cycles": 3, "cycle_ms_median": 1.0, "stage_ms_median": {}}

        def retarget(self, goal):
            pass
        from types import SimpleNamespace
        from pipeline.params import Params
        goal, params = (0.5, 0.5), Params()
        safety = SimpleNamespace(geometry=GridGeometry((0.0, 0.0), 0.1, (10, 10)),
                                 clearance=SimpleNamespace(dist_m=np.full((10, 10), 0.5)))
    monkeypatch.setattr(bench, "Explorer", FakeExplorer)
    legs = bench.run_one("kerb", 0, None, "truth", None, goals="random", legs=3)
    assert [(s["leg"], s["status"]) for s in legs] == [(1, "reached"), (2, "error")]
    assert "RuntimeError: boom" in legs[1]["reason"]
    assert bench.main(["--goals", "random", "--legs", "3", "--scenarios", "kerb", "--seeds", "1"]) == 0
    out = capsys.readouterr().out
    assert "goals no collision-free path reaches: 1 legs, 1 ended short of them without a collision" in out
    assert "success 0/1 = 0 %" in out                                  # the crashed leg fails


def test_bench_explore_measures_the_room_a_goal_leaves_within_the_arrival_tolerance(capsys):
    """`goal_room_m`: the most ground-truth clearance within explore.goal_tolerance_m less 0.05 m (0.10 m) of
    the goal.  Known answers beside a wall of untraversable cells at x >= 2 m (2 cm cells): a goal at x = 1.8 m
    leaves at most 0.30 m (from x = 1.70 m), one at x = 1.5 m 0.60 m; the loop's margin is 0.33 m."""
    from types import SimpleNamespace
    from script_helpers import load_script
    from pipeline.control import ClearanceMap
    from pipeline.params import Params
    bench = load_script("bench_explore")
    g = GridGeometry((0.0, 0.0), 0.02, (100, 150))              # x 0..3, y 0..2
    wall = np.zeros(g.shape, bool)
    wall[:, 100:] = True                                        # x >= 2.0
    safety = SimpleNamespace(geometry=g, clearance=ClearanceMap(wall, g, outside_blocked=False))
    ex = SimpleNamespace(safety=safety, params=Params(), goal=(1.8, 1.0))
    assert bench.goal_room_m(ex) == pytest.approx(0.30, abs=0.011)
    ex.goal = (1.5, 1.0)
    assert bench.goal_room_m(ex) == pytest.approx(0.60, abs=0.011)
    ex.goal = (2.5, 1.0)                                        # on the wall: the nearest free point 0.5 m off
    assert bench.goal_room_m(ex) == 0.0
