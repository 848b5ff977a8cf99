"""Read, validate and write recording folders (CONTRACTS.md, "Recording folder").

:func:`open_recording` checks everything the contract lists before any work
starts (the JSON, the camera, every pose, every image file's presence, format
and size from its header) and raises one :class:`~pipeline.errors.InputError`
naming the file and the field.  Pixels are read lazily, when a frame is used.
:func:`write_recording` writes the same format (simulator, importers, explore).
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import struct
import sys
import tempfile
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable

import cv2
import numpy as np

from pipeline.errors import InputError, check_coordinates, check_outputs, is_finite, parse_json, short_repr, writing
from pipeline.outputs import make_stage
from pipeline.types import CameraModel, is_rigid

FORMAT = "stereo-recording"
VERSION = 1
_CAMERA_KEYS = ("width", "height", "fx", "fy", "cx", "cy", "baseline_m")
#: metres: the largest move of the body between two consecutive frames (a robot at 10 frames a second
#: would drive at 1 km/s); more is a pose in other units or a gap in the data, and would stretch the
#: maps over the space between
MAX_FRAME_STEP_M = 100.0
#: degrees: a body's z axis tilted farther than this from the world's up is warned of here and refused by
#: ``import`` (a ground robot tips over long before; poses of the camera's optical frame given as the
#: body's tilt it ~90 deg)
MAX_BODY_TILT_DEG = 60.0


@dataclass(frozen=True)
class RecordingFrame:
    """One stereo pair of a recording; pixels load on demand."""

    index: int
    t: float
    left_path: Path
    right_path: Path
    T_world_body: np.ndarray  # (4, 4) float64
    camera: CameraModel = field(repr=False)

    def load_pair(self, grey: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """The (left, right) images as uint8 arrays, (H, W) grey or (H, W, 3) RGB."""
        return (_read_image(self.left_path, self.camera, grey, f"frames[{self.index}].left"),
                _read_image(self.right_path, self.camera, grey, f"frames[{self.index}].right"))


@dataclass(frozen=True)
class Recording:
    """A validated recording folder.

    Attributes
    ----------
    root : Path
        The folder.
    name : str
    camera : CameraModel
    T_body_camera : ndarray (4, 4) float64
    frames : list of RecordingFrame
    goal_xy : tuple of float or None
    """

    root: Path
    name: str
    camera: CameraModel
    T_body_camera: np.ndarray
    frames: list[RecordingFrame]
    goal_xy: tuple[float, float] | None

    def __len__(self) -> int:
        return len(self.frames)

    @property
    def ground_truth_path(self) -> Path | None:
        p = self.root / "ground_truth.npz"
        return p if p.exists() else None

    def load_ground_truth(self) -> dict | None:
        """The optional ``ground_truth.npz`` as a dict of arrays, validated, or None."""
        p = self.ground_truth_path
        if p is None:
            return None
        try:
            with open(p, "rb") as f:
                magic = f.read(4)
        except OSError as e:
            raise InputError(p, None, f"cannot read ground truth: {e}") from None
        if magic != b"PK\x03\x04":     # (np.load would take any other file for a pickle and advise loading it unsafely)
            raise InputError(p, None, "damaged or not an .npz file (a NumPy zip archive of arrays)")
        try:
            with np.load(p) as z:
                gt = {k: z[k] for k in z.files}
        except ValueError as e:
            if "pickle" in str(e):
                raise InputError(p, None, "holds Python objects (pickled arrays), which are not read: "
                                          "expected arrays of numbers") from None
            raise InputError(p, None, f"cannot read ground truth: {e}") from None
        except Exception as e:  # noqa: BLE001 - any unreadable npz is a user's file problem
            raise InputError(p, None, f"cannot read ground truth: {e}") from None
        for key, v in gt.items():     # (np.load hands a member that is no .npy file over as its raw bytes)
            if not isinstance(v, np.ndarray):
                raise InputError(p, key, "damaged: not a NumPy array")
        for key in ("height", "origin_xy", "resolution_m"):
            if key not in gt:
                raise InputError(p, key, "missing")
        if gt["height"].ndim != 2 or not np.issubdtype(gt["height"].dtype, np.number):
            raise InputError(p, "height", f"expected a 2-D array of numbers, got {gt['height'].dtype} "
                                          f"{gt['height'].shape}")
        if "obstacle" in gt and np.shape(gt["obstacle"]) != gt["height"].shape:
            raise InputError(p, "obstacle", f"shape {np.shape(gt['obstacle'])} differs from height's "
                                            f"{gt['height'].shape}")
        try:
            o = np.asarray(gt["origin_xy"], dtype=np.float64)
            r = float(np.asarray(gt["resolution_m"], dtype=np.float64))
        except (TypeError, ValueError):
            raise InputError(p, "origin_xy / resolution_m", "expected numbers") from None
        if o.shape != (2,) or not np.all(np.isfinite(o)):
            raise InputError(p, "origin_xy", f"expected two finite numbers, got {gt['origin_xy']!r}")
        if not (np.isfinite(r) and r > 0):
            raise InputError(p, "resolution_m", f"expected a positive cell size in metres, got {r!r}")
        return gt

    def positions_xy(self) -> np.ndarray:
        """Body positions of every frame, float64 (N, 2)."""
        return np.array([f.T_world_body[:2, 3] for f in self.frames], dtype=np.float64).reshape(-1, 2)

    def path_length_m(self) -> float:
        xy = self.positions_xy()
        return float(np.sum(np.linalg.norm(np.diff(xy, axis=0), axis=1))) if len(xy) > 1 else 0.0

    def geometry_warnings(self) -> list[str]:
        """What in the recording's camera mount and poses no ground robot can have (empty when all is
        plausible).  Each is a mistake of frames that gives a silently wrong map, not a refusal:
        :func:`mount_warnings` of ``T_body_camera``, and a frame's ``T_world_body`` tilting the body's z
        axis more than :data:`MAX_BODY_TILT_DEG` from the world's up (:func:`body_tilt_deg`: poses of
        another frame, e.g. the camera's optical frame, given as the body's).
        """
        where = self.root / "recording.json"
        out = mount_warnings(self.camera, self.T_body_camera, where)
        if self.frames:
            tilt = body_tilt_deg([f.T_world_body for f in self.frames])
            bad = np.flatnonzero(tilt > MAX_BODY_TILT_DEG)
            if bad.size:
                worst = int(bad[np.argmax(tilt[bad])])
                out.append(f"{where}: frames[{worst}].T_world_body tilts the body's z "
                           f"axis {tilt[worst]:.0f} deg from the world's up ({bad.size} of {len(self.frames)} "
                           f"frames beyond {MAX_BODY_TILT_DEG:g} deg, which no ground robot drives at): are these "
                           f"the poses of another frame, e.g. the camera's optical frame (import "
                           f"--poses-frame camera)?")
        return out

    def summary(self) -> str:
        ts = [f.t for f in self.frames]
        dur = ts[-1] - ts[0] if ts else 0.0
        gt = "yes" if self.ground_truth_path else "no"
        goal = f"({self.goal_xy[0]:.2f}, {self.goal_xy[1]:.2f})" if self.goal_xy else "none"
        n = len(self.frames)
        return (f"{self.root}: '{self.name}', {n} frame{'' if n == 1 else 's'}, {dur:.2f} s, "
                f"{self.camera.width}x{self.camera.height} px, path driven {self.path_length_m():.2f} m, "
                f"goal {goal}, ground truth {gt}")


def body_tilt_deg(poses) -> np.ndarray:
    """Degrees between each pose's body z axis and the world's up (``T_world_body`` 4x4 each), (N,)."""
    up = np.array([np.asarray(P, dtype=np.float64)[2, 2] for P in poses], dtype=np.float64).reshape(-1)
    return np.degrees(np.arccos(np.clip(up, -1.0, 1.0)))


#: the share of the image's width (height) within which a rectified camera's cx (cy) lies: outside,
#: :func:`mount_warnings` asks whether the calibration is another image size's (a full-resolution one
#: on half-size images puts it in the corner)
PRINCIPAL_POINT_SPAN = (0.1, 0.9)


def mount_warnings(camera: CameraModel, T_body_camera, where) -> list[str]:
    """What in a camera mount no ground robot has (empty when plausible), each naming ``where``:
    ``T_body_camera`` puts the camera at or below the body's ground plane (body z = 0 is the ground
    under the robot), or no pixel's ray reaches that plane: e.g. the identity, which takes the optical
    frame's z (forward) for the body's up, so the ground seen is mapped metres up in the air; or the
    camera's principal point lies outside the middle of the image (:data:`PRINCIPAL_POINT_SPAN`)."""
    from pipeline.stereo import ground_depth_range
    T = np.asarray(T_body_camera, dtype=np.float64)
    out = []
    frames = ("check that it maps the camera's optical frame (x right, y down, z forward) to the body "
              "(x forward, y left, z up)")
    h = float(T[2, 3])
    if not h > 0:
        out.append(f"{where}: T_body_camera puts the camera at body z = {h:g} m, not above the ground under "
                   f"the robot (body z = 0, the body's origin); {frames}, in metres")
    c = camera
    off = [f"camera.{k} = {v:g} px" for k, v, n in (("cx", float(c.cx), c.width), ("cy", float(c.cy), c.height))
           if not PRINCIPAL_POINT_SPAN[0] * n <= v <= PRINCIPAL_POINT_SPAN[1] * n]
    if off:
        lo, hi = PRINCIPAL_POINT_SPAN
        verb = "puts" if len(off) == 1 else "put"
        out.append(f"{where}: {' and '.join(off)} {verb} the principal point outside the middle "
                   f"{(hi - lo) * 100:.0f} % of the {c.width}x{c.height} px image, where rectified cameras usually "
                   f"have it: is this the calibration of another image size (fx, fy, cx, cy scale with it)?")
    lifted = T.copy()
    lifted[2, 3] = 1.0          # (whether a ray descends does not depend on the height)
    if np.isinf(ground_depth_range(camera, lifted)[0]):
        look = float(np.degrees(np.arcsin(np.clip(T[2, 2], -1.0, 1.0))))   # the optical axis's elevation
        out.append(f"{where}: T_body_camera points the camera's optical axis {abs(look):.0f} deg "
                   f"{'above' if look > 0 else 'below'} the horizontal, and no pixel's ray reaches the ground "
                   f"under the robot, so whatever the images show is mapped off the ground; {frames}")
    return out


