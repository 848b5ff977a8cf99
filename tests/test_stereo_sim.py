"""pipeline.stereo on a simulated rover pair: disparity against the renderer's true disparity, points on the terrain."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.params import StereoParams
from pipeline.stereo import compute_disparity, disparity_to_points, raw_disparity
from pipeline.types import CameraModel, camera_mount, pose_2d, transform_points

render = pytest.importorskip("pipeline.sim.render")
world_mod = pytest.importorskip("pipeline.sim.world")

# the rover camera of the project (CONTRACTS.md example; pipeline.sim.recordings.DEFAULT_CAMERA is alike)
CAM = CameraModel(640, 480, 450.0, 450.0, 319.5, 239.5, 0.12)
P = StereoParams()


@pytest.fixture(scope="module")
def field_pair():
    w = world_mod.make_world("field", seed=1)
    x, y, yaw = w.start_pose
    T = pose_2d(x, y, yaw, float(w.height_at(np.array([[x, y]]))[0])) @ camera_mount(0.5, 20.0)
    rs = render.render_stereo(w, CAM, T, rng=np.random.default_rng(5), noise=True)
    return w, T, rs


def test_sim_disparity_against_truth(field_pair):
    _, _, rs = field_pair
    gt = rs.disparity
    has = np.isfinite(gt)
    res = compute_disparity(rs.left, rs.right, P)   # rover defaults: no max_disparity
    m = res.valid & has
    err = np.abs(res.disparity[m] - gt[m])
    assert (err > 2).mean() < 0.005
    assert (err > 1).mean() < 0.02
    assert 1 - m.sum() / has.sum() < 0.15
    # the sky (no true disparity) stays empty: no phantom points above the horizon
    assert (res.valid & ~has).sum() < 0.002 * (~has).sum()
    plain = raw_disparity(rs.left, rs.right, P, pad=False)
    mp = np.isfinite(plain) & has
    assert (np.abs(plain[mp] - gt[mp]) > 2).mean() > 2 * (err > 2).mean()
    assert np.isfinite(plain[~has]).sum() > 10 * max(1, (res.valid & ~has).sum())


def test_sim_points_lie_on_the_terrain(field_pair):
    w, T, rs = field_pair
    res = compute_disparity(rs.left, rs.right, P)
    pts = disparity_to_points(res, CAM, P)
    assert len(pts) > 20000
    pw = transform_points(T, pts.xyz)
    dz = np.abs(pw[:, 2] - w.height_at(pw[:, :2]))
    assert np.median(dz) < 0.01
    assert np.percentile(dz, 90) < 0.03
    # the variance model is honest: most points are within 3 sigma of the true depth (Z along the ray)
    true_z = rs.depth[pts.uv[:, 1], pts.uv[:, 0]]
    ok = np.isfinite(true_z)
    assert np.mean(np.abs(pts.xyz[ok, 2] - true_z[ok]) <= 3 * np.sqrt(pts.depth_var[ok])) > 0.9


def test_the_advised_search_range_recovers_the_near_ground_of_a_wide_baseline():
    """B = 0.30 m: the near ground's true disparity (up to ~225 px) lies beyond the default 128 px search;
    those pixels get (almost) no value, silently.  search_range_warnings says so, and the range it
    advises gives many of them their true disparity and none a wrong one."""
    import re
    from dataclasses import replace

    from pipeline.stereo import search_range_warnings
    cam = replace(CAM, baseline_m=0.30)
    mount = camera_mount(0.5, 20.0)
    w = world_mod.make_world("field", seed=1)
    x, y, yaw = w.start_pose
    T = pose_2d(x, y, yaw, float(w.ground_at(np.array([[x, y]]))[0])) @ mount
    rs = render.render_stereo(w, cam, T, rng=np.random.default_rng(5), noise=True)
    (msg,) = search_range_warnings(cam, mount, P)
    need = int(re.search(r"num_disparities >= (\d+)", msg).group(1))
    gt = rs.disparity
    kept = np.isfinite(gt) & (rs.depth >= P.min_range_m) & (rs.depth <= P.max_range_m)
    near = kept & (gt > P.min_disparity + P.num_disparities - 1)
    assert near.mean() > 0.2                                # a third of the image: the near ground
    assert np.nanmax(gt[kept]) <= P.min_disparity + need - 1   # the advice covers the ground in view
    before = compute_disparity(rs.left, rs.right, P).disparity
    after = compute_disparity(rs.left, rs.right, replace(P, num_disparities=need)).disparity
    assert np.isfinite(before[near]).mean() < 0.01          # measured 0.2 %, nearly all > 3 px wrong
    # measured 36 %: a quarter of these pixels' matches lie left of the right image, and the wide
    # baseline's strong foreshortening of the near ground defeats the matcher on half the others
    assert (np.abs(after[near] - gt[near]) <= 1.0).mean() > 0.3
    has = near & np.isfinite(after)
    assert (np.abs(after[has] - gt[has]) > 3.0).mean() < 0.01


def test_advice_beyond_the_largest_search_range_says_what_can_be_done_instead():
    """A camera whose near ground needs 703 px was told "set stereo.num_disparities >= 703", which the
    parameters refuse (at most 512): the advice is the depth the largest range reaches."""
    import math
    import re
    from dataclasses import replace

    from pipeline.stereo import search_range_warnings
    cam = CameraModel(2496, 1872, 1755.0, 1755.0, 1247.5, 935.5, 0.12)       # the default camera at 3.9x
    mount = camera_mount(0.5, 20.0)
    (msg,) = search_range_warnings(cam, mount, P)      # the ground needs 357 px, every depth 703
    assert "set stereo.num_disparities >= 357" in msg and "512 px, the most it can be, reaches 0.41 m" in msg, msg
    cam = replace(cam, baseline_m=0.30)                # the ground itself needs more than 512 px
    (msg,) = search_range_warnings(cam, mount, P)
    assert "beyond the 512 px it can be" in msg and "num_disparities >= 889," in msg, msg
    assert "set stereo.num_disparities >=" not in msg, msg                     # (no value it can be)
    z = float(re.search(r"set stereo.num_disparities = 512 and stereo.min_range_m >= ([0-9.]+) m", msg).group(1))
    assert z == pytest.approx(1755.0 * 0.30 / 511, abs=0.006)
    fixed = replace(P, num_disparities=512, min_range_m=math.ceil(z * 100) / 100)
    assert search_range_warnings(cam, mount, fixed) == []                     # the advice, followed, is enough
