"""GridGeometry: the CONTRACTS.md cell-centre convention and its inverses."""

import numpy as np
import pytest

from pipeline.grid import GridGeometry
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
