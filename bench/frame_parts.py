"""Where a frame's time goes outside the firmware: thread CPU per part of ``Simulation.step_frame``.

    PYTHONPATH=$PWD .venv/bin/python bench/frame_parts.py [--duration 20] [--root DIR]

Runs the shipped slew scenario (``scenarios/slew.toml``: what ``make demo`` flies) open loop,
the bus turning at 0.3 deg/s so that the attitude moves as in the demo's slew (``--scenario
default``: ``bench/frame.py``'s scenario instead; ``--scenario FILE.toml``: that file), and prints the
frame thread's CPU (``thread_time``) per frame of each part: the dynamics (``step_to``), the
environment (orbit, Sun, Moon), the bright-body check, the sky query, the render, and the
firmware (``Tracker.plan`` + ``Tracker.process``, another part's work), with the total.
``--root DIR`` measures the code in DIR instead (e.g. main, for a ratio in the same session).
``--tracking-only`` turns the periodic full-frame search off (``search_interval = 0``) and skips
the first 10 frames, so every frame measured is a windowed TRACKING frame (the frame the issue's
0.25x floor is about), and splits the render and the occlusion check out too.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import os
import sys
import time
from pathlib import Path

import numpy as np

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("--duration", type=float, default=20.0)
ap.add_argument("--root", type=Path, default=Path(__file__).resolve().parent.parent)
ap.add_argument("--scenario", default="slew",
                help="slew (scenarios/slew.toml turning at 0.3 deg/s, the default), default (bench/frame.py's "
                "scenario: the defaults, seed 11, external flight computer) or FILE.toml (flown as it is)")
ap.add_argument("--tracking-only", action="store_true", help="windowed TRACKING frames only (no periodic search)")
args = ap.parse_args()
ROOT = args.root.resolve()
sys.path.insert(0, str(ROOT))

import emulator.firmware.tracker as trk  # noqa: E402
import emulator.sensor.render as render  # noqa: E402
import emulator.sensor.sky as sky  # noqa: E402
import emulator.sim.loop as loop  # noqa: E402
import emulator.world.spacecraft as spc  # noqa: E402
from emulator.sim.scenario import load_scenario  # noqa: E402

acc: dict[str, float] = collections.defaultdict(float)


def wrap(owner, name: str, label: str) -> None:
    f = getattr(owner, name, None)
    if f is None:  # (a part the code in --root does not have)
        return

    def timed(*a, **k):
        t = time.thread_time_ns()
        try:
            return f(*a, **k)
        finally:
            acc[label] += time.thread_time_ns() - t
    setattr(owner, name, timed)


wrap(spc.Spacecraft, "step_to", "dynamics (step_to)")
wrap(spc.Spacecraft, "environment", "environment")
wrap(sky, "bright_body_check", "bright-body check")
wrap(sky.Sky, "stars_in_view", "sky query")
if hasattr(loop, "bright_body_check"):  # (imported at the loop module's level: the wrapped one there too)
    loop.bright_body_check = sky.bright_body_check
wrap(render.Renderer, "render", "render")
wrap(trk.Tracker, "plan", "firmware: plan")
wrap(trk.Tracker, "process", "firmware: process")
wrap(loop.Simulation, "step_frame", "whole step_frame")
if args.tracking_only:
    import emulator.sensor.background_field as background_field
    import emulator.sensor.psf as psf

    # (the loop's ray casts: ray_distances_none, else ray_distances, else occluded: what the code has)
    rays = next(n for n in ("ray_distances_none", "ray_distances", "occluded") if hasattr(spc.Spacecraft, n))
    wrap(spc.Spacecraft, rays, "occlusion rays")
    wrap(psf.StarImager, "add", "render: stars")
    wrap(background_field.BackgroundField, "draw", "render: background")

from machine import calibration_line  # noqa: E402  (bench/, this script's directory)

print(f"code: {ROOT}; load average {os.getloadavg()[0]:.2f}")
print(calibration_line())
if args.scenario == "default":
    from emulator.sim.scenario import scenario_from_dict

    scenario = scenario_from_dict(
        {"name": "frame-bench", "seed": 11, "duration_s": args.duration, "flight_computer": {"kind": "external"}}
    )
else:
    path = ROOT / "scenarios" / "slew.toml" if args.scenario == "slew" else Path(args.scenario)
    scenario = dataclasses.replace(load_scenario(path), duration_s=args.duration)
print(f"scenario: {args.scenario}")
sim = loop.Simulation(scenario)
if args.scenario == "slew":
    sim.spacecraft.data.qvel[3:6] = np.radians([0.3, 0.0, 0.0])
if args.tracking_only:
    sim.tracker.settings = dataclasses.replace(sim.tracker.settings, search_interval=0)
    for _ in range(10):
        sim.step_frame()
acc.clear()
n = 0
while not sim.done():
    fr = sim.step_frame()
    n += 1
    if args.tracking_only and fr.output.readout != "tracking":
        raise SystemExit(f"frame {n}: readout {fr.output.readout!r}, not a windowed TRACKING frame")
firmware = acc["firmware: plan"] + acc["firmware: process"]
for label, ns in sorted(acc.items(), key=lambda kv: -kv[1]):
    print(f"  {label:20s} {ns / 1e6 / n:7.3f} ms/frame")
outside = acc["whole step_frame"] - firmware
print(f"  {'outside the firmware':20s} {outside / 1e6 / n:7.3f} ms/frame ({n} frames)")
simulation = outside - acc["render"]
print(f"  {'simulation':20s} {simulation / 1e6 / n:7.3f} ms/frame (outside the firmware, not the render)")
named = sum(acc[k] for k in ("dynamics (step_to)", "environment", "bright-body check", "sky query", "occlusion rays"))
print(f"  {'of which loop glue':20s} {(simulation - named) / 1e6 / n:7.3f} ms/frame (the rest of step_frame)")
print(calibration_line())
