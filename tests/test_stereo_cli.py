"""``python -m pipeline disparity`` and ``disparity_files``: known shift in, .npy out, bad input exits 2."""

from __future__ import annotations

import subprocess
import sys

import cv2
import numpy as np
import pytest

from pipeline.errors import InputError
from pipeline.params import Params
from pipeline.stereo import disparity_files


def _pair(tmp_path, d=8, h=100, w=160, colour=False):
    rng = np.random.default_rng(3)
    tex = cv2.GaussianBlur(rng.random((h, w + d)).astype(np.float32), (0, 0), 1.0)
    tex = ((tex - tex.min()) / (tex.max() - tex.min()) * 255).astype(np.uint8)
    left, right = tex[:, :w], tex[:, d:d + w]
    if colour:
        left, right = (np.repeat(x[:, :, None], 3, axis=2) for x in (left, right))
    lp, rp = tmp_path / "left.png", tmp_path / "right.png"
    cv2.imwrite(str(lp), left)
    cv2.imwrite(str(rp), right)
    return lp, rp


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "pipeline", "disparity", *map(str, args)],
                          capture_output=True, text=True, timeout=120)


def test_cli_writes_float32_disparity_with_nan(tmp_path):
    lp, rp = _pair(tmp_path, d=8, colour=True)
    out = tmp_path / "d.npy"
    r = _cli(lp, rp, "--out", out, "--max-disparity", "31")
    assert r.returncode == 0, r.stderr
    d = np.load(out)
    assert d.dtype == np.float32 and d.shape == (100, 160)
    assert np.isnan(d).any()                      # no value somewhere (image border at least)
    v = np.isfinite(d)
    assert v.mean() > 0.6
    assert abs(np.median(d[v]) - 8.0) < 0.1


def test_cli_bad_input_exits_2_with_one_line(tmp_path):
    lp, _ = _pair(tmp_path)
    missing = tmp_path / "nope.png"
    r = _cli(lp, missing, "--out", tmp_path / "d.npy")
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "nope.png" in lines[0]
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "d.npy").exists()


def test_cli_bad_max_disparity_exits_2(tmp_path):
    lp, rp = _pair(tmp_path)
    r = _cli(lp, rp, "--out", tmp_path / "d.npy", "--max-disparity", "0")
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1 and "max-disparity" in r.stderr


def test_files_errors_name_the_file(tmp_path):
    lp, rp = _pair(tmp_path)
    p = Params()
    junk = tmp_path / "junk.png"
    junk.write_bytes(b"not an image")
    with pytest.raises(InputError, match="junk.png"):
        disparity_files(lp, junk, tmp_path / "d.npy", params=p)
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), np.zeros((50, 80), np.uint8))
    with pytest.raises(InputError, match="small.png.*differs"):
        disparity_files(lp, small, tmp_path / "d.npy", params=p)
    # missing folders are made (as run makes its --out); a file in the way or a folder as --out is refused
    out = disparity_files(lp, rp, tmp_path / "no" / "such" / "d.npy", params=p)
    assert np.load(out).shape == cv2.imread(str(lp), cv2.IMREAD_GRAYSCALE).shape
    (tmp_path / "afile").write_text("x")
    with pytest.raises(InputError, match=r"afile: cannot write: a file of that name is in the way"):
        disparity_files(lp, rp, tmp_path / "afile" / "d.npy", params=p)
    with pytest.raises(InputError, match=r"is a folder"):
        disparity_files(lp, rp, tmp_path / "no", params=p)
    with pytest.raises(InputError, match=r"--out: is empty"):
        disparity_files(lp, rp, "", params=p)


def test_cli_refuses_an_empty_out_and_an_out_ending_with_a_slash(tmp_path, capsys):
    """The command line made --out a Path, so "" arrived as "." ("is a folder") and "new/" was written as a
    file named new (QA)."""
    from pipeline.__main__ import main
    lp, rp = _pair(tmp_path)
    assert main(["disparity", str(lp), str(rp), "--out", ""]) == 2
    assert "--out: is empty" in capsys.readouterr().err
    assert main(["disparity", str(lp), str(rp), "--out", f"{tmp_path / 'new'}/"]) == 2
    err = capsys.readouterr().err
    assert "--out: names a folder (it ends with a slash)" in err and "new/disp.npy" in err, err
    assert not (tmp_path / "new").exists()


@pytest.mark.parametrize("side", ["left", "right"])
def test_an_unreadable_image_is_named_once_and_alone(tmp_path, side):
    """A bad left image was reported as "RIGHT: LEFT: not a readable image", a bad right one twice."""
    lp, rp = _pair(tmp_path)
    junk = tmp_path / "junk.png"
    junk.write_bytes(b"\x89PNG\r\n\x1a\n truncated")
    args = (junk, rp) if side == "left" else (lp, junk)
    r = _cli(*args, "--out", tmp_path / "d.npy")
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert r.stderr.count("junk.png") == 1, r.stderr
    good = rp if side == "left" else lp
    assert good.name not in r.stderr, r.stderr


@pytest.mark.parametrize("side", ["left", "right"])
def test_cli_refuses_to_overwrite_an_input_image(tmp_path, side):
    """--out L.png silently overwrote the left image with the .npy data."""
    lp, rp = _pair(tmp_path)
    target = lp if side == "left" else rp
    before = target.read_bytes()
    r = _cli(lp, rp, "--out", target)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert str(target) in r.stderr and f"{side} input image" in r.stderr and "Traceback" not in r.stderr
    assert target.read_bytes() == before
    link = tmp_path / "d.npy"                  # the same file under another name
    link.symlink_to(target)
    assert _cli(lp, rp, "--out", link).returncode == 2 and target.read_bytes() == before


def test_a_search_range_wider_than_the_images_names_the_image(tmp_path):
    """On a 100 px wide pair the error named only stereo.num_disparities, not which image is too narrow."""
    lp, rp = _pair(tmp_path, w=100)
    r = _cli(lp, rp, "--out", tmp_path / "d.npy", "--set", "stereo.num_disparities=128")
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert str(lp) in r.stderr and "stereo.num_disparities" in r.stderr and "100 px wide" in r.stderr


def test_a_12_bit_pair_in_16_bit_pngs_gives_the_disparity_of_its_8_bit_version(tmp_path):
    lp, rp = _pair(tmp_path, d=8)
    ref = disparity_files(lp, rp, tmp_path / "ref.npy", params=Params(), max_disparity=31)
    for p in (lp, rp):     # the same pixels as a 12-bit camera stores them (values 0-4080)
        cv2.imwrite(str(p), cv2.imread(str(p), cv2.IMREAD_UNCHANGED).astype(np.uint16) << 4)
    assert cv2.imread(str(lp), cv2.IMREAD_UNCHANGED).dtype == np.uint16
    out = disparity_files(lp, rp, tmp_path / "d.npy", params=Params(), max_disparity=31)
    np.testing.assert_array_equal(np.load(out), np.load(ref))
