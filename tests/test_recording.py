"""The recording reader refuses every bad case of CONTRACTS.md with one message naming file and field."""

import subprocess
import sys

import numpy as np
import pytest

from conftest import edit_json, make_tiny_recording
from pipeline.errors import InputError
from pipeline.recording import open_recording


def test_valid_recording_reads_lazily(tiny_recording):
    rec = open_recording(tiny_recording)
    assert len(rec) == 3 and rec.name == "tiny" and rec.goal_xy == (3.0, 0.5)
    assert rec.camera.width == 64 and rec.camera.doffs_px == 0.0
    assert rec.path_length_m() == pytest.approx(0.4)
    left, right = rec.frames[1].load_pair()
    assert left.shape == (48, 64) and left.dtype == np.uint8
    assert np.array_equal(np.roll(left, -3, axis=1), right)
    # also accepts the json path itself
    assert len(open_recording(tiny_recording / "recording.json")) == 3


def test_single_frame_needs_no_pose(tmp_path):
    rec = make_tiny_recording(tmp_path / "one", n_frames=1)
    edit_json(rec, lambda d: d["frames"][0].pop("T_world_body"))
    assert np.array_equal(open_recording(rec).frames[0].T_world_body, np.eye(4))


def _rot_not_rigid(d):
    d["frames"][1]["T_world_body"][0][0] = 2.0


BAD_CASES = {
    "format": (lambda d: d.update(format="something-else"), "format"),
    "newer version": (lambda d: d.update(version=2), "version"),
    "no camera": (lambda d: d.pop("camera"), "camera"),
    "camera field missing": (lambda d: d["camera"].pop("fx"), "camera.fx"),
    "camera negative baseline": (lambda d: d["camera"].update(baseline_m=-0.1), "camera.baseline_m"),
    "baseline in millimetres": (lambda d: d["camera"].update(baseline_m=120.0), "camera.baseline_m"),
    "camera non-finite": (lambda d: d["camera"].update(cx=float("nan")), "camera.cx"),
    "camera text": (lambda d: d["camera"].update(fy="450"), "camera.fy"),
    "principal point far outside": (lambda d: d["camera"].update(cx=1e6), "camera.cx"),
    "principal point far above": (lambda d: d["camera"].update(cy=-1e3), "camera.cy"),
    "disparity offset beyond the image": (lambda d: d["camera"].update(doffs_px=-1e4), "camera.doffs_px"),
    "no T_body_camera": (lambda d: d.pop("T_body_camera"), "T_body_camera"),
    "T_body_camera 3x3": (lambda d: d.update(T_body_camera=[[1, 0, 0], [0, 1, 0], [0, 0, 1]]), "T_body_camera"),
    "pose not rigid": (_rot_not_rigid, "frames[1].T_world_body"),
    "pose non-finite": (lambda d: d["frames"][2]["T_world_body"][0].__setitem__(3, float("inf")),
                        "frames[2].T_world_body"),
    "pose missing": (lambda d: d["frames"][1].pop("T_world_body"), "frames[1].T_world_body"),
    "pose beyond the Earth": (lambda d: d["frames"][1]["T_world_body"][0].__setitem__(3, 1e300),
                              "frames[1].T_world_body[0][3]"),
    "T_body_camera beyond the Earth": (lambda d: d["T_body_camera"][2].__setitem__(3, -2e8),
                                       "T_body_camera[2][3]"),
    "no frames": (lambda d: d.update(frames=[]), "frames"),
    "t non-increasing": (lambda d: d["frames"][2].update(t=0.1), "frames[2].t"),
    "t non-finite": (lambda d: d["frames"][0].update(t=float("nan")), "frames[0].t"),
    "t missing": (lambda d: d["frames"][0].pop("t"), "frames[0].t"),
    "missing image file": (lambda d: d["frames"][1].update(left="left/nope.png"), "frames[1].left"),
    "image name not text": (lambda d: d["frames"][1].update(right=5), "frames[1].right"),
    "goal not two numbers": (lambda d: d.update(goal_xy=[1.0]), "goal_xy"),
    "goal non-finite": (lambda d: d.update(goal_xy=[1.0, float("nan")]), "goal_xy"),
    "goal beyond the Earth": (lambda d: d.update(goal_xy=[1e308, 1.0]), "goal_xy"),
}


