"""Command-line contract: exit status 2 and one line naming the field for a user's mistake."""

import os
import subprocess
import sys

import numpy as np
import pytest


def _run(*args):
    return subprocess.run([sys.executable, "-m", "pipeline", *args], capture_output=True, text=True)


def test_bad_set_value_exits_2(tiny_recording, tmp_path):
    r = _run("run", str(tiny_recording), "--out", str(tmp_path / "o"), "--set", "terrain.h_max_m=-1")
    assert r.returncode == 2
    assert "terrain.h_max_m" in r.stderr and "Traceback" not in r.stderr
    assert r.stderr.strip().count("\n") == 0


def test_set_takes_several_pairs_or_repeats(tmp_path):
    """CONTRACTS.md writes [--set section.key=value ...]: one --set with two pairs was refused."""
    for args in (["--set", "terrain.h_max_m=0.15", "terrain.max_step_m=0.1"],
                 ["--set", "terrain.h_max_m=0.15", "--set", "terrain.max_step_m=0.1"]):
        r = _run("config", *args)
        assert r.returncode == 0, r.stderr
        assert "h_max_m = 0.15" in r.stdout and "max_step_m = 0.1" in r.stdout
    r = _run("config", "--set", "terrain.h_max_m=0.15", "stray")      # a word without "=" ends the pairs
    assert r.returncode == 2 and "unrecognized arguments: stray" in r.stderr


def test_a_positional_argument_after_set_pairs_stays_positional(tiny_recording, tmp_path):
    """With nargs="+" --set took the recording for a pair: "the following arguments are required: recording"
    (review)."""
    r = _run("run", "--set", "stereo.num_disparities=16", "terrain.h_max_m=0.15", str(tiny_recording),
             "--out", str(tmp_path / "o"), "--quiet")
    assert r.returncode == 0, r.stderr
    from pipeline.errors import expand_set_pairs
    assert expand_set_pairs(["run", "--set", "a.b=1", "c.d=2", "rec", "--", "--set", "x", "e.f=3"]) == \
        ["run", "--set", "a.b=1", "--set", "c.d=2", "rec", "--", "--set", "x", "e.f=3"]
    # a positional word holding "=" that is no section.key=value pair ends them too
    assert expand_set_pairs(["run", "--set", "a.b=1", "runs/speed=2"]) == ["run", "--set", "a.b=1", "runs/speed=2"]
    # --set=a.b=1 c.d=2, and argparse's abbreviation --se, take more pairs alike (review)
    assert expand_set_pairs(["run", "--set=a.b=1", "c.d=2", "rec"]) == ["run", "--set=a.b=1", "--set", "c.d=2", "rec"]
    for args in (["--se", "terrain.h_max_m=0.15", "terrain.max_step_m=0.1"],
                 ["--set=terrain.h_max_m=0.15", "terrain.max_step_m=0.1"]):
        r = _run("config", *args)
        assert r.returncode == 0 and "h_max_m = 0.15" in r.stdout and "max_step_m = 0.1" in r.stdout, r.stderr


