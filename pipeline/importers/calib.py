"""Stereo calibration files of rectified image folders -> :class:`~pipeline.types.CameraModel`.

Formats (chosen by content, not by name):

- **Middlebury** ``calib.txt`` (Scharstein et al., "High-resolution stereo
  datasets with subpixel-accurate ground truth", GCPR 2014)::

      cam0=[3979.911 0 1244.772; 0 3979.911 1019.507; 0 0 1]
      cam1=[3979.911 0 1369.115; 0 3979.911 1019.507; 0 0 1]
      doffs=124.343
      baseline=193.001        (millimetres)
      width=2964
      height=1988
      ndisp=270

  ``Z = baseline * f / (d + doffs)`` with ``doffs = cx1 - cx0``.
- **KITTI** (Geiger et al., "Vision meets robotics: the KITTI dataset", IJRR
  2013): odometry ``calib.txt`` with ``P0: ..`` .. ``P3: ..`` (3x4 row-major
  rectified projections) or raw-data ``calib_cam_to_cam.txt`` with
  ``P_rect_00: ..`` .. ``P_rect_03: ..`` and ``S_rect_0k: w h``.  The pair is
  cameras (0, 1) (grey) or (2, 3) (colour); the baseline is
  ``(P_left[0,3] - P_right[0,3]) / fx``.
- **JSON** ``{"fx":, "fy":, "cx":, "cy":, "baseline_m": [, "doffs_px":, "width":, "height":]}``.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np

from pipeline.errors import InputError, is_finite, parse_json, read_text, short_repr
from pipeline.recording import check_camera
from pipeline.types import CameraModel

CALIB_NAMES = ("calib.txt", "calib.json", "calib_cam_to_cam.txt", "camera.json", "calibration.json")


def find_calib(folder: Path) -> Path | None:
    """The first calibration file of :data:`CALIB_NAMES` found in ``folder`` (or its parent)."""
    for base in (folder, folder.parent):
        for name in CALIB_NAMES:
            if (base / name).is_file():
                return base / name
    return None


def read_calib(path: str | Path, *, image_size: tuple[int, int] | None = None,
               kitti_pair: tuple[int, int] | None = None) -> CameraModel:
    """Read a calibration file in any supported format.

    Parameters
    ----------
    path : path
    image_size : (width, height), optional
        The images' size; used when the file does not state it and checked
        against it when it does.
    kitti_pair : (left, right) camera numbers, optional
        Which KITTI cameras the images are from; default (2, 3) when present,
        else (0, 1).

    Raises
    ------
    InputError
        Unreadable file, unknown format, missing or impossible values.
    """
    path = Path(path)
    text = read_text(path, "calibration")
    stripped = text.lstrip()
    if stripped.startswith("{"):
        cam = _json_calib(path, text, image_size)
    elif re.search(r"^\s*cam0\s*=", text, re.M):
        cam = _middlebury_calib(path, text, image_size)
    elif re.search(r"^\s*(P_rect_0\d|P\d)\s*:", text, re.M):
        cam = _kitti_calib(path, text, image_size, kitti_pair)
    else:
        raise InputError(path, None, "unknown calibration format: expected Middlebury (cam0=[...], "
                                     "baseline=...), KITTI (P0: .. P3: or P_rect_02:) or JSON "
                                     "(fx, fy, cx, cy, baseline_m)")
    if image_size is not None and (cam.width, cam.height) != tuple(image_size):
        raise InputError(path, "width/height", f"calibration is for {cam.width}x{cam.height} px but the "
                                               f"images are {image_size[0]}x{image_size[1]} px")
    return check_camera(cam, path)      # what a recording may hold (its reader would refuse the rest)


def _num(path, field, v, positive=False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not is_finite(v):
        raise InputError(path, field, f"expected a finite number, got {short_repr(v)}")
    if positive and not v > 0:
        raise InputError(path, field, f"must be positive, got {v}")
    return float(v)


def _size(path, w, h, image_size):
    if w is None or h is None:
        if image_size is None:
            raise InputError(path, "width/height", "missing and no image to take them from")
        return int(image_size[0]), int(image_size[1])
    return int(w), int(h)


def _json_calib(path, text, image_size) -> CameraModel:
    doc = parse_json(text, path)
    if not isinstance(doc, dict):
        raise InputError(path, None, "expected a JSON object")
    if "camera" in doc and isinstance(doc["camera"], dict):  # a recording.json-style camera block
        doc = doc["camera"]
    vals = {}
    for key in ("fx", "fy", "cx", "cy", "baseline_m"):
        if key not in doc:
            raise InputError(path, key, "missing (expected fx, fy, cx, cy, baseline_m [, doffs_px])")
        vals[key] = _num(path, key, doc[key], positive=key in ("fx", "fy", "baseline_m"))
    doffs = _num(path, "doffs_px", doc.get("doffs_px", 0.0))
    for key in ("width", "height"):
        if key in doc:
            v = _num(path, key, doc[key], positive=True)
            if not v.is_integer():
                raise InputError(path, key, f"expected a whole number, got {v}")
    w, h = _size(path, doc.get("width"), doc.get("height"), image_size)
    return CameraModel(w, h, vals["fx"], vals["fy"], vals["cx"], vals["cy"], vals["baseline_m"], doffs)


def _parse_matrix(path, field, s) -> np.ndarray:
    s = s.strip().strip("[]")
    rows = [r.split() for r in s.split(";")]
    try:
        M = np.array([[float(x) for x in r] for r in rows])
    except ValueError:
        raise InputError(path, field, f"expected a 3x3 matrix [a b c; d e f; g h i], got {s!r}") from None
    if M.shape != (3, 3) or not np.all(np.isfinite(M)):
        raise InputError(path, field, f"expected a finite 3x3 matrix, got shape {M.shape}")
    return M


def _middlebury_calib(path, text, image_size) -> CameraModel:
    kv = {}
    for line in text.splitlines():
        if "=" in line:
            k, v = line.split("=", 1)
            kv[k.strip()] = v.strip()
    for key in ("cam0", "baseline"):
        if key not in kv:
            raise InputError(path, key, "missing (Middlebury calib.txt needs cam0, cam1, doffs, baseline)")
    K0 = _parse_matrix(path, "cam0", kv["cam0"])
    K1 = _parse_matrix(path, "cam1", kv["cam1"]) if "cam1" in kv else None

    def scalar(key, default=None):
        if key not in kv:
            if default is None:
                raise InputError(path, key, "missing")
            return default
        try:
            v = float(kv[key])
        except ValueError:
            raise InputError(path, key, f"expected a number, got {kv[key]!r}") from None
        if not math.isfinite(v):
            raise InputError(path, key, f"must be a finite number, got {kv[key]!r}")
        return v

    baseline_mm = scalar("baseline")
    if not baseline_mm > 0:
        raise InputError(path, "baseline", f"must be positive (millimetres), got {baseline_mm}")
    doffs = scalar("doffs", (K1[0, 2] - K0[0, 2]) if K1 is not None else 0.0)
    w = int(scalar("width")) if "width" in kv else None
    h = int(scalar("height")) if "height" in kv else None
    w, h = _size(path, w, h, image_size)
    if not (K0[0, 0] > 0 and K0[1, 1] > 0):
        raise InputError(path, "cam0", "focal lengths must be positive")
    return CameraModel(w, h, float(K0[0, 0]), float(K0[1, 1]), float(K0[0, 2]), float(K0[1, 2]),
                       baseline_mm / 1000.0, float(doffs))


def _kitti_calib(path, text, image_size, kitti_pair) -> CameraModel:
    kv = {}
    for line in text.splitlines():
        if ":" in line:
            k, v = line.split(":", 1)
            kv[k.strip()] = v.strip()

    def proj(k):
        for key in (f"P_rect_0{k}", f"P{k}", f"P_rect_{k}"):
            if key in kv:
                try:
                    P = np.array([float(x) for x in kv[key].split()])
                except ValueError:
                    raise InputError(path, key, "expected 12 numbers") from None
                if P.size != 12 or not np.all(np.isfinite(P)):
                    raise InputError(path, key, f"expected 12 finite numbers, got {P.size}")
                return key, P.reshape(3, 4)
        return None, None

    if kitti_pair is None:
        kitti_pair = (2, 3) if proj(2)[0] and proj(3)[0] else (0, 1)
    (kl, Pl), (kr, Pr) = proj(kitti_pair[0]), proj(kitti_pair[1])
    if Pl is None or Pr is None:
        have = ", ".join(k for k in kv if k.startswith("P"))
        raise InputError(path, f"P{kitti_pair[0]}/P{kitti_pair[1]}",
                         f"projection matrices of cameras {kitti_pair} missing; found: {have or 'none'}")
    fx = Pl[0, 0]
    if not (fx > 0 and Pl[1, 1] > 0):
        raise InputError(path, kl, f"focal lengths must be positive, got fx {fx:g}, fy {Pl[1, 1]:g}")
    # P[0,3] = -fx * b_x (b_x: camera's x offset from the reference camera in the rectified frame)
    baseline = (Pl[0, 3] - Pr[0, 3]) / fx
    if not baseline > 0:
        raise InputError(path, kr, f"baseline from {kl}/{kr} is {baseline:.4f} m; expected the right camera "
                                   "to the right of the left one (positive)")
    w = h = None
    s_key = f"S_rect_0{kitti_pair[0]}"
    if s_key in kv:
        try:
            w, h = (int(round(float(x))) for x in kv[s_key].split())
        except (ValueError, OverflowError):       # (OverflowError: 1e400, inf)
            raise InputError(path, s_key, "expected width height") from None
    w, h = _size(path, w, h, image_size)
    return CameraModel(w, h, float(fx), float(Pl[1, 1]), float(Pl[0, 2]), float(Pl[1, 2]), float(baseline),
                       float(Pr[0, 2] - Pl[0, 2]))


def write_middlebury_calib(path: str | Path, camera: CameraModel, ndisp: int = 64) -> Path:
    """Write ``camera`` as a Middlebury ``calib.txt`` (for tests and examples)."""
    c = camera
    cx1 = c.cx + c.doffs_px
    text = (f"cam0=[{c.fx} 0 {c.cx}; 0 {c.fy} {c.cy}; 0 0 1]\n"
            f"cam1=[{c.fx} 0 {cx1}; 0 {c.fy} {c.cy}; 0 0 1]\n"
            f"doffs={c.doffs_px}\nbaseline={c.baseline_m * 1000.0}\n"
            f"width={c.width}\nheight={c.height}\nndisp={ndisp}\n")
    p = Path(path)
    p.write_text(text, encoding="utf-8")
    return p
