"""The app's core: one session, one worker, one scene, shared by every browser tab.

Callbacks (GUI, clicks, the playback ticker) only change small pieces of state
and ask the :class:`~app.worker.LatestWorker` for a render; the worker reads the
*current* state when it starts a render, so a burst of edits costs one
computation, and it hands the result to :class:`~app.scene.SceneView`, which
sends only what changed.  Every stage is the pipeline's (``pipeline.session``);
this module computes nothing itself.
"""

from __future__ import annotations

import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from app import colors, layers
from app.scene import FrameView, SceneView
from app.state import Timeline, Tuning
from app.worker import LatestWorker
from pipeline.errors import InputError, check_coordinates
from pipeline.params import Params


# ------------------------------------------------------------ recordings
def recordings_root() -> Path:
    try:
        from pipeline.sim.recordings import recordings_dir
        return Path(recordings_dir())
    except ImportError:
        return Path(__file__).resolve().parent.parent / "recordings"


def demo_names() -> list[str]:
    try:
        from pipeline.sim.recordings import DEMOS
        return list(DEMOS)
    except ImportError:
        return []


#: the folder of recordings/ where the app's "save run" writes (one explore output folder per run)
RUNS_FOLDER = "explore-runs"

#: float32 step (metres) of the poses' coordinates beyond which the scene is drawn relative to a display
#: origin (5 mm: poses beyond 65.5 km from the world origin; three.js draws in float32)
FAR_STEP_M = 0.005


def display_origin(rec) -> tuple[float, float]:
    """World (x, y) the scene of ``rec`` is drawn relative to: (0, 0), or, when the poses lie so far from
    the world origin that float32 steps exceed :data:`FAR_STEP_M`, the first pose's x, y rounded to 1 km."""
    xy = rec.positions_xy()
    if len(xy) == 0 or float(np.spacing(np.float32(np.abs(xy).max()))) <= FAR_STEP_M:
        return (0.0, 0.0)
    return tuple(float(v) for v in np.round(np.asarray(xy[0], float) / 1000.0) * 1000.0)


def list_recordings() -> list[str]:
    """Dropdown choices: the bundled demos, every folder of recordings/ with a recording.json, then the
    saved exploration runs (``explore-runs/NAME``, newest first)."""
    names = demo_names()
    root = recordings_root()
    if root.is_dir():
        for p in sorted(root.iterdir()):
            if (p / "recording.json").is_file() and p.name not in names:
                names.append(p.name)
        runs = root / RUNS_FOLDER
        if runs.is_dir():
            saved = []
            for p in runs.iterdir():
                try:        # (a run folder removed meanwhile is skipped)
                    if (p / "recording" / "recording.json").is_file():
                        saved.append((p.stat().st_mtime, p.name))
                except OSError:
                    continue
            names += [f"{RUNS_FOLDER}/{name}" for _, name in sorted(saved, reverse=True)]
    return names


def resolve_recording(name_or_path: str, progress=False) -> Path:
    """A demo name (generated on first use; ``progress`` as :func:`pipeline.sim.recordings.ensure_demo`'s),
    a name in recordings/, or a path."""
    text = str(name_or_path).strip()
    if not text:
        raise InputError("recording", None, "no recording given")
    if text in demo_names():
        from pipeline.sim.recordings import ensure_demo
        return Path(ensure_demo(text, progress=progress))
    p = Path(text).expanduser()
    if not p.exists() and (recordings_root() / text).exists():
        p = recordings_root() / text
    if not (p / "recording.json").exists() and (p / "recording" / "recording.json").exists():
        p = p / "recording"     # an explore output folder (CONTRACTS.md: DIR/recording/)
    if not p.exists():
        demos = ", ".join(demo_names())
        raise InputError(p, None, "recording folder not found" + (f" (the demos: {demos})" if demos else ""))
    return p


def default_recording(progress: bool = True) -> Path:
    names = demo_names()
    if not names:
        raise InputError("recording", None, "no recording given and the bundled demos are not available")
    return resolve_recording(names[0], progress=progress)


