"""The Whittle bound and fit (``emulator.sensor.whittle``) against closed forms and known records."""

import math

import numpy as np
import pytest

from emulator.sensor.whittle import cramer_rao_bound, fit_whittle, periodogram, rate_psd

TAU0 = 0.1


def test_white_noise_bound_is_the_sample_variance_bound():
    """White rate noise alone: sigma^2 = N^2 / tau0 from n samples has variance 2 sigma^4 / n, so
    N is known to N / sqrt(2 n) (n ordinates' worth: the periodogram's n/2 are each worth 2)."""
    n, arw = 36000, 1e-4
    got = cramer_rao_bound(n, TAU0, arw, 0.0, 0.0, n_axes=1, free=("arw",))["arw"]
    assert got == pytest.approx(arw / math.sqrt(2 * n), rel=0.01)
    three = cramer_rao_bound(n, TAU0, arw, 0.0, 0.0, n_axes=3, free=("arw",))["arw"]
    assert three == pytest.approx(got / math.sqrt(3), rel=1e-9)


def test_the_periodogram_of_white_noise_is_its_psd():
    rng = np.random.default_rng(3)
    arw = 2e-4
    y = rng.normal(0.0, arw / math.sqrt(TAU0), (20000, 2))  # rate samples of white noise of density arw
    f, spec = periodogram(y, TAU0)
    assert f[0] == pytest.approx(1 / (20000 * TAU0)) and f[-1] < 0.5 / TAU0
    assert spec.mean() == pytest.approx(arw**2, rel=0.02)
    assert rate_psd(f, arw, 0.0, 0.0) == pytest.approx(np.full(f.shape, arw**2))


def test_fit_recovers_white_noise_and_a_random_walk_within_the_bound():
    rng = np.random.default_rng(7)
    n, arw, rrw = 36000, 1e-4, 2e-6
    white = rng.normal(0.0, arw / math.sqrt(TAU0), (n, 3))
    walk = np.cumsum(rng.normal(0.0, rrw * math.sqrt(TAU0), (n, 3)), axis=0)
    fit = fit_whittle(white + walk, TAU0, rrw=True)
    bound = cramer_rao_bound(n, TAU0, arw, 1e-12, rrw, n_axes=3, free=("arw", "rrw"))
    assert abs(fit.arw - arw) < 4 * bound["arw"]
    assert abs(fit.rrw - rrw) < 4 * bound["rrw"] and bound["rrw"] < 0.2 * rrw
    assert fit.bias_instability < 0.2 * rrw * math.sqrt(n * TAU0)  # no flicker in the record: ~0


def test_periodogram_needs_samples():
    with pytest.raises(ValueError, match="at least 9 samples"):
        periodogram(np.zeros(5), TAU0)
