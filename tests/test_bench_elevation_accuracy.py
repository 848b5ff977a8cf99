"""The figures of scripts/bench_elevation_accuracy.py on hand-made inputs with known answers."""

import numpy as np
import pytest

from script_helpers import load_script


@pytest.fixture(scope="module")
def bench():
    return load_script("bench_elevation_accuracy")


def test_error_shares_split_by_place_visibility_and_sign(bench):
    # errors: object seen +0.3 (SSE 0.09), object unseen -0.4 (0.16), near seen +0.1 and -0.1 (0.02),
    # open +0.1 twice (0.02): total 0.29
    err = np.array([0.3, -0.4, 0.1, -0.1, 0.1, 0.1])
    dist = np.array([0.0, 0.0, 0.2, 0.1, 1.0, 2.0])
    seen = np.array([True, False, True, True, True, False])
    sh = bench.error_shares(err, dist, seen)
    tot = 0.29
    assert sh["object, seen"] == pytest.approx({"cells": 1, "above": 0.09 / tot, "below": 0.0})
    assert sh["object, unseen"] == pytest.approx({"cells": 1, "above": 0.0, "below": 0.16 / tot})
    assert sh["near, seen"] == pytest.approx({"cells": 2, "above": 0.01 / tot, "below": 0.01 / tot})
    assert sh["near, unseen"]["cells"] == 0
    assert sh["open"] == pytest.approx({"cells": 2, "above": 0.02 / tot, "below": 0.0})
    assert sum(v["above"] + v["below"] for v in sh.values()) == pytest.approx(1.0)


def test_error_shares_of_a_perfect_map_are_zero(bench):
    sh = bench.error_shares(np.zeros(3), np.array([0.0, 0.2, 1.0]), np.ones(3, bool))
    assert all(v["above"] == 0.0 and v["below"] == 0.0 for v in sh.values())
    assert sum(v["cells"] for v in sh.values()) == 3


def test_true_disparity_is_the_recordings_own_and_refuses_another_world(bench, tmp_path):
    from pipeline.params import Params
    from pipeline.recording import open_recording
    from pipeline.sim.recordings import make_recording
    from pipeline.sim.world import make_world
    from pipeline.stereo import compute_disparity

    rec = open_recording(make_recording("kerb", tmp_path / "kerb", seed=3, n_frames=2, progress=False))
    left, right = rec.frames[1].load_pair(grey=True)
    t = bench.true_disparity(make_world("kerb", 3), rec, 1, 3, left)
    assert t.shape == left.shape and t.dtype == np.float32
    # the matcher's disparity of the stored pair agrees with it to a fraction of a pixel where both exist
    d = compute_disparity(left, right, Params().stereo).disparity
    both = np.isfinite(d) & np.isfinite(t)
    assert both.mean() > 0.5
    assert np.median(np.abs(d[both] - t[both])) < 0.25
    # another world (seed) or another frame's image is refused, not silently compared
    with pytest.raises(RuntimeError, match="frame 1"):
        bench.true_disparity(make_world("kerb", 4), rec, 1, 4, left)
    with pytest.raises(RuntimeError, match="frame 0"):
        bench.true_disparity(make_world("kerb", 3), rec, 0, 3, left)
