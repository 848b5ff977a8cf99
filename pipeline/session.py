"""The stateful driver: frames in order, a stage cache, timings.

A :class:`Session` owns one recording and runs the pure stages over it:

* per frame (incremental, in order): stereo -> points -> elevation fusion; the
  blocks of the map each frame changed are kept (:class:`pipeline.elevation.MapHistory`),
  so the map as it was after any frame can be shown again, exactly, with memory
  proportional to the cells the frames touched rather than to frames x map area;
* per request: terrain (chessboard) -> occupancy -> decomposition, cached by
  (frame, terrain/planning parameters); planning, cached by (frame, goal,
  parameters).  An edit of h_max therefore reruns only terrain and what
  follows, a new goal only planning.

Changing stereo or elevation parameters invalidates the fused maps (they are
rebuilt from the first frame on the next request).  All public methods are
thread-safe (one lock); the app calls them from a single worker thread.
"""

from __future__ import annotations

import dataclasses
import json
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pipeline.errors import InputError, check_coordinates, check_outputs
from pipeline.outputs import write_outputs
from pipeline.params import Params
from pipeline.recording import Recording, open_recording
from pipeline.types import yaw_of


@dataclass(frozen=True)
class FrameProducts:
    """What one frame's perception produced (for display and inspection)."""

    index: int
    left: np.ndarray            # uint8 (H, W)
    disparity: object           # pipeline.stereo.DisparityResult
    T_world_body: np.ndarray    # (4, 4)
    T_world_camera: np.ndarray  # (4, 4)
    n_points: int
    valid_fraction: float       # fraction of pixels with a disparity


@dataclass(frozen=True)
class Analysis:
    """Terrain analysis of the map at one frame under one parameter set."""

    frame: int
    chessboard: object          # pipeline.terrain.Chessboard
    occupancy: object           # pipeline.occupancy.OccupancyGrid
    decomposition: object       # pipeline.decomposition.CellDecomposition
    timings_ms: dict = field(default_factory=dict)


class _LRU(OrderedDict):
    """Least-recently-used cache of at most ``size`` entries and, with ``max_bytes``, at most that
    many bytes of numpy arrays (:func:`_nbytes` of each value; the newest entry is always kept)."""

    def __init__(self, size: int, max_bytes: int | None = None):
        super().__init__()
        self.size = size
        self.max_bytes = max_bytes
        self.bytes = 0
        self._sizes: dict = {}

    def get_or(self, key, make):
        if key in self:
            self.move_to_end(key)
            return self[key]
        val = make()
        self._put(key, val, self._size_of(val), keep=())
        return val

    def clear(self):
        super().clear()
        self._sizes.clear()
        self.bytes = 0

    def put_keeping(self, key, value, keep) -> bool:
        """Add ``value`` if it fits beside the entries ``keep`` alone, evicting (oldest first) only
        entries not in ``keep``; returns whether it was added."""
        keep = {k for k in keep if k in self}
        n = self._size_of(value)
        if len(keep) + 1 > self.size or (self.max_bytes is not None and
                                         sum(self._sizes.get(k, 0) for k in keep) + n > self.max_bytes):
            return False
        self._put(key, value, n, keep)
        return True

    def _size_of(self, value) -> int:
        return _nbytes(value) if self.max_bytes is not None else 0

    def _put(self, key, value, n: int, keep) -> None:
        """Evict entries not in ``keep``, oldest first, until ``value`` (``n`` bytes) fits (or only it and
        ``keep`` would be left: the newest entry is always kept), then add it."""
        for old in [k for k in self if k not in keep]:
            if len(self) + 1 <= self.size and (self.max_bytes is None or self.bytes + n <= self.max_bytes):
                break
            del self[old]
            self.bytes -= self._sizes.pop(old, 0)
        self[key] = value
        if self.max_bytes is not None:
            self._sizes[key] = n
            self.bytes += n


