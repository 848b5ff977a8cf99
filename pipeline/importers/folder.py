"""Folders of rectified stereo pairs plus a calibration file -> :class:`~.core.Source`.

Layouts (first match wins):

- ``im0.png`` + ``im1.png`` (Middlebury: one pair; any image extension),
- ``left/`` + ``right/`` sub-folders,
- ``image_2/`` + ``image_3/`` (KITTI colour) or ``image_0/`` + ``image_1/`` (KITTI grey),
- ``image_02/data/`` + ``image_03/data/`` or ``image_00/data/`` + ``image_01/data/`` (a KITTI raw
  drive; its ``calib_cam_to_cam.txt`` lies in the parent, date folder).

Pairs are matched by file name (stem) when the two sides share names, else by
sorted order when both sides hold the same number of images.  The calibration
is ``--calib FILE`` or the first of :data:`.calib.CALIB_NAMES` in the folder
(or its parent); see :mod:`.calib` for the formats.

Poses (optional): ``--poses FILE`` or ``poses.txt``/``poses.json`` in the
folder.  Text: one pose per line, 12 numbers (a 3x4 row-major matrix) or 16
(4x4).  JSON: a list of 4x4 matrices.  ``--poses-frame camera`` (the default
for 12-number lines: KITTI odometry ground truth, the left camera's pose in the
first camera's frame) or ``body`` (``T_world_body`` directly, the default
otherwise).  Times: ``times.txt`` (KITTI, one number per line) or ``k / --fps``.

Without poses a single pair gets the identity pose; several pairs without
poses are refused unless ``--static`` says the camera did not move (then every
frame gets the identity).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from pipeline.errors import InputError, parse_json, read_text, short_repr
from pipeline.importers.calib import find_calib, read_calib
from pipeline.importers.core import FrameDesc, Source
from pipeline.recording import read_image_file

IMAGE_EXT = (".png", ".jpg", ".jpeg", ".pgm", ".ppm", ".bmp", ".tif", ".tiff")
LAYOUTS = (("left", "right"), ("image_2", "image_3"), ("image_0", "image_1"),
           ("image_02/data", "image_03/data"), ("image_00/data", "image_01/data"))   # KITTI raw drives


def _natural(name: str) -> list:
    """Sort key reading digit runs as numbers: ``2.png`` before ``10.png`` (as a camera names frames)."""
    return [(0, int(t), t) if t.isdigit() else (1, 0, t) for t in re.split(r"(\d+)", name) if t]


def _images(folder: Path) -> list[Path]:
    # (macOS writes "._name" resource-fork files beside the images on foreign disks: not images)
    return sorted((p for p in folder.iterdir()
                   if p.is_file() and p.suffix.lower() in IMAGE_EXT and not p.name.startswith("._")),
                  key=lambda p: _natural(p.name))


def read_image(path: Path) -> np.ndarray:
    """A grey (H, W) or RGB (H, W, 3) image, uint8 or uint16 (``core.convert`` scales 16-bit pairs to 8 bits
    by the bits the stream actually uses)."""
    return read_image_file(path)


def _image_size(path: Path) -> tuple[int, int]:
    img = read_image(path)
    return img.shape[1], img.shape[0]


def find_pairs(src: Path) -> tuple[list[tuple[Path, Path]], str, list[int], int]:
    """Left/right image paths of a folder, the layout's name, the position of each pair's left image
    among all the left images (sorted by name, digit runs as numbers) and their number: a poses or
    times file has a line per left image, also where some left image has no right partner."""
    singles = {p.stem.lower(): p for p in _images(src)}
    if "im0" in singles and "im1" in singles:
        return [(singles["im0"], singles["im1"])], "Middlebury im0/im1", [0], 1
    for lname, rname in LAYOUTS:
        ld, rd = src / lname, src / rname
        if ld.is_dir() and rd.is_dir():
            L, R = _images(ld), _images(rd)
            if not L or not R:
                raise InputError(ld if not L else rd, None, "no images in this folder")
            ls, rs = {p.stem: p for p in L}, {p.stem: p for p in R}
            common = set(ls) & set(rs)
            if common and len(common) >= min(len(L), len(R)) // 2:
                idx = [i for i, p in enumerate(L) if p.stem in common]
                return [(L[i], rs[L[i].stem]) for i in idx], f"{lname}/ + {rname}/ (matched by name)", idx, len(L)
            if len(L) == len(R):
                return (list(zip(L, R)), f"{lname}/ + {rname}/ (matched by sorted order)", list(range(len(L))),
                        len(L))
            raise InputError(src, f"{lname}/, {rname}/", f"{len(L)} left and {len(R)} right images with no "
                                                         "common names: cannot pair them")
    raise InputError(src, None, "no stereo pairs found: expected im0.png + im1.png, left/ + right/, "
                                "image_2/ + image_3/, image_0/ + image_1/, image_02/data/ + image_03/data/ "
                                "(or a ROS bag: .bag, .mcap, .db3, "
                                "or a rosbag2 folder with metadata.yaml)")


def read_poses(path: Path, n: int, frame: str | None, notes: list[str] | None = None
               ) -> tuple[list[np.ndarray], str]:
    """Poses of ``n`` frames from a text or JSON file; returns (poses, 'camera' | 'body').  Errors name a
    text file's line (as an editor numbers it) or a JSON list's element ``[i]``; more poses than frames
    are cut to the first ``n``, which is said in ``notes``."""
    text = read_text(path, "poses")
    mats, where = [], []
    if text.lstrip().startswith("["):
        for i, m in enumerate(parse_json(text, path)):      # (a list: the text starts with "[")
            try:
                mats.append(np.asarray(m, dtype=np.float64))
            except (ValueError, TypeError, OverflowError):
                raise InputError(path, f"[{i}]", "expected a 4x4 matrix of numbers (a list of 4 rows of 4), "
                                                 f"got {short_repr(m)}") from None
        where = [f"[{i}]" for i in range(len(mats))]
        kind = frame or "body"
    else:
        ncols = None
        for k, line in enumerate(text.splitlines(), 1):
            if not line.strip() or line.startswith("#"):
                continue
            try:
                v = np.array([float(x) for x in line.replace(",", " ").split()])
            except ValueError:
                raise InputError(path, f"line {k}", "expected numbers") from None
            if v.size not in (12, 16):
                raise InputError(path, f"line {k}", f"expected 12 (3x4) or 16 (4x4) numbers, got {v.size}")
            ncols = ncols or v.size
            M = np.eye(4)
            M[:v.size // 4] = v.reshape(-1, 4)
            mats.append(M)
            where.append(f"line {k}")
        kind = frame or ("camera" if ncols == 12 else "body")
    for M, at in zip(mats, where):
        from pipeline.types import is_rigid
        if M.shape != (4, 4) or not is_rigid(M, tol=1e-3):
            raise InputError(path, at, "not a rigid 4x4 transform")
        # re-orthonormalise small numeric drift of text files
        u, _, vt = np.linalg.svd(M[:3, :3])
        M[:3, :3] = u @ vt
    if len(mats) < n:
        raise InputError(path, None, f"{len(mats)} poses for {n} image pairs")
    if len(mats) > n and notes is not None:
        notes.append(f"{path}: {len(mats)} poses for {n} left images: the first {n} are used "
                     f"({where[n]} and after are left out)")
    return mats[:n], kind


def _times(src: Path, n: int, fps: float, notes: list[str] | None = None) -> list[float]:
    tp = src / "times.txt"
    if tp.is_file():
        try:
            t = [float(x) for x in tp.read_text().split()]
        except ValueError:
            raise InputError(tp, None, "expected one time (seconds) per line") from None
        if len(t) >= n and np.all(np.isfinite(t[:n])) and np.all(np.diff(t[:n]) > 0):
            if len(t) > n and notes is not None:
                notes.append(f"{tp}: {len(t)} times for {n} left images: the first {n} are used")
            return t[:n]
        raise InputError(tp, None, f"need {n} finite increasing times, got {len(t)}"
                         + ("" if np.all(np.isfinite(t)) else " (not all finite)"))
    return [k / fps for k in range(n)]


def open_folder(src: str | Path, *, calib: str | Path | None = None, poses: str | Path | None = None,
                poses_frame: str | None = None, fps: float = 10.0,
                kitti_pair: tuple[int, int] | None = None) -> Source:
    """A :class:`~.core.Source` over an image folder (see the module docstring)."""
    src = Path(src)
    if not src.is_dir():
        raise InputError(src, None, "not found" if not src.exists() else "not a folder or a known bag file")
    pairs, layout, left_idx, n_left = find_pairs(src)
    size = _image_size(pairs[0][0])
    rsize = _image_size(pairs[0][1])
    if rsize != size:
        raise InputError(pairs[0][1], None, f"right image is {rsize[0]}x{rsize[1]} px, left is {size[0]}x{size[1]}")
    cpath = Path(calib) if calib else find_calib(src)
    if cpath is None:
        raise InputError(src, "calibration", "no calibration file: put calib.txt (Middlebury or KITTI) or "
                                             "calib.json (fx, fy, cx, cy, baseline_m) in the folder, or pass "
                                             "--calib FILE")
    if kitti_pair is None and layout.startswith(("image_0/", "image_00/")):
        kitti_pair = (0, 1)
    camera = read_calib(cpath, image_size=size, kitti_pair=kitti_pair)

    ppath = Path(poses) if poses else next((src / n for n in ("poses.txt", "poses.json") if (src / n).is_file()),
                                           None)
    kind = "body"
    pose_notes: list[str] = []
    # a poses or times file has one line per left image: where some left image has no right partner,
    # a pair takes the line of its left image, not the next line
    if ppath is not None:
        mats, kind = read_poses(ppath, n_left, poses_frame, pose_notes)
        mats = [mats[i] for i in left_idx]
    else:
        mats = [None] * len(pairs)
    times = _times(src, n_left, fps, pose_notes)
    times = [times[i] for i in left_idx]
    frames = [FrameDesc(t, M, key) for t, M, key in zip(times, mats, pairs)]

    def load(selected):
        for f in selected:
            yield read_image(f.key[0]), read_image(f.key[1])

    notes = [f"folder layout: {layout}; calibration: {cpath}"
             + (f"; poses: {ppath} ({kind} frame)" if ppath else "")] + pose_notes
    if len(pairs) < n_left:
        notes.append(f"{n_left - len(pairs)} of {n_left} left images have no right image of the same name and "
                     f"were left out (their lines of the poses/times files are skipped)")
    return Source(description=str(src), camera=camera, frames=frames, load=load, pose_kind=kind, notes=notes,
                  extra={"layout": layout, "calibration": str(cpath), "poses": str(ppath) if ppath else None,
                         "poses_given": bool(poses)})
