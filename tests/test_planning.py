"""Planning: collision-free paths on random maps, funnel/greedy known answers, auxiliary points, plan.json."""

from __future__ import annotations

import json
import math
import re
from dataclasses import replace

import numpy as np
import pytest

from pipeline.benchmarks.planning import SimpleOccupancy, inflate, random_obstacles
from pipeline.decomposition import decompose
from pipeline.errors import InputError
from pipeline.grid import GridGeometry
from pipeline.params import PlanningParams
from pipeline.planning import funnel, path_collides, plan_path

RES = 0.05
P = PlanningParams()


def _world(occupied, unknown=None, res=RES):
    geo = GridGeometry((0.0, 0.0), res, occupied.shape)
    occ = SimpleOccupancy(geo, occupied, unknown)
    return occ, decompose(~occ.occupied, geo)


def _c(i, j):
    """World x, y of pixel centre (i, j)."""
    return ((j + 0.5) * RES, (i + 0.5) * RES)


def _wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def _check_path(plan, occ, start, escape_ok=False):
    path = plan.path
    assert path.ndim == 2 and path.shape[1] == 3 and len(path) >= 1
    np.testing.assert_allclose(path[0, :2], start[:2], atol=1e-9)
    # the start's heading, wrapped to [-pi, pi)
    d = (path[0, 2] - start[2] + np.pi) % (2 * np.pi) - np.pi
    assert -np.pi <= path[0, 2] < np.pi and abs(d) < 1e-9
    np.testing.assert_allclose(path[-1, :2], plan.target, atol=1e-9)
    steps = np.hypot(*np.diff(path[:, :2], axis=0).T)
    assert (steps <= 0.05 + 1e-12).all()
    assert plan.length_m == pytest.approx(steps.sum(), abs=1e-9)
    moving = steps > 1e-9
    heading = np.arctan2(*np.diff(path[:, :2], axis=0).T[::-1])
    # followable: each sample's yaw points along the next step (in-place turns have zero steps)
    assert (np.abs(_wrap(path[:-1, 2][moving] - heading[moving])) < 0.35).all()
    k0 = 0
    if escape_ok and "escape" in plan.reason:
        k0 = int(np.argmax(~occ.occupied[np.floor(path[:, 1] / RES).astype(int).clip(0, occ.occupied.shape[0] - 1),
                                         np.floor(path[:, 0] / RES).astype(int).clip(0, occ.occupied.shape[1] - 1)]))
    assert not path_collides(path[k0:], occ, occ.geometry)


# ------------------------------------------------------------ random queries
def _random_world(rng, n=100):
    raw = random_obstacles((n, n), rng.choice([0.05, 0.15, 0.25]), rng, max_rect_px=14, max_disc_px=8)
    unknown = np.zeros((n, n), bool)
    if rng.random() < 0.5:  # a block of unknown space
        i, j = rng.integers(0, n - 30, 2)
        unknown[i:i + 30, j:j + 30] = True
    occupied = inflate(raw | unknown, rng.choice([2.0, 5.0]))
    return _world(occupied, unknown)


def test_two_thousand_random_queries_never_collide():
    """2000 queries over 20 random 100x100 maps (both via-point rules, starts and goals anywhere)."""
    rng = np.random.default_rng(7)
    counts = {"reached": 0, "auxiliary": 0, "no_path": 0}
    for m in range(20):
        occ, dec = _random_world(rng)
        free_i, free_j = np.nonzero(~occ.occupied)
        params = replace(P, via_points="greedy" if m % 4 == 3 else "funnel")
        for q in range(100):
            if q % 10 == 0:   # anywhere, even inside an obstacle margin
                s = (rng.uniform(0, 5), rng.uniform(0, 5), rng.uniform(-4, 4))
            else:
                k = rng.integers(free_i.size)
                s = (*_c(free_i[k], free_j[k]), rng.uniform(-4, 4))
                s = (s[0] + rng.uniform(-0.024, 0.024), s[1] + rng.uniform(-0.024, 0.024), s[2])
            if q % 3 == 0:
                g = (rng.uniform(-1, 6), rng.uniform(-1, 6))
            else:
                k = rng.integers(free_i.size)
                g = _c(free_i[k], free_j[k])
            plan = plan_path(occ, dec, s, g, params)
            counts[plan.status] += 1
            if plan.status == "no_path":
                assert plan.path.shape == (0, 3) and plan.reason
                continue
            _check_path(plan, occ, s, escape_ok=True)
            if plan.status == "reached":
                np.testing.assert_allclose(plan.target, g)
            else:
                ti, tj = int(plan.target[1] / RES), int(plan.target[0] / RES)
                assert not occ.occupied[ti, tj] and not occ.unknown[ti, tj]
    assert min(counts.values()) > 50, counts


