"""Image-folder import: Middlebury / KITTI / JSON calibration, layouts, poses, validity warnings."""

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest

from pipeline.errors import InputError
from pipeline.importers import check_pair_validity, import_source
from pipeline.importers.calib import read_calib, write_middlebury_calib
from pipeline.recording import open_recording
from pipeline.types import CameraModel, camera_mount

FAST = ["--no-check", "--quiet"]
# Middlebury 2014 "Motorcycle" full-size calibration; skimage ships the pair at quarter size (741x500)
MOTO_FULL = dict(f=3979.911, cx0=1244.772, cy=1019.507, doffs=124.343, baseline_mm=193.001)


def _write(path, img):
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_RGB2BGR))


def _texture(k=0, h=48, w=64, shift=4):
    """A textured rectified pair with disparity ``shift`` everywhere (smoothed noise, like a real surface)."""
    base = cv2.GaussianBlur(np.random.default_rng(k).normal(0, 1, (h, w + shift)), (0, 0), 1.5)
    base = np.clip(128 + 50 * base / base.std(), 0, 255).astype(np.uint8)
    return base[:, :w].copy(), base[:, shift:].copy()


def _lr_folder(src, names):
    """left/ + right/ textured pairs named ``names`` (pair k from ``_texture(k)``) and a JSON calibration."""
    for k, nm in enumerate(names):
        left, right = _texture(k)
        _write(src / "left" / f"{nm}.png", left)
        _write(src / "right" / f"{nm}.png", right)
    (src / "calib.json").write_text(json.dumps({"fx": 50, "fy": 50, "cx": 31.5, "cy": 23.5, "baseline_m": 0.1}))
    return src


@pytest.fixture(scope="module")
def motorcycle(tmp_path_factory):
    data = pytest.importorskip("skimage.data")
    left, right, gt = data.stereo_motorcycle()
    d = tmp_path_factory.mktemp("moto")
    _write(d / "im0.png", left)
    _write(d / "im1.png", right)
    s = 4.0  # full size 2964 px wide -> 741 px
    assert left.shape[1] * s == 2964
    m = MOTO_FULL
    cam = CameraModel(left.shape[1], left.shape[0], m["f"] / s, m["f"] / s, m["cx0"] / s, m["cy"] / s,
                      m["baseline_mm"] / 1000, m["doffs"] / s)
    write_middlebury_calib(d / "calib.txt", cam, ndisp=68)
    return d, gt


def test_motorcycle_imports_with_exact_calibration(motorcycle, tmp_path):
    src, gt = motorcycle
    rep = import_source(src, tmp_path / "rec", ["--quiet"])
    rec = open_recording(tmp_path / "rec")
    assert len(rec) == 1
    np.testing.assert_array_equal(rec.frames[0].T_world_body, np.eye(4))
    c = rec.camera
    assert (c.width, c.height) == (741, 500)
    assert c.fx == pytest.approx(994.97775) and c.cx == pytest.approx(311.193) and c.cy == pytest.approx(254.87675)
    assert c.doffs_px == pytest.approx(31.08575) and c.baseline_m == pytest.approx(0.193001)
    # Middlebury depth Z = baseline * f / (d + doffs) at full size equals ours at quarter size
    d_q = np.nanmedian(gt[np.isfinite(gt)])
    z_full = MOTO_FULL["baseline_mm"] * MOTO_FULL["f"] / (4 * d_q + MOTO_FULL["doffs"]) / 1000
    assert c.depth_from_disparity(d_q) == pytest.approx(z_full, rel=1e-6)
    left, right = rec.frames[0].load_pair(grey=False)
    assert left.shape == (500, 741, 3)
    # mounting estimated from our stereo agrees with the plane of the ground-truth disparity
    from pipeline.importers.ground_plane import estimate_mount
    v = np.isfinite(gt) & (gt > 0)
    rr, cc = np.nonzero(v)
    Z = c.depth_from_disparity(gt[v])
    ref = estimate_mount(np.column_stack([(cc - c.cx) * Z / c.fx, (rr - c.cy) * Z / c.fy, Z]))
    assert rep.mount is not None and ref is not None
    assert abs(rep.mount.height_m - ref.height_m) < 0.02
    assert abs(rep.mount.pitch_down_deg - ref.pitch_down_deg) < 1.0
    assert rep.valid_fractions[0] > 0.5 and not rep.warnings
    doc = json.loads((tmp_path / "rec" / "recording.json").read_text())
    assert doc["import"]["mount_estimate"]["height_m"] == pytest.approx(rep.mount.height_m)