# -------------------------------------------------------------------- reading
def open_recording(path: str | Path) -> Recording:
    """Open and fully validate a recording folder (or its ``recording.json``, or the output folder of
    ``python -m pipeline explore``, whose ``recording/`` it opens: CONTRACTS.md).

    Raises
    ------
    InputError
        For every bad case CONTRACTS.md lists, naming the file and the field.
    """
    path = Path(path)
    root = path.parent if path.name == "recording.json" else path
    if not (root / "recording.json").exists() and (root / "recording" / "recording.json").is_file():
        root = root / "recording"           # an explore output folder
    jpath = root / "recording.json"
    if not root.exists():
        raise InputError(root, None, "recording folder not found")
    if not root.is_dir():
        raise InputError(root, None, "is a file, not a recording folder (a folder holding recording.json)")
    if not jpath.is_file():
        raise InputError(jpath, None, "not found (a recording folder must hold recording.json)")
    try:
        text = jpath.read_text(encoding="utf-8-sig")   # (a BOM, as Windows editors write, is skipped)
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(jpath, None, f"cannot read: {e}") from None
    doc = parse_json(text, jpath)
    if not isinstance(doc, dict):
        raise InputError(jpath, None, "expected a JSON object")

    fmt = doc.get("format")
    if fmt != FORMAT:
        raise InputError(jpath, "format", f"expected \"{FORMAT}\", got {short_repr(fmt)}")
    ver = doc.get("version")
    if isinstance(ver, bool) or not isinstance(ver, int):
        raise InputError(jpath, "version", f"expected a whole number, got {short_repr(ver)}")
    if ver > VERSION:
        raise InputError(jpath, "version", f"version {short_repr(ver)} is newer than this program reads ({VERSION}); "
                                           "update the program")
    if ver < 1:
        raise InputError(jpath, "version", f"expected 1, got {ver}")

    name = doc.get("name", root.name)
    if not isinstance(name, str):
        raise InputError(jpath, "name", "expected text")

    camera = _parse_camera(doc.get("camera"), jpath)
    if "T_body_camera" not in doc:
        raise InputError(jpath, "T_body_camera", "missing")
    T_bc = _parse_pose(doc["T_body_camera"], jpath, "T_body_camera")

    frames_doc = doc.get("frames")
    if not isinstance(frames_doc, list) or not frames_doc:
        raise InputError(jpath, "frames", "expected a non-empty list of frames")
    frames = []
    prev_t = -math.inf
    for k, fr in enumerate(frames_doc):
        where = f"frames[{k}]"
        if not isinstance(fr, dict):
            raise InputError(jpath, where, "expected an object")
        t = fr.get("t")
        _check_number(t, jpath, f"{where}.t")
        if not t > prev_t:
            raise InputError(jpath, f"{where}.t", f"time {t} does not increase (previous frame: {prev_t})")
        prev_t = float(t)
        if "T_world_body" in fr:
            T_wb = _parse_pose(fr["T_world_body"], jpath, f"{where}.T_world_body")
        elif len(frames_doc) == 1:
            T_wb = np.eye(4)
        else:
            raise InputError(jpath, f"{where}.T_world_body", "missing (optional only for a one-frame recording)")
        if frames:
            _check_step(frames[-1].T_world_body, T_wb, jpath, k)
        paths = []
        for side in ("left", "right"):
            rel = fr.get(side)
            if not isinstance(rel, str) or not rel:
                raise InputError(jpath, f"{where}.{side}", f"expected an image file name, got {rel!r}")
            p = root / rel
            _check_image_file(p, camera, jpath, f"{where}.{side}")
            paths.append(p)
        frames.append(RecordingFrame(k, float(t), paths[0], paths[1], T_wb, camera))

    goal = doc.get("goal_xy")
    if goal is not None:
        goal = check_coordinates(_parse_numbers(goal, 2, jpath, "goal_xy"), jpath, "goal_xy")
    return Recording(root, name, camera, T_bc, frames, goal)


