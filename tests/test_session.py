"""pipeline.session.Session's stage caches: what is served again, what is recomputed."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from app_helpers import small_recording
from pipeline.params import Params
from pipeline.recording import open_recording
from pipeline.elevation import ElevationMapper
from pipeline.session import Session, _LRU


@pytest.fixture(scope="module")
def rec(tmp_path_factory):
    return open_recording(small_recording(tmp_path_factory.mktemp("rec") / "field3", n_frames=3))


def test_analysis_and_plan_are_cached_by_their_inputs(rec):
    p = Params()
    s = Session(rec, p)
    assert not s.has_analysis(1, p)
    a = s.analysis(1, p)
    assert s.has_analysis(1, p) and s.analysis(1, p) is a
    # another h_max: a new analysis of the same fused map
    p2 = dataclasses.replace(p, terrain=dataclasses.replace(p.terrain, h_max_m=p.terrain.h_max_m * 2))
    assert not s.has_analysis(1, p2)
    a2 = s.analysis(1, p2)
    assert a2 is not a and s.has_analysis(1, p) and s.has_analysis(1, p2)
    goal = (2.0, 0.5)
    assert not s.has_plan(1, goal, p)
    plan = s.plan(1, goal, p)
    assert s.has_plan(1, goal, p) and s.plan(1, goal, p) is plan
    assert not s.has_plan(1, (2.0, 0.6), p)
    # new perception parameters: the fused maps and everything after them are recomputed
    p3 = dataclasses.replace(p, stereo=dataclasses.replace(p.stereo, block_size=7))
    assert not s.has_analysis(1, p3)
    s.analysis(1, p3)
    assert s.has_analysis(1, p3) and not s.has_analysis(1, p) and not s.has_plan(1, goal, p)


def test_an_edit_recomputes_only_the_stages_that_read_it(rec, monkeypatch):
    """The robot radius or the step is read first by the occupancy grid: the chessboard is reused; the
    sight distance or the via-point rule only by the planner: the analysis is reused.  Each result equals
    the one a fresh session computes (QA: one key held every terrain and planning parameter)."""
    import pipeline.terrain as terrain
    calls = []
    real = terrain.build_chessboard
    monkeypatch.setattr(terrain, "build_chessboard", lambda *a, **kw: calls.append(1) or real(*a, **kw))
    p = Params()
    s = Session(rec, p)
    a = s.analysis(1, p)
    assert len(calls) == 1
    goal = (3.0, 2.5)
    for sec, key, val, board, analysis in (("planning", "robot_radius_m", 0.35, "same", "new"),
                                           ("terrain", "max_step_m", 0.02, "same", "new"),
                                           ("terrain", "obstacle_footprint", "cell", "same", "new"),
                                           ("planning", "sight_distance_m", 1.5, "same", "same"),
                                           ("planning", "via_points", "greedy", "same", "same"),
                                           ("terrain", "h_max_m", 0.05, "new", "new")):
        q = p.set(sec, key, val)
        n = len(calls)
        b = s.analysis(1, q)
        assert (len(calls) == n) == (board == "same"), key
        assert (b is a) == (analysis == "same"), key
        assert b.chessboard.params == q.terrain, key          # (a reused chessboard states these parameters)
        fresh = Session(rec, q)
        f = fresh.analysis(1, q)
        for layer in ("cls", "plane", "slope_deg"):
            assert np.array_equal(getattr(b.chessboard, layer), getattr(f.chessboard, layer), equal_nan=True), key
        assert np.array_equal(b.occupancy.occupied, f.occupancy.occupied), key
        assert np.array_equal(b.decomposition.labels, f.decomposition.labels), key
        pb, pf = s.plan(1, goal, q), fresh.plan(1, goal, q)
        assert (pb.status, pb.reason, pb.length_m) == (pf.status, pf.reason, pf.length_m), key
        assert np.array_equal(pb.path, pf.path) and pb.target == pf.target, key


def test_the_chessboard_reads_only_its_own_terrain_parameters(rec):
    """Every terrain parameter outside CHESSBOARD_FIELDS changed at once gives the same chessboard (the
    cache above keys on those fields alone: a field build_chessboard starts to read must join them)."""
    from pipeline.params import TerrainParams
    from pipeline.terrain import CHESSBOARD_FIELDS, build_chessboard
    s = Session(rec)
    s.analysis(2)
    emap = s.elevation(2)
    base = TerrainParams()
    assert {f.name for f in dataclasses.fields(TerrainParams)} - set(CHESSBOARD_FIELDS) == \
        {"max_step_m", "obstacle_footprint"}
    changed = dataclasses.replace(base, max_step_m=0.01, obstacle_footprint="cell")
    a, b = build_chessboard(emap, base), build_chessboard(emap, changed)
    assert np.count_nonzero(a.cls) > 20
    for layer in ("cls", "plane", "slope_deg", "residual_max_m", "known_fraction", "veridicity"):
        assert np.array_equal(getattr(a, layer), getattr(b, layer), equal_nan=True), layer


def test_every_frame_stays_cached_through_a_long_playback(rec):
    # 40 frames (the recording's 3, repeated): after analysing them all, the first is still served
    # from the cache (playback and scrubbing revisit every frame)
    s = Session(rec, Params(), frame_indices=[0, 1, 2] * 13 + [0])
    assert s.n_frames == 40
    first = s.analysis(0)
    for k in range(1, s.n_frames):
        s.analysis(k)
    assert s.has_analysis(0) and s.analysis(0) is first


def test_past_frames_maps_are_rebuilt_exactly(rec):
    # more frames than the session keeps as dense maps: an early frame's map, asked for again after
    # the others, is rebuilt from the history identical to what fusion gave at that frame
    s = Session(rec, Params(), frame_indices=[0, 1, 2] * 4)
    mapper = ElevationMapper(s.params.elevation)
    from pipeline.stereo import compute_disparity, disparity_to_points
    want = []
    for k in range(s.n_frames):
        fr = s.frame(k)
        left, right = fr.load_pair(grey=True)
        pts = disparity_to_points(compute_disparity(left, right, s.params.stereo), rec.camera, s.params.stereo)
        T = s.T_world_camera(k)
        mapper.integrate(pts, T, frame_index=k, camera_position_world=T[:3, 3])
        want.append(mapper.snapshot())
    for k in range(s.n_frames):
        s.elevation(k)
    assert s.n_frames > Session.MAP_CACHE_FRAMES
    for k in (0, 5, 11):
        got = s.elevation(k)
        assert got.geometry == want[k].geometry
        for n in ("height", "variance", "veridicity", "n_frames"):
            assert np.array_equal(getattr(got, n), getattr(want[k], n), equal_nan=True), (k, n)
    assert 0 < s.map_history_bytes


def test_lru_with_a_byte_budget_keeps_the_newest_and_evicts_only_what_it_may():
    c = _LRU(100, max_bytes=10_000)
    for k in range(5):
        c.get_or(k, lambda: np.zeros(2000, np.uint8))     # 2000 bytes each
    assert list(c) == [0, 1, 2, 3, 4] and c.bytes == 10_000
    c.get_or(5, lambda: np.zeros(2000, np.uint8))
    assert list(c) == [1, 2, 3, 4, 5] and c.bytes == 10_000
    c.get_or(6, lambda: {"a": np.zeros(9000, np.uint8)})  # a big one evicts as many as needed
    assert list(c) == [6] and c.bytes == 9000
    c.get_or(7, lambda: np.zeros(20_000, np.uint8))       # larger than the budget: still kept, alone
    assert list(c) == [7]
    c.clear()
    assert c.bytes == 0 and not c
    # put_keeping: only entries outside ``keep`` may go, oldest first
    for k in range(5):
        c.get_or(k, lambda: np.zeros(2000, np.uint8))
    two_k = np.zeros(2000, np.uint8)
    assert not c.put_keeping("x", two_k, [0, 1, 2, 3, 4]) and "x" not in c and c.bytes == 10_000
    assert c.put_keeping("x", two_k, [0, 3, 4]) and list(c) == [0, 2, 3, 4, "x"] and c.bytes == 10_000


def test_prefetch_keeps_what_fits_and_never_evicts_an_analysis_under_the_same_parameters(rec, monkeypatch):
    # room for about 3.5 analyses: prefetching under A keeps 3 and then refuses; under B it replaces
    # A's analyses (older) one by one, and again never evicts one of B's
    probe = Session(rec, Params())
    from pipeline.session import _nbytes
    biggest = max(_nbytes(probe.analysis(k)) for k in range(3))
    monkeypatch.setattr(Session, "ANALYSIS_CACHE_BYTES", int(3.5 * biggest))
    s = Session(rec, Params(), frame_indices=[0, 1, 2, 0, 1, 2])
    pa = s.params
    pb = dataclasses.replace(pa, terrain=dataclasses.replace(pa.terrain, h_max_m=pa.terrain.h_max_m * 2))
    kept = [k for k in range(6) if s.prefetch_analysis(k, pa)]
    assert kept == [0, 1, 2] and all(s.has_analysis(k, pa) for k in kept)
    assert s.prefetch_analysis(0, pa)            # already there
    kept_b = [k for k in range(6) if s.prefetch_analysis(k, pb)]
    assert kept_b == [0, 1, 2] and all(s.has_analysis(k, pb) for k in kept_b)
    assert not any(s.has_analysis(k, pa) for k in range(3))


def test_a_baseline_in_millimetres_is_reported_not_silently_an_empty_map(rec):
    # (three frames of a moving camera: a single one would be warned of too, test_a_camera_that_never_moves_...)
    s = Session(rec, Params(), frame_indices=[0, 1, 2])
    s.process(0)
    assert s.warnings == []                     # the simulated pair: depths in range
    wrong = dataclasses.replace(rec, camera=dataclasses.replace(rec.camera, baseline_m=rec.camera.baseline_m * 1000))
    s = Session(wrong, Params(), frame_indices=[0, 1, 2])
    s.process(0)
    assert not s.elevation(0).known.any()
    assert len(s.warnings) == 1
    w = s.warnings[0]
    assert str(rec.frames[0].left_path) in w and "camera.baseline_m" in w and "stereo.max_range_m" in w
    assert "median depth" in w
    # depths below the range: the hint points the other way
    p = Params()
    p = dataclasses.replace(p, stereo=dataclasses.replace(p.stereo, min_range_m=5.5, max_range_m=6.0))
    s = Session(rec, p, frame_indices=[0, 1, 2])
    s.process(0)
    assert len(s.warnings) == 1 and "lower stereo.min_range_m" in s.warnings[0]
    # a focal length of 1e-300: tiny depths, not a sign error (float32 disparities made them 0: "never positive")
    tiny = dataclasses.replace(rec, camera=dataclasses.replace(rec.camera, fx=1e-300, fy=1e-300))
    s = Session(tiny, Params(), frame_indices=[0, 1, 2])
    s.process(0)
    assert len(s.warnings) == 1 and "median depth" in s.warnings[0] and "camera.fx" in s.warnings[0]
    assert "never positive" not in s.warnings[0]


def test_an_unreadable_frame_is_skipped_with_a_warning_or_refused(tmp_path):
    import shutil
    from pipeline.errors import InputError
    src = small_recording(tmp_path / "src", n_frames=3)
    folder = tmp_path / "damaged"
    shutil.copytree(src, folder)
    rec = open_recording(folder)
    bad = rec.frames[1].left_path
    bad.write_bytes(bad.read_bytes()[:40] + b"\0" * 4000)   # damaged after the recording was opened
    strict = Session(rec, Params())
    with pytest.raises(InputError, match="frames\\[1\\].left"):
        strict.process(2)
    s = Session(rec, Params(), skip_unreadable=True)
    s.process(2)
    assert s.skipped == {1} and s.n_processed == 3
    assert len(s.warnings) == 1 and str(bad) in s.warnings[0] and "frames[1].left" in s.warnings[0]
    assert "frame 2 of the timeline is skipped" in s.warnings[0]      # (counted from 1, as the app's timeline)
    # frame 1 added nothing, frame 2 did; the skipped frame's products say it saw nothing
    assert s.frame_products(1).n_points == 0 and s.frame_products(1).valid_fraction == 0.0
    assert np.array_equal(s.elevation(0).known, s.elevation(1).known)
    assert s.elevation(2).known.sum() > s.elevation(1).known.sum()


def test_a_goal_at_the_first_pose_is_reached_back_along_the_driven_trail(tmp_path_factory):
    # the first pose lies in the blind zone behind the camera: only the driven trail connects it
    rec6 = open_recording(small_recording(tmp_path_factory.mktemp("rec6") / "field6", n_frames=6))
    s = Session(rec6, Params())
    x0, y0, _ = s.robot_pose(0)
    plan = s.plan(5, (x0, y0), s.params)
    assert plan.status == "reached", plan.reason
    occ = s.analysis(5, s.params).occupancy
    assert occ.free_at(plan.path[:, :2]).all()


def test_run_keeps_no_per_frame_maps_and_writes_the_same_maps(rec, tmp_path, monkeypatch):
    """``run`` writes only the last frame's maps: it keeps no per-frame history (memory that grew with
    every frame of a long recording, ~0.36 MB a frame), and its files are those of a session that does."""
    import pipeline.elevation as elevation
    from pipeline.session import run_recording
    frames = [0, 1, 2] * 3
    full = Session(rec, Params(), frame_indices=frames)
    want = full.elevation(len(frames) - 1)
    want_an = full.analysis(len(frames) - 1)
    recorded = []
    real = elevation.MapHistory.record
    monkeypatch.setattr(elevation.MapHistory, "record", lambda self, m: (recorded.append(1), real(self, m)))
    lean = Session(rec, Params(), frame_indices=frames, keep_history=False)
    got = lean.elevation(len(frames) - 1)
    assert lean.n_processed == len(frames) and lean.map_history_bytes == 0 and not recorded
    assert got.geometry == want.geometry
    for n in ("height", "variance", "veridicity", "n_frames"):
        assert np.array_equal(getattr(got, n), getattr(want, n), equal_nan=True), n
    an = lean.analysis(len(frames) - 1)
    assert np.array_equal(an.chessboard.cls, want_an.chessboard.cls)
    assert np.array_equal(an.occupancy.occupied, want_an.occupancy.occupied)
    with pytest.raises(ValueError, match="not kept"):
        lean.elevation(3)                     # (an earlier frame's map is gone)
    t = run_recording(rec.root, tmp_path / "out", progress=False)
    assert not recorded and len(t["per_frame"]["snapshot_ms"]) == len(rec)
    out = np.load(tmp_path / "out" / "elevation.npz")
    ref = Session(rec, Params()).elevation(len(rec) - 1)
    assert np.array_equal(out["height"], ref.height, equal_nan=True)


def test_trajectories_come_from_one_table_not_a_loop_over_every_earlier_frame(rec, monkeypatch):
    """Every analysis and render asks for the trajectory up to its frame: building it by a Python loop
    over all earlier frames made each request grow with the frames (7 ms at frame 1000, quadratic in
    all).  The poses are read once; later requests read no frame's pose."""
    import pipeline.session as session
    frames = [0, 1, 2] * 4
    s = Session(rec, Params(), frame_indices=frames)
    want = np.array([s.robot_pose(k) for k in range(len(frames))])
    assert np.array_equal(s.trajectory_poses(len(frames) - 1), want)
    calls = []
    real = session.yaw_of
    monkeypatch.setattr(session, "yaw_of", lambda T: (calls.append(1), real(T))[1])
    for k in range(len(frames)):
        got = s.trajectory_poses(k)
        assert np.array_equal(got, want[:k + 1])
        assert np.array_equal(s.trajectory(k), want[:k + 1, :2])
    assert not calls
    got[:] = 0                                # (a copy: the caller cannot change the table)
    assert np.array_equal(s.trajectory_poses(len(frames) - 1), want)