def test_motorcycle_overrides_and_scale(motorcycle, tmp_path):
    src, _ = motorcycle
    import_source(src, tmp_path / "rec", FAST + ["--camera-height", "1.2", "--camera-pitch-deg", "10",
                                                 "--scale", "0.5"])
    rec = open_recording(tmp_path / "rec")
    np.testing.assert_allclose(rec.T_body_camera, camera_mount(1.2, 10.0), atol=1e-12)
    c = rec.camera
    assert (c.width, c.height) == (370, 250)
    s = 370 / 741
    assert c.fx == pytest.approx(994.97775 * s) and c.doffs_px == pytest.approx(31.08575 * s)
    assert c.cx == pytest.approx((311.193 + 0.5) * s - 0.5)
    sy = 250 / 500          # the height halves exactly, the width does not: each axis keeps its own scale
    assert c.fy == pytest.approx(994.97775 * sy) and c.cy == pytest.approx((1019.507 / 4 + 0.5) * sy - 0.5)


def test_a_calibration_no_recording_may_hold_is_refused_naming_the_file(tmp_path):
    """cx = 3190.5 on 64 px images was imported, and validate then refused the recording."""
    src = _lr_folder(tmp_path / "src", ["0", "1"])
    (src / "calib.json").write_text(json.dumps({"fx": 50, "fy": 50, "cx": 3190.5, "cy": 23.5, "baseline_m": 0.1}))
    with pytest.raises(InputError, match=r"calib.json: cx: 3190.5 px is not near the 64 px image"):
        import_source(src, tmp_path / "rec", FAST + ["--static"])
    assert not (tmp_path / "rec" / "recording.json").exists()


def test_a_scale_that_leaves_no_image_is_refused(tmp_path):
    src = _lr_folder(tmp_path / "src", ["0"])
    with pytest.raises(InputError, match=r"--scale: 0.0001 makes the 64x48 px images 0x0 px"):
        import_source(src, tmp_path / "rec", FAST + ["--scale", "1e-4"])


KITTI_P = {  # KITTI odometry sequence 00 calib.txt (rectified projections)
    "P0": "7.188560000000e+02 0 6.071928000000e+02 0 0 7.188560000000e+02 1.852157000000e+02 0 0 0 1 0",
    "P1": "7.188560000000e+02 0 6.071928000000e+02 -3.861448000000e+02 0 7.188560000000e+02 "
          "1.852157000000e+02 0 0 0 1 0",
    "P2": "7.188560000000e+02 0 6.071928000000e+02 4.538225000000e+01 0 7.188560000000e+02 "
          "1.852157000000e+02 -1.130887000000e-01 0 0 1 3.779761000000e-03",
    "P3": "7.188560000000e+02 0 6.071928000000e+02 -3.372877000000e+02 0 7.188560000000e+02 "
          "1.852157000000e+02 2.369057000000e+00 0 0 1 4.915215000000e-03",
}


def test_kitti_calib_values(tmp_path):
    p = tmp_path / "calib.txt"
    p.write_text("".join(f"{k}: {v}\n" for k, v in KITTI_P.items()) + "Tr: 0 0 0 0 0 0 0 0 0 0 0 0\n")
    c23 = read_calib(p, image_size=(1241, 376))
    assert c23.fx == pytest.approx(718.856)
    assert c23.baseline_m == pytest.approx((45.38225 + 337.2877) / 718.856)
    c01 = read_calib(p, image_size=(1241, 376), kitti_pair=(0, 1))
    assert c01.baseline_m == pytest.approx(386.1448 / 718.856)  # 0.537 m, KITTI's grey pair
    raw = tmp_path / "calib_cam_to_cam.txt"
    raw.write_text(f"S_rect_02: 1.242000e+03 3.750000e+02\nP_rect_02: {KITTI_P['P2']}\n"
                   f"P_rect_03: {KITTI_P['P3']}\n")
    c = read_calib(raw)
    assert (c.width, c.height) == (1242, 375)
    with pytest.raises(InputError, match=r"calibration is for 1242x375 px but the images are 64x48"):
        read_calib(raw, image_size=(64, 48))
    raw.write_text(f"S_rect_02: 1e400 375\nP_rect_02: {KITTI_P['P2']}\nP_rect_03: {KITTI_P['P3']}\n")
    with pytest.raises(InputError, match=r"calib_cam_to_cam.txt: S_rect_02: expected width height"):
        read_calib(raw)          # (was an OverflowError traceback)


