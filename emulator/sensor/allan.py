"""Overlapping Allan deviation of a rate record and a fit of the IEEE Std 952 / 1554 noise terms.

For rate samples y_k at a constant interval tau0, theta = cumulative sum of y tau0 and, for a
cluster of m samples (tau = m tau0)::

    AVAR(tau) = sum_k (theta[k+2m] - 2 theta[k+m] + theta[k])^2 / (2 tau^2 (N - 2m))

The noise model (IEEE Std 952-1997 annex C, two-sided PSDs)::

    AVAR(tau) = 3 Q^2 / tau^2          quantisation (angle white noise), Q in rad
              + N^2 / tau              angle random walk (rate white noise), N in rad/sqrt(s)
              + (2 ln2 / pi) B^2       bias instability (flicker rate noise), B in rad/s
              + K^2 tau / 3            rate random walk, K in rad/s/sqrt(s)

is linear in (Q^2, N^2, B^2, K^2). :func:`fit_noise_terms` solves it by iteratively reweighted,
non-negative least squares over every tau: each point is weighted by the inverse variance of
its AVAR estimate, ``2 sum_i A_i(tau)^2 / edf_i(tau)``, where ``A_i`` is term i of the current
model and ``edf_i`` the equivalent degrees of freedom of the overlapping estimator for that
noise type and cluster count (:func:`edf_overlapping`; Howe, Allan & Barnes 1981, as tabled in
NIST SP 1065). The weights come from the model, never from the measured points themselves
(weighting by the measured AVAR pulls the fit low: the points that happen to fall low get the
largest weights). Neighbouring taus are correlated, so the fit's formal covariance is too
optimistic; the spread over seeds (``bench/gyro.py --seeds``) is the honest uncertainty.

The "bias instability" here is the flicker coefficient B: its Allan deviation is the flat floor
``FLICKER_FLOOR x B = 0.664 B``. A first-order Gauss-Markov bias of standard deviation s and
correlation time T has no floor but a peak: :func:`gauss_markov_avar`, maximal at
``tau = GM_PEAK_TAU x T`` (1.89 T) where ``ADEV = GM_PEAK_ADEV x s`` (0.666 s, so a datasheet's
peak-read "bias instability" of a GM bias is about s, not s / 0.664).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize_scalar, nnls

__all__ = [
    "FLICKER_FLOOR",
    "GM_PEAK_ADEV",
    "GM_PEAK_TAU",
    "NOISE_TERMS",
    "NoiseFit",
    "allan_deviation",
    "cluster_sizes",
    "edf_overlapping",
    "fit_noise_terms",
    "gauss_markov_avar",
]

FLICKER_FLOOR = math.sqrt(2.0 * math.log(2.0) / math.pi)
"""ADEV of flicker rate noise of coefficient B is FLICKER_FLOOR x B (0.6643)."""

NOISE_TERMS = ("quantization", "arw", "bias_instability", "rrw")
"""The fit's terms, in the order of :func:`fit_noise_terms`'s ``terms``."""

_ALPHA = {"quantization": 2, "arw": 0, "bias_instability": -1, "rrw": -2}  # rate PSD ~ f^(alpha - 2)


def gauss_markov_avar(tau_s: np.ndarray, sigma: float, corr_time_s: float) -> np.ndarray:
    """Allan variance of a first-order Gauss-Markov rate (variance ``sigma^2``, correlation
    time T): ``sigma^2 (T/tau)^2 (2 tau/T - 3 + 4 exp(-tau/T) - exp(-2 tau/T))`` (RRW-like,
    ``2 sigma^2 tau / (3 T)``, for tau << T; white, ``2 sigma^2 T / tau``, for tau >> T)."""
    x = np.asarray(tau_s, dtype=float) / corr_time_s
    bracket = 2.0 * x - 3.0 + 4.0 * np.exp(-x) - np.exp(-2.0 * x)
    small = x < 1e-3
    bracket = np.where(small, (2.0 / 3.0) * x**3 - 0.5 * x**4, bracket)  # cancellation near 0
    return sigma**2 * bracket / np.maximum(x, 1e-300) ** 2


def _gm_peak() -> tuple[float, float]:
    res = minimize_scalar(lambda x: -float(gauss_markov_avar(np.array([x]), 1.0, 1.0)[0]),
                          bounds=(0.5, 5.0), method="bounded", options={"xatol": 1e-10})
    return float(res.x), math.sqrt(-float(res.fun))


GM_PEAK_TAU, GM_PEAK_ADEV = _gm_peak()
"""A Gauss-Markov rate's Allan deviation peaks at tau = 1.89 T with ADEV 0.666 sigma."""


