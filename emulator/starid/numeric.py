"""Small numeric helpers of the identifiers' hot paths."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from scipy.special import bdtrc

__all__ = ["binomial_tail", "gauss_newton_update", "row_dot", "rotvec_matrix"]


def _einsum_row_dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.einsum("ij,ij->i", a, b)


#: row-wise dot products of two (N, 3) arrays: ``np.vecdot`` (a ufunc, about half the call cost
#: of ``einsum`` on a few dozen rows) where numpy has it (>= 2.0), else ``einsum``
row_dot: Callable[[np.ndarray, np.ndarray], np.ndarray] = getattr(np, "vecdot", None) or _einsum_row_dot


def binomial_tail(j: int, n: int, p: float) -> float:
    """P(X >= j) for X ~ Binomial(n, p): ``scipy.special.bdtrc(j - 1, n, p)``, summed directly
    (each term from the last by the ratio of binomial terms) when there are at most nine terms
    and 0 < p < 1 -- about a fifth of the ufunc's call cost on a scalar, and equal to it within
    a few units in the last place."""
    if j <= 0:
        return 1.0
    if j > n:
        return 0.0
    if n - j > 8 or not 0.0 < p < 1.0:
        return float(bdtrc(j - 1, n, p))
    q = 1.0 - p
    term = math.comb(n, j) * p**j * q ** (n - j)
    total = term
    ratio = p / q
    for i in range(j, n):
        term *= (n - i) / (i + 1) * ratio
        total += term
    return min(total, 1.0)


def rotvec_matrix(x: float, y: float, z: float) -> np.ndarray:
    """exp([w]x) of a rotation vector (Rodrigues), as a 3x3 array."""
    t2 = x * x + y * y + z * z
    if t2 < 1e-8:
        s, c = 1.0 - t2 / 6.0, 0.5 - t2 / 24.0
    else:
        t = math.sqrt(t2)
        s, c = math.sin(t) / t, (1.0 - math.cos(t)) / t2
    return np.array([
        [1.0 - c * (y * y + z * z), c * x * y - s * z, c * x * z + s * y],
        [c * x * y + s * z, 1.0 - c * (x * x + z * z), c * y * z - s * x],
        [c * x * z - s * y, c * y * z + s * x, 1.0 - c * (x * x + y * y)],
    ])


def gauss_newton_update(b: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, list | None, float]:
    """One Gauss-Newton step of the Wahba problem for observed directions ``b`` and their
    predicted directions ``p = r A^T`` under the current attitude ``A`` (the algebra of
    :func:`emulator.attitude.gauss_newton_step`): the small rotation ``R`` of the update
    ``A <- R A`` (so ``p <- p R^T``), M^-1 as nested lists (None when the geometry does not fix
    the attitude; ``R`` is then the identity) and the squared size of the correction (rad^2)."""
    (s00, s01, s02), (s10, s11, s12), (s20, s21, s22) = (b.T @ p).tolist()
    (b00, b01, b02), (_, b11, b12), (_, _, b22) = (b.T @ b).tolist()
    k = float(len(b))
    m00, m11, m22, m01, m02, m12 = k - b00, k - b11, k - b22, -b01, -b02, -b12
    c00 = m11 * m22 - m12 * m12
    c01 = m02 * m12 - m01 * m22
    c02 = m01 * m12 - m02 * m11
    det = m00 * c00 + m01 * c01 + m02 * c02
    if not (math.isfinite(det) and det > 1e-12 * k**3):
        return np.eye(3), None, math.inf
    inv = 1.0 / det
    c00, c01, c02 = c00 * inv, c01 * inv, c02 * inv
    c11 = (m00 * m22 - m02 * m02) * inv
    c12 = (m01 * m02 - m00 * m12) * inv
    c22 = (m00 * m11 - m01 * m01) * inv
    g0, g1, g2 = s21 - s12, s02 - s20, s10 - s01
    x = c00 * g0 + c01 * g1 + c02 * g2
    y = c01 * g0 + c11 * g1 + c12 * g2
    z = c02 * g0 + c12 * g1 + c22 * g2
    return rotvec_matrix(x, y, z), [[c00, c01, c02], [c01, c11, c12], [c02, c12, c22]], x * x + y * y + z * z
