"""Sub-pixel centroids of point sources: a batched fit of a pixel-integrated Gaussian.

:func:`gauss_newton` fits a pixel-integrated Gaussian plus a flat background to stacked
windows by weighted least squares (Gauss–Newton with Levenberg–Marquardt damping, batched over
all stars), weights ``1 / (noise^2 + signal / gain)`` — the maximum-likelihood estimate for
shot plus read noise, which reaches the Cramér–Rao bound and has no pixel-phase bias on
Gaussian PSFs (``bench/sensor.py``). Saturated pixels get zero weight. From the start that
``emulator.detect`` gives it (the 3x3 intensity-weighted centre and one PSF sigma for the frame)
it takes 2-4 iterations. Intensity-weighted centres were measured too and are biased toward the
pixel centre (~0.02-0.05 px at sigma 0.7 px) and far noisier at low SNR.

Speed: the model and every Jacobian column are outer products of per-axis profiles, both axes
in one pass (:func:`_model`); the state is carried for the stars still iterating only, and both
window sizes share one loop (a few leftover small windows join the large ones, zero-weight
padded).
"""

from __future__ import annotations

import functools
from collections.abc import Iterator, Sequence

import numpy as np
from scipy.special import erf

__all__ = ["gauss_newton"]

_SQRT2 = np.sqrt(2.0)
_INV_SQRT2PI = 1.0 / np.sqrt(2.0 * np.pi)


# Jacobian planes are outer products of a y (row) and an x (column) profile. Profiles per axis,
# as indices into the differenced base of :func:`_model`: 0 erf(v), 1 exp(-v^2), 2 v exp(-v^2),
# 3 ones (v = (pixel edge - centre) / (sqrt(2) sigma)). Planes: x0, y0, flux, background, then
# (sigma fitted) the y and x halves of the sigma column. The constant factors of the profiles
# (e = d erf / 2, de/dcentre = -d exp / (sqrt(2 pi) sigma), de/dsigma = -d (v exp) / (sqrt(pi) sigma))
# and the flux are folded into one factor per plane: flux / sigma * _PLANE_A + _PLANE_C.
_ROW_PROFILE = np.array([0, 1, 0, 3, 2, 0])
_COL_PROFILE = np.array([1, 0, 0, 3, 0, 2])
_PLANE_A = np.array([-0.5 * _INV_SQRT2PI, -0.5 * _INV_SQRT2PI, 0.0, 0.0, -0.5 / np.sqrt(np.pi), -0.5 / np.sqrt(np.pi)])
_PLANE_C = np.array([0.0, 0.0, 0.25, 1.0, 0.0, 0.0])


def _model_base(m: int, n: int) -> np.ndarray:
    """Work array (M, 2 axes, 4, n + 1) for :func:`_model`. Its last plane holds the pixel-edge
    index, whose differences are the background plane's ones."""
    base = np.zeros((m, 2, 4, n + 1))
    base[:, :, 3] = np.arange(n + 1)
    return base


