"""The periodic full-frame search's noise, drawn ahead on the renderer's worker: the same bits."""

from __future__ import annotations

import dataclasses
import hashlib
from pathlib import Path

from emulator.sim.loop import Simulation
from emulator.sim.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[3]


def _run(foresee: bool) -> tuple[str, list[str], object]:
    sim = Simulation(dataclasses.replace(load_scenario(ROOT / "scenarios" / "slew.toml"), duration_s=2.5),
                     keep_images=True, full_image_every=0)
    if not foresee:
        sim._foresee_search = lambda result: None
    h, readouts = hashlib.sha256(), []
    while not sim.done():
        fr = sim.step_frame()
        h.update(fr.image.tobytes())
        h.update(repr(fr.output).encode())
        readouts.append(fr.output.readout)
    return h.hexdigest(), readouts, sim.renderer.background.noise


def test_a_search_frame_drawn_ahead_is_bit_identical_and_uses_the_worker():
    ahead, readouts, noise = _run(True)
    plain, readouts_plain, noise_plain = _run(False)
    assert readouts == readouts_plain and readouts.count("search") >= 2 and "tracking" in readouts
    assert ahead == plain  # every image and every output
    # every search frame took the unit normals drawn ahead (composed again if its maps moved)
    used = noise.prefetched + noise.rescaled - noise_plain.prefetched - noise_plain.rescaled
    assert used == readouts.count("search")
    assert noise.synchronous == noise_plain.synchronous - readouts.count("search")