def _check_number(x, jpath, fieldname, what: str = "a number") -> None:
    """Refuse ``x`` unless it is a finite JSON number (not a boolean), naming ``fieldname`` of ``jpath``."""
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        raise InputError(jpath, fieldname, f"expected {what}, got {short_repr(x)}")
    if not is_finite(x):
        raise InputError(jpath, fieldname, f"not finite: {short_repr(x)}")


def _parse_numbers(v, n, jpath, fieldname):
    if not isinstance(v, (list, tuple)) or len(v) != n:
        raise InputError(jpath, fieldname, f"expected a list of {n} numbers, got {v!r}")
    for x in v:
        _check_number(x, jpath, fieldname, "numbers")
    return v


#: the widest stereo baseline a recording may hold: beyond, it is another unit (a baseline in millimetres,
#: 120 for 0.12 m, put every depth 1000 times too far and left the map empty without a word)
MAX_BASELINE_M = 10.0


def check_camera(camera: CameraModel, source, prefix: str = "") -> CameraModel:
    """``camera`` if a recording could hold it (the checks of ``recording.json``'s ``camera``), else an
    InputError naming ``source`` (e.g. a calibration file) and ``prefix + field``: for importers, which
    must not write a recording their own reader refuses."""
    return _parse_camera({k: getattr(camera, k) for k in _CAMERA_KEYS + ("doffs_px",)}, source, prefix)


