"""The one exception type for a user's mistake.

Every bad recording, bad image, bad configuration value or bad command-line
argument is raised as :class:`InputError` with a one-line message that names
the file and the field.  The command line turns it into exit status 2, the app
into a notification.  Anything else that escapes is a bug in this project.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import re
import sys
from pathlib import Path

#: metres: the largest magnitude of a world coordinate (a goal, a pose's translation).  1e8 m is beyond
#: the Earth's size, so a larger value is a mistake (other units, a stray exponent) that would size grids
#: by it or overflow their integer cell indices.
MAX_COORDINATE_M = 1e8


class InputError(ValueError):
    """A user's input is wrong; the message says where and why.

    Parameters
    ----------
    source : str or Path or None
        The file (or ``"--set"``, ``"command line"``) the bad value came from.
    field : str or None
        The field inside it, e.g. ``"frames[3].T_world_body"``.
    problem : str
        What is wrong, in plain words.
    """

    def __init__(self, source: str | Path | None, field: str | None, problem: str):
        self.source = str(source) if source is not None else None
        self.field = field
        self.problem = problem
        parts = [p for p in (self.source, self.field) if p]
        prefix = ": ".join(parts)
        msg = f"{prefix}: {problem}" if prefix else problem
        super().__init__(" ".join(msg.split()))  # always one line


def is_finite(x) -> bool:
    """``math.isfinite(x)``, but False (not OverflowError) for a whole number too large for a float (a JSON or
    TOML integer literal of 400 digits)."""
    try:
        return math.isfinite(x)
    except OverflowError:
        return False


def short_repr(x, limit: int = 40) -> str:
    """``repr(x)`` cut to ``limit`` characters (a 400-digit number in a message stays readable)."""
    r = repr(x)
    return r if len(r) <= limit else f"{r[:limit - 12]}... ({len(r)} characters)"


def unreadable_value(e: BaseException) -> str | None:
    """Why a JSON or TOML parser gave up on a text it could read as such, or None for another error: values
    nested too deeply for Python's parser (``[[[[...]]]]`` 100,000 levels deep: RecursionError), or a whole
    number of more than Python's 4300 digits (the parsers' plain ValueError, which is no decode error)."""
    if isinstance(e, RecursionError):
        return "nested too deeply"
    if isinstance(e, ValueError) and "digits" in str(e):
        return f"a whole number of more than {sys.get_int_max_str_digits()} digits"
    return None


def _parsed(loads, decode_error: type, decode_problem, text: str, source: str | Path, what: str) -> object:
    """``loads(text)``; its ``decode_error`` as an :class:`InputError` naming ``source`` with
    ``decode_problem(e)``, and a value the parser cannot take as one with :func:`unreadable_value`."""
    try:
        return loads(text)
    except decode_error as e:
        raise InputError(source, None, decode_problem(e)) from None
    except (RecursionError, ValueError) as e:
        raise InputError(source, None, f"not valid {what}: {unreadable_value(e) or e}") from None


def parse_json(text: str, source: str | Path, what: str = "JSON") -> object:
    """``json.loads(text)``, or an :class:`InputError` naming ``source``: invalid JSON (with its line and
    column), or a value Python's parser cannot take (:func:`unreadable_value`)."""
    import json
    return _parsed(json.loads, json.JSONDecodeError,
                   lambda e: f"not valid {what} (line {e.lineno}, column {e.colno}: {e.msg})", text, source, what)


def parse_toml(text: str, source: str | Path) -> dict:
    """``tomllib.loads(text)``, or an :class:`InputError` naming ``source``: invalid TOML, or a value
    Python's parser cannot take (:func:`unreadable_value`)."""
    import tomllib
    return _parsed(tomllib.loads, tomllib.TOMLDecodeError, lambda e: f"not valid TOML: {e}", text, source, "TOML")


