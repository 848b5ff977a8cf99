"""Browser latency benchmark of the viser app (headless Chromium through Playwright).

Measures, on the default recording (or the one given), in a real browser:

* edit -> update: an h_max slider key press until the client holds the new
  chessboard (the node's bytes changed), median over repeats;
* click -> path: a click on the terrain until the client holds the new spline;
* playback: frames per second the client actually shows while playing
  (distinct robot poses applied per second), at the requested speed.

Usage::

    python scripts/bench_app.py [RECORDING] [--repeats 7] [--play-seconds 6] [--fps 10]

Times include Playwright's input dispatch (a few ms); the browser renders in
software (SwiftShader), so they are pessimistic for a desktop with a GPU.
"""

from __future__ import annotations

import argparse
import socket
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--disable-gpu", "--disable-quic", "--use-angle=swiftshader"]

DIGEST_JS = """(name) => {
  const n = (window.__viserSceneTree.getState())[name];
  if (!n) return null;
  const p = n.message.props;
  const d = p.glb_data || p._data || p.points;
  if (!d) return JSON.stringify(p).length;
  let h = d.length;
  for (let i = 0; i < d.length; i += 97) h = (h * 31 + d[i]) % 1000000007;
  return h;
}"""

CHANGED_JS = """([name, old]) => {
  const n = (window.__viserSceneTree.getState())[name];
  if (!n) return false;
  const p = n.message.props;
  const d = p.glb_data || p._data || p.points;
  if (!d) return JSON.stringify(p).length !== old;
  let h = d.length;
  for (let i = 0; i < d.length; i += 97) h = (h * 31 + d[i]) % 1000000007;
  return h !== old;
}"""

RAF_RATE_JS = """(seconds) => new Promise((resolve) => {
  let n = 0; const t0 = performance.now();
  function step() { n++; if (performance.now() - t0 < seconds * 1000) requestAnimationFrame(step);
                    else resolve(n / ((performance.now() - t0) / 1000)); }
  requestAnimationFrame(step);
  setTimeout(() => resolve(n / seconds), seconds * 1000 + 5000);
})"""

