"""The figures of scripts/bench_elevation_accuracy.py on hand-made inputs with known answers."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

_PATH = Path(__file__).resolve().parent.parent / "scripts" / "bench_elevation_accuracy.py"


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("bench_elevation_accuracy", _PATH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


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
