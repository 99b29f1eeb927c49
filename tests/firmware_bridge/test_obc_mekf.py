"""The reference flight computer's MEKF against independent truth.

Truth attitudes come from scipy ``Rotation`` in closed form (an oscillation about one body axis
composed with a constant spin about another); the gyro sample of an interval is the true body
increment's rotation vector / dt plus a bias random walk and angle random walk drawn here;
tracker measurements are the true ``sensor_from_icrf`` turned by a rotation vector drawn from
the head's covariance. Consistency is judged with chi-square quantiles (scipy.stats), never
with the filter's own helpers.
"""

from __future__ import annotations

import copy
import functools
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from firmware_bridge.reference_obc.mekf import (
    GyroNoise,
    Mekf,
    MekfInputError,
    TrackerHead,
)

ARCSEC = math.pi / 180 / 3600
DT = 0.1                              # STIM210 flight cadence: one datagram per 100 ms
ARW = 0.10 * math.pi / 180 / 60       # 0.10 deg/sqrt(h) in rad/sqrt(s) (vendor figure)
RRW = 1e-7                            # rad/s/sqrt(s): large enough that the bias visibly wanders
TRUE_BIAS = np.array([-1.70e-4, 2.99e-4, -2.31e-4])      # S2E's constant bias, rad/s
GYRO_FROM_BODY = Rotation.from_quat([0.5, -0.5, 0.5, -0.5])  # S2E q_b2c
HEAD_Z = TrackerHead("z")                                  # boresight along body +Z
HEAD_X = TrackerHead("x", tuple(Rotation.from_euler("y", 90, degrees=True).as_quat()))  # boresight +X


def truth(t_s: np.ndarray, seed: int) -> Rotation:
    """``body_from_icrf`` at the times ``t_s``: oscillation about a then spin about b (closed form)."""
    rng = np.random.default_rng(seed)
    r0 = Rotation.random(random_state=rng)
    a = rng.normal(size=3)
    a /= np.linalg.norm(a)
    b = rng.normal(size=3)
    b /= np.linalg.norm(b)
    theta = math.radians(2.0) * np.sin(2 * math.pi * t_s / 40.0)[:, None]
    icrf_from_body = r0 * Rotation.from_rotvec(theta * a) * Rotation.from_rotvec(math.radians(0.3) * t_s[:, None] * b)
    return icrf_from_body.inv()


