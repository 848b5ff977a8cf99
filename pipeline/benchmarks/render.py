"""Simulator speed: one 640x480 stereo pair per scenario, on one core.

Times :func:`pipeline.sim.render.render_stereo` (ray-marched heightfield,
textured, both cameras, sensor noise) with OpenCV limited to one thread, so
the figure is the single-core cost the foundation issue bounds (<= 2 s per
pair).  The world's renderer tables (:func:`pipeline.sim.render._scene`) are
built once per world outside the timed loop (the cost is also reported), as
:func:`pipeline.sim.recordings.make_recording` does.  Peer timed in the same
run: ``cv2.remap`` of one 640x480 image (the texture lookup the renderer is
built on), to show the renderer's cost in units of one image warp.

Run: ``python -m pipeline bench render``.
"""

from __future__ import annotations

import time

import cv2
import numpy as np

from pipeline.sim.recordings import DEFAULT_CAMERA, DEFAULT_MOUNT, trajectory
from pipeline.sim.render import _scene, render_stereo
from pipeline.sim.world import SCENARIOS, make_world

TARGET_S = 2.0


def _best(fn, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def run(quick: bool = False) -> dict:
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        repeats = 1 if quick else 3
        cam = DEFAULT_CAMERA
        img = np.random.default_rng(0).integers(0, 255, (cam.height, cam.width), dtype=np.uint8)
        mx, my = np.meshgrid(np.arange(cam.width, dtype=np.float32) + 0.37,
                             np.arange(cam.height, dtype=np.float32) + 0.61)
        remap_s = _best(lambda: cv2.remap(img, mx, my, cv2.INTER_LINEAR), 20)
        rows = {}
        print(f"{'scenario':<12} {'world':>8} {'tables':>8} {'pair':>8} {'pair/remap':>11}  (seconds, best of "
              f"{repeats}, 1 thread, {cam.width}x{cam.height})")
        for sc in SCENARIOS:
            t0 = time.perf_counter()
            world = make_world(sc, 0)
            t_world = time.perf_counter() - t0
            t0 = time.perf_counter()
            _scene(world)
            t_tables = time.perf_counter() - t0
            T = trajectory(world, 2)[0][1] @ DEFAULT_MOUNT  # the demo drive's first view
            t_pair = _best(lambda: render_stereo(world, cam, T, rng=np.random.default_rng(1)), repeats)
            rows[sc] = {"world_s": t_world, "tables_s": t_tables, "pair_s": t_pair, "pair_over_remap": t_pair / remap_s}
            print(f"{sc:<12} {t_world:8.3f} {t_tables:8.3f} {t_pair:8.3f} {t_pair / remap_s:11.0f}")
        worst = max(r["pair_s"] for r in rows.values())
        print(f"peer: cv2.remap of one {cam.width}x{cam.height} image {remap_s * 1e3:.2f} ms")
        print(f"slowest pair {worst:.3f} s (target <= {TARGET_S:.1f} s on one core): "
              f"{'met' if worst <= TARGET_S else 'MISSED'}")
        return {"scenarios": rows, "remap_s": remap_s, "worst_pair_s": worst, "target_s": TARGET_S,
                "target": {"what": f"slowest pair <= {TARGET_S:g} s on one core", "met": bool(worst <= TARGET_S)}}
    finally:
        cv2.setNumThreads(threads)
