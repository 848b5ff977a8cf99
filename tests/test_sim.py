"""Simulated worlds and the stereo renderer against known answers.

- every scenario holds what the foundation issue asks (sizes measured on the height field itself);
- worlds are seeded: same seed, same world; another seed, another layout of the same kind;
- frame transforms: a pixel's true depth, back-projected with the camera model and the pose,
  lands on the world surface; a known world point projects to the pixel whose depth is its depth;
  the right image at ``u - d`` shows what the left shows at ``u`` (``doffs_px`` included);
- plain OpenCV SGBM on a rendered pair agrees with the true disparity (median error < 0.5 px);
- ``make-recording`` writes a valid contract recording with ground truth and a goal.
"""

from __future__ import annotations

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest
from scipy import ndimage

from pipeline.recording import open_recording
from pipeline.sim.recordings import DEFAULT_CAMERA, DEFAULT_MOUNT, trajectory
from pipeline.sim.render import render_stereo
from pipeline.sim.world import SCENARIOS, make_world
from pipeline.types import CameraModel, invert, transform_points


def _objects(world, kind):
    return [o for o in world.objects if o["kind"] == kind]


@pytest.fixture(scope="module")
def worlds():
    return {s: make_world(s, 3) for s in SCENARIOS}


def test_worlds_are_seeded(worlds):
    for s in ("field", "kerb"):
        again = make_world(s, 3)
        np.testing.assert_array_equal(again.height, worlds[s].height)
        other = make_world(s, 4)
        assert not np.array_equal(other.height, worlds[s].height)
        assert {o["kind"] for o in other.objects} == {o["kind"] for o in worlds[s].objects}


def _footprint(world, obj, shrink=1.0):
    """Cells inside an object's (rectangular) footprint, optionally shrunk about its centre."""
    x, y = world.geometry.cell_centers()
    cx, cy = obj["center"]
    L, W = obj["size"]
    c, s = np.cos(obj["yaw"]), np.sin(obj["yaw"])
    a = (x - cx) * c + (y - cy) * s
    b = -(x - cx) * s + (y - cy) * c
    return (np.abs(a) <= shrink * L / 2) & (np.abs(b) <= shrink * W / 2)


def _footprint_top(world, obj):
    return float(world.height[_footprint(world, obj)].max())


def test_field_has_rocks_boxes_and_a_ditch(worlds):
    w = worlds["field"]
    tall = _objects(w, "rock") + _objects(w, "box")
    assert len(_objects(w, "rock")) >= 2 and len(_objects(w, "box")) >= 1
    for o in tall:
        assert 0.15 - 1e-6 <= o["height_m"] <= 0.6 + 1e-6
        # the height field really holds the object: its top is where the object list says
        assert _footprint_top(w, o) == pytest.approx(o["top_z"], abs=0.03)
    ditch = _objects(w, "ditch")
    assert ditch and ditch[0]["height_m"] < -0.1
    # rough ground: centimetre roughness (detail finer than 0.1 m) on gentle relief
    bare = w.ground[~w.obstacle]
    g = w.ground.astype(np.float64)
    detail = (g - ndimage.gaussian_filter(g, 0.1 / w.geometry.resolution_m))[~w.obstacle]
    assert 0.002 < detail.std() < 0.02
    assert np.ptp(bare) > 0.05
    assert np.percentile(w.slope_deg()[~w.obstacle], 50) < 10


def test_kerb_step_and_ramps(worlds):
    w = worlds["kerb"]
    kerb = _objects(w, "kerb")[0]
    assert kerb["height_m"] == pytest.approx(0.12, abs=0.02)
    ramps = sorted(_objects(w, "ramp"), key=lambda o: o["slope_deg"])
    assert len(ramps) == 2 and ramps[0]["slope_deg"] < 10 and ramps[1]["slope_deg"] > 25
    # the slopes on the ground field itself: least-squares plane over the middle of each ramp
    x, y = w.geometry.cell_centers()
    for o in ramps:
        m = _footprint(w, o, shrink=0.6)
        A = np.column_stack([x[m], y[m], np.ones(m.sum())])
        (a, b, _), *_ = np.linalg.lstsq(A, w.ground[m].astype(np.float64), rcond=None)
        assert np.degrees(np.arctan(np.hypot(a, b))) == pytest.approx(o["slope_deg"], abs=1.5)


