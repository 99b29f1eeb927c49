"""Sub-pixel centroids of point sources: a compiled fit of a pixel-integrated Gaussian.

:func:`gauss_newton` fits a pixel-integrated Gaussian plus a flat background to each star's
window by weighted least squares (Gauss–Newton with Levenberg–Marquardt damping), weights
``1 / (noise^2 + signal / gain)`` — the maximum-likelihood estimate for shot plus read noise,
which reaches the Cramér–Rao bound and has no pixel-phase bias on Gaussian PSFs
(``bench/sensor.py``). Saturated pixels get zero weight. From the start that ``emulator.firmware.detect``
gives it (the 3x3 intensity-weighted centre and one PSF sigma for the frame) it takes 2-4
iterations. Intensity-weighted centres were measured too and are biased toward the pixel centre
(~0.02-0.05 px at sigma 0.7 px) and far noisier at low SNR.

The fit is compiled with Numba (``nopython``, IEEE arithmetic: no fast-math, so results do not
depend on vectorisation choices; ``nogil``, so the renderer's worker thread runs meanwhile). A
star is a few hundred pixels and five parameters, so the batched NumPy form this replaced spent
its time in ~70 array calls per iteration, not in arithmetic: compiled, a slew frame's 38 stars
take 0.29 ms instead of 1.74 ms, with the same fitted parameters to 1e-15 px. The compiled
code is cached on disk (``cache=True``), so only the first run on a machine pays the
compilation (~5 s for all kernels; ``Simulation``'s warm-up frame pays it, before any paced loop).

Per axis the model is ``E_j = (erf(v_{j+1}) - erf(v_j)) / 2`` with ``v = (edge - centre) /
(sqrt(2) sigma)``; the centre and sigma derivatives are differences of the Gaussian and of
``v`` times the Gaussian at the same edges, so one pass of ``erf``/``exp`` per axis gives the
model and every Jacobian column as products of the two axes' profiles.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numba
import numpy as np

__all__ = ["gauss_newton"]

_INV_SQRT2 = 1.0 / math.sqrt(2.0)
_INV_SQRT2PI = 1.0 / math.sqrt(2.0 * math.pi)
_INV_SQRTPI = 1.0 / math.sqrt(math.pi)

# per parameter (x, y, flux, background, sigma): stop when the step is below this absolute
# size or this fraction of the value (background: a nuisance parameter, no relative floor)
_ABS_TOL = np.array([1e-5, 1e-5, 0.0, 0.0, 0.0])
_REL_TOL = np.array([0.0, 0.0, 5e-3, np.inf, 5e-3])
_LOWER = np.array([-np.inf, -np.inf, 1e-3, -np.inf, 0.2])
_UPPER = np.array([np.inf, np.inf, np.inf, np.inf, 8.0])


def gauss_newton(groups: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]], noise: float, gain: float,
                 fit_sigma: bool, iterations: int) -> list[np.ndarray]:
    """Fit every star of ``groups``: per window size, (windows (M, n, n), start parameters
    (M, 5: x, y, flux, background, sigma in window coordinates; pixel (i, j) spans
    [j - 0.5, j + 0.5] x [i - 0.5, i + 0.5]), saturated (M, n, n) bool). Returns the fitted
    parameters (M, 5) per group; with ``fit_sigma`` False the sigma stays at its start.

    Iteratively reweighted Gauss–Newton with Levenberg–Marquardt damping, at most
    ``iterations`` evaluations per star. Each trial point is kept only if it lowers the negative
    log-likelihood ``sum(r^2 / v + ln v)`` (v = noise^2 + model / gain, over the unsaturated
    pixels); otherwise the damping grows tenfold and the step is retried from the last kept
    point, so noise blobs settle instead of wandering. A star stops when each step is below 0.3
    of that parameter's standard error (from the inverse of the damped normal matrix), or below
    1e-5 px in position and 0.5 % in flux and sigma (noise-free images), and then takes that
    last, sub-noise step unverified. Steps are limited to 1 px in position and 30 % in sigma,
    the whole step scaled alike (clipping one component would break the joint
    flux/background/sigma step). A star whose normal matrix is singular (every pixel saturated,
    say) stops at its last kept point; the other stars are not affected.
    """
    out = []
    for win, p0, sat in groups:
        m, n = win.shape[0], win.shape[1]
        if p0.shape != (m, 5) or win.shape != (m, n, n) or sat.shape != win.shape:
            raise ValueError(f"groups need windows (M, n, n), start parameters (M, 5) and a saturation mask "
                             f"like the windows; got {win.shape}, {p0.shape}, {sat.shape}")
        params = np.array(p0, dtype=np.float64, order="C")
        if m:
            _fit_stars(np.ascontiguousarray(win, dtype=np.float64), np.ascontiguousarray(~sat, dtype=np.bool_),
                       params, float(noise), float(gain), bool(fit_sigma), int(iterations),
                       _ABS_TOL, _REL_TOL, _LOWER, _UPPER)
        out.append(params)
    return out


@numba.njit(cache=True, nogil=True)
def _axis_profiles(c: float, sigma: float, n: int, e: np.ndarray, de_dc: np.ndarray, de_ds: np.ndarray) -> None:
    """Unit pixel-integrated 1-D Gaussian ``e`` (n) centred at ``c`` and its derivatives with
    respect to the centre and sigma, pixel j spanning [j - 0.5, j + 0.5]."""
    k = _INV_SQRT2 / sigma
    v0 = (-0.5 - c) * k
    erf0, g0 = math.erf(v0), math.exp(-v0 * v0)
    vg0 = v0 * g0
    for j in range(n):
        v1 = (j + 0.5 - c) * k
        erf1, g1 = math.erf(v1), math.exp(-v1 * v1)
        vg1 = v1 * g1
        e[j] = 0.5 * (erf1 - erf0)
        de_dc[j] = -(g1 - g0) * _INV_SQRT2PI / sigma
        de_ds[j] = -(vg1 - vg0) * _INV_SQRTPI / sigma
        erf0, g0, vg0 = erf1, g1, vg1


@numba.njit(cache=True, nogil=True)
def _evaluate(win: np.ndarray, unsat: np.ndarray, p: np.ndarray, noise: float, gain: float, hess: np.ndarray,
              grad: np.ndarray, ex: np.ndarray, dxc: np.ndarray, dxs: np.ndarray, ey: np.ndarray, dyc: np.ndarray,
              dys: np.ndarray, px: np.ndarray) -> float:
    """Negative log-likelihood at ``p`` (x, y, flux, background, sigma), with the normal matrix
    ``hess`` (5, 5: J^T W J) and gradient ``grad`` (5: J^T W r) written in place; the caller
    uses their first 4 rows and columns when sigma is fixed.

    The sums are written out as scalars (the Jacobian row of a pixel is x, y, flux, background,
    sigma: ``f Ey dEx/dc``, ``f dEy/dc Ex``, ``Ey Ex``, ``1``, ``f (dEy/ds Ex + Ey dEx/ds)``),
    which keeps them in registers: ~9 ns a pixel, a tenth of the same sums over arrays. The
    ``sum(ln v)`` term is the logarithm of the variances' running product (flushed to the sum
    whenever it leaves [1e-150, 1e150]): one ``log`` per evaluation, not one per pixel (the log
    was ~30 % of a windowed frame's fits). It rounds differently from a sum of logs (~1e-15
    relative), and the likelihood only decides whether a trial point is kept, so the fitted
    parameters change only if a trial's likelihood ties the best kept one to that precision.

    The sums are taken in three passes over the pixels, each adding to its own accumulators in
    the pixels' order: the first computes each pixel's weight, weighted residual, PSF value and
    Jacobian terms into ``px`` (6, >= n * n: the unsaturated pixels, in order) with the
    likelihood; the second the gradient and the position-flux block of the normal matrix; the
    third its background and sigma rows. Every sum is the same sequence of the same operations
    as in one pass, so the results are the same bits. One pass was ~20 % slower (measured; the
    likely cause, not checked in the assembly: its 22 accumulators exceed the 16 vector registers).
    """
    n = win.shape[0]
    _axis_profiles(p[0], p[4], n, ex, dxc, dxs)
    _axis_profiles(p[1], p[4], n, ey, dyc, dys)
    f, bg = p[2], p[3]
    fg, noise2 = f / gain, noise * noise
    chi2 = 0.0
    log_var = 0.0
    prod = 1.0  # the variances' product since the last logarithm
    m = 0  # unsaturated pixels so far
    for i in range(n):
        eyi, fey, fdyc, fdys = ey[i], f * ey[i], f * dyc[i], f * dys[i]
        for j in range(n):
            if not unsat[i, j]:
                continue
            psf = eyi * ex[j]
            var = psf * fg + noise2  # the model above its background, > 0
            r = win[i, j] - (f * psf + bg)
            w = 1.0 / var
            wr = w * r
            chi2 += wr * r
            prod *= var
            if not 1e-150 < prod < 1e150:  # (never under- or overflows: each var is in (0, 1e158))
                log_var += math.log(prod)
                prod = 1.0
            px[0, m] = w
            px[1, m] = wr
            px[2, m] = psf
            px[3, m] = fey * dxc[j]
            px[4, m] = fdyc * ex[j]
            px[5, m] = fdys * ex[j] + fey * dxs[j]
            m += 1
    g0 = g1 = g2 = g3 = g4 = 0.0
    h00 = h10 = h11 = h20 = h21 = h22 = 0.0
    for q in range(m):
        w, wr, psf, j0, j1, j4 = px[0, q], px[1, q], px[2, q], px[3, q], px[4, q], px[5, q]
        g0 += wr * j0
        g1 += wr * j1
        g2 += wr * psf
        g3 += wr
        g4 += wr * j4
        w0, w1, w2 = w * j0, w * j1, w * psf
        h00 += w0 * j0
        h10 += w1 * j0
        h11 += w1 * j1
        h20 += w2 * j0
        h21 += w2 * j1
        h22 += w2 * psf
    h30 = h31 = h32 = h33 = h40 = h41 = h42 = h43 = h44 = 0.0
    for q in range(m):
        w, psf, j0, j1, j4 = px[0, q], px[2, q], px[3, q], px[4, q], px[5, q]
        w0, w1, w2, w4 = w * j0, w * j1, w * psf, w * j4
        h30 += w0
        h31 += w1
        h32 += w2
        h33 += w
        h40 += w4 * j0
        h41 += w4 * j1
        h42 += w4 * psf
        h43 += w4
        h44 += w4 * j4
    nll = (log_var + math.log(prod)) + chi2
    lower = ((0, 0, h00), (1, 0, h10), (1, 1, h11), (2, 0, h20), (2, 1, h21), (2, 2, h22), (3, 0, h30),
             (3, 1, h31), (3, 2, h32), (3, 3, h33), (4, 0, h40), (4, 1, h41), (4, 2, h42), (4, 3, h43),
             (4, 4, h44))
    for a, b, v in lower:
        hess[a, b] = v
        hess[b, a] = v
    grad[0], grad[1], grad[2], grad[3], grad[4] = g0, g1, g2, g3, g4
    return nll


@numba.njit(cache=True, nogil=True)
def _spd_inverse(a: np.ndarray, npar: int, inv: np.ndarray, low: np.ndarray, li: np.ndarray) -> bool:
    """Inverse of the symmetric positive-definite ``a`` (npar, npar) by Cholesky; False if it
    is not positive definite (singular). ``low`` and ``li`` (npar, npar) are work arrays (their
    contents are not read before they are written)."""
    for i in range(npar):
        for j in range(i + 1):
            s = a[i, j]
            for k in range(j):
                s -= low[i, k] * low[j, k]
            if i == j:
                if not s > 0.0:
                    return False
                low[i, i] = math.sqrt(s)
            else:
                low[i, j] = s / low[j, j]
    # inverse of the triangular factor, then inv = L^-T L^-1
    for i in range(npar):
        li[i, i] = 1.0 / low[i, i]
        for j in range(i):
            s = 0.0
            for k in range(j, i):
                s -= low[i, k] * li[k, j]
            li[i, j] = s / low[i, i]
    for i in range(npar):
        for j in range(i + 1):
            s = 0.0
            for k in range(i, npar):
                s += li[k, i] * li[k, j]
            inv[i, j] = s
            inv[j, i] = s
    return True


@numba.njit(cache=True, nogil=True)
def _fit_stars(wins: np.ndarray, unsat: np.ndarray, params: np.ndarray, noise: float, gain: float,
               fit_sigma: bool, iterations: int, abs_tol: np.ndarray, rel_tol: np.ndarray,
               lower: np.ndarray, upper: np.ndarray) -> None:
    """Fit each star of ``wins`` (M, n, n) in place of its start ``params`` (M, 5)."""
    _fit_stars_with(wins, unsat, params, noise, gain, fit_sigma, iterations, abs_tol, rel_tol, lower, upper,
                    _fit_scratch(wins.shape[1]))


@numba.njit(cache=True, nogil=True)
def _fit_scratch(n: int) -> np.ndarray:
    """The work arrays of :func:`_fit_stars_with` for windows up to ``n`` px across, in one
    allocation (rows: 6 axis profiles of n, then 5x5 matrices and 5-vectors, then the per-pixel
    terms of :func:`_evaluate`, 6 x n x n)."""
    return np.zeros(6 * n + 6 * 25 + 6 * 5 + 6 * n * n)


@numba.njit(cache=True, nogil=True)
def _fit_stars_with(wins: np.ndarray, unsat: np.ndarray, params: np.ndarray, noise: float, gain: float,
                    fit_sigma: bool, iterations: int, abs_tol: np.ndarray, rel_tol: np.ndarray,
                    lower: np.ndarray, upper: np.ndarray, work: np.ndarray) -> None:
    """:func:`_fit_stars` with its work arrays carved from ``work`` (:func:`_fit_scratch` of at
    least the window size): one allocation for any number of calls, the same arithmetic."""
    m, n = wins.shape[0], wins.shape[1]
    npar = 5 if fit_sigma else 4
    ex, dxc, dxs = work[0:n], work[n:2 * n], work[2 * n:3 * n]
    ey, dyc, dys = work[3 * n:4 * n], work[4 * n:5 * n], work[5 * n:6 * n]
    o = 6 * n
    mats = work[o:o + 6 * 25].reshape((6, 5, 5))
    vecs = work[o + 6 * 25:o + 6 * 25 + 6 * 5].reshape((6, 5))
    hess_t, grad_t = mats[0], vecs[0]                  # at the trial point
    hess, grad = mats[1], vecs[1]                      # at the last kept point
    damped, cov = mats[2, :npar, :npar], mats[3, :npar, :npar]
    low, li = mats[4, :npar, :npar], mats[5, :npar, :npar]
    step, ast = vecs[2, :npar], vecs[3, :npar]
    kept, trial = vecs[4], vecs[5]
    px = work[o + 6 * 25 + 6 * 5:o + 6 * 25 + 6 * 5 + 6 * n * n].reshape((6, n * n))
    for s in range(m):
        kept[:] = params[s]
        trial[:] = params[s]
        best = np.inf
        lam = 1e-4
        done = False
        for _ in range(iterations):
            nll = _evaluate(wins[s], unsat[s], trial, noise, gain, hess_t, grad_t, ex, dxc, dxs, ey, dyc, dys,
                            px)
            better = nll <= best
            if better:
                hmax = 0.0
                for a in range(npar):
                    hmax = max(hmax, hess_t[a, a])
                for a in range(npar):  # regularised: 1e-9 of the largest diagonal
                    hess_t[a, a] += 1e-9 * hmax
                hess[:, :] = hess_t  # (sigma fixed: its row and column go unused)
                grad[:] = grad_t
                best = nll
                kept[:] = trial
                lam = max(lam * 0.3, 1e-7)
            else:
                lam *= 10.0
            for a in range(npar):
                for b in range(npar):
                    damped[a, b] = hess[a, b]
                damped[a, a] += lam * hess[a, a]
            if not _spd_inverse(damped, npar, cov, low, li):
                break  # singular: stop at the last kept point
            converged = True
            for a in range(npar):
                sa = 0.0
                for b in range(npar):
                    sa += cov[a, b] * grad[b]
                step[a] = sa
                ast[a] = abs(sa)
                floor = max(abs_tol[a], rel_tol[a] * abs(kept[a])) if abs(kept[a]) > 0.0 else abs_tol[a]
                if not (sa * sa <= 0.09 * abs(cov[a, a]) or ast[a] <= floor):
                    converged = False
            converged = converged or lam > 1e6
            # trust region: max(1, position step / 1 px, sigma step / (0.3 sigma))
            scale = max(1.0, ast[0], ast[1])
            if fit_sigma:
                scale = max(scale, ast[4] / (0.3 * kept[4]))
            for a in range(5):
                v = kept[a] + step[a] / scale if a < npar else kept[a]
                trial[a] = min(max(v, lower[a]), upper[a])
            if converged:  # the last step is below the noise: take it unverified
                done = True
                break
        params[s] = trial if done else kept
