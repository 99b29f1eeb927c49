"""One whole emulator frame, open loop: dynamics + sky + render + detect + identify + attitude.

    .venv/bin/python bench/frame.py [--duration 60]

Runs the default scenario (what ``bench/realtime.py`` streams) twice in the same process,
stepping the two simulations alternately frame by frame so that both see the same machine
load: once with windowed TRACKING (the tracker's default: windows around the predicted stars,
a full frame every ``search_interval`` frames) and once with windowing off (every frame read and
processed in full, the code before issue 17). Per ``Simulation.step_frame()`` it measures the
wall time (``perf_counter``), the frame thread's CPU (``thread_time``) and the whole process's
CPU (``process_time``: the renderer's noise worker too), and prints the medians of

* windowed TRACKING frames (``readout == "tracking"``) of the windowed run,
* full-frame frames: the TRACKING frames of the run with windowing off,

and their ratios (the issue's floor: a TRACKING frame <= 0.25x a full-frame frame, on the frame
thread and in total CPU); "firmware CPU" is the tracker's share of the frame thread (``plan`` +
``process``: detection, identification, attitude), the part of the frame this issue's firmware
side changes. The renderer renders only the windows (``Renderer.render(..., windows=...)``).

The two simulations share the process's one noise worker (``emulator.sensor.noise``): after a
full frame the full-frame run's worker draws its next megapixel of noise (~2-3 ms CPU), which
ran while the windowed run stepped and was counted in the windowed frames' process CPU
(session 6: process CPU ~1-2.5 ms above frame-thread CPU in windowed frames whose own worker is
idle). Each step is therefore followed by a wait until the worker is idle, and a step's process
CPU runs to the end of that wait: what the worker draws after a frame counts in that frame
(wall and frame-thread CPU stop when ``step_frame`` returns).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def _sim(duration_s: float, windowed: bool):
    from emulator.sim.loop import Simulation
    from emulator.sim.scenario import scenario_from_dict

    sim = Simulation(scenario_from_dict({"name": "frame-bench", "seed": 11, "duration_s": duration_s,
                                         "flight_computer": {"kind": "external"}}))
    sim.tracker.settings = dataclasses.replace(sim.tracker.settings, windowed=windowed)
    return sim


def _timed_firmware(sim) -> list:
    """Wrap the simulation's tracker so that its plan + process frame-thread CPU is summed per frame."""
    acc = [0]
    tracker = sim.tracker
    for name in ("plan", "process"):
        f = getattr(tracker, name)

        def timed(*a, _f=f, **k):
            t = time.thread_time_ns()
            try:
                return _f(*a, **k)
            finally:
                acc[0] += time.thread_time_ns() - t
        setattr(tracker, name, timed)
    return acc


def _worker_idle() -> None:
    """Wait until the process's noise worker (one thread, first in, first out) is idle."""
    from emulator.sensor.noise import _pool

    _pool().submit(int).result()


def _step(sim, rows: list, fw: list) -> None:
    fw[0] = 0
    w, t, p = time.perf_counter_ns(), time.thread_time_ns(), time.process_time_ns()
    fr = sim.step_frame()
    wall, thread = time.perf_counter_ns() - w, time.thread_time_ns() - t
    _worker_idle()  # this frame's work ahead is counted here, not in the other run's next frame
    rows.append((wall / 1e6, thread / 1e6, (time.process_time_ns() - p) / 1e6, fw[0] / 1e6, fr.output.mode,
                 fr.output.readout, fr.output.n_windows))


def main() -> int:
    from machine import calibration_line

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0)
    args = ap.parse_args()
    print(calibration_line())
    win, full = _sim(args.duration, True), _sim(args.duration, False)
    fw_w, fw_f = _timed_firmware(win), _timed_firmware(full)
    rw: list = []
    rf: list = []
    while not (win.done() and full.done()):
        if not win.done():
            _step(win, rw, fw_w)
        if not full.done():
            _step(full, rf, fw_f)
    tracking = np.array([r[:4] for r in rw[1:] if r[5] == "tracking"])
    searches = np.array([r[:4] for r in rw[1:] if r[5] != "tracking"])
    full_frames = np.array([r[:4] for r in rf[1:] if r[4] == "TRACKING"])
    print(f"{len(rw)} + {len(rf)} frames, load average {os.getloadavg()[0]:.2f}; renderer "
          "renders the windows only")
    print(f"windowed run: {len(tracking)} windowed TRACKING frames (median {np.median([r[6] for r in rw if r[6]]):.0f}"
          f" windows), {len(searches)} full-frame frames (search / lost-in-space)")
    names = ("wall", "frame-thread CPU", "process CPU", "firmware CPU")
    for label, a in (("windowed TRACKING frame", tracking), ("full-frame frame", full_frames),
                     ("windowed run's full frames", searches)):
        if len(a):
            print(f"  {label:27s} " + ", ".join(f"{n} median {np.median(a[:, i]):6.2f} ms (p99 "
                                                 f"{np.percentile(a[:, i], 99):6.2f})" for i, n in enumerate(names)))
    ratios = [np.median(tracking[:, i]) / np.median(full_frames[:, i]) for i in range(4)]
    print("ratio windowed TRACKING / full-frame (medians): " + ", ".join(
        f"{n} {r:.3f}" for n, r in zip(names, ratios, strict=True)) + "  (floor <= 0.25: frame thread, process CPU)")
    print(calibration_line())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
