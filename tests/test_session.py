"""pipeline.session.Session's stage caches: what is served again, what is recomputed."""

from __future__ import annotations

import dataclasses

import pytest

from app_helpers import small_recording
from pipeline.params import Params
from pipeline.recording import open_recording
from pipeline.session import Session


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


def test_every_frame_stays_cached_through_a_long_playback(rec):
    # 40 frames (the recording's 3, repeated): after analysing them all, the first is still served
    # from the cache (playback and scrubbing revisit every frame)
    s = Session(rec, Params(), frame_indices=[0, 1, 2] * 13 + [0])
    assert s.n_frames == 40
    first = s.analysis(0)
    for k in range(1, s.n_frames):
        s.analysis(k)
    assert s.has_analysis(0) and s.analysis(0) is first
