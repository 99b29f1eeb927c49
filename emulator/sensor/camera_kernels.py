"""Compiled passes of the per-frame geometry: the pinhole projection, the detector test, the
stellar aberration's per-star arithmetic and the attitude matrix's check, one pass each instead
of a dozen NumPy calls on (N, 3) arrays of ~100 stars (a frame asks for them several times; each NumPy call costs
microseconds there, the arithmetic nanoseconds).

Every operation is the one the NumPy code it replaces does, in the same order and in float64,
compiled without fast-math, so the results are the same bits. Matrix products stay in NumPy
(its BLAS fuses multiply-adds: an explicit loop would not give its bits).
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["aberrate_rows", "in_bounds", "pinhole_project", "rotation_matrix_ok"]


@numba.njit(cache=True, nogil=True)
def pinhole_project(v: np.ndarray, focal_px: float, cx: float, cy: float) -> np.ndarray:
    """Pixels (N, 2) of directions ``v`` (N, 3): ``(cx + f (v_x / v_z), cy + f (v_y / v_z))``,
    NaN where ``v_z`` is not > 0 (behind the camera)."""
    n = v.shape[0]
    out = np.empty((n, 2))
    for s in range(n):
        z = v[s, 2]
        if z > 0:
            out[s, 0] = cx + focal_px * (v[s, 0] / z)
            out[s, 1] = cy + focal_px * (v[s, 1] / z)
        else:
            out[s, 0] = np.nan
            out[s, 1] = np.nan
    return out


@numba.njit(cache=True, nogil=True)
def in_bounds(xy: np.ndarray, x_lo: float, x_hi: float, y_lo: float, y_hi: float) -> np.ndarray:
    """Which pixels (N, 2) have ``x_lo <= x <= x_hi`` and ``y_lo <= y <= y_hi`` (NaN: none)."""
    n = xy.shape[0]
    out = np.empty(n, np.bool_)
    for s in range(n):
        x, y = xy[s, 0], xy[s, 1]
        out[s] = x >= x_lo and x <= x_hi and y >= y_lo and y <= y_hi
    return out


@numba.njit(cache=True, nogil=True)
def aberrate_rows(u: np.ndarray, beta: np.ndarray, gamma: float, ub: np.ndarray) -> np.ndarray:
    """The relativistic aberration of unit vectors ``u`` (N, 3) for an observer at ``beta`` = v / c
    (``gamma`` its Lorentz factor, ``ub = u @ beta``): ``(u / gamma + beta + gamma / (1 + gamma)
    (u . beta) beta) / (1 + u . beta)``, normalised (the norm's squares added left to right)."""
    n = u.shape[0]
    out = np.empty((n, 3))
    k = gamma / (1.0 + gamma)
    for s in range(n):
        kb = k * ub[s]
        d = 1.0 + ub[s]
        a0 = (u[s, 0] / gamma + beta[0] + kb * beta[0]) / d
        a1 = (u[s, 1] / gamma + beta[1] + kb * beta[1]) / d
        a2 = (u[s, 2] / gamma + beta[2] + kb * beta[2]) / d
        norm = np.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
        out[s, 0], out[s, 1], out[s, 2] = a0 / norm, a1 / norm, a2 / norm
    return out


@numba.njit(cache=True, nogil=True)
def rotation_matrix_ok(m: np.ndarray, tol: float) -> bool:
    """A (3, 3) matrix is finite and ``max |m m^T - I| <= tol`` (a check: not bit-critical)."""
    for i in range(3):
        for j in range(3):
            if not np.isfinite(m[i, j]):
                return False
    for i in range(3):
        for j in range(3):
            dot = m[i, 0] * m[j, 0] + m[i, 1] * m[j, 1] + m[i, 2] * m[j, 2]
            if abs(dot - (1.0 if i == j else 0.0)) > tol:
                return False
    return True