# ------------------------------------------------------------ known answers
def test_line_of_sight_gives_the_straight_segment():
    rng = np.random.default_rng(3)
    raw = random_obstacles((120, 120), 0.1, rng, max_rect_px=15, max_disc_px=8)
    occupied = inflate(raw, 3.0)
    occ, dec = _world(occupied)
    clear = inflate(occupied, 3.0)  # segments 3 px away from everything
    fi, fj = np.nonzero(~clear)
    tested = 0
    for _ in range(400):
        a, b = rng.integers(fi.size, size=2)
        s, g = np.array(_c(fi[a], fj[a])), np.array(_c(fi[b], fj[b]))
        if np.hypot(*(g - s)) < 0.5 or path_collides(np.stack([s, g]), clear, occ.geometry):
            continue
        yaw = math.atan2(g[1] - s[1], g[0] - s[0])
        plan = plan_path(occ, dec, (*s, yaw), g, P)
        assert plan.status == "reached"
        straight = np.hypot(*(g - s))
        poly = np.hypot(*np.diff(plan.polyline, axis=0).T).sum()
        assert poly == pytest.approx(straight, abs=1e-9)
        assert plan.length_m == pytest.approx(straight, abs=1e-6)
        # via-points (none when start and goal share a cell) lie on the segment
        v = plan.via_points - s
        d = g - s
        assert len(plan.via_points) == len(plan.cell_sequence) - 1
        assert (np.abs(v[:, 0] * d[1] - v[:, 1] * d[0]) / straight < 1e-9).all()
        tested += 1
        if tested >= 40:
            break
    assert tested >= 20


def test_funnel_bends_at_the_obstacle_corners():
    """Around a wall the shortest path is start -> corner -> corner -> goal."""
    occupied = np.zeros((60, 60), bool)
    occupied[20:40, 0:40] = True
    occ, dec = _world(occupied)
    s, g = np.array(_c(10, 10)), np.array(_c(50, 10))
    plan = plan_path(occ, dec, (*s, 0.0), g, P)
    c1, c2 = np.array([40, 20]) * RES, np.array([40, 40]) * RES
    want = np.hypot(*(c1 - s)) + np.hypot(*(c2 - c1)) + np.hypot(*(g - c2))
    poly = np.hypot(*np.diff(plan.polyline, axis=0).T).sum()
    assert poly == pytest.approx(want, abs=1e-3 * RES * 4)
    assert len(plan.polyline) == 4
    np.testing.assert_allclose(plan.polyline[1:3], [c1, c2], atol=2e-3 * RES)
    _check_path(plan, occ, (*s, 0.0))
    assert plan.length_m >= want - 1e-6 and plan.length_m < 1.05 * want


def test_funnel_algorithm_on_a_zigzag_corridor():
    """Portals alternate sides, so the shortest path must bend at (1, 2) and (-1, 4)."""
    portals = [((-1.0, 1.0), (1.0, 1.0)), ((1.0, 2.0), (3.0, 2.0)), ((-1.0, 3.0), (1.0, 3.0)),
               ((-3.0, 4.0), (-1.0, 4.0)), ((-1.0, 5.0), (1.0, 5.0))]    # moving +y: left is -x
    corners, idx = funnel((0.0, 0.0), (0.0, 6.0), portals)
    assert corners == [(0.0, 0.0), (1.0, 2.0), (-1.0, 4.0), (0.0, 6.0)]
    assert idx == [-1, 1, 3, 5]
    # the same corridor travelled downwards (left is +x): the same corners in reverse
    down = [((r[0], r[1]), (l[0], l[1])) for l, r in reversed(portals)]
    corners_d, _ = funnel((0.0, 6.0), (0.0, 0.0), down)
    assert corners_d == corners[::-1]