def test_a_search_range_that_cannot_hold_the_ground_is_reported(rec):
    """A 0.30 m baseline on the simulated rover: the near ground's disparity (~227 px) was beyond the
    128 px searched, and the map got cells metres below the ground without a word."""
    assert Session(rec, Params()).warnings == []
    wide = dataclasses.replace(rec, camera=dataclasses.replace(rec.camera, baseline_m=0.30))
    (w,) = Session(wide, Params()).warnings
    assert str(rec.root) in w and "stereo.num_disparities >= " in w
    p = Params()
    p = dataclasses.replace(p, stereo=dataclasses.replace(p.stereo, num_disparities=240))
    s = Session(wide, p)
    assert s.warnings == []
    # parameters edited later (a loaded config, the app) are checked too, once per stereo change
    s.set_params(dataclasses.replace(p, terrain=dataclasses.replace(p.terrain, h_max_m=0.2)))
    assert s.warnings == []
    s.set_params(Params())
    assert len(s.warnings) == 1 and "stereo.num_disparities >= " in s.warnings[0]
    assert s.warnings_in_force == s.warnings
    # widened again: the warning stays in the log (run prints it) but is no longer in force (a tab opened
    # after the app's reset was shown a warning of parameters no longer in force, QA); narrowed once
    # more, it is given again
    s.set_params(p)
    assert len(s.warnings) == 1 and s.warnings_in_force == []
    s.set_params(Params())
    assert len(s.warnings) == 2 and s.warnings_in_force == s.warnings[:1]