def _model(p: np.ndarray, n: int, fit_sigma: bool, base: np.ndarray | None = None
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixel-integrated Gaussian model (M, n*n), its unit-flux profile (M, n*n) and Jacobian
    (M, P, n*n), P = 5 (or 4, sigma fixed), for parameters ``p`` (M, 5: x, y, flux, background,
    sigma; pixel (i, j) spans [j - 0.5, j + 0.5] x [i - 0.5, i + 0.5]); ``base``
    (:func:`_model_base`) is reused scratch.

    Both axes in one pass: the antiderivatives (erf, Gaussian, v x Gaussian) at the pixel edges
    are differenced in one operation, and every Jacobian column is an outer product of per-axis
    profiles (the sigma column a sum of two), so one gather per axis and one broadcast product
    build them all.
    """
    m = len(p)
    if base is None:
        base = _model_base(m, n)
    k = (1.0 / _SQRT2) / p[:, 4]
    v = (_edges(n) - p[:, :2, None]) * k[:, None, None]  # (M, 2, n + 1): x then y
    erf(v, out=base[:, :, 0])
    g = base[:, :, 1]
    np.multiply(v, v, out=g)
    np.negative(g, out=g)
    np.exp(g, out=g)
    if fit_sigma:
        np.multiply(v, g, out=base[:, :, 2])
    prof = base[..., 1:] - base[..., :-1]  # (M, 2, 4, n)
    planes = 6 if fit_sigma else 4
    rows = prof[:, 1][:, _ROW_PROFILE[:planes]]
    rows *= ((p[:, 2] / p[:, 4])[:, None] * _PLANE_A[:planes] + _PLANE_C[:planes])[:, :, None]
    cols = prof[:, 0][:, _COL_PROFILE[:planes]]
    if m >= 8:  # the same products; einsum's loop is faster on many stars, broadcasting on few
        jac = np.einsum("mki,mkj->mkij", rows, cols)  # (M, planes, n, n)
    else:
        jac = rows[:, :, :, None] * cols[:, :, None, :]
    psf = jac[:, 2].reshape(m, n * n)
    model = psf * p[:, 2, None]
    model += p[:, 3, None]
    if fit_sigma:
        jac[:, 4] += jac[:, 5]
        return model, psf, jac[:, :5].reshape(m, 5, n * n)
    return model, psf, jac.reshape(m, 4, n * n)


@functools.lru_cache(maxsize=32)
def _edges(n: int) -> np.ndarray:
    """Pixel edges -0.5 .. n - 0.5 (read-only)."""
    e = np.arange(n + 1.0) - 0.5
    e.flags.writeable = False
    return e


class _Pixels:
    """The windows of one size of the stars still iterating (rows ``lo:lo + count`` of the
    joint Gauss–Newton state)."""

    def __init__(self, win: np.ndarray, sat: np.ndarray) -> None:
        m, self.n = win.shape[0], win.shape[1]
        self.count = m
        self.data = win.reshape(m, -1)
        self.unsat = (~sat.reshape(m, -1)).astype(float) if sat.any() else None
        self.base = _model_base(m, self.n)

    def select(self, keep: np.ndarray) -> None:
        self.data, self.base = self.data[keep], self.base[keep]
        if self.unsat is not None:
            self.unsat = self.unsat[keep]
        self.count = len(self.data)

    def padded(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Data and weights mask in windows of ``n >= self.n`` px, padded at the far sides with
        zero-weight pixels (which change none of the fit's sums)."""
        k, n0 = self.count, self.n
        data = np.zeros((k, n, n))
        data[:, :n0, :n0] = self.data.reshape(k, n0, n0)
        unsat = np.zeros((k, n, n))
        unsat[:, :n0, :n0] = 1.0 if self.unsat is None else self.unsat.reshape(k, n0, n0)
        return data.reshape(k, -1), unsat.reshape(k, -1)

    def absorb(self, other: _Pixels) -> None:
        """Append the stars of ``other`` (windows no larger), zero-weight padded."""
        data, unsat = other.padded(self.n)
        self.unsat = np.concatenate([np.ones_like(self.data) if self.unsat is None else self.unsat, unsat])
        self.data = np.concatenate([self.data, data])
        self.base = np.concatenate([self.base, _model_base(other.count, self.n)])
        self.count += other.count


class _State:
    """Per-star Gauss–Newton state of the stars still iterating, all window sizes together."""

    _PER_STAR = ("ids", "group", "trial", "kept", "nll", "hess", "grad", "lam")

    def __init__(self, params: np.ndarray, group: np.ndarray, npar: int) -> None:
        m = len(params)
        self.ids = np.arange(m)             # rows of the joint parameter array
        self.group = group                  # the window group each star came from
        self.trial, self.kept = params.copy(), params.copy()   # next trial point, last kept point
        self.nll = np.full(m, np.inf)
        self.hess = np.zeros((m, npar, npar))
        self.grad = np.zeros((m, npar))
        self.lam = np.full(m, 1e-4)

    def select(self, keep: np.ndarray) -> None:
        for name in self._PER_STAR:
            setattr(self, name, getattr(self, name)[keep])


def gauss_newton(groups: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]], noise: float, gain: float,
                 fit_sigma: bool, iterations: int) -> list[np.ndarray]:
    """Iteratively reweighted Gauss–Newton with Levenberg–Marquardt damping; saturated pixels get
    zero weight. ``groups``: (windows (M, n, n), start parameters (M, 5), saturated (M, n, n))
    per window size; returns the fitted parameters per group.

    Each trial point is kept only if it lowers the negative log-likelihood
    ``sum(r^2 / v + ln v)`` (v = noise^2 + model / gain); otherwise the damping grows tenfold
    and the step is retried from the last kept point, so noise blobs settle instead of wandering.
    A star stops when each step is below 0.3 of that parameter's standard error (from the
    inverse of the damped normal matrix), or below 1e-5 px in position and 0.5 % in flux and
    sigma (noise-free images); the background is a nuisance parameter. From the 3x3 centre and
    a common sigma estimate that takes 2-4 iterations on Gaussian PSFs; on real, non-Gaussian
    PSFs flux and background trade slowly, which the relative criterion stops. A singular
    normal matrix stops its star's whole group at the last kept points.

    Only the stars still iterating are carried, the steps of all window sizes are taken
    together, and once a group of small windows is down to a few stars it joins the larger
    windows (zero-weight padding), so the slow stars of a frame share one loop of per-iteration
    overhead.
    """
    npar = 5 if fit_sigma else 4
    params = np.concatenate([p for _, p, _ in groups])
    sizes = [len(p) for _, p, _ in groups]
    st = _State(params, np.repeat(np.arange(len(groups)), sizes), npar)
    pixels = [_Pixels(win, sat) for win, _, sat in groups]
    stopped: set[int] = set()
    for _ in range(iterations):
        if len(pixels) == 2:  # join a small leftover to the larger windows (cheap when few)
            small, big = sorted(pixels, key=lambda px: px.n)
            if small.count * big.n * big.n <= 2048:
                if small is pixels[1]:  # keep the state's row order: pixels[0] rows come first
                    big.absorb(small)
                else:
                    small.data, small.unsat = small.padded(big.n)
                    small.base, small.n = _model_base(small.count, big.n), big.n
                    small.absorb(big)
                    big = small
                pixels = [big]
        better = [_gn_evaluate(st, px, lo, hi, noise, gain, fit_sigma, npar)
                  for px, lo, hi in _row_ranges(pixels)]
        better = better[0] if len(better) == 1 else np.concatenate(better)
        if not _gn_step(st, better, params, fit_sigma, npar, stopped, pixels):
            break
    params[st.ids] = st.kept
    return np.split(params, np.cumsum(sizes)[:-1])


