"""All-or-nothing output folders: ``write_outputs`` and the ``run`` / ``explore`` commands built on it."""

from __future__ import annotations

import errno
import json
import subprocess
import sys
from pathlib import Path

import pytest

from pipeline.errors import InputError
from pipeline.outputs import write_outputs


def _tree(folder: Path) -> dict:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _text(s):
    return lambda p: p.write_text(s)


def _full_disk(p):
    raise OSError(errno.ENOSPC, "No space left on device", str(p))


def test_all_files_land_and_an_old_file_named_to_remove_goes(tmp_path):
    out = tmp_path / "a" / "b"
    write_outputs(out, {"x.json": _text("1"), "y.json": _text("2")})
    assert _tree(out) == {"x.json": b"1", "y.json": b"2"}
    write_outputs(out, {"x.json": _text("3")}, remove=("y.json",))
    assert _tree(out) == {"x.json": b"3"}


@pytest.mark.parametrize("fail", ["disk", "interrupt"])
def test_a_failed_write_leaves_the_earlier_files_as_they_were(tmp_path, fail):
    """run wrote its files one by one into the folder: a full disk or Ctrl-C after the first left new maps
    beside an earlier run's plan and timings (QA)."""
    out = tmp_path / "out"
    write_outputs(out, {"a.npz": _text("old a"), "plan.json": _text("old plan"), "t.json": _text("old t")})
    before = _tree(out)

    def second(p):
        if fail == "disk":
            _full_disk(p)
        raise KeyboardInterrupt

    with pytest.raises(InputError if fail == "disk" else KeyboardInterrupt) as e:
        write_outputs(out, {"a.npz": _text("new a"), "plan.json": second, "t.json": _text("new t")})
    assert _tree(out) == before
    assert not list(out.glob(".writing-*"))
    if fail == "disk":       # named as the output folder's file, not the staging one
        assert str(e.value).startswith(f"{out / 'plan.json'}: cannot write: No space left on device")


def test_a_failed_write_into_a_new_folder_removes_the_folders_it_made(tmp_path):
    out = tmp_path / "new" / "deeper"
    with pytest.raises(InputError):
        write_outputs(out, {"a.json": _text("1"), "b.json": _full_disk})
    assert not (tmp_path / "new").exists()


def test_a_failing_last_step_brings_the_earlier_files_back(tmp_path):
    """explore writes recording/ between setting the old summary aside and moving the new one in."""
    out = tmp_path / "out"
    write_outputs(out, {"summary.json": _text("old")})

    def then():
        raise InputError(out / "recording", None, "cannot write: No space left on device")

    with pytest.raises(InputError, match="recording"):
        write_outputs(out, {"summary.json": _text("new")}, then=then)
    assert _tree(out) == {"summary.json": b"old"}


def test_a_folder_in_the_way_is_refused_before_anything_is_written(tmp_path):
    out = tmp_path / "out"
    (out / "plan.json").mkdir(parents=True)
    calls = []
    with pytest.raises(InputError, match="a folder of that name is in the way"):
        write_outputs(out, {"a.json": lambda p: calls.append(p), "plan.json": _text("{}")})
    assert not calls and (out / "plan.json").is_dir()


def test_run_that_fails_writing_keeps_the_earlier_run_whole(tiny_recording, tmp_path, monkeypatch):
    from conftest import edit_json
    from pipeline.params import Params
    from pipeline.session import run_recording
    from pipeline.terrain import Chessboard
    P = Params.load(None, ["stereo.num_disparities=16"])     # (the tiny images are 64 px wide)
    edit_json(tiny_recording, lambda doc: doc.pop("goal_xy", None))
    out = tmp_path / "out"
    run_recording(tiny_recording, out, params=P, goal_xy=(0.5, 0.0), progress=False)
    before = _tree(out)
    assert set(before) == {"elevation.npz", "chessboard.npz", "occupancy.npz", "plan.json", "timings.json"}
    monkeypatch.setattr(Chessboard, "save_npz", lambda self, p: _full_disk(p))
    with pytest.raises(InputError, match="chessboard.npz: cannot write"):
        run_recording(tiny_recording, out, params=P, progress=False)      # (no goal: the plan would be removed)
    assert _tree(out) == before
    monkeypatch.undo()
    run_recording(tiny_recording, out, params=P, progress=False)
    assert set(_tree(out)) == {"elevation.npz", "chessboard.npz", "occupancy.npz", "timings.json"}
    assert json.loads((out / "timings.json").read_text())["frames"] == [0, 1, 2]


def test_an_empty_out_is_refused_not_taken_for_the_current_folder(tiny_recording, tmp_path):
    for args in (["run", str(tiny_recording)], ["make-recording", "field", "--frames", "1"],
                 ["explore", "field", "--goal", "1", "0"], ["import", str(tiny_recording)]):
        cwd = tmp_path / "cwd"
        cwd.mkdir(exist_ok=True)
        r = subprocess.run([sys.executable, "-m", "pipeline", *args, "--out", "", "--quiet"], cwd=cwd,
                           capture_output=True, text=True, timeout=120)
        assert r.returncode == 2 and r.stderr.strip() == "error: --out: is empty (give a folder; '.' for the " \
                                                         "current one)", (args, r.stderr)
        assert not list(cwd.iterdir()), args