def _parse_camera(cam, jpath, prefix: str = "camera.") -> CameraModel:
    if not isinstance(cam, dict):
        raise InputError(jpath, "camera", "missing or not an object")
    vals = {}
    for key in _CAMERA_KEYS + ("doffs_px",):
        if key not in cam:
            if key == "doffs_px":
                vals[key] = 0.0
                continue
            raise InputError(jpath, f"{prefix}{key}", "missing")
        v = cam[key]
        _check_number(v, jpath, f"{prefix}{key}")
        vals[key] = v
    for key in ("width", "height"):
        if not float(vals[key]).is_integer() or vals[key] < 1:
            raise InputError(jpath, f"{prefix}{key}", f"expected a positive whole number, got {vals[key]}")
    for key in ("fx", "fy", "baseline_m"):
        if not vals[key] > 0:
            raise InputError(jpath, f"{prefix}{key}", f"must be positive, got {vals[key]}")
    if vals["baseline_m"] > MAX_BASELINE_M:
        raise InputError(jpath, f"{prefix}baseline_m", f"{vals['baseline_m']:g} m: more than {MAX_BASELINE_M:g} m, "
                         "no rover's stereo head (given in millimetres? the format wants metres)")
    # a principal point beyond one image size outside the image, or a disparity offset of a whole image
    # width, is no rectified camera (and would size arrays by it)
    for key, size in (("cx", vals["width"]), ("cy", vals["height"])):
        if not -size <= vals[key] <= 2 * size:
            raise InputError(jpath, f"{prefix}{key}", f"{vals[key]} px is not near the {int(size)} px image "
                                                      f"(expected {-int(size)} .. {2 * int(size)})")
    if not abs(vals["doffs_px"]) < vals["width"]:
        raise InputError(jpath, f"{prefix}doffs_px", f"{vals['doffs_px']} px: expected less than the image "
                                                     f"width ({int(vals['width'])} px) in magnitude")
    return CameraModel(int(vals["width"]), int(vals["height"]), float(vals["fx"]), float(vals["fy"]),
                       float(vals["cx"]), float(vals["cy"]), float(vals["baseline_m"]),
                       float(vals["doffs_px"]))


#: how far from orthonormal (max |R R^T - I|) a pose's rotation may be and still be read, made orthonormal:
#: entries rounded to 3 decimals, as loggers write them, give up to ~1e-3 (refused before, "not rigid")
MAX_ROTATION_ROUNDING = 2e-3


def _parse_pose(v, jpath, fieldname) -> np.ndarray:
    if (not isinstance(v, list) or len(v) != 4
            or not all(isinstance(r, list) and len(r) == 4 for r in v)):
        raise InputError(jpath, fieldname, "expected a 4x4 matrix (a list of 4 rows of 4 numbers)")
    for r in v:
        for x in r:
            _check_number(x, jpath, fieldname, "numbers")
    T = np.array(v, dtype=np.float64)
    for i in range(3):      # (a translation of 1e300 m is rigid, but sizes the maps by it)
        check_coordinates(T[i:i + 1, 3], jpath, f"{fieldname}[{i}][3]")
    if not is_rigid(T):
        R = T[:3, :3]
        off = float(np.abs(R @ R.T - np.eye(3)).max())
        if not np.allclose(T[3], (0.0, 0.0, 0.0, 1.0), atol=1e-4, rtol=0.0):
            raise InputError(jpath, fieldname, f"not a rigid transform: the last row is {T[3].tolist()}, "
                                               "not 0 0 0 1")
        det = float(np.linalg.det(R))
        if off > MAX_ROTATION_ROUNDING:
            raise InputError(jpath, fieldname, f"not a rigid transform: the rotation is off orthonormal by "
                             f"{off:.1e} (up to {MAX_ROTATION_ROUNDING:g}, as entries rounded to 3 decimals give, "
                             "is accepted)" + (f", and its determinant is {det:.3g}, not 1"
                                                  if abs(det - 1) > 1e-3 else ""))
        if det <= 0:
            raise InputError(jpath, fieldname, f"not a rigid transform: the rotation's determinant is {det:.3g}, "
                                               "not 1 (a reflection: a left-handed frame)")
        u, _, vt = np.linalg.svd(R)      # rounded entries: the nearest rotation (moves it by about `off`)
        T = T.copy()
        T[:3, :3] = u @ vt
        T[3] = (0.0, 0.0, 0.0, 1.0)
    return T


