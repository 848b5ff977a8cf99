"""One background worker that always serves the latest request.

The GUI callbacks never compute: they describe what they want and
:meth:`LatestWorker.submit` it.  Requests go into named *slots*; a new request
in a slot replaces the one waiting there (stale requests are dropped, never
computed), and the worker runs one job at a time, so the scene is updated at
most once per computed result (newest wins).  An exception in a job is handed
to ``on_error`` (the app turns it into a notification) and the worker carries on.
"""

from __future__ import annotations

import threading
import traceback
from collections import OrderedDict
from typing import Callable


class LatestWorker:
    """A single daemon thread running the newest job of each slot.

    A failing idle job is retried after ``IDLE_RETRY_S`` (or the next request), and the same failure
    again is not handed to ``on_error`` again.

    Parameters
    ----------
    on_error : callable(slot, exception), optional
        Called (in the worker thread) when a job raises.
    idle : callable() -> bool, optional
        Called when no job waits; returns True when it did some work (e.g.
        processed one more frame ahead), False to sleep until a submit.
    """

    IDLE_RETRY_S = 2.0
    MAX_ERRORS = 200

    def __init__(self, on_error: Callable[[str, BaseException], None] | None = None,
                 idle: Callable[[], bool] | None = None, name: str = "app-worker"):
        self.on_error = on_error
        self.idle = idle
        self._pending: OrderedDict[str, Callable[[], object]] = OrderedDict()
        self._cv = threading.Condition()
        self._stop = False
        self._busy = False
        self.dropped = 0
        self.completed = 0
        self.errors: list[str] = []         # the last MAX_ERRORS failures, "slot: exception"
        self._last_idle_error = None
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def submit(self, slot: str, job: Callable[[], object]) -> None:
        """Queue ``job`` in ``slot``, replacing (dropping) any job still waiting there."""
        with self._cv:
            if slot in self._pending:
                self.dropped += 1
                del self._pending[slot]          # re-queue at the back: order of latest submits
            self._pending[slot] = job
            self._cv.notify_all()

    def pending(self) -> list[str]:
        with self._cv:
            return list(self._pending)

    def wait_idle(self, timeout: float = 10.0) -> bool:
        """Block until nothing waits or runs (for tests and exports); False on timeout."""
        with self._cv:
            return self._cv.wait_for(lambda: not self._pending and not self._busy, timeout)

    def stop(self, timeout: float = 5.0) -> None:
        with self._cv:
            self._stop = True
            self._pending.clear()
            self._cv.notify_all()
        if threading.current_thread() is not self._thread:
            self._thread.join(timeout)

    def _pause(self, seconds: float) -> None:
        """Between idle jobs: not busy; sleep ``seconds`` unless a request comes (or the worker stops)."""
        with self._cv:
            self._busy = False
            self._cv.notify_all()
            if not self._pending and not self._stop:
                self._cv.wait(seconds)

    def _run(self):
        while True:
            with self._cv:
                while not self._pending and not self._stop:
                    if self.idle is not None:
                        break
                    self._cv.wait()
                if self._stop:
                    return
                if self._pending:
                    slot, job = self._pending.popitem(last=False)
                else:
                    slot, job = "idle", self.idle
                self._busy = slot != "idle"      # idle prefetching does not count as busy
            try:
                did = job()
                if slot == "idle":
                    self._last_idle_error = None
                if slot == "idle" and not did:
                    self._pause(0.5)
                    continue
                if slot != "idle":
                    self.completed += 1
            except BaseException as e:  # noqa: BLE001 - a failed job must not kill the worker
                msg = f"{slot}: {e!r}"
                self.errors.append(msg)
                del self.errors[:-self.MAX_ERRORS]
                # the same idle work fails again when retried: report it once, and back off (below)
                repeat = slot == "idle" and msg == self._last_idle_error
                if slot == "idle":
                    self._last_idle_error = msg
                if not repeat:
                    try:
                        if self.on_error is None:  # pragma: no cover
                            traceback.print_exc()
                        else:
                            self.on_error(slot, e)
                    except Exception:  # pragma: no cover
                        traceback.print_exc()
                if slot == "idle":   # retried at once, it would fail thousands of times a second
                    self._pause(self.IDLE_RETRY_S)
            finally:
                with self._cv:
                    self._busy = False
                    self._cv.notify_all()