@pytest.mark.parametrize("k", range(1, 7))
@pytest.mark.parametrize("when", ["before", "after"])
def test_an_interrupt_at_any_move_leaves_the_old_files_or_the_new_ones(tmp_path, monkeypatch, k, when):
    """Ctrl-C right after a file was set aside, before it was noted, lost it: the stage holding it was
    removed (review).  Every move of a commit is interrupted in turn, before and after it happens."""
    import os

    import pipeline.outputs as outputs
    out = tmp_path / "out"
    write_outputs(out, {"a": _text("old a"), "b": _text("old b"), "plan": _text("old plan")})
    old = _tree(out)
    real, calls = os.replace, [0]

    def replace(src, dst):
        calls[0] += 1
        if calls[0] == k:
            if when == "after":
                real(src, dst)
            raise KeyboardInterrupt
        return real(src, dst)

    monkeypatch.setattr(outputs.os, "replace", replace)
    try:
        write_outputs(out, {"a": _text("new a"), "b": _text("new b")}, remove=("plan",))
    except KeyboardInterrupt:
        pass
    monkeypatch.undo()
    assert _tree(out) in (old, {"a": b"new a", "b": b"new b"}), (k, when)
    assert not list(out.glob(".writing-*"))


def test_explore_output_stays_whole_when_its_recording_cannot_be_written(tmp_path, monkeypatch):
    """Explorer.write: the recording is staged before the earlier run's files are set aside, and a failure
    while staging it leaves the earlier run (recording and summary) as it was."""
    from types import SimpleNamespace

    import numpy as np

    import pipeline.recording as recording
    from pipeline.explore import Explorer
    from pipeline.types import CameraModel
    cam = CameraModel(64, 48, 50.0, 50.0, 31.5, 23.5, 0.1)
    img = np.zeros((48, 64), np.uint8)
    world = SimpleNamespace(scenario="field", seed=0, ground_truth=lambda: {
        "height": np.zeros((4, 4), np.float32), "origin_xy": np.zeros(2), "resolution_m": np.float64(0.05)})

    def fake(summary):
        return SimpleNamespace(
            world=world, camera=cam, T_body_camera=np.eye(4), goal=(1.0, 0.0), traj=[[0.0, 0.0, 0.0, 0.0]],
            collision_steps=[], plans=[], summary=lambda: summary,
            captures=[SimpleNamespace(t=0.0, left=img, right=img, T_world_body=np.eye(4))])

    out = tmp_path / "run"
    Explorer.write(fake({"status": "reached"}), out)
    before = _tree(out)
    assert "summary.json" in before and "recording/recording.json" in before

    seen = []

    def broken(*a, **k):      # (while the recording is written, the earlier summary is still in place)
        seen.append((out / "summary.json").exists())
        raise OSError(errno.ENOSPC, "No space left on device", str(out / "recording" / "left" / "000000.png"))

    monkeypatch.setattr(recording, "_write_staged", broken)     # (inside, writes raise OSError like this)
    with pytest.raises((OSError, InputError), match="No space left"):
        Explorer.write(fake({"status": "budget"}), out)
    assert seen == [True]
    assert _tree(out) == before
    assert not list(out.rglob(".writing-*"))


def test_earlier_files_that_cannot_be_put_back_are_kept_and_named(tmp_path, monkeypatch):
    """Ctrl-C on the first move into place, then the earlier files cannot come back: the message showed
    "writing failed ()", Ctrl-C became exit 2, and the next write an hour later deleted the stage holding
    them (review).  Now the interrupt stays one, the words say where the files are, and no cleanup takes
    them."""
    import os
    import time

    import pipeline.outputs as outputs
    out = tmp_path / "out"
    write_outputs(out, {"a": _text("old a"), "b": _text("old b")})
    real, calls = os.replace, [0]

    def replace(src, dst):
        calls[0] += 1
        if calls[0] == 3:
            raise KeyboardInterrupt
        if calls[0] >= 4 and ".old" in str(src):
            raise OSError(errno.EACCES, "Permission denied", str(src))
        return real(src, dst)

    monkeypatch.setattr(outputs.os, "replace", replace)
    with pytest.raises(KeyboardInterrupt):
        write_outputs(out, {"a": _text("new a"), "b": _text("new b")})
    monkeypatch.undo()
    (stage,) = out.glob(".writing-*")
    assert sorted(p.name for p in (stage / ".old").iterdir()) == ["a", "b"]
    for p in (stage, stage / ".old"):
        os.utime(p, (time.time() - 7200, time.time() - 7200))
    write_outputs(out, {"a": _text("newer a")})          # an hour later: the earlier files are still kept
    assert (stage / ".old" / "a").read_text() == "old a"


def test_a_stale_frame_image_that_cannot_be_removed_is_warned_of_not_undone(tmp_path, monkeypatch, capsys):
    """A frame image an earlier, longer recording left that cannot be removed after the new recording is in
    place raised, so Explorer.write put the earlier summary back beside the new recording (review)."""
    import numpy as np

    from pipeline.recording import open_recording, write_recording
    from pipeline.types import CameraModel
    cam = CameraModel(64, 48, 50.0, 50.0, 31.5, 23.5, 0.1)
    img = np.zeros((48, 64), np.uint8)
    out = tmp_path / "rec"
    write_recording(out, camera=cam, T_body_camera=np.eye(4),
                    frames=[(0.1 * k, img, img, np.eye(4)) for k in range(3)])
    real = Path.unlink

    def unlink(self, *a, **k):
        if self.name in ("000001.png", "000002.png"):
            raise OSError(errno.EACCES, "Permission denied", str(self))
        return real(self, *a, **k)

    monkeypatch.setattr(Path, "unlink", unlink)
    write_recording(out, camera=cam, T_body_camera=np.eye(4), frames=[(0.0, img, img, np.eye(4))])
    monkeypatch.undo()
    assert len(open_recording(out)) == 1
    err = capsys.readouterr().err
    assert "000001.png: cannot remove this image an earlier recording left (Permission denied)" in err
