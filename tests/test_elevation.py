"""Known-answer tests of pipeline.elevation: fusion, gating, occlusion, veridicity, growth, mesh."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from pipeline.elevation import (ElevationMap, ElevationMapper, MapHistory, elevation_mesh, mesh_file_bytes,
                                reduce_cells)
from pipeline.errors import InputError
from pipeline.grid import GridGeometry
from pipeline.params import ElevationParams
from pipeline.types import CameraModel, camera_mount, invert, pose_2d, transform_points

CAM = CameraModel(640, 480, 450.0, 450.0, 319.5, 239.5, 0.12)
MOUNT = camera_mount(0.5, 20.0)
SIGMA_D = 0.3


@dataclass(frozen=True)
class Cloud:
    xyz: np.ndarray
    depth_var: np.ndarray
    confidence: np.ndarray
    uv: np.ndarray


def cast(T_world_camera, boxes=(), stride=4, max_range=6.0, rng=None, sigma_d=SIGMA_D, bias_m=0.0):
    """Ray-cast a flat ground z=0 plus axis-aligned boxes; return a noisy stereo-like Cloud.

    boxes: (xmin, xmax, ymin, ymax, zmax) each, standing on the ground.  Depth noise is
    the stereo model sigma_Z = Z^2 / (fx B) sigma_d along the ray; ``bias_m`` adds a
    constant to every world height (an outlier frame).
    """
    T = np.asarray(T_world_camera, dtype=np.float64)
    u, v = np.meshgrid(np.arange(0, CAM.width, stride), np.arange(0, CAM.height, stride))
    u, v = u.ravel(), v.ravel()
    rc = np.column_stack([(u - CAM.cx) / CAM.fx, (v - CAM.cy) / CAM.fy, np.ones(u.size)])
    rw = rc @ T[:3, :3].T
    o = T[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(rw[:, 2] < 0, -o[2] / rw[:, 2], np.inf)  # ground hit, in units of Z
        for (x0, x1, y0, y1, z1) in boxes:
            lo = np.array([x0, y0, -1.0])
            hi = np.array([x1, y1, z1])
            ta = (lo - o) / rw
            tb = (hi - o) / rw
            tmin = np.nanmax(np.minimum(ta, tb), axis=1)
            tmax = np.nanmin(np.maximum(ta, tb), axis=1)
            hit = (tmax >= tmin) & (tmin > 0)
            s = np.where(hit & (tmin < s), tmin, s)
    keep = np.isfinite(s) & (s < max_range)
    Z = s[keep]
    rc = rc[keep]
    rng = rng if rng is not None else np.random.default_rng(0)
    sz = Z ** 2 / (CAM.fx * CAM.baseline_m) * sigma_d
    Zn = Z + rng.normal(0.0, 1.0, Z.size) * sz
    xyz = rc * Zn[:, None]
    if bias_m:
        pw = transform_points(T, xyz)
        pw[:, 2] += bias_m
        xyz = transform_points(invert(T), pw)
    n = Z.size
    return Cloud(xyz.astype(np.float32), (sz ** 2).astype(np.float32), np.ones(n, np.float32),
                 np.column_stack([u[keep], v[keep]]).astype(np.int32))


def cam_pose(x, y, yaw=0.0):
    return pose_2d(x, y, yaw) @ MOUNT


def cell_value(emap: ElevationMap, layer: str, x: float, y: float) -> float:
    i, j = emap.geometry.world_to_index([x, y])
    assert emap.geometry.contains(i, j), (x, y)
    return float(getattr(emap, layer)[i, j])


def region(emap: ElevationMap, layer: str, x0, x1, y0, y1) -> np.ndarray:
    X, Y = emap.geometry.cell_centers()
    m = (X > x0) & (X < x1) & (Y > y0) & (Y < y1)
    return getattr(emap, layer)[m]


# ---------------------------------------------------------------- transform
def test_world_transform_lands_points_in_known_cells():
    p = ElevationParams(resolution_m=0.1, tile_cells=8)
    m = ElevationMapper(p)
    T = cam_pose(2.0, -1.0, np.pi / 2)        # camera at (2, -1), looking along +y
    world = np.array([[2.05, 1.05, 0.30],      # cell j=20, i=10
                      [-0.35, 0.25, -0.10],    # cell j=-4, i=2
                      [2.05, 1.05, 0.30]])
    xyz = transform_points(invert(T), world).astype(np.float32)
    m.integrate(Cloud(xyz, np.full(3, 1e-6, np.float32), np.ones(3, np.float32), np.zeros((3, 2), np.int32)),
                T, frame_index=0)
    e = m.snapshot()
    assert e.geometry.origin_xy == pytest.approx((-0.4, 0.2))
    assert e.geometry.shape == (9, 25)          # rows i=2..10, cols j=-4..20
    assert e.height[10 - 2, 20 + 4] == pytest.approx(0.30, abs=1e-5)
    assert e.height[2 - 2, -4 + 4] == pytest.approx(-0.10, abs=1e-5)
    assert np.count_nonzero(e.known) == 2
    # origin is a multiple of the resolution from world (0, 0)
    assert np.allclose(np.array(e.geometry.origin_xy) / 0.1, np.round(np.array(e.geometry.origin_xy) / 0.1))


def test_height_variance_follows_the_ray():
    """A point straight below a downward camera has var_z = depth_var + floor^2; a horizontal
    ray has var_z = slope^2 * depth_var + floor^2."""
    from pipeline.elevation import point_height_variance
    R_down = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])   # optical z -> world -z
    xyz = np.array([[0.0, 0.0, 2.0], [1.0, 0.0, 2.0]], np.float32)
    dv = np.array([0.01, 0.01], np.float32)
    v = point_height_variance(xyz, dv, R_down, 0.005, 0.3)
    assert v[0] == pytest.approx(0.01 + 0.005 ** 2, rel=1e-5)
    # oblique ray (x/z = 0.5): R r_c = (0.5, 0, -1) -> 0.01 * (1 + 0.09 * 0.25)
    assert v[1] == pytest.approx(0.01 * (1 + 0.09 * 0.25) + 0.005 ** 2, rel=1e-5)
    R_fwd = camera_mount(0.5, 0.0)[:3, :3]                            # level camera
    v = point_height_variance(np.array([[0.0, 0.0, 3.0]], np.float32), dv[:1], R_fwd, 0.005, 0.3)
    assert v[0] == pytest.approx(0.09 * 0.01 + 0.005 ** 2, rel=1e-5)


# ---------------------------------------------------------------- fusion
def test_flat_plane_converges_and_variance_shrinks():
    m = ElevationMapper(ElevationParams())
    rng = np.random.default_rng(1)
    errs, vars_ = [], []
    for k in range(6):
        T = cam_pose(0.1 * k, 0.05 * ((-1) ** k))
        m.integrate(cast(T, rng=rng, sigma_d=1.0, stride=2), T, frame_index=k)
        e = m.snapshot()
        if k == 0:
            X, Y = e.geometry.cell_centers()
            sel = (X > 1.5) & (X < 2.5) & (np.abs(Y) < 0.5) & e.known
            assert sel.sum() > 0.95 * np.count_nonzero((X > 1.5) & (X < 2.5) & (np.abs(Y) < 0.5))
            xy = np.column_stack([X[sel], Y[sel]])
        i, j = e.geometry.world_to_index(xy)
        h, var = e.height[i, j], e.variance[i, j]
        assert np.isfinite(h).all()
        errs.append(np.sqrt(np.mean(h ** 2)))
        vars_.append(np.median(var))
    assert errs[-1] < 0.6 * errs[0]
    assert errs[-1] < 0.01
    assert all(b < a for a, b in zip(vars_, vars_[1:]))
    assert vars_[-1] < vars_[0] / 4


def test_occluded_region_stays_unknown():
    box = (2.0, 2.3, -0.3, 0.3, 0.5)
    m = ElevationMapper(ElevationParams())
    T = cam_pose(0.0, 0.0)
    m.integrate(cast(T, boxes=[box], stride=2), T, frame_index=0)
    e = m.snapshot()
    # shadow: the ray from the camera (0.5 m high) over the 0.5 m box top never comes down
    shadow = region(e, "height", 2.45, 3.5, -0.15, 0.15)
    assert shadow.size > 0 and np.isnan(shadow).all()
    sides = region(e, "height", 2.45, 3.5, 0.6, 0.9)
    assert np.isfinite(sides).mean() > 0.9 and np.nanmax(np.abs(sides)) < 0.05
    front = region(e, "height", 1.2, 1.9, -0.2, 0.2)
    assert np.isfinite(front).all()


def test_rock_top_is_not_averaged_away():
    box = (2.0, 2.3, -0.15, 0.15, 0.3)
    m = ElevationMapper(ElevationParams())
    rng = np.random.default_rng(2)
    for k in range(4):
        T = cam_pose(0.1 * k, 0.0)
        m.integrate(cast(T, boxes=[box], stride=2, rng=rng), T, frame_index=k)
    e = m.snapshot()
    top = region(e, "height", 2.0, 2.3, -0.15, 0.15)   # every cell touching the box
    assert np.isfinite(top).mean() > 0.9
    assert np.nanmin(top) > 0.22                          # edge cells keep the upper surface
    inner = region(e, "height", 2.05, 2.25, -0.1, 0.1)
    assert np.nanmedian(inner) == pytest.approx(0.3, abs=0.02)
    ground = region(e, "height", 1.0, 1.8, -0.5, 0.5)
    assert np.nanmax(np.abs(ground)) < 0.05


def test_outlier_frame_does_not_corrupt_good_cells():
    m = ElevationMapper(ElevationParams())
    rng = np.random.default_rng(3)
    for k in range(5):
        T = cam_pose(0.1 * k, 0.0)
        m.integrate(cast(T, rng=rng), T, frame_index=k)
    before = m.snapshot()
    T = cam_pose(0.5, 0.0)
    st = m.integrate(cast(T, rng=rng, bias_m=0.4), T, frame_index=5)   # whole frame 0.4 m too high
    assert st["n_inconsistent"] > 0.9 * st["n_cells"] - st["n_new"]
    after = m.snapshot()
    h0 = region(before, "height", 1.0, 2.5, -0.5, 0.5)
    h1 = region(after, "height", 1.0, 2.5, -0.5, 0.5)
    assert np.nanmax(np.abs(h1 - h0)) < 1e-6
    v0 = region(before, "veridicity", 1.0, 2.5, -0.5, 0.5)
    v1 = region(after, "veridicity", 1.0, 2.5, -0.5, 0.5)
    assert np.all(v1 <= v0 + 1e-6) and np.nanmean(v1) < np.nanmean(v0)   # disagreement lowers trust


def test_repeated_taller_surface_wins():
    """A cell first mapped as ground that then shows a consistent 0.3 m surface (an obstacle
    placed or seen only now) switches to the taller surface after switch_frames frames."""
    p = ElevationParams(resolution_m=0.1, tile_cells=8, switch_frames=2)
    m = ElevationMapper(p)
    T = cam_pose(0.0, 0.0)
    target = np.array([[2.05, 0.05, 0.0]])

    def one(z, k):
        w = target.copy()
        w[0, 2] = z
        xyz = transform_points(invert(T), w).astype(np.float32)
        return m.integrate(Cloud(xyz, np.full(1, 1e-4, np.float32), np.ones(1, np.float32),
                                 np.zeros((1, 2), np.int32)), T, frame_index=k)

    for k in range(4):
        one(0.0, k)
    one(0.3, 4)
    assert cell_value(m.snapshot(), "height", 2.05, 0.05) == pytest.approx(0.0, abs=1e-4)
    st = one(0.3, 5)
    assert st["n_switched"] == 1
    assert cell_value(m.snapshot(), "height", 2.05, 0.05) == pytest.approx(0.3, abs=1e-3)


def test_veridicity_far_grazing_single_view_below_near_repeated_views():
    m_far = ElevationMapper(ElevationParams())
    m_near = ElevationMapper(ElevationParams())
    rng = np.random.default_rng(4)
    # cell at x = 5.5: seen once from 5.5 m (grazing, ~5 deg)
    T = cam_pose(0.0, 0.0)
    m_far.integrate(cast(T, rng=rng), T, frame_index=0)
    for k in range(4):  # same cell seen from ~1.5 m by moving cameras
        T = cam_pose(3.7 + 0.1 * k, 0.02 * k)
        m_near.integrate(cast(T, rng=rng), T, frame_index=k)
    ef, en = m_far.snapshot(), m_near.snapshot()
    X, Y = ef.geometry.cell_centers()
    sel = (X > 5.3) & (X < 5.7) & (np.abs(Y) < 0.3) & ef.known
    assert sel.sum() >= 5
    xy = np.column_stack([X[sel], Y[sel]])
    i, j = en.geometry.world_to_index(xy)
    v_far = ef.veridicity[sel]
    v_near = en.veridicity[i, j]
    assert np.all(np.isfinite(v_near))
    assert v_far.max() < 0.2
    assert np.median(v_near) > 0.6
    assert np.all(v_far < v_near)
    assert v_far.min() >= 0.0 and v_near.max() <= 1.0


def test_frames_from_the_same_viewpoint_are_not_independent():
    p = ElevationParams()
    m = ElevationMapper(p)
    rng = np.random.default_rng(5)
    T = cam_pose(0.0, 0.0)
    for k in range(4):
        m.integrate(cast(T, rng=rng), T, frame_index=k)
    e1 = m.snapshot()
    m2 = ElevationMapper(p)
    for k in range(4):
        T = cam_pose(0.1 * k, 0.0)
        m2.integrate(cast(T, rng=rng), T, frame_index=k)
    e2 = m2.snapshot()
    assert cell_value(e1, "n_frames", 1.525, 0.025) == 4
    assert cell_value(e1, "veridicity", 1.525, 0.025) < 0.5 * cell_value(e2, "veridicity", 1.525, 0.025)



# ------------------------------------------ one patch seen from straight above (known answers)
_DOWN = np.diag([1.0, -1.0, -1.0])       # camera z (optical axis) pointing down -z of the world


def _patch_pose(x: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = _DOWN
    T[:3, 3] = (x, 0.0, 2.0)
    return T


def _patch(T: np.ndarray, z: float = 0.0, res: float = 0.1) -> Cloud:
    """16 points at height ``z`` on a 4 x 4 lattice inside map cell [0, 0] (edge ``res``), in the camera
    frame of pose ``T``, each with depth variance 1e-4 m^2."""
    o = (np.arange(4) + 0.5) / 4 * res
    X, Y = np.meshgrid(o, o)
    pw = np.column_stack([X.ravel(), Y.ravel(), np.full(16, z)])
    pc = (pw - T[:3, 3]) @ T[:3, :3]
    return Cloud(pc.astype(np.float32), np.full(16, 1e-4, np.float32), np.ones(16, np.float32),
                 np.zeros((16, 2), np.int32))


def _patch_mapper(**kw) -> ElevationMapper:
    return ElevationMapper(ElevationParams(resolution_m=0.1, free_space_carving=False, **kw))


def test_a_frame_integrated_again_is_not_fused_twice():
    """The same frame's data fused twice would halve the variance and raise the trust it earned once."""
    T = _patch_pose(0.05)
    once = _patch_mapper()
    once.integrate(_patch(T), T, frame_index=7)
    again = _patch_mapper()
    for _ in range(3):
        again.integrate(_patch(T), T, frame_index=7)
    a, b = once.snapshot(), again.snapshot()
    for layer in ("height", "variance", "veridicity", "n_frames"):
        assert getattr(b, layer)[0, 0] == getattr(a, layer)[0, 0], layer
    # also with another frame in between (A, B, A fused A twice: veridicity 0.64 -> 0.97)
    T2 = _patch_pose(0.15)
    ab, aba = _patch_mapper(), _patch_mapper()
    for m, order in ((ab, (7, 8)), (aba, (7, 8, 7, 8))):
        for k in order:
            st = m.integrate(_patch(T if k == 7 else T2), T if k == 7 else T2, frame_index=k)
    assert st["n_cells"] == 0 and st["n_fused"] == 0           # the repeat fused nothing
    a, b = ab.snapshot(), aba.snapshot()
    for layer in ("height", "variance", "veridicity", "n_frames"):
        assert getattr(b, layer)[0, 0] == getattr(a, layer)[0, 0], layer
    assert a.n_frames[0, 0] == 2


