"""Command-line contract: exit status 2 and one line naming the field for a user's mistake."""

import subprocess
import sys


def _run(*args):
    return subprocess.run([sys.executable, "-m", "pipeline", *args], capture_output=True, text=True)


def test_bad_set_value_exits_2(tiny_recording, tmp_path):
    r = _run("run", str(tiny_recording), "--out", str(tmp_path / "o"), "--set", "terrain.h_max_m=-1")
    assert r.returncode == 2
    assert "terrain.h_max_m" in r.stderr and "Traceback" not in r.stderr
    assert r.stderr.strip().count("\n") == 0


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
