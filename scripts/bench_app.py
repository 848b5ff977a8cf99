"""Browser latency benchmark of the viser app (headless Chromium through Playwright).

Measures, on the default recording (or the one given), in a real browser:

* edit -> update: from an h_max slider key press until the browser has drawn a
  frame holding the new chessboard (its meshes changed, then the renderer's
  frame counter moved), median and max over repeats;
* click -> path: from a click on the terrain (a reachable known cell 1-2.5 m
  from the robot, a different one each time, projected into the app's default
  view) until a frame with the new spline was drawn;
* playback: distinct robot poses per second in the frames the browser actually
  drew while playing at the requested speed (after the idle prefetch analysed
  every frame), and how many frames the drawn robot trailed the timeline (a
  view that drops frames keeps a steady lag; one that falls behind, a growing
  one);
* frame cost (``--only frame``, not run by default): the time to render the
  default view once (synchronous render + a one-pixel read-back, device pixel
  ratio fixed at 1, or at ``--pixel-ratio``), with every layer shown, with each shown layer hidden in
  turn, and with all hidden (viser's own background quad); rounds interleave
  the variants, fastest and median round reported (the machine's speed
  drifts).

"Data applied" is when the client's scene state held the new data (before it
was drawn).

``--pixel-ratio R`` opens the app at the URL ``python -m app --pixel-ratio R``
prints (viser's ``fixedDpr``: the browser draws R pixels per CSS pixel, e.g.
0.5 for software WebGL); the default is the browser's own ratio (1 here, which
viser lowers to as little as 0.75 while frames are slow); ``--screenshot``
uses it too.

Usage::

    python scripts/bench_app.py [RECORDING] [--repeats 7] [--play-seconds 6] [--fps 10] [--viewport 1280x720]
                                [--pixel-ratio R]
                                [--only edit|click|play|frame] [--screenshot static/screenshot.png]

Times include Playwright's input dispatch (a few ms); the browser renders in
software (SwiftShader), so they are pessimistic for a desktop with a GPU.
"""

from __future__ import annotations

import socket
import statistics
import sys
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--disable-gpu", "--disable-quic", "--use-angle=swiftshader"]



RAF_RATE_JS = """(seconds) => new Promise((resolve) => {
  const ri = () => (window.__viserTestpoints && window.__viserTestpoints.rendererInfo) ?
                   window.__viserTestpoints.rendererInfo.render.frame : 0;
  let n = 0; const t0 = performance.now(); const f0 = ri();
  function step() { n++; if (performance.now() - t0 < seconds * 1000) requestAnimationFrame(step);
                    else resolve({raf: n / ((performance.now() - t0) / 1000),
                                  rendered: (ri() - f0) / ((performance.now() - t0) / 1000)}); }
  requestAnimationFrame(step);
  setTimeout(() => resolve({raf: n / seconds, rendered: 0}), seconds * 1000 + 5000);
})"""

# window.__digests[kind]() -> a number that changes when the client holds new data for that layer
SETUP_JS = """() => {
  const hashArrays = (h, arrs) => {
    for (const d of arrs) {
      if (!d) continue;
      h = (h * 31 + d.length) % 1000000007;
      for (let i = 0; i < d.length; i += 97) h = (h * 31 + d[i]) % 1000000007;
    }
    return h;
  };
  window.__digests = {
    chess: () => {
      const st = window.__viserSceneTree.getState(); let h = 7;
      for (const name of Object.keys(st).filter(k => k.startsWith('/chessboard/')).sort()) {
        const n = st[name]; const p = n.message.props;
        h = (h * 31 + (n.visibility === false ? 1 : 2)) % 1000000007;
        h = hashArrays(h, [p.vertices, p.faces, p.glb_data]);
      }
      return h;
    },
    spline: () => {
      const n = (window.__viserSceneTree.getState())['/path/spline'];
      if (!n) return 0;
      const p = n.message.props;
      return hashArrays(3, [p.points, p.positions]) + JSON.stringify(p).length;
    },
  };
  window.__frame = () => (window.__viserTestpoints && window.__viserTestpoints.rendererInfo) ?
                          window.__viserTestpoints.rendererInfo.render.frame : -1;
}"""

