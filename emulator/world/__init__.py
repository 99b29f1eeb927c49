"""The world: the spacecraft and what it flies through.

Owns the MuJoCo bus with its reaction wheels (``spacecraft``, ``mjcf``, ``wheels``, ``config``),
the orbit (``orbit``), Sun/Moon/Earth (``ephemeris``, its series compiled in ``ephemeris_kernel``;
``environment``), disturbance torques (``disturbances``; the substep's gravity gradient compiled in
``gravity_kernel``, all of a substep's inputs in ``substep_kernel``, a frame's substeps with MuJoCo's
``mj_step`` in ``step_kernel``, the environment's numbers in ``environment_kernel``, the occlusion
rays in ``ray_kernel``) and time scales
(``timescale``).
It may import ``emulator.frames`` (the conventions), numpy, scipy, sgp4, MuJoCo and Numba; nothing
else of the project. The sensor, the firmware and the simulation read the world; the world knows
none of them.

MuJoCo's scalar-first quaternions stay inside this package; everything public uses scipy
``Rotation`` objects or scalar-last ``(x, y, z, w)`` quaternions (see ``emulator.frames``).
"""

from emulator.world.config import (
    OrbitConfig,
    PanelBox,
    SensorMount,
    SpacecraftConfig,
    WheelConfig,
    pyramid_wheels,
)
from emulator.world.environment import Environment, environment_at, sunlit_fraction
from emulator.world.ephemeris import earth_velocity_icrf_m_s, moon_position_icrf_m, sun_position_icrf_m
from emulator.world.mjcf import build_mjcf
from emulator.world.orbit import KeplerPropagator, Sgp4Propagator, make_propagator, teme_to_gcrf_matrix
from emulator.world.spacecraft import Spacecraft, SpacecraftState
from emulator.world.wheels import WheelBank, WheelController, WheelMode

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
