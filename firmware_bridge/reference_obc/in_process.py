"""The reference flight computer in the emulator's own process, as the lockstep counterpart.

``stemu run`` starts the reference OBC (:mod:`firmware_bridge.reference_obc.obc`) as a separate
process on ptys; a Monte Carlo campaign runs hundreds of closed loops and wants neither a
process nor a wall clock per run. This module runs the *same* flight computer — its
:class:`~firmware_bridge.reference_obc.obc.FlightComputer` (filter, controller, schedule,
recovery) and its drivers, reading and writing real Sagitta and NSP bytes — on the far ends of
``mem://`` links, in the emulator's thread, taking its turn when the lockstep loop waits for it.

How a turn works. :class:`InProcessPacer` is a :class:`~firmware_bridge.pacing.LockstepPacer`
whose wait for the flight computer's reply *is* the flight computer's turn
(:meth:`InProcessObc.turn`): it starts up on the first step, then runs one control cycle per
Solution telemetry received (wheel speed reads, filter, controller, one torque WRITE FILE per
wheel). A driver waiting for a reply (a wheel's speed, the tracker's ACK) does not wait on the
wall clock: its port (:class:`LinkPort`) lets the emulator service the links once
(``ClosedLoop.service``), which answers at the step's service time, exactly as the emulator
answers the separate process meanwhile. Everything happens at the same simulation times as with
the separate process, so a run's bytes and truth are the same (``tests/firmware_bridge/
test_in_process_obc.py`` checks it against the process over ptys), and a run is a pure function
of its scenario: no wall clock, no scheduler, no thread.

Silence. The separate process decides that the tracker went quiet after ``recover_after_s`` of
wall time without a Solution (and gives up after ``solution_timeout_s``). In lockstep the
emulator does not move while it waits for the flight computer, so "the loop waits and no
Solution came" is where the process would, after its wall-clock wait, check the tracker's
Version (and boot it again if it is in its bootloader): the in-process flight computer does
that check at once. When the loop does not wait for it (a step whose telemetry was dropped,
damaged or held), the two timeouts count simulation time. A step that the flight computer
cannot complete raises :class:`~firmware_bridge.errors.LockstepTimeoutError` at once, instead
of after the pacer's wall-clock timeout.
"""

from __future__ import annotations

import contextlib
import io
import sys
from collections.abc import Callable

from firmware_bridge.errors import LockstepTimeoutError
from firmware_bridge.link import Link
from firmware_bridge.pacing import LockstepPacer

from . import wire
from .drivers import NspBus, NspWheel, SagittaClient
from .obc import DEFAULT_CONFIG, FlightComputer
from .stim210_client import Stim210Client

__all__ = ["InProcessObc", "InProcessPacer", "LinkPort"]


class LinkPort:
    """The few pyserial calls the drivers make, on the flight computer's end of a link.

    Reads never wait: when nothing is buffered, ``pump()`` lets the emulator service the links
    once (it answers what it was sent), and what arrived is returned, possibly nothing.
    """

    def __init__(self, link: Link, pump: Callable[[], None]) -> None:
        self.link = link
        self.pump = pump
        self._buffer = bytearray()

    def _fill(self) -> None:
        while True:
            data = self.link.read(65536, timeout=0)
            if not data:
                return
            self._buffer += data

    @property
    def in_waiting(self) -> int:
        self._fill()
        return len(self._buffer)

    def read(self, size: int = 1) -> bytes:
        if not self._buffer:
            self._fill()
        if not self._buffer:
            self.pump()
            self._fill()
        out = bytes(self._buffer[:size])
        del self._buffer[:size]
        return out

    def write(self, data: bytes) -> int:
        return self.link.write(data)

    def close(self) -> None:
        self.link.close()


class _Client(SagittaClient):
    """The tracker driver, waiting for one emulator service instead of a wall-clock deadline."""

    def wait_for(self, predicate, timeout_s: float):
        for attempt in range(2):
            for msg in list(self.pending):
                if predicate(msg):
                    self.pending.remove(msg)
                    return msg
            if attempt == 0:
                self._pump()
        return None


class _Bus(NspBus):
    """The NSP bus driver, waiting for one emulator service instead of a wall-clock deadline."""

    def transact(self, frame: bytes, address: int, timeout_s: float) -> wire.NspFrame | None:
        self.port.write(frame)
        data = self.port.read(1)
        if not data:
            return None
        found = None
        for msg in self.reader.feed(data + self.port.read(self.port.in_waiting)):
            if found is None and msg.src == address and msg.dst == self.HOST:
                found = msg
        return found


