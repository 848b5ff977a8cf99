"""ROS 1 and ROS 2 bags (sqlite3 and MCAP) -> :class:`~.core.Source`, read with ``rosbags``.

Pure Python (``rosbags.highlevel.AnyReader``, no ROS installation).  Steps:

1. **Topics.**  Left/right ``sensor_msgs/Image`` or ``CompressedImage``
   topics (auto: the one image topic whose name contains "left", resp.
   "right"); their ``CameraInfo`` (auto: ``<namespace>/camera_info`` of the
   image topic, else the one info topic with "left"/"right" in its name).
2. **Calibration.**  The rectified camera comes from the projection matrices
   ``P`` (``fx = P[0,0]``, ``baseline = P_l[0,3]/fx_l - P_r[0,3]/fx_r``,
   ``doffs = cx_r - cx_l``).  Raw images are rectified with
   ``cv2.initUndistortRectifyMap(K, D, R, P)`` (``cv2.fisheye`` for the
   ``equidistant`` model); images count as rectified when the topic name
   contains "rect" or ``D = 0`` and ``R = I`` (``--rectified`` overrides).
   Without CameraInfo the import is refused unless ``--calib FILE`` describes
   already rectified images.
3. **Pairing** by header stamp (the bag time when a stamp is zero): each left
   image takes the nearest right image within ``--pair-tolerance-ms``, each
   right image used at most once.
4. **Poses** ``T_world_body`` from ``/tf`` + ``/tf_static``: the chain of
   transforms from the world frame to the body frame through the tf tree
   (each edge interpolated at the pair's time: linear translation, slerp
   rotation; a little extrapolation allowed, ``--pose-tolerance-ms``), or
   from a ``nav_msgs/Odometry`` (or ``geometry_msgs/PoseStamped``) topic.
   Auto: world = the tree's root (``map``/``odom``/``world`` preferred), body =
   ``base_footprint`` (on the ground, as the body frame must be), else
   ``base_link``.  ``T_body_camera`` comes from tf too when the left image's
   ``frame_id`` is in the tree (times the rectification rotation ``R^T``).
   An odometry topic gives the pose of its ``child_frame_id``: that frame is
   the body, unless it is the images' own frame (visual odometry, the
   camera's pose): then the poses are moved to the tree's body frame through
   tf, or, with no such frame, divided by the mount (given or estimated).
   Another child frame than the body, with no tf chain to it, is refused.
   Every pose must be a rotation (a zero quaternion is refused, naming its
   message), and :func:`~.core.check_body_up` refuses a body whose z axis
   leans more than 60 deg from the world's up (a camera's optical frame).
"""

from __future__ import annotations

import re
from pathlib import Path

import cv2
import numpy as np

from pipeline.errors import InputError
from pipeline.importers.core import FrameDesc, Source
from pipeline.recording import decode_image as decode_image_bytes, image_channels
from pipeline.types import CameraModel

IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
INFO_TYPE = "sensor_msgs/msg/CameraInfo"
TF_TYPES = ("tf2_msgs/msg/TFMessage", "tf/msg/tfMessage")
POSE_TYPES = ("nav_msgs/msg/Odometry", "geometry_msgs/msg/PoseStamped",
              "geometry_msgs/msg/PoseWithCovarianceStamped")
BODY_NAMES = ("base_footprint", "base_link", "body", "base")
WORLD_NAMES = ("map", "odom", "world")
SIDE_WORDS = {"left": ("left", "infra1"), "right": ("right", "infra2")}


# ------------------------------------------------------------------ opening
def _bag_paths(path: Path) -> list[Path]:
    if path.is_file() and path.suffix.lower() == ".bag":
        return [path]
    if path.is_file():  # a .db3 / .mcap file: rosbags reads its folder (metadata.yaml)
        if (path.parent / "metadata.yaml").is_file():
            return [path.parent]
        raise InputError(path, "metadata.yaml", "a ROS 2 storage file without its metadata.yaml beside it; "
                                                "pass the bag folder (ros2 bag reindex can recreate the file)")
    if (path / "metadata.yaml").is_file():
        return [path]
    bags = sorted(path.glob("*.bag"))
    if bags:
        return bags
    raise InputError(path, "metadata.yaml", "not a ROS 2 bag folder (no metadata.yaml) and no .bag files in it")


def _reader(paths: list[Path]):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    try:
        reader = AnyReader(paths, default_typestore=get_typestore(Stores.LATEST))
        reader.open()
    except Exception as e:  # noqa: BLE001 - rosbags raises many types for a bad file
        text = re.sub(r"\((['\"])(.*?)\1,?\)", r"\2", str(e))      # rosbags puts some causes in as a tuple
        text = text.rstrip(". ")
        hint = ("; rosbag reindex can rebuild a ROS 1 bag's index" if paths[0].suffix == ".bag"
                and "index" in text.lower() else "")
        raise InputError(paths[0], None, f"cannot read the bag: {text}{hint}") from None
    return reader


