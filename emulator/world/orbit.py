"""Orbit propagation: two-body Kepler from elements, SGP4 from a TLE.

Both propagators return the position (m) and velocity (m/s) of the spacecraft centre of mass
in the ICRF (GCRF; the 20 mas frame bias is ignored) at a UTC instant given as Unix seconds.

* Kepler elements are taken as referred to the GCRF axes. Elliptic orbits only.
* SGP4 (the ``sgp4`` package, WGS-72 constants as the TLE theory requires) gives TEME; it is
  rotated to GCRF through the true-of-date and mean-of-date frames: equation of the
  equinoxes, IAU 1980 nutation (its nine largest terms, ~0.1 arcsec) and IAU 1976 precession.
"""

from __future__ import annotations

import math
from datetime import datetime

import numpy as np
from sgp4.api import Satrec

from emulator.world.config import OrbitConfig
from emulator.world.substep_kernel import eccentric_anomaly
from emulator.world.timescale import jd_utc, julian_centuries_tt

__all__ = [
    "EARTH_MU_M3_S2",
    "KeplerPropagator",
    "Sgp4Propagator",
    "make_propagator",
    "teme_to_gcrf_matrix",
    "tle_checksum",
]

EARTH_MU_M3_S2 = 3.986004418e14
_ARCSEC = math.pi / (180.0 * 3600.0)


class KeplerPropagator:
    """Two-body propagation of an elliptic orbit (Kepler's equation solved by Newton)."""

    def __init__(self, orbit: OrbitConfig, epoch_unix_s: float, mu: float = EARTH_MU_M3_S2):
        self.orbit = orbit
        self.mu = mu
        self.epoch_unix_s = epoch_unix_s
        e = orbit.e
        a = orbit.a_m
        self._n = math.sqrt(mu / a**3)
        ea0 = 2.0 * math.atan2(
            math.sqrt(1.0 - e) * math.sin(orbit.nu_rad / 2.0), math.sqrt(1.0 + e) * math.cos(orbit.nu_rad / 2.0)
        )
        self._m0 = ea0 - e * math.sin(ea0)
        co, so = math.cos(orbit.raan_rad), math.sin(orbit.raan_rad)
        cw, sw = math.cos(orbit.argp_rad), math.sin(orbit.argp_rad)
        ci, si = math.cos(orbit.i_rad), math.sin(orbit.i_rad)
        # columns: perifocal P and Q unit vectors in the inertial frame
        self._p = np.array([co * cw - so * sw * ci, so * cw + co * sw * ci, sw * si])
        self._q = np.array([-co * sw - so * cw * ci, -so * sw + co * cw * ci, cw * si])
        self._p_xyz, self._q_xyz = tuple(self._p.tolist()), tuple(self._q.tolist())

    @property
    def mean_motion_rad_s(self) -> float:
        return self._n

    def _eccentric_anomaly(self, unix_time_s: float) -> float:
        """Kepler's equation M = E - e sin E solved for E by Newton's method (rad)."""
        e = self.orbit.e
        m = math.fmod(self._m0 + self._n * (unix_time_s - self.epoch_unix_s), 2.0 * math.pi)
        return eccentric_anomaly(m, e)

    def position_xyz(self, unix_time_s: float) -> tuple[float, float, float]:
        """The position of :meth:`state` (m) as three floats, without numpy: the dynamics evaluate
        it at every substep, where numpy's per-call overhead on 3-vectors dominated."""
        e, a = self.orbit.e, self.orbit.a_m
        ea = self._eccentric_anomaly(unix_time_s)
        u, v = a * (math.cos(ea) - e), a * math.sqrt(1.0 - e * e) * math.sin(ea)
        p, q = self._p_xyz, self._q_xyz
        return p[0] * u + q[0] * v, p[1] * u + q[1] * v, p[2] * u + q[2] * v

    def state(self, unix_time_s: float) -> tuple[np.ndarray, np.ndarray]:
        e, a = self.orbit.e, self.orbit.a_m
        ea = self._eccentric_anomaly(unix_time_s)
        ce, se = math.cos(ea), math.sin(ea)
        b = a * math.sqrt(1.0 - e * e)
        edot = self._n / (1.0 - e * ce)
        # NumPy's elementwise products and sums, in plain floats
        (p0, p1, p2), (q0, q1, q2) = self._p_xyz, self._q_xyz
        u, v = a * (ce - e), b * se
        du, dv = -a * se * edot, b * ce * edot
        pos = np.array([p0 * u + q0 * v, p1 * u + q1 * v, p2 * u + q2 * v])
        vel = np.array([p0 * du + q0 * dv, p1 * du + q1 * dv, p2 * du + q2 * dv])
        return pos, vel


def tle_checksum(line: str) -> int:
    """The modulo-10 checksum of the first 68 characters of a TLE line ('-' counts 1)."""
    total = 0
    for ch in line[:68]:
        if ch.isdigit():
            total += int(ch)
        elif ch == "-":
            total += 1
    return total % 10


def _check_tle_line(line: str, number: int) -> str:
    name = f"tle_line{number}"
    line = line.rstrip()
    if len(line) != 69:
        raise ValueError(f"{name} must be 69 characters long, got {len(line)}: {line!r}")
    if line[0] != str(number):
        raise ValueError(f"{name} must start with '{number}', got {line[0]!r}")
    if not line[68].isdigit() or int(line[68]) != tle_checksum(line):
        raise ValueError(f"{name} has a bad checksum: last digit {line[68]!r}, computed {tle_checksum(line)}")
    return line