# start watching a layer: resolves with wall-clock ms when its new data was applied and when the
# first frame after that was rendered (what the user sees)
WATCH_JS = """([kind, timeoutMs]) => {
  const old = window.__digests[kind]();
  window.__watch = new Promise((resolve) => {
    const t0 = Date.now(); let applied = null; let f0 = null;
    function step() {
      if (applied === null) {
        if (window.__digests[kind]() !== old) { applied = Date.now(); f0 = window.__frame(); }
      } else if (window.__frame() > f0) { resolve({applied, shown: Date.now()}); return; }
      if (Date.now() - t0 > timeoutMs) { resolve({applied, shown: null}); return; }
      requestAnimationFrame(step);
    }
    step();
  });
}"""

# frame cost: median of n synchronous renders of the current scene (the canvas-size sync viser exposes
# renders at once; reading one pixel back waits for the software rasteriser to finish)
RENDER_MS_JS = """(n) => {
  const m = window.__viserMutable; const cv = m.canvas;
  const gl = cv.getContext('webgl2') || cv.getContext('webgl');
  const px = new Uint8Array(4); const t = [];
  for (let i = 0; i < n; i++) {
    const t0 = performance.now();
    m.syncCanvasSize(cv.clientWidth, cv.clientHeight);
    gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, px);
    t.push(performance.now() - t0);
  }
  t.sort((a, b) => a - b);
  const info = window.__viserTestpoints.rendererInfo.render;
  return {ms: t[Math.floor(n / 2)], triangles: info.triangles, width: cv.width, height: cv.height};
}"""

# tag of the topmost element at a viewport point (the canvas, or the side panel over it)
TOP_ELEMENT_JS = "([x, y]) => { const e = document.elementFromPoint(x, y); return e ? e.tagName : null; }"

# playback: distinct robot poses in frames the renderer actually drew, per second; and, per drawn
# frame, the wall-clock ms and the robot's pose (x, y, z, qw, qx, qy, qz) it showed
COUNT_POSES_JS = """(seconds) => new Promise((resolve) => {
  let changes = 0, last = null, lastFrame = window.__frame();
  const t0 = performance.now(); const shown = [];
  function step() {
    const f = window.__frame();
    if (f > lastFrame) {
      lastFrame = f;
      const e = window.__viserMutable.nodePoseData['/robot/body'];
      const key = e ? Array.from(e.position).map(v => v.toFixed(4)).join(',') : null;
      if (key !== last) { changes++; last = key; }
      if (e) shown.push([Date.now(), ...Array.from(e.position), ...Array.from(e.wxyz)]);
    }
    if (performance.now() - t0 < seconds * 1000) requestAnimationFrame(step);
    else resolve({changes, elapsed: (performance.now() - t0) / 1000, shown});
  }
  requestAnimationFrame(step);
  setTimeout(() => resolve({changes, elapsed: seconds, timeout: true, shown}), seconds * 1000 + 5000);
})"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def display_poses(app) -> np.ndarray:
    """(n_frames, 3): each frame's robot x, y in the scene's coordinates and its yaw."""
    sess = app.session
    poses = np.array([sess.robot_pose(k) for k in range(sess.n_frames)], dtype=np.float64)
    poses[:, :2] = app.scene.to_display(np.c_[poses[:, :2], np.zeros(len(poses))])[:, :2]
    return poses


_BACK = 2      # frames_behind: a drawn frame at most this far ahead of the timeline is sampling noise


def frames_behind(shown, timeline, poses: np.ndarray, n_frames: int) -> dict:
    """How far the drawn robot trails the timeline while playing (looping), in frames.

    ``shown``: per drawn frame, [wall ms, x, y, z, qw, qx, qy, qz] of the robot the browser drew;
    ``timeline``: (wall ms, frame) samples of the server's timeline.  Each drawn pose is matched to
    the nearest recorded pose (position, plus yaw at 0.2 m per radian); the lag is the timeline's
    frame at that moment less the drawn one, both counted across the loop's wraps (a path that
    passes a place twice with the same heading can be matched to the wrong lap).  Returns the
    median, 95th percentile and maximum over the drawn frames, and the medians of the first and
    second half (a view that falls behind shows a growing lag; one that drops frames does not)."""
    if not shown or not timeline or n_frames <= 2 * _BACK + 1:      # (a loop too short to tell laps apart)
        return {"n": 0}
    s = np.asarray(shown, dtype=np.float64)
    qw, qz = s[:, 4], s[:, 7]
    yaw = 2.0 * np.arctan2(qz, qw)                 # the robot turns about z only
    dyaw = np.angle(np.exp(1j * (yaw[:, None] - poses[None, :, 2])))
    cost = np.hypot(s[:, 1, None] - poses[None, :, 0], s[:, 2, None] - poses[None, :, 1]) + 0.2 * np.abs(dyaw)
    drawn = np.argmin(cost, axis=1)
    tl = np.asarray(timeline, dtype=np.float64)
    # the timeline unwrapped across the loop by its wraps; the drawn frames by steps taken, among those
    # congruent modulo the loop, nearest the timeline's own advance between the two draws (the lag
    # changes by less than half a loop from one drawn frame to the next, however many frames a long
    # frame dropped); the first drawn frame at most _BACK ahead of the timeline (sampling noise)
    t_frames = tl[:, 1] + n_frames * np.r_[0, np.cumsum(np.diff(tl[:, 1]) < 0)]
    i = np.clip(np.searchsorted(tl[:, 0], s[:, 0], side="right") - 1, 0, len(tl) - 1)
    tf = t_frames[i]
    d = np.diff(drawn).astype(np.float64)
    step = d + n_frames * np.round((np.diff(tf) - d) / n_frames)
    first = (tf[0] - drawn[0]) % n_frames
    first = first - n_frames if first >= n_frames - _BACK else first
    lag = (tf - tf[0]) - np.r_[0.0, np.cumsum(step)] + first
    half = len(lag) // 2
    return {"n": int(len(lag)), "median": float(np.median(lag)), "p95": float(np.percentile(lag, 95)),
            "max": int(lag.max()), "first_half": float(np.median(lag[:half])) if half else float("nan"),
            "second_half": float(np.median(lag[half:]))}


def project(cam, p_world, width, height):
    """Pixel (u, v) of a world point in a client's view (viser cameras: OpenCV axes, vertical fov)."""
    import viser.transforms as vtf
    R = vtf.SO3(np.asarray(cam.wxyz)).as_matrix()
    pc = R.T @ (np.asarray(p_world, float) - np.asarray(cam.position, float))
    if pc[2] <= 0:
        return None
    f = 0.5 * height / np.tan(0.5 * cam.fov)
    u, v = 0.5 * width + f * pc[0] / pc[2], 0.5 * height + f * pc[1] / pc[2]
    return (u, v) if 0 <= u < width and 0 <= v < height else None


