"""Time scales the environment needs: UTC -> TT, Julian dates, Greenwich mean sidereal time.

Accuracy is what a star-tracker environment needs (a second or better): TAI - UTC comes
from the leap-second table (1972-2017, no leap second since 2017-01-01); before 1972 TT - UTC
is interpolated from tabulated Delta T (29.1 s in 1950 to 42.2 s in 1972). UT1 is taken as
UTC (|UT1 - UTC| < 0.9 s). The analytic ephemeris is valid for 1950-2050; times outside raise
``ValueError``.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from datetime import UTC, datetime

__all__ = [
    "EPHEMERIS_RANGE_YEARS", "check_in_range", "gmst_rad", "jd_utc", "julian_centuries_tt", "julian_centuries_tt_about",
    "tt_minus_utc_s",
]

EPHEMERIS_RANGE_YEARS = (1950, 2050)
_J2000_JD = 2451545.0
_UNIX_EPOCH_JD = 2440587.5

# (UTC date from which it applies, TAI - UTC in s)
_LEAP = [
    ((1972, 1, 1), 10),
    ((1972, 7, 1), 11),
    ((1973, 1, 1), 12),
    ((1974, 1, 1), 13),
    ((1975, 1, 1), 14),
    ((1976, 1, 1), 15),
    ((1977, 1, 1), 16),
    ((1978, 1, 1), 17),
    ((1979, 1, 1), 18),
    ((1980, 1, 1), 19),
    ((1981, 7, 1), 20),
    ((1982, 7, 1), 21),
    ((1983, 7, 1), 22),
    ((1985, 7, 1), 23),
    ((1988, 1, 1), 24),
    ((1990, 1, 1), 25),
    ((1991, 1, 1), 26),
    ((1992, 7, 1), 27),
    ((1993, 7, 1), 28),
    ((1994, 7, 1), 29),
    ((1996, 1, 1), 30),
    ((1997, 7, 1), 31),
    ((1999, 1, 1), 32),
    ((2006, 1, 1), 33),
    ((2009, 1, 1), 34),
    ((2012, 7, 1), 35),
    ((2015, 7, 1), 36),
    ((2017, 1, 1), 37),
]
_LEAP_UNIX = [datetime(*d, tzinfo=UTC).timestamp() for d, _ in _LEAP]
# Delta T = TT - UT (s) before leap seconds began, at 1 January of each year.
_DELTA_T = [(1950, 29.07), (1955, 31.07), (1960, 33.15), (1965, 35.73), (1970, 40.18), (1972, 42.23)]


_RANGE_UNIX = (datetime(EPHEMERIS_RANGE_YEARS[0], 1, 1, tzinfo=UTC).timestamp(),
               datetime(EPHEMERIS_RANGE_YEARS[1] + 1, 1, 1, tzinfo=UTC).timestamp())


def unix_s(dt: datetime) -> float:
    return dt.timestamp()


def check_in_range(unix_time_s: float, name: str = "epoch_utc") -> None:
    """Raise ValueError if the time is outside the ephemeris range 1950-01-01 .. 2050-12-31."""
    lo, hi = _RANGE_UNIX
    if not lo <= unix_time_s < hi:
        when = datetime.fromtimestamp(unix_time_s, tz=UTC).isoformat() if abs(unix_time_s) < 1e11 else unix_time_s
        raise ValueError(
            f"{name} {when} is outside the analytic ephemeris range "
            f"{EPHEMERIS_RANGE_YEARS[0]}-01-01 .. {EPHEMERIS_RANGE_YEARS[1]}-12-31 (UTC)"
        )


def tt_minus_utc_s(unix_time_s: float) -> float:
    """TT - UTC in seconds at a UTC instant given as Unix seconds."""
    k = bisect_right(_LEAP_UNIX, unix_time_s)
    if k > 0:
        return _LEAP[k - 1][1] + 32.184
    year = 1970.0 + unix_time_s / (365.25 * 86400.0)
    for (y0, d0), (y1, d1) in zip(_DELTA_T, _DELTA_T[1:], strict=False):
        if year < y1:
            return d0 + (d1 - d0) * (year - y0) / (y1 - y0)
    return _DELTA_T[-1][1]


def jd_utc(unix_time_s: float) -> float:
    return _UNIX_EPOCH_JD + unix_time_s / 86400.0


def julian_centuries_tt(unix_time_s: float) -> float:
    """Julian centuries of TT since J2000.0."""
    jd_tt = jd_utc(unix_time_s) + tt_minus_utc_s(unix_time_s) / 86400.0
    return (jd_tt - _J2000_JD) / 36525.0


def julian_centuries_tt_about(unix_time_s: float, half_step_s: float) -> tuple[float, float, float]:
    """``julian_centuries_tt`` of ``unix_time_s``, ``unix_time_s + half_step_s`` and ``unix_time_s -
    half_step_s`` (the same three values), TT - UTC looked up once when the three instants share
    an entry of the leap-second table (a frame's environment asks for the three)."""
    ahead, behind = unix_time_s + half_step_s, unix_time_s - half_step_s
    k = bisect_right(_LEAP_UNIX, behind)
    if k == 0 or k != bisect_right(_LEAP_UNIX, ahead):
        return julian_centuries_tt(unix_time_s), julian_centuries_tt(ahead), julian_centuries_tt(behind)
    d = (_LEAP[k - 1][1] + 32.184) / 86400.0
    return (((_UNIX_EPOCH_JD + unix_time_s / 86400.0) + d - _J2000_JD) / 36525.0,
            ((_UNIX_EPOCH_JD + ahead / 86400.0) + d - _J2000_JD) / 36525.0,
            ((_UNIX_EPOCH_JD + behind / 86400.0) + d - _J2000_JD) / 36525.0)


def gmst_rad(unix_time_s: float) -> float:
    """Greenwich mean sidereal time (IAU 1982 expression, UT1 ~ UTC), in [0, 2 pi)."""
    tu = (jd_utc(unix_time_s) - _J2000_JD) / 36525.0
    seconds = 67310.54841 + (876600.0 * 3600.0 + 8640184.812866) * tu + 0.093104 * tu * tu - 6.2e-6 * tu**3
    return (math.fmod(seconds, 86400.0) / 86400.0 * 2.0 * math.pi) % (2.0 * math.pi)
