"""The app's core in-process (a viser server on a free port, no browser)."""

from __future__ import annotations

import io
import json

import time

import numpy as np
import pytest

from app_helpers import quiet_app
from pipeline.errors import InputError


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    a = quiet_app(tmp_path_factory.mktemp("rec") / "field6", n_frames=6)
    yield a
    a.stop()


def settle(app):
    assert app.worker.wait_idle(60)
    assert not app.worker.errors, app.worker.errors


def test_first_frame_is_drawn(app):
    settle(app)
    v = app.view
    assert v is not None and v.k == 0
    assert np.isfinite(v.emap.height).any()
    assert app.scene.last_stats["tiles_total"] > 0


def test_param_edit_recomputes_only_downstream(app):
    app.set_frame(2)
    settle(app)
    fused = len(app.session.timings["fusion_ms"])
    an0 = app.view.analysis
    assert app.edit_param("terrain", "h_max_m", 0.3)
    settle(app)
    assert app.view.analysis is not an0
    assert app.view.analysis.chessboard.params.h_max_m == 0.3
    assert len(app.session.timings["fusion_ms"]) == fused          # no frame re-fused
    assert app.scene.last_stats["tiles_sent"] == 0                  # the mesh was not resent
    # back to the old value: the session's cache serves the first analysis again
    assert app.edit_param("terrain", "h_max_m", an0.chessboard.params.h_max_m)
    settle(app)
    assert app.view.analysis is an0


def test_perception_edit_and_back_reaches_the_session(app):
    """The app's per-frame caches may serve a frame without the session: it must still fuse with
    the stereo parameters in force (an edit, then back to the old value, both already analysed)."""
    app.set_frame(2)
    settle(app)
    old = app.tuning.params.stereo.uniqueness_ratio
    assert app.edit_param("stereo", "uniqueness_ratio", old + 5)
    settle(app)
    assert app.session.params.stereo.uniqueness_ratio == old + 5
    assert app.edit_param("stereo", "uniqueness_ratio", old)
    settle(app)
    assert app.session.params.stereo == app.tuning.params.stereo
    assert app.view.analysis is not None


def test_invalid_edit_is_refused_and_notified(app):
    settle(app)
    before = app.tuning.params
    app.notes.clear()
    assert not app.edit_param("terrain", "cell_size_m", 0.07)
    assert app.tuning.params == before
    assert app.notes and "terrain.cell_size_m" in app.notes[0][1]


def test_goal_change_replans_without_reanalysing(app):
    settle(app)
    an = app.view.analysis
    x, y, _ = app.session.robot_pose(app.view.k)
    app.set_goal((x + 1.0, y))
    settle(app)
    assert app.view.analysis is an
    assert app.view.plan is not None and app.view.plan.status in ("reached", "auxiliary", "no_path")
    assert app.view.plan.goal == pytest.approx((x + 1.0, y))
    # a goal that is no world coordinate is refused and the one in force kept (it was kept, and every
    # later render failed on it while the Goal tab showed it)
    for bad in ((float("nan"), 0.0), (2e8, 0.0), ("a", 0.0), (1.0,), (1.0, 2.0, 3.0)):
        app.notes.clear()
        assert not app.set_goal(bad)
        assert app.goal == pytest.approx((x + 1.0, y))
        assert app.notes and app.notes[-1][0] == "Goal refused" and "goal" in app.notes[-1][1], app.notes
    settle(app)
    assert app.view.plan.goal == pytest.approx((x + 1.0, y))


def test_burst_of_frame_requests_renders_the_latest(app):
    settle(app)
    n0 = app.render_count
    for k in [0, 1, 2, 3, 4, 5] * 5:
        app.set_frame(k)
    settle(app)
    assert app.view.k == 5
    assert app.render_count - n0 < 30


def test_a_frame_number_typed_out_of_range_is_clamped_and_notified(app):
    from types import SimpleNamespace
    settle(app)
    user = SimpleNamespace(client=object())         # a value a browser sent (the number box beside the slider)
    for typed, shown in ((99, 6), (0, 1), (-2, 1)):
        app.notes.clear()
        app.panel.frame.value = typed
        app.panel._on_frame_slider(user)
        assert app.panel.frame.value == shown        # the box shows the frame actually shown
        settle(app)
        assert app.timeline.frame == shown - 1 and app.view.k == shown - 1 and app.panel.frame.value == shown
        assert app.notes and app.notes[-1][0] == "Frame out of range", app.notes
        assert f"{typed} is not a frame of this recording (1 to 6): showing frame {shown}" in app.notes[-1][1]
    app.notes.clear()
    app.panel.frame.value = 3                        # a frame of the recording: no notification
    app.panel._on_frame_slider(user)
    settle(app)
    assert app.timeline.frame == 2 and app.view.k == 2 and not app.notes


def test_a_speed_typed_out_of_range_is_clamped_and_notified(app):
    from types import SimpleNamespace
    user = SimpleNamespace(client=object())
    for typed, used in ((0, 1), (-1, 1), (500, 30)):
        app.timeline.set_fps(10.0)
        app.notes.clear()
        app.panel.speed.value = typed
        app.panel._on_speed(user)                    # no exception: the value is clamped
        assert app.timeline.fps == used and app.panel.speed.value == used
        assert app.notes and app.notes[-1][0] == "Speed out of range", app.notes
    app.notes.clear()
    app.panel.speed.value = 12
    app.panel._on_speed(user)
    assert app.timeline.fps == 12 and not app.notes
    app.panel.speed.value = 10
    app.panel._on_speed(user)


def test_bad_recording_keeps_the_current_one(app, tmp_path):
    settle(app)
    sess = app.session
    app.notes.clear()
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "recording.json").write_text("{not json")
    app.load_recording(bad)
    settle(app)
    assert app.session is sess
    assert app.notes and "recording.json" in app.notes[0][1] and "JSON" in app.notes[0][1]
    app.load_recording(tmp_path / "missing")
    settle(app)
    assert app.session is sess and "not found" in app.notes[-1][1]


