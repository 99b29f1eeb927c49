"""What the spacecraft sees around it at one instant: orbit state, Sun, Moon, Earth, shadow."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from emulator.world.environment_kernel import DDOT_ADDRESS, environment_values, kepler_environment_values
from emulator.world.ephemeris import _DIST_TERMS, _LAT_TERMS, _LON_TERMS, _moon_xyz, earth_velocity_icrf_m_s
from emulator.world.ephemeris_kernel import sun_xyz
from emulator.world.timescale import julian_centuries_tt, julian_centuries_tt_about

__all__ = [
    "EARTH_RADIUS_M", "MOON_RADIUS_M", "SUN_RADIUS_M", "Environment", "environment_at", "kepler_environment_at",
    "sunlit_fraction",
]

EARTH_RADIUS_M = 6_378_137.0  # equatorial (WGS-84); Earth is treated as a sphere
SUN_RADIUS_M = 695_700_000.0  # IAU 2015 nominal
MOON_RADIUS_M = 1_737_400.0


@dataclass(frozen=True)
class Environment:
    """Environment of the spacecraft; unit vectors point from the spacecraft, ICRF axes.

    ``eclipse`` is True when the centre of the solar disk is hidden by the Earth;
    ``sunlit_fraction`` is the visible fraction of the solar disk (conical shadow model with
    both bodies as uniform disks: 1 in sunlight, 0 in umbra).
    ``earth_velocity_icrf_m_s`` is the Earth's heliocentric velocity (for annual aberration;
    add ``velocity_icrf_m_s`` for the spacecraft's total velocity).
    """

    t_ns: int
    position_icrf_m: np.ndarray
    velocity_icrf_m_s: np.ndarray
    sun_icrf: np.ndarray
    moon_icrf: np.ndarray
    earth_icrf: np.ndarray
    sun_distance_m: float
    moon_distance_m: float
    earth_distance_m: float
    sun_angular_radius_rad: float
    moon_angular_radius_rad: float
    earth_angular_radius_rad: float
    eclipse: bool
    sunlit_fraction: float
    earth_velocity_icrf_m_s: np.ndarray


def sunlit_fraction(sun_radius_rad: float, earth_radius_rad: float, separation_rad: float) -> float:
    """Visible fraction of a disk of angular radius ``sun_radius_rad`` behind an occulting disk."""
    a, b, c = sun_radius_rad, earth_radius_rad, separation_rad
    if c >= a + b:
        return 1.0
    if c <= b - a:
        return 0.0
    if c <= a - b:
        return 1.0 - (b * b) / (a * a)
    x = (c * c + a * a - b * b) / (2.0 * c)
    y = math.sqrt(max(a * a - x * x, 0.0))
    overlap = a * a * math.acos(min(1.0, x / a)) + b * b * math.acos(min(1.0, (c - x) / b)) - c * y
    return min(1.0, max(0.0, 1.0 - overlap / (math.pi * a * a)))


def _unit(v: np.ndarray) -> tuple[np.ndarray, float]:
    n = math.sqrt(float(v.dot(v)))  # np.linalg.norm's arithmetic for a 1-D float array, without its overhead
    return v / n, n


def environment_at(
    t_ns: int, unix_time_s: float, position_icrf_m: np.ndarray, velocity_icrf_m_s: np.ndarray, *,
    copy: bool = True,
) -> Environment:
    """The Environment for a spacecraft at ``position_icrf_m`` (geocentric) at a UTC instant.

    ``copy=False``: the position and velocity are float64 arrays nobody else holds (a
    propagator's fresh output): the Environment keeps them (made read-only) instead of copies."""
    r = np.asarray(position_icrf_m, dtype=float)
    if r.shape != (3,):
        raise ValueError(f"position_icrf_m must be a 3-vector (m), got shape {r.shape}")
    rx, ry, rz = r.tolist()
    t = julian_centuries_tt(unix_time_s)
    if DDOT_ADDRESS is not None:  # all of it in one compiled call (environment_kernel.py), the same bits
        e = 1.0 - 0.002516 * t  # (the Moon's eccentricity factor's powers, as _moon_xyz takes them)
        h = EARTH_VELOCITY_HALF_STEP_S
        out, sun_d, moon_d, earth_d, sun_ar, earth_ar, moon_ar, sep = environment_values(
            DDOT_ADDRESS, rx, ry, rz, t, (e ** 0, e ** 1, e ** 2), _LON_TERMS, _LAT_TERMS, _DIST_TERMS,
            julian_centuries_tt(unix_time_s + h), julian_centuries_tt(unix_time_s - h), h,
            SUN_RADIUS_M, EARTH_RADIUS_M, MOON_RADIUS_M)
        out.setflags(write=False)  # (its rows, the vectors below, are read-only views)
        sun_u, moon_u, earth_u, v_earth = out
        return _environment(t_ns, r, velocity_icrf_m_s, copy, sun_u, moon_u, earth_u, sun_d, moon_d, earth_d,
                            sun_ar, moon_ar, earth_ar, sep, v_earth)
    # the bodies from the compiled series (ephemeris_kernel.py) as floats, the differences
    # elementwise as NumPy takes them; the norms' dot products stay NumPy's
    sx, sy, sz = sun_xyz(t)
    mx, my, mz = _moon_xyz(t)
    sun_u, sun_d = _unit(np.array([sx - rx, sy - ry, sz - rz]))
    moon_u, moon_d = _unit(np.array([mx - rx, my - ry, mz - rz]))
    earth_u, earth_d = _unit(np.array([-rx, -ry, -rz]))
    sun_ar = math.asin(min(1.0, SUN_RADIUS_M / sun_d))
    earth_ar = math.asin(min(1.0, EARTH_RADIUS_M / earth_d))
    moon_ar = math.asin(min(1.0, MOON_RADIUS_M / moon_d))
    (a0, a1, a2), (b0, b1, b2) = sun_u.tolist(), earth_u.tolist()
    cross = np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])  # np.cross's arithmetic
    sep = math.atan2(math.sqrt(float(cross.dot(cross))), float(sun_u @ earth_u))  # np.linalg.norm's arithmetic
    v_earth = earth_velocity_icrf_m_s(unix_time_s, EARTH_VELOCITY_HALF_STEP_S)
    for arr in (sun_u, moon_u, earth_u, v_earth):
        arr.setflags(write=False)
    return _environment(t_ns, r, velocity_icrf_m_s, copy, sun_u, moon_u, earth_u, sun_d, moon_d, earth_d,
                        sun_ar, moon_ar, earth_ar, sep, v_earth)


