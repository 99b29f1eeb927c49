"""The environment of one instant (:func:`emulator.world.environment.environment_at`) in one
compiled call: the Sun and Moon series, the Earth's velocity, the three unit vectors, their
distances and angular radii and the Sun-Earth separation (~35 NumPy calls on 3-vectors before,
~1.5 us each).

The arithmetic is the Python's, in the same order in float64 without fast-math; the dot
products are NumPy's own: ``v.dot(w)`` and ``v @ w`` of two float64 3-vectors are
``0.0 + cblas_ddot(3, v, 1, w, 1)`` in NumPy (its ``DOUBLE_dot``), and this kernel calls that
same function of the BLAS library NumPy has loaded (:data:`DDOT_ADDRESS`, found with
``RTLD_NOLOAD``), so the sums are the BLAS kernel's on any machine, whatever its CPU makes
OpenBLAS choose. Without that library (another BLAS, another platform) the Python path is used.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from emulator.native import BLAS
from emulator.native import ddot as _ddot
from emulator.world.ephemeris_kernel import moon_xyz, sun_velocity_xyz, sun_xyz
from emulator.world.substep_kernel import kepler_state

__all__ = ["DDOT_ADDRESS", "blas_dot", "environment_values", "kepler_environment_values"]


DDOT_ADDRESS: int | None = None if BLAS is None else BLAS[0]
"""Where NumPy's ``cblas_ddot(int64 n, const double *x, int64 incx, const double *y, int64 incy)``
is (None: :func:`emulator.world.environment.environment_at` stays in Python)."""


@numba.njit(cache=True, nogil=True)
def blas_dot(fn: int, x: np.ndarray, y: np.ndarray) -> float:
    """NumPy's ``x.dot(y)`` of two contiguous float64 vectors of one length: ``0.0 + ddot``."""
    return 0.0 + _ddot(fn, x, y)


@numba.njit(cache=True, nogil=True, inline="always")
def _unit_into(fn: int, out: np.ndarray, row: int, tmp: np.ndarray, x: float, y: float, z: float) -> float:
    """``_unit(np.array([x, y, z]))`` into ``out[row]``: ``v / sqrt(v . v)`` (returns the norm)."""
    tmp[0], tmp[1], tmp[2] = x, y, z
    n = math.sqrt(0.0 + _ddot(fn, tmp, tmp))
    out[row, 0], out[row, 1], out[row, 2] = x / n, y / n, z / n
    return n


@numba.njit(cache=True, nogil=True, inline="always")
def _asin_min1(x: float) -> float:
    return math.asin(x if x < 1.0 else 1.0)  # math.asin(min(1.0, x)): Python's min keeps 1.0 unless x < 1.0


@numba.njit(cache=True, nogil=True, inline="always")
def _values_into(fn: int, out: np.ndarray, tmp: np.ndarray, rx: float, ry: float, rz: float, t: float,
                 powers: tuple, lon: np.ndarray, lat: np.ndarray, dist: np.ndarray, t_ahead: float,
                 t_behind: float, half_step_s: float, sun_radius: float, earth_radius: float, moon_radius: float):
    sx, sy, sz = sun_xyz(t)
    mx, my, mz = moon_xyz(t, powers, lon, lat, dist)
    sun_d = _unit_into(fn, out, 0, tmp, sx - rx, sy - ry, sz - rz)
    moon_d = _unit_into(fn, out, 1, tmp, mx - rx, my - ry, mz - rz)
    earth_d = _unit_into(fn, out, 2, tmp, -rx, -ry, -rz)
    sun_ar = _asin_min1(sun_radius / sun_d)
    earth_ar = _asin_min1(earth_radius / earth_d)
    moon_ar = _asin_min1(moon_radius / moon_d)
    a0, a1, a2 = out[0, 0], out[0, 1], out[0, 2]
    b0, b1, b2 = out[2, 0], out[2, 1], out[2, 2]
    tmp[0], tmp[1], tmp[2] = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
    sep = math.atan2(math.sqrt(0.0 + _ddot(fn, tmp, tmp)), 0.0 + _ddot(fn, out[0], out[2]))
    vx, vy, vz = sun_velocity_xyz(t_ahead, t_behind, half_step_s)
    out[3, 0], out[3, 1], out[3, 2] = vx, vy, vz
    return sun_d, moon_d, earth_d, sun_ar, earth_ar, moon_ar, sep


@numba.njit(cache=True, nogil=True)
def environment_values(fn: int, rx: float, ry: float, rz: float, t: float, powers: tuple, lon: np.ndarray,
                       lat: np.ndarray, dist: np.ndarray, t_ahead: float, t_behind: float, half_step_s: float,
                       sun_radius: float, earth_radius: float, moon_radius: float):
    """``environment_at``'s numbers at ``t`` Julian centuries of TT for a spacecraft at
    ``(rx, ry, rz)``: a (4, 3) array (Sun, Moon and Earth unit vectors, the Earth's velocity:
    ``earth_velocity_icrf_m_s`` from ``t_ahead`` / ``t_behind``) and the distances (Sun, Moon,
    Earth), angular radii (Sun, Earth, Moon) and the Sun-Earth separation (rad)."""
    out = np.empty((4, 3))
    tmp = np.empty(3)
    sun_d, moon_d, earth_d, sun_ar, earth_ar, moon_ar, sep = _values_into(
        fn, out, tmp, rx, ry, rz, t, powers, lon, lat, dist, t_ahead, t_behind, half_step_s, sun_radius,
        earth_radius, moon_radius)
    return out, sun_d, moon_d, earth_d, sun_ar, earth_ar, moon_ar, sep


@numba.njit(cache=True, nogil=True)
def kepler_environment_values(fn: int, kep: np.ndarray, unix_s: float, t: float, powers: tuple, lon: np.ndarray,
                              lat: np.ndarray, dist: np.ndarray, t_ahead: float, t_behind: float,
                              half_step_s: float, sun_radius: float, earth_radius: float, moon_radius: float):
    """:func:`environment_values` of a spacecraft on a Kepler orbit at ``unix_s``
    (``KeplerPropagator.state``'s arithmetic: :func:`~emulator.world.substep_kernel.kepler_state`):
    a (6, 3) array, :func:`environment_values`' four rows then the position and the velocity,
    and its seven floats; one call where the propagator, the position's conversions and the
    environment were three."""
    out = np.empty((6, 3))
    tmp = np.empty(3)
    rx, ry, rz, vx, vy, vz = kepler_state(kep, unix_s)
    out[4, 0], out[4, 1], out[4, 2] = rx, ry, rz
    out[5, 0], out[5, 1], out[5, 2] = vx, vy, vz
    sun_d, moon_d, earth_d, sun_ar, earth_ar, moon_ar, sep = _values_into(
        fn, out, tmp, rx, ry, rz, t, powers, lon, lat, dist, t_ahead, t_behind, half_step_s, sun_radius,
        earth_radius, moon_radius)
    return out, sun_d, moon_d, earth_d, sun_ar, earth_ar, moon_ar, sep
