"""The windowed TRACKING frames' ``Renderer.render`` alone: captured once, replayed on any code.

    PYTHONPATH=$PWD .venv/bin/python bench/render_replay.py --capture /tmp/frames.pkl [--scenario default]
    PYTHONPATH=$PWD .venv/bin/python bench/render_replay.py --replay /tmp/frames.pkl [--root DIR] [--rounds 8]

``--capture`` flies the scenario (``default``: ``bench/frame.py``'s; ``slew``: scenarios/slew.toml
turning at 0.3 deg/s) with the periodic search off and pickles every windowed render call after
the first 10 frames: the stars, bodies, rate, windows and the frame generator's state. ``--replay``
renders them again, in order, with a renderer of the scenario's camera, sensor and seed (the code
in ``--root``), for ``--rounds`` rounds, and prints the frame thread's CPU per render (median over
frames of each round, then the median of the rounds) and a digest of every result (image pixels in
the windows, truth, cosmic rays, windows; the same digest = the same bits). Run it on two roots
alternately for a ratio in the same session.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import hashlib
import os
import pickle
import sys
import time
from pathlib import Path

import numpy as np

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("--capture", type=Path)
ap.add_argument("--replay", type=Path)
ap.add_argument("--scenario", default="default", choices=("default", "slew"))
ap.add_argument("--duration", type=float, default=20.0)
ap.add_argument("--root", type=Path, default=Path(__file__).resolve().parent.parent)
ap.add_argument("--rounds", type=int, default=8)
args = ap.parse_args()
sys.path.insert(0, str(args.root.resolve()))

import emulator.sensor.render as render  # noqa: E402
import emulator.sim.loop as loop  # noqa: E402
from emulator.sim.scenario import load_scenario, scenario_from_dict  # noqa: E402


def _simulation(name: str, duration_s: float) -> loop.Simulation:
    if name == "default":
        sc = scenario_from_dict({"name": "frame-bench", "seed": 11, "duration_s": duration_s,
                                 "flight_computer": {"kind": "external"}})
    else:
        sc = dataclasses.replace(load_scenario(args.root / "scenarios" / "slew.toml"), duration_s=duration_s)
    sim = loop.Simulation(sc)
    if name == "slew":
        sim.spacecraft.data.qvel[3:6] = np.radians([0.3, 0.0, 0.0])
    sim.tracker.settings = dataclasses.replace(sim.tracker.settings, search_interval=0)
    return sim


def capture(path: Path) -> None:
    sim = _simulation(args.scenario, args.duration)
    for _ in range(10):
        sim.step_frame()
    calls, orig = [], render.Renderer.render

    def spy(self, stars, **kw):
        if kw.get("windows") is not None:
            state = copy.deepcopy(kw["rng"].bit_generator.state)
            calls.append((stars, {k: v for k, v in kw.items() if k != "rng"}, state))
        return orig(self, stars, **kw)

    render.Renderer.render = spy
    while not sim.done():
        sim.step_frame()
    render.Renderer.render = orig
    r = sim.renderer
    with open(path, "wb") as f:
        pickle.dump({"scenario": args.scenario, "camera": r.camera, "sensor": r.sensor, "seed": r.seed,
                     "calls": calls}, f)
    print(f"captured {len(calls)} windowed renders of {args.scenario} into {path}")


def _digest(m, res) -> None:
    img = res.image
    for x0, y0, x1, y1 in res.windows:
        m.update(np.ascontiguousarray(img[y0:y1, x0:x1]).tobytes())
    t = res.truth
    for a in (t.ids, t.xy, t.electrons, t.mag, res.cosmic_ray_xy):
        m.update(np.ascontiguousarray(a).tobytes())
    m.update(repr((res.windows, res.exposure_s, res.washed_out)).encode())


def replay(path: Path) -> None:
    from machine import calibration_line  # bench/ is this script's directory

    with open(path, "rb") as f:
        cap = pickle.load(f)
    calls = cap["calls"]
    rng = np.random.default_rng()
    medians, digests = [], set()
    print(f"code: {args.root}; load average {os.getloadavg()[0]:.2f}")
    print(calibration_line())
    for _ in range(args.rounds):
        r = render.Renderer(cap["camera"], cap["sensor"], cap["seed"])
        r.reuse_window_image = True
        r.prepare(cap["sensor"].exposure_s)
        m, times = hashlib.sha256(), []
        for stars, kw, state in calls:
            rng.bit_generator.state = state
            t = time.thread_time_ns()
            res = r.render(stars, rng=rng, **kw)
            times.append(time.thread_time_ns() - t)
            _digest(m, res)
        medians.append(np.median(times) / 1e3)
        digests.add(m.hexdigest()[:16])
    print(f"{len(calls)} windowed renders x {args.rounds} rounds: frame-thread CPU per render, median of the rounds "
          f"{np.median(medians):.1f} us (rounds {' '.join(f'{x:.0f}' for x in medians)}); digest {' '.join(digests)}")
    print(calibration_line())


if args.capture:
    capture(args.capture)
if args.replay:
    replay(args.replay)
