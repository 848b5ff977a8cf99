"""The side panel: timeline, layers and legends, tuning, goal/inspect, stats, files.

All controls are created once on the server's shared GUI, so every tab sees
(and drives) the same session.  Callbacks only edit state and ask the app for
a render; values the server itself assigns (``event.client is None``) are
ignored so that syncing a control never triggers work.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import replace

import cv2
import numpy as np

from app import colors
from app.scene import LAYERS
from app.state import tunables
from pipeline.errors import InputError
from pipeline.params import Params

LAYER_LABELS = {"terrain": "elevation mesh", "chessboard": "chessboard (cell planes)",
                "occupancy": "occupancy grid", "cells": "convex cells", "graph": "connectivity graph",
                "via_points": "via-points", "path": "path (spline)", "robot": "robot + camera frustum",
                "trajectory": "driven trajectory", "goal": "goal", "auxiliary": "auxiliary point",
                "inspect": "inspected point", "bounds": "world bounds (explore)"}
TIMING_SERIES = ("fuse", "terrain_ms", "occupancy_ms", "decomposition_ms", "plan", "draw", "total")
SERIES_COLORS = ("#888", "#2ca02c", "#9467bd", "#ff7f0e", "#17becf", "#d62728", "#000")


START_WORLD_GOAL = "Start with the world's goal"
START_OVER = "Start over with the world's goal"
#: what a plan's status says in the panel (plan.json's words are the contract's)
PLAN_WORDS = {"reached": "path to the goal", "auxiliary": "path to an auxiliary point", "no_path": "no path"}
INSPECT_HINT = "*Shift+click (or 'click sets: inspect') a cell to see its measures and why it got its class.*"


def _digits(*xs: float) -> int:
    """Decimals that show every one of ``xs`` exactly (at most 7), as a slider's precision."""
    out = 0
    for x in xs:
        d = 0
        while d < 7 and float(x) != round(float(x), d):
            d += 1
        out = max(out, d)
    return out


