"""End to end on simulated demo recordings: render -> ``run`` -> plan.json checked against the ground truth.

Each scenario of the contract (``field``, ``passage``, ``hidden_goal``, ``kerb``)
is rendered with few frames (the demo drive, 8 frames), processed by
:func:`pipeline.session.run_recording` exactly as ``python -m pipeline run``
does, and the plan it writes is checked against ``ground_truth.npz``:

* every point of the path (densified to a quarter of a ground-truth cell) keeps
  at least ``planning.robot_radius_m`` from every ground-truth obstacle cell
  (exact point-to-square distance): the plan is collision-free against the
  true obstacles inflated by the robot radius;
* every path point also keeps the robot radius from the unclimbable bare
  ground of the true surface (slopes over 20 deg, steps over 0.08 m: the
  kerb, the steep ramp, the ramps' sides; ``World.traversable_mask``);
* the path is a contract path: from the last frame's pose, samples at most
  0.05 m apart, yaw along the direction of travel.

One recording also goes through the command line, which must write every
contract file.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest
from conftest import edit_json
from scipy import ndimage
from scipy.spatial import cKDTree

from pipeline.params import Params
from pipeline.recording import open_recording
from pipeline.session import run_recording
from pipeline.sim.recordings import make_recording
from pipeline.sim.world import make_world

pytestmark = pytest.mark.slow      # renders 4 x 8 stereo frames (about 30-90 s)

SCENARIOS = ("field", "passage", "hidden_goal", "kerb")
N_FRAMES = 8
SEED = 0
OBJECT_FLANK_M = 0.12


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """scenario -> (recording dir, output dir) after ``run``."""
    base = tmp_path_factory.mktemp("e2e")
    out = {}
    for sc in SCENARIOS:
        rec = make_recording(sc, base / f"rec_{sc}", seed=SEED, n_frames=N_FRAMES, progress=False)
        res = base / f"out_{sc}"
        run_recording(rec, res, progress=False)
        out[sc] = (rec, res)
    return out


def _densify(xy, step):
    a, b = xy[:-1], xy[1:]
    n = np.maximum(np.ceil(np.hypot(*(b - a).T) / step), 1).astype(int)
    seg = np.repeat(np.arange(len(a)), n)
    t = (np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)) / n[seg]
    return np.vstack([a[seg] + t[:, None] * (b - a)[seg], xy[-1:]])


def _clearance_to_obstacles(points, gt):
    """Smallest distance (m) from the points to the squares of ground-truth obstacle cells (exact)."""
    res = float(gt["resolution_m"])
    oi, oj = np.nonzero(gt["obstacle"])
    if oi.size == 0:
        return float("inf")
    centres = np.asarray(gt["origin_xy"]) + res * (np.stack([oj, oi], 1) + 0.5)
    tree = cKDTree(centres)
    d1, _ = tree.query(points)
    # the nearest square's centre lies within (distance to the nearest centre) + half a diagonal
    cand = tree.query_ball_point(points, d1 + res / np.sqrt(2) + 1e-9)
    n = np.array([len(c) for c in cand])
    idx = np.concatenate(cand).astype(int)
    p = np.repeat(points, n, axis=0)
    dsq = np.hypot(np.maximum(np.abs(p[:, 0] - centres[idx, 0]) - res / 2, 0.0),
                   np.maximum(np.abs(p[:, 1] - centres[idx, 1]) - res / 2, 0.0))
    return float(dsq.min())


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_plan_is_collision_free_against_the_ground_truth(runs, scenario):
    rec_dir, out = runs[scenario]
    for name in ("elevation.npz", "chessboard.npz", "occupancy.npz", "plan.json", "timings.json"):
        assert (out / name).is_file(), name
    plan = json.loads((out / "plan.json").read_text())
    rec = open_recording(rec_dir)
    radius = Params().planning.robot_radius_m
    # the demos' goals are at least partly hidden: a path to them or to an auxiliary point
    assert plan["status"] in ("reached", "auxiliary"), plan["reason"]
    path = np.asarray(plan["path"], dtype=np.float64)
    assert path.ndim == 2 and path.shape[1] == 3 and len(path) >= 2
    T = np.asarray(rec.frames[-1].T_world_body)
    np.testing.assert_allclose(path[0, :2], T[:2, 3], atol=1e-9)
    np.testing.assert_allclose(path[0, 2], np.arctan2(T[1, 0], T[0, 0]), atol=1e-9)
    np.testing.assert_allclose(path[-1, :2], plan["target"], atol=1e-9)
    steps = np.hypot(*np.diff(path[:, :2], axis=0).T)
    assert steps.max() <= 0.05 + 1e-9
    assert plan["length_m"] == pytest.approx(steps.sum(), rel=1e-9)
    mv = steps > 1e-9
    head = np.arctan2(*np.diff(path[:, :2], axis=0).T[::-1])
    err = np.abs((path[:-1, 2] - head + np.pi) % (2 * np.pi) - np.pi)
    assert err[mv].max() < 0.35

    gt = np.load(rec_dir / "ground_truth.npz")
    pts = _densify(path[:, :2], 0.25 * float(gt["resolution_m"]))
    clear = _clearance_to_obstacles(pts, gt)
    assert clear >= radius, f"{scenario}: path comes {clear:.3f} m from a true obstacle (radius {radius} m)"
    # unclimbable bare ground (the kerb, the steep ramp, ramp sides): slopes over 20 deg and steps
    # over 0.08 m of the true surface, away from the placed objects (the world's smoothed slope
    # bleeds about 0.1 m around an object; the object itself is checked above)
    world = make_world(scenario, SEED)
    assert np.array_equal(world.obstacle, gt["obstacle"])     # the same world as the recording's
    res = world.geometry.resolution_m
    near_object = ndimage.distance_transform_edt(~world.obstacle) * res <= OBJECT_FLANK_M
    bare = {"obstacle": ~world.traversable_mask() & ~near_object, "origin_xy": gt["origin_xy"],
            "resolution_m": res}
    clear_bare = _clearance_to_obstacles(pts, bare)
    assert clear_bare >= radius, f"{scenario}: path comes {clear_bare:.3f} m from an unclimbable step or slope"


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_elevation_map_has_no_gross_errors(runs, scenario):
    """No known cell of open ground far below the true surface (a gross stereo mismatch); open-ground RMSE in cm.

    Cells above the truth near walls and rocks are the known weakness (displaced face points,
    ``scripts/bench_elevation_accuracy.py``); a cell decimetres *below* every true surface around it can
    only come from a wrong disparity, and the planner would read it as a hole or a slope.
    """
    rec_dir, out = runs[scenario]
    m = np.load(out / "elevation.npz")
    gt = np.load(rec_dir / "ground_truth.npz")
    h = m["height"]
    res, gres = float(m["resolution_m"]), float(gt["resolution_m"])
    ii, jj = np.nonzero(np.isfinite(h))
    xy = np.asarray(m["origin_xy"]) + res * (np.stack([jj, ii], 1) + 0.5)
    gi = np.floor((xy[:, 1] - gt["origin_xy"][1]) / gres).astype(int)
    gj = np.floor((xy[:, 0] - gt["origin_xy"][0]) / gres).astype(int)
    inside = (gi >= 0) & (gi < gt["height"].shape[0]) & (gj >= 0) & (gj < gt["height"].shape[1])
    # the lowest true surface within one map cell of the cell centre
    k = int(np.ceil(res / gres))
    low = ndimage.minimum_filter(gt["height"], size=2 * k + 1, mode="nearest")
    far = (ndimage.distance_transform_edt(~gt["obstacle"]) * gres > 0.3)[gi[inside], gj[inside]]
    # on open ground: (an object's top, e.g. a wall taller than the camera, may be unseen and read low)
    below = (low[gi[inside], gj[inside]] - h[ii[inside], jj[inside]])[far]
    assert below.max() < 0.15, f"{scenario}: a known cell lies {below.max():.2f} m below the true ground"
    err = np.abs(h[ii[inside], jj[inside]] - gt["height"][gi[inside], gj[inside]])[far]
    assert np.sqrt(np.mean(err ** 2)) < 0.03, f"{scenario}: open-ground RMSE {np.sqrt(np.mean(err ** 2)):.3f} m"


def _kerb_crossings_ok(path, objs):
    """The path crosses the kerb line only over the gentle ramp (never the steep one, never the kerb)."""
    xk = [o for o in objs if o["kind"] == "kerb"][0]["center"][0]
    ramps = {o["slope_deg"] > 15: o for o in objs if o["kind"] == "ramp"}
    gentle, steep = ramps[False], ramps[True]
    cross = np.nonzero(np.diff(np.sign(path[:, 0] - xk)) != 0)[0]
    ys = path[cross, 1]
    return bool(np.all(np.abs(ys - gentle["center"][1]) <= gentle["size"][1] / 2)
                and np.all(np.abs(ys - steep["center"][1]) > steep["size"][1] / 2)), len(cross)


def test_kerb_is_crossed_only_on_the_gentle_ramp(runs, tmp_path):
    """The 0.12 m kerb (max_step 0.08 m) blocks, wherever it lies in its chessboard cells."""
    rec_dir, out = runs["kerb"]
    objs = json.loads((rec_dir / "recording.json").read_text())["simulator"]["objects"]
    plan = json.loads((out / "plan.json").read_text())
    ok, _ = _kerb_crossings_ok(np.asarray(plan["path"]), objs)
    assert ok
    # a goal on the kerb top straight ahead: the kerb was seen, the ramps barely (8 frames), so the
    # known ground beyond the kerb is not connected to the robot -- or the path takes the gentle ramp
    xk = [o for o in objs if o["kind"] == "kerb"][0]["center"][0]
    run_recording(rec_dir, tmp_path, goal_xy=(xk + 0.5, 0.0), progress=False)
    plan = json.loads((tmp_path / "plan.json").read_text())
    if plan["status"] == "no_path":
        assert "not connected" in plan["reason"], plan["reason"]
    else:
        ok, n = _kerb_crossings_ok(np.asarray(plan["path"]), objs)
        assert ok and (n > 0 or plan["status"] == "auxiliary"), plan["reason"]
    occ = np.load(tmp_path / "occupancy.npz")
    # the kerb line is raw-occupied on the known ground in front of the robot (|y| < 0.5 m)
    res = float(occ["resolution_m"])
    ox, oy = occ["origin_xy"]
    j = int((xk - ox) // res)
    rows = np.arange(int((-0.5 - oy) // res), int((0.5 - oy) // res))
    band = occ["raw"][rows][:, j - 2:j + 3]
    assert band.any(axis=1).all()


def test_command_line_run_writes_every_contract_file(runs, tmp_path):
    rec_dir, _ = runs["field"]
    out = tmp_path / "cli"
    g = (1.5, 0.0)
    r = subprocess.run([sys.executable, "-m", "pipeline", "run", str(rec_dir), "--out", str(out),
                        "--goal", str(g[0]), str(g[1]), "--quiet"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    for name in ("elevation.npz", "chessboard.npz", "occupancy.npz", "plan.json", "timings.json"):
        assert (out / name).is_file(), name
    plan = json.loads((out / "plan.json").read_text())
    assert list(plan) == ["status", "start", "goal", "target", "via_points", "path", "length_m", "reason"]
    assert plan["goal"] == list(g)
    occ = np.load(out / "occupancy.npz")
    assert occ["occupied"].dtype == bool and occ["raw"].shape == occ["occupied"].shape
    cb = np.load(out / "chessboard.npz")
    assert cb["cls"].dtype == np.uint8 and cb["plane"].shape == cb["cls"].shape + (3,)
    timings = json.loads((out / "timings.json").read_text())
    assert timings["unit"] == "ms" and "planning_ms" in timings["per_frame"]


def test_large_world_coordinates_give_the_same_maps_and_plan(runs, tmp_path):
    """UTM-style poses (x 4.5e5 m, y 5.4e6 m) give the maps and plan of the same drive near the origin.

    In float32 those coordinates step by 0.5 m, ten map cells: the cell of each point and the plane
    heights compared at cell borders must be worked out in float64 (this map came out with a seventh
    of its cells known and an all-unknown chessboard).  Not bit for bit: a point within 1e-10 m of a
    cell border may round to the other side once shifted, as with any shift of the world (kerb, 8
    frames: 18 of 15268 cells' heights differ by more than 0.1 mm both for this offset and for
    (10 m, 20 m)).
    """
    rec_dir, out0 = runs["kerb"]
    off = np.array([450_000.0, 5_400_000.0])
    moved = tmp_path / "utm"
    shutil.copytree(rec_dir, moved)

    def shift(doc):
        for fr in doc["frames"]:
            fr["T_world_body"][0][3] += off[0]
            fr["T_world_body"][1][3] += off[1]
        doc["goal_xy"] = [doc["goal_xy"][0] + off[0], doc["goal_xy"][1] + off[1]]

    edit_json(moved, shift)
    out1 = tmp_path / "out"
    run_recording(moved, out1, progress=False)
    a, b = (dict(np.load(d / "elevation.npz")) for d in (out0, out1))
    np.testing.assert_allclose(b["origin_xy"] - a["origin_xy"], off, atol=1e-6)
    assert a["height"].shape == b["height"].shape
    ka, kb = np.isfinite(a["height"]), np.isfinite(b["height"])
    assert ka.sum() > 5000
    assert np.mean(ka != kb) < 1e-3
    both = ka & kb
    assert np.mean(np.abs(a["height"][both] - b["height"][both]) > 1e-4) < 5e-3
    for name, key in (("chessboard.npz", "cls"), ("occupancy.npz", "occupied"), ("occupancy.npz", "raw")):
        ca, cb_ = (np.load(d / name) for d in (out0, out1))
        np.testing.assert_allclose(cb_["origin_xy"] - ca["origin_xy"], off, atol=1e-6, err_msg=name)
        assert ca[key].shape == cb_[key].shape, name
        assert np.mean(ca[key] != cb_[key]) < 0.01, (name, key)
    pa, pb = (json.loads((d / "plan.json").read_text()) for d in (out0, out1))
    assert pa["status"] == pb["status"]
    assert pb["length_m"] == pytest.approx(pa["length_m"], rel=0.05)
    np.testing.assert_allclose(np.array(pb["goal"]) - off, np.array(pa["goal"]), atol=1e-6)