def test_poses_rounded_to_three_decimals_are_read_as_the_nearest_rotation(tmp_path):
    """A logger's 3-decimal rotation (max |R R^T - I| 5.6e-4 here) was refused as "not a rigid transform",
    with neither the residual nor the tolerance named."""
    rec = make_tiny_recording(tmp_path / "r")
    a = np.radians(37.0)
    R = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
    T = np.eye(4)
    T[:3, :3] = np.round(R, 3)
    T[:3, 3] = (0.1, 0.0, 0.0)
    edit_json(rec, lambda d: d["frames"][1].update(T_world_body=T.tolist()))
    got = open_recording(rec).frames[1].T_world_body
    assert np.abs(got[:3, :3] @ got[:3, :3].T - np.eye(3)).max() < 1e-12
    assert np.abs(got[:3, :3] - R).max() < 1e-3 and np.array_equal(got[:3, 3], T[:3, 3])
    # beyond what rounding gives: refused, naming the residual and the limit
    T[0, 0] = 0.9
    edit_json(rec, lambda d: d["frames"][1].update(T_world_body=T.tolist()))
    with pytest.raises(InputError, match=r"frames\[1\]\.T_world_body: not a rigid transform: the rotation is "
                                         r"off orthonormal by 1\.7e-01 \(up to 0\.002, as entries"):
        open_recording(rec)
    # a reflection: orthonormal, but left-handed (it was said to be "off orthonormal by 0.0e+00")
    edit_json(rec, lambda d: d["frames"][1].update(T_world_body=np.diag([1.0, 1.0, -1.0, 1.0]).tolist()))
    with pytest.raises(InputError, match=r"T_world_body: not a rigid transform: the rotation's determinant is -1, "
                                         r"not 1 \(a reflection"):
        open_recording(rec)


@pytest.mark.parametrize("case", sorted(BAD_CASES))
def test_bad_json_cases(tiny_recording, case):
    fn, fieldname = BAD_CASES[case]
    edit_json(tiny_recording, fn)
    with pytest.raises(InputError) as e:
        open_recording(tiny_recording)
    msg = str(e.value)
    assert "recording.json" in msg and fieldname in msg and "\n" not in msg


def _move_frame(k, dx):
    def fn(d):
        d["frames"][k]["T_world_body"][0][3] += dx
    return fn


@pytest.mark.parametrize("dx", [1e4, 1e6, -150.0])
def test_a_jump_of_more_than_100_m_between_frames_is_refused(tiny_recording, dx):
    """A pose 10 km or 1000 km off sized the maps by it (5 GB, or a MemoryError) and validated."""
    edit_json(tiny_recording, _move_frame(1, dx))
    with pytest.raises(InputError) as e:
        open_recording(tiny_recording)
    msg = str(e.value)
    assert "recording.json: frames[1].T_world_body: moves" in msg and "from frames[0]" in msg
    assert "100 m" in msg and "split the recording" in msg and "\n" not in msg


def test_a_step_under_100_m_between_frames_is_accepted(tiny_recording):
    edit_json(tiny_recording, _move_frame(2, 99.0))       # (frames 1 -> 2: 99.2 m; 0 -> 1: 0.2 m)
    assert open_recording(tiny_recording).frames[2].T_world_body[0, 3] == pytest.approx(99.4)


def test_not_json(tiny_recording):
    (tiny_recording / "recording.json").write_text("{not json")
    with pytest.raises(InputError, match="recording.json: not valid JSON"):
        open_recording(tiny_recording)


@pytest.mark.parametrize("where", ["frames[1].t", "camera.fx", "frames[0].T_world_body", "goal_xy"])
def test_an_integer_too_large_for_a_float_is_refused_naming_its_field(tiny_recording, where):
    """``10**400`` in recording.json was a traceback (OverflowError in math.isfinite) and exit 1."""
    big = 10 ** 400

    def put(d):
        if where == "frames[1].t":
            d["frames"][1]["t"] = big
        elif where == "camera.fx":
            d["camera"]["fx"] = big
        elif where == "goal_xy":
            d["goal_xy"] = [big, 0.0]
        else:
            d["frames"][0]["T_world_body"][0][3] = big
    edit_json(tiny_recording, put)
    with pytest.raises(InputError) as e:
        open_recording(tiny_recording)
    msg = str(e.value)
    assert f"recording.json: {where}: not finite: 1000" in msg and "(401 characters)" in msg, msg
    assert len(msg) < 200


def test_json_nested_too_deeply_is_refused(tiny_recording):
    """100,000 nested lists were a RecursionError traceback."""
    (tiny_recording / "recording.json").write_text("[" * 100000 + "]" * 100000)
    with pytest.raises(InputError, match=r"recording.json: not valid JSON: nested too deeply"):
        open_recording(tiny_recording)


def test_a_number_of_more_digits_than_python_reads_is_refused(tiny_recording):
    """5000 digits (Python's limit is 4300) in recording.json were a ValueError traceback."""
    p = tiny_recording / "recording.json"
    p.write_text(p.read_text().replace('"version": 1', '"version": ' + "1" * 5000, 1))
    with pytest.raises(InputError, match=r"recording.json: not valid JSON: a whole number of more than 4300 digits"):
        open_recording(tiny_recording)


