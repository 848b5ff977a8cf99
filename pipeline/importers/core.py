"""What every importer shares: frame selection, camera mounting, validity checks, writing.

An importer (:mod:`.folder`, :mod:`.rosbag`) turns its source into a
:class:`Source`: the rectified camera, a list of :class:`FrameDesc` (time,
optional pose) and a loader that yields the selected image pairs in order.
:func:`convert` then

1. subsamples the frames (``max_fps``, ``min_distance_m``, ``max_frames``),
2. fills missing poses (identity for one frame, or with ``static``),
3. decides ``T_body_camera``: given height and pitch
   (:func:`pipeline.types.camera_mount`), else the source's own (e.g. tf),
   else estimated from the ground plane of the first frames' stereo points
   (:mod:`.ground_plane`), with given values overriding estimated ones,
4. writes the recording with :func:`pipeline.recording.write_recording` and a
   tqdm progress bar, warning on stderr about pairs with almost no valid
   disparity (:func:`check_pair_validity`).
"""

from __future__ import annotations

import itertools
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable, Iterator

import cv2
import numpy as np

from pipeline.errors import InputError
from pipeline.importers.ground_plane import MountEstimate, estimate_mount, mount_matrix
from pipeline.recording import MAX_BODY_TILT_DEG, body_tilt_deg, check_camera, mount_warnings
from pipeline.types import CameraModel, invert

MIN_VALID_FRACTION = 0.05


@dataclass
class FrameDesc:
    """One stereo pair of a source before its pixels are read.

    Attributes
    ----------
    t : float
        Seconds (any origin; increasing).
    pose : ndarray (4, 4) float64 or None
        ``T_world_body`` (or, for a source with ``pose_kind == "camera"``,
        the left camera's pose in the first camera's frame, KITTI style; with
        ``"world_camera"``, the rectified left camera's pose in the world, e.g.
        visual odometry).
    key : object
        Whatever the source's loader needs to find the pixels.
    """

    t: float
    pose: np.ndarray | None
    key: object = None


@dataclass
class Source:
    """A readable source of rectified stereo pairs.

    Attributes
    ----------
    description : str
    camera : CameraModel
        Rectified left camera.
    frames : list of FrameDesc
    load : callable(list of FrameDesc) -> iterator of (left, right)
        uint8 (H, W) or (H, W, 3) RGB arrays of the given frames, in order.
    pose_kind : "body", "camera" or "world_camera" (see :class:`FrameDesc`)
    T_body_camera : ndarray (4, 4) or None
        The mount when the source knows it (e.g. from tf); ``mount_from`` says from where.
    notes : list of str
        Printed after the import.
    extra : dict
        Saved under ``"import"`` in recording.json.
    """

    description: str
    camera: CameraModel
    frames: list[FrameDesc]
    load: Callable[[list[FrameDesc]], Iterator[tuple[np.ndarray, np.ndarray]]]
    pose_kind: str = "body"
    T_body_camera: np.ndarray | None = None
    notes: list[str] = field(default_factory=list)
    #: where ``T_body_camera`` came from, for the report
    mount_from: str = "the source (tf)"
    extra: dict = field(default_factory=dict)


@dataclass
class ImportOptions:
    """Options common to every importer (see ``python -m pipeline import`` flags)."""

    max_fps: float | None = None
    min_distance_m: float | None = None
    max_frames: int | None = None
    camera_height_m: float | None = None
    camera_pitch_deg: float | None = None
    static: bool = False
    scale: float = 1.0
    mount_frames: int = 3
    check: bool = True
    min_valid_fraction: float = MIN_VALID_FRACTION
    name: str | None = None
    goal_xy: tuple[float, float] | None = None
    progress: bool = True


