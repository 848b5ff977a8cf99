"""Per-frame map analysis time (chessboard, occupancy, cell decomposition, plan) as the map grows.

The app analyses the whole map again at every frame it shows (variance ages with
the odometer, so every cell's veridicity changes each frame), so on a long drive
this cost grows with the area seen.  For a recording (default: the bundled
``field`` demo) the frames are fused in order and, at the chosen frames, each
stage is timed on that frame's map (median over ``--repeats``), with the frame's
map size and its known cells.

Peer, in the same run and on the same input: SciPy's exact Euclidean distance
transform (``scipy.ndimage.distance_transform_edt``) of the occupancy grid's
inflation step, beside ours (:func:`pipeline.grid.distance_to`, OpenCV).

Usage::

    python scripts/bench_analysis.py [RECORDING] [--frames 9 499 999] [--repeats 5]

A long drive to run it on: ``python scripts/make_long_drive.py OUT --frames 1000``
(about 100 m; it takes several minutes to render).
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def _median_ms(fn, repeats: int):
    out, ts = None, []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        ts.append((time.perf_counter() - t0) * 1e3)
    return out, statistics.median(ts)


def main(argv=None) -> int:
    from scipy import ndimage

    from pipeline.decomposition import decompose
    from pipeline.errors import ArgumentParser, InputError
    from pipeline.grid import distance_to
    from pipeline.occupancy import build_occupancy
    from pipeline.planning import plan_path
    from pipeline.recording import open_recording
    from pipeline.session import Session
    from pipeline.sim.recordings import ensure_demo
    from pipeline.terrain import build_chessboard

    ap = ArgumentParser(prog="bench_analysis", description=__doc__.splitlines()[0])
    ap.add_argument("recording", nargs="?", help="recording folder (default: the bundled field demo)")
    ap.add_argument("--frames", type=int, nargs="*", help="frames to time (default: first, middle, last)")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)
    rec = open_recording(args.recording or ensure_demo("field", progress=False))
    n = len(rec)
    frames = sorted(set(args.frames)) if args.frames else sorted({0, n // 2, n - 1})
    for k in frames:
        if not 0 <= k < n:
            raise InputError("--frames", str(k), f"the recording has frames 0..{n - 1}")
    if args.repeats < 1:
        raise InputError("--repeats", str(args.repeats), "must be at least 1")
    s = Session(rec, keep_history=False)
    p = s.params
    print(f"# python scripts/bench_analysis.py {' '.join(sys.argv[1:])}")
    print(f"recording {rec.root} ({n} frames), medians of {args.repeats}")
    print(f"{'frame':>6} {'map cells':>12} {'known':>8} | {'chessboard':>10} {'occupancy':>9} {'decomp':>7} "
          f"{'plan':>6} {'total':>7} ms | inflation EDT: ours {'':>2} SciPy")
    for k in frames:
        s.process(k)
        em = s.elevation(k)
        poses = s.trajectory_poses(k)
        cb, t_cb = _median_ms(lambda: build_chessboard(em, p.terrain), args.repeats)
        occ, t_occ = _median_ms(lambda: build_occupancy(cb, p, robot_xy=poses[-1, :2], visited_xy=poses,
                                                        trail_xy=poses), args.repeats)
        dec, t_dec = _median_ms(lambda: decompose(~occ.occupied, occ.geometry), args.repeats)
        goal = rec.goal_xy if rec.goal_xy is not None else poses[-1, :2] + 3.0
        _, t_plan = _median_ms(lambda: plan_path(occ, dec, s.robot_pose(k), goal, p.planning), args.repeats)
        src = np.pad(occ.raw, 1, constant_values=True)
        _, t_ours = _median_ms(lambda: distance_to(src), args.repeats)
        _, t_scipy = _median_ms(lambda: ndimage.distance_transform_edt(~src), args.repeats)
        H, W = em.geometry.shape
        total = t_cb + t_occ + t_dec + t_plan
        print(f"{k:>6} {f'{H}x{W}':>12} {int(em.known.sum()):>8} | {t_cb:>10.1f} {t_occ:>9.1f} {t_dec:>7.1f} "
              f"{t_plan:>6.1f} {total:>7.1f}    | {t_ours:>17.1f} {t_scipy:>5.1f} = {t_scipy / t_ours:.1f}x",
              flush=True)
    return 0


if __name__ == "__main__":
    from pipeline.errors import run_main
    run_main(main, "bench_analysis")