def test_passage_wall_has_one_gap_and_hidden_goal_is_behind_a_wall(worlds):
    w = worlds["passage"]
    walls = _objects(w, "wall")
    assert len(walls) >= 2
    # a line across the world at the first wall's x: blocked except for one gap of ~1 m
    x_wall = min(o["center"][0] for o in walls)
    g = w.geometry
    ys = np.arange(g.origin_xy[1] + 0.01, g.origin_xy[1] + g.shape[0] * g.resolution_m, g.resolution_m)
    i, j = g.world_to_index(np.stack([np.full_like(ys, x_wall), ys], 1))
    free = ~w.obstacle[i, j]
    runs = np.diff(np.concatenate([[0], free.astype(int), [0]]))
    starts, ends = np.nonzero(runs == 1)[0], np.nonzero(runs == -1)[0]
    widths = (ends - starts) * g.resolution_m
    interior = [wd for s, wd in zip(starts, widths) if s > 0 and s + wd / g.resolution_m < len(ys)]
    assert len(interior) == 1 and 0.7 < interior[0] < 1.6
    h = worlds["hidden_goal"]
    s = np.array(h.start_pose[:2])
    line = s + np.linspace(0, 1, 400)[:, None] * (np.array(h.goal_xy) - s)
    i, j = h.geometry.world_to_index(line)
    assert h.obstacle[i, j].any()                                             # a wall in between
    assert not h.footprint_collides(np.array([h.goal_xy]), radius_m=0.25)[0]  # the goal itself is free


@pytest.fixture(scope="module")
def kerb_view(worlds):
    w = worlds["field"]
    T = trajectory(w, 2)[0][1] @ DEFAULT_MOUNT
    return w, T


def test_true_depth_back_projects_onto_the_surface(kerb_view):
    w, T = kerb_view
    cam = DEFAULT_CAMERA
    r = render_stereo(w, cam, T, noise=False)
    v, u = np.nonzero(np.isfinite(r.depth))
    assert len(u) > 0.4 * cam.width * cam.height
    sel = np.random.default_rng(0).choice(len(u), 5000, replace=False)
    u, v = u[sel], v[sel]
    Z = r.depth[v, u].astype(np.float64)
    pc = np.stack([(u - cam.cx) / cam.fx * Z, (v - cam.cy) / cam.fy * Z, Z], 1)
    pw = transform_points(T, pc)
    inside = w.geometry.contains_xy(pw[:, :2])
    dz = pw[inside, 2] - w.height_at(pw[inside, :2])
    assert np.percentile(np.abs(dz), 95) < 0.005
    # the sky is above the horizon only: no finite depth in the top rows when looking down 20 deg
    # (the horizon is at v = cy - fy tan(20 deg) ~ 76 px); the bottom rows all see ground
    assert np.isfinite(r.depth[-20:]).all()
    # and the true disparity is the contract's Z = fx B / (d + doffs)
    np.testing.assert_allclose(r.disparity[v, u], cam.fx * cam.baseline_m / Z - cam.doffs_px, rtol=1e-5)


def test_known_world_point_projects_where_the_renderer_puts_it(kerb_view):
    w, T = kerb_view
    cam = DEFAULT_CAMERA
    r = render_stereo(w, cam, T, noise=False)
    # world points on the surface 1.5-4 m ahead of the body, across the view
    body = T @ invert(DEFAULT_MOUNT)
    ahead = body[:2, 0]
    left = np.array([-ahead[1], ahead[0]])
    d, s = np.meshgrid(np.linspace(1.5, 4.0, 6), np.linspace(-0.8, 0.8, 5))
    xy = body[:2, 3] + d.reshape(-1, 1) * ahead + s.reshape(-1, 1) * left
    pw = np.column_stack([xy, w.height_at(xy)])
    pc = transform_points(invert(T), pw)
    u = cam.fx * pc[:, 0] / pc[:, 2] + cam.cx
    v = cam.fy * pc[:, 1] / pc[:, 2] + cam.cy
    ui, vi = np.rint(u).astype(int), np.rint(v).astype(int)
    ok = (ui >= 0) & (ui < cam.width) & (vi >= 0) & (vi < cam.height)
    assert ok.sum() >= 20
    # the renderer's depth at that pixel is the point's depth (a pixel's size of slack on sloped ground)
    rel = np.abs(r.depth[vi[ok], ui[ok]] - pc[ok, 2]) / pc[ok, 2]
    assert np.median(rel) < 0.01 and rel.max() < 0.05


@pytest.mark.parametrize("doffs", [0.0, 6.0])
def test_right_image_matches_left_at_the_true_disparity(worlds, doffs):
    w = worlds["field"]
    cam = CameraModel(640, 480, 450.0, 450.0, 319.5, 239.5, 0.12, doffs)
    T = trajectory(w, 2)[0][1] @ DEFAULT_MOUNT
    r = render_stereo(w, cam, T, noise=False)
    d = r.disparity
    ok = np.isfinite(d)
    ok[:, :80] = False
    vv, uu = np.nonzero(ok)
    map_x = np.full(d.shape, -1.0, np.float32)
    map_x[ok] = (uu - d[ok]).astype(np.float32)
    map_y = np.broadcast_to(np.arange(d.shape[0], dtype=np.float32)[:, None], d.shape).copy()
    left = r.left[ok].astype(np.float32)

    def mismatch(shift):
        map_x[ok] = (uu - d[ok] + shift).astype(np.float32)
        warped = cv2.remap(r.right, map_x, map_y, cv2.INTER_LINEAR, borderValue=0)
        return float(np.mean(np.abs(warped[ok].astype(np.float32) - left)))

    # the true disparity is the best alignment of the two images: a quarter pixel off already matches worse
    errs = {s: mismatch(s) for s in (-1.0, -0.25, 0.0, 0.25, 1.0)}
    assert min(errs, key=errs.get) == 0.0, errs
    assert errs[0.0] < 0.7 * min(errs[-1.0], errs[1.0]), errs