def kepler_environment_at(t_ns: int, unix_time_s: float, kep: np.ndarray) -> Environment:
    """``environment_at(t_ns, unix_time_s, *KeplerPropagator.state(unix_time_s))`` in one compiled
    call (``kep``: the propagator's constants, ``substep_kernel.kepler_position``'s layout; needs
    :data:`~emulator.world.environment_kernel.DDOT_ADDRESS`): the same values, bit for bit. The
    position and velocity are read-only rows of one array with the body vectors."""
    h = EARTH_VELOCITY_HALF_STEP_S
    t, t_ahead, t_behind = julian_centuries_tt_about(unix_time_s, h)
    e = 1.0 - 0.002516 * t  # (the Moon's eccentricity factor's powers, as _moon_xyz takes them)
    out, sun_d, moon_d, earth_d, sun_ar, earth_ar, moon_ar, sep = kepler_environment_values(
        DDOT_ADDRESS, kep, unix_time_s, t, (e ** 0, e ** 1, e ** 2), _LON_TERMS, _LAT_TERMS, _DIST_TERMS,
        t_ahead, t_behind, h, SUN_RADIUS_M, EARTH_RADIUS_M, MOON_RADIUS_M)
    out.setflags(write=False)
    sun_u, moon_u, earth_u, v_earth, r, vel = out
    env = object.__new__(Environment)
    env.__dict__.update(zip(_FIELDS, (t_ns, r, vel, sun_u, moon_u, earth_u, sun_d, moon_d, earth_d, sun_ar, moon_ar,
                                      earth_ar, sep < earth_ar, sunlit_fraction(sun_ar, earth_ar, sep), v_earth),
                            strict=True))
    return env


EARTH_VELOCITY_HALF_STEP_S = 300.0
"""The central difference's half step of the Earth's velocity (``earth_velocity_icrf_m_s``'s default)."""


def _environment(t_ns: int, r: np.ndarray, velocity_icrf_m_s, copy: bool, sun_u, moon_u, earth_u, sun_d: float,
                 moon_d: float, earth_d: float, sun_ar: float, moon_ar: float, earth_ar: float, sep: float,
                 v_earth: np.ndarray) -> Environment:
    """The Environment of these values (the position and velocity copied unless ``copy`` is
    False), its ``__dict__`` at once: the frozen ``__init__``'s fifteen ``object.__setattr__``
    calls cost ~6 us a frame."""
    vel = np.asarray(velocity_icrf_m_s, dtype=float)
    if copy or vel.shape != (3,):
        r, vel = r.copy(), vel.copy()
    r.setflags(write=False)
    vel.setflags(write=False)
    out = object.__new__(Environment)
    out.__dict__.update(zip(_FIELDS, (t_ns, r, vel, sun_u, moon_u, earth_u, sun_d, moon_d, earth_d, sun_ar, moon_ar,
                                      earth_ar, sep < earth_ar, sunlit_fraction(sun_ar, earth_ar, sep), v_earth),
                            strict=True))
    return out


_FIELDS = tuple(f.name for f in fields(Environment))
