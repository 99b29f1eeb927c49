"""The rate the reference flight computer's controller flies on with the gyro (``control_rate``).

The raw gyro sample carries the STIM210's white rate noise (ARW 0.1 deg/sqrt(h) at 10 Hz: 19"/s
per sample and axis); fed to the rate loop, its low-frequency part becomes body motion (the
pointing random-walks with the gyro's angle random walk, leaked by k_att). The "model" rate is
the MEKF attitude's rate through the dynamics model. Truth here: a body turning at a known
constant rate, or accelerating under a known torque, in closed form; the attitude the filter
sees has 2" of white knowledge noise."""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from firmware_bridge.reference_obc.obc import DEFAULT_CONFIG, FlightComputer

ARCSEC = math.pi / 180 / 3600
J = np.diag([0.6, 0.5, 0.4])
R0 = Rotation.from_rotvec([0.4, 0.1, -0.3])
GYRO_SIGMA = 19.0 * ARCSEC   # rad/s per sample
KNOWLEDGE_SIGMA = 2.0 * ARCSEC


def _fc(**cfg) -> FlightComputer:
    axes = [[0.577, 0.577, 0.577], [-0.577, 0.577, 0.577], [-0.577, -0.577, 0.577], [0.577, -0.577, 0.577]]
    return FlightComputer(None, [], {**DEFAULT_CONFIG, "inertia_kg_m2": J.tolist(), "wheel_axes_body": axes, **cfg})


def _fly(fc: FlightComputer, rate_at, angle_at, torque=(0.0, 0.0, 0.0), n=300, seed=1) -> np.ndarray:
    """Feed ``n`` cycles at 10 Hz; return the rate error (controller's - true) of each cycle."""
    rng = np.random.default_rng(seed)
    fc.torque = np.asarray(torque, dtype=float)
    errors = []
    for k in range(n):
        t = 0.1 * k
        truth = (R0 * Rotation.from_rotvec(angle_at(t))).inv()
        seen = Rotation.from_rotvec(rng.normal(0.0, KNOWLEDGE_SIGMA, 3)) * truth
        gyro = rate_at(t) + rng.normal(0.0, GYRO_SIGMA, 3)
        got = fc._control_rate(t, seen.as_matrix(), gyro, np.zeros(3))
        errors.append(got - rate_at(t))
    return np.array(errors)


def test_the_model_rate_is_not_the_gyro_noise():
    w = np.array([20.0, -10.0, 5.0]) * ARCSEC  # a held body drifting slowly
    model = _fly(_fc(), lambda t: w, lambda t: w * t)[100:]
    gyro = _fly(_fc(control_rate="gyro"), lambda t: w, lambda t: w * t)[100:]
    rms = lambda e: float(np.sqrt(np.mean(e**2)))  # noqa: E731
    assert rms(gyro) == pytest.approx(GYRO_SIGMA, rel=0.1)  # "gyro" is the raw sample (minus bias)
    assert rms(model) < 0.25 * GYRO_SIGMA
    assert np.all(np.abs(model.mean(axis=0)) < 1.0 * ARCSEC)  # no bias: it follows the attitude's rate


def test_the_model_rate_follows_a_known_torque_without_lag():
    """Accelerating about body z (a principal axis) under the torque the controller commanded: the
    filter propagates the rate with it, so its rate keeps up; without the torque it lags."""
    a = 0.002  # rad/s^2 about z
    rate_at = lambda t: np.array([0.0, 0.0, a * t])  # noqa: E731
    angle_at = lambda t: np.array([0.0, 0.0, 0.5 * a * t * t])  # noqa: E731
    with_torque = _fly(_fc(), rate_at, angle_at, torque=J @ np.array([0.0, 0.0, a]), n=100)[50:]
    without = _fly(_fc(), rate_at, angle_at, torque=np.zeros(3), n=100)[50:]
    assert abs(with_torque[:, 2].mean()) < 3.0 * ARCSEC
    assert without[:, 2].mean() < -20.0 * ARCSEC  # the lag the torque model removes


def test_control_rate_must_be_known():
    with pytest.raises(SystemExit, match="control_rate"):
        _fc(control_rate="tracker")