def _rot(axis: int, angle: float) -> np.ndarray:
    """Passive (frame) rotation matrix about a coordinate axis."""
    c, s = math.cos(angle), math.sin(angle)
    if axis == 1:
        return np.array([[1.0, 0.0, 0.0], [0.0, c, s], [0.0, -s, c]])
    if axis == 2:
        return np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])
    return np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])


# IAU 1980 nutation, largest terms: (l, l', F, D, Omega multipliers, dpsi 0.1 mas, dpsi_t, deps, deps_t)
_NUT = (
    (0, 0, 0, 0, 1, -171996.0, -174.2, 92025.0, 8.9),
    (0, 0, 2, -2, 2, -13187.0, -1.6, 5736.0, -3.1),
    (0, 0, 2, 0, 2, -2274.0, -0.2, 977.0, -0.5),
    (0, 0, 0, 0, 2, 2062.0, 0.2, -895.0, 0.5),
    (0, 1, 0, 0, 0, 1426.0, -3.4, 54.0, -0.1),
    (1, 0, 0, 0, 0, 712.0, 0.1, -7.0, 0.0),
    (0, 1, 2, -2, 2, -517.0, 1.2, 224.0, -0.6),
    (0, 0, 2, 0, 1, -386.0, -0.4, 200.0, 0.0),
    (1, 0, 2, 0, 2, -301.0, 0.0, 129.0, -0.1),
)


def _nutation(t: float) -> tuple[float, float, float]:
    """(mean obliquity, dpsi, deps) in rad, IAU 1980 theory truncated."""
    deg = math.radians
    l = deg(134.96340251 + (1717915923.2178 * t) / 3600.0)
    lp = deg(357.52910918 + (129596581.0481 * t) / 3600.0)
    f = deg(93.27209062 + (1739527262.8478 * t) / 3600.0)
    d = deg(297.85019547 + (1602961601.2090 * t) / 3600.0)
    om = deg(125.04455501 - (6962890.2665 * t) / 3600.0)
    dpsi = deps = 0.0
    for kl, klp, kf, kd, ko, s0, s1, c0, c1 in _NUT:
        arg = kl * l + klp * lp + kf * f + kd * d + ko * om
        dpsi += (s0 + s1 * t) * math.sin(arg)
        deps += (c0 + c1 * t) * math.cos(arg)
    eps0 = (84381.448 - 46.8150 * t - 0.00059 * t * t + 0.001813 * t**3) * _ARCSEC
    return eps0, dpsi * 1e-4 * _ARCSEC, deps * 1e-4 * _ARCSEC


def teme_to_gcrf_matrix(unix_time_s: float) -> np.ndarray:
    """Matrix R with v_gcrf = R @ v_teme."""
    t = julian_centuries_tt(unix_time_s)
    zeta = (2306.2181 * t + 0.30188 * t * t + 0.017998 * t**3) * _ARCSEC
    theta = (2004.3109 * t - 0.42665 * t * t - 0.041833 * t**3) * _ARCSEC
    z = (2306.2181 * t + 1.09468 * t * t + 0.018203 * t**3) * _ARCSEC
    mod_from_gcrf = _rot(3, -z) @ _rot(2, theta) @ _rot(3, -zeta)
    eps0, dpsi, deps = _nutation(t)
    tod_from_mod = _rot(1, -(eps0 + deps)) @ _rot(3, -dpsi) @ _rot(1, eps0)
    teme_from_tod = _rot(3, dpsi * math.cos(eps0))
    return (teme_from_tod @ tod_from_mod @ mod_from_gcrf).T


class Sgp4Propagator:
    """SGP4 propagation of a two-line element set; output rotated TEME -> GCRF."""

    def __init__(self, orbit: OrbitConfig):
        line1 = _check_tle_line(orbit.tle_line1, 1)
        line2 = _check_tle_line(orbit.tle_line2, 2)
        if line1[2:7] != line2[2:7]:
            raise ValueError(
                f"tle_line1 and tle_line2 must name the same satellite, got {line1[2:7]!r} and {line2[2:7]!r}"
            )
        self.satrec = Satrec.twoline2rv(line1, line2)
        self.epoch_jd = self.satrec.jdsatepoch + self.satrec.jdsatepochF

    def state(self, unix_time_s: float) -> tuple[np.ndarray, np.ndarray]:
        jd = jd_utc(unix_time_s)
        whole = math.floor(jd)
        err, r_km, v_km_s = self.satrec.sgp4(whole, jd - whole)
        if err != 0:
            raise ValueError(
                f"SGP4 failed at JD {jd:.6f} with error code {err} (the orbit decayed or the TLE is invalid)"
            )
        rot = teme_to_gcrf_matrix(unix_time_s)
        return rot @ (np.asarray(r_km) * 1e3), rot @ (np.asarray(v_km_s) * 1e3)


def make_propagator(orbit: OrbitConfig, scenario_epoch: datetime) -> KeplerPropagator | Sgp4Propagator:
    if orbit.tle_line1 is not None:
        return Sgp4Propagator(orbit)
    epoch = orbit.epoch_utc if orbit.epoch_utc is not None else scenario_epoch
    return KeplerPropagator(orbit, epoch.timestamp())