def _check_step(T_prev: np.ndarray, T: np.ndarray, jpath, k: int) -> None:
    """Refuse frame k's pose when the body moved more than :data:`MAX_FRAME_STEP_M` since frame k - 1."""
    step = float(np.linalg.norm(T[:3, 3] - T_prev[:3, 3]))
    if step > MAX_FRAME_STEP_M:
        raise InputError(jpath, f"frames[{k}].T_world_body",
                         f"moves {step:.1f} m from frames[{k - 1}], more than {MAX_FRAME_STEP_M:g} m between two "
                         f"frames (a pose in other units, or a gap in the data): split the recording")


def _png_complete(read, size: int) -> bool:
    """Whether a PNG's chunks (after the signature) run on to a whole IEND chunk: each chunk's header is
    read (``read(pos, n)`` -> bytes) and its data and CRC skipped; a file cut short ends before IEND."""
    pos = 8
    while pos + 8 <= size:
        head = read(pos, 8)
        n = struct.unpack(">I", head[:4])[0]
        if head[4:8] == b"IEND":
            return pos + 12 + n <= size          # its CRC too
        pos += 12 + n
    return False


def _jpeg_complete(data: bytes) -> bool:
    """Whether a JPEG has an end-of-image marker after its first start-of-scan: the marker segments
    before the scan (APPn, EXIF thumbnails with their own end marker, COM, tables) are skipped by their
    lengths, then the scan data (where 0xFF bytes are stuffed, so FF D9 is only the real end) searched."""
    pos, n = 2, len(data)
    while pos + 4 <= n:
        if data[pos] != 0xFF:
            return False                       # not a marker where one must be: corrupt
        marker = data[pos + 1]
        if marker == 0xFF:                     # fill byte
            pos += 1
            continue
        if marker == 0xD9:
            return True
        if marker == 0x01 or 0xD0 <= marker <= 0xD7:
            pos += 2
            continue
        length = struct.unpack(">H", data[pos + 2:pos + 4])[0]
        if marker == 0xDA:                     # start of scan: the end marker follows the scan data
            return data.find(b"\xff\xd9", pos + 2 + length) >= 0
        pos += 2 + length
    return False


_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _truncated_bytes(data: bytes) -> bool:
    """Whether the bytes of a PNG or JPEG file were cut short (see :func:`_truncated`)."""
    if data[:8] == _PNG_SIGNATURE:
        return not _png_complete(lambda pos, n: data[pos:pos + n], len(data))
    if data[:3] == b"\xff\xd8\xff":
        return not _jpeg_complete(data)
    return False


def _truncated(p: Path) -> bool:
    """Whether a PNG or JPEG file was cut short (a partial copy or download): its structure is walked to
    its end marker, which bytes appended after it (padding, a trailer) do not hide.  Checked before the
    decoder, which decodes a cut JPEG with grey rows and says so only on stderr.  A PNG's chunk headers
    are read where they lie (the file is not read whole: this runs on every image when a recording opens)."""
    with open(p, "rb") as fh:
        head = fh.read(8)
        if head == _PNG_SIGNATURE:
            size = fh.seek(0, 2)

            def read(pos, n):
                fh.seek(pos)
                return fh.read(n)
            return not _png_complete(read, size)
        if head[:3] == b"\xff\xd8\xff":
            fh.seek(0)
            return not _jpeg_complete(fh.read())
    return False


def _image_size_from_header(p: Path) -> tuple[int, int] | None:
    """(width, height) from a PNG header, or None when it is not a PNG."""
    with open(p, "rb") as fh:
        head = fh.read(33)
    if len(head) >= 24 and head[:8] == _PNG_SIGNATURE and head[12:16] == b"IHDR":
        w, h = struct.unpack(">II", head[16:24])
        bit_depth = head[24]
        if bit_depth != 8:
            return (-1, bit_depth)
        return (w, h)
    return None


def _check_image_file(p: Path, camera: CameraModel, jpath, fieldname):
    if not p.is_file():
        raise InputError(jpath, fieldname, f"image file not found: {p}")
    try:
        size = _image_size_from_header(p)
        if _truncated(p):
            raise InputError(p, fieldname, "truncated image (it ends before its end marker)")
    except OSError as e:
        raise InputError(p, fieldname, f"cannot read image: {e}") from None
    if size is None:
        img = read_image_file(p, fieldname)
        size = (img.shape[1], img.shape[0])
    if size[0] == -1:
        raise InputError(p, fieldname, f"expected an 8-bit image, got {size[1]}-bit")
    if size != (camera.width, camera.height):
        raise InputError(p, fieldname, f"image is {size[0]}x{size[1]} px but camera says "
                                       f"{camera.width}x{camera.height}")


