"""Rectified stereo pair -> disparity + confidence -> 3-D points.

Area-based correlation with OpenCV's block matcher (``StereoBM``, K. Konolige,
"Small vision systems: hardware and implementation", ISRR 1997) or
semi-global matcher (``StereoSGBM``, H. Hirschmueller, "Stereo processing by
semiglobal matching and mutual information", IEEE PAMI 30(2), 2008), followed
by the filters a correlation stereo needs before its depths can be fused into
a map:

1. **texture test** -- windows with almost no horizontal intensity gradient
   (sky, shadow, saturated paint) carry no match; they are dropped
   (``texture_threshold``; StereoBM applies it itself, we apply the same test
   to SGBM).
2. **left-right consistency** (``lr_matcher``): by default (``"bm"``) the right view's
   disparity from StereoBM, described below.  Or the **right image warped to the left
   view by the left disparity** (``"photometric"``) and compared with the left image, pixel
   by pixel, on the horizontal Sobel gradient (the matchers' prefilter, unclipped): over a
   window of ``lr_photo_window_px`` (7), the summed absolute difference divided by the summed
   absolute gradients of both, each less the share the image noise alone explains
   (:func:`noise_sigma`); a pixel whose ratio exceeds ``lr_photo_max_ratio`` (0.5; two
   unrelated textures give about 0.7) is dropped, as is one mapping outside the right image.
   A pixel occluded in the right view, or a mismatch, has no right pixel showing its point,
   so its window disagrees; every pixel of the window is compared at its own disparity, so a
   slanted ground agrees as well as a fronto-parallel wall.  ~3-6 ms per 640x480 frame (a
   remap and two box filters) against 15-26 ms for the StereoBM view.  Middlebury
   Motorcycle 2.89 % bad-2.0 with 19.1 % without value (StereoBM view 3.04 % / 18.4 %);
   under right gain x0.7 / x1.3, noise sigma 5 / 10, JPEG q60 and the right image 0.5 px
   lower (:func:`pipeline.benchmarks.stereo.perturbations`), bad-2.0 0.3 points lower to
   equal, with 2.4 points fewer to 2.8 more pixels without value; the step pair of
   tests/test_stereo.py: 0.2 % of its occluded band kept (StereoBM view 0.4 %).  It is not
   the default: see the README (Benchmarks) for the closed loop and the elevation maps.  Or
   **from the left disparity alone** (``"visibility"``, the visibility / ordering constraint): a left pixel x with
   disparity d shows the point the right camera sees at column x - d; if a pixel x' > x of
   the same row maps to x' - d' < x - d - ``lr_max_diff_px``, the two rays cross in front of
   the right camera, the nearer point (x') hides the farther one, and x -- occluded in the
   right view, or a mismatch behind a nearer surface -- is dropped, as is a pixel mapping
   outside the right image or so near its left edge that the matcher's footprint (half a
   window + the 1-pixel Sobel prefilter) reaches out: the left-border padding gives such
   pixels values, made up from its replicated column (keeping the ones mapping outside
   raised the elevation RMSE of the demo recordings by 2-16 mm; the ones whose footprint
   reaches out put map cells 1-1.7 m below the ground).  One pass per row (a
   reverse running minimum of x - d), run after the edge and speckle filters (step 4) so
   that an isolated false large disparity does not hide a run of good pixels.  With it
   goes the edge band of the *occluded bands*: OpenCV's SGBM leaves most of the background
   hidden from the right camera without value, but fattens the foreground into that hole
   like into a visible depth jump, which step 3 cannot see (no valid neighbour to jump
   from); so where a hole (at most the search range wide) has a pixel on its right nearer
   by more than ``edge_jump_px`` than the one on its left, the edge band's reach (band + 1
   pixels) is dropped from that pixel on (with ``edge_suppression``).  Both together: ~1 ms
   per 640x480 frame.  The alternatives match the right view itself, by matching the
   horizontally flipped pair (headless OpenCV has no ``cv2.ximgproc``), and keep a left pixel
   only when the right pixel it maps to agrees within ``lr_max_diff_px``: with
   ``lr_matcher="bm"`` the right view comes from StereoBM (~0.5 x SGBM's time) and only an
   explicit disagreement rejects (a pixel BM could not match is kept); with ``"same"`` the
   main matcher runs twice and the check is strict.  Measured (``python -m pipeline bench
   stereo``): Middlebury Motorcycle 2.97 % bad-2.0 with 19.6 % of the ground-truth pixels
   without value (StereoBM view 3.04 % / 18.4 %, no check 3.37 % / 16.6 %); the simulated
   rover pair 0.03 % / 8.5 % (StereoBM view 0.03 % / 8.3 %); the step pair of
   tests/test_stereo.py: 7 wrong values near the outline (StereoBM view 33, no check 50).
   What the cheap check cannot see is a mismatch that breaks no ordering and borders no
   hole (the StereoBM view rejects 83 % of the few wrong values SGBM leaves inside the
   step pair's occluded band with the other filters off, the visibility check none), and
   such mismatches reached the map: with it the closed-loop rover of
   ``scripts/bench_explore.py`` collided 10 times on the field world of seed 2 (0 with the
   StereoBM view); with the code of 2026-12-24 that is gone, but of the 120 runs of the six
   seed sets one (kerb seed 51 at 320x240) grazed a ramp's side for one control step (the
   StereoBM view: none), so it is not the default although it costs ~1 ms instead of ~13 ms.
   (SGBM's built-in ``disp12MaxDiff`` has no effect in OpenCV 5.1 -- measured -- so it
   cannot be used; StereoBM's works, and ``algorithm="bm"`` with ``lr_matcher="bm"`` uses it
   for free.)  With ``lr_scale = 2`` (``"bm"`` only) the StereoBM right view is matched on
   the pair reduced 2x in both directions with half the range (8x less work), its own free
   left-right check turning its mismatches into "untested", and the tolerance is doubled
   (its disparities are twice as coarse); Middlebury: 3.27 % bad-2.0 at 19.5 % without
   value; it rejects 35 % of those mismatched occluded pixels instead of 83 %.
3. **discontinuity suppression by edge detection** -- a correlation window that
   straddles a depth jump mixes foreground and background and returns a false
   depth between them ("foreground fattening").  Jumps are found with a fast
   edge detector on the disparity itself (morphological gradient: the range of
   valid disparities in a 3x3 neighbourhood exceeding ``edge_jump_px``) and a
   band of half-width ``int(block_size * edge_band_scale)`` pixels, i.e. as wide
   as the part of the window that can straddle the jump, is invalidated around
   them.  (A slanted ground plane seen from a rover changes disparity by well
   under 1 px per row, far below the threshold.)
4. **speckle removal** -- small connected blobs of disparity
   (``cv2.filterSpeckles``) are isolated mismatches.

**Left border.**  A matcher leaves the leftmost ``num_disparities`` columns empty
(their search range leaves the right image).  A pixel at column x can only have a
disparity up to x, so ``pad_left_border`` fills them: with ``border_scale = 1`` by
padding the whole pair by the search range (+25 % of the matcher's work; the
default), with ``border_scale = 2`` by matching that strip alone (plus a window of
margin), left-padded, at half horizontal resolution with half the range (rows kept,
so the horizon does not smear into the sky): +6 % of the work, the strip's
disparities twice as coarse, and gross mismatches in the image's bottom-left corner
(map cells metres below the ground on the kerb demo), so it is not the default.

Confidence in [0, 1] per pixel is the product of a texture term, a distance to
the nearest invalid/edge pixel term (in correlation windows) and a left-right
agreement term (visibility: of the overlap with the nearer pixels' right columns, 1
where there is none); it is 0 where the disparity is NaN.

Depth of a pixel with disparity ``d``: ``Z = fx * B / (d + doffs)``; its
standard deviation from a disparity standard deviation ``sigma_d`` is
``sigma_Z = Z**2 / (fx * B) * sigma_d`` (first-order propagation), inflated
where the confidence is low.

Everything is vectorised with OpenCV/numpy or compiled with numba (the visibility
check, the distance and confidence terms, the reprojection); there are no Python loops
over pixels.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numba
import numpy as np

from pipeline.errors import InputError, check_outputs
from pipeline.params import Params, StereoParams
from pipeline.recording import read_image_file
from pipeline.types import CameraModel

__all__ = ["DisparityResult", "PointCloud", "compute_disparity", "disparity_to_points", "disparity_files",
           "ground_depth_range", "search_range_warnings",
           "raw_disparity", "to_grey"]

#: how an error about ``compute_disparity(max_disparity=...)`` names it (the library's argument and the CLI's flag)
MAX_DISPARITY_SOURCE = "max_disparity (--max-disparity)"
#: confidence of a pixel the LR check could not test (the right view had no value there)
UNCHECKED_LR_CONFIDENCE = 0.6
#: texture scale of the confidence: term = 1 - exp(-mean |Sobel x| / this) (Sobel x of grey levels;
#: pure noise of sigma 1 grey level reads 2.8, well-textured ground 10-20)
TEXTURE_SCALE = 6.0
#: lowest confidence used when inflating the depth variance (variance / max(confidence, this))
MIN_VARIANCE_CONFIDENCE = 0.05


@dataclass(frozen=True)
class DisparityResult:
    """Disparity of the left image of a rectified pair.

    Attributes
    ----------
    disparity : float32 (H, W)
        Left-image disparity in pixels (``x_left - x_right``); NaN where no
        trustworthy value exists.
    confidence : float32 (H, W)
        Trust in each value, in [0, 1]; exactly 0 where ``disparity`` is NaN.
    """

    disparity: np.ndarray
    confidence: np.ndarray

    @property
    def valid(self) -> np.ndarray:
        """bool (H, W): pixels holding a disparity."""
        return np.isfinite(self.disparity)

    @property
    def shape(self) -> tuple[int, int]:
        return self.disparity.shape


@dataclass(frozen=True)
class PointCloud:
    """3-D points reprojected from a disparity image.

    Attributes
    ----------
    xyz : float32 (N, 3)
        Points in the (left, rectified) camera frame, metres: x right, y down,
        z forward.
    depth_var : float32 (N,)
        Variance of each point's depth Z, m^2.
    confidence : float32 (N,)
        The disparity confidence of the pixel, in (0, 1].
    uv : int32 (N, 2)
        The pixel each point came from, (column, row).
    top_edge_y_per_z : float or None
        ``y / z`` of the rays through the image's top edge (row -0.5), ``(-0.5 - cy) / fy``: the
        view's upper limit, which tells the fusion how far above a point the camera could see
        (``elevation.view_margin_m``).  None: unknown (points not from a camera image).
    """

    xyz: np.ndarray
    depth_var: np.ndarray
    confidence: np.ndarray
    uv: np.ndarray
    top_edge_y_per_z: float | None = None

    def __len__(self) -> int:
        return int(self.xyz.shape[0])


# ------------------------------------------------------------------ helpers
def to_grey(img: np.ndarray) -> np.ndarray:
    """uint8 (H, W) grey image of a uint8 grey (H, W), (H, W, 1), RGB or RGBA image."""
    if img.ndim == 2:
        return img
    if img.shape[2] == 1:
        return img[:, :, 0]
    if img.shape[2] == 3:
        return cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    return cv2.cvtColor(img, cv2.COLOR_RGBA2GRAY)


def _check_image(img, name: str) -> np.ndarray:
    if not isinstance(img, np.ndarray):
        raise InputError(name, None, f"expected a numpy array, got {type(img).__name__}")
    if img.dtype != np.uint8:
        raise InputError(name, None, f"expected 8-bit (uint8) pixels, got {img.dtype}")
    if not (img.ndim == 2 or (img.ndim == 3 and img.shape[2] in (1, 3, 4))):
        raise InputError(name, None, f"expected a grey (H, W) or colour (H, W, 3) image, got shape {img.shape}")
    if img.shape[0] < 8 or img.shape[1] < 8:
        raise InputError(name, None, f"image too small: {img.shape[1]}x{img.shape[0]}")
    return img


def check_search_range(params: StereoParams, width: int, height: int | None = None) -> None:
    """Raise :class:`InputError` (naming ``stereo.num_disparities``) when the search range does not fit
    images ``width`` px wide (every frame would fail), or (with ``height``) a correlation window does not
    fit ``width`` x ``height`` px images (naming ``stereo.block_size`` or ``stereo.lr_block_size``): for
    checks before any frame is matched."""
    _search_range(params, None, int(width))
    if height is not None:
        check_windows(params, int(width), int(height))


def _lr_window(params: StereoParams, s: int) -> int:
    """The StereoBM right view's window at 1/s resolution (``lr_block_size`` scaled, odd, at least 5)."""
    return max(5, (int(params.lr_block_size) // s) | 1)


def check_windows(params: StereoParams, width: int, height: int, search: tuple[int, int] | None = None) -> None:
    """InputError naming the setting whose correlation window a StereoBM matcher of ``params`` would refuse
    on ``width`` x ``height`` px images: OpenCV's StereoBM takes an odd window of 5..255 px strictly smaller
    than the image it matches (SGBM in 3-way mode takes any window).  The StereoBM matchers: the main one
    with ``algorithm = "bm"`` (and its left strip with ``border_scale`` > 1), and the right view of
    ``lr_matcher = "bm"`` (at 1/``lr_scale`` resolution).  ``search``: the (min, count) of disparities
    searched (default: those of ``params``)."""
    lo, n = search if search is not None else _search_range(params, None, int(width))
    block = max(5, int(params.block_size) | 1)
    runs = []           # (setting, window, matched width, matched height, scale)
    if params.algorithm == "bm":
        runs.append(("stereo.block_size", block, width, height, 1))
        s = int(params.border_scale)
        if params.pad_left_border and s > 1:
            runs.append(("stereo.block_size", block, min(width, n + max(lo, 0) + block + 1) // s, height, s))
    elif params.lr_check and params.lr_matcher == "bm":
        s = int(params.lr_scale)
        runs.append(("stereo.lr_block_size", _lr_window(params, s), width // s if s > 1 else width,
                     height // s if s > 1 else height, s))
    for name, w, mw, mh, s in runs:
        if w < min(mw, mh) and w <= 255:
            continue
        biggest = min(min(mw, mh) - 1, 255)
        biggest -= 1 - biggest % 2                                  # the largest odd window that fits
        where = f"{width}x{height} px images" + (f", matched at 1/{s} as {mw}x{mh}" if s > 1 else "")
        if biggest < 5:     # no window fits: the scale is what must change
            setting = ("stereo.lr_scale" if name == "stereo.lr_block_size" else "stereo.border_scale") \
                if s > 1 else name
            raise InputError(setting, None, f"StereoBM's smallest window (5 px) does not fit {where}")
        raise InputError(name, None, f"a {w} px StereoBM correlation window does not fit {where}: at most "
                                     f"{biggest} px")


def ground_depth_range(camera, T_body_camera) -> tuple[float, float]:
    """(nearest, farthest) camera depth Z of the body's ground plane (body z = 0) within the image, metres.

    The inverse depth of a plane's points is an affine function of the pixel coordinates, so its
    extremes over the image lie at the four corner pixels.  The farthest is ``inf`` when a corner's ray
    does not descend (the horizon is in view); the nearest is ``inf`` when no corner's ray reaches the
    ground (or the camera is not above it).
    """
    T = np.asarray(T_body_camera, dtype=np.float64)
    h = float(T[2, 3])
    if not h > 0:
        return float("inf"), float("inf")
    us = (0.0, camera.width - 1.0)
    vs = (0.0, camera.height - 1.0)
    rays = np.array([[(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, 1.0] for u in us for v in vs])
    rz = rays @ T[2, :3]            # body-z component of each corner ray (unit camera z)
    inv_z = -rz / h                 # 1 / Z of the ground hit, <= 0 where the ray does not descend
    near = 1.0 / inv_z.max() if inv_z.max() > 0 else float("inf")
    far = 1.0 / inv_z.min() if inv_z.min() > 0 else float("inf")
    return float(near), float(far)


def _field_max(params, name: str):
    """The ``max`` a parameter's field declares (None when unbounded)."""
    import dataclasses
    return next((f.metadata.get("max") for f in dataclasses.fields(params) if f.name == name), None)


def search_range_warnings(camera, T_body_camera, params: StereoParams) -> list[str]:
    """Why the disparity search range cannot hold the ground this camera sees (empty when it can).

    The matcher searches ``[min_disparity, min_disparity + num_disparities - 1]`` (the count rounded up
    to 16) whatever the camera; the ground under a rover in the depths the stereo keeps
    (``min_range_m`` .. ``max_range_m``) has disparities ``fx * baseline_m / Z - doffs_px``, from
    :func:`ground_depth_range`.  Ground whose disparity lies outside the searched range gets no value
    or a wrong one (a wide baseline or a long focal length: the near ground; a positive ``doffs_px``:
    far ground with a negative disparity).  Measured on the simulated field (``T_body_camera`` 0.5 m up,
    pitched 20 deg): with ``baseline_m = 0.30`` the near ground's pixels got no value in the first frame
    and, in later ones, a few wrong ones ~20 px instead of ~200 px, which put map cells 4.5 m below the
    ground.  Each message names the setting and the value that covers flat ground (a nearer object
    needs more).
    """
    try:
        lo, n = _search_range(params, None, int(camera.width))
    except InputError:
        return []                   # (does not fit the image at all: reported where frames are matched)
    hi = lo + n - 1
    fb = float(camera.fx) * float(camera.baseline_m)
    if not fb > 0:
        return []
    if hi + float(camera.doffs_px) <= 0:      # d + doffs_px > 0 for a depth: none of the range gives one
        return [f"camera doffs_px = {float(camera.doffs_px):g}: every disparity searched ({lo}..{hi} px, "
                f"stereo.min_disparity + stereo.num_disparities - 1) gives disparity + doffs_px <= 0, no "
                f"positive depth, so nothing is mapped: check the sign and units of camera.doffs_px"]
    near, far = ground_depth_range(camera, T_body_camera)
    z_near = max(near, float(params.min_range_m))
    z_far = min(far, float(params.max_range_m))
    out = []
    if z_near < z_far:
        d_hi = fb / max(z_near, 1e-9) - float(camera.doffs_px)
        d_lo = fb / z_far - float(camera.doffs_px)
        if d_hi > hi + 0.5:
            need = int(np.ceil(d_hi)) - lo + 1
            if need < int(camera.width):    # (else a camera in wrong units: the per-frame depth check says so)
                z_min = float(params.min_range_m)
                n_max = _field_max(params, "num_disparities")

                def beyond_max(n: int) -> bool:
                    return n_max is not None and n > n_max

                def range_for(n: int) -> float:     # the nearest depth a search of n px reaches
                    return fb / (lo + n - 1 + float(camera.doffs_px))
                if beyond_max(need):
                    fix = (f"that needs stereo.num_disparities >= {need}, beyond the {n_max} px it can be: set "
                           f"stereo.num_disparities = {n_max} and stereo.min_range_m >= {range_for(n_max):.2f} m, "
                           f"or use smaller images (import --scale)")
                else:
                    every = ""
                    if z_min > 0:
                        n_every = int(np.ceil(fb / z_min - float(camera.doffs_px))) - lo + 1
                        every = (f" (objects nearer than the ground need more: {n_every} covers every depth down "
                                 f"to stereo.min_range_m = {z_min:g} m" +
                                 (f"; {n_max} px, the most it can be, reaches {range_for(n_max):.2f} m"
                                  if beyond_max(n_every) else "") + ")")
                    fix = f"set stereo.num_disparities >= {need}{every}"
                out.append(f"camera fx * baseline_m = {fb:.4g} px m: the ground at {z_near:.2f} m depth (the "
                           f"nearest the camera sees) has disparity {d_hi:.0f} px, beyond the {hi} px searched "
                           f"(stereo.min_disparity + stereo.num_disparities - 1), so anything nearer than "
                           f"{fb / (hi + float(camera.doffs_px)):.2f} m gets no disparity or a wrong, far smaller "
                           f"one (a point metres off): {fix}")
        if d_lo < lo - 0.5:
            beyond = (f"farther than {fb / (lo + float(camera.doffs_px)):.2f} m" if lo + float(camera.doffs_px) > 0
                      else "at every depth")
            out.append(f"camera doffs_px = {float(camera.doffs_px):g}: the ground at {z_far:.2f} m depth has "
                       f"disparity {d_lo:.1f} px, below the {lo} px searched (stereo.min_disparity), so ground "
                       f"{beyond} gets no disparities: set stereo.min_disparity <= {int(np.floor(d_lo))}")
    return out


def _search_range(params: StereoParams, max_disparity: int | None, width: int) -> tuple[int, int]:
    """(min_disparity, num_disparities) with num a positive multiple of 16."""
    lo = int(params.min_disparity)
    if max_disparity is not None:
        if int(max_disparity) != max_disparity or max_disparity <= lo:
            raise InputError(MAX_DISPARITY_SOURCE, None,
                             f"must be a whole number above stereo.min_disparity = {lo}, got {max_disparity}")
        n = int(max_disparity) - lo + 1
    else:
        n = int(params.num_disparities)
    n = max(16, -(-n // 16) * 16)
    if n >= width:
        raise InputError(MAX_DISPARITY_SOURCE if max_disparity is not None
                         else "stereo.num_disparities", None,
                         f"disparity range {n} px does not fit an image {width} px wide")
    return lo, n


def _matcher(algorithm: str, lo: int, n: int, block: int, params: StereoParams, channels: int = 1):
    block = int(block) | 1
    if algorithm == "sgbm":
        return cv2.StereoSGBM_create(
            minDisparity=lo, numDisparities=n, blockSize=block,
            P1=8 * channels * block * block, P2=32 * channels * block * block,
            disp12MaxDiff=-1, preFilterCap=15, uniquenessRatio=int(params.uniqueness_ratio),
            speckleWindowSize=0, speckleRange=0, mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)
    m = cv2.StereoBM_create(numDisparities=n, blockSize=max(5, block))
    m.setMinDisparity(lo)
    m.setUniquenessRatio(int(params.uniqueness_ratio))
    m.setTextureThreshold(int(params.texture_threshold))
    m.setSpeckleWindowSize(0)
    m.setSpeckleRange(0)
    m.setDisp12MaxDiff(-1)
    return m


def _run_raw(matcher, left: np.ndarray, right: np.ndarray, lo: int, n: int, pad: bool) -> np.ndarray:
    """int16 (H, W) fixed-point disparity (x16; below ``lo * 16`` = none) of ``left`` against ``right``."""
    p = n + max(lo, 0) if pad else 0
    if p:
        left = cv2.copyMakeBorder(left, 0, 0, p, 0, cv2.BORDER_REPLICATE)
        right = cv2.copyMakeBorder(right, 0, 0, p, 0, cv2.BORDER_REPLICATE)
    raw = matcher.compute(left, right)
    return raw[:, p:] if p else raw


def _scaled_range(lo: int, n: int, s: int) -> tuple[int, int]:
    """(min_disparity, num_disparities) at 1/s horizontal resolution covering [lo, lo + n) at full resolution."""
    lo_s = int(np.floor(lo / s))
    n_s = max(16, -(-(-(-(lo + n) // s) - lo_s) // 16) * 16)
    return lo_s, n_s


def _downsample(img: np.ndarray, s: int, vertical: bool) -> np.ndarray:
    """uint8 image reduced s times horizontally (and vertically if ``vertical``), pixel areas averaged."""
    sy = s if vertical else 1
    h, w = img.shape[0] // sy, img.shape[1] // s
    return cv2.resize(img[:h * sy, :w * s], (w, h), interpolation=cv2.INTER_AREA)


def _left_strip_raw(lg: np.ndarray, rg: np.ndarray, lo: int, n: int, block: int, params: StereoParams,
                    s: int) -> np.ndarray:
    """int16 fixed-point disparity (x16) of the left strip ``[0, n + lo)`` that an unpadded matcher leaves empty.

    The strip alone (plus a margin for the correlation window and the aggregation paths) is matched by
    the main algorithm at 1/s horizontal resolution (rows are kept: a slanted ground plane's disparity
    changes from row to row, and the horizon must not smear upwards), left-padded by its own search
    range; its s^2 times smaller cost volume replaces the full-resolution padding of the whole pair.
    Disparities come back s times coarser.  Returns (H, n + lo) values at full resolution.
    """
    H, W = lg.shape
    strip = n + max(lo, 0)
    ws = min(W, strip + block + 1)   # + a margin for the window (wider ones: no measurable effect)
    ls, rs = _downsample(lg[:, :ws], s, False), _downsample(rg[:, :ws], s, False)
    lo_s, n_s = _scaled_range(lo, n, s)
    raw_s = _run_raw(_matcher(params.algorithm, lo_s, n_s, block, params), ls, rs, lo_s, n_s, True)
    # nearest pixel, values x s (the matcher's "none", below lo_s * 16, stays below lo * 16)
    up = cv2.resize(raw_s, (raw_s.shape[1] * s, H), interpolation=cv2.INTER_NEAREST)
    return cv2.multiply(up[:, :strip], s, dtype=cv2.CV_16S)


def _match_raw(lg: np.ndarray, rg: np.ndarray, lo: int, n: int, block: int, params: StereoParams,
               matcher) -> np.ndarray:
    """int16 fixed-point disparity (x16) of the main matcher, the left strip filled as ``params`` asks."""
    s = int(params.border_scale)
    if not params.pad_left_border or s <= 1:
        return _run_raw(matcher, lg, rg, lo, n, params.pad_left_border)
    raw = matcher.compute(lg, rg)
    raw[:, :n + max(lo, 0)] = _left_strip_raw(lg, rg, lo, n, block, params, s)
    return raw


def _run(matcher, left: np.ndarray, right: np.ndarray, lo: int, n: int, pad: bool) -> np.ndarray:
    """float32 disparity (NaN invalid) of ``left`` against ``right`` (both grey uint8)."""
    raw = _run_raw(matcher, left, right, lo, n, pad)
    d = raw.astype(np.float32) * np.float32(1.0 / 16.0)
    d[raw < lo * 16] = np.nan
    return d


def raw_disparity(left: np.ndarray, right: np.ndarray, params: StereoParams, *,
                  max_disparity: int | None = None, algorithm: str | None = None,
                  pad: bool | None = None) -> np.ndarray:
    """Disparity of the bare OpenCV matcher, no filtering (the baseline of the benchmarks).

    Parameters
    ----------
    left, right : uint8 (H, W) or (H, W, 3)
        Rectified pair (RGB if colour).
    params : StereoParams
        Uses ``algorithm``, ``block_size``, ``min_disparity``, ``num_disparities``,
        ``uniqueness_ratio``, ``texture_threshold``.
    max_disparity : int, optional
        Largest disparity searched (overrides ``num_disparities``).
    algorithm : {"sgbm", "bm"}, optional
        Overrides ``params.algorithm``.
    pad : bool, optional
        Overrides ``params.pad_left_border`` (here always the full-resolution padding of the whole pair).

    Returns
    -------
    float32 (H, W)
        Disparity in pixels, NaN where the matcher gave none.
    """
    lg, rg = to_grey(_check_image(left, "left image")), to_grey(_check_image(right, "right image"))
    lo, n = _search_range(params, max_disparity, lg.shape[1])
    algo = algorithm or params.algorithm
    return _run(_matcher(algo, lo, n, params.block_size, params), lg, rg, lo, n,
                params.pad_left_border if pad is None else pad)


def _right_view_raw(lg, rg, lo, n, params: StereoParams) -> tuple[np.ndarray, int]:
    """(int16 fixed-point disparity (x16) of the RIGHT image at 1/s resolution, s).

    Matching the mirrored pair (right flipped as the left image, left flipped as
    the right one) gives the right view's disparity in mirrored coordinates.
    With ``lr_scale`` s > 1 (StereoBM only) the pair is reduced s times in both
    directions: s^3 times less work, values in 1/s-resolution pixels.  Below
    ``floor(lo / s) * 16`` = none.
    """
    s = int(params.lr_scale) if params.lr_matcher == "bm" else 1
    if s > 1:
        lf, rf = cv2.flip(_downsample(rg, s, True), 1), cv2.flip(_downsample(lg, s, True), 1)
        lo_s, n_s = _scaled_range(lo, n, s)
        m = _matcher("bm", lo_s, n_s, _lr_window(params, s), params)
        # at 1/s fine texture is lost and BM's gross mismatches are more frequent; its own (free) left-right
        # check turns them into "no value" (untested, kept by the soft check) instead of false rejections
        m.setDisp12MaxDiff(1)
        return cv2.flip(m.compute(lf, rf), 1), s
    lf, rf = cv2.flip(rg, 1), cv2.flip(lg, 1)
    if params.lr_matcher == "same":
        m = _matcher(params.algorithm, lo, n, params.block_size, params)
        return cv2.flip(_run_raw(m, lf, rf, lo, n, params.pad_left_border), 1), 1
    # cheap check: StereoBM, unpadded (its empty band is the right image's right border, whose
    # left pixels then count as untested, which the soft check keeps): 20 % less work
    m = _matcher("bm", lo, n, params.lr_block_size, params)
    return cv2.flip(m.compute(lf, rf), 1), 1


_GRID_CACHE: dict = {}


def _grid(H: int, W: int, s: int):
    """Cached float32 (H, W) column and row coordinates of full-resolution pixels in the pixel grid of an
    image reduced s times, read by a nearest-pixel remap (pixel i there covers pixels s*i .. s*i + s - 1)."""
    g = _GRID_CACHE.get((H, W, s))
    if g is None:
        off, k = 0.5 * (s - 1), 1.0 / s
        cols = np.empty((H, W), np.float32)
        cols[:] = ((np.arange(W, dtype=np.float64) - off) * k).astype(np.float32)[None, :]
        rows = np.empty((H, W), np.float32)
        rows[:] = ((np.arange(H, dtype=np.float64) - off) * k).astype(np.float32)[:, None]
        cols.flags.writeable = False
        rows.flags.writeable = False
        g = _GRID_CACHE[(H, W, s)] = (cols, rows)
    return g


def _lr_difference(d_left: np.ndarray, raw_right: np.ndarray, s: int, lo: int, n: int):
    """Left-right disagreement per left pixel.

    Parameters
    ----------
    d_left : float32 (H, W)
        The matcher's left disparity, px, at every pixel (no NaN; values where it found
        none are arbitrary, and so are their results).
    raw_right : int16 (H', W')
        Right view's fixed-point disparity (x16) at 1/s resolution (``_right_view_raw``).
    s : int
        Its resolution divisor.
    lo, n : int
        Smallest disparity and number of disparities searched at full resolution.

    Returns
    -------
    diff : float32 (H, W)
        ``|d_left(x) - d_right(x - d_left(x))|`` (nearest right pixel, right disparities
        scaled to full-resolution pixels); NaN where the right view has no value (untestable).
    outside : bool (H, W)
        Left pixels with a disparity that maps outside the right image.
    """
    H, W = d_left.shape
    cols, rows = _grid(H, W, s)
    lo_s = int(np.floor(lo / s))
    d_right = raw_right.astype(np.float32) * np.float32(s / 16.0)
    d_right[raw_right < lo_s * 16] = np.nan
    map_x = cv2.scaleAdd(d_left, -1.0 / s, cols)  # the right pixel x - d in the reduced grid
    outside = _maps_outside(map_x, W / s, lo, n)
    dr = cv2.remap(d_right, map_x, rows, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT,
                   borderValue=float("nan"))
    return cv2.absdiff(dr, d_left, dst=dr), outside


def _maps_outside(map_x: np.ndarray, width: float, lo: int, n: int) -> np.ndarray:
    """bool (H, W): left pixels whose right-image column ``map_x`` (in a grid ``width`` pixels wide) lies
    outside the right image (beyond half a pixel)."""
    # with lo >= 0 only the left strip x < lo + n can map left of the image (elsewhere x >= lo + n > d),
    # and only lo < 0 can map beyond its right edge
    H, W = map_x.shape
    outside = np.zeros((H, W), bool)
    strip = min(W, lo + n) if lo >= 0 else W
    np.less(map_x[:, :strip], -0.5, out=outside[:, :strip])
    if lo < 0:
        outside |= map_x > width - 0.5
    return outside


def _photometric_ratio(lg: np.ndarray, rg: np.ndarray, d_left: np.ndarray, window: int, sigma: float,
                       lo: int, n: int):
    """Photometric left-right disagreement per left pixel.

    The right image's horizontal gradient (Sobel x, the matchers' prefilter without its clipping) is
    warped to the left view by the left disparity itself (bilinear, so sub-pixel values count) and
    compared with the left's, pixel by pixel: a right pixel that shows the same surface point gives the
    same gradient up to the noise of the two images. Over a ``window`` x ``window`` square, the sum of
    the absolute differences less what the noise alone gives (a mean |difference| of sqrt(2) x
    ``SOBEL_NOISE_GAIN`` x ``sigma`` per pixel) is divided by the sum of the absolute gradients of both
    images less the noise's share of it (``SOBEL_NOISE_GAIN`` x ``sigma`` per pixel and image): 0 for a
    match up to the noise, about 0.7 for two unrelated textures of equal contrast at any signal-to-noise
    ratio (measured 0.6-0.95 on the test textures; without the second correction a weak texture's
    unrelated windows fell below 0.5), 1 for a textured window matched to a flat one.  (The bilinear
    warp lowers the right image's noise at fractional disparities, by up to 16 % at half a pixel, which
    the noise estimate reading about 25 % low roughly offsets.) A
    left pixel occluded in the right image (or a mismatch) has no right pixel showing its point, so its
    window disagrees; the window being compared per pixel, a slanted surface (disparity changing inside
    the window) agrees as well as a fronto-parallel one.

    Parameters
    ----------
    lg, rg : uint8 (H, W)
        The grey pair.
    d_left : float32 (H, W)
        The matcher's left disparity, px, at every pixel (no NaN; values where it found none are
        arbitrary, and so are their results).
    window : int
        Comparison window edge, pixels (odd).
    sigma : float
        The images' noise standard deviation, grey levels (:func:`noise_sigma`).
    lo, n : int
        Smallest disparity and number of disparities searched.

    Returns
    -------
    ratio : float32 (H, W)
        The disagreement, >= 0.
    outside : bool (H, W)
        Left pixels with a disparity that maps outside the right image.
    """
    H, W = lg.shape
    cols, rows = _grid(H, W, 1)
    sl = cv2.Sobel(lg, cv2.CV_32F, 1, 0, ksize=3)
    sr = cv2.Sobel(rg, cv2.CV_32F, 1, 0, ksize=3)
    map_x = cv2.subtract(cols, d_left)
    outside = _maps_outside(map_x, W, lo, n)
    # (replicated columns have no gradient: a window matched into the border disagrees with a textured one)
    wr = cv2.remap(sr, map_x, rows, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    win = (window, window)
    diff = cv2.boxFilter(cv2.absdiff(sl, wr), -1, win, normalize=False)
    cv2.subtract(diff, float(window * window * np.sqrt(2.0) * SOBEL_NOISE_GAIN * sigma), dst=diff)
    cv2.max(diff, 0.0, dst=diff)
    cv2.absdiff(sl, 0.0, dst=sl)
    cv2.absdiff(wr, 0.0, dst=wr)
    total = cv2.boxFilter(cv2.add(sl, wr, dst=sl), -1, win, normalize=False)
    # the gradients' own share of noise comes off the sum too: else, as the texture weakens towards the
    # noise, two unrelated windows differ by little more than the noise allowance and pass
    cv2.subtract(total, float(window * window * 2.0 * SOBEL_NOISE_GAIN * sigma), dst=total)
    cv2.max(total, 1e-3, dst=total)
    return cv2.divide(diff, total, dst=diff), outside


@numba.njit(cache=True, nogil=True)
def _visibility_kernel(raw, valid, tol16, scale, c_top, first16, c_lr):  # pragma: no cover (compiled)
    """Visibility (ordering) check of a left disparity, in place; see :func:`_visibility_check`."""
    H, W = raw.shape
    k = -0.5 / (scale * scale * 256.0)          # on squared fixed-point (x16) differences
    big = np.int32(1 << 30)
    for y in range(H):
        m = big                                 # min over valid x' > x of 16 (x' - d')
        for x in range(W - 1, -1, -1):
            c = np.float32(0.0)
            if valid[y, x]:
                xr = np.int32(16 * x) - np.int32(raw[y, x])   # 16 (x - d): the right column it maps to
                diff = xr - m
                if diff > tol16 or xr < first16:    # hidden by a nearer x', or (partly) outside the image
                    valid[y, x] = False
                else:
                    c = np.float32(c_top) if diff <= 0 else np.float32(c_top * np.exp(k * float(diff) * float(diff)))
                    if xr < m:
                        m = xr
            c_lr[y, x] = c


@numba.njit(cache=True, nogil=True)
def _occlusion_edge_kernel(raw, valid, jump16, width, max_gap):  # pragma: no cover (compiled)
    """Drops ``width`` pixels on the near side of every hole whose right side is nearer; see the caller."""
    H, W = raw.shape
    for y in range(H):
        x0 = -1                                 # the last valid pixel met
        x = 0
        while x < W:
            if not valid[y, x]:
                x += 1
                continue
            if x0 >= 0 and x - x0 > 1 and x - x0 <= max_gap and np.int32(raw[y, x]) - np.int32(raw[y, x0]) > jump16:
                x1 = min(W, x + width)
                for k in range(x, x1):
                    valid[y, k] = False
                x0 = -1                         # the pixels after the band: the same near surface
                x = x1
                continue
            x0 = x
            x += 1


def _occlusion_edges(raw: np.ndarray, valid: np.ndarray, jump_px: float, band: int, max_gap: int) -> None:
    """Edge band on the near side of the occluded bands, in place.

    Left of a foreground object the background is hidden from the right camera: the matcher leaves a hole
    there (OpenCV's SGBM does), and fattens the foreground into it like into a visible depth jump, but the
    jump has no valid neighbour to be detected by :func:`_edge_mask`.  So on each row, where a hole at most
    ``max_gap`` px wide (the search range) has on its right a pixel nearer by more than ``jump_px`` than the
    pixel on its left, the ``band + 1`` pixels from that one on are dropped: the reach of the edge band
    into the near side of a visible jump (its 3x3 jump mask marks one pixel on each side, dilated by
    ``band``).  ``raw``: int16 fixed-point disparity (x16); ``valid`` (bool) is updated.
    """
    _occlusion_edge_kernel(raw, valid, int(np.floor(jump_px * 16)), int(band) + 1, int(max_gap))


def _visibility_check(raw: np.ndarray, valid: np.ndarray, tol_px: float, margin_px: int = 0) -> np.ndarray:
    """Left-right check from the left disparity alone: visibility (ordering / uniqueness) in the right view.

    A left pixel x with disparity d shows the scene point seen at right column x - d.  If a valid pixel
    x' > x of the same row maps to x' - d' < x - d - ``tol_px``, the two rays cross in front of the right
    camera: the nearer point (x', whose disparity is then larger by more than x' - x) hides the farther
    one, so x cannot be seen in the right image and its match is false (an occlusion, or a mismatch
    behind a nearer surface).  Per row: a reverse running minimum of x - d over the valid pixels.  Pixels
    mapping outside the right image, or so close to its left edge that the matcher's footprint there
    reaches beyond it (x - d < ``margin_px`` - 0.5), are rejected too: a match against the left-border
    padding's replicated pixels is made up.

    Parameters
    ----------
    raw : int16 (H, W)
        The matcher's fixed-point disparity (x16).
    valid : bool (H, W)
        Pixels holding a disparity; updated in place (rejected pixels set False).
    tol_px : float
        Tolerated overlap, pixels (``lr_max_diff_px``).
    margin_px : int
        Columns of the right image's left edge a match must keep clear of (``compute_disparity``:
        ``block // 2 + 1``, the correlation window's half width plus the prefilter's 1-pixel Sobel).

    Returns
    -------
    float32 (H, W)
        The LR confidence term: ``UNCHECKED_LR_CONFIDENCE x exp(-0.5 (o / max(tol, 0.25))^2)`` of the
        overlap ``o = max(0, (x - d) - min_{x' > x} (x' - d'))``, 0 at invalid pixels.  No second match
        confirmed the pixel, so it gets the term of a pixel the StereoBM right view could not test
        (measured on the demo recordings against a term of 1: the RMSE of the map cells of good
        veridicity 5 mm lower on two of them, 2.0-2.8 cm, the RMSE of all cells within 1 mm).
    """
    c_lr = np.empty(raw.shape, np.float32)
    _visibility_kernel(raw, valid, int(np.floor(tol_px * 16)), max(float(tol_px), 0.25), UNCHECKED_LR_CONFIDENCE,
                       int(round((margin_px - 0.5) * 16)), c_lr)
    return c_lr


#: OpenCV's 3x3 chamfer metric of DIST_L2 (cv2.distanceTransform(.., cv2.DIST_L2, 3)), in 1e-4 px: per
#: step 0.955, per diagonal step 1.3693 (exact integers, so the lengths are exact before one rounding)
_CHAMFER_HV, _CHAMFER_DIAG, _CHAMFER_UNIT = 9550, 13693, 1e-4


@numba.njit(cache=True, nogil=True)
def _column_distance(valid, reach):  # pragma: no cover (compiled)
    """int32 (H, W): vertical distance of every pixel to the nearest invalid pixel of its column, capped
    at ``reach`` (row by row, so the loops over a row vectorise)."""
    H, W = valid.shape
    v = np.full((H, W), reach, np.int32)
    run = np.empty(W, np.int32)
    for down in (True, False):                  # rows top to bottom, then bottom to top
        run[:] = reach
        for i in range(H):
            y = i if down else H - 1 - i
            vr = valid[y]
            out = v[y]
            for x in range(W):
                r = min(run[x] + 1, reach)
                r = r if vr[x] else 0
                run[x] = r
                out[x] = min(out[x], r)
    return v


@numba.njit(cache=True, nogil=True)
def _row_chamfer(v, reach, hv, diag):  # pragma: no cover (compiled)
    """int32 (H, W): least chamfer length (x 1e4 px) over the columns within ``reach`` of the offset to
    their nearest invalid pixel (``v``: :func:`_column_distance`); ``reach * hv`` where none is nearer."""
    H, W = v.shape
    out = np.empty((H, W), np.int32)
    far = np.int32(reach * hv)
    dd = np.int32(diag - hv)
    acc = np.empty(W, np.int32)
    for y in range(H):
        vr = v[y]
        acc[:] = far
        for dx in range(-reach + 1, reach):
            adx = np.int32(abs(dx))
            x0, x1 = max(0, -dx), min(W, W - dx)
            src = vr[x0 + dx:x1 + dx]
            dst = acc[x0:x1]
            for k in range(x1 - x0):
                dst[k] = min(dst[k], max(src[k], adx) * hv + min(src[k], adx) * dd)
        out[y] = acc
    return out


@numba.njit(cache=True, nogil=True)
def _combine(dist, far, raw, valid, tsum, lut, c_lr, has_lr, unit, inv_block,
             d_out, conf_out):  # pragma: no cover (compiled)
    """Disparity (NaN where invalid) and confidence; see :func:`_finish`."""
    H, W = raw.shape
    for y in range(H):
        for x in range(W):
            if not valid[y, x]:
                d_out[y, x] = np.float32(np.nan)
                conf_out[y, x] = np.float32(0.0)
            else:
                c = lut[tsum[y, x]]
                t = dist[y, x]
                if t < far:
                    # the float32 distance, then x 1/block in double (as cv2.multiply by a scalar does)
                    c = min(np.float32(np.float64(np.float32(t * unit)) * inv_block), np.float32(1.0)) * c
                if has_lr:
                    c = c * c_lr[y, x]
                conf_out[y, x] = c
                d_out[y, x] = np.float32(raw[y, x]) * np.float32(0.0625)


def _finish(raw: np.ndarray, valid: np.ndarray, tsum: np.ndarray, c_lr: np.ndarray | None,
            block: int) -> tuple[np.ndarray, np.ndarray]:
    """float32 (H, W) disparity (px, NaN where not ``valid``) and confidence.

    Confidence = min(dist / block, 1) x (1 - exp(-tex / TEXTURE_SCALE)) x ``c_lr``, with ``tex`` the
    texture (:func:`_texture_sum`, through its table) and ``dist`` the distance to the nearest invalid
    pixel: OpenCV's 3x3 chamfer approximation of the Euclidean distance
    (``cv2.distanceTransform(valid, cv2.DIST_L2, 3)``: 0.955 per step, 1.3693 per diagonal step),
    computed only up to the block (beyond, the term is 1): the chamfer distance to a point is
    ``0.955 (max - min) + 1.3693 min`` of the offset's |dx|, |dy|, growing with |dy|, so it is the least,
    over the columns within reach, of that length to the column's nearest invalid pixel.  (OpenCV sums
    the steps in float32: its values differ in the last bit or so, <= 2e-7 relative.)
    """
    H, W = raw.shape
    d = np.empty((H, W), np.float32)
    conf = np.empty((H, W), np.float32)
    lr = c_lr if c_lr is not None else np.ones((1, 1), np.float32)
    # offsets with max(|dx|, |dy|) >= reach are >= 0.955 reach >= block px away: the term is 1 there
    reach = int(np.ceil(block / (_CHAMFER_HV * _CHAMFER_UNIT)))
    i32 = np.int32   # int32 lengths: twice the SIMD lanes of int64
    dist = _row_chamfer(_column_distance(valid, i32(reach)), i32(reach), i32(_CHAMFER_HV), i32(_CHAMFER_DIAG))
    _combine(dist, i32(reach * _CHAMFER_HV), raw, valid, tsum, _texture_table(block)[1], lr, c_lr is not None,
             _CHAMFER_UNIT, 1.0 / block, d, conf)
    return d, conf


@numba.njit(cache=True, nogil=True)
def _points_kernel(d, conf, s, doffs, fb32, zmin, zmax, fb, cx, cy, fx, fy, sigma, min_conf,
                   keep_conf):  # pragma: no cover
    """Points of the valid pixels of every s-th row and column; see :func:`disparity_to_points`."""
    H, W = d.shape
    n = 0
    for y in range(0, H, s):
        for x in range(0, W, s):
            den = d[y, x] + doffs
            c = conf[y, x]
            if den > 0 and c > 0 and c >= keep_conf:      # NaN compares False
                z = fb32 / den
                if z >= zmin and z <= zmax:
                    n += 1
    xyz = np.empty((n, 3), np.float32)
    var = np.empty(n, np.float32)
    cf = np.empty(n, np.float32)
    uv = np.empty((n, 2), np.int32)
    k = 0
    for y in range(0, H, s):
        for x in range(0, W, s):
            den = d[y, x] + doffs
            c = conf[y, x]
            if den > 0 and c > 0 and c >= keep_conf:
                z32 = fb32 / den
                if z32 >= zmin and z32 <= zmax:
                    z = np.float64(z32)
                    xyz[k, 0] = (x - cx) * z / fx
                    xyz[k, 1] = (y - cy) * z / fy
                    xyz[k, 2] = z32
                    sz = z * z / fb * sigma
                    var[k] = sz * sz / np.float64(max(c, min_conf))
                    cf[k] = c
                    uv[k, 0] = x
                    uv[k, 1] = y
                    k += 1
    return xyz, var, cf, uv


def _edge_mask(raw: np.ndarray, valid: np.ndarray, jump_px: float) -> np.ndarray:
    """bool (H, W): depth discontinuities, where valid disparities in a 3x3 neighbourhood span > jump_px.

    ``raw`` is the matcher's int16 fixed-point disparity (x16), ``valid`` the pixels that hold one.
    """
    k = np.ones((3, 3), np.uint8)
    mx = cv2.dilate(np.where(valid, raw, np.int16(-32768)), k)
    mn = cv2.erode(np.where(valid, raw, np.int16(32767)), k)
    # saturating int16 difference: exact wherever the neighbourhood holds a real disparity (|d| < 2048 px),
    # and -32768 (no jump) where it holds none (mx = -32768, mn = 32767)
    return cv2.subtract(mx, mn) > int(np.floor(jump_px * 16))


#: largest |Sobel x| counted by the texture measure (StereoBM's prefilter clips at 4 * 31)
_SOBEL_CLIP = 124


def _texture_sum(grey: np.ndarray, block: int) -> np.ndarray:
    """int32 (H, W): the sum of min(|Sobel x|, 124) over a block window (StereoBM's prefilter clip 4*31).

    The texture measure is the mean, ``_texture_table(block)[0][sum]``.
    """
    gx = cv2.convertScaleAbs(cv2.Sobel(grey, cv2.CV_16S, 1, 0, ksize=3))   # exact integers, uint8
    cv2.min(gx, _SOBEL_CLIP, dst=gx)
    return cv2.boxFilter(gx, cv2.CV_32S, (block, block), normalize=False)


_TEX_TABLES: dict = {}


def _texture_table(block: int) -> tuple[np.ndarray, np.ndarray]:
    """(float32 mean |Sobel x| of every window sum, its confidence term 1 - exp(-mean / TEXTURE_SCALE)).

    The means are those of ``cv2.boxFilter(.., cv2.CV_32F, (block, block))`` (float32 sum x float32
    1/block^2, the same rounding) and the terms those of ``cv2.exp``: a table of the at most
    124 block^2 + 1 values instead of an exponential per pixel.
    """
    t = _TEX_TABLES.get(block)
    if t is None:
        tex = np.arange(_SOBEL_CLIP * block * block + 1, dtype=np.float32) * np.float32(1.0 / (block * block))
        c = cv2.exp(cv2.multiply(tex, -1.0 / TEXTURE_SCALE)).ravel()
        c = cv2.subtract(1.0, c).ravel()
        tex.flags.writeable = False
        c.flags.writeable = False
        t = _TEX_TABLES[block] = (tex, c)
    return t


_IMMERKAER = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], np.float32)


def noise_sigma(grey: np.ndarray) -> float:
    """Robust estimate of an image's noise standard deviation, grey levels.

    J. Immerkaer, "Fast noise variance estimation", CVIU 64(2), 1996: the mean
    |Laplacian-difference| response times sqrt(pi/2)/6, taken over 9x9 windows
    and summarised by the 5th percentile (the flattest windows, where texture
    does not inflate the estimate; this under-reads pure noise by about 25 %,
    which ``min_texture_snr`` absorbs).
    """
    resp = cv2.filter2D(grey, cv2.CV_32F, _IMMERKAER)     # exact integers, |.| <= 16 * 255
    np.abs(resp, out=resp)
    # means of the 9x9 windows centred every 3 pixels from (4, 4): 3x3 means of the 3x3-block means
    h, w = resp.shape[0] // 3, resp.shape[1] // 3
    blocks = cv2.resize(resp[:3 * h, :3 * w], (w, h), interpolation=cv2.INTER_AREA)
    loc = cv2.blur(blocks, (3, 3))[1:-1, 1:-1]
    k = max(0, int(0.05 * loc.size) - 1)
    return float(np.partition(loc.ravel(), k)[k]) * float(np.sqrt(np.pi / 2.0) / 6.0)


#: mean |Sobel x| of pure Gaussian noise of unit sigma (the Sobel x kernel's L2 norm sqrt(12) x sqrt(2/pi))
SOBEL_NOISE_GAIN = float(np.sqrt(12.0) * np.sqrt(2.0 / np.pi))


class _Clock:
    """Records milliseconds since the previous call under a name (no-op without a dict)."""

    def __init__(self, out: dict | None):
        self.out = out
        self.t = time.perf_counter()

    def __call__(self, name: str) -> None:
        if self.out is not None:
            t = time.perf_counter()
            self.out[name] = self.out.get(name, 0.0) + (t - self.t) * 1e3
            self.t = t


# ------------------------------------------------------------------ stage
def compute_disparity(left: np.ndarray, right: np.ndarray, params: StereoParams, *,
                      max_disparity: int | None = None, timings: dict | None = None) -> DisparityResult:
    """Filtered disparity and confidence of a rectified pair.

    Parameters
    ----------
    left, right : uint8 (H, W) grey or (H, W, 3) RGB
        Rectified images of the same size (epipolar lines are rows).  Colour is
        converted to grey (measured on Middlebury: the same accuracy, 40 % less time).
    params : StereoParams
        Matcher and filter settings (see :mod:`pipeline.params`).
    max_disparity : int, optional
        Largest disparity searched, pixels; overrides ``params.num_disparities``
        (the search range is rounded up to a multiple of 16).
    timings : dict, optional
        If given, filled with milliseconds per step: ``match``, ``texture``,
        ``lr``, ``edges``, ``speckles``, ``confidence``.

    Returns
    -------
    DisparityResult
        ``disparity`` float32 (H, W) px, NaN where no trustworthy value;
        ``confidence`` float32 (H, W) in [0, 1], 0 where NaN.

    Raises
    ------
    InputError
        Wrong dtype, shape, or images of different sizes; a search range that does
        not fit the image.
    """
    left = _check_image(left, "left image")
    right = _check_image(right, "right image")
    if left.shape[:2] != right.shape[:2]:
        raise InputError("right image", None, f"size {right.shape[1]}x{right.shape[0]} differs from the left "
                         f"image's {left.shape[1]}x{left.shape[0]}")
    lg, rg = to_grey(left), to_grey(right)
    lo, n = _search_range(params, max_disparity, lg.shape[1])
    check_windows(params, lg.shape[1], lg.shape[0], (lo, n))
    block = int(params.block_size) | 1
    clock = _Clock(timings)

    matcher = _matcher(params.algorithm, lo, n, block, params)
    # StereoBM's own left-right check (disp12MaxDiff) works and costs nothing; SGBM's has no effect in
    # OpenCV 5.1 (measured: identical output for -1, 0, 1 in every mode), so SGBM gets the external one
    builtin_lr = params.lr_check and params.algorithm == "bm" and params.lr_matcher == "bm"
    if builtin_lr:
        matcher.setDisp12MaxDiff(max(1, int(round(params.lr_max_diff_px))))
    raw = _match_raw(lg, rg, lo, n, block, params, matcher)
    # a best match on either end of the search range is no verified minimum of the cost (typically a
    # textureless region, e.g. the sky, pulled to the range's end): drop it (with the matcher's "none")
    valid = (raw >= (lo + 1) * 16) & (raw <= (lo + n - 2) * 16)
    clock("match")

    # 1. texture test (StereoBM already applies texture_threshold itself) ...
    tsum = _texture_sum(lg, block)
    floor = 0.0
    if params.algorithm == "sgbm" and params.texture_threshold > 0:
        floor = params.texture_threshold / float(block * block)
    # ... and relative to the image noise: a window whose gradients are no stronger than the sensor noise
    # carries no match (it only inherits one from a textured neighbour: e.g. sky above a wall)
    photometric = params.lr_check and params.lr_matcher == "photometric"
    sigma = noise_sigma(lg) if params.min_texture_snr > 0 or photometric else 0.0
    if params.min_texture_snr > 0:
        floor = max(floor, params.min_texture_snr * SOBEL_NOISE_GAIN * sigma)
    if floor > 0:   # mean >= floor, on the window sums (the table of means is non-decreasing)
        valid &= tsum >= int(np.searchsorted(_texture_table(block)[0], np.float32(floor), "left"))
    clock("texture")

    # 2. left-right consistency
    c_lr = None
    visibility = params.lr_check and params.lr_matcher == "visibility"   # applied after the speckles
    if photometric:
        ratio, outside = _photometric_ratio(lg, rg, raw * np.float32(1.0 / 16.0),
                                            int(params.lr_photo_window_px) | 1, sigma, lo, n)
        thr = float(params.lr_photo_max_ratio)
        valid &= (ratio <= thr) & ~outside
        # agreement term exp(-0.5 (ratio / thr)^2): 0.61 at the threshold, as a 'bm' disagreement at the tolerance
        scale = max(thr, 0.05)
        c_lr = cv2.multiply(ratio, ratio, scale=-0.5 / (scale * scale))
        cv2.exp(c_lr, dst=c_lr)
    elif params.lr_check and not builtin_lr and not visibility:
        raw_right, s = _right_view_raw(lg, rg, lo, n, params)
        d_all = raw * np.float32(1.0 / 16.0)   # every pixel's matcher output, px (no NaN)
        diff, outside = _lr_difference(d_all, raw_right, s, lo, n)
        tol = float(params.lr_max_diff_px) * s   # a right view at 1/s resolution is s times coarser
        reject = diff > tol                      # NaN (untested) compares False
        if params.lr_matcher == "same":
            reject |= np.isnan(diff)
        reject |= outside
        valid &= ~reject
        # agreement term exp(-0.5 (diff / scale)^2); an untested pixel gets UNCHECKED_LR_CONFIDENCE, i.e.
        # the term of the diff that yields it (rejected pixels end with confidence 0 anyway)
        scale = max(tol, 0.25)
        c_lr = np.nan_to_num(diff, copy=False, nan=scale * float(np.sqrt(-2.0 * np.log(UNCHECKED_LR_CONFIDENCE))))
        cv2.multiply(c_lr, c_lr, dst=c_lr, scale=-0.5 / (scale * scale))
        cv2.exp(c_lr, dst=c_lr)
    clock("lr")

    # 3. discontinuity suppression
    if params.edge_suppression:
        edges = _edge_mask(raw, valid, params.edge_jump_px)
        band = int(block * params.edge_band_scale)
        if band > 0:
            k = cv2.getStructuringElement(cv2.MORPH_RECT, (2 * band + 1, 2 * band + 1))
            edges = cv2.dilate(edges.view(np.uint8), k).view(bool)
        valid &= ~edges
    clock("edges")

    # 4. speckles (on the matcher's own fixed-point output, as cv2.filterSpeckles expects)
    if params.speckle_window_px > 0:
        inval = np.int16(-32768)
        fixed = np.where(valid, raw, inval)
        cv2.filterSpeckles(fixed, int(inval), int(params.speckle_window_px),
                           max(1, int(round(params.speckle_range_px * 16.0))))
        valid &= fixed != inval
    clock("speckles")

    # 2'. left-right check from the left view alone, after the edge and speckle filters: an isolated false
    # large disparity would hide a run of good pixels (measured on Middlebury: applied before them, 3.63 %
    # bad-2.0 instead of 3.40 %, the extra rejected pixels being good ones)
    if visibility:
        if params.edge_suppression:
            _occlusion_edges(raw, valid, params.edge_jump_px, int(block * params.edge_band_scale), n + max(lo, 0))
        # a match must keep its footprint (half a window + SGBM's 1-pixel Sobel prefilter) inside the right
        # image: nearer its left edge it is made up from the padding's replicated column (measured on the
        # field and passage demos: 33 values > 10 px too small, i.e. map cells 1-1.7 m below the ground,
        # with a footprint allowed to reach out; none with it kept inside)
        c_lr = _visibility_check(raw, valid, float(params.lr_max_diff_px), block // 2 + 1)
        clock("lr")

    # confidence: texture x distance to holes/edges (in windows) x LR agreement
    # (each term lies in [0, 1]; the distance, and so the confidence, is exactly 0 at invalid pixels)
    d, conf = _finish(raw, valid, tsum, c_lr, block)
    if max_disparity is not None:   # the range searched was rounded up to a multiple of 16: keep what was asked
        over = d > max_disparity    # (NaN compares False)
        d[over] = np.nan
        conf[over] = 0.0
    clock("confidence")
    return DisparityResult(disparity=d, confidence=conf)


def disparity_to_points(disp: DisparityResult, camera: CameraModel, params: StereoParams) -> PointCloud:
    """Reproject the valid pixels of a disparity image to 3-D camera-frame points.

    Parameters
    ----------
    disp : DisparityResult
        Disparity (H, W) of the camera's left image.
    camera : CameraModel
        Intrinsics, baseline and ``doffs_px``: ``Z = fx * B / (d + doffs)``,
        ``X = (u - cx) Z / fx``, ``Y = (v - cy) Z / fy``.
    params : StereoParams
        ``point_stride_px`` (every n-th row and column), ``min_range_m`` /
        ``max_range_m`` (kept depths Z), ``sigma_disparity_px``, ``min_point_confidence``
        (pixels of a lower confidence make no point).

    Returns
    -------
    PointCloud
        ``depth_var = (Z**2 / (fx B) * sigma_d)**2 / max(confidence, 0.05)``, m^2.
    """
    if disp.disparity.shape != disp.confidence.shape or disp.disparity.ndim != 2:
        raise ValueError(f"disparity {disp.disparity.shape} and confidence {disp.confidence.shape} must be "
                         f"2-D images of the same size")
    if disp.disparity.shape != (camera.height, camera.width):
        raise InputError("camera", None, f"a {camera.width}x{camera.height} px camera for a disparity image of "
                                         f"{disp.disparity.shape[1]}x{disp.disparity.shape[0]} px: its points "
                                         "would be placed by another camera's intrinsics")
    fb = float(camera.fx) * float(camera.baseline_m)
    f32 = np.float32
    # float32 depths as the former numpy code gave them (Z = fb / (d + doffs) in float32), the rest in float64
    xyz, var, conf, uv = _points_kernel(
        disp.disparity, disp.confidence, int(params.point_stride_px), f32(camera.doffs_px), f32(fb),
        f32(params.min_range_m), f32(params.max_range_m), fb, float(camera.cx), float(camera.cy),
        float(camera.fx), float(camera.fy), float(params.sigma_disparity_px), f32(MIN_VARIANCE_CONFIDENCE),
        f32(params.min_point_confidence))
    return PointCloud(xyz=xyz, depth_var=var, confidence=conf, uv=uv,
                      top_edge_y_per_z=(-0.5 - float(camera.cy)) / float(camera.fy))


# ------------------------------------------------------------------ files
def pair_to_8bit(left: np.ndarray, right: np.ndarray, bits: int = 8) -> tuple[np.ndarray, np.ndarray, int]:
    """A stereo pair as uint8, 16-bit images scaled by the bits they use.

    Cameras store 10-, 12- or 14-bit pixels in 16-bit words (ROS ``mono16``, 16-bit PNG); keeping the
    top 8 of 16 bits would leave a 12-bit image values 0-15, on which no matcher works.  The shift is
    ``b - 8`` with ``b`` the larger of ``bits`` and the ``bit_length`` of the pair's largest 16-bit value,
    applied to both images alike (a matcher needs the same gain in both).  8-bit images pass unchanged.

    Returns
    -------
    (left, right, b)
        uint8 images and the bits ``b`` used (pass it back as ``bits`` to keep one scale over a stream).

    Raises
    ------
    ValueError
        One image 8-bit and the other 16-bit (their gains cannot be matched).
    """
    wide = [im for im in (left, right) if im.dtype == np.uint16]
    if not wide:
        return left, right, bits
    if len(wide) == 1:
        raise ValueError(f"the left image is {8 * left.dtype.itemsize}-bit and the right one "
                         f"{8 * right.dtype.itemsize}-bit: a pair needs one pixel format (and gain)")
    b = max(8, int(bits), max(int(im.max()) for im in wide).bit_length())
    out = tuple(np.right_shift(im, b - 8).astype(np.uint8) if im.dtype == np.uint16 else im for im in (left, right))
    return out[0], out[1], b


def _read_image(path: Path) -> np.ndarray:
    path = Path(path)
    if not path.is_file():
        raise InputError(path, None, "image file not found")
    img = read_image_file(path)
    if img.shape[0] < 8 or img.shape[1] < 8:
        raise InputError(path, None, f"image too small: {img.shape[1]}x{img.shape[0]}")
    return img


def disparity_files(left_path, right_path, out_path, *, params: Params, max_disparity: int | None = None) -> Path:
    """Disparity of one rectified pair of image files, written as a float32 (H, W) ``.npy`` (NaN = none).

    Parameters
    ----------
    left_path, right_path : path-like
        8- or 16-bit grey or colour images of the same size (a 16-bit pair is scaled to 8 bits by
        :func:`pair_to_8bit`).
    out_path : path-like
        Output ``.npy`` file (its folder must exist).
    params : Params
        Whole parameter tree; ``params.stereo`` is used.
    max_disparity : int, optional
        Largest disparity searched, pixels.

    Returns
    -------
    Path
        ``out_path``.

    Raises
    ------
    InputError
        Missing/unreadable image (naming the file), different image sizes, a bad
        search range (naming the left image), an output inside a file or that is a folder,
        an output that is one of the input images.
    """
    if not str(out_path).strip():    # (an unset shell variable: Path("") would be the current folder)
        raise InputError("--out", None, "is empty (give a file name, e.g. disp.npy)")
    if str(out_path).endswith(("/", os.sep)):   # (Path() drops the slash: "new/" would be written as a file)
        raise InputError(out_path, "--out", "names a folder (it ends with a slash): give a file name, "
                                            f"e.g. {Path(out_path) / 'disp.npy'}")
    left_path, right_path, out_path = Path(left_path), Path(right_path), Path(out_path)
    left, right = _read_image(left_path), _read_image(right_path)     # each names its own file
    try:
        left, right, _ = pair_to_8bit(left, right)
    except ValueError as e:     # a bit depth the left image does not share
        raise InputError(right_path, None, str(e)) from None
    if left.shape[:2] != right.shape[:2]:
        raise InputError(right_path, None, f"size {right.shape[1]}x{right.shape[0]} differs from "
                         f"{left_path} ({left.shape[1]}x{left.shape[0]})")
    check_outputs(out_path.parent)   # (a file in the way of its folder, no permission; missing folders are made)
    if out_path.is_dir():
        raise InputError(out_path, "--out", "is a folder: give a file name, e.g. disp.npy")
    for side, p in (("left", left_path), ("right", right_path)):
        if out_path.exists() and os.path.samefile(out_path, p):
            raise InputError(out_path, "--out", f"is the {side} input image: it would be overwritten with the "
                                                f"disparity; choose another file")
    try:
        _search_range(params.stereo, max_disparity, left.shape[1])
    except InputError as e:     # a range that does not fit: the range is the option's, the width the image's
        if "does not fit" not in e.problem:
            raise
        raise InputError(left_path, e.source, e.problem) from None
    res = compute_disparity(left, right, params.stereo, max_disparity=max_disparity)
    try:
        out_path.parent.mkdir(parents=True, exist_ok=True)
        with open(out_path, "wb") as f:
            np.save(f, res.disparity.astype(np.float32))
    except OSError as e:
        raise InputError(out_path, None, f"cannot write: {e.strerror or e}") from None
    return out_path