class Run:
    """One seeded truth with its gyro samples and head measurements, and a filter fed with them."""

    def __init__(self, seed: int, duration_s: float, heads=(HEAD_Z,), track_until_s: float | None = None,
                 noise: GyroNoise | None = None, bias_sigma: float | None = None,
                 stationary: bool = False) -> None:
        """``bias_sigma``: draw the true initial bias from N(0, bias_sigma^2), the filter's prior
        (a consistency test needs the truth drawn from the prior); else S2E's fixed bias."""
        n = round(duration_s / DT)
        t = np.arange(n + 1) * DT
        self.t = t
        self.body_from_icrf = (Rotation.from_quat(np.tile([0, 0, 0, 1.0], (n + 1, 1))) * Rotation.random(
            random_state=seed)) if stationary else truth(t, seed)
        rng = np.random.default_rng(seed + 1000)
        bias = TRUE_BIAS if bias_sigma is None else rng.normal(size=3) * bias_sigma
        # icrf_from_body(k+1) = icrf_from_body(k) * exp(w dt): the body-axes increment.
        w_body = (self.body_from_icrf[:-1] * self.body_from_icrf[1:].inv()).as_rotvec() / DT
        self.w_body = w_body
        beta = np.empty((n, 3))
        beta[0] = bias
        beta[1:] = bias + np.cumsum(rng.normal(size=(n - 1, 3)) * RRW * math.sqrt(DT), axis=0)
        self.beta = beta
        self.gyro = GYRO_FROM_BODY.apply(w_body + beta + rng.normal(size=(n, 3)) * ARW / math.sqrt(DT))
        self.noise = noise or GyroNoise(arw_rad_sqrt_s=ARW, rrw_rad_s_sqrt_s=RRW)
        self.heads = heads
        self.track_until_s = duration_s if track_until_s is None else track_until_s
        self.rng = rng
        self._measurements: dict[str, np.ndarray] = {}
        self.chi2: list[float] = []       # of every measurement (the gate is at p = 0.999)
        self.filter = Mekf(self.noise, body_from_gyro_xyzw=GYRO_FROM_BODY.inv().as_quat(),
                           initial_bias_sigma_rad_s=bias_sigma or 1e-3)

    def measure(self, k: int, head: TrackerHead) -> np.ndarray:
        """The head's ``sensor_from_icrf`` at sample k: truth turned by e ~ N(0, head covariance)."""
        if head.name not in self._measurements:
            e = self.rng.normal(size=(len(self.t), 3)) @ np.linalg.cholesky(head.covariance).T
            sensor_from_body = Rotation.from_quat(head.body_from_sensor_xyzw).inv()
            self._measurements[head.name] = (Rotation.from_rotvec(e) * sensor_from_body
                                             * self.body_from_icrf).as_quat()
        return self._measurements[head.name][k]

    def error(self, k: int) -> np.ndarray:
        """(dtheta, dbeta): true = exp(-[dtheta x]) estimate; true bias - estimate (body axes)."""
        est = Rotation.from_quat(self.filter.body_from_icrf_xyzw)
        dtheta = -(self.body_from_icrf[k] * est.inv()).as_rotvec()
        beta_k = self.beta[min(k, len(self.beta) - 1)]
        return np.concatenate([dtheta, beta_k - self.filter.bias_rad_s])

    def go(self, until_s: float, every: int = 2, record=None) -> None:
        """Run the filter to ``until_s``: heads every ``every`` gyro samples while tracking."""
        f = self.filter
        k0 = round(f.t_s / DT) if f.initialised else 0
        for k in range(k0, round(until_s / DT)):
            if k * DT <= self.track_until_s + 1e-9 and k % every == 0:
                for head in self.heads:
                    result = f.update(self.measure(k, head), head)
                    self.chi2.append(result.chi2)
            if record is not None and f.initialised:
                record.append(self.error(k))
            f.propagate(self.gyro[k], DT)


def nees(x: np.ndarray, p: np.ndarray) -> float:
    return float(x @ np.linalg.solve(p, x))


@pytest.fixture
def monte_carlo(background):
    """The 40 runs below, computed once (in a background process) for the tests marked with them."""
    return background


def monte_carlo_runs(_out, runs: int) -> dict:
    """``runs`` runs: 40 s tracking on one head at 5 Hz, then a 60 s coast on the gyro only."""
    out = {"nees_track": [], "nees_coast": [], "att_coast": [], "sig_coast": [], "chi2": []}
    for seed in range(runs):
        run = Run(seed, 100.0, track_until_s=40.0, bias_sigma=5e-4)
        run.go(40.0 + DT)             # last measurement at 40.0 s, then one step
        out["nees_track"].append(nees(run.error(401), run.filter.covariance))
        run.go(100.0)
        x = run.error(1000)
        p = run.filter.covariance
        out["nees_coast"].append(nees(x, p))
        out["att_coast"].append(x[:3])
        out["sig_coast"].append(np.sqrt(np.diag(p)[:3]))
        out["chi2"].extend(run.chi2[1:])   # the first one initialised the filter
    return {k: np.array(v) for k, v in out.items()}


def _band(dof_per_run: int, runs: int, level: float = 0.95) -> tuple[float, float]:
    """The two-sided ``level`` band of the average of ``runs`` chi-square(dof_per_run) values."""
    tail = (1 - level) / 2
    return (chi2.ppf(tail, dof_per_run * runs) / runs, chi2.ppf(1 - tail, dof_per_run * runs) / runs)


@pytest.mark.background(monte_carlo_runs, 40)
def test_average_nees_lies_in_the_chi_square_95_band(monte_carlo):
    for key in ("nees_track", "nees_coast"):
        lo, hi = _band(6, 40)
        avg = monte_carlo[key].mean()
        assert lo <= avg <= hi, (key, avg, lo, hi)
    # The residuals' chi-square (3 dof) is consistent too: mean 3 (99 % band: 8000 samples, tight),
    # and about the gate's 0.1 % tail beyond 16.27.
    c = monte_carlo["chi2"]
    assert len(c) == 40 * 200
    lo, hi = _band(3, len(c), 0.99)
    assert lo <= c.mean() <= hi, c.mean()
    assert np.mean(c > chi2.ppf(0.999, 3)) < 0.003


