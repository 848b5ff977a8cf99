"""Live exploration in the app: drive :class:`pipeline.explore.Explorer` one cycle at a time.

Free of viser so it is tested without a browser.  The app's worker calls
:meth:`ExploreRun.cycle` once per job and draws the state it returns; pausing
simply stops asking for cycles (the explorer's generator waits where it is),
so a paused run resumes exactly where it stopped.  Everything the run computes
is the pipeline's (``pipeline.explore``); this module only keeps the generator,
the goal and the pause flag, and turns an :class:`~pipeline.explore.ExploreState`
into the pieces the scene draws.
"""

from __future__ import annotations

import dataclasses
import threading

import numpy as np

from pipeline.errors import InputError
from pipeline.params import Params
from pipeline.session import Analysis

PERCEPTION = {"stereo matching": "stereo", "true disparity (fast)": "truth"}


def scenarios() -> tuple[str, ...]:
    from pipeline.sim.world import SCENARIOS
    return tuple(SCENARIOS)


class ExploreRun:
    """One simulated world and (once a goal is set) one exploration run in it.

    Parameters
    ----------
    scenario : str
        One of :data:`pipeline.sim.world.SCENARIOS`.
    seed : int
        World layout (and the renderer's noise).
    params : Params, optional
        Used for the next run started (a running explorer keeps its own).
    perception : {"stereo", "truth"}
        As :class:`pipeline.explore.Explorer`.
    """

    def __init__(self, scenario: str, seed: int = 0, params: Params | None = None, perception: str = "stereo"):
        from pipeline.sim.world import make_world
        self.scenario = scenario
        self.seed = int(seed)
        self.params = params or Params()
        self.perception = perception
        self.world = make_world(scenario, self.seed)        # InputError for an unknown scenario
        self.explorer = None
        self.state = None                                   # last ExploreState
        self.last_plan = None                               # the run's last plan (a state carries one or None)
        self.paused = False
        self.goal: tuple[float, float] | None = None
        self.goal_unplanned = False                         # a goal set (start, retarget) and no cycle run since
        self._gen = None
        self._lock = threading.Lock()

    # ------------------------------------------------------------ control
    @property
    def extent(self) -> tuple[float, float, float, float]:
        return self.world.geometry.extent

    @property
    def running(self) -> bool:
        """A run exists and has not ended (paused or not)."""
        return self._gen is not None and not self.finished

    @property
    def finished(self) -> bool:
        """The run's current leg has ended (reached, no_path, budget, error); a new goal runs it again."""
        return self.explorer is not None and self.explorer.status != "running"

    def check_goal(self, xy, params: Params | None = None) -> tuple[float, float]:
        """The goal as floats; InputError when it is not finite, lies outside the world or so near its edge
        that the rover would overhang it (:func:`pipeline.explore.check_goal_in_world`)."""
        try:
            g = (float(xy[0]), float(xy[1]))
        except (TypeError, ValueError, IndexError):
            raise InputError("goal", None, f"expected two numbers, got {xy!r}") from None
        if not all(np.isfinite(g)):
            raise InputError("goal", None, f"expected finite numbers, got {g}")
        from pipeline.explore import check_goal_in_world
        return check_goal_in_world(self.world, g, params if params is not None else self.params, "goal")

    def start(self, goal_xy=None, params: Params | None = None) -> None:
        """A new run from the world's start pose toward ``goal_xy`` (the world's goal when None).

        The explorer is built here (its ground-truth safety map takes a moment):
        call it from the worker, not from a GUI callback.  A paused run stays
        paused (its first cycle waits for :meth:`resume`).
        """
        from pipeline.explore import Explorer
        g = self.check_goal(goal_xy if goal_xy is not None else self.world.goal_xy, params)
        if params is not None:
            self.params = params
        ex = Explorer(self.world, g, self.params, seed=self.seed, perception=self.perception)
        with self._lock:
            self.explorer = ex
            self.goal = g
            self.state = None
            self.last_plan = None
            self.goal_unplanned = True
            self._gen = ex.step()

    def retarget(self, goal_xy) -> None:
        """Send the rover of the current run to ``goal_xy`` from where it stands (its map is kept);
        with no run yet, :meth:`start` one.  Call it from the worker (no cycle runs meanwhile).
        A paused run stays paused: the new goal is planned for at the first cycle after :meth:`resume`."""
        g = self.check_goal(goal_xy)
        if self.explorer is None:
            self.start(g)
            return
        with self._lock:
            if self._gen is not None:
                self._gen.close()       # suspended after its last cycle; the next generator goes on
            self.explorer.retarget(g)
            self.goal = g
            self.goal_unplanned = True
            self.last_plan = None       # the old goal's plan must not stand in for the new one's
            self._gen = self.explorer.step()

    def pause(self) -> None:
        self.paused = True

    def resume(self) -> None:
        self.paused = False

    def cycle(self):
        """Run one cycle (capture, map, plan, act); returns the new state, or None when
        there is nothing to do (no run, paused, or the run has ended).

        A cycle that raises ends the run (status ``"error"``, the one-line message as the
        reason; the last state stays) and the exception goes on to the caller, which reports it."""
        with self._lock:
            if self._gen is None or self.paused or self.finished:
                return None
            try:
                st = next(self._gen)
            except StopIteration:
                self._gen = None
                return None
            except Exception as e:              # the generator cannot go on
                self._gen = None
                msg = str(e) if isinstance(e, InputError) else f"{type(e).__name__}: {e}"
                self.explorer.fail(" ".join(f"cycle {self.explorer.cycle} failed: {msg}".split()))
                raise
            self.state = st
            if st.plan is not None:
                self.last_plan = st.plan
            self.goal_unplanned = False
            return st

    # ------------------------------------------------------------ drawing
    def analysis(self):
        """Chessboard, occupancy and cells of the last cycle's map (None before the first)."""
        st = self.state
        if st is None or st.chessboard is None:
            return None
        # the same record a recording's analysis is (the live map's frame: the captures so far)
        return Analysis(st.n_frames - 1, st.chessboard, st.occupancy, st.decomposition, dict(st.stage_ms))

    def shown_plan(self):
        """The cycle's plan, with the path the rover actually follows (kept plans included); a cycle
        without a plan (the arrival, a budget used up) shows the run's last plan, the one that led there."""
        st = self.state
        p = None if st is None else (st.plan if st.plan is not None else self.last_plan)
        if p is None:
            return None
        if st.path is not None and len(st.path):
            path = np.asarray(st.path, dtype=np.float64)
            if path.shape != np.asarray(p.path).shape or not np.allclose(path, p.path):
                f = getattr(st, "followed", None)
                if f is not None and np.asarray(f.path).shape == path.shape and np.allclose(f.path, path):
                    # the plan being followed, whole: its start, length, via-points and reason go with its
                    # path (the newest plan's start and reason with the kept path: plan.json's path did not
                    # begin at its start)
                    return f
                seg = np.diff(path[:, :2], axis=0)
                p = dataclasses.replace(p, path=path, length_m=float(np.hypot(seg[:, 0], seg[:, 1]).sum()),
                                        start=tuple(float(v) for v in path[0]))
        return p

    def T_world_camera(self) -> np.ndarray | None:
        """Camera pose of the last capture (where the shown images were taken)."""
        ex = self.explorer
        if ex is None or not ex.captures:
            return None
        return np.asarray(ex.captures[-1].T_world_body) @ ex.T_body_camera

    def last_left(self):
        ex = self.explorer
        if ex is None or not ex.captures:
            return None
        return ex.captures[-1].left

    def trajectory_xy(self) -> np.ndarray | None:
        st = self.state
        if st is None or st.trajectory is None or len(st.trajectory) == 0:
            return None
        return np.asarray(st.trajectory, dtype=np.float64)[:, 1:3]

    def status_line(self) -> str | None:
        """The app's status line for where the run is (None before a goal)."""
        if self.explorer is None:
            return None
        st = self.state
        gx, gy = self.goal
        status = self.explorer.status
        if status == "running" and self.goal_unplanned:
            if st is None:
                return (f"run to ({gx:.2f}, {gy:.2f}) **paused** before its first cycle: Resume (P) starts it"
                        if self.paused else f"starting a run to ({gx:.2f}, {gy:.2f}) …")
            if self.paused:
                return (f"exploring **{self.scenario}**: **paused** with a new goal ({gx:.2f}, {gy:.2f}); "
                        "Resume (P) replans from where the rover stands, with the map it has")
            return f"new goal ({gx:.2f}, {gy:.2f}): replanning from where the rover stands, with the map it has"
        state = "paused" if (self.paused and status == "running") else status
        if st is None or status == "error":
            return f"exploring **{self.scenario}**: {state}: {self.explorer.reason}"
        return f"exploring **{self.scenario}**: {state}, cycle {st.cycle}: {st.event}"

    def summary_md(self) -> str:
        """Markdown line of where the run is."""
        st = self.state
        if self.explorer is None:
            return (f"**{self.scenario}** (seed {self.seed}): click a goal anywhere in the world, "
                    "or press *Start with the world's goal*."
                    + ("\n\n**paused**: the run will wait before its first cycle for *Resume* (P)."
                       if self.paused else ""))
        gx, gy = self.goal
        status = self.explorer.status
        state = "paused" if (self.paused and status == "running") else status
        if st is None:
            if state == "running":
                return f"starting a run to ({gx:.2f}, {gy:.2f}) …"
            line = f"**{state}** before the first cycle · goal ({gx:.2f}, {gy:.2f})"
        else:
            d = float(np.hypot(st.pose[0] - gx, st.pose[1] - gy))
            line = (f"**{state}** · cycle {st.cycle} · {st.n_frames} frames · "
                    f"{self.explorer.distance_m:.2f} m driven · {d:.2f} m to the goal · "
                    f"collisions **{st.collisions}**\n\n{st.event}")
        if status != "running":
            line += f"\n\n{self.explorer.reason}"
            if self.paused:
                line += "\n\n**paused**: a new goal waits for *Resume* (P)"
        elif self.paused and self.goal_unplanned:
            line += (f"\n\nnew goal ({gx:.2f}, {gy:.2f}) set while paused: *Resume* (P) replans from where "
                     "the rover stands" if st is not None else "\n\n*Resume* (P) starts the run")
        if self.explorer.legs:
            line += f"\n\nleg {len(self.explorer.legs) + 1} (a new goal from where the rover stood; map kept)"
        return line
