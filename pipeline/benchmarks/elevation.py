"""Elevation fusion speed: 300k points per frame into the tiled map, against a naive peer.

Synthetic frames: 300,000 stereo-like points of rough ground 0.5-6 m ahead of a camera
0.5 m high, pitched 20 deg down, driving forward 0.1 m per frame (so the map grows and
new tiles are allocated as in a real run).  Timed in the same run (wall time, and for ours
also the CPU time of the thread, which a busy machine distorts less):

- **ours**: :meth:`pipeline.elevation.ElevationMapper.integrate` (world transform, point
  variance, free-space carving, per-cell reduction, gated Kalman fusion into tiles: compiled
  loops, pipeline/_fusion_kernels.py);
- **naive peer**: the obvious implementation of the same per-cell weighted mean
  (``np.unique(..., return_inverse=True)`` + ``np.add.at``) into a dense array, without
  gating, hypotheses or tiles;
- **snapshot**: :meth:`ElevationMapper.snapshot` of the grown map (called once per frame by
  the session).

Target: fusion of 300k points < 10 ms per frame.  Run: ``python -m pipeline bench elevation``.
"""

from __future__ import annotations

import time

import numpy as np

from pipeline.elevation import ElevationMapper
from pipeline.params import ElevationParams
from pipeline.types import camera_mount, invert, pose_2d, transform_points


class _Cloud:
    def __init__(self, xyz, depth_var):
        self.xyz = xyz
        self.depth_var = depth_var
        self.confidence = np.ones(len(xyz), np.float32)
        self.uv = np.zeros((len(xyz), 2), np.int32)
        self.top_edge_y_per_z = (-0.5 - 239.5) / 450.0     # a 640x480 camera's (fx 450): the view-margin test runs


def synthetic_frames(n_frames: int, n_points: int = 300_000, seed: int = 0):
    """(cloud, T_world_camera) pairs of rough ground ahead of a forward-driving camera."""
    rng = np.random.default_rng(seed)
    mount = camera_mount(0.5, 20.0)
    out = []
    for k in range(n_frames):
        T = pose_2d(0.1 * k, 0.0, 0.0) @ mount
        r = np.sqrt(rng.uniform(0.5 ** 2, 6.0 ** 2, n_points))
        a = rng.uniform(-0.6, 0.6, n_points)
        x = 0.1 * k + r * np.cos(a)
        y = r * np.sin(a)
        z = 0.03 * np.sin(3 * x) * np.cos(2 * y)
        pc = transform_points(invert(T), np.column_stack([x, y, z]))
        sz = pc[:, 2] ** 2 / (450.0 * 0.12) * 0.3
        pc *= (1 + rng.normal(0, 1, n_points) * sz / pc[:, 2])[:, None]
        out.append((_Cloud(pc.astype(np.float32), (sz ** 2).astype(np.float32)), T))
    return out


def _naive(cloud, T, res):
    """Per-cell inverse-variance mean with np.unique + np.add.at (the peer)."""
    pw = transform_points(T, cloud.xyz)
    w = 1.0 / (cloud.depth_var.astype(np.float64) + 1e-6)
    ij = np.floor(pw[:, :2] / res).astype(np.int64)
    u, inv = np.unique(ij, axis=0, return_inverse=True)
    inv = inv.ravel()
    sw = np.zeros(len(u))
    swz = np.zeros(len(u))
    np.add.at(sw, inv, w)
    np.add.at(swz, inv, w * pw[:, 2])
    return u, swz / sw


def run(quick: bool = False) -> dict:
    n_frames = 8 if quick else 30
    frames = synthetic_frames(n_frames)
    p = ElevationParams()
    m = ElevationMapper(p)
    ours, ours_cpu, snaps, naive = [], [], [], []
    for k, (cloud, T) in enumerate(frames):
        c0 = time.thread_time()
        t0 = time.perf_counter()
        m.integrate(cloud, T, frame_index=k)
        ours.append(time.perf_counter() - t0)
        ours_cpu.append(time.thread_time() - c0)
        t0 = time.perf_counter()
        emap = m.snapshot()
        snaps.append(time.perf_counter() - t0)
        if k < (3 if quick else 6):
            t0 = time.perf_counter()
            _naive(cloud, T, p.resolution_m)
            naive.append(time.perf_counter() - t0)
    warm = ours[1:] if len(ours) > 1 else ours
    warm_cpu = ours_cpu[1:] if len(ours_cpu) > 1 else ours_cpu
    res = {
        "points_per_frame": int(len(frames[0][0].xyz)),
        "frames": n_frames,
        "ours_ms_median": 1e3 * float(np.median(warm)),
        "ours_ms_min": 1e3 * float(np.min(warm)),
        "ours_cpu_ms_median": 1e3 * float(np.median(warm_cpu)),
        "naive_ms_median": 1e3 * float(np.median(naive)),
        "snapshot_ms_median": 1e3 * float(np.median(snaps)),
        "map_shape": list(emap.geometry.shape),
        "tiles": m.n_tiles,
        "pool_mb": m.memory_bytes / 2 ** 20,
    }
    res["speedup_vs_naive"] = res["naive_ms_median"] / res["ours_ms_median"]
    print(f"{'method':<34} {'ms/frame (median)':>18} {'min':>8}")
    print(f"{'ours (ElevationMapper.integrate)':<34} {res['ours_ms_median']:>18.2f} {res['ours_ms_min']:>8.2f}")
    print(f"{'  same, CPU time of the thread':<34} {res['ours_cpu_ms_median']:>18.2f} {1e3 * min(warm_cpu):>8.2f}"
          f"   (single-threaded numpy: the wall time of a quiet core)")
    print(f"{'naive peer (np.unique + add.at)':<34} {res['naive_ms_median']:>18.2f} {1e3 * min(naive):>8.2f}")
    print(f"{'snapshot of the grown map':<34} {res['snapshot_ms_median']:>18.2f} {1e3 * min(snaps):>8.2f}")
    print(f"{res['points_per_frame']} points/frame, {n_frames} frames; map {res['map_shape']} cells in "
          f"{res['tiles']} tiles ({res['pool_mb']:.1f} MB pool); ours is {res['speedup_vs_naive']:.1f}x "
          f"faster than the naive peer; target < 10 ms/frame: "
          f"{'met' if res['ours_ms_median'] < 10 else 'NOT met'}")
    res["target"] = {"what": "fusion of the frame's points, median ms/frame < 10", "met": res["ours_ms_median"] < 10}
    return res


if __name__ == "__main__":  # pragma: no cover
    run(quick=False)
