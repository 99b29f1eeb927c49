"""The reference flight computer's gyro-stellar attitude: STIM210 datagrams + tracker Solutions
into the :class:`~firmware_bridge.reference_obc.mekf.Mekf`.

Each cycle (one tracker Solution), :meth:`GyroStellar.cycle` first takes every gyro datagram
that has arrived, propagates the filter with each (the interval from the counter, or the
nominal 0.1 s: the flight format has none), then updates it with the Solution if it is valid.
The Solution is ``solution_age_s`` older than the cycle's gyro sample (mid-exposure against the
output time: exposure / 2 + the tracker's latency); the filter carries it forward on the stored
gyro samples.

Waiting for the gyro (``gyro_wait_s``). In lockstep the emulator writes the datagrams due by
a frame's output time before that frame's Solution, and none while the flight computer takes
its turn. So once the gyro streams, a cycle whose Solution is at least one datagram interval
(``interval_s``) after the cycle that last got a datagram *expects* one: it waits for its bytes
(up to ``gyro_wait_s``, a safety bound, not a pacing delay), and a cycle that expects none does
not wait. Which cycle a datagram reaches then depends on the bytes, not on how fast the flight
computer reads (the pty can hand the gyro's bytes over a little after the tracker's). If an
expected datagram does not come within ``gyro_wait_s`` (the gyro stopped), the flight computer
stops expecting until one comes. ``gyro_wait_s = 0`` (real time, the in-process flight
computer) never waits: the cycle takes what has arrived.

Datagrams flagged "start-up" (status bit 6, the first ~5 s after power-on) or with an error bit
set are not used: the gyro's data are not valid then. The rate the controller gets is gyro -
bias (body axes); the attitude is the filter's ``body_from_icrf``. The filter starts on the first
valid Solution after the gyro's first usable datagram.
"""

from __future__ import annotations

import math
import time

import numpy as np

from .mekf import GyroNoise, Mekf, MekfInputError, TrackerHead
from .stim210_client import Stim210Client, Stim210Datagram, sample_interval_s

__all__ = ["GYRO_DEFAULTS", "GyroStellar"]

GYRO_DEFAULTS: dict = {
    "arw_deg_sqrt_h": 0.10,
    "bias_instability_deg_h": 0.3,
    "rrw_deg_h_sqrt_h": 0.15,
    "bias_instability_tau_s": 100.0,
    "body_from_gyro_xyzw": [0.0, 0.0, 0.0, 1.0],
    "initial_bias_sigma_rad_s": 1e-3,
    "solution_age_s": 0.045,
    "interval_s": 0.1,         # nominal datagram interval (resolves the counter's 128 ms wrap)
    "gyro_wait_s": 2.0,        # longest wait for an expected datagram's bytes (lockstep); 0: never wait
    "stale_after_s": 0.5,      # tracker time without a gyro sample before the rate is not trusted
    "cross_boresight_sigma_arcsec": 2.0,
    "roll_sigma_arcsec": 20.0,
}

_ARCSEC = math.pi / 180.0 / 3600.0
_ERROR_BITS = 0x1F  # status bits 0..4: axis errors and overload (5: outside operating conditions, 6: start-up)