@pytest.mark.background(monte_carlo_runs, 40)
def test_coast_drift_matches_the_predicted_sigma_within_two_sigma_statistics(monte_carlo):
    err, sig = monte_carlo["att_coast"], monte_carlo["sig_coast"]
    # The coast really drifted: ARW alone gives 0.1 deg/sqrt(h) * sqrt(60 s) = 46.5 arcsec per axis;
    # the bias left after 40 s of tracking (~4.6e-6 rad/s) adds ~57 arcsec.
    assert np.all(sig > 46 * ARCSEC) and np.all(sig < 120 * ARCSEC)
    # Observed spread / predicted sigma, pooled over 3 axes x 40 runs: variance ratio ~ chi2(120)/120,
    # whose standard deviation is sqrt(2/120); accept within 2 of them.
    ratio = float(np.mean((err / sig) ** 2))
    assert abs(ratio - 1.0) <= 2 * math.sqrt(2 / 120), ratio
    for axis in range(3):   # and per axis (40 samples each; three looks at once: 3 sigma)
        r = float(np.mean((err[:, axis] / sig[:, axis]) ** 2))
        assert abs(r - 1.0) <= 3 * math.sqrt(2 / 40), (axis, r)


def test_coast_covariance_growth_is_the_analytic_arw_and_bias_walk():
    """Inertially still body, no heads for 60 s: P_att(T) = P11 - T (P12 + P21) + T^2 P22 + sv^2 T + su^2 T^3/3."""
    noise = GyroNoise.from_datasheet(arw_deg_sqrt_h=0.10, bias_instability_deg_h=0.3, rrw_deg_h_sqrt_h=0.15,
                                     bias_instability_tau_s=60.0)
    run = Run(7, 160.0, noise=noise, track_until_s=100.0, stationary=True)
    run.go(100.0 + DT)
    p0 = run.filter.covariance.copy()
    run.go(160.0)
    t = 59.9
    sv2, su2 = noise.sigma_v**2, noise.sigma_u**2
    expected = p0[:3, :3] - t * (p0[:3, 3:] + p0[3:, :3]) + t * t * p0[3:, 3:] + (sv2 * t + su2 * t**3 / 3) * np.eye(3)
    # The body is still but the gyro reads the bias: w_hat = bias error ~ 1e-6 rad/s turns Phi by ~1e-4 rad.
    np.testing.assert_allclose(run.filter.covariance[:3, :3], expected, rtol=1e-6, atol=1e-4 * np.max(expected))
    # The tuning: ARW 0.1 deg/sqrt(h) = 2.909e-5 rad/sqrt(s); B 0.3 deg/h over tau 60 s ->
    # 0.6643 * 1.454e-6 * sqrt(3/60) = 2.160e-7 rad/s/sqrt(s), with RRW 0.15 deg/h/sqrt(h) = 1.212e-8.
    assert noise.sigma_v == pytest.approx(2.9088821e-5, rel=1e-7)
    assert noise.sigma_u == pytest.approx(math.hypot(2.16040e-7, 1.21203e-8), rel=1e-4)


def test_bias_converges_to_the_true_bias_within_three_sigma():
    run = Run(11, 120.0)
    assert np.allclose(run.filter.bias_rad_s, 0.0)
    run.go(120.0)
    f = run.filter
    err = run.beta[-1] - f.bias_rad_s
    sigma = f.bias_sigma_rad_s
    assert np.all(np.abs(err) <= 3 * sigma), (err, sigma)
    assert np.all(sigma < np.abs(TRUE_BIAS) / 20)       # the bias really was estimated (started at 0)
    # Rate output = gyro - bias, in body axes.
    k = len(run.gyro) - 1
    np.testing.assert_allclose(f.rate_rad_s, GYRO_FROM_BODY.inv().apply(run.gyro[k]) - f.bias_rad_s, atol=1e-15)
    assert np.all(np.abs(f.rate_rad_s - run.w_body[k]) < 4 * ARW / math.sqrt(DT) + 3 * sigma)