_STDERR_LOCK = threading.Lock()


def decode_image(data: bytes, flags: int = cv2.IMREAD_UNCHANGED) -> np.ndarray | None:
    """``cv2.imdecode`` of a file's bytes without the decoder's own stderr lines.

    libpng reports a damaged file on the process's stderr (``libpng error: IDAT: incorrect
    data check``) before OpenCV returns None, and the caller's one-line message would come
    second.  File descriptor 2 is pointed at a temporary file for the decode (under a lock,
    so concurrent decodes cannot swap it back wrongly) and restored in a ``finally``, even
    when the decode raises; what else was written to stderr meanwhile (other threads) is
    passed on, only the ``libpng`` lines are dropped.  Lines another thread writes while fd 2
    is put back may come out before the held-back ones; output of a crash inside the decoder
    itself would be lost with the temporary file.  The guard is best-effort: without a
    temporary file, or with a stderr that cannot be written, the decode runs unguarded or its
    held-back lines are dropped, never failing the decode.

    Returns
    -------
    ndarray or None
        As ``cv2.imdecode`` (None when the bytes are not a readable image).
    """
    buf = np.frombuffer(data, np.uint8)
    if buf.size == 0:
        return None
    with _STDERR_LOCK:
        try:
            saved = os.dup(2)
        except OSError:             # no stderr to guard: decode unguarded
            return cv2.imdecode(buf, flags)
        try:
            tmp = tempfile.TemporaryFile()
        except OSError:             # no temporary file: decode unguarded
            os.close(saved)
            return cv2.imdecode(buf, flags)
        try:
            try:
                sys.stderr.flush()
            except (AttributeError, OSError, ValueError):
                pass
            os.dup2(tmp.fileno(), 2)
            try:
                return cv2.imdecode(buf, flags)
            finally:
                os.dup2(saved, 2)
                _pass_on(tmp, saved)
        finally:
            tmp.close()
            os.close(saved)


_OPENCV_CODEC_LOG = re.compile(rb"^\[ *(WARN|ERROR|INFO|DEBUG|FATAL):[^\]]*\] global (grfmt_\w+|loadsave|bitstrm)\.cpp")


def _decoder_line(line: bytes) -> bool:
    """A line the image decoders print about a damaged file: libpng's, or OpenCV's own codec log
    (``[ WARN:0@0.250] global grfmt_png.cpp:855 read_chunk ...``, ``[ERROR:0@0.018] global
    loadsave.cpp:1412 imdecode_ ...: Unexpected end of input stream``)."""
    return line.startswith(b"libpng ") or _OPENCV_CODEC_LOG.match(line) is not None


def _pass_on(tmp, fd: int) -> None:
    """Write what ``tmp`` caught, less the decoders' lines (and the blank line OpenCV ends a message with), to
    ``fd`` (best-effort: a closed or full stderr drops it)."""
    try:
        tmp.seek(0)
        kept, dropped = [], False
        for line in tmp.read().splitlines(keepends=True):
            if _decoder_line(line) or (dropped and not line.strip()):
                dropped = True
                continue
            dropped = False
            kept.append(line)
        rest = b"".join(kept)
        while rest:
            rest = rest[os.write(fd, rest):]
    except OSError:
        pass


def image_channels(img: np.ndarray) -> np.ndarray:
    """A decoded image (OpenCV's BGR order) as grey (H, W) or RGB (H, W, 3), uint8 or uint16.

    Raises
    ------
    ValueError
        Another pixel type (e.g. float TIFF), with a short reason.
    """
    if img.dtype not in (np.uint8, np.uint16):
        raise ValueError(f"expected an 8- or 16-bit image, got {img.dtype}")
    if img.ndim == 3 and img.shape[2] == 1:
        return np.ascontiguousarray(img[:, :, 0])
    if img.ndim == 3 and img.shape[2] == 4:
        return cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    if img.ndim == 3:
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    return img