@dataclass
class ImportReport:
    out: Path
    n_frames: int
    n_source_frames: int
    camera: CameraModel
    T_body_camera: np.ndarray
    mount_source: str
    mount: MountEstimate | None
    valid_fractions: list[float]
    warnings: list[str]
    notes: list[str]
    #: warnings on the whole import's valid fractions (:func:`validity_summary`), printed as it ends
    summary_warnings: list[str] = field(default_factory=list)

    def describe(self) -> str:
        lines = [f"wrote {self.out}: {self.n_frames} frame{'s' if self.n_frames != 1 else ''} (of "
                 f"{self.n_source_frames} stereo pair{'s' if self.n_source_frames != 1 else ''} in the source), "
                 f"{self.camera.width}x{self.camera.height} px, fx {self.camera.fx:.2f}, "
                 f"baseline {self.camera.baseline_m:.4f} m, doffs {self.camera.doffs_px:.3f} px",
                 f"T_body_camera from {self.mount_source}" + self._mount_figures()]
        if self.valid_fractions:
            v = np.asarray(self.valid_fractions)
            lines.append(f"valid disparity per pair: median {100 * np.median(v):.1f}%, min {100 * v.min():.1f}%"
                         f" ({len(self.warnings)} pairs below the warning threshold)")
        lines += self.notes
        return "\n".join(lines)

    def _mount_figures(self) -> str:
        if self.mount is None:
            return ""
        if "--camera-" in self.mount_source:     # an override replaced part of the estimate: say which is which
            return f" (the ground plane alone gave: {self.mount.describe()})"
        return f": {self.mount.describe()}"