def screenshot(args) -> int:
    """static/screenshot.png: mesh, chessboard, cells, path, goal and auxiliary point, with the plan in the panel."""
    from playwright.sync_api import sync_playwright

    from app.core import App, default_recording, resolve_recording
    rec = resolve_recording(args.recording, progress=True) if args.recording else default_recording(progress=True)
    app = App(rec, port=free_port(), light=True, pixel_ratio=args.pixel_ratio, verbose=False)
    app.scene.mesh_stride, app.scene.unlit = 1, False      # the full, lit mesh for a still picture
    sess = app.session
    while sess.n_processed < sess.n_frames:
        time.sleep(0.2)
    app.set_frame(sess.n_frames - 1)
    app.worker.wait_idle(60)
    vw, vh = args.viewport if args.viewport != (1280, 720) else (1600, 900)
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        page = browser.new_page(viewport={"width": vw, "height": vh})
        page.goto(app.url)
        page.wait_for_function("() => window.__viserSceneTree && "
                               "Object.keys(window.__viserSceneTree.getState()).includes('/path/spline')",
                               timeout=60000)
        page.get_by_role("tab", name="Goal").click()
        app._set_initial_camera(app.recording)
        try:    # viser's "software WebGL" notice covers the scene
            page.locator(".mantine-Notification-root button").first.click(timeout=3000)
        except Exception:  # noqa: BLE001 - not shown
            pass
        time.sleep(4.0)
        Path(args.screenshot).parent.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=args.screenshot)
        browser.close()
    app.stop()
    p = app.view.plan
    print(f"saved {args.screenshot} ({vw}x{vh}): frame {app.view.k + 1}/{sess.n_frames}, "
          f"plan {p.status if p else None}")
    return 0


