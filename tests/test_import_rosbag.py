"""ROS 1 / ROS 2 (sqlite3, MCAP) bag import: small bags written with rosbags' own writers."""

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

pytest.importorskip("rosbags")

from rosbags.rosbag1 import Writer as Writer1  # noqa: E402
from rosbags.rosbag2 import StoragePlugin, Writer as Writer2  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402

from pipeline.errors import InputError  # noqa: E402
from pipeline.importers import import_source  # noqa: E402
from pipeline.importers.rosbag import PoseSeries, quat_to_R  # noqa: E402
from pipeline.recording import open_recording  # noqa: E402
from pipeline.types import camera_mount  # noqa: E402

W, H, FX, B, SHIFT = 64, 48, 50.0, 0.1, 4
MOUNT = camera_mount(0.5, 20.0)
FAST = ["--no-check", "--quiet"]


def _quat_of(R):
    """(x, y, z, w) of a rotation matrix (trace method; fine for the rotations used here)."""
    w = np.sqrt(max(0.0, 1 + R[0, 0] + R[1, 1] + R[2, 2])) / 2
    if w > 1e-6:
        return np.array([(R[2, 1] - R[1, 2]) / (4 * w), (R[0, 2] - R[2, 0]) / (4 * w), (R[1, 0] - R[0, 1]) / (4 * w), w])
    x = np.sqrt(max(0.0, 1 + R[0, 0] - R[1, 1] - R[2, 2])) / 2
    return np.array([x, (R[0, 1] + R[1, 0]) / (4 * x), (R[0, 2] + R[2, 0]) / (4 * x), (R[2, 1] - R[1, 2]) / (4 * x)])


def _pair_images(k):
    rng = np.random.default_rng(100 + k)
    base = rng.integers(0, 256, (H, W + SHIFT), dtype=np.uint8)
    return base[:, :W].copy(), base[:, SHIFT:].copy()  # right sees the scene shifted: disparity SHIFT


