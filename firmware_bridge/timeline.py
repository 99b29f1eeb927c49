"""The scenario timeline, bridge side: faults on the wire, target changes for the flight computer.

Byte faults (``corrupt_bytes``, ``delay_bytes``, ``baud_skew``) act on the bytes the emulator
sends on one link, through a :class:`FaultLink` put between the device endpoint and the link
(and its spy, so a recording holds the bytes as they went on the wire). Everything runs on
**simulation time**, the closed loop's service clock, never the wall clock, and all randomness
comes from generators seeded by ``(scenario seed, event index)``: the same scenario, seed and
inbound bytes give the same outbound bytes, so ``stemu replay verify`` reproduces a faulty run.

* ``corrupt_bytes`` (``link``, ``count`` or ``probability``, optional ``duration_s``): in the
  window, ``count`` mode flips one bit (seeded position) in each of the next ``count`` writes
  (one write is one wire frame: a telemetry push or a reply); ``probability`` mode flips one
  seeded bit of each byte with that probability.
* ``delay_bytes`` (``link``, ``delay_s``, optional ``duration_s``): every write in the window
  leaves ``delay_s`` later (order kept).
* ``baud_skew`` (``link``, ``percent``, optional ``baud`` (115200) and ``duration_s``): writes in
  the window take ``len * 10 / (baud * (1 + percent/100))`` s on the line and go out back to back;
  a write is handed to the transport whole when its last byte is due (a reader acts on whole
  frames). The firmware_bridge ``BytePacer`` paces on the wall clock, which would make a
  lockstep run depend on the machine; this pacing is in simulation time (in real-time pacing
  simulation time is the wall clock from the run's start, so it is the same thing there).

Held bytes are released by :meth:`FaultLink.pump` at each service of the closed loop; in
lockstep the loop adds a service point at each release time before the next frame
(``ClosedLoop``), so a delayed frame reaches the flight computer at its due simulation time.

``attitude_command`` (``target_xyzw``, optional ``controller``) goes to the reference flight
computer in its JSON configuration, before the run, as ``"schedule"``: a list of
``{"unix_us", "target_xyzw", "mode"}`` keyed by **tracker time** (the Unix time stamp of the
Solution telemetry, ``epoch + t``); the flight computer switches target on the first solution
stamped at or after ``unix_us``. Because that time stamp is part of the bytes, the switch
happens at the same frame in every run. An external flight computer gets nothing (one warning).

``tracker_reboot`` is a power cycle: the simulated firmware reboots (``emulator.sim.timeline``) and
the protocol device is replaced by a fresh one, in its bootloader with default parameters (the
Camera parameter from the scenario, like a unit configured for it): the flight computer has to
boot it, set the mounting and subscribe again, as after a real power cycle.
"""

from __future__ import annotations

import logging
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from emulator.sim.scenario import LINK_EVENTS, TimelineEvent

from .link import Link, WrappedLink

__all__ = ["FaultLink", "LinkStep", "camera_from_scenario", "fault_links", "obc_schedule"]

log = logging.getLogger("firmware_bridge")

EventListener = Callable[[str, int, dict], None]
_CORRUPT_STREAM = 0xB17F11
DEFAULT_BAUD = 115200


@dataclass
class LinkStep:
    """Telemetry accounting of one lockstep step on the tracker link."""

    intact: int = 0     # telemetry writes handed to the transport unaltered (delayed ones included)
    damaged: int = 0    # telemetry writes with flipped bits
    held: int = 0       # telemetry writes still held (delay, baud skew) at the end of the push


@dataclass
class _Held:
    due_ns: int
    data: bytes
    telemetry: bool
    damaged: bool


