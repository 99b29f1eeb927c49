"""The reference OBC's filter and controller against an independent rigid-body integrator."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.spatial.transform import Rotation

from firmware_bridge.reference_obc import AttitudeController, AttitudeFilter
from firmware_bridge.reference_obc.attitude_filter import cross, exp_so3, log_so3, matrix_from_xyzw, xyzw_from_matrix

J = np.array([[12.0, 0.3, -0.2], [0.3, 10.0, 0.15], [-0.2, 0.15, 8.0]])
EL = math.atan(1 / math.sqrt(2))
AXES = np.array([[math.cos(EL) * math.cos(math.radians(45 + 90 * k)),
                  math.cos(EL) * math.sin(math.radians(45 + 90 * k)), math.sin(EL)] for k in range(4)])
JW = 1.2e-3


def test_rotation_helpers_agree_with_scipy(rng):
    for _ in range(20):
        r = Rotation.random(random_state=int(rng.integers(1 << 31)))
        m = r.as_matrix()
        assert np.allclose(matrix_from_xyzw(r.as_quat()), m, atol=1e-12)
        q = xyzw_from_matrix(m)
        assert q[3] >= 0 and abs(abs(q @ r.as_quat()) - 1) < 1e-12
        assert np.allclose(log_so3(m), r.as_rotvec() if r.magnitude() < math.pi - 1e-6 else log_so3(m), atol=1e-9)
        assert np.allclose(exp_so3(r.as_rotvec()), m, atol=1e-12)
        a, b = rng.normal(size=3), rng.normal(size=3)
        assert np.allclose(cross(a, b), np.cross(a, b), rtol=1e-15, atol=1e-15)


def _rhs(_t, y, u):
    """Bus + 4 wheels: body_from_icrf quaternion (x,y,z,w), body rate, wheel speeds (relative)."""
    q, w, ws = y[:4], y[4:7], y[7:]
    h = AXES.T @ (JW * ws)
    wdot = np.linalg.solve(J, -AXES.T @ u - np.cross(w, J @ w + h))
    wsdot = u / JW - AXES @ wdot
    x, yq, z, s = q
    a, b, c = -w  # body_from_icrf turns by -w
    qdot = 0.5 * np.array([s * a + yq * c - z * b, s * b + z * a - x * c, s * c + x * b - yq * a,
                           -(x * a + yq * b + z * c)])
    return np.concatenate([qdot, wdot, wsdot])


def slew_with_noisy_measurements(_out, seed: int) -> np.ndarray:
    """The pointing error (arcsec) of every 0.1 s step of the slew below (a background job,
    ``tests/background_jobs.py``)."""
    rng = np.random.default_rng(seed)
    ctl = AttitudeController(J, AXES, JW, 0.02)
    flt = AttitudeFilter(J)
    target = Rotation.from_rotvec(np.radians(30) * np.array([0.0, 0.6, 0.8]))
    y = np.concatenate([[0, 0, 0, 1.0], np.zeros(3), np.zeros(4)])
    tau = np.zeros(3)
    errors = []
    sigma = np.array([5.0, 5.0, 40.0]) / (180 / math.pi * 3600)
    for k in range(700):
        t = 0.1 * k
        truth = Rotation.from_quat(y[:4] / np.linalg.norm(y[:4]))
        meas = (Rotation.from_rotvec(rng.normal(0, sigma)) * truth).as_matrix()
        flt.propagate(t, tau, ctl.wheel_momentum_body(y[7:]))
        flt.update(t, meas)
        u = ctl.wheel_torques(ctl.body_torque(flt.body_from_icrf, flt.rate, y[7:], target.as_matrix()), y[7:])
        assert np.all(np.abs(u) <= 0.02)  # never beyond the wheel torque
        tau = -AXES.T @ u
        y = solve_ivp(_rhs, (t, t + 0.1), y, args=(u,), rtol=1e-9, atol=1e-12).y[:, -1]
        errors.append((Rotation.from_quat(y[:4]) * target.inv()).magnitude() * 206264.8)
    return np.array(errors)


@pytest.mark.background(slew_with_noisy_measurements, 20261213)  # the suite's `rng` seed
def test_closed_loop_slew_with_noisy_measurements_settles(background):
    """30 deg eigen-axis slew, 10 Hz measurements with 5/5/40 arcsec noise, integrated by solve_ivp."""
    errors = background
    assert errors[0] > 29 * 3600
    assert errors[-100:].max() < 30.0  # the last 10 s all below 30 arcsec
    assert np.sqrt(np.mean(errors[-100:] ** 2)) < 15.0


def test_null_space_management_moves_wheels_without_torquing_the_body():
    ctl = AttitudeController(J, AXES, JW, 0.02)
    speeds = np.array([0.0, 0.0, 0.0, 0.0])
    u = ctl.wheel_torques(np.zeros(3), speeds)
    assert np.linalg.norm(u) > 0  # it drives the wheels toward the biased distribution
    assert np.allclose(AXES.T @ u, 0.0, atol=1e-12)  # ... through the null space only


def test_filter_estimates_a_constant_rate(rng):
    flt = AttitudeFilter(J)
    # A spin about a principal axis is torque-free and constant (Euler): an exact truth.
    w = np.radians(0.6) * np.linalg.eigh(J)[1][:, 0]
    for k in range(300):
        t = 0.1 * k
        truth = Rotation.from_rotvec(-w * t).as_matrix()  # body_from_icrf under a constant body rate
        flt.propagate(t, np.zeros(3), np.zeros(3))
        flt.update(t, truth)
    assert flt.rate == pytest.approx(w, abs=1e-5)


def test_obc_wire_crc_and_slip_split_against_the_catalogue_and_chunking():
    """The reference OBC's own CRC-16/MCRF4XX: the catalogue check value, and a frame with its
    CRC appended checks to 0 (the residue of a reflected CRC without final XOR); its SLIP reader
    gives the same frames however the bytes are cut, and counts a bad escape."""
    from firmware_bridge.reference_obc import wire

    assert wire.crc16(b"123456789") == 0x6F91
    assert wire.crc16(b"") == 0xFFFF
    msg = bytes((0x11, 0x20, 0x87, 0x15, 0x00, 0x00, 0x80, 0x3F))
    c = wire.crc16(msg)
    assert wire.crc16(msg + bytes((c & 0xFF, c >> 8))) == 0
    stream = b"\x01\x02\xc0\x20\xdb\xdc\x33\xc0\xc0\x44\xdb\xdd\xc0\x55\xdb\x01\xc0\x66"
    want = [b"\x20\xc0\x33", b"\x44\xdb"]
    for cut in range(len(stream) + 1):
        reader = wire._Splitter()
        got = reader.feed(stream[:cut]) + reader.feed(stream[cut:])
        assert got == want and reader.bad_frames == 1, cut