class GyroStellar:
    """The MEKF fed by one STIM210 client and one or more tracker heads (Solutions in body axes)."""

    def __init__(self, client: Stim210Client, body_from_sensor_xyzw, cfg: dict | None = None,
                 heads: list[dict] | None = None) -> None:
        self.client = client
        self.cfg = cfg = {**GYRO_DEFAULTS, **(cfg or {})}
        noise = GyroNoise.from_datasheet(cfg["arw_deg_sqrt_h"], cfg["bias_instability_deg_h"],
                                         cfg["rrw_deg_h_sqrt_h"], cfg["bias_instability_tau_s"])
        self.mekf = Mekf(noise, body_from_gyro_xyzw=cfg["body_from_gyro_xyzw"],
                         initial_bias_sigma_rad_s=cfg["initial_bias_sigma_rad_s"])
        # every head (name, mount, optional own sigmas: the OBC's "heads"), head 0 first
        heads = heads or [{"name": "tracker", "body_from_sensor_xyzw": body_from_sensor_xyzw}]
        self.heads = [TrackerHead(h.get("name", f"head{k}"), tuple(float(v) for v in h["body_from_sensor_xyzw"]),
                                  h.get("cross_boresight_sigma_arcsec", cfg["cross_boresight_sigma_arcsec"]) * _ARCSEC,
                                  h.get("roll_sigma_arcsec", cfg["roll_sigma_arcsec"]) * _ARCSEC)
                      for k, h in enumerate(heads)]
        self.head = self.heads[0]
        self.samples = 0          # gyro datagrams used
        self.skipped = 0          # start-up / error-flagged datagrams not used
        self.updates = 0
        self.rejected = 0
        self._counter: int | None = None
        self._last_sample_cycle = -1
        self._cycle = 0
        self._t_last_datagram_s: float | None = None  # Solution time of the cycle that last got one
        self.waits = 0            # cycles that waited for an expected datagram
        self.missed = 0           # expected datagrams that did not come within gyro_wait_s

    def configure(self) -> None:
        """The flight start-up sequence (service mode, format, average rate, ``m 0``, ``x N``)."""
        self.client.configure()

    @property
    def ready(self) -> bool:
        """Attitude initialised by a Solution and the gyro streaming (sampled this cycle or the last)."""
        return self.mekf.initialised and self.samples > 0 and self._cycle - self._last_sample_cycle <= 2

    def _expects(self, t_s: float | None) -> bool:
        """Whether this cycle's Solution (tracker time ``t_s``) should have a datagram before it."""
        if t_s is None or self._t_last_datagram_s is None or self.cfg["gyro_wait_s"] <= 0:
            return False
        return t_s - self._t_last_datagram_s >= self.cfg["interval_s"] - 1e-3

    def _datagrams(self, t_s: float | None = None) -> list[Stim210Datagram]:
        port = self.client.port
        waiting = port.in_waiting
        got = self.client.reader.feed(port.read(waiting)) if waiting else []
        if not got and self._expects(t_s):
            self.waits += 1
            deadline = time.monotonic() + self.cfg["gyro_wait_s"]
            while not got and time.monotonic() < deadline:
                got = self.client.poll()
            if got:  # and whatever else has arrived with it
                waiting = port.in_waiting
                got += self.client.reader.feed(port.read(waiting)) if waiting else []
            else:
                self.missed += 1
                self._t_last_datagram_s = None  # the gyro stopped: expect nothing until one comes
        if got and t_s is not None:
            self._t_last_datagram_s = t_s
        return got

    def _propagate(self, dg: Stim210Datagram) -> None:
        counter = dg.counter
        nominal = self.cfg["interval_s"]
        dt = nominal if counter is None or self._counter is None else sample_interval_s(self._counter, counter, nominal)
        self._counter = counter
        if dg.startup or dg.status & _ERROR_BITS or dt <= 0:
            self.skipped += 1
            return
        self.mekf.propagate(dg.rate_rad_s, dt)
        self.samples += 1
        self._last_sample_cycle = self._cycle

    def cycle(self, solution_xyzw, valid: bool, t_s: float | None = None, more=()) -> None:
        """Take the gyro's datagrams, then the Solution (``body_from_icrf`` x y z w, if ``valid``;
        ``t_s``: its tracker time, which tells whether a datagram is due before it) and the other
        heads' (``more``: ``(xyzw, valid)`` or None per head after the first)."""
        self._cycle += 1
        for dg in self._datagrams(t_s):
            self._propagate(dg)
        if self.samples == 0:  # no filter without the gyro: the first Solution after it starts
            return
        age = self.cfg["solution_age_s"]
        for head, got in zip(self.heads, [(solution_xyzw, valid), *more], strict=False):
            if got is None or not got[1]:
                continue
            try:
                result = self.mekf.update_body(got[0], head, age_s=age)
            except MekfInputError:  # not enough gyro history yet to carry the Solution forward
                result = self.mekf.update_body(got[0], head, age_s=0.0)
            self.updates += 1
            self.rejected += not result.accepted

    @property
    def body_from_icrf(self) -> np.ndarray:
        return self.mekf.body_from_icrf

    @property
    def rate(self) -> np.ndarray:
        """Gyro - bias, body axes (rad/s)."""
        return self.mekf.rate_rad_s.copy()