def _thumb(img: np.ndarray, width: int = 320) -> np.ndarray:
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
    h, w = img.shape[:2]
    if w > width:
        img = cv2.resize(img, (width, int(round(h * width / w))), interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(img)


def _set(handle, attr: str, value) -> None:
    """Assign a GUI property only when it changed (every assignment is a message)."""
    if getattr(handle, attr) != value:
        setattr(handle, attr, value)


def _degrees(angle_rad) -> str:
    """Whole degrees of an angle, "0" rather than "-0" (and "nan" for a non-finite angle)."""
    d = float(np.degrees(angle_rad))
    return f"{round(d)}" if math.isfinite(d) else f"{d}"


def _count(n: int, noun: str) -> str:
    """"1 frame", "2 frames"."""
    return f"{n} {noun}" if n == 1 else f"{n} {noun}s"


class Panel:
    """Builds the GUI of one :class:`app.core.App` and keeps it in sync."""

    def __init__(self, app):
        self.app = app
        gui = app.server.gui
        self.gui = gui
        gui.configure_theme(control_width="large", dark_mode=False, show_logo=False)
        self.status = gui.add_markdown("starting …")
        self._status_base, self._status_until = "", None     # (see set_status)
        self._status_lock = threading.Lock()
        self.progress = gui.add_progress_bar(0.0, visible=False)

        # ---------------------------------------------------- timeline
        with gui.add_folder("Timeline"):
            # 1-based, like the "frame k / n" label beside it
            self.frame = gui.add_slider("frame", 1, 2, 1, 1, hint="frame of the recording (map as it was then)")
            self.buttons = gui.add_button_group("playback", ("|◀", "◀", "play/pause", "▶", "▶|"),
                                                hint="first, step back, play/pause, step forward, last "
                                                     "(keys: H, J, K, L, G)")
            self.speed = gui.add_slider("speed (frames/s)", 1, 30, 1, 10)
            self.loop = gui.add_checkbox("loop", False)
            self.frame_info = gui.add_markdown("")
        self.frame.on_update(self._on_frame_slider)
        self.buttons.on_click(self._on_buttons)
        self.speed.on_update(self._on_speed)
        self.loop.on_update(lambda ev: setattr(self.app.timeline, "loop", bool(self.loop.value)))
        # J / K / L as in video players, H / G first / last (vim's G); no arrow or Home/End keys, which sliders
        # use, and none of W A S D Q E, which move viser's camera
        for label, key, fn in (("Play / pause", "K", self._toggle), ("Step back", "J", lambda: self._step(-1)),
                               ("Step forward", "L", lambda: self._step(1)),
                               ("First frame", "H", lambda: self._seek(0)),
                               ("Last frame", "G", lambda: self._seek(10**9))):
            cmd = gui.add_command(label, hotkey=key)
            cmd.on_trigger(lambda ev, fn=fn: fn())

        tabs = gui.add_tab_group()
        # ---------------------------------------------------- view
        with tabs.add_tab("View"):
            self.rec_dropdown = gui.add_dropdown("recording", ["(none)"], initial_value="(none)")
            self.rec_path = gui.add_text("path", "", hint="a recording folder; press Open")
            self.rec_open = gui.add_button("Open path")
            self.rec_info = gui.add_markdown("")
            self.rec_dropdown.on_update(self._on_rec_dropdown)
            self.rec_open.on_click(lambda ev: self.app.load_recording(self.rec_path.value, client=ev.client))
            # the legend above the (long) layer list, so that it shows without scrolling
            with gui.add_folder("Legend"):
                self.legend_height = gui.add_html(colors.height_legend_html(0.0, 1.0))
                self.legend_class = gui.add_html(colors.class_legend_html())
                self.legend_occ = gui.add_html(colors.occupancy_legend_html())
                self.legend_scene = gui.add_html(colors.scene_legend_html())
            with gui.add_folder("Layers"):
                self.layer_boxes = {}
                for name in LAYERS:
                    cb = gui.add_checkbox(LAYER_LABELS[name], self.app.scene.visible[name])
                    cb.on_update(lambda ev, name=name: self._on_layer(name, ev.target.value))
                    self.layer_boxes[name] = cb
                self.color_mode = gui.add_dropdown("mesh colour", ("height", "chessboard class"),
                                                   initial_value="height")
                self.color_mode.on_update(self._on_color_mode)
                self.mesh_detail = gui.add_dropdown(
                    "mesh detail", ("full", "half"), initial_value="half" if self.app.scene.mesh_stride > 1 else "full",
                    hint="half: every other map cell (4x fewer triangles), for slow or software-rendered browsers")
                self.mesh_detail.on_update(self._on_mesh_detail)
                self.occ_raw = gui.add_checkbox("occupancy: raw", True)
                self.occ_infl = gui.add_checkbox("occupancy: inflated", True)
                self.occ_raw.on_update(self._on_occ)
                self.occ_infl.on_update(self._on_occ)
            with gui.add_folder("Camera"):
                blank = np.zeros((60, 80, 3), np.uint8)
                self.img_left = gui.add_image(blank, label="left image", format="jpeg", jpeg_quality=80)
                self.img_disp = gui.add_image(blank, label="disparity (warm = near)", format="jpeg",
                                              jpeg_quality=85)

        # ---------------------------------------------------- tuning
        with tabs.add_tab("Tune"):
            self.sliders = {}
            for t in tunables(self.app.tuning.params):
                v = min(max(self.app.tuning.value(t.section, t.key), t.min), t.max)
                s = gui.add_slider(t.label, t.min, t.max, t.step, v, hint=t.help)
                s.on_update(lambda ev, path=t.path: self._on_param(ev, self.sliders[path][0]))
                self.sliders[t.path] = (t, s)
            self.param_values = gui.add_markdown("")
            self.sync_params()      # (values from --config beyond a slider's range widen it)
            self.reset = gui.add_button("Reset parameters")
            self.reset.on_click(self._on_reset)
        # ---------------------------------------------------- goal / inspect
        with tabs.add_tab("Goal"):
            self.click_mode = gui.add_dropdown("click sets", ("goal", "inspect"), initial_value="goal",
                                               hint="what a click on the terrain does (Shift+click always inspects)")
            self.click_mode.on_update(lambda ev: setattr(self.app, "click_mode", self.click_mode.value))
            self.goal_md = gui.add_markdown("no goal: click on the terrain")
            self.plan_md = gui.add_markdown("")
            self.clear_goal = gui.add_button("Clear goal")
            self.clear_goal.on_click(self._on_clear_goal)
            self.inspect_md = gui.add_markdown(INSPECT_HINT)
        # ---------------------------------------------------- live exploration
        with tabs.add_tab("Explore"):
            from app.explore import PERCEPTION, scenarios
            gui.add_markdown("A simulated rover that knows only the goal and what its stereo head sees: "
                             "pick a world, then **click a goal anywhere** in it (far outside what is known is "
                             "fine) and watch it explore.")
            scs = scenarios()
            self.ex_scenario = gui.add_dropdown("scenario", scs, initial_value=scs[0])
            self.ex_seed = gui.add_number("seed", 0, min=0, max=2**53 - 1, step=1)   # (the browser's exact integers)
            self.ex_perception = gui.add_dropdown("perception", tuple(PERCEPTION),
                                                  initial_value=tuple(PERCEPTION)[0])
            self.ex_open = gui.add_button("Open world")
            self.ex_open.on_click(self._on_ex_open)
            self.ex_start = gui.add_button(START_OVER, disabled=True,
                                          hint="a new run from the start pose toward the world's goal, with "
                                               "the current parameters (a click on the terrain sends the rover "
                                               "on from where it is)")
            self.ex_start.on_click(self._on_ex_start)
            self.ex_pause = gui.add_button("Pause", disabled=True, hint="pause or resume the run (key P)")
            self.ex_pause.on_click(lambda ev: self.app.explore_pause())
            self.ex_replay = gui.add_button("Save run and replay it as a recording", disabled=True)
            self.ex_replay.on_click(lambda ev: self.app.replay_explore(client=ev.client))
            self.ex_leave = gui.add_button("Back to the recording", disabled=True)
            self.ex_leave.on_click(lambda ev: self.app.leave_explore())
            self.ex_md = gui.add_markdown("")
        cmd = gui.add_command("Pause / resume exploration", hotkey="P")
        cmd.on_trigger(lambda ev: self.app.explore_pause())
        # ---------------------------------------------------- stats
        with tabs.add_tab("Stats"):
            self.stats_md = gui.add_markdown("")
            z = np.zeros(2)
            self.plot = gui.add_uplot(
                tuple([np.arange(2.0)] + [z] * len(TIMING_SERIES)),
                tuple([{"label": "update"}] + [{"label": s.replace("_ms", ""), "stroke": c, "width": 1.5}
                                               for s, c in zip(TIMING_SERIES, SERIES_COLORS)]),
                title="per-stage time (ms) per update", aspect=1.3,
                scales={"x": {"time": False}})
            self.timing_md = gui.add_markdown("")
        # ---------------------------------------------------- files
        with tabs.add_tab("Files"):
            gui.add_markdown("Download the current frame's products (contract formats):")
            self.exports = {}
            for what, label in (("elevation", "elevation.npz"), ("chessboard", "chessboard.npz"),
                                ("occupancy", "occupancy.npz"), ("plan", "plan.json"),
                                ("glb", "mesh (GLB)"), ("ply", "mesh (PLY)"),
                                ("pgm", "obstacles for nav2 (map_server PGM + YAML)"),
                                ("pgm_planner", "planner's inflated grid (PGM + YAML)"), ("params", "parameters (TOML)")):
                b = gui.add_button(label, icon=None)
                b.on_click(lambda ev, what=what: self._on_export(ev, what))
                self.exports[what] = b
            self.upload = gui.add_upload_button("Load parameters (TOML)", mime_type=".toml")
            self.upload.on_upload(self._on_upload)
        self._refresh_param_md()
        self._last_img_t = 0.0
        self._last_plot_t = 0.0
        self._img_k = None
        self._progress_n = None     # frames fused when the progress bar was last set

    # ------------------------------------------------------------ from the app
    def set_status(self, text: str, seconds: float | None = None) -> None:
        """The status line.  A notification's text (``seconds`` its time on screen) gives way to the status
        it replaced once that time has passed (:meth:`expire_status`): "Cannot export: no goal set" stayed
        at the top of the panel through every later action that succeeded (QA)."""
        with self._status_lock:
            if seconds is None:
                self._status_base, self._status_until = text, None
            else:
                self._status_until = time.monotonic() + seconds
            _set(self.status, "content", text)

    def expire_status(self) -> None:
        """Put the status back from a notification's text whose time has passed (called by the app's tick)."""
        with self._status_lock:     # (a notification set meanwhile by a worker is not put back at once)
            until = self._status_until
            if until is not None and time.monotonic() >= until:
                self._status_until = None
                _set(self.status, "content", self._status_base)

    def set_progress(self, n: int, total: int) -> None:
        self._progress_n = n
        self.progress.value = 100.0 * n / max(total, 1)
        self.progress.visible = n < total
        if n >= total:
            self.set_status("the frame fused" if total == 1 else f"all {total} frames fused")
        else:
            self.set_status(f"fusing frames ahead: {n}/{total}")

    def on_recording(self, rec, sess) -> None:
        from app.core import list_recordings
        choices = list_recordings()
        label = self.app.recording_label
        name = label if label in choices else rec.root.name
        if name not in choices:
            choices = choices + [name]
        self._suppress_rec = True
        self.rec_dropdown.options = tuple(choices)
        self.rec_dropdown.value = name
        self._suppress_rec = False
        self.rec_path.value = str(rec.root)
        self.rec_info.content = rec.summary().replace(f"{rec.root}: ", "")
        self._img_k = None
        self.frame.max = max(sess.n_frames, 2)      # (a slider needs max > min: one frame disables it)
        self.frame.value = 1
        self.frame.disabled = sess.n_frames < 2
        self.set_status(f"opened **{rec.name}** ({_count(sess.n_frames, 'frame')})")

    def sync_frame(self, k: int) -> None:
        self.frame.value = int(k) + 1

    def sync_playing(self, playing: bool) -> None:
        pass

    def sync_params(self) -> None:
        """Sliders on the parameters in force (after a load or a reset): their bounds and steps follow
        (the cell size steps by the map resolution in force), and a loaded value beyond a slider's range
        widens it rather than being clamped away by the next nudge."""
        fresh = {t.path: t for t in tunables(self.app.tuning.params)}
        for path, (t, s) in list(self.sliders.items()):
            t = fresh.get(path, t)
            v = float(self.app.tuning.value(t.section, t.key))
            self._fit_slider(t, s, v)
            s.value = v
        self._refresh_param_md()

    def _fit_slider(self, t, s, v: float) -> None:
        """Slider ``s`` on tunable ``t``'s bounds and step, widened to take ``v`` (a value beyond the
        slider the parameter allows: else the browser clamps it away at the next nudge or blur)."""
        t = replace(t, min=min(t.min, v), max=max(t.max, v))
        for attr in ("min", "max", "step"):
            _set(s, attr, getattr(t, attr))
        _set(s, "precision", _digits(t.min, t.max, t.step, v))   # (viser sets it only at creation)
        self.sliders[t.path] = (t, s)

    def on_frame(self, v, thumbs) -> None:
        """``thumbs``: (left RGB, disparity RGB, valid fraction) of the frame, or None (playing, not cached)."""
        sess = self.app.session
        _set(self.frame, "value", int(v.k) + 1)
        x, y, yaw = v.pose
        valid = f" · valid disparity {thumbs[2]:.0%}" if thumbs is not None else ""
        _set(self.frame_info, "content", f"frame **{v.k + 1} / {sess.n_frames}** · robot ({x:.2f}, {y:.2f}) m, "
                                         f"yaw {_degrees(yaw)}°{valid}")
        now = time.monotonic()
        if thumbs is not None and self._img_k != v.k and (not self.app.timeline.playing or now - self._last_img_t > 0.25):
            self._last_img_t = now
            self._img_k = v.k
            self.img_left.image = thumbs[0]
            self.img_disp.image = thumbs[1]
        _set(self.legend_height, "content", colors.height_legend_html(*v.zrange))
        self._plan_md(v)
        self._refresh_inspect()
        n = getattr(sess, "n_processed", None)
        if n is not None and n != self._progress_n:    # (the render may have fused frames the idle step did not)
            self.set_progress(n, sess.n_frames)

    def _plan_md(self, v) -> None:
        p = v.plan if v is not None else None
        goal = v.goal if v is not None else None
        if goal is None:
            _set(self.goal_md, "content", "no goal: click on the terrain")
        else:
            _set(self.goal_md, "content", f"goal ({goal[0]:.2f}, {goal[1]:.2f}) m")
        if p is None:
            _set(self.plan_md, "content", "")
        else:
            tgt = f" → target ({p.target[0]:.2f}, {p.target[1]:.2f})" if p.target is not None else ""
            # (a no_path plan has no length or via-points to speak of: its reason says why)
            size = "" if p.status == "no_path" else (f" · length **{p.length_m:.2f} m** · "
                                                     f"{len(p.via_points)} via-points")
            _set(self.plan_md, "content", f"**{PLAN_WORDS.get(p.status, p.status)}**{tgt}{size}\n\n{p.reason}")

    def on_explore(self, v, run) -> None:
        """Show where the live run is (``run`` None: back in recording mode)."""
        exploring = run is not None
        for h in (self.frame, self.speed, self.loop):      # the timeline is the recording's
            _set(h, "disabled", exploring)
        if not exploring and self.app.session is not None and self.app.session.n_frames < 2:
            _set(self.frame, "disabled", True)             # one frame: nothing to scrub
        _set(self.buttons, "visible", not exploring)       # (viser cannot disable a button group)
        _set(self.ex_start, "disabled", not exploring)
        # before any run there is nothing to start over: the button starts the first run
        _set(self.ex_start, "label", START_WORLD_GOAL if (exploring and run.explorer is None) else START_OVER)
        _set(self.ex_leave, "disabled", not exploring)
        _set(self.ex_pause, "disabled", not (exploring and (run.paused or (run.explorer is not None
                                                                            and not run.finished))))
        _set(self.ex_replay, "disabled", not (exploring and run.explorer is not None and bool(run.explorer.captures)))
        _set(self.ex_pause, "label", "Resume" if exploring and run.paused else "Pause")
        if not exploring:
            _set(self.ex_md, "content", "")
            return
        md = run.summary_md()
        if run.explorer is not None and self.app.tuning.params != run.explorer.params:
            md += "\n\n*Parameter edits apply when the run starts over (Start over).*"
        _set(self.ex_md, "content", md)
        st = run.state
        if st is not None:
            x, y, yaw = st.pose
            _set(self.frame_info, "content", f"exploring **{run.scenario}** · cycle **{st.cycle}** · "
                                             f"robot ({x:.2f}, {y:.2f}) m, yaw {_degrees(yaw)}°")
            left = run.last_left()
            now = time.monotonic()
            if left is not None and self._img_k != ("explore", st.n_frames) and now - self._last_img_t > 0.25:
                if not isinstance(self._img_k, tuple):      # the recording's disparity is not this world's
                    self.img_disp.image = np.zeros((60, 80, 3), np.uint8)
                self._last_img_t = now
                self._img_k = ("explore", st.n_frames)
                self.img_left.image = _thumb(left)
        else:
            _set(self.frame_info, "content", f"exploring **{run.scenario}** (seed {run.seed})")
        if v is not None:
            _set(self.legend_height, "content", colors.height_legend_html(*v.zrange))
            self._plan_md(v)
            self._refresh_inspect()
        else:
            self._plan_md(None)
            if run.goal is not None:
                _set(self.goal_md, "content", f"goal ({run.goal[0]:.2f}, {run.goal[1]:.2f}) m")

    def on_stats(self, v, row: dict) -> None:
        an = v.analysis
        em = v.emap
        res = em.geometry.resolution_m
        known = int(np.isfinite(em.height).sum())
        lines = [f"**coverage** {known * res * res:.1f} m² ({known} map cells)"]
        if an is not None:
            from pipeline.terrain import TerrainClass
            cls = np.asarray(an.chessboard.cls)
            counts = np.bincount(cls.ravel(), minlength=5)
            lines.append("**chessboard** " + " · ".join(f"{TerrainClass(c).name.lower()}: {counts[c]}"
                                                         for c in range(1, 5)))
            ncells = int(getattr(an.decomposition, "n_cells", 0))
            nedges = int(getattr(an.decomposition, "n_edges", 0))
            lines.append(f"**decomposition** {ncells} convex cells, {nedges} borders")
        if v.plan is not None:      # (the plan's status, not the rover's: "reached" read as arrived in a run)
            lines.append(f"**plan** {PLAN_WORDS.get(v.plan.status, v.plan.status)}"
                         + ("" if v.plan.status == "no_path" else f", {v.plan.length_m:.2f} m"))
        st = self.app.scene.last_stats
        lines.append(f"**last update** {row['total']:.0f} ms (draw {row['draw']:.0f} ms, "
                     f"{st.get('tiles_sent', 0)}/{st.get('tiles_total', 0)} mesh tiles sent)")
        if self.app.timeline.playing:
            lines.append(f"**playback** {self.app.playback_fps():.1f} frames/s shown")
        if self.app.last_latency_ms is not None:
            lines.append(f"**request → sent** {self.app.last_latency_ms:.0f} ms")
        _set(self.stats_md, "content", "\n\n".join(lines))
        rows = self.app.timing_rows[-60:]
        now = time.monotonic()
        if len(rows) >= 2 and now - self._last_plot_t > 1.0:      # the chart redraws whole: at most 1 Hz
            self._last_plot_t = now
            x = np.arange(len(rows), dtype=np.float64)
            data = [x] + [np.array([r.get(s, 0.0) for r in rows], dtype=np.float64) for s in TIMING_SERIES]
            self.plot.data = tuple(data)
            med = {s: float(np.median(d)) for s, d in zip(TIMING_SERIES, data[1:])}
            self.timing_md.content = ("| stage | median ms |\n|---|---|\n" +
                                      "\n".join(f"| {s.replace('_ms', '')} | {m:.1f} |" for s, m in med.items()))

    def show_inspect(self, md: str | None) -> None:
        """The inspect text (None: the hint)."""
        _set(self.inspect_md, "content", INSPECT_HINT if md is None else md)

    def _refresh_inspect(self) -> None:
        """Describe the inspected point again: the frame, the parameters or the run's map changed."""
        xy = self.app.inspect_xy
        if xy is not None:
            self.show_inspect(self.app.inspect(xy))

    # ------------------------------------------------------------ callbacks
    _suppress_rec = False

    def _on_rec_dropdown(self, ev) -> None:
        if ev.client is None or self._suppress_rec:
            return
        if self.rec_dropdown.value != self.app.recording_label:
            self.app.load_recording(self.rec_dropdown.value, client=ev.client)

    def _on_frame_slider(self, ev) -> None:
        if ev.client is None:
            return
        self.app.timeline.pause()
        v = float(self.frame.value)
        n = self.app.session.n_frames if self.app.session is not None else 1
        k = min(max(int(round(v)), 1), n) if math.isfinite(v) else self.app.timeline.frame + 1
        if k != v:      # typed into the number box: not a frame of the recording; clamped, and said so
            self.frame.value = k
            self.app.notify("Frame out of range", f"{v:g} is not a frame of this recording (1 to {n}): "
                                                  f"showing frame {k}", ev.client, color="yellow", seconds=5)
        self.app.set_frame(k - 1)

    def _on_speed(self, ev) -> None:
        v = float(self.speed.value)
        lo, hi = self.speed.min, self.speed.max
        fps = min(max(v, lo), hi) if math.isfinite(v) else self.app.timeline.fps
        if fps != v:    # typed into the number box beyond the slider's range: clamped, and said so
            self.speed.value = fps
            self.app.notify("Speed out of range", f"{v:g} frames/s is not a playback speed ({lo:g} to {hi:g}): "
                                                  f"playing at {fps:g}", ev.client, color="yellow", seconds=5)
        self.app.timeline.set_fps(fps)

    def _on_buttons(self, ev) -> None:
        v = ev.target.value
        if v == "|◀":
            self._seek(0)
        elif v == "◀":
            self._step(-1)
        elif v == "play/pause":
            self._toggle()
        elif v == "▶":
            self._step(1)
        elif v == "▶|":
            self._seek(10**9)

    def _timeline_live(self) -> bool:
        """The timeline is the recording's: while exploring its controls are disabled and its keys ignored."""
        return self.app.mode != "explore"

    def _toggle(self) -> None:
        if not self._timeline_live():
            return
        self.app.timeline.toggle()
        self.app.request_render()

    def _step(self, d: int) -> None:
        if not self._timeline_live():
            return
        k = self.app.timeline.step(d)
        self.frame.value = k + 1
        self.app.request_render()

    def _seek(self, k: int) -> None:
        if not self._timeline_live():
            return
        self.app.timeline.pause()
        k = self.app.timeline.seek(k)
        self.frame.value = k + 1
        self.app.request_render()

    def _on_layer(self, name: str, on: bool) -> None:
        self.app.scene.set_visible(name, on)
        if on:
            self.app.request_render()

    def _on_color_mode(self, ev) -> None:
        self.app.color_mode = "class" if self.color_mode.value.startswith("chessboard") else "height"
        self.app.request_render()

    def _on_mesh_detail(self, ev) -> None:
        self.app.scene.mesh_stride = 2 if self.mesh_detail.value == "half" else 1
        self.app.request_render()

    def _on_occ(self, ev) -> None:
        self.app.show_raw = bool(self.occ_raw.value)
        self.app.show_inflated = bool(self.occ_infl.value)
        self.app.request_render()

    def _on_param(self, ev, t) -> None:
        if ev.client is None:
            return
        ok = self.app.edit_param(t.section, t.key, ev.target.value, client=ev.client)
        v = float(self.app.tuning.value(t.section, t.key))
        if not ok:      # put the slider back on the value in force
            ev.target.value = min(max(v, t.min), t.max)
        elif not t.min <= v <= t.max:
            # a value typed beyond the slider that the parameter takes widens it (as a loaded one does):
            # else the browser clamps the box to the slider's end when it loses focus and sends that,
            # replacing the typed value without a word
            self._fit_slider(t, ev.target, v)
        self._refresh_param_md()

    def _on_reset(self, ev) -> None:
        self.app.reset_params()

    def _refresh_param_md(self) -> None:
        """The values in force beside what "Reset parameters" restores: the defaults, or the launch values
        when --config / --set gave any (the reset restores those)."""
        rows = []
        tuning = self.app.tuning
        launched = tuning.initial != Params()
        for path, (t, s) in self.sliders.items():
            cur = tuning.value(t.section, t.key)
            back = float(getattr(getattr(tuning.initial, t.section), t.key))
            mark = "" if abs(cur - back) < 1e-12 else " ✎"
            extra = f" | {t.default:g}" if launched else ""
            rows.append(f"| `{path}` | {cur:g}{mark} | {back:g}{extra} |")
        head = ("| parameter | value | at launch (reset) | default |\n|---|---|---|---|\n" if launched else
                "| parameter | value | default |\n|---|---|---|\n")
        self.param_values.content = head + "\n".join(rows)

    def _on_ex_open(self, ev) -> None:
        from app.explore import PERCEPTION
        try:
            seed = int(self.ex_seed.value)
        except (TypeError, ValueError):
            self.app.notify("Seed refused", f"expected a whole number, got {self.ex_seed.value!r}", ev.client,
                            color="yellow")
            return
        self.app.open_scenario(self.ex_scenario.value, seed, PERCEPTION[self.ex_perception.value], client=ev.client)

    def _on_ex_start(self, ev) -> None:
        run = self.app.explore_run
        if run is not None:
            self.app.explore_goal(run.world.goal_xy, client=ev.client, restart=True)

    def _on_clear_goal(self, ev) -> None:
        self.app.goal = None            # the worker's next update removes the goal's flag
        self.app.request_render()

    def _on_export(self, ev, what: str) -> None:
        client = ev.client

        def job():      # (a refusal goes to the tab that asked, not to every tab as the worker's errors do)
            try:
                files = self.app.export_bytes(what)
            except InputError as e:
                self.app.notify("Cannot export", str(e), client, color="yellow")
                return
            for name, data in files:
                if client is not None:
                    client.send_file_download(name, data, save_immediately=True)
        self.app.worker.submit(f"export-{what}-{getattr(client, 'client_id', 0)}", job)

    def _on_upload(self, ev) -> None:
        f = ev.target.value
        client = ev.client

        def job():
            try:
                self.app.load_params_bytes(f.name, f.content)
                self.app.notify("Parameters loaded", f"{f.name} (the keys it does not set are at their defaults)",
                                client, color="green", seconds=6)
            except Exception as e:  # noqa: BLE001 - shown to the user
                self.app.notify("Cannot load parameters", str(e), client)
        self.app.worker.submit("upload-params", job)
