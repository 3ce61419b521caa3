"""``hil view RUN_DIR``: the live console's page on a finished run, with a time slider."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from hil.config.files import read_text
from hil.errors import ConfigError


def view_page_factory(run_dir: str | Path):
    """``() -> LivePage`` for a finished run folder (its ``trace.csv`` or ``trace.mf4``,
    ``summary.json`` and platform geometry)."""
    from hil.analysis.recording import read_trace
    from hil.live.page import LivePage
    from hil.platform.kinematics import load_platform

    run_dir = Path(run_dir)
    if (run_dir / "trace.csv").is_file():
        trace = read_trace(run_dir / "trace.csv")
    elif (run_dir / "trace.mf4").is_file():
        from hil.analysis.mdf import read_trace_mf4
        trace = read_trace_mf4(run_dir / "trace.mf4")
    else:
        raise ConfigError(f"{run_dir}: not a run folder (no trace.csv or trace.mf4)")
    if trace[2].shape[0] == 0:
        raise ConfigError(f"{run_dir}: the trace has no rows")
    summary = {}
    if (run_dir / "summary.json").is_file():
        try:
            summary = json.loads(read_text(run_dir / "summary.json", what="JSON file"))
        except (json.JSONDecodeError, RecursionError) as exc:
            raise ConfigError(f"{run_dir / 'summary.json'}: cannot read: {exc}") from None
    geometry = ((summary.get("config") or {}).get("platform") or {}).get("geometry")
    cfg = load_platform(geometry if geometry and Path(geometry).is_file() else None)
    title = f"hil view: {run_dir.name}"
    return lambda: LivePage(cfg, trace=trace, summary=summary, title=title)


def main_view(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="hil view", description="Open the console page on a finished run "
                                     "(served on 127.0.0.1; Ctrl-C stops).")
    parser.add_argument("run_dir", help="a run folder (with trace.csv or trace.mf4)")
    parser.add_argument("--port", type=int, default=8050, help="TCP port (default 8050; 0 = any free port)")
    parser.add_argument("--host", default="127.0.0.1", help="listen address; anything but 127.0.0.1 needs the "
                        "printed one-time token (e.g. --host 0.0.0.0 for the lab network)")
    parser.add_argument("--no-browser", action="store_true", help="do not open a browser")
    parser.add_argument("--serve-s", type=float, default=None, help=argparse.SUPPRESS)   # tests: stop after S s
    args = parser.parse_args(argv)
    from hil.live.server import LiveServer

    server = LiveServer(view_page_factory(args.run_dir), host=args.host, port=args.port).start()
    print(f"hil view: serving {args.run_dir} at {server.url}", flush=True)
    if server.token:
        print(f"hil view: one-time token {server.token} (required from other machines)", flush=True)
    if not args.no_browser:
        import webbrowser
        webbrowser.open(server.url)
    try:
        t_end = None if args.serve_s is None else time.monotonic() + args.serve_s
        while t_end is None or time.monotonic() < t_end:
            time.sleep(0.2)
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()
    return 0
