"""Simulated demo recordings: a robot driving through a generated world, rendered in stereo.

:func:`make_recording` builds a scenario's world (:mod:`pipeline.sim.world`),
drives the robot along a short collision-free path from the start pose
(forward about 2 m while turning left and right by up to 20 deg, so the
cameras sweep a wide view), renders every frame with
:func:`pipeline.sim.render.render_stereo` and writes a contract recording
(CONTRACTS.md, "Recording folder") with ``ground_truth.npz`` and the
scenario's default goal.  Everything is seeded: the same (scenario, seed,
frames) gives the same pixels.

:func:`ensure_demo` generates a named demo (:data:`DEMOS`) into
:func:`recordings_dir` on first use; the repository does not commit demo
images.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from pipeline.errors import InputError, parse_json
from pipeline.recording import write_recording
from pipeline.sim.render import _scene, render_stereo
from pipeline.sim.world import CLEAR_X_M, SCENARIOS, World, make_world
from pipeline.types import CameraModel, camera_mount, pose_2d

#: 640x480, 70.8 deg horizontal / 56 deg vertical field of view, 0.12 m baseline
DEFAULT_CAMERA = CameraModel(width=640, height=480, fx=450.0, fy=450.0, cx=319.5, cy=239.5,
                             baseline_m=0.12, doffs_px=0.0)
#: T_body_camera: 0.5 m above the body origin, 0.1 m forward, pitched 20 deg down
DEFAULT_MOUNT = camera_mount(0.5, 20.0, x_m=0.1)
DEFAULT_FRAMES = 30
#: length of the demo drive (m), its speed (m/s) and the amplitude of its heading sweep (rad)
PATH_LENGTH_M = 2.0
SPEED_MPS = 0.4
YAW_SWEEP_RAD = np.radians(20.0)
#: bumped whenever the generator's output changes, so stale demos are regenerated
SIM_VERSION = 2

#: name -> (scenario, seed, frames)
DEMOS = {
    "field": ("field", 0, DEFAULT_FRAMES),
    "passage": ("passage", 0, DEFAULT_FRAMES),
    "hidden_goal": ("hidden_goal", 0, DEFAULT_FRAMES),
    "kerb": ("kerb", 0, DEFAULT_FRAMES),
}
DEFAULT_DEMO = "field"

_NAMES = {
    "field": "rocky field with boxes and a ditch",
    "passage": "narrow passage: a wall with one gap",
    "hidden_goal": "goal hidden behind a wall",
    "kerb": "kerb with a gentle and a steep ramp",
}


def trajectory(world: World, n_frames: int = DEFAULT_FRAMES) -> list[tuple[float, np.ndarray]]:
    """The demo drive: ``n_frames`` body poses from the start pose.

    The robot drives ``PATH_LENGTH_M`` forward at ``SPEED_MPS`` while its
    heading sweeps ``+-YAW_SWEEP_RAD`` (one sine period); the body sits on the
    bare ground (z = ground height at the body origin, level attitude).

    Returns
    -------
    list of (t, T_world_body)
        Time in seconds (increasing), 4x4 float64 pose.
    """
    x0, y0, yaw0 = world.start_pose
    L = min(PATH_LENGTH_M, CLEAR_X_M - 0.2)
    fine = np.linspace(0.0, L, 2001)
    yaw = yaw0 + YAW_SWEEP_RAD * np.sin(2 * np.pi * fine / L)
    ds = np.diff(fine)
    x = x0 + np.concatenate([[0.0], np.cumsum(ds * 0.5 * (np.cos(yaw[1:]) + np.cos(yaw[:-1])))])
    y = y0 + np.concatenate([[0.0], np.cumsum(ds * 0.5 * (np.sin(yaw[1:]) + np.sin(yaw[:-1])))])
    s = np.linspace(0.0, L, n_frames)
    xs, ys, yaws = np.interp(s, fine, x), np.interp(s, fine, y), np.interp(s, fine, yaw)
    zs = world.ground_at(np.stack([xs, ys], axis=1))
    return [(float(sk / SPEED_MPS), pose_2d(xk, yk, ak, zk)) for sk, xk, yk, ak, zk in zip(s, xs, ys, yaws, zs)]


def check_frames(n_frames) -> int:
    """The frame count of a demo drive (``None``: the default), or an InputError naming ``--frames``."""
    if n_frames is None:
        return DEFAULT_FRAMES
    if isinstance(n_frames, bool) or not isinstance(n_frames, (int, np.integer)) or not 1 <= n_frames <= 2000:
        raise InputError("--frames", None, f"expected a whole number of frames between 1 and 2000, got {n_frames!r}")
    return int(n_frames)


def make_recording(scenario: str, out_dir, seed: int = 0, n_frames: int | None = None,
                   progress=True) -> Path:
    """Render a scenario as a contract recording folder.

    Parameters
    ----------
    scenario : str
        One of :data:`pipeline.sim.world.SCENARIOS`.
    out_dir : path
        Created if missing (existing frames of the same names are overwritten).
    seed : int
        World layout and sensor noise seed.
    n_frames : int, optional
        Frames along the demo drive (default 30).
    progress : bool or callable
        Show a tqdm progress bar on stderr; a callable ``progress(done, total)`` is called after each
        rendered frame instead (the app's status line).

    Returns
    -------
    Path
        ``out_dir``.

    Raises
    ------
    InputError
        Unknown scenario (naming the known ones) or a bad frame count.
    """
    n = check_frames(n_frames)
    world = make_world(scenario, seed)
    poses = trajectory(world, n)
    xy = np.array([T[:2, 3] for _, T in poses])
    if world.footprint_collides(xy).any():  # the generator keeps the corridor clear; a bug if not
        raise RuntimeError(f"demo path of {scenario} seed {seed} collides with the world")

    def render(k):
        t, T_wb = poses[k]
        r = render_stereo(world, DEFAULT_CAMERA, T_wb @ DEFAULT_MOUNT, rng=np.random.default_rng([int(seed), k, 99]))
        return t, r.left, r.right, T_wb

    _scene(world)  # build the renderer's per-world tables once, before the worker threads start
    workers = max(1, min(2, os.cpu_count() or 1))

    def frames():
        bar = None
        if progress and not callable(progress):
            from tqdm import tqdm
            bar = tqdm(total=n, desc=f"rendering {scenario}", unit="frame", leave=False)
        try:
            with ThreadPoolExecutor(max_workers=workers) as ex:
                for k, fr in enumerate(ex.map(render, range(n))):
                    if bar is not None:
                        bar.update(1)
                    elif callable(progress):
                        progress(k + 1, n)
                    yield fr
        finally:
            if bar is not None:
                bar.close()

    extra = {"simulator": {"version": SIM_VERSION, "scenario": scenario, "seed": int(seed), "frames": n,
                           "start_pose": list(world.start_pose),
                           "objects": [{k: (list(v) if isinstance(v, tuple) else v) for k, v in o.items()}
                                       for o in world.objects]}}
    return write_recording(Path(out_dir), camera=DEFAULT_CAMERA, T_body_camera=DEFAULT_MOUNT, frames=frames(),
                           name=f"simulated: {_NAMES.get(scenario, scenario)} (seed {seed})",
                           goal_xy=world.goal_xy, ground_truth=world.ground_truth(), extra=extra)


# ----------------------------------------------------------------------- demos
def _repo_recordings() -> Path:
    import pipeline
    return Path(pipeline.__file__).resolve().parent.parent / "recordings"


def _cache_recordings() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "stereo-terrain-planner" / "recordings"


def _writable(d: Path) -> bool:
    try:
        d.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=d, prefix=".write-test-"):
            pass
        return True
    except OSError:
        return False


def recordings_dir() -> Path:
    """Where demos live: the repository's ``recordings/`` folder, or a user cache folder if that is not writable."""
    repo = _repo_recordings()
    if _writable(repo):
        return repo
    return _cache_recordings()


def _is_current(path: Path, scenario: str, seed: int, n: int) -> bool:
    try:
        doc = parse_json((path / "recording.json").read_text(encoding="utf-8"), path / "recording.json")
        sim = doc.get("simulator", {})
        ok = (sim.get("version") == SIM_VERSION and sim.get("scenario") == scenario and sim.get("seed") == seed
              and len(doc.get("frames", [])) == n and (path / "ground_truth.npz").is_file())
        return ok and all((path / f["left"]).is_file() and (path / f["right"]).is_file() for f in doc["frames"])
    except (OSError, ValueError, KeyError, TypeError):
        return False


def ensure_demo(name: str = DEFAULT_DEMO, progress=True) -> Path:
    """Path of a demo recording, generating it deterministically on first use.

    Parameters
    ----------
    name : str
        A key of :data:`DEMOS`.
    progress : bool or callable
        Show a progress bar while generating (or call ``progress(done, total)``: :func:`make_recording`).

    Raises
    ------
    InputError
        Unknown demo name (naming the known ones).
    """
    if name not in DEMOS:
        raise InputError("demo", name, f"unknown demo {name!r}; known: {', '.join(DEMOS)}")
    scenario, seed, n = DEMOS[name]
    for base in (_repo_recordings(), _cache_recordings()):
        if _is_current(base / name, scenario, seed, n):
            return base / name
    base = recordings_dir()
    base.mkdir(parents=True, exist_ok=True)
    target = base / name
    tmp = Path(tempfile.mkdtemp(prefix=f".{name}-", dir=base))
    try:
        make_recording(scenario, tmp, seed=seed, n_frames=n, progress=progress)
        if target.exists():
            if _is_current(target, scenario, seed, n):  # another process finished first
                return target
            shutil.rmtree(target, ignore_errors=True)
        try:
            os.replace(tmp, target)
        except OSError:
            if not _is_current(target, scenario, seed, n):
                raise
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return target


__all__ = ["DEFAULT_CAMERA", "DEFAULT_MOUNT", "DEFAULT_FRAMES", "DEMOS", "DEFAULT_DEMO", "SCENARIOS",
           "trajectory", "make_recording", "recordings_dir", "ensure_demo"]