def test_two_heads_beat_one():
    rms = {}
    predicted = {}
    for name, heads in (("one", (HEAD_Z,)), ("two", (HEAD_Z, HEAD_X))):
        run = Run(21, 60.0, heads=heads)
        errors: list = []
        run.go(60.0, record=errors)
        e = np.array(errors)[100:, :3]       # after 10 s
        rms[name] = np.sqrt(np.mean(e**2, axis=0))
        predicted[name] = run.filter.attitude_sigma_rad
    # The roll of the +Z head is poor (40"); the +X head sees body Z across its boresight (5").
    assert rms["two"][2] < 0.5 * rms["one"][2], rms
    assert np.linalg.norm(rms["two"]) < 0.7 * np.linalg.norm(rms["one"]), rms
    assert predicted["two"][2] < 0.5 * predicted["one"][2], predicted
    for name in rms:   # each filter's sigma is honest about its own error (RMS within a factor 1.5)
        assert np.all(rms[name] < 1.5 * predicted[name]) and np.all(rms[name] > predicted[name] / 1.5), name


def test_a_late_measurement_is_carried_forward_by_the_gyro():
    """Solutions 0.25 s old (the body turns ~0.3 deg/s: ~270 arcsec in that time)."""
    results = {}
    for age in (0.25, None):
        run = Run(41, 30.0, heads=(HEAD_Z, HEAD_X))
        f = run.filter
        errors = []
        for k in range(300):
            if k >= 3 and k % 2 == 1:      # measured at sample k - 2.5: between two gyro samples
                for head in run.heads:
                    q_then = _between(run, k - 3, head)
                    f.update(q_then, head, age_s=0.25 if age else 0.0)
            elif k == 0:
                for head in run.heads:
                    f.update(run.measure(0, head), head)
            if k >= 100:
                errors.append(run.error(k)[:3])
            f.propagate(run.gyro[k], DT)
        results[age] = (f.accepted, f.rejected, np.sqrt(np.mean(np.array(errors) ** 2, axis=0)),
                        f.attitude_sigma_rad)
    accepted, rejected, rms, sigma = results[0.25]
    assert rejected <= 1 and accepted > 290
    assert np.all(rms < 1.5 * sigma) and np.all(rms > sigma / 1.5), (rms / ARCSEC, sigma / ARCSEC)
    assert np.all(rms < 10 * ARCSEC)
    # Taken as current, the same measurements are 270 arcsec off: the gate throws them out (all but
    # the restarts after every 10 rejections in a row).
    assert results[None][1] > 0.8 * accepted


def _between(run: Run, k: int, head: TrackerHead) -> np.ndarray:
    """The head's measurement half way through gyro interval k (noise of sample k, truth slerped)."""
    from scipy.spatial.transform import Slerp

    mid = Slerp([0.0, 1.0], run.body_from_icrf[k:k + 2])([0.5])[0]
    truth_k = run.body_from_icrf[k]
    noise = Rotation.from_quat(run.measure(k, head)) * (Rotation.from_quat(head.body_from_sensor_xyzw).inv()
                                                        * truth_k).inv()
    return (noise * Rotation.from_quat(head.body_from_sensor_xyzw).inv() * mid).as_quat()


@functools.cache
def _converged_once() -> Run:
    run = Run(31, 20.0, heads=(HEAD_Z, HEAD_X))
    run.go(20.0)
    return run


def _converged() -> Run:
    """A filter after 20 s on two heads (a fresh copy for each test)."""
    return copy.deepcopy(_converged_once())


@pytest.mark.parametrize("axis", [[1, 0, 0], [0, 1, 0], [0, 0, 1]])
def test_gate_rejects_a_one_degree_outlier_and_leaves_the_state_alone(axis):
    run = _converged()
    f = run.filter
    k = round(f.t_s / DT)
    q0, p0, b0 = f.body_from_icrf_xyzw, f.covariance.copy(), f.bias_rad_s.copy()
    good = run.measure(k, HEAD_Z)
    bad = (Rotation.from_rotvec(np.radians(1.0) * np.array(axis, float)) * Rotation.from_quat(good)).as_quat()
    result = f.update(bad, HEAD_Z)
    assert not result.accepted and result.chi2 > 1e3
    assert np.linalg.norm(result.residual_rad) == pytest.approx(math.radians(1.0), rel=0.01)
    assert np.array_equal(f.body_from_icrf_xyzw, q0) and np.array_equal(f.covariance, p0)
    assert np.array_equal(f.bias_rad_s, b0)
    assert f.update(good, HEAD_Z).accepted


