"""Shared fixtures: small recordings written with the project's own writer."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pipeline.recording import write_recording
from pipeline.types import CameraModel, camera_mount, pose_2d

ROOT = Path(__file__).resolve().parent.parent
ARTIFACTS = ROOT / "test-artifacts"


def make_tiny_recording(folder: Path, n_frames: int = 3, width: int = 64, height: int = 48) -> Path:
    """A valid recording of random-texture pairs (not a scene: for format tests)."""
    rng = np.random.default_rng(0)
    cam = CameraModel(width, height, 50.0, 50.0, (width - 1) / 2, (height - 1) / 2, 0.1)
    frames = []
    for k in range(n_frames):
        img = rng.integers(0, 255, (height, width), dtype=np.uint8)
        frames.append((0.1 * k, img, np.roll(img, -3, axis=1), pose_2d(0.2 * k, 0.0, 0.0)))
    return write_recording(folder, camera=cam, T_body_camera=camera_mount(0.5, 20.0), frames=frames,
                           name="tiny", goal_xy=(3.0, 0.5))


@pytest.fixture
def tiny_recording(tmp_path) -> Path:
    return make_tiny_recording(tmp_path / "rec")


def edit_json(folder: Path, fn) -> Path:
    """Apply ``fn(doc)`` to a recording's JSON in place."""
    p = folder / "recording.json"
    doc = json.loads(p.read_text())
    fn(doc)
    p.write_text(json.dumps(doc))
    return folder