def test_a_search_range_wider_than_the_images_is_refused_naming_the_recording(tmp_path):
    from pipeline.errors import InputError
    from pipeline.recording import CameraModel, write_recording
    img = np.zeros((48, 64), np.uint8)
    rec = open_recording(write_recording(tmp_path / "narrow", camera=CameraModel(64, 48, 50.0, 50.0, 31.5, 23.5, 0.1),
                                         T_body_camera=np.eye(4), frames=[(0.0, img, img, np.eye(4))]))
    narrow = Params().set("stereo", "num_disparities", 16)
    wide = narrow.set("stereo", "num_disparities", 64)
    with pytest.raises(InputError, match=r"narrow/recording.json: camera.width: .*64 px wide"):
        Session(rec, wide)
    s = Session(rec, narrow)
    with pytest.raises(InputError, match="camera.width"):
        s.set_params(wide)
    assert s.params == narrow                  # the refused parameters were not taken
    s.process(0)


def test_a_camera_that_never_moves_is_warned_of_every_cell_staying_poor(rec):
    """A camera standing still (or one frame): veridicity never passes 1/3, under min_veridicity 0.5, so
    every goal ended at an auxiliary point beside the robot, and nothing said why."""
    still = dataclasses.replace(rec, frames=[dataclasses.replace(f, T_world_body=rec.frames[0].T_world_body)
                                             for f in rec.frames])
    s = Session(still, Params())
    (w,) = s.warnings
    assert w.startswith(f"{rec.root}: the camera gives 1 independent viewpoint(s) in the {len(rec)} frame(s) used")
    assert "veridicity stays below 1/3 = 0.33, which does not reach terrain.min_veridicity = 0.5" in w
    for k in range(len(rec)):
        s.process(k)
    v = s.elevation(len(rec) - 1).veridicity
    assert np.nanmax(v) <= 1 / 3 + 1e-6                  # what the warning says
    plan = s.plan(len(rec) - 1, (3.0, 0.0))              # and the plan says it too (plan.json alone)
    assert plan.status != "reached" and plan.reason.endswith(
        "No cell can be well measured here: the camera gives 1 independent viewpoint(s), so veridicity stays "
        "below 0.33, which does not reach terrain.min_veridicity = 0.5.")
    moving = Session(rec, Params())
    assert "No cell can be well measured" not in moving.plan(len(rec) - 1, (3.0, 0.0)).reason
    # at the first frame of a moving drive, nothing has been seen twice yet: said too
    first = moving.plan(0, (3.0, 0.0))
    assert first.status != "reached" and "the camera gives 1 independent viewpoint(s)" in first.reason
    p = Params()
    low = dataclasses.replace(p, terrain=dataclasses.replace(p.terrain, min_veridicity=0.3))
    assert Session(still, low).warnings == []
    s.set_params(low)
    assert len(s.warnings) == 1
    s.set_params(p)                                      # raised again: warned again
    assert len(s.warnings) == 2
    # one frame alone, and the moving camera's frames
    assert len(Session(rec, Params(), frame_indices=[2]).warnings) == 1
    # a bound equal to the threshold is warned of too: the variance term keeps every cell below it
    two = dataclasses.replace(p, elevation=dataclasses.replace(p.elevation, agree_frames=2))
    (w,) = Session(rec, two, frame_indices=[2]).warnings
    assert "below 1/2 = 0.50, which does not reach terrain.min_veridicity = 0.5" in w
    assert Session(rec, Params()).warnings == []
    # a moving camera with a threshold of 1: the threshold is blamed, not the camera (QA: it said "the
    # camera gives 30 independent viewpoints ... needs frames from a moving camera")
    one = dataclasses.replace(p, terrain=dataclasses.replace(p.terrain, min_veridicity=1.0))
    s1 = Session(rec, one)
    (w,) = s1.warnings
    assert w == (f"{rec.root}: terrain.min_veridicity = 1 cannot be reached: a cell's veridicity stays below 1 (it "
                 "falls with the variance of its height), so every cell is poorly measured and the planner takes "
                 "all the ground for unknown; set it below 1 (default 0.5)")
    for k in range(len(rec)):
        s1.process(k)
    assert np.nanmax(s1.elevation(len(rec) - 1).veridicity) < 1.0
    r = s1.plan(len(rec) - 1, (3.0, 0.0)).reason
    assert r.endswith("No cell can be well measured here: terrain.min_veridicity = 1 is out of reach (a cell's "
                      "veridicity stays below 1).")