COUNT_POSES_JS = """(seconds) => new Promise((resolve) => {
  const seen = [];
  let last = null;
  const t0 = performance.now();
  function step() {
    const e = window.__viserMutable.nodePoseData['/robot/body'];
    const key = e ? e.position.map(v => v.toFixed(4)).join(',') : null;
    if (key !== last) { seen.push(performance.now()); last = key; }
    if (performance.now() - t0 < seconds * 1000) requestAnimationFrame(step);
    else resolve({changes: seen.length, elapsed: (performance.now() - t0) / 1000});
  }
  requestAnimationFrame(step);
  setTimeout(() => resolve({changes: seen.length, elapsed: seconds, timeout: true}), seconds * 1000 + 5000);
})"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def median_ms(xs):
    return statistics.median(xs) * 1000.0 if xs else float("nan")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("recording", nargs="?")
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--play-seconds", type=float, default=6.0)
    ap.add_argument("--fps", type=float, default=10.0)
    ap.add_argument("--viewport", default="1280x720", help="browser window, WxH")
    args = ap.parse_args(argv)

    from playwright.sync_api import sync_playwright

    from app.core import App, default_recording, resolve_recording
    rec = resolve_recording(args.recording, progress=True) if args.recording else default_recording(progress=True)
    t0 = time.perf_counter()
    app = App(rec, port=free_port(), light=True, verbose=False)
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
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        vw, vh = (int(t) for t in args.viewport.split("x"))
        page = browser.new_page(viewport={"width": vw, "height": vh})
        page.set_default_timeout(60000)
        page.goto(app.url)
        page.wait_for_function("() => window.__viserSceneTree && window.__viserPointer && "
                               "window.__viserPointer.hasSceneClickFilter() && "
                               "Object.keys(window.__viserSceneTree.getState()).includes('/chessboard/planes')")
        time.sleep(2.0)
        res["idle_raf_fps"] = page.evaluate(RAF_RATE_JS, 2.0)

        # ---------------------------------------------------------- edit -> update
        page.get_by_role("tab", name="Tune").click()
        label = page.locator("label", has_text="h_max (m)").first
        slider = page.locator(f'[id="{label.get_attribute("for")}"] [role="slider"]')
        slider.focus()
        lat = []
        server_ms = []
        for r in range(args.repeats):
            app.worker.wait_idle(30)
            time.sleep(0.3)
            old = page.evaluate(DIGEST_JS, "/chessboard/planes")
            t = time.perf_counter()
            slider.press("End" if r % 2 == 0 else "Home")
            page.wait_for_function(CHANGED_JS, arg=["/chessboard/planes", old], polling="raf", timeout=30000)
            page.evaluate("() => new Promise(r => requestAnimationFrame(() => r()))")   # one frame drawn
            lat.append(time.perf_counter() - t)
            if app.last_latency_ms is not None:
                server_ms.append(app.last_latency_ms / 1000)
        res["edit_to_update_ms"] = median_ms(lat)
        res["edit_server_ms"] = median_ms(server_ms)
        slider.press("Home")
        for _ in range(9):     # back to the default 0.10 m (0.01 + 9 * 0.01)
            slider.press("ArrowRight")
        app.worker.wait_idle(30)

        # ---------------------------------------------------------- click -> path
        page.get_by_role("tab", name="Goal").click()
        v = app.view
        x, y, _ = sess.robot_pose(v.k)
        free = np.argwhere(v.analysis.occupancy.free) if hasattr(v.analysis.occupancy, "free") else None
        og = v.analysis.occupancy.geometry
        cand = og.index_to_world(free[:, 0], free[:, 1]) if free is not None and len(free) else np.array([[x + 1, y]])
        d = np.hypot(cand[:, 0] - x, cand[:, 1] - y)
        target = cand[np.argmin(np.abs(d - 1.5))]
        z = float(np.nanmedian(v.emap.height))
        for c in app.server.get_clients().values():
            c.camera.position = (float(target[0]), float(target[1]) - 0.01, z + 4.0)
            c.camera.look_at = (float(target[0]), float(target[1]), z)
        time.sleep(1.0)
        box = page.locator("canvas").first.bounding_box()
        cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
        lat = []
        statuses = []
        for r in range(args.repeats):
            app.worker.wait_idle(30)
            time.sleep(0.3)
            old = page.evaluate(DIGEST_JS, "/path/spline")
            dx = (r % 3 - 1) * 15
            t = time.perf_counter()
            page.mouse.click(cx + dx, cy + 5 * (r % 2))
            try:
                page.wait_for_function(CHANGED_JS, arg=["/path/spline", old], polling="raf", timeout=10000)
            except Exception:   # noqa: BLE001 - no path (no spline) for this click
                statuses.append(app.view.plan.status if app.view.plan else "none")
                continue
            page.evaluate("() => new Promise(r => requestAnimationFrame(() => r()))")
            lat.append(time.perf_counter() - t)
            statuses.append(app.view.plan.status)
        res["click_to_path_ms"] = median_ms(lat)
        res["click_samples"] = len(lat)
        res["click_statuses"] = statuses

        # ---------------------------------------------------------- playback
        app._set_initial_camera(app.recording)
        app.timeline.set_fps(args.fps)
        app.timeline.loop = True
        app.panel.loop.value = True
        app.timeline.seek(0)
        app.timeline.play()
        n0 = app.render_count
        t = time.perf_counter()
        out = page.evaluate(COUNT_POSES_JS, args.play_seconds)
        el = time.perf_counter() - t
        app.timeline.pause()
        res["playback_client_fps"] = out["changes"] / out["elapsed"]
        res["playback_server_fps"] = (app.render_count - n0) / el
        res["requested_fps"] = args.fps
        browser.close()
    app.stop()

    print(f"browser (software WebGL, {args.viewport}) draws {res['idle_raf_fps']:.1f} frames/s with the scene idle")
    print(f"edit -> update (h_max slider to new chessboard in the browser): median {res['edit_to_update_ms']:.0f} ms "
          f"(server request -> sent {res['edit_server_ms']:.0f} ms), {args.repeats} repeats")
    print(f"click -> path (terrain click to new spline in the browser):     median {res['click_to_path_ms']:.0f} ms "
          f"({res['click_samples']} samples; plan statuses {res['click_statuses']})")
    print(f"playback at {res['requested_fps']:.0f} frames/s requested: browser shows {res['playback_client_fps']:.1f} "
          f"frames/s, server renders {res['playback_server_fps']:.1f} frames/s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
