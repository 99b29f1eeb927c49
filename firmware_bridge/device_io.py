"""Device I/O beside the frame pipeline (real time): a thread that serves the links.

A real star tracker answers its bus while it processes images. In a real-time session
(``ClosedLoop`` with a ``RealTimePacer``) one :class:`DeviceIO` thread per session waits on every
link at once (``select``) and, as soon as bytes arrive, lets the device endpoints answer them;
it also pumps each :class:`~firmware_bridge.wire.WireLink`'s queue onto its transport at the
wire rate. The frame thread renders and identifies meanwhile, without the lock.

The sans-I/O device state machines, the endpoints, the fault links and the wire queues are
shared between the two threads behind **one lock**, ``ClosedLoop.lock``, which the frame thread
takes only for the telemetry push; the simulated spacecraft (which the wheel endpoints step and
command) and the frame clock are behind ``ClosedLoop.world_lock``, which the frame thread holds
for the dynamics step to each exposure (taken inside ``lock`` when both are needed). A synchronous reply
therefore carries the latest completed solution, as a real unit's does. Only this thread
touches the transports; a write from the frame thread is queued and wakes it through a pipe.

The tracker links on ``pty://`` or ``tcp://`` without timeline faults are not served here but by
the device I/O process (:mod:`firmware_bridge.io_process`), which shares no interpreter lock with
the frame pipeline; this thread then serves the rest (wheels, gyro, fault links, ``mem://``) and
the control socket of that process (its byte events go to the recording listeners here).

Lockstep runs do not use this thread: there everything happens on the frame thread in
simulation time, deterministically.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections.abc import Callable

from .link import Link, wait_readable
from .wire import WireLink

__all__ = ["DeviceIO"]

log = logging.getLogger("firmware_bridge")

IDLE_WAIT_S = 0.02


class _Waker(Link):
    """A pipe whose read end is in the select set: a write from another thread wakes the wait."""

    scheme = "wake"

    def __init__(self) -> None:
        super().__init__("wake://", "wake")
        self._r, self._w = os.pipe()
        os.set_blocking(self._r, False)
        os.set_blocking(self._w, False)

    @classmethod
    def from_url(cls, *args):  # pragma: no cover - never opened by URL
        raise NotImplementedError

    def wake(self) -> None:
        try:
            os.write(self._w, b"\0")
        except (BlockingIOError, OSError):  # already awake (pipe full) or closing
            pass

    def fileno(self) -> int | None:
        return None if self._closed else self._r

    def drain(self) -> None:
        try:
            while os.read(self._r, 4096):
                pass
        except (BlockingIOError, OSError):
            pass

    def _read_some(self, size: int, timeout_s: float) -> bytes:  # pragma: no cover - drained directly
        return b""

    def _write_some(self, data: bytes) -> int:  # pragma: no cover
        return 0

    def _close(self) -> None:
        os.close(self._r)
        os.close(self._w)


class DeviceIO:
    """Serves ``links`` on a thread: ``serve(ready_links)`` under ``lock`` whenever bytes arrive.

    ``wires`` are the :class:`WireLink` queues to pump; ``next_due_ns()`` (optional, called under
    the lock) is a further ``perf_counter_ns`` time to serve at (held fault-link writes).
    """

    def __init__(self, links: list[Link], wires: list[WireLink], lock: threading.Lock,
                 serve: Callable[[list[Link]], None], next_due_ns: Callable[[], int | None] | None = None,
                 on_error: Callable[[BaseException], None] | None = None, priority: int | None = None) -> None:
        if priority is not None and not 1 <= priority <= 99:
            raise ValueError(f"priority must be None or a SCHED_FIFO priority 1..99, got {priority}")
        self.priority = priority
        self.priority_granted = False
        self.links = links
        self.wires = wires
        self.lock = lock
        self._serve = serve
        self._next_due = next_due_ns
        self._on_error = on_error
        self._waker = _Waker()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="stemu-device-io", daemon=True)
        for wire in wires:
            wire.on_queued = self._wake_from_elsewhere
        self.wakeups = 0
        self.error: BaseException | None = None

    def start(self) -> DeviceIO:
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the thread (after one last pump), wait for it, release the pipe (idempotent)."""
        self._stop.set()
        self._waker.wake()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(5.0)
        for wire in self.wires:
            wire.on_queued = None
        if not self._waker.closed:
            self._waker.close()

    def _wake_from_elsewhere(self) -> None:
        """A write queued by another thread wakes this one; its own replies need no wake-up (it
        pumps right after serving), and each system call here hands the interpreter lock to the
        frame thread, to be waited for again."""
        if threading.current_thread() is not self._thread:
            self._waker.wake()

    def _timeout_s(self) -> float:
        dues = [d for d in (w.next_due_ns() for w in self.wires) if d is not None]
        if self._next_due is not None:
            d = self._next_due()
            if d is not None:
                dues.append(d)
        if not dues:
            return IDLE_WAIT_S
        return min(IDLE_WAIT_S, max(0.0, (min(dues) - time.perf_counter_ns()) / 1e9))

    def _raise_priority(self) -> None:
        """SCHED_FIFO for this thread only (Linux schedules threads): on a loaded machine a woken
        I/O thread then runs at once instead of waiting for a time slice. Refused: normal policy."""
        if self.priority is None or not hasattr(os, "sched_setscheduler"):
            return
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.priority))
            self.priority_granted = True
        except (PermissionError, OSError) as exc:
            log.info("device I/O thread: real-time priority %d refused (%s); normal scheduler", self.priority, exc)

    def _run(self) -> None:
        watched = [*self.links, self._waker]
        self._raise_priority()
        try:
            while not self._stop.is_set():
                with self.lock:
                    timeout = self._timeout_s()
                ready = wait_readable(watched, timeout) if timeout > 0 else []
                self.wakeups += 1
                if self._waker in ready:
                    self._waker.drain()
                    ready = [link for link in ready if link is not self._waker]
                with self.lock:
                    self._serve(ready)
                    for wire in self.wires:
                        wire.pump()
            with self.lock:
                for wire in self.wires:
                    wire.pump()
        except BaseException as exc:  # noqa: BLE001 - reported to the frame thread, which stops the run
            self.error = exc
            log.error("device I/O thread stopped: %s: %s", type(exc).__name__, exc)
            if self._on_error is not None:
                self._on_error(exc)
