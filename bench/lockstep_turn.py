"""Where the flight computer's lockstep turn goes: the emulator's side of each wheel request.

    PYTHONPATH=$PWD .venv/bin/python bench/lockstep_turn.py [--duration 20] [--root DIR]

Runs ``make demo``'s scenario (``scenarios/slew.toml``, lockstep, the reference flight computer
in its own process over ptys) and stamps, in the emulator's process (``perf_counter_ns``), the
start and end of each turn (``LockstepPacer.wait_for_reply``: from the telemetry push until the
last wheel write arrived), each read that brought wheel bytes (``r``), each reply handed to the
link (``x``) and the end of each wheel service (``e``). For the turns with the most common
pattern (four speed reads, one reply each, then the burst of four torque writes) it prints the
median of every interval, e.g. ``r->x`` (the emulator's work from a request's bytes to its
reply), ``x->e`` (the rest of that service: the other wheels decode the frame), ``e->r`` (until
the next bytes: the flight computer's turnaround, or its control cycle before the burst), and
the emulator's thread CPU per turn. Wall-clock figures: print ``bench/machine.py``'s line and
the load with them, and compare runs only within one session. ``--root DIR`` measures the code in
DIR (e.g. main, alternating with this tree's runs).
"""

from __future__ import annotations

import argparse
import collections
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))  # bench/: machine.py


def main() -> int:
    from machine import calibration_line

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--root", type=Path, default=Path(__file__).resolve().parent.parent)
    args = ap.parse_args()
    root = args.root.resolve()
    sys.path.insert(0, str(root))
    import firmware_bridge.endpoints as endpoints
    import firmware_bridge.pacing as pacing
    from emulator.app.session import run_session
    from emulator.sim.scenario import load_scenario

    print(calibration_line(), flush=True)
    log: list[tuple[str, int]] = []
    cpu: list[int] = []
    service = endpoints.WheelEndpoint.service

    def timed_service(self, t_ns, prepare=None):
        if not getattr(self, "_bench_wrapped", False):
            self._bench_wrapped = True
            read, write = self.link.read, self._write

            def stamped_read(*a, **k):
                data = read(*a, **k)
                if data:
                    log.append(("r", time.perf_counter_ns()))
                return data

            def stamped_write(data):
                log.append(("x", time.perf_counter_ns()))
                return write(data)

            self.link.read, self._write = stamped_read, stamped_write
        served = service(self, t_ns, prepare)
        if served:
            log.append(("e", time.perf_counter_ns()))
        return served

    wait = pacing.LockstepPacer.wait_for_reply

    def timed_wait(self, *a, **k):
        log.append(("T", time.perf_counter_ns()))
        c = time.thread_time_ns()
        try:
            return wait(self, *a, **k)
        finally:
            cpu.append(time.thread_time_ns() - c)
            log.append(("T", time.perf_counter_ns()))

    endpoints.WheelEndpoint.service, pacing.LockstepPacer.wait_for_reply = timed_service, timed_wait
    try:
        with open(os.devnull, "w") as devnull:
            summary = run_session(load_scenario(root / "scenarios" / "slew.toml"), None, "lockstep",
                                  duration_s=args.duration, obc_stderr=devnull, print_links=None)
    finally:
        endpoints.WheelEndpoint.service, pacing.LockstepPacer.wait_for_reply = service, wait
    turns, current = [], None
    for kind, t in log:
        if kind == "T" and current is None:
            current = [(kind, t)]
        elif current is not None:
            current.append((kind, t))
            if kind == "T":
                turns.append(current)
                current = None
    turns = turns[5:]  # start-up
    patterns = collections.Counter("".join(k for k, _ in turn) for turn in turns)
    pattern = patterns.most_common(1)[0][0]
    rows = np.array([[t for _, t in turn] for turn in turns if "".join(k for k, _ in turn) == pattern])
    print(f"code: {root}; speed {summary.loop.pacing.real_time_factor:.2f}x real time, load average "
          f"{os.getloadavg()[0]:.2f}; {len(rows)} of {len(turns)} turns have the pattern {pattern} "
          "(T turn, r bytes read, x reply written, e service done)")
    steps = np.median(np.diff(rows, axis=1), axis=0) / 1e6
    print("  " + ", ".join(f"{a}->{b} {ms:.3f}" for a, b, ms in zip(pattern[:-1], pattern[1:], steps, strict=True))
          + " ms (medians)")
    print(f"  turn: wall median {np.median(rows[:, -1] - rows[:, 0]) / 1e6:.3f} ms; the emulator's thread CPU "
          f"in it median {np.median(cpu[5:]) / 1e6:.3f} ms")
    print(calibration_line())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
