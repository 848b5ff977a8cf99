"""scripts/bench_app.py's playback lag on hand-made drawn frames with known answers (no browser)."""

import numpy as np
import pytest

from script_helpers import load_script

N = 30            # frames in the looping recording
FPS = 10.0


@pytest.fixture(scope="module")
def bench():
    return load_script("bench_app")


def _poses():
    """A robot that drives 20 frames along x, then turns on the spot for 10 (same position)."""
    x = np.r_[0.1 * np.arange(20), np.full(10, 1.9)]
    yaw = np.r_[np.zeros(20), 0.3 * np.arange(1, 11)]
    return np.c_[x - 5.0, np.full(N, 2.0), yaw]


def _timeline(seconds=6.0):
    t = np.arange(0.0, seconds * 1000.0, 5.0)
    return [(1e6 + ms, int(ms / 1000.0 * FPS) % N) for ms in t]


def _shown(poses, times_ms, frames):
    out = []
    for ms, k in zip(times_ms, frames):
        x, y, yaw = poses[k % N]
        out.append([1e6 + ms, x, y, 0.1, np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
    return out


def test_a_view_that_drops_frames_does_not_fall_behind(bench):
    # drawn every 150 ms, each time the frame the timeline is at (so about one in three is dropped)
    times = np.arange(10.0, 6000.0, 150.0)
    frames = (times / 1000.0 * FPS).astype(int)
    b = bench.frames_behind(_shown(_poses(), times, frames), _timeline(), _poses(), N)
    assert b["n"] == len(times)
    assert b["max"] == 0 and b["median"] == 0
    assert b["first_half"] == b["second_half"] == 0


def test_a_view_one_frame_late_trails_by_one_through_the_loops_wraps(bench):
    times = np.arange(10.0, 6000.0, 100.0)
    frames = (times / 1000.0 * FPS).astype(int) - 1          # frame -1: the last one, drawn before the seek
    b = bench.frames_behind(_shown(_poses(), times, frames), _timeline(), _poses(), N)
    assert b["median"] == 1 and b["max"] == 1 and b["p95"] == 1


def test_a_view_drawing_at_half_speed_falls_behind(bench):
    # every frame drawn in turn, one per 200 ms: after 6 s the timeline is 30 frames (a whole loop) ahead
    times = np.arange(10.0, 6000.0, 200.0)
    frames = np.arange(len(times))
    b = bench.frames_behind(_shown(_poses(), times, frames), _timeline(), _poses(), N)
    assert b["max"] == 29                                     # 58 timeline frames against drawn frame 29
    assert b["second_half"] > b["first_half"] + 5


def test_frames_at_one_position_are_told_apart_by_their_heading(bench):
    times = np.array([2100.0, 2500.0, 2900.0])                # frames 21, 25, 29: turning on the spot
    b = bench.frames_behind(_shown(_poses(), times, [19, 23, 27]), _timeline(), _poses(), N)
    assert b["median"] == 2 and b["max"] == 2


def test_no_drawn_frame_gives_no_figure(bench):
    assert bench.frames_behind([], _timeline(), _poses(), N) == {"n": 0}


def test_a_view_that_drops_most_frames_of_a_fast_playback_still_keeps_up(bench):
    # the timeline at 20 frames/s; a draw every 0.9 s, each of the frame the timeline is at (18 dropped)
    t = np.arange(0.0, 6000.0, 5.0)
    timeline = [(1e6 + ms, int(ms / 50.0) % N) for ms in t]
    times = np.arange(20.0, 6000.0, 900.0)
    b = bench.frames_behind(_shown(_poses(), times, (times / 50.0).astype(int)), timeline, _poses(), N)
    assert b["max"] == 0 and b["n"] == len(times)


def test_a_view_that_catches_up_after_a_long_stall_is_not_counted_a_lap_behind(bench):
    # up to date, then one 3 s frame (30 timeline frames: a whole loop), then up to date again
    times = np.r_[np.arange(10.0, 1500.0, 100.0), np.arange(4510.0, 6000.0, 100.0)]
    frames = (times / 1000.0 * FPS).astype(int)
    b = bench.frames_behind(_shown(_poses(), times, frames), _timeline(), _poses(), N)
    assert b["max"] == 0 and b["second_half"] == 0


def test_a_drawn_frame_just_ahead_of_the_sampled_timeline_is_not_a_loop_behind(bench):
    # the 5 ms timeline samples trail the drawn frame now and then: drawn 0 or 1 frame ahead, alternately
    times = np.arange(10.0, 6000.0, 100.0)
    frames = (times / 1000.0 * FPS).astype(int) + (np.arange(len(times)) + 1) % 2     # the first one ahead
    b = bench.frames_behind(_shown(_poses(), times, frames), _timeline(), _poses(), N)
    assert b["max"] == 0 and b["median"] == -0.5


def test_a_loop_too_short_to_tell_laps_apart_gives_no_figure(bench):
    poses = _poses()[:3]
    timeline = [(1e6 + ms, int(ms / 100.0) % 3) for ms in np.arange(0.0, 2000.0, 5.0)]
    times = np.arange(10.0, 2000.0, 100.0)
    shown = _shown(poses, times, (times / 100.0).astype(int) % 3)
    assert bench.frames_behind(shown, timeline, poses, 3) == {"n": 0}
