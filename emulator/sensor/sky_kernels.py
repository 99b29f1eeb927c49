"""Compiled passes of the sky query (:meth:`emulator.sensor.sky.Sky.stars_in_view`): the cone
filter of the cached candidate rows and the selection of the stars on the detector, brightest
first, one pass each instead of ~a dozen NumPy calls on ~100 rows.

Each does what the NumPy code it replaces did, in the same order in float64 without fast-math:
the squared chord as ``einsum("ij,ij->i", d, d)`` sums it (left to right from zero), the order a
stable sort of the magnitudes (ties keep catalogue order), the gathers exact copies. Matrix
products stay in NumPy (its BLAS fuses multiply-adds).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from emulator.native import BLAS, gemv_rows, times_transpose
from emulator.native import ddot as _ddot
from emulator.sensor.camera_kernels import aberrate_rows

__all__ = ["BLAS_ADDRESSES", "aberrate_blas", "body_vectors", "pinhole_query", "pinhole_select", "pinhole_view_select",
           "rows_within", "rows_within_gather", "select_in_view"]


BLAS_ADDRESSES: tuple[int, int, int] | None = BLAS
"""(ddot, dgemv, dgemm) of NumPy's BLAS (None: :func:`emulator.sensor.sky.bright_body_check` stays in NumPy)."""

@numba.njit(cache=True, nogil=True)
def aberrate_blas(ddot: int, dgemv: int, u: np.ndarray, velocity: np.ndarray, c: float) -> np.ndarray:
    """``sky._aberrate(u, velocity)`` for C-contiguous (N, 3) unit vectors, N >= 1: ``beta = v / c``,
    ``gamma = 1 / sqrt(1 - beta @ beta)``, ``u @ beta`` (NumPy's own BLAS calls: ``0.0 + ddot`` for
    a vector or a single row, ``dgemv`` for N >= 2 rows, as its matmul takes them), then
    :func:`~emulator.sensor.camera_kernels.aberrate_rows`'s arithmetic: the same bits."""
    beta = np.empty(3)
    beta[0], beta[1], beta[2] = velocity[0] / c, velocity[1] / c, velocity[2] / c
    b2 = 0.0 + _ddot(ddot, beta, beta)
    gamma = 1.0 / math.sqrt(1.0 - b2)
    n = u.shape[0]
    ub = np.empty(n)
    if n == 1:
        ub[0] = 0.0 + _ddot(ddot, u[0], beta)
    else:
        gemv_rows(dgemv, u, beta, ub)
    return aberrate_rows(u, beta, gamma, ub)


@numba.njit(cache=True, nogil=True)
def body_vectors(ddot: int, dgemv: int, m: np.ndarray, bodies: tuple, normalise: bool):
    """The bright-body check's vectors: for each of the three ICRF vectors of ``bodies``
    (Sun, Earth, Moon), ``v / sqrt(v . v)`` when ``normalise`` (``BodyEnvironment``'s
    normalisation) and then ``m @ v`` (the sensor frame): NumPy's own BLAS ``dot`` (``0.0 +
    ddot``) and matmul (``dgemv``) on the same data, the division elementwise, so the same bits.
    Returns the (3, 3) sensor-frame vectors (rows) and whether every vector was finite with a
    norm of at least 1e-12 (else the caller's general path names what is wrong)."""
    out = np.empty((3, 3))
    unit = np.empty(3)
    y = np.empty(3)
    for k in range(3):
        v = bodies[k]
        if normalise:
            if not (math.isfinite(v[0]) and math.isfinite(v[1]) and math.isfinite(v[2])):
                return out, False
            n = math.sqrt(0.0 + _ddot(ddot, v, v))
            if n < 1e-12:
                return out, False
            unit[0], unit[1], unit[2] = v[0] / n, v[1] / n, v[2] / n
        else:
            unit[0], unit[1], unit[2] = v[0], v[1], v[2]
        gemv_rows(dgemv, m, unit, y)
        out[k, 0], out[k, 1], out[k, 2] = y[0], y[1], y[2]
    return out, True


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