def test_inspect_names_the_class_and_reason(app):
    settle(app)
    em = app.view.emap
    ii, jj = np.argwhere(np.isfinite(em.height))[0]
    xy = em.geometry.index_to_world(ii, jj)
    text = app.inspect(xy)
    assert "height" in text and "chessboard cell" in text
    # the cell's own figures, as the map holds them (the issue: height, variance, veridicity)
    assert f"height {em.height[ii, jj]:.3f} m" in text and f"variance {em.variance[ii, jj]:.2e} m²" in text
    assert f"veridicity {em.veridicity[ii, jj]:.2f}" in text
    n = int(em.n_frames[ii, jj])
    assert f"measured in {n} frame{'' if n == 1 else 's'}" in text
    from pipeline.terrain import TerrainClass
    assert any(c.name in text for c in TerrainClass)


def test_exports_are_in_the_contract_formats(app, tmp_path):
    settle(app)
    files = dict(app.export_bytes("elevation"))
    z = np.load(io.BytesIO(files["elevation.npz"]))
    assert {"height", "variance", "veridicity", "origin_xy", "resolution_m"} <= set(z.files)
    z = np.load(io.BytesIO(dict(app.export_bytes("chessboard"))["chessboard.npz"]))
    assert {"cls", "plane", "slope_deg", "origin_xy", "cell_size_m"} <= set(z.files)
    z = np.load(io.BytesIO(dict(app.export_bytes("occupancy"))["occupancy.npz"]))
    assert {"occupied", "raw", "origin_xy", "resolution_m"} <= set(z.files)
    if app.view.plan is not None:
        plan = json.loads(dict(app.export_bytes("plan"))["plan.json"])
        assert set(plan) >= {"status", "start", "goal", "via_points", "path", "length_m", "reason"}
    glb = dict(app.export_bytes("glb"))["elevation_mesh.glb"]
    assert glb[:4] == b"glTF"
    ply = dict(app.export_bytes("ply"))["elevation_mesh.ply"]
    assert ply.startswith(b"ply")
    # the PLY is in world axes (z up); the GLB in glTF's (+Y up): (x, y, z) -> (x, z, -y)
    import trimesh
    for _ in range(20):                     # one view for both files and the map they are checked against
        v = app.view
        glb = dict(app.export_bytes("glb"))["elevation_mesh.glb"]
        ply = dict(app.export_bytes("ply"))["elevation_mesh.ply"]
        if app.view is v:
            break
    zk = v.emap.height[np.isfinite(v.emap.height)]
    vp = trimesh.load(io.BytesIO(ply), file_type="ply", force="mesh", process=False).vertices
    vg = trimesh.load(io.BytesIO(glb), file_type="glb", force="mesh", process=False).vertices
    assert vp[:, 2].min() == pytest.approx(zk.min(), abs=1e-3) and vp[:, 2].max() == pytest.approx(zk.max(), abs=1e-3)
    lo, hi = vp.min(0), vp.max(0)
    np.testing.assert_allclose(vg.min(0), [lo[0], lo[2], -hi[1]], atol=1e-4)
    np.testing.assert_allclose(vg.max(0), [hi[0], hi[2], -lo[1]], atol=1e-4)
    f = dict(app.export_bytes("pgm"))
    assert f["occupancy.pgm"].startswith(b"P5") and b"image: occupancy.pgm" in f["occupancy.yaml"]
    f = dict(app.export_bytes("pgm_planner"))
    assert f["occupancy_inflated.pgm"].startswith(b"P5") and b"image: occupancy_inflated.pgm" in f["occupancy_inflated.yaml"]


def test_parameters_round_trip_through_toml(app):
    settle(app)
    app.edit_param("planning", "robot_radius_m", 0.4)
    toml = dict(app.export_bytes("params"))["params.toml"]
    app.tuning.reset()
    app.load_params_bytes("p.toml", toml)
    assert app.tuning.params.planning.robot_radius_m == 0.4
    from pipeline.errors import InputError
    with pytest.raises(InputError, match="p.toml"):
        app.load_params_bytes("p.toml", b"[terrain]\nh_max_m = -1\n")
    assert app.tuning.params.planning.robot_radius_m == 0.4
    app.tuning.reset()
    settle(app)


def test_a_refusal_leaves_the_status_line_once_an_edit_or_a_reset_succeeds(app):
    from app.core import App
    from pipeline.params import Params
    settle(app)
    quiet = app.notify
    app.notify = lambda *a, **k: App.notify(app, *a, **k)      # the real one: it sets the status line too
    try:
        assert not app.edit_param("planning", "robot_radius_m", 7.0)
        assert "refused" in app.panel.status.content
        assert app.edit_param("planning", "robot_radius_m", 0.3)
        assert "refused" not in app.panel.status.content and "robot_radius_m = 0.3" in app.panel.status.content
        assert not app.edit_param("planning", "robot_radius_m", 7.0)
        app.reset_params()
        assert app.panel.status.content == "parameters reset to their defaults"
        assert app.tuning.params.planning.robot_radius_m == Params().planning.robot_radius_m
    finally:
        app.notify = quiet
        app.tuning.reset()
        settle(app)


def test_scrubbing_back_shows_the_map_as_it_was(app):
    """Tiles known only in later frames leave the scene when the timeline goes back."""
    app.set_frame(app.session.n_frames - 1)
    settle(app)
    late = set(app.scene._tiles)
    app.set_frame(0)
    settle(app)
    emap = app.view.emap
    from app import layers
    known = {(ti, tj) for ti, tj, r, c in layers.tile_keys(emap.geometry, app.scene.tile_cells)
             if np.isfinite(emap.height[r, c]).any()}
    assert set(app.scene._tiles) <= known
    assert len(app.scene._tiles) < len(late)