class BagMaker:
    """Writes a small stereo bag in ROS 1, ROS 2 sqlite3 or ROS 2 MCAP."""

    def __init__(self, path, kind):
        self.kind = kind
        self.ts = get_typestore(Stores.ROS1_NOETIC if kind == "ros1" else Stores.ROS2_HUMBLE)
        if "tf2_msgs/msg/TFMessage" not in self.ts.types:  # the noetic store lacks tf2_msgs
            from rosbags.typesys import get_types_from_msg
            self.ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms",
                                                "tf2_msgs/msg/TFMessage"))
        self.T = self.ts.types
        if kind == "ros1":
            self.w = Writer1(path)
        else:
            self.w = Writer2(path, version=9,
                             storage_plugin=StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3)
        self.w.open()
        self.conns = {}

    def _conn(self, topic, msgtype):
        if topic not in self.conns:
            self.conns[topic] = self.w.add_connection(topic, msgtype, typestore=self.ts)
        return self.conns[topic]

    def header(self, t, frame):
        stamp = self.T["builtin_interfaces/msg/Time"](sec=int(t), nanosec=int(round((t % 1) * 1e9)))
        if self.kind == "ros1":
            return self.T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame)
        return self.T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)

    def write(self, topic, msg, t):
        c = self._conn(topic, msg.__msgtype__)
        data = (self.ts.serialize_ros1(msg, msg.__msgtype__) if self.kind == "ros1"
                else self.ts.serialize_cdr(msg, msg.__msgtype__))
        self.w.write(c, int(round(t * 1e9)), data)

    def image(self, topic, img, t, frame="left_optical", compressed=False, corrupt=False):
        if compressed:
            data = np.frombuffer(cv2.imencode(".png", img)[1].tobytes(), np.uint8)
            if corrupt:
                data = np.frombuffer(b"\x89PNG garbage" * 3, np.uint8)
            msg = self.T["sensor_msgs/msg/CompressedImage"](header=self.header(t, frame), format="png", data=data)
        else:
            data = img.reshape(-1)
            if corrupt:
                data = data[: data.size // 2]
            h, w = img.shape[:2]
            msg = self.T["sensor_msgs/msg/Image"](header=self.header(t, frame), height=h, width=w, encoding="mono8",
                                                  is_bigendian=0, step=w, data=data)
        self.write(topic, msg, t)

    def info(self, topic, t, right=False, D=(0.0,) * 5, frame="left_optical", P_tx=None, cam=None):
        fx, cx, cy, b, w, h = (FX, 31.5, 23.5, B, W, H) if cam is None else (
            cam.fx, cam.cx, cam.cy, cam.baseline_m, cam.width, cam.height)
        K = np.array([fx, 0, cx, 0, fx, cy, 0, 0, 1.0])
        P = np.array([fx, 0, cx, -fx * b if right else 0.0, 0, fx, cy, 0, 0, 0, 1, 0])
        if P_tx is not None:
            P[3] = P_tx
        R = np.eye(3).ravel()
        roi = self.T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
        kw = dict(header=self.header(t, frame), height=h, width=w, distortion_model="plumb_bob",
                  binning_x=0, binning_y=0, roi=roi)
        if self.kind == "ros1":
            kw.update(D=np.array(D, float), K=K, R=R, P=P)
        else:
            kw.update(d=np.array(D, float), k=K, r=R, p=P)
        self.write(topic, self.T["sensor_msgs/msg/CameraInfo"](**kw), t)

    def tf(self, topic, parent, child, T, t):
        v = self.T["geometry_msgs/msg/Vector3"](x=T[0, 3], y=T[1, 3], z=T[2, 3])
        q = _quat_of(T[:3, :3])
        r = self.T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3])
        tr = self.T["geometry_msgs/msg/TransformStamped"](header=self.header(t, parent), child_frame_id=child,
                                                          transform=self.T["geometry_msgs/msg/Transform"](
                                                              translation=v, rotation=r))
        self.write(topic, self.T["tf2_msgs/msg/TFMessage"](transforms=[tr]), t)

    def odom(self, topic, T, t, child="base_link", quat=None):
        P = self.T["geometry_msgs/msg/Point"](x=T[0, 3], y=T[1, 3], z=T[2, 3])
        q = _quat_of(T[:3, :3]) if quat is None else quat
        Q = self.T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3])
        pose = self.T["geometry_msgs/msg/PoseWithCovariance"](pose=self.T["geometry_msgs/msg/Pose"](
            position=P, orientation=Q), covariance=np.zeros(36))
        z3 = self.T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
        tw = self.T["geometry_msgs/msg/TwistWithCovariance"](twist=self.T["geometry_msgs/msg/Twist"](
            linear=z3, angular=z3), covariance=np.zeros(36))
        self.write(topic, self.T["nav_msgs/msg/Odometry"](header=self.header(t, "odom"), child_frame_id=child,
                                                          pose=pose, twist=tw), t)

    def pair(self, k, t, right_dt=0.0):
        """Rectified pair k (``_pair_images``) with both CameraInfos, the right ``right_dt`` later."""
        left, right = _pair_images(k)
        self.info("/stereo/left/camera_info", t)
        self.info("/stereo/right/camera_info", t + right_dt, right=True)
        self.image("/stereo/left/image_rect", left, t)
        self.image("/stereo/right/image_rect", right, t + right_dt)

    def close(self):
        self.w.close()