@pytest.mark.parametrize("indices, n", [((2 ** 24 + 1, 2 ** 24 + 1), 1), ((1_700_000_000_123,) * 2, 1),
                                        ((2 ** 24 + 1, 2 ** 24), 2), ((-5, 2 ** 61), 2)])
def test_frame_indices_beyond_float32_precision_are_told_apart(indices, n):
    """Timestamps as frame indices: the float32 pool held the index itself, exact only below 2**24."""
    m = _patch_mapper()
    for idx in indices:
        T = _patch_pose(0.05)
        m.integrate(_patch(T), T, frame_index=idx)
    assert m.snapshot().n_frames[0, 0] == n


def test_a_map_refuses_more_integrations_than_its_counters_hold(monkeypatch):
    import pipeline.elevation as elevation
    monkeypatch.setattr(elevation, "MAX_INTEGRATIONS", 3)
    m = _patch_mapper()
    T = _patch_pose(0.05)
    for k in range(3):
        m.integrate(_patch(T), T, frame_index=k)
    with pytest.raises(InputError, match="start a new map"):
        m.integrate(_patch(T), T, frame_index=3)


def test_a_rejected_frame_is_not_the_viewpoint_a_later_one_must_move_from():
    """A at x = 0 counts; X at 0.10 m sees only another cell; an outlier frame B at 0.13 m (a repeat of X's
    viewpoint, 0.03 m from it) is rejected by the gate; C at 0.16 m agrees with A, is a new viewpoint of
    the drive (0.06 m from X) and 0.16 m (> independent_move_m 0.05) from A, the last frame that counted
    for the cell: two independent views, the rejected frame adding one disagreement and nothing else.
    (Before the drive's viewpoints were kept, B at 0.10 m and C at 0.12 m tested that B did not become the
    cell's reference; now C repeats B's viewpoint whatever the cell made of B, and counts for no cell.)"""
    def run(with_outlier: bool) -> float:
        m = _patch_mapper()
        T = _patch_pose(0.0)
        m.integrate(_patch(T), T, frame_index=0)
        T = _patch_pose(0.10)
        other = _patch(T)
        other = Cloud((other.xyz + (T[:3, :3].T @ (0.0, 0.5, 0.0))).astype(np.float32), other.depth_var,
                      other.confidence, other.uv)
        m.integrate(other, T, frame_index=1)            # (cell [5, 0]: 0.5 m along world y)
        if with_outlier:
            T = _patch_pose(0.13)
            st = m.integrate(_patch(T, z=1.0), T, frame_index=2)
            assert st["n_inconsistent"] == 1
        T = _patch_pose(0.16)
        m.integrate(_patch(T), T, frame_index=3)
        e = m.snapshot()
        assert np.count_nonzero(np.isfinite(e.height)) == 2
        i, j = e.geometry.world_to_index((0.05, 0.05))
        return float(e.veridicity[int(i), int(j)])
    # veridicity = (n_indep / A) * g2 / (g2 + var) * n_agree / (n_agree + n_disagree): the rejected frame
    # adds one disagreement (2 / 3), nothing else
    assert run(True) / run(False) == pytest.approx(2.0 / 3.0, rel=1e-3)