def test_independent_viewpoints_follow_the_fusion_s_move_and_turn_rule():
    from pipeline.elevation import independent_viewpoints
    from pipeline.params import ElevationParams
    ep = ElevationParams()                               # 0.05 m or 3 deg
    def cam(x, yaw_deg=0.0):
        T = np.eye(4)
        a = np.radians(yaw_deg)
        T[:3, :3] = [[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]]   # axis z turned about y
        T[0, 3] = x
        return T
    assert independent_viewpoints([], ep) == 0
    assert independent_viewpoints([cam(0.0)] * 5, ep) == 1
    assert independent_viewpoints([cam(0.01 * k) for k in range(11)], ep) == 3     # 0, 0.05, 0.10
    assert independent_viewpoints([cam(0.0, 1.0 * k) for k in range(7)], ep) == 3  # 0, 3, 6 deg


def test_the_library_entry_points_take_what_a_script_hands_them(rec, tmp_path):
    """Session("folder"), run_recording(Recording, frames=range(...)), Session(frame_indices=[0, 99]) and
    build_chessboard(emap, Params) raised AttributeError, TypeError or a bare IndexError."""
    from pipeline.errors import InputError
    from pipeline.session import run_recording
    from pipeline.terrain import build_chessboard
    s = Session(str(rec.root))
    assert s.recording.root == rec.root
    with pytest.raises(InputError, match=r"frames: frame index 99 is not one of the recording's 3 frames \(0 to 2, or "
                                         r"-3 to -1 from the end\)"):
        Session(rec, frame_indices=[0, 99])
    with pytest.raises(InputError, match=r"frame index True"):
        Session(rec, frame_indices=[True])
    assert Session(rec, frame_indices=[-1]).frame_indices == [2]          # from the end, as before
    t = run_recording(rec, tmp_path / "out", frames=range(0, 2), progress=False)
    assert t["frames"] == [0, 1] and (tmp_path / "out" / "elevation.npz").exists()
    s.process(0)
    emap = s.elevation(0)
    a, b = build_chessboard(emap, Params()), build_chessboard(emap, Params().terrain)
    assert np.array_equal(a.cls, b.cls)


