"""The tracker firmware alone on captured frames: CPU per frame, a profile, and an output check.

    PYTHONPATH=$PWD .venv/bin/python bench/frame_firmware.py [--duration 20] [--scenario slew|FILE.toml]
        [--capture F.pkl] [--save-outputs OUT.pkl] [--compare OUT.pkl] [--profile N] [--repeats 3]

Runs ``bench/frame.py``'s scenario (seed 11, the default spacecraft, windowed TRACKING) once as
a ``Simulation`` and keeps every frame the tracker was given (the image as read out, time,
blinding, observer velocity, exposure); ``--scenario slew`` takes ``bench/frame_parts.py
--tracking-only``'s frames instead (the slew demo turning at 0.3 deg/s open loop, no periodic
search), ``--scenario FILE.toml`` a shipped scenario as it is. Then it replays those frames
through a fresh :class:`~emulator.firmware.tracker.Tracker` (same catalogue, camera and
settings), frame by frame ``plan`` + ``process`` as the loop calls them, and prints the frame thread's CPU per frame
(medians over frames of the minimum over ``--repeats`` replays), split by readout (windowed
TRACKING, full-frame search, lost-in-space...).

``--capture F.pkl`` keeps the frames in a file (made if absent, read if present), so that two
code versions replay the same frames; ``--save-outputs`` writes the replay's ``TrackerOutput``
list, ``--compare`` checks it against one written earlier (discrete fields equal, floats within
a tolerance) -- "all tracker outputs identical" before/after a change. ``--profile N`` prints
cProfile's top N functions (thread CPU) of one replay of the frames; a sampling profile of the
compiled calls in place is ``py-spy record -r 2000 -f raw`` on a replay loop (session 7).
"""

from __future__ import annotations

import argparse
import cProfile
import dataclasses
import os
import pickle
import pstats
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def capture(duration_s: float, scenario: str = "frame") -> dict:
    from emulator.sim.loop import Simulation
    from emulator.sim.scenario import load_scenario, scenario_from_dict

    if scenario == "slew":  # bench/frame_parts.py --tracking-only's frames: the slew demo turning open loop
        sim = Simulation(dataclasses.replace(load_scenario(ROOT / "scenarios" / "slew.toml"), duration_s=duration_s))
        sim.spacecraft.data.qvel[3:6] = np.radians([0.3, 0.0, 0.0])
        sim.tracker.settings = dataclasses.replace(sim.tracker.settings, search_interval=0)
    elif scenario.endswith(".toml"):  # a shipped scenario as it is (flight computer and all)
        sim = Simulation(dataclasses.replace(load_scenario(Path(scenario)), duration_s=duration_s))
    elif scenario != "frame":
        raise SystemExit(f"--scenario must be frame, slew or a scenario file (.toml), got {scenario!r}")
    else:
        sim = Simulation(scenario_from_dict({"name": "frame-bench", "seed": 11, "duration_s": duration_s,
                                             "flight_computer": {"kind": "external"}}))
    tracker = sim.tracker
    frames: list = []
    process = tracker.process

    def keep(image, t_ns, *, blinded_by=None, observer_velocity_icrf_m_s=None, readout=None):
        exposure = tracker._state.planned[2] if tracker._state.planned is not None else None
        v = None if observer_velocity_icrf_m_s is None else np.array(observer_velocity_icrf_m_s, dtype=float)
        frames.append((np.array(image, copy=True), int(t_ns), blinded_by, v, exposure))
        return process(image, t_ns, blinded_by=blinded_by, observer_velocity_icrf_m_s=observer_velocity_icrf_m_s,
                       readout=readout)

    tracker.process = keep
    outputs = []
    while not sim.done():
        outputs.append(sim.step_frame().output)
    # the warm-up frame (Simulation's first, not stepped) is not kept: it ran before the wrap
    return {"frames": frames, "settings": tracker.settings, "outputs": outputs, "catalog": tracker.catalog,
            "camera": tracker.camera}


def make_tracker(data: dict):
    from emulator.firmware.tracker import Tracker

    t = Tracker(data["catalog"], data["camera"], data["settings"])
    t.warm_up()
    return t


def replay(tracker, frames: list, times: list | None = None) -> list:
    outs = []
    for i, (image, t_ns, blinded, v, exposure) in enumerate(frames):
        c = time.thread_time_ns()
        readout = tracker.plan(t_ns, exposure)
        out = tracker.process(image, t_ns, blinded_by=blinded, observer_velocity_icrf_m_s=v, readout=readout)
        if times is not None:
            times[i] = min(times[i], time.thread_time_ns() - c)
        outs.append(out)
    return outs