# ----------------------------------------------------------- validity
class SignificantBits:
    """Scales a stream's 16-bit image pairs to 8 bits by the bits it actually uses
    (:func:`pipeline.stereo.pair_to_8bit`, with the largest value seen so far: the scale only ever grows,
    so the frames of a recording keep one once the stream's range is known).  Each change is logged and
    noted."""

    def __init__(self, log: Callable[[str], None], notes: list[str]):
        self.bits = 8
        self._log, self._notes = log, notes

    def to_8bit(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The pair as uint8 (8-bit images pass unchanged)."""
        from pipeline.stereo import pair_to_8bit
        left, right, bits = pair_to_8bit(left, right, self.bits)
        if bits > self.bits:
            self.bits = bits
            note = (f"16-bit images using {bits} bits (values up to {2 ** bits - 1}): "
                    f"scaled to 8 bits by dropping the lowest {bits - 8}")
            self._log(note)
            self._notes.append(note)
        return left, right


def check_pair_validity(disparity, min_fraction: float = MIN_VALID_FRACTION) -> tuple[float, str | None]:
    """Fraction of pixels with a valid disparity, and a warning when it is too small.

    Parameters
    ----------
    disparity : ndarray (H, W) float, or an object with a ``disparity`` attribute
        Disparity in pixels, NaN (or non-finite, or negative) where unknown.
    min_fraction : float
        Below this fraction the pair is reported.

    Returns
    -------
    fraction_valid : float
        In [0, 1].
    warning : str or None
        A one-line explanation when ``fraction_valid < min_fraction``, else None.
        Such pairs are still used: their unmatched pixels simply stay unknown.
    """
    d = np.asarray(getattr(disparity, "disparity", disparity), dtype=np.float32)
    if d.size == 0:
        return 0.0, "empty disparity image"
    valid = np.isfinite(d) & (d >= 0)
    frac = float(valid.mean())
    if frac < min_fraction:
        return frac, (f"only {100 * frac:.1f}% of the pixels have a valid disparity (low texture, glare, "
                      f"darkness, a covered lens or a wrong calibration?); the rest stays unknown")
    return frac, None


#: a median valid-disparity fraction below this is reported: a textured outdoor scene matches well over half
#: of its pixels (the demo worlds 73-76 %, Middlebury Motorcycle 82 %); a right camera one frame late 6 %
LOW_MEDIAN_VALID = 0.2
#: a pair with less than this share of the median is reported (a dropped, late or covered frame)
LOW_SHARE_OF_MEDIAN = 0.25


def validity_summary(fractions) -> list[str]:
    """Warnings on the valid-disparity fractions of a whole import, beyond each pair's own
    (:func:`check_pair_validity`): a low median (every pair is bad alike: left and right from different
    times, a wrong calibration), and pairs far below the median (which a fixed threshold misses when the
    scene matches well)."""
    v = np.asarray(fractions, dtype=np.float64)
    if v.size == 0:
        return []
    med = float(np.median(v))
    out = []
    if med < LOW_MEDIAN_VALID:
        out.append(f"the median pair has only {100 * med:.1f}% of its pixels with a valid disparity: are left "
                   "and right images of the same moment (a camera one frame late?), the calibration right, "
                   "and the scene textured? A wrong disparity makes a wrong map")
    else:
        low = np.flatnonzero(v < LOW_SHARE_OF_MEDIAN * med)
        if low.size:
            shown = ", ".join(str(int(k)) for k in low[:10]) + (" ..." if low.size > 10 else "")
            out.append(f"{low.size} pair(s) with under {100 * LOW_SHARE_OF_MEDIAN:g}% of the median valid disparity "
                       f"({100 * med:.1f}%): frames {shown} (a late, dropped or covered image?)")
    return out


def _stereo():
    try:
        from pipeline import stereo
    except ImportError:
        return None
    return stereo if hasattr(stereo, "compute_disparity") and hasattr(stereo, "disparity_to_points") else None


def _max_disparity(camera: CameraModel, params) -> int:
    n = int(params.stereo.num_disparities)
    cap = max(16, (camera.width // 2) // 16 * 16)
    return int(min(-(-n // 16) * 16, cap))


def _search_range_summary(camera: CameraModel, params) -> list[str]:
    """A warning when the stereo parameters of the import (the defaults, unless --config / --set) cannot
    match the recording's images: the import's own check fits its range to the images, but ``run`` and the
    app would refuse the recording until the range is lowered."""
    from pipeline.stereo import check_search_range, check_windows
    try:
        check_search_range(params.stereo, camera.width)
        check_windows(params.stereo, camera.width, camera.height)
    except InputError as e:
        hint = (f"; e.g. --set stereo.num_disparities={_max_disparity(camera, params)} (the range this import "
                "checked its pairs with)") if "num_disparities" in str(e.source) else ""
        return [f"with these stereo parameters, {e.source}: {e.problem}: run and the app refuse this recording "
                f"until it is changed{hint}"]
    return []


def pair_disparity(left, right, camera: CameraModel, params):
    """``pipeline.stereo.compute_disparity`` with a search range fitted to the image width."""
    stereo = _stereo()
    if stereo is None:
        return None
    try:
        return stereo.compute_disparity(left, right, params.stereo, max_disparity=_max_disparity(camera, params))
    except InputError as e:     # (the range is the import's own choice, not a --max-disparity of the user's)
        if e.source != stereo.MAX_DISPARITY_SOURCE:      # (a window's error names the user's own setting)
            raise
        raise InputError(f"{camera.width}x{camera.height} px images", None,
                         f"too narrow for a disparity search ({e.problem}): import them larger (--scale)") from None


# ----------------------------------------------------------- selection
def select_frames(frames: list[FrameDesc], opts: ImportOptions) -> list[FrameDesc]:
    """Subsample by frame rate, distance travelled and count (in that order).

    The rate: kept frames take turns ``1 / max_fps`` apart, and a frame up to half the source's median
    interval before its turn takes it.  (Keeping a frame only ``1 / max_fps`` after the last one lost a
    step at every frame of a jittery stream: a 30 Hz stream with 1 ms of jitter came out at 8.4 frames/s
    for ``--max-fps 10``; slots of ``1 / max_fps`` lost frames to jitter and to the float seconds of
    epoch stamps when ``max_fps`` is the source's rate.)
    """
    out = []
    due, last_xyz = None, None
    rate = bool(opts.max_fps) and bool(np.isfinite(opts.max_fps))
    if rate:
        step = 1.0 / float(opts.max_fps)
        # a frame up to half a source interval early still takes its turn (jitter, float seconds of epoch
        # stamps): keeping one only 1 / max_fps after the last lost a step at every frame of a jittery stream
        dt = np.diff([f.t for f in frames])
        slack = 0.5 * float(np.median(dt)) if dt.size else 0.0
    for f in frames:
        if rate and due is not None and f.t < due - slack:
            continue
        if opts.min_distance_m and last_xyz is not None and f.pose is not None:
            if np.linalg.norm(f.pose[:3, 3] - last_xyz) < opts.min_distance_m:
                continue
        out.append(f)
        if rate:     # turns 1 / max_fps apart (no drift); after a gap in the stream, from this frame on
            due = f.t + step if due is None or f.t - due > step - slack else due + step
        last_xyz = f.pose[:3, 3] if f.pose is not None else None
    if opts.max_frames is not None:
        out = out[:opts.max_frames]
    return out


def _frame_name(f: FrameDesc, k: int) -> str:
    """``frame k``, with its image files' names when the source has files (an image folder)."""
    key = f.key
    if isinstance(key, (tuple, list)) and len(key) == 2 and all(isinstance(x, (str, Path)) for x in key):
        return f"frame {k} ({Path(key[0]).name}, {Path(key[1]).name})"
    return f"frame {k}"


def _scale_camera(cam: CameraModel, sx: float, sy: float, w: int, h: int) -> CameraModel:
    """The camera of images resized to ``w`` x ``h``: ``sx = w / width`` and ``sy = h / height`` (rounding
    makes them differ slightly when the scale does not divide the size evenly)."""
    # pixel centres: x' + 0.5 = s (x + 0.5)
    return CameraModel(w, h, cam.fx * sx, cam.fy * sy, (cam.cx + 0.5) * sx - 0.5, (cam.cy + 0.5) * sy - 0.5,
                       cam.baseline_m, cam.doffs_px * sx)


# ----------------------------------------------------------- mounting
def decide_mount(pairs: list[tuple[np.ndarray, np.ndarray]], camera: CameraModel, params, opts: ImportOptions,
                 source_T: np.ndarray | None, source_name: str = "the source (tf)"
                 ) -> tuple[np.ndarray, str, MountEstimate | None]:
    """``T_body_camera``, where it came from, and the ground-plane estimate (or None)."""
    h, p = opts.camera_height_m, opts.camera_pitch_deg
    if h is not None and p is not None:
        return mount_matrix(h, p), f"--camera-height {h} --camera-pitch-deg {p}", None
    stereo = _stereo()
    if source_T is not None and h is None and p is None:
        return np.asarray(source_T, dtype=np.float64), source_name, None

    hint = ("pass --camera-height METRES and --camera-pitch-deg DEGREES (the camera's mounting) to "
            "import without estimating it")
    if stereo is None:
        raise InputError("T_body_camera", None, f"cannot estimate the camera mounting (pipeline.stereo is not "
                                                f"available); {hint}")
    pts = []
    for left, right in pairs:
        disp = pair_disparity(left, right, camera, params)
        cloud = stereo.disparity_to_points(disp, camera, params.stereo)
        pts.append(np.asarray(cloud.xyz, dtype=np.float64).reshape(-1, 3))
    pts = np.concatenate(pts) if pts else np.zeros((0, 3))
    est = estimate_mount(pts)
    if est is None:
        raise InputError("T_body_camera", None,
                         f"no ground plane found in the first {len(pairs)} frames ({len(pts)} stereo points); "
                         f"{hint}")
    h_used = h if h is not None else est.height_m
    p_used = p if p is not None else est.pitch_down_deg
    src = "the ground plane of the first frames"
    if h is not None or p is not None:
        src += " with " + (f"--camera-height {h}" if h is not None else f"--camera-pitch-deg {p}")
    return mount_matrix(h_used, p_used, est.roll_deg), src, est


def mount_disagreement(pairs, camera: CameraModel, params, T_bc: np.ndarray, *, max_height_m: float = 0.05,
                       max_pitch_deg: float = 3.0) -> str | None:
    """A sentence when ``T_bc`` disagrees with the ground plane seen in ``pairs``, else None."""
    stereo = _stereo()
    if stereo is None or not pairs:
        return None
    pts = [np.asarray(stereo.disparity_to_points(pair_disparity(l, r, camera, params), camera,
                                                 params.stereo).xyz, dtype=np.float64).reshape(-1, 3)
           for l, r in pairs]
    est = estimate_mount(np.concatenate(pts))
    if est is None:
        return None
    h_src = float(T_bc[2, 3])
    fwd = T_bc[:3, 2]  # optical axis in body
    p_src = float(np.degrees(np.arcsin(np.clip(-fwd[2], -1, 1))))
    if abs(h_src - est.height_m) > max_height_m or abs(p_src - est.pitch_down_deg) > max_pitch_deg:
        return (f"the given mounting (camera {h_src:.3f} m above the body origin, pitched {p_src:.1f} deg down) "
                f"disagrees with the ground seen in the first pair ({est.height_m:.3f} m, "
                f"{est.pitch_down_deg:.1f} deg): is the body frame on the ground (e.g. base_footprint rather "
                f"than base_link)? Override with --camera-height/--camera-pitch-deg")
    return None


# ----------------------------------------------------------- conversion
def check_body_up(poses, source) -> None:
    """Refuse poses whose body z axis leans more than :data:`MAX_BODY_TILT_DEG` from the world's up: they
    are of another frame than the rover's body (a camera's optical frame, z forward), or in a world that is
    not z up, and would map the ground as walls."""
    if not poses:
        return
    for k, P in enumerate(poses):
        if not np.isfinite(np.asarray(P, dtype=np.float64)).all():
            raise InputError(source, f"frame {k} pose", "not finite")
    tilt = body_tilt_deg(poses)
    k = int(np.argmax(tilt))
    if tilt[k] > MAX_BODY_TILT_DEG:
        z = np.asarray(poses[k], dtype=np.float64)[:3, 2]
        raise InputError(source, f"frame {k} pose", f"the body's z axis points ({z[0]:.2f}, {z[1]:.2f}, {z[2]:.2f}) "
                         f"in the world, {tilt[k]:.0f} deg from up (at most "
                         f"{MAX_BODY_TILT_DEG:g}): the poses are not of the rover's body (x forward, z up; a camera's "
                         "optical frame has z forward) or the world is not z up; check --body-frame, --odom-topic "
                         "or the poses file (a PoseStamped, with no child frame, is taken for the body's pose; "
                         "poses in a camera's convention with a world that is not z up cannot be imported)")


def convert(source: Source, out: str | Path, opts: ImportOptions, params=None,
            log: Callable[[str], None] | None = None) -> ImportReport:
    """Write ``source`` as a contract recording in ``out`` (see the module docstring)."""
    from tqdm import tqdm

    from pipeline.params import Params
    from pipeline.recording import write_recording

    params = params or Params()
    log = log or (lambda msg: tqdm.write(msg, file=sys.stderr))
    frames = select_frames(source.frames, opts)
    if not frames:
        raise InputError(source.description, None, "no frames left to import after subsampling")
    if opts.static and any(f.pose is not None for f in frames):
        extra = source.extra or {}
        where = extra.get("poses") or "the source"
        other = ("" if not extra.get("poses") else " (or leave out --poses)" if extra.get("poses_given")
                 else " (or move the poses file away)")
        raise InputError("--static", None, f"{where} gives poses, and --static says the camera stood still: "
                         f"leave out --static to use those poses{other}")
    if any(f.pose is None for f in frames):
        if len(frames) == 1 or opts.static:
            for f in frames:
                f.pose = np.eye(4)
            source.pose_kind = "body"
        else:
            missing = sum(f.pose is None for f in frames)
            raise InputError(source.description, "poses",
                             f"{missing} of {len(frames)} frames have no pose; give poses (e.g. --poses FILE, "
                             f"/tf or --odom-topic), import one pair (--max-frames 1), or pass --static if the "
                             f"camera did not move")

    camera = check_camera(source.camera, source.description, "camera.")   # as the recording's reader would
    if opts.scale != 1.0:
        w, h = int(round(camera.width * opts.scale)), int(round(camera.height * opts.scale))
        if min(w, h) < 8:
            raise InputError("--scale", None, f"{opts.scale:g} makes the {camera.width}x{camera.height} px images "
                                              f"{w}x{h} px: too small to match")
        camera = _scale_camera(camera, w / camera.width, h / camera.height, w, h)

    depth = SignificantBits(log, source.notes)

    def pixels() -> Iterator[tuple[np.ndarray, np.ndarray]]:
        src_cam = source.camera
        for k, (left, right) in enumerate(source.load(frames)):
            if left.shape[:2] != (src_cam.height, src_cam.width) or right.shape[:2] != left.shape[:2]:
                raise InputError(source.description, _frame_name(frames[k], k),
                                 f"images are {left.shape[1]}x{left.shape[0]} and {right.shape[1]}x"
                                 f"{right.shape[0]} px but the calibration is for {src_cam.width}x{src_cam.height}")
            try:
                left, right = depth.to_8bit(left, right)
            except ValueError as e:
                raise InputError(source.description, _frame_name(frames[k], k), str(e)) from None
            if opts.scale != 1.0:
                left = cv2.resize(left, (camera.width, camera.height), interpolation=cv2.INTER_AREA)
                right = cv2.resize(right, (camera.width, camera.height), interpolation=cv2.INTER_AREA)
            yield left, right

    it = pixels()
    need_mount = not (opts.camera_height_m is not None and opts.camera_pitch_deg is not None) and not (
        source.T_body_camera is not None and opts.camera_height_m is None and opts.camera_pitch_deg is None)
    head = list(itertools.islice(it, max(1, opts.mount_frames))) if need_mount else []
    T_bc, mount_src, est = decide_mount(head, camera, params, opts, source.T_body_camera, source.mount_from)
    if est is not None:
        log(f"estimated mounting: {est.describe()}")
    elif source.T_body_camera is not None and opts.check and _stereo() is not None:
        # the source's mount (tf) against the ground seen in the first pair: a body frame above the ground
        # (base_link at axle height instead of base_footprint) would put the map's ground below z = 0
        head = list(itertools.islice(it, 1))
        note = mount_disagreement(head, camera, params, T_bc)
        if note:
            log(f"warning: {note}")
            source.notes.append(note)

    poses = [np.asarray(f.pose, dtype=np.float64) for f in frames]
    if source.pose_kind == "camera":
        # KITTI-style camera poses P_k = T_cam0_camk; world = body frame of the first frame
        Tcb = invert(T_bc)
        poses = [T_bc @ P @ Tcb for P in poses]
    elif source.pose_kind == "world_camera":
        # the camera's pose in the world: T_world_body = T_world_camera T_camera_body
        Tcb = invert(T_bc)
        poses = [P @ Tcb for P in poses]
    check_body_up(poses, source.description)

    valid, warnings = [], []
    check = opts.check and _stereo() is not None
    t0 = frames[0].t

    def rows() -> Iterable:
        bar = tqdm(total=len(frames), desc="import", unit="pair", file=sys.stderr, disable=not opts.progress)
        try:
            for k, (left, right) in enumerate(itertools.chain(head, it)):
                if k >= len(frames):
                    break
                if check:
                    frac, warn = check_pair_validity(pair_disparity(left, right, camera, params),
                                                     opts.min_valid_fraction)
                    valid.append(frac)
                    if warn:
                        warnings.append(f"frame {k}: {warn}")
                        log(f"warning: frame {k} (t={frames[k].t - t0:.3f} s): {warn}")
                yield frames[k].t - t0, left, right, poses[k]
                bar.update(1)
        finally:
            bar.close()

    extra = {"import": {"source": source.description, "T_body_camera_from": mount_src, **source.extra}}
    if est is not None:
        extra["import"]["mount_estimate"] = {"height_m": est.height_m, "pitch_down_deg": est.pitch_down_deg,
                                             "roll_deg": est.roll_deg,
                                             "inlier_fraction": est.plane.inlier_fraction}
    name = opts.name or Path(str(source.description)).name or "imported"
    out = write_recording(out, camera=camera, T_body_camera=T_bc, frames=rows(), name=name,
                          goal_xy=opts.goal_xy, extra=extra)
    summary = validity_summary(valid) + _search_range_summary(camera, params)
    summary += mount_warnings(camera, T_bc, Path(out) / "recording.json")   # (tilted poses: refused above)
    for note in summary:
        log(f"warning: {note}")
    return ImportReport(Path(out), len(frames), len(source.frames), camera, T_bc, mount_src, est, valid, warnings,
                        list(source.notes), summary)
