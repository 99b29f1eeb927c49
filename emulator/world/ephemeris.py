"""Low-precision analytic Sun and Moon, geocentric, in the ICRF (EME2000 axes; frame bias ignored).

Sun: geometric mean longitude, mean anomaly and equation of centre of Meeus, *Astronomical
Algorithms* ch. 25 (low accuracy), with the general precession in longitude removed so that
the longitude is referred to the J2000 equinox. Moon: the main
periodic terms of the lunar theory (Brown / ELP, as tabulated by Montenbruck & Gill sec. 3.3.2
and Meeus, *Astronomical Algorithms* ch. 47) with the mean longitude referred to the J2000
equinox. Both are rotated from the J2000 ecliptic to the equator by the obliquity
23.43929111 deg. Validated against JPL DE421 (tests/emulator/world): see the test for the
measured maximum errors over 1950-2050 (both well under 0.1 deg).

Time argument: Unix seconds of UTC (converted to TT here).
"""

from __future__ import annotations

import math

import numpy as np

from emulator.world.ephemeris_kernel import moon_xyz, sun_velocity_xyz, sun_xyz
from emulator.world.timescale import julian_centuries_tt

__all__ = [
    "AU_M",
    "earth_velocity_icrf_m_s",
    "moon_position_icrf_m",
    "sun_position_icrf_m",
]

AU_M = 149_597_870_700.0
_OBLIQUITY_J2000 = math.radians(23.43929111)
_ARCSEC = math.pi / (180.0 * 3600.0)
_COS_EPS = math.cos(_OBLIQUITY_J2000)
_SIN_EPS = math.sin(_OBLIQUITY_J2000)

# Moon longitude terms: (D, M_sun, M_moon, F, amplitude arcsec)
_MOON_LON = (
    (0, 0, 1, 0, 22639.55),
    (2, 0, -1, 0, 4586.47),
    (2, 0, 0, 0, 2369.91),
    (0, 0, 2, 0, 769.02),
    (0, 1, 0, 0, -666.42),
    (0, 0, 0, 2, -411.60),
    (2, 0, -2, 0, 211.66),
    (2, -1, -1, 0, 205.44),
    (2, 0, 1, 0, 191.96),
    (2, -1, 0, 0, 164.73),
    (0, 1, -1, 0, -147.32),
    (1, 0, 0, 0, -124.99),
    (0, 1, 1, 0, -109.38),
    (2, 0, 0, -2, 55.18),
    (0, 0, 1, 2, -45.10),
    (0, 0, 1, -2, 39.53),
    (4, 0, -1, 0, 38.43),
    (0, 0, 3, 0, 36.12),
    (4, 0, -2, 0, 30.77),
    (2, 1, -1, 0, -28.40),
    (2, 1, 0, 0, -24.36),
    (1, 0, -1, 0, -18.59),
    (1, 1, 0, 0, 17.95),
    (2, -1, 1, 0, 14.53),
    (2, 0, 2, 0, 14.38),
    (4, 0, 0, 0, 13.90),
    (2, 0, -3, 0, 13.19),
    (0, 1, -2, 0, -9.67),
)
# Moon latitude terms: (D, M_sun, M_moon, F, amplitude arcsec)
_MOON_LAT = (
    (0, 0, 0, 1, 18461.24),
    (0, 0, 1, 1, 1010.17),
    (0, 0, 1, -1, 999.70),
    (2, 0, 0, -1, 623.65),
    (2, 0, -1, 1, 199.48),
    (2, 0, -1, -1, 166.57),
    (2, 0, 0, 1, 117.26),
    (0, 0, 2, 1, 61.91),
    (2, 0, 1, -1, 33.36),
    (0, 0, 2, -1, 31.76),
    (2, -1, 0, -1, 29.58),
    (2, 0, -2, -1, 15.57),
    (2, 0, 1, 1, 15.12),
    (2, 1, 0, -1, -12.09),
    (2, -1, -1, 1, 8.87),
    (2, -1, 0, 1, 7.96),
    (2, -1, -1, -1, 7.43),
)
# Moon distance terms: (D, M_sun, M_moon, F, amplitude km) multiplying cos(argument)
_MOON_DIST = (
    (0, 0, 1, 0, -20905.355),
    (2, 0, -1, 0, -3699.111),
    (2, 0, 0, 0, -2955.968),
    (0, 0, 2, 0, -569.925),
    (0, 1, 0, 0, 48.888),
    (2, 0, -2, 0, 246.158),
    (2, -1, 0, 0, -204.586),
    (2, 0, 1, 0, -170.733),
    (2, -1, -1, 0, -152.138),
    (0, 1, -1, 0, -129.620),
    (1, 0, 0, 0, 108.743),
    (0, 1, 1, 0, 104.755),
    (2, 0, 0, -2, 10.321),
    (0, 0, 1, -2, 79.661),
    (4, 0, -1, 0, -34.782),
    (0, 0, 3, 0, -23.210),
    (4, 0, -2, 0, -21.636),
    (2, 1, -1, 0, 24.208),
    (2, 1, 0, 0, 30.824),
    (1, 0, -1, 0, -8.379),
    (1, 1, 0, 0, -16.675),
    (2, -1, 1, 0, -12.831),
    (2, 0, 2, 0, -10.445),
    (4, 0, 0, 0, -11.650),
    (2, 0, -3, 0, 14.403),
)


def sun_position_icrf_m(unix_time_s: float) -> np.ndarray:
    """Geocentric position of the Sun (m), ICRF axes."""
    return np.array(sun_xyz(julian_centuries_tt(unix_time_s)))


def _with_powers(terms: tuple) -> np.ndarray:
    """A term table as the compiled series reads it: (D, M_sun, M_moon, F, amplitude, |M_sun|)
    rows, the last the power of the eccentricity factor each term takes."""
    return np.array([(kd, ks, km, kf, a, abs(ks)) for kd, ks, km, kf, a in terms], dtype=float)


def moon_position_icrf_m(unix_time_s: float) -> np.ndarray:
    """Geocentric position of the Moon (m), ICRF axes."""
    return np.array(_moon_xyz(julian_centuries_tt(unix_time_s)))


def _moon_xyz(t: float) -> tuple[float, float, float]:
    """The Moon at ``t`` Julian centuries of TT (compiled series, ephemeris_kernel.py); each
    term's amplitude is ``a * e ** |M_sun|``, the powers taken here as they always were."""
    e = 1.0 - 0.002516 * t
    return moon_xyz(t, (e ** 0, e ** 1, e ** 2), _LON_TERMS, _LAT_TERMS, _DIST_TERMS)


_LON_TERMS, _LAT_TERMS, _DIST_TERMS = (_with_powers(t) for t in (_MOON_LON, _MOON_LAT, _MOON_DIST))


def earth_velocity_icrf_m_s(unix_time_s: float, half_step_s: float = 300.0) -> np.ndarray:
    """Velocity of the Earth with respect to the Sun (m/s), ICRF axes (central difference).

    Within ~30 m/s of the Earth's barycentric velocity (the Sun's own motion about the solar
    system barycentre and the Earth's about the Earth-Moon barycentre are not modelled), i.e.
    within ~0.02 arcsec of the annual aberration computed from the barycentric velocity.
    """
    return np.array(sun_velocity_xyz(julian_centuries_tt(unix_time_s + half_step_s),
                                      julian_centuries_tt(unix_time_s - half_step_s), half_step_s))
