"""Writing a command's output files all or nothing.

``python -m pipeline run`` and ``explore`` write several files into one folder that other
programs read together (CONTRACTS.md).  :func:`write_outputs` writes them into a hidden
staging folder inside the output folder first, then sets the old ones aside and moves the
new ones into place, so an error or Ctrl-C at any point leaves the folder as it was: never a
part of the new files, never new maps beside an earlier run's plan.
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable

from pipeline.errors import InputError, check_outputs, writing

__all__ = ["ABANDONED_STAGE_S", "STAGE_PREFIX", "make_stage", "remove_abandoned_stages", "write_outputs"]

#: the hidden folders the writers stage their files in (readers never look at them)
STAGE_PREFIX = ".writing-"
#: a staging folder untouched for this long was left by a writer that was killed (SIGKILL, power loss):
#: a live one adds a file every few seconds at most
ABANDONED_STAGE_S = 3600.0


def remove_abandoned_stages(out: Path, subfolders=()) -> None:
    """Remove the staging folders in ``out`` that no writer has touched for :data:`ABANDONED_STAGE_S`
    (an error or Ctrl-C removes its own; only a killed process leaves one).  The newest of the folder's
    and its ``subfolders``' times counts.  A stage holding earlier files set aside (``.old``) is never
    removed: they are what the folder held before a writer was killed between setting them aside and
    putting the new ones in place."""
    now = time.time()
    for st in Path(out).glob(STAGE_PREFIX + "*"):
        try:
            newest = max(p.stat().st_mtime for p in (st, *(st / s for s in subfolders)) if p.exists())
        except OSError:
            continue
        if (st / ".old").is_dir() and any((st / ".old").iterdir()):
            continue        # earlier files set aside by a writer that was killed: the user's, kept
        if st.is_dir() and now - newest > ABANDONED_STAGE_S:
            shutil.rmtree(st, ignore_errors=True)


def write_outputs(out_dir, writers: dict[str, Callable[[Path], None]], *, remove=(),
                  then: Callable[[], None] | None = None) -> Path:
    """Write the files ``writers`` names into ``out_dir``, all of them or none.

    Parameters
    ----------
    out_dir : path
        The output folder (made, with its parents, when missing; removed again if this fails).
    writers : dict
        File name -> a function writing that file at the path it is given (a staging path).  The
        files go into place in this order: put the one readers take as "complete" last.
    remove : iterable of str
        Files of an earlier run that must not stay beside the new ones (e.g. a plan when there
        is no goal now).
    then : callable, optional
        Called after the new files are written and the old ones set aside, before the new ones
        move into place (e.g. writing a sub-folder that must match them); if it raises, the old
        files come back.  (Should a move into place fail after it, the old files do not come
        back, as they would not match what it wrote: the last of ``writers`` is then missing.)

    Raises
    ------
    InputError
        A file cannot be written (naming it, as the file of ``out_dir`` it stands for); the folder is
        left as it was.
    """
    out = Path(out_dir)
    names = list(writers)
    gone = [n for n in remove if n not in writers]
    check_outputs(out, names + gone)
    stage, discard = make_stage(out)
    staged = (stage, out)
    try:
        for name, write in writers.items():
            with writing(out / name, staged=staged):
                write(stage / name)
        old = stage / ".old"
        aside = []          # (noted before each move, so an interrupt between the two loses nothing)
        placed = []
        then_done = False
        try:
            with writing(out, "set the earlier files aside"):
                old.mkdir()
                for n in names + gone:
                    if os.path.lexists(out / n):
                        aside.append(n)
                        os.replace(out / n, old / n)
            if then is not None:
                then()
            then_done = True
            for n in names:
                placed.append(n)
                os.replace(stage / n, out / n)
        except BaseException as e:
            # the old files come back unless ``then`` changed the folder already (they would not match it)
            restore = then is None or not then_done
            kept = _put_back(placed, aside, stage, old, out) if restore else []
            if kept:        # (could not put them all back: kept beside, under a name no cleanup takes)
                where, keep = old, None
                try:
                    keep = Path(tempfile.mkdtemp(prefix=".earlier-files-", dir=out))
                    for n in kept:
                        os.replace(old / n, keep / n)
                    where = keep
                except OSError:
                    stage = None        # (then the stage is left, holding them: never removed, see below)
                    if keep is not None:
                        try:
                            keep.rmdir()
                        except OSError:
                            pass
                why = (f"the earlier files could not all be put back: {', '.join(kept)} are in {where} "
                       f"(writing failed: {type(e).__name__}{f': {e}' if str(e) else ''})")
                if not isinstance(e, Exception):       # an interrupt stays one, with the words beside
                    print(f"error: {out}: {why}", file=sys.stderr)
                    raise
                raise InputError(out, None, why) from None
            if isinstance(e, OSError):
                missing = [n for n in names if not (out / n).exists()] if not restore else []
                left = ("the folder is left as it was" if restore else
                        f"the folder holds a part of them ({', '.join(missing)} missing): write them again"
                        if missing else "the new files are in place")
                name = e.filename or out
                try:        # (a staged file is named as the output file it stands for)
                    name = out / Path(name).relative_to(stage)
                except ValueError:
                    pass
                raise InputError(name, None,
                                 f"cannot move the new files into place ({e.strerror or e}); {left}") from None
            raise
    except BaseException:
        if stage is not None:
            discard()
        raise
    shutil.rmtree(stage, ignore_errors=True)
    return out


def _put_back(placed, aside, stage: Path, old: Path, out: Path) -> list[str]:
    """Undo a commit: the new files placed go back into the stage, the earlier ones set aside come back.
    Returns the names of earlier files that could not come back (they stay in ``old``)."""
    for n in placed:
        if os.path.lexists(out / n) and not os.path.lexists(stage / n):
            try:
                os.replace(out / n, stage / n)
            except OSError:
                pass
    kept = []
    for n in aside:
        if os.path.lexists(old / n):
            try:
                os.replace(old / n, out / n)
            except OSError:
                kept.append(n)
    return kept


def make_stage(out: Path, subfolders=()) -> tuple[Path, Callable[[], None]]:
    """Make ``out`` (with its parents) and a staging folder in it, after removing abandoned ones.

    Returns ``(stage, discard)``: ``discard()`` removes the stage and, when ``out`` was made here,
    the folders made (only those left empty: nothing else can be in them).  ``subfolders`` of a stage
    count for its age (:func:`remove_abandoned_stages`).
    """
    out = Path(out)
    made = out              # the outermost folder this call makes
    while not made.parent.exists() and made.parent != made.parent.parent:
        made = made.parent
    made_any = not out.exists()
    with writing(out, "create the folder"):
        out.mkdir(parents=True, exist_ok=True)
        remove_abandoned_stages(out, subfolders)
        stage = Path(tempfile.mkdtemp(prefix=STAGE_PREFIX, dir=out))

    def discard() -> None:
        shutil.rmtree(stage, ignore_errors=True)
        if made_any:
            p = out
            while True:
                try:
                    p.rmdir()
                except OSError:
                    break
                if p == made:
                    break
                p = p.parent
    return stage, discard