def body_pose(t):
    """Ground truth T_odom_base_link: 0.2 m/s forward in x, turning 0.1 rad/s."""
    yaw = 0.1 * t
    T = np.eye(4)
    T[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
    T[:3, 3] = [0.2 * t, 0.05 * t, 0.0]
    return T


T0 = 1.0


def make_bag(path, kind="ros1", n=6, compressed=False, right_dt=0.003, tf=True, odom=False, info=True,
             distorted=False, corrupt=None, skip_right=(), P_tx=None, images=None):
    path = Path(path)
    bm = BagMaker(path, kind)
    D = (-0.4, 0.1, 0.0, 0.0, 0.0) if distorted else (0.0,) * 5
    sfx = "/compressed" if compressed else ""
    raw = "image_raw" if distorted else "image_rect"
    if tf:
        bm.tf("/tf_static", "base_link", "left_optical", MOUNT, T0)
        for j in range(2 * n + 4):  # 20 Hz, starting before the images
            t = T0 - 0.05 + 0.05 * j
            bm.tf("/tf", "odom", "base_link", body_pose(t), t)
    if odom:
        for j in range(2 * n + 4):
            t = T0 - 0.05 + 0.05 * j
            bm.odom("/odom", body_pose(t), t)
    for k in range(n):
        t = T0 + 0.1 * k
        left, right = (images or _pair_images)(k)
        if info:
            bm.info("/stereo/left/camera_info", t, D=D)
            bm.info("/stereo/right/camera_info", t + right_dt, right=True, D=D, P_tx=P_tx)
        bm.image(f"/stereo/left/{raw}{sfx}", left, t, compressed=compressed, corrupt=corrupt == k)
        if k not in skip_right:
            bm.image(f"/stereo/right/{raw}{sfx}", right, t + right_dt, compressed=compressed)
    bm.close()
    return path


def _bagpath(tmp_path, kind):
    return tmp_path / ("b.bag" if kind == "ros1" else f"b_{kind}")


@pytest.mark.parametrize("kind,compressed", [("ros1", False), ("sqlite3", True), ("mcap", False)])
def test_bag_imports_pairs_poses_camera(tmp_path, kind, compressed):
    bag = make_bag(_bagpath(tmp_path, kind), kind, compressed=compressed)
    rep = import_source(bag, tmp_path / "rec", FAST, progress=False)
    rec = open_recording(tmp_path / "rec")
    assert len(rec) == 6 and rep.n_frames == 6
    cam = rec.camera
    assert (cam.width, cam.height) == (W, H)
    assert cam.fx == pytest.approx(FX) and cam.baseline_m == pytest.approx(B) and cam.doffs_px == pytest.approx(0)
    assert (cam.cx, cam.cy) == (pytest.approx(31.5), pytest.approx(23.5))
    # T_body_camera from /tf_static (R = I); poses interpolated from 20 Hz tf at the left stamps
    np.testing.assert_allclose(rec.T_body_camera, MOUNT, atol=1e-6)
    for k, fr in enumerate(rec.frames):
        assert fr.t == pytest.approx(0.1 * k, abs=1e-6)
        np.testing.assert_allclose(fr.T_world_body, body_pose(T0 + 0.1 * k), atol=1e-6)
        left, right = fr.load_pair()
        exp_l, exp_r = _pair_images(k)
        np.testing.assert_array_equal(left, exp_l)
        np.testing.assert_array_equal(right, exp_r)


def test_odometry_poses_subsampling_and_tolerance(tmp_path):
    bag = make_bag(tmp_path / "o.bag", "ros1", n=8, tf=False, odom=True)
    import_source(bag, tmp_path / "r1", FAST + ["--camera-height", "0.5", "--camera-pitch-deg", "20"])
    rec = open_recording(tmp_path / "r1")
    assert len(rec) == 8
    for k, fr in enumerate(rec.frames):
        np.testing.assert_allclose(fr.T_world_body, body_pose(T0 + 0.1 * k), atol=1e-6)
    np.testing.assert_allclose(rec.T_body_camera, MOUNT, atol=1e-12)
    # 5 fps from 10 fps: every other pair
    import_source(bag, tmp_path / "r2", FAST + ["--camera-height", "0.5", "--camera-pitch-deg", "20",
                                                "--max-fps", "5"])
    assert [round(f.t, 3) for f in open_recording(tmp_path / "r2").frames] == [0.0, 0.2, 0.4, 0.6]
    # distance: ~0.0206 m per pair -> keep when >= 0.05 m travelled: frames 0, 3, 6
    import_source(bag, tmp_path / "r3", FAST + ["--camera-height", "0.5", "--camera-pitch-deg", "20",
                                                "--min-distance-m", "0.05"])
    assert [round(f.t, 3) for f in open_recording(tmp_path / "r3").frames] == [0.0, 0.3, 0.6]


def test_pairing_drops_unmatched_and_refuses_unsynchronised(tmp_path):
    bag = make_bag(tmp_path / "p.bag", "ros1", skip_right=(2,))
    rep = import_source(bag, tmp_path / "r", FAST)
    assert rep.n_frames == 5
    assert [round(f.t, 3) for f in open_recording(tmp_path / "r").frames] == [0.0, 0.1, 0.3, 0.4, 0.5]
    bag2 = make_bag(tmp_path / "u.bag", "ros1", right_dt=0.040)
    with pytest.raises(InputError, match=r"no left/right pairs within 15 ms.*differ by 40\.0 ms"):
        import_source(bag2, tmp_path / "r2", FAST)
    assert import_source(bag2, tmp_path / "r3", FAST + ["--pair-tolerance-ms", "45"]).n_frames == 6


def _blob(k):
    """A bright Gaussian spot at raw pixel (52, 10) (near a corner, where the distortion is large)."""
    yy, xx = np.mgrid[0:H, 0:W]
    img = (250 * np.exp(-((xx - 52.0) ** 2 + (yy - 10.0) ** 2) / (2 * 1.2 ** 2))).astype(np.uint8)
    return img, img


def test_raw_images_are_rectified_with_camera_info(tmp_path):
    bag = make_bag(tmp_path / "d.bag", "ros1", distorted=True, n=2, images=_blob)
    import_source(bag, tmp_path / "r", FAST)
    rec = open_recording(tmp_path / "r")
    doc = json.loads((tmp_path / "r" / "recording.json").read_text())
    assert doc["import"]["rectified_here"] is True
    K = np.array([[FX, 0, 31.5], [0, FX, 23.5], [0, 0, 1]])
    D = np.array([-0.4, 0.1, 0, 0, 0])
    # where the raw spot must land in the rectified image (P = K, R = I)
    expect = cv2.undistortPoints(np.array([[[52.0, 10.0]]]), K, D, P=K)[0, 0]
    left, _ = rec.frames[0].load_pair()
    yy, xx = np.mgrid[0:H, 0:W]
    w = left.astype(float) * (left > 40)
    got = np.array([(w * xx).sum() / w.sum(), (w * yy).sum() / w.sum()])
    assert np.linalg.norm(expect - [52.0, 10.0]) > 1.5  # the distortion moves it noticeably
    np.testing.assert_allclose(got, expect, atol=0.3)


def test_broken_inputs_give_clear_errors(tmp_path):
    bag = make_bag(tmp_path / "a.bag", "ros1", n=3)
    with pytest.raises(InputError, match=r"--left-topic.*'/nope' is not in the bag.*/stereo/left/image_rect"):
        import_source(bag, tmp_path / "r", FAST + ["--left-topic", "/nope"])
    with pytest.raises(InputError, match=r"--body-frame.*'robot'.*frames: base_link, left_optical, odom"):
        import_source(bag, tmp_path / "r", FAST + ["--body-frame", "robot"])
    with pytest.raises(InputError, match=r"--world-frame.*'map'"):
        import_source(bag, tmp_path / "r", FAST + ["--world-frame", "map"])
    nocal = make_bag(tmp_path / "n.bag", "ros1", n=3, info=False)
    with pytest.raises(InputError, match=r"calibration missing"):
        import_source(nocal, tmp_path / "r", FAST)
    nob = make_bag(tmp_path / "z.bag", "ros1", n=3, P_tx=0.0)
    with pytest.raises(InputError, match=r"baseline"):
        import_source(nob, tmp_path / "r", FAST)
    for kind, compressed in (("ros1", True), ("mcap", False)):
        bad = make_bag(tmp_path / f"c_{kind}{'.bag' if kind == 'ros1' else ''}", kind, n=3,
                       compressed=compressed, corrupt=1)
        with pytest.raises(InputError, match=r"message 1 .*corrupt image message"):
            import_source(bad, tmp_path / "r", FAST)
    nopose = make_bag(tmp_path / "np.bag", "ros1", n=3, tf=False)
    with pytest.raises(InputError, match=r"no pose"):
        import_source(nopose, tmp_path / "r", FAST)


def test_cli_exit_status_2_on_missing_topic(tmp_path):
    bag = make_bag(tmp_path / "a.bag", "ros1", n=2)
    r = subprocess.run([sys.executable, "-m", "pipeline", "import", str(bag), "--out", str(tmp_path / "r"),
                        "--right-topic", "/missing", "--quiet"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1 and "'/missing' is not in the bag" in r.stderr
    assert "Traceback" not in r.stderr
    r = subprocess.run([sys.executable, "-m", "pipeline", "import", str(bag), "--out", str(tmp_path / "r"),
                        "--no-check", "--quiet"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert len(open_recording(tmp_path / "r")) == 2


def test_pose_series_interpolation_known_answer():
    R = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]])  # 90 deg yaw
    s = PoseSeries([0.0, 1.0], [[0, 0, 0], [2, 0, 0]], [[0, 0, 0, 1], _quat_of(R)])
    T, ok = s.at([0.5, 5.0], tolerance_s=0.1)
    np.testing.assert_allclose(T[0, :3, 3], [1, 0, 0])
    np.testing.assert_allclose(T[0, :3, :3], quat_to_R(np.array([[0, 0, np.sin(np.pi / 8), np.cos(np.pi / 8)]]))[0],
                               atol=1e-12)
    assert ok.tolist() == [True, False]


# ------------------------------------------------------------------ rendered frames through a bag
@pytest.fixture(scope="module")
def rendered():
    world_mod = pytest.importorskip("pipeline.sim.world")
    render_mod = pytest.importorskip("pipeline.sim.render")
    from pipeline.types import CameraModel, pose_2d

    cam = CameraModel(320, 240, 225.0, 225.0, 159.5, 119.5, 0.12)
    w = world_mod.make_world("hidden_goal", 0)
    x, y, yaw = w.start_pose
    out = []
    for k in range(2):
        xk, yk = x + 0.3 * k * np.cos(yaw), y + 0.3 * k * np.sin(yaw)
        zk = float(w.height_at(np.array([[xk, yk]]))[0])
        T_wb = pose_2d(xk, yk, yaw, zk)
        r = render_mod.render_stereo(w, cam, T_wb @ camera_mount(0.45, 18.0))
        out.append((T_wb, r.left, r.right))
    return cam, out


def _rendered_bag(path, cam, frames, tf_mount=None):
    bm = BagMaker(path, "mcap")
    if tf_mount is not None:
        bm.tf("/tf_static", "base_link", "left_optical", tf_mount, T0)
    for k, (T_wb, left, right) in enumerate(frames):
        t = T0 + 0.5 * k
        bm.info("/cam/left/camera_info", t, cam=cam)
        bm.info("/cam/right/camera_info", t, right=True, cam=cam)
        bm.image("/cam/left/image_rect", left, t)
        bm.image("/cam/right/image_rect", right, t)
        bm.odom("/odom", T_wb, t)
    bm.close()
    return path


def test_rendered_bag_estimates_unknown_mount(tmp_path, rendered):
    cam, frames = rendered
    bag = _rendered_bag(tmp_path / "sim", cam, frames)
    rep = import_source(bag, tmp_path / "rec", ["--quiet"])
    rec = open_recording(tmp_path / "rec")
    assert len(rec) == 2 and not rep.warnings
    assert rep.mount is not None
    assert abs(rep.mount.height_m - 0.45) < 0.02 and abs(rep.mount.pitch_down_deg - 18.0) < 1.0
    for (T_wb, _, _), fr in zip(frames, rec.frames):
        np.testing.assert_allclose(fr.T_world_body, T_wb, atol=1e-6)
    assert rec.camera.baseline_m == pytest.approx(0.12) and rec.camera.fx == pytest.approx(225.0)


def test_tf_mount_that_disagrees_with_the_ground_is_reported(tmp_path, rendered):
    cam, frames = rendered
    wrong = camera_mount(0.25, 18.0)  # e.g. relative to base_link at axle height, not the ground
    bag = _rendered_bag(tmp_path / "sim2", cam, frames[:1], tf_mount=wrong)
    rep = import_source(bag, tmp_path / "rec", ["--quiet", "--max-frames", "1"])
    np.testing.assert_allclose(rep.T_body_camera, wrong, atol=1e-6)  # the source's mount is kept ...
    assert any("disagrees with the ground" in n for n in rep.notes)  # ... and questioned


def test_unreadable_bag_file(tmp_path):
    p = tmp_path / "junk.bag"
    p.write_bytes(b"#ROSBAG V2.0\n" + b"\x00" * 50)
    with pytest.raises(InputError, match=r"junk.bag: cannot read the bag"):
        import_source(p, tmp_path / "r", FAST)
    q = tmp_path / "lone.mcap"
    q.write_bytes(b"\x89MCAP0\r\n")
    with pytest.raises(InputError, match=r"metadata.yaml"):
        import_source(q, tmp_path / "r", FAST)


def test_frames_follow_their_header_stamps_not_the_log_order(tmp_path):
    # images logged in the order 2, 0, 1 while their header stamps say 0, 1, 2 (a recorder that logs late):
    # the frames must come in stamp order, each with its own image and pose
    bm = BagMaker(tmp_path / "late.bag", "ros1")
    bm.tf("/tf_static", "base_link", "left_optical", MOUNT, T0)
    for j in range(12):
        t = T0 - 0.05 + 0.05 * j
        bm.tf("/tf", "odom", "base_link", body_pose(t), t)
    for i, k in enumerate((2, 0, 1)):
        t, t_log = T0 + 0.1 * k, T0 + 0.1 * i
        left, right = _pair_images(k)
        bm.info("/stereo/left/camera_info", t)
        bm.info("/stereo/right/camera_info", t + 0.003, right=True)
        for topic, img, dt in (("/stereo/left/image_rect", left, 0.0), ("/stereo/right/image_rect", right, 0.003)):
            h, w = img.shape[:2]
            msg = bm.T["sensor_msgs/msg/Image"](header=bm.header(t + dt, "left_optical"), height=h, width=w,
                                                encoding="mono8", is_bigendian=0, step=w, data=img.reshape(-1))
            bm.write(topic, msg, t_log + dt)
    bm.close()
    import_source(tmp_path / "late.bag", tmp_path / "rec", FAST, progress=False)
    rec = open_recording(tmp_path / "rec")
    assert len(rec) == 3
    for k, fr in enumerate(rec.frames):
        assert fr.t == pytest.approx(0.1 * k, abs=1e-6)
        np.testing.assert_allclose(fr.T_world_body, body_pose(T0 + 0.1 * k), atol=1e-6)
        np.testing.assert_array_equal(fr.load_pair()[0], _pair_images(k)[0])


@pytest.mark.parametrize("big_endian", [0, 1])
def test_mono16_messages_decode_to_their_16_bit_values(big_endian):
    from types import SimpleNamespace

    from pipeline.importers.rosbag import decode_image
    v = (np.arange(12, dtype=np.uint16).reshape(3, 4) * 341)    # 0..3751: 12-bit data
    data = v.astype(">u2" if big_endian else "<u2").tobytes()
    msg = SimpleNamespace(data=np.frombuffer(data, np.uint8), encoding="mono16", height=3, width=4, step=8,
                          is_bigendian=big_endian)
    out = decode_image(msg, "sensor_msgs/msg/Image")
    assert out.dtype == np.uint16
    np.testing.assert_array_equal(out, v)


def _odom_bag(path, n=4, child="base_link", pose=None, static_mount=False, bad_quat_at=None):
    """A bag with /odom (and /tf_static base_link -> left_optical if ``static_mount``); ``pose(t)`` is what
    the odometry says (default: the body's pose)."""
    bm = BagMaker(path, "ros1")
    if static_mount:
        bm.tf("/tf_static", "base_link", "left_optical", MOUNT, T0)
    for j in range(2 * n + 4):
        t = T0 - 0.05 + 0.05 * j
        bm.odom("/odom", (pose or body_pose)(t), t, child=child,
                quat=np.zeros(4) if j == bad_quat_at else None)
    for k in range(n):
        t = T0 + 0.1 * k
        bm.pair(k, t, right_dt=0.003)
    bm.close()
    return path


def test_poses_that_are_no_rotation_are_skipped_with_a_note_and_refused_when_nothing_is_left(tmp_path):
    """A zero quaternion (ROS's default-constructed orientation) in the odometry was normalised into NaN
    poses, written with exit status 0; validate refused the recording only afterwards.  Refusing the whole
    bag for one such message (or a transform no chain uses) would lose good data: it is skipped."""
    mount = ["--camera-height", "0.5", "--camera-pitch-deg", "20"]
    bag = _odom_bag(tmp_path / "o.bag", bad_quat_at=3)
    rep = import_source(bag, tmp_path / "r1", FAST + mount)
    assert any(n.startswith("skipped 1 of the 12 /odom messages, no rotation; the first: /odom message 3: "
                            "orientation (x, y, z, w) = (0, 0, 0, 0) is not a rotation") for n in rep.notes), rep.notes
    for k, fr in enumerate(open_recording(tmp_path / "r1").frames):      # its neighbours interpolate it
        np.testing.assert_allclose(fr.T_world_body, body_pose(T0 + 0.1 * k), atol=1e-6)
    bm = BagMaker(tmp_path / "all.bag", "ros1")              # every odometry message bad: refused
    for j in range(3):
        bm.odom("/odom", body_pose(T0 + 0.1 * j), T0 + 0.1 * j, quat=np.zeros(4))
    bm.pair(0, T0)
    bm.close()
    with pytest.raises(InputError, match=r"--odom-topic: /odom has no usable pose: all 3 are no rotation; the first: "
                                         r"/odom message 0: orientation"):
        import_source(tmp_path / "all.bag", tmp_path / "r2", FAST + mount)
    assert not (tmp_path / "r2").exists()
    # a transform of /tf_static that no chain uses (a laser's): skipped, the import goes on
    bm = BagMaker(tmp_path / "t2.bag", "ros1")
    bm.tf("/tf_static", "base_link", "left_optical", MOUNT, T0)
    v = bm.T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
    r = bm.T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=0.0)
    tr = bm.T["geometry_msgs/msg/TransformStamped"](header=bm.header(T0, "base_link"), child_frame_id="laser",
                                                    transform=bm.T["geometry_msgs/msg/Transform"](translation=v,
                                                                                                  rotation=r))
    bm.write("/tf_static", bm.T["tf2_msgs/msg/TFMessage"](transforms=[tr]), T0)
    for k in range(2):
        t = T0 + 0.1 * k
        bm.tf("/tf", "odom", "base_link", body_pose(t), t)
        bm.pair(k, t)
    bm.close()
    rep = import_source(tmp_path / "t2.bag", tmp_path / "r3", FAST)
    assert rep.n_frames == 2
    assert any("skipped 1 tf transform(s) that are no rotation; the first: /tf_static message 1: transform "
               "base_link -> laser" in n for n in rep.notes), rep.notes


def test_visual_odometry_of_the_camera_frame_gives_the_body_s_poses(tmp_path):
    """Odometry whose child frame is the images' own frame (visual odometry: T_world_camera) was taken for
    the body's pose, with the mount estimated on top: the map spanned -3.3..+4.3 m for a flat world."""
    def cam_pose(t):
        return body_pose(t) @ MOUNT

    # no tf: the mount given (as the ground-plane estimate would give it)
    bag = _odom_bag(tmp_path / "vo.bag", child="left_optical", pose=cam_pose)
    rep = import_source(bag, tmp_path / "r1", FAST + ["--camera-height", "0.5", "--camera-pitch-deg", "20"])
    rec = open_recording(tmp_path / "r1")
    for k, fr in enumerate(rec.frames):
        np.testing.assert_allclose(fr.T_world_body, body_pose(T0 + 0.1 * k), atol=1e-6)
    assert any("gives the pose of the camera (left_optical" in n for n in rep.notes)
    # with the mount in /tf_static: the poses are moved to base_link through it
    bag = _odom_bag(tmp_path / "vo2.bag", child="left_optical", pose=cam_pose, static_mount=True)
    rep = import_source(bag, tmp_path / "r2", FAST)
    rec = open_recording(tmp_path / "r2")
    np.testing.assert_allclose(rec.T_body_camera, MOUNT, atol=1e-6)
    for k, fr in enumerate(rec.frames):
        np.testing.assert_allclose(fr.T_world_body, body_pose(T0 + 0.1 * k), atol=1e-6)
    assert any("moved to the body frame base_link through /tf" in n for n in rep.notes)


def test_odometry_of_a_frame_not_linked_to_the_body_is_refused(tmp_path):
    bag = _odom_bag(tmp_path / "o.bag", child="imu_link", static_mount=True)
    with pytest.raises(InputError, match=r"--body-frame: /odom gives the pose of 'imu_link', not of the body frame "
                                         r"'base_link', and /tf has no chain between them"):
        import_source(bag, tmp_path / "rec", FAST + ["--body-frame", "base_link"])


def test_poses_of_a_camera_s_optical_frame_taken_as_the_body_are_refused(tmp_path):
    """--body-frame left_optical (the camera's frame, z forward) wrote poses whose ground maps as a wall."""
    bag = make_bag(tmp_path / "b.bag", "ros1", n=3)
    with pytest.raises(InputError, match=r"b.bag: frame 0 pose: the body's z axis points \(0.93, 0.09, -0.34\) in the "
                                         r"world, 110 deg from up \(at most 60\)"):
        import_source(bag, tmp_path / "rec", FAST + ["--body-frame", "left_optical"])


def test_bags_without_the_images_asked_for_say_what_they_hold(tmp_path):
    """An empty bag said "no left image topic with 'left' in its name"; a one-camera bag listed its left
    topic as "right image topics"; a 32FC1 image was called a "corrupt image message"."""
    bm = BagMaker(tmp_path / "tf_only.bag", "ros1")
    bm.tf("/tf", "odom", "base_link", body_pose(T0), T0)
    bm.close()
    with pytest.raises(InputError, match=r"--left-topic: the bag has no Image or CompressedImage topic at all; its "
                                         r"topics: /tf \(tf2_msgs/msg/TFMessage\)"):
        import_source(tmp_path / "tf_only.bag", tmp_path / "r", FAST)
    bm = BagMaker(tmp_path / "one.bag", "ros1")
    bm.info("/stereo/left/camera_info", T0)
    bm.image("/stereo/left/image_rect", _pair_images(0)[0], T0)
    bm.close()
    with pytest.raises(InputError, match=r"no right image topic with 'right' in its name; pass --right-topic; "
                                         r"Image or CompressedImage topics: /stereo/left/image_rect \(Image\)$"):
        import_source(tmp_path / "one.bag", tmp_path / "r", FAST)
    bm = BagMaker(tmp_path / "f32.bag", "ros1")
    for side in ("left", "right"):
        bm.info(f"/stereo/{side}/camera_info", T0, right=side == "right")
        msg = bm.T["sensor_msgs/msg/Image"](header=bm.header(T0, "left_optical"), height=H, width=W,
                                            encoding="32FC1", is_bigendian=0, step=4 * W,
                                            data=np.zeros(4 * W * H, np.uint8))
        bm.write(f"/stereo/{side}/image_rect", msg, T0)
    bm.close()
    with pytest.raises(InputError) as e:
        import_source(tmp_path / "f32.bag", tmp_path / "r", FAST + ["--static", "--camera-height", "0.5",
                                                                   "--camera-pitch-deg", "20"])
    assert "image encoding '32FC1' is not supported" in str(e.value) and "corrupt" not in str(e.value)


def test_a_world_frame_that_is_the_body_frame_is_refused_naming_it(tmp_path):
    """--world-frame base_link said "6 of 6 frames have no pose; give poses ...", not what was wrong."""
    bag = make_bag(tmp_path / "b.bag", "ros1", n=2)
    with pytest.raises(InputError, match=r"--world-frame: 'base_link' is the body frame itself"):
        import_source(bag, tmp_path / "rec", FAST + ["--world-frame", "base_link"])


def test_a_pose_at_exactly_a_pair_s_stamp_holds_with_no_tolerance(tmp_path):
    """--pose-tolerance-ms 0: the last pair, whose tf has exactly its stamp, was dropped (at 1.7e9 s the
    stamp's float seconds from sec + nsec * 1e-9 and from its integer nanoseconds differ by rounding)."""
    bm = BagMaker(tmp_path / "b.bag", "ros1")
    bm.tf("/tf_static", "base_link", "left_optical", MOUNT, T0)
    times = [1.7e9 + 0.5172413793103448 * k for k in range(4)]      # (stamps of a clock of today)
    for t in times:
        bm.tf("/tf", "odom", "base_link", body_pose(t - 1.7e9), t)
        bm.pair(0, t)
    bm.close()
    rep = import_source(tmp_path / "b.bag", tmp_path / "rec", FAST + ["--pose-tolerance-ms", "0"])
    assert rep.n_frames == 4
    assert rep.mount_source == "/tf (base_link -> left_optical)"
    assert not any(n.startswith("T_body_camera from") for n in rep.notes)    # said once, in the report's line


def test_a_baseline_in_millimetres_is_refused_naming_the_camera_info_field(tmp_path):
    bag = make_bag(tmp_path / "mm.bag", "ros1", n=2, P_tx=-FX * 100.0)       # 100 (mm) for 0.1 m
    with pytest.raises(InputError, match=r"right CameraInfo.P\[0,3\]: gives a baseline of 100 m, more than 10 m"):
        import_source(bag, tmp_path / "rec", FAST)
