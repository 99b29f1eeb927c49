"""``stemu``: the command line. Thin: it parses arguments and calls one function per command.

Each command's implementation lives with its concept (``module:function`` below, imported
lazily so ``stemu --help`` is instant and a broken optional piece does not break the rest).
This module is the application entry point; it is the one place in ``emulator`` that may
reach ``firmware_bridge`` (lazily), because running a session needs links.
"""

from __future__ import annotations

import argparse
import importlib
import sys

__all__ = ["build_parser", "main"]

COMMANDS = {
    "demo": "emulator.app.commands:cli_demo",
    "run": "emulator.app.commands:cli_run",
    "devices": "emulator.app.commands:cli_devices",
    "validate": "emulator.app.scenario_cli:cli_validate",
    "catalog": "emulator.app.scenario_cli:cli_catalog",
    "replay": "emulator.app.replay:cli_replay",
    "report": "emulator.app.report:cli_report",
    "campaign": "emulator.app.campaign:cli_campaign",
}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="stemu",
        description="Hardware-in-the-loop star tracker emulator (Arcsec Sagitta, ST-16RT2) with MuJoCo dynamics.",
    )
    sub = p.add_subparsers(dest="command", metavar="COMMAND", required=True)

    demo = sub.add_parser("demo", help="run the default closed-loop scenario with the reference flight computer")
    demo.add_argument("--duration", type=float, default=None, help="simulated seconds (default: the scenario's)")

    run = sub.add_parser("run", help="run a scenario; prints every link it opened before the first frame")
    run.add_argument("scenario", help="scenario TOML file or the name of a shipped scenario (e.g. hold)")
    run.add_argument("--link", action="append", default=[], metavar="NAME=URL",
                     help="override a link, e.g. tracker=pty:///tmp/stemu/sagitta, wheels=tcp://127.0.0.1:5001")
    run.add_argument("--pacing", choices=("realtime", "lockstep"), default=None)
    run.add_argument("--record", metavar="FILE.mcap", default=None, help="record truth, outputs and bytes to MCAP")
    run.add_argument("--images", action="store_true", help="also record the rendered images (compressed)")
    run.add_argument("--full-image-every", type=int, default=None, metavar="N",
                     help="with --images: a windowed tracking frame is recorded as a full frame (rendered "
                          "beside it, the windows' pixels as read) at least every N frames; 0: as read "
                          "(zeros outside the windows); default: the tracker's search interval")
    run.add_argument("--duration", type=float, default=None, help="simulated seconds (default: the scenario's)")
    run.add_argument("--obc", choices=("reference", "external", "none"), default=None,
                     help="who reads the tracker: the reference flight computer, yours, or nobody")
    run.add_argument("--no-cpu-isolation", action="store_true",
                     help="real time: do not pin the frame threads to one CPU and the kernel's pty workers to "
                          "the others (done by default when permitted: root)")
    _live_arguments(run, images=True)

    sub.add_parser("devices", help="list the emulator's stable device links (e.g. /tmp/stemu/*) and their targets")

    val = sub.add_parser("validate", help="check a scenario file without running it")
    val.add_argument("scenario")

    cat = sub.add_parser("catalog", help="build (or show) the cached navigation catalogue and pattern databases")
    cat.add_argument("--mag-limit", type=float, default=6.0)
    cat.add_argument("--epoch", type=float, default=2026.0)

    rep = sub.add_parser("replay", help="replay a recording to a flight computer, or verify it byte for byte")
    rsub = rep.add_subparsers(dest="replay_command", metavar="ACTION", required=True)
    serve = rsub.add_parser("serve", help="play the recorded tracker bytes to a flight computer (no simulation)")
    serve.add_argument("recording")
    serve.add_argument("--link", default="pty://", help="where to serve (pty://, serial://..., tcp://...)")
    serve.add_argument("--timing", choices=("original", "fast"), default="original")
    _live_arguments(serve, images=False)
    verify = rsub.add_parser("verify", help="re-run the scenario from the recorded inbound bytes; compare outbound")
    verify.add_argument("recording")

    report = sub.add_parser("report", help="plots and a markdown summary of a recording")
    report.add_argument("recording")
    report.add_argument("--out", default=None, help="output folder (default: next to the recording)")

    camp = sub.add_parser("campaign", help="run a Monte Carlo campaign of a scenario with dispersions")
    camp.add_argument("campaign", help="campaign TOML file")
    camp.add_argument("--dask", default=None, metavar="URL|local", help="Dask cluster: tcp://host:8786 or local")
    camp.add_argument("--workers", type=int, default=None, help="local worker processes (default: all cores)")
    camp.add_argument("--out", default=None, help="output folder for the table and the report")
    camp.add_argument("--only", type=int, default=None, metavar="RUN",
                      help="re-run one run of the campaign alone and print its draws, seeds and metrics")
    return p


def _live_arguments(parser: argparse.ArgumentParser, *, images: bool) -> None:
    parser.add_argument("--live", nargs="?", const="127.0.0.1:8765", default=None, metavar="HOST:PORT",
                        help="serve a live view to the Foxglove app over WebSocket (default 127.0.0.1:8765)")
    parser.add_argument("--live-allow-remote", action="store_true",
                        help="let --live listen on a non-loopback address (the server is unauthenticated)")
    if images:
        parser.add_argument("--live-image-every", type=int, default=None, metavar="N",
                            help="publish the image every N frames (default: about 2 images a second)")


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    target = COMMANDS[args.command]
    module_name, func_name = target.split(":")
    try:
        func = getattr(importlib.import_module(module_name), func_name)
    except (ImportError, AttributeError) as exc:
        print(f"stemu {args.command}: this command is not available in this installation ({exc})", file=sys.stderr)
        return 2
    try:
        return int(func(args) or 0)
    except KeyboardInterrupt as exc:  # a stop signal before the run could stop by itself
        name = getattr(exc, "name", "SIGINT")
        print(f"stemu: interrupted by {name} before the frame loop started", file=sys.stderr)
        return 128 + getattr(exc, "signum", 2)
    except Exception as exc:  # one clear line, not a traceback from deep inside
        from emulator.app.errors import user_message

        message = user_message(exc)
        if message is None:
            raise
        print(f"stemu {args.command}: {message}", file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
