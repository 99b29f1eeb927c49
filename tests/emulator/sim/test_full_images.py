"""Kept images of windowed frames (``--images``): a full frame at a period, the run untouched."""

from __future__ import annotations

import numpy as np
import pytest

from emulator.sim.loop import Simulation
from emulator.sim.scenario import scenario_from_dict


def _run(**kwargs):
    s = scenario_from_dict({"name": "full-images", "seed": 5, "duration_s": 2.4,
                            "flight_computer": {"kind": "external"}})
    return Simulation(s, **kwargs).run()


def test_full_images_leave_the_run_unchanged_and_hold_the_windows_as_read():
    plain = _run()
    as_read = _run(keep_images=True, full_image_every=0)
    full = _run(keep_images=True, full_image_every=3)
    # the tracker's outputs and the truth are the same with and without the extra renders
    assert [f.output for f in full] == [f.output for f in plain] == [f.output for f in as_read]
    assert [f.truth for f in full] == [f.truth for f in plain]
    windowed = [k for k, f in enumerate(as_read) if f.output.readout == "tracking"]
    assert len(windowed) >= 9
    n_full = 0
    since = 0
    for k, (a, b) in enumerate(zip(as_read, full, strict=True)):
        if k not in windowed:  # full frames the tracker read: the same image (no RNG stream moved)
            since = 0
            assert np.array_equal(a.image, b.image)
            continue
        since += 1
        # the windows: the pixels rendered in the windowed frame (nothing outside them is drawn)
        inside = a.image > 0
        assert not np.all(inside)
        if since < 3:
            assert np.array_equal(a.image, b.image)
            continue
        since = 0
        n_full += 1
        # the window pixels as read, and a full frame of sky (the same background level) elsewhere
        assert np.array_equal(b.image[inside], a.image[inside])
        outside = ~inside
        assert np.count_nonzero(b.image[outside] == 0) < 0.01 * np.count_nonzero(outside)
        # the same sky as the last full frame the tracker read (its level, glare included)
        last_full = next(f.image for f in reversed(as_read[:k]) if f.output.readout != "tracking")
        assert abs(float(np.median(b.image[outside])) / float(np.median(last_full[outside])) - 1) < 0.05
    assert n_full >= 3


def test_full_image_every_is_checked():
    s = scenario_from_dict({"name": "x", "duration_s": 0.2, "flight_computer": {"kind": "external"}})
    with pytest.raises(ValueError, match="full_image_every must be an integer >= 0 frames"):
        Simulation(s, keep_images=True, full_image_every=-1)
