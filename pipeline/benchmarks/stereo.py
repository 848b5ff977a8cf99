"""Stereo accuracy and speed: ours against plain OpenCV matchers, timed in the same run.

Accuracy on Middlebury 2014 *Motorcycle* (quarter resolution, as shipped by
scikit-image: ``skimage.data.stereo_motorcycle()``; D. Scharstein et al.,
"High-resolution stereo datasets with subpixel-accurate ground truth", GCPR
2014):

- **bad-2.0**: fraction of the pixels a method gives a value (and that have
  ground truth) whose disparity is more than 2 px off;
- **invalid**: fraction of the pixels with ground truth left without a value.

The search range is the same for every method (the ground truth's maximum,
rounded up to a multiple of 16).  Speed: the same methods on the pair resized
to the rover's 640x480 with the rover's default search range
(``StereoParams.num_disparities``), best of N runs.  When the simulator is
present, also the accuracy on a simulated 640x480 pair against its true
disparity.

Rows: ``plain`` = the bare OpenCV matcher (3-way SGBM, block 5, P1/P2 = 8/32 x block^2,
uniqueness 10, no padding, no filters); ``ours-SGBM (defaults)`` = ``compute_disparity``
with the default ``StereoParams`` (the whole pair padded on the left, texture tests, edge
suppression, speckles, and the left-right check with the right view matched by StereoBM at
full resolution: ``lr_matcher = "bm"``); the other ``ours`` rows change one setting each
(``LR visibility``: ``lr_matcher = "visibility"``, the check from the left disparity alone;
``LR BM half res``: the same at half resolution, ``lr_scale = 2``; ``LR photometric``:
``lr_matcher = "photometric"``, the right image warped by the left disparity and compared;
``strip half res``: ``border_scale = 2``, the left strip matched alone at half horizontal
resolution; ``LR same``: the right view matched by SGBM too; ``no LR``: ``lr_check`` off).
The last line of the Middlebury table checks the target: bad-2.0 <= 3.5 % among matched
pixels with at most 20 % of the ground-truth pixels left without value.  A second table
gives plain SGBM, the defaults and the two cheap LR checks on the same pair with a real
camera pair's imperfections (:func:`perturbations`: right gain, noise, JPEG, a 0.5 px
rectification error).

Run: ``python -m pipeline bench stereo [--quick]``.
"""

from __future__ import annotations

import time
from dataclasses import replace

import cv2
import numpy as np

from pipeline.params import StereoParams
from pipeline.stereo import compute_disparity, raw_disparity, to_grey


def _methods(p: StereoParams) -> dict:
    """name -> f(left, right, max_disparity) -> float32 disparity (NaN none)."""
    bm = replace(p, algorithm="bm", block_size=11, lr_check=True, lr_matcher="bm")  # BM's own LR check is free
    ours = lambda q: (lambda l, r, m: compute_disparity(l, r, q, max_disparity=m).disparity)  # noqa: E731
    return {
        "plain SGBM": lambda l, r, m: raw_disparity(l, r, p, max_disparity=m, algorithm="sgbm", pad=False),
        "plain SGBM (RGB)": lambda l, r, m: _plain_sgbm_rgb(l, r, p, m),
        "plain BM": lambda l, r, m: raw_disparity(l, r, bm, max_disparity=m, algorithm="bm", pad=False),
        "ours-SGBM (defaults)": ours(p),
        "ours, LR visibility": ours(replace(p, lr_check=True, lr_matcher="visibility")),
        "ours, LR BM half res": ours(replace(p, lr_check=True, lr_matcher="bm", lr_scale=2)),
        "ours, LR photometric": ours(replace(p, lr_check=True, lr_matcher="photometric")),
        "ours, strip half res": ours(replace(p, border_scale=2)),
        "ours-SGBM, LR same": ours(replace(p, lr_check=True, lr_matcher="same")),
        "ours-SGBM, no LR": ours(replace(p, lr_check=False)),
        "ours-SGBM, no LR/pad": ours(replace(p, lr_check=False, pad_left_border=False)),
        "ours-BM (+ its LR)": ours(bm),
    }