def compare(a: list, b: list, tol: float) -> tuple[int, dict, list]:
    """(number of equal outputs, largest float difference per field, first differing frames):
    discrete fields (and the catalogue ids of ``matched``) must be equal, floats within ``tol``."""
    worst: dict = {}
    bad = []
    same = 0
    for i, (x, y) in enumerate(zip(a, b, strict=True)):
        if x is None or y is None:
            ok = x is y
            same += ok
            continue
        dx, dy = dataclasses.asdict(x), dataclasses.asdict(y)
        ok = True
        for k in dx:
            u, w = dx[k], dy[k]
            if isinstance(u, float) or (isinstance(u, tuple) and u and not isinstance(u[0], str)):
                fu, fw = np.asarray(u, dtype=float), np.asarray(w, dtype=float)
                if fu.shape != fw.shape:
                    ok = False
                    continue
                d = float(np.max(np.abs(fu - fw))) if fu.size else 0.0
                if k == "matched" and fu.size and not np.array_equal(fu[:, 0], fw[:, 0]):
                    ok = False
                worst[k] = max(worst.get(k, 0.0), d)
                if d > tol:
                    ok = False
            elif u != w:
                ok = False
        if ok:
            same += 1
        elif len(bad) < 5:
            bad.append(i)
    return same, worst, bad


def _worst(worst: dict) -> str:
    return ", ".join(f"{k} {v:.2g}" for k, v in worst.items() if v) or "none"


def main() -> int:
    from machine import calibration_line

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--capture", type=Path)
    ap.add_argument("--scenario", default="frame",
                    help="frame: bench/frame.py's (default); slew: bench/frame_parts.py --tracking-only's; "
                         "or a scenario file (scenarios/detumble.toml...) run as it is")
    ap.add_argument("--save-outputs", type=Path)
    ap.add_argument("--compare", type=Path)
    ap.add_argument("--tolerance", type=float, default=1e-9, help="largest float difference counted equal")
    ap.add_argument("--profile", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    print(f"code: {ROOT}")
    print(calibration_line())
    if args.capture is not None and args.capture.exists():
        data = pickle.loads(args.capture.read_bytes())
    else:
        data = capture(args.duration, args.scenario)
        if args.capture is not None:
            args.capture.write_bytes(pickle.dumps(data))
    frames = data["frames"]
    times = [1 << 62] * len(frames)
    outs = None
    for _ in range(args.repeats):
        outs = replay(make_tracker(data), frames, times)
    same_sim, worst_sim, bad_sim = compare(outs, [o for o in data["outputs"]], args.tolerance)
    print(f"{len(frames)} frames; replay vs the capturing run: {same_sim} of {len(frames)} outputs equal "
          f"(largest float differences: {_worst(worst_sim)}; first differing {bad_sim})")
    kinds: dict = {}
    for o, t in zip(outs, times, strict=True):
        kinds.setdefault(o.readout, []).append((t / 1e6, o.n_windows))
    for kind, rows in sorted(kinds.items()):
        a = np.array(rows)
        print(f"  {kind:16s} {len(a):4d} frames: firmware CPU median {np.median(a[:, 0]):6.3f} ms, p90 "
              f"{np.percentile(a[:, 0], 90):6.3f} (windows median {np.median(a[:, 1]):.0f})")
    print(f"load average {os.getloadavg()[0]:.2f}")
    if args.save_outputs is not None:
        args.save_outputs.write_bytes(pickle.dumps(outs))
    if args.compare is not None:
        ref = pickle.loads(args.compare.read_bytes())
        same, worst, bad = compare(outs, ref, args.tolerance)
        print(f"against {args.compare}: {same} of {len(ref)} outputs equal within {args.tolerance:g} "
              f"(largest float differences: {_worst(worst)}; first differing frames {bad})")
    if args.profile:
        tracker = make_tracker(data)
        replay(tracker, frames[:0])
        # thread CPU, not wall: on a loaded machine a wall-clock profile bills the time the thread
        # was preempted to whatever call it was in (a 0.5 us clock read showed as 180 us)
        prof = cProfile.Profile(time.thread_time_ns, 1e-9)
        prof.enable()
        replay(tracker, frames)
        prof.disable()
        pstats.Stats(prof).sort_stats("tottime").print_stats(args.profile)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