def test_a_start_yaw_beyond_a_turn_is_wrapped():
    """plan_path with a start yaw of 100 rad wrote 100 into the path's first pose."""
    from pipeline.benchmarks.planning import SimpleOccupancy
    from pipeline.decomposition import decompose
    from pipeline.grid import GridGeometry
    from pipeline.planning import plan_path
    geo = GridGeometry((0.0, 0.0), 0.05, (40, 40))
    occ = SimpleOccupancy(geo, np.zeros((40, 40), bool))
    start = np.array([0.5, 0.5, 100.0])
    p = plan_path(occ, decompose(~occ.occupied, geo), start, (1.5, 1.5), Params())
    assert start[2] == 100.0                            # the caller's array is left alone
    assert p.status == "reached" and -np.pi <= p.path[0, 2] < np.pi
    assert np.isclose(p.path[0, 2], (100.0 + np.pi) % (2 * np.pi) - np.pi)


def test_a_frame_number_that_is_not_whole_is_refused(rec):
    s = Session(rec, Params())
    with pytest.raises(IndexError, match="frame 1.7 is not a whole number"):
        s.elevation(1.7)
    with pytest.raises(IndexError, match="outside"):
        s.elevation(7)


def test_viewpoint_counts_are_the_running_count_of_independent_viewpoints():
    from pipeline.elevation import independent_viewpoints, viewpoint_counts
    from pipeline.params import ElevationParams
    ep = ElevationParams()
    cams = [np.eye(4) for _ in range(11)]
    for k, T in enumerate(cams):
        T[0, 3] = 0.01 * k                                   # 1 cm steps: one view per 5 cm
    counts = viewpoint_counts(cams, ep)
    assert counts.tolist() == [1, 1, 1, 1, 1, 2, 2, 2, 2, 2, 3]
    assert all(independent_viewpoints(cams[:k + 1], ep) == counts[k] for k in range(11))


