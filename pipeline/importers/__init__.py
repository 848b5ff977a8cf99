"""Real stereo data in: ROS 1/2 bags and image folders -> contract recordings.

``python -m pipeline import SOURCE --out RECORDING [options]``

SOURCE is a ROS 1 bag (``.bag``), a ROS 2 bag (a folder with
``metadata.yaml``, or one ``.db3`` / ``.mcap`` file of such a folder: it needs
the ``metadata.yaml`` beside it, which ``ros2 bag reindex`` can recreate), or a folder of
rectified image pairs with a calibration file (:mod:`.folder`, :mod:`.calib`).
Bags are read with ``rosbags`` (pure Python, no ROS installation): see
:mod:`.rosbag`.  Shared steps (subsampling, the camera mounting, estimated from
the ground plane when not given — :mod:`.ground_plane` —, per-pair validity
warnings, writing) live in :mod:`.core`.

Options (all optional; auto-detected when there is exactly one candidate)::

  bags     --left-topic T --right-topic T --left-info T --right-info T
           --odom-topic T --world-frame F --body-frame F --pair-tolerance-ms MS
           --pose-tolerance-ms MS --rectified {auto,yes,no}
  folders  --calib FILE --poses FILE --poses-frame {camera,body} --fps HZ --static
  all      --max-fps HZ --min-distance-m M --max-frames N --scale S
           --camera-height M --camera-pitch-deg DEG --mount-frames N
           --no-check --min-valid-fraction F --name TEXT --goal X Y
           --config FILE.toml --set section.key=value --quiet
"""

from __future__ import annotations

import argparse
from pathlib import Path

from pipeline.errors import ArgumentParser, InputError, coordinate
from pipeline.importers.core import (ImportOptions, ImportReport, MIN_VALID_FRACTION, Source,
                                     check_pair_validity, convert)

__all__ = ["import_cli", "import_source", "open_source", "check_pair_validity", "ImportOptions", "ImportReport",
           "build_parser"]


class _Parser(ArgumentParser):
    def error(self, message):  # argparse would exit 2 with usage; we want one InputError line
        raise InputError("import", None, message)


def build_parser() -> argparse.ArgumentParser:
    """The import command's own options (parsed from ``args.extra``)."""
    ap = _Parser(prog="python -m pipeline import", usage="%(prog)s SOURCE --out RECORDING [options]",
                 add_help=False,
                 description="Convert a ROS 1 bag, a ROS 2 bag folder (metadata.yaml with .db3 or .mcap "
                             "files) or an image folder into a recording.")
    b = ap.add_argument_group("ROS bags")
    b.add_argument("--left-topic", help="left image topic (Image or CompressedImage; default: the one image "
                                        "topic with 'left' in its name)")
    b.add_argument("--right-topic", help="right image topic (default: the left topic with 'left' replaced by "
                                         "'right', else the one with 'right' in its name)")
    b.add_argument("--left-info", help="left sensor_msgs/CameraInfo topic")
    b.add_argument("--right-info", help="right sensor_msgs/CameraInfo topic")
    b.add_argument("--odom-topic", help="nav_msgs/Odometry topic for poses (instead of /tf)")
    b.add_argument("--world-frame", help="tf frame the poses are expressed in (e.g. odom, map)")
    b.add_argument("--body-frame", help="tf frame of the robot body (e.g. base_link)")
    b.add_argument("--pair-tolerance-ms", type=float, default=15.0,
                   help="largest left/right stamp difference of a pair (default 15)")
    b.add_argument("--pose-tolerance-ms", type=float, default=200.0,
                   help="largest extrapolation of a pose beyond its messages (default 200)")
    b.add_argument("--rectified", choices=("auto", "yes", "no"), default="auto",
                   help="are the images already rectified? auto: yes for *rect* topics or when CameraInfo has no "
                        "distortion and R = I")
    f = ap.add_argument_group("image folders")
    f.add_argument("--calib", help="calibration file (Middlebury / KITTI calib.txt, or JSON); also overrides a "
                                   "bag's CameraInfo for pre-rectified images")
    f.add_argument("--poses", help="poses file (12 or 16 numbers per line, or JSON list of 4x4)")
    f.add_argument("--poses-frame", choices=("camera", "body"))
    f.add_argument("--fps", type=float, default=10.0, help="frame rate of a folder without times.txt")
    f.add_argument("--static", action="store_true",
                   help="several pairs without poses: the camera stood still (identity poses)")
    a = ap.add_argument_group("all sources")
    a.add_argument("--max-fps", type=float, help="keep at most this many frames per second of the source's "
                                                   "time (the first frame of each 1/max-fps slot)")
    a.add_argument("--min-distance-m", type=float, help="keep a frame only after travelling this far")
    a.add_argument("--max-frames", type=int, help="keep at most this many frames (after the other subsampling)")
    a.add_argument("--scale", type=float, default=1.0, help="resize images (and calibration) by this factor")
    a.add_argument("--camera-height", type=float, help="camera height above the ground, metres")
    a.add_argument("--camera-pitch-deg", type=float, help="camera pitch below the horizontal, degrees")
    a.add_argument("--mount-frames", type=int, default=3, help="frames used to estimate the mounting")
    a.add_argument("--no-check", action="store_true", help="skip the per-pair valid-disparity check")
    a.add_argument("--min-valid-fraction", type=float, default=MIN_VALID_FRACTION,
                   help=f"report a pair with less than this fraction of pixels with a valid disparity "
                        f"(default {MIN_VALID_FRACTION:g})")
    a.add_argument("--name", help="the recording's name (default: the source's file name)")
    a.add_argument("--goal", nargs=2, type=coordinate, metavar=("X", "Y"),   # (finite, within 1e8 m)
                   help="the recording's goal_xy, world metres")
    a.add_argument("--config", help="parameters TOML (for the mounting estimate and the disparity check)")
    a.add_argument("--set", action="append", default=[], metavar="section.key=value",
                   help="override parameters: --set a.b=1 c.d=2, or --set repeated")
    a.add_argument("--quiet", action="store_true", help="no progress bar (warnings are still printed)")
    return ap


