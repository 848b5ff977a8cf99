"""Command line: ``python -m pipeline COMMAND ...`` (CONTRACTS.md, "Command line").

Every user mistake ends as one line on stderr naming the file and the field,
and exit status 2; a finished job exits 0 whatever the plan's status.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from pipeline.errors import ArgumentParser, InputError, coordinate, whole_number


def _out_dir(path: str, flag: str = "--out") -> Path:
    """The output folder, checked now (so a bad one fails before the work, not after it); the writers
    make it once the work is done, and remove a folder they made when writing fails.

    An empty path (an unset shell variable) is refused: it would have meant the current folder."""
    if not str(path).strip():
        raise InputError(flag, None, "is empty (give a folder; '.' for the current one)")
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise InputError(flag, None, f"{p} exists and is not a folder")
    return p


def _params(args):
    from pipeline.params import Params
    return Params.load(getattr(args, "config", None), getattr(args, "set", None) or [])


def _add_config(p):
    p.add_argument("--config", metavar="FILE.toml", help="parameters file (TOML)")
    p.add_argument("--set", metavar="section.key=value", action="append", default=[],
                   help="override parameters: --set a.b=1 c.d=2, or --set repeated")


def _frames_slice(text: str | None) -> slice:
    if text is None:
        return slice(None)
    try:
        parts = [int(p) if p.strip() else None for p in text.split(":")]
    except ValueError:
        raise InputError("--frames", None, f"expected A:B (a Python slice of frame numbers), got {text!r}") from None
    if len(parts) == 1:
        if parts[0] is None:
            raise InputError("--frames", None, f"expected a frame number or A:B, got {text!r}")
        return slice(parts[0], parts[0] + 1 if parts[0] != -1 else None)
    if len(parts) > 3:
        raise InputError("--frames", None, f"expected A:B or A:B:STEP, got {text!r}")
    if len(parts) == 3 and parts[2] is not None and parts[2] < 1:
        raise InputError("--frames", None, f"STEP must be 1 or more (frames are fused in time order), got {parts[2]}")
    return slice(*parts)


def cmd_validate(args) -> int:
    from pipeline.recording import open_recording
    rec = open_recording(args.recording)
    # opening reads the images' headers only; decode every pixel too, so a damaged image is found
    # here and not in the middle of a run (about 5 ms per 640x480 pair)
    for fr in rec.frames:
        fr.load_pair(grey=False)
    rec.load_ground_truth()        # (optional, but a damaged one is the recording's problem too)
    print(rec.summary())
    for w in rec.geometry_warnings():
        print(f"warning: {w}", file=sys.stderr)
    from pipeline.params import Params
    from pipeline.stereo import check_search_range, search_range_warnings
    try:        # (run and the app refuse it with these parameters: say so here, as a warning)
        check_search_range(Params().stereo, rec.camera.width, rec.camera.height)
    except InputError as e:
        print(f"warning: {rec.root}: with the default stereo parameters, {e.field or e.source}: {e.problem} "
              f"(run and the app refuse it so: give them --set)", file=sys.stderr)
        return 0
    for w in search_range_warnings(rec.camera, rec.T_body_camera, Params().stereo):
        print(f"warning: {rec.root}: with the default stereo parameters, {w}", file=sys.stderr)
    return 0


def cmd_run(args) -> int:
    from pipeline.session import run_recording
    params, frames = _params(args), _frames_slice(args.frames)
    # (run_recording creates the folder once the recording has passed its checks)
    run_recording(args.recording, _out_dir(args.out), params=params, frames=frames,
                  goal_xy=tuple(args.goal) if args.goal else None, progress=not args.quiet)
    return 0


def cmd_disparity(args) -> int:
    from pipeline.stereo import disparity_files
    params = _params(args)
    # (--out as typed: Path("") is ".", and Path("new/") drops the slash that says it is a folder)
    disparity_files(Path(args.left), Path(args.right), args.out, params=params,
                    max_disparity=args.max_disparity)
    return 0


def cmd_make_recording(args) -> int:
    from pipeline.sim.recordings import check_frames, make_recording
    from pipeline.sim.world import check_scenario
    check_scenario(args.scenario)           # (before the output folder is made)
    check_frames(args.frames)
    make_recording(args.scenario, _out_dir(args.out), seed=args.seed, n_frames=args.frames,
                   progress=not args.quiet)
    return 0


def cmd_explore(args) -> int:
    from pipeline.explore import explore_cli
    from pipeline.sim.world import check_scenario
    check_scenario(args.scenario)           # (before the output folder is made)
    params = _params(args)
    explore_cli(args.scenario, tuple(args.goal), _out_dir(args.out), seed=args.seed, params=params,
                progress=not args.quiet)
    return 0


def cmd_bench(args) -> int:
    from pipeline.bench import main as bench_main
    return bench_main(args.what, quick=args.quick, out=args.out)


def cmd_config(args) -> int:
    print(_params(args).to_toml(comments=True), end="")
    return 0


def cmd_import(args) -> int:
    from pipeline.importers import import_cli
    return import_cli(args)


def build_parser() -> argparse.ArgumentParser:
    ap = ArgumentParser(prog="python -m pipeline",
                                 description="Stereo-vision local path planning over rough, unknown ground.")
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("run", help="process a recording and plan to a goal")
    p.add_argument("recording")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--frames", metavar="A:B", help="Python-style slice of the frames to process")
    p.add_argument("--goal", nargs=2, type=coordinate, metavar=("X", "Y"))
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_config(p)
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("disparity", help="disparity of one rectified pair")
    p.add_argument("left")
    p.add_argument("right")
    p.add_argument("--out", required=True, metavar="DISP.npy")
    p.add_argument("--max-disparity", type=int, metavar="N")
    _add_config(p)
    p.set_defaults(func=cmd_disparity)

    p = sub.add_parser("make-recording", help="render a simulated scenario as a recording")
    p.add_argument("scenario")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--seed", type=whole_number(0), default=0)
    p.add_argument("--frames", type=int, default=None, metavar="N")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_make_recording)

    p = sub.add_parser("explore", help="closed-loop exploration of a simulated world")
    p.add_argument("scenario")
    p.add_argument("--goal", nargs=2, type=coordinate, metavar=("X", "Y"), required=True)
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--seed", type=whole_number(0), default=0)
    p.add_argument("--quiet", action="store_true")
    _add_config(p)
    p.set_defaults(func=cmd_explore)

    p = sub.add_parser("validate", help="check a recording (every image decoded) and print its summary")
    p.add_argument("recording")
    p.set_defaults(func=cmd_validate)

    p = sub.add_parser("bench", help="benchmarks: per-stage times and ratios against peers")
    p.add_argument("what", nargs="*", default=[],
                   help="which benchmarks (default: all): render stereo perception elevation planning")
    p.add_argument("--quick", action="store_true", help="smaller problem sizes")
    p.add_argument("--out", metavar="FILE.json", help="also write the figures as JSON")
    p.set_defaults(func=cmd_bench)

    p = sub.add_parser("config", help="print the parameters in effect as commented TOML (a starting config file)")
    _add_config(p)
    p.set_defaults(func=cmd_config)

    p = sub.add_parser("import", help="convert a ROS 1 bag, a ROS 2 bag folder (.db3 / "
                                            ".mcap) or an image folder into a recording")
    p.add_argument("source")
    p.add_argument("--out", required=True, metavar="RECORDING")
    p.set_defaults(func=cmd_import, _import_parser=p)
    return ap


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["import"] and any(a in ("-h", "--help") for a in argv[1:]):
        from pipeline.importers import build_parser as import_parser
        import_parser().print_help()  # the importer's own options, not just SOURCE and --out
        return 0
    ap = build_parser()
    args, extra = ap.parse_known_args(argv)
    if extra and args.command != "import":
        ap.error(f"{args.command}: unrecognized arguments: {' '.join(extra)}")
    args.extra = extra
    try:
        return int(args.func(args) or 0)
    except InputError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
