"""The scenario's STIM210 gyro, built by the application: error model + device + endpoint.

``firmware_bridge`` may not import the sensor layer, so the application builds the
:class:`~emulator.sensor.gyro.GyroModel` (its own random stream of the scenario seed:
``default_rng([seed, 18])``, so adding a gyro leaves every tracker image unchanged) and hands
it to :class:`~firmware_bridge.gyro_endpoint.GyroEndpoint`. A serial port has no ExtTrig line:
the device free-runs at 10 Hz (``Stim210Config.trigger_wired = False``).

The model is fed the body rate averaged over each datagram's interval, from the attitude at
the previous datagram and now (the STIM210's "average rate" output is that mean); the first
datagram gets the current rate.
"""

from __future__ import annotations

import math

import numpy as np

from emulator.sensor.gyro import GyroModel
from firmware_bridge.gyro_endpoint import GyroEndpoint
from firmware_bridge.link import Link
from protocol.stim210_device import Stim210Config, Stim210Device

__all__ = ["GYRO_STREAM", "MeanBodyRate", "gyro_endpoint", "gyro_obc_config"]

GYRO_STREAM = 18
"""The second word of the gyro's seed sequence ``[scenario seed, 18]`` (issue 18)."""


class MeanBodyRate:
    """``rate(t_ns)``: the spacecraft's body rate averaged since the previous call (rad/s, body)."""

    def __init__(self, spacecraft) -> None:
        self.spacecraft = spacecraft
        self._prev = None

    def __call__(self, t_ns: int) -> np.ndarray:
        sc = self.spacecraft
        now = (sc.t_ns, sc.attitude())
        prev, self._prev = self._prev, now
        if prev is None or now[0] <= prev[0]:
            return sc.rate_body()
        # body_now_from_body_prev = exp(-[w dt]x): its rotation vector is -(mean w) dt
        turn = now[1] * prev[1].inv()
        return -turn.as_rotvec() / ((now[0] - prev[0]) * 1e-9)


def gyro_endpoint(scenario, link: Link, spacecraft) -> GyroEndpoint:
    """The ``[gyro]`` device of ``scenario`` on ``link``, fed from ``spacecraft`` (powered on at 0)."""
    cfg = scenario.gyro
    model = GyroModel(cfg.errors, np.random.default_rng([scenario.seed, GYRO_STREAM]),
                      gyro_from_body=cfg.gyro_from_body(), t0_ns=0)
    device = Stim210Device(Stim210Config(trigger_wired=False), power_on_ns=0)
    return GyroEndpoint(cfg.link, link, device, model, MeanBodyRate(spacecraft))


def gyro_obc_config(scenario, pacing: str = "lockstep") -> dict:
    """What the reference flight computer is told about the gyro: its datasheet noise (the
    filter's tuning), its mount, how old a Solution is against the gyro sample of its cycle and,
    in real time, never to wait for a datagram (in lockstep it waits for the bytes of an
    expected one: ``gyro_stellar``)."""
    cfg, tracker = scenario.gyro, scenario.tracker
    e = cfg.errors
    return {
        "arw_deg_sqrt_h": e.arw_deg_sqrt_h,
        "bias_instability_deg_h": e.bias_instability_deg_h,
        "rrw_deg_h_sqrt_h": e.rrw_deg_h_sqrt_h,
        "body_from_gyro_xyzw": cfg.gyro_from_body().inv().as_quat().tolist(),
        # lockstep: the gyro samples at each frame's output time, the Solution is mid-exposure
        "solution_age_s": tracker.exposure_s / 2 + tracker.latency_s,
        "initial_bias_sigma_rad_s": max(3.0 * float(np.max(np.abs(e.bias_rad_s))), math.radians(1 / 3600)),
        **({} if pacing == "lockstep" else {"gyro_wait_s": 0.0}),
    }