def frame_costs(browser, app, vw: int, vh: int, rounds: int) -> dict:
    """Render time of the default view with every shown layer, without each in turn, and with none:
    ``{"all": (fastest, median), "without": {layer: (fastest, median)}, "none": ..., "triangles", "size"}``."""
    from app.scene import LAYERS
    page = browser.new_page(viewport={"width": vw, "height": vh})
    page.goto(app.url if app.pixel_ratio is not None else f"{app.url}/?fixedDpr=1")   # (fixed at 1 by default)
    page.wait_for_function("() => window.__viserMutable && window.__viserTestpoints && "
                           "Object.keys(window.__viserSceneTree.getState()).some(k => k.startsWith('/chessboard/'))")
    app._set_initial_camera(app.recording)
    time.sleep(3.0)
    shown = [n for n in LAYERS if app.scene.visible[n]]
    groups = app.scene._groups
    # every variant is preceded by the full view, which is timed each time too (its own fastest / median)
    variants = [v for n in shown for v in (("all", []), (n, [n]))] + [("all", []), ("none", shown)]
    times = {name: [] for name, _ in variants}
    info = page.evaluate(RENDER_MS_JS, 3)
    for _ in range(rounds):
        for name, hide in variants:
            for n in hide:
                groups[n].visible = False
            time.sleep(0.4)                                    # the visibility messages applied
            times[name].append(page.evaluate(RENDER_MS_JS, 5)["ms"])
            for n in hide:
                groups[n].visible = True
    page.close()
    stat = {k: (min(v), statistics.median(v)) for k, v in times.items()}
    return {"all": stat["all"], "none": stat["none"], "without": {n: stat[n] for n in shown},
            "triangles": info["triangles"], "size": f"{info['width']}x{info['height']}"}


def _viewport(text: str) -> tuple[int, int]:
    """argparse type of ``--viewport WxH``: whole numbers of pixels, 200 .. 8000 each."""
    import argparse
    w, _, h = text.lower().partition("x")
    try:
        size = int(w), int(h)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT in pixels, e.g. 1280x720, got {text!r}") from None
    if not all(200 <= v <= 8000 for v in size):
        raise argparse.ArgumentTypeError(f"expected 200 .. 8000 pixels each way, got {text!r}")
    return size


