"""Drawable payloads (pure numpy) and the ray / height-field pick, known answers."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from app import colors, layers
from app.core import map_server_files
from pipeline.grid import GridGeometry
from pipeline.raycast import ray_heightfield_intersection


def _emap(height, origin=(0.0, 0.0), res=0.1):
    from pipeline.elevation import ElevationMap
    h = np.asarray(height, np.float32)
    return ElevationMap(GridGeometry(origin, res, h.shape), h, np.full_like(h, 0.01), np.full_like(h, 0.9))


def test_class_image_colours_and_transparent_unknown():
    img = layers.class_image(np.array([[0, 1], [2, 4]], np.uint8))
    assert img.shape == (2, 2, 4)
    assert img[0, 0, 3] == 0
    assert tuple(img[0, 1, :3]) == colors.CLASS_COLORS[1][1]
    assert tuple(img[1, 1, :3]) == colors.CLASS_COLORS[4][1]


def test_upscale_is_nearest_neighbour():
    a = np.arange(6).reshape(2, 3)
    b = layers.upscale(a, 3)
    assert b.shape == (6, 9)
    assert (b[:3, :3] == 0).all() and (b[3:, 6:] == 5).all()
    assert layers.upscale_factor((100, 50), 1024, 8) == 8
    assert layers.upscale_factor((400, 50), 1024, 8) == 2


def test_image_placement_centres_the_grid():
    g = GridGeometry((1.0, -2.0), 0.5, (4, 6))       # 3 m along x, 2 m along y
    pl = layers.image_placement(g, 0.3)
    assert pl["position"] == (2.5, -1.0, 0.3)
    assert (pl["render_width"], pl["render_height"]) == (3.0, 2.0)


def test_occupancy_image_layers():
    occ = np.array([[1, 1, 0]], bool)
    raw = np.array([[1, 0, 0]], bool)
    img = layers.occupancy_image(occ, raw)
    assert tuple(img[0, 0]) == colors.OCC_RAW_RGBA
    assert tuple(img[0, 1]) == colors.OCC_INFLATED_RGBA
    assert img[0, 2, 3] == 0


def test_tiles_are_world_anchored_and_overlap_by_one_cell():
    g = GridGeometry((0.0, 0.0), 0.05, (10, 70))
    keys = layers.tile_keys(g, 32)
    assert [(ti, tj) for ti, tj, _, _ in keys] == [(0, 0), (0, 1), (0, 2)]
    assert keys[0][3] == slice(0, 33) and keys[1][3] == slice(32, 65) and keys[2][3] == slice(64, 70)
    # the same world tile keeps its key when the map grows towards -x
    g2 = GridGeometry((-0.5, 0.0), 0.05, (10, 80))
    keys2 = {(ti, tj): (r, c) for ti, tj, r, c in layers.tile_keys(g2, 32)}
    assert (0, 0) in keys2 and keys2[(0, 0)][1] == slice(10, 43)
    assert (0, -1) in keys2


def test_tile_change_scores():
    a = np.array([[0.0, np.nan], [1.0, 1.0]], np.float32)
    assert layers.tile_change(None, a, 0.01) == 4.0            # never sent: 3 known + 1
    assert layers.tile_change(a, a.copy(), 0.01) == 0.0
    b = a.copy(); b[1, 1] += 0.005
    assert layers.tile_change(a, b, 0.01) == 0.0               # below tolerance: not resent
    b[1, 1] += 0.02
    assert layers.tile_change(a, b, 0.01) == 1.0
    b[0, 1] = 0.5
    assert layers.tile_change(a, b, 0.01) == 2.0


def test_sub_map_keeps_geometry_consistent():
    em = _emap(np.arange(20, dtype=np.float32).reshape(4, 5), origin=(1.0, 2.0))
    sub = layers.sub_map(em, slice(1, 3), slice(2, 5))
    assert sub.geometry.origin_xy == (1.2, 2.1)
    assert sub.height.shape == (2, 3) and sub.height[0, 0] == 7


def test_chessboard_tiles_lie_on_their_planes():
    g = GridGeometry((0.0, 0.0), 1.0, (1, 2))
    plane = np.array([[[0.1, 0.0, 1.0], [0.0, 0.2, -1.0]]], np.float32)
    cb = SimpleNamespace(geometry=g, cls=np.array([[1, 0]], np.uint8), plane=plane)
    meshes = layers.chessboard_class_meshes(cb, lift=0.0, inset=0.0)
    v, f = meshes[1]
    assert v.shape == (4, 3) and f.shape == (2, 3)         # the unknown cell is left out
    np.testing.assert_allclose(v[:, 2], 0.1 * v[:, 0] + 1.0, atol=1e-6)
    assert all(meshes[c][0].shape == (0, 3) for c in (2, 3, 4))


def test_sub_map_stride_keeps_cell_centres_and_shared_borders():
    h = np.random.default_rng(0).normal(0, 0.1, (40, 50)).astype(np.float32)
    h[5:9, 7:20] = np.nan
    em = _emap(h, origin=(-0.35, 0.05), res=0.05)      # origin at odd global cell indices
    keys = layers.tile_keys(em.geometry, 8)
    subs = [layers.sub_map(em, r, c, 2) for _, _, r, c in keys]
    for s in subs:
        assert s.geometry.resolution_m == pytest.approx(0.1)
        # every kept vertex sits on a fine cell centre whose global index is even, with that cell's height
        ii, jj = np.nonzero(np.isfinite(s.height))
        xy = s.geometry.index_to_world(ii, jj)
        fi, fj = em.geometry.world_to_index(xy)
        np.testing.assert_allclose(em.geometry.index_to_world(fi, fj), xy, atol=1e-9)
        gi = np.round(em.geometry.origin_xy[1] / 0.05).astype(int) + fi
        gj = np.round(em.geometry.origin_xy[0] / 0.05).astype(int) + fj
        assert (gi % 2 == 0).all() and (gj % 2 == 0).all()
        np.testing.assert_allclose(s.height[ii, jj], em.height[fi, fj])


def test_polygon_segments_split_each_edge_by_its_length():
    trap = np.array([[0, 0], [2, 0], [2, 0.1], [0, 0.1]], float)
    segs = layers.polygon_segments([trap], step=0.5)
    assert segs.shape == (4 + 1 + 4 + 1, 2, 2)
    tri = np.array([[0, 0], [1, 0], [1, 0], [0, 1]], float)          # a degenerate edge draws nothing
    assert layers.polygon_segments([tri], step=None).shape == (3, 2, 2)


def test_polygon_segments_close_each_outline():
    sq = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    segs = layers.polygon_segments([sq], step=None)
    assert segs.shape == (4, 2, 2)
    np.testing.assert_allclose(segs[-1], [[0, 1], [0, 0]])
    fine = layers.polygon_segments([sq], step=0.25)
    assert fine.shape == (16, 2, 2)
    assert np.isclose(np.linalg.norm(fine[:, 1] - fine[:, 0], axis=1).sum(), 4.0)


def test_drape_follows_the_surface_with_default_for_unknown():
    em = _emap([[0.5, np.nan], [0.5, 0.5]])
    p = layers.drape(em, np.array([[0.05, 0.05], [0.15, 0.05], [9.0, 9.0]]), lift=0.1)
    np.testing.assert_allclose(p[:, 2], [0.6, 0.6, 0.6])


def _read_map_server(pgm: bytes, yaml: bytes):
    """(occupancy per map_server's trinary rule: 100 / 0 / -1, row 0 = lowest y; origin (x, y); resolution)."""
    head = pgm.split(b"\n", 3)
    W, H = (int(v) for v in head[1].split())
    px = np.frombuffer(head[3], np.uint8).reshape(H, W)[::-1]          # image row 0 is the largest y
    p = (255 - px.astype(np.float64)) / 255.0                           # negate: 0
    occ = np.where(p > 0.65, 100, np.where(p < 0.196, 0, -1))
    meta = dict(line.split(": ", 1) for line in yaml.decode().splitlines())
    origin = [float(v) for v in meta["origin"].strip("[]").split(",")]
    return occ, origin[:2], float(meta["resolution"])


def test_map_server_files():
    g = GridGeometry((-1.0, 2.0), 0.05, (2, 3))
    occ = SimpleNamespace(raw=np.array([[True, False, True], [False, False, True]]),
                          occupied=np.array([[True, True, True], [False, True, True]]),
                          unseen=np.array([[False, False, False], [False, False, True]]),
                          geometry=g)
    pgm, yaml = map_server_files(occ, "occupancy.pgm")
    assert pgm.startswith(b"P5\n3 2\n255\n")
    grid, origin, res = _read_map_server(pgm, yaml)
    # obstacles before inflation (nav2 inflates by itself); only the never-measured cell is unknown
    np.testing.assert_array_equal(grid, [[100, 0, 100], [0, 0, -1]])
    assert origin == [-1.0, 2.0] and res == 0.05
    assert b"image: occupancy.pgm" in yaml and b"mode: trinary" in yaml
    grid, _, _ = _read_map_server(*map_server_files(occ, "x.pgm", planner=True))
    np.testing.assert_array_equal(grid, [[100, 100, 100], [0, 100, -1]])    # the planner's inflated grid


def test_map_server_export_of_a_real_grid_puts_cells_where_the_world_has_them():
    from pipeline.elevation import ElevationMap
    from pipeline.occupancy import build_occupancy
    from pipeline.params import Params
    from pipeline.terrain import TerrainClass, build_chessboard
    z = np.zeros((16, 16), np.float32)             # 4 x 4 chessboard cells of 0.2 m, from (1, -2)
    z[0:4, 0:4] = np.nan                            # cell [0, 0]: never measured
    ver = np.ones_like(z)
    ver[4:8, 0:4] = 0.2
    z[4:8, 0:2] = 0.3                               # cell [1, 0]: occupied, poorly measured
    z[12, 13] = 0.5                                 # a rock in cell [3, 3]
    em = ElevationMap(geometry=GridGeometry((1.0, -2.0), 0.05, z.shape), height=z,
                      variance=np.where(np.isnan(z), np.nan, 1e-4).astype(np.float32),
                      veridicity=np.where(np.isnan(z), np.nan, ver).astype(np.float32))
    p = Params()
    cb = build_chessboard(em, p.terrain)
    assert cb.cls[1, 0] == TerrainClass.OCCUPIED_POOR
    occ = build_occupancy(cb, p)
    grid, (ox, oy), res = _read_map_server(*map_server_files(occ, "occupancy.pgm"))

    def at(x, y):                                   # map_server's cell of a world point
        return grid[int((y - oy) // res), int((x - ox) // res)]
    assert at(1.0 + 13.5 * 0.05, -2.0 + 12.5 * 0.05) == 100     # the rock
    assert at(1.05, -2.0 + 5.5 * 0.05) == 100                    # poorly measured: occupied, not unknown
    assert at(1.05, -1.95) == -1                                 # never measured
    assert at(1.0 + 9.5 * 0.05, -2.0 + 9.5 * 0.05) == 0          # free ground (the rock's margin is not in it)


# ------------------------------------------------------------------ raycast
def test_ray_hits_a_flat_known_surface():
    em = _emap(np.full((20, 20), 0.3, np.float32))       # 2 x 2 m at z = 0.3
    p, on = ray_heightfield_intersection(em, (1.0, 1.0, 5.0), (0.0, 0.0, -1.0))
    assert on
    np.testing.assert_allclose(p, [1.0, 1.0, 0.3], atol=1e-6)
    p, on = ray_heightfield_intersection(em, (-1.0, 1.05, 1.3), (1.0, 0.0, -0.5))   # oblique: z = 0.3 at x = 1
    assert on
    np.testing.assert_allclose(p, [1.0, 1.05, 0.3], atol=0.03)


def test_ray_stops_at_a_step_before_the_far_ground():
    h = np.zeros((10, 40), np.float32)
    h[:, 20:] = 1.0                                        # a 1 m wall from x = 2 m
    em = _emap(h)
    p, on = ray_heightfield_intersection(em, (0.0, 0.5, 0.5), (1.0, 0.0, 0.0))
    assert on and abs(p[0] - 2.0) <= 0.05 + 1e-9


def test_ray_missing_the_map_falls_back_to_the_ground_plane():
    em = _emap(np.full((5, 5), np.nan, np.float32))
    p, on = ray_heightfield_intersection(em, (3.0, 4.0, 2.0), (0.0, 0.0, -1.0))
    assert not on
    np.testing.assert_allclose(p, [3.0, 4.0, 0.0])
    assert ray_heightfield_intersection(em, (0, 0, 2.0), (0, 0, 1.0)) is None
    assert ray_heightfield_intersection(em, (0, 0, 2.0), (0, 0, 0)) is None


def test_hillshade_darkens_slopes_facing_away_from_the_light():
    rgba = np.full((3, 4), 200, np.uint8)
    n = np.array([[0, 0, 1.0], -layers.LIGHT_DIR, layers.LIGHT_DIR])
    out = layers.hillshade(rgba, n, ambient=0.5, linear=False)
    assert out[2, 0] == 200 and out[1, 0] == 100                  # lit fully / ambient only
    assert 100 < out[0, 0] < 200 and (out[:, 3] == 200).all()      # alpha untouched
    lin = layers.hillshade(rgba, n[2:], ambient=0.5, linear=True)   # sRGB 200 -> linear ~148
    assert abs(int(lin[0, 0]) - 148) <= 1


def test_the_scene_legend_shows_each_plan_and_robot_colour_once_and_path_and_trajectory_differ():
    html = colors.scene_legend_html()
    for rgb in (colors.ROBOT_RGB, colors.TRAJ_RGB, colors.PATH_RGB["reached"], colors.PATH_RGB["auxiliary"],
                colors.VIA_RGB, colors.GOAL_RGB, colors.GRAPH_RGB):
        assert f"rgb({rgb[0]},{rgb[1]},{rgb[2]})" in html
    # the driven trajectory and the planned path must not look alike (they were 20 RGB units apart)
    d = np.abs(np.subtract(colors.TRAJ_RGB, colors.PATH_RGB["reached"])).sum()
    assert d >= 150
