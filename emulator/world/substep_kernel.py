"""The inputs of one dynamics substep, compiled: wheel controllers, motor limits, Coulomb
friction and, on a Kepler orbit, the gravity-gradient torque (evaluated at every 10 ms substep;
~50 us of per-wheel Python a substep before, ~2 us here).

The arithmetic is that of the Python it replaces, in the same order in float64, compiled
without fast-math: :meth:`emulator.world.wheels.WheelController.motor_torque`,
:func:`~emulator.world.wheels.limit_motor_torque`, :func:`~emulator.world.wheels.coulomb_friction_nm`
and :meth:`emulator.world.orbit.KeplerPropagator.position_xyz` (Python's two-argument ``min`` and
``max`` as the comparisons they are, so that even the sign of a zero is kept). The
gravity-gradient torque is :func:`emulator.world.gravity_kernel.gravity_gradient_into`'s. The
Python controllers stay the state's owner between calls: :class:`emulator.world.spacecraft.Spacecraft`
packs their modes, set-points and integrators into an array before a ``step_to`` and writes the
integrators back after it.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from emulator.world.gravity_kernel import gravity_gradient_into

__all__ = ["MODE_CODES", "PAR_COLUMNS", "eccentric_anomaly", "kepler_position", "kepler_state", "substep_inputs"]

MODE_CODES = {"idle": 0, "torque": 1, "speed": 2, "momentum": 3}
"""The controller modes' codes in the state array's column 0 (``WheelMode.value`` -> code)."""

PAR_COLUMNS = ("kp", "ki", "max_torque_nm", "max_speed_rad_s", "controller_inertia_kg_m2",
               "viscous_nm_s", "coulomb_nm", "inertia_kg_m2")
"""The columns of the per-wheel parameter array: the controller's gains and its wheel's limits
and inertia, then the bearing friction and rotor inertia of the spacecraft's wheel."""


@numba.njit(cache=True, nogil=True, inline="always")
def _max(a: float, b: float) -> float:
    return b if b > a else a  # Python's max(a, b): the first unless the second is greater


@numba.njit(cache=True, nogil=True, inline="always")
def _min(a: float, b: float) -> float:
    return b if b < a else a


@numba.njit(cache=True, nogil=True, inline="always")
def _limit(torque: float, speed: float, max_torque: float, max_speed: float) -> float:
    tau = _min(_max(torque, -max_torque), max_torque)
    if abs(speed) >= max_speed and tau * speed > 0.0:
        tau = 0.0
    return tau


@numba.njit(cache=True, nogil=True)
def eccentric_anomaly(m: float, e: float) -> float:
    """Kepler's equation M = E - e sin E solved for E by Newton's method (rad); the one solver of
    both the compiled substep and :class:`~emulator.world.orbit.KeplerPropagator`."""
    ea = m if e < 0.8 else math.pi
    for _ in range(30):
        delta = (ea - e * math.sin(ea) - m) / (1.0 - e * math.cos(ea))
        ea -= delta
        if abs(delta) < 1e-15:
            break
    return ea


@numba.njit(cache=True, nogil=True)
def kepler_position(kep: np.ndarray, unix_s: float) -> tuple[float, float, float]:
    """``KeplerPropagator.position_xyz``: ``kep`` = (m0, n, epoch_unix_s, e, a, P (3), Q (3));
    :func:`kepler_state`'s position (the same arithmetic)."""
    x, y, z, _, _, _ = kepler_state(kep, unix_s)
    return (x, y, z)


@numba.njit(cache=True, nogil=True)
def kepler_state(kep: np.ndarray, unix_s: float) -> tuple[float, float, float, float, float, float]:
    """``KeplerPropagator.state`` as six floats (position m, velocity m/s), its arithmetic in its
    order (``kep`` as :func:`kepler_position` takes it)."""
    m0, n, epoch, e, a = kep[0], kep[1], kep[2], kep[3], kep[4]
    # C fmod (exact: any correct one gives these bits)
    ea = eccentric_anomaly(np.fmod(m0 + n * (unix_s - epoch), 2.0 * math.pi), e)
    ce, se = math.cos(ea), math.sin(ea)
    b = a * math.sqrt(1.0 - e * e)
    edot = n / (1.0 - e * ce)
    p0, p1, p2, q0, q1, q2 = kep[5], kep[6], kep[7], kep[8], kep[9], kep[10]
    u, v = a * (ce - e), b * se
    du, dv = -a * se * edot, b * ce * edot
    return (p0 * u + q0 * v, p1 * u + q1 * v, p2 * u + q2 * v, p0 * du + q0 * dv, p1 * du + q1 * dv,
            p2 * du + q2 * dv)


@numba.njit(cache=True, nogil=True)
def substep_inputs(qvel: np.ndarray, ctrl: np.ndarray, qfrc: np.ndarray, dof: np.ndarray, act: np.ndarray,
                   par: np.ndarray, state: np.ndarray, motor: np.ndarray, friction: np.ndarray, dt: float,
                   gg_out: np.ndarray, qpos: np.ndarray, q0: int, inertia: np.ndarray, kep: np.ndarray,
                   unix_s: float, mu: float) -> None:
    """One substep's inputs, written in place: each wheel's motor torque (``ctrl[act]``,
    ``motor``) and Coulomb friction (``qfrc[dof]``, ``friction``) for speeds ``qvel[dof]``, the
    controllers' integrators (``state[:, 2]``) advanced; then, when ``kep`` is not empty, the
    gravity-gradient torque (ICRF) into ``gg_out`` at the Kepler position of ``unix_s``."""
    for i in range(dof.shape[0]):
        s = qvel[dof[i]]
        kp, ki, max_t, max_s, j_ctl = par[i, 0], par[i, 1], par[i, 2], par[i, 3], par[i, 4]
        mode = state[i, 0]
        if mode == 0.0:
            tau = 0.0
        elif mode == 1.0:
            tau = _limit(state[i, 1], s, max_t, max_s)
        else:
            sp = state[i, 1] / j_ctl if mode == 3.0 else state[i, 1]
            target = _max(-max_s, _min(max_s, sp))
            error = target - s
            raw = kp * error + ki * (state[i, 2] + error * dt)
            tau = _limit(raw, s, max_t, max_s)
            if tau == raw or raw * error < 0.0:
                state[i, 2] += error * dt
        c = par[i, 6]
        if c == 0.0:
            fr = 0.0
        else:
            drive = tau - par[i, 5] * s
            hold = -(par[i, 7] * s / dt) - drive
            if abs(hold) <= c:
                fr = hold
            elif s != 0.0:
                fr = -math.copysign(c, s)
            else:
                fr = -math.copysign(c, drive)
        motor[i] = tau
        friction[i] = fr
        ctrl[act[i]] = tau
        qfrc[dof[i]] = fr
    if kep.shape[0]:
        x, y, z = kepler_position(kep, unix_s)
        gravity_gradient_into(gg_out, qpos, q0, x, y, z, inertia, mu)
