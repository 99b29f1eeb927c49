"""The renderer's window conversion on a windowed TRACKING frame: ``merged_boxes`` of the readout
plan's tuples (converted back to int64 rows) vs with the plan's own int64 rows (``window_rows``),
on the windows captured from a default-scenario run, alternated 7x in one process (medians).

    PYTHONPATH=$PWD python bench/window_rows.py
"""

from __future__ import annotations

import dataclasses
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402

import emulator.sensor.render as render  # noqa: E402
import emulator.sim.loop as loop  # noqa: E402
from emulator.sensor import windows  # noqa: E402
from emulator.sim.scenario import scenario_from_dict  # noqa: E402

captured = []
merged_boxes = windows.merged_boxes


def spy(win, width, height, rows=None):
    captured.append((win, width, height, rows))
    return merged_boxes(win, width, height, rows)


render.merged_boxes = spy
sim = loop.Simulation(scenario_from_dict({"name": "frame-bench", "seed": 11, "duration_s": 3,
                                          "flight_computer": {"kind": "external"}}))
sim.tracker.settings = dataclasses.replace(sim.tracker.settings, search_interval=0)
while not sim.done():
    sim.step_frame()
render.merged_boxes = merged_boxes
calls = [c for c in captured if c[3] is not None] * 20
print(f"{len(calls) // 20} windowed frames, {np.mean([len(c[0]) for c in calls]):.1f} windows each")
old, new = [], []
for _ in range(7):
    t = time.perf_counter()
    for w, a, b, _r in calls:
        merged_boxes(w, a, b)
    old.append((time.perf_counter() - t) / len(calls))
    t = time.perf_counter()
    for w, a, b, r in calls:
        merged_boxes(w, a, b, r)
    new.append((time.perf_counter() - t) / len(calls))
o, n = np.median(old) * 1e6, np.median(new) * 1e6
print(f"merged_boxes of the tuples {o:.2f} us, with the plan's rows {n:.2f} us: {o - n:.2f} us saved a frame, "
      f"ratio {n / o:.2f} (medians of 7 alternated; load {os.getloadavg()[0]:.2f})")