def test_funnel_matches_a_convex_optimum_on_random_corridors():
    """Length through the portals equals the minimum found by bounded convex optimisation."""
    from scipy.optimize import minimize
    rng = np.random.default_rng(5)
    for _ in range(30):
        n = int(rng.integers(1, 12))
        ys = np.cumsum(rng.uniform(0.2, 1.5, n))
        lo = rng.uniform(-3, 2, n)
        hi = lo + rng.uniform(0.05, 3, n)
        s, g = (float(rng.uniform(-2, 2)), 0.0), (float(rng.uniform(-2, 2)), float(ys[-1] + 1.0))
        portals = [((float(a), float(y)), (float(b), float(y))) for a, b, y in zip(lo, hi, ys)]
        corners, _ = funnel(s, g, portals)
        got = sum(math.dist(a, b) for a, b in zip(corners, corners[1:]))

        def length(x):
            px = np.concatenate([[s[0]], x, [g[0]]])
            py = np.concatenate([[s[1]], ys, [g[1]]])
            return np.hypot(np.diff(px), np.diff(py)).sum()

        best = min(minimize(length, x0, method="L-BFGS-B", bounds=list(zip(lo, hi)),
                            options=dict(ftol=1e-15, gtol=1e-12, maxiter=5000)).fun
                   for x0 in (0.5 * (lo + hi), lo, hi))
        assert got == pytest.approx(best, abs=1e-6)
        # every corner lies on its portal
        for c in corners[1:-1]:
            k = int(np.argmin(np.abs(ys - c[1])))
            assert lo[k] - 1e-12 <= c[0] <= hi[k] + 1e-12


def test_greedy_rule_and_funnel_is_never_longer():
    rng = np.random.default_rng(11)
    raw = random_obstacles((100, 100), 0.15, rng, max_rect_px=14, max_disc_px=8)
    occ, dec = _world(inflate(raw, 3.0))
    fi, fj = np.nonzero(~occ.occupied)
    n = 0
    for _ in range(60):
        a, b = rng.integers(fi.size, size=2)
        s, g = (*_c(fi[a], fj[a]), 0.0), _c(fi[b], fj[b])
        pg = plan_path(occ, dec, s, g, replace(P, via_points="greedy"))
        pf = plan_path(occ, dec, s, g, replace(P, via_points="funnel"))
        assert pg.status == pf.status
        if pg.status != "reached":
            continue
        assert pg.corridor == pf.corridor == pg.cell_sequence      # one graph search for both
        assert len(pg.via_points) == len(pg.cell_sequence) - 1
        assert len(pf.via_points) == len(pf.cell_sequence) - 1
        # the funnel's via-points are where its polyline crosses from one cell into the next
        for v, c0, c1 in zip(pf.via_points, pf.cell_sequence, pf.cell_sequence[1:]):
            i, j = round(v[1] / RES), int(v[0] / RES)
            assert {int(dec.labels[i - 1, j]), int(dec.labels[i, j])} == {c0, c1}
        prev = np.array(s[:2])
        for k, v in enumerate(pg.via_points):   # closest point of each border to the previous via-point
            c0, c1 = pg.cell_sequence[k], pg.cell_sequence[k + 1]
            e = [x for x in dec.incident_edges(c0) if {dec.edge_a[x], dec.edge_b[x]} == {c0, c1}][0]
            por = dec.edges[e].portal
            lo, hi = por[0, 0] + 1e-3 * RES, por[1, 0] - 1e-3 * RES
            np.testing.assert_allclose(v, [min(max(prev[0], lo), hi), por[0, 1]], atol=1e-9)
            prev = v
        lg = np.hypot(*np.diff(pg.polyline, axis=0).T).sum()
        lf = np.hypot(*np.diff(pf.polyline, axis=0).T).sum()
        assert lf <= lg + 1e-9
        n += 1
    assert n > 30