def _stamp_ns(msg, bag_ns: int) -> int:
    hdr = getattr(msg, "header", None)
    if hdr is None:
        return int(bag_ns)
    s = hdr.stamp
    ns = int(s.sec) * 1_000_000_000 + int(getattr(s, "nanosec", getattr(s, "nsec", 0)))
    return ns if ns > 0 else int(bag_ns)


def _field(msg, lower: str):
    """CameraInfo fields are ``d, k, r, p`` in ROS 2 and ``D, K, R, P`` in ROS 1."""
    v = getattr(msg, lower, None)
    return getattr(msg, lower.upper()) if v is None else v


def _listing(topics: dict, types) -> str:
    found = [f"{t} ({ty.split('/')[-1]})" for t, ty in sorted(topics.items()) if ty in types]
    return ", ".join(found) if found else "none"


def _all_topics(topics: dict) -> str:
    return ", ".join(f"{t} ({ty})" for t, ty in sorted(topics.items())) or "none"


def _choose(bag, topics: dict, given: str | None, types, word: str, what: str, option: str) -> str:
    kinds = " or ".join(t.split("/")[-1] for t in types)     # the listing shows every topic of the types
    if given is not None:
        if given not in topics:
            raise InputError(bag, option, f"topic {given!r} is not in the bag; {kinds} topics: "
                                          f"{_listing(topics, types)}")
        if topics[given] not in types:
            raise InputError(bag, option, f"topic {given!r} is {topics[given]}, not {' or '.join(types)}; "
                                          f"{kinds} topics: {_listing(topics, types)}")
        return given
    words = SIDE_WORDS.get(word, (word,))
    cands = []
    for w in words:  # "left", then the usual alternatives (RealSense infra1, ...)
        cands = [t for t, ty in sorted(topics.items()) if ty in types and w in t.lower()]
        if cands:
            break
    if len(cands) == 1:
        return cands[0]
    if not cands:
        if not any(ty in types for ty in topics.values()):
            raise InputError(bag, option, f"the bag has no {kinds} topic at all; its topics: {_all_topics(topics)}")
        raise InputError(bag, option, f"no {what} topic with '{word}' in its name; pass {option}; "
                                      f"{kinds} topics: {_listing(topics, types)}")
    raise InputError(bag, option, f"{len(cands)} candidate {what} topics ({', '.join(cands)}); pass {option}")


def _info_for(image_topic: str, topics: dict, given: str | None, word: str, bag, option: str) -> str | None:
    if given is not None:
        return _choose(bag, topics, given, (INFO_TYPE,), word, "CameraInfo", option)
    t = image_topic[:-len("/compressed")] if image_topic.endswith("/compressed") else image_topic
    ns = t.rsplit("/", 1)[0]
    if topics.get(f"{ns}/camera_info") == INFO_TYPE:
        return f"{ns}/camera_info"
    cands = [t for t, ty in topics.items() if ty == INFO_TYPE and word in t.lower()]
    return cands[0] if len(cands) == 1 else None


# ------------------------------------------------------------------ images
_CHANNELS = {"mono8": 1, "8uc1": 1, "rgb8": 3, "bgr8": 3, "8uc3": 3, "rgba8": 4, "bgra8": 4, "8uc4": 4,
             "mono16": 1, "16uc1": 1, "bayer_rggb8": 1, "bayer_bggr8": 1, "bayer_gbrg8": 1, "bayer_grbg8": 1,
             "yuv422": 2, "uyvy": 2, "yuv422_yuy2": 2, "yuyv": 2}
_BAYER = {"bayer_rggb8": cv2.COLOR_BayerRG2RGB, "bayer_bggr8": cv2.COLOR_BayerBG2RGB,
          "bayer_gbrg8": cv2.COLOR_BayerGB2RGB, "bayer_grbg8": cv2.COLOR_BayerGR2RGB}


class UnsupportedEncoding(ValueError):
    """An Image message of an encoding the import cannot read (e.g. 32FC1 depth): not a corrupt one."""


def decode_image(msg, msgtype: str) -> np.ndarray:
    """uint8 (H, W) grey or (H, W, 3) RGB pixels of an Image / CompressedImage message (uint16 for 16-bit
    data: ``core.convert`` scales 16-bit pairs to 8 bits by the bits the stream actually uses).

    Raises
    ------
    ValueError
        With a short reason when the message is corrupt or of an unsupported encoding.
    """
    data = np.asarray(msg.data, dtype=np.uint8).ravel()
    if msgtype.endswith("CompressedImage"):
        if data.size == 0:
            raise ValueError("empty compressed image")
        img = decode_image_bytes(data.tobytes())
        if img is None:
            raise ValueError(f"cannot decode the compressed data (format {msg.format!r})")
        return image_channels(img)
    enc = str(msg.encoding).lower()
    if enc not in _CHANNELS:
        raise UnsupportedEncoding(f"image encoding {msg.encoding!r} is not supported (8- or 16-bit mono, RGB, "
                                  f"BGR, Bayer or YUV 4:2:2: {', '.join(sorted(_CHANNELS))})")
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    ch = _CHANNELS[enc]
    bpp = 2 * ch if enc in ("mono16", "16uc1") else ch
    if h < 1 or w < 1 or step < w * bpp or data.size < step * h:
        raise ValueError(f"{data.size} bytes of data for a {w}x{h} {msg.encoding} image with step {step}")
    rows = data[:step * h].reshape(h, step)[:, :w * bpp]
    if enc in ("mono16", "16uc1"):
        v = rows.reshape(h, w, 2).astype(np.uint16)
        v = (v[..., 0] << 8 | v[..., 1]) if msg.is_bigendian else (v[..., 1] << 8 | v[..., 0])
        return v
    img = np.ascontiguousarray(rows.reshape(h, w, ch) if ch > 1 else rows)
    if enc in _BAYER:
        return cv2.cvtColor(img, _BAYER[enc])
    if enc in ("yuv422", "uyvy"):
        return cv2.cvtColor(img, cv2.COLOR_YUV2RGB_UYVY)
    if enc in ("yuv422_yuy2", "yuyv"):
        return cv2.cvtColor(img, cv2.COLOR_YUV2RGB_YUY2)
    if enc in ("bgr8",):
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    if enc in ("rgba8", "8uc4"):
        return np.ascontiguousarray(img[:, :, :3])
    if enc == "bgra8":
        return cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    return img