@numba.njit(cache=True, nogil=True)
def rows_within_gather(unit: np.ndarray, rows: np.ndarray, b0: float, b1: float, b2: float,
                       chord2: float):
    """:func:`rows_within` and the kept rows' unit vectors (``unit[kept]``, exact copies), one pass."""
    kept = rows_within(unit, rows, b0, b1, b2, chord2)
    u = np.empty((kept.shape[0], 3))
    for k in range(kept.shape[0]):
        r = kept[k]
        u[k, 0], u[k, 1], u[k, 2] = unit[r, 0], unit[r, 1], unit[r, 2]
    return kept, u


@numba.njit(cache=True, nogil=True)
def pinhole_select(rows: np.ndarray, ids: np.ndarray, mag: np.ndarray, v: np.ndarray, focal_px: float, cx: float,
                   cy: float, x_lo: float, x_hi: float, y_lo: float, y_hi: float):
    """``select_in_view(rows, in_bounds(xy, ...), ids, mag, v, xy)`` for ``xy =
    pinhole_project(v, focal_px, cx, cy)`` (camera_kernels.py's arithmetic), in one call."""
    n = v.shape[0]
    xy = np.empty((n, 2))
    keep = np.empty(n, np.bool_)
    for s in range(n):
        z = v[s, 2]
        if z > 0:
            x = cx + focal_px * (v[s, 0] / z)
            y = cy + focal_px * (v[s, 1] / z)
        else:
            x = np.nan
            y = np.nan
        xy[s, 0], xy[s, 1] = x, y
        keep[s] = x >= x_lo and x <= x_hi and y >= y_lo and y <= y_hi
    return select_in_view(rows, keep, ids, mag, v, xy)


@numba.njit(cache=True, nogil=True)
def pinhole_view_select(dgemv: int, dgemm: int, rows: np.ndarray, ids: np.ndarray, mag: np.ndarray, u: np.ndarray,
                        m: np.ndarray, focal_px: float, cx: float, cy: float, x_lo: float, x_hi: float, y_lo: float,
                        y_hi: float):
    """:func:`pinhole_select` of ``v = u @ m.T`` (the sky query's sensor-frame directions, NumPy's
    own BLAS call as its matmul makes it) for C-contiguous (N, 3) ``u``, N >= 1, and (3, 3) ``m``."""
    v = np.empty((u.shape[0], 3))
    times_transpose(dgemm, dgemv, u, m, v)
    return pinhole_select(rows, ids, mag, v, focal_px, cx, cy, x_lo, x_hi, y_lo, y_hi)


@numba.njit(cache=True, nogil=True)
def pinhole_query(blas: tuple, unit: np.ndarray, candidates: np.ndarray, b0: float, b1: float, b2: float,
                  chord2: float, ids: np.ndarray, mag: np.ndarray, aberrate: bool, velocity: np.ndarray, c: float,
                  m: np.ndarray, camera: tuple):
    """The sky query of a pinhole camera in one call: the ``candidates`` within the chord
    (:func:`rows_within_gather`), their directions aberrated when ``aberrate``
    (:func:`aberrate_blas` of ``velocity``, the speed of light ``c``), then
    :func:`pinhole_view_select` (``blas``: NumPy's (ddot, dgemv, dgemm); ``camera``: focal
    length, cx, cy and the four bounds); for no star in the cone, the empty selection
    :func:`select_in_view` makes of no rows. The same calls on the same data: the same bits."""
    rows, u = rows_within_gather(unit, candidates, b0, b1, b2, chord2)
    f, cx, cy, x_lo, x_hi, y_lo, y_hi = camera
    if rows.shape[0] == 0:
        return select_in_view(rows, np.empty(0, np.bool_), ids, mag, np.zeros((0, 3)), np.zeros((0, 2)))
    if aberrate:
        u = aberrate_blas(blas[0], blas[1], u, velocity, c)
    return pinhole_view_select(blas[1], blas[2], rows, ids, mag, u, m, f, cx, cy, x_lo, x_hi, y_lo, y_hi)
