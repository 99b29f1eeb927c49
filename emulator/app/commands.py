"""The session commands of ``stemu``: ``run``, ``demo`` and ``devices``.

``stemu run SCENARIO`` runs :func:`emulator.app.session.run_session` (or, with ``--record``,
:func:`emulator.app.record.record_session`) with the live status line; ``stemu demo`` runs the
shipped closed-loop slew with the reference flight computer and checks the attitudes it decoded
against the truth; ``stemu devices`` lists the stable device links under ``/tmp/stemu``.
"""

from __future__ import annotations

import logging
import math
import os
import sys

import numpy as np

from emulator.app.session import run_session, unix_us
from emulator.app.signals import stop_signals
from emulator.app.status import LiveStatus
from firmware_bridge.errors import UrlError

__all__ = ["cli_demo", "cli_devices", "cli_run"]

log = logging.getLogger("firmware_bridge")


def _setup_logging() -> None:
    if not log.handlers:
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter("stemu: %(message)s"))
        log.addHandler(handler)
        log.setLevel(logging.INFO)


def _parse_links(items: list[str]) -> dict[str, str]:
    out = {}
    for item in items:
        name, sep, url = item.partition("=")
        if not sep or not name or not url:
            raise UrlError(f"--link must be NAME=URL (e.g. tracker=pty:///tmp/stemu/sagitta), got {item!r}")
        out[name] = url
    return out


def _load(name_or_path: str):
    from pathlib import Path

    from emulator.sim.scenario import load_scenario

    path = Path(name_or_path)
    if not path.exists():
        shipped = Path(__file__).resolve().parents[2] / "scenarios" / f"{name_or_path}.toml"
        if shipped.exists():
            path = shipped
    return load_scenario(path)


def cli_run(args) -> int:
    _setup_logging()
    scenario = _load(args.scenario)
    pacing = args.pacing or ("lockstep" if (args.obc or scenario.flight_computer.kind) == "reference"
                             else "realtime")
    record = getattr(args, "record", None)
    status = LiveStatus(args.duration or scenario.duration_s, pacing)
    live = _start_live(args, scenario, pacing)
    on_frame, extra = (status, {}) if live is None else (_both(status, live), {
        "listeners": [live], "on_event": live.on_event, "keep_images": True})
    if getattr(args, "no_cpu_isolation", False):
        extra["cpu_isolation"] = False
    with stop_signals() as stop:
        try:
            if record:
                from emulator.app.record import record_session

                summary = record_session(scenario, record, images=bool(getattr(args, "images", False)),
                                         pacing=pacing, links=_parse_links(args.link), duration_s=args.duration,
                                         obc=args.obc, on_frame=on_frame, stop=stop,
                                         full_image_every=getattr(args, "full_image_every", None), **extra)
                print(f"recorded to {record}" + (" (with images)" if getattr(args, "images", False) else ""))
            else:
                if getattr(args, "images", False):
                    log.warning("--images has no effect without --record FILE.mcap")
                summary = run_session(scenario, _parse_links(args.link), pacing, duration_s=args.duration,
                                      obc=args.obc, on_frame=on_frame, stop=stop, **extra)
        finally:
            status.close()
            if live is not None:
                live.close()
                print(live.summary())
        for line in summary.lines():
            print(line, flush=True)
    return summary.exit_status


def _start_live(args, scenario, pacing: str):
    """The ``--live`` server of ``stemu run`` (``None`` without ``--live``); prints where it listens."""
    address = getattr(args, "live", None)
    if address is None:
        return None
    import dataclasses

    from emulator.app.live import LiveServer

    if args.duration is not None:
        scenario = dataclasses.replace(scenario, duration_s=args.duration)
    if args.link:
        scenario = scenario.with_links(_parse_links(args.link))
    live = LiveServer(scenario, address, allow_remote=bool(getattr(args, "live_allow_remote", False)),
                      image_every=getattr(args, "live_image_every", None), realtime=pacing == "realtime")
    print(live.describe(), flush=True)
    return live


def _both(first, second):
    def on_frame(result, t_out_ns: int) -> None:
        first(result, t_out_ns)
        second.on_frame(result, t_out_ns)

    return on_frame


DEMO_DURATION_S = 40.0  # long enough for the shipped slew to settle (the scenario file is short for tests)


def cli_demo(args) -> int:
    """The README's main job: the shipped closed-loop scenario with the reference flight computer.

    Besides the session summary it prints how well the flight computer's *decoded* attitudes
    (read back from the bytes it received) agree with the MuJoCo truth of the same frames.
    """
    import tempfile

    _setup_logging()
    from emulator.sim.scenario import scenario_from_dict

    try:
        scenario = _load("slew")
    except Exception:  # noqa: BLE001 - fall back to the built-in demo if no shipped file
        scenario = scenario_from_dict(DEMO_SCENARIO, source="<built-in demo>")
    truth: dict[int, tuple] = {}

    def on_frame(result, _t) -> None:
        truth[result.truth.t_ns // 1000] = result.truth.body_from_icrf_xyzw

    with tempfile.TemporaryDirectory(prefix="stemu-demo-") as tmp, stop_signals() as stop:
        log = os.path.join(tmp, "attitudes.txt")
        summary = run_session(scenario, None, "lockstep", duration_s=getattr(args, "duration", None) or DEMO_DURATION_S,
                              on_frame=on_frame, obc_overrides={"attitude_log": log}, stop=stop)
        for line in summary.lines():
            print(line)
        print(_decoded_vs_truth(log, truth, unix_us(scenario.epoch_utc)))
    return summary.exit_status


def _decoded_vs_truth(log_path: str, truth: dict[int, tuple], epoch_us: int) -> str:
    """One line: the OBC's decoded attitudes against the truth of the frames they came from."""
    from scipy.spatial.transform import Rotation

    try:
        with open(log_path) as fobj:
            rows = [line.split() for line in fobj if line.strip()]
    except OSError:
        return "reference flight computer decoded no attitude (no log)"
    errors = []
    for wire_us, valid, *q in rows:
        t_us = int(wire_us) - epoch_us
        if valid == "1" and t_us in truth:
            d = Rotation.from_quat([float(v) for v in q]) * Rotation.from_quat(truth[t_us]).inv()
            errors.append(d.magnitude() * 180 / math.pi * 3600)
    if not errors:
        return f"reference flight computer decoded {len(rows)} solutions, none valid"
    e = np.asarray(errors)
    return (f"reference flight computer decoded {len(rows)} solutions ({len(e)} valid); attitude vs MuJoCo truth: "
            f"median {np.median(e):.1f}, p99 {np.percentile(e, 99):.1f}, max {e.max():.1f} arcsec")


def cli_devices(args) -> int:
    from pathlib import Path

    base = Path("/tmp/stemu")
    if not base.is_dir():
        print("no stable device links (/tmp/stemu does not exist)")
        return 0
    for entry in sorted(base.iterdir()):
        target = os.readlink(entry) if entry.is_symlink() else "(not a symlink)"
        alive = os.path.exists(entry)
        print(f"{entry} -> {target}{'' if alive else ' (stale)'}")
    return 0


DEMO_SCENARIO = {
    "name": "demo-slew",
    "seed": 7,
    "duration_s": 60.0,
    "links": {"tracker": "pty://", "wheels": "pty://"},
    "flight_computer": {"kind": "reference", "controller": "slew",
                        "target_xyzw": [0.0, 0.0, math.sin(math.radians(15)), math.cos(math.radians(15))]},
}
