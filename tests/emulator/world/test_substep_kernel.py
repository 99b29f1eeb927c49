"""The compiled substep inputs (emulator/world/substep_kernel.py): hand-derived wheel torques and
friction, and the same bits as the Python controllers and Kepler propagator they replace."""

from __future__ import annotations

import math
from datetime import UTC, datetime

import numpy as np
import pytest

from emulator.world import OrbitConfig, WheelConfig, WheelController, WheelMode
from emulator.world.orbit import KeplerPropagator
from emulator.world.substep_kernel import MODE_CODES, kepler_position, substep_inputs
from emulator.world.wheels import coulomb_friction_nm

J = 1.2e-3


def _run(wheels: list[tuple[WheelConfig, str, float, float]], speeds: list[float], dt: float):
    """The kernel on one substep: (motor, friction, integrators, ctrl, qfrc) for wheels given as
    (config, mode, set-point, integrator), with kp/ki of a WheelController (0.5 Hz, damping 1)."""
    n = len(wheels)
    par = np.zeros((n, 8))
    state = np.zeros((n, 3))
    for i, (w, mode, sp, integ) in enumerate(wheels):
        c = WheelController(w)
        par[i] = (c.kp, c.ki, w.max_torque_nm, w.max_speed_rad_s, w.inertia_kg_m2, w.viscous_nm_s, w.coulomb_nm,
                  w.inertia_kg_m2)
        state[i] = (MODE_CODES[mode], sp, integ)
    qvel = np.array([9.9, *speeds])  # dof 0 is not a wheel's
    ctrl, qfrc = np.full(n + 1, 7.0), np.full(n + 1, 7.0)
    motor, friction = np.zeros(n), np.zeros(n)
    dof = np.arange(1, n + 1, dtype=np.int64)
    act = np.arange(n, dtype=np.int64)
    substep_inputs(qvel, ctrl, qfrc, dof, act, par, state, motor, friction, dt, np.zeros(3), np.zeros(7), 3,
                   np.eye(3), np.zeros(0), 0.0, 0.0)
    return motor, friction, state[:, 2], ctrl, qfrc


def test_hand_derived_torques_and_friction():
    w = WheelConfig(axis_body=(0, 0, 1), inertia_kg_m2=J, max_torque_nm=0.02, max_speed_rad_s=600.0,
                    viscous_nm_s=1e-6, coulomb_nm=5e-5)
    dt = 0.01
    motor, friction, integ, ctrl, qfrc = _run(
        [(w, "torque", 0.05, 0.0),   # clipped at the torque limit
         (w, "torque", 0.01, 0.0),   # at the speed limit, accelerating: cut to 0
         (w, "speed", 10.0, 0.0),    # PI from rest, below the limits
         (w, "idle", 0.0, 0.0)],     # stopped, no drive: stiction holds it (friction 0)
        [100.0, 600.0, 0.0, 0.0], dt)
    bw = 2 * math.pi * 0.5
    kp, ki = 2 * bw * J, bw * bw * J
    raw = kp * 10.0 + ki * (10.0 * dt)  # 0.07564 N m: above the limit, so no integration
    assert raw > 0.02
    assert motor.tolist() == [0.02, 0.0, 0.02, 0.0]
    assert integ.tolist() == [0.0, 0.0, 0.0, 0.0]
    # a spinning wheel: kinetic Coulomb friction against the speed; stopped and driven by
    # 0.02 N m (above the 5e-5 breakaway): against the drive
    assert friction.tolist() == [-5e-5, -5e-5, -5e-5, 0.0]
    assert ctrl.tolist() == [0.02, 0.0, 0.02, 0.0, 7.0]  # the wheels' actuators, the rest untouched
    assert qfrc[0] == 7.0 and qfrc[1:].tolist() == friction.tolist()
    # a small speed error: inside the limits, the integrator advances by error * dt
    motor, friction, integ, _, _ = _run([(w, "speed", 100.01, 0.0)], [100.0], dt)
    err = 100.01 - 100.0
    assert motor[0] == pytest.approx(kp * err + ki * err * dt, rel=1e-12)
    assert integ[0] == pytest.approx(err * dt, rel=1e-12)
    # momentum mode: the speed set-point is h / J; a slow wheel held by stiction
    motor, friction, _, _, _ = _run([(w, "momentum", 0.012, 0.0)], [10.0 - 1e-9], dt)
    assert motor[0] == pytest.approx(kp * 1e-9 + ki * 1e-9 * dt, rel=1e-5)
    slow = 1e-4  # rad/s: J * slow / dt = 1.2e-5 N m < 5e-5, so it stops within the step
    _, friction, _, _, _ = _run([(w, "idle", 0.0, 0.0)], [slow], dt)
    assert friction[0] == pytest.approx(-(J * slow / dt) + 1e-6 * slow, rel=1e-12)


