"""Ground-plane mount estimation: known answers on synthetic camera-frame points."""

import numpy as np
import pytest

from pipeline.importers.ground_plane import (estimate_mount, fit_ground_plane, mount_from_plane,
                                             mount_matrix, up_in_camera)
from pipeline.types import camera_mount, invert, transform_points


def _scene(height, pitch, roll=0.0, n=6000, noise=0.01, outliers=0.3, seed=1):
    """Ground points (plus boulders and random junk) seen from a known mount, camera frame."""
    rng = np.random.default_rng(seed)
    T_bc = mount_matrix(height, pitch, roll)
    g = np.column_stack([rng.uniform(0.5, 7.0, n), rng.uniform(-3, 3, n), rng.normal(0, noise, n)])
    m = int(n * outliers)
    # boulders: points up to 0.6 m above the ground, and a wall 5 m ahead
    junk = np.column_stack([rng.uniform(1, 6, m), rng.uniform(-2, 2, m), rng.uniform(0.05, 0.6, m)])
    wall = np.column_stack([np.full(m // 2, 5.0), rng.uniform(-3, 3, m // 2), rng.uniform(0, 2.5, m // 2)])
    pts_b = np.vstack([g, junk, wall])
    pts_c = transform_points(invert(T_bc), pts_b)
    return pts_c[pts_c[:, 2] > 0.1]


def test_mount_matrix_matches_camera_mount_and_up_vector():
    np.testing.assert_allclose(mount_matrix(0.5, 20.0), camera_mount(0.5, 20.0), atol=1e-12)
    p, r = np.deg2rad(25.0), np.deg2rad(-7.0)
    expect = [-np.cos(p) * np.sin(r), -np.cos(p) * np.cos(r), -np.sin(p)]
    np.testing.assert_allclose(up_in_camera(25.0, -7.0), expect, atol=1e-12)
    np.testing.assert_allclose(up_in_camera(0.0), [0, -1, 0], atol=1e-12)


@pytest.mark.parametrize("height,pitch,roll", [(0.62, 17.0, 0.0), (0.35, 32.0, 0.0), (1.10, 8.0, 3.0)])
def test_recovers_height_within_2cm_and_pitch_within_1deg(height, pitch, roll):
    est = estimate_mount(_scene(height, pitch, roll), rng=0)
    assert est is not None
    assert abs(est.height_m - height) < 0.02
    assert abs(est.pitch_down_deg - pitch) < 1.0
    assert abs(est.roll_deg - roll) < 1.0
    # the estimated mount levels the ground: ground points map to z ~ 0 in body
    g = transform_points(est.T_body_camera, _scene(height, pitch, roll, outliers=0.0))
    assert abs(np.median(g[:, 2])) < 0.01


def test_plane_roundtrip_exact():
    T = mount_matrix(0.8, 12.0, 2.0)
    up = T[:3, :3].T @ [0, 0, 1]
    from pipeline.importers.ground_plane import GroundPlane
    est = mount_from_plane(GroundPlane(up, 0.8, np.ones(1, bool), 1.0, 0.0))
    np.testing.assert_allclose(est.T_body_camera, T, atol=1e-9)


def test_no_ground_gives_none():
    rng = np.random.default_rng(0)
    # only a vertical wall ahead: no plane within the tilt limit
    wall = np.column_stack([rng.uniform(-2, 2, 3000), rng.uniform(-1, 1, 3000), np.full(3000, 4.0)])
    assert fit_ground_plane(wall) is None or estimate_mount(wall) is None
    assert estimate_mount(np.zeros((10, 3))) is None
    assert estimate_mount(np.full((500, 3), np.nan)) is None


# ------------------------------------------------------------------ on rendered stereo pairs
def _render_points(scenario, height, pitch):
    sim_world = pytest.importorskip("pipeline.sim.world")
    sim_render = pytest.importorskip("pipeline.sim.render")
    from pipeline.importers.core import pair_disparity
    from pipeline.params import Params
    from pipeline.stereo import disparity_to_points
    from pipeline.types import CameraModel, pose_2d

    cam = CameraModel(320, 240, 225.0, 225.0, 159.5, 119.5, 0.12)
    w = sim_world.make_world(scenario, 0)
    x, y, yaw = w.start_pose
    z = float(w.height_at(np.array([[x, y]]))[0])
    r = sim_render.render_stereo(w, cam, pose_2d(x, y, yaw, z) @ camera_mount(height, pitch))
    params = Params()
    pc = disparity_to_points(pair_disparity(r.left, r.right, cam, params), cam, params.stereo)
    # the true depth within the stereo's own depth range (like for like: beyond it lies ground the
    # stereo never returns, since simulator version 2 beyond the world's edge too)
    v = np.isfinite(r.depth) & (r.depth >= params.stereo.min_range_m) & (r.depth <= params.stereo.max_range_m)
    rr, cc = np.nonzero(v)
    Z = r.depth[v].astype(float)
    true_pts = np.column_stack([(cc - cam.cx) * Z / cam.fx, (rr - cam.cy) * Z / cam.fy, Z])
    return pc.xyz, true_pts


@pytest.mark.parametrize("scenario,height,pitch", [("hidden_goal", 0.5, 20.0), ("passage", 0.5, 20.0)])
def test_rendered_pair_recovers_mount(scenario, height, pitch):
    pts, _ = _render_points(scenario, height, pitch)
    est = estimate_mount(pts)
    assert est is not None
    assert abs(est.height_m - height) < 0.02
    assert abs(est.pitch_down_deg - pitch) < 1.0


def test_rendered_rough_field_matches_true_depth_plane():
    # the rough field tilts ~1 deg ahead of the start: compare with the plane of the TRUE depth
    pts, true_pts = _render_points("field", 0.5, 20.0)
    est, ref = estimate_mount(pts), estimate_mount(true_pts)
    assert abs(est.height_m - ref.height_m) < 0.01
    assert abs(est.pitch_down_deg - ref.pitch_down_deg) < 0.5
    assert abs(est.height_m - 0.5) < 0.02
