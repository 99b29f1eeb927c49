"""The windowed TRACKING frame's leaner path (session 7) against independent truth: the prior
carried at the rate (scipy's rotation vector), the accept's gathers (hand-made pinhole), the
tracking identifier's matrix result (the scene's true attitude and catalogue ids), the windowed
detector with its options resolved once (the spots' true centres), and its bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from scipy.special import erf

from emulator.firmware.detect_windows import detect_windows, windows_detector
from emulator.firmware.readout import _cos_reach, plan_pinhole
from emulator.firmware.tracker_kernels import accept_matched, propagate

F, CX, CY = 2000.0, 511.5, 511.5


def test_the_prior_is_the_lock_turned_back_by_the_rate():
    a0 = Rotation.from_rotvec([0.4, -0.2, 1.3]).as_matrix()
    w = np.array([0.02, -0.01, 0.03])  # rad/s, sensor frame
    for dt in (0.0, 0.1, 2.5):
        # sensor_from_icrf(t + dt) = exp(-[w dt]x) sensor_from_icrf(t)
        assert np.allclose(propagate(a0, w, dt), Rotation.from_rotvec(-w * dt).as_matrix() @ a0, atol=1e-14)


def test_the_accept_gathers_the_matched_stars_of_the_frame():
    rng = np.random.default_rng(5)
    att = Rotation.from_rotvec([0.3, -1.1, 2.0])
    v = np.column_stack([rng.uniform(-0.08, 0.08, (20, 2)), np.ones(20)])
    unit = att.inv().apply(v / np.linalg.norm(v, axis=1)[:, None])  # a 20-star catalogue in the field
    seen = att.apply(unit)
    truth_xy = np.column_stack([CX + F * seen[:, 0] / seen[:, 2], CY + F * seen[:, 1] / seen[:, 2]])
    # the frame: 12 of the stars in another order, 3 false detections among them
    rows = rng.permutation(20)[:12]
    xy = np.vstack([truth_xy[rows], rng.uniform(0, 1024, (3, 2))])[rng.permutation(15)]
    order = [int(np.flatnonzero((np.abs(xy - truth_xy[r]) < 1e-9).all(axis=1))[0]) for r in rows]
    flux = rng.uniform(100, 1000, 15)
    matches = np.column_stack([order, 1000 + rows]).astype(np.int64)  # (observation, a catalogue id)
    mag = rng.uniform(3, 6, 20)
    m, q, rate, zp, resid = accept_matched(xy, flux, matches, rows.astype(np.int64), unit, mag, np.zeros(0),
                                           att.as_matrix(), F, CX, CY, np.zeros(0), np.zeros((0, 3, 3)), 8)
    assert np.array_equal(m, att.as_matrix())  # no aberration correction: the given attitude
    assert np.array_equal(rate, np.zeros(3))
    zps = sorted(mag[r] + 2.5 * math.log10(flux[o]) for o, r in zip(order, rows, strict=True))
    assert zp == pytest.approx(0.5 * (zps[5] + zps[6]))  # the median of 12
    assert resid.shape == (8, 4)  # the first 8 matches
    assert np.allclose(resid[:, :2], xy[order[:8]], atol=0)
    assert np.abs(resid[:, 2:]).max() < 1e-9  # noiseless: on their predicted pixels


def test_the_tracking_identifier_gives_the_true_attitude_as_a_matrix():
    import catalog
    from emulator.firmware.starid import make_scene
    from emulator.firmware.starid.base import Solution
    from emulator.firmware.starid.tracking import TrackingIdentifier
    from emulator.sensor.camera import Camera

    cam = Camera.preset("paper")
    cat = catalog.load(mag_limit=6.0, epoch=2026.0)
    ident = TrackingIdentifier(cat, cam, fallback=False, match_radius_px=1.0)
    scene = make_scene(cat, cam, np.random.default_rng(8), noise_px=0.05, n_false=2, n_missing=0)
    truth = scene.sensor_from_icrf
    prior = (Rotation.from_rotvec([2e-5, -1e-5, 3e-5]) * truth).as_matrix()  # ~8 arcsec off
    track = ident.track(np.ascontiguousarray(scene.xy, dtype=np.float64), prior)
    assert track is not None
    err = (Rotation.from_matrix(track.matrix) * truth.inv()).as_rotvec()  # sensor frame, rad
    sigma = np.sqrt(np.diag(track.covariance_rad2))  # from the residuals: 0.05 px noise
    assert np.all(np.abs(err) < 5 * sigma) and sigma[2] < 1e-4 and sigma[0] < 1e-5  # roll is the weak axis
    real = scene.ids >= 0
    assert set(track.matches[:, 0].tolist()) == set(np.flatnonzero(real).tolist())  # the false stars left out
    assert np.array_equal(scene.ids[track.matches[:, 0]], track.matches[:, 1])  # each with its catalogue id
    assert np.array_equal(cat.ids[track.rows], track.matches[:, 1])  # rows: the catalogue rows of those ids
    assert np.all(np.linalg.eigvalsh(track.covariance_rad2) > 0)
    assert track.residuals_rad.max() < 1.0 / cam.focal_length_px
    last = ident.last  # the Solution, made on demand
    assert isinstance(last, Solution) and np.array_equal(last.matches, track.matches)
    assert np.allclose(last.sensor_from_icrf.as_matrix(), track.matrix, atol=1e-14)
    far = Rotation.from_rotvec([0.0, 0.2, 0.0]) * truth  # 11 deg off: nothing to associate
    assert ident.track(np.ascontiguousarray(scene.xy, dtype=np.float64), far.as_matrix()) is None
    assert ident.last is None


def _spot(img: np.ndarray, x: float, y: float, flux: float, sigma: float = 1.0) -> None:
    h, w = img.shape
    px = 0.5 * np.diff(erf((np.arange(w + 1) - 0.5 - x) / (math.sqrt(2) * sigma)))
    py = 0.5 * np.diff(erf((np.arange(h + 1) - 0.5 - y) / (math.sqrt(2) * sigma)))
    img += flux * np.outer(py, px)


def test_the_prepared_windowed_detector_finds_the_stars():
    rng = np.random.default_rng(2)
    stars = [(40.3, 52.7, 4000.0), (130.6, 90.2, 2500.0), (200.1, 180.9, 6000.0)]
    img = np.zeros((256, 256))
    for x, y, f in stars:
        _spot(img, x, y, f)
    img = (rng.poisson(img) + 100.0 + rng.normal(0.0, 3.0, img.shape)).astype(np.uint16)
    boxes = np.array([(int(x) - 10, int(y) - 10, int(x) + 12, int(y) + 12) for x, y, _ in stars], np.int64)
    run = windows_detector(max_stars=30)
    found = run(img, boxes)
    assert len(found) == 3
    for x, y, _ in stars:
        assert np.min(np.hypot(found.xy[:, 0] - x, found.xy[:, 1] - y)) < 0.1
    same = detect_windows(img, [tuple(b) for b in boxes.tolist()], max_stars=30)  # the public entry
    assert np.array_equal(found.xy, same.xy) and np.array_equal(found.flux, same.flux)
    assert len(run(img, np.zeros((0, 4), np.int64))) == 0
    with pytest.raises(ValueError, match="unknown detection options.*accepted"):
        windows_detector(threshold=5.0)
    with pytest.raises(ValueError, match="threshold_sigma"):
        windows_detector(threshold_sigma=-1.0)


def test_the_prepared_plan_refuses_a_non_finite_attitude():
    from emulator.sensor.camera import Camera

    cam = Camera.preset("paper")
    unit = np.array([[0.0, 0.0, 1.0], [0.01, 0.0, 1.0], [0.0, 0.01, 1.0], [0.01, 0.01, 1.0]])
    unit /= np.linalg.norm(unit, axis=1)[:, None]
    args = (cam.focal_length_px, cam.cx, cam.cy, cam.width, cam.height, _cos_reach(cam), 6.0, 16, 3, 96, 2)
    readout, boxes = plan_pinhole(unit, np.zeros(4), np.eye(3), np.zeros(3), 0.1, *args)
    assert readout.reason == "tracking" and len(readout.windows) == 4 and boxes.shape == (4, 4)
    assert boxes.dtype == np.int64 and readout.windows == tuple(map(tuple, boxes.tolist()))
    bad = np.eye(3)
    bad[1, 2] = math.nan
    with pytest.raises(ValueError, match="finite 3x3"):
        plan_pinhole(unit, np.zeros(4), bad, np.zeros(3), 0.1, *args)
    with pytest.raises(ValueError, match="finite 3x3"):
        plan_pinhole(unit, np.zeros(4), np.eye(3), np.array([0.0, math.inf, 0.0]), 0.1, *args)