def test_same_bits_as_the_python_controllers(rng):
    modes = [WheelMode.IDLE, WheelMode.TORQUE, WheelMode.SPEED, WheelMode.MOMENTUM]
    for _ in range(3000):
        w = WheelConfig(axis_body=(0, 0, 1), inertia_kg_m2=float(rng.uniform(1e-4, 1e-2)),
                        max_torque_nm=float(rng.uniform(1e-3, 0.1)), max_speed_rad_s=float(rng.uniform(50, 800)),
                        viscous_nm_s=float(rng.choice([0.0, rng.uniform(0, 1e-5)])),
                        coulomb_nm=float(rng.choice([0.0, rng.uniform(0, 1e-3)])))
        c = WheelController(w)
        mode = modes[rng.integers(4)]
        sp = float(rng.choice([0.0, -0.0, rng.normal(0, 2 * w.max_speed_rad_s) if mode is not WheelMode.TORQUE
                               else rng.normal(0, 2 * w.max_torque_nm)]))
        c.command(mode, sp)
        c.integrator = float(rng.choice([0.0, rng.normal(0, 5)]))
        speed = float(rng.choice([0.0, -0.0, w.max_speed_rad_s, -w.max_speed_rad_s, rng.normal(0, w.max_speed_rad_s),
                                  rng.normal(0, 1e-3)]))
        dt = float(rng.choice([0.01, rng.uniform(1e-6, 0.01)]))
        motor, friction, integ, _, _ = _run([(w, mode.value, c.setpoint, c.integrator)], [speed], dt)
        tau = c.motor_torque(speed, dt)
        fr = coulomb_friction_nm(speed, tau - w.viscous_nm_s * speed, w, dt)
        assert (motor[0], friction[0], integ[0]) == (tau, fr, c.integrator)
        assert math.copysign(1, motor[0]) == math.copysign(1, tau)  # even a zero's sign
        assert math.copysign(1, friction[0]) == math.copysign(1, fr)


def test_kepler_position_same_bits_as_the_propagator(rng):
    epoch = datetime(2026, 3, 1, tzinfo=UTC).timestamp()
    for _ in range(200):
        a = float(rng.uniform(6.7e6, 4.2e7))
        e = float(rng.choice([0.0, rng.uniform(0, min(0.9, 1.0 - 6.6e6 / a))]))
        orbit = OrbitConfig(a_m=a, e=e,
                            i_rad=float(rng.uniform(0, math.pi)), raan_rad=float(rng.uniform(0, 2 * math.pi)),
                            argp_rad=float(rng.uniform(0, 2 * math.pi)), nu_rad=float(rng.uniform(0, 2 * math.pi)))
        p = KeplerPropagator(orbit, epoch)
        kep = np.array([p._m0, p._n, p.epoch_unix_s, orbit.e, orbit.a_m, *p._p_xyz, *p._q_xyz])
        for t in rng.uniform(-1e6, 1e7, 20):
            assert kepler_position(kep, epoch + float(t)) == p.position_xyz(epoch + float(t))
    # a circular equatorial orbit, hand-derived: r = a (cos n t, sin n t, 0)
    a = 7.0e6
    p = KeplerPropagator(OrbitConfig(a_m=a, e=0.0, i_rad=0.0), epoch)
    kep = np.array([p._m0, p._n, p.epoch_unix_s, 0.0, a, *p._p_xyz, *p._q_xyz])
    n = math.sqrt(3.986004418e14 / a ** 3)
    x, y, z = kepler_position(kep, epoch + 1000.0)
    assert (x, y, z) == pytest.approx((a * math.cos(n * 1000.0), a * math.sin(n * 1000.0), 0.0), abs=1e-6)
