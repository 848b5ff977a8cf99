"""Browser tests of the viser app (headless Chromium through Playwright).

One app server (in this process, a free port, a 6-frame simulated recording)
and one page serve every test; the launch recipe is the one of VISER_NOTES.md.
Run: ``pytest -q -m browser tests/test_browser_app.py``.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
from app_helpers import free_port

pytestmark = pytest.mark.browser
playwright_sync = pytest.importorskip("playwright.sync_api")

ROOT = Path(__file__).resolve().parent.parent
ARTIFACTS = ROOT / "test-artifacts"
CHROMIUM = "/usr/bin/chromium"
ARGS = ["--disable-gpu", "--disable-quic", "--use-angle=swiftshader"]


def wait_for(pred, timeout=20.0, every=0.05, what="condition"):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        v = pred()
        if v:
            return v
        time.sleep(every)
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")


# JS helpers evaluated in the page -------------------------------------------------
NODES_JS = "() => Object.keys(window.__viserSceneTree ? window.__viserSceneTree.getState() : {})"
DIGEST_JS = """(name) => {
  const n = (window.__viserSceneTree.getState())[name];
  if (!n) return null;
  const p = n.message.props;
  const d = p.glb_data || p._data || p.points || p.vertices;
  if (!d) return JSON.stringify(p).length;
  let h = d.length;
  for (let i = 0; i < d.length; i += 97) h = (h * 31 + d[i]) % 1000000007;
  return h;
}"""
# the chessboard: one plain mesh per class under /chessboard/ (vertices, faces, visibility)
CHESS_JS = """() => {
  const st = window.__viserSceneTree.getState();
  let h = 7;
  for (const name of Object.keys(st).filter(k => k.startsWith('/chessboard/')).sort()) {
    const n = st[name]; const p = n.message.props;
    h = (h * 31 + (n.visibility === false ? 1 : 2)) % 1000000007;
    for (const d of [p.vertices, p.faces, p.glb_data]) {
      if (!d) continue;
      h = (h * 31 + d.length) % 1000000007;
      for (let i = 0; i < d.length; i += 97) h = (h * 31 + d[i]) % 1000000007;
    }
  }
  return h;
}"""


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    if not Path(CHROMIUM).exists():
        pytest.skip("no chromium at /usr/bin/chromium")
    from app.core import App
    from app_helpers import small_recording
    rec = small_recording(tmp_path_factory.mktemp("rec") / "field6", n_frames=6)
    a = App(rec, port=free_port(), light=True, verbose=False)
    a.worker.wait_idle(60)
    yield a
    a.stop()


@pytest.fixture(scope="module")
def page(app):
    with playwright_sync.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        pg = browser.new_page(viewport={"width": 1280, "height": 720})
        pg.set_default_timeout(30000)
        pg.goto(app.url)
        pg.wait_for_function("() => window.__viserSceneTree && "
                             "Object.keys(window.__viserSceneTree.getState()).some(k => k.startsWith('/terrain/tile_'))",
                             timeout=60000)
        yield pg
        browser.close()


VISIBILITY_JS = """(name) => {
  const n = (window.__viserSceneTree.getState())[name];
  return n ? (n.visibility ?? true) : null;
}"""


def visibility(page, name):
    return page.evaluate(VISIBILITY_JS, name)


def nodes(page) -> list[str]:
    return page.evaluate(NODES_JS)


def digest(page, name):
    return page.evaluate(DIGEST_JS, name)


def click_tab(page, label: str):
    page.get_by_role("tab", name=label).click()


def test_page_connects_and_layers_exist(app, page):
    from app.scene import DEFAULT_VISIBLE, LAYERS
    assert page.get_by_text("stereo planner").first.is_visible()        # the connection label
    names = set(nodes(page))
    for layer in LAYERS:                                                  # every layer's group node
        assert f"/{layer}" in names, f"/{layer} missing from the client's scene; has {sorted(names)[:40]}"
    assert any(n.startswith("/chessboard/") for n in names)              # one plain mesh per class present
    for node in ("/cells/outlines", "/robot/body", "/robot/frustum", "/goal/marker",
                 "/path/spline"):                                         # content of the layers shown by default
        assert node in names, f"{node} missing from the client's scene; has {sorted(names)[:40]}"
    assert any(n.startswith("/terrain/tile_") for n in names)
    hidden = [n for n, on in DEFAULT_VISIBLE.items() if not on]
    for layer in hidden:                                                  # hidden layers cost nothing until shown
        assert visibility(page, f"/{layer}") is False


def test_toggling_a_hidden_layer_on_shows_it_up_to_date(app, page):
    """The occupancy grid is hidden by default (not drawn); its checkbox shows it at once, current."""
    assert not app.scene.visible["occupancy"]
    assert "/occupancy/grid" not in nodes(page)
    label = page.locator("label", has_text="occupancy grid").first
    box = page.locator(f'[id="{label.get_attribute("for")}"]')
    box.click()
    wait_for(lambda: "/occupancy/grid" in nodes(page) and visibility(page, "/occupancy") is True,
             what="the occupancy grid shown in the client")
    wait_for(lambda: not app.worker.pending(), what="the worker to settle")
    occ = app.view.analysis.occupancy           # what the client holds is the current grid
    assert app.scene.drawn_occupancy is occ
    box.click()                                 # hide it again: the group is hidden in the client
    wait_for(lambda: visibility(page, "/occupancy") is False, what="the occupancy layer hidden")
    assert not app.scene.visible["occupancy"]


def test_h_max_slider_changes_chessboard(app, page):
    app.set_frame(app.session.n_frames - 1)     # a map of several frames: classes with good measures
    wait_for(lambda: app.view.k == app.session.n_frames - 1 and not app.worker.pending(), what="the last frame")
    cls0 = app.view.analysis.chessboard.cls.copy()
    click_tab(page, "Tune")
    wait_for(lambda: page.evaluate(CHESS_JS) == page.evaluate(CHESS_JS), what="a settled chessboard")
    time.sleep(0.5)
    before = page.evaluate(CHESS_JS)
    h0 = app.tuning.params.terrain.h_max_m
    label = page.locator("label", has_text="h_max (m)").first
    sid = label.get_attribute("for")
    slider = page.locator(f'[id="{sid}"] [role="slider"]')
    slider.focus()
    slider.press("End")
    wait_for(lambda: app.tuning.params.terrain.h_max_m > h0, what="h_max edit to reach the server")
    assert app.tuning.params.terrain.h_max_m == pytest.approx(0.5)
    wait_for(lambda: not app.worker.pending() and app.view.analysis.chessboard.params.h_max_m == 0.5,
             what="the new chessboard on the server")
    assert (app.view.analysis.chessboard.cls != cls0).any(), "h_max 0.5 changed no class on this map"
    wait_for(lambda: page.evaluate(CHESS_JS) != before, what="new chessboard meshes in the client")
    slider.press("Home")
    wait_for(lambda: app.tuning.params.terrain.h_max_m < 0.05, what="h_max back down")


def test_click_on_terrain_sets_goal_and_spline_appears(app, page):
    page.wait_for_function("() => window.__viserPointer && window.__viserPointer.hasSceneClickFilter()")
    click_tab(page, "Goal")
    v = app.view
    known = np.argwhere(np.isfinite(v.emap.height))
    ii, jj = known[len(known) // 2]
    target = v.emap.geometry.index_to_world(ii, jj)
    z = float(v.emap.height[ii, jj])
    clients = list(app.server.get_clients().values())
    for c in clients:   # look straight down on a known cell so the canvas centre ray hits it
        c.camera.position = (float(target[0]), float(target[1]) - 0.01, z + 5.0)
        c.camera.look_at = (float(target[0]), float(target[1]), z)
    time.sleep(0.5)
    old_goal = app.goal
    box = page.locator("canvas").first.bounding_box()   # the 3-D canvas fills the page under the panel
    page.mouse.click(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    wait_for(lambda: app.goal is not None and app.goal != old_goal, what="the click to reach the server")
    assert np.hypot(app.goal[0] - target[0], app.goal[1] - target[1]) < 0.3
    wait_for(lambda: "/path/spline" in nodes(page) or (app.view.plan is not None and len(app.view.plan.path) < 2),
             what="a spline node in the client")
    assert "/goal/marker" in nodes(page)


def test_stepping_the_timeline_grows_the_map(app, page):
    page.get_by_role("button", name="|◀", exact=True).click()
    wait_for(lambda: app.view is not None and app.view.k == 0 and not app.worker.pending(), what="frame 0")
    known0 = int(np.isfinite(app.view.emap.height).sum())

    def client_tiles():
        return len([n for n in nodes(page) if n.startswith("/terrain/tile_")])
    wait_for(lambda: client_tiles() == len(app.scene._tiles), what="the client to hold frame 0's tiles")
    tiles0 = client_tiles()
    for _ in range(5):
        page.get_by_role("button", name="▶", exact=True).click()
        time.sleep(0.15)
    wait_for(lambda: app.view.k == 5 and not app.worker.pending(), what="frame 5")
    known5 = int(np.isfinite(app.view.emap.height).sum())
    assert known5 > known0
    wait_for(lambda: client_tiles() > tiles0, what="more terrain tiles in the client")


def test_timeline_hotkeys(app, page):
    page.evaluate("() => document.activeElement && document.activeElement.blur()")
    page.keyboard.press("h")                                  # first frame
    wait_for(lambda: app.timeline.frame == 0, what="H: first frame")
    page.keyboard.press("l")                                  # step forward
    wait_for(lambda: app.timeline.frame == 1, what="L: step forward")
    page.keyboard.press("g")                                  # last frame
    wait_for(lambda: app.timeline.frame == app.session.n_frames - 1, what="G: last frame")
    page.keyboard.press("j")                                  # step back
    wait_for(lambda: app.timeline.frame == app.session.n_frames - 2, what="J: step back")
    page.keyboard.press("k")                                  # play / pause
    wait_for(lambda: app.timeline.playing or app.timeline.frame == app.session.n_frames - 1, what="K: play")
    app.timeline.pause()
    wait_for(lambda: not app.worker.pending(), what="the worker to settle")


def test_tabs_share_the_session_and_a_closed_tab_stalls_nothing(app, page):
    second = page.context.browser.new_page(viewport={"width": 800, "height": 600})
    second.set_default_timeout(30000)
    second.goto(app.url)
    second.wait_for_function("() => window.__viserSceneTree && "
                             "Object.keys(window.__viserSceneTree.getState()).includes('/goal/marker')", timeout=60000)
    # (viser counts a tab once its first camera message arrives, which can follow the scene it was sent)
    wait_for(lambda: len(app.server.get_clients()) == 2, what="the second tab to be counted")
    g0 = app.goal
    app.set_goal((g0[0] - 0.3, g0[1] + 0.2))                 # one session: both tabs get the new plan
    wait_for(lambda: not app.worker.pending() and app.view.goal == app.goal, what="the new goal drawn")
    pos = """() => { const e = window.__viserMutable.nodePoseData['/goal/marker'];
                     return e ? Array.from(e.position).slice(0, 2) : null; }"""
    for pg in (page, second):
        wait_for(lambda pg=pg: pg.evaluate(pos) is not None
                 and np.allclose(pg.evaluate(pos), app.goal, atol=1e-3), what="the goal marker in both tabs")
    second.close()                                           # a tab goes away mid-session
    wait_for(lambda: len(app.server.get_clients()) == 1, what="the closed tab to leave")
    k = app.view.k
    app.set_frame(0 if k else 1)
    wait_for(lambda: app.view.k != k and not app.worker.pending(), what="a render after the tab closed")
    assert not app.worker.errors, app.worker.errors
    app.set_goal(g0)


def test_pixel_ratio_url_draws_fewer_pixels(app, page):
    """``python -m app --pixel-ratio 0.5`` prints a URL whose page draws 0.5 pixels per CSS pixel."""
    old = app.pixel_ratio
    app.pixel_ratio = 0.5
    try:
        url = app.url
    finally:
        app.pixel_ratio = old
    assert url.endswith("/?fixedDpr=0.5") and app.url.endswith(str(app.server.get_port()))
    size = "() => { const c = window.__viserMutable.canvas; return [c.width, c.height, c.clientWidth, c.clientHeight]; }"
    # (without it viser adapts the ratio between 0.75 and 1 to the frame rate: this module's page is often
    # at 0.75 by now; a fixed ratio turns that off, and 0.5 lies below anything the adaptation gives)
    second = page.context.browser.new_page(viewport={"width": 800, "height": 600})
    second.set_default_timeout(30000)
    try:
        second.goto(url)
        second.wait_for_function("() => window.__viserMutable && window.__viserMutable.canvas && "
                                 "window.__viserMutable.canvas.clientWidth > 0", timeout=60000)
        w, h, cw, ch = wait_for(lambda: (lambda v: v if v[0] != v[2] else None)(second.evaluate(size)),
                                what="the canvas at the asked pixel ratio")
        assert (cw, ch) == (800, 600) and abs(w - 400) <= 1 and abs(h - 300) <= 1, (w, h, cw, ch)
    finally:
        second.close()
    wait_for(lambda: len(app.server.get_clients()) == 1, what="the second tab to leave")


def test_an_export_button_downloads_its_file_at_once(app, page, tmp_path):
    """Each click on an export button downloads its own file, in the contract's format, with the app idle
    (nothing else going out to carry it).  (A QA pass saw each file arrive one click late: its script
    slept with time.sleep, and Playwright's sync API delivers a page's events only inside its own calls.)"""
    app.worker.wait_idle(60)
    click_tab(page, "Files")
    for label, key in (("chessboard.npz", "cls"), ("occupancy.npz", "occupied")):
        time.sleep(1.0)                         # (idle: no other update to carry the file out)
        with page.expect_download(timeout=10000) as dl:
            page.get_by_role("button", name=label, exact=True).click()
        d = dl.value
        assert d.suggested_filename == label
        d.save_as(tmp_path / label)
        with np.load(tmp_path / label) as z:
            assert key in z.files, (label, z.files)
    click_tab(page, "View")


def test_screenshot_is_not_blank(app, page):
    app._set_initial_camera(app.recording)
    time.sleep(1.0)
    ARTIFACTS.mkdir(exist_ok=True)
    path = ARTIFACTS / "browser_app.png"
    page.screenshot(path=str(path))
    import cv2
    img = cv2.imread(str(path))
    assert img is not None and img.shape[0] >= 500
    assert float(img.std()) > 10.0
    # the 3-D view (left of the panel) holds more than one colour
    view = img[:, : img.shape[1] // 2]
    assert len(np.unique(view.reshape(-1, 3) // 32, axis=0)) > 5


def test_explore_tab_click_a_goal_and_watch(app, page):
    """Explore tab: open a world, click a goal on the (still unknown) ground, see the map and plan arrive."""
    click_tab(page, "Explore")
    app.panel.ex_perception.value = "true disparity (fast)"      # the fast perception keeps the test short
    page.get_by_role("button", name="Open world", exact=True).click()
    wait_for(lambda: app.mode == "explore" and not app.worker.pending(), what="the world to open")
    wait_for(lambda: "/bounds/outline" in nodes(page), what="the world's bounds in the client")
    run = app.explore_run
    gx, gy = run.world.goal_xy
    for c in app.server.get_clients().values():     # look down on the goal, far outside anything known
        c.camera.position = (float(gx), float(gy) - 0.01, 6.0)
        c.camera.look_at = (float(gx), float(gy), 0.0)
    time.sleep(0.5)
    box = page.locator("canvas").first.bounding_box()
    page.mouse.click(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    wait_for(lambda: run.goal is not None, what="the click to start a run")
    assert np.hypot(run.goal[0] - gx, run.goal[1] - gy) < 0.5
    wait_for(lambda: run.state is not None and run.state.cycle >= 1, timeout=90, what="a first cycle")
    wait_for(lambda: any(n.startswith("/terrain/tile_") for n in nodes(page)) and "/path" in nodes(page),
             timeout=30, what="the explored map in the client")
    # a second click mid-run: the same run goes on toward the new goal from where the rover is
    ex = run.explorer
    x, y = run.state.pose[:2]
    for c in app.server.get_clients().values():
        c.camera.position = (float(x) + 1.0, float(y) - 0.01, 6.0)
        c.camera.look_at = (float(x) + 1.0, float(y), 0.0)
    time.sleep(0.5)
    page.mouse.click(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    # (the explorer appends its leg before the run takes the new goal: wait for both, not the first alone,
    # which a loaded CI run caught in between)
    wait_for(lambda: len(ex.legs) == 1 and np.hypot(run.goal[0] - (x + 1.0), run.goal[1] - y) < 0.5,
             what="the second click to retarget the run")
    assert run.explorer is ex
    assert ex.legs[0]["status"] == "retargeted"
    page.get_by_role("button", name="Pause", exact=True).click()
    wait_for(lambda: run.paused, what="pause")
    page.get_by_role("button", name="Back to the recording", exact=True).click()
    wait_for(lambda: app.mode == "recording" and not app.worker.pending(), what="back to the recording")
    assert not app.worker.errors, app.worker.errors
