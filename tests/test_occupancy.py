"""Known-answer tests of pipeline.occupancy."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import pytest

from pipeline.grid import GridGeometry
from pipeline.occupancy import OccupancyGrid, build_occupancy, inflate
from pipeline.params import Params
from pipeline.terrain import TerrainClass, build_chessboard

try:  # the binding API; a local stand-in keeps these tests independent of the mapper's progress
    from pipeline.elevation import ElevationMap
except ImportError:  # pragma: no cover
    @dataclass(frozen=True)
    class ElevationMap:
        geometry: GridGeometry
        height: np.ndarray
        variance: np.ndarray
        veridicity: np.ndarray


RES = 0.05   # map cell; chessboard cell 0.2 m = 4 map cells


def emap_from(z, origin=(0.0, 0.0), ver=1.0):
    z = np.asarray(z, np.float32)
    g = GridGeometry(origin, RES, z.shape)
    v = np.broadcast_to(np.asarray(ver, np.float32), z.shape).astype(np.float32).copy()
    v[np.isnan(z)] = np.nan
    var = np.where(np.isnan(z), np.nan, 1e-4).astype(np.float32)
    return ElevationMap(geometry=g, height=z, variance=var, veridicity=v)


def params(radius=0.0, footprint=True, max_step=0.08, obstacle_footprint="points"):
    p = Params()
    return replace(p, planning=replace(p.planning, robot_radius_m=radius, footprint_known=footprint),
                   terrain=replace(p.terrain, max_step_m=max_step, obstacle_footprint=obstacle_footprint))


def occ_of(z, p, ver=1.0, origin=(0.0, 0.0), **kw):
    cb = build_chessboard(emap_from(z, origin, ver), p.terrain)
    return cb, build_occupancy(cb, p, **kw)


def brute_clearance(raw, res, outside=True):
    """Distance from every cell centre to the nearest occupied centre, by brute force."""
    H, W = raw.shape
    src = np.pad(raw, 1, constant_values=True) if outside else raw
    oi, oj = np.nonzero(src)
    if outside:
        oi, oj = oi - 1, oj - 1
    I, J = np.mgrid[0:H, 0:W]
    d2 = (I.ravel()[:, None] - oi[None]) ** 2 + (J.ravel()[:, None] - oj[None]) ** 2
    return np.sqrt(d2.min(1)).reshape(H, W) * res


# ---------------------------------------------------------------- classes -> raw
def test_unknown_and_poor_cells_are_occupied_and_unknown():
    z = np.zeros((16, 16), np.float32)           # 4 x 4 cells
    z[0:4, 0:4] = np.nan                          # cell [0, 0] unknown
    ver = np.ones_like(z)
    ver[0:4, 4:8] = 0.2                           # cell [0, 1] free, poor
    ver[4:8, 0:4] = 0.2
    z[4:8, 0:2] = 0.3                             # cell [1, 0] obstacle, poor
    z[8:12, 8:10] = 0.3                           # cell [2, 2] obstacle, good
    cb, occ = occ_of(z, params(), ver=ver)
    assert cb.cls[0, 0] == TerrainClass.UNKNOWN and cb.cls[0, 1] == TerrainClass.FREE_POOR
    assert cb.cls[1, 0] == TerrainClass.OCCUPIED_POOR and cb.cls[2, 2] == TerrainClass.OBSTACLE_GOOD
    expect_raw = np.zeros((16, 16), bool)
    expect_raw[0:8, 0:4] = True                   # unknown + occupied-poor: whole cells
    expect_raw[0:4, 4:8] = True                   # free-poor: whole cell
    expect_raw[8:12, 8:10] = True                 # obstacle-good: only the obstacle's map cells
    np.testing.assert_array_equal(occ.raw, expect_raw)
    expect_unknown = np.zeros((16, 16), bool)
    expect_unknown[0:8, 0:4] = True
    expect_unknown[0:4, 4:8] = True
    np.testing.assert_array_equal(occ.unknown, expect_unknown)
    expect_unseen = np.zeros((16, 16), bool)      # never measured: the unknown cell alone
    expect_unseen[0:4, 0:4] = True
    np.testing.assert_array_equal(occ.unseen, expect_unseen)
    # radius 0 and no robot: final = raw
    np.testing.assert_array_equal(occ.occupied, expect_raw)


def test_obstacle_footprint_cell_mode_marks_whole_cell_and_steep_cells_whole():
    z = np.zeros((16, 16), np.float32)
    z[8:12, 8:10] = 0.3                           # box in cell [2, 2]
    x = GridGeometry((0, 0), RES, z.shape).cell_centers()[0]
    z[0:4, 12:16] = np.tan(np.radians(35)) * x[0:4, 12:16]   # steep cell [0, 3]
    _, pts = occ_of(z, params())
    _, cell = occ_of(z, params(obstacle_footprint="cell"))
    assert pts.raw[8:12, 8:12].sum() == 8 and pts.raw[8:12, 8:10].all()
    assert cell.raw[8:12, 8:12].all()
    assert pts.raw[0:4, 12:16].all() and cell.raw[0:4, 12:16].all()
    assert pts.raw.sum() == 8 + 16 and cell.raw.sum() == 16 + 16


def test_unknown_map_cells_inside_an_obstacle_cell_are_occupied_in_points_mode():
    z = np.zeros((8, 8), np.float32)
    z[0:2, 0:2] = 0.3
    z[3, 3] = np.nan
    _, occ = occ_of(z, params())
    assert occ.raw[0:2, 0:2].all() and occ.raw[3, 3]
    assert occ.raw.sum() == 5


# ---------------------------------------------------------------- connection condition
@pytest.mark.parametrize("step, blocked", [(0.12, True), (0.03, False)])
def test_kerb_blocks_border_between_free_cells(step, blocked):
    z = np.zeros((16, 16), np.float32)            # 4 x 4 cells
    z[:, 8:] = step                               # step exactly at x = 0.4 m, a cell border
    cb, occ = occ_of(z, params(), robot_xy=(0.1, 0.4))
    assert np.all(cb.cls == TerrainClass.FREE_GOOD)   # both sides flat and free
    assert occ.blocked_x.shape == (4, 3) and occ.blocked_y.shape == (3, 4)
    np.testing.assert_array_equal(occ.blocked_x[:, 1], blocked)
    assert not occ.blocked_x[:, [0, 2]].any() and not occ.blocked_y.any()
    expect = np.zeros((16, 16), bool)
    if blocked:
        expect[:, 7:9] = True                     # one map cell on each side of the shared edge
    np.testing.assert_array_equal(occ.raw, expect)
    # the far side of the kerb is not reachable from the robot: holes are filled
    assert occ.occupied[:, 9:].all() == blocked
    assert not occ.occupied[:, :7].any()
    if blocked:
        segs = occ.blocked_segments()
        np.testing.assert_allclose(np.sort(segs[:, 0, 1]), [0.0, 0.2, 0.4, 0.6])
        np.testing.assert_allclose(segs[:, :, 0], 0.4)


def _smoothed_kerb(height=0.12):
    """A kerb at x = 0.6 m (a cell border), smoothed over 4 map cells as the stereo map does."""
    z = np.zeros((16, 24), np.float32)
    z[:, 10:16] = np.array([0.0, 0.25, 7 / 12, 11 / 12, 1.0, 1.0]) * height
    z[:, 16:] = height
    return z


def test_smoothed_kerb_is_a_step_even_when_both_planes_tilt_over_it():
    """0.12 m kerb read as 0, 0.03, 0.07, 0.11 m over 0.2 m: neither cell test nor border test sees it."""
    cb, occ = occ_of(_smoothed_kerb(), params(), robot_xy=(0.1, 0.4))
    # both cells beside the kerb are free, tilted planes under max_slope, residuals under h_max,
    # and their planes meet at the shared edge: the connection condition passes
    assert (cb.cls == TerrainClass.FREE_GOOD).all() and (cb.slope_deg < 20).all()
    assert not occ.blocked_x.any() and not occ.blocked_y.any()
    # the step test: runs of up to 3 map cells (a 20 deg slope rises 0.055 m over them) rising
    # more than 0.08 m: columns 10->13 (0.11 m) and 11->14 (0.09 m) mark the cells inside them
    expect = np.zeros((16, 24), bool)
    expect[:, 11:14] = True
    np.testing.assert_array_equal(occ.steps, expect)
    np.testing.assert_array_equal(occ.raw, expect)
    assert "rises by more than max_step" in occ.explain(5, 12)
    assert occ.occupied[:, 14:].all() and not occ.occupied[:, :11].any()   # beyond it: a filled hole


@pytest.mark.parametrize("deg", [5.0, 15.0])
def test_climbable_slopes_and_small_steps_are_not_steps(deg):
    x, _ = GridGeometry((0, 0), RES, (16, 16)).cell_centers()
    _, occ = occ_of((np.tan(np.radians(deg)) * x).astype(np.float32), params(), robot_xy=(0.1, 0.4))
    assert not occ.steps.any() and not occ.raw.any()
    _, occ = occ_of(_smoothed_kerb(height=0.07), params(), robot_xy=(0.1, 0.4))
    assert not occ.steps.any() and not occ.raw.any()


@pytest.mark.parametrize("res", [0.05, 0.02])
def test_a_kerb_is_a_step_at_fine_map_resolutions_too(res):
    """A 0.09 m kerb whose face is 0.10 m wide: a step at 0.05 m cells, none at 0.02 m (runs were capped at
    4 cells, shorter than its 5-cell face: QA); a climbable ramp stays no step at either."""
    from pipeline.occupancy import step_points
    from pipeline.params import TerrainParams
    tp = TerrainParams()
    x = (np.arange(int(round(3.0 / res))) + 0.5) * res
    kerb = np.tile(np.clip((x - 0.5) / 0.10, 0, 1) * 0.09, (3, 1))
    marked = step_points(kerb, res, tp.max_step_m, tp.max_slope_deg)[1]
    assert marked.any() and (np.abs(x[marked] - 0.55) <= 0.15).all()      # at the face only
    ramp = np.tile(np.tan(np.radians(tp.max_slope_deg - 1.0)) * x, (3, 1))
    assert not step_points(ramp, res, tp.max_step_m, tp.max_slope_deg).any()


def test_step_test_does_not_widen_an_obstacle():
    z = np.zeros((16, 16), np.float32)
    z[6:10, 6:10] = 0.3                       # a box: obstacle points only
    _, occ = occ_of(z, params())
    assert not occ.steps.any()
    assert occ.raw.sum() == 16 and occ.raw[6:10, 6:10].all()


def test_kerb_along_x_blocks_horizontal_borders_and_midpoint_rule():
    x, y = GridGeometry((0, 0), RES, (16, 16)).cell_centers()
    z = np.where(y > 0.4, 0.10, 0.0) + 0.05 * x     # step 0.10 m at y = 0.4, gentle ramp in x
    z = z.astype(np.float32)
    cb, occ = occ_of(z, params(max_step=0.09))
    assert np.all(cb.cls == TerrainClass.FREE_GOOD)
    np.testing.assert_array_equal(occ.blocked_y[1], True)
    assert occ.blocked_y.sum() == 4 and not occ.blocked_x.any()
    assert occ.raw[7:9, :].all() and occ.raw.sum() == 32
    _, occ2 = occ_of(z, params(max_step=0.11))
    assert not occ2.blocked_y.any()


def test_connection_condition_uses_the_plane_at_the_edge_midpoint():
    """Two ramps meeting at x = 0.4: continuous at the edge although the cell centres differ."""
    x, _ = GridGeometry((0, 0), RES, (8, 16)).cell_centers()
    z = (np.tan(np.radians(15)) * np.abs(x - 0.4)).astype(np.float32)   # V-shaped valley
    cb, occ = occ_of(z, params(max_step=0.02))
    assert np.all(cb.cls == TerrainClass.FREE_GOOD)
    assert not occ.blocked_x.any()
    # centres of cells [0,1] and [0,2] are at different heights? no: symmetric, but [0,0]/[0,1] differ
    # by 0.2*tan(15) = 0.054 m at their centres yet meet at their shared edge
    assert abs(cb.height_at([[0.1, 0.1]])[0] - cb.height_at([[0.3, 0.1]])[0]) > 0.05


# ---------------------------------------------------------------- inflation
def test_inflate_is_exact_euclidean():
    rng = np.random.default_rng(5)
    raw = rng.random((30, 27)) < 0.02
    for radius in (0.0, 0.05, 0.12, 0.25, 0.2501):
        for outside in (False, True):
            got, clear = inflate(raw, RES, radius, outside_occupied=outside)
            d = brute_clearance(raw, RES, outside)
            np.testing.assert_allclose(clear, d, atol=1e-6)
            np.testing.assert_array_equal(got, d <= radius + 1e-9)


def test_inflation_radius_exact_in_occupancy():
    z = np.zeros((40, 40), np.float32)            # 2 m x 2 m flat
    z[20, 20] = 0.3                               # one tall map cell, centre (1.025, 1.025)
    p = params(radius=0.25)
    cb, occ = occ_of(z, p)
    assert occ.raw.sum() == 1 and occ.raw[20, 20]
    g = occ.geometry
    ctr = g.index_to_world(*np.mgrid[0:40, 0:40])
    d_obst = np.hypot(ctr[..., 0] - 1.025, ctr[..., 1] - 1.025)
    d_edge = brute_clearance(np.zeros((40, 40), bool), RES, outside=True)
    expect = (d_obst <= 0.25 + 1e-9) | (d_edge <= 0.25 + 1e-9)
    np.testing.assert_array_equal(occ.inflated, expect)
    # a few points by hand: 5 cells away (0.25 m) in line is inflated, (3, 4) -> 0.25 m too, (4, 4) not
    for di, dj in [(5, 0), (0, -5), (3, 4), (-4, 3)]:
        assert occ.inflated[20 + di, 20 + dj]
    for di, dj in [(6, 0), (4, 4), (0, 6), (-5, 1)]:
        assert not occ.inflated[20 + di, 20 + dj]
    assert occ.clearance_m[20, 26] == pytest.approx(0.30, abs=1e-6)
    assert occ.clearance_m[20, 20] == 0.0


# ---------------------------------------------------------------- hole filling
def _walled_pocket():
    """Flat 3.2 m square with a closed square wall of 0.3 m tall map cells around a pocket."""
    z = np.zeros((64, 64), np.float32)
    z[20:44, 20] = z[20:44, 43] = 0.3
    z[20, 20:44] = z[43, 20:44] = 0.3
    return z


def test_enclosed_free_pocket_is_filled():
    p = params(radius=0.1)
    _, occ = occ_of(_walled_pocket(), p, robot_xy=(0.4, 0.4))
    inside = np.zeros((64, 64), bool)
    inside[21:43, 21:43] = True
    assert (~occ.inflated & inside).sum() > 300   # free before hole filling
    assert occ.occupied[inside].all()             # filled
    assert occ.robot_free and occ.anchor_ij == occ.robot_ij == (8, 8)
    assert occ.reachable[8, 8] and not occ.reachable[inside].any()
    # raw (contract: before inflation) is not changed by hole filling
    assert not occ.raw[inside].any()


def test_robot_inside_pocket_keeps_pocket_and_fills_outside():
    _, occ = occ_of(_walled_pocket(), params(radius=0.1), robot_xy=(1.6, 1.6))
    assert occ.reachable[32, 32] and not occ.reachable[5, 5]
    assert occ.occupied[5, 5] and not occ.occupied[32, 32]


def test_hole_filling_is_4_connected():
    z = np.zeros((16, 16), np.float32)            # radius 0, two free quadrants touching at a corner
    z[0:8, 8:16] = np.nan
    z[8:16, 0:8] = np.nan
    p = params()
    _, occ = occ_of(z, p, robot_xy=(0.1, 0.1))
    assert not occ.occupied[0:8, 0:8].any()
    assert occ.occupied[8:16, 8:16].all()


def test_robot_in_inflated_space_uses_nearest_free_component():
    z = np.zeros((40, 40), np.float32)
    z[:, 18:22] = 0.3                              # a wall at x 0.9..1.1 (whole cells)
    _, occ = occ_of(z, params(radius=0.2), robot_xy=(1.08, 1.01))  # robot inside the wall's band
    assert occ.robot_free is False
    # nearest free map cell: right of the wall (x = 1.1 + 0.2 -> first free centre at 1.325)
    assert occ.anchor_ij == (20, 26)
    assert occ.reachable[20, 30] and not occ.reachable[20, 5]
    _, occ_l = occ_of(z, params(radius=0.2), robot_xy=(0.92, 1.01))
    assert occ_l.anchor_ij == (20, 13) and occ_l.reachable[20, 5]


def test_no_robot_no_hole_filling():
    _, occ = occ_of(_walled_pocket(), params(radius=0.1))
    np.testing.assert_array_equal(occ.occupied, occ.inflated)
    assert occ.robot_free is None


# ---------------------------------------------------------------- footprint (cold start)
def test_footprint_of_visited_poses_is_free():
    z = np.zeros((40, 40), np.float32)            # map 2 m x 2 m from (0, 0)
    z[0:20, :] = np.nan                           # the near half is unseen (blind zone)
    z[8, 8] = np.nan
    visited = np.array([[0.5, 0.3, 0.0], [0.6, 0.3, 0.1]])   # (x, y, yaw) rows accepted
    p = params(radius=0.25)
    _, occ = occ_of(z, p, robot_xy=(0.6, 0.3), visited_xy=visited)
    g = occ.geometry
    ctr = g.index_to_world(*np.mgrid[0:g.rows, 0:g.cols])
    # footprint at map resolution: the map cells whose square the robot's disk overlaps
    h = RES / 2
    d = np.min([np.hypot(np.maximum(np.abs(ctr[..., 0] - vx) - h, 0), np.maximum(np.abs(ctr[..., 1] - vy) - h, 0))
                for vx, vy, _ in visited], axis=0)
    disk = d <= 0.25 + 1e-9
    np.testing.assert_array_equal(occ.footprint, disk)
    assert not occ.raw[disk].any() and not occ.unknown[disk].any()
    assert occ.raw[~disk & (ctr[..., 1] < 1.0)].all()            # the rest of the blind zone stays occupied
    assert occ.unknown[~disk & (ctr[..., 1] < 1.0)].all()
    # the pose itself stays free after inflation by the same radius
    i, j = g.world_to_index([0.6, 0.3])
    assert not occ.inflated[i, j] and occ.robot_free
    _, off = occ_of(z, params(radius=0.25, footprint=False), robot_xy=(0.6, 0.3), visited_xy=visited)
    assert not off.footprint.any() and off.raw[disk & (ctr[..., 1] < 1.0)].all()


def test_grid_extends_to_cover_visited_poses_off_the_map():
    z = np.zeros((20, 20), np.float32)            # map 1 m x 1 m from (0, 0)
    p = params(radius=0.25)
    cb, occ = occ_of(z, p, robot_xy=(0.5, -0.4), visited_xy=[[0.5, -0.4]])
    g = occ.geometry
    # extended by whole 0.2 m cells to cover the pose +- (0.25 + 0.05) m: y from -0.7 -> -0.8
    assert g.origin_xy == pytest.approx((0.0, -0.8))
    assert g.shape == (36, 20) and g.resolution_m == pytest.approx(RES)
    assert occ.cell_offset == (4, 0) and occ.cell_geometry.shape == (9, 5)
    i, j = g.world_to_index([0.5, -0.4])
    assert occ.footprint[i, j] and not occ.raw[i, j] and occ.robot_free
    # the extension is unknown space; the mapped part is the chessboard's
    assert occ.unknown[:12].sum() > 0 and not occ.unknown[20:].any()


# ---------------------------------------------------------------- files
def test_save_npz_round_trip(tmp_path):
    _, occ = occ_of(_walled_pocket(), params(radius=0.1), origin=(1.0, -0.6), robot_xy=(1.4, -0.2))
    occ.save_npz(tmp_path / "occupancy.npz")
    with np.load(tmp_path / "occupancy.npz") as f:
        assert {"occupied", "raw", "origin_xy", "resolution_m"} <= set(f.files)
        assert f["occupied"].dtype == bool and f["raw"].dtype == bool
        assert f["occupied"].shape == f["raw"].shape == occ.geometry.shape
        np.testing.assert_array_equal(f["occupied"], occ.occupied)
        np.testing.assert_array_equal(f["raw"], occ.raw)
        assert f["origin_xy"].dtype == np.float64
        np.testing.assert_allclose(f["origin_xy"], [1.0, -0.6])
        assert float(f["resolution_m"]) == pytest.approx(RES)
    assert isinstance(occ, OccupancyGrid)


def test_saved_clearance_is_nan_on_unknown_cells(tmp_path):
    """"Unknown is NaN in float layers" (CONTRACTS.md): clearance_m was written 0 on unknown cells."""
    z = _walled_pocket()
    z[:, :12] = np.nan                                  # an unseen strip
    _, occ = occ_of(z, params(radius=0.1), robot_xy=(2.0, 1.6))
    assert occ.unknown.any() and (~occ.unknown).any()
    occ.save_npz(tmp_path / "occupancy.npz")
    with np.load(tmp_path / "occupancy.npz") as f:
        unknown, clr = f["unknown"], f["clearance_m"]
        assert np.isnan(clr[unknown]).all() and np.isfinite(clr[~unknown]).all()
        np.testing.assert_array_equal(clr[~unknown], occ.clearance_m[~unknown])


# ---------------------------------------------------------------- hard case: bands wider than the obstacle
def test_goal_between_three_boxes_stays_free_with_point_footprint():
    """PLANNING_NOTES.md: three 0.4 m boxes 1 m apart; the goal between them must stay free."""
    g = GridGeometry((0.0, 0.0), RES, (64, 72))
    x, y = g.cell_centers()
    z = np.zeros(g.shape, np.float32)
    centres = [(1.03, 1.03), (2.03, 1.03), (1.53, 1.03 + np.sqrt(0.75))]
    for cx, cy in centres:
        z[(np.abs(x - cx) < 0.2) & (np.abs(y - cy) < 0.2)] = 0.3
    goal = np.mean(centres, axis=0)
    _, pts = occ_of(z, params(radius=0.25), robot_xy=(0.5, 0.5))
    _, cell = occ_of(z, params(radius=0.25, obstacle_footprint="cell"), robot_xy=(0.5, 0.5))
    assert pts.free_at(goal) and not cell.free_at(goal)
    # false-occupied raw space: map cells marked occupied that hold no box
    box = z > 0
    assert (pts.raw & ~box).sum() == 0
    assert (cell.raw & ~box).sum() > box.sum()        # whole cells: more than doubles the obstacle area


# ---------------------------------------------------------------- inspector
def test_explain_names_the_reason_with_numbers():
    z = np.zeros((16, 32), np.float32)            # 4 x 8 cells
    z[:, 16:] = 0.12                              # kerb at x = 0.8 (a cell border)
    z[4:6, 4:6] = 0.3                             # a box in cell [1, 1]
    z[0:4, 28:32] = np.nan                        # cell [0, 7] unknown
    _, occ = occ_of(z, params(radius=0.1), robot_xy=(0.3, 0.5))
    assert occ.cell_offset == (0, 0)
    assert "blocked border" in occ.explain(8, 15) and "differ by 0.120 m" in occ.explain(8, 16)
    assert "max_step 0.080 m" in occ.explain(8, 16)
    assert "obstacle point" in occ.explain(4, 4) and "0.300 m" in occ.explain(4, 4)
    assert "occupied by inflation" in occ.explain(4, 7)
    assert "unknown" in occ.explain(1, 29)
    assert "hole filling" in occ.explain(8, 24)   # beyond the kerb, not reachable
    assert occ.explain_xy((0.3, 0.6)).endswith("(robot radius 0.100 m).") and "is free" in occ.explain(12, 10)
    np.testing.assert_allclose(occ.step_x[:, 3], 0.12, atol=1e-6)
    with pytest.raises(Exception, match="outside the occupancy grid"):
        occ.explain(99, 0)


def test_layer_invariants_on_random_terrain():
    """raw <= inflated <= occupied; reachable is one 4-connected component holding the anchor."""
    from scipy import ndimage
    rng = np.random.default_rng(7)
    g = GridGeometry((-0.35, 0.4), RES, (60, 70))
    x, y = g.cell_centers()
    z = 0.05 * np.sin(x * 2) + 0.03 * y + rng.normal(0, 0.004, x.shape)
    for cx, cy in rng.uniform([-0.3, 0.5], [3.0, 3.3], (8, 2)):
        z[np.hypot(x - cx, y - cy) < rng.uniform(0.05, 0.25)] += rng.uniform(0.05, 0.4)
    z[rng.random(z.shape) < 0.15] = np.nan
    ver = rng.uniform(0.3, 1.0, z.shape)
    visited = np.array([[0.5, 1.0], [0.7, 1.1]])
    cb, occ = occ_of(z.astype(np.float32), params(radius=0.2), ver=ver, origin=(-0.35, 0.4),
                     robot_xy=(0.7, 1.1), visited_xy=visited)
    assert not (occ.raw & ~occ.inflated).any() and not (occ.inflated & ~occ.occupied).any()
    np.testing.assert_array_equal(occ.reachable, ~occ.occupied)
    lab, n = ndimage.label(occ.reachable, structure=ndimage.generate_binary_structure(2, 1))
    assert n == 1 and occ.reachable[occ.anchor_ij]
    assert occ.unknown.shape == occ.raw.shape == occ.clearance_m.shape == occ.geometry.shape
    np.testing.assert_array_equal(occ.inflated, occ.clearance_m <= 0.2 + 1e-6)


def test_cold_start_keeps_the_seen_ground_beyond_the_footprint_island():
    """Blind zone: the map starts 0.55 m ahead; the footprint island must not erase the seen ground."""
    z = np.zeros((40, 40), np.float32)                # map x 0..2 m
    z[:, :11] = np.nan                                # unseen up to x = 0.55 m
    start = (0.0, 1.0)                                # robot 0.55 m behind the first seen ground
    _, occ = occ_of(z, params(radius=0.25), robot_xy=start, visited_xy=[start])
    assert occ.robot_free and occ.island_ij == occ.robot_ij
    i, j = occ.geometry.world_to_index([1.5, 1.0])
    assert occ.reachable[i, j]                        # seen ground kept
    assert occ.reachable[occ.robot_ij]                # and the robot's own island
    ai, aj = occ.anchor_ij
    assert occ.geometry.index_to_world(ai, aj)[0] > 0.55 + 0.25 - 1e-9
    # once the robot has driven into the seen ground, there is no island
    _, later = occ_of(z, params(radius=0.25), robot_xy=(1.0, 1.0), visited_xy=[start, (1.0, 1.0)])
    assert later.island_ij is None and later.robot_free


def test_a_ramp_far_from_the_world_origin_is_as_free_as_near_it():
    # the same 17.5 deg ramp (z = 0.3 x' + 0.1 y' in local metres) at the origin and in UTM-style
    # coordinates: there each cell's plane offset c = z - 0.3 x - 0.1 y is about -6.8e5 m, which float32
    # holds to 0.06 m; the connection condition compares neighbouring planes at their shared border,
    # so it must see a smooth ramp in both
    n = 80
    x = (np.arange(n) + 0.5) * RES
    X, Y = np.meshgrid(x, x)
    z = 0.3 * X + 0.1 * Y
    p = params()
    far = (450_000.0, 5_400_000.0)
    cb0, occ0 = occ_of(z, p)
    cb1, occ1 = occ_of(z, p, origin=far)
    assert (cb0.cls == TerrainClass.FREE_GOOD).all()
    assert np.array_equal(cb1.cls, cb0.cls)
    assert not occ0.raw.any()
    assert np.array_equal(occ1.raw, occ0.raw)
    np.testing.assert_allclose(cb1.height_at(np.array([[far[0] + 1.01, far[1] + 2.01]])), 0.3 * 1.01 + 0.1 * 2.01,
                               atol=1e-4)


# ---------------------------------------------------------------- driven trail
def test_a_goal_back_on_the_driven_trail_through_the_blind_zone_is_reachable():
    z = np.zeros((40, 60), np.float32)            # map 3 m x 2 m from (0, 0)
    z[:, :24] = np.nan                            # x < 1.2 m never seen (the blind zone behind the robot)
    poses = np.array([[0.3 + 0.39 * n, 1.0 + 0.02 * n, 0.05] for n in range(5)])   # 0.39 m apart, ~straight
    p = params(radius=0.25)
    robot = poses[-1, :2]
    _, occ = occ_of(z, p, robot_xy=robot, visited_xy=poses, trail_xy=poses)
    first = occ.geometry.world_to_index(poses[0, :2])
    assert occ.reachable[first], "the first pose is connected to the robot along the trail"
    # the trail cells: free, one 4-connected chain from the first pose to the robot
    from scipy import ndimage
    lab, n = ndimage.label(occ.trail, structure=[[0, 1, 0], [1, 1, 1], [0, 1, 0]])
    assert n == 1 and not occ.occupied[occ.trail].any() and occ.footprint[occ.trail].all()
    assert occ.trail[occ.geometry.world_to_index(robot)]
    assert " is free" in occ.explain(*occ.geometry.world_to_index((0.5, 1.01)))
    # the pose disks alone (no trail) leave only isolated pose cells in the blind zone
    _, alone = occ_of(z, p, robot_xy=robot, visited_xy=poses)
    assert not alone.reachable[first]
    # footprint_known off: nothing of the trail is assumed
    _, off = occ_of(z, params(radius=0.25, footprint=False), robot_xy=robot, visited_xy=poses, trail_xy=poses)
    assert not off.trail.any() and not off.reachable[first]


def test_poses_with_a_turn_or_a_gap_between_them_are_not_joined():
    from pipeline.occupancy import TRAIL_MAX_GAP_M, trail_points
    straight = np.array([[0.0, 0.0, 0.0], [0.4, 0.0, 0.0]])
    pts, seg = trail_points(straight, RES)
    assert len(pts) >= 0.4 / (RES / 4) and np.all(seg == 0)
    assert np.max(np.hypot(*np.diff(pts, axis=0).T)) <= RES / 4 + 1e-12
    turned = np.array([[0.0, 0.0, 0.0], [0.4, 0.0, np.pi / 2]])        # arrives sideways: it did not drive the chord
    assert len(trail_points(turned, RES)[0]) == 0
    reversing = np.array([[0.0, 0.0, np.pi], [0.4, 0.0, np.pi]])       # backing up along the chord
    assert len(trail_points(reversing, RES)[0]) > 0
    far = np.array([[0.0, 0.0, 0.0], [TRAIL_MAX_GAP_M + 0.1, 0.0, 0.0]])
    assert len(trail_points(far, RES)[0]) == 0


def test_trail_cells_are_4_connected_on_any_heading():
    from scipy import ndimage
    rng = np.random.default_rng(3)
    for _ in range(40):
        a = rng.uniform(0.6, 1.4, 2)
        phi = rng.uniform(-np.pi, np.pi)
        L = rng.uniform(0.05, 0.9)
        poses = np.array([[a[0], a[1], phi], [a[0] + L * np.cos(phi), a[1] + L * np.sin(phi), phi]])
        z = np.full((40, 40), np.nan, np.float32)
        _, occ = occ_of(z, params(radius=0.1), robot_xy=poses[1, :2], visited_xy=poses, trail_xy=poses)
        _, n = ndimage.label(occ.trail, structure=[[0, 1, 0], [1, 1, 1], [0, 1, 0]])
        assert n == 1
        assert occ.reachable[occ.geometry.world_to_index(poses[0, :2])]


def test_a_trail_of_the_wrong_shape_is_named():
    """build_occupancy(trail_xy=<N x 2>) said only "expected rows of 3 numbers"."""
    from pipeline.occupancy import _as_xy
    with pytest.raises(ValueError, match=r"trail_xy: expected rows of 3 numbers \(x, y, yaw\), got shape \(4, 2\)"):
        _as_xy(np.zeros((4, 2)), 3, "trail_xy")


def test_numbers_that_would_inflate_or_block_nothing_are_refused():
    """A NaN or negative radius inflated nothing, a NaN in a float free mask counted as free, a NaN robot
    position was taken for no robot (pockets unfilled): all in the unsafe direction, silently (QA)."""
    from pipeline.decomposition import decompose
    from pipeline.occupancy import inflate
    raw = np.zeros((5, 5), bool)
    raw[2, 2] = True
    for r in (float("nan"), -0.1, float("inf")):
        with pytest.raises(ValueError, match="radius_m"):
            inflate(raw, 0.05, r)
    for res in (0.0, float("nan"), -0.05):
        with pytest.raises(ValueError, match="resolution_m"):
            inflate(raw, res, 0.1)
    with pytest.raises(ValueError, match="2-D"):
        inflate(raw[0], 0.05, 0.1)
    assert inflate(raw, 0.05, 0.0, outside_occupied=False)[0].sum() == 1
    assert inflate(raw, 0.05, 0.05, outside_occupied=False)[0].sum() == 5
    free = np.ones((5, 5))
    free[1, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        decompose(free, GridGeometry((0.0, 0.0), 0.05, (5, 5)))
    assert decompose(np.ones((5, 5)), GridGeometry((0.0, 0.0), 0.05, (5, 5))).labels.min() == 0
    with pytest.raises(ValueError, match="robot_xy must be finite"):
        occ_of(np.zeros((20, 20)), params(0.1), robot_xy=(float("nan"), 0.3))
    assert occ_of(np.zeros((20, 20)), params(0.1), robot_xy=(0.5, 0.5))[1].robot_free