def test_persistent_rejections_restart_the_attitude_on_the_heads():
    run = _converged()
    f = run.filter
    k = round(f.t_s / DT)
    jumped = (Rotation.from_rotvec([0.0, 0.2, 0.0]) * Rotation.from_quat(run.measure(k, HEAD_Z))).as_quat()
    for _ in range(f.reinit_after_rejections):
        assert not f.update(jumped, HEAD_Z).accepted
    result = f.update(jumped, HEAD_Z)
    assert result.accepted and result.initialised
    expected = Rotation.from_quat(HEAD_Z.body_from_sensor_xyzw) * Rotation.from_quat(jumped)
    assert (Rotation.from_quat(f.body_from_icrf_xyzw) * expected.inv()).magnitude() < 1e-12
    np.testing.assert_allclose(f.attitude_sigma_rad, [5 * ARCSEC, 5 * ARCSEC, 40 * ARCSEC], rtol=1e-9)


def test_a_reported_covariance_replaces_the_head_default():
    run = _converged()
    f = run.filter
    k = round(f.t_s / DT)
    before = f.covariance.copy()
    # A huge reported covariance: the measurement barely moves the estimate.
    f.update(run.measure(k, HEAD_Z), HEAD_Z, covariance_rad2=np.eye(3) * (3600 * ARCSEC) ** 2)
    np.testing.assert_allclose(f.covariance, before, rtol=1e-3, atol=1e-20)


def test_a_body_axes_solution_is_the_same_measurement():
    """A head whose mounting parameter is set reports body_from_icrf: same update as in sensor axes."""
    a, b = _converged(), _converged()
    k = round(a.filter.t_s / DT)
    for head in (HEAD_Z, HEAD_X):
        q_sensor = a.measure(k, head)
        q_body = (Rotation.from_quat(head.body_from_sensor_xyzw) * Rotation.from_quat(q_sensor)).as_quat()
        ra, rb = a.filter.update(q_sensor, head), b.filter.update_body(q_body, head)
        assert ra.accepted and rb.accepted and rb.chi2 == pytest.approx(ra.chi2, rel=1e-9)
    np.testing.assert_allclose(b.filter.body_from_icrf_xyzw, a.filter.body_from_icrf_xyzw, atol=1e-15)
    np.testing.assert_allclose(b.filter.covariance, a.filter.covariance, rtol=1e-12, atol=1e-25)
    with pytest.raises(MekfInputError, match="head 'z' body_from_icrf_xyzw must be a unit quaternion"):
        b.filter.update_body([0, 0, 0, 0.5], HEAD_Z)


def test_initialisation_and_quaternion_sign():
    f = Mekf(GyroNoise(arw_rad_sqrt_s=ARW))
    assert not f.initialised
    with pytest.raises(RuntimeError, match="no attitude"):
        _ = f.body_from_icrf_xyzw
    f.propagate([0.1, 0.0, 0.0], DT)            # before any measurement: rate only
    np.testing.assert_allclose(f.rate_rad_s, [0.1, 0.0, 0.0])
    q = Rotation.from_euler("xyz", [10, 170, -30], degrees=True).as_quat()
    f.update(-q if q[3] > 0 else q, HEAD_Z)      # w < 0 given
    assert f.body_from_icrf_xyzw[3] >= 0
    # Propagating at 1 rad/s about body X for pi seconds turns body_from_icrf by -pi about X.
    f2 = Mekf(GyroNoise(arw_rad_sqrt_s=ARW), initial_bias_sigma_rad_s=1e-9)
    f2.update([0, 0, 0, 1.0], HEAD_Z)
    for _ in range(100):
        f2.propagate([1.0, 0.0, 0.0], math.pi / 100)
    np.testing.assert_allclose(Rotation.from_quat(f2.body_from_icrf_xyzw).as_matrix(),
                               np.diag([1.0, -1.0, -1.0]), atol=1e-12)


