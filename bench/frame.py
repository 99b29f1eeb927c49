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

Each simulation runs in a process of its own (spawned; the parent steps them alternately,
``--block`` frames at a time (10), and waits for each), so that "process CPU" is that
simulation's own: its frame
thread's CPU in the step plus its noise worker's CPU until its next step (the worker draws the
next frame's field ahead, while the other simulation steps). Until session 7 the two ran in one
process, whose ``process_time`` billed one simulation's worker to the other's frame (the
full-frame run's 1 Mpx draw-ahead fell in the windowed frame's step, inflating the numerator
and deflating the denominator); ``--one-process`` still measures that way. Blocks and not single
frames: a windowed frame right after the other simulation's full frame starts with cold caches,
which a run alone does not have (it costs the small windowed frame far more than the full one).
The amortised line
adds the windowed run's periodic full-frame searches: CPU per TRACKING-mode frame over all of
them, against the full-frame run's.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path

import numpy as np

# the code measured: this checkout, or another one (``--root DIR``, e.g. main, for a ratio in the
# same session; passed to the spawned simulations through the environment)
ROOT = Path(os.environ.get("FRAME_BENCH_ROOT") or Path(__file__).resolve().parent.parent).resolve()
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


def _step(sim, rows: list, fw: list) -> None:
    fw[0] = 0
    w, t, p = time.perf_counter_ns(), time.thread_time_ns(), time.process_time_ns()
    fr = sim.step_frame()
    rows.append([(time.perf_counter_ns() - w) / 1e6, (time.thread_time_ns() - t) / 1e6,
                 (time.process_time_ns() - p) / 1e6, fw[0] / 1e6, fr.output.mode, fr.output.readout,
                 fr.output.n_windows])


def _child(conn, duration_s: float, windowed: bool) -> None:
    """One simulation in this (forked) process: a frame per message, its rows at the end. The
    CPU of this process's other threads (the noise worker) between two steps is added to the
    process CPU of the frame before (what it drew ahead was that frame's work)."""
    sim = _sim(duration_s, windowed)
    fw = _timed_firmware(sim)
    rows: list = []
    import emulator

    conn.send(str(Path(emulator.__file__).resolve().parent.parent))
    p0, t0 = time.process_time_ns(), time.thread_time_ns()
    while n := conn.recv():
        for _ in range(n):
            if sim.done():
                break
            side = (time.process_time_ns() - p0) - (time.thread_time_ns() - t0)
            if rows:
                rows[-1][2] += side / 1e6
            _step(sim, rows, fw)
            p0, t0 = time.process_time_ns(), time.thread_time_ns()
        conn.send(not sim.done())
    side = (time.process_time_ns() - p0) - (time.thread_time_ns() - t0)
    if rows:
        rows[-1][2] += side / 1e6
    conn.send(rows)


def _run_processes(duration_s: float, block: int) -> tuple[list, list]:
    import multiprocessing as mp

    ctx = mp.get_context("spawn")  # not fork: OpenCV's and the parent's threads do not survive a fork
    pipes, procs = [], []
    for windowed in (True, False):
        parent, child = ctx.Pipe()
        proc = ctx.Process(target=_child, args=(child, duration_s, windowed), daemon=True)
        proc.start()
        pipes.append(parent)
        procs.append(proc)
    roots = {conn.recv() for conn in pipes}  # built and warmed up: the code they run
    print(f"simulations run the code in {', '.join(sorted(roots))}")
    running = [True, True]
    while any(running):
        for i, conn in enumerate(pipes):
            if running[i]:
                conn.send(block)
                running[i] = conn.recv()
    out = []
    for conn, proc in zip(pipes, procs, strict=True):
        conn.send(0)
        out.append(conn.recv())
        proc.join()
    return out[0], out[1]


def _run_one_process(duration_s: float) -> tuple[list, list]:
    win, full = _sim(duration_s, True), _sim(duration_s, False)
    fw_w, fw_f = _timed_firmware(win), _timed_firmware(full)
    rw: list = []
    rf: list = []
    while not (win.done() and full.done()):
        if not win.done():
            _step(win, rw, fw_w)
        if not full.done():
            _step(full, rf, fw_f)
    return rw, rf


def main() -> int:
    from machine import calibration_line

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--block", type=int, default=10,
                    help="frames each simulation steps before the other's turn (1: frame by frame, each frame "
                         "then starts with the caches the other simulation left)")
    ap.add_argument("--root", type=Path, help="measure the code in DIR instead of this checkout")
    ap.add_argument("--one-process", action="store_true",
                    help="both simulations in one process (the bench before session 7: process CPU cross-billed)")
    args = ap.parse_args()
    if args.root is not None:
        os.environ["FRAME_BENCH_ROOT"] = str(args.root.resolve())
        sys.path.insert(0, str(args.root.resolve()))
    print(f"code: {os.environ.get('FRAME_BENCH_ROOT') or ROOT}")
    print(calibration_line())
    rw, rf = _run_one_process(args.duration) if args.one_process else _run_processes(args.duration, max(args.block, 1))
    tracking = np.array([r[:4] for r in rw[1:] if r[5] == "tracking"])
    searches = np.array([r[:4] for r in rw[1:] if r[5] != "tracking"])
    full_frames = np.array([r[:4] for r in rf[1:] if r[4] == "TRACKING"])
    in_tracking = np.array([r[:4] for r in rw[1:] if r[4] == "TRACKING"])
    how = "one process, frame by frame" if args.one_process else f"a process per simulation, blocks of {args.block}"
    print(f"{len(rw)} + {len(rf)} frames, load average {os.getloadavg()[0]:.2f}; {how}; renderer renders the windows "
          "only")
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
    amort = [np.mean(in_tracking[:, i]) / np.mean(full_frames[:, i]) for i in range(1, 4)]
    print("amortised, every TRACKING-mode frame of the windowed run (searches included) / the full-frame run's "
          "(means): " + ", ".join(f"{n} {r:.3f}" for n, r in zip(names[1:], amort, strict=True)))
    print(calibration_line())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