def _plain_sgbm_rgb(left, right, p: StereoParams, max_disparity):
    """Plain OpenCV SGBM on the colour pair (3-way, block 5, P1/P2 = 8/32 * 3 * block^2)."""
    if left.ndim == 2:
        left, right = (np.repeat(x[:, :, None], 3, axis=2) for x in (left, right))
    n = max(16, -(-(int(max_disparity) - p.min_disparity + 1) // 16) * 16) if max_disparity is not None \
        else max(16, -(-p.num_disparities // 16) * 16)
    b = p.block_size
    m = cv2.StereoSGBM_create(minDisparity=p.min_disparity, numDisparities=n, blockSize=b, P1=24 * b * b,
                              P2=96 * b * b, uniquenessRatio=p.uniqueness_ratio, preFilterCap=15,
                              mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)
    raw = m.compute(left, right)
    d = raw.astype(np.float32) / 16.0
    d[raw < p.min_disparity * 16] = np.nan
    return d


def perturbations(left: np.ndarray, right: np.ndarray, seed: int = 0) -> dict:
    """name -> (left, right): a grey uint8 pair with the imperfections of a real camera pair, seeded.

    Right gain x0.7 and x1.3 (clipped), Gaussian noise of sigma 5 and 10 on both images, JPEG at
    quality 60 on both, and the right image shifted 0.5 px down (a rectification error).
    """
    rng = np.random.default_rng(seed)
    u8 = lambda x: np.clip(np.round(x), 0, 255).astype(np.uint8)  # noqa: E731
    noisy = lambda im, s: u8(im + rng.normal(0.0, s, im.shape))  # noqa: E731
    jpeg = lambda im: cv2.imdecode(cv2.imencode(".jpg", im, [cv2.IMWRITE_JPEG_QUALITY, 60])[1],  # noqa: E731
                                   cv2.IMREAD_GRAYSCALE)
    down = cv2.warpAffine(right, np.float32([[1, 0, 0], [0, 1, 0.5]]), right.shape[::-1], flags=cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_REPLICATE)
    r32 = right.astype(np.float32)
    return {"clean": (left, right), "gain x0.7": (left, u8(r32 * 0.7)), "gain x1.3": (left, u8(r32 * 1.3)),
            "noise 5": (noisy(left, 5), noisy(right, 5)), "noise 10": (noisy(left, 10), noisy(right, 10)),
            "JPEG q60": (jpeg(left), jpeg(right)), "0.5 px down": (left, down)}


def _figures(d, gt) -> tuple[float, float]:
    has = np.isfinite(gt)
    m = np.isfinite(d) & has
    bad = float((np.abs(d[m] - gt[m]) > 2.0).mean()) if m.any() else float("nan")
    return bad, float(1.0 - m.sum() / has.sum())


def _best_time(fns: dict, args, repeats: int) -> dict:
    """Best-of-``repeats`` seconds per function, runs interleaved so load affects all alike, after one
    untimed call each (compiled kernels load on first use: with one repeat, ``bench stereo --quick`` showed
    the defaults at 268 ms a Middlebury pair, 46 ms warm)."""
    ts = {k: [] for k in fns}
    for f in fns.values():
        f(*args)
    for _ in range(repeats):
        for k, f in fns.items():
            t0 = time.perf_counter()
            f(*args)
            ts[k].append(time.perf_counter() - t0)
    return {k: (min(v), float(np.median(v))) for k, v in ts.items()}


def _sim_pair():
    """(left, right, true disparity) of one simulated 640x480 frame, or None if the simulator is absent."""
    try:
        from pipeline.sim.render import render_stereo
        from pipeline.sim.world import make_world
    except ImportError:
        return None
    from pipeline.types import CameraModel, camera_mount, pose_2d
    try:
        from pipeline.sim.recordings import DEFAULT_CAMERA as cam, DEFAULT_MOUNT as mount
    except ImportError:
        cam, mount = CameraModel(640, 480, 450.0, 450.0, 319.5, 239.5, 0.12), camera_mount(0.5, 20.0)
    world = make_world("field", seed=1)
    x, y, yaw = world.start_pose
    T = pose_2d(x, y, yaw, z=float(world.height_at(np.array([[x, y]]))[0])) @ mount
    rs = render_stereo(world, cam, T, rng=np.random.default_rng(5), noise=True)
    return rs.left, rs.right, rs.disparity


def run(quick: bool = False) -> dict:
    from skimage import data as skdata

    p = StereoParams()
    repeats = 3 if quick else 10
    out: dict = {"middlebury": {}, "timing_640x480": {}, "sim": {}}
    methods = _methods(p)

    # ---- accuracy, Middlebury 2014 Motorcycle (quarter resolution)
    left, right, gt = skdata.stereo_motorcycle()
    max_d = int(np.ceil(gt[np.isfinite(gt)].max()))
    lg, rg = to_grey(left), to_grey(right)
    times = _best_time({k: (lambda f: (lambda: f(left, right, max_d)))(f) for k, f in methods.items()}, (),
                       max(1, repeats // 2))
    print(f"Middlebury 2014 Motorcycle, {left.shape[1]}x{left.shape[0]}, disparities 0..{max_d} "
          f"(search range {-(-(max_d + 1) // 16) * 16}); bad-2.0 among matched pixels, invalid among GT pixels")
    print(f"{'method':22s} {'bad-2.0':>8s} {'invalid':>8s} {'ms/pair':>8s}")
    for k, f in methods.items():
        src = (left, right) if "RGB" in k else (lg, rg)
        bad, inv = _figures(f(*src, max_d), gt)
        out["middlebury"][k] = {"bad2": bad, "invalid": inv, "ms": times[k][0] * 1e3}
        print(f"{k:22s} {bad * 100:7.2f}% {inv * 100:7.1f}% {times[k][0] * 1e3:8.1f}")
    mine, ref = out["middlebury"]["ours-SGBM (defaults)"], out["middlebury"]["plain SGBM"]
    ok = mine["bad2"] <= 0.035 and mine["invalid"] <= 0.20
    print(f"target (defaults): bad-2.0 <= 3.5 % among matched with <= 20 % of GT pixels without value: "
          f"{mine['bad2'] * 100:.2f} % / {mine['invalid'] * 100:.1f} % -> {'met' if ok else 'NOT met'} "
          f"(plain SGBM: {ref['bad2'] * 100:.2f} % / {ref['invalid'] * 100:.1f} %)")
    out["units"] = {"bad2": "fraction of the matched pixels", "invalid": "fraction of the pixels with ground truth",
                    "ms": "milliseconds per pair"}
    out["target"] = {"what": "defaults: bad2 <= 0.035 with invalid <= 0.20 on Middlebury Motorcycle", "met": bool(ok)}

    # ---- robustness: the same pair with a real camera's imperfections
    pert = perturbations(lg, rg)
    rows = {k: methods[k] for k in ("plain SGBM", "ours-SGBM (defaults)", "ours, LR visibility",
                                    "ours, LR photometric")}
    print("\nMiddlebury Motorcycle perturbed (right gain, Gaussian noise on both, JPEG q60 on both, right image "
          "shifted down); bad-2.0 / invalid, %")
    print(f"{'method':22s} " + " ".join(f"{k:>12s}" for k in pert))
    out["middlebury_perturbed"] = {}
    for k, f in rows.items():
        cells = []
        for name, (pl, pr) in pert.items():
            bad, inv = _figures(f(pl, pr, max_d), gt)
            out["middlebury_perturbed"].setdefault(k, {})[name] = {"bad2": bad, "invalid": inv}
            cells.append(f"{bad * 100:5.2f}/{inv * 100:4.1f}")
        print(f"{k:22s} " + " ".join(f"{c:>12s}" for c in cells))

    # ---- speed at the rover's size and default search range
    l6 = cv2.resize(lg, (640, 480), interpolation=cv2.INTER_AREA)
    r6 = cv2.resize(rg, (640, 480), interpolation=cv2.INTER_AREA)
    l6c = cv2.resize(left, (640, 480), interpolation=cv2.INTER_AREA)
    r6c = cv2.resize(right, (640, 480), interpolation=cv2.INTER_AREA)
    fns = {k: (lambda f, rgb: (lambda: f(l6c, r6c, None) if rgb else f(l6, r6, None)))(f, "RGB" in k)
           for k, f in methods.items()}
    times = _best_time(fns, (), repeats)
    base = times["plain SGBM"][0]
    print(f"\nspeed, 640x480 grey (Motorcycle resized), search range {p.num_disparities} px, "
          f"best of {repeats} (median), {cv2.getNumThreads()} OpenCV threads")
    print(f"{'method':22s} {'ms/pair':>8s} {'median':>8s} {'x plain SGBM':>13s}")
    for k, (tmin, tmed) in times.items():
        out["timing_640x480"][k] = {"ms": tmin * 1e3, "ms_median": tmed * 1e3, "ratio": tmin / base}
        print(f"{k:22s} {tmin * 1e3:8.1f} {tmed * 1e3:8.1f} {tmin / base:12.2f}x")

    # ---- simulated rover pair
    sim = _sim_pair()
    if sim is None:
        print("\nsimulated pair: pipeline.sim.render not available, skipped")
    else:
        sl, sr, sgt = sim
        print("\nsimulated 640x480 pair ('field', seed 1, start pose), default search range; "
              "bad-2.0 among matched, invalid among pixels with true disparity, sky = values where "
              "there is no surface")
        print(f"{'method':22s} {'bad-2.0':>8s} {'invalid':>8s} {'sky px':>7s}")
        for k, f in methods.items():
            if "RGB" in k:
                continue
            d = f(sl, sr, None)
            bad, inv = _figures(d, sgt)
            sky = int((np.isfinite(d) & ~np.isfinite(sgt)).sum())
            out["sim"][k] = {"bad2": bad, "invalid": inv, "sky_px": sky}
            print(f"{k:22s} {bad * 100:7.2f}% {inv * 100:7.1f}% {sky:7d}")
    return out


if __name__ == "__main__":  # pragma: no cover
    run(quick=True)