def test_every_frames_side_panel_images_are_kept_packed_and_read_back_exactly(app):
    """The side-panel images of every frame are kept (playback cannot recompute a stereo pair): raw
    RGB they took 0.46 MB a frame (0.9 GB over a 2000-frame recording); packed losslessly they take
    less than a third of that and read back pixel for pixel."""
    from app import colors
    from app.gui import _thumb
    app.set_frame(3)
    settle(app)
    t = app._thumbs[3]
    prod = app.session.frame_products(3)
    left, disp = _thumb(prod.left), _thumb(colors.disparity_image(prod.disparity.disparity))
    assert np.array_equal(t[0], left) and t[0].dtype == left.dtype and t[0].flags.c_contiguous
    assert np.array_equal(t[1], disp) and t[1].dtype == disp.dtype
    assert t[2] == prod.valid_fraction and len(t) == 3
    l2, d2, v2 = t                                                     # unpacks, and indexes, as a tuple
    assert np.array_equal(l2, left) and np.array_equal(t[-2], disp) and v2 == t[-1] == prod.valid_fraction
    import pickle
    assert len(pickle.dumps(t)) < (left.nbytes + disp.nbytes) / 3      # (what it holds, however held)


def test_a_new_goal_updates_the_path_nodes_in_place(app):
    """A new goal changes the spline's points and moves the flag: the same nodes, no re-creation
    (a re-added node costs four messages and a re-mount in every browser)."""
    app.set_frame(app.session.n_frames - 1)
    v = app.view
    known = np.argwhere(np.isfinite(v.emap.height))
    cells = v.emap.geometry.index_to_world(known[:, 0], known[:, 1])
    app.set_goal(cells[len(cells) // 3])
    settle(app)
    sc = app.server.scene
    spline, marker, pole = (sc.get_handle_by_name(n) for n in ("/path/spline", "/goal/marker", "/goal/pole"))
    assert spline is not None and marker is not None and pole is not None
    old_points = np.array(spline.points)
    goal = cells[2 * len(cells) // 3]
    app.set_goal(goal)
    settle(app)
    assert sc.get_handle_by_name("/path/spline") is spline
    assert sc.get_handle_by_name("/goal/marker") is marker and sc.get_handle_by_name("/goal/pole") is pole
    assert not np.array_equal(np.array(spline.points), old_points)
    assert np.allclose(np.asarray(marker.position)[:2], goal, atol=1e-4)
    assert np.allclose(np.asarray(pole.position)[:2], goal, atol=1e-4)     # the pole stands on the goal
    assert np.allclose(np.asarray(pole.points)[0, :, :2], 0.0)             # drawn in the pole's own frame


def _glb_lines(data: bytes):
    """(mode, positions (N, 3), rgba) of a one-primitive GLB (read by hand: JSON chunk, BIN chunk)."""
    import json
    import struct
    n = struct.unpack_from("<I", data, 12)[0]
    doc = json.loads(data[20:20 + n])
    blob = data[20 + n + 8:]
    prim = doc["meshes"][0]["primitives"][0]
    acc = doc["accessors"][prim["attributes"]["POSITION"]]
    view = doc["bufferViews"][acc["bufferView"]]
    pos = np.frombuffer(blob, np.float32, count=3 * acc["count"], offset=view["byteOffset"]).reshape(-1, 3)
    rgba = doc["materials"][prim["material"]]["pbrMetallicRoughness"]["baseColorFactor"]
    return prim.get("mode", 4), pos, rgba


def test_lines_glb_holds_the_segments_as_gl_lines():
    """The GLB is valid glTF (trimesh reads the same vertices) with one LINES primitive whose
    vertex pairs are the segments, in the colour asked."""
    import io

    import trimesh

    from app.scene import lines_glb
    import json
    import struct
    segs = np.random.default_rng(3).random((7, 2, 3)).astype(np.float32)
    data = lines_glb(segs, (255, 51, 0))
    magic, version, total = struct.unpack_from("<4sII", data, 0)
    assert (magic, version, total) == (b"glTF", 2, len(data)) and total % 4 == 0
    n_js, kind = struct.unpack_from("<I4s", data, 12)
    n_bin, kind2 = struct.unpack_from("<I4s", data, 20 + n_js)
    assert (kind, kind2) == (b"JSON", b"BIN\0") and n_js % 4 == 0 and n_bin % 4 == 0
    assert 20 + n_js + 8 + n_bin == total
    doc = json.loads(data[20:20 + n_js])
    acc = doc["accessors"][0]                                           # bounds required for POSITION
    assert np.allclose(acc["min"], segs.reshape(-1, 3).min(axis=0)) and np.allclose(acc["max"], segs.reshape(-1, 3).max(axis=0))
    assert doc["buffers"][0]["byteLength"] <= n_bin
    mode, pos, rgba = _glb_lines(data)
    assert mode == 1                                                    # glTF LINES: pairs of vertices
    assert np.array_equal(pos.reshape(-1, 2, 3), segs)
    assert np.allclose(rgba, [1.0, 0.2, 0.0, 1.0])
    geo = list(trimesh.load(io.BytesIO(data), file_type="glb").geometry.values())[0]
    assert np.allclose(geo.vertices, segs.reshape(-1, 3))
    with pytest.raises(ValueError):
        lines_glb(np.zeros((0, 2, 3)), (0, 0, 0))
    with pytest.raises(ValueError):                                     # NaN would be invalid JSON
        lines_glb(np.full((1, 2, 3), np.nan), (0, 0, 0))


def test_cell_outlines_are_the_decomposition_drawn_in_place(app):
    """The cells layer holds every edge of every convex cell, draped on the map; a new decomposition
    (an h_max edit) replaces the GLB of the same node."""
    from app import layers
    app.set_frame(app.session.n_frames - 1)
    settle(app)
    v = app.view
    h = app.server.scene.get_handle_by_name("/cells/outlines")
    mode, pos, _ = _glb_lines(h.glb_data)
    polys = layers.cell_polygons(v.analysis.decomposition)
    want = layers.polygon_segments(polys, step=0.5)
    assert mode == 1 and len(pos) == 2 * len(want)
    assert np.allclose(pos[:, :2].reshape(-1, 2, 2), want, atol=1e-5)   # x, y: the cells' edges
    old, h_max = h.glb_data, v.analysis.chessboard.params.h_max_m
    assert app.edit_param("terrain", "h_max_m", 0.05)
    settle(app)
    try:
        assert app.server.scene.get_handle_by_name("/cells/outlines") is h
        assert h.glb_data != old
    finally:
        assert app.edit_param("terrain", "h_max_m", h_max)       # the app is shared by this module's tests
        settle(app)


def test_outlines_are_gl_lines_when_still_and_updated_in_place_while_playing(app):
    """While playing, the changing outlines go to viser's segments, updated in place (its client never
    frees a replaced GLB's lines); still, they are the GL lines again and the segments are hidden."""
    import dataclasses
    app.set_frame(app.session.n_frames - 1)
    settle(app)
    sc, v = app.server.scene, app.view
    gl = sc.get_handle_by_name("/cells/outlines")
    assert gl.visible and sc.get_handle_by_name("/cells/outlines_live") is None
    still_glb = gl.glb_data
    playing = dataclasses.replace(v, budget_limited=True)
    app.scene.update(playing)
    live = sc.get_handle_by_name("/cells/outlines_live")
    assert live is not None and live.visible and not gl.visible
    assert gl.glb_data is still_glb                                     # no GLB replaced while playing
    from app import layers
    edges = layers.polygon_segments(layers.cell_polygons(v.analysis.decomposition), step=None)
    n = len(edges)                              # playing: the cells' edges undivided (half the segments)
    assert np.allclose(np.asarray(live.points)[:n, :, :2], edges, atol=1e-5)
    _, pos, _ = _glb_lines(still_glb)
    assert len(pos) // 2 > n                    # still: the edges divided to follow the terrain
    app.scene.update(dataclasses.replace(v, budget_limited=False))
    assert gl.visible and not live.visible
    assert sc.get_handle_by_name("/cells/outlines") is gl and sc.get_handle_by_name("/cells/outlines_live") is live


def test_light_terrain_merges_flat_ground_but_never_across_classes(app):
    """--light mode: the terrain tiles merge flat ground into larger triangles; coloured by chessboard
    class, no merged triangle spans two classes (each keeps one colour)."""
    import trimesh

    from app import layers
    app.set_frame(app.session.n_frames - 1)
    settle(app)
    step = app.scene.mesh_stride * app.view.emap.geometry.resolution_m

    def tiles():
        return [trimesh.load(io.BytesIO(t[1].glb_data), file_type="glb", force="mesh", process=False)
                for t in app.scene._tiles.values()]
    by_height = tiles()
    assert app.scene.mesh_error_m > 0
    app.color_mode = "class"
    app.request_render()
    settle(app)
    try:
        cb = app.view.analysis.chessboard
        by_class = tiles()
        big_total = 0
        for m in by_class:
            tri = m.vertices[m.faces]
            big = np.ptp(tri[:, :, 0], axis=1) > step + 1e-6             # faces of merged blocks
            big_total += int(big.sum())
            cls = layers.sample_grid(cb.geometry, cb.cls, tri[big][:, :, :2].reshape(-1, 2), fill=0).reshape(-1, 3)
            assert (cls == cls[:, :1]).all()
        assert big_total > 0
        n_h, n_c = (sum(len(m.faces) for m in ms) for ms in (by_height, by_class))
        assert n_h <= n_c                                                # classes only split blocks
    finally:
        app.color_mode = "height"
        app.request_render()
        settle(app)


def test_without_gl_lines_outlines_are_always_viser_segments(app):
    """The full-quality app (no --light) keeps viser's anti-aliased segments, still or playing, with
    the edges divided to follow the terrain."""
    import dataclasses

    from app import layers
    app.set_frame(app.session.n_frames - 1)
    settle(app)
    sc, v = app.server.scene, app.view
    want = layers.polygon_segments(layers.cell_polygons(v.analysis.decomposition), step=0.5)
    app.scene.gl_lines = False
    try:
        for playing in (False, True):
            app.scene._sent.pop("/cells/outlines", None)                  # redraw under the new mode
            app.scene.update(dataclasses.replace(v, budget_limited=playing))
            h = sc.get_handle_by_name("/cells/outlines_live")
            assert h is not None and h.visible and not sc.get_handle_by_name("/cells/outlines").visible
            assert np.allclose(np.asarray(h.points)[:len(want), :, :2], want, atol=1e-5)
    finally:
        app.scene.gl_lines = True
        app.scene._sent.pop("/cells/outlines", None)
        app.scene.update(v)
    assert sc.get_handle_by_name("/cells/outlines").visible


def test_padded_segments_draw_the_same_lines(app):
    """Segments padded to the block size repeat the last segment: the drawn set is unchanged."""
    segs = np.random.default_rng(0).random((45, 2, 3)).astype(np.float32)
    app.scene._segments("/inspect/test_lines", segs, (255, 0, 0), 1.0)
    h = app.server.scene.get_handle_by_name("/inspect/test_lines")
    pts = np.asarray(h.points)
    assert len(pts) == 64 and np.array_equal(pts[:45], segs)
    assert (pts[45:] == segs[-1]).all()
    app.scene._segments("/inspect/test_lines", segs[:40], (255, 0, 0), 1.0)   # fewer, same block
    assert app.server.scene.get_handle_by_name("/inspect/test_lines") is h
    h.remove()


def test_idle_prefetch_waits_a_second_after_any_request(app):
    """Right after a request (here a new goal) the browser is drawing the answer: the idle
    prefetch (a plan per frame for the new goal) must not take the CPU then."""
    settle(app)
    g = app.goal if app.goal is not None else (0.5, 0.0)
    app.set_goal((g[0] + 0.05, g[1]))
    settle(app)
    n_plans = len(app.session._plans)
    assert app._prefetch_analysis() is False
    assert len(app.session._plans) == n_plans


class _Ray:
    """A click event straight down onto (x, y)."""

    def __init__(self, x, y):
        self.ray_origin = (float(x), float(y), 20.0)
        self.ray_direction = (0.0, 0.0, -1.0)
        self.client = None


def test_the_inspected_cell_is_described_again_after_an_edit(app):
    settle(app)
    cb = app.view.analysis.chessboard
    ci, cj = np.argwhere(cb.cls > 0)[0]
    x, y = cb.geometry.index_to_world(ci, cj)
    app._on_click(_Ray(x, y), force_inspect=True)
    before = app.panel.inspect_md.content
    assert "h_max 0.100 m" in before
    assert app.server.scene.get_handle_by_name("/inspect/marker") is not None
    assert app.edit_param("terrain", "h_max_m", 0.3)
    settle(app)
    after = app.panel.inspect_md.content
    assert "h_max 0.300 m" in after and after == app.inspect(app.inspect_xy)
    app.tuning.reset()
    app.panel.sync_params()
    app.request_render()
    settle(app)
    assert "h_max 0.100 m" in app.panel.inspect_md.content
    app._clear_inspect()       # (as another recording or world does)
    assert app.inspect_xy is None and "Shift+click" in app.panel.inspect_md.content
    assert app.server.scene.get_handle_by_name("/inspect/marker") is None      # the marker went with it


def test_the_progress_bar_ends_when_a_render_fused_the_last_frames(tmp_path):
    # without the idle step (prefetch off), jumping to the last frame fuses everything in the render
    from app_helpers import quiet_app
    a = quiet_app(tmp_path / "field4", n_frames=4)
    try:
        a.set_frame(a.session.n_frames - 1)
        settle(a)
        assert a.session.n_processed == a.session.n_frames
        assert not a.panel.progress.visible and "all 4 frames fused" in a.panel.status.content
    finally:
        a.stop()


def test_sliders_follow_loaded_parameters(app):
    settle(app)
    # a 0.1 m map: the cell size slider steps by 0.1 from 0.1; a slope beyond the slider's range widens it
    app.load_params_bytes("p.toml", b"[elevation]\nresolution_m = 0.1\n[terrain]\ncell_size_m = 0.3\n"
                                    b"max_slope_deg = 75.0\n")
    t, s = app.panel.sliders["terrain.cell_size_m"]
    assert (s.min, s.step, s.value) == pytest.approx((0.2, 0.1, 0.3))
    t, s = app.panel.sliders["terrain.max_slope_deg"]
    assert s.value == 75.0 and s.max >= 75.0 and t.max >= 75.0
    # a finer map: the cell size steps by 0.025, shown with 3 decimals
    app.load_params_bytes("p.toml", b"[elevation]\nresolution_m = 0.025\n[terrain]\ncell_size_m = 0.225\n")
    t, s = app.panel.sliders["terrain.cell_size_m"]
    assert (s.step, s.value, s.precision) == (pytest.approx(0.025), pytest.approx(0.225), 3)
    app.tuning.reset()
    app.panel.sync_params()
    t, s = app.panel.sliders["terrain.cell_size_m"]
    assert s.min == pytest.approx(2 * app.tuning.params.elevation.resolution_m)     # (a plane needs 2 a side)
    app.request_render()
    settle(app)


def test_saved_runs_are_listed_and_an_explore_folder_opens_as_its_recording(tmp_path, monkeypatch):
    import shutil

    import app.core as core
    from app_helpers import small_recording
    rec = small_recording(tmp_path / "src", n_frames=2)
    root = tmp_path / "recordings"
    for name in ("field-seed0-20261218-101010", "kerb-seed3-20261218-111111"):
        shutil.copytree(rec, root / core.RUNS_FOLDER / name / "recording")
    monkeypatch.setattr(core, "recordings_root", lambda: root)
    names = core.list_recordings()
    assert f"{core.RUNS_FOLDER}/field-seed0-20261218-101010" in names
    assert f"{core.RUNS_FOLDER}/kerb-seed3-20261218-111111" in names
    p = core.resolve_recording(f"{core.RUNS_FOLDER}/kerb-seed3-20261218-111111")
    assert p == root / core.RUNS_FOLDER / "kerb-seed3-20261218-111111" / "recording"
    # a path to an explore output folder (DIR/recording/) works too
    assert core.resolve_recording(str(root / core.RUNS_FOLDER / "field-seed0-20261218-101010")).name == "recording"


def test_poses_far_from_the_origin_are_drawn_relative_to_a_local_origin(app, tmp_path):
    """UTM-style poses: the browser draws in float32 (0.5 m steps at 5.4e6 m), so the scene is sent
    relative to a display origin; it then shows what the same drive near the origin shows, and a
    click maps back to world coordinates."""
    import json
    import shutil
    settle(app)
    home = app.recording.root
    assert tuple(app.scene.origin) == (0.0, 0.0)
    off = (450_000.0, 5_400_000.0)
    far = tmp_path / "utm"
    shutil.copytree(home, far)
    doc = json.loads((far / "recording.json").read_text())
    for fr in doc["frames"]:
        fr["T_world_body"][0][3] += off[0]
        fr["T_world_body"][1][3] += off[1]
    if doc.get("goal_xy") is not None:
        doc["goal_xy"] = [doc["goal_xy"][0] + off[0], doc["goal_xy"][1] + off[1]]
    (far / "recording.json").write_text(json.dumps(doc))

    def drawn():
        sc = app.server.scene
        return {name: np.array(getattr(sc.get_handle_by_name(name), attr), dtype=np.float64)
                for name, attr in (("/robot/body", "position"), ("/robot/frustum", "position"),
                                   ("/chessboard/free_good", "vertices"), ("/chessboard/free_poor", "vertices"),
                                   ("/chessboard/obstacle_good", "vertices"),
                                   ("/chessboard/occupied_poor", "vertices"), ("/path/spline", "points"),
                                   ("/cells/outlines_live", "points"))
                if sc.get_handle_by_name(name) is not None}

    app.load_recording(home)                      # the recording's own goal, as the copy will have
    settle(app)
    near = drawn()
    assert any(n.startswith("/chessboard/") for n in near) and "/path/spline" in near
    app.notes.clear()
    app.load_recording(far)
    settle(app)
    assert app.recording.root == far
    assert tuple(app.scene.origin) == off          # the first pose, rounded to 1 km
    notes = [b for t, b in app.notes if t == "Drawn relative to a local origin"]
    assert len(notes) == 1 and str(far) in notes[0] and "x - 450000 m" in notes[0]
    shown = drawn()
    assert shown.keys() == near.keys()
    for name in near:
        a, b = shown[name], near[name]
        if name == "/path/spline":   # a start on a pixel border (the robot at y = 0) falls on either side
            a, b = a[[0, -1]], b[[0, -1]]    # of it once shifted: the spline may differ, not its ends
        np.testing.assert_allclose(a, b, atol=2e-3, err_msg=name)
    # a click straight down at display (1, 0) lands at world (450001, 5400000)
    p, _ = app.pick((1.0, 0.0, 5.0), (0.0, 0.0, -1.0))
    np.testing.assert_allclose(p[:2], (off[0] + 1.0, off[1]), atol=1e-6)
    app.load_recording(home)
    settle(app)
    assert app.recording.root == home and tuple(app.scene.origin) == (0.0, 0.0)


def test_the_initial_view_looks_at_the_ground_under_the_first_pose():
    from app.core import camera_over
    eye0, look0 = camera_over((0.0, 0.0), (5.0, 0.0))
    eye, look = camera_over((0.0, 0.0), (5.0, 0.0), ground_z=412.5)      # poses with an altitude
    assert look[2] == 412.5 and look0[2] == 0.0
    assert eye[2] - look[2] == eye0[2] - look0[2] > 0
    assert eye[:2] == eye0[:2] and look[:2] == look0[:2]


def test_a_search_range_wider_than_the_images_is_refused_and_the_edit_undone(app):
    import dataclasses
    settle(app)
    rec = app.recording
    # as if its images were 320 px wide (the search range's limit, 512, is below the demo's 640)
    app.recording = dataclasses.replace(rec, camera=dataclasses.replace(rec.camera, width=320))
    try:
        before = app.tuning.params
        app.notes.clear()
        assert app.edit_param("stereo", "num_disparities", 336) is False
        assert app.tuning.params == before
        assert app.notes and app.notes[-1][0] == "Parameter refused"
        assert "stereo.num_disparities" in app.notes[-1][1] and str(rec.root) in app.notes[-1][1]
        assert app.edit_param("stereo", "num_disparities", 304) is True      # 304 < 320 fits
        assert app.tuning.params.stereo.num_disparities == 304
        assert app.edit_param("stereo", "num_disparities", 128) is True
    finally:
        app.recording = rec
    settle(app)


def test_an_empty_map_has_no_mesh_to_export(app):
    import dataclasses
    settle(app)
    v = app.view
    empty = dataclasses.replace(v.emap, height=np.full_like(v.emap.height, np.nan))
    app.view = dataclasses.replace(v, emap=empty)
    try:
        for what in ("glb", "ply"):
            with pytest.raises(InputError, match="no known surface"):
                app.export_bytes(what)
    finally:
        app.view = v


def test_a_click_beside_the_map_lands_on_the_ground_level_not_on_z_0(app):
    """Poses with an altitude (the map 400 m up): a click ray that misses the known surface lands on the
    level plane of the map's median height, near where it was aimed -- not 400 m away on z = 0."""
    import dataclasses
    settle(app)
    v = app.view
    hi = dataclasses.replace(v.emap, height=v.emap.height + 400.0)
    zmed = float(np.nanmedian(hi.height))
    x0, x1, y0, y1 = hi.geometry.extent
    try:
        app.view = dataclasses.replace(v, emap=hi)
        # a ray 45 deg down, beside the map (y beyond its extent), from 10 m above the ground level
        o = np.array([0.5 * (x0 + x1), y1 + 5.0, zmed + 10.0])
        d = np.array([0.0, 1.0, -1.0])
        p, on_surface = app.pick(app.scene.to_display(o), d)
        assert not on_surface
        np.testing.assert_allclose(p, o + 10.0 * d, atol=1e-6)
    finally:
        app.view = v


def test_a_click_above_the_horizon_says_so_and_changes_nothing(app):
    from types import SimpleNamespace
    settle(app)
    goal, n0 = app.goal, app.render_count
    app.notes.clear()
    v = app.view
    o = app.scene.to_display(np.array([*v.pose[:2], 5.0]))
    app._on_click(SimpleNamespace(ray_origin=o, ray_direction=np.array([1.0, 0.0, 0.2]), client=None))
    assert app.notes and app.notes[-1][0] == "No ground there", app.notes
    settle(app)
    assert app.goal == goal and app.render_count == n0


def test_a_one_frame_recording_disables_the_frame_slider_and_says_why_nothing_plans(tmp_path):
    """One frame: the slider ran 1..2 (dragging it to 2 was refused), the status said "all 1 frames fused",
    and every goal ended at an auxiliary point beside the robot without a word of why."""
    a = quiet_app(tmp_path / "field1", n_frames=1)
    try:
        settle(a)
        assert a.panel.frame.disabled and a.panel.frame.value == 1
        assert "(1 frame)" in a.panel.status.content or a.panel.status.content == "the frame fused"
        assert any(t == "Perception warning" and "1 independent viewpoint(s)" in b for t, b in a.notes), a.notes
    finally:
        a.stop()


def test_a_tab_that_connects_late_gets_the_warnings_and_they_close_with_their_recording(tmp_path):
    """python -m app ONE_FRAME_RECORDING warned before any tab was open: no tab ever saw it; and a
    recording's warning stayed up after another recording was opened."""
    from types import SimpleNamespace

    from app_helpers import small_recording
    a = quiet_app(tmp_path / "field1", n_frames=1)
    try:
        settle(a)
        got, closed = [], []
        handle = SimpleNamespace(remove=lambda: closed.append(True))
        late = SimpleNamespace(add_notification=lambda title, body, color=None, auto_close_seconds=None:
                               got.append((title, body, color)) or handle)
        a._greet(late)
        assert len(got) == 1 and got[0][0] == "Perception warning" and got[0][2] == "yellow"
        assert "1 independent viewpoint(s)" in got[0][1] and "needs frames from a moving camera" in got[0][1]
        # a threshold the one viewpoint reaches undoes the warning: a tab that connects now is not told it
        assert a.edit_param("terrain", "min_veridicity", 0.3)
        settle(a)
        a._greet(late)
        assert len(got) == 1
        a.load_recording(small_recording(tmp_path / "field3", n_frames=3))
        settle(a)
        assert closed == [True]
        a._greet(late)                                   # the moving recording has nothing to warn of
        assert len(got) == 1
    finally:
        a.stop()


def test_a_value_typed_beyond_a_slider_that_the_parameter_takes_widens_it(app):
    """h_max typed as 0.8 (the parameter allows up to 2) was applied, then the browser clamped the box to the
    slider's 0.5 when it lost focus and sent that: 0.5 in force without a word (QA)."""
    from types import SimpleNamespace
    settle(app)
    t, s = app.panel.sliders["terrain.h_max_m"]
    assert t.max < 0.8
    s.value = 0.8
    app.panel._on_param(SimpleNamespace(client=object(), target=s), t)
    t2, s2 = app.panel.sliders["terrain.h_max_m"]
    assert app.tuning.params.terrain.h_max_m == pytest.approx(0.8)
    assert s2.max >= 0.8 and t2.max >= 0.8 and s2.value == pytest.approx(0.8)
    # a refused one (beyond the parameter's own limit) puts the slider back on the value in force
    s2.value = 7.0
    app.panel._on_param(SimpleNamespace(client=object(), target=s2), t2)
    assert app.tuning.params.terrain.h_max_m == pytest.approx(0.8) and s2.value == pytest.approx(0.8)
    app.reset_params()
    t3, s3 = app.panel.sliders["terrain.h_max_m"]
    assert s3.max == pytest.approx(t.max) and s3.value == pytest.approx(t.default)   # the reset narrows it again
    settle(app)


def test_reset_after_a_config_says_it_restores_the_launch_values(tmp_path):
    """With --config the reset restored the config's values but said "reset to their defaults", and the
    table's "default" column showed the defaults, marking the restored values as edited (QA)."""
    from app.core import App
    from app_helpers import free_port, small_recording
    from pipeline.params import Params
    launch = Params.load(None, ["terrain.h_max_m=0.3"])
    a = App(small_recording(tmp_path / "rec", n_frames=2), port=free_port(), light=True, verbose=False,
            prefetch=False, params=launch)
    try:
        a.notify = lambda *args, **kw: None
        assert a.worker.wait_idle(60)
        a.edit_param("terrain", "h_max_m", 0.2)
        a.reset_params()
        assert a.tuning.params == launch
        assert a.panel.status.content == "parameters reset to their launch values (--config / --set)"
        md = a.panel.param_values.content
        assert "| parameter | value | at launch (reset) | default |" in md
        assert f"| `terrain.h_max_m` | 0.3 | 0.3 | {Params().terrain.h_max_m:g} |" in md     # not marked edited
        assert a.worker.wait_idle(60) and not a.worker.errors
    finally:
        a.stop()


def test_a_refused_export_is_told_to_the_tab_that_asked_only(app):
    """The plan export with no goal raised into the worker, whose error went to every tab (client None)."""
    from types import SimpleNamespace
    settle(app)
    goal, app.goal = app.goal, None
    app.request_render()
    settle(app)
    told, quiet = [], app.notify
    app.notify = lambda title, body, client=None, color="red", seconds=8.0: told.append((title, body, client))
    try:
        tab = SimpleNamespace(client_id=7, send_file_download=lambda *a, **k: told.append(("download",)))
        app.panel._on_export(SimpleNamespace(client=tab), "plan")
        settle(app)
        assert told == [("Cannot export", "export: plan: no goal set, so there is no plan", tab)], told
    finally:
        app.notify = quiet
        app.goal = goal
        app.request_render()
        settle(app)


def test_playback_stopping_at_the_last_frame_draws_it_whole(app):
    """Loop off: the side panel's images (throttled while playing) stayed on an earlier frame and the stats
    kept their playback line once playback stopped by itself at the end (QA)."""
    settle(app)
    n = app.session.n_frames
    app.timeline.set_fps(4.0)       # (slow: each frame drawn while still playing, as in a long recording)
    loop, app.timeline.loop = app.timeline.loop, False
    try:
        app.panel._seek(0)
        settle(app)
        app.panel._toggle()
        t0 = time.monotonic()
        while app.timeline.playing and time.monotonic() - t0 < 30:
            time.sleep(0.05)
        assert not app.timeline.playing and app.timeline.frame == n - 1
        time.sleep(0.2)             # (the ticker submits the last render)
        settle(app)
        assert app.view.k == n - 1 and app.panel._img_k == n - 1
        assert "playback" not in app.panel.stats_md.content
        st = app.scene.last_stats
        assert st.get("tiles_sent", 0) <= st.get("tiles_total", 0) and not app.view.budget_limited
    finally:
        app.timeline.loop = loop
        app.timeline.set_fps(10.0)


def test_playback_pauses_when_the_last_tab_closes(app):
    """It played on for nobody (a quarter of a core) and the next tab found it elsewhere; with a tab still
    open, or one back within the grace (a reload), it plays on."""
    settle(app)
    assert not app.server.get_clients()          # (no browser in these tests: as after the last tab left)
    app.panel._seek(0)
    settle(app)
    app.timeline.set_fps(0.2)                    # (slow: frame 0 drawn while playing, the next 5 s away)
    app.timeline.play()
    try:
        time.sleep(0.3)
        assert app.worker.wait_idle(30) and app.timeline.playing
        assert app.view.budget_limited           # drawn as playback draws (tiles within a budget)
        app.LEAVE_GRACE_S = 0.2
        app._on_leave(None)
        assert app.timeline.playing              # (a reload reconnects within the grace)
        time.sleep(0.5)
        assert not app.timeline.playing
        settle(app)
        assert app.view.k == app.timeline.frame == 0 and not app.view.budget_limited
        assert "playback" not in app.panel.stats_md.content
        app.timeline.play()
        app.server.get_clients = lambda: {1: object()}          # another tab still open
        app._on_leave(None)
        assert app.timeline.playing
        del app.server.get_clients
        app._on_leave(None)                                      # the last tab reloads: it is back in time
        app.server.get_clients = lambda: {2: object()}
        time.sleep(0.5)
        assert app.timeline.playing
    finally:
        app.__dict__.pop("LEAVE_GRACE_S", None)
        app.server.__dict__.pop("get_clients", None)
        app.timeline.pause()
        app.timeline.set_fps(10.0)
    settle(app)


def test_a_demo_rendered_on_first_use_says_so_with_its_progress(app, monkeypatch):
    """Picking a demo not rendered yet showed only "opening kerb …" for 20-30 s (QA): a first-time user
    took it for a hang.  The status line now says it is rendering, and how far."""
    import app.core as core
    import pipeline.sim.recordings as sr
    settle(app)
    real = app.recording.root
    said = []
    monkeypatch.setattr(app.panel, "set_status", lambda text, seconds=None: said.append(text))

    def fake(name, progress=True):
        for k in (1, 2):
            progress(k, 2)
        return real
    monkeypatch.setattr(sr, "ensure_demo", fake)
    monkeypatch.setattr(core, "demo_names", lambda: ["fakedemo"])
    try:
        app.load_recording("fakedemo", block=True)
        assert said[:3] == ["opening fakedemo …",
                            "rendering the fakedemo demo from its simulated world (first use, offline): frame 1 of 2 …",
                            "rendering the fakedemo demo from its simulated world (first use, offline): frame 2 of 2 …"]
    finally:
        monkeypatch.undo()
        app.load_recording(str(real), block=True)
        settle(app)


def test_a_notification_on_the_status_line_gives_way_to_the_status_it_replaced(app):
    """'Cannot export: no goal set' stayed at the top of the panel through every later action that
    succeeded (QA)."""
    settle(app)
    app.panel.set_status("all 6 frames fused")
    notify = type(app).notify.__get__(app)   # (the real one: quiet_app's stand-in only records)
    notify("Cannot export", "export: plan: no goal set", seconds=0.1)
    assert app.panel.status.content == "**Cannot export**: export: plan: no goal set"
    deadline = time.monotonic() + 5
    while app.panel.status.content != "all 6 frames fused" and time.monotonic() < deadline:
        time.sleep(0.02)                  # (the app's tick puts it back)
    assert app.panel.status.content == "all 6 frames fused"
    notify("Perception warning", "stays until closed", seconds=None)   # a note that stays: its line too
    time.sleep(0.2)
    assert app.panel.status.content == "**Perception warning**: stays until closed"
    app.panel.set_status("all 6 frames fused")


def test_the_panel_s_plan_words_are_the_plan_s_not_the_rover_s(app):
    """Stats said 'path reached, 3.44 m' while a run was 3.44 m from its goal, and a goal on an obstacle
    read 'no path · length 0.00 m · 0 via-points' (QA)."""
    from types import SimpleNamespace
    settle(app)
    none = SimpleNamespace(status="no_path", target=None, length_m=0.0, via_points=[], reason="the goal is inside")
    app.panel._plan_md(SimpleNamespace(plan=none, goal=(1.0, 2.0)))
    assert app.panel.plan_md.content == "**no path**\n\nthe goal is inside"
    ok = SimpleNamespace(status="reached", target=(1.0, 2.0), length_m=3.44, via_points=[(0, 0), (1, 2)], reason="")
    app.panel._plan_md(SimpleNamespace(plan=ok, goal=(1.0, 2.0)))
    assert "**path to the goal** → target (1.00, 2.00) · length **3.44 m** · 2 via-points" in app.panel.plan_md.content
    # leaving a paused exploration: the disabled button does not keep reading "Resume"
    app.panel.ex_pause.label = "Resume"
    app.panel.on_explore(None, None)
    assert app.panel.ex_pause.label == "Pause" and app.panel.ex_pause.disabled
    app.request_render()
    settle(app)
