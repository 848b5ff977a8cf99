"""Render a long simulated drive as a recording, for scaling tests (memory, per-frame costs, the app).

A field-like world of (length + 10) m x 24 m with rocks and boxes (as in the
``field`` scenario, via :class:`pipeline.sim.world._Builder`) scattered outside
a 1.4 m keep-out around an S-shaped path (amplitude 4 m, period 50 m) along x;
``--frames`` poses evenly spaced along the path, rendered by
:func:`pipeline.sim.render.render_stereo` with the demo camera and mount, and
written with the world's ground truth by :func:`pipeline.recording.write_recording`.

Usage::

    python scripts/make_long_drive.py OUT [--frames 1000] [--length 100]

1000 frames over 100 m take several minutes on two cores; ``scripts/bench_analysis.py OUT``
then times the map analysis as the map grows.
"""

from __future__ import annotations

import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def long_world(length_m: float, seed: int = 7):
    """The world and the path's (x, y, yaw) sampled finely (20001 points)."""
    import pipeline.sim.world as W
    rng = np.random.default_rng([seed, 20261213])
    b = W._Builder(rng, origin_xy=(-5.0, -12.0), size_m=(length_m + 10.0, 24.0))
    b.corridor = (-1e9, -1e9 + 1, 0.0)              # no demo corridor: the keep-out follows the path
    px = np.linspace(0, length_m, 20001)
    py = 4.0 * np.sin(2 * np.pi * px / 50.0)

    def free(x, y, rad):
        return np.min(np.hypot(px - x, py - y)) > rad + 1.4 and b.is_free(x, y, rad, 0.75)

    for k in range(int(length_m * 1.2)):
        h = float(rng.uniform(0.15, 0.6))
        x, y = rng.uniform(1, length_m), rng.uniform(-11, 11)
        if k % 3 == 0:
            lb, wd = rng.uniform(0.3, 0.8), rng.uniform(0.3, 0.7)
            if free(x, y, 0.5 * np.hypot(lb, wd)):
                b.add_prism("box", x, y, lb, wd, rng.uniform(0, np.pi / 2), h)
        elif free(x, y, max(0.18, 1.5 * h)):
            b.add_rock(rng, x, y, h)
    world = W.World(geometry=b.geom, height=b.height, obstacle=b.obstacle, scenario="field", seed=seed,
                    start_pose=(0.0, 0.0, 0.0), goal_xy=(length_m + 3.0, 0.0), ground=b.ground,
                    objects=b.objects, texture_seed=int(rng.integers(0, 2**31 - 1)))
    yaw = np.arctan2(np.gradient(py), np.gradient(px))
    return world, px, py, yaw


def main(argv=None) -> int:
    from pipeline.errors import ArgumentParser, InputError, check_outputs
    from pipeline.recording import write_recording
    from pipeline.sim.recordings import DEFAULT_CAMERA, DEFAULT_MOUNT, SPEED_MPS
    from pipeline.sim.render import _scene, render_stereo
    from pipeline.types import pose_2d

    ap = ArgumentParser(prog="make_long_drive", description=__doc__.splitlines()[0])
    ap.add_argument("out", help="recording folder to write")
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--length", type=float, default=100.0, help="path length along x, metres")
    args = ap.parse_args(argv)
    if args.frames < 2:
        raise InputError("--frames", str(args.frames), "must be at least 2")
    if not 5.0 <= args.length <= 1000.0:
        raise InputError("--length", str(args.length), "must be between 5 and 1000 m")
    check_outputs(Path(args.out))
    world, px, py, yaw = long_world(args.length)
    s = np.linspace(0, args.length, args.frames)
    xs, ys, yaws = np.interp(s, px, px), np.interp(s, px, py), np.interp(s, px, yaw)
    zs = world.ground_at(np.stack([xs, ys], 1))
    assert not world.footprint_collides(np.stack([xs, ys], 1)).any()
    poses = [(float(sk / SPEED_MPS * 0.5), pose_2d(a, b, c, d)) for sk, a, b, c, d in zip(s, xs, ys, yaws, zs)]
    _scene(world)
    t0 = time.time()

    def render(k):
        t, T = poses[k]
        r = render_stereo(world, DEFAULT_CAMERA, T @ DEFAULT_MOUNT, rng=np.random.default_rng([7, k, 99]))
        if k % 50 == 0:
            print(f"frame {k} of {args.frames}, {time.time() - t0:.0f} s", flush=True)
        return t, r.left, r.right, T

    def frames():
        with ThreadPoolExecutor(2) as ex:
            yield from ex.map(render, range(args.frames))

    write_recording(args.out, camera=DEFAULT_CAMERA, T_body_camera=DEFAULT_MOUNT, frames=frames(),
                    name=f"long S drive ({args.length:g} m)", goal_xy=world.goal_xy,
                    ground_truth=world.ground_truth())
    print(f"wrote {args.out}: {args.frames} frames in {time.time() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    from pipeline.errors import run_main
    run_main(main, "make_long_drive")