def _row_ranges(pixels: list[_Pixels]) -> Iterator[tuple[_Pixels, int, int]]:
    """(window group, first row, end row) in the state's row order."""
    lo = 0
    for px in pixels:
        yield px, lo, lo + px.count
        lo += px.count


def _gn_evaluate(st: _State, px: _Pixels, lo: int, hi: int, noise: float, gain: float, fit_sigma: bool,
                 npar: int) -> np.ndarray:
    """Model, likelihood and (where it improved) normal equations of rows lo:hi; returns ``better``."""
    diag = slice(None, None, npar + 1)  # the diagonal of a flattened (npar, npar) matrix
    trial = st.trial[lo:hi]
    model, psf, jac = _model(trial, px.n, fit_sigma, px.base)
    var = psf * (trial[:, 2, None] / gain)  # the model above its background, >= 0
    var += noise * noise
    resid = px.data - model
    wts = 1.0 / var if px.unsat is None else px.unsat / var
    wr = wts * resid
    logv = np.log(var)
    if px.unsat is not None:
        logv *= px.unsat
    logv += wr * resid
    nll = logv.sum(axis=1)  # sum(w r^2 + ln v) over the unsaturated pixels
    better = nll <= st.nll[lo:hi]
    if better.all():
        hess = (jac * wts[:, None, :]) @ jac.transpose(0, 2, 1)
        grad = (jac @ wr[:, :, None])[:, :, 0]
        sel = slice(lo, hi)
    else:
        bi = np.flatnonzero(better)
        if not bi.size:
            return better
        jac, nll, trial = jac[bi], nll[bi], trial[bi]
        hess = (jac * wts[bi, None, :]) @ jac.transpose(0, 2, 1)
        grad = (jac @ wr[bi, :, None])[:, :, 0]
        sel = bi + lo
    hd = hess.reshape(-1, npar * npar)[:, diag]  # regularised: 1e-9 of the largest diagonal
    hd += 1e-9 * hd.max(axis=1, keepdims=True)
    st.hess[sel], st.grad[sel], st.nll[sel], st.kept[sel] = hess, grad, nll, trial
    return better