def test_kitti_folder_with_camera_poses_and_times(tmp_path):
    src = tmp_path / "seq"
    for k in range(4):
        left, right = _texture(k, h=375, w=1242)     # the calibration's image size (cx = 607 px)
        _write(src / "image_2" / f"{k:06d}.png", left)
        _write(src / "image_3" / f"{k:06d}.png", right)
    (src / "calib.txt").write_text("".join(f"{k}: {v}\n" for k, v in KITTI_P.items()))
    (src / "times.txt").write_text("\n".join(f"{0.1037 * k:.6e}" for k in range(4)))
    # KITTI ground truth: left camera pose in the first camera's frame, moving 0.5 m/frame along camera z
    (tmp_path / "00.txt").write_text("\n".join(f"1 0 0 0 0 1 0 0 0 0 1 {0.5 * k}" for k in range(4)))
    import_source(src, tmp_path / "rec", FAST + ["--poses", str(tmp_path / "00.txt"), "--camera-height", "1.65",
                                                 "--camera-pitch-deg", "0"])
    rec = open_recording(tmp_path / "rec")
    assert len(rec) == 4
    assert [round(f.t, 4) for f in rec.frames] == [0.0, 0.1037, 0.2074, 0.3111]
    for k, f in enumerate(rec.frames):  # camera z forward = body x forward
        np.testing.assert_allclose(f.T_world_body, np.array([[1, 0, 0, 0.5 * k], [0, 1, 0, 0], [0, 0, 1, 0],
                                                             [0, 0, 0, 1]]), atol=1e-9)
    assert rec.camera.baseline_m == pytest.approx(0.53233, abs=1e-4)
    # the grey pair image_0/ + image_1/ uses P0/P1
    (src / "image_2").rename(src / "image_0")
    (src / "image_3").rename(src / "image_1")
    import_source(src, tmp_path / "rec0", FAST + ["--poses", str(tmp_path / "00.txt"), "--camera-height", "1.65",
                                                  "--camera-pitch-deg", "0"])
    assert open_recording(tmp_path / "rec0").camera.baseline_m == pytest.approx(386.1448 / 718.856)


def test_left_right_folders_json_calib_static_and_errors(tmp_path):
    src = _lr_folder(tmp_path / "lr", ["a0", "a1", "a2"])
    with pytest.raises(InputError, match=r"poses: 3 of 3 frames have no pose.*--static"):
        import_source(src, tmp_path / "r", FAST + ["--camera-height", "0.5", "--camera-pitch-deg", "20"])
    import_source(src, tmp_path / "r", FAST + ["--static", "--camera-height", "0.5", "--camera-pitch-deg", "20"])
    rec = open_recording(tmp_path / "r")
    assert len(rec) == 3 and all(np.array_equal(f.T_world_body, np.eye(4)) for f in rec.frames)
    np.testing.assert_array_equal(rec.frames[2].load_pair()[0], _texture(2)[0])
    # body-frame poses as JSON
    poses = [np.eye(4).tolist() for _ in range(3)]
    poses[2][0][3] = 1.5
    (src / "poses.json").write_text(json.dumps(poses))
    import_source(src, tmp_path / "r2", FAST + ["--camera-height", "0.5", "--camera-pitch-deg", "20"])
    assert open_recording(tmp_path / "r2").frames[2].T_world_body[0, 3] == 1.5
    # --static beside a poses file: refused (the file's moving poses were written, with no word of --static)
    with pytest.raises(InputError, match=r"--static: .*poses.json gives poses.*leave out --static.*move the poses"):
        import_source(src, tmp_path / "r2s", FAST + ["--static", "--camera-height", "0.5", "--camera-pitch-deg", "20"])
    assert not (tmp_path / "r2s").exists()
    with pytest.raises(InputError, match=r"--static: .*poses.json gives poses.*leave out --static.*\(or leave out --poses\)"):
        import_source(src, tmp_path / "r2s", FAST + ["--static", "--poses", str(src / "poses.json"),
                                                     "--camera-height", "0.5", "--camera-pitch-deg", "20"])
    # --max-frames 1 of a posed folder, and --max-fps on the default 10 fps timeline
    import_source(src, tmp_path / "r3", FAST + ["--camera-height", "0.5", "--camera-pitch-deg", "20",
                                                "--max-fps", "5"])
    assert len(open_recording(tmp_path / "r3")) == 2

    (src / "calib.json").write_text(json.dumps({"fx": 50, "fy": 50, "cx": 31.5, "cy": 23.5}))
    with pytest.raises(InputError, match=r"calib.json: baseline_m: missing"):
        import_source(src, tmp_path / "r4", FAST)
    (src / "calib.json").unlink()
    with pytest.raises(InputError, match=r"no calibration file"):
        import_source(src, tmp_path / "r4", FAST)
    (src / "calib.txt").write_text("hello\n")
    with pytest.raises(InputError, match=r"unknown calibration format"):
        import_source(src, tmp_path / "r4", FAST)
    (src / "calib.txt").write_text("cam0=[50 0 31.5; 0 50 23.5; 0 0 1]\ndoffs=0\n")
    with pytest.raises(InputError, match=r"calib.txt: baseline: missing"):
        import_source(src, tmp_path / "r4", FAST)
    (src / "calib.txt").write_text("cam0=[50 0 31.5; 0 50 23.5; 0 0 1]\ndoffs=0\nbaseline=100\n")
    (src / "right" / "a1.png").write_bytes(b"\x89PNG\r\n\x1a\n broken")
    with pytest.raises(InputError, match=r"a1.png: not a readable image"):
        import_source(src, tmp_path / "r4", FAST + ["--camera-height", "0.5", "--camera-pitch-deg", "20"])
    with pytest.raises(InputError, match=r"no stereo pairs found"):
        import_source(tmp_path / "lr" / "left", tmp_path / "r5", FAST)