def main(argv=None) -> int:
    from pipeline.errors import ArgumentParser, number_in, whole_number
    ap = ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("recording", nargs="?")
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--play-seconds", type=float, default=6.0)
    ap.add_argument("--fps", type=number_in(1.0, 60.0), default=10.0, help="playback speed, frames/s")
    ap.add_argument("--viewport", type=_viewport, default="1280x720", help="browser window, WxH")
    ap.add_argument("--pixel-ratio", type=number_in(0.25, 4.0), metavar="R",
                    help="open the app as python -m app --pixel-ratio R prints it (viser's fixedDpr; "
                         "default: the browser's own, which viser adapts between 0.75 and 1 here)")
    ap.add_argument("--rounds", type=whole_number(1), default=8, help="frame cost: rounds over the variants")
    ap.add_argument("--click-tab", default="Goal", help="side-panel tab open during the click test")
    ap.add_argument("--only", choices=("edit", "click", "play", "frame"), action="append",
                    help="run only these measurements (repeatable)")
    ap.add_argument("--screenshot", metavar="PNG", help="instead of measuring, save a screenshot of the app "
                    "(last frame, the recording's goal, full-detail lit mesh, Goal tab) and exit")
    args = ap.parse_args(argv)
    if not Path(CHROMIUM).exists():   # Playwright's own error is a long traceback
        print(f"bench_app: {CHROMIUM}: no Chromium there (Debian: apt-get install -y chromium)", file=sys.stderr)
        return 2
    if args.screenshot:
        return screenshot(args)

    from playwright.sync_api import sync_playwright

    from app.core import App, default_recording, resolve_recording
    rec = resolve_recording(args.recording, progress=True) if args.recording else default_recording(progress=True)
    t0 = time.perf_counter()
    app = App(rec, port=free_port(), light=True, pixel_ratio=args.pixel_ratio, verbose=False)
    sess = app.session
    while sess.n_processed < sess.n_frames:           # the worker fuses every frame ahead when idle
        time.sleep(0.2)
    app.worker.wait_idle(120)
    t_fuse = time.perf_counter() - t0
    print(f"recording {rec}: {sess.n_frames} frames fused in {t_fuse:.1f} s "
          f"({1000 * t_fuse / sess.n_frames:.0f} ms/frame)")
    app.set_frame(sess.n_frames - 1)
    app.worker.wait_idle(60)

    res = {}
    edit, server_ms, click, statuses, click_err, missed = [], [], [], [], [], []
    under_panel = 0

    def want(what):
        return what in args.only if args.only else what != "frame"
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        vw, vh = args.viewport
        page = browser.new_page(viewport={"width": vw, "height": vh})
        page.set_default_timeout(60000)
        page.goto(app.url)
        page.wait_for_function("() => window.__viserSceneTree && window.__viserPointer && "
                               "window.__viserPointer.hasSceneClickFilter() && window.__viserTestpoints && "
                               "Object.keys(window.__viserSceneTree.getState()).some(k => k.startsWith('/chessboard/'))")
        page.evaluate(SETUP_JS)
        time.sleep(2.0)
        res["idle"] = page.evaluate(RAF_RATE_JS, 2.0)

        def timed(kind, action, timeout_ms=10000):
            """(applied ms, shown ms) after ``action`` (wall clock from just before it), or None."""
            page.evaluate(WATCH_JS, [kind, timeout_ms])
            t = time.time() * 1000.0
            action()
            out = page.evaluate("() => window.__watch")
            if out["shown"] is None:
                return None
            return out["applied"] - t, out["shown"] - t

        # ---------------------------------------------------------- edit -> update
        if want("edit"):
            page.get_by_role("tab", name="Tune").click()
            label = page.locator("label", has_text="h_max (m)").first
            slider = page.locator(f'[id="{label.get_attribute("for")}"] [role="slider"]')
            slider.focus()
            for r in range(args.repeats):
                app.worker.wait_idle(30)
                time.sleep(0.6)
                app.last_latency_ms = None
                out = timed("chess", lambda: slider.press("End" if r % 2 == 0 else "Home"))
                if out is not None:
                    edit.append(out)
                if app.last_latency_ms is not None:
                    server_ms.append(app.last_latency_ms)
            slider.press("Home")
            for _ in range(9):     # back to the default 0.10 m (0.01 + 9 * 0.01)
                slider.press("ArrowRight")
            app.worker.wait_idle(30)

        # ---------------------------------------------------------- click -> path
        if want("click"):
            page.get_by_role("tab", name=args.click_tab).click()
            app._set_initial_camera(app.recording)          # the view a user has: clicks on projected points
            time.sleep(1.5)
            v = app.view
            x, y, yaw = sess.robot_pose(v.k)
            occ = v.analysis.occupancy
            reach = getattr(occ, "reachable", None)
            free = np.argwhere(reach if reach is not None else ~occ.occupied)
            cand = occ.geometry.index_to_world(free[:, 0], free[:, 1])
            d = np.hypot(cand[:, 0] - x, cand[:, 1] - y)
            cam = next(iter(app.server.get_clients().values())).camera
            box = page.locator("canvas").first.bounding_box()
            for r in range(4 * args.repeats):   # candidates under the side panel are skipped
                if len(click) + len(missed) >= args.repeats:
                    break
                app.worker.wait_idle(30)
                time.sleep(0.6)
                # a reachable known cell 1-2.5 m from the robot, a different one each time
                pick = np.flatnonzero((d > 1.0) & (d < 2.5))
                g = cand[pick[(r * 7919) % len(pick)]] if len(pick) else np.array([x + 1.0, y])
                z = float(v.emap.height[v.emap.geometry.world_to_index(g)]) if np.isfinite(
                    v.emap.height[v.emap.geometry.world_to_index(g)]) else 0.0
                px = project(cam, app.scene.to_display([g[0], g[1], z]), box["width"], box["height"])
                # a point under the side panel (a small viewport) would click the panel, not the scene
                if px is None:
                    continue
                if page.evaluate(TOP_ELEMENT_JS, [box["x"] + px[0], box["y"] + px[1]]) != "CANVAS":
                    under_panel += 1
                    continue
                out = timed("spline", lambda: page.mouse.click(box["x"] + px[0], box["y"] + px[1]))
                app.worker.wait_idle(30)
                statuses.append(app.view.plan.status if app.view.plan else "none")
                if app.goal is not None:
                    click_err.append(float(np.hypot(app.goal[0] - g[0], app.goal[1] - g[1])))
                if out is not None:
                    click.append(out)
                else:
                    missed.append(r)

        # ---------------------------------------------------------- playback
        if want("play"):
            t = time.perf_counter()
            def analysed():
                return sum(sess.has_analysis(k, app.tuning.params) for k in range(sess.n_frames))
            while analysed() < sess.n_frames and time.perf_counter() - t < 120:   # idle prefetch
                time.sleep(0.2)
            app._set_initial_camera(app.recording)
            time.sleep(1.0)
            app.timeline.set_fps(args.fps)
            app.timeline.loop = True
            app.panel.loop.value = True
            app.set_frame(0)                 # drawn before counting: no frame left from the phases before
            app.worker.wait_idle(30)
            time.sleep(1.0)
            timeline, stop = [], threading.Event()

            def sample_timeline():          # (wall-clock ms, the timeline's frame) every 5 ms
                while not stop.is_set():
                    timeline.append((time.time() * 1000.0, app.timeline.frame))
                    time.sleep(0.005)
            sampler = threading.Thread(target=sample_timeline, daemon=True)
            app.timeline.play()
            sampler.start()
            n0 = app.render_count
            t = time.perf_counter()
            out = page.evaluate(COUNT_POSES_JS, args.play_seconds)
            el = time.perf_counter() - t
            stop.set()
            sampler.join()
            app.timeline.pause()
            res["playback_client_fps"] = out["changes"] / out["elapsed"]
            res["playback_server_fps"] = (app.render_count - n0) / el
            res["playback_behind"] = frames_behind(out["shown"], timeline, display_poses(app), sess.n_frames)
        if want("frame"):
            res["frame"] = frame_costs(browser, app, vw, vh, args.rounds)
        browser.close()
    app.stop()

    def fmt(xs, i):
        v = [x[i] for x in xs]
        return f"median {statistics.median(v):.0f} ms, max {max(v):.0f} ms" if v else "no sample"

    ratio = f", pixel ratio {args.pixel_ratio:g}" if args.pixel_ratio else ""
    print(f"browser (software WebGL, {vw}x{vh}{ratio}): requestAnimationFrame {res['idle']['raf']:.0f}/s, "
          f"{res['idle']['rendered']:.1f} frames/s rendered with the scene idle")
    if want("edit"):
        print(f"edit -> update (h_max key press -> new chessboard drawn in the browser): {fmt(edit, 1)} "
              f"[data applied: {fmt(edit, 0)}; server request -> sent: median "
              f"{statistics.median(server_ms) if server_ms else float('nan'):.0f} ms] ({len(edit)}/{args.repeats} samples)"
              f"  target 200 ms")
    if want("click"):
        print(f"click -> path (terrain click -> new spline drawn in the browser): {fmt(click, 1)} "
              f"[data applied: {fmt(click, 0)}] ({len(click)}/{args.repeats} samples; plans {statuses}; "
              f"goal within {max(click_err) if click_err else float('nan'):.2f} m of the clicked cell; "
              f"{under_panel} candidate points under the side panel skipped)  target 150 ms")
    if want("frame"):
        fr = res["frame"]
        print(f"frame cost (one render of the default view, {fr['size']}, {fr['triangles']} triangles, "
              f"{args.rounds} rounds): fastest {fr['all'][0]:.1f} ms, median {fr['all'][1]:.1f} ms")
        for name, (lo, med) in fr["without"].items():
            print(f"  without {name:<12} {lo:6.1f} ms ({lo - fr['all'][0]:+5.1f}), median {med:6.1f} ms "
                  f"({med - fr['all'][1]:+5.1f})")
        print(f"  nothing shown (viser's background quad): {fr['none'][0]:.1f} ms, median {fr['none'][1]:.1f} ms")
    if want("play"):
        print(f"playback at {args.fps:.0f} frames/s requested: the browser drew {res['playback_client_fps']:.1f} "
              f"distinct frames/s, the server sent {res['playback_server_fps']:.1f} frames/s  target >= 10")
        b = res["playback_behind"]
        if b["n"]:
            ms = 1000.0 / args.fps
            print(f"  the drawn robot trailed the timeline by median {b['median']:.0f}, 95th percentile "
                  f"{b['p95']:.0f}, max {b['max']} frames (max {b['max'] * ms:.0f} ms at this speed; "
                  f"median {b['first_half']:.0f} in the first half, {b['second_half']:.0f} in the second: "
                  f"{'falling behind' if b['second_half'] > b['first_half'] + 1 else 'not falling behind'}; "
                  f"{b['n']} drawn frames)")
    return 0


if __name__ == "__main__":
    from pipeline.errors import run_main
    run_main(main, "bench_app")