def test_a_rejected_measurement_keeps_the_variance_the_estimate_aged_by_moving():
    """A cell's variance grows with the distance driven since its last update (motion_var_per_m);
    a measurement the gate rejects must not reset that (it made the cell look 30 times surer)."""
    def variance_after_1m(rejected: bool) -> float:
        m = _patch_mapper(motion_var_per_m=1e-3)
        T = _patch_pose(0.0)
        m.integrate(_patch(T), T, frame_index=0)
        T = _patch_pose(1.0)
        if rejected:
            m.integrate(_patch(T, z=1.0), T, frame_index=1)
        else:                      # the same drive, the cell not measured
            far = Cloud(np.array([[4.0, -4.0, 2.0]], np.float32), np.full(1, 1e-4, np.float32),
                        np.ones(1, np.float32), np.zeros((1, 2), np.int32))
            m.integrate(far, T, frame_index=1)
        return float(m.snapshot().variance[0, 0])
    assert variance_after_1m(False) > 1e-3
    assert variance_after_1m(True) == pytest.approx(variance_after_1m(False), rel=1e-6)




def _stated_after(xs_zs) -> tuple[float, float]:
    """(height, stated variance) of cell [0, 0] after patches at camera x positions / heights ``xs_zs``."""
    m = _patch_mapper(motion_var_per_m=0.0)
    for k, (x, z) in enumerate(xs_zs):
        T = _patch_pose(x)
        m.integrate(_patch(T, z=z), T, frame_index=k)
    e = m.snapshot()
    return float(e.height[0, 0]), float(e.variance[0, 0])


def test_the_stated_variance_shrinks_only_with_independent_viewpoints():
    """Frames whose camera neither moved ``independent_move_m`` (0.05 m) nor turned since the last that
    counted share its errors: they can make the cell no surer than one such frame.  The same pair fused
    ten times under new indices cut the stated sigma 3.1x with the error unchanged (QA)."""
    _, R = _stated_after([(0.05, 0.0)])                          # one measurement's variance
    # the same viewpoint five times (fresh noise): the stated variance stays R; the height is still the mean
    zs = (0.0, 0.004, -0.002, 0.006, -0.003)
    h, v = _stated_after([(0.05, z) for z in zs])
    assert v == pytest.approx(R, rel=1e-6)
    assert h == pytest.approx(np.mean(np.float32(zs)), abs=1e-6)
    # three independent viewpoints 0.1 m apart: the Kalman variance of their measurements (each R_k
    # slightly different: the rays slant), 1 / sum(1 / R_k)
    xs = (0.05, 0.15, 0.25)
    Rk = [_stated_after([(x, 0.0)])[1] for x in xs]
    h, v = _stated_after(list(zip(xs, zs)))
    assert v == pytest.approx(1.0 / sum(1.0 / r for r in Rk), rel=1e-5)
    assert h == pytest.approx(np.mean(np.float32(zs[:3])), abs=1e-5)
    # two independent, then three from the second's viewpoint (within 0.05 m of it): theirs stays, the
    # later ones no surer (their own R, ~R, is larger)
    h, v = _stated_after([(0.05, zs[0]), (0.15, zs[1]), (0.16, zs[2]), (0.17, zs[3]), (0.18, zs[4])])
    assert v == pytest.approx(1.0 / (1.0 / Rk[0] + 1.0 / Rk[1]), rel=1e-5)
    assert h == pytest.approx(np.mean(np.float32(zs)), abs=1e-5)
    # veridicity follows the stated variance: standing still earns none of the moving drive's trust
    m1, m5 = _patch_mapper(), _patch_mapper()
    T = _patch_pose(0.05)
    m1.integrate(_patch(T), T, frame_index=0)
    for k in range(5):
        m5.integrate(_patch(T), T, frame_index=k)
    assert m5.snapshot().veridicity[0, 0] == pytest.approx(m1.snapshot().veridicity[0, 0], rel=1e-6)


