"""The analytic Sun and Moon of :mod:`emulator.world.ephemeris`, compiled (the environment asks
for them every frame: the Moon's 70 periodic terms were ~45 us of Python a call, the Sun three
times for the Earth's velocity).

The arithmetic is the Python's, in the same order in float64, compiled without fast-math: the
same sums, term by term from zero; ``math.radians`` as the multiplication by ``pi / 180`` that it
is in both; the eccentricity powers of the Moon's terms are computed by the caller in Python
(``e ** k`` is C ``pow`` there), so every result has the same bits as the Python it replaces.
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["moon_xyz", "sun_xyz", "sun_velocity_xyz"]

_OBLIQUITY_J2000 = math.radians(23.43929111)
_ARCSEC = math.pi / (180.0 * 3600.0)
_COS_EPS = math.cos(_OBLIQUITY_J2000)
_SIN_EPS = math.sin(_OBLIQUITY_J2000)
AU_M = 149_597_870_700.0


@numba.njit(cache=True, nogil=True, inline="always")
def _equatorial(r: float, lon: float, lat: float) -> tuple[float, float, float]:
    cb = math.cos(lat)
    x = r * cb * math.cos(lon)
    y = r * cb * math.sin(lon)
    z = r * math.sin(lat)
    return x, _COS_EPS * y - _SIN_EPS * z, _SIN_EPS * y + _COS_EPS * z


@numba.njit(cache=True, nogil=True)
def sun_xyz(t: float) -> tuple[float, float, float]:
    """``sun_position_icrf_m`` at ``t`` Julian centuries of TT since J2000 (m, ICRF)."""
    deg = math.pi / 180.0
    m = (357.52911 + 35999.05029 * t - 0.0001537 * t * t) * deg
    centre = (
        (1.914602 - 0.004817 * t - 0.000014 * t * t) * math.sin(m)
        + (0.019993 - 0.000101 * t) * math.sin(2.0 * m)
        + 0.000289 * math.sin(3.0 * m)
    )
    mean_lon = 280.46646 + 36000.76983 * t + 0.0003032 * t * t - (1.396971 * t + 0.0003086 * t * t)
    lon = (mean_lon + centre) * deg
    e = 0.016708634 - 0.000042037 * t - 0.0000001267 * t * t
    nu = m + centre * deg
    r = 1.000001018 * (1.0 - e * e) / (1.0 + e * math.cos(nu)) * AU_M
    return _equatorial(r, lon, 0.0)


@numba.njit(cache=True, nogil=True)
def sun_velocity_xyz(t_ahead: float, t_behind: float, half_step_s: float) -> tuple[float, float, float]:
    """``earth_velocity_icrf_m_s``: ``-(sun(ahead) - sun(behind)) / (2 half_step_s)`` (m/s)."""
    ax, ay, az = sun_xyz(t_ahead)
    bx, by, bz = sun_xyz(t_behind)
    h2 = 2.0 * half_step_s
    return -(ax - bx) / h2, -(ay - by) / h2, -(az - bz) / h2


@numba.njit(cache=True, nogil=True, inline="always")
def _series(terms: np.ndarray, d: float, ms: float, mm: float, f: float, powers: tuple, use_cos: bool) -> float:
    total = 0.0
    for k in range(terms.shape[0]):
        arg = terms[k, 0] * d + terms[k, 1] * ms + terms[k, 2] * mm + terms[k, 3] * f
        total += terms[k, 4] * powers[int(terms[k, 5])] * (math.cos(arg) if use_cos else math.sin(arg))
    return total


@numba.njit(cache=True, nogil=True)
def moon_xyz(t: float, powers: tuple, lon_terms: np.ndarray, lat_terms: np.ndarray,
             dist_terms: np.ndarray) -> tuple[float, float, float]:
    """``moon_position_icrf_m`` at ``t`` (Julian centuries of TT since J2000), with the powers
    ``(e ** 0, e ** 1, e ** 2)`` of its eccentricity factor and its term tables (m, ICRF)."""
    deg = math.pi / 180.0
    lp = (218.3164477 + 481267.88123421 * t - 1.3969713 * t) * deg
    d = (297.8501921 + 445267.1114034 * t) * deg
    ms = (357.5291092 + 35999.0502909 * t) * deg
    mm = (134.9633964 + 477198.8675055 * t) * deg
    f = (93.2720950 + 483202.0175233 * t) * deg
    lon = lp + _series(lon_terms, d, ms, mm, f, powers, False) * _ARCSEC
    lat = _series(lat_terms, d, ms, mm, f, powers, False) * _ARCSEC
    r = (385000.56 + _series(dist_terms, d, ms, mm, f, powers, True)) * 1e3
    return _equatorial(r, lon, lat)
