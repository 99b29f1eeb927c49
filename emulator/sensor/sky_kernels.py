"""Compiled passes of the sky query (:meth:`emulator.sensor.sky.Sky.stars_in_view`): the cone
filter of the cached candidate rows and the selection of the stars on the detector, brightest
first, one pass each instead of ~a dozen NumPy calls on ~100 rows.

Each does what the NumPy code it replaces did, in the same order in float64 without fast-math:
the squared chord as ``einsum("ij,ij->i", d, d)`` sums it (left to right from zero), the order a
stable sort of the magnitudes (ties keep catalogue order), the gathers exact copies. Matrix
products stay in NumPy (its BLAS fuses multiply-adds).
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["rows_within", "select_in_view"]


@numba.njit(cache=True, nogil=True)
def rows_within(unit: np.ndarray, rows: np.ndarray, b0: float, b1: float, b2: float, chord2: float) -> np.ndarray:
    """The ``rows`` (in their order) whose unit vectors lie within the squared chord ``chord2`` of
    ``(b0, b1, b2)``: ``rows[einsum('ij,ij->i', d, d) <= chord2]`` for ``d = unit[rows] - b``."""
    out = np.empty(rows.shape[0], np.int64)
    k = 0
    for i in range(rows.shape[0]):
        r = rows[i]
        dx, dy, dz = unit[r, 0] - b0, unit[r, 1] - b1, unit[r, 2] - b2
        if 0.0 + dx * dx + dy * dy + dz * dz <= chord2:
            out[k] = r
            k += 1
    return out[:k]


@numba.njit(cache=True, nogil=True)
def select_in_view(rows: np.ndarray, keep: np.ndarray, ids: np.ndarray, mag: np.ndarray, v: np.ndarray,
                   xy: np.ndarray):
    """The kept candidates brightest first (a stable sort: equal magnitudes keep their order):
    ``(ids[rows][sel], v[sel], mag[rows][sel], xy[sel])`` for ``sel`` = the kept positions in
    that order."""
    n = 0
    for i in range(keep.shape[0]):
        if keep[i]:
            n += 1
    pos = np.empty(n, np.int64)
    m = np.empty(n, mag.dtype)
    k = 0
    for i in range(keep.shape[0]):
        if keep[i]:
            pos[k] = i
            m[k] = mag[rows[i]]
            k += 1
    order = np.argsort(m, kind="mergesort")
    sel = pos[order]
    out_ids = np.empty(n, ids.dtype)
    out_v = np.empty((n, 3), v.dtype)
    out_xy = np.empty((n, 2), xy.dtype)
    out_mag = np.empty(n, mag.dtype)
    for k in range(n):
        i = sel[k]
        out_ids[k] = ids[rows[i]]
        out_mag[k] = m[order[k]]
        out_v[k, 0], out_v[k, 1], out_v[k, 2] = v[i, 0], v[i, 1], v[i, 2]
        out_xy[k, 0], out_xy[k, 1] = xy[i, 0], xy[i, 1]
    return out_ids, out_v, out_mag, out_xy