@pytest.mark.parametrize(("call", "match"), [
    (lambda f: f.propagate([0.0, math.nan, 0.0], DT), "gyro_rad_s must be 3 finite"),
    (lambda f: f.propagate([0.0, 0.0], DT), "gyro_rad_s must be 3 finite"),
    (lambda f: f.propagate("abc", DT), "gyro_rad_s must be 3 finite"),
    (lambda f: f.propagate([0.0, 0.0, 0.0], 0.0), "dt_s must be a finite number of seconds > 0"),
    (lambda f: f.propagate([0.0, 0.0, 0.0], math.inf), "dt_s must be"),
    (lambda f: f.update([0, 0, 0, 1.1], HEAD_Z), "unit quaternion .* norm 1.1"),
    (lambda f: f.update([0, 0, math.nan, 1.0], HEAD_Z), "4 finite numbers"),
    (lambda f: f.update([0, 0, 1.0], HEAD_Z), "4 finite numbers"),
    (lambda f: f.update([0, 0, 0, 1.0], "z"), "head must be a TrackerHead"),
    (lambda f: f.update([0, 0, 0, 1.0], HEAD_Z, [[1e-10, 1e-11, 0], [0, 1e-10, 0], [0, 0, 1e-10]]), "symmetric"),
    (lambda f: f.update([0, 0, 0, 1.0], HEAD_Z, np.diag([1e-10, -1e-10, 1e-10])), "positive definite"),
    (lambda f: f.update([0, 0, 0, 1.0], HEAD_Z, np.eye(2)), "3x3"),
    (lambda f: f.update([0, 0, 0, 1.0], HEAD_Z, age_s=-0.1), "age_s must be a finite number"),
    (lambda f: f.update([0, 0, 0, 1.0], HEAD_Z, age_s=7.0),
     r"age_s 7 s reaches before the gyro history the filter keeps \(6.4 s"),
])
def test_bad_input_is_rejected_and_leaves_the_state_alone(call, match):
    run = _converged()
    f = run.filter
    q0, p0, t0 = f.body_from_icrf_xyzw, f.covariance.copy(), f.t_s
    with pytest.raises(MekfInputError, match=match):
        call(f)
    assert np.array_equal(f.body_from_icrf_xyzw, q0) and np.array_equal(f.covariance, p0) and f.t_s == t0


@pytest.mark.parametrize(("make", "match"), [
    (lambda: GyroNoise(arw_rad_sqrt_s=-1e-5), "arw_rad_sqrt_s must be a finite number >= 0"),
    (lambda: GyroNoise(arw_rad_sqrt_s=math.nan), "arw_rad_sqrt_s"),
    (lambda: GyroNoise(arw_rad_sqrt_s=1e-5, bias_instability_tau_s=0), "bias_instability_tau_s"),
    (lambda: GyroNoise(arw_rad_sqrt_s=0.0), "needs some process noise"),
    (lambda: TrackerHead("h", (0, 0, 0, 2.0)), "TrackerHead 'h' body_from_sensor_xyzw must be a unit quaternion"),
    (lambda: TrackerHead("h", roll_sigma_rad=0.0), "roll_sigma_rad must be a finite number > 0"),
    (lambda: Mekf("noise"), "noise must be a GyroNoise"),
    (lambda: Mekf(GyroNoise(arw_rad_sqrt_s=ARW), initial_bias_sigma_rad_s=-1), "initial_bias_sigma_rad_s"),
    (lambda: Mekf(GyroNoise(arw_rad_sqrt_s=ARW), gate_chi2=0), "gate_chi2"),
    (lambda: Mekf(GyroNoise(arw_rad_sqrt_s=ARW), reinit_after_rejections=0), "reinit_after_rejections"),
    (lambda: Mekf(GyroNoise(arw_rad_sqrt_s=ARW), body_from_gyro_xyzw=(1, 1, 0, 0)), "body_from_gyro_xyzw"),
    (lambda: Mekf(GyroNoise(arw_rad_sqrt_s=ARW), history_samples=0), "history_samples"),
])
def test_bad_configuration_is_rejected(make, match):
    with pytest.raises(MekfInputError, match=match):
        make()
