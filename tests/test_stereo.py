"""Known-answer tests of pipeline.stereo: shifted textures, planes, depth steps, Middlebury accuracy."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest

from pipeline.errors import InputError
from pipeline.params import StereoParams
from pipeline.stereo import (DisparityResult, compute_disparity, disparity_to_points, raw_disparity)
from pipeline.types import CameraModel


def texture(h, w, seed=0, sigma=1.0):
    """uint8 (h, w) random texture with a correlation length of about a pixel."""
    rng = np.random.default_rng(seed)
    t = cv2.GaussianBlur(rng.random((h, w)).astype(np.float32), (0, 0), sigma)
    t = (t - t.min()) / (t.max() - t.min())
    return (t * 255).astype(np.uint8)


def shifted_pair(d, h=120, w=200, seed=0):
    """A pair whose left image is the right one shifted right by d px: true disparity d everywhere."""
    tex = texture(h, w + d, seed)
    return np.ascontiguousarray(tex[:, :w]), np.ascontiguousarray(tex[:, d:d + w])


def step_pair(h=160, w=240, d_fg=30, d_bg=10, box=(40, 120, 80, 170), seed=1):
    """A textured fronto-parallel rectangle (disparity d_fg) in front of a textured wall (d_bg).

    Returns left, right (uint8 (h, w)) and the true left disparity (float32 (h, w)).
    ``box`` = (row0, row1, col0, col1) of the foreground in the left image.
    """
    fg = texture(h, w + 64, seed).astype(np.float32)
    bg = texture(h, w + 64, seed + 1).astype(np.float32)
    r0, r1, c0, c1 = box
    rows, cols = np.mgrid[0:h, 0:w]
    in_box_left = (rows >= r0) & (rows < r1) & (cols >= c0) & (cols < c1)
    left = np.where(in_box_left, fg[rows, cols], bg[rows, cols])
    # right pixel x shows the foreground point at left column x + d_fg if it lies in the box, else the
    # background point at left column x + d_bg
    xf = cols + d_fg
    in_box_right = (rows >= r0) & (rows < r1) & (xf >= c0) & (xf < c1)
    right = np.where(in_box_right, fg[rows, np.minimum(xf, w + 63)], bg[rows, cols + d_bg])
    gt = np.where(in_box_left, d_fg, d_bg).astype(np.float32)
    return left.astype(np.uint8), right.astype(np.uint8), gt


P = StereoParams()


@pytest.mark.parametrize("algorithm,block", [("sgbm", 5), ("bm", 11)])
def test_constant_shift_is_recovered(algorithm, block):
    left, right = shifted_pair(12)
    res = compute_disparity(left, right, replace(P, algorithm=algorithm, block_size=block), max_disparity=31)
    d = res.disparity
    assert d.dtype == np.float32 and d.shape == left.shape
    v = np.isfinite(d)
    assert v.mean() > 0.7
    assert abs(np.median(d[v]) - 12.0) < 0.1
    assert np.mean(np.abs(d[v] - 12.0) <= 0.5) > 0.99



def test_the_largest_uniqueness_ratio_allowed_runs_and_100_is_refused():
    """OpenCV's SGBM (3-way, these settings) dies of a floating-point exception at uniquenessRatio 100,
    which the parameter range allowed: the process ended with exit 136 and no message."""
    from pipeline.params import Params
    left, right = shifted_pair(12)
    res = compute_disparity(left, right, replace(P, uniqueness_ratio=99), max_disparity=31)
    assert res.disparity.shape == left.shape
    with pytest.raises(InputError, match="stereo.uniqueness_ratio: must be at most 99"):
        Params.load(overrides=["stereo.uniqueness_ratio=100"])


def test_max_disparity_is_the_largest_value_returned():
    # a true shift of 20 px with --max-disparity 17 (the matcher searches 0..31): nothing above 17 comes back
    left, right = shifted_pair(20)
    res = compute_disparity(left, right, P, max_disparity=17)
    assert not (res.disparity > 17).any() and (res.confidence[~np.isfinite(res.disparity)] == 0).all()
    assert np.isfinite(compute_disparity(left, right, P, max_disparity=31).disparity).mean() > 0.5


@pytest.mark.parametrize("border_scale", [1, 2])
def test_left_border_is_covered_with_padding(border_scale):
    """Columns left of num_disparities carry values when the true disparity fits inside the image
    (whole pair padded, or the strip matched alone at half horizontal resolution)."""
    left, right = shifted_pair(6, w=160)
    res = compute_disparity(left, right, replace(P, border_scale=border_scale), max_disparity=47)
    strip = res.disparity[:, 10:40]  # x >= d (6): matchable, but inside the 48-column band plain SGBM leaves empty
    assert np.isfinite(strip).mean() > 0.8
    assert np.nanmedian(np.abs(strip - 6.0)) < 0.2
    plain = raw_disparity(left, right, P, max_disparity=47, pad=False)
    assert np.isfinite(plain[:, 10:40]).mean() < 0.05


def test_grey_and_rgb_inputs_agree():
    left, right = shifted_pair(9)
    a = compute_disparity(left, right, P, max_disparity=31).disparity
    rgb = lambda g: np.repeat(g[:, :, None], 3, axis=2)  # noqa: E731
    b = compute_disparity(rgb(left), rgb(right), P, max_disparity=31).disparity
    np.testing.assert_array_equal(np.isnan(a), np.isnan(b))
    np.testing.assert_allclose(a[np.isfinite(a)], b[np.isfinite(b)])


def test_confidence_range_and_zero_where_nan():
    left, right, _ = step_pair()
    res = compute_disparity(left, right, P, max_disparity=47)
    c = res.confidence
    assert c.dtype == np.float32 and c.shape == left.shape
    assert np.all((c >= 0) & (c <= 1))
    assert np.all(c[~np.isfinite(res.disparity)] == 0)
    assert np.all(c[np.isfinite(res.disparity)] > 0)


def test_edge_suppression_removes_false_depths_at_a_step():
    left, right, gt = step_pair()
    r0, r1, c0, c1 = 40, 120, 80, 170
    rows, cols = np.mgrid[0:gt.shape[0], 0:gt.shape[1]]
    # the band of +-8 px around the rectangle's outline
    near = np.zeros(gt.shape, bool)
    near[r0 - 8:r1 + 8, c0 - 8:c1 + 8] = True
    near[r0 + 8:r1 - 8, c0 + 8:c1 - 8] = False
    plain = raw_disparity(left, right, P, max_disparity=47)
    ours = compute_disparity(left, right, P, max_disparity=47).disparity

    def wrong(d):  # pixels near the step that hold a value more than 2 px off
        return np.isfinite(d) & (np.abs(d - gt) > 2) & near

    frac_plain = wrong(plain).sum() / near.sum()
    frac_ours = wrong(ours).sum() / near.sum()
    assert frac_plain > 0.02  # the baseline does fatten the foreground (about 4 % of the band)
    assert frac_ours < 0.3 * frac_plain
    # ... and among the values it keeps, ours is right far more often
    assert wrong(ours).sum() / (np.isfinite(ours) & near).sum() < 0.5 * wrong(plain).sum() / (
        np.isfinite(plain) & near).sum()
    # away from the step, both planes stay measured
    far = ~cv2.dilate(near.astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)
    far[:, :56] = False  # left border: background occluded or outside the right image
    assert np.isfinite(ours[far]).mean() > 0.9
    assert np.mean(np.abs(ours[far & np.isfinite(ours)] - gt[far & np.isfinite(ours)]) <= 1) > 0.99


def test_edge_suppression_off_keeps_more_pixels():
    left, right, _ = step_pair()
    on = compute_disparity(left, right, P, max_disparity=47).disparity
    off = compute_disparity(left, right, replace(P, edge_suppression=False), max_disparity=47).disparity
    assert np.isfinite(off).sum() > np.isfinite(on).sum()


@pytest.mark.parametrize("lr_scale", [1, 2])
def test_right_view_lr_check_rejects_occluded_mismatches(lr_scale):
    """Background pixels just left of the rectangle are not visible in the right image; SGBM leaves most
    of them empty, and the few it gives a (wrong, in-between) value are rejected by a matched right view."""
    left, right, gt = step_pair()
    occl = np.zeros(gt.shape, bool)
    occl[45:115, 62:78] = True  # [c0 - (d_fg - d_bg), c0) minus the edge band, rows inside the box
    p = replace(P, edge_suppression=False, speckle_window_px=0, lr_matcher="bm", lr_scale=lr_scale)
    with_lr = compute_disparity(left, right, p, max_disparity=47).disparity
    without = compute_disparity(left, right, replace(p, lr_check=False), max_disparity=47).disparity
    assert 0.01 < np.isfinite(without[occl]).mean() < 0.05
    # full resolution removes most of them (83 % measured); the half-resolution right view of lr_scale=2
    # is a weaker occlusion test (35 % measured)
    keep = {1: 0.5, 2: 0.8}[lr_scale]
    matchers = ("bm", "same", "photometric") if lr_scale == 1 else ("bm", "same")
    for m in matchers:
        d = compute_disparity(left, right, replace(p, lr_matcher=m), max_disparity=47).disparity
        assert np.isfinite(d[occl]).mean() < keep * np.isfinite(without[occl]).mean()
    assert np.isfinite(with_lr[occl]).mean() < np.isfinite(without[occl]).mean()


def test_photometric_ratio_known_answers():
    """The photometric disagreement of a shifted pair is 0 at the true disparity and about 0.7 (two
    unrelated textures) 3 px off; the outside test marks exactly the pixels mapping left of the image."""
    from pipeline.stereo import _photometric_ratio

    left, right = shifted_pair(12, h=120, w=200)
    inner = np.s_[8:-8, 24:-8]        # windows inside both images
    true = np.full(left.shape, 12.0, np.float32)
    r, outside = _photometric_ratio(left, right, true, 7, 0.0, 0, 32)
    assert float(np.max(r[inner])) < 1e-3
    # x - 12 < -0.5 for x <= 11; x = 12 maps to the right image's column 0
    assert outside[:, :12].all() and not outside[:, 12:].any()
    # a disparity 3 px off compares unrelated texture (correlation length ~1 px)
    r_off, _ = _photometric_ratio(left, right, true + 3, 7, 0.0, 0, 32)
    assert 0.6 < float(np.median(r_off[inner])) < 0.95


@pytest.mark.parametrize("contrast", [1.0, 0.15])
def test_photometric_ratio_under_noise(contrast):
    """Gaussian noise of sigma 4 on both images: at the true disparity the ratio stays below the default
    threshold only because the noise's expected share is taken off, and 3 px off it stays above it -- also
    on a weak texture (contrast 0.15: gradients about twice the noise's), where without the noise's share
    taken off the sum of gradients too two unrelated windows passed."""
    from pipeline.stereo import _photometric_ratio, noise_sigma

    tex = texture(160, 260, seed=4).astype(np.float32)
    tex = 128 + (tex - tex.mean()) * contrast
    rng = np.random.default_rng(3)
    left, right = (np.clip(im + rng.normal(0, 4, im.shape), 0, 255).astype(np.uint8)
                   for im in (tex[:, :240], tex[:, 12:252]))
    inner = np.s_[8:-8, 24:-8]
    true = np.full(left.shape, 12.0, np.float32)
    thr = P.lr_photo_max_ratio
    sig = noise_sigma(left)
    assert 2.5 < sig < 5.0                       # (the estimate reads pure noise ~25 % low)
    r, _ = _photometric_ratio(left, right, true, 7, sig, 0, 32)
    r_raw, _ = _photometric_ratio(left, right, true, 7, 0.0, 0, 32)
    assert np.mean(r[inner] <= thr) > 0.95
    assert float(np.median(r[inner])) < 0.5 * float(np.median(r_raw[inner]))
    r_off, _ = _photometric_ratio(left, right, true + 3, 7, sig, 0, 32)
    assert np.mean(r_off[inner] > thr) > 0.8


def test_photometric_lr_check_keeps_a_slanted_plane():
    """A plane whose disparity changes by 0.25 px per row (a rover's ground) keeps its values: the window
    is compared pixel by pixel, each at its own disparity."""
    h, w = 160, 240
    tex = texture(h, w + 80, seed=5).astype(np.float32)
    rows, cols = np.mgrid[0:h, 0:w].astype(np.float32)
    d = (10.0 + 0.25 * rows).astype(np.float32)
    # right pixel x shows the left pixel x + d: right(x) = tex(x + d) with left(x) = tex(x)
    right = cv2.remap(tex, cols + d, rows, cv2.INTER_LINEAR).astype(np.uint8)
    left = tex[:, :w].astype(np.uint8)
    p = replace(P, lr_matcher="photometric")
    res = compute_disparity(left, right, p, max_disparity=63)
    ref = compute_disparity(left, right, replace(p, lr_check=False), max_disparity=63)
    area = np.s_[10:-10, 70:-10]
    assert np.isfinite(ref.disparity[area]).mean() > 0.95
    assert np.isfinite(res.disparity[area]).mean() > np.isfinite(ref.disparity[area]).mean() - 0.01
    assert np.nanmax(np.abs(res.disparity[area] - d[area])) < 1.0


def _overlap_brute_force(d):
    """float (H, W): (x - d) - min over valid x' > x of (x' - d'), at least 0 (NaN where no disparity)."""
    H, W = d.shape
    xr = np.arange(W)[None, :] - d                      # NaN where no disparity
    over = np.full((H, W), np.nan)
    for x in range(W):                                  # test helper: a loop over columns is fine here
        right = np.where(np.isfinite(xr[:, x + 1:]), xr[:, x + 1:], np.inf)
        right_min = right.min(axis=1) if x + 1 < W else np.full(H, np.inf)
        over[:, x] = np.where(np.isfinite(xr[:, x]), np.maximum(xr[:, x] - right_min, 0.0), np.nan)
    return over


def test_visibility_check_known_answer():
    """A slanted ground (disparity growing downwards and slightly to the right) with a box 25 px nearer;
    the band left of the box holds the ground's disparity, as a matcher extrapolating the background gives
    it, though the right camera sees the box there: exactly that band, the pixels mapping outside the
    right image and nothing else is rejected."""
    from pipeline.stereo import UNCHECKED_LR_CONFIDENCE as C0, _visibility_check

    H, W, tol = 60, 200, 1.0
    rows, cols = np.mgrid[0:H, 0:W]
    d = (8.0 + 0.25 * rows + 0.01 * cols).astype(np.float32)
    box = (rows >= 20) & (rows < 40) & (cols >= 100) & (cols < 140)
    d[box] += 25.0
    d = np.round(d * 16) / 16                           # the matcher's 1/16 px steps
    raw = np.round(d * 16).astype(np.int16)
    valid = np.ones((H, W), bool)
    valid[5, 50:53] = False                             # holes do not matter
    dv = np.where(valid, d, np.nan)
    over = _overlap_brute_force(dv)
    expect_hidden = over > tol
    outside = valid & (cols - d < -0.5)
    v = valid.copy()
    c = _visibility_check(raw, v, tol)
    np.testing.assert_array_equal(v, valid & ~expect_hidden & ~outside)
    # the hidden band: on every box row, the ground pixels within 25 - tol px left of the box (a pixel x
    # there maps to x - d_g, behind the box's left edge 100 - d_g - 25), no more
    band = (rows >= 20) & (rows < 40) & (cols >= 100 - 24) & (cols < 100)
    assert expect_hidden[band].all()
    assert not expect_hidden[~band & ~box].any() and not expect_hidden[box].any()
    assert not v[:, :8].any() and outside[:, :8].all()     # d >= 8: x < 8 maps left of the right image
    # with a margin, the pixels whose footprint would reach beyond the image's left edge go too
    vm = valid.copy()
    _visibility_check(raw, vm, tol, margin_px=3)
    np.testing.assert_array_equal(vm, v & (cols - d >= 2.5))
    np.testing.assert_array_equal(v[~band & ~outside], valid[~band & ~outside])   # the rest all kept
    # confidence: the agreement term of the overlap (no second match confirmed the pixel: at most the term
    # of a pixel a right view could not test), 0 where rejected
    np.testing.assert_allclose(c[v], C0 * np.exp(-0.5 * (over[v] / tol) ** 2), rtol=1e-6)
    assert np.all(c[~v] == 0) and (c[v] == np.float32(C0)).mean() > 0.95
    # an overlap within the tolerance is kept with the agreement term exp(-0.5 (overlap / tol)^2)
    raw2 = np.full((1, 40), 10 * 16, np.int16)
    raw2[0, 21] = 10 * 16 + 8 + 16                      # x' = 21 maps to 21 - 11.5 = 9.5 < 20 - 10 = 10
    v2 = np.ones((1, 40), bool)
    c2 = _visibility_check(raw2, v2, tol)
    assert v2[0, 20] and v2[0, 10:].all()
    np.testing.assert_allclose(c2[0, 20], C0 * np.exp(-0.5 * 0.5 ** 2), rtol=1e-6)
    assert c2[0, 19] == np.float32(C0) and c2[0, 21] == np.float32(C0)   # 19 - 10 = 9 < 9.5: no overlap
    assert not v2[0, :10].any()                         # x - 10 < -0.5: outside the right image
    # beyond the tolerance: rejected
    raw2[0, 21] = 14 * 16                               # 21 - 14 = 7: x = 20, 19 hidden by 3 and 2 px
    v3 = np.ones((1, 40), bool)
    c3 = _visibility_check(raw2, v3, tol)
    assert not v3[0, 19:21].any() and v3[0, 10:19].all() and v3[0, 21:].all()
    np.testing.assert_allclose(c3[0, 18], C0 * np.exp(-0.5), rtol=1e-6)   # 18 - 10 = 8: overlap 1 = tol, kept
    assert c3[0, 17] == np.float32(C0)


def test_occlusion_edges_known_answer():
    """Only a hole with a nearer surface on its right loses band + 1 pixels there."""
    from pipeline.stereo import _occlusion_edges

    d = np.full((4, 120), 10.0)
    valid = np.ones(d.shape, bool)
    valid[:, 40:60] = False
    d[0, 60:] = 30.0            # row 0: the occluded band of a foreground starting at 60
    d[1, :40] = 30.0            # row 1: the nearer surface on the hole's left (its right edge): no occlusion
    # row 2: the same disparity on both sides of the hole (a textureless patch)
    d[3, 60:] = 30.0            # row 3: as row 0, but the hole is wider than max_gap below
    valid[3, 30:40] = False
    raw = np.round(d * 16).astype(np.int16)
    v = valid.copy()
    _occlusion_edges(raw[:3], v[:3], jump_px=2.0, band=2, max_gap=25)
    _occlusion_edges(raw[3:], v[3:], jump_px=2.0, band=2, max_gap=25)
    expect = valid.copy()
    expect[0, 60:63] = False
    np.testing.assert_array_equal(v, expect)


def test_visibility_check_cleans_the_step():
    """On the step pair the cheap check removes the foreground fattened into the occluded band (the edge
    band cannot see it: the band's pixels hold no value to jump from), as well as the StereoBM right view:
    measured 7 wrong values within 8 px of the outline, against 33 with the StereoBM view and 50 without."""
    left, right, gt = step_pair()
    near = np.zeros(gt.shape, bool)
    near[32:128, 72:178] = True
    near[48:112, 88:162] = False

    def wrong(p):
        d = compute_disparity(left, right, p, max_disparity=47).disparity
        # (coverage right of the left border, where the visibility check drops the padding's values)
        return int((np.isfinite(d) & (np.abs(d - gt) > 2) & near).sum()), np.isfinite(d[:, 16:]).mean()

    (vis, cov_vis), (bm, cov_bm) = wrong(replace(P, lr_matcher="visibility")), wrong(replace(P, lr_matcher="bm"))
    none, _ = wrong(replace(P, lr_check=False))
    assert vis <= 10 and bm >= 2 * vis and none >= 4 * vis
    assert cov_vis > cov_bm - 0.01


def test_visibility_lr_check_on_a_shifted_pair():
    """Constant shift d = 12: only the columns whose match lies outside the right image, or so near its
    left edge that the matcher's footprint (5 px window + 1 px Sobel) reaches out (x - d < 2.5), lose
    their value (values the left-border padding made up); elsewhere the check changes nothing."""
    left, right = shifted_pair(12)
    p = replace(P, lr_check=True, lr_matcher="visibility")
    with_lr = compute_disparity(left, right, p, max_disparity=31)
    without = compute_disparity(left, right, replace(p, lr_check=False), max_disparity=31)
    assert np.isfinite(without.disparity[:, :11]).mean() > 0.15      # the padding's made-up values (19 %)
    assert not np.isfinite(with_lr.disparity[:, :14]).any()
    rest = np.s_[:, 16:]
    np.testing.assert_array_equal(np.isfinite(with_lr.disparity[rest]), np.isfinite(without.disparity[rest]))
    assert np.all(with_lr.confidence[rest] <= without.confidence[rest] + 1e-6)


def test_distance_term_matches_opencv():
    """The confidence's distance term equals min(cv2.distanceTransform(valid, DIST_L2, 3) / block, 1)."""
    from pipeline.stereo import _finish, _texture_sum, _texture_table

    rng = np.random.default_rng(4)
    for block in (3, 5, 9):
        valid = cv2.dilate((rng.random((70, 90)) < 0.03).astype(np.uint8), np.ones((2, 3), np.uint8)) == 0
        valid[:, :2] = False
        raw = rng.integers(16, 500, valid.shape).astype(np.int16)
        grey = texture(70, 90, 3)
        tsum = _texture_sum(grey, block)
        d, conf = _finish(raw, valid, tsum, None, block)
        dist = cv2.distanceTransform(valid.astype(np.uint8), cv2.DIST_L2, 3)
        c_tex = _texture_table(block)[1][tsum]
        np.testing.assert_allclose(conf, np.minimum(dist / block, 1.0) * c_tex, rtol=1e-6, atol=1e-7)
        np.testing.assert_array_equal(np.isnan(d), ~valid)
        np.testing.assert_array_equal(d[valid], raw[valid] / 16.0)
        # the texture table is cv2.boxFilter's mean (to the last bit on 640x480 frames; small images take
        # another OpenCV code path, rounded differently)
        tex = cv2.boxFilter(np.minimum(cv2.convertScaleAbs(cv2.Sobel(grey, cv2.CV_16S, 1, 0, ksize=3)), 124),
                            cv2.CV_32F, (block, block))
        np.testing.assert_allclose(_texture_table(block)[0][tsum], tex, rtol=1e-6)


def test_textureless_area_gives_no_values():
    left, right = shifted_pair(10)
    left[:, 100:160] = 128
    right[:, 90:150] = 128
    d = compute_disparity(left, right, P, max_disparity=31).disparity
    assert np.isfinite(d[:, 115:145]).mean() < 0.05


def test_input_errors():
    left, right = shifted_pair(5)
    with pytest.raises(InputError, match="differs"):
        compute_disparity(left, right[:, :-2], P)
    with pytest.raises(InputError, match="uint8"):
        compute_disparity(left.astype(np.float32), right, P)
    with pytest.raises(InputError, match=r"^max_disparity \(--max-disparity\): must be a whole number"):
        compute_disparity(left, right, P, max_disparity=0)   # (names the library's argument and the CLI's flag)
    with pytest.raises(InputError, match="does not fit"):
        compute_disparity(left, right, P, max_disparity=400)


# ------------------------------------------------------------ reprojection
CAM = CameraModel(width=200, height=120, fx=400.0, fy=410.0, cx=99.5, cy=59.5, baseline_m=0.12, doffs_px=2.0)


def _const(d, h=120, w=200, conf=1.0):
    return DisparityResult(disparity=np.full((h, w), d, np.float32), confidence=np.full((h, w), conf, np.float32))


def test_fronto_parallel_plane_reprojects_to_its_depth():
    z_true = 2.0
    d = CAM.fx * CAM.baseline_m / z_true - CAM.doffs_px  # 22 px
    pts = disparity_to_points(_const(d), CAM, replace(P, point_stride_px=1))
    assert len(pts) == 120 * 200
    assert pts.xyz.dtype == np.float32 and pts.uv.dtype == np.int32
    np.testing.assert_allclose(pts.xyz[:, 2], z_true, rtol=1e-6)
    u, v = pts.uv[:, 0], pts.uv[:, 1]
    np.testing.assert_allclose(pts.xyz[:, 0], (u - CAM.cx) * z_true / CAM.fx, atol=1e-5)
    np.testing.assert_allclose(pts.xyz[:, 1], (v - CAM.cy) * z_true / CAM.fy, atol=1e-5)
    sigma_z = z_true ** 2 / (CAM.fx * CAM.baseline_m) * P.sigma_disparity_px
    np.testing.assert_allclose(pts.depth_var, sigma_z ** 2, rtol=1e-5)
    # the view's upper limit: the top row's points (v = 0) lie 0.5 px below the top edge's rays
    top = pts.top_edge_y_per_z
    assert top == pytest.approx((-0.5 - CAM.cy) / CAM.fy)
    row0 = v == 0
    np.testing.assert_allclose(pts.xyz[row0, 1] / pts.xyz[row0, 2] - top, 0.5 / CAM.fy, rtol=1e-4)


def test_stride_nan_and_range_limits():
    disp = np.full((120, 200), 22.0, np.float32)
    disp[:, :50] = np.nan                       # no value
    disp[:10] = CAM.fx * CAM.baseline_m / 9.0 - CAM.doffs_px    # 9 m: beyond max_range_m
    disp[10:20] = CAM.fx * CAM.baseline_m / 0.2 - CAM.doffs_px  # 0.2 m: nearer than min_range_m
    conf = np.where(np.isfinite(disp), 1.0, 0.0).astype(np.float32)
    pts = disparity_to_points(DisparityResult(disp, conf), CAM, replace(P, point_stride_px=2))
    assert np.all(pts.uv % 2 == 0)
    assert np.all(pts.uv[:, 0] >= 50) and np.all(pts.uv[:, 1] >= 20)
    assert len(pts) == (200 - 50) // 2 * (120 - 20) // 2
    assert np.all((pts.xyz[:, 2] >= P.min_range_m) & (pts.xyz[:, 2] <= P.max_range_m))


def test_low_confidence_inflates_variance():
    hi = disparity_to_points(_const(22.0, conf=1.0), CAM, P)
    lo = disparity_to_points(_const(22.0, conf=0.25), CAM, P)
    np.testing.assert_allclose(lo.depth_var, 4.0 * hi.depth_var, rtol=1e-5)
    np.testing.assert_allclose(lo.confidence, 0.25)


def test_pixels_below_min_point_confidence_make_no_point():
    disp = np.full((120, 200), 22.0, np.float32)
    conf = np.tile(np.linspace(0.01, 1.0, 200, dtype=np.float32), (120, 1))   # rises left to right
    d = DisparityResult(disp, conf)
    one = replace(P, point_stride_px=1)
    every = disparity_to_points(d, CAM, replace(one, min_point_confidence=0.0))
    assert len(every) == 120 * 200
    kept = disparity_to_points(d, CAM, replace(one, min_point_confidence=0.5))
    assert len(kept) == 120 * int(np.count_nonzero(conf[0] >= 0.5))
    assert kept.confidence.min() >= 0.5 and np.all(conf[kept.uv[:, 1], kept.uv[:, 0]] >= 0.5)
    # the points kept are the same points, with the same variances
    sel = conf[every.uv[:, 1], every.uv[:, 0]] >= 0.5
    np.testing.assert_array_equal(every.xyz[sel], kept.xyz)
    np.testing.assert_array_equal(every.depth_var[sel], kept.depth_var)


def test_confidence_ranks_errors_on_the_step_pair():
    left, right, gt = step_pair()
    res = compute_disparity(left, right, P, max_disparity=47)
    v = res.valid
    err = np.abs(res.disparity - gt)
    edge_dist = cv2.distanceTransform((np.abs(cv2.Laplacian(gt, cv2.CV_32F)) == 0).astype(np.uint8),
                                      cv2.DIST_L2, 3)
    # confidence grows away from the step
    assert res.confidence[v & (edge_dist > 12)].mean() > res.confidence[v & (edge_dist <= 6)].mean()
    # the upper half of the confidence range holds no error of 2 px or more (measured: the worst has 0.38 x
    # the top confidence, with either LR check)
    assert np.all(err[v & (res.confidence > 0.5 * res.confidence.max())] < 2)


# ------------------------------------------------------------ Middlebury 2014 Motorcycle
def test_middlebury_motorcycle_accuracy_and_coverage():
    skdata = pytest.importorskip("skimage.data")
    left, right, gt = skdata.stereo_motorcycle()
    has_gt = np.isfinite(gt)
    max_d = int(np.ceil(gt[has_gt].max()))

    def figures(d):
        m = np.isfinite(d) & has_gt
        return (np.abs(d[m] - gt[m]) > 2).mean(), 1 - m.sum() / has_gt.sum()

    bad, invalid = figures(compute_disparity(left, right, P, max_disparity=max_d).disparity)
    bad_plain, _ = figures(raw_disparity(left, right, P, max_disparity=max_d, pad=False))
    assert bad <= 0.035, bad
    assert invalid <= 0.20, invalid
    assert bad_plain > 0.05  # the plain matcher is what we improve on


def test_benchmark_perturbations_are_what_they_say():
    """The perturbed pairs of ``python -m pipeline bench stereo`` (the README's robustness figures):
    seeded, the gains exact, the noise of the stated sigma, the rectification error half a row."""
    from pipeline.benchmarks.stereo import perturbations

    left, right = shifted_pair(8, h=120, w=200)
    p = perturbations(left, right)
    assert list(p) == ["clean", "gain x0.7", "gain x1.3", "noise 5", "noise 10", "JPEG q60", "0.5 px down"]
    assert p["clean"][0] is left and p["gain x0.7"][0] is left
    r32 = right.astype(np.float32)
    np.testing.assert_array_equal(p["gain x0.7"][1], np.round(r32 * np.float32(0.7)).astype(np.uint8))
    np.testing.assert_array_equal(p["gain x1.3"][1], np.clip(np.round(r32 * np.float32(1.3)), 0, 255).astype(np.uint8))
    for name, sigma in (("noise 5", 5.0), ("noise 10", 10.0)):
        for noisy, clean in zip(p[name], (left, right)):
            inside = (clean > 40) & (clean < 215)          # away from clipping
            assert abs(float(np.std(noisy[inside].astype(float) - clean[inside])) - sigma) < 0.05 * sigma
    down = p["0.5 px down"][1].astype(float)
    np.testing.assert_allclose(down[1:-1], 0.5 * (right[:-2].astype(float) + right[1:-1]), atol=1.0)
    jl, jr = p["JPEG q60"]
    assert jl.dtype == np.uint8 and jl.shape == left.shape and 0 < np.abs(jl.astype(int) - left).mean() < 10
    again = perturbations(left, right)
    np.testing.assert_array_equal(again["noise 5"][0], p["noise 5"][0])


# ------------------------------------------------ the search range against the camera
def _mount(h=0.5, pitch=20.0):
    from pipeline.types import camera_mount
    return camera_mount(h, pitch, x_m=0.1)


def test_ground_depth_range_known_answers():
    from pipeline.stereo import ground_depth_range
    cam = CameraModel(640, 480, 450.0, 450.0, 319.5, 239.5, 0.12)
    half = np.arctan(239.5 / 450.0)          # half the vertical field of view
    # 0.5 m up, pitched 20 deg: the bottom row's ray descends at 20 deg + half; its depth Z is the range
    # along the ray times cos(half); the top row looks above the horizon (no farthest ground)
    near, far = ground_depth_range(cam, _mount(0.5, 20.0))
    assert near == pytest.approx(0.5 / np.sin(np.radians(20.0) + half) * np.cos(half), rel=1e-9)
    assert far == np.inf
    # pitched 35 deg: the top row descends too (35 deg - half)
    near, far = ground_depth_range(cam, _mount(0.5, 35.0))
    assert far == pytest.approx(0.5 / np.sin(np.radians(35.0) - half) * np.cos(half), rel=1e-9)
    # a camera on or under the ground sees no ground plane
    assert ground_depth_range(cam, np.eye(4)) == (np.inf, np.inf)


def test_search_range_warnings_name_the_setting_that_covers_the_ground():
    import re
    from pipeline.stereo import search_range_warnings
    p = StereoParams()
    base = CameraModel(640, 480, 450.0, 450.0, 319.5, 239.5, 0.12)
    assert search_range_warnings(base, _mount(), p) == []   # the project's camera: ground at 9..91 px
    # a 0.30 m baseline: the ground 0.59 m ahead has disparity 135 / 0.594 = 227 px > the 127 searched
    wide = replace(base, baseline_m=0.30)
    (w,) = search_range_warnings(wide, _mount(), p)
    assert "stereo.num_disparities >= 229" in w and "227 px" in w
    need = int(re.search(r"num_disparities >= (\d+)", w).group(1))
    assert search_range_warnings(wide, _mount(), replace(p, num_disparities=need)) == []
    # the same camera at 1280x720 (same horizontal field of view: fx doubled)
    hd = CameraModel(1280, 720, 900.0, 900.0, 639.5, 359.5, 0.12)
    (w,) = search_range_warnings(hd, _mount(), p)
    assert "stereo.num_disparities >= 156" in w
    # doffs 20 px: ground at max_range_m (6 m) has disparity 54 / 6 - 20 = -11 px, below min_disparity 0
    off = replace(base, doffs_px=20.0)
    (w,) = search_range_warnings(off, _mount(), p)
    assert "stereo.min_disparity <= -11" in w and "farther than 2.70 m" in w
    assert search_range_warnings(off, _mount(), replace(p, min_disparity=-11)) == []
    # a horizon out of view limits the farthest ground: pitched 60 deg down, doffs 20 is harmless
    # (the top row meets the ground at 0.5 / sin(60 - 28) * cos 28 = 0.83 m: 65 - 20 = 45 px)
    assert search_range_warnings(off, _mount(0.5, 60.0), p) == []
    # doffs -500 px: no searched disparity (0..127) gives a positive depth (it read "nearer than -0.14 m")
    (w,) = search_range_warnings(replace(base, doffs_px=-500.0), _mount(), p)
    assert "every disparity searched (0..127 px" in w and "no positive depth" in w and "-0." not in w


def test_a_correlation_window_larger_than_the_images_is_refused_naming_its_setting():
    """40x28 px images with stereo.lr_block_size = 31 (or algorithm bm with block_size 31): OpenCV's
    "SADWindowSize must be odd, be within 5..255 and be not larger than image width or height" traceback."""
    from pipeline.errors import InputError
    left, right = shifted_pair(3)
    left, right = left[:28, :40].copy(), right[:28, :40].copy()
    for p, name in ((replace(P, lr_block_size=31), "stereo.lr_block_size"),
                    (replace(P, lr_block_size=29), "stereo.lr_block_size"),
                    (replace(P, algorithm="bm", block_size=31), "stereo.block_size")):
        w = p.lr_block_size if name == "stereo.lr_block_size" else 31
        with pytest.raises(InputError, match=rf"{name}: a {w} px StereoBM correlation window does not fit 40x28 px "
                                             r"images: at most 27 px"):     # (OpenCV: strictly smaller)
            compute_disparity(left, right, p, max_disparity=15)
    # the right view of 40x16 px images at 1/4 (10x4): not even 5 px fits, so the scale is what must change
    with pytest.raises(InputError, match=r"stereo.lr_scale: StereoBM's smallest window \(5 px\) does not fit 40x16 px "
                                         r"images, matched at 1/4 as 10x4"):
        compute_disparity(left[:16].copy(), right[:16].copy(), replace(P, lr_scale=4), max_disparity=15)
    # what fits runs: the largest StereoBM window, and SGBM's own window (3-way SGBM takes any size)
    quiet = replace(P, speckle_window_px=0)       # (the speckle filter empties so small an image)
    for p in (replace(quiet, lr_block_size=27), replace(quiet, block_size=31, lr_matcher="visibility"),
              replace(quiet, block_size=31, lr_check=False)):
        assert np.isfinite(compute_disparity(left, right, p, max_disparity=15).disparity).any()


def test_points_refuse_a_camera_of_another_size():
    """A 40x30 disparity with a 640x480 camera gave points 6 m to the side, without a word."""
    from pipeline.errors import InputError
    from pipeline.stereo import DisparityResult, disparity_to_points
    from pipeline.types import CameraModel
    d = DisparityResult(disparity=np.full((30, 40), 10.0, np.float32), confidence=np.ones((30, 40), np.float32))
    with pytest.raises(InputError, match=r"camera: a 640x480 px camera for a disparity image of 40x30 px"):
        disparity_to_points(d, CameraModel(640, 480, 450.0, 450.0, 319.5, 239.5, 0.12), P)
    assert len(disparity_to_points(d, CameraModel(40, 30, 30.0, 30.0, 19.5, 14.5, 0.12), P)) > 0
