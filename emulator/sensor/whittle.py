"""How well one gyro record can resolve its noise terms: the Whittle likelihood of its periodogram.

The rate noise model of IEEE Std 952 as two-sided power spectral densities ((rad/s)^2/Hz)::

    S(f) = N^2                      angle random walk (rate white noise), N in rad/sqrt(s)
         + B^2 / (2 pi f)           bias instability (flicker), B in rad/s (Allan floor 0.664 B)
         + K^2 / (2 pi f)^2         rate random walk, K in rad/s/sqrt(s)

Periodogram ordinates of a Gaussian stationary record at the Fourier frequencies
``f_j = j / (n tau0)`` (0 < j < n/2) are, to a good approximation, independent exponentials with
mean S(f_j) (Whittle 1953). The log-likelihood is then ``-sum_j [log S_j + I_j / S_j]``, and the
Fisher information of parameters theta is ``sum_j (dS_j/dtheta_a)(dS_j/dtheta_b) / S_j^2``
per axis (axes independent: times the number of axes). Its inverse is the Cramer-Rao bound: no
unbiased estimator of B from that record (Allan-curve fit or any other) has a smaller variance.

:func:`fit_whittle` is the maximum-likelihood estimate of (N, B, K) from the periodogram of one
record (several axes pooled: the same N, B, K on each), on the samples as they are. (Their first
differences, PSD ``4 sin^2(pi f tau0) S(f)``, would stop a strong random walk leaking through the
record's rectangular window, but the white part then becomes blue and leaks into the lowest
ordinates, where B is measured, by far more: at the STIM210's terms the raw periodogram agrees
with S(f) within its scatter from the lowest ordinate up, and the differenced one is 50x high there.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize

__all__ = ["WhittleFit", "cramer_rao_bound", "fit_whittle", "periodogram", "rate_psd", "whittle_fisher"]

_TERMS = ("arw", "bias_instability", "rrw")


def rate_psd(f_hz: np.ndarray, arw: float, bias_instability: float, rrw: float, *, tau0_s: float = 0.1,
             differenced: bool = False) -> np.ndarray:
    """Two-sided PSD of the rate noise ((rad/s)^2/Hz) at ``f_hz`` > 0 (N, B, K in SI); with
    ``differenced`` that of the first differences of the samples (``4 sin^2(pi f tau0)`` times)."""
    f = np.asarray(f_hz, dtype=float)
    w = 2.0 * math.pi * f
    s = arw**2 + bias_instability**2 / w + rrw**2 / w**2
    return s * 4.0 * np.sin(math.pi * f * tau0_s) ** 2 if differenced else s


def periodogram(rates: np.ndarray, tau0_s: float, differenced: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Frequencies ``f_j`` (0 < j < n/2, Hz) and the periodogram ``tau0 / n |DFT|^2`` of each column
    of ``rates`` (n samples x axes; its mean: the PSD), or of their first differences."""
    y = np.asarray(rates, dtype=float)
    if y.ndim == 1:
        y = y[:, None]
    z = np.diff(y, axis=0) if differenced else y
    n = z.shape[0]
    if n < 8:
        raise ValueError(f"periodogram needs at least 9 samples, got {y.shape[0]}")
    spec = np.abs(np.fft.rfft(z - z.mean(axis=0), axis=0)) ** 2 * tau0_s / n
    j = np.arange(spec.shape[0])
    keep = (j > 0) & (2 * j < n)
    return j[keep] / (n * tau0_s), spec[keep]


def whittle_fisher(f_hz: np.ndarray, arw: float, bias_instability: float, rrw: float, n_axes: int = 1,
                   free: tuple[str, ...] = _TERMS) -> np.ndarray:
    """Fisher information of the ``free`` parameters (a subset of ``arw``, ``bias_instability``,
    ``rrw``, in that order; SI) from the periodogram ordinates at ``f_hz`` of ``n_axes`` independent
    axes with the same terms."""
    f = np.asarray(f_hz, dtype=float)
    w = 2.0 * math.pi * f
    s = rate_psd(f, arw, bias_instability, rrw)
    grads = {"arw": 2.0 * arw * np.ones_like(f), "bias_instability": 2.0 * bias_instability / w,
             "rrw": 2.0 * rrw / w**2}
    g = np.array([grads[name] / s for name in free])
    return n_axes * (g @ g.T)


def cramer_rao_bound(n_samples: int, tau0_s: float, arw: float, bias_instability: float, rrw: float,
                     n_axes: int = 1, free: tuple[str, ...] = _TERMS) -> dict[str, float]:
    """1-sigma Cramer-Rao bound of each ``free`` parameter (SI) from one record of ``n_samples``
    at ``tau0_s`` on ``n_axes`` axes (the Fourier frequencies of its ``n_samples - 1`` differences)."""
    n = n_samples - 1
    j = np.arange(1, (n + 1) // 2)
    cov = np.linalg.inv(whittle_fisher(j / (n * tau0_s), arw, bias_instability, rrw, n_axes, free))
    return {name: float(math.sqrt(cov[k, k])) for k, name in enumerate(free)}


@dataclass(frozen=True)
class WhittleFit:
    """Maximum-Whittle-likelihood N, B, K (SI) and the bound's sigma at the estimate."""

    arw: float
    bias_instability: float
    rrw: float
    sigma: dict


def fit_whittle(rates: np.ndarray, tau0_s: float, *, rrw: bool = True, f_max_hz: float | None = None) -> WhittleFit:
    """(N, B, K) maximising the Whittle likelihood of the differenced periodogram of ``rates``
    (n samples x axes, the same terms on every axis); ``rrw=False`` holds K at 0;
    ``f_max_hz`` drops the ordinates above it."""
    f, spec = periodogram(rates, tau0_s)
    if f_max_hz is not None:
        keep = f <= f_max_hz
        f, spec = f[keep], spec[keep]
    total = spec.sum(axis=1)
    axes = spec.shape[1]
    w = 2.0 * math.pi * f
    basis = np.array([np.ones_like(f), 1.0 / w, 1.0 / w**2])  # S = sum_i theta_i^2 basis_i
    if not rrw:
        basis = basis[:2]
    # start: white level from the upper half, B from the lowest decade, K small
    white = float(np.mean(spec[len(f) // 2:]))
    start = np.log([white, white * 2.0 * math.pi * f[0] * 0.1, white * (2.0 * math.pi * f[0]) ** 2 * 0.01][:len(basis)])

    def nll(log_theta2: np.ndarray) -> float:
        s = np.exp(log_theta2) @ basis
        return float(axes * np.sum(np.log(s)) + np.sum(total / s))

    res = minimize(nll, start, method="Nelder-Mead", options={"xatol": 1e-6, "fatol": 1e-9, "maxiter": 4000})
    theta = np.sqrt(np.exp(res.x))
    n_, b_, k_ = float(theta[0]), float(theta[1]), float(theta[2]) if rrw else 0.0
    free = _TERMS if rrw else _TERMS[:2]
    cov = np.linalg.pinv(whittle_fisher(f, n_, b_, max(k_, 1e-30), axes, free))  # B or K may fit to ~0
    return WhittleFit(n_, b_, k_, {name: float(math.sqrt(cov[i, i])) for i, name in enumerate(free)})