def _check_numbers(ns) -> None:
    def pos(name, v, allow_zero=False):
        if v is not None and not (v >= 0 if allow_zero else v > 0):
            raise InputError("import", f"--{name}", f"must be {'non-negative' if allow_zero else 'positive'}, "
                                                   f"got {v}")
    pos("pair-tolerance-ms", ns.pair_tolerance_ms, True)
    pos("pose-tolerance-ms", ns.pose_tolerance_ms, True)
    pos("max-fps", ns.max_fps)
    pos("min-distance-m", ns.min_distance_m, True)
    pos("max-frames", ns.max_frames)
    pos("fps", ns.fps)
    pos("camera-height", ns.camera_height)
    pos("mount-frames", ns.mount_frames)
    if not 0 < ns.scale <= 4:
        raise InputError("import", "--scale", f"must be in (0, 4], got {ns.scale}")
    if ns.camera_pitch_deg is not None and not -89 <= ns.camera_pitch_deg <= 89:
        raise InputError("import", "--camera-pitch-deg", f"must be within [-89, 89], got {ns.camera_pitch_deg}")
    if not 0 <= ns.min_valid_fraction <= 1:
        raise InputError("import", "--min-valid-fraction", f"must be within [0, 1], got {ns.min_valid_fraction}")


def is_bag(path: Path) -> bool:
    """True for a ROS 1 ``.bag``, a ROS 2 ``.db3``/``.mcap`` file or a rosbag2 folder."""
    if path.is_file():
        return path.suffix.lower() in (".bag", ".db3", ".mcap")
    if path.is_dir():
        return ((path / "metadata.yaml").is_file() or any(path.glob("*.bag")) or any(path.glob("*.mcap"))
                or any(path.glob("*.db3")))
    return False


def open_source(source: str | Path, ns: argparse.Namespace | None = None) -> Source:
    """The :class:`~.core.Source` of a bag or folder with the parsed import options ``ns``."""
    ns = ns or build_parser().parse_args([])
    src = Path(source)
    if not src.exists():
        raise InputError(src, None, "not found")
    if is_bag(src):
        from pipeline.importers.rosbag import open_bag
        return open_bag(src, left_topic=ns.left_topic, right_topic=ns.right_topic, left_info=ns.left_info,
                        right_info=ns.right_info, odom_topic=ns.odom_topic, world_frame=ns.world_frame,
                        body_frame=ns.body_frame, pair_tolerance_s=ns.pair_tolerance_ms / 1000.0,
                        pose_tolerance_s=ns.pose_tolerance_ms / 1000.0, rectified=ns.rectified,
                        calib=ns.calib)
    from pipeline.importers.folder import open_folder
    return open_folder(src, calib=ns.calib, poses=ns.poses, poses_frame=ns.poses_frame, fps=ns.fps)


def import_source(source: str | Path, out: str | Path, argv: list[str] | None = None, *,
                  progress: bool = True) -> ImportReport:
    """Convert ``source`` into a recording at ``out``; ``argv`` are the import options as on the CLI."""
    from pipeline.params import Params

    ns = build_parser().parse_args(list(argv or []))
    _check_numbers(ns)
    params = Params.load(ns.config, ns.set)
    opts = ImportOptions(max_fps=ns.max_fps, min_distance_m=ns.min_distance_m, max_frames=ns.max_frames,
                         camera_height_m=ns.camera_height, camera_pitch_deg=ns.camera_pitch_deg, static=ns.static,
                         scale=ns.scale, mount_frames=ns.mount_frames, check=not ns.no_check,
                         min_valid_fraction=ns.min_valid_fraction, name=ns.name,
                         goal_xy=tuple(ns.goal) if ns.goal else None, progress=progress and not ns.quiet)
    if not str(out).strip():    # (an unset shell variable: it would have meant the current folder)
        raise InputError("--out", None, "is empty (give a folder; '.' for the current one)")
    out = Path(out)
    if out.resolve() == Path(source).resolve():
        raise InputError("import", "--out", "the output must differ from the source")
    src = open_source(source, ns)
    return convert(src, out, opts, params)


def import_cli(args) -> int:
    """Entry point of ``python -m pipeline import`` (``args.source``, ``args.out``, ``args.extra``)."""
    extra = list(getattr(args, "extra", []) or [])
    if any(a in ("-h", "--help", "--help-import") for a in extra):
        build_parser().print_help()
        return 0
    report = import_source(args.source, args.out, extra, progress=True)
    print(report.describe())
    return 0