def _nbytes(obj, depth: int = 0) -> int:
    """Bytes of the numpy arrays an object holds (through dataclass fields, dicts, lists; 3 levels)."""
    if isinstance(obj, np.ndarray):
        return int(obj.nbytes)
    if depth >= 3:
        return 0
    if hasattr(obj, "__dataclass_fields__"):
        return sum(_nbytes(getattr(obj, f, None), depth + 1) for f in obj.__dataclass_fields__)
    if isinstance(obj, dict):
        return sum(_nbytes(v, depth + 1) for v in obj.values())
    if isinstance(obj, (list, tuple)):
        return sum(_nbytes(v, depth + 1) for v in obj)
    return 0


def _ms(t0: float) -> float:
    return (time.perf_counter() - t0) * 1000.0


class Session:
    """Run the pipeline over a recording, incrementally and with caching.

    Parameters
    ----------
    recording : Recording
        An opened (validated) recording.
    params : Params, optional
        Defaults when omitted.
    frame_indices : sequence of int, optional
        Which of the recording's frames to use, in order (default: all).
    skip_unreadable : bool
        A frame whose images cannot be read (damaged or deleted since the recording was opened)
        is skipped with a warning, as a frame that saw nothing (its pose still counts), instead of
        raising :class:`InputError` (what ``run`` does: the app skips, so one bad image does not stop
        every later frame).
    keep_history : bool
        Keep every frame's map (:class:`pipeline.elevation.MapHistory`, about one view's worth of
        cells per frame) so any past frame can be shown again.  ``run`` needs only the last frame's
        and passes False: then only the latest fused frame's map can be asked for, and memory stays
        proportional to the area seen rather than growing with every frame.
    """

    #: bytes of analyses kept (chessboards, occupancy grids, decompositions); beyond, the least recently
    #: used are dropped and recomputed on request (~1 MB each on the field demo's 98 m^2 map)
    ANALYSIS_CACHE_BYTES = 768 * 2 ** 20
    #: dense maps kept ready (rebuilt from the history otherwise, ~2 ms on field)
    MAP_CACHE_FRAMES = 8

    def __init__(self, recording: Recording, params: Params | None = None, frame_indices=None,
                 skip_unreadable: bool = False, keep_history: bool = True):
        if isinstance(recording, (str, Path)):      # a folder: opened (and checked) here
            recording = open_recording(recording)
        self.recording = recording
        self.keep_history = bool(keep_history)
        self.skip_unreadable = bool(skip_unreadable)
        self.skipped: set[int] = set()          # frames (k) skipped as unreadable
        self.params = params or Params()
        self.frame_indices = list(range(len(recording))) if frame_indices is None else list(frame_indices)
        if not self.frame_indices:
            raise InputError(recording.root, "frames", "the frame selection is empty")
        n = len(recording)
        bad = [i for i in self.frame_indices
               if isinstance(i, (bool, np.bool_)) or not (isinstance(i, (int, np.integer)) and -n <= i < n)]
        if bad:
            raise InputError(recording.root, "frames", f"frame index {bad[0]!r} is not one of the recording's "
                                                       f"{n} frames (0 to {n - 1}, or -{n} to -1 from the end)")
        self.frame_indices = [int(i) % n for i in self.frame_indices]
        self._check_search_range()
        self._lock = threading.RLock()
        self._poses = None                      # (n_frames, 3) x, y, yaw of every frame, on first use
        self._products = _LRU(12)
        # analyses and plans of every frame fit (playback and scrubbing revisit them all; the fused
        # maps themselves are kept per frame anyway)
        self._analysis = _LRU(max(24, self.n_frames + 8), self.ANALYSIS_CACHE_BYTES)
        # chessboards by (frame, what they read): an occupancy-only edit reuses one (also in the analyses'
        # budget: they are shared with them)
        self._boards = _LRU(16, self.ANALYSIS_CACHE_BYTES // 8)
        self._plans = _LRU(max(64, 2 * self.n_frames + 8))
        self.timings: dict[str, list[float]] = {}
        self.warnings: list[str] = []           # every warning given, in order (``run`` prints them all)
        self._param_warnings: dict[str, list[str]] = {}     # the latest of each kind that follows the parameters
        self._superseded: set[str] = set()      # warnings of those kinds that the parameters now in force undo
        self._viewpoints: dict = {}             # (move, turn rule) -> viewpoint_counts of the frames used
        self._fused_views: list[int] = []       # the mapper's viewpoints after each fused frame
        self._ground_planes: list = []          # the mount check's planes of the first frames (done once)
        self._mount_checked = False
        self.warnings += self.recording.geometry_warnings()
        self._warn_search_range()
        self._warn_viewpoints()
        self._reset_fusion()

    # ------------------------------------------------------------ basics
    @property
    def n_frames(self) -> int:
        return len(self.frame_indices)

    @property
    def n_processed(self) -> int:
        return self._n_fused

    @property
    def map_history_bytes(self) -> int:
        """Bytes the per-frame maps take (see :class:`pipeline.elevation.MapHistory`)."""
        return self._history.nbytes if self._history is not None else 0

    def prefetch_analysis(self, k: int, params: Params | None = None) -> bool:
        """Analyse frame k under ``params`` ahead of a request and keep it, unless keeping it would drop
        an analysis made under the same parameters (analyses under other parameters go first, being
        older).  Returns whether it is kept: False means the cache is full for these parameters, and
        prefetching should stop (the analysis made to find out is not kept)."""
        params = params or self.params
        k = self._check_k(k)
        with self._lock:
            if not self._same_perception(params):
                self.set_params(params)
            key = self._analysis_key(k, params)
            if key in self._analysis:
                return True
            an = self._analyse(k, self.elevation(k), params)
            return self._analysis.put_keeping(key, an, [kk for kk in self._analysis if kk[1:] == key[1:]])

    def frame(self, k: int):
        return self.recording.frames[self.frame_indices[self._check_k(k)]]

    def T_world_camera(self, k: int) -> np.ndarray:
        return self.frame(k).T_world_body @ self.recording.T_body_camera

    def robot_pose(self, k: int) -> tuple[float, float, float]:
        T = self.frame(k).T_world_body
        return float(T[0, 3]), float(T[1, 3]), yaw_of(T)

    def trajectory(self, k: int) -> np.ndarray:
        """Body positions of frames 0..k, float64 (k+1, 2)."""
        return self._pose_table()[:self._check_k(k) + 1, :2].copy()

    def trajectory_poses(self, k: int) -> np.ndarray:
        """Body poses ``x, y, yaw`` of frames 0..k, float64 (k+1, 3)."""
        return self._pose_table()[:self._check_k(k) + 1].copy()

    def _pose_table(self) -> np.ndarray:
        """``x, y, yaw`` of every frame, float64 (n_frames, 3), made once (asked for by every analysis and
        render: a loop over all earlier frames each time would grow with them)."""
        if self._poses is None:
            self._poses = np.array([self.robot_pose(i) for i in range(self.n_frames)],
                                   dtype=np.float64).reshape(-1, 3)
        return self._poses

    def _check_k(self, k: int) -> int:
        if int(k) != k:             # (1.7 was taken for frame 1)
            raise IndexError(f"frame {k!r} is not a whole number")
        k = int(k)
        if k < 0:
            k += self.n_frames
        if not 0 <= k < self.n_frames:
            raise IndexError(f"frame {k} outside 0..{self.n_frames - 1}")
        return k

    def _time(self, stage: str, ms: float):
        self.timings.setdefault(stage, []).append(ms)

    # ------------------------------------------------------------ params
    def set_params(self, params: Params) -> None:
        """Use new parameters; refuse the fused maps only when perception changed."""
        with self._lock:
            same = self._same_perception(params)
            stereo_changed = params.stereo != self.params.stereo
            if stereo_changed:
                self._check_search_range(params)      # refused: the session is left as it was
            old = self.params
            self.params = params
            if stereo_changed:
                self._warn_search_range()
            if params.elevation != old.elevation or params.terrain.min_veridicity != old.terrain.min_veridicity:
                self._warn_viewpoints()
            if not same:
                self._reset_fusion()      # (builds the mapper from the new self.params)

    def _check_search_range(self, params: Params | None = None) -> None:
        check_search_range_fits(self.recording, params or self.params)

    def _warn_search_range(self) -> None:
        """Warn when the stereo search range cannot hold the ground the recording's camera sees."""
        from pipeline.stereo import search_range_warnings
        rec = self.recording
        self._warn_for_params("search range", [f"{rec.root}: {w}" for w in
                                               search_range_warnings(rec.camera, rec.T_body_camera,
                                                                     self.params.stereo)])

    def _warn_for_params(self, kind: str, ws: list[str]) -> None:
        """Give the warnings of one ``kind`` that follows the parameters (the stereo search range, the
        viewpoints): ``ws`` are those of the parameters now in force, and the kind's earlier ones that
        ``ws`` does not repeat are no longer :attr:`warnings_in_force`."""
        old = self._param_warnings.get(kind, [])
        self._superseded |= set(old) - set(ws)
        self._superseded -= set(ws)
        self._param_warnings[kind] = ws
        self.warnings += [w for w in ws if w not in old]

    @property
    def warnings_in_force(self) -> list[str]:
        """:attr:`warnings` less those the parameters in force undo (a search range warned of, then
        widened): what a viewer that opens now is told (a new tab was shown a warning of parameters
        reset since, QA)."""
        return list(dict.fromkeys(w for w in self.warnings if w not in self._superseded))   # (once each)

    def _viewpoint_bound(self, params: Params, upto: int | None = None) -> tuple[int, int, float, float]:
        """(independent viewpoints of the frames used (those fused by timeline frame ``upto``, if given),
        ``agree_frames``, the veridicity bound they allow, ``terrain.min_veridicity``) under ``params``."""
        from pipeline.elevation import viewpoint_counts
        rec, ep = self.recording, params.elevation
        if upto is not None and upto < len(self._fused_views) and ep == self.params.elevation:
            # fused: the mapper's own count (a frame that fused no cell keeps no viewpoint, which the
            # poses alone cannot tell)
            n, a = self._fused_views[upto], int(ep.agree_frames)
            return n, a, min(n, a) / a, float(params.terrain.min_veridicity)
        key = (ep.independent_move_m, ep.independent_turn_deg)
        counts = self._viewpoints.get(key)
        if counts is None:      # (once per rule: a plan asks on every edit and click)
            counts = self._viewpoints[key] = viewpoint_counts(
                [rec.frames[i].T_world_body @ rec.T_body_camera for i in self.frame_indices], ep)
        n = int(counts[-1 if upto is None else upto])
        a = int(ep.agree_frames)
        return n, a, min(n, a) / a, float(params.terrain.min_veridicity)

    def _warn_viewpoints(self) -> None:
        """Warn when no cell can reach ``terrain.min_veridicity``: too few independent viewpoints (a camera
        that never moves, a single frame), or a threshold of 1 or more, so every cell is poor and nothing
        can be planned."""
        self._warn_for_params("viewpoints", self._viewpoint_warnings())

    def _viewpoint_warnings(self) -> list[str]:
        """The warning of :meth:`_warn_viewpoints` under the parameters in force, if any."""
        rec, ep = self.recording, self.params.elevation
        n, a, best, need = self._viewpoint_bound(self.params)
        if best > need:
            return []
        if n >= a:      # enough viewpoints: the threshold itself is out of reach
            return [
                f"{rec.root}: terrain.min_veridicity = {need:g} cannot be reached: a cell's veridicity stays below "
                f"1 (it falls with the variance of its height), so every cell is poorly measured and the planner "
                f"takes all the ground for unknown; set it below 1 (default {Params().terrain.min_veridicity:g})"]
        return [
            f"{rec.root}: the camera gives {n} independent viewpoint(s) in the {self.n_frames} frame(s) used "
            f"(it moves less than elevation.independent_move_m = {ep.independent_move_m:g} m and turns less "
            f"than {ep.independent_turn_deg:g} deg between them): a cell's veridicity stays below "
            f"{n}/{a} = {best:.2f}, which does not reach terrain.min_veridicity = {need:g}, so every cell is "
            f"poorly measured and no path can be planned on it. A terrain.min_veridicity below {best:.2f} lets "
            "the nearer, better measured cells count (weak measurements all the same), but a robot that has not "
            "driven stays cut off from them by its cameras' blind zone: the recording needs frames from a "
            "moving camera"]

    def _reset_fusion(self):
        from pipeline.elevation import ElevationMapper, MapHistory
        self._mapper = ElevationMapper(self.params.elevation)
        self._history = MapHistory(self._mapper) if self.keep_history else None
        self._n_fused = 0
        self._fused_views = []
        if not self._mount_checked:
            self._ground_planes = []            # (the frames are fused again: each counts once)
        self._maps = _LRU(self.MAP_CACHE_FRAMES)
        self._products.clear()
        self._analysis.clear()
        self._boards.clear()
        self._plans.clear()

    # ------------------------------------------------------------ perception
    def _perceive(self, k: int) -> tuple[FrameProducts, object]:
        from pipeline.stereo import compute_disparity, disparity_to_points
        fr = self.frame(k)
        t0 = time.perf_counter()
        try:
            left, right = fr.load_pair(grey=True)
        except InputError as e:
            if not self.skip_unreadable:
                raise
            return self._unreadable(k, fr, e)
        self._time("load_ms", _ms(t0))
        t0 = time.perf_counter()
        disp = compute_disparity(left, right, self.params.stereo)
        self._time("stereo_ms", _ms(t0))
        t0 = time.perf_counter()
        pts = disparity_to_points(disp, self.recording.camera, self.params.stereo)
        self._time("points_ms", _ms(t0))
        valid = float(np.isfinite(disp.disparity).mean())
        T_wc = fr.T_world_body @ self.recording.T_body_camera
        prod = FrameProducts(k, left, disp, fr.T_world_body, T_wc, int(len(pts.xyz)), valid)
        if valid < 0.02:
            self.warnings.append(f"{fr.left_path}: almost no valid disparity ({valid:.1%} of pixels); "
                                 "this frame adds (almost) nothing to the map")
        else:
            self._check_depths(fr, disp, pts)
        return prod, pts

    def _unreadable(self, k: int, fr, err: InputError) -> tuple[FrameProducts, object]:
        """What a frame whose images cannot be read gives with ``skip_unreadable``: nothing seen."""
        from pipeline.stereo import DisparityResult, PointCloud
        if k not in self.skipped:
            self.skipped.add(k)
            self.warnings.append(f"{err}; frame {k + 1} of the timeline is skipped (it adds nothing to the map)")
        cam = self.recording.camera
        disp = DisparityResult(disparity=np.full((cam.height, cam.width), np.nan, np.float32),
                               confidence=np.zeros((cam.height, cam.width), np.float32))
        pts = PointCloud(xyz=np.zeros((0, 3), np.float32), depth_var=np.zeros(0, np.float32),
                         confidence=np.zeros(0, np.float32), uv=np.zeros((0, 2), np.int32))
        T_wc = fr.T_world_body @ self.recording.T_body_camera
        left = np.zeros((cam.height, cam.width), np.uint8)
        return FrameProducts(k, left, disp, fr.T_world_body, T_wc, 0, 0.0), pts

    def _check_depths(self, fr, disp, pts) -> None:
        """Warn when a frame's disparities exist but almost none make a point in the depth range:
        typically a baseline in millimetres or a focal length off by a factor (the map stays empty)."""
        sp = self.params.stereo
        stride = max(int(sp.point_stride_px), 1)
        d = disp.disparity[::stride, ::stride]
        n_valid = int(np.isfinite(d).sum())
        if n_valid == 0 or len(pts.xyz) >= 0.05 * n_valid:
            return
        cam = self.recording.camera
        with np.errstate(divide="ignore", invalid="ignore"):
            # (in float64: with float32 disparities a focal length of 1e-300 underflowed to depths of 0 and
            # the warning blamed the signs)
            z = float(cam.fx) * float(cam.baseline_m) / (d[np.isfinite(d)].astype(np.float64) + float(cam.doffs_px))
        where = f"{fr.left_path}: only {len(pts.xyz)} of {n_valid} pixels with a disparity make a 3-D point"
        if not np.any(z > 0):
            self.warnings.append(f"{where}: fx * baseline_m / (disparity + doffs_px) is never positive; "
                                 f"check the signs of camera.baseline_m and camera.doffs_px")
            return
        zm = float(np.median(z[z > 0]))
        if sp.min_range_m <= zm <= sp.max_range_m:     # most depths in range: the points went elsewhere
            return
        hint = ("raise stereo.max_range_m for a distant scene" if zm > sp.max_range_m else
                "lower stereo.min_range_m for a near scene")
        self.warnings.append(
            f"{where}: their median depth fx * baseline_m / (disparity + doffs_px) is {zm:.3g} m, outside "
            f"stereo.min_range_m..max_range_m ({sp.min_range_m:g}..{sp.max_range_m:g} m); check "
            f"camera.baseline_m (metres) and camera.fx, or {hint}")

    def _check_mount(self, k: int, pts) -> None:
        """Once per session: whether the ground the first frames see lies where ``T_body_camera`` puts it
        (:func:`pipeline.importers.ground_plane.mount_check_warnings`; a wrong baseline or a calibration of
        another image size maps every height wrong with no other sign)."""
        from pipeline.importers import ground_plane as gp
        if self._mount_checked:
            return
        if len(pts) >= 200:
            self._ground_planes.append(gp.seen_ground(pts.xyz, self.recording.T_body_camera))
        if len([p for p in self._ground_planes if p is not None]) >= gp.MOUNT_CHECK_FRAMES or \
                k == self.n_frames - 1 or len(self._ground_planes) >= 4 * gp.MOUNT_CHECK_FRAMES:
            self._mount_checked = True
            self.warnings += gp.mount_check_warnings(self._ground_planes, self.recording.T_body_camera,
                                                     self.recording.root / "recording.json")

    def process(self, upto: int) -> None:
        """Fuse frames 0..upto (those already fused are skipped)."""
        upto = self._check_k(upto)
        with self._lock:
            while self._n_fused <= upto:
                k = self._n_fused
                t_frame = time.perf_counter()
                prod, pts = self._perceive(k)
                self._check_mount(k, pts)
                t0 = time.perf_counter()
                self._mapper.integrate(pts, prod.T_world_camera, frame_index=k,
                                       camera_position_world=prod.T_world_camera[:3, 3])
                self._time("fusion_ms", _ms(t0))
                self._fused_views.append(self._mapper.n_viewpoints)
                t0 = time.perf_counter()
                if self._history is not None:
                    self._history.record(self._mapper)
                else:       # only the latest map is kept: the previous frame's is no longer available
                    self._maps.clear()
                self._time("snapshot_ms", _ms(t0))      # (kept in timings.json either way)
                self._n_fused += 1
                self._products[k] = prod
                while len(self._products) > self._products.size:
                    self._products.popitem(last=False)
                self._time("frame_ms", _ms(t_frame))

    def elevation(self, k: int):
        """The fused elevation map as it was after frame k."""
        k = self._check_k(k)
        with self._lock:
            self.process(k)
            if self._history is not None:
                return self._maps.get_or(k, lambda: self._history.snapshot(k))
            if k != self._n_fused - 1:
                raise ValueError(f"frame {k}'s map was not kept (keep_history=False keeps only the latest "
                                 f"fused frame's, {self._n_fused - 1})")
            return self._maps.get_or(k, self._mapper.snapshot)

    def frame_products(self, k: int) -> FrameProducts:
        """Left image and disparity of frame k (recomputed if evicted)."""
        k = self._check_k(k)
        with self._lock:
            self.process(k)
            if k in self._products:
                self._products.move_to_end(k)
                return self._products[k]
            prod, _ = self._perceive(k)
            self._products[k] = prod
            while len(self._products) > self._products.size:
                self._products.popitem(last=False)
            return prod

    # ------------------------------------------------------------ analysis
    def analysis(self, k: int, params: Params | None = None) -> Analysis:
        """Chessboard, occupancy and cell decomposition of the map at frame k."""
        params = params or self.params
        k = self._check_k(k)
        with self._lock:
            if not self._same_perception(params):
                self.set_params(params)
            emap = self.elevation(k)
            return self._analysis.get_or(self._analysis_key(k, params), lambda: self._analyse(k, emap, params))

    def _same_perception(self, params: Params) -> bool:
        """Whether ``params`` fuse the maps the session holds (their stereo and elevation parts agree)."""
        return (params.stereo, params.elevation) == (self.params.stereo, self.params.elevation)

    @staticmethod
    def _analysis_key(k: int, params: Params) -> tuple:
        """What an analysis depends on: the terrain parameters and the two planning ones the occupancy grid
        reads (an edit of the sight distance, the via-point rule or the sample spacing replans only)."""
        return (k, params.terrain, params.planning.robot_radius_m, params.planning.footprint_known)

    @staticmethod
    def _plan_key(k: int, goal: tuple, params: Params) -> tuple:
        return (k, goal, params.terrain, params.planning)

    def has_analysis(self, k: int, params: Params | None = None) -> bool:
        """Whether :meth:`analysis` of frame k under ``params`` would come from the cache."""
        params = params or self.params
        with self._lock:
            return self._same_perception(params) and self._analysis_key(self._check_k(k), params) in self._analysis

    def has_plan(self, k: int, goal_xy, params: Params | None = None) -> bool:
        """Whether :meth:`plan` of frame k to ``goal_xy`` under ``params`` would come from the cache."""
        params = params or self.params
        goal = (float(goal_xy[0]), float(goal_xy[1]))
        with self._lock:
            return self._same_perception(params) and self._plan_key(self._check_k(k), goal, params) in self._plans

    def _analyse(self, k: int, emap, params: Params) -> Analysis:
        from pipeline.decomposition import decompose
        from pipeline.occupancy import build_occupancy
        from pipeline.terrain import build_chessboard, chessboard_key
        t = {}

        def board():
            t0 = time.perf_counter()
            b = build_chessboard(emap, params.terrain)
            t["terrain_ms"] = _ms(t0)
            return b
        # (an edit of the robot radius or the step only rebuilds the occupancy and what follows; no
        # terrain time then: the stage did not run)
        cb = self._boards.get_or((k, chessboard_key(params.terrain)), board)
        if cb.params != params.terrain:     # (reused: the arrays are the same, the parameters it states these)
            cb = dataclasses.replace(cb, params=params.terrain)
        t0 = time.perf_counter()
        poses = self.trajectory_poses(k)    # (x, y, yaw): the visited disks read x, y, the trail all three
        occ = build_occupancy(cb, params, robot_xy=poses[-1, :2], visited_xy=poses, trail_xy=poses)
        t["occupancy_ms"] = _ms(t0)
        t0 = time.perf_counter()
        dec = decompose(~occ.occupied, occ.geometry)
        t["decomposition_ms"] = _ms(t0)
        for name, ms in t.items():
            self._time(name, ms)
        return Analysis(k, cb, occ, dec, t)

    def plan(self, k: int, goal_xy, params: Params | None = None):
        """Plan from the robot's pose at frame k to ``goal_xy`` (cached)."""
        from pipeline.planning import plan_path
        params = params or self.params
        k = self._check_k(k)
        goal = check_coordinates(goal_xy[:2], "goal", None)
        with self._lock:
            an = self.analysis(k, params)
            key = self._plan_key(k, goal, params)

            def make():
                t0 = time.perf_counter()
                p = plan_path(an.occupancy, an.decomposition, self.robot_pose(k), goal, params.planning)
                self._time("planning_ms", _ms(t0))
                if p.status != "reached":       # say so in the plan too (plan.json is read on its own)
                    n, a, best, need = self._viewpoint_bound(params, upto=k)
                    if best <= need:
                        why = (f"terrain.min_veridicity = {need:g} is out of reach (a cell's veridicity stays "
                               f"below 1)" if n >= a else
                               f"the camera gives {n} independent viewpoint(s), so veridicity stays below "
                               f"{best:.2f}, which does not reach terrain.min_veridicity = {need:g}")
                        p = dataclasses.replace(p, reason=f"{p.reason} No cell can be well measured here: {why}.")
                return p
            return self._plans.get_or(key, make)

    def timing_summary(self) -> dict:
        """Median and mean ms per stage over everything timed so far."""
        return {k: {"median": float(np.median(v)), "mean": float(np.mean(v)), "n": len(v)}
                for k, v in self.timings.items() if v}


# ------------------------------------------------------------------- run
#: the files ``run`` writes into its output folder (CONTRACTS.md)
RUN_FILES = ("elevation.npz", "chessboard.npz", "occupancy.npz", "plan.json", "timings.json")


def check_search_range_fits(recording: Recording, params: Params) -> None:
    """InputError naming ``recording``'s ``camera.width`` when the stereo search range of ``params``
    cannot fit its images, or ``camera.width/height`` when a correlation window cannot (every frame would
    fail): for checks before any frame is matched."""
    from pipeline.stereo import check_search_range, check_windows
    cam = recording.camera
    for check, what in ((lambda: check_search_range(params.stereo, cam.width), "camera.width"),
                        (lambda: check_windows(params.stereo, cam.width, cam.height), "camera.width/height")):
        try:
            check()
        except InputError as e:
            raise InputError(Path(recording.root) / "recording.json", what,
                             f"{e.problem}: lower {e.source or 'the range'}") from None


def run_recording(recording_path, out_dir: Path, *, params: Params | None = None, frames=slice(None),
                  goal_xy=None, progress: bool = True) -> dict:
    """``python -m pipeline run``: process frames, plan, write every contract file.

    ``recording_path`` is a recording folder or an open :class:`~pipeline.recording.Recording`;
    ``frames`` a slice of its frames or a sequence of frame indices (in time order).

    Returns the dict written to ``timings.json``.
    """
    params = params or Params()
    rec = recording_path if isinstance(recording_path, Recording) else open_recording(recording_path)
    idx = list(range(len(rec)))[frames] if isinstance(frames, slice) else list(frames)   # or frame indices
    if not idx:
        raise InputError("--frames", None, f"the {'slice' if isinstance(frames, slice) else 'selection'} selects "
                                           f"no frame of the {len(rec)} in {rec.root}")
    sess = Session(rec, params, idx, keep_history=False)   # (only the last frame's map is written; its
    out_dir = Path(out_dir)                                # checks come before the folder is made)
    check_outputs(out_dir, RUN_FILES)
    # opening a recording reads its images' headers only: decode the frames used too, so that a damaged
    # image is refused before any work starts (CONTRACTS.md), not after the frames before it (~5 ms a pair)
    check = sess.frame_indices
    if progress:
        from tqdm import tqdm
        check = tqdm(check, desc="checking images", unit="pair", leave=False)
    for k in check:
        rec.frames[k].load_pair(grey=True)
    bar = None
    if progress:
        bar = tqdm(total=sess.n_frames, desc="frames", unit="frame", leave=False)
    for k in range(sess.n_frames):
        sess.process(k)
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    for w in sess.warnings:
        print(f"warning: {w}", file=__import__("sys").stderr)
    last = sess.n_frames - 1
    emap = sess.elevation(last)
    an = sess.analysis(last)
    goal = goal_xy if goal_xy is not None else rec.goal_xy
    plan = sess.plan(last, goal) if goal is not None else None
    per_stage = {k: [round(x, 3) for x in v] for k, v in sess.timings.items()}
    timings = {"unit": "ms", "frames": idx, "per_frame": per_stage,
               "summary": {k: round(v["median"], 3) for k, v in sess.timing_summary().items()}}
    writers = {"elevation.npz": emap.save_npz, "chessboard.npz": an.chessboard.save_npz,
               "occupancy.npz": an.occupancy.save_npz}
    if plan is not None:
        writers["plan.json"] = lambda p: p.write_text(json.dumps(plan.to_json(), indent=1))
    writers["timings.json"] = lambda p: p.write_text(json.dumps(timings, indent=1))
    # all or nothing (a full disk, Ctrl-C: the folder as it was); with no goal, no plan: not an earlier
    # run's plan left beside the new maps
    write_outputs(out_dir, writers, remove=("plan.json",))
    return timings