def test_check_pair_validity_known_answers():
    d = np.full((10, 10), np.nan, np.float32)
    frac, warn = check_pair_validity(d)
    assert frac == 0.0 and "0.0% of the pixels" in warn
    d[:5] = 3.0
    assert check_pair_validity(d) == (0.5, None)
    d[:, :] = np.nan
    d[0, :3] = 1.0
    frac, warn = check_pair_validity(d, min_fraction=0.05)
    assert frac == pytest.approx(0.03) and warn is not None


def test_blank_glare_and_dark_pairs_stay_unknown_and_warn(tmp_path):
    """Low texture, glare and darkness give no disparity (unknown), a warning per pair, and no crash."""
    pytest.importorskip("pipeline.stereo")
    src = tmp_path / "bad"
    h, w = 120, 160
    tex_l, tex_r = _texture(5, h, w, 6)
    blank = np.full((h, w), 128, np.uint8)
    glare_l, glare_r = tex_l.copy(), tex_r.copy()
    glare_l[:, 40:] = 255
    glare_r[:, 34:] = 255
    dark_l, dark_r = np.zeros((h, w), np.uint8), np.zeros((h, w), np.uint8)  # lens cap / night
    for k, (lft, rgt) in enumerate([(blank, blank), (glare_l, glare_r), (dark_l, dark_r), (tex_l, tex_r)]):
        _write(src / "left" / f"{k}.png", lft)
        _write(src / "right" / f"{k}.png", rgt)
    (src / "calib.json").write_text(json.dumps({"fx": 120, "fy": 120, "cx": 79.5, "cy": 59.5, "baseline_m": 0.1}))
    r = subprocess.run([sys.executable, "-m", "pipeline", "import", str(src), "--out", str(tmp_path / "rec"),
                        "--static", "--camera-height", "0.5", "--camera-pitch-deg", "20", "--quiet"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    warned = [ln for ln in r.stderr.splitlines() if ln.startswith("warning: frame")]
    # blank and black pairs are reported; the glare pair keeps a valid quarter, the textured pair is fine
    assert [ln.split()[2] for ln in warned] == ["0", "2"]
    assert "valid disparity" in warned[0]
    fr = json.loads((tmp_path / "rec" / "recording.json").read_text())["frames"]
    assert len(fr) == 4
    # glare: the saturated columns get no disparity (unknown, not invented ground)
    from pipeline.importers.core import pair_disparity
    from pipeline.params import Params
    cam = CameraModel(w, h, 120, 120, 79.5, 59.5, 0.1)
    d = pair_disparity(glare_l, glare_r, cam, Params())
    assert np.isfinite(d.disparity[:, 50:]).mean() < 0.02


def test_cli_exit_2_for_bad_folder(tmp_path):
    r = subprocess.run([sys.executable, "-m", "pipeline", "import", str(tmp_path / "nothing"), "--out",
                        str(tmp_path / "o")], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and r.stderr.strip().endswith("not found") and "Traceback" not in r.stderr
    r = subprocess.run([sys.executable, "-m", "pipeline", "import", str(tmp_path), "--out", str(tmp_path / "o"),
                        "--bogus-option"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "unrecognized arguments: --bogus-option" in r.stderr


def test_motorcycle_runs_end_to_end(motorcycle, tmp_path):
    """Imported Middlebury pair -> `python -m pipeline run` -> elevation map with the floor level at z = 0."""
    pytest.importorskip("pipeline.session")
    src, _ = motorcycle
    import_source(src, tmp_path / "rec", ["--quiet", "--no-check"])
    r = subprocess.run([sys.executable, "-m", "pipeline", "run", str(tmp_path / "rec"), "--out",
                        str(tmp_path / "run"), "--quiet"], capture_output=True, text=True, timeout=180)
    assert r.returncode == 0, r.stderr
    with np.load(tmp_path / "run" / "elevation.npz") as z:
        h = z["height"]
    known = h[np.isfinite(h)]
    assert known.size > 100
    # the estimated mount puts the floor at z = 0: the lowest tenth of the map is within 3 cm of it
    assert abs(np.percentile(known, 5)) < 0.03


def test_numbered_names_sort_as_numbers_and_an_unpaired_image_keeps_the_poses_in_step(tmp_path):
    # 1.png, 2.png, 10.png: a string sort put 10 before 2, pairing image 10 with the second pose
    src = _lr_folder(tmp_path / "num", ["1", "2", "10"])
    (src / "poses.txt").write_text("\n".join(f"1 0 0 {k} 0 1 0 0 0 0 1 0 0 0 0 1" for k in range(3)))
    (src / "times.txt").write_text("0.0\n0.1\n0.2\n")
    cam = ["--camera-height", "0.5", "--camera-pitch-deg", "20", "--poses-frame", "body"]
    import_source(src, tmp_path / "r", FAST + cam)
    rec = open_recording(tmp_path / "r")
    assert [f.T_world_body[0, 3] for f in rec.frames] == [0.0, 1.0, 2.0]
    for k, f in enumerate(rec.frames):
        np.testing.assert_array_equal(f.load_pair()[0], _texture(k)[0])
    # the first right image missing: the other pairs keep their own pose and time lines
    (src / "right" / "1.png").unlink()
    import_source(src, tmp_path / "r2", FAST + cam)
    rec = open_recording(tmp_path / "r2")
    assert [f.T_world_body[0, 3] for f in rec.frames] == [1.0, 2.0]
    assert [round(f.t - rec.frames[0].t, 6) for f in rec.frames] == [0.0, 0.1]
    np.testing.assert_array_equal(rec.frames[0].load_pair()[0], _texture(1)[0])


def test_a_mount_that_sees_no_ground_is_warned_of_by_the_import(tmp_path):
    """The images' camera sees 25.2 deg below its axis: pitched 30 deg up it sees no ground, and the import
    says so (the recording is still written: a camera may be mounted so on purpose)."""
    src = _lr_folder(tmp_path / "up", ["0", "1"])
    (src / "times.txt").write_text("0.0\n0.1\n")
    rep = import_source(src, tmp_path / "r", FAST + ["--static", "--camera-height", "0.5",
                                                     "--camera-pitch-deg", "-30"])
    (w,) = [w for w in rep.summary_warnings if "T_body_camera" in w]
    assert "optical axis 30 deg above the horizontal, and no pixel's ray reaches the ground" in w
    rep = import_source(src, tmp_path / "r2", FAST + ["--static", "--camera-height", "0.5",
                                                      "--camera-pitch-deg", "-20"])
    assert not [w for w in rep.summary_warnings if "T_body_camera" in w]


def test_non_finite_calibration_values_and_times_are_refused(tmp_path):
    p = tmp_path / "calib.txt"
    for bad, field in (("baseline=inf", "baseline"), ("doffs=nan", "doffs")):
        kv = {"cam0": "[50 0 31.5; 0 50 23.5; 0 0 1]", "doffs": "0", "baseline": "100"}
        k, v = bad.split("=")
        kv[k] = v
        p.write_text("".join(f"{a}={b}\n" for a, b in kv.items()))
        with pytest.raises(InputError, match=rf"calib.txt: {field}: must be a finite number"):
            read_calib(p, image_size=(64, 48))
    P2 = KITTI_P["P2"].split()
    P2[5] = "-" + P2[5]                  # fy < 0
    p.write_text(f"P2: {' '.join(P2)}\nP3: {KITTI_P['P3']}\n")
    with pytest.raises(InputError, match=r"P2: focal lengths must be positive"):
        read_calib(p, image_size=(1241, 376))
    src = _lr_folder(tmp_path / "lr", ["0", "1"])
    (src / "times.txt").write_text("0.0\ninf\n")
    with pytest.raises(InputError, match=r"times.txt: need 2 finite increasing times"):
        import_source(src, tmp_path / "r", FAST + ["--static", "--camera-height", "0.5", "--camera-pitch-deg", "20"])


def test_a_kitti_raw_drive_imports_with_the_date_folders_calibration(tmp_path):
    # 2011_09_26/calib_cam_to_cam.txt + 2011_09_26/2011_09_26_drive_0001_sync/image_02/data/*.png;
    # macOS "._" files beside the images are not images
    date = tmp_path / "2011_09_26"
    drive = date / "2011_09_26_drive_0001_sync"
    for k in range(2):
        left, right = _texture(k, h=375, w=1242)
        _write(drive / "image_02" / "data" / f"{k:010d}.png", left)
        _write(drive / "image_03" / "data" / f"{k:010d}.png", right)
        (drive / "image_02" / "data" / f"._{k:010d}.png").write_bytes(b"\0\5\26\7 Mac OS X resource fork")
    (date / "calib_cam_to_cam.txt").write_text(f"S_rect_02: 1.242000e+03 3.750000e+02\nP_rect_02: {KITTI_P['P2']}\n"
                                               f"S_rect_03: 1.242000e+03 3.750000e+02\nP_rect_03: {KITTI_P['P3']}\n")
    import_source(drive, tmp_path / "rec", FAST + ["--static", "--camera-height", "1.65", "--camera-pitch-deg", "0"])
    rec = open_recording(tmp_path / "rec")
    assert len(rec) == 2 and (rec.camera.width, rec.camera.height) == (1242, 375)
    assert rec.camera.baseline_m == pytest.approx((45.38225 + 337.2877) / 718.856)   # P2/P3, not P0/P1
    np.testing.assert_array_equal(rec.frames[1].load_pair()[0], _texture(1, h=375, w=1242)[0])


@pytest.mark.parametrize("goal", [("nan", "1"), ("1e308", "1"), ("-2e8", "0")])
def test_cli_refuses_a_goal_that_is_not_finite_or_beyond_the_earth(tmp_path, goal):
    """--goal nan 1 exited 0 and wrote "goal_xy": [NaN, 1.0] (not JSON), which validate then refused."""
    src = _lr_folder(tmp_path / "src", ["0"])
    out = tmp_path / "rec"
    r = subprocess.run([sys.executable, "-m", "pipeline", "import", str(src), "--out", str(out), "--goal", *goal,
                        "--camera-height", "0.5", "--camera-pitch-deg", "20", *FAST],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--goal" in r.stderr, r.stderr
    assert r.stderr.strip().count("\n") == 0 and "Traceback" not in r.stderr
    assert not (out / "recording.json").exists()
    import_source(src, out, FAST + ["--camera-height", "0.5", "--camera-pitch-deg", "20", "--goal", "-2e-3", "7"])
    assert open_recording(out).goal_xy == (-0.002, 7.0)


@pytest.mark.parametrize("bits", [12, 16])
def test_16_bit_images_are_scaled_by_the_bits_the_camera_uses(tmp_path, bits):
    """A 12-bit camera's pixels stored in 16-bit PNGs (values 0-4095) keep their contrast: the top 8 of the
    12 bits used, not of 16 (that would leave values 0-15); a true 16-bit stream drops its low byte."""
    src = tmp_path / "lr"
    for k in range(2):
        left, right = _texture(k)
        _write(src / "left" / f"{k}.png", left.astype(np.uint16) << (bits - 8))
        _write(src / "right" / f"{k}.png", right.astype(np.uint16) << (bits - 8))
    (src / "calib.json").write_text(json.dumps({"fx": 50, "fy": 50, "cx": 31.5, "cy": 23.5, "baseline_m": 0.1}))
    rep = import_source(src, tmp_path / "r", FAST + ["--static", "--camera-height", "0.5",
                                                     "--camera-pitch-deg", "20"])
    rec = open_recording(tmp_path / "r")
    for k, fr in enumerate(rec.frames):
        left, right = fr.load_pair()
        np.testing.assert_array_equal(left, _texture(k)[0])
        np.testing.assert_array_equal(right, _texture(k)[1])
    assert any(f"using {bits} bits" in n for n in rep.notes)


def test_16_bit_stream_keeps_one_scale_once_its_range_is_seen():
    from pipeline.importers.core import SignificantBits
    notes = []
    sb = SignificantBits(notes.append, [])
    dark = np.full((4, 4), 200, np.uint16)     # a dark first frame of a 12-bit camera fits in 8 bits
    a, b = sb.to_8bit(dark, dark)
    assert a.dtype == np.uint8 and a.max() == 200 and not notes
    bright = np.full((4, 4), 4000, np.uint16)
    a, b = sb.to_8bit(bright, dark)            # both images of a pair get the same gain
    assert (a.max(), b.max()) == (4000 >> 4, 200 >> 4) and len(notes) == 1
    a, _ = sb.to_8bit(dark, dark)              # and later frames keep it
    assert a.max() == 200 >> 4
    eight = np.full((4, 4), 9, np.uint8)
    assert sb.to_8bit(eight, eight)[0] is eight


@pytest.mark.parametrize("which", ["right", "both"])
def test_a_pair_of_another_size_is_refused_naming_its_files(tmp_path, which):
    """A right image resized: "right image: size ... differs" named no file; both resized: no file either."""
    src = _lr_folder(tmp_path / "src", ["a0", "a1", "a2"])
    sides = ["right"] if which == "right" else ["left", "right"]
    for side in sides:
        img = cv2.imread(str(src / side / "a1.png"), cv2.IMREAD_UNCHANGED)
        _write(src / side / "a1.png", cv2.resize(img, (32, 24)))
    with pytest.raises(InputError, match=r"frame 1 \(a1.png, a1.png\): images are .* but the calibration is for 64x48"):
        import_source(src, tmp_path / "rec", ["--quiet", "--static"])


def test_images_scaled_too_narrow_to_match_are_refused_naming_the_size_not_an_option_import_lacks(tmp_path):
    """--scale 0.5 of 64 px wide images: "--max-disparity: disparity range 32 px does not fit" (import has no
    --max-disparity)."""
    src = _lr_folder(tmp_path / "src", ["0"])
    with pytest.raises(InputError, match=r"32x24 px images: too narrow for a disparity search .*--scale") as e:
        import_source(src, tmp_path / "rec", ["--quiet", "--scale", "0.5"])
    assert "--max-disparity" not in str(e.value)


def test_the_report_tells_an_override_from_the_ground_plane_s_own_figures():
    """--camera-height 0.5 wrote z = 0.5 but the report said "with --camera-height 0.5: camera 0.505 m above"."""
    from types import SimpleNamespace

    from pipeline.importers.core import ImportReport
    est = SimpleNamespace(describe=lambda: "camera 0.505 m above the ground, pitched 19.17 deg down")
    cam = CameraModel(64, 48, 50.0, 50.0, 31.5, 23.5, 0.1)
    rep = ImportReport("out", 1, 1, cam, np.eye(4), "the ground plane of the first frames with --camera-height 0.5",
                       est, [], [], [])
    line = rep.describe().splitlines()[1]
    assert line == ("T_body_camera from the ground plane of the first frames with --camera-height 0.5 "
                    "(the ground plane alone gave: camera 0.505 m above the ground, pitched 19.17 deg down)")
    rep.mount_source = "the ground plane of the first frames"
    assert rep.describe().splitlines()[1] == ("T_body_camera from the ground plane of the first frames: "
                                              "camera 0.505 m above the ground, pitched 19.17 deg down")


def test_an_import_that_fails_partway_leaves_the_recording_it_would_replace_as_it_was(tmp_path):
    """Re-importing into a recording folder: pair 2 of the new source is damaged.  Frames 0 and 1 had
    already been overwritten, so the old recording.json described frames 0-1 of one drive and frame 2 of
    another."""
    out = tmp_path / "rec"
    import_source(_lr_folder(tmp_path / "old", ["a0", "a1", "a2"]), out, ["--quiet", "--static"])
    before = {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}
    src = _lr_folder(tmp_path / "new", ["b0", "b1", "b2"])
    _write(src / "left" / "b0.png", np.full((48, 64), 77, np.uint8))       # unlike any of the old images
    data = (src / "right" / "b2.png").read_bytes()
    (src / "right" / "b2.png").write_bytes(data[:len(data) // 2])          # cut short: found when decoded
    with pytest.raises(InputError, match=r"b2.png"):         # (a mount given: no pair read before writing)
        import_source(src, out, ["--quiet", "--static", "--camera-height", "0.5", "--camera-pitch-deg", "20"])
    assert {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()} == before
    assert len(open_recording(out)) == 3


def test_validity_summary_flags_a_low_median_and_pairs_far_below_it():
    from pipeline.importers.core import validity_summary
    assert validity_summary([]) == [] and validity_summary([0.7, 0.75, 0.72]) == []
    (low,) = validity_summary([0.06, 0.07, 0.02])
    assert low.startswith("the median pair has only 6.0% of its pixels with a valid disparity")
    (few,) = validity_summary([0.7, 0.75, 0.1, 0.72, 0.74])     # 0.1 < 0.25 x 0.72; a fixed 5 % misses it
    assert few == "1 pair(s) with under 25% of the median valid disparity (72.0%): frames 2 (a late, dropped or " \
                  "covered image?)"


def test_an_import_whose_right_camera_is_a_frame_late_is_reported(tmp_path, capsys):
    """Right image k taken from pair k + 1: each pair matched a few % of its pixels, most above the fixed 5 %
    threshold, and the import said nothing."""
    src = tmp_path / "src"
    _lr_folder(src, [f"a{k}" for k in range(4)])
    for k in range(4):
        _write(src / "right" / f"a{k}.png", _texture(k + 1)[1])
    rep = import_source(src, tmp_path / "rec", ["--quiet", "--static", "--camera-height", "0.5",
                                                "--camera-pitch-deg", "20"])
    assert len(rep.summary_warnings) == 2 and "the median pair has only" in rep.summary_warnings[0]   # (and the
    assert "stereo.num_disparities" in rep.summary_warnings[1]              # default range, too wide for 64 px)
    assert "warning: the median pair has only" in capsys.readouterr().err


@pytest.mark.parametrize("fps,jitter,expect", [(10.0, 0.001, 10), (15.0, 0.001, 15), (29.0, 0.001, 29),
                                               (30.0, 0.0, 30), (float("inf"), 0.0, 30)])
def test_max_fps_keeps_the_rate_asked_for_on_a_jittery_stream(fps, jitter, expect):
    """30 Hz with 1 ms of jitter: --max-fps 10 / 15 / 29 kept 8.4 / 11.7 / 16.4 frames a second."""
    from pipeline.importers.core import FrameDesc, ImportOptions, select_frames
    t = np.arange(300) / 30.0 + np.random.default_rng(0).uniform(-jitter, jitter, 300)
    kept = select_frames([FrameDesc(float(x), None) for x in t], ImportOptions(max_fps=fps))
    # 10 s of the stream (a 1/29 s slot may fall between two frames 35 ms apart: a frame or two fewer)
    assert 10 * expect - 3 <= len(kept) <= 10 * expect
    gaps = np.diff([f.t for f in kept])
    assert gaps.min() > 1 / 30 - 2 * jitter - 1e-9        # never two frames of one source step


def test_max_fps_at_just_under_the_source_rate_keeps_all_but_a_frame_in_hundreds():
    """Frames 0.5172 s apart with --max-fps 1.93 (turns 0.518 s apart) kept every other frame (0.97 frames/s);
    now one in about 320 goes (1.933 / 1.93 frames/s), as the cap asks."""
    from pipeline.importers.core import FrameDesc, ImportOptions, select_frames
    kept = select_frames([FrameDesc(0.5172 * k, None) for k in range(1000)], ImportOptions(max_fps=1.93))
    assert 1000 - 4 <= len(kept) <= 1000 - 2
    assert len(kept) / (kept[-1].t - kept[0].t) <= 1.93 * 1.001


@pytest.mark.parametrize("fps,expect", [(30.0, 300), (10.0, 100), (15.0, 150)])
def test_max_fps_on_epoch_stamps_in_whole_nanoseconds(fps, expect):
    """Stamps at 1.7e9 s (a clock of today) in whole nanoseconds, 30 Hz: --max-fps 30 kept 280 of 300."""
    from pipeline.importers.core import FrameDesc, ImportOptions, select_frames
    ns = 1_700_000_000_000_000_000 + np.round(np.arange(300) * 1e9 / 30).astype(np.int64)
    kept = select_frames([FrameDesc(float(x) * 1e-9, None) for x in ns], ImportOptions(max_fps=fps))
    assert len(kept) == expect


def test_max_fps_at_the_source_rate_keeps_a_jittery_stream_whole_and_a_gap_starts_a_new_turn():
    from pipeline.importers.core import FrameDesc, ImportOptions, select_frames
    t = np.arange(300) / 30.0 + np.random.default_rng(1).uniform(-0.001, 0.001, 300)
    assert len(select_frames([FrameDesc(float(x), None) for x in t], ImportOptions(max_fps=30))) == 300
    t = np.concatenate([np.arange(30) / 30.0, 10 + np.arange(30) / 30.0])       # 1 s, a 9 s gap, 1 s
    kept = select_frames([FrameDesc(float(x), None) for x in t], ImportOptions(max_fps=10))
    assert len(kept) == 20 and min(np.diff([f.t for f in kept])) > 0.09    # no burst after the gap


def test_an_import_the_default_stereo_range_cannot_match_says_so(tmp_path, capsys):
    """64 px wide pairs imported with the default 128 px search range: written without a word, then refused
    by run and the app ("disparity range 128 px does not fit an image 64 px wide")."""
    src = _lr_folder(tmp_path / "src", ["a0"])
    rep = import_source(src, tmp_path / "rec", ["--quiet", "--static", "--camera-height", "0.5",
                                                "--camera-pitch-deg", "20"])
    (w,) = [x for x in rep.summary_warnings if "stereo.num_disparities" in x]
    assert "does not fit an image 64 px wide" in w and "--set stereo.num_disparities=32" in w
    assert "warning: with these stereo parameters, stereo.num_disparities" in capsys.readouterr().err
    rep = import_source(src, tmp_path / "rec2", ["--quiet", "--static", "--camera-height", "0.5",
                                                 "--camera-pitch-deg", "20", "--set", "stereo.num_disparities=32"])
    assert not [x for x in rep.summary_warnings if "num_disparities" in x]


def test_pose_file_errors_name_the_editor_s_line_or_json_element_and_extra_poses_are_noted(tmp_path):
    from pipeline.importers.folder import read_poses
    row = "1 0 0 {} 0 1 0 0 0 0 1 0 0 0 0 1"
    p = tmp_path / "poses.txt"
    # a comment and a blank line before the bad pose: the fourth line of the file, not 'pose 1'
    p.write_text("# x y z\n" + row.format(0) + "\n\n" + "nan 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1\n")
    with pytest.raises(InputError, match="line 4: not a rigid"):
        read_poses(p, 2, None)
    j = tmp_path / "poses.json"
    j.write_text(json.dumps([np.eye(4).tolist(), (2 * np.eye(4)).tolist()]))
    with pytest.raises(InputError, match=r"\[1\]: not a rigid"):
        read_poses(j, 2, None)
    # an integer too large for a float, and nesting too deep for Python's parser: refused (were tracebacks)
    big = np.eye(4).tolist()
    j.write_text(json.dumps([big, big]).replace("0.0", "1" + "0" * 400, 1))
    with pytest.raises(InputError, match=r"poses.json: \[0\]: expected a 4x4 matrix of numbers.*characters\)$"):
        read_poses(j, 2, None)
    j.write_text(json.dumps([big, big]).replace("0.0", "1" * 5000, 1))
    with pytest.raises(InputError, match=r"poses.json: not valid JSON: a whole number of more than 4300 digits$"):
        read_poses(j, 2, None)
    j.write_text("[" * 100000 + "]" * 100000)
    with pytest.raises(InputError, match=r"poses.json: not valid JSON: nested too deeply"):
        read_poses(j, 2, None)
    # six poses for three images: the first three, and it is said (it was silent)
    p.write_text("\n".join(row.format(k) for k in range(6)))
    notes = []
    mats, _ = read_poses(p, 3, None, notes)
    assert [m[0, 3] for m in mats] == [0.0, 1.0, 2.0]
    assert notes == [f"{p}: 6 poses for 3 left images: the first 3 are used (line 4 and after are left out)"]
    from pipeline.importers.folder import _times
    (tmp_path / "times.txt").write_text("0.0\n0.1\n0.2\n0.3\n")
    assert _times(tmp_path, 3, 10.0, notes) == [0.0, 0.1, 0.2]
    assert notes[-1].endswith("times.txt: 4 times for 3 left images: the first 3 are used")