def test_a_session_on_a_recording_with_a_camera_looking_up_carries_the_warning(tmp_path):
    """The app notifies the session's warnings: the identity mount (optical z taken for up) is one."""
    import json
    folder = small_recording(tmp_path / "f2", n_frames=2)
    doc = json.loads((folder / "recording.json").read_text())
    doc["T_body_camera"] = [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.5], [0, 0, 0, 1]]
    (folder / "recording.json").write_text(json.dumps(doc))
    s = Session(open_recording(folder), Params())
    assert [w for w in s.warnings if "optical axis 90 deg above the horizontal" in w]
    assert not [w for w in Session(open_recording(small_recording(tmp_path / "f3", n_frames=2)), Params()).warnings
                if "T_body_camera" in w or "T_world_body" in w]


def test_the_viewpoint_bound_of_fused_frames_is_the_mapper_s_own(rec, monkeypatch):
    """A frame that fused no cell keeps no viewpoint in the map; the bound the warnings and the no-path
    reason quote came from the poses alone, and disagreed with the map (review)."""
    from pipeline.elevation import viewpoint_counts
    from pipeline.stereo import PointCloud
    real = Session._perceive

    def perceive(self, k):
        prod, pts = real(self, k)
        if k == 1:          # (an unreadable or dark frame: no point)
            pts = PointCloud(np.zeros((0, 3), np.float32), np.zeros(0, np.float32), np.zeros(0, np.float32),
                             np.zeros((0, 2), np.int32))
        return prod, pts
    monkeypatch.setattr(Session, "_perceive", perceive)
    s = Session(rec)
    s.process(2)
    poses = [rec.frames[i].T_world_body @ rec.T_body_camera for i in s.frame_indices]
    assert viewpoint_counts(poses, s.params.elevation).tolist() == [1, 2, 3]
    assert [s._viewpoint_bound(s.params, upto=k)[0] for k in range(3)] == [1, 1, 2] == \
        [1, 1, s._mapper.n_viewpoints]


