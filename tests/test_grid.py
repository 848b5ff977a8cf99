"""GridGeometry: the CONTRACTS.md cell-centre convention and its inverses."""

import numpy as np
import pytest
from scipy import ndimage

from pipeline.grid import GridGeometry, distance_to, within
from pipeline.types import camera_mount, invert, is_rigid, pose_2d, transform_points, yaw_of


def test_cell_centre_convention():
    g = GridGeometry((-1.0, 2.0), 0.5, (4, 6))
    # cell [i, j] centre: x = ox + (j + .5) s, y = oy + (i + .5) s
    assert np.allclose(g.index_to_world(1, 2), [-1.0 + 2.5 * 0.5, 2.0 + 1.5 * 0.5])
    i, j = g.world_to_index([[-1.0 + 2.5 * 0.5, 2.0 + 1.5 * 0.5]])
    assert (i[0], j[0]) == (1, 2)
    X, Y = g.cell_centers()
    assert X.shape == (4, 6) and X[0, 1] == pytest.approx(-0.25) and Y[3, 0] == pytest.approx(3.75)
    assert g.extent == (-1.0, 2.0, 2.0, 4.0)


def test_round_trip_random_points():
    rng = np.random.default_rng(1)
    g = GridGeometry((0.3, -7.1), 0.05, (100, 80))
    ij = rng.integers(0, 80, (500, 2))
    xy = g.index_to_world(ij[:, 0], ij[:, 1])
    i, j = g.world_to_index(xy)
    assert np.array_equal(i, ij[:, 0]) and np.array_equal(j, ij[:, 1])
    assert g.contains(i, j).all()
    assert not g.contains_xy([[0.29, -7.0]])[0]


def test_coarsen_and_covering():
    g = GridGeometry((0.0, 0.0), 0.05, (41, 42))
    c = g.coarsen(4)
    assert c.shape == (10, 10) and c.resolution_m == pytest.approx(0.2)
    cov = GridGeometry.covering((0.12, -0.31), (1.0, 0.5), 0.2)
    assert cov.origin_xy == pytest.approx((0.0, -0.4)) and cov.shape == (5, 6)


def test_transforms():
    T = pose_2d(1.0, 2.0, 0.7)
    assert is_rigid(T) and yaw_of(T) == pytest.approx(0.7)
    p = np.array([[0.3, -0.2, 0.1]])
    assert np.allclose(transform_points(invert(T), transform_points(T, p)), p)
    M = camera_mount(0.5, 20.0)
    # the optical axis points forward and 20 deg down; the camera is 0.5 m up
    axis = M[:3, :3] @ [0, 0, 1]
    assert np.allclose(axis, [np.cos(np.radians(20)), 0, -np.sin(np.radians(20))])
    assert np.allclose(M[:3, :3] @ [1, 0, 0], [0, -1, 0])  # image right = robot's right
    assert M[2, 3] == 0.5 and is_rigid(M)


def test_distance_to_is_the_exact_euclidean_distance():
    rng = np.random.default_rng(3)
    for shape, p in [((120, 90), 0.01), ((40, 300), 0.2), ((1, 50), 0.1), ((64, 64), 0.0005)]:
        src = rng.random(shape) < p
        src.flat[rng.integers(src.size)] = True
        ref = ndimage.distance_transform_edt(~src)
        d = distance_to(src)
        assert d.dtype == np.float32 and d.shape == shape
        np.testing.assert_allclose(d, ref, rtol=1e-6, atol=0)
        # the radius test gives scipy's float64 answer exactly, at and around every distance present
        for r in np.unique(np.round(ref, 9))[:40]:
            for radius in (r, r - 1e-7, r + 1e-7, r + 0.5):
                assert np.array_equal(within(d, radius), ref <= radius), (shape, radius)
    assert np.isinf(distance_to(np.zeros((3, 4), bool))).all()
    assert distance_to(np.zeros((0, 4), bool)).shape == (0, 4)
    assert not within(np.zeros((2, 2), np.float32), -1.0).any()


def test_within_at_exact_radii():
    src = np.zeros((21, 21), bool)
    src[10, 10] = True
    d = distance_to(src)
    assert within(d, 5.0)[10, 15] and not within(d, 4.999999)[10, 15]          # 5 cells along a row
    assert within(d, 5.0)[13, 14] and not within(d, 4.9999)[13, 14]            # the (3, 4) diagonal is 5 too
    assert within(d, 2 ** 0.5)[11, 11] and not within(d, 1.4142)[11, 11]
    assert within(d, 7.0).sum() == ((np.add.outer((np.arange(21) - 10) ** 2, (np.arange(21) - 10) ** 2)) <= 49).sum()


def test_to_pixel_puts_a_point_on_an_edge_up_to_its_coordinates_round_off_only():
    """4000005.3 m typed at a 4000000 m origin is 4e-9 px short of row edge 106 by float64 round-off,
    beyond the planner's 1e-9 px edge snap (QA); near the origin the tolerance is ~1e-13 px."""
    utm = GridGeometry((500000.0, 4000000.0), 0.05, (200, 200))
    raw = (4000005.3 - 4000000.0) / 0.05
    assert raw != 106.0 and abs(raw - 106.0) > 1e-9                  # what the plain division gives
    np.testing.assert_array_equal(utm.to_pixel(np.array([500001.0, 4000005.3])), [20.0, 106.0])
    off = utm.to_pixel(np.array([500001.0 + 1e-6, 4000005.31]))      # a micrometre / a centimetre off
    assert off[0] != 20.0 and abs(off[0] - 20.00002) < 1e-7 and abs(off[1] - 106.2) < 1e-6
    near = GridGeometry((0.0, 0.0), 0.05, (40, 40))
    p = near.to_pixel(np.array([[0.1 + 1e-9, 0.3], [0.1, 0.3], [0.1 + 1e-12, 0.3]]))
    assert p[0, 0] != 2.0 and p[1, 0] == 2.0 and p[2, 0] == 2.0      # 2e-8 px off stays; 2e-11 px is on it
    # cells follow the same snap: 1.65 / 0.05 = 32.99999999999999 is the edge of column 33, and a point on an
    # edge is in the cell right of / above it (the planner's collision check counts it there too: review)
    assert 1.65 / 0.05 < 33
    i, j = near.world_to_index(np.array([[1.65, 0.3], [1.65 - 1e-6, 0.3]]))
    assert j.tolist() == [33, 32] and i.tolist() == [6, 6]
    i, j = utm.world_to_index(np.array([500001.0, 4000005.3]))
    assert (int(i), int(j)) == (106, 20)