def cluster_sizes(n_samples: int, per_decade: int = 10, max_fraction: float = 0.25) -> np.ndarray:
    """Log-spaced cluster sizes m from 1 to ``max_fraction`` x ``n_samples``, unique integers."""
    if n_samples < 8:
        raise ValueError(f"an Allan deviation needs at least 8 samples, got {n_samples}")
    top = max(1.0, max_fraction * n_samples)
    m = np.unique(np.round(np.logspace(0, math.log10(top), max(2, int(per_decade * math.log10(top)) + 1))))
    return m.astype(np.int64)


def allan_deviation(rate: np.ndarray, tau0_s: float, m: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Overlapping Allan deviation of ``rate`` (shape (N,) or (N, axes)) sampled every ``tau0_s``.

    Returns ``(tau_s, adev)`` with ``adev`` of shape (len(m),) or (len(m), axes)."""
    y = np.asarray(rate, dtype=float)
    if not tau0_s > 0:
        raise ValueError(f"tau0_s must be > 0 s, got {tau0_s}")
    n = y.shape[0]
    m = cluster_sizes(n) if m is None else np.asarray(m, dtype=np.int64)
    if np.any(m < 1) or np.any(2 * m >= n):
        raise ValueError(f"cluster sizes must be in 1..{(n - 1) // 2} for {n} samples, got {m.tolist()}")
    theta = np.concatenate([np.zeros((1,) + y.shape[1:]), np.cumsum(y * tau0_s, axis=0)])
    out = []
    for k in m:
        d = theta[2 * k:] - 2.0 * theta[k:-k] + theta[:-2 * k]
        tau = k * tau0_s
        out.append(np.sqrt(np.sum(d * d, axis=0) / (2.0 * tau * tau * (n + 1 - 2 * k))))
    return m * tau0_s, np.array(out)


def edf_overlapping(n_samples: int, m: np.ndarray, term: str) -> np.ndarray:
    """Equivalent degrees of freedom of the overlapping AVAR at cluster sizes ``m`` for one
    noise ``term`` (:data:`NOISE_TERMS`), from ``n_samples`` rate samples (N = n + 1 phase
    points). The AVAR estimate's variance is ``2 AVAR^2 / edf``."""
    if term not in _ALPHA:
        raise ValueError(f"noise term must be one of {NOISE_TERMS}, got {term!r}")
    n = float(n_samples + 1)
    m = np.asarray(m, dtype=float)
    alpha = _ALPHA[term]
    if alpha == 2:
        edf = (n + 1.0) * (n - 2.0 * m) / (2.0 * (n - m))
    elif alpha == 0:
        edf = (3.0 * (n - 1.0) / (2.0 * m) - 2.0 * (n - 2.0) / n) * 4.0 * m**2 / (4.0 * m**2 + 5.0)
    elif alpha == -1:
        edf = np.where(m == 1, 2.0 * (n - 2.0) ** 2 / (2.3 * n - 4.9), 5.0 * n**2 / (4.0 * m * (n + 3.0 * m)))
    else:
        edf = (n - 2.0) / m * ((n - 1.0) ** 2 - 3.0 * m * (n - 1.0) + 4.0 * m**2) / (n - 3.0) ** 2
    return np.maximum(edf, 1.0)


@dataclass(frozen=True)
class NoiseFit:
    """Fitted noise coefficients, SI: Q in the input's unit x s (rad), N in the unit x sqrt(s)
    (rad/sqrt(s)), B in the input's rate unit, K in the rate unit / sqrt(s). ``sigma`` holds
    the fit's formal 1-sigma of (Q, N, B, K) from its weights (optimistic: neighbouring taus
    are correlated)."""

    arw: float
    bias_instability: float
    rrw: float
    quantization: float = 0.0
    sigma: tuple[float, float, float, float] = (math.nan, math.nan, math.nan, math.nan)

    def avar_terms(self, tau_s: np.ndarray) -> np.ndarray:
        """Each term's Allan variance at ``tau_s``, shape (4, len(tau)), in :data:`NOISE_TERMS` order."""
        tau = np.asarray(tau_s, dtype=float)
        return np.array([3.0 * self.quantization**2 / tau**2, self.arw**2 / tau,
                         np.full_like(tau, (FLICKER_FLOOR * self.bias_instability) ** 2),
                         self.rrw**2 * tau / 3.0])

    def adev(self, tau_s: np.ndarray) -> np.ndarray:
        """The model's Allan deviation at ``tau_s``."""
        return np.sqrt(self.avar_terms(tau_s).sum(axis=0))


_COLUMNS = {
    "quantization": lambda tau: 3.0 / tau**2,
    "arw": lambda tau: 1.0 / tau,
    "bias_instability": lambda tau: np.full_like(tau, FLICKER_FLOOR**2),
    "rrw": lambda tau: tau / 3.0,
}


def fit_noise_terms(tau_s: np.ndarray, adev: np.ndarray, n_samples: int, tau0_s: float, *,
                    rrw: bool = True, terms: tuple[str, ...] | None = None, iterations: int = 8) -> NoiseFit:
    """Fit the noise terms to one Allan-deviation curve (IRLS, non-negative, on AVAR).

    ``terms`` (default quantisation, ARW, B and, if ``rrw``, K) are the ones fitted; the rest
    are 0. Points are weighted by the inverse variance of their AVAR under the current model
    (:func:`edf_overlapping`), starting from equal relative weights."""
    tau = np.asarray(tau_s, dtype=float)
    avar = np.asarray(adev, dtype=float) ** 2
    if tau.shape != avar.shape or tau.ndim != 1 or tau.size < 3:
        raise ValueError(f"need matching 1-D tau and adev with >= 3 points, got {tau.shape} and {avar.shape}")
    if terms is None:
        terms = ("quantization", "arw", "bias_instability") + (("rrw",) if rrw else ())
    unknown = [t for t in terms if t not in _COLUMNS]
    if unknown or not terms:
        raise ValueError(f"terms must be a non-empty subset of {NOISE_TERMS}, got {terms!r}")
    m = np.maximum(np.round(tau / tau0_s), 1.0)
    design = np.column_stack([_COLUMNS[t](tau) for t in terms])
    edf = np.array([edf_overlapping(n_samples, m, t) for t in terms])
    # start: every point the same relative weight, against a smooth first guess (a plain fit)
    scale = np.abs(avar).max() or 1.0
    coef, _ = nnls(design / scale, avar / scale)
    sd = np.full(tau.shape, 1.0)
    for _ in range(max(1, iterations)):
        parts = design * coef[None, :]
        model = parts.sum(axis=1)
        floor = 1e-12 * max(float(model.max()), float(avar.max()), 1e-300)
        var = 2.0 * np.sum(parts**2 / edf.T, axis=1)
        sd = np.sqrt(np.maximum(var, (floor * 1e-3) ** 2)) if np.any(var > 0) else np.full(tau.shape, floor)
        coef, _ = nnls(design / sd[:, None], avar / sd)
    weighted = design / sd[:, None]
    try:
        cov = np.linalg.inv(weighted.T @ weighted)
        sig2 = np.sqrt(np.maximum(np.diag(cov), 0.0))
    except np.linalg.LinAlgError:
        sig2 = np.full(len(terms), math.nan)
    values = dict.fromkeys(NOISE_TERMS, 0.0)
    sigmas = dict.fromkeys(NOISE_TERMS, 0.0)
    for t, c, s in zip(terms, coef, sig2, strict=True):
        values[t] = math.sqrt(c)
        # d sqrt(c) = dc / (2 sqrt(c)); at c = 0 quote sqrt(sigma_c)
        sigmas[t] = s / (2.0 * math.sqrt(c)) if c > 0 else math.sqrt(s)
    return NoiseFit(values["arw"], values["bias_instability"], values["rrw"], values["quantization"],
                    tuple(sigmas[t] for t in NOISE_TERMS))