def _gn_step(st: _State, better: np.ndarray, params: np.ndarray, fit_sigma: bool, npar: int,
             stopped: set[int], pixels: list[_Pixels]) -> bool:
    """Damping update, step and stopping test for every star; stars that stop are written to
    ``params`` and leave the state. False when none is left."""
    diag = slice(None, None, npar + 1)
    if better.all():
        st.lam *= 0.3
        np.maximum(st.lam, 1e-7, out=st.lam)
    else:
        st.lam[better] = np.maximum(st.lam[better] * 0.3, 1e-7)
        st.lam[~better] *= 10.0
    damped = st.hess.copy()
    dd = damped.reshape(-1, npar * npar)[:, diag]
    dd += st.lam[:, None] * dd
    while True:
        try:
            cov = np.linalg.inv(damped)
            break
        except np.linalg.LinAlgError:  # stop the groups of the singular stars at their kept points
            for i in range(len(damped)):
                try:
                    np.linalg.inv(damped[i])
                except np.linalg.LinAlgError:
                    stopped.add(int(st.group[i]))
            off = np.isin(st.group, list(stopped))
            params[st.ids[off]] = st.kept[off]
            if not _gn_select(st, ~off, pixels):
                return False
            damped = damped[~off]
    step = (cov @ st.grad[:, :, None])[:, :, 0]
    kept = st.kept
    ast = np.abs(step)
    # converged: 0.3 standard errors, or the absolute / relative floors (background: a nuisance,
    # its relative floor is infinite)
    tiny = step * step <= 0.09 * np.abs(cov.reshape(-1, npar * npar)[:, diag])
    tiny |= ast <= np.fmax(_ABS_TOL[:npar], _REL_TOL[:npar] * np.abs(kept[:, :npar]))
    done = tiny.all(axis=1)
    done |= st.lam > 1e6
    # trust region: at most 1 px in position and 30 % in sigma, the whole step scaled alike
    # (clipping one component would break the joint flux/background/sigma step)
    if fit_sigma:
        ast[:, 4] /= 0.3 * kept[:, 4]
        ast[:, 2:4] = 1.0
    else:
        ast[:, 2:] = 1.0
    step /= ast.max(axis=1, keepdims=True)  # max(1, position step, sigma step / 0.3 sigma)
    if fit_sigma:
        trial = kept + step
    else:
        trial = kept.copy()
        trial[:, :npar] += step
    np.maximum(trial, _LOWER, out=trial)   # flux >= 1e-3, 0.2 <= sigma <= 8
    np.minimum(trial, _UPPER, out=trial)
    st.trial = trial
    if done.any():
        params[st.ids[done]] = trial[done]  # the last step is below the noise: take it unverified
        return _gn_select(st, ~done, pixels)
    return True


def _gn_select(st: _State, keep: np.ndarray, pixels: list[_Pixels]) -> bool:
    """Keep the rows ``keep`` of the state and of each window group; False when none is left."""
    st.select(keep)
    for px, lo, hi in list(_row_ranges(pixels)):
        seg = keep[lo:hi]
        if not seg.all():
            px.select(seg)
    pixels[:] = [px for px in pixels if px.count]
    return bool(pixels)


_REL_TOL = np.array([0.0, 0.0, 5e-3, np.inf, 5e-3])
_ABS_TOL = np.array([1e-5, 1e-5, 0.0, 0.0, 0.0])
_LOWER = np.array([-np.inf, -np.inf, 1e-3, -np.inf, 0.2])
_UPPER = np.array([np.inf, np.inf, np.inf, np.inf, 8.0])