# ------------------------------------------------------------ unknown goals
def test_unknown_goal_gives_an_auxiliary_point_at_the_sight_distance():
    n = 100
    unknown = np.zeros((n, n), bool)
    unknown[:, 50:] = True          # right half unknown; frontier at x = 50 px = 2.5 m
    occupied = inflate(unknown, 5.0)
    occ, dec = _world(occupied, unknown)
    start = (*_c(50, 10), 0.0)
    for goal in [(4.0, 2.5), (30.0, 2.5), (4.0, 0.8)]:   # unknown, outside the map, unknown lower
        plan = plan_path(occ, dec, start, goal, P)
        assert plan.status == "auxiliary", plan.reason
        assert plan.auxiliary_point == plan.target
        x, y = plan.target
        assert abs((2.5 - x) - P.sight_distance_m) <= RES        # within one cell of the sight distance
        assert abs(y - min(max(goal[1], 0.5), 4.5)) <= 0.5 + RES or abs(y - goal[1]) <= RES
        assert "auxiliary point" in plan.reason
        _check_path(plan, occ, start)
    # a goal straight ahead: the auxiliary point is on the goal's row
    plan = plan_path(occ, dec, start, (4.0, 2.525), P)
    assert plan.target[1] == pytest.approx(2.525, abs=RES)
    # standing on that auxiliary point: a one-sample path, the pose itself
    here = plan_path(occ, dec, (*plan.target, 0.3), (4.0, 2.525), P)
    assert here.status == "auxiliary" and here.target == plan.target and here.length_m == 0.0
    np.testing.assert_allclose(here.path, [[*plan.target, 0.3]])
    # sight distance larger than the known space allows: among the reachable points
    # farthest from the frontier the one nearest the goal.  Beyond the map's edges is
    # unknown too, so the farthest points are midway between the left edge (x = 0) and
    # the frontier (x = 2.5 m): pixel columns 24 and 25 (24.5 px from both); the one
    # nearer the goal is column 25 (x = 1.275 m), on the goal's row 50.
    plan = plan_path(occ, dec, start, (4.0, 2.525), replace(P, sight_distance_m=5.0))
    assert plan.status == "auxiliary"
    np.testing.assert_allclose(plan.target, _c(50, 25), atol=1e-9)
    assert "no reachable known point is 5.00 m from the unknown frontier" in plan.reason


def test_goal_in_obstacle_or_cut_off_gives_no_path_with_reason():
    occupied = np.zeros((60, 60), bool)
    occupied[:, 30:34] = True                 # a wall cutting the map in two
    occupied[10:15, 5:10] = True              # a box
    occ, dec = _world(occupied)
    start = (*_c(30, 10), 0.0)
    plan = plan_path(occ, dec, start, _c(12, 7), P)
    assert plan.status == "no_path" and plan.path.shape == (0, 3) and plan.target is None
    assert "obstacle" in plan.reason and "nearest reachable point" in plan.reason
    plan = plan_path(occ, dec, start, _c(30, 50), P)
    assert plan.status == "no_path" and "not connected" in plan.reason
    # the reachable pixel nearest the goal: column 29, row 30, 21 px = 1.05 m from it
    m = re.search(r"nearest reachable point is \(([-\d.]+), ([-\d.]+)\), ([\d.]+) m", plan.reason)
    assert m, plan.reason
    np.testing.assert_allclose([float(v) for v in m.groups()], [*_c(30, 29), 1.05], atol=0.006)
    doc = plan.to_json()
    assert doc["path"] == [] and doc["status"] == "no_path"


def test_start_in_the_margin_escapes_and_far_inside_is_refused():
    occupied = np.zeros((80, 80), bool)
    occupied[20:60, 20:60] = True
    occ, dec = _world(occupied)
    s = (*_c(40, 21), 1.0)               # one pixel inside the block's edge
    plan = plan_path(occ, dec, s, _c(5, 5), P)
    assert plan.status == "reached" and "escape" in plan.reason
    assert "0.10 m straight escape to the nearest free cell" in plan.reason
    np.testing.assert_allclose(plan.path[0], s)
    np.testing.assert_allclose(plan.polyline[1], _c(40, 19), atol=1e-9)
    _check_path(plan, occ, s, escape_ok=True)
    # exactly start_escape_m deep (10 px): still escapes; deeper: refused, with the reason
    plan = plan_path(occ, dec, (*_c(40, 29), 0.0), _c(5, 5), P)     # to column 19: 10 px
    assert plan.status == "reached" and "0.50 m straight escape" in plan.reason
    plan = plan_path(occ, dec, (*_c(40, 30), 0.0), _c(5, 5), P)     # 11 px = 0.55 m deep
    assert plan.status == "no_path" and plan.path.shape == (0, 3)
    assert "start" in plan.reason and "0.55 m away" in plan.reason and "start_escape_m" in plan.reason


