"""The app's state logic, free of viser so it can be tested without a browser.

* :class:`Timeline` -- frame slider, play/pause, step, speed, loop.  Playback is
  driven by wall-clock time: :meth:`Timeline.tick` returns the frame that
  *should* be on screen now, so a slow display drops frames instead of falling
  behind.
* :class:`Tuning` -- the subset of :mod:`pipeline.params` the side panel edits;
  every edit goes through :meth:`pipeline.params.Params.set` (validation lives
  there), refused edits keep the old value and return the reason.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

from pipeline.errors import InputError
from pipeline.params import Params, describe


class Timeline:
    """Current frame and playback of ``n_frames`` frames.

    Parameters
    ----------
    n_frames : int
        Number of frames (>= 1).
    fps : float
        Playback speed, frames per second.
    loop : bool
        Wrap to frame 0 at the end instead of stopping.
    clock : callable
        Seconds (monotonic); injectable for tests.
    """

    def __init__(self, n_frames: int, fps: float = 10.0, loop: bool = False, clock=time.monotonic):
        if n_frames < 1:
            raise ValueError(f"n_frames must be >= 1, got {n_frames}")
        self.n_frames = int(n_frames)
        self.fps = float(fps)
        self.loop = bool(loop)
        self.clock = clock
        self.frame = 0
        self.playing = False
        self._t0 = 0.0
        self._f0 = 0
        self._lock = threading.Lock()

    # ---------------------------------------------------------- control
    def clamp(self, k: int) -> int:
        return min(max(int(k), 0), self.n_frames - 1)

    def seek(self, k: int) -> int:
        """Go to frame ``k`` (clamped); playback continues from there."""
        with self._lock:
            self.frame = self.clamp(k)
            self._restart()
            return self.frame

    def step(self, delta: int) -> int:
        """Move ``delta`` frames (pauses playback); wraps only when looping."""
        with self._lock:
            self.playing = False
            k = self.frame + int(delta)
            if self.loop:
                k %= self.n_frames
            self.frame = self.clamp(k)
            return self.frame

    def play(self) -> None:
        with self._lock:
            if not self.loop and self.frame >= self.n_frames - 1:
                self.frame = 0          # play at the end restarts from the beginning
            self.playing = True
            self._restart()

    def pause(self) -> None:
        with self._lock:
            self.playing = False

    def toggle(self) -> bool:
        (self.pause if self.playing else self.play)()
        return self.playing

    def set_fps(self, fps: float) -> None:
        with self._lock:
            if not fps > 0:
                raise ValueError(f"fps must be > 0, got {fps}")
            self.fps = float(fps)
            self._restart()

    def set_n_frames(self, n: int) -> None:
        with self._lock:
            self.n_frames = max(int(n), 1)
            self.frame = self.clamp(self.frame)
            self._restart()

    def _restart(self):
        self._t0 = self.clock()
        self._f0 = self.frame

    # ---------------------------------------------------------- playback
    def tick(self) -> int:
        """The frame to show now; advances with wall time while playing."""
        with self._lock:
            if not self.playing:
                return self.frame
            k = self._f0 + int((self.clock() - self._t0) * self.fps + 1e-9)
            if k >= self.n_frames:
                if self.loop:
                    k %= self.n_frames
                    if k < self.frame:                  # wrapped: restart the clock at k
                        self._t0 = self.clock() - 0.0
                        self._f0 = k
                else:
                    k = self.n_frames - 1
                    self.playing = False
            self.frame = k
            return k


# ----------------------------------------------------------------- tuning
@dataclass(frozen=True)
class Tunable:
    """One parameter the side panel exposes as a slider."""

    section: str
    key: str
    label: str
    default: float
    min: float
    max: float
    step: float
    help: str

    @property
    def path(self) -> str:
        return f"{self.section}.{self.key}"


#: (section, key, label, slider min, slider max, step) -- bounds tightened from describe() to useful ranges.
_SLIDERS = (
    ("terrain", "h_max_m", "h_max (m)", 0.01, 0.5, 0.01),
    ("terrain", "max_slope_deg", "max slope (deg)", 1.0, 60.0, 1.0),
    ("terrain", "max_step_m", "max step (m)", 0.01, 0.5, 0.01),
    ("terrain", "min_veridicity", "min veridicity", 0.0, 1.0, 0.05),
    ("planning", "robot_radius_m", "robot radius (m)", 0.0, 1.0, 0.05),
    ("terrain", "cell_size_m", "cell size (m)", None, 1.0, None),
)


def tunables(params: Params | None = None) -> list[Tunable]:
    """The sliders, with defaults, bounds and help from :func:`pipeline.params.describe`."""
    meta = {(s, k): (d, m) for s, k, d, m in describe()}
    res = (params or Params()).elevation.resolution_m
    out = []
    for sec, key, label, lo, hi, step in _SLIDERS:
        default, m = meta[(sec, key)]
        if key == "cell_size_m":            # multiples of the map cell only, two at least (a plane)
            lo, step = 2 * res, res
        lo = max(lo, m["min"]) if m.get("min") is not None else lo
        if m.get("min_exclusive") and lo <= m["min"]:
            lo = m["min"] + step
        hi = min(hi, m["max"]) if m.get("max") is not None else hi
        hi = max(hi, lo)                    # (two cells of a map coarser than 0.5 m pass the 1 m default top)
        out.append(Tunable(sec, key, label, float(default), float(lo), float(hi), float(step), m["help"]))
    return out


class Tuning:
    """The current parameters, edited one value at a time.

    Every edit is validated by :meth:`Params.set`; a refused edit leaves the
    parameters unchanged and returns the :class:`InputError` message.
    """

    def __init__(self, params: Params | None = None):
        self.initial = params or Params()
        self.params = self.initial
        self.version = 0
        self._lock = threading.Lock()

    def edit(self, section: str, key: str, value) -> tuple[bool, str]:
        """Apply one edit; returns (accepted, message)."""
        with self._lock:
            try:
                new = self.params.set(section, key, value)
            except InputError as e:
                return False, str(e)
            if new != self.params:
                self.params = new
                self.version += 1
            return True, f"{section}.{key} = {getattr(getattr(new, section), key)}"

    def replace(self, params: Params) -> None:
        with self._lock:
            params.validate(source="parameters")
            self.params = params
            self.version += 1

    def reset(self) -> None:
        self.replace(self.initial)

    def value(self, section: str, key: str):
        return getattr(getattr(self.params, section), key)
