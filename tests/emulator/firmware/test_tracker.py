"""The tracker firmware on rendered frames: lock, accuracy against the MuJoCo truth, modes."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from emulator import Simulation, TrackerOutput, scenario_from_dict
from emulator.sim.loop import attitude_error_arcsec

ORION = [-0.66907604, 0.07268492, 0.0, 0.73963109]  # body -Z (the tracker) toward RA 83.8, Dec -5.4


def _sim(**tracker) -> Simulation:
    return Simulation(scenario_from_dict({
        "name": "t", "duration_s": 1.5, "seed": 11,
        "spacecraft": {"initial_attitude_xyzw": ORION, "initial_rate_deg_s": [0.05, -0.03, 0.02]},
        "tracker": tracker,
    }))


@pytest.fixture(scope="module")
def open_loop_frames():
    return _sim().run()


def test_locks_on_the_first_frame_and_tracks(open_loop_frames):
    outputs = [f.output for f in open_loop_frames]
    assert outputs[0].valid and outputs[0].strategy == "lisa"
    assert all(o.valid for o in outputs)
    assert all(o.strategy == "tracking" for o in outputs[1:])
    assert [o.stable_count for o in outputs] == list(range(1, len(outputs) + 1))


def test_attitude_agrees_with_the_mujoco_truth_and_its_own_sigma(open_loop_frames):
    from scipy.spatial.transform import Rotation

    errs = []
    for f in open_loop_frames:
        total = attitude_error_arcsec(f.output.quaternion_xyzw, f.truth.sensor_from_icrf_xyzw)
        assert total < 60.0
        # Error per sensor axis: cross-boresight (x, y) and roll (z) against the reported sigma.
        d = Rotation.from_quat(f.output.quaternion_xyzw) * Rotation.from_quat(f.truth.sensor_from_icrf_xyzw).inv()
        errs.append(np.abs(d.as_rotvec()) * 206264.806 / np.asarray(f.output.sigma_arcsec))
        assert f.output.sigma_arcsec[2] > 3 * f.output.sigma_arcsec[0]   # roll is the weak axis
    # Normalised errors are of order one: the reported sigma is honest per axis. (The image holds
    # ~20 arcsec of stellar aberration that the truth does not: the firmware corrects it.)
    z = np.array(errs)
    assert np.sqrt(np.mean(z**2)) < 2.0
    assert np.median(z) > 0.1                      # and the sigma is not inflated to hide errors


def test_without_the_aberration_correction_the_attitude_is_biased_by_aberration():
    from scipy.spatial.transform import Rotation

    def mean_error(correct: bool) -> float:
        sim = _sim()
        sim.tracker.settings = dataclasses.replace(sim.tracker.settings, correct_aberration=correct)
        rows = []
        for f in sim.run(n_frames=8):
            d = Rotation.from_quat(f.output.quaternion_xyzw) * Rotation.from_quat(f.truth.sensor_from_icrf_xyzw).inv()
            rows.append(d.as_rotvec()[:2])
        return float(np.linalg.norm(np.mean(rows, axis=0)) * 206264.806)

    biased, corrected = mean_error(False), mean_error(True)
    # Earth's 30 km/s gives v/c = 20.6 arcsec at most; this line of sight sees a good part of it.
    assert biased > 3.0 and corrected < biased / 3, (biased, corrected)


def test_rate_estimate_matches_the_truth(open_loop_frames):
    last = open_loop_frames[-1]
    truth_rate_body = np.asarray(last.truth.rate_body_rad_s)
    # The tracker reports the rate in the sensor frame; the default mount is 180 deg about body x.
    from scipy.spatial.transform import Rotation

    sensor_from_body = Rotation.from_quat(last.truth.sensor_from_icrf_xyzw) * Rotation.from_quat(
        last.truth.body_from_icrf_xyzw).inv()
    expected = sensor_from_body.apply(truth_rate_body)
    # A 5-frame fit: cross-boresight to 0.005 deg/s, roll (10x weaker) to 0.05 deg/s.
    err_deg_s = np.degrees(np.abs(np.asarray(last.output.rate_rad_s) - expected))
    assert err_deg_s[0] < 0.005 and err_deg_s[1] < 0.005 and err_deg_s[2] < 0.05
    assert np.linalg.norm(expected) > np.deg2rad(0.05)  # the rate is really there to be measured


def test_blinded_frames_are_invalid_with_the_reason():
    sim = _sim()
    sim.forced_blinding = "sun"
    out = sim.step_frame().output
    assert not out.valid and out.reason == "sun_in_fov"


def test_boot_time_is_reported_as_booting():
    sim = _sim(boot_time_s=0.25)
    reasons = [sim.step_frame().output.reason for _ in range(4)]
    assert reasons[:3] == ["booting"] * 3 and reasons[3] == "ok"


def test_standby_and_reboot():
    sim = _sim()
    sim.step_frame()
    sim.tracker.standby(True)
    assert sim.step_frame().output.reason == "standby"
    sim.tracker.standby(False)
    assert sim.step_frame().output.valid
    sim.tracker.reboot(sim.next_frame_time_ns())
    assert sim.tracker.mode == "BOOT"


def test_output_validates_its_mode_and_reason():
    with pytest.raises(ValueError, match="mode"):
        TrackerOutput(t_ns=0, frame=0, mode="SLEEPING", valid=False, reason="ok")
    with pytest.raises(ValueError, match="reason"):
        TrackerOutput(t_ns=0, frame=0, mode="BOOT", valid=False, reason="tired")


def test_same_seed_same_outputs():
    a = [f.output for f in _sim().run(n_frames=3)]
    b = [f.output for f in _sim().run(n_frames=3)]
    assert a == b


def test_rotation_vector_helpers_agree_with_scipy():
    from scipy.spatial.transform import Rotation

    from emulator.firmware.attitude import rotvec_matrix
    from emulator.firmware.tracker import _rotvecs_from_matrices

    rng = np.random.default_rng(3)
    vecs = np.vstack([rng.normal(size=(50, 3)) * s for s in (1e-9, 1e-5, 1e-3, 0.1, 1.0)]
                     + [rng.normal(size=(20, 3))])
    vecs = vecs[np.linalg.norm(vecs, axis=1) < 3.1]
    mats = np.stack([rotvec_matrix(*v) for v in vecs])
    np.testing.assert_allclose(mats, Rotation.from_rotvec(vecs).as_matrix(), atol=1e-14)
    np.testing.assert_allclose(_rotvecs_from_matrices(Rotation.from_rotvec(vecs).as_matrix()), vecs,
                               atol=1e-12, rtol=1e-9)


def test_locked_output_is_the_dataclass_instance():
    """The lock's fast TrackerOutput equals ``TrackerOutput(**same)`` field for field, with the
    same ``__dict__`` order (so the same pickle bytes), defaults filled, and stays frozen."""
    import dataclasses
    import pickle

    from emulator.firmware.tracker import _locked_output

    values = dict(t_ns=123_000_000, frame=7, mode="TRACKING", valid=True, reason="ok",
                  quaternion_xyzw=(0.1, 0.2, 0.3, 0.927), rate_rad_s=(1e-4, 0.0, -2e-4), confidence=0.99,
                  n_detected=12, n_identified=10, n_removed=2, stable_count=5,
                  centroids=((1.5, 2.5, 6.0),), matched=((42, 1.5, 2.5, 0.01, -0.02),),
                  sigma_arcsec=(3.0, 3.5, 20.0), strategy="tracking", false_match_probability=1e-9,
                  readout="tracking", n_windows=14)
    fast, ref = _locked_output(**values), TrackerOutput(**values)
    assert fast == ref and list(vars(fast)) == list(vars(ref))
    assert pickle.dumps(fast) == pickle.dumps(ref)
    short = {k: values[k] for k in ("t_ns", "frame", "mode", "valid", "reason")}
    assert vars(_locked_output(**short)) == vars(TrackerOutput(**short))  # defaults: temperature_c, ...
    with pytest.raises(dataclasses.FrozenInstanceError):
        fast.valid = False