# ------------------------------------------------------------ contract
def test_plan_json_matches_the_contract():
    occupied = np.zeros((40, 40), bool)
    occupied[10:30, 15:20] = True
    occ, dec = _world(occupied)
    plan = plan_path(occ, dec, (0.2, 1.0, 3.0), (1.8, 1.0), P)
    doc = json.loads(json.dumps(plan.to_json()))
    assert list(doc) == ["status", "start", "goal", "target", "via_points", "path", "length_m", "reason"]
    assert doc["status"] == "reached" and isinstance(doc["reason"], str) and doc["reason"]
    assert len(doc["start"]) == 3 and len(doc["goal"]) == 2 and len(doc["target"]) == 2
    assert all(len(p) == 2 for p in doc["via_points"]) and all(len(p) == 3 for p in doc["path"])
    assert all(isinstance(v, float) for p in doc["path"] for v in p)
    assert isinstance(doc["length_m"], float) and doc["length_m"] > 1.6
    assert doc["path"][0] == [0.2, 1.0, 3.0]
    # the start heading points away from the goal: the path begins with an in-place turn
    assert doc["path"][1][:2] == [0.2, 1.0] and "in-place turn" in doc["reason"]


def test_plan_json_of_no_path_keeps_the_contract_types():
    # a wall across the whole grid: no path and no auxiliary point; "target" is still [x, y] (the goal)
    occupied = np.zeros((40, 40), bool)
    occupied[:, 18:22] = True
    occ, dec = _world(occupied)
    plan = plan_path(occ, dec, (0.2, 1.0, 0.0), (1.8, 1.0), P)
    doc = json.loads(json.dumps(plan.to_json()))
    assert doc["status"] == "no_path" and doc["path"] == [] and "not connected" in doc["reason"]
    assert doc["target"] == [1.8, 1.0] and doc["goal"] == [1.8, 1.0]


def test_bad_start_is_an_input_error():
    occ, dec = _world(np.zeros((10, 10), bool))
    with pytest.raises(InputError, match="start"):
        plan_path(occ, dec, (0.1, float("nan"), 0.0), (0.3, 0.3), P)
    with pytest.raises(InputError, match="goal"):
        plan_path(occ, dec, (0.1, 0.1, 0.0), (0.3,), P)


def test_a_goal_beyond_the_earth_is_an_input_error_not_an_overflow():
    occ, dec = _world(np.zeros((10, 10), bool))
    with pytest.raises(InputError, match="goal.*1e\\+08 m"):
        plan_path(occ, dec, (0.1, 0.1, 0.0), (1e308, 1.0), P)     # (was OverflowError in the cell index)


def test_a_cold_start_s_cut_off_patch_is_explained():
    """Turned in place at its start: the ground seen begins beyond the cameras' blind zone, the robot's
    patch is cut off from it, and the reason said only "not connected to the start"."""
    from types import SimpleNamespace

    from pipeline.benchmarks.planning import SimpleOccupancy
    from pipeline.params import Params
    geo = GridGeometry((0.0, 0.0), 0.05, (60, 60))
    occupied = np.zeros((60, 60), bool)
    occupied[20:40, 20:40] = True
    occupied[27:33, 27:33] = False                     # the robot's patch, inside a ring of unseen ground
    unknown = occupied.copy()
    occ = SimpleOccupancy(geo, occupied, unknown=unknown)
    dec = decompose(~occupied, geo)
    start, goal = (1.5, 1.5, 0.0), (2.7, 1.5)
    # (only unseen ground between the patch and the goal: an auxiliary point in the patch, toward it)
    plain = plan_path(occ, dec, start, goal, Params())
    assert plain.status == "auxiliary" and "blind zone" not in plain.reason
    plain = plan_path(occ, dec, start, goal, Params(), beyond_unknown=False)
    assert plain.status == "no_path" and "blind zone" not in plain.reason
    cold = SimpleNamespace(**vars(occ), island_ij=(30, 45))
    p = plan_path(cold, dec, start, goal, Params(), beyond_unknown=False)
    assert p.status == "no_path" and p.reason.endswith(
        "The robot's own patch is cut off from the ground its cameras have seen, which begins beyond their blind "
        "zone around it (it has turned in place, not yet driven, or no earlier frame saw the ground it stands on): "
        "the ground between has never been seen, so no path leaves the patch.")