def test_a_calibration_that_puts_the_ground_elsewhere_is_warned_of(tmp_path):
    """A baseline off by a factor scales every depth by it, and a focal length of another image size tilts
    every ray: the map is wrong with no other sign (QA), but the ground the first frames see no longer lies
    where T_body_camera puts it.  Known answers: the baseline doubled shows the camera twice as high above
    its ground (x2.00, within the fit's 5 %); fx and fy halved tilt that ground (16 deg on this drive);
    the true calibration warns of neither."""
    import json
    import re
    from pipeline.sim.recordings import make_recording
    src = make_recording("kerb", tmp_path / "ok", seed=5, n_frames=3, progress=False)

    def mount_warnings_of(edit=None):
        if edit is not None:
            doc = json.loads((src / "recording.json").read_text())
            edit(doc["camera"])
            (src / "recording.json").write_text(json.dumps(doc))
        s = Session(open_recording(src))
        s.process(2)
        return [w for w in s.warnings if "the ground nearest the rover" in w]

    assert mount_warnings_of() == []
    base = json.loads((src / "recording.json").read_text())["camera"]
    (w,) = mount_warnings_of(lambda c: c.update(baseline_m=2 * base["baseline_m"]))
    assert w.startswith(f"{src / 'recording.json'}: the ground nearest the rover in its first 3 frames lies")
    assert 1.9 <= float(re.search(r"\(x([0-9.]+)\)", w).group(1)) <= 2.1 and "camera.baseline_m" in w
    (w,) = mount_warnings_of(lambda c: c.update(baseline_m=base["baseline_m"], fx=base["fx"] / 2,
                                                 fy=base["fy"] / 2))
    assert "is tilted" in w and float(re.search(r"tilted ([0-9.]+) deg", w).group(1)) > 10 and "camera.fx" in w


