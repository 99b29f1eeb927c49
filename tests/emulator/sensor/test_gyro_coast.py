"""A 60 s gyro-only coast: the emulated STIM210 (``emulator.sensor.gyro``, flicker bias
instability included) feeding the reference flight computer's MEKF, against the analytic drift.

Monte Carlo over 40 seeds, body at rest: 60 s of tracking (a head's measurement every 0.2 s,
truth turned by noise drawn from the head's covariance), then 60 s on the gyro alone. With the
attitude error ``e = log(est * truth^-1)`` (body axes) and ``db0`` the true bias minus the
filter's estimate at the start of the coast (both known here from the truth), the coast adds

    e(T) - e(0) = -(db0 T + int_0^T n dt + int_0^T (b(t) - b(0)) dt)

whose variance per axis is the independent prediction, from the configured coefficients only::

    N^2 T                               angle random walk
    + K^2 T^3 / 3                       rate random walk
    + 2 int S_B(f) |H_T(f)|^2 df        flicker of PSD S_B = B^2 / (2 pi f) (IEEE 952, two-sided)
                                        over the model's band, H_T(f) = int_0^T (e^{i 2 pi f t} - 1) dt

and, with the filter's covariance at the start of the coast (the uncertainty it had: attitude
P_aa, bias P_bb, cross P_ab), the whole error ``e(T)`` has the variance
``P_aa - T (P_ab + P_ba) + T^2 P_bb`` (diagonal) plus the above. Both are judged as variance
ratios pooled over 3 axes x the seeds: chi-square(n)/n, within 2 sigma = 2 sqrt(2/n).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.spatial.transform import Rotation

from emulator.sensor.gyro import GyroErrorConfig, GyroModel
from firmware_bridge.reference_obc.mekf import GyroNoise, Mekf, TrackerHead

DT_NS = 100_000_000
DT = 0.1
TRACK_S, COAST_S = 60.0, 60.0
SEEDS = 40
DEG = math.pi / 180.0
CFG = GyroErrorConfig()  # the STIM210 defaults: ARW 0.10 deg/sqrt(h), B 0.3 deg/h, RRW 0.15 deg/h/sqrt(h)
N = CFG.arw_deg_sqrt_h * DEG / 60.0
B = CFG.bias_instability_deg_h * DEG / 3600.0
K = CFG.rrw_deg_h_sqrt_h * DEG / 3600.0 / 60.0


def flicker_drift_variance(b: float, t: float, band_s: tuple[float, float]) -> float:
    """Variance of int_0^T (x(t) - x(0)) dt for flicker rate noise of coefficient ``b``, its PSD
    b^2 / (2 pi |f|) between the corner frequencies 1 / (2 pi tau) of the correlation band."""
    f_lo, f_hi = 1.0 / (2.0 * math.pi * band_s[1]), 1.0 / (2.0 * math.pi * band_s[0])

    def integrand(log_f: float) -> float:
        f = math.exp(log_f)
        w = 2.0 * math.pi * f
        # H = (e^{iwT} - 1) / (i w) - T
        re = math.sin(w * t) / w - t
        im = (1.0 - math.cos(w * t)) / w
        return b * b / (2.0 * math.pi * f) * (re * re + im * im) * f  # d f = f d log f

    value, _ = quad(integrand, math.log(f_lo), math.log(f_hi), limit=400)
    return 2.0 * value  # both signs of f


def _coast(seed: int) -> dict:
    rng = np.random.default_rng([seed, 9])
    truth = Rotation.random(random_state=rng)  # body_from_icrf, at rest
    gyro = GyroModel(CFG, np.random.default_rng([seed, 18]))
    head = TrackerHead("z")
    noise = GyroNoise.from_datasheet(CFG.arw_deg_sqrt_h, CFG.bias_instability_deg_h, CFG.rrw_deg_h_sqrt_h, 100.0)
    mekf = Mekf(noise, initial_bias_sigma_rad_s=1e-3)
    chol = np.linalg.cholesky(head.covariance)
    rest = np.zeros(3)
    t_ns = 0
    for k in range(round(TRACK_S / DT)):
        if k % 2 == 0:
            mekf.update_body((Rotation.from_rotvec(chol @ rng.standard_normal(3)) * truth).as_quat(), head)
        t_ns += DT_NS
        mekf.propagate(gyro.sample(t_ns, rest).rate_rad_s, DT)
    p0 = mekf.covariance.copy()
    e0 = (Rotation.from_quat(mekf.body_from_icrf_xyzw) * truth.inv()).as_rotvec()
    # the bias over the coast's first interval: the true one at its start (held over the interval)
    db0 = gyro.bias_rad_s() - mekf.bias_rad_s
    for _ in range(round(COAST_S / DT)):
        t_ns += DT_NS
        mekf.propagate(gyro.sample(t_ns, rest).rate_rad_s, DT)
    e1 = (Rotation.from_quat(mekf.body_from_icrf_xyzw) * truth.inv()).as_rotvec()
    return {"e0": e0, "e1": e1, "db0": db0, "p0": p0, "p1": mekf.covariance.copy()}


def coast_runs(_out, seeds: int) -> list[dict]:
    """The coast of every seed (computed in a background process, ``tests/background_jobs.py``)."""
    return [_coast(seed) for seed in range(seeds)]


@pytest.fixture
def runs(background) -> list[dict]:
    return background


def test_flicker_drift_variance_short_interval_closed_form():
    """For T far below the band's shortest correlation time, H_T(f) = i 2 pi f T^2 / 2, so the
    integral is 2 int B^2 / (2 pi f) (pi f T^2)^2 df = pi B^2 T^4 (f_hi^2 - f_lo^2) / 2."""
    band = (0.1, 1e5)
    f_lo, f_hi = 1.0 / (2.0 * math.pi * band[1]), 1.0 / (2.0 * math.pi * band[0])
    t = 1e-4
    want = math.pi * B * B * t**4 * (f_hi**2 - f_lo**2) / 2.0
    assert flicker_drift_variance(B, t, band) == pytest.approx(want, rel=1e-3)


@pytest.mark.background(coast_runs, SEEDS)
def test_sixty_second_coast_drift_matches_the_analytic_prediction_within_two_sigma(runs):
    t = COAST_S
    v_flicker = flicker_drift_variance(B, t, CFG.bias_instability_band_s)
    v_coast = N * N * t + K * K * t**3 / 3.0 + v_flicker
    # the configured terms: ARW 46.5 arcsec over 60 s; flicker and RRW a few arcsec more
    assert math.sqrt(N * N * t) / (DEG / 3600) == pytest.approx(46.5, abs=0.1)
    assert 5.0 < math.sqrt(v_flicker) / (DEG / 3600) < 30.0
    e0 = np.array([r["e0"] for r in runs])
    e1 = np.array([r["e1"] for r in runs])
    db0 = np.array([r["db0"] for r in runs])
    n = e1.size  # 3 axes x seeds
    # (1) the coast's own drift once the known start errors are taken out: the gyro's noise alone
    drift = (e1 - e0) + db0 * t
    ratio = float(np.mean(drift**2) / v_coast)
    assert abs(ratio - 1.0) <= 2.0 * math.sqrt(2.0 / n), ratio
    assert np.all(np.abs(drift) < 4.5 * math.sqrt(v_coast))
    # (2) the whole error at the end of the coast against the uncertainty at its start + the coast
    p0 = np.array([r["p0"] for r in runs])
    start = np.array([np.diag(p[:3, :3] - t * (p[:3, 3:] + p[3:, :3]) + t * t * p[3:, 3:]) for p in p0])
    predicted = start + v_coast
    ratio_total = float(np.mean(e1**2 / predicted))
    assert abs(ratio_total - 1.0) <= 2.0 * math.sqrt(2.0 / n), ratio_total
    # the coast really drifted: the end error is dominated by the 60 s on the gyro
    assert np.sqrt(np.mean(e1**2)) > 2.0 * np.sqrt(np.mean(e0**2))
