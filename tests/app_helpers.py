"""Helpers for the app tests: a small simulated recording (pipeline.sim when available)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def small_recording(folder: Path, n_frames: int = 6, scenario: str = "field") -> Path:
    """A small simulated recording (``make_recording`` if it exists, else rendered here)."""
    folder = Path(folder)
    if (folder / "recording.json").exists():
        return folder
    try:
        from pipeline.sim.recordings import make_recording
        return Path(make_recording(scenario, folder, seed=0, n_frames=n_frames, progress=False))
    except ImportError:
        pass
    from pipeline.recording import write_recording
    from pipeline.sim.render import render_stereo
    from pipeline.sim.world import make_world
    from pipeline.types import CameraModel, camera_mount, pose_2d
    w = make_world(scenario, 0)
    cam = CameraModel(320, 240, 225.0, 225.0, 159.5, 119.5, 0.12)
    T_bc = camera_mount(0.5, 20.0)
    x0, y0, yaw = w.start_pose
    frames = []
    for k in range(n_frames):
        x = x0 + 0.3 * k * np.cos(yaw)
        y = y0 + 0.3 * k * np.sin(yaw)
        z = float(w.height_at(np.array([[x, y]]))[0])
        T_wb = pose_2d(x, y, yaw, z)
        r = render_stereo(w, cam, T_wb @ T_bc)
        frames.append((0.5 * k, r.left, r.right, T_wb))
    return write_recording(folder, camera=cam, T_body_camera=T_bc, frames=frames, name=f"{scenario} (test)",
                           goal_xy=tuple(w.goal_xy))
