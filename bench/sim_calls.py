"""The simulation part's calls re-called on one fixed state: median thread CPU per call (us).

    PYTHONPATH=$PWD .venv/bin/python bench/sim_calls.py [--root DIR] [--repeat N]

``bench/frame.py``'s scenario (the defaults, seed 11) after 12 frames: the dynamics of one frame
(``step_to`` 100 ms, restored before each call), the environment, the bright-body check, the sky
query, the occlusion rays and ``begin_frame`` without its dynamics, each called ``--repeat``
times back to back on the same arguments (warm caches: less sensitive to the machine's load than
whole frames). ``--root DIR`` measures the code in DIR (e.g. main, for a ratio in the same session).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("--root", type=Path, default=Path(__file__).resolve().parent.parent)
ap.add_argument("--repeat", type=int, default=2000)
args = ap.parse_args()
sys.path.insert(0, str(args.root.resolve()))

import emulator.sim.loop as loop  # noqa: E402
from emulator.sensor.sky import bright_body_check  # noqa: E402
from emulator.sim.scenario import scenario_from_dict  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import calibration_line  # noqa: E402

sc = scenario_from_dict({"name": "frame-bench", "seed": 11, "duration_s": 15, "flight_computer": {"kind": "external"}})
sim = loop.Simulation(sc)
for _ in range(12):
    sim.step_frame()
craft = sim.spacecraft
exp = sim.begin_frame()
env, m, head = exp.env, exp.sensor_from_icrf, sim.heads[0]
stars = sim.sky.stars_in_view(m, sim.camera, observer_velocity_icrf_m_s=exp.velocity)
saved = craft.state()


def median_us(f, n: int) -> float:
    out = []
    for _ in range(n):
        t = time.thread_time_ns()
        f()
        out.append(time.thread_time_ns() - t)
    return float(np.median(out)) / 1e3


def dynamics() -> None:
    craft.restore(saved)
    craft.step_to(saved.t_ns + 100_000_000)


def begin_without_dynamics() -> None:
    sim.frame_index -= 1  # the same frame time again: step_to returns at once
    sim.begin_frame()


print(f"code: {args.root}; load average {os.getloadavg()[0]:.2f}")
print(calibration_line())
restore = median_us(lambda: craft.restore(saved), args.repeat // 4)
for label, f, n in (("dynamics: step_to 100 ms (less the restore)", dynamics, args.repeat // 4),
                    ("environment", craft.environment, args.repeat),
                    ("bright-body check", lambda: bright_body_check(m, sim.camera, env), args.repeat),
                    ("sky query", lambda: sim.sky.stars_in_view(m, sim.camera, observer_velocity_icrf_m_s=exp.velocity),
                     args.repeat),
                    ("occlusion (Simulation._occlude)", lambda: sim._occlude(head, stars), args.repeat),
                    ("begin_frame without the dynamics", begin_without_dynamics, args.repeat)):
    craft.restore(saved)  # (the state of the frame, as the dynamics' calls leave it elsewhere)
    us = median_us(f, n) - (restore if f is dynamics else 0.0)
    print(f"  {label:44s} {us:8.1f} us")
print(calibration_line())
