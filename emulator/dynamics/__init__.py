"""Spacecraft dynamics: MuJoCo bus + reaction wheels, orbit, Sun/Moon/Earth, disturbances.

MuJoCo's scalar-first quaternions stay inside this package; everything public uses scipy
``Rotation`` objects or scalar-last ``(x, y, z, w)`` quaternions (see ``emulator.frames``).
"""

from emulator.dynamics.config import (
    OrbitConfig,
    PanelBox,
    SensorMount,
    SpacecraftConfig,
    WheelConfig,
    pyramid_wheels,
)
from emulator.dynamics.environment import Environment, environment_at, sunlit_fraction
from emulator.dynamics.ephemeris import earth_velocity_icrf_m_s, moon_position_icrf_m, sun_position_icrf_m
from emulator.dynamics.mjcf import build_mjcf
from emulator.dynamics.orbit import KeplerPropagator, Sgp4Propagator, make_propagator, teme_to_gcrf_matrix
from emulator.dynamics.spacecraft import Spacecraft, SpacecraftState
from emulator.dynamics.wheels import WheelBank, WheelController, WheelMode

__all__ = [
    "Environment",
    "KeplerPropagator",
    "OrbitConfig",
    "PanelBox",
    "SensorMount",
    "Sgp4Propagator",
    "Spacecraft",
    "SpacecraftConfig",
    "SpacecraftState",
    "WheelBank",
    "WheelConfig",
    "WheelController",
    "WheelMode",
    "build_mjcf",
    "earth_velocity_icrf_m_s",
    "environment_at",
    "make_propagator",
    "moon_position_icrf_m",
    "pyramid_wheels",
    "sun_position_icrf_m",
    "sunlit_fraction",
    "teme_to_gcrf_matrix",
]