def read_text(path: str | Path, what: str) -> str:
    """The UTF-8 text of a user's file, or an :class:`InputError` naming it.

    ``what`` names the file's role in the message: ``"<what> file not found"`` or
    ``"cannot read <what>: <reason>"``.
    """
    path = Path(path)
    try:
        return path.read_text(encoding="utf-8-sig")   # (a leading BOM, as Windows editors write, is skipped)
    except FileNotFoundError:
        raise InputError(path, None, f"{what} file not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(path, None, f"cannot read {what}: {e}") from None


@contextlib.contextmanager
def writing(path: str | Path, doing: str = "write", staged: tuple[Path, Path] | None = None):
    """A block that writes ``path``: an ``OSError`` in it (a folder where the file goes, no permission, a
    full disk) becomes an :class:`InputError` naming the file the system names (else ``path``) and what
    went wrong, e.g. ``out/elevation.npz: cannot write: Is a directory``.  With ``staged = (stage, out)``
    the block writes into a staging folder that stands for ``out``: a file the system names under
    ``stage`` is named as the file of ``out`` it stands for."""
    try:
        yield
    except OSError as e:
        name = e.filename or path
        if staged is not None and e.filename:
            try:
                name = Path(staged[1]) / Path(e.filename).relative_to(staged[0])
            except ValueError:
                pass
        raise InputError(name, None, f"cannot {doing}: {e.strerror or e}") from None


def check_outputs(folder: str | Path, files=(), folders=()) -> None:
    """Refuse, before the work, an output ``folder`` that cannot take the ``files`` and ``folders`` to be
    written into it: no permission to write there, a folder where a file goes or a file where a folder goes
    (failures while writing are :func:`writing`'s)."""
    folder = Path(folder)
    base = folder                    # the folder, or the nearest of its parents that exists (made into)
    while not base.exists() and base != base.parent:
        base = base.parent
    if base.exists() and not base.is_dir():
        raise InputError(base, None, "cannot write: a file of that name is in the way (a folder goes there)")
    if base.is_dir() and not os.access(base, os.W_OK | os.X_OK):
        raise InputError(base, None, "cannot write into this folder: permission denied")
    for name in files:
        if (folder / name).is_dir():
            raise InputError(folder / name, None, "cannot write: a folder of that name is in the way")
    for name in folders:
        p = folder / name
        if p.exists() and not p.is_dir():
            raise InputError(p, None, "cannot write: a file of that name is in the way (a folder goes there)")


#: what an argument starting with "-" may be without being an option: a number (-2, -1.5, -2e-3, -inf) or a
#: frame slice (-3:, -5:-1, -6::2).  argparse alone takes only -2 and -1.5 for values, so ``--frames -3:``
#: and ``--goal -2e-3 0`` were refused ("expected one argument") although the contract's slice is Python's.
NEGATIVE_VALUE = re.compile(r"^-(?:(?:\d+\.?\d*|\.\d+)(?:e[-+]?\d+)?|inf(?:inity)?|nan|\d+:[-\d:]*)$", re.I)


class ArgumentParser(argparse.ArgumentParser):
    """argparse with one-line errors and exit status 2, naming the command whose arguments were wrong
    (argparse prints its usage block first; subparsers inherit this class), and values that start with
    "-" (:data:`NEGATIVE_VALUE`) taken as values."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        # (argparse's own test of "a negative number, not an option"; no option of ours looks like one)
        self._negative_number_matcher = NEGATIVE_VALUE

    def error(self, message):
        print(f"error: {self.prog}: {message} (see {self.prog} --help)", file=sys.stderr)
        sys.exit(2)

    def parse_known_args(self, args=None, namespace=None):
        return super().parse_known_args(expand_set_pairs(sys.argv[1:] if args is None else list(args)),
                                        namespace)


#: a ``section.key=value`` word (what :meth:`Params.with_override` takes), for :func:`expand_set_pairs`
_SET_PAIR = re.compile(r"^\s*[A-Za-z_]\w*\s*\.\s*[A-Za-z_]\w*\s*=")


def expand_set_pairs(argv: list[str]) -> list[str]:
    """``--set a.b=1 c.d=2`` as ``--set a.b=1 --set c.d=2`` (CONTRACTS.md's ``[--set section.key=value
    ...]``): the words after a ``--set`` value that look like ``section.key=value`` are more pairs.  Any
    other word ends them, so a positional argument after the pairs stays positional (argparse's
    ``nargs="+"`` would take it for one).  ``--set=a.b=1 c.d=2`` and argparse's abbreviation ``--se`` work
    alike; nothing after ``--`` is touched."""
    out, i, n = [], 0, len(argv)
    while i < n:
        a = argv[i]
        out.append(a)
        i += 1
        if a == "--":
            out += argv[i:]
            break
        flag, _, inline = a.partition("=")
        if flag in ("--set", "--se") and (inline or i < n):
            if not inline:
                if argv[i] == "--":
                    continue
                out.append(argv[i])
                i += 1
            while i < n and _SET_PAIR.match(argv[i]):
                out += [flag, argv[i]]
                i += 1
    return out


def whole_number(lo: int, hi: int | None = None):
    """An argparse ``type`` accepting whole numbers in ``lo .. hi`` (no upper bound when None)."""
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
        if v < lo or (hi is not None and v > hi):
            raise argparse.ArgumentTypeError(f"expected {lo} or more, got {v}" if hi is None
                                             else f"expected {lo} .. {hi}, got {v}")
        return v
    return parse


def number_in(lo: float, hi: float):
    """An argparse ``type`` accepting finite numbers in ``lo .. hi``."""
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not (lo <= v <= hi):       # (NaN fails too)
            raise argparse.ArgumentTypeError(f"expected {lo:g} .. {hi:g}, got {v:g}")
        return v
    return parse


def coordinate_problem(v: float) -> str | None:
    """Why ``v`` is no world coordinate in metres (not finite, or beyond :data:`MAX_COORDINATE_M`), or None."""
    if not is_finite(v):
        return f"expected a finite number, got {short_repr(v)}"
    if abs(v) > MAX_COORDINATE_M:
        return f"{v:g} m is beyond {MAX_COORDINATE_M:g} m in magnitude (larger than the Earth): expected metres"
    return None


def check_coordinates(xy, source: str | Path | None, field: str | None) -> tuple[float, ...]:
    """``xy`` as floats, or an :class:`InputError` naming ``source`` and ``field`` when a value is no world
    coordinate (see :func:`coordinate_problem`)."""
    for v in xy:
        why = coordinate_problem(v)
        if why:
            raise InputError(source, field, why)
    return tuple(float(v) for v in xy)


def coordinate(text: str) -> float:
    """An argparse ``type`` accepting a world coordinate in metres: finite, at most
    :data:`MAX_COORDINATE_M` in magnitude."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    why = coordinate_problem(v)
    if why:
        raise argparse.ArgumentTypeError(why)
    return v


def run_main(main, prog: str) -> None:
    """Exit with ``main()``'s status; an :class:`InputError` (a user's mistake) is one line on stderr and
    exit status 2 (the entry point of the benchmark scripts)."""
    try:
        sys.exit(main())
    except InputError as e:
        print(f"error: {prog}: {e}", file=sys.stderr)
        sys.exit(2)