def _sloped_recording(folder, phi_deg: float, x0: float = 1.2, n_frames: int = 3):
    """The demo camera and mount over flat ground rising phi_deg from x0 ahead of the rover (no objects)."""
    from pipeline.recording import write_recording
    from pipeline.sim.recordings import DEFAULT_CAMERA, DEFAULT_MOUNT
    from pipeline.sim.render import render_stereo
    from pipeline.sim.world import World, make_world
    w = make_world("field", 0)
    X, Y = w.geometry.cell_centers()
    h = np.where(X > x0, (X - x0) * np.tan(np.radians(phi_deg)), 0.0) + 0.003 * np.sin(X * 37) * np.cos(Y * 29)
    world = World(geometry=w.geometry, height=h.astype(np.float32), obstacle=np.zeros_like(w.obstacle),
                  texture_seed=w.texture_seed)

    def frames():
        for k in range(n_frames):
            T = np.eye(4)
            T[0, 3] = 0.05 * k
            r = render_stereo(world, DEFAULT_CAMERA, T @ DEFAULT_MOUNT, rng=np.random.default_rng(k))
            yield 0.1 * k, r.left, r.right, T
    return write_recording(folder, camera=DEFAULT_CAMERA, T_body_camera=DEFAULT_MOUNT, frames=frames())


def test_the_mount_check_takes_a_slope_ahead_for_no_calibration_mistake_and_runs_once(tmp_path):
    """The check compares the ground the rover stands on (the 30 % of points nearest the body, planes sought
    about the mount's up), not the dominant plane of the view: a rover at the foot of a 12 deg slope 1.2 m ahead
    was told its calibration was wrong (x1.40, tilted 11.9 deg; review).  And an edit while the first
    frames are fused fuses them again: each still counts once (frames 0, 0 again and 1 were taken)."""
    sess = Session(open_recording(_sloped_recording(tmp_path / "slope", 12.0)))
    sess.process(2)
    assert [w for w in sess.warnings if "the ground nearest" in w] == []
    assert len(sess._ground_planes) == 3 and all(p is not None for p in sess._ground_planes)
    again = Session(open_recording(tmp_path / "slope"))
    again.process(0)
    again.set_params(dataclasses.replace(again.params, stereo=dataclasses.replace(
        again.params.stereo, sigma_disparity_px=0.6)))
    again.process(2)
    assert again._mount_checked and len(again._ground_planes) == 3
    offs = [round(p.offset, 6) for p in again._ground_planes]
    assert len(set(offs)) == 3            # three frames' planes, not one frame's twice
