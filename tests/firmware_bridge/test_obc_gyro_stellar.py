"""The reference flight computer's gyro-stellar attitude (STIM210 datagrams + Solutions -> MEKF).

The datagrams are made by the emulator's own encoder (``protocol.stim210``), which the flight
computer does not share; the truth is a body turning at a constant rate, in closed form."""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from firmware_bridge.reference_obc.gyro_stellar import GyroStellar
from firmware_bridge.reference_obc.stim210_client import Stim210Client
from protocol.stim210 import FORMATS, encode_datagram, rate_counts

FLIGHT = FORMATS[2]  # 'd j', ID 0xA0: rate + status + temperature
W = np.radians([0.5, -1.0, 2.0])  # body rate, rad/s
R0 = Rotation.from_rotvec([0.4, 0.1, -0.3])
AGE = 0.045


class _Port:
    def __init__(self):
        self.written = b""
        self.rx = bytearray()

    def write(self, data):
        self.written += data
        return len(data)

    @property
    def in_waiting(self):
        return len(self.rx)

    def read(self, n=1):
        out = bytes(self.rx[:n])
        del self.rx[:n]
        return out


def _truth(t_s):  # body_from_icrf of a body turning at W (body axes) from R0
    return (R0 * Rotation.from_rotvec(W * t_s)).inv()


def _datagram(rate_rad_s, status=0):
    counts = tuple(rate_counts(math.degrees(w)) for w in rate_rad_s)
    return encode_datagram(FLIGHT, counts, status=status, temperature=(7680, 7680, 7680))


def _make(**cfg):
    port = _Port()
    gs = GyroStellar(Stim210Client(port), (0.0, 0.0, 0.0, 1.0),
                     {"solution_age_s": AGE, "gyro_wait_s": 0.0, **cfg})
    return port, gs


def test_configure_sends_the_flight_start_up():
    port, gs = _make()
    gs.configure()
    assert port.written == b"SERVICEMODE\rd j\ru m\rm 0\rf 16\rx N\r"


def test_start_up_datagrams_are_not_used_and_no_filter_runs_without_the_gyro():
    port, gs = _make()
    port.rx += _datagram(W, status=0x40)  # start-up bit
    gs.cycle(_truth(0.0).as_quat(), True)
    assert (gs.samples, gs.skipped, gs.updates) == (0, 1, 0)
    assert not gs.ready and not gs.mekf.initialised


def test_tracks_a_turning_body_and_rejects_an_outlier():
    port, gs = _make()
    for k in range(1, 101):  # 10 s: a datagram at t_k = 0.1 k, the Solution measured AGE earlier
        port.rx += _datagram(W)
        gs.cycle(_truth(0.1 * k - AGE).as_quat(), True)
    assert gs.ready and gs.samples == 100 and gs.rejected == 0
    err = Rotation.from_quat(gs.mekf.body_from_icrf_xyzw) * _truth(10.0).inv()
    assert err.magnitude() * 206265 < 5.0  # arcsec, at the gyro's time
    # rate = gyro - bias: the wire truncates toward zero by < 2^-14 deg/s
    assert gs.rate == pytest.approx(W, abs=math.radians(2**-14) + 1e-6)
    port.rx += _datagram(W)
    bad = Rotation.from_rotvec([math.radians(1.0), 0, 0]) * _truth(10.1 - AGE)
    gs.cycle(bad.as_quat(), True)
    assert gs.rejected == 1


def test_the_solution_age_matters_on_a_turning_body():
    # the same run told the Solution is current (age 0) follows the lagged trajectory instead:
    # 45 ms at |W| = 2.29 deg/s is 371 arcsec behind the truth
    port, gs = _make(solution_age_s=0.0)
    for k in range(1, 101):
        port.rx += _datagram(W)
        gs.cycle(_truth(0.1 * k - AGE).as_quat(), True)
    err = Rotation.from_quat(gs.mekf.body_from_icrf_xyzw) * _truth(10.0).inv()
    assert err.magnitude() * 206265 == pytest.approx(np.linalg.norm(W) * AGE * 206265, rel=0.02)


class _LatePort(_Port):
    """The pty hands the gyro's bytes over a little after the tracker's: the first look at
    ``in_waiting`` in a cycle sees nothing, the bytes show up once the reader waits."""

    def __init__(self):
        super().__init__()
        self.late = bytearray()
        self.looks = 0

    @property
    def in_waiting(self):
        self.looks += 1
        if self.looks % 2 == 0:  # the second look in a cycle finds the late bytes
            self.rx += self.late
            self.late.clear()
        return len(self.rx)

    def read(self, n=1):
        self.rx += self.late
        self.late.clear()
        return super().read(n)


def test_an_expected_datagram_is_waited_for_and_reaches_its_own_cycle():
    port = _LatePort()
    gs = GyroStellar(Stim210Client(port), (0.0, 0.0, 0.0, 1.0), {"solution_age_s": AGE, "gyro_wait_s": 1.0})
    port.rx += _datagram(W)  # the first datagram: nothing expected yet, it is simply there
    gs.cycle(_truth(0.1 - AGE).as_quat(), True, t_s=0.1)
    assert (gs.samples, gs.waits) == (1, 0)
    for k in range(2, 6):    # then one per 0.1 s cycle, each late on the port: waited for, not deferred
        port.looks = 0
        port.late += _datagram(W)
        gs.cycle(_truth(0.1 * k - AGE).as_quat(), True, t_s=0.1 * k)
        assert gs.samples == k and gs.waits == k - 1 and port.late == b""
    # a Solution only 0.05 s after the last datagram's cycle expects none: no wait
    gs.cycle(_truth(0.55 - AGE).as_quat(), True, t_s=0.55)
    assert gs.waits == 4 and gs.samples == 5
    # the gyro stops: one bounded wait, counted, then no more waiting until it sends again
    gs.cfg["gyro_wait_s"] = 0.01
    gs.cycle(_truth(0.6 - AGE).as_quat(), True, t_s=0.65)
    assert (gs.waits, gs.missed) == (5, 1)
    gs.cycle(_truth(0.7 - AGE).as_quat(), True, t_s=0.75)
    assert (gs.waits, gs.missed) == (5, 1)