class FaultLink(WrappedLink):
    """Wraps ``inner`` (a link or a spy); outbound bytes suffer the link's timeline events.

    ``clock()`` is the simulation time of the write (the closed loop's service time).
    """

    def __init__(self, inner: Link, events: list[tuple[int, TimelineEvent]], seed: int,
                 clock: Callable[[], int], listeners: list[EventListener] | None = None) -> None:
        super().__init__(inner)
        self.events = events
        self.clock = clock
        self.listeners = listeners if listeners is not None else []
        self._rngs = {k: np.random.default_rng([seed, _CORRUPT_STREAM, k]) for k, ev in events
                      if ev.event == "corrupt_bytes"}
        self._count_left = {k: int(ev.params["count"]) for k, ev in events
                            if ev.event == "corrupt_bytes" and "count" in ev.params}
        self._queue: deque[_Held] = deque()
        self._last_due = 0
        self._offset = 0  # outbound bytes written so far (before delay), for the event log
        self.telemetry = False
        self.step = LinkStep()
        self.corrupted_writes = 0
        self.bits_flipped = 0

    def _emit(self, name: str, t_ns: int, fields: dict) -> None:
        for listener in self.listeners:
            listener(name, t_ns, {"link": self.name, **fields})

    def _active(self, t_ns: int) -> list[tuple[int, TimelineEvent]]:
        out = []
        for k, ev in self.events:
            start, end = ev.window_ns()
            if start <= t_ns and (end is None or t_ns < end):
                out.append((k, ev))
        return out

    def _corrupt(self, data: bytes, t_ns: int, active) -> tuple[bytes, list[int]]:
        flipped: list[int] = []
        buf = bytearray(data)
        for k, ev in active:
            if ev.event != "corrupt_bytes" or not buf:
                continue
            rng = self._rngs[k]
            if k in self._count_left:
                if self._count_left[k] <= 0:
                    continue
                self._count_left[k] -= 1
                bits = [int(rng.integers(0, 8 * len(buf)))]
            else:
                hit = rng.random(len(buf)) < float(ev.params["probability"])
                which = rng.integers(0, 8, len(buf))
                bits = [int(i * 8 + which[i]) for i in np.flatnonzero(hit)]
            for b in bits:
                buf[b // 8] ^= 1 << (b % 8)
            flipped += bits
        return bytes(buf), flipped

    def write(self, data: bytes) -> int:
        data = bytes(data)
        if not data:
            return 0
        t_ns = self.clock()
        active = self._active(t_ns)
        out, flipped = self._corrupt(data, t_ns, active) if active else (data, [])
        if flipped:
            self.corrupted_writes += 1
            self.bits_flipped += len(flipped)
            self._emit("bytes_corrupted", t_ns, {"offset": self._offset, "length": len(data),
                                                 "bits": flipped, "telemetry": self.telemetry})
        self._offset += len(data)
        due = t_ns
        delay = sum(round(float(ev.params["delay_s"]) * 1e9) for _, ev in active if ev.event == "delay_bytes")
        due += delay
        skews = [ev for _, ev in active if ev.event == "baud_skew"]
        if skews:
            ev = skews[-1]
            baud = int(ev.params.get("baud", DEFAULT_BAUD)) * (1.0 + float(ev.params["percent"]) / 100.0)
            start = max(due, self._last_due) if self._queue else due  # back to back while the line is busy
            due = start + round(len(out) * 10 * 1e9 / baud)
        due = max(due, self._last_due) if self._queue else due
        if delay or skews:
            self._emit("bytes_held", t_ns, {"offset": self._offset - len(data), "length": len(data),
                                            "due_ns": due, "telemetry": self.telemetry})
        held = _Held(due, out, self.telemetry, bool(flipped))
        if due > t_ns or self._queue:
            self._queue.append(held)
            self._last_due = due
            if held.telemetry:
                self.step.held += 1
        else:
            self._send(held, count_held=False)
        return len(data)

    def _send(self, held: _Held, count_held: bool = True) -> None:
        data = held.data
        while data:  # the session's writes are whole; a transport that takes part gets the rest now
            n = self.inner.write(data)
            if n <= 0:
                break
            data = data[n:]
        if held.telemetry:
            if count_held:
                self.step.held -= 1
            if held.damaged:
                self.step.damaged += 1
            else:
                self.step.intact += 1

    def pump(self, t_ns: int) -> None:
        """Hand the transport every held write due at or before ``t_ns`` (in order)."""
        while self._queue and self._queue[0].due_ns <= t_ns:
            self._send(self._queue.popleft())

    def next_due_ns(self) -> int | None:
        return self._queue[0].due_ns if self._queue else None

    def take_step(self) -> LinkStep:
        """The telemetry accounting since the last call (held writes carry over)."""
        step, self.step = self.step, LinkStep(held=max(self.step.held, 0))
        return step

    @property
    def device_path(self) -> str:
        return getattr(self.inner, "device_path", self.inner.description)


def fault_links(scenario, links: dict[str, Link], clock: Callable[[], int],
                listeners: list[EventListener] | None = None) -> dict[str, Link]:
    """``links`` with a :class:`FaultLink` around every link a byte-fault event names."""
    out = dict(links)
    for name in links:
        events = [(k, ev) for k, ev in enumerate(scenario.timeline)
                  if ev.event in LINK_EVENTS and ev.params.get("link") == name]
        if events:
            out[name] = FaultLink(links[name], events, scenario.seed, clock, listeners)
    return out


def obc_schedule(scenario, epoch_unix_us: int) -> list[dict]:
    """The reference flight computer's target schedule from the ``attitude_command`` events."""
    out = []
    for ev in scenario.timeline:
        if ev.event != "attitude_command":
            continue
        out.append({"unix_us": epoch_unix_us + round(ev.t_s * 1e6),
                    "target_xyzw": [float(v) for v in ev.params["target_xyzw"]],
                    "mode": ev.params.get("controller", "slew")})
    return out


def camera_from_scenario(device, scenario) -> None:
    """Set a Sagitta device's Camera parameter to the scenario's exposure and interval.

    Done through the device's own command interface (a SetParameter frame fed to ``receive``,
    the reply discarded), as a unit configured for the mission would start. Other devices
    (ST-16) have no such parameter and are left alone.
    """
    import dataclasses

    from protocol import sagitta
    from protocol.sagitta_device import SagittaDevice
    from protocol.sagitta_params import Camera

    if not isinstance(device, SagittaDevice):  # (each head's device: the heads share one frame clock)
        return

    cam = device.config.parameters[[type(p) for p in device.config.parameters].index(Camera)]
    cam = dataclasses.replace(cam, exposure_s=scenario.tracker.exposure_s, interval_s=scenario.tracker.interval_s)
    device.receive(sagitta.encode_set_parameter(cam, address=device.address), 0)