def check_host(host: str) -> None:
    """Refuse a ``host`` this machine cannot serve on (a name that does not resolve, an address that is
    not its own) with an :class:`InputError` naming ``--host``: viser would retry port after port in its
    server thread and never start, the program waiting forever without a word.

    The address is tested by binding port 0 (any free port); a taken port is viser's to skip.
    """
    import socket
    try:
        infos = socket.getaddrinfo(host or None, 0, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except (OSError, UnicodeError) as e:
        raise InputError("--host", None, f"{host!r} does not resolve to an address "
                                         f"({getattr(e, 'strerror', None) or e})") from None
    why = ""
    for family, kind, proto, _, addr in infos:
        try:
            with socket.socket(family, kind, proto) as s:
                s.bind((addr[0], 0) + tuple(addr[2:]))
            return                          # (as asyncio: one address that binds serves)
        except OSError as e:
            why = e.strerror or str(e)
    raise InputError("--host", None, f"cannot serve on {host!r}: {why} (not an address of this machine?)")


class Thumbs:
    """A frame's side-panel images and valid fraction, read as ``(left, disparity, valid)``, held as
    lossless PNG (grey when the channels agree) and decoded when read: every frame's are kept (playback
    cannot recompute a pair), raw they took 0.46 MB a frame (0.9 GB for 2000 frames), packed ~0.1 MB."""

    __slots__ = ("_png", "valid")

    def __init__(self, left: np.ndarray, disparity: np.ndarray, valid: float):
        self._png = tuple(self._pack(im) for im in (left, disparity))
        self.valid = float(valid)

    @staticmethod
    def _pack(img: np.ndarray) -> tuple[bytes, bool]:
        import cv2
        grey = img.ndim == 3 and img.shape[2] == 3 and bool((img[..., 1:] == img[..., :1]).all())
        ok, buf = cv2.imencode(".png", img[..., 0] if grey else img)    # (any channel order round-trips)
        if not ok:
            raise ValueError("cannot encode a side-panel image")
        return buf.tobytes(), grey

    @property
    def nbytes(self) -> int:
        return sum(len(b) for b, _ in self._png)

    def __getitem__(self, i: int):
        i = range(3)[i]             # (negative indices as a tuple's; IndexError past the end ends iteration)
        if i == 2:
            return self.valid
        import cv2
        buf, grey = self._png[i]
        img = cv2.imdecode(np.frombuffer(buf, np.uint8), cv2.IMREAD_UNCHANGED)
        return np.ascontiguousarray(np.repeat(img[..., None], 3, axis=2)) if grey else img

    def __len__(self) -> int:
        return 3


# ------------------------------------------------------------ the app
class App:
    """The viser app around one :class:`pipeline.session.Session`.

    Parameters
    ----------
    recording : str or Path or None
        Recording folder (or a demo name); the first demo when None.
    host, port : where to serve.
    params : Params, optional
    light : bool
        Cheap rendering for software WebGL: no environment map, an unlit terrain mesh with every
        other cell, flat ground merged into larger triangles (within 1 cm), cell outlines as
        1-pixel GL lines while the scene is still.
    pixel_ratio : float, optional
        Drawing-buffer pixels per CSS pixel that :attr:`url` asks the browser for (viser's
        ``fixedDpr`` URL parameter); None leaves the browser its screen's own (viser's default).
    session_factory : callable(Recording, Params) -> Session, optional
        For tests.
    """

    def __init__(self, recording=None, *, host: str = "127.0.0.1", port: int = 8080,
                 params: Params | None = None, light: bool = False, pixel_ratio: float | None = None,
                 session_factory=None,
                 prefetch: bool = True, verbose: bool = True):
        import viser

        check_host(host)                    # (viser would wait forever for a server that cannot start)
        if pixel_ratio is not None and not 0 < pixel_ratio <= 16:
            raise ValueError(f"pixel_ratio must lie in (0, 16], got {pixel_ratio}")
        self.pixel_ratio = pixel_ratio
        self.server = viser.ViserServer(host=host, port=port, label="stereo planner", verbose=verbose)
        self.server.scene.configure_default_lights(cast_shadow=False)
        if light:
            self.server.scene.configure_environment_map(hdri=None)
        self.session_factory = session_factory
        self.prefetch = prefetch
        self.tuning = Tuning(params)
        self.timeline = Timeline(1, fps=10.0, loop=False)
        self.session = None
        self.recording = None
        self.recording_label = ""
        self.goal: tuple[float, float] | None = None
        self.color_mode = "height"
        self.click_mode = "goal"
        self.inspect_xy: tuple[float, float] | None = None   # the inspected point, re-described every render
        self.show_raw = True
        self.show_inflated = True
        self.zrange = None
        self.view: FrameView | None = None        # what the scene shows now
        self.render_count = 0
        self.render_times: list[float] = []       # wall times of finished renders (playback fps)
        self.timing_rows: list[dict] = []
        self.last_request_t = None
        self.last_latency_ms = None
        self.mode = "recording"                   # or "explore" (a live run in a simulated world)
        self.explore_run = None                   # app.explore.ExploreRun
        self._goal_request = None                 # (run, goal, start over?): applied by the next explore job
        self.runs_dir = recordings_root() / RUNS_FOLDER      # where "save run" writes
        self._warned = 0                          # session warnings already notified
        self._warning_notes: list = []            # their notifications (closed with their recording)
        self._thumbs: dict[int, Thumbs] = {}      # frame -> (left, disparity, valid fraction) for the panel
        self._last_edit_t = 0.0
        self._analysis_fresh = False
        self._lock = threading.RLock()
        self.scene = SceneView(self.server, mesh_stride=2 if light else 1, unlit=light,
                               mesh_error_m=0.01 if light else 0.0, gl_lines=light)
        self.worker = LatestWorker(on_error=self._on_error, idle=self._idle if prefetch else None)
        from app.gui import Panel
        self.panel = Panel(self)
        self.server.on_client_connect(self._greet)
        self.server.on_client_disconnect(self._on_leave)
        self.server.scene.on_click()(self._on_click)
        self.server.scene.on_click(modifier="shift")(lambda ev: self._on_click(ev, force_inspect=True))
        self._stop = threading.Event()
        self._ticker = threading.Thread(target=self._tick_loop, name="app-ticker", daemon=True)
        self._ticker.start()
        if recording is not None:
            self.load_recording(recording, block=True)

    # ------------------------------------------------------------ lifecycle
    @property
    def url(self) -> str:
        """The address to open; with ``pixel_ratio`` it carries viser's ``fixedDpr`` parameter."""
        host = self.server.get_host()
        host = f"[{host}]" if ":" in host else host         # an IPv6 address goes in brackets (RFC 3986)
        base = f"http://{host}:{self.server.get_port()}"
        return base if self.pixel_ratio is None else f"{base}/?fixedDpr={self.pixel_ratio:g}"

    def _record_stats(self, view, row: dict, t_req, t_end: float) -> None:
        """Keep one update's stage times and latency (last 120 / 60) and show them in the panel."""
        self.timing_rows.append(row)
        del self.timing_rows[:-120]
        self.render_count += 1
        self.render_times.append(time.monotonic())
        del self.render_times[:-60]
        if t_req is not None:
            self.last_latency_ms = (t_end - t_req) * 1e3
        self.panel.on_stats(view, row)

    def stop(self) -> None:
        self._stop.set()
        self.worker.stop()
        self.server.stop()

    def notify(self, title: str, body: str, client=None, color="red", seconds: float | None = 8.0) -> list:
        """A notification on one tab (``client``) or on every tab; returns the notifications' handles."""
        targets = [client] if client is not None else list(self.server.get_clients().values())
        handles = []
        for c in targets:
            try:
                handles.append(c.add_notification(title, body, color=color, auto_close_seconds=seconds))
            except Exception:  # noqa: BLE001 - a closed tab must not break the others
                pass
        self.panel.set_status(f"**{title}**: {body}", seconds)
        return handles

    def _on_error(self, slot: str, e: BaseException) -> None:
        if isinstance(e, InputError):
            self.notify("Input problem", str(e))
        else:
            self.notify(f"Error in {slot}", f"{type(e).__name__}: {e}")

    # ------------------------------------------------------------ recordings
    def _say_display_origin(self, path, client=None) -> None:
        """Tell the user when the scene is drawn relative to a display origin (poses far from (0, 0))."""
        o = self.scene.origin
        if o.any():
            self.notify("Drawn relative to a local origin",
                        f"{path}: the poses lie far from the world origin, where the browser's 32-bit floats "
                        f"are coarse; the 3-D view shows x - {o[0]:.0f} m, y - {o[1]:.0f} m. Clicks, the inspector, "
                        f"the maps, plans and exported files are in world coordinates (the GLB/PLY mesh's 32-bit "
                        f"vertices, and chessboard.npz's float32 planes, are coarse there too).",
                        client, color="blue", seconds=15.0)

    def load_recording(self, name_or_path, *, block: bool = False, client=None) -> None:
        """Open a recording in the worker; on an InputError keep the current one and say why."""
        def job():
            try:
                self.panel.set_status(f"opening {name_or_path} …")

                def rendering(k, n):        # a demo's first use renders it (20-30 s): say so, and how far
                    self.panel.set_status(f"rendering the {name_or_path} demo from its simulated world (first "
                                          f"use, offline): frame {k} of {n} …")
                path = resolve_recording(str(name_or_path), progress=rendering)
                from pipeline.recording import open_recording
                rec = open_recording(path)
                sess = self._make_session(rec)
            except InputError as e:
                self.notify("Cannot open recording", str(e), client)
                self.panel.set_status(f"kept {self.recording_label or 'nothing'}: {e}")
                if block:
                    raise
                return
            if self.explore_run is not None:
                self.explore_run.pause()
            with self._lock:
                self.mode = "recording"
                self.explore_run = None          # a run left behind must not draw over the recording
                self._warned = 0
                self._close_warnings()
                self._thumbs.clear()
                self.recording = rec
                self.session = sess
                self.recording_label = str(name_or_path)
                self.timeline.pause()
                self.timeline.set_n_frames(sess.n_frames)
                self.timeline.seek(0)
                self.goal = tuple(rec.goal_xy) if rec.goal_xy is not None else None
                self.zrange = None
                self.view = None
                self.timing_rows.clear()
            self.scene.clear()
            self.scene.set_origin(display_origin(rec))
            self._clear_inspect()
            self.panel.on_recording(rec, sess)
            self.panel.on_explore(None, None)
            self._set_initial_camera(rec)
            self._say_display_origin(path, client)
            self.request_render()
        if block:
            job()
        else:
            self.worker.submit("load", job)

    def _make_session(self, rec):
        if self.session_factory is not None:
            return self.session_factory(rec, self.tuning.params)
        from pipeline.session import Session
        return Session(rec, self.tuning.params, skip_unreadable=True)   # one bad image must not stop the rest

    def _set_initial_camera(self, rec) -> None:
        xy = rec.positions_xy()
        start = xy[0] if len(xy) else np.zeros(2)
        goal = np.asarray(rec.goal_xy) if rec.goal_xy is not None else (xy[-1] if len(xy) else start + [3, 0])
        # the body frame's origin is on the ground under the robot (CONTRACTS.md): real poses may carry an altitude
        ground_z = float(rec.frames[0].T_world_body[2, 3]) if len(rec.frames) else 0.0
        self._set_camera_over(start, goal, ground_z)

    # ------------------------------------------------------------ requests
    def request_render(self) -> None:
        """Ask the worker to show the current state (newest request wins).

        Also holds the idle prefetch back for a second: right after a request the
        browser is drawing its answer, and on a small machine prefetching (a plan
        per frame after a new goal, an analysis per frame after an edit) would take
        the CPU it draws with."""
        self._last_edit_t = time.monotonic()
        if self.last_request_t is None:
            self.last_request_t = time.perf_counter()
        self.worker.submit("render", self._render)

    def set_frame(self, k: int) -> None:
        self.timeline.seek(k)
        self.request_render()

    def set_goal(self, xy, client=None) -> bool:
        """Plan to ``xy`` (world x, y); a value that is no world coordinate (NaN, beyond 1e8 m) is refused
        with a notification and the goal in force kept (it was kept as the goal, and every later render
        failed on it)."""
        try:
            if len(xy) != 2:
                raise ValueError
            g = check_coordinates(tuple(xy), "goal", None)
        except (InputError, TypeError, ValueError) as e:
            why = str(e) if isinstance(e, InputError) else f"goal: expected two numbers, got {xy!r}"
            self.notify("Goal refused", why, client, color="yellow")
            return False
        self.goal = g
        self.request_render()
        return True

    def _check_fits(self, params, explore: bool | None = None) -> None:
        """InputError when ``params`` cannot run on the open recording's images or, in explore mode (or
        with ``explore``), on the images of its simulated camera (``explore.camera_scale``) too: the
        stereo search range.  (A recording's wider images may take a range the explore camera cannot.)"""
        from pipeline.explore import check_explore_camera
        from pipeline.stereo import check_search_range
        if self.recording is not None:     # (also while exploring: the recording is shown again after)
            try:
                check_search_range(params.stereo, self.recording.camera.width, self.recording.camera.height)
            except InputError as e:
                raise InputError(e.source, e.field, f"{e.problem} (the images of {self.recording.root})") from None
        if not (self.mode == "explore" if explore is None else explore):
            return
        check_explore_camera(params)

    def edit_param(self, section: str, key: str, value, client=None) -> bool:
        self._last_edit_t = time.monotonic()
        before = self.tuning.params
        ok, msg = self.tuning.edit(section, key, value)
        if ok and section in ("stereo", "explore"):
            try:
                self._check_fits(self.tuning.params)
            except InputError as e:
                self.tuning.replace(before)
                ok, msg = False, str(e)
        if not ok:
            self.notify("Parameter refused", msg, client, color="yellow")
            return False
        self.panel.set_status(f"{section}.{key} = {getattr(getattr(self.tuning.params, section), key)!r}")
        self.request_render()
        return True

    def reset_params(self) -> None:
        """All parameters back to their launch values: the defaults, or what --config / --set gave (the
        status line says which, replacing any refusal)."""
        self.tuning.reset()
        self.panel.sync_params()
        self.panel.set_status("parameters reset to their defaults" if self.tuning.initial == Params() else
                              "parameters reset to their launch values (--config / --set)")
        self.request_render()

    def _sync_perception(self, params) -> None:
        """Give the session the stereo/elevation parameters in force before it fuses anything.

        The idle prefetch asks the session's caches under the parameters in force, so the session
        (and the per-frame side-panel images) must be told here first.
        """
        sess = self.session
        if (params.stereo, params.elevation) != (sess.params.stereo, sess.params.elevation):
            self._thumbs.clear()
            sess.set_params(params)
        elif params.terrain.min_veridicity != sess.params.terrain.min_veridicity:
            sess.set_params(params)     # (the maps stay; the viewpoint warning follows the threshold)

    def _idle(self) -> bool:
        """Fuse one more frame ahead while nothing else waits (scrubbing becomes instant)."""
        sess = self.session
        if self.mode != "recording" or sess is None or not hasattr(sess, "n_processed"):
            return False
        self._sync_perception(self.tuning.params)
        n = sess.n_processed
        if n >= sess.n_frames:
            return self._prefetch_analysis()
        sess.process(n)
        self._make_thumbs(n)
        self.panel.set_progress(n + 1, sess.n_frames)
        self._flush_warnings()
        return True

    # ------------------------------------------------------------ display caches
    def _make_thumbs(self, k: int):
        """Side-panel images of frame k (left, colour-mapped disparity) and its valid fraction, kept per frame."""
        from app.gui import _thumb
        prod = self.session.frame_products(k)
        t = Thumbs(_thumb(prod.left), _thumb(colors.disparity_image(prod.disparity.disparity)), prod.valid_fraction)
        self._thumbs[k] = t
        return t

    def _analysis_for(self, k: int, params):
        """The session's analysis of frame k (its cache holds every frame's); notes whether it was computed."""
        self._analysis_fresh = not self.session.has_analysis(k, params)
        return self.session.analysis(k, params)

    def _plan_for(self, k: int, goal, params):
        return self.session.plan(k, goal, params)

    def _prefetch_analysis(self) -> bool:
        """Idle work once every frame is fused: analyse (and plan) every frame under the parameters
        in force, so playback only draws.  Waits until requests (edits, goals, frames) have been
        quiet for a second."""
        if time.monotonic() - self._last_edit_t < 1.0:
            return False
        sess = self.session
        params = self.tuning.params
        goal = self.goal
        for k in range(sess.n_frames):
            if not sess.has_analysis(k, params):
                pre = getattr(sess, "prefetch_analysis", None)
                if pre is None:
                    self._analysis_for(k, params)
                    return True
                return bool(pre(k, params))     # False: it would evict an analysis under these parameters
            if goal is not None and not sess.has_plan(k, goal, params):
                self._plan_for(k, goal, params)
                return True
        return False

    def _flush_warnings(self) -> None:
        """Notify the pipeline's new warnings (e.g. a pair with almost no valid disparity)."""
        ws = list(getattr(self.session, "warnings", []) or [])
        new = ws[self._warned:]
        self._warned = len(ws)
        if not new:
            return
        body = new[0] if len(new) == 1 else f"{new[0]} (and {len(new) - 1} more: see the status line)"
        # (``or []``: the tests' stand-in notify returns nothing)
        self._warning_notes += self.notify("Perception warning", body, color="yellow", seconds=12.0) or []
        if len(new) > 1:
            self.panel.set_status("**Perception warnings**: " + "; ".join(new))

    def _greet(self, client) -> None:
        """A tab that connects after the session's warnings were notified gets them too (a recording given
        on the command line warns before any tab is open)."""
        sess = self.session
        shown = set((getattr(sess, "warnings", []) or [])[:self._warned])
        # (those the parameters in force have not undone: a search range warned of, then widened)
        ws = [w for w in getattr(sess, "warnings_in_force", getattr(sess, "warnings", [])) or [] if w in shown]
        if not ws:
            return
        body = ws[0] if len(ws) == 1 else f"{ws[0]} (and {len(ws) - 1} more)"
        try:
            self._warning_notes.append(client.add_notification("Perception warning", body, color="yellow",
                                                               auto_close_seconds=12.0))
        except Exception:  # noqa: BLE001 - a tab closed meanwhile
            pass

    #: seconds the app waits after the last tab closed before pausing playback (a reload reconnects within)
    LEAVE_GRACE_S = 3.0

    def _on_leave(self, client=None) -> None:
        """The last tab closed: a playing recording pauses unless a tab connects within
        :attr:`LEAVE_GRACE_S` (a reload): it played on for nobody, a quarter of a core, and the next tab
        found it somewhere else.  A live exploration run goes on: it is a simulation the user may come
        back to."""
        if self.mode == "recording" and not self.server.get_clients() and self.timeline.playing:
            t = threading.Timer(self.LEAVE_GRACE_S, self._pause_if_alone)
            t.daemon = True
            t.start()

    def _pause_if_alone(self) -> None:
        if self.mode == "recording" and not self.server.get_clients() and self.timeline.playing:
            self.timeline.pause()
            self.panel.sync_playing(False)
            # drawn once more, not playing (as when playback stops by itself): the next tab finds every
            # mesh tile, the frame's own side-panel images and the stats without playback
            self.worker.submit("render", self._render)

    def _close_warnings(self) -> None:
        """Close the notified warnings of a recording that is no longer shown."""
        for h in self._warning_notes:
            try:
                h.remove()
            except Exception:  # noqa: BLE001 - already closed, or its tab is gone
                pass
        self._warning_notes = []

    # ------------------------------------------------------------ render (worker thread)
    def _render(self) -> None:
        if self.mode == "explore":
            self._render_explore()
            return
        sess = self.session
        if sess is None:
            return
        t_req = self.last_request_t
        self.last_request_t = None
        t0 = time.perf_counter()
        k = self.timeline.frame
        params = self.tuning.params
        goal = self.goal
        self._sync_perception(params)
        sess.process(k)
        self._flush_warnings()
        t_fuse = time.perf_counter()
        emap = sess.elevation(k)
        an = self._analysis_for(k, params)
        t_an = time.perf_counter()
        plan = None
        if goal is not None:
            try:
                plan = self._plan_for(k, goal, params)
            except ImportError as e:          # a stage not installed: show the rest
                self.panel.set_status(f"planning unavailable: {e}")
        t_plan = time.perf_counter()
        if self.zrange is None or not np.isfinite(emap.height).any():
            self.zrange = layers.height_range(emap.height)
        else:   # widen only: tiles keep their colours while the map grows
            lo, hi = layers.height_range(emap.height)
            self.zrange = (min(self.zrange[0], lo), max(self.zrange[1], hi))
        thumbs = self._thumbs.get(k)
        if thumbs is None and not self.timeline.playing:     # (re)computing a pair is too slow for playback
            thumbs = self._make_thumbs(k)
        view = FrameView(k=k, emap=emap, analysis=an, plan=plan, T_world_camera=sess.T_world_camera(k),
                         camera=self.recording.camera, pose=sess.robot_pose(k), trajectory=sess.trajectory(k),
                         goal=goal, color_mode=self.color_mode, zrange=self.zrange,
                         show_raw=self.show_raw, show_inflated=self.show_inflated,
                         budget_limited=self.timeline.playing)
        st = self.scene.update(view)
        self.view = view
        self.panel.on_frame(view, thumbs)
        t_end = time.perf_counter()
        # stage times of this update: zero for results served from the caches
        row = {"fuse": (t_fuse - t0) * 1e3,
               **{k_: (v if self._analysis_fresh else 0.0) for k_, v in an.timings_ms.items()},
               "plan": (t_plan - t_an) * 1e3, "draw": st["draw_ms"], "total": (t_end - t0) * 1e3}
        self._record_stats(view, row, t_req, t_end)

    def playback_fps(self, window_s: float = 2.0) -> float:
        now = time.monotonic()
        ts = [t for t in self.render_times if now - t <= window_s]
        if len(ts) < 2:
            return 0.0
        return (len(ts) - 1) / max(ts[-1] - ts[0], 1e-6)

    # ------------------------------------------------------------ live exploration
    def open_scenario(self, scenario: str, seed: int = 0, perception: str = "stereo", client=None) -> None:
        """Switch to a simulated world (nothing known yet); a click on the terrain then starts a run."""
        def job():
            from app.explore import ExploreRun
            try:
                self._check_fits(self.tuning.params, explore=True)
                run = ExploreRun(scenario, seed, self.tuning.params, perception=perception)
            except InputError as e:
                self.notify("Cannot open the scenario", str(e), client)
                return
            if self.explore_run is not None:
                self.explore_run.pause()
            self.timeline.pause()
            with self._lock:
                self.mode = "explore"
                self.explore_run = run
                self.view = None
                self.zrange = None
                self.goal = None
            self.scene.clear()
            self.scene.set_origin((0.0, 0.0))     # simulated worlds lie at the world origin
            self._clear_inspect()
            self.scene.draw_bounds(run.extent)
            self.scene.draw_robot_pose(run.world.start_pose)     # where the rover will start
            self._set_camera_over(run.world.start_pose[:2], run.world.goal_xy)
            self.panel.progress.visible = False
            self.panel.set_status(f"world **{scenario}** (seed {seed}): click a goal anywhere on the grid "
                                  f"(where the rover fits: not at its very edge)")
            self.panel.on_explore(None, run)
        self.worker.submit("load", job)

    def explore_goal(self, xy, client=None, restart: bool = False) -> bool:
        """Send the rover to ``xy``: from where it stands, keeping its map (the first goal, or
        ``restart``: a new run from the world's start pose, with the current parameters).

        The goal is kept as the run's pending request (the newest wins) and applied by the next
        exploration job before its cycle, whichever job that is (this one, the running loop's
        next cycle or a resume), so no later request can drop it.
        """
        run = self.explore_run
        if run is None or self.mode != "explore":
            return False
        try:
            fresh = restart or run.explorer is None     # a new run, with the current parameters' radius
            g = run.check_goal(xy, self.tuning.params if fresh else None)
        except InputError as e:
            self.notify("Goal refused", str(e), client, color="yellow")
            return False
        with self._lock:
            self._goal_request = (run, g, fresh)
        self.worker.submit("explore", self._explore_cycle)
        return True

    def _apply_goal_request(self, run) -> None:
        """Start or retarget ``run`` toward the newest goal asked for (worker thread)."""
        with self._lock:
            req, self._goal_request = self._goal_request, None
        if req is None or req[0] is not run:
            return
        _, g, fresh = req
        if fresh:
            self.panel.set_status(f"starting a run to ({g[0]:.2f}, {g[1]:.2f}) …")
            run.start(g, params=self.tuning.params)
        else:
            run.retarget(g)
        with self._lock:
            self.goal = g
            if fresh:
                self.zrange = None
                self.view = None
        if fresh:
            self.scene.clear()
            self._clear_inspect()
            self.scene.draw_bounds(run.extent)
            self.scene.draw_robot_pose(run.world.start_pose)     # (until the first cycle draws it; a paused run)
            self._show_explore(None, run)
        else:
            self._render_explore()          # the goal moves at once; the old path stays until the new plan

    def explore_pause(self, paused: bool | None = None) -> None:
        """Pause, resume (or toggle, when ``paused`` is None) the live run.

        A pause holds whenever it is pressed: before the run's first goal is applied (the run then
        waits before its first cycle), and across goal clicks and *Start over* (until resumed)."""
        run = self.explore_run
        if run is None or self.mode != "explore":
            return
        paused = (not run.paused) if paused is None else paused
        if paused:
            run.pause()
        else:
            run.resume()
            self.worker.submit("explore", self._explore_cycle)
        self._show_explore(self.view, run)

    def _show_explore(self, view, run) -> None:
        """The explore panel and the status line on where ``run`` is (``view``: what the scene shows)."""
        self.panel.on_explore(view, run)
        line = run.status_line()
        if line is not None:
            self.panel.set_status(line)

    def _explore_cycle(self) -> None:
        run = self.explore_run
        if run is None or self.mode != "explore":
            return
        st = None
        try:
            self._apply_goal_request(run)
            st = run.cycle()            # (a cycle that raises has ended the run: status "error")
        finally:                        # (the worker reports an exception; the panel shows where the run is)
            if st is not None:
                self._render_explore()
            else:
                self._show_explore(self.view, run)
            if run.running and not run.paused:
                self.worker.submit("explore", self._explore_cycle)

    def _render_explore(self) -> None:
        run = self.explore_run
        if run is None:
            return
        st = run.state
        if st is None or st.elevation is None:
            self._show_explore(None, run)
            return
        t_req = self.last_request_t
        self.last_request_t = None
        emap = st.elevation
        lo, hi = layers.height_range(emap.height)
        self.zrange = (lo, hi) if self.zrange is None else (min(self.zrange[0], lo), max(self.zrange[1], hi))
        an = run.analysis()
        view = FrameView(k=st.cycle, emap=emap, analysis=an, plan=run.shown_plan(),
                         T_world_camera=run.T_world_camera(), camera=run.explorer.camera, pose=tuple(st.pose),
                         trajectory=run.trajectory_xy(), goal=run.goal, color_mode=self.color_mode,
                         zrange=self.zrange, show_raw=self.show_raw, show_inflated=self.show_inflated)
        stt = self.scene.update(view)
        self.view = view
        self._show_explore(view, run)
        ms = an.timings_ms if an is not None else {}
        row = {"fuse": sum(ms.get(k, 0.0) for k in ("render", "stereo", "elevation")),
               "terrain_ms": ms.get("terrain", 0.0), "occupancy_ms": ms.get("occupancy", 0.0),
               "decomposition_ms": ms.get("decomposition", 0.0), "plan": ms.get("planning", 0.0),
               "draw": stt["draw_ms"],
               "total": (run.explorer.cycle_ms[-1] if run.explorer.cycle_ms else 0.0) + stt["draw_ms"]}
        self._record_stats(view, row, t_req, time.perf_counter())

    def replay_explore(self, client=None) -> None:
        """Write the run's captured frames as a recording and open it like any other."""
        run = self.explore_run
        if run is None or run.explorer is None or not run.explorer.captures:
            self.notify("Nothing to replay", "start a run first (click a goal)", client, color="yellow")
            return
        run.pause()
        self._show_explore(self.view, run)     # (the panel says so: if the write fails, the run stays paused)

        def job():
            # one folder per saved run (a second run of the same world must not overwrite the first)
            stamp = time.strftime("%Y%m%d-%H%M%S")
            out = Path(self.runs_dir) / f"{run.scenario}-seed{run.seed}-{stamp}"
            k = 2
            while out.exists():
                out = Path(self.runs_dir) / f"{run.scenario}-seed{run.seed}-{stamp}-{k}"
                k += 1
            try:
                run.explorer.write(out)
            except InputError as e:         # (a write that failed, naming the file)
                self.notify("Cannot write the run", str(e), client)
                return
            except OSError as e:
                self.notify("Cannot write the run", f"{out}: {e}", client)
                return
            self.notify("Run saved", f"{out} (recording, trajectory, plans, summary)", client,
                        color="green", seconds=6)
            same_root = Path(self.runs_dir).resolve() == (recordings_root() / RUNS_FOLDER).resolve()
            # listed in the dropdown under its name when it lies in recordings/explore-runs
            self.load_recording(f"{RUNS_FOLDER}/{out.name}" if same_root else out / "recording", block=True,
                                client=client)
        self.worker.submit("load", job)

    def leave_explore(self) -> None:
        """Back to the recording that was open before."""
        if self.explore_run is not None:
            self.explore_run.pause()

        def job():
            with self._lock:
                self.mode = "recording"
                self.explore_run = None
                self.view = None
                self.zrange = None
                self.goal = tuple(self.recording.goal_xy) if (self.recording is not None and
                                                              self.recording.goal_xy is not None) else None
            self.scene.clear()
            self._clear_inspect()
            if self.recording is not None:
                self.scene.set_origin(display_origin(self.recording))
                self.panel.on_recording(self.recording, self.session)
                self._set_initial_camera(self.recording)
            self.panel.on_explore(None, None)
            self._render()
        self.worker.submit("load", job)

    def _set_camera_over(self, start, goal, ground_z: float = 0.0) -> None:
        """Every tab (and new tabs) look over the way from ``start`` to ``goal`` from behind and to the right,
        about 40 degrees down, with the view shifted left of the side panel."""
        eye, look = camera_over(start, goal, ground_z)
        eye, look = tuple(self.scene.to_display(eye)), tuple(self.scene.to_display(look))
        self.server.initial_camera.position = eye
        self.server.initial_camera.look_at = look
        self.server.initial_camera.up = (0.0, 0.0, 1.0)
        for c in self.server.get_clients().values():
            try:
                c.camera.position = eye
                c.camera.look_at = look
                c.camera.up_direction = (0.0, 0.0, 1.0)
            except Exception:  # noqa: BLE001 - a closing tab
                pass

    def _tick_loop(self) -> None:
        shown = None
        while not self._stop.wait(0.02):
            self.panel.expire_status()
            if not self.timeline.playing or self.mode != "recording":
                shown = None
                continue
            k = self.timeline.tick()
            if k != shown:
                shown = k
                self.panel.sync_frame(k)
                self.worker.submit("render", self._render)
            if not self.timeline.playing:       # it stopped by itself (the last frame, loop off):
                self.panel.sync_playing(False)
                # the last frame drawn once more, not playing: its side-panel images (throttled while
                # playing, so they stayed on an earlier frame), every mesh tile, the stats without playback
                self.worker.submit("render", self._render)

    # ------------------------------------------------------------ clicks
    def pick(self, origin, direction):
        """World point under a click ray (``origin`` in the scene's coordinates, see
        :meth:`SceneView.to_world`): the known surface, else the level plane of the ground
        (:meth:`_ground_level`: not z = 0, which put a click beside a map at 400 m altitude
        hundreds of metres away)."""
        from pipeline.raycast import ray_heightfield_intersection, ray_plane_z
        v = self.view
        origin = self.scene.to_world(np.asarray(origin, float).reshape(3))
        if v is not None and v.emap is not None:
            hit = ray_heightfield_intersection(v.emap, origin, direction, fallback_z=None)
            if hit is not None:
                return hit
        p = ray_plane_z(origin, direction, self._ground_level())   # (the map's median only when needed)
        return None if p is None else (p, False)

    def _ground_level(self) -> float:
        """Height of the plane a click off the known map lands on: the median known map height, else the
        first pose's ground (as the initial view), else 0."""
        v = self.view
        h = getattr(getattr(v, "emap", None), "height", None)
        if h is not None and np.isfinite(h).any():
            return float(np.nanmedian(h))
        rec = getattr(self, "recording", None)
        frames = getattr(rec, "frames", None)
        if frames:
            return float(frames[0].T_world_body[2, 3])
        return 0.0

    def _on_click(self, ev, force_inspect: bool = False) -> None:
        hit = self.pick(ev.ray_origin, ev.ray_direction)
        if hit is None:         # e.g. above the horizon: the ray meets neither the map nor the ground's plane
            self.notify("No ground there", "the click meets neither the map nor the ground's level: click on "
                        "the terrain or the ground below the horizon", getattr(ev, "client", None), color="yellow",
                        seconds=4)
            return
        p, on_surface = hit
        if force_inspect or self.click_mode == "inspect":
            self.inspect_xy = (float(p[0]), float(p[1]))
            self.scene.mark_inspect(p)
            self.panel.show_inspect(self.inspect(p[:2]))
        elif self.mode == "explore":
            self.explore_goal(p[:2], client=getattr(ev, "client", None))
        else:
            self.set_goal(p[:2], getattr(ev, "client", None))

    def _clear_inspect(self) -> None:
        """Forget the inspected point (another recording or world: its cell means nothing there)."""
        self.inspect_xy = None
        self.panel.show_inspect(None)
        self.scene.mark_inspect(None)

    def inspect(self, xy) -> str:
        """Markdown describing the map cell and chessboard cell under ``xy``."""
        v = self.view
        if v is None:
            return "nothing shown yet"
        x, y = float(xy[0]), float(xy[1])
        lines = [f"**({x:.2f}, {y:.2f}) m**"]
        em = v.emap
        i, j = em.geometry.world_to_index(np.array([x, y]))
        if em.geometry.contains(i, j):
            h, var, ver = em.height[i, j], em.variance[i, j], em.veridicity[i, j]
            n = int(em.n_frames[i, j]) if em.n_frames is not None else None
            nf = f", measured in {n} frame{'' if n == 1 else 's'}" if n is not None else ""
            lines.append(f"map cell [{int(i)}, {int(j)}]: height {h:.3f} m, variance {var:.2e} m² "
                         f"(σ {np.sqrt(var):.3f} m), veridicity {ver:.2f}{nf}" if np.isfinite(h)
                         else f"map cell [{int(i)}, {int(j)}]: unknown")
        else:
            lines.append("outside the map")
        if v.analysis is not None:
            cb = v.analysis.chessboard
            ci, cj = cb.geometry.world_to_index(np.array([x, y]))
            if cb.geometry.contains(ci, cj):
                from pipeline.terrain import TerrainClass
                c = int(cb.cls[ci, cj])
                lines.append(f"chessboard cell [{int(ci)}, {int(cj)}]: **{TerrainClass(c).name}**, "
                             f"slope {cb.slope_deg[ci, cj]:.1f}°, residual {cb.residual_max_m[ci, cj]:.3f} m, "
                             f"veridicity {cb.veridicity[ci, cj]:.2f}")
                try:
                    lines.append(cb.explain(int(ci), int(cj)))
                except InputError as e:
                    lines.append(str(e))
        return "\n\n".join(lines)

    # ------------------------------------------------------------ exports (worker thread)
    def export_bytes(self, what: str) -> list[tuple[str, bytes]]:
        """The files of one export button as (filename, bytes)."""
        v = self.view
        if v is None:
            raise InputError("export", what, "nothing to export yet: " + (
                "click a goal in the world to start a run (its map is exported)" if self.mode == "explore"
                else "no frame has been drawn yet"))
        out = []
        with tempfile.TemporaryDirectory() as td:
            td = Path(td)
            if what == "elevation":
                v.emap.save_npz(td / "elevation.npz")
                out.append(("elevation.npz", (td / "elevation.npz").read_bytes()))
            elif what == "chessboard":
                v.analysis.chessboard.save_npz(td / "chessboard.npz")
                out.append(("chessboard.npz", (td / "chessboard.npz").read_bytes()))
            elif what == "occupancy":
                v.analysis.occupancy.save_npz(td / "occupancy.npz")
                out.append(("occupancy.npz", (td / "occupancy.npz").read_bytes()))
            elif what == "plan":
                run = self.explore_run if self.mode == "explore" else None
                ex = run.explorer if run is not None else None
                if ex is not None and run.goal_unplanned and ex.status == "running":
                    raise InputError("export", "plan", f"the goal ({run.goal[0]:.2f}, {run.goal[1]:.2f}) has no "
                                     "plan yet: the run plans for it at its next cycle"
                                     + (" (press Resume)" if run.paused else ""))
                if v.plan is None:
                    raise InputError("export", "plan", "no goal set, so there is no plan" if ex is None else
                                     f"the run made no plan for this goal ({ex.status}: {ex.reason})")
                import json
                out.append(("plan.json", json.dumps(v.plan.to_json(), indent=1).encode()))
            elif what in ("glb", "ply"):
                from pipeline.elevation import elevation_mesh, mesh_file_bytes
                mesh = elevation_mesh(v.emap)
                if len(mesh.faces) == 0:
                    raise InputError("export", what, "the map has no known surface yet (no mesh to write)")
                mesh.visual.vertex_colors = layers.vertex_colors_by_height(mesh.vertices, *v.zrange)
                out.append((f"elevation_mesh.{what}", mesh_file_bytes(mesh, what)))   # (world, float64 exact)
            elif what in ("pgm", "pgm_planner"):
                stem = "occupancy" if what == "pgm" else "occupancy_inflated"
                pgm, yaml = map_server_files(v.analysis.occupancy, f"{stem}.pgm", planner=what != "pgm")
                out += [(f"{stem}.pgm", pgm), (f"{stem}.yaml", yaml)]
            elif what == "params":
                out.append(("params.toml", self.tuning.params.to_toml().encode()))
            else:
                raise InputError("export", what, "unknown export")
        return out

    def load_params_bytes(self, name: str, content: bytes) -> None:
        with tempfile.TemporaryDirectory() as td:
            p = Path(td) / (Path(name).name or "params.toml")
            p.write_bytes(content)
            try:
                params = Params.load(p)
            except InputError as e:
                raise InputError(name, e.field, e.problem) from None
        try:
            self._check_fits(params)
        except InputError as e:     # (named the setting and the images, not the file that asked for it: QA)
            raise InputError(name, e.field or e.source, e.problem) from None
        self.tuning.replace(params)
        self.panel.sync_params()
        self.request_render()


def camera_over(start, goal, ground_z: float = 0.0) -> tuple[tuple, tuple]:
    """(eye, look_at) of a view over the way from ``start`` to ``goal`` (world x, y; ground at ``ground_z``)."""
    start = np.asarray(start, dtype=np.float64)[:2]
    d = np.asarray(goal, dtype=np.float64)[:2] - start
    L = float(np.linalg.norm(d))
    d = d / L if L > 0.1 else np.array([1.0, 0.0])
    reach = float(np.clip(L, 3.0, 9.0))
    left = np.array([-d[1], d[0]])
    look = start + 0.5 * reach * d
    eye = look - 0.53 * reach * d - 0.45 * reach * left
    v = look - eye
    right = np.array([v[1], -v[0]]) / (np.linalg.norm(v) + 1e-12)
    shift = 0.07 * reach * right            # the side panel covers the right of the canvas
    look, eye = look + shift, eye + shift
    z = float(ground_z)
    return ((float(eye[0]), float(eye[1]), z + 0.45 * reach), (float(look[0]), float(look[1]), z))


def map_server_files(occ, image_name: str, *, planner: bool = False) -> tuple[bytes, bytes]:
    """ROS map_server files of an occupancy grid: binary PGM and its YAML.

    PGM: 0 = occupied, 254 = free, 205 = unknown; the image's top row is the grid's
    largest y (map_server convention), origin = world of the lower-left corner.

    By default the map holds the obstacles *before* inflation (``occ.raw``), as a nav2 static
    layer expects (its inflation layer adds the robot's radius); with ``planner`` it holds the
    planner's own grid (``occ.occupied``: inflated, holes filled).  Unknown (205) is only what
    was never measured (``occ.unseen``); poorly measured cells are occupied, as the planner
    treats them (a nav2 planner would otherwise drive through them as unknown).
    """
    occupied = np.asarray(occ.occupied if planner else occ.raw, bool)
    unseen = getattr(occ, "unseen", None)
    unseen = np.zeros_like(occupied) if unseen is None else np.asarray(unseen, bool) & occupied
    grid = np.full(occupied.shape, 254, np.uint8)
    grid[occupied] = 0
    grid[unseen] = 205
    img = grid[::-1]
    H, W = img.shape
    pgm = f"P5\n{W} {H}\n255\n".encode() + img.tobytes()
    x0, y0 = occ.geometry.origin_xy
    yaml = (f"image: {image_name}\nresolution: {occ.geometry.resolution_m}\norigin: [{x0}, {y0}, 0.0]\n"
            "negate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\nmode: trinary\n").encode()
    return pgm, yaml