def test_a_damaged_ground_truth_file_is_named_without_numpy_s_pickle_advice(tiny_recording):
    """A ground_truth.npz that is no zip was reported as 'pickled (object) data ... load it unsafely'."""
    p = tiny_recording / "ground_truth.npz"
    p.write_text("garbage")
    rec = open_recording(tiny_recording)
    with pytest.raises(InputError, match=r"ground_truth.npz: damaged or not an .npz file"):
        rec.load_ground_truth()
    np.savez(p, height=np.array([object()]), origin_xy=np.zeros(2), resolution_m=0.1)
    with pytest.raises(InputError, match=r"ground_truth.npz: holds Python objects") as e:
        rec.load_ground_truth()
    assert "unsafely" not in str(e.value) and "allow_pickle" not in str(e.value)
    # a zip whose members are no .npy files (np.load hands them over as bytes): named, not an AttributeError
    import zipfile
    with zipfile.ZipFile(p, "w") as z:
        for k in ("height", "origin_xy", "resolution_m"):
            z.writestr(k, b"hello")
    with pytest.raises(InputError, match=r"ground_truth.npz: height: damaged: not a NumPy array"):
        rec.load_ground_truth()


def test_a_json_with_a_byte_order_mark_opens(tiny_recording):
    p = tiny_recording / "recording.json"
    p.write_bytes(b"\xef\xbb\xbf" + p.read_bytes())     # what Windows editors write
    assert len(open_recording(tiny_recording)) == 3


def test_missing_folder_and_json(tmp_path):
    with pytest.raises(InputError, match="not found"):
        open_recording(tmp_path / "nowhere")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="recording.json: not found"):
        open_recording(tmp_path / "empty")
    (tmp_path / "notes.txt").write_text("x")     # a file typed for the folder (read as notes.txt/recording.json)
    with pytest.raises(InputError, match=r"notes\.txt: is a file, not a recording folder"):
        open_recording(tmp_path / "notes.txt")


def test_wrong_image_size(tiny_recording):
    import cv2
    cv2.imwrite(str(tiny_recording / "right" / "000001.png"), np.zeros((40, 64), np.uint8))
    with pytest.raises(InputError, match=r"000001.png: frames\[1\].right: image is 64x40"):
        open_recording(tiny_recording)


def test_unreadable_image(tiny_recording):
    (tiny_recording / "left" / "000002.png").write_bytes(b"this is not an image")
    with pytest.raises(InputError, match=r"000002.png: frames\[2\].left: not a readable image"):
        open_recording(tiny_recording)


def test_truncated_png_is_refused_before_any_work_and_when_used(tiny_recording):
    p = tiny_recording / "left" / "000000.png"
    good = p.read_bytes()
    rec = open_recording(tiny_recording)
    p.write_bytes(good[:60])  # header intact, pixels gone
    with pytest.raises(InputError, match=r"000000.png: frames\[0\].left: truncated image"):
        open_recording(tiny_recording)
    with pytest.raises(InputError, match=r"000000.png: frames\[0\].left: truncated"):
        rec.frames[0].load_pair()    # cut short after the recording was opened
    p.write_bytes(good + bytes(16))  # bytes after the end marker (padding, a trailer): a good image
    assert open_recording(tiny_recording).frames[0].load_pair()[0].shape == (48, 64)