def test_plain_sgbm_matches_true_disparity(worlds):
    w = worlds["field"]
    cam = DEFAULT_CAMERA
    T = trajectory(w, 2)[0][1] @ DEFAULT_MOUNT
    r = render_stereo(w, cam, T, rng=np.random.default_rng(2), noise=True)
    sgbm = cv2.StereoSGBM_create(minDisparity=0, numDisparities=96, blockSize=5, P1=8 * 25, P2=32 * 25,
                                 uniquenessRatio=10, mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)
    disp = sgbm.compute(r.left, r.right).astype(np.float32) / 16.0
    gt = r.disparity
    m = (disp > 0) & np.isfinite(gt)
    m[:, :96] = False  # no search range on the left border
    assert m.sum() > 0.5 * np.isfinite(gt).sum()
    assert np.median(np.abs(disp[m] - gt[m])) < 0.5


def test_make_recording_cli_writes_a_valid_recording(tmp_path):
    out = tmp_path / "kerb"
    cmd = [sys.executable, "-m", "pipeline", "make-recording", "kerb", "--out", str(out), "--seed", "2",
           "--frames", "3", "--quiet"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    rec = open_recording(out)
    assert len(rec.frames) == 3 and rec.goal_xy is not None
    left, right = rec.frames[0].load_pair()
    assert left.shape[:2] == (480, 640) and right.shape[:2] == (480, 640)
    gt = np.load(out / "ground_truth.npz")
    assert gt["height"].dtype == np.float32 and gt["obstacle"].dtype == bool
    assert gt["origin_xy"].shape == (2,) and float(gt["resolution_m"]) > 0
    doc = json.loads((out / "recording.json").read_text())
    assert doc["format"] == "stereo-recording" and doc["version"] == 1
    # bad scenario: one line, exit 2
    res = subprocess.run([sys.executable, "-m", "pipeline", "make-recording", "moon", "--out", str(tmp_path / "x")],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and "moon" in res.stderr and "Traceback" not in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1


def test_ground_beyond_the_world_edge_continues_at_the_edge_height():
    """A level world at z = 1 m: a ray that leaves the grid still hits z = 1 (the edge values continue), not
    the z = 0 plane, which drew a 1 m wall or cliff at the edge of any world whose border is not at z = 0
    (a hillside, a world at another altitude)."""
    from pipeline.grid import GridGeometry
    from pipeline.sim.render import cast_rays
    from pipeline.sim.world import World
    g = GridGeometry((-1.0, -1.0), 0.02, (100, 100))        # x, y in [-1, 1]
    for z0 in (1.0, -1.0):
        w = World(geometry=g, height=np.full(g.shape, z0), obstacle=np.zeros(g.shape, bool))
        o = np.array([0.0, 0.0, z0 + 0.5])
        # rays along +x descending 5..20 deg: they meet the plane z = z0 at x = 0.5 / tan(dep), from 1.4 m
        # to 5.7 m, i.e. mostly beyond the edge x = 1
        dep = np.radians(np.linspace(5.0, 20.0, 16))
        dirs = np.column_stack([np.cos(dep), np.zeros_like(dep), -np.sin(dep)])
        t = cast_rays(w, o, dirs)
        assert np.allclose(t, 0.5 / np.sin(dep), rtol=1e-4, atol=1e-4), (z0, t, 0.5 / np.sin(dep))


def test_make_recording_reports_its_progress_to_a_callable(tmp_path):
    """The app's status line follows a demo's first render through this callback (QA: 20-30 s of silence)."""
    from pipeline.sim.recordings import make_recording
    calls = []
    make_recording("kerb", tmp_path / "k", seed=1, n_frames=2, progress=lambda k, n: calls.append((k, n)))
    assert calls == [(1, 2), (2, 2)]


def test_a_cached_demo_whose_recording_json_cannot_be_parsed_is_not_current(tmp_path):
    """A damaged demo is made again; JSON nested too deeply was a RecursionError traceback (QA review)."""
    from pipeline.sim.recordings import _is_current
    (tmp_path / "recording.json").write_text("[" * 100000 + "]" * 100000)
    assert _is_current(tmp_path, "field", 0, 3) is False
    (tmp_path / "recording.json").write_text('{"version": ' + "1" * 5000 + "}")
    assert _is_current(tmp_path, "field", 0, 3) is False
