"""The app's state logic without a browser: timeline, latest-wins worker, parameter edits."""

from __future__ import annotations

import threading
import time

import pytest

from app.state import Timeline, Tuning, tunables
from app.worker import LatestWorker
from pipeline.params import Params


class FakeClock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


# ------------------------------------------------------------------ timeline
def test_timeline_step_and_clamp():
    tl = Timeline(5)
    assert tl.step(1) == 1
    assert tl.step(10) == 4          # clamped at the last frame
    assert tl.step(-10) == 0         # clamped at the first
    assert tl.seek(3) == 3
    assert tl.seek(-7) == 0
    assert tl.seek(99) == 4


def test_timeline_step_wraps_only_when_looping():
    tl = Timeline(4, loop=True)
    tl.seek(3)
    assert tl.step(1) == 0
    assert tl.step(-1) == 3


def test_timeline_plays_with_wall_time_and_drops_frames():
    clk = FakeClock()
    tl = Timeline(10, fps=10.0, clock=clk)
    tl.play()
    assert tl.tick() == 0
    clk.t += 0.1
    assert tl.tick() == 1
    clk.t += 0.35                    # a slow display: frames 2, 3 are skipped, not queued
    assert tl.tick() == 4
    clk.t += 10.0                    # past the end without loop: stop on the last frame
    assert tl.tick() == 9
    assert not tl.playing


def test_timeline_loop_wraps_playback():
    clk = FakeClock()
    tl = Timeline(4, fps=10.0, loop=True, clock=clk)
    tl.seek(2)
    tl.play()
    clk.t += 0.25                    # 2 + 2.5 frames -> 4 -> wraps to 0
    assert tl.tick() == 0
    assert tl.playing
    clk.t += 0.1
    assert tl.tick() == 1


def test_timeline_play_at_end_restarts_and_step_pauses():
    clk = FakeClock()
    tl = Timeline(3, clock=clk)
    tl.seek(2)
    tl.play()
    assert tl.frame == 0 and tl.playing
    tl.step(1)
    assert not tl.playing and tl.frame == 1
    assert tl.toggle() is True and tl.toggle() is False


def test_timeline_speed_change_keeps_position():
    clk = FakeClock()
    tl = Timeline(100, fps=10.0, clock=clk)
    tl.play()
    clk.t += 1.0
    assert tl.tick() == 10
    tl.set_fps(20.0)
    clk.t += 0.5
    assert tl.tick() == 20
    with pytest.raises(ValueError):
        tl.set_fps(0)


def test_timeline_shrinking_clamps_frame():
    tl = Timeline(10)
    tl.seek(8)
    tl.set_n_frames(4)
    assert tl.frame == 3


# ------------------------------------------------------------------ worker
def test_worker_runs_only_the_latest_request_after_the_current_one():
    started = threading.Event()
    release = threading.Event()
    ran = []

    def slow():
        started.set()
        release.wait(5)
        ran.append("slow")

    w = LatestWorker()
    try:
        w.submit("render", slow)
        assert started.wait(5)
        for i in range(50):                       # a burst while the worker is busy
            w.submit("render", lambda i=i: ran.append(i))
        release.set()
        assert w.wait_idle(5)
        assert ran == ["slow", 49]
        assert w.dropped == 49
    finally:
        w.stop()


def test_worker_slots_are_independent_and_ordered():
    gate = threading.Event()
    ran = []
    w = LatestWorker()
    try:
        w.submit("block", lambda: gate.wait(5))
        time.sleep(0.05)
        w.submit("render", lambda: ran.append("r1"))
        w.submit("export", lambda: ran.append("e"))
        w.submit("render", lambda: ran.append("r2"))   # replaces r1, moves behind the export
        gate.set()
        assert w.wait_idle(5)
        assert ran == ["e", "r2"]
    finally:
        w.stop()


