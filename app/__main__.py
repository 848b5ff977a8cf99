"""``python -m app [RECORDING] [--host 127.0.0.1] [--port 8080]``: the web app.

Without RECORDING the bundled demo is used (generated on first use, with a
progress bar).  A bad recording or configuration ends with one line on stderr
and exit status 2.
"""

from __future__ import annotations

import errno
import sys
import time

from pipeline.errors import ArgumentParser, InputError, number_in, whole_number


#: the port served on when --port is not given (the next free one when it is taken)
DEFAULT_PORT = 8080


def check_port_free(host: str, port: int) -> None:
    """An :class:`InputError` naming ``--port`` when ``port`` on ``host`` is taken."""
    import socket
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)     # (as the server binds: a port in
        try:                                                         # TIME_WAIT is free, a listener is not)
            s.bind((host, port))
        except OSError as e:
            if e.errno in (errno.EADDRINUSE, errno.EACCES):
                raise InputError("--port", None, f"{port} is taken (leave --port out to serve on the next free "
                                 "one)" if e.errno == errno.EADDRINUSE else
                                 f"{port} needs more rights than this user has") from None
            raise InputError("--host", None, f"cannot serve on {host}: {e.strerror or e}") from None


def main(argv=None) -> int:
    ap = ArgumentParser(prog="python -m app", description="Stereo terrain planner: the viser web app.")
    ap.add_argument("recording", nargs="?", help="recording folder or demo name (default: the first demo)")
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--port", type=whole_number(1, 65535), default=None,
                    help="port (default 8080, or the next free one if it is taken; a port given here must be free)")
    ap.add_argument("--config", metavar="FILE.toml", help="parameters file (TOML)")
    ap.add_argument("--set", metavar="section.key=value", action="append", default=[],
                    help="override parameters: --set a.b=1 c.d=2, or --set repeated")
    ap.add_argument("--light", action="store_true", help="cheap rendering (no environment map), for software WebGL")
    ap.add_argument("--pixel-ratio", type=number_in(0.25, 4.0), metavar="R",
                    help="the printed URL asks the browser to draw R pixels per CSS pixel (viser's fixedDpr; "
                         "default: the screen's own); with 0.5, edits in software WebGL met their latency target in "
                         "every run the README lists and clicks in most, in a softer 3-D view")
    args = ap.parse_args(argv)
    port = DEFAULT_PORT if args.port is None else args.port
    try:
        from pipeline.params import Params
        params = Params.load(args.config, args.set)
        from app.core import App, check_host, default_recording, resolve_recording
        check_host(args.host)               # (before a demo is rendered for it)
        rec = resolve_recording(args.recording, progress=True) if args.recording else default_recording(progress=True)
        from pipeline.recording import open_recording
        from pipeline.session import check_search_range_fits
        # refuse a bad recording, or parameters its images cannot take, before serving anything
        check_search_range_fits(open_recording(rec), params)
        if args.port is not None:       # (asked for: another port would be a different server to a caller)
            check_port_free(args.host, args.port)
        app = App(rec, host=args.host, port=port, params=params, light=args.light,
                  pixel_ratio=args.pixel_ratio, verbose=False)
    except InputError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if app.server.get_port() != port:
        if args.port is not None:      # (taken between the check and the start)
            app.stop()
            print(f"error: --port: {port} is taken (leave --port out to serve on the next free one)",
                  file=sys.stderr)
            return 2
        print(f"port {port} is taken: serving on {app.server.get_port()} instead", flush=True)
    print(f"stereo planner app: {app.url}  (recording {rec}; Ctrl+C to stop)", flush=True)
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        app.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