def test_bad_config_file_exits_2(tiny_recording, tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[terrain]\ncell_size_m = 0.33\n")
    r = _run("run", str(tiny_recording), "--out", str(tmp_path / "o"), "--config", str(cfg))
    assert r.returncode == 2 and "terrain.cell_size_m" in r.stderr and "c.toml" in r.stderr


def test_missing_recording_exits_2(tmp_path):
    r = _run("run", str(tmp_path / "missing"), "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and "missing" in r.stderr and "Traceback" not in r.stderr


def test_bad_frame_slice_exits_2(tiny_recording, tmp_path):
    r = _run("run", str(tiny_recording), "--out", str(tmp_path / "o"), "--frames", "a:b")
    assert r.returncode == 2 and "--frames" in r.stderr
    r = _run("run", str(tiny_recording), "--out", str(tmp_path / "o"), "--frames", "5:9")
    assert r.returncode == 2 and "selects no frame" in r.stderr


@pytest.mark.parametrize("frames, expected", [("-2:", [1, 2]), ("-3:-1", [0, 1]), ("-1", [2])])
def test_a_negative_frame_slice_is_taken_as_the_value_of_frames(tiny_recording, tmp_path, frames, expected):
    """``--frames -3:`` was refused by argparse ("expected one argument"): only ``--frames=-3:`` worked."""
    import json
    out = tmp_path / "o"
    r = _run("run", str(tiny_recording), "--out", str(out), "--frames", frames, "--goal", "-2e-3", "0",
             "--quiet", "--set", "stereo.num_disparities=16")
    assert r.returncode == 0, r.stderr
    assert json.loads((out / "timings.json").read_text())["frames"] == expected
    assert json.loads((out / "plan.json").read_text())["goal"] == [-0.002, 0.0]     # (-2e-3 was refused too)


def test_unknown_command_exits_2():
    r = _run("fly")
    assert r.returncode == 2


def test_import_help_lists_the_importer_options():
    r = _run("import", "--help")
    assert r.returncode == 0
    for opt in ("--left-topic", "--calib", "--camera-height", "--max-fps", "--min-distance-m"):
        assert opt in r.stdout


def test_config_prints_commented_toml_that_loads_back(tmp_path):
    r = _run("config", "--set", "terrain.h_max_m=0.25")
    assert r.returncode == 0 and "# tallest obstacle" in r.stdout and "h_max_m = 0.25" in r.stdout
    f = tmp_path / "c.toml"
    f.write_text(r.stdout)
    again = _run("config", "--config", str(f))
    assert again.returncode == 0 and again.stdout == r.stdout
    bad = _run("config", "--set", "terrain.nope=1")
    assert bad.returncode == 2 and "terrain.nope" in bad.stderr


def _one_line_2(r, *needles):
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr and r.stderr.strip().count("\n") == 0, r.stderr
    for n in needles:
        assert n in r.stderr, (n, r.stderr)


def test_frame_slices_that_select_nothing_sensible_exit_2(tiny_recording, tmp_path):
    out = str(tmp_path / "o")
    _one_line_2(_run("run", str(tiny_recording), "--out", out, "--frames", "0:3:0"), "--frames", "STEP")
    _one_line_2(_run("run", str(tiny_recording), "--out", out, "--frames", "::-1"), "--frames", "STEP")
    _one_line_2(_run("run", str(tiny_recording), "--out", out, "--frames", ""), "--frames")


def test_bad_arguments_are_one_line_before_any_work(tiny_recording, tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("x")
    _one_line_2(_run("run", str(tiny_recording), "--out", str(tmp_path / "o"), "--goal", "nan", "0"), "--goal")
    assert not (tmp_path / "o").exists()          # refused before anything was written
    _one_line_2(_run("run", str(tiny_recording), "--out", str(afile)), "--out", "not a folder")
    _one_line_2(_run("make-recording", "field", "--out", str(tmp_path / "m"), "--seed", "-1"), "--seed")
    _one_line_2(_run("make-recording", "field", "--out", str(tmp_path / "m"), "--frames", "0"), "--frames")
    assert not (tmp_path / "m").exists()          # refused before the folder was made
    _one_line_2(_run("make-recording", "field", "--out", str(afile), "--frames", "1"), "--out")
    _one_line_2(_run("explore", "field", "--goal", "2", "0", "--out", str(afile)), "--out")
    _one_line_2(_run("disparity", "L", "R"), "--out")
    _one_line_2(_run("config", "--bogus"), "--bogus")


@pytest.mark.parametrize("goal", [("1e308", "1"), ("0", "2e8")])
def test_a_goal_beyond_the_earth_is_refused_before_any_work(tiny_recording, tmp_path, goal):
    """A goal of 1e308 m overflowed the planner's cell indices (a traceback after the maps were written);
    explore printed RuntimeWarnings before its error."""
    out = tmp_path / "o"
    _one_line_2(_run("run", str(tiny_recording), "--out", str(out), "--goal", *goal), "--goal", "1e+08 m")
    assert not out.exists()
    _one_line_2(_run("explore", "field", "--goal", *goal, "--out", str(out)), "--goal", "1e+08 m")
    assert not out.exists()


def test_a_bad_value_in_the_config_file_is_blamed_on_the_file_even_with_set(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[terrain]\nh_max_m = -1.0\n")
    _one_line_2(_run("config", "--config", str(cfg), "--set", "terrain.max_slope_deg=10"),
                "c.toml", "terrain.h_max_m")
    # two keys checked together: --set may complete the file (0.3 m cells on a 0.15 m map)
    cfg.write_text("[elevation]\nresolution_m = 0.15\n")
    r = _run("config", "--config", str(cfg), "--set", "terrain.cell_size_m=0.3")
    assert r.returncode == 0 and "cell_size_m = 0.3" in r.stdout, r.stderr


def test_a_rerun_without_a_goal_leaves_no_old_plan(tiny_recording, tmp_path):
    out = tmp_path / "o"
    small = ("--quiet", "--set", "stereo.num_disparities=16")     # (the tiny images are 64 px wide)
    r = _run("run", str(tiny_recording), "--out", str(out), "--goal", "1.0", "0.0", *small)
    assert r.returncode == 0 and (out / "plan.json").is_file()
    import json
    doc = json.loads((tiny_recording / "recording.json").read_text())
    doc.pop("goal_xy", None)
    (tiny_recording / "recording.json").write_text(json.dumps(doc))
    r = _run("run", str(tiny_recording), "--out", str(out), *small)
    assert r.returncode == 0 and (out / "elevation.npz").is_file() and not (out / "plan.json").exists()


@pytest.mark.parametrize("name", ["elevation.npz", "chessboard.npz", "plan.json", "timings.json"])
def test_run_refuses_a_folder_where_an_output_file_goes(tiny_recording, tmp_path, name):
    """A folder named elevation.npz (plan.json, ...) in --out was an IsADirectoryError traceback after the work."""
    out = tmp_path / "o"
    (out / name).mkdir(parents=True)
    r = _run("run", str(tiny_recording), "--out", str(out), "--goal", "1", "0", "--quiet",
             "--set", "stereo.num_disparities=16")
    _one_line_2(r, str(out / name), "cannot write")
    assert not (out / "timings.json").is_file()


def test_make_recording_and_explore_refuse_outputs_in_the_way(tmp_path):
    mr = tmp_path / "mr"
    mr.mkdir()
    (mr / "left").write_text("")           # a file where the left/ folder goes: was FileExistsError
    _one_line_2(_run("make-recording", "field", "--out", str(mr), "--frames", "1", "--quiet"),
                str(mr / "left"), "cannot write")
    ex = tmp_path / "ex"
    (ex / "summary.json").mkdir(parents=True)      # was IsADirectoryError after the whole run
    _one_line_2(_run("explore", "field", "--goal", "1", "0", "--out", str(ex), "--quiet"),
                str(ex / "summary.json"), "cannot write")
    assert not (ex / "recording").exists()          # refused before the run
    f = tmp_path / "a_file"
    f.write_text("")                                # --out under a file: refused before the run too
    _one_line_2(_run("explore", "field", "--goal", "1", "0", "--out", str(f / "sub"), "--quiet"),
                str(f), "cannot")


def test_a_write_that_fails_is_an_input_error_naming_the_file(tmp_path):
    from pipeline.errors import InputError, writing
    p = tmp_path / "plan.json"
    p.mkdir()
    with pytest.raises(InputError) as e:
        with writing(p):
            p.write_text("{}")
    assert str(e.value) == f"{p}: cannot write: Is a directory"


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() == 0, reason="root writes into read-only folders")
def test_run_into_a_read_only_folder_is_one_line(tiny_recording, tmp_path):
    out = tmp_path / "ro"
    out.mkdir()
    out.chmod(0o555)
    try:
        _one_line_2(_run("run", str(tiny_recording), "--out", str(out), "--quiet"), str(out), "cannot write")
    finally:
        out.chmod(0o755)


def test_app_refuses_a_port_out_of_range():
    r = subprocess.run([sys.executable, "-m", "app", "--port", "99999"], capture_output=True, text=True, timeout=60)
    _one_line_2(r, "--port", "65535")


def test_app_refuses_a_port_asked_for_that_is_taken(tiny_recording):
    """It served on the next port instead, so a program that started it with --port N reached another server."""
    import socket
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        r = subprocess.run([sys.executable, "-m", "app", str(tiny_recording), "--port", str(port),
                            "--set", "stereo.num_disparities=16"], capture_output=True, text=True, timeout=120)
    _one_line_2(r, "--port", f"{port} is taken")


def test_app_names_the_demos_when_a_recording_is_not_found():
    r = subprocess.run([sys.executable, "-m", "app", "nosuchdemo", "--port", "8799"], capture_output=True, text=True,
                       timeout=60)
    _one_line_2(r, "nosuchdemo: recording folder not found", "field", "kerb")


def test_app_refuses_a_search_range_its_recording_cannot_take_before_serving(tmp_path):
    from pipeline.recording import CameraModel, write_recording
    img = np.zeros((48, 64), np.uint8)
    rec = write_recording(tmp_path / "narrow", camera=CameraModel(64, 48, 50.0, 50.0, 31.5, 23.5, 0.1),
                          T_body_camera=np.eye(4), frames=[(0.0, img, img, np.eye(4))])
    r = subprocess.run([sys.executable, "-m", "app", str(rec), "--port", "8798", "--set", "stereo.num_disparities=64"],
                       capture_output=True, text=True, timeout=60)
    _one_line_2(r, "recording.json: camera.width", "64 px wide")
    assert "viser" not in r.stdout.lower() and not r.stdout.strip(), r.stdout      # nothing was served


@pytest.mark.parametrize("value, says", [("0", "0.25 .. 4"), ("nan", "0.25 .. 4"), ("fast", "expected a number")])
def test_app_refuses_a_pixel_ratio_it_cannot_ask_for(value, says):
    r = subprocess.run([sys.executable, "-m", "app", "--pixel-ratio", value], capture_output=True, text=True,
                       timeout=60)
    _one_line_2(r, "--pixel-ratio", says)


def test_the_app_url_asks_for_the_pixel_ratio():
    from app.core import App
    from app_helpers import free_port
    a = App(None, port=free_port(), pixel_ratio=0.75, prefetch=False, verbose=False)
    try:
        assert a.url == f"http://127.0.0.1:{a.server.get_port()}/?fixedDpr=0.75"
    finally:
        a.stop()
    with pytest.raises(ValueError, match="pixel_ratio"):    # refused before any server or thread starts
        App(None, port=free_port(), pixel_ratio=-1.0, verbose=False)


def test_the_app_url_of_an_ipv6_host_has_brackets():
    """``--host ::1`` printed ``http://::1:8080``, which no browser opens."""
    from app.core import App
    from app_helpers import free_port
    from pipeline.errors import InputError
    try:
        a = App(None, host="::1", port=free_port(), prefetch=False, verbose=False)
    except InputError as e:
        pytest.skip(f"no IPv6 loopback here: {e}")
    try:
        assert a.url == f"http://[::1]:{a.server.get_port()}"
    finally:
        a.stop()


@pytest.mark.parametrize("host", ["999.999.1.1", "192.0.2.1"])
def test_app_refuses_a_host_it_cannot_serve_on(tiny_recording, host):
    """An unresolvable host, or an address not of this machine (192.0.2.1 is documentation-only), printed
    nothing and hung forever (viser's server thread retried port after port and never started)."""
    r = subprocess.run([sys.executable, "-m", "app", str(tiny_recording), "--host", host, "--port", "18126"],
                       capture_output=True, text=True, timeout=60)
    _one_line_2(r, "--host", host)


@pytest.mark.parametrize("script, args, names", [
    ("bench_explore.py", ["--set", "explore.comfort_m=-1"], "explore.comfort_m"),
    ("bench_explore.py", ["--scenarios", "nosuch"], "nosuch"),
    ("bench_explore.py", ["--start-yaw", "behind"], "--start-yaw"),
    ("bench_elevation_accuracy.py", ["--set", "elevation.carve_reach_cells=0"], "elevation.carve_reach_cells"),
    ("bench_elevation_accuracy.py", ["--demos", "nosuch"], "nosuch"),
    ("bench_explore.py", ["--first-seed", "-5"], "--first-seed"),
    ("bench_explore.py", ["--camera-scale", "0"], "--camera-scale"),
    ("bench_elevation_accuracy.py", ["--frames", "0"], "--frames"),
    ("bench_app.py", ["--rounds", "0"], "--rounds"),
    ("bench_app.py", ["--viewport", "12x"], "--viewport"),
    ("bench_app.py", ["--fps", "0"], "--fps"),
    ("bench_analysis.py", ["--frames", "99999"], "--frames"),
    ("bench_analysis.py", ["--repeats", "0"], "--repeats"),
    ("make_long_drive.py", ["unwritten_drive", "--frames", "1"], "--frames"),
    ("make_long_drive.py", ["unwritten_drive", "--length", "0"], "--length"),
])
def test_benchmark_scripts_refuse_bad_input_in_one_line(script, args, names):
    """The benchmark scripts are commands too: a bad option is one line naming it, exit status 2."""
    from pathlib import Path
    path = Path(__file__).resolve().parent.parent / "scripts" / script
    r = subprocess.run([sys.executable, str(path), *args], capture_output=True, text=True, timeout=120)
    _one_line_2(r, names)


def _damage_png_pixels(path):
    """Rewrite a PNG with its chunks intact (lengths, CRCs) but its compressed pixel data damaged."""
    import struct
    import zlib
    data = bytearray(path.read_bytes())
    pos = 8
    while pos < len(data):
        n = struct.unpack(">I", data[pos:pos + 4])[0]
        kind = bytes(data[pos + 4:pos + 8])
        if kind == b"IDAT":
            body = data[pos + 8:pos + 8 + n]
            for i in range(2, len(body) - 4, 7):      # past the zlib header: scramble the deflate stream
                body[i] ^= 0x5A
            data[pos + 8:pos + 8 + n] = body
            data[pos + 8 + n:pos + 12 + n] = struct.pack(">I", zlib.crc32(kind + bytes(body)) & 0xFFFFFFFF)
        pos += 12 + n
    path.write_bytes(bytes(data))


def test_validate_decodes_every_image(tiny_recording):
    ok = subprocess.run([sys.executable, "-m", "pipeline", "validate", str(tiny_recording)],
                        capture_output=True, text=True, timeout=120)
    assert ok.returncode == 0, ok.stderr
    bad = sorted((tiny_recording / "right").iterdir())[1]
    _damage_png_pixels(bad)
    r = subprocess.run([sys.executable, "-m", "pipeline", "validate", str(tiny_recording)],
                       capture_output=True, text=True, timeout=120)
    _one_line_2(r, str(bad), "frames[1].right")        # libpng's own "libpng error: ..." line held back
    # the disparity command decodes its images alike
    out = tiny_recording.parent / "d.npy"
    left = sorted((tiny_recording / "left").iterdir())[1]
    _one_line_2(_run("disparity", str(bad), str(left), "--out", str(out)), str(bad), "damaged")
    # run refuses it too, in one line, writing nothing (that it does so before any work is the next test's)
    r = _run("run", str(tiny_recording), "--out", str(tiny_recording.parent / "out"), "--quiet", "--set",
             "stereo.num_disparities=16")            # (the tiny images are 64 px wide)
    _one_line_2(r, str(bad), "frames[1].right")
    assert not (tiny_recording.parent / "out").exists()


def test_run_decodes_every_frame_used_before_it_processes_one(tiny_recording, tmp_path, monkeypatch):
    from pipeline.errors import InputError
    from pipeline.session import Session, run_recording
    bad = sorted((tiny_recording / "left").iterdir())[-1]          # the last frame's
    _damage_png_pixels(bad)
    from pipeline.params import Params
    small = Params.load(overrides=["stereo.num_disparities=16"])       # (the tiny images are 64 px wide)
    fused = []
    real = Session.process
    monkeypatch.setattr(Session, "process", lambda self, k: (fused.append(k), real(self, k)))
    with pytest.raises(InputError, match=r"frames\[2\]\.left"):
        run_recording(tiny_recording, tmp_path / "out", params=small, progress=False)
    assert fused == [] and not (tmp_path / "out").exists()
    run_recording(tiny_recording, tmp_path / "out", params=small, frames=slice(0, 2), progress=False)
    assert fused and (tmp_path / "out" / "elevation.npz").is_file()       # (the frames used are sound)



@pytest.mark.parametrize("content, field", [(b"not an npz at all", "damaged or not an .npz file"),
                                            (None, "resolution_m")])
def test_validate_reads_the_ground_truth_too(tiny_recording, content, field):
    """A damaged ground_truth.npz passed validate ('ground truth yes') and failed the benchmarks."""
    import numpy as np
    p = tiny_recording / "ground_truth.npz"
    if content is None:
        np.savez(p, height=np.zeros((4, 4), np.float32), origin_xy=np.zeros(2), resolution_m=-0.05)
    else:
        p.write_bytes(content)
    r = subprocess.run([sys.executable, "-m", "pipeline", "validate", str(tiny_recording)],
                       capture_output=True, text=True, timeout=120)
    _one_line_2(r, "ground_truth.npz", field)


def test_an_import_of_a_damaged_png_is_one_line(tiny_recording, tmp_path):
    import json
    import shutil
    src = tmp_path / "folder"
    for side in ("left", "right"):
        shutil.copytree(tiny_recording / side, src / side)
    (src / "calib.json").write_text(json.dumps({"fx": 50, "fy": 50, "cx": 31.5, "cy": 23.5, "baseline_m": 0.1}))
    bad = sorted((src / "right").iterdir())[1]
    _damage_png_pixels(bad)
    r = _run("import", str(src), "--out", str(tmp_path / "rec"), "--static", "--no-check", "--quiet",
             "--camera-height", "0.5", "--camera-pitch-deg", "20")
    _one_line_2(r, bad.name, "not a readable image")      # libpng's own line held back here too


def test_run_with_a_search_range_wider_than_the_images_names_the_recording(tmp_path):
    """On a 320 px wide recording the error named only stereo.num_disparities, no file."""
    from pathlib import Path

    from pipeline.recording import CameraModel, write_recording
    img = np.zeros((48, 64), np.uint8)
    rec = write_recording(tmp_path / "narrow", camera=CameraModel(64, 48, 50.0, 50.0, 31.5, 23.5, 0.1),
                          T_body_camera=np.eye(4), frames=[(0.0, img, img, np.eye(4))])
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "pipeline", "run", str(rec), "--out", str(out),
                        "--set", "stereo.num_disparities=64", "--quiet"], capture_output=True, text=True, timeout=120)
    _one_line_2(r, str(Path(rec) / "recording.json"), "camera.width")
    assert "stereo.num_disparities" in r.stderr and "64 px wide" in r.stderr
    assert not out.exists()
    # a correlation window taller than the images: OpenCV's traceback (exit 1) before
    img = np.zeros((28, 40), np.uint8)
    rec = write_recording(tmp_path / "low", camera=CameraModel(40, 28, 30.0, 30.0, 19.5, 13.5, 0.1),
                          T_body_camera=np.eye(4), frames=[(0.0, img, img, np.eye(4))])
    r = subprocess.run([sys.executable, "-m", "pipeline", "run", str(rec), "--out", str(out),
                        "--set", "stereo.num_disparities=16", "--set", "stereo.lr_block_size=31", "--quiet"],
                       capture_output=True, text=True, timeout=120)
    _one_line_2(r, str(Path(rec) / "recording.json"), "camera.width/height")
    assert "a 31 px StereoBM correlation window does not fit 40x28 px images" in r.stderr
    assert "stereo.lr_block_size" in r.stderr
    assert not out.exists()


def test_bench_json_says_what_was_measured_and_which_targets_are_met(tmp_path):
    """bench --out wrote figures without the run's date, machine or commit, and no target's verdict
    (the text printed 'met' / 'NOT met'); planning printed none."""
    import json
    out = tmp_path / "b.json"
    r = subprocess.run([sys.executable, "-m", "pipeline", "bench", "elevation", "--quick", "--out", str(out)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    d = json.loads(out.read_text())
    assert d["meta"]["command"] == "python -m pipeline bench elevation --quick" and d["meta"]["quick"] is True
    assert {"date", "machine", "python", "commit"} <= set(d["meta"])
    t = d["elevation"]["target"]
    assert t["met"] == (d["elevation"]["ours_ms_median"] < 10) and "10" in t["what"]