def test_shuttling_between_two_viewpoints_counts_them_twice_not_every_visit():
    """A camera back where an earlier frame was new (within 0.05 m, 3 deg) repeats that view and its
    errors however long it was away; shuttling between two viewpoints 0.1 m apart cut the stated variance
    with every visit (review).  Known answers: two viewpoints' Kalman variance, and a veridicity of 2/3 of
    the most (agree_frames = 3); a third place counts again."""
    xs = (0.05, 0.15)
    Rk = [_stated_after([(x, 0.0)])[1] for x in xs]
    zs = (0.0, 0.004, -0.002, 0.006, -0.003, 0.001, 0.002, -0.001)
    h, v = _stated_after([(xs[k % 2], z) for k, z in enumerate(zs)])
    assert v == pytest.approx(1.0 / (1.0 / Rk[0] + 1.0 / Rk[1]), rel=1e-5)
    assert h == pytest.approx(np.mean(np.float32(zs)), abs=1e-5)        # the height is still the mean
    m = _patch_mapper(motion_var_per_m=0.0)
    for k, z in enumerate(zs):
        T = _patch_pose(xs[k % 2] + 0.002 * (k // 2))                   # (not quite the same spot)
        m.integrate(_patch(T, z=z), T, frame_index=k)
    assert int(m._pool[3].reshape(-1)[0]) == 2                          # independent frames
    T = _patch_pose(0.30)
    m.integrate(_patch(T), T, frame_index=100)
    assert int(m._pool[3].reshape(-1)[0]) == 3
    # a frame that measured nothing (an unreadable pair fused as no points) keeps no viewpoint: the next
    # frame from there still counts (review)
    m = _patch_mapper(motion_var_per_m=0.0)
    T = _patch_pose(0.05)
    m.integrate(_patch(T), T, frame_index=0)
    T = _patch_pose(0.15)
    empty = Cloud(np.zeros((0, 3), np.float32), np.zeros(0, np.float32), np.zeros(0, np.float32),
                  np.zeros((0, 2), np.int32))
    m.integrate(empty, T, frame_index=1)
    m.integrate(_patch(T), T, frame_index=2)
    assert int(m._pool[3].reshape(-1)[0]) == 2
    # the drive's count (the app's veridicity bound) follows the same rule
    from pipeline.elevation import viewpoint_counts
    cams = [_patch_pose(xs[k % 2]) for k in range(8)] + [_patch_pose(0.30)]
    assert viewpoint_counts(cams, ElevationParams()).tolist() == [1, 2, 2, 2, 2, 2, 2, 2, 3]
    # a look repeated from the same spot (turning 0, 5, 10 deg twice) counts its three headings once
    from pipeline.elevation import Viewpoints

    def yawed(deg):
        c, s_ = np.cos(np.radians(deg)), np.sin(np.radians(deg))
        return np.array([c, s_, 0.0])
    views = Viewpoints(ElevationParams())
    assert [views.add((1.0, 2.0, 0.5), yawed(d)) for d in (0, 5, 10, 0, 5, 10, 15)] == [True] * 3 + [False] * 3 + [True]
    # far from the origin (UTM) the cube hash finds the neighbour across a cube's face
    views = Viewpoints(ElevationParams())
    assert views.add((452000.0499, 5411000.0, 0.5), yawed(0)) and not views.add((452000.0501, 5411000.0, 0.5), yawed(1))


@dataclass(frozen=True)
class ViewCloud(Cloud):
    top_edge_y_per_z: float | None = None


#: a camera looking along world +x, level: x_c = -y_w, y_c = -z_w (down), z_c = x_w
_LEVEL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def _ground_strip(T, x0, x1, top, step=0.01):
    """Ground points z = 0 over x in [x0, x1), |y| < 0.1, in the camera frame of ``T`` (depth variance 1e-6)."""
    X, Y = np.meshgrid(np.arange(x0, x1, step) + step / 2, np.arange(-0.1, 0.1, step) + step / 2)
    pw = np.column_stack([X.ravel(), Y.ravel(), np.zeros(X.size)])
    pc = ((pw - T[:3, 3]) @ T[:3, :3]).astype(np.float32)
    n = pc.shape[0]
    return ViewCloud(pc, np.full(n, 1e-6, np.float32), np.ones(n, np.float32), np.zeros((n, 2), np.int32), top)


def test_ground_seen_only_at_the_top_edge_of_the_view_confirms_nothing():
    """A point whose view ends less than view_margin_m above it (the rays of the image's top edge pass that
    close over it) cannot rule out a surface rising just beyond it: a long lens saw only the bottom of a
    rock's face at the top of its image and mapped its flank as flat, well-measured ground (QA).  Known
    answers, a level camera 1 m up whose top edge looks down at y/z = 0.2 (the plane of those rays passes
    1 - 0.2 D above the ground at range D): ground at 4.75-4.85 m (clearance 0.03-0.07 m from three
    viewpoints) is known, at its true height, with veridicity 0; ground at 3.0-3.1 m (clearance >= 0.38 m)
    from the same frames is good; a fourth frame from nearer counts the far strip once; 0 = off."""
    def run(margin, top=0.2, near=False):
        m = ElevationMapper(ElevationParams(resolution_m=0.05, free_space_carving=False,
                                            view_margin_m=margin, motion_var_per_m=0.0))
        xs = [0.0, 0.06, 0.12] + ([1.5] if near else [])
        for k, x in enumerate(xs):
            T = np.eye(4)
            T[:3, :3] = _LEVEL
            T[:3, 3] = (x, 0.0, 1.0)
            c = _ground_strip(T, 4.75, 4.85, top)
            c2 = _ground_strip(T, 3.0, 3.1, top)
            both = ViewCloud(np.concatenate([c.xyz, c2.xyz]), np.concatenate([c.depth_var, c2.depth_var]),
                             np.concatenate([c.confidence, c2.confidence]), np.concatenate([c.uv, c2.uv]), top)
            st = m.integrate(both, T, frame_index=k)
        e = m.snapshot()
        g = e.geometry

        def cells(x0, x1):
            j = np.floor((np.array([x0, x1 - 1e-6]) - g.origin_xy[0]) / g.resolution_m).astype(int)
            i = np.floor((np.array([-0.1, 0.1 - 1e-6]) - g.origin_xy[1]) / g.resolution_m).astype(int)
            return (slice(i[0], i[1] + 1), slice(j[0], j[1] + 1))
        return e, cells(4.75, 4.85), cells(3.0, 3.1), st

    e, far, near_, st = run(0.10)
    assert np.all(np.isfinite(e.height[far])) and np.allclose(e.height[far], 0.0, atol=1e-3)
    assert np.all(e.veridicity[far] == 0.0)
    assert np.all(e.veridicity[near_] > 0.5)
    assert st["n_capped"] == e.height[far].size                  # the far cells, each frame
    e_off, far_off, near_off, st_off = run(0.0)
    assert np.allclose(e_off.veridicity[far_off], e_off.veridicity[near_off], atol=0.02)   # off: both good
    assert np.all(e_off.veridicity[far_off] > 0.5) and st_off["n_capped"] == 0
    assert np.array_equal(run(0.10, top=None)[0].veridicity, e_off.veridicity, equal_nan=True)  # no image
    # from 1.5 m the far strip is 3.3 m away, with 0.33 m of view above it: it counts once (of 3)
    e4, far4, near4, _ = run(0.10, near=True)
    assert np.allclose(e4.veridicity[far4], e_off.veridicity[far_off] / 3, rtol=0.05)
    assert np.all(e4.veridicity[near4] > e.veridicity[near_])
    # a top edge looking up (y/z = -0.5): its plane passes far above the points, nothing is capped
    assert run(0.10, top=-0.5)[0].veridicity[far].min() > 0.5


def test_the_view_margin_holds_on_every_fusion_path():
    """The flags follow the points through the subsample of a frame beyond max_points_per_frame and the
    sparse reduction of a frame spread over many cells (review: either path losing them silently turned
    the rule off), and a competing hypothesis that wins by capped frames starts with no counted view."""
    T = np.eye(4)
    T[:3, :3] = _LEVEL
    T[:3, 3] = (0.0, 0.0, 1.0)
    far = _ground_strip(T, 4.75, 4.85, 0.2, step=0.002)                 # 5000 points, all capped
    # subsample: 1000 of them fused, still every cell capped
    m = ElevationMapper(ElevationParams(resolution_m=0.05, free_space_carving=False, max_points_per_frame=1000))
    st = m.integrate(far, T, frame_index=0)
    assert st["n_points"] < far.xyz.shape[0] and st["n_capped"] == st["n_cells"] > 0
    assert np.nanmax(m.snapshot().veridicity) == 0.0
    # sparse: the same strip and a point 200 m away (a box of 4000 x 20 cells: keys sorted, not a dense box)
    lone = ViewCloud(np.array([[0.0, 1.0 - 0.2 * 200.0 + 1e-3, 200.0]], np.float32), np.full(1, 1e-6, np.float32),
                     np.ones(1, np.float32), np.zeros((1, 2), np.int32), 0.2)
    both = ViewCloud(np.concatenate([far.xyz, lone.xyz]), np.concatenate([far.depth_var, lone.depth_var]),
                     np.concatenate([far.confidence, lone.confidence]), np.concatenate([far.uv, lone.uv]), 0.2)
    m = ElevationMapper(ElevationParams(resolution_m=0.05, free_space_carving=False))
    st = m.integrate(both, T, frame_index=0)
    assert st["n_cells"] == 9 and st["n_capped"] == 9                   # 8 strip cells + the lone point's
    # a switch by frames that did not see above the cell: the strip first seen from 3 m (0.34 m of view
    # above it) at z = 0, then twice 0.3 m higher from the far, capped places: the taller hypothesis wins
    # (switch_frames = 2) but confirms nothing, so the cell's veridicity is 0, not that of one view
    m = ElevationMapper(ElevationParams(resolution_m=0.05, free_space_carving=False, motion_var_per_m=0.0))
    T2 = T.copy()
    T2[0, 3] = 3.0
    m.integrate(_ground_strip(T2, 4.75, 4.85, 0.2, step=0.01), T2, frame_index=0)
    e = m.snapshot()
    k = np.isfinite(e.height)
    assert np.all(e.veridicity[k] > 0.3)                               # one counted view
    for n, x in enumerate((0.0, 0.06)):
        Tf = T.copy()
        Tf[0, 3] = x
        c = _ground_strip(Tf, 4.75, 4.85, 0.2, step=0.01)
        st = m.integrate(ViewCloud(c.xyz - np.float32([0.0, 0.3, 0.0]), c.depth_var, c.confidence, c.uv, 0.2),
                         Tf, frame_index=1 + n)
        assert st["n_capped"] == k.sum()
    e = m.snapshot()
    assert st["n_switched"] == k.sum() and np.allclose(e.height[k], 0.3, atol=1e-3)
    assert np.all(e.veridicity[k] == 0.0)


def test_the_stated_variance_is_never_below_the_fusion_s_own_through_rejections_and_switches():
    """Random drives over one patch: standing still, moving, outliers the gate rejects, a taller surface that
    wins (a switch), motion aging.  The stated variance is finite and at least the fusion's P (review)."""
    from pipeline.elevation import _P, _PS
    rng = np.random.default_rng(11)
    switched = rejected = 0
    for trial in range(40):
        m = _patch_mapper(motion_var_per_m=float(rng.choice([0.0, 1e-3])), switch_frames=2)
        x, z = 0.05, 0.0
        for k in range(12):
            x += float(rng.choice([0.0, 0.0, 0.01, 0.1]))
            if rng.random() < 0.15:
                z = float(rng.choice([0.3, -0.3]))             # a new surface (or an outlier, if alone)
            T = _patch_pose(x)
            st = m.integrate(_patch(T, z=z + float(rng.normal(0, 0.002))), T, frame_index=k)
            switched += st["n_switched"]
            rejected += st["n_inconsistent"]
            pool = m._pool.reshape(m._pool.shape[0], -1)
            known = np.isfinite(pool[_P])
            assert np.isfinite(pool[_PS][known]).all()
            assert (pool[_PS][known] >= pool[_P][known] * (1 - 1e-6)).all(), (trial, k)
    assert switched > 0 and rejected > 0                       # both branches ran


def test_the_sorted_neighbour_search_equals_the_dense_kernel():
    """Including bins in the first and last columns and rows (a neighbour across a row's end is none)."""
    from pipeline import _fusion_kernels as k
    from pipeline.elevation import _neighbour_step_sorted
    rng = np.random.default_rng(4)
    for trial in range(300):
        h, w = int(rng.integers(1, 12)), int(rng.integers(1, 12))
        m = int(rng.integers(1, h * w + 1))
        bins = np.sort(rng.choice(h * w, m, replace=False)).astype(np.int64)
        if trial % 3 == 0:      # whole first and last columns: a wrap-around would pair them
            edge = np.concatenate([np.arange(h) * w, np.arange(h) * w + w - 1])
            bins = np.unique(np.concatenate([bins, edge])).astype(np.int64)
        z = rng.normal(size=bins.shape[0])
        np.testing.assert_array_equal(_neighbour_step_sorted(bins, z, h, w), k.neighbour_step(bins, z, h, w))


def test_a_frame_reduced_over_its_sorted_cells_gives_the_map_of_its_dense_box(monkeypatch):
    """A frame spread over a large area is reduced over its sorted cell keys (its cost follows its points,
    not its extent): the same map as the dense box, the steep-relief variance of a box's edges included."""
    import pipeline.elevation as elevation
    rng = np.random.default_rng(11)
    frames = [(cam_pose(0.2 * k, 0.1 * k, 0.1 * k), k) for k in range(3)]
    clouds = [cast(T, boxes=[(1.5, 1.9, -0.3, 0.2, 0.25)], stride=3, rng=rng) for T, _ in frames]
    maps = []
    for dense in (True, False):
        monkeypatch.setattr(elevation, "_use_dense_box", lambda cells, n, dense=dense: dense)
        m = ElevationMapper(ElevationParams())
        for (T, k), c in zip(frames, clouds):
            m.integrate(c, T, frame_index=k)
        maps.append(m.snapshot())
    assert maps[0].known.sum() > 1000
    for layer in ("height", "variance", "veridicity", "n_frames"):
        np.testing.assert_array_equal(getattr(maps[1], layer), getattr(maps[0], layer), err_msg=layer)


# ---------------------------------------------------------------- growth
def test_map_grows_beyond_initial_bounds_with_tiles():
    p = ElevationParams(tile_cells=16)
    m = ElevationMapper(p)
    rng = np.random.default_rng(6)
    T = cam_pose(0.0, 0.0)
    m.integrate(cast(T, stride=8, rng=rng), T, frame_index=0)
    e0 = m.snapshot()
    tiles0 = m.n_tiles
    T = cam_pose(-20.0, 15.0, np.pi)            # far away, looking towards -x
    m.integrate(cast(T, stride=8, rng=rng), T, frame_index=1)
    e1 = m.snapshot()
    x0, x1, y0, y1 = e1.geometry.extent
    assert x0 < -25 and y1 > 15 and x1 > 5
    assert e1.geometry.extent[1] >= e0.geometry.extent[1] - 1e-9
    # memory follows the area seen, not the bounding box
    assert m.n_tiles <= 2 * tiles0 + 4
    box_tiles = (e1.geometry.rows / 16 + 1) * (e1.geometry.cols / 16 + 1)
    assert m.n_tiles < 0.3 * box_tiles
    # first frame's cells are intact in the grown map
    assert cell_value(e1, "height", 2.0, 0.0) == pytest.approx(cell_value(e0, "height", 2.0, 0.0))
    # the gap between the two views is unknown, not interpolated
    assert np.isnan(region(e1, "height", -12, -8, 5, 10)).all()


def _same_map(a: ElevationMap, b: ElevationMap) -> bool:
    return a.geometry == b.geometry and all(
        np.array_equal(getattr(a, n), getattr(b, n), equal_nan=True)
        for n in ("height", "variance", "veridicity", "n_frames"))


@pytest.mark.parametrize("tile_cells,checkpoint", [(9, 32), (12, 2), (16, 3), (20, 32), (64, 1)])
def test_history_gives_back_every_frames_map_exactly(tile_cells, checkpoint, monkeypatch):
    # blocks of 3, 6, 8 and 5 cells (the tile's largest divisor up to 8); a full table every 1-32 frames
    # (the changes of the frames since applied to it); frames that turn, jump to new tiles, see
    # nothing, and revisit cells (whose variances then age with the odometer)
    monkeypatch.setattr(MapHistory, "CHECKPOINT", checkpoint)
    m = ElevationMapper(ElevationParams(tile_cells=tile_cells))
    hist = MapHistory(m)
    rng = np.random.default_rng(11)
    poses = [cam_pose(0.0, 0.0), cam_pose(0.3, 0.1, 0.2), None, cam_pose(-6.0, 4.0, np.pi),
             cam_pose(0.6, 0.0, -0.3), cam_pose(0.6, 0.0, -0.3)]
    want = []
    for k, T in enumerate(poses):
        if T is None:     # a frame with no points
            T = cam_pose(0.5, 0.0)
            cloud = Cloud(np.zeros((0, 3), np.float32), np.zeros(0, np.float32), np.zeros(0, np.float32),
                          np.zeros((0, 2), np.int32))
        else:
            cloud = cast(T, boxes=[(2.0, 2.4, -0.3, 0.3, 0.25)], stride=8, rng=rng)
        m.integrate(cloud, T, frame_index=k)
        hist.record(m)
        want.append(m.snapshot())
    assert len(hist) == len(poses)
    for k in (5, 0, 3, 2, 1, 4, -1, -4):
        assert _same_map(hist.snapshot(k), want[k]), k
    with pytest.raises(IndexError):
        hist.snapshot(len(poses))
    assert _same_map(want[2], want[1]) is False     # the empty frame still moved the odometer ...
    assert np.array_equal(want[2].height, want[1].height, equal_nan=True)   # ... but changed no height


def test_history_memory_follows_the_cells_each_frame_touched_not_the_map_area():
    # a 24 m diagonal drive: the map's box grows with every frame, a frame sees a few square metres
    m = ElevationMapper(ElevationParams(tile_cells=64))
    hist = MapHistory(m)
    rng = np.random.default_rng(12)
    dense, at = 0, {}
    for k in range(120):
        T = cam_pose(0.14 * k, 0.14 * k, np.pi / 4)
        m.integrate(cast(T, stride=16, max_range=3.0, rng=rng), T, frame_index=k)
        hist.record(m)
        e = m.snapshot()
        dense += 4 * e.height.nbytes            # what a dense snapshot per frame held (4 float32 layers)
        at[k + 1] = hist.nbytes
    assert at[120] < 0.2 * dense
    # a constant cost per frame: the last 40 frames cost about what 40 earlier ones did
    assert (at[120] - at[80]) < 1.5 * (at[60] - at[20])
    assert _same_map(hist.snapshot(7), hist.snapshot(7))


def test_empty_and_bad_input():
    m = ElevationMapper()
    e = m.snapshot()
    assert e.geometry.shape == (0, 0)
    with pytest.raises(InputError):
        m.integrate(Cloud(np.zeros((2, 3), np.float32), np.zeros(2, np.float32), np.ones(2, np.float32),
                          np.zeros((2, 2), np.int32)), np.ones((4, 4)), frame_index=0)
    with pytest.raises(InputError):
        m.integrate(object(), np.eye(4), frame_index=0)
    one = Cloud(np.array([[0, 0, 2]], np.float32), np.full(1, 1e-4, np.float32), np.ones(1, np.float32),
                np.zeros((1, 2), np.int32))
    for bad in ("a", 2.5, True, None, float("nan"), 1e300, 2 ** 70):   # not a whole number the fusion holds
        with pytest.raises(InputError, match="frame_index"):
            m.integrate(one, np.eye(4), frame_index=bad)
    assert m.frames_integrated == 0 and m.snapshot().geometry.shape == (0, 0)   # nothing fused by them
    # NaN points and points behind the camera are dropped, not fused
    xyz = np.array([[np.nan, 0, 1], [0, 0, -1], [0, 0, 2]], np.float32)
    st = m.integrate(Cloud(xyz, np.full(3, 1e-4, np.float32), np.ones(3, np.float32), np.zeros((3, 2), np.int32)),
                     np.eye(4), frame_index=0)
    assert st["n_points"] == 1 and st["n_cells"] == 1


# ---------------------------------------------------------------- reduction
def test_reduction_mean_for_one_surface_upper_cluster_for_two():
    rng = np.random.default_rng(7)
    z1 = rng.normal(0.0, 0.005, 100)                                 # one surface
    z2 = np.concatenate([rng.normal(0.0, 0.005, 90), rng.normal(0.3, 0.005, 10)])  # ground + rock top
    z3 = np.concatenate([rng.normal(0.0, 0.005, 99), [1.0]])        # ground + one stray point
    z = np.concatenate([z1, z2, z3]).astype(np.float32)
    key = np.repeat([0, 1, 2], 100)
    var = np.full(300, 0.005 ** 2, np.float32)
    bins, zm, vm, mixed = reduce_cells(key, z, var, 3, independent_points=4, mixed_spread_m=0.03, min_var=1e-6)
    assert list(bins) == [0, 1, 2]
    assert zm[0] == pytest.approx(0.0, abs=0.003) and not mixed[0]
    assert zm[1] == pytest.approx(0.3, abs=0.005) and mixed[1]
    assert zm[2] == pytest.approx(0.0, abs=0.003)
    assert vm[0] == pytest.approx(0.005 ** 2 / 4)


def test_compiled_cell_keys_and_sums_equal_numpy():
    """The per-point kernels against plain numpy: cells by floor (negative and exact-integer
    coordinates included), per-cell counts and inverse-variance sums."""
    from pipeline import _fusion_kernels as k
    rng = np.random.default_rng(3)
    n = 20_000
    dx = rng.uniform(-7.3, 7.3, n).astype(np.float32)
    dy = rng.uniform(-5.0, 9.0, n).astype(np.float32)
    dx[:200] = np.round(dx[:200] * 20) / 20            # points exactly on cell borders
    dy[:200] = -np.arange(200, dtype=np.float32) / 20
    dz = rng.normal(0, 0.2, n).astype(np.float32)
    hv = rng.uniform(1e-6, 1e-3, n).astype(np.float32)
    var = rng.uniform(1e-6, 1e-3, n).astype(np.float32)
    keep = rng.random(n) > 0.2
    capped = (rng.random(n) > 0.7).astype(np.uint8)
    f64 = np.float64
    # cells in float64 (world coordinates may be large: UTM-style poses, where float32 steps by 0.5 m)
    for tx, ty in ((450_000.3, 5_400_000.7), (-3.2, 1.7)):
        tz = 0.5
        key, wz, hv_k, var_k, cap_k, i0, j0, h, w = k.cell_keys(dx, dy, dz, hv, var, capped, keep, tx, ty, tz,
                                                                20.0)
        gi = np.floor((dy[keep].astype(f64) + ty) * 20.0).astype(np.int64)
        gj = np.floor((dx[keep].astype(f64) + tx) * 20.0).astype(np.int64)
        assert (i0, j0, h, w) == (gi.min(), gj.min(), gi.max() - gi.min() + 1, gj.max() - gj.min() + 1)
        assert np.array_equal(key, (gi - i0) * w + (gj - j0))
        assert np.array_equal(wz, (dz[keep].astype(f64) + tz).astype(np.float32))
        assert np.array_equal(var_k, var[keep])
        assert np.array_equal(cap_k, capped[keep])
        assert k.cell_keys(dx, dy, dz, hv, var, capped[:0], keep, tx, ty, tz, 20.0)[4].shape == (0,)
    cnt, sw, swz, swzz, shv, ncap = k.cell_sums(key, wz, var_k, hv_k, cap_k, h * w)
    wgt = 1.0 / var_k.astype(np.float64)
    z64 = wz.astype(np.float64)
    assert np.array_equal(cnt, np.bincount(key, minlength=h * w))
    for got, want in ((sw, wgt), (swz, wgt * z64), (swzz, wgt * z64 * z64), (shv, hv_k.astype(np.float64)),
                      (ncap, cap_k.astype(np.float64))):
        assert np.allclose(got, np.bincount(key, weights=want, minlength=h * w), rtol=1e-12, atol=0)
    # steep-relief gradient: largest step to an occupied 4-neighbour, box edges included (0 if none)
    bins = np.flatnonzero(cnt)
    zb = swz[bins] / sw[bins]
    dense = np.full((h + 2, w + 2), np.nan)
    dense[1:-1, 1:-1].flat[bins] = zb
    c = dense[1:-1, 1:-1]
    want = np.fmax.reduce(np.abs(np.stack([c - dense[:-2, 1:-1], c - dense[2:, 1:-1], c - dense[1:-1, :-2],
                                           c - dense[1:-1, 2:]])), axis=0).flat[bins]
    assert np.array_equal(k.neighbour_step(bins, zb, h, w), np.nan_to_num(want, nan=0.0))


# ---------------------------------------------------------------- files
def test_save_npz_layout(tmp_path):
    m = ElevationMapper()
    T = cam_pose(0.0, 0.0)
    m.integrate(cast(T, stride=8), T, frame_index=0)
    e = m.snapshot()
    e.save_npz(tmp_path / "elevation.npz")
    with np.load(tmp_path / "elevation.npz") as z:
        for k in ("height", "variance", "veridicity"):
            assert z[k].dtype == np.float32 and z[k].shape == e.geometry.shape
        assert z["origin_xy"].dtype == np.float64 and z["origin_xy"].shape == (2,)
        assert float(z["resolution_m"]) == pytest.approx(0.05)
        assert np.array_equal(np.isnan(z["height"]), np.isnan(z["veridicity"]))
        # every float layer NaN on unknown cells (CONTRACTS.md), the optional n_frames too (it held 0)
        assert z["n_frames"].dtype == np.float32
        assert np.array_equal(np.isnan(z["height"]), np.isnan(z["n_frames"]))
        assert (z["n_frames"][np.isfinite(z["height"])] >= 1).all()
    e2 = ElevationMap.load_npz(tmp_path / "elevation.npz")
    assert e2.geometry == e.geometry
    np.testing.assert_array_equal(e2.height, e.height)
    np.testing.assert_array_equal(e2.n_frames, e.n_frames)      # (0 on unknown cells again in memory)
    with pytest.raises(InputError):
        ElevationMap.load_npz(tmp_path / "missing.npz")


def test_mesh_faces_only_between_known_cells(tmp_path):
    import trimesh
    h = np.array([[0.0, 0.1, 0.2],
                  [0.0, np.nan, 0.2],
                  [0.0, 0.1, 0.2]], np.float32)
    g = GridGeometry((1.0, 2.0), 0.5, (3, 3))
    e = ElevationMap(g, h, np.zeros_like(h), np.ones_like(h))
    mesh = elevation_mesh(e)
    assert len(mesh.vertices) == 8
    assert len(mesh.faces) == 4                 # each of the four 2x2 blocks has 3 known cells
    assert np.allclose(mesh.vertices.min(axis=0), [1.25, 2.25, 0.0])
    assert np.all(mesh.face_normals[:, 2] > 0)  # wound counter-clockwise seen from above
    h2 = np.zeros((3, 4), np.float32)
    h2[:, 2] = np.nan                           # an unknown column splits the surface
    e2 = ElevationMap(GridGeometry((0, 0), 1.0, (3, 4)), h2, h2.copy(), h2.copy())
    mesh2 = elevation_mesh(e2, vertex_colors=np.full((3, 4, 3), 200, np.uint8))
    assert len(mesh2.faces) == 4                # the 2x2 blocks of cols 0-1 only
    assert mesh2.vertices[mesh2.faces][:, :, 0].max() <= 1.5
    for ext in ("ply", "glb"):
        path = tmp_path / f"m.{ext}"
        mesh2.export(path)
        back = trimesh.load(path, force="mesh", process=False)
        assert len(back.faces) == 4 and len(back.vertices) == 9
        assert np.allclose(np.sort(back.vertices[:, 0]), np.sort(mesh2.vertices[:, 0]), atol=1e-6)


def _mesh_height_at(mesh, xy):
    """Height of a mesh (seen from above) at points xy (N, 2); NaN where no face covers a point."""
    tri = mesh.vertices[mesh.faces]                                   # (F, 3, 3)
    a, b, c = tri[:, 0, :2], tri[:, 1, :2], tri[:, 2, :2]
    v0, v1 = b - a, c - a
    den = v0[:, 0] * v1[:, 1] - v0[:, 1] * v1[:, 0]                   # (F,)
    p = xy[:, None, :] - a[None]                                      # (N, F, 2)
    u = (p[..., 0] * v1[:, 1] - p[..., 1] * v1[:, 0]) / den
    v = (v0[:, 0] * p[..., 1] - v0[:, 1] * p[..., 0]) / den
    inside = (u >= -1e-9) & (v >= -1e-9) & (u + v <= 1 + 1e-9)
    z = tri[:, 0, 2] + u * (tri[:, 1, 2] - tri[:, 0, 2]) + v * (tri[:, 2, 2] - tri[:, 0, 2])
    out = np.full(len(xy), np.nan)
    hit = inside.any(axis=1)
    out[hit] = z[hit, inside[hit].argmax(axis=1)]
    return out


def test_simplified_mesh_stays_within_its_error_and_covers_the_same_ground():
    """Merging flat blocks: far fewer faces on a tilted plane with a rock and an unknown hole, every
    known cell centre within max_error_m of the surface drawn, the same area covered, no face over an
    unknown cell, and cells of different labels never merged."""
    n = 33
    g = GridGeometry((0.0, 0.0), 0.05, (n, n))
    X, Y = g.cell_centers()
    h = (0.1 * X + 0.05 * Y).astype(np.float32)                       # a tilted plane
    rock = (X - 0.6) ** 2 + (Y - 0.9) ** 2 < 0.1 ** 2
    h[rock] += 0.15 * np.cos(np.hypot(X - 0.6, Y - 0.9)[rock] / 0.1 * np.pi / 2).astype(np.float32)
    h[np.random.default_rng(1).random((n, n)) < 0.002] += 0.01        # a few 1 cm bumps
    h[20:24, 5:9] = np.nan                                            # an unknown hole
    e = ElevationMap(g, h, np.zeros_like(h), np.ones_like(h))
    full = elevation_mesh(e)
    tol = 0.005
    simp = elevation_mesh(e, max_error_m=tol)
    assert len(simp.faces) < 0.3 * len(full.faces)
    assert np.all(simp.face_normals[:, 2] > 0)
    known = np.isfinite(h)
    xy = np.column_stack([X[known], Y[known]])
    z_full, z_simp = _mesh_height_at(full, xy), _mesh_height_at(simp, xy)
    drawn = np.isfinite(z_full)
    assert np.array_equal(np.isfinite(z_simp), drawn)                 # the same cells covered
    assert np.abs(z_simp[drawn] - h[known][drawn]).max() <= tol + 1e-6
    assert simp.area_faces.sum() == pytest.approx(full.area_faces.sum(), rel=0.02)

    def ground_area(m):                                               # area seen from above
        t = m.vertices[m.faces][:, :, :2]
        u, w = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
        return 0.5 * np.abs(u[:, 0] * w[:, 1] - u[:, 1] * w[:, 0]).sum()
    assert ground_area(simp) == pytest.approx(ground_area(full), rel=1e-9)
    hole = np.column_stack([X[20:24, 5:9].ravel(), Y[20:24, 5:9].ravel()])
    assert np.isnan(_mesh_height_at(simp, hole)).all()
    assert simp.vertices[:, 2].max() == pytest.approx(np.nanmax(h))   # the rock's top is kept
    # labels: a class boundary through the flat part splits the blocks on it
    labels = (X > 0.8).astype(np.int8)
    lab = elevation_mesh(e, max_error_m=tol, labels=labels)
    tri = lab.vertices[lab.faces]
    big = np.ptp(tri[:, :, 0], axis=1) > 0.05 + 1e-9                 # faces of merged blocks
    assert big.any()
    side = tri[big, :, 0] > 0.8
    assert (side.all(axis=1) | ~side.any(axis=1)).all()               # each on one side of the boundary
    assert len(simp.faces) < len(lab.faces) < len(full.faces)
    # a saddle: every block's corners are twisted, so the two triangles leave the surface at the centre
    i, j = np.mgrid[0:17, 0:17].astype(np.float64)
    hs = ((i - 8) * (j - 8) * 2.5e-4).astype(np.float32)       # corners +-1.6 cm, bilinear: twist only
    es = ElevationMap(GridGeometry((0.0, 0.0), 0.05, hs.shape), hs, np.zeros_like(hs), np.ones_like(hs))
    ms = elevation_mesh(es, max_error_m=0.01)
    Xs, Ys = es.geometry.cell_centers()
    zs = _mesh_height_at(ms, np.column_stack([Xs.ravel(), Ys.ravel()]))
    assert np.isfinite(zs).all() and np.abs(zs - hs.ravel()).max() <= 0.01 + 1e-6
    assert len(ms.faces) < len(elevation_mesh(es).faces)
    with pytest.raises(ValueError):
        elevation_mesh(e, max_error_m=tol, labels=labels[:-1])
    with pytest.raises(ValueError):
        elevation_mesh(e, max_error_m=tol, max_block=12)


def test_steep_relief_raises_measurement_variance():
    """Cells at a box's edge (a one-cell step of 0.3 m) carry far more variance than flat ground at the
    same range: a point that lands one cell off there is off by the whole step."""
    box = (2.0, 2.3, -0.15, 0.15, 0.3)
    m = ElevationMapper(ElevationParams())
    T = cam_pose(0.0, 0.0)
    m.integrate(cast(T, boxes=[box], stride=2, rng=np.random.default_rng(8)), T, frame_index=0)
    e = m.snapshot()
    edge = region(e, "variance", 1.95, 2.05, -0.1, 0.1)            # the row of cells across the front face
    flat = region(e, "variance", 1.95, 2.05, 0.5, 0.7)              # same range, open ground
    assert np.isfinite(edge).all() and np.isfinite(flat).all()
    assert np.median(edge) > 10 * np.median(flat)
    # away from the step the inflation vanishes: the box top's interior is as certain as the ground
    inner = region(e, "variance", 2.1, 2.2, -0.05, 0.05)
    assert np.median(inner) < 3 * np.median(flat)


def test_wall_face_points_pushed_in_front_of_it_are_carved():
    """A 0.8 m wall seen from 3 m (depth sigma ~5 cm, one cell): without free-space carving the face's
    points pushed forward by depth noise raise the ground cells in front of it to ~0.7 m; with it the
    cells more than a sigma in front stay at ground height and known, and the cell holding the face
    keeps the wall (the points pushed behind the face do not carve it)."""
    from dataclasses import replace
    wall = (3.02, 3.22, -1.0, 1.0, 0.8)            # face inside the cell row x in [3.00, 3.05)
    T = cam_pose(0.0, 0.0)
    maps = {}
    for carve in (False, True):
        m = ElevationMapper(replace(ElevationParams(), free_space_carving=carve))
        st = m.integrate(cast(T, boxes=[wall], stride=1, rng=np.random.default_rng(9)), T, frame_index=0)
        maps[carve] = (m.snapshot(), st)
    e0, _ = maps[False]
    e1, st = maps[True]
    assert st["n_carved"] > 0
    front0 = region(e0, "height", 2.85, 2.95, -0.5, 0.5)
    assert np.nanmedian(front0) > 0.3               # the failure this guards against
    front = region(e1, "height", 2.85, 2.95, -0.5, 0.5)
    assert front.size >= 40 and np.isfinite(front).all()   # no holes
    assert np.nanmax(np.abs(front)) < 0.05
    assert np.isfinite(region(e1, "height", 2.95, 3.0, -0.5, 0.5)).all()
    face = region(e1, "height", 3.0, 3.05, -0.5, 0.5)
    assert np.isfinite(face).all() and np.nanmedian(face) > 0.5
    ground = region(e1, "height", 1.0, 2.8, -0.5, 0.5)
    assert np.isfinite(ground).mean() > 0.99 and np.nanmax(np.abs(ground)) < 0.05


def test_points_pushed_behind_a_face_are_dropped_ground_seen_over_a_rock_is_kept():
    """Depth noise also pushes a face's points *behind* it, into cells whose true top no ray sees (a
    wall taller than the camera): their rays would have been stopped by the face, so the points are
    dropped and those cells stay unknown instead of holding face heights.  The ground behind a low rock
    that the rays pass over is visible and is kept; the rock's shadow stays unknown."""
    from dataclasses import replace
    wall = (3.02, 3.30, -1.0, -0.3, 1.0)           # taller than the camera (0.5 m): its top is never seen
    rock = (2.0, 2.2, 0.3, 0.9, 0.15)              # rays over its far edge reach the ground from x = 3.14 m
    T = cam_pose(0.0, 0.0)
    maps = {}
    for reach in (0, 3):
        m = ElevationMapper(replace(ElevationParams(), carve_occluded_reach_cells=reach))
        m.integrate(cast(T, boxes=[wall, rock], stride=1, rng=np.random.default_rng(4)), T, frame_index=0)
        maps[reach] = m.snapshot()
    e0, e1 = maps[0], maps[3]
    inside0 = region(e0, "height", 3.1, 3.3, -0.9, -0.4)
    assert np.isfinite(inside0).mean() > 0.3 and np.nanmax(inside0) < 0.95   # the failure this guards against
    inside = region(e1, "height", 3.1, 3.3, -0.9, -0.4)
    assert np.isfinite(inside).mean() < 0.6 * np.isfinite(inside0).mean()
    assert np.nanmin(inside0) < 0.3 and np.nanmin(inside) > 0.5   # what is left: the upper face, pushed behind
    face = region(e1, "height", 3.0, 3.05, -0.9, -0.4)
    assert np.isfinite(face).all() and np.nanmedian(face) > 0.5
    behind_rock = region(e1, "height", 3.3, 4.0, 0.4, 0.8)
    assert behind_rock.size > 100 and np.isfinite(behind_rock).mean() > 0.95
    assert np.nanmax(np.abs(behind_rock)) < 0.05
    assert np.isfinite(region(e1, "height", 3.3, 4.0, 0.4, 0.8)).sum() >= \
        np.isfinite(region(e0, "height", 3.3, 4.0, 0.4, 0.8)).sum() - 2
    shadow = region(e1, "height", 2.3, 3.0, 0.4, 0.8)
    assert np.isfinite(shadow).mean() < 0.1
    ground = region(e1, "height", 1.0, 1.9, -0.5, 0.5)
    assert np.isfinite(ground).mean() > 0.99 and np.nanmax(np.abs(ground)) < 0.05


@pytest.mark.parametrize("origin", [(0.0, 0.0), (452000.05, 5411000.0)])
def test_mesh_files_keep_world_coordinates_to_float64_far_from_the_origin(origin):
    """trimesh writes float32 vertices: at UTM coordinates they were 0.25 m apart and 81 % of a map's faces
    came out upside down (QA).  The PLY holds doubles; the GLB local float32 vertices plus an exact node
    translation."""
    import io

    import trimesh
    g = GridGeometry(origin, 0.05, (30, 40))
    X, Y = g.cell_centers()
    h = (0.2 * np.sin(X - origin[0]) + 0.1 * (Y - origin[1])).astype(np.float32)
    h[10:14, 5:9] = np.nan                                        # a hole: no face may span it
    known = np.isfinite(h)
    em = ElevationMap(g, h, np.where(known, 1e-4, np.nan).astype(np.float32),
                      np.where(known, 1.0, np.nan).astype(np.float32))
    mesh = elevation_mesh(em)
    mesh.visual.vertex_colors = np.tile(np.array([[10, 200, 30, 255]], np.uint8), (len(mesh.vertices), 1))
    ply = trimesh.load(io.BytesIO(mesh_file_bytes(mesh, "ply")), file_type="ply", process=False)
    np.testing.assert_array_equal(ply.vertices, mesh.vertices)       # exact, doubles
    np.testing.assert_array_equal(ply.faces, mesh.faces)
    np.testing.assert_array_equal(ply.visual.vertex_colors[:, :3], [[10, 200, 30]] * len(mesh.vertices))
    assert (ply.face_normals[:, 2] > 0).all()
    glb = trimesh.load(io.BytesIO(mesh_file_bytes(mesh, "glb")), file_type="glb", force="mesh", process=False)
    w = np.column_stack([glb.vertices[:, 0], -glb.vertices[:, 2], glb.vertices[:, 1]])   # glTF (x, z, -y) -> world
    order = np.lexsort(mesh.vertices.T)
    np.testing.assert_allclose(w[np.lexsort(w.T)], mesh.vertices[order], atol=1e-5, rtol=0)
    assert len(glb.faces) == len(mesh.faces)
    with pytest.raises(ValueError, match="ply' or 'glb"):
        mesh_file_bytes(mesh, "stl")


def test_a_frame_that_did_not_see_above_a_cell_cannot_overwrite_its_uncertain_estimate():
    """passage seed 21 (random goals): a cell of the corridor's entrance measured twice from 3.9 m away
    (sigma 0.3 m) took 0.81 m from the sky beside a wall's edge at the top of a third frame's image (the
    matcher's window carried the wall's disparity into the sky): the wide prior let it in as "consistent"
    and the Kalman gain of 0.96 made it the estimate, sure to 0.06 m.  Later independent frames that saw the
    ground there were rejected (a lower hypothesis needs 2 * switch_frames), the corridor stayed blocked and
    the rover toured 31.8 m.  Known answers: ground at 4.75-4.85 m, seen from afar with a wide variance by
    two frames that saw above it; a third frame whose view's top edge passes 0.09 m over its points (below
    view_margin_m = 0.1) measures it 0.7 m higher: the estimate stays the ground's, and two nearer frames
    of the ground then make the cells good.  A taller surface such frames keep seeing still wins after
    switch_frames = 2 of them, and one that agrees with the estimate refines it."""
    def mapper():
        return ElevationMapper(ElevationParams(resolution_m=0.05, free_space_carving=False, view_margin_m=0.1,
                                               motion_var_per_m=0.0, switch_frames=2))

    def frame(m, k, x, z=0.0, depth_var=1e-6, top=-0.5):
        T = np.eye(4)
        T[:3, :3] = _LEVEL
        T[:3, 3] = (x, 0.0, 1.0)
        c = _ground_strip(T, 4.75, 4.85, top)
        xyz = c.xyz - np.float32([0.0, z, 0.0])           # (camera y is down: z metres higher)
        return m.integrate(ViewCloud(xyz, np.full(len(xyz), depth_var, np.float32), c.confidence, c.uv, top),
                           T, frame_index=k)

    def cells(m):
        e = m.snapshot()
        k = np.isfinite(e.height)
        return e.height[k], e.variance[k], e.veridicity[k]

    m = mapper()
    for k, x in enumerate((0.0, 0.3)):
        frame(m, k, x, depth_var=4.0)                       # from afar: sigma of the heights ~0.2-0.3 m
    h, var, _ = cells(m)
    assert np.allclose(h, 0.0, atol=0.05) and var.min() > 0.02
    st = frame(m, 2, 0.6, z=0.7, top=0.05)                 # the top edge's rays pass 0.09 m over z = 0.7
    assert st["n_capped"] == len(h) and st["n_inconsistent"] == len(h)
    h, _, _ = cells(m)
    assert np.allclose(h, 0.0, atol=0.05)                  # (was 0.7 m, sure to a few centimetres)
    for k, x in enumerate((2.0, 2.3)):
        frame(m, 3 + k, x)                                  # nearer, the ground, with room above it
    h, var, ver = cells(m)
    assert np.allclose(h, 0.0, atol=0.005) and ver.min() > 0.5

    # a taller surface seen by two such frames wins (switch_frames = 2): an obstacle is not lost
    m = mapper()
    for k, x in enumerate((0.0, 0.3)):
        frame(m, k, x, depth_var=4.0)
    for k, x in enumerate((0.6, 0.7)):
        st = frame(m, 2 + k, x, z=0.7, top=0.05)
    h, _, ver = cells(m)
    assert st["n_switched"] == len(h) and np.allclose(h, 0.7, atol=0.005) and np.all(ver == 0.0)

    # a capped frame that agrees with the estimate within its own gate is fused: it refines the height
    m = mapper()
    for k, x in enumerate((0.0, 0.3)):
        frame(m, k, x, z=0.015, depth_var=4.0)
    before, _, _ = cells(m)
    st = frame(m, 2, 0.6, z=0.0, top=0.22)                 # the top edge's rays pass 0.08 m over the ground
    after, _, _ = cells(m)
    assert st["n_capped"] == len(after) and st["n_inconsistent"] == 0
    assert np.abs(after).max() < 0.005 < 0.01 < np.abs(before).min()
