"""Known-answer tests of pipeline.terrain (chessboard)."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import pytest

from pipeline.errors import InputError
from pipeline.grid import GridGeometry
from pipeline.params import TerrainParams
from pipeline.terrain import Chessboard, TerrainClass, build_chessboard

try:  # the binding API; a local stand-in keeps these tests independent of the mapper's progress
    from pipeline.elevation import ElevationMap
except ImportError:  # pragma: no cover
    @dataclass(frozen=True)
    class ElevationMap:
        geometry: GridGeometry
        height: np.ndarray
        variance: np.ndarray
        veridicity: np.ndarray


RES = 0.05


def emap_from(z, origin=(0.0, 0.0), ver=1.0, res=RES):
    z = np.asarray(z, np.float32)
    g = GridGeometry(origin, res, z.shape)
    v = np.broadcast_to(np.asarray(ver, np.float32), z.shape).astype(np.float32).copy()
    v[np.isnan(z)] = np.nan
    var = np.where(np.isnan(z), np.nan, 1e-4).astype(np.float32)
    return ElevationMap(geometry=g, height=z, variance=var, veridicity=v)


def grid_xy(shape, origin=(0.0, 0.0), res=RES):
    return GridGeometry(origin, res, shape).cell_centers()


P = TerrainParams()  # cell 0.2 m (4 map cells), h_max 0.1 m, 20 deg, veridicity 0.5, known 0.4


# ---------------------------------------------------------------- classes and contract
def test_class_numbers_follow_contract():
    assert [int(c) for c in TerrainClass] == [0, 1, 2, 3, 4]
    assert TerrainClass.UNKNOWN == 0 and TerrainClass.FREE_GOOD == 1 and TerrainClass.OBSTACLE_GOOD == 2
    assert TerrainClass.FREE_POOR == 3 and TerrainClass.OCCUPIED_POOR == 4


# ---------------------------------------------------------------- plane fit
def test_plane_of_known_plane_exact_with_holes_and_alignment():
    origin = (-0.35, 0.10)                     # not a multiple of the 0.2 m cell: padding needed
    x, y = grid_xy((37, 43), origin)
    a, b, c = 0.10, -0.05, 0.30
    z = a * x + b * y + c
    rng = np.random.default_rng(1)
    z[rng.random(z.shape) < 0.25] = np.nan
    cb = build_chessboard(emap_from(z, origin), P)
    # cells aligned to world multiples of 0.2 m and covering the padded map
    assert cb.geometry.origin_xy == pytest.approx((-0.4, 0.0))
    assert cb.geometry.resolution_m == pytest.approx(0.2)
    # map x from -0.35 to 1.80 -> cells from -0.4 to 1.8 (11); y 0.10..1.95 -> 0.0..2.0 (10)
    assert cb.geometry.shape == (10, 11)
    assert cb.fine_geometry.shape == (40, 44) and cb.fine_geometry.resolution_m == pytest.approx(RES)
    k = cb.cls != TerrainClass.UNKNOWN
    assert k.sum() > 0.8 * k.size
    np.testing.assert_allclose(cb.plane[k], np.broadcast_to([a, b, c], (k.sum(), 3)), atol=2e-5)
    np.testing.assert_allclose(cb.slope_deg[k], np.degrees(np.arctan(np.hypot(a, b))), atol=1e-3)
    assert np.nanmax(cb.residual_max_m) < 1e-5
    # unknown cells carry NaN in float layers (CONTRACTS.md)
    assert np.all(np.isnan(cb.plane[~k])) and np.all(np.isnan(cb.slope_deg[~k]))
    # known fraction counts the padding as unknown: corner cell [0, 0] holds map cells x>=-0.35, y>=0.1
    assert cb.known_fraction.max() <= 1.0


def test_every_cell_gets_its_own_plane():
    """A different plane in every cell: no leakage between cells in the batched fit."""
    rng = np.random.default_rng(2)
    h, w, kk = 6, 7, 4
    coef = rng.uniform(-0.3, 0.3, (h, w, 3))
    x, y = grid_xy((h * kk, w * kk))
    ci = np.arange(h * kk) // kk
    cj = np.arange(w * kk) // kk
    C = coef[ci][:, cj]                         # (H, W, 3)
    z = C[..., 0] * x + C[..., 1] * y + C[..., 2]
    z[rng.random(z.shape) < 0.2] = np.nan
    cb = build_chessboard(emap_from(z), replace(P, h_max_m=1.0, max_slope_deg=80.0))
    k = cb.cls != TerrainClass.UNKNOWN
    assert k.sum() >= 0.9 * k.size
    np.testing.assert_allclose(cb.plane[k], coef[k].astype(np.float32), atol=5e-5)


def test_plane_of_noisy_points_is_their_least_squares_plane():
    """Scattered heights with holes: every cell's plane and largest residual are numpy's lstsq answer."""
    rng = np.random.default_rng(5)
    h, w, kk = 5, 6, 4
    z = rng.normal(0.0, 0.05, (h * kk, w * kk))
    z[rng.random(z.shape) < 0.3] = np.nan
    x, y = grid_xy(z.shape, origin=(1.0, -2.0))
    cb = build_chessboard(emap_from(z, origin=(1.0, -2.0)),
                          replace(P, h_max_m=2.0, max_slope_deg=89.0, robust_fit=False, min_known_fraction=0.05))
    checked = 0
    for ci in range(h):
        for cj in range(w):
            sl = np.s_[ci * kk:(ci + 1) * kk, cj * kk:(cj + 1) * kk]
            zz, ok = z[sl].astype(np.float32).astype(np.float64), np.isfinite(z[sl])
            if ok.sum() < 4:
                continue
            A = np.stack([x[sl][ok], y[sl][ok], np.ones(ok.sum())], -1)
            ref, *_ = np.linalg.lstsq(A, zz[ok], rcond=None)
            np.testing.assert_allclose(cb.plane[ci, cj], ref, atol=1e-9)
            assert cb.residual_max_m[ci, cj] == pytest.approx(np.abs(zz[ok] - A @ ref).max(), abs=1e-6)
            checked += 1
    assert checked >= 0.8 * h * w


def test_degenerate_cells_are_unknown():
    z = np.zeros((8, 8), np.float32)            # 2 x 2 cells of 4 x 4 map cells
    z[:4, :4] = np.nan
    z[0, 0] = z[1, 2] = 0.0                     # cell [0, 0]: two points only
    z[4:, :4] = np.nan
    z[5, :4] = 0.0                              # cell [1, 0]: one row of four -> collinear
    low = replace(P, min_known_fraction=0.05)
    cb = build_chessboard(emap_from(z), low)
    assert cb.cls[0, 0] == TerrainClass.UNKNOWN and not cb.fitted[0, 0]
    assert cb.cls[1, 0] == TerrainClass.UNKNOWN and not cb.fitted[1, 0]
    assert cb.cls[0, 1] == cb.cls[1, 1] == TerrainClass.FREE_GOOD
    assert "do not determine a plane" in cb.explain(1, 0)


def test_known_fraction_threshold():
    z = np.zeros((4, 8), np.float32)            # 1 x 2 cells
    z[:, :4].flat[[0, 1, 2, 3, 5, 6, 7, 8, 10, 11, 12, 13, 14, 15]] = 0.0
    zz = z.copy()
    m = np.ones((4, 4), bool)
    m.flat[:6] = False                           # 10 of 16 known in cell [0, 0] (62.5 %)
    zz[:, :4][~m] = np.nan
    zz[:, 4:] = np.nan
    zz[0, 4:8] = 0.0
    zz[1, 4:6] = 0.0                             # 6 of 16 known in cell [0, 1] (37.5 %)
    cb = build_chessboard(emap_from(zz), P)
    np.testing.assert_allclose(cb.known_fraction[0], [10 / 16, 6 / 16])
    assert cb.cls[0, 0] == TerrainClass.FREE_GOOD
    assert cb.cls[0, 1] == TerrainClass.UNKNOWN
    assert "38% of its 16 map cells" in cb.explain(0, 1)


# ---------------------------------------------------------------- obstacle test
def _box_scene(box_h):
    """Flat ground z=0 (2 x 2 cells), a box over the left half of cell [0, 1]."""
    z = np.zeros((8, 8), np.float32)
    z[0:4, 4:6] = box_h
    return z


@pytest.mark.parametrize("h_max, expect", [(0.1, TerrainClass.OBSTACLE_GOOD), (0.3, TerrainClass.FREE_GOOD)])
def test_box_020_is_obstacle_at_hmax_010_not_at_030(h_max, expect):
    cb = build_chessboard(emap_from(_box_scene(0.2)), replace(P, h_max_m=h_max))
    assert cb.cls[0, 1] == expect
    assert cb.cls[0, 0] == cb.cls[1, 0] == cb.cls[1, 1] == TerrainClass.FREE_GOOD
    if expect == TerrainClass.OBSTACLE_GOOD:
        # robust plane is the ground, the residual is the box height
        np.testing.assert_allclose(cb.plane[0, 1], [0, 0, 0], atol=1e-6)
        assert cb.residual_max_m[0, 1] == pytest.approx(0.2, abs=1e-6)
        assert cb.obstacle[0, 1] and not cb.too_steep[0, 1]
        # only the box's map cells are obstacle points
        np.testing.assert_array_equal(np.nonzero(cb.obstacle_points), np.nonzero(_box_scene(0.2) > 0))
        s = cb.explain(0, 1)
        assert "obstacle" in s and "0.200 m" in s and "h_max 0.100 m" in s
    else:
        # a passable box is not a slope: the robust plane is the level ground
        assert cb.slope_deg[0, 1] == pytest.approx(0.0, abs=1e-4)
        assert cb.residual_max_m[0, 1] == pytest.approx(0.2, abs=1e-6)


def test_plain_least_squares_turns_a_box_edge_into_a_ramp():
    plain = build_chessboard(emap_from(_box_scene(0.2)), replace(P, h_max_m=0.3, robust_fit=False))
    assert plain.slope_deg[0, 1] > 50 and plain.residual_max_m[0, 1] < 0.07
    assert plain.too_steep[0, 1] and not plain.obstacle[0, 1]


def test_robust_plane_sees_a_box_plain_least_squares_misses():
    """A 0.15 m box on half of a cell, in a chequer pattern: the LS plane sits at 0.075 m."""
    z = np.zeros((4, 4), np.float32)
    z[(np.add.outer(np.arange(4), np.arange(4)) % 2) == 0] = 0.15
    plain = build_chessboard(emap_from(z), replace(P, robust_fit=False))
    assert plain.residual_max_m[0, 0] == pytest.approx(0.075, abs=1e-6)
    assert plain.cls[0, 0] == TerrainClass.FREE_GOOD
    robust = build_chessboard(emap_from(z), P)
    assert robust.residual_max_m[0, 0] == pytest.approx(0.15, abs=1e-6)
    assert robust.plane[0, 0, 2] == pytest.approx(0.0, abs=1e-6)
    assert robust.cls[0, 0] == TerrainClass.OBSTACLE_GOOD


def test_robust_fit_recovers_noisy_ramp_slope():
    x, y = grid_xy((32, 32))
    rng = np.random.default_rng(4)
    t = np.tan(np.radians(15.0))
    z = t * x + rng.normal(0, 0.005, x.shape)
    cb = build_chessboard(emap_from(z), P)
    assert np.all(cb.cls == TerrainClass.FREE_GOOD)
    assert np.median(cb.slope_deg) == pytest.approx(15.0, abs=0.5)
    assert np.max(np.abs(cb.slope_deg - 15.0)) < 4.0


def test_robust_fit_keeps_exact_planes_and_noise():
    x, y = grid_xy((16, 16))
    rng = np.random.default_rng(3)
    z = 0.2 * x - 0.1 * y + 0.05 + rng.normal(0, 0.005, x.shape)
    cb = build_chessboard(emap_from(z), P)
    assert np.all(cb.cls == TerrainClass.FREE_GOOD)
    np.testing.assert_allclose(cb.plane[..., 0], 0.2, atol=0.06)
    assert np.nanmax(cb.residual_max_m) < 0.03


# ---------------------------------------------------------------- slope test
@pytest.mark.parametrize("deg, expect", [(30.0, TerrainClass.OBSTACLE_GOOD), (5.0, TerrainClass.FREE_GOOD)])
@pytest.mark.parametrize("direction", [0.0, 2.1])
def test_ramp_30deg_occupied_5deg_free(deg, expect, direction):
    x, y = grid_xy((16, 16))
    t = np.tan(np.radians(deg))
    z = t * (np.cos(direction) * x + np.sin(direction) * y) + 0.4
    cb = build_chessboard(emap_from(z), P)
    assert np.all(cb.cls == expect)
    np.testing.assert_allclose(cb.slope_deg, deg, atol=1e-3)
    assert not cb.obstacle.any()                     # a ramp is a plane: zero residual
    assert cb.too_steep.all() == (deg > P.max_slope_deg)
    if deg > P.max_slope_deg:
        assert "30.0 deg, steeper than the 20.0 deg limit" in cb.explain(1, 1)


# ---------------------------------------------------------------- fidelity
def test_veridicity_poor_and_good_classes():
    z = np.zeros((8, 8), np.float32)
    z[0:4, 4:6] = 0.2                                # cell [0, 1] obstacle
    ver = np.full(z.shape, 0.9, np.float32)
    ver[4:8, :] = 0.3                                # top row of cells poorly measured
    z[4:8, 4:6] = 0.2                                # cell [1, 1] obstacle too
    ver[4, 0] = np.nan                               # a NaN veridicity counts as 0 in the mean
    cb = build_chessboard(emap_from(z, ver=ver), P)
    assert cb.cls[0, 0] == TerrainClass.FREE_GOOD
    assert cb.cls[0, 1] == TerrainClass.OBSTACLE_GOOD
    assert cb.cls[1, 0] == TerrainClass.FREE_POOR
    assert cb.cls[1, 1] == TerrainClass.OCCUPIED_POOR
    # the cell veridicity is the mean over its known map cells
    assert cb.veridicity[0, 0] == pytest.approx(0.9)
    assert cb.veridicity[1, 1] == pytest.approx(0.3)
    # the NaN veridicity came from emap_from masking... only where height is NaN; here height known
    assert "poor (veridicity 0.30 < 0.50)" in cb.explain(1, 1)
    assert cb.good[0, 0] and not cb.good[1, 0]
    # just below the threshold: printed so the two differ (it read "0.50 < 0.50")
    ver2 = np.full(z.shape, 0.4999, np.float32)
    cb2 = build_chessboard(emap_from(np.zeros((8, 8), np.float32), ver=ver2), P)
    assert "poor (veridicity 0.4999 < 0.5000)" in cb2.explain(0, 0)



@pytest.mark.parametrize("ground", [0.0, 0.3, 1.0, 7.3, 123.4])
def test_a_step_of_exactly_h_max_is_an_obstacle_at_any_ground_height(ground):
    """'h_max or more': the float32 map heights put a 0.10 m step at 0.0999999 m on ground at z = 0.3 m
    (and 0.0999985 m at 123.4 m), which was then free."""
    z = np.full((4, 4), ground, np.float32)
    z[1, 2] = np.float32(ground + P.h_max_m)
    cb = build_chessboard(emap_from(z), P)
    assert cb.cls[0, 0] == TerrainClass.OBSTACLE_GOOD
    assert cb.obstacle_points[1, 2] and cb.obstacle_points.sum() == 1
    assert "lies 0.100 m from the best-fit plane, reaching h_max 0.100 m" in cb.explain(0, 0)
    z[1, 2] = np.float32(ground + 0.99 * P.h_max_m)           # 1 mm short stays free
    assert build_chessboard(emap_from(z), P).cls[0, 0] == TerrainClass.FREE_GOOD


def test_classes_at_the_slope_and_veridicity_limits_follow_the_saved_float32_layers():
    """A ramp of exactly max_slope_deg fitted at 20.0000001 deg was occupied while chessboard.npz said
    20.0 and the explanation 'slopes 20.0 deg, steeper than the 20.0 deg limit'; a map veridicity of
    0.7 (float32) against min_veridicity 0.7 was poor, explained as 'veridicity 0.700000 < 0.700000'."""
    t = np.tan(np.radians(P.max_slope_deg))
    n = 40
    z = np.tile((np.arange(n) + 0.5) * RES * t, (n, 1)).astype(np.float32)
    cb = build_chessboard(emap_from(z), P)
    known = cb.cls != TerrainClass.UNKNOWN
    assert known.all()
    np.testing.assert_array_equal(cb.too_steep, cb.slope_deg > np.float32(P.max_slope_deg))
    for i, j in np.argwhere(cb.too_steep):
        s = cb.explain(i, j)
        a, b = s.split("slopes ")[1].split(" deg, steeper than the ")
        assert float(a) > float(b.split(" deg")[0]), s
    for v in (0.5, 0.6, 0.7, 0.9):
        cb = build_chessboard(emap_from(np.zeros((4, 4)), ver=v), replace(P, min_veridicity=v))
        assert cb.cls[0, 0] == TerrainClass.FREE_GOOD, v
        assert f"good (veridicity {v:.2f} >= {v:.2f})" in cb.explain(0, 0)


def test_veridicity_mean_ignores_unknown_map_cells():
    z = np.zeros((4, 4), np.float32)
    z[0, :] = np.nan                                 # 12 of 16 known
    ver = np.full(z.shape, 0.6, np.float32)
    ver[1, :] = 0.2                                  # 4 at 0.2, 8 at 0.6 -> mean 14/30
    cb = build_chessboard(emap_from(z, ver=ver), P)
    assert cb.veridicity[0, 0] == pytest.approx((4 * 0.2 + 8 * 0.6) / 12, abs=1e-6)
    assert cb.cls[0, 0] == TerrainClass.FREE_POOR


# ---------------------------------------------------------------- boundaries
def test_cell_size_not_a_multiple_raises_input_error():
    with pytest.raises(InputError, match="terrain.cell_size_m"):
        build_chessboard(emap_from(np.zeros((8, 8))), replace(P, cell_size_m=0.17))


def test_an_origin_off_the_resolution_grid_raises_input_error():
    """It was rounded to the grid, moving the map by up to half a cell (-1.37 m at 0.02 m: a spike at
    x = -1.160 m was reported at -1.150 m)."""
    with pytest.raises(InputError, match="origin_xy.*not a whole multiple of the map resolution"):
        build_chessboard(emap_from(np.zeros((8, 8)), origin=(-1.37, 0.0), res=0.02), replace(P, cell_size_m=0.2))
    for origin in ((-1.36, 0.4), (500000.02, 4000000.04)):     # on the grid, far from zero too: accepted
        build_chessboard(emap_from(np.zeros((8, 8)), origin=origin, res=0.02), replace(P, cell_size_m=0.2))


def test_cell_size_equal_to_resolution_is_refused_and_an_empty_map_is_empty():
    z = np.zeros((5, 6), np.float32)
    # one point per cell never determines a plane: every cell was unknown, without a word
    with pytest.raises(InputError, match=r"terrain\.cell_size_m: 0\.05 m holds one cell .* at least 2 a side"):
        build_chessboard(emap_from(z), replace(P, cell_size_m=RES))
    assert build_chessboard(emap_from(z), replace(P, cell_size_m=2 * RES)).geometry.shape == (3, 3)
    empty = build_chessboard(emap_from(np.zeros((0, 0), np.float32)), P)
    assert empty.cls.shape == (0, 0) and empty.plane.shape == (0, 0, 3)


def test_explain_outside_raises_input_error():
    cb = build_chessboard(emap_from(np.zeros((8, 8))), P)
    with pytest.raises(InputError, match="outside the chessboard"):
        cb.explain(5, 0)
    assert "free with good measures (green)" in cb.explain(0, 0)


def test_height_at_uses_cell_planes():
    x, y = grid_xy((8, 8))
    cb = build_chessboard(emap_from(0.1 * x + 0.2 * y), P)
    q = np.array([[0.05, 0.31], [0.33, 0.02], [5.0, 5.0]])
    got = cb.height_at(q)
    np.testing.assert_allclose(got[:2], 0.1 * q[:2, 0] + 0.2 * q[:2, 1], atol=1e-5)
    assert np.isnan(got[2])


# ---------------------------------------------------------------- files
def test_save_npz_round_trip(tmp_path):
    x, y = grid_xy((12, 8), (0.4, -0.2))
    z = (0.05 * x + 0.3).astype(np.float32)
    z[:4, :4] = np.nan
    z[8:10, 5] += 0.2
    cb = build_chessboard(emap_from(z, (0.4, -0.2)), P)
    cb.save_npz(tmp_path / "chessboard.npz")
    with np.load(tmp_path / "chessboard.npz") as f:
        assert {"cls", "plane", "slope_deg", "origin_xy", "cell_size_m"} <= set(f.files)
        assert f["cls"].dtype == np.uint8 and f["cls"].shape == cb.geometry.shape
        assert f["plane"].dtype == np.float32 and f["plane"].shape == cb.geometry.shape + (3,)
        assert f["slope_deg"].dtype == np.float32 and f["slope_deg"].shape == cb.geometry.shape
        assert f["origin_xy"].dtype == np.float64 and f["origin_xy"].shape == (2,)
        np.testing.assert_array_equal(f["cls"], cb.cls)
        np.testing.assert_array_equal(f["plane"], cb.plane.astype(np.float32))   # float32 in the file
        np.testing.assert_array_equal(f["slope_deg"], cb.slope_deg)
        np.testing.assert_allclose(f["origin_xy"], [0.4, -0.2])
        assert float(f["cell_size_m"]) == pytest.approx(0.2)
        assert set(np.unique(f["cls"])) == {0, 1, 2}
        # "Unknown is NaN in float layers" (CONTRACTS.md): known_fraction and veridicity were finite there
        unknown = f["cls"] == 0
        for key in f.files:
            a = f[key]
            if a.dtype.kind == "f" and a.shape[:2] == unknown.shape:
                assert np.isnan(a[unknown]).all() and np.isfinite(a[~unknown]).all(), key
        np.testing.assert_array_equal(f["known_fraction"][~unknown], cb.known_fraction[~unknown])
    assert np.isfinite(cb.known_fraction[cb.cls == 0]).all()       # (in memory: the reason it is unknown)
    assert isinstance(cb, Chessboard)


def test_one_line_of_ground_beside_a_box_gives_a_level_ground_plane():
    z = np.zeros((4, 4), np.float32)
    z[:, 1:] = 0.3                                   # box on 3 of 4 columns: the ground is one line
    cb = build_chessboard(emap_from(z), P)
    np.testing.assert_allclose(cb.plane[0, 0], [0, 0, 0], atol=1e-6)
    assert cb.obstacle[0, 0] and not cb.too_steep[0, 0]
    np.testing.assert_array_equal(cb.obstacle_points, z > 0)


def test_steep_ramp_with_one_row_lower_band_keeps_its_slope():
    x, y = grid_xy((8, 8))
    z = np.tan(np.radians(60.0)) * y                 # 0.087 m per map cell > h_max / 2
    cb = build_chessboard(emap_from(z), P)
    np.testing.assert_allclose(cb.slope_deg, 60.0, atol=1e-3)
    assert cb.too_steep.all() and not cb.obstacle.any()
    assert np.all(cb.cls == TerrainClass.OBSTACLE_GOOD)


def test_map_heights_are_the_map_where_known():
    """A cell's plane plus its residuals gives back every known map cell's height, NaN where unknown."""
    from pipeline.elevation import ElevationMap
    g = GridGeometry((0.4, -0.8), 0.05, (40, 60))               # on chessboard cell lines
    Y, X = np.mgrid[0:40, 0:60] * 0.05
    z = (0.1 * X - 0.05 * Y).astype(np.float32)
    z[8:16, 20:28] += 0.3                                   # a box
    z[30:, :12] = np.nan                                    # unknown corner
    ones = np.ones(g.shape, np.float32)
    cb = build_chessboard(ElevationMap(geometry=g, height=z, variance=1e-4 * ones, veridicity=ones), TerrainParams())
    zf = cb.map_heights()
    assert zf.shape == z.shape
    known = np.isfinite(zf)
    assert known.sum() > 0.8 * np.isfinite(z).sum() and not known[32:, :8].any()
    np.testing.assert_allclose(zf[known], z[known], atol=1e-5)
