"""Windowed TRACKING: what the tracker reads, when it reads the full frame, and how it loses lock."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import catalog
from emulator import Simulation, scenario_from_dict
from emulator.firmware.detect import detect
from emulator.firmware.detect_windows import detect_windows
from emulator.firmware.tracker import Tracker, TrackerSettings
from emulator.sensor.camera import Camera
from emulator.sensor.render import Renderer, SensorModel
from emulator.sensor.sky import Sky
from emulator.sim.loop import attitude_error_arcsec

ORION = [-0.66907604, 0.07268492, 0.0, 0.73963109]


def _sim(duration_s: float = 3.0, **kw) -> Simulation:
    return Simulation(scenario_from_dict({
        "name": "w", "duration_s": duration_s, "seed": 11,
        "spacecraft": {"initial_attitude_xyzw": ORION, "initial_rate_deg_s": [0.05, -0.03, 0.02]},
    }), **kw)


@pytest.fixture(scope="module")
def frames():
    return _sim(keep_images=True).run()


def test_tracking_reads_windows_and_the_full_frame_every_search_interval(frames):
    readouts = [f.output.readout for f in frames]
    # frame 1 is lost-in-space, frame 2 full as well (one solution: no rate yet), then 9
    # windowed frames and a full-frame search, and so on
    assert readouts[:2] == ["lost_in_space", "acquiring"]
    for k, r in enumerate(readouts[2:], start=2):
        assert r == ("search" if k % 10 == 1 else "tracking"), (k, r)
    for f in frames:
        o = f.output
        assert o.valid and o.mode == "TRACKING"
        assert attitude_error_arcsec(o.quaternion_xyzw, f.truth.sensor_from_icrf_xyzw) < 60.0
        if o.readout == "tracking":
            assert 4 <= o.n_windows <= 16 and o.strategy == "tracking"
        else:
            assert o.n_windows == 0


def test_the_tracker_says_ahead_which_frames_it_reads_in_full():
    sim = _sim(2.5)
    ahead = [sim.tracker.full_frame_next()]
    readouts = []
    while not sim.done():
        readouts.append(sim.step_frame().output.readout)
        ahead.append(sim.tracker.full_frame_next())
    assert "search" in readouts and "tracking" in readouts
    assert ahead[:-1] == [r != "tracking" for r in readouts]


def test_the_plans_boxes_are_its_windows_row_for_row():
    sim = _sim(1.5)
    seen = 0
    while not sim.done():
        fr = sim.step_frame()
        readout = sim.tracker._readout
        rows = sim.tracker.plan_boxes(readout)
        if fr.output.readout == "tracking":
            assert rows.dtype == np.int64 and [tuple(r) for r in rows.tolist()] == list(readout.windows)
            seen += 1
        else:
            assert readout.windows == () and (rows is None or len(rows) == 0)
        assert sim.tracker.plan_boxes(dataclasses.replace(readout)) is None  # an equal readout, not the plan's
    assert seen >= 3


def test_the_tracker_reads_nothing_outside_its_windows(frames):
    # the same run with every pixel outside the readout windows filled with a bright garbage
    # level (a windowed render leaves them 0) gives the same outputs: the firmware reads only
    # the windows' pixels
    sim = _sim()
    render = sim.renderer.render

    def garbage_outside(*args, **kwargs):
        result = render(*args, **kwargs)
        if result.windows:
            keep = np.zeros(result.image.shape, bool)
            for x0, y0, x1, y1 in result.windows:
                keep[y0:y1, x0:x1] = True
            result.image[~keep] = 4000
        return result

    sim.renderer.render = garbage_outside
    outs = sim.run()
    assert sum(g.output.readout == "tracking" for g in outs) >= 5  # windowed frames were exercised
    for f, g in zip(frames, outs, strict=True):
        assert g.output == f.output


@pytest.fixture(scope="module")
def rendered():
    cam, sensor = Camera.preset("paper"), SensorModel.preset("paper")
    sky = Sky(catalog.load(mag_limit=6.5, epoch=2026.0))
    view = sky.stars_in_view(Rotation.from_quat(ORION).inv() * Rotation.from_quat(ORION), cam)
    res = Renderer(cam, sensor, seed=3).render(view, rng=np.random.default_rng(4))
    bright = res.truth.mag < 6.0
    xy = res.truth.xy[bright & cam.in_image(res.truth.xy, 12.0)]
    boxes = [(int(x) - 8, int(y) - 8, int(x) + 9, int(y) + 9) for x, y in xy]
    return res, sensor, xy, boxes


def test_windowed_detection_reads_nothing_outside_the_windows(rendered):
    res, sensor, _, boxes = rendered
    zeroed = np.zeros_like(res.image)
    for x0, y0, x1, y1 in boxes:
        zeroed[y0:y1, x0:x1] = res.image[y0:y1, x0:x1]
    a = detect_windows(res.image, boxes, gain_e_per_adu=sensor.gain_e_per_adu)
    b = detect_windows(zeroed, boxes, gain_e_per_adu=sensor.gain_e_per_adu)
    assert len(a) >= 4
    np.testing.assert_array_equal(a.xy, b.xy)
    np.testing.assert_array_equal(a.flux, b.flux)


def test_windowed_centroids_find_every_bright_star_at_its_true_position(rendered):
    res, sensor, xy, boxes = rendered
    d = detect_windows(res.image, boxes, gain_e_per_adu=sensor.gain_e_per_adu)
    dist = np.hypot(*(xy[:, None, :] - d.xy[None]).transpose(2, 0, 1)).min(axis=1)
    assert dist.max() < 0.3  # every Hp < 6 star in a window, against the renderer's truth
    # and the same stars as the full-frame detector finds there, to well within their errors
    full = detect(res.image, gain_e_per_adu=sensor.gain_e_per_adu, max_stars=200)
    near = np.hypot(*(d.xy[:, None, :] - full.xy[None]).transpose(2, 0, 1)).min(axis=1)
    assert near.max() < 0.05


def test_a_rate_beyond_the_tracking_limit_sends_the_tracker_to_lost_in_space():
    sim = _sim(1.0)
    sim.run(n_frames=3)
    assert sim.tracker.mode == "TRACKING"
    sim.tracker._state.rate = np.radians([0.0, 30.0, 0.0])  # an estimate far beyond the 96 px windows
    out = sim.step_frame().output
    assert out.readout == "rate_beyond_tracking_limit" and out.n_windows == 0
    assert out.strategy == "lisa" and out.valid  # lost-in-space on the full frame finds the true attitude
    assert [sim.step_frame().output.readout for _ in range(2)] == ["acquiring", "tracking"]


def test_a_prior_that_puts_no_catalogue_star_in_the_field_falls_back_to_lost_in_space():
    cam = Camera.preset("paper")
    bright = catalog.load(mag_limit=1.5, epoch=2026.0)  # a few dozen stars: most 12 deg fields hold none
    tracker = Tracker(bright, cam, TrackerSettings())
    empty = next(r for r in Rotation.random(200, random_state=1)
                 if not np.any(bright.unit_icrf @ r.as_matrix()[2] > math.cos(math.radians(15))))
    st = tracker._state
    st.mode, st.last_matrix, st.last_t_ns = "TRACKING", empty.as_matrix(), 0
    st.history = [(-100_000_000, empty.as_matrix()), (0, empty.as_matrix())]  # locked, at rest
    image = np.random.default_rng(0).normal(100, 3, (cam.height, cam.width)).astype(np.uint16)
    out = tracker.process(image, 100_000_000)
    assert out.readout == "no_star_predicted" and out.mode == "LOST_IN_SPACE" and not out.valid
    assert out.reason == "too_few_stars"


def test_windowing_off_reads_every_frame_in_full():
    sim = _sim(0.5)
    sim.tracker.settings = dataclasses.replace(sim.tracker.settings, windowed=False)
    assert {f.output.readout for f in sim.run()} == {"windowing_off"}


@pytest.mark.parametrize("kw, word", [(dict(search_interval=-1), "search_interval"),
                                      (dict(max_windows=0), "max_windows"),
                                      (dict(max_window_px=4), "max_window_px"),
                                      (dict(exposure_s=0.0), "exposure_s")])
def test_bad_settings_raise(kw, word):
    with pytest.raises(ValueError, match=word):
        TrackerSettings(**kw)