# ------------------------------------------------------------------ rigid maths
def quat_to_R(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (N, 3, 3) of quaternions (N, 4) ordered x, y, z, w (normalised here)."""
    q = np.asarray(q, dtype=np.float64).reshape(-1, 4)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    x, y, z, w = q.T
    return np.stack([np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
                     np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
                     np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1)], 1)


def pose_problem(trans, quat) -> str | None:
    """What makes a (translation, quaternion x, y, z, w) no rigid pose, or None: a non-finite value, or a
    quaternion too short to be normalised (ROS's default-constructed (0, 0, 0, 0) is the usual case)."""
    v, q = np.asarray(trans, dtype=np.float64), np.asarray(quat, dtype=np.float64)
    if not np.isfinite(v).all():
        return f"position ({', '.join(f'{x:g}' for x in v)}) is not finite"
    if not np.isfinite(q).all() or np.linalg.norm(q) < 1e-6:
        return (f"orientation (x, y, z, w) = ({', '.join(f'{x:g}' for x in q)}) is not a rotation "
                "(a zero or non-finite quaternion)")
    return None


def _slerp(q0: np.ndarray, q1: np.ndarray, a: np.ndarray) -> np.ndarray:
    dot = np.sum(q0 * q1, axis=1)
    q1 = np.where(dot[:, None] < 0, -q1, q1)
    dot = np.abs(dot).clip(-1, 1)
    theta = np.arccos(dot)
    s = np.sin(theta)
    small = s < 1e-6
    w0 = np.where(small, 1 - a, np.sin((1 - a) * theta) / np.where(small, 1, s))
    w1 = np.where(small, a, np.sin(a * theta) / np.where(small, 1, s))
    q = w0[:, None] * q0 + w1[:, None] * q1
    return q / np.linalg.norm(q, axis=1, keepdims=True)


class PoseSeries:
    """Time series of one rigid transform (a tf edge or an odometry topic).

    ``at(t)`` interpolates (linear translation, slerp rotation) at times
    ``t`` (N,) seconds and returns ((N, 4, 4) float64, ok (N,) bool); times
    outside the series by more than ``tolerance_s`` are not ok.  A static
    series (one sample, or from ``/tf_static``) holds at every time.
    """

    def __init__(self, t, trans, quat, static: bool = False):
        order = np.argsort(t, kind="stable")
        self.t = np.asarray(t, dtype=np.float64)[order]
        self.trans = np.asarray(trans, dtype=np.float64).reshape(-1, 3)[order]
        self.quat = np.asarray(quat, dtype=np.float64).reshape(-1, 4)[order]
        self.static = static

    def at(self, t, tolerance_s: float = 0.2) -> tuple[np.ndarray, np.ndarray]:
        t = np.asarray(t, dtype=np.float64).ravel()
        # + 1 us: a stamp in integer nanoseconds and the same stamp as sec + nsec * 1e-9 differ by rounding
        # (with --pose-tolerance-ms 0 the last pair, whose tf has exactly its stamp, was dropped)
        tolerance_s = float(tolerance_s) + 1e-6
        n = len(self.t)
        if self.static or n == 1:
            i0 = np.full(len(t), n - 1)
            i1, a = i0, np.zeros(len(t))
            ok = np.ones(len(t), bool) if self.static else np.abs(t - self.t[0]) <= tolerance_s
        else:
            i1 = np.clip(np.searchsorted(self.t, t), 1, n - 1)
            i0 = i1 - 1
            dt = self.t[i1] - self.t[i0]
            a = np.clip((t - self.t[i0]) / np.where(dt > 0, dt, 1), 0, 1)
            ok = (t >= self.t[0] - tolerance_s) & (t <= self.t[-1] + tolerance_s)
        T = np.tile(np.eye(4), (len(t), 1, 1))
        T[:, :3, :3] = quat_to_R(_slerp(self.quat[i0], self.quat[i1], a))
        T[:, :3, 3] = (1 - a)[:, None] * self.trans[i0] + a[:, None] * self.trans[i1]
        return T, ok


def _inv_batch(T: np.ndarray) -> np.ndarray:
    out = np.tile(np.eye(4), (len(T), 1, 1))
    Rt = np.transpose(T[:, :3, :3], (0, 2, 1))
    out[:, :3, :3] = Rt
    out[:, :3, 3] = -np.einsum("nij,nj->ni", Rt, T[:, :3, 3])
    return out


class TfTree:
    """The tf graph of a bag: edges parent -> child, each a :class:`PoseSeries` of ``T_parent_child``."""

    def __init__(self):
        self._samples: dict[tuple[str, str], list] = {}
        self._static: set[tuple[str, str]] = set()
        self.edges: dict[tuple[str, str], PoseSeries] = {}
        self.skipped: list[str] = []             # transforms that were no pose (where, what)

    @staticmethod
    def _name(f: str) -> str:
        return f.lstrip("/")

    def add(self, msg, static: bool, where: str = "") -> None:
        """Takes the transforms of one tf message (``where`` names it); one that is no pose is skipped and
        listed in ``skipped``."""
        for tr in msg.transforms:
            p, c = self._name(tr.header.frame_id), self._name(tr.child_frame_id)
            s = tr.header.stamp
            # (through integer nanoseconds, as the images' stamps: _stamp_ns)
            t = (int(s.sec) * 1_000_000_000 + int(getattr(s, "nanosec", getattr(s, "nsec", 0)))) * 1e-9
            v, q = tr.transform.translation, tr.transform.rotation
            bad = pose_problem((v.x, v.y, v.z), (q.x, q.y, q.z, q.w))
            if bad:
                self.skipped.append(f"{where}: transform {p} -> {c}: {bad}")
                continue
            self._samples.setdefault((p, c), []).append((t, v.x, v.y, v.z, q.x, q.y, q.z, q.w))
            if static:
                self._static.add((p, c))

    def finish(self) -> "TfTree":
        for key, rows in self._samples.items():
            a = np.array(rows, dtype=np.float64)
            self.edges[key] = PoseSeries(a[:, 0], a[:, 1:4], a[:, 4:8], static=key in self._static)
        return self

    @property
    def frames(self) -> list[str]:
        return sorted({f for e in self.edges for f in e})

    @property
    def roots(self) -> list[str]:
        children = {c for _, c in self.edges}
        return sorted({p for p, _ in self.edges} - children)

    @property
    def dynamic(self) -> bool:
        return any(not s.static for s in self.edges.values())

    def chain(self, a: str, b: str) -> list[tuple[str, str, bool]] | None:
        """Edges (parent, child, forward) leading from frame ``a`` to frame ``b``, or None."""
        adj: dict[str, list] = {}
        for p, c in self.edges:
            adj.setdefault(p, []).append((c, (p, c, True)))
            adj.setdefault(c, []).append((p, (p, c, False)))
        prev = {a: None}
        todo = [a]
        while todo:  # breadth-first search over frames (graph nodes)
            f = todo.pop(0)
            if f == b:
                break
            for g, e in adj.get(f, []):
                if g not in prev:
                    prev[g] = (f, e)
                    todo.append(g)
        if b not in prev:
            return None
        out = []
        f = b
        while prev[f] is not None:
            f, e = prev[f]
            out.append(e)
        return out[::-1]

    def lookup(self, a: str, b: str, t, tolerance_s: float) -> tuple[np.ndarray, np.ndarray]:
        """``T_a_b`` at times ``t`` (N,): ((N, 4, 4), ok (N,) bool)."""
        t = np.asarray(t, dtype=np.float64).ravel()
        T = np.tile(np.eye(4), (len(t), 1, 1))
        ok = np.ones(len(t), bool)
        for p, c, fwd in self.chain(a, b) or []:
            E, eok = self.edges[(p, c)].at(t, tolerance_s)
            T = T @ (E if fwd else _inv_batch(E))
            ok &= eok
        return T, ok


def _rect_transform(R_left) -> np.ndarray:
    """``T_raw_rect``: the rectified left camera in the raw one's frame (``p_raw = R^T p_rect``)."""
    T = np.eye(4)
    T[:3, :3] = np.asarray(R_left, dtype=np.float64).T
    return T


def _body_in(tree: "TfTree | None") -> str | None:
    """The body frame of a tf tree by its usual names (:data:`BODY_NAMES`), or None."""
    return None if tree is None else next((f for f in BODY_NAMES if f in tree.frames), None)


def _pose_msg_to_T(msg) -> tuple[np.ndarray, np.ndarray]:
    pose = msg.pose.pose if hasattr(msg.pose, "pose") else msg.pose
    p, q = pose.position, pose.orientation
    return np.array([p.x, p.y, p.z]), np.array([q.x, q.y, q.z, q.w])


# ------------------------------------------------------------------ calibration
def camera_from_infos(bag, info_l, info_r, *, left_topic: str, rectified: str) -> tuple[CameraModel, dict]:
    """Rectified :class:`CameraModel` and the rectification data of a CameraInfo pair.

    Returns
    -------
    camera : CameraModel
    rect : dict
        ``raw`` (bool: images need rectifying), ``maps`` ((mapx, mapy) per side or None), ``R_left``
        (3, 3) rectification rotation of the left camera, ``size`` (w, h).
    """
    infos = {}
    for side, info in (("left", info_l), ("right", info_r)):
        K = np.asarray(_field(info, "k"), dtype=np.float64).reshape(3, 3)
        D = np.asarray(_field(info, "d"), dtype=np.float64).ravel()
        R = np.asarray(_field(info, "r"), dtype=np.float64).reshape(3, 3)
        P = np.asarray(_field(info, "p"), dtype=np.float64).reshape(3, 4)
        if not np.all(np.isfinite(P)) or P[0, 0] <= 0 or P[1, 1] <= 0:
            raise InputError(bag, f"{side} CameraInfo.P", "projection matrix missing or zero: the camera is not "
                                                          "calibrated (pass --calib FILE for rectified images)")
        if not np.any(R):
            R = np.eye(3)
        infos[side] = dict(K=K, D=D, R=R, P=P, model=str(info.distortion_model), w=int(info.width),
                           h=int(info.height))
    L, Rr = infos["left"], infos["right"]
    if (L["w"], L["h"]) != (Rr["w"], Rr["h"]):
        raise InputError(bag, "CameraInfo.width/height", f"left is {L['w']}x{L['h']}, right {Rr['w']}x{Rr['h']}")
    fx = L["P"][0, 0]
    if abs(Rr["P"][0, 0] - fx) > 1e-3 * fx or abs(Rr["P"][1, 1] - L["P"][1, 1]) > 1e-3 * fx \
            or abs(Rr["P"][1, 2] - L["P"][1, 2]) > 0.5:
        raise InputError(bag, "CameraInfo.P", "left and right projection matrices differ in fx, fy or cy: not a "
                                              "rectified stereo pair (stereo-calibrate the cameras first)")
    baseline = L["P"][0, 3] / fx - Rr["P"][0, 3] / Rr["P"][0, 0]
    if not baseline > 0:
        raise InputError(bag, "right CameraInfo.P[0,3]", f"gives a baseline of {baseline:.4f} m; the right "
                                                         "camera's P must hold -fx * baseline (stereo calibration "
                                                         "missing?)")
    from pipeline.recording import MAX_BASELINE_M
    if baseline > MAX_BASELINE_M:
        raise InputError(bag, "right CameraInfo.P[0,3]", f"gives a baseline of {baseline:g} m, more than "
                                                         f"{MAX_BASELINE_M:g} m: P[0,3] = -fx * baseline in "
                                                         "millimetres? ROS wants metres")
    if rectified == "yes":
        raw = False
    elif rectified == "no":
        raw = True
    else:
        no_dist = all(not np.any(i["D"]) and np.allclose(i["R"], np.eye(3), atol=1e-9) for i in infos.values())
        raw = not ("rect" in left_topic.lower() or no_dist)
    maps = None
    if raw:
        maps = []
        for i in (L, Rr):
            size = (i["w"], i["h"])
            if i["model"] == "equidistant":
                mx, my = cv2.fisheye.initUndistortRectifyMap(i["K"], i["D"][:4], i["R"], i["P"][:3, :3], size,
                                                             cv2.CV_32FC1)
            else:
                mx, my = cv2.initUndistortRectifyMap(i["K"], i["D"] if i["D"].size else None, i["R"],
                                                     i["P"][:3, :3], size, cv2.CV_32FC1)
            maps.append((mx, my))
    cam = CameraModel(L["w"], L["h"], float(fx), float(L["P"][1, 1]), float(L["P"][0, 2]), float(L["P"][1, 2]),
                      float(baseline), float(Rr["P"][0, 2] - L["P"][0, 2]))
    return cam, {"raw": raw, "maps": maps, "R_left": L["R"], "size": (L["w"], L["h"])}


# ------------------------------------------------------------------ the importer
def _pair(tl: np.ndarray, tr: np.ndarray, tol_ns: float) -> tuple[np.ndarray, np.ndarray, float]:
    """Indices (i_left, i_right) of nearest-stamp pairs within ``tol_ns``; and the smallest offset seen (ns)."""
    if len(tl) == 0 or len(tr) == 0:
        return np.zeros(0, int), np.zeros(0, int), float("inf")
    order = np.argsort(tr, kind="stable")
    trs = tr[order]
    j = np.clip(np.searchsorted(trs, tl), 1, max(1, len(trs) - 1)) if len(trs) > 1 else np.zeros(len(tl), int)
    cand = np.stack([j - 1, j], 1) if len(trs) > 1 else j[:, None]
    d = np.abs(trs[cand] - tl[:, None])
    k = np.argmin(d, axis=1)
    jr = cand[np.arange(len(tl)), k]
    dt = d[np.arange(len(tl)), k].astype(np.float64)
    best = float(dt.min())
    ok = dt <= tol_ns
    il = np.flatnonzero(ok)
    jr, dt = jr[ok], dt[ok]
    # each right image once: keep the closest left for it
    o = np.lexsort((dt, jr))
    first = np.ones(len(o), bool)
    first[1:] = jr[o][1:] != jr[o][:-1]
    keep = np.sort(o[first])
    return il[keep], order[jr[keep]], best


def open_bag(path: str | Path, *, left_topic=None, right_topic=None, left_info=None, right_info=None,
             odom_topic=None, world_frame=None, body_frame=None, pair_tolerance_s: float = 0.015,
             pose_tolerance_s: float = 0.2, rectified: str = "auto", calib=None) -> Source:
    """A :class:`~.core.Source` over a ROS 1/2 bag (see the module docstring)."""
    bag = Path(path)
    paths = _bag_paths(bag)
    reader = _reader(paths)
    notes = []
    try:
        topics = {c.topic: c.msgtype for c in reader.connections}
        lt = _choose(bag, topics, left_topic, IMAGE_TYPES, "left", "left image", "--left-topic")
        if right_topic is None and left_topic is not None and left_topic.replace("left", "right") in topics:
            right_topic = left_topic.replace("left", "right")
        rt = _choose(bag, topics, right_topic, IMAGE_TYPES, "right", "right image", "--right-topic")
        if lt == rt:
            raise InputError(bag, "--right-topic", f"the left and right topics are both {lt}")
        li = _info_for(lt, topics, left_info, "left", bag, "--left-info")
        ri = _info_for(rt, topics, right_info, "right", bag, "--right-info")
        conns = {t: [c for c in reader.connections if c.topic == t] for t in {lt, rt, li, ri} if t}

        # pass 1: stamps of every image message (and the first image and CameraInfo of each side)
        stamps = {lt: [], rt: []}
        first_img, first_info, frame_id = {}, {}, None
        for conn, ts, raw in reader.messages(connections=conns[lt] + conns[rt]):
            try:
                msg = reader.deserialize(raw, conn.msgtype)
            except Exception as e:  # noqa: BLE001
                raise InputError(bag, f"{conn.topic} message {len(stamps[conn.topic])}",
                                 f"cannot deserialize: {e}") from None
            stamps[conn.topic].append(_stamp_ns(msg, ts))
            if conn.topic not in first_img:
                first_img[conn.topic] = (msg, conn.msgtype)
                if conn.topic == lt:
                    frame_id = msg.header.frame_id.lstrip("/")
        for side, t in ((lt, "left"), (rt, "right")):
            if not stamps[side]:
                raise InputError(bag, f"{t} topic {side}", "has no messages")
        info_conns = [c for t in (li, ri) if t for c in conns[t]]
        for conn, ts, raw in reader.messages(connections=info_conns):
            if conn.topic not in first_info:
                first_info[conn.topic] = reader.deserialize(raw, conn.msgtype)
            if len(first_info) == len({li, ri} - {None}):
                break

        # calibration
        if calib is not None:
            from pipeline.importers.calib import read_calib
            try:
                img0 = decode_image(*first_img[lt])
            except ValueError as e:
                raise InputError(bag, f"{lt} message 0", f"corrupt image: {e}") from None
            camera = read_calib(calib, image_size=(img0.shape[1], img0.shape[0]))
            rect = {"raw": False, "maps": None, "R_left": np.eye(3), "size": (camera.width, camera.height)}
            notes.append(f"calibration from {calib} (images taken as rectified)")
        else:
            missing = [(t, o) for t, o, i in ((lt, "--left-info", li), (rt, "--right-info", ri))
                       if i is None or i not in first_info]
            if missing:
                t, o = missing[0]
                raise InputError(bag, o, f"no CameraInfo for {t}: calibration missing; CameraInfo topics: "
                                         f"{_listing(topics, (INFO_TYPE,))}; pass {o} TOPIC, or --calib FILE when "
                                         "the images are already rectified")
            camera, rect = camera_from_infos(bag, first_info[li], first_info[ri], left_topic=lt,
                                             rectified=rectified)
            notes.append(f"calibration from {li} and {ri}; images "
                         + ("rectified here with cv2.initUndistortRectifyMap" if rect["raw"] else
                            "already rectified"))

        # pairing
        tl = np.asarray(stamps[lt], dtype=np.int64)
        tr = np.asarray(stamps[rt], dtype=np.int64)
        il, ir, best = _pair(tl, tr, pair_tolerance_s * 1e9)
        if len(il) == 0:
            raise InputError(bag, "--pair-tolerance-ms",
                             f"no left/right pairs within {pair_tolerance_s * 1e3:g} ms ({len(tl)} left images on "
                             f"{lt}, {len(tr)} right on {rt}; the closest stamps differ by {best / 1e6:.1f} ms): "
                             "unsynchronised cameras or wrong topics; raise --pair-tolerance-ms if they are known "
                             "to be close enough")
        # in the order of their header stamps (a bag is in log order, which need not be the stamps'), and
        # each stamp once
        o = np.argsort(tl[il], kind="stable")
        il, ir = il[o], ir[o]
        keep = np.ones(len(il), bool)
        keep[1:] = np.diff(tl[il]) > 0
        il, ir = il[keep], ir[keep]
        notes.append(f"paired {len(il)} of {len(tl)} left and {len(tr)} right images "
                     f"(tolerance {pair_tolerance_s * 1e3:g} ms)")
        t_pairs = tl[il] * 1e-9

        # poses
        pose_topics = [t for t, ty in topics.items() if ty in POSE_TYPES]
        tf_topics = [t for t, ty in topics.items() if ty in TF_TYPES]
        poses, ok, T_bc, mount_from = None, np.ones(len(il), bool), None, "the source (tf)"
        tree, body_name = None, body_frame.lstrip("/") if body_frame else None
        if tf_topics:
            tree = TfTree()
            count: dict[str, int] = {}
            for conn, ts, raw in reader.messages(connections=[c for c in reader.connections
                                                              if c.topic in tf_topics]):
                k = count[conn.topic] = count.get(conn.topic, -1) + 1
                tree.add(reader.deserialize(raw, conn.msgtype), static="static" in conn.topic,
                         where=f"{conn.topic} message {k}")
            tree.finish()
            if tree.skipped:      # (a frame the chain needs and lacks is refused below, by name)
                notes.append(f"skipped {len(tree.skipped)} tf transform(s) that are no rotation; the first: "
                             f"{tree.skipped[0]}")
        if odom_topic is not None:
            _choose(bag, topics, odom_topic, POSE_TYPES, "", "odometry/pose", "--odom-topic")
        elif (world_frame or body_frame) and tree is None:
            raise InputError(bag, "--world-frame" if world_frame else "--body-frame",
                             f"the bag has no /tf; topics: {_all_topics(topics)}")
        elif (tree is None or not tree.dynamic) and len(pose_topics) == 1:
            odom_topic = pose_topics[0]
        elif (tree is None or not tree.dynamic) and len(pose_topics) > 1:
            raise InputError(bag, "--odom-topic", f"several pose topics ({', '.join(sorted(pose_topics))}) and "
                                                  "no moving /tf; pass --odom-topic")
        camera_poses = False
        if odom_topic is not None:
            rows, odom_child, skipped, n_msgs = [], None, [], 0
            for conn, ts, raw in reader.messages(connections=[c for c in reader.connections
                                                              if c.topic == odom_topic]):
                m = reader.deserialize(raw, conn.msgtype)
                if odom_child is None:
                    odom_child = str(getattr(m, "child_frame_id", "") or "").lstrip("/") or None
                p, q = _pose_msg_to_T(m)
                bad = pose_problem(p, q)
                n_msgs += 1
                if bad:      # e.g. a default orientation before the odometry has started: skipped
                    skipped.append(f"{odom_topic} message {n_msgs - 1}: {bad}")
                    continue
                rows.append((_stamp_ns(m, ts) * 1e-9, *p, *q))
            if not rows:
                raise InputError(bag, "--odom-topic", f"{odom_topic} has no messages" if not skipped else
                                 f"{odom_topic} has no usable pose: all {n_msgs} are no rotation; the first: "
                                 f"{skipped[0]}")
            if skipped:
                notes.append(f"skipped {len(skipped)} of the {n_msgs} {odom_topic} messages, no rotation; the "
                             f"first: {skipped[0]}")
            a = np.array(rows)
            poses, ok = PoseSeries(a[:, 0], a[:, 1:4], a[:, 4:8]).at(t_pairs, pose_tolerance_s)
            notes.append(f"poses from {odom_topic}")
            # the odometry's child frame is the body, unless it is the camera's own (visual odometry): then
            # the body is the tree's body frame, if any, and the poses are moved to it
            if body_name is None:
                body_name = odom_child if odom_child and odom_child != frame_id else _body_in(tree)
            if odom_child and body_name and odom_child != body_name:
                if tree is not None and {odom_child, body_name} <= set(tree.frames) and \
                        tree.chain(odom_child, body_name) is not None:
                    T_cb, ok_cb = tree.lookup(odom_child, body_name, t_pairs, pose_tolerance_s)
                    poses, ok = poses @ T_cb, ok & ok_cb
                    notes.append(f"{odom_topic} gives the pose of {odom_child}: moved to the body frame "
                                 f"{body_name} through /tf")
                elif odom_child == frame_id:
                    camera_poses = True
                else:
                    link = "the bag has no /tf to link them" if tree is None else "/tf has no chain between them"
                    raise InputError(bag, "--body-frame", f"{odom_topic} gives the pose of {odom_child!r}, not of "
                                     f"the body frame {body_name!r}, and {link}; pass --body-frame {odom_child} "
                                     "if it is the rover's body (x forward, z up)")
            elif odom_child and odom_child == frame_id and body_name is None:
                camera_poses = True
            if camera_poses:
                notes.append(f"{odom_topic} gives the pose of the camera ({odom_child}, the images' frame): the "
                             "body's pose is the camera's times the inverse of its mounting")
        elif tree is not None and tree.edges:
            frames = tree.frames
            if body_frame is not None:
                body = body_frame.lstrip("/")
                if body not in frames:
                    raise InputError(bag, "--body-frame", f"frame {body_frame!r} is not in /tf; frames: "
                                                          f"{', '.join(frames)}")
            else:
                body = _body_in(tree)
                if body is None:
                    raise InputError(bag, "--body-frame", f"no body frame ({' or '.join(BODY_NAMES)}) in /tf; "
                                                          f"pass --body-frame; frames: {', '.join(frames)}")
            if world_frame is not None:
                world = world_frame.lstrip("/")
                if world not in frames:
                    raise InputError(bag, "--world-frame", f"frame {world_frame!r} is not in /tf; frames: "
                                                           f"{', '.join(frames)}")
            else:
                roots = [r for r in tree.roots if r != body and tree.chain(r, body)]
                pref = [r for r in WORLD_NAMES if r in roots]
                if len(roots) == 1 or pref:
                    world = pref[0] if pref else roots[0]
                else:
                    raise InputError(bag, "--world-frame", f"cannot tell the world frame (tree roots: "
                                                           f"{', '.join(tree.roots) or 'none'}); pass --world-frame;"
                                                           f" frames: {', '.join(frames)}")
            if world == body:
                raise InputError(bag, "--world-frame", f"{world!r} is the body frame itself: pass the fixed frame "
                                                       f"the body moves in (e.g. odom or map); frames: "
                                                       f"{', '.join(frames)}")
            if tree.chain(world, body) is None:
                raise InputError(bag, "--world-frame", f"no tf chain from {world!r} to {body!r}; frames: "
                                                       f"{', '.join(frames)}")
            if tree.dynamic:
                poses, ok = tree.lookup(world, body, t_pairs, pose_tolerance_s)
                notes.append(f"poses from /tf: {world} -> {body}")
            body_name = body
        if body_name is None:
            body_name = _body_in(tree)
        if (tree is not None and body_name and frame_id and frame_id in tree.frames
                and tree.chain(body_name, frame_id) is not None):
            Tb, okb = tree.lookup(body_name, frame_id, t_pairs[:1], pose_tolerance_s)
            if okb[0]:
                T_bc = Tb[0] @ _rect_transform(rect["R_left"])
                mount_from = f"/tf ({body_name} -> {frame_id})"
        if poses is not None and not ok.all():
            if not ok.any():
                raise InputError(bag, "poses", f"no pose within {pose_tolerance_s * 1e3:g} ms of any image pair "
                                               f"(images {t_pairs[0]:.3f}..{t_pairs[-1]:.3f} s)")
            notes.append(f"dropped {int((~ok).sum())} pairs without a pose within {pose_tolerance_s * 1e3:g} ms")
        sel = np.flatnonzero(ok)
        frames_out = [FrameDesc(float(t_pairs[k]), None if poses is None else poses[k], (int(il[k]), int(ir[k])))
                      for k in sel]
    finally:
        reader.close()

    def load(selected):
        """Second pass over the bag: decode (and rectify) the selected pairs, in order."""
        want = {lt: {}, rt: {}}
        for n, f in enumerate(selected):
            want[lt][f.key[0]] = n
            want[rt][f.key[1]] = n
        pending: dict[int, dict] = {}
        nxt = 0
        count = {lt: 0, rt: 0}
        rd = _reader(paths)
        try:
            for conn, ts, raw in rd.messages(connections=[c for c in rd.connections if c.topic in (lt, rt)]):
                i = count[conn.topic]
                count[conn.topic] += 1
                n = want[conn.topic].get(i)
                if n is None:
                    continue
                where = f"{conn.topic} message {i} (t={ts * 1e-9:.3f})"
                try:
                    img = decode_image(rd.deserialize(raw, conn.msgtype), conn.msgtype)
                except InputError:
                    raise
                except UnsupportedEncoding as e:
                    raise InputError(bag, where, str(e)) from None
                except Exception as e:  # noqa: BLE001 - corrupt data of any kind
                    raise InputError(bag, where, f"corrupt image message: {e}") from None
                if (img.shape[1], img.shape[0]) != rect["size"]:
                    raise InputError(bag, where, f"image is {img.shape[1]}x{img.shape[0]} px but the calibration "
                                                 f"is for {rect['size'][0]}x{rect['size'][1]}")
                if rect["maps"] is not None:
                    mx, my = rect["maps"][0 if conn.topic == lt else 1]
                    img = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
                pending.setdefault(n, {})[conn.topic] = img
                while nxt in pending and len(pending[nxt]) == 2:
                    p = pending.pop(nxt)
                    yield p[lt], p[rt]
                    nxt += 1
                if nxt == len(selected):
                    break
        finally:
            rd.close()
        if nxt < len(selected):
            raise InputError(bag, None, f"only {nxt} of {len(selected)} image pairs could be read back")

    extra = {"left_topic": lt, "right_topic": rt, "left_info": li, "right_info": ri,
             "rectified_here": bool(rect["raw"]), "pair_tolerance_ms": pair_tolerance_s * 1e3}
    if camera_poses:   # poses of the images' raw optical frame: those of the rectified camera
        T_rect = _rect_transform(rect["R_left"])
        for f in frames_out:
            f.pose = f.pose @ T_rect
    return Source(description=str(bag), camera=camera, frames=frames_out, load=load,
                  pose_kind="world_camera" if camera_poses else "body", mount_from=mount_from,
                  T_body_camera=T_bc, notes=notes, extra=extra)