def test_jpeg_cut_short_is_refused_even_with_a_thumbnail_end_marker_inside(tmp_path):
    import struct

    import cv2

    from pipeline.recording import _truncated, _truncated_bytes
    img = cv2.GaussianBlur(np.random.default_rng(0).integers(0, 255, (96, 128), dtype=np.uint8), (5, 5), 2)
    main = cv2.imencode(".jpg", img)[1].tobytes()
    thumb = cv2.imencode(".jpg", img[::4, ::4])[1].tobytes()           # ends with its own FF D9
    app1 = b"Exif\0\0II*\0" + bytes(8) + thumb
    jpg = main[:2] + b"\xff\xe1" + struct.pack(">H", len(app1) + 2) + app1 + main[2:]
    p = tmp_path / "a.jpg"
    for data, cut in ((jpg, False), (jpg + bytes(70_000), False), (jpg[:len(jpg) - 200], True),
                      (jpg[:len(app1) + 200], True)):
        p.write_bytes(data)
        assert _truncated(p) is cut and _truncated_bytes(data) is cut   # (opening, loading)
    png = cv2.imencode(".png", img)[1].tobytes()
    p = tmp_path / "a.png"
    for data, cut in ((png, False), (png + bytes(100), False), (png[:-1], True), (png[:len(png) // 2], True)):
        p.write_bytes(data)
        assert _truncated(p) is cut and _truncated_bytes(data) is cut   # (opening, loading)


def test_16_bit_image_refused(tiny_recording):
    import cv2
    cv2.imwrite(str(tiny_recording / "left" / "000001.png"), np.zeros((48, 64), np.uint16))
    with pytest.raises(InputError, match="8-bit"):
        open_recording(tiny_recording)


def test_unknown_keys_ignored(tiny_recording):
    edit_json(tiny_recording, lambda d: d.update(robot="rover-7", extra={"a": 1}))
    assert len(open_recording(tiny_recording)) == 3


def test_validate_cli(tiny_recording):
    ok = subprocess.run([sys.executable, "-m", "pipeline", "validate", str(tiny_recording)],
                        capture_output=True, text=True)
    assert ok.returncode == 0
    assert "3 frames" in ok.stdout and "64x48" in ok.stdout and "path driven 0.40 m" in ok.stdout
    # 64 px wide: the default search range does not fit, which run and the app refuse: said here too
    # (validate passed it without a word: QA)
    assert ok.stderr.strip() == (f"warning: {tiny_recording}: with the default stereo parameters, "
                                 "stereo.num_disparities: disparity range 128 px does not fit an image 64 px wide "
                                 "(run and the app refuse it so: give them --set)")
    edit_json(tiny_recording, lambda d: d.update(version=7))
    bad = subprocess.run([sys.executable, "-m", "pipeline", "validate", str(tiny_recording)],
                         capture_output=True, text=True)
    assert bad.returncode == 2
    assert bad.stderr.count("\n") == 1 and "version" in bad.stderr and "Traceback" not in bad.stderr


@pytest.mark.parametrize("goal", [(float("nan"), 1.0), (1e9, 0.0)])
def test_the_writer_refuses_a_goal_it_could_not_read_back(tmp_path, goal):
    """A NaN goal was written as NaN (not JSON) and refused only when the recording was opened."""
    from pipeline.recording import write_recording
    from pipeline.types import CameraModel
    with pytest.raises(InputError, match=r"recording.json: goal_xy"):
        write_recording(tmp_path / "r", camera=CameraModel(64, 48, 50.0, 50.0, 31.5, 23.5, 0.1),
                        T_body_camera=np.eye(4), frames=[], goal_xy=goal)
    assert not (tmp_path / "r").exists()


def test_the_writer_refuses_poses_the_reader_would_refuse(tmp_path):
    """An import of a drive with a 150 m gap between two frames wrote a recording validate then refused."""
    from pipeline.recording import write_recording
    from pipeline.types import CameraModel
    img = np.zeros((48, 64), np.uint8)
    T1 = np.eye(4)
    T1[0, 3] = 150.0
    with pytest.raises(InputError, match=r"frames\[1\]\.T_world_body.*150"):
        write_recording(tmp_path / "r", camera=CameraModel(64, 48, 50.0, 50.0, 31.5, 23.5, 0.1),
                        T_body_camera=np.eye(4), frames=[(0.0, img, img, np.eye(4)), (1.0, img, img, T1)])


def test_a_damaged_png_decodes_to_none_without_libpng_s_stderr_line_and_stderr_is_restored(tmp_path, capfd,
                                                                                          monkeypatch):
    import os

    import cv2

    import pipeline.recording as recording
    from test_cli import _damage_png_pixels
    good = tmp_path / "good.png"
    cv2.imwrite(str(good), np.arange(64 * 48, dtype=np.uint8).reshape(48, 64))
    bad = tmp_path / "bad.png"
    bad.write_bytes(good.read_bytes())
    _damage_png_pixels(bad)
    capfd.readouterr()
    assert recording.decode_image(bad.read_bytes()) is None
    assert recording.decode_image(good.read_bytes()).shape == (48, 64)
    os.write(2, b"after\n")                      # fd 2 is stderr again
    err = capfd.readouterr().err
    assert "libpng" not in err and err == "after\n", err

    # a decode that raises still restores fd 2, and what was written meanwhile (not libpng's) is passed on
    def boom(buf, flags):
        os.write(2, b"libpng error: dropped\nanother thread's line\n")
        raise RuntimeError("decoder crashed")
    monkeypatch.setattr(recording.cv2, "imdecode", boom)
    with pytest.raises(RuntimeError, match="decoder crashed"):
        recording.decode_image(good.read_bytes())
    os.write(2, b"after\n")
    assert capfd.readouterr().err == "another thread's line\nafter\n"


@pytest.mark.parametrize("ext", ["png-header", "png", "pgm", "bmp", "tiff"])
def test_a_damaged_image_decodes_to_none_without_opencv_s_own_log_lines(capfd, ext):
    """OpenCV's codecs logged "[ WARN:0@0.250] global grfmt_png.cpp:855 ...", "[ERROR:0@0.018] global
    loadsave.cpp:1412 imdecode_ ...: Unexpected end of input stream" (and a blank line) before the
    caller's one-line message."""
    import os

    import cv2

    import pipeline.recording as recording
    if ext == "png-header":
        data = b"\x89PNG\r\n\x1a\n truncated"          # a PNG signature and no IHDR chunk
    else:
        img = (np.arange(64 * 48) % 251).astype(np.uint8).reshape(48, 64)
        ok, buf = cv2.imencode("." + ext, img)
        data = buf.tobytes()[:len(buf) // 3]            # truncated
    capfd.readouterr()
    assert recording.decode_image(data) is None
    os.write(2, b"after\n")
    err = capfd.readouterr().err
    assert err == "after\n", err


def test_only_the_decoders_lines_are_held_back(tmp_path):
    import os

    import pipeline.recording as recording
    assert not recording._decoder_line(b"[ WARN:0@1.0] global persistence.cpp:1 something else\n")
    caught = tmp_path / "caught"
    caught.write_bytes(b"libpng error: IDAT\n[ERROR:0@0.018] global loadsave.cpp:1412 imdecode_ x\n\n"
                       b"another thread's line\n\nand its blank line above\n")
    out = tmp_path / "out"
    with open(caught, "rb") as tmp, open(out, "wb") as f:
        recording._pass_on(tmp, f.fileno())
    assert out.read_bytes() == b"another thread's line\n\nand its blank line above\n"
    os.remove(out)


def test_the_stderr_guard_of_a_decode_never_fails_a_good_image(tmp_path, monkeypatch):
    """No temporary file, or a stderr that cannot take the held-back lines: the image still decodes."""
    import os
    import tempfile

    import cv2

    import pipeline.recording as recording
    good = tmp_path / "good.png"
    cv2.imwrite(str(good), np.arange(64 * 48, dtype=np.uint8).reshape(48, 64))
    data = good.read_bytes()
    with monkeypatch.context() as m:
        m.setattr(tempfile, "TemporaryFile", lambda *a, **k: (_ for _ in ()).throw(OSError("no temp dir")))
        assert recording.decode_image(data).shape == (48, 64)
    real_imdecode, real_write = cv2.imdecode, os.write

    def noisy(buf, flags):       # a decoder warning, held back and then written to a broken stderr
        real_write(2, b"a decoder's warning\n")
        return real_imdecode(buf, flags)

    def broken(fd, b):
        if fd not in (0, 1, 2):
            raise BrokenPipeError(32, "Broken pipe")
        return real_write(fd, b)
    with monkeypatch.context() as m:
        m.setattr(recording.cv2, "imdecode", noisy)
        m.setattr(recording.os, "write", broken)
        assert recording.decode_image(data).shape == (48, 64)


def test_a_pair_of_an_8_bit_and_a_16_bit_image_is_refused_naming_the_right_image(tmp_path):
    import cv2

    from pipeline.params import Params
    from pipeline.stereo import disparity_files, pair_to_8bit
    img = np.random.default_rng(0).integers(0, 255, (48, 64)).astype(np.uint8)
    with pytest.raises(ValueError, match="8-bit and the right one 16-bit"):
        pair_to_8bit(img, img.astype(np.uint16) << 4)
    cv2.imwrite(str(tmp_path / "l.png"), img)
    cv2.imwrite(str(tmp_path / "r.png"), img.astype(np.uint16) << 4)
    with pytest.raises(InputError, match=r"r.png: the left image is 8-bit"):
        disparity_files(tmp_path / "l.png", tmp_path / "r.png", tmp_path / "d.npy", params=Params())


@pytest.mark.parametrize("bad", ["uint16", "size"])
def test_the_writer_refuses_images_the_reader_would_refuse(tmp_path, bad):
    """A 16-bit pair (or one of another size than the camera) was written, then refused by validate/run."""
    from pipeline.recording import write_recording
    from pipeline.types import CameraModel
    good = np.zeros((48, 64), np.uint8)
    img = np.zeros((48, 64), np.uint16) if bad == "uint16" else np.zeros((48, 65), np.uint8)
    cam = CameraModel(64, 48, 50.0, 50.0, 31.5, 23.5, 0.1)
    with pytest.raises(InputError, match=r"right/000001.png: frames\[1\]\.right"):
        write_recording(tmp_path / "r", camera=cam, T_body_camera=np.eye(4),
                        frames=[(0.0, good, good, np.eye(4)), (1.0, good, img, np.eye(4))])
    # what it does write opens: grey and RGB uint8 of the camera's size
    rgb = np.zeros((48, 64, 3), np.uint8)
    write_recording(tmp_path / "ok", camera=cam, T_body_camera=np.eye(4),
                    frames=[(0.0, good, good, np.eye(4)), (1.0, rgb, rgb, np.eye(4))])
    assert len(open_recording(tmp_path / "ok")) == 2


def test_an_explore_output_folder_opens_as_the_recording_it_holds(tmp_path):
    """`pipeline explore --out DIR` writes DIR/recording/ (CONTRACTS.md); the app opened DIR, validate and
    run said "DIR/recording.json: not found"."""
    from pipeline.recording import CameraModel, write_recording
    img = np.zeros((48, 64), np.uint8)
    write_recording(tmp_path / "run" / "recording", camera=CameraModel(64, 48, 50.0, 50.0, 31.5, 23.5, 0.1),
                    T_body_camera=np.eye(4), frames=[(0.0, img, img, np.eye(4))])
    rec = open_recording(tmp_path / "run")
    assert rec.root == tmp_path / "run" / "recording" and len(rec) == 1
    with pytest.raises(InputError, match="recording.json: not found"):
        open_recording(tmp_path)                 # two levels up: not a recording


def test_a_recording_written_over_a_longer_one_leaves_none_of_its_frames_or_its_truth(tmp_path):
    """Re-importing 1 frame over 3 kept 3 images per side; a ground truth of the earlier world stayed."""
    from pipeline.recording import CameraModel, write_recording
    cam = CameraModel(64, 48, 50.0, 50.0, 31.5, 23.5, 0.1)
    img = np.zeros((48, 64), np.uint8)
    out = tmp_path / "rec"
    truth = {"height": np.zeros((2, 2), np.float32)}
    write_recording(out, camera=cam, T_body_camera=np.eye(4), frames=[(float(k), img, img, np.eye(4)) for k in range(3)],
                    ground_truth=truth)
    (out / "left" / "notes.txt").write_text("mine")          # not the writer's: kept
    write_recording(out, camera=cam, T_body_camera=np.eye(4), frames=[(0.0, img, img, np.eye(4))])
    assert sorted(p.name for p in (out / "left").iterdir()) == ["000000.png", "notes.txt"]
    assert [p.name for p in (out / "right").iterdir()] == ["000000.png"]
    assert not (out / "ground_truth.npz").exists()
    assert len(open_recording(out)) == 1


def _tree(folder):
    """{relative path: bytes} of every file under ``folder``."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_a_write_that_fails_partway_leaves_the_earlier_recording_as_it_was(tmp_path):
    """An import into an existing recording folder that met a bad pair at frame 2 had already overwritten
    frames 0 and 1 with the new images: the old recording.json then described a mix of two drives."""
    from pipeline.recording import CameraModel, write_recording
    cam = CameraModel(64, 48, 50.0, 50.0, 31.5, 23.5, 0.1)
    out = tmp_path / "rec"
    old = [(float(k), np.full((48, 64), 10 + k, np.uint8), np.full((48, 64), 20 + k, np.uint8), np.eye(4))
           for k in range(3)]
    write_recording(out, camera=cam, T_body_camera=np.eye(4), frames=old, ground_truth={"height": np.zeros((2, 2))})
    before = _tree(out)

    def new_frames():
        for k in range(2):
            yield float(k), np.full((48, 64), 200, np.uint8), np.full((48, 64), 201, np.uint8), np.eye(4)
        raise InputError("src/left/b2.png", None, "not a readable image")

    with pytest.raises(InputError, match="b2.png"):
        write_recording(out, camera=cam, T_body_camera=np.eye(4), frames=new_frames())
    assert _tree(out) == before                      # every file as it was, and nothing added (no hidden folder)
    assert [p.name for p in out.iterdir() if p.name.startswith(".")] == []
    rec = open_recording(out)
    assert len(rec) == 3 and int(rec.frames[1].load_pair()[0].max()) == 11

    # a write refused by its own checks at frame 1 (an image of another size) likewise
    bad = [old[0], (1.0, np.zeros((24, 32), np.uint8), np.zeros((24, 32), np.uint8), np.eye(4))]
    with pytest.raises(InputError, match=r"rec/left/000001.png: frames\[1\].left: image of shape"):
        write_recording(out, camera=cam, T_body_camera=np.eye(4), frames=bad)
    assert _tree(out) == before


def test_a_write_that_fails_into_a_new_folder_leaves_no_folder(tmp_path):
    """The folders a failed write made (here two levels) are removed again; the parent it found is kept."""
    from pipeline.recording import CameraModel, write_recording
    cam = CameraModel(64, 48, 50.0, 50.0, 31.5, 23.5, 0.1)
    img = np.zeros((48, 64), np.uint8)

    def frames():
        yield 0.0, img, img, np.eye(4)
        raise KeyboardInterrupt          # e.g. Ctrl-C during an import

    with pytest.raises(KeyboardInterrupt):
        write_recording(tmp_path / "a" / "b" / "rec", camera=cam, T_body_camera=np.eye(4), frames=frames())
    assert list(tmp_path.iterdir()) == []


def test_a_write_error_names_the_recording_s_file_not_the_staging_folder(tmp_path, monkeypatch):
    """A full disk while writing frame 0's left image names rec/left/000000.png."""
    import errno
    from pathlib import Path

    from pipeline.recording import CameraModel, write_recording
    real = Path.write_bytes

    def full(self, data):
        if self.name == "000000.png" and self.parent.name == "left":
            raise OSError(errno.ENOSPC, "No space left on device", str(self))
        return real(self, data)

    monkeypatch.setattr(Path, "write_bytes", full)
    img = np.zeros((48, 64), np.uint8)
    with pytest.raises(InputError) as e:
        write_recording(tmp_path / "rec", camera=CameraModel(64, 48, 50.0, 50.0, 31.5, 23.5, 0.1),
                        T_body_camera=np.eye(4), frames=[(0.0, img, img, np.eye(4))])
    assert str(e.value) == f"{tmp_path / 'rec' / 'left' / '000000.png'}: cannot write: No space left on device"
    assert not (tmp_path / "rec").exists()


def test_a_write_whose_move_into_place_fails_leaves_no_mixed_recording(tmp_path, monkeypatch):
    """The moves into place overwrote the old images while the old recording.json stayed: a failure among
    them left old poses over new images (and the hidden folder)."""
    import os

    from pipeline.recording import CameraModel, write_recording
    cam = CameraModel(64, 48, 50.0, 50.0, 31.5, 23.5, 0.1)
    out = tmp_path / "rec"

    def frames(v):
        return [(float(k), np.full((48, 64), v, np.uint8), np.full((48, 64), v, np.uint8), np.eye(4))
                for k in range(3)]

    write_recording(out, camera=cam, T_body_camera=np.eye(4), frames=frames(10))
    # something in the way inside right/: found before anything moves, the old recording stays whole
    (out / "right" / "000001.png").unlink()
    (out / "right" / "000001.png").mkdir()
    before = _tree(out)
    with pytest.raises(InputError, match=r"rec/right/000001.png: cannot write: a folder of that name is in the way"):
        write_recording(out, camera=cam, T_body_camera=np.eye(4), frames=frames(200))
    assert _tree(out) == before and not list(out.glob(".writing-*"))
    (out / "right" / "000001.png").rmdir()
    write_recording(out, camera=cam, T_body_camera=np.eye(4), frames=frames(10))
    # a move that fails half way (a full disk): no recording.json, so no reader takes the mix for a recording
    real, calls = os.replace, []

    def failing(src, dst):
        calls.append(dst)
        if len(calls) == 3:
            raise OSError(28, "No space left on device")
        return real(src, dst)

    monkeypatch.setattr(os, "replace", failing)
    with pytest.raises(InputError, match=r"rec/recording.json: moving the new recording into place failed \(No space "
                                         r"left on device\): the folder holds no recording now"):
        write_recording(out, camera=cam, T_body_camera=np.eye(4), frames=frames(200))
    monkeypatch.setattr(os, "replace", real)
    assert not list(out.glob(".writing-*"))
    with pytest.raises(InputError, match="recording.json: not found"):
        open_recording(out)


def test_a_staging_folder_a_killed_writer_left_is_removed_by_the_next_write(tmp_path):
    """A killed import (SIGKILL) left .writing-* inside the recording folder for good; one in use stays."""
    import os
    import time

    from pipeline.recording import CameraModel, write_recording
    cam = CameraModel(64, 48, 50.0, 50.0, 31.5, 23.5, 0.1)
    img = np.zeros((48, 64), np.uint8)
    out = tmp_path / "rec"
    write_recording(out, camera=cam, T_body_camera=np.eye(4), frames=[(0.0, img, img, np.eye(4))])
    old, live = out / ".writing-old", out / ".writing-live"
    for st in (old, live):
        (st / "left").mkdir(parents=True)
        (st / "left" / "000000.png").write_bytes(b"x")
    two_hours_ago = time.time() - 7200
    for p in (old, old / "left"):
        os.utime(p, (two_hours_ago, two_hours_ago))
    write_recording(out, camera=cam, T_body_camera=np.eye(4), frames=[(0.0, img, img, np.eye(4))])
    assert not old.exists() and live.exists()


# ----------------------------------------------------------- a mount or poses no ground robot has
def _mount(doc, T):
    doc["T_body_camera"] = np.asarray(T, dtype=float).tolist()


def _tilt_about_x(deg, x=0.0):
    T = np.eye(4)
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    T[1:3, 1:3] = [[c, -s], [s, c]]
    T[0, 3] = x
    return T


def test_the_default_kind_of_mount_and_level_poses_give_no_geometry_warning(tiny_recording):
    assert open_recording(tiny_recording).geometry_warnings() == []


def test_a_principal_point_off_the_middle_of_the_image_is_warned_of(tiny_recording):
    """A calibration of another image size (a full-resolution one on half-size images puts cx, cy in the
    corner) or a mistyped cx maps every point along wrong rays with no other sign (QA: cx = 700 on a
    640 px image let a plan pass 0.12 m from a rock).  The middle 80 % of the image passes."""
    edit_json(tiny_recording, lambda d: d["camera"].update(cx=70.0))            # a 64 px wide image
    (w,) = open_recording(tiny_recording).geometry_warnings()
    assert w.startswith(f"{tiny_recording / 'recording.json'}: camera.cx = 70 px puts the principal point "
                        "outside the middle 80 % of the 64x48 px image")
    edit_json(tiny_recording, lambda d: d["camera"].update(cx=63.5, cy=47.5))
    (w,) = open_recording(tiny_recording).geometry_warnings()
    assert "camera.cx = 63.5 px and camera.cy = 47.5 px put the principal point" in w
    edit_json(tiny_recording, lambda d: d["camera"].update(cx=0.1 * 64, cy=0.9 * 48))   # the span's edges
    assert open_recording(tiny_recording).geometry_warnings() == []


def test_an_identity_camera_mount_is_warned_of_as_a_camera_looking_up(tiny_recording):
    """The identity takes the optical z (forward) for the body's up: the ground in the images would be
    mapped in the air (a field demo run so put its map 1.1-6.5 m above the flat ground)."""
    up = np.eye(4)
    up[2, 3] = 0.5
    edit_json(tiny_recording, lambda d: _mount(d, up))
    (w,) = open_recording(tiny_recording).geometry_warnings()
    assert w.startswith(f"{tiny_recording / 'recording.json'}: T_body_camera points the camera's optical axis "
                        "90 deg above the horizontal, and no pixel's ray reaches the ground")
    assert "(x right, y down, z forward)" in w


@pytest.mark.parametrize("pitch_up_deg, warned", [(20.0, False), (30.0, True)])
def test_a_camera_pitched_up_is_warned_of_only_when_its_lowest_rays_miss_the_ground(tiny_recording, pitch_up_deg,
                                                                                      warned):
    """The tiny recording's camera sees 25.2 deg below its axis (atan(23.5 / 50)): pitched 20 deg up its
    lowest rays still descend 5.2 deg and meet the ground; pitched 30 deg up none does."""
    from pipeline.types import camera_mount
    edit_json(tiny_recording, lambda d: _mount(d, camera_mount(0.5, -pitch_up_deg)))
    ws = open_recording(tiny_recording).geometry_warnings()
    assert len(ws) == int(warned)
    if warned:
        assert "optical axis 30 deg above the horizontal" in ws[0]


def test_a_camera_on_or_below_the_ground_plane_is_warned_of(tiny_recording):
    from pipeline.types import camera_mount
    T = camera_mount(0.5, 20.0)
    T[2, 3] = 0.0
    edit_json(tiny_recording, lambda d: _mount(d, T))
    (w,) = open_recording(tiny_recording).geometry_warnings()
    assert "T_body_camera puts the camera at body z = 0 m, not above the ground under the robot" in w
    # the literal identity: on the ground and looking up, both said (only the height was: review)
    edit_json(tiny_recording, lambda d: _mount(d, np.eye(4)))
    ws = open_recording(tiny_recording).geometry_warnings()
    assert len(ws) == 2 and "body z = 0 m" in ws[0] and "optical axis 90 deg above the horizontal" in ws[1]


@pytest.mark.parametrize("tilt_deg, warned", [(45.0, False), (59.0, False), (61.0, True), (90.0, True),
                                              (180.0, True)])
def test_poses_tilting_the_body_beyond_60_deg_are_warned_of(tiny_recording, tilt_deg, warned):
    """An optical frame's pose given as the body's tilts it 90 deg (its z is the view direction)."""
    def tilt(d):
        d["frames"][1]["T_world_body"] = _tilt_about_x(tilt_deg, 0.2).tolist()
    edit_json(tiny_recording, tilt)
    ws = open_recording(tiny_recording).geometry_warnings()
    assert len(ws) == int(warned)
    if warned:
        assert ws[0].startswith(f"{tiny_recording / 'recording.json'}: frames[1].T_world_body tilts the body's "
                                f"z axis {tilt_deg:.0f} deg from the world's up (1 of 3 frames beyond 60 deg")


def test_validate_and_run_print_the_geometry_warning_and_succeed(tiny_recording, tmp_path):
    up = np.eye(4)
    up[2, 3] = 0.5
    edit_json(tiny_recording, lambda d: _mount(d, up))
    for cmd in (["validate", str(tiny_recording)],
                ["run", str(tiny_recording), "--out", str(tmp_path / "out"), "--quiet",
                 "--set", "stereo.num_disparities=16", "--set", "stereo.block_size=5"]):
        r = subprocess.run([sys.executable, "-m", "pipeline", *cmd], capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
        assert (f"warning: {tiny_recording / 'recording.json'}: T_body_camera points the camera's optical axis "
                "90 deg above the horizontal") in r.stderr, (cmd, r.stderr)