def test_worker_exception_becomes_a_notification_not_a_crash():
    seen = []
    w = LatestWorker(on_error=lambda slot, e: seen.append((slot, str(e))))
    try:
        w.submit("render", lambda: 1 / 0)
        assert w.wait_idle(5)
        w.submit("render", lambda: seen.append("still alive"))
        assert w.wait_idle(5)
        assert seen[0][0] == "render" and "division" in seen[0][1]
        assert seen[1] == "still alive"
    finally:
        w.stop()


def test_worker_idle_work_yields_to_requests():
    done = []
    count = {"n": 0}

    def idle():
        if count["n"] >= 3:
            return False
        count["n"] += 1
        time.sleep(0.02)
        return True

    w = LatestWorker(idle=idle)
    try:
        w.submit("render", lambda: done.append(count["n"]))
        assert w.wait_idle(5)
        time.sleep(0.3)
        assert count["n"] == 3                # idle work ran to completion afterwards
        assert done and done[0] <= 1          # the request did not wait for all idle work
    finally:
        w.stop()


def test_a_failing_idle_job_backs_off_and_is_reported_once():
    # an unreadable frame or an impossible parameter makes the idle prefetch fail at every try: it was
    # retried at once, thousands of times a second, each time notifying every tab
    seen, tries = [], []

    def idle():
        tries.append(time.monotonic())
        raise ValueError("frame 4 unreadable")

    class Quick(LatestWorker):
        IDLE_RETRY_S = 0.2

    w = Quick(on_error=lambda slot, e: seen.append((slot, str(e))), idle=idle)
    try:
        time.sleep(1.0)
        assert 2 <= len(tries) <= 7            # about one try per IDLE_RETRY_S
        assert seen == [("idle", "frame 4 unreadable")]
        w.submit("render", lambda: seen.append("request served"))
        assert w.wait_idle(5) and seen[-1] == "request served"
        assert len(w.errors) == len(tries) <= w.MAX_ERRORS
    finally:
        w.stop()


# ------------------------------------------------------------------ tuning
def test_tunables_come_from_params_describe():
    ts = {t.path: t for t in tunables()}
    assert set(ts) == {"terrain.h_max_m", "terrain.max_slope_deg", "terrain.max_step_m",
                       "terrain.min_veridicity", "planning.robot_radius_m", "terrain.cell_size_m"}
    d = Params()
    assert ts["terrain.h_max_m"].default == d.terrain.h_max_m
    assert ts["terrain.cell_size_m"].step == d.elevation.resolution_m
    for t in ts.values():
        assert t.min <= t.default <= t.max
        assert t.help


def test_valid_edit_is_applied():
    tu = Tuning()
    ok, msg = tu.edit("terrain", "h_max_m", 0.2)
    assert ok and tu.params.terrain.h_max_m == 0.2 and tu.version == 1
    assert "0.2" in msg


def test_invalid_edit_is_refused_with_a_message():
    tu = Tuning()
    ok, msg = tu.edit("terrain", "cell_size_m", 0.13)       # not a multiple of the 0.05 m map cell
    assert not ok
    assert "terrain.cell_size_m" in msg and "multiple" in msg
    assert tu.params == Params() and tu.version == 0
    ok, msg = tu.edit("terrain", "max_slope_deg", 95.0)
    assert not ok and "at most" in msg


def test_reset_returns_to_the_initial_parameters():
    tu = Tuning()
    tu.edit("planning", "robot_radius_m", 0.5)
    tu.reset()
    assert tu.params == Params()


def test_the_cell_size_slider_holds_two_cells_of_a_coarse_map():
    """Its minimum is two map cells: at a 0.6 m map that passed the 1 m top of its range and the app did
    not start (review)."""
    p = Params.load(None, ["elevation.resolution_m=0.6", "terrain.cell_size_m=1.2"])
    t = {x.path: x for x in tunables(p)}["terrain.cell_size_m"]
    assert t.min == pytest.approx(1.2) and t.max >= t.min and t.step == pytest.approx(0.6)
