"""The app opens an imported recording like any other, and says when a pair gives almost no disparity."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from app_helpers import free_port


def _write(path, img):
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), img)


def test_imported_folder_opens_and_a_blank_pair_is_notified(tmp_path):
    from app.core import App
    from pipeline.importers import import_source
    h, w, shift = 120, 160, 6
    base = cv2.GaussianBlur(np.random.default_rng(3).normal(0, 1, (h, w + shift)), (0, 0), 1.5)
    base = np.clip(128 + 50 * base / base.std(), 0, 255).astype(np.uint8)
    tex_l, tex_r = base[:, :w].copy(), base[:, shift:].copy()
    blank = np.full((h, w), 128, np.uint8)                 # a lens cap, fog, a white wall: no disparity
    src = tmp_path / "folder"
    for k, (lft, rgt) in enumerate([(tex_l, tex_r), (blank, blank)]):
        _write(src / "left" / f"{k}.png", lft)
        _write(src / "right" / f"{k}.png", rgt)
    (src / "calib.json").write_text(json.dumps({"fx": 120, "fy": 120, "cx": 79.5, "cy": 59.5, "baseline_m": 0.1}))
    import_source(src, tmp_path / "rec", ["--static", "--camera-height", "0.5", "--camera-pitch-deg", "20",
                                          "--quiet"], progress=False)

    a = App(None, port=free_port(), light=True, verbose=False, prefetch=False)
    notes = []
    a.notify = lambda title, body, client=None, color="red", seconds=8.0: notes.append((title, body, color))
    try:
        a.load_recording(tmp_path / "rec")                 # as the path box + Open does
        assert a.worker.wait_idle(60) and not a.worker.errors, a.worker.errors
        assert a.session is not None and a.session.n_frames == 2
        assert a.view is not None and np.isfinite(a.view.emap.height).any()
        # the textured pair is fine; a static import gives one viewpoint, which is said at once
        assert len(notes) == 1 and "1 independent viewpoint(s)" in notes[0][1], notes
        notes.clear()
        a.set_frame(1)                                     # the blank pair
        assert a.worker.wait_idle(60) and not a.worker.errors, a.worker.errors
        assert a.view.k == 1
        warn = [n for n in notes if n[0] == "Perception warning"]
        assert len(warn) == 1 and "valid disparity" in warn[0][1] and warn[0][2] == "yellow"
        assert "1.png" in warn[0][1]                       # names the image
        a.set_frame(0)                                     # already warned: not again
        assert a.worker.wait_idle(60)
        assert len([n for n in notes if n[0] == "Perception warning"]) == 1
    finally:
        a.stop()


if __name__ == "__main__":  # pragma: no cover
    pytest.main([__file__, "-q"])
