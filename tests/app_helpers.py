"""Helpers for the app tests: a small simulated recording, a free port, an App without a browser."""

from __future__ import annotations

import socket
from pathlib import Path


def small_recording(folder: Path, n_frames: int = 6, scenario: str = "field") -> Path:
    """A small simulated recording (the demo drive of ``scenario``, seed 0, ``n_frames`` frames)."""
    from pipeline.sim.recordings import make_recording
    folder = Path(folder)
    if (folder / "recording.json").exists():
        return folder
    return Path(make_recording(scenario, folder, seed=0, n_frames=n_frames, progress=False))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def quiet_app(folder: Path, n_frames: int):
    """An :class:`app.core.App` on a small recording, 127.0.0.1, notifications collected in ``app.notes``.

    The caller stops it (``app.stop()``).
    """
    from app.core import App
    a = App(small_recording(folder, n_frames=n_frames), port=free_port(), light=True, verbose=False,
            prefetch=False)
    a.notes = []
    a.notify = lambda title, body, client=None, color="red", seconds=8.0: a.notes.append((title, body))
    assert a.worker.wait_idle(60)
    return a
