"""``python -m pipeline bench [WHAT ...]``: per-stage times and ratios against peers.

Each benchmark lives in ``pipeline/benchmarks/<name>.py`` and exposes
``run(quick: bool) -> dict`` that prints its own table and returns its figures.
Peers (plain OpenCV SGBM, grid A*, ...) are always timed in the same run.
"""

from __future__ import annotations

import importlib
import json
import platform
import time
from pathlib import Path

from pipeline.errors import InputError, check_outputs, writing

BENCHMARKS = ("render", "stereo", "perception", "elevation", "planning")


def _commit() -> str | None:
    """The git commit of the code measured (with "+" when the tree has changes), or None outside a checkout."""
    import subprocess
    here = Path(__file__).resolve().parent
    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=here, capture_output=True, text=True,
                             timeout=10)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=here,
                               capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    if rev.returncode != 0:
        return None
    return rev.stdout.strip() + ("+" if dirty.stdout.strip() else "")


def main(what: list[str] | None = None, quick: bool = False, out: str | None = None) -> int:
    names = list(what) if what else list(BENCHMARKS)
    for n in names:
        if n not in BENCHMARKS:
            raise InputError("bench", n, f"unknown benchmark; known: {', '.join(BENCHMARKS)}")
    if out:
        check_outputs(Path(out).parent, (Path(out).name,))     # (before the benchmarks, not after them)
    print(f"# python -m pipeline bench {' '.join(names)}{' --quick' if quick else ''}")
    started = time.strftime('%Y-%m-%d %H:%M')
    print(f"# {platform.processor() or platform.machine()}, python {platform.python_version()}, {started}")
    results = {}
    for n in names:
        mod = importlib.import_module(f"pipeline.benchmarks.{n}")
        print(f"\n## {n}")
        results[n] = mod.run(quick=quick)
    if out:
        results = {"meta": {"command": f"python -m pipeline bench {' '.join(names)}{' --quick' if quick else ''}",
                            "date": started, "machine": platform.processor() or platform.machine(),
                            "python": platform.python_version(), "quick": bool(quick), "commit": _commit()},
                   **results}
        with writing(out):
            Path(out).parent.mkdir(parents=True, exist_ok=True)
            Path(out).write_text(json.dumps(results, indent=1, default=float))
    return 0