class InProcessObc:
    """The reference flight computer on the far ends of in-process links.

    ``tracker`` is the flight computer's end of the tracker link (or a list, one per head, head 0
    first, with ``"heads"`` in the config); ``wheel_links`` one end per
    wheel address (the same link repeated for a multi-drop bus, as ``--wheels`` is given to the
    process); ``gyro`` its end of a STIM210 link (``--gyro``: it flies the gyro-stellar MEKF);
    ``config`` overrides :data:`~firmware_bridge.reference_obc.obc.DEFAULT_CONFIG`.
    The flight computer's console lines go to ``stderr`` (default: discarded).

    With a gyro, the cycle never waits for a datagram (``gyro_wait_s = 0``): the emulator wrote
    the step's datagrams before its Solution, and a ``mem://`` link holds them at once.
    """

    def __init__(self, tracker: Link | list[Link], wheel_links: list[Link], config: dict | None = None, *,
                 stderr: io.TextIOBase | None = None, gyro: Link | None = None) -> None:
        cfg = {**DEFAULT_CONFIG, **(config or {})}
        if gyro is not None:
            cfg["gyro"] = {**(cfg.get("gyro") or {}), "gyro_wait_s": 0.0}
        self.cfg = cfg
        self._service: Callable[[float], None] | None = None
        self._outer_stderr = sys.stderr
        addresses = cfg["wheel_addresses"]
        if len(wheel_links) == 1:
            wheel_links = wheel_links * len(addresses)
        if len(wheel_links) != len(addresses):
            raise ValueError(f"{len(wheel_links)} wheel links for {len(addresses)} wheel addresses")
        buses: dict[int, _Bus] = {}
        for link in wheel_links:
            buses.setdefault(id(link), _Bus(LinkPort(link, self._pump)))
        wheels = [NspWheel(buses[id(link)], a, cfg["wheel_profile"])
                  for link, a in zip(wheel_links, addresses, strict=True)]
        heads = [tracker] if isinstance(tracker, Link) else list(tracker)  # one far end per head, head 0 first
        client = None if gyro is None else Stim210Client(LinkPort(gyro, self._pump))
        self.fc = FlightComputer(_Client(LinkPort(heads[0], self._pump)), wheels, cfg, client,
                                 more_heads=[_Client(LinkPort(link, self._pump)) for link in heads[1:]])
        self.started = False
        self.stopped = False
        self._stderr = stderr if stderr is not None else io.StringIO()
        self._discard = stderr is None
        self._last_solution_ns = 0
        self._last_check_ns = 0

    @property
    def target_body_from_icrf(self):
        """The flight computer's current target (3x3 ``body_from_icrf``), or None (detumbling)."""
        return self.fc.target

    def _pump(self) -> None:
        if self._service is not None:
            with contextlib.redirect_stderr(self._outer_stderr):  # the emulator's own lines stay visible
                self._service(0.0)

    def turn(self, service: Callable[[float], None], t_ns: int, waiting: bool) -> None:
        """Everything the flight computer does on this step, at service time ``t_ns``.

        ``service`` services the emulator's side of the links; ``waiting``: the loop waits for
        this step's reply (the lockstep "done" signal).
        """
        if self.stopped:
            return
        self._service = service
        self._outer_stderr = sys.stderr
        try:
            with contextlib.redirect_stderr(self._stderr):
                self._turn(t_ns, waiting)
        finally:
            self._service = None
            if self._discard:
                self._stderr.seek(0)
                self._stderr.truncate()

    def _turn(self, t_ns: int, waiting: bool) -> None:
        fc = self.fc
        if not self.started:
            self.started = True
            fc.start()
            self._last_solution_ns = self._last_check_ns = t_ns
            return
        cycled = False
        while (got := fc.tracker.next_solution(0.0)) is not None:
            solution, unix_us, _ = got
            others = fc.other_solutions(unix_us)
            fc.cycle(solution, unix_us, [w.speed() for w in fc.wheels], others)
            cycled = True
        if cycled:
            self._last_solution_ns = self._last_check_ns = t_ns
            return
        silent_s = (t_ns - self._last_solution_ns) / 1e9
        recover_s = min(float(self.cfg.get("recover_after_s") or self.cfg["solution_timeout_s"]),
                        self.cfg["solution_timeout_s"])
        if waiting or (t_ns - self._last_check_ns) / 1e9 >= recover_s:
            self._last_check_ns = t_ns
            if fc.recover():
                self._last_solution_ns = t_ns
                return
        if silent_s >= self.cfg["solution_timeout_s"]:
            self.stopped = True  # the process gives up and exits


class InProcessPacer(LockstepPacer):
    """Lockstep pacing whose wait for the reply is the in-process flight computer's turn."""

    def __init__(self, obc: InProcessObc, timeout_s: float = 5.0) -> None:
        super().__init__(timeout_s)
        self.obc = obc

    def wait_for_reply(self, done: Callable[[], bool], service: Callable[[float], None], frame: int,
                       what: str) -> bool:
        waiting = not done()
        self.obc.turn(service, self.sim_now_ns(), waiting)
        service(0.0)
        if not done():
            self.reply_timeouts += 1
            why = "it has stopped" if self.obc.stopped else "it has nothing to answer"
            raise LockstepTimeoutError(
                f"lockstep frame {frame}: the in-process reference flight computer sent no {what} ({why})",
                link=None, frame=frame, waited_s=0.0)
        return True