def test_a_start_in_unknown_space_is_said_to_be_there_not_in_an_obstacle():
    from pipeline.params import Params
    geo = GridGeometry((0.0, 0.0), 0.05, (40, 40))
    occupied = np.zeros((40, 40), bool)
    occupied[:, :10] = True                            # unseen strip on the left
    occ = SimpleOccupancy(geo, occupied, unknown=occupied.copy())
    p = plan_path(occ, decompose(~occupied, geo), (0.3, 1.0, 0.0), (1.5, 1.0), Params())
    assert "The start lies in unknown or poorly measured space; the path begins with a" in p.reason


def test_planning_benchmark_keeps_its_densities_apart_from_its_target(capsys):
    """The JSON had the densities' rows and "target" side by side, so a reader iterating the rows met the target."""
    from pipeline.benchmarks.planning import run
    out = run(quick=True)
    capsys.readouterr()
    assert set(out) == {"densities", "target"}
    assert set(out["densities"]) == {"10%", "20%", "30%"}
    for row in out["densities"].values():
        assert row["methods"]["funnel"]["collisions"] == 0
    assert set(out["target"]["parts"]) == {"ms", "length", "collisions", "no_path"}


@pytest.mark.parametrize("offset", [(0.0, 0.0), (500000.0, 4000000.0), (500000.0, 4000045.8)])
@pytest.mark.parametrize("blocked_row", [106, 105])
def test_a_goal_typed_on_the_edge_of_a_free_cell_is_reached(blocked_row, offset):
    """(x, 0.1) at 0.05 m cells from origin y = -5.2 is pixel row 105.99999999999999 by round-off: the goal
    passed as free (floor: row 105) while the collision check (snapped to 1e-9 px: row 106, blocked) failed
    the path, "No path ... (internal error)"; with row 105 blocked instead, the goal was called "inside a
    known obstacle" although it lies on the edge of free row 106.  At UTM-sized coordinates the round-off
    is 4e-9 px, beyond that snap: "no_path" again, until world -> pixel put such points on the edge (QA)."""
    H, W = 140, 60
    occupied = np.zeros((H, W), dtype=bool)
    occupied[blocked_row, :] = True
    occupied[blocked_row, 25:35] = False          # a gap, so both sides are reachable
    ox, oy = offset
    geo = GridGeometry((ox - 1.5, oy - 5.2), RES, occupied.shape)
    occ = SimpleOccupancy(geo, occupied)
    dec = decompose(~occupied, geo)
    side = -1.0 if blocked_row == 106 else 1.0     # the robot on the goal's free side of the row
    gy = round(oy + 0.1, 2)                        # as typed
    for x in (-1.0, -0.75, -0.5, 0.25, 0.5, 0.75):
        gx = round(ox + x, 2)
        for start in ((gx + 0.1, gy + side * 1.0, 0.3), (gx, gy, 0.0)):   # the second starts on the edge too
            plan = plan_path(occ, dec, start, (gx, gy), P)
            assert plan.status == "reached", (x, start, plan.reason)
            assert "escape" not in plan.reason, plan.reason
            assert np.hypot(*(plan.path[-1, :2] - (gx, gy))) < 1e-6
            assert np.hypot(*(plan.path[0, :2] - start[:2])) < 1e-6
            assert not path_collides(plan.path, occ, geo)
            i, j = geo.world_to_index(plan.path[:, :2])     # the ends too, as the explorer and app map them
            assert not occupied[i, j].any(), (x, start)


@pytest.mark.parametrize("origin", [(0.0, 0.0), (-3.0, -7.1), (500000.0, 4100000.0)])
def test_a_goal_reached_is_the_plan_s_target_and_last_point_exactly(origin):
    """A goal on a cell edge (any goal typed with two decimals at 0.05 m cells) came back 5e-8 m off in
    ``target`` and the path's end, which CONTRACTS.md says are the goal (QA); off an edge by round-off."""
    occupied = np.zeros((80, 80), dtype=bool)
    occupied[30:50, 40:44] = True                   # a wall to go round
    geo = GridGeometry(origin, RES, occupied.shape)
    occ = SimpleOccupancy(geo, occupied)
    dec = decompose(~occupied, geo)
    ox, oy = origin
    start = (ox + 1.0, oy + 2.0, 0.0)
    for dx, dy in ((3.0, 2.0), (3.0, 0.5), (2.5, 3.55), (3.52, 2.53), (3.0 + 1e-9, 2.0), (0.3, 0.3)):
        goal = (ox + dx, oy + dy)
        plan = plan_path(occ, dec, start, goal, P)
        assert plan.status == "reached", (goal, plan.reason)
        assert plan.target == goal and tuple(plan.path[-1, :2]) == goal, (goal, plan.target, plan.path[-1])
        assert plan.to_json()["target"] == list(goal)
        assert not path_collides(plan.path, occ, geo)
        assert plan.length_m == pytest.approx(np.hypot(*np.diff(plan.path[:, :2], axis=0).T).sum(), abs=1e-9)