def read_image_file(path, fieldname: str | None = None) -> np.ndarray:
    """An image file as grey (H, W) or RGB (H, W, 3), uint8 or uint16 (:func:`image_channels`).

    Raises
    ------
    InputError
        Naming ``path`` (and ``fieldname``): unreadable, damaged or not an image, or another pixel type.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise InputError(path, fieldname, f"cannot read image: {e.strerror or e}") from None
    img = decode_image(data)
    if img is None:
        raise InputError(path, fieldname, "not a readable image (damaged, truncated or not an image)")
    try:
        return image_channels(img)
    except ValueError as e:
        raise InputError(path, fieldname, str(e)) from None


def _read_image(p: Path, camera: CameraModel, grey: bool, fieldname: str | None = None) -> np.ndarray:
    try:
        data = p.read_bytes()       # read once: checked, then decoded
    except OSError as e:
        raise InputError(p, fieldname, f"cannot read image: {e}") from None
    if _truncated_bytes(data):      # (changed since the recording was opened)
        raise InputError(p, fieldname, "truncated image (it ends before its end marker)")
    img = decode_image(data)
    if img is None:
        raise InputError(p, fieldname, "not a readable image (corrupt or truncated)")
    if img.dtype != np.uint8:
        raise InputError(p, fieldname, f"expected an 8-bit image, got {img.dtype}")
    if img.shape[:2] != (camera.height, camera.width):
        raise InputError(p, fieldname, f"image is {img.shape[1]}x{img.shape[0]} px but camera says "
                                       f"{camera.width}x{camera.height}")
    if img.ndim == 3 and img.shape[2] == 4:
        img = img[:, :, :3]
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if grey else cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    return img


# -------------------------------------------------------------------- writing
def write_recording(out_dir: str | Path, *, camera: CameraModel, T_body_camera, frames: Iterable,
                    name: str = "recording", goal_xy=None, ground_truth: dict | None = None,
                    extra: dict | None = None) -> Path:
    """Write a contract recording folder.

    Parameters
    ----------
    out_dir : path
        Created if missing; an existing recording there is replaced, but only once the new one is
        whole: everything is first written into a hidden folder inside ``out_dir`` and moved into
        place at the end (:func:`_commit`).  If ``frames`` raises (an import that meets a bad pair at
        frame k) or a write fails, the hidden folder is removed and what ``out_dir`` held is left as it
        was; a folder made for the new recording is removed again.  Should a move into place itself
        fail, the folder is left without a ``recording.json`` (refused by every reader), never with old
        poses over new images.
    frames : iterable of (t, left, right, T_world_body)
        ``left``/``right`` uint8 (H, W) grey or (H, W, 3) RGB arrays.
    ground_truth : dict, optional
        Arrays for ``ground_truth.npz`` (``height``, ``origin_xy``,
        ``resolution_m``, optionally ``obstacle``).
    extra : dict, optional
        Additional top-level JSON keys (readers ignore unknown keys).

    Raises
    ------
    InputError
        A file or folder cannot be written (naming it and why), a goal not finite or beyond 1e8 m, an
        image that is not uint8 or not the camera's size (the reader would refuse it).
    """
    commit, discard = stage_recording(out_dir, camera=camera, T_body_camera=T_body_camera, frames=frames,
                                      name=name, goal_xy=goal_xy, ground_truth=ground_truth, extra=extra)
    try:
        return commit()
    finally:
        discard()


def stage_recording(out_dir: str | Path, *, camera: CameraModel, T_body_camera, frames: Iterable,
                    name: str = "recording", goal_xy=None, ground_truth: dict | None = None,
                    extra: dict | None = None):
    """The first half of :func:`write_recording` (same arguments): the whole recording written into a
    hidden folder inside ``out_dir``, nothing of ``out_dir``'s own touched yet.

    Returns ``(commit, discard)``: ``commit()`` moves it into place (quick: renames) and returns
    ``out_dir``; ``discard()`` removes what is left of the hidden folder (and a folder made for it), and
    is harmless after a commit.  A failure while writing discards by itself and raises.
    """
    out = Path(out_dir)
    if goal_xy is not None:     # (a NaN would be written as NaN, which is not JSON)
        goal_xy = check_coordinates(goal_xy, out / "recording.json", "goal_xy")
    check_outputs(out, ("recording.json", "ground_truth.npz"), ("left", "right"))
    stage, discard = make_stage(out, ("left", "right"))     # (the folders made: removed again if it fails)
    try:
        n_frames = _write_staged(stage, out, camera, T_body_camera, frames, name, goal_xy, ground_truth, extra)
    except BaseException:
        discard()
        raise
    done = []

    def commit() -> Path:
        try:
            _commit(stage, out)
        finally:
            shutil.rmtree(stage, ignore_errors=True)
        done.append(True)
        _remove_stale(out, n_frames, keep_truth=ground_truth is not None)
        return out

    def discard_unless_done() -> None:
        if done:
            return
        discard()
    return commit, discard_unless_done


def _commit(stage: Path, out: Path) -> None:
    """Move the recording written into ``stage`` into ``out``, replacing the one there.

    What could be in the way (a folder where a new file goes) is checked before anything moves, so such a
    failure leaves the old recording whole.  Then the old ``recording.json`` goes first: a move that
    fails after it (a full disk, Ctrl-C) leaves a folder without a recording.json, which every reader
    refuses, never old poses over new images.  The new ``recording.json`` comes last.
    """
    moves = [(f, out / side / f.name) for side in ("left", "right") for f in sorted((stage / side).iterdir())]
    if (stage / "ground_truth.npz").exists():
        moves.append((stage / "ground_truth.npz", out / "ground_truth.npz"))
    for _, dst in moves:
        if dst.is_dir() or (dst.parent.exists() and not dst.parent.is_dir()):
            bad = dst if dst.is_dir() else dst.parent
            raise InputError(bad, None, "cannot write: a " + ("folder" if bad.is_dir() else "file") +
                             " of that name is in the way (the recording there is left as it was)")
    with writing(out, "move the new recording into place", (stage, out)):
        (out / "recording.json").unlink(missing_ok=True)
        try:
            for side in ("left", "right"):
                (out / side).mkdir(exist_ok=True)
            for src, dst in moves:
                os.replace(src, dst)
            os.replace(stage / "recording.json", out / "recording.json")
        except BaseException as e:
            if isinstance(e, OSError):      # named as the recording's file, and what is left said
                raise InputError(out / "recording.json", None,
                                 f"moving the new recording into place failed ({e.strerror or e}): the folder "
                                 "holds no recording now; write it again") from None
            raise


def _write_staged(stage: Path, out: Path, camera: CameraModel, T_body_camera, frames: Iterable, name: str,
                  goal_xy, ground_truth: dict | None, extra: dict | None) -> int:
    """Write the recording of :func:`write_recording` into ``stage``; errors name the files of ``out``
    they stand for.  Returns the number of frames written."""
    staged = (stage, out)
    for sub in ("left", "right"):
        with writing(out / sub, "create the folder", staged):
            (stage / sub).mkdir()
    doc_frames = []
    T_prev = None
    for k, (t, left, right, T_wb) in enumerate(frames):
        # the reader's pose limits, so that nothing writes a recording it then refuses
        T_wb = np.asarray(T_wb, dtype=np.float64)
        check_coordinates(T_wb[:3, 3], out / "recording.json", f"frames[{k}].T_world_body translation")
        if T_prev is not None:
            _check_step(T_prev, T_wb, out / "recording.json", k)
        T_prev = T_wb
        names = {}
        for side, img in (("left", left), ("right", right)):
            rel = f"{side}/{k:06d}.png"
            arr = np.asarray(img)
            # the reader's image checks (_read_image), so that nothing writes a recording it then refuses
            if arr.dtype != np.uint8:
                raise InputError(out / rel, f"frames[{k}].{side}", f"expected an 8-bit (uint8) image, got {arr.dtype}"
                                 " (the recording format holds 8-bit images; scale 16-bit ones first, e.g. "
                                 "pipeline.stereo.pair_to_8bit)")
            if arr.ndim not in (2, 3) or arr.shape[:2] != (camera.height, camera.width):
                raise InputError(out / rel, f"frames[{k}].{side}", f"image of shape {arr.shape} but camera says "
                                 f"{camera.width}x{camera.height}")
            if arr.ndim == 3:
                arr = cv2.cvtColor(arr, cv2.COLOR_RGB2BGR)
            ok, png = cv2.imencode(".png", arr)
            if not ok:
                raise ValueError(f"cannot encode a {arr.dtype} {arr.shape} image as PNG")
            with writing(out / rel, staged=staged):    # (cv2.imwrite says only False, not why)
                (stage / rel).write_bytes(png.tobytes())
            names[side] = rel
        doc_frames.append({"t": float(t), "left": names["left"], "right": names["right"],
                           "T_world_body": np.asarray(T_wb, dtype=float).tolist()})
    doc = {"format": FORMAT, "version": VERSION, "name": name, "camera": camera.to_json(),
           "T_body_camera": np.asarray(T_body_camera, dtype=float).tolist(), "frames": doc_frames}
    if goal_xy is not None:
        doc["goal_xy"] = [float(goal_xy[0]), float(goal_xy[1])]
    if extra:
        doc.update(extra)
    with writing(out / "recording.json", staged=staged):
        (stage / "recording.json").write_text(json.dumps(doc, indent=1), encoding="utf-8")
    if ground_truth is not None:
        with writing(out / "ground_truth.npz", staged=staged):
            np.savez_compressed(stage / "ground_truth.npz", **ground_truth)
    return len(doc_frames)


def _remove_stale(out: Path, n_frames: int, keep_truth: bool) -> None:
    """Remove what an earlier recording written to ``out`` left and this one does not describe: frame
    images ``left|right/NNNNNN.png`` from ``n_frames`` on, and a ``ground_truth.npz`` this one lacks
    (benchmarks would score the new map against another world's truth).  Other files are left alone.  A
    frame image that cannot be removed is warned of, not an error (the new recording is in place already
    and does not list it); a truth file that cannot be is one."""
    stale = [p for side in ("left", "right") for p in (out / side).glob("[0-9]" * 6 + ".png")
             if int(p.stem) >= n_frames]
    for p in stale:     # (after the move: a failure here must not undo a recording already in place)
        try:
            p.unlink()
        except OSError as e:
            print(f"warning: {p}: cannot remove this image an earlier recording left ({e.strerror or e}); "
                  "the new recording does not use it", file=sys.stderr)
    if not keep_truth and (out / "ground_truth.npz").is_file():
        with writing(out / "ground_truth.npz", "remove (left by an earlier recording)"):
            (out / "ground_truth.npz").unlink()
