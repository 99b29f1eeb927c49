"""The STIM210 gyro endpoint: a :class:`~protocol.stim210_device.Stim210Device` bound to one link
and to a gyro error model fed with the true body rate.

Each :meth:`GyroEndpoint.service` call at scenario time ``t_ns`` hands the device whatever the
flight computer sent (ASCII commands), then writes every datagram due by ``t_ns``. For each
datagram the device asks for a reading at its sample time; the endpoint steps the error model
there with ``body_rate(t)`` (rad/s, body frame: the spacecraft's current rate in lockstep,
where the world is not rewound) and passes the measured rate, its integral, the temperatures
and the saturated axes on. The error model is any object with ``sample(t_ns, body_rate) ->``
an object with ``rate_rad_s``, ``angle_rad``, ``temperature_c`` and ``saturated`` and a ``t_ns``
attribute (``emulator.sensor.gyro.GyroModel``; this package does not import the sensor layer,
the application builds the model). :meth:`GyroEndpoint.trigger` is the ExtTrig line.

Bad input never raises: refused, unknown or over-long commands and ignored trigger pulses are
counted by the device and logged here, one line per counter, naming the link.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

from protocol.stim210_device import GyroReading, Stim210Device

from .endpoints import _report_counters
from .link import Link

__all__ = ["GyroEndpoint"]

log = logging.getLogger("firmware_bridge")

_READ_CHUNK = 4096
_QUIET = {"commands_ok", "datagrams", "triggers"}


class GyroEndpoint:
    """One STIM210 on one link. ``datagrams_out`` counts datagrams written."""

    def __init__(self, name: str, link: Link, device: Stim210Device, model,
                 body_rate: Callable[[int], object], write: Callable[[bytes], int] | None = None) -> None:
        self.name = name
        self.link = link
        self.device = device
        self.model = model
        self.body_rate = body_rate
        self._write = write or link.write
        self._stats = device.stats
        self._last: GyroReading | None = None
        self.datagrams_out = 0
        self.stale_readings = 0

    def service(self, t_ns: int, *, emit: bool = True) -> bool:
        """Take the flight computer's commands, then (if ``emit``) send the datagrams due; True
        if bytes arrived. ``emit=False`` only reads: in lockstep the closed loop sends the
        datagrams at one point of each step (before the tracker's telemetry), never while the
        flight computer takes its turn, so which cycle a datagram reaches does not depend on how
        fast the flight computer reads."""
        data = self.link.read(_READ_CHUNK, timeout=0)
        if data:
            self.device.receive(data, t_ns)
        if emit:
            for _, datagram in self.device.poll(t_ns, self._measure):
                self._write(datagram)
                self.datagrams_out += 1
        self._check()
        return bool(data)

    def trigger(self, t_ns: int) -> None:
        """A LOW pulse on ExtTrig at ``t_ns`` (the datagram follows in a later :meth:`service`)."""
        self.device.trigger(t_ns)
        self._check()

    def power_cycle(self, t_ns: int) -> None:
        """Power off and on (or the Reset line) at ``t_ns``: the device is back in power-up."""
        self.device.reset(t_ns)

    def next_due_ns(self) -> int | None:
        """When the next datagram starts, if one is scheduled (for a pacer's wake-up)."""
        return self.device.next_due_ns()

    def _measure(self, t_ns: int) -> GyroReading:
        if t_ns <= self.model.t_ns:  # the model was already stepped past this time elsewhere
            self.stale_readings += 1
            if self._last is None:
                log.warning("[%s] gyro model already at t=%d ns, asked for %d ns: zero reading sent",
                            self.link.name, self.model.t_ns, t_ns)
                return GyroReading((0.0, 0.0, 0.0))
            return self._last
        s = self.model.sample(t_ns, self.body_rate(t_ns))
        self._last = GyroReading(tuple(float(v) for v in s.rate_rad_s), tuple(float(v) for v in s.angle_rad),
                                 tuple(float(v) for v in s.temperature_c), tuple(bool(v) for v in s.saturated))
        return self._last

    def _check(self) -> None:
        stats = self.device.stats
        if stats != self._stats:
            _report_counters(self.link, "gyro input ignored", self._stats, stats, _QUIET)
            self._stats = stats