def test_a_goal_on_a_corner_of_an_enclosed_pocket_and_reachable_ground_is_reached():
    """A corner touching a free enclosed pocket and a reachable free pixel went to the pocket: "not connected"
    although the goal touches reachable ground (review)."""
    occupied = np.zeros((40, 40), bool)
    occupied[19:24, 16:21] = True
    occupied[20:23, 17:20] = False          # the pocket (rows 20-22, columns 17-19), walled in
    occupied[19, 20] = False                # pixel (19, 20) free and reachable; (20, 20) wall
    geo = GridGeometry((0.0, 0.0), RES, occupied.shape)
    plan = plan_path(SimpleOccupancy(geo, occupied), decompose(~occupied, geo), (0.3, 0.3, 0.0),
                     (20 * RES, 20 * RES), P)  # the corner of pixels (19, 19), (19, 20), (20, 19), (20, 20)
    assert plan.status == "reached", plan.reason
    i, j = geo.world_to_index(plan.path[-1:, :2])
    assert (int(i[0]), int(j[0])) == (19, 20)


#: a random map of the QA's property test (seed 3, trial 67: 49 x 107 at 0.1 m, 50 % blocked), zlib + packbits
_UTURN_MAP = (
    "eNotkstxhDAQRIfiwFEhKBRCEy4H4BCcCjenQQja0+qA1X49mNqPPtP9eiQiIor6Jl2xX0xWzZDu2G4m0XRW6Qg+rtMq9Si99FhQNL7Lv"
    "Spi143FpIh9Rl+yYVRWpJdsiPNJ3dyZMWrDdT/iZ+DsuqGLLZyvqJbUDHUj5PnMUOQAqt4yVHckzZKhbkfCOWNMR3oeUBlJ+jWqGmXHb1"
    "CrUW7jZVQDdWM2YVIH6kOOeFDXIx2HB8192tHtFQAO73ZJMMJSotaeqAx/rDNRudejnSXrVkctY8lzc1/notht574G97HNWLKv6fvw+R1"
    "O4fuonEb2RQd9ZSmPegQo+q0nJLoABZrVBOLEafCXQEcshDKxaUlUbMNwRwUVssQ27/5Y7IDKnBb4CHo6PgJ3sY9/QWV5UzyCVFKSL08q"
    "qz01H6XDF9+TlX831ES8")


@pytest.mark.parametrize("origin", [(0.0, 0.0), (-3.0, -7.1)])
def test_a_u_turn_leg_along_a_blocked_edge_is_lifted_into_free_space(origin):
    """A corridor leaving and re-entering a cell through borders on one line ran the leg between them on
    that pixel edge, with blocked pixels just below it; the check counts the edge in the pixel above, but
    in world metres 14 of the greedy path's samples fell into the blocked row (QA: 13 of ~4,300 random
    plans, funnel and greedy)."""
    import base64
    import zlib
    bits = np.frombuffer(zlib.decompress(base64.b64decode(_UTURN_MAP)), dtype=np.uint8)
    occupied = np.unpackbits(bits)[:49 * 107].reshape(49, 107).astype(bool)
    ox, oy = origin
    geo = GridGeometry(origin, 0.1, occupied.shape)
    occ = SimpleOccupancy(geo, occupied)
    start = (ox + 4.1353947324017488, oy + 4.236485289907352, -5.138930611235708)
    goal = (ox + 1.0484706619487962, oy + 3.265811303435616)
    for method in ("greedy", "funnel"):
        plan = plan_path(occ, decompose(~occupied, geo), start, goal, replace(P, via_points=method))
        assert plan.status == "reached"
        assert not path_collides(plan.path, occ, geo)
        xy = plan.path[:, :2]
        t = np.linspace(0.0, 1.0, 21)[:, None, None]
        dense = (xy[:-1][None] + t * (xy[1:] - xy[:-1])[None]).reshape(-1, 2)
        i, j = geo.world_to_index(dense)      # the mapping the explorer and the app use
        assert not occupied[i, j].any(), method


def _planned_beyond(z, goal, robot=(0.5, 1.0, 0.0)):
    from pipeline.elevation import ElevationMap
    from pipeline.occupancy import build_occupancy
    from pipeline.params import Params
    from pipeline.terrain import build_chessboard
    z = np.asarray(z, np.float32)
    g = GridGeometry((0.0, 0.0), RES, z.shape)
    known = np.isfinite(z)
    emap = ElevationMap(g, z, np.where(known, 1e-4, np.nan).astype(np.float32),
                        np.where(known, 1.0, np.nan).astype(np.float32))
    p = Params()
    occ = build_occupancy(build_chessboard(emap, p.terrain), p, robot_xy=robot[:2])
    return plan_path(occ, decompose(~occ.occupied, occ.geometry), robot, goal, p.planning), occ


def test_a_goal_on_known_ground_beyond_an_unseen_strip_gets_an_auxiliary_point():
    """Flat ground known but for a 0.6 m strip between robot and goal: "no_path", blaming "a step, a wall
    or an enclosed pocket" (QA); nothing but unseen ground is in between, so explore toward it."""
    z = np.zeros((40, 80))
    x, _ = GridGeometry((0.0, 0.0), RES, z.shape).cell_centers()
    z[(x > 1.6) & (x < 2.2)] = np.nan
    plan, occ = _planned_beyond(z, (3.2, 1.0))
    assert plan.status == "auxiliary", plan.reason
    assert plan.reason.startswith("The goal (3.20, 1.00) is on known free ground that only unknown or poorly "
                                  "measured space separates from the start; planning to the auxiliary point")
    tx, ty = plan.target
    assert 0.9 < tx < 1.6 and not path_collides(plan.path, occ, occ.geometry)    # toward the strip
    # a robot in a known obstacle's margin escapes first: the goal beyond the strip is still explored toward
    z_step = z.copy()
    _, y = GridGeometry((0.0, 0.0), RES, z.shape).cell_centers()
    z_step[(y < 0.3) & np.isfinite(z)] = 0.3
    plan, _ = _planned_beyond(z_step, (3.2, 1.0), robot=(0.5, 0.45, 0.0))
    assert plan.status == "auxiliary" and "only unknown or poorly measured space separates" in plan.reason, \
        plan.reason
    # ground behind a known wall across the whole map: still cut off, and said so
    z2 = np.zeros((40, 100))
    z2[:, 70] = 0.5
    plan, _ = _planned_beyond(z2, (4.2, 1.0))
    assert plan.status == "no_path" and "not connected to the start" in plan.reason, plan.reason
    # a stretch of that wall unseen (1 m of it, and the ground around it): the goal may lie beyond a gap,
    # so explore toward it
    z2[10:30, 64:76] = np.nan
    plan, _ = _planned_beyond(z2, (4.2, 1.0))
    assert plan.status == "auxiliary" and "only unknown or poorly measured space separates" in plan.reason


def test_a_start_on_a_corner_of_two_free_blocks_takes_the_one_joined_to_the_goal():
    """Two free blocks touching only at a pixel corner: a robot on that corner planning into the block it
    did not happen to be counted in got "not connected to the start" (review)."""
    occupied = np.ones((20, 20), bool)
    occupied[0:10, 0:10] = False
    occupied[10:20, 10:20] = False
    geo = GridGeometry((0.0, 0.0), RES, occupied.shape)
    occ, dec = SimpleOccupancy(geo, occupied), decompose(~occupied, geo)
    corner = (10 * RES, 10 * RES)
    for goal in ((5 * RES, 5 * RES), (15 * RES, 15 * RES)):
        plan = plan_path(occ, dec, (*corner, 0.0), goal, P)
        assert plan.status == "reached", (goal, plan.reason)
        assert not path_collides(plan.path, occ, geo)


def test_an_occupancy_whose_masks_differ_in_shape_is_refused():
    occ, decomp = _world(np.zeros((20, 30), bool))
    occ.unknown = np.zeros((30, 20), bool)      # transposed: would index past its rows
    with pytest.raises(ValueError, match=r"unknown mask shape \(30, 20\) differs from occupancy \(20, 30\)"):
        plan_path(occ, decomp, (_c(10, 5)[0], _c(10, 5)[1], 0.0), _c(10, 25), PlanningParams())
