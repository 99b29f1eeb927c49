"""Pacing: when simulated events happen on the wall clock. Two pacers, one interface.

:class:`RealTimePacer` maps scenario time to wall time from **one absolute start**
(``wall = wall_start + (t_ns - t_start_ns)``); it never sleeps a relative ``dt``, so errors do
not accumulate. While waiting it hands the time to a ``service(timeout_s)`` callback (which
answers the flight computer's bytes) and spins only the last fraction of a millisecond. Each
wait records the *lateness* of the event against its deadline; an event whose preparation
already finished after its deadline is an **overrun**.

:class:`LockstepPacer` never waits for the wall clock: simulation time advances as fast as the
work allows. After each frame it waits (with a timeout) for the flight computer's per-step
reply, so the run is deterministic whatever the machine load: see
:meth:`LockstepPacer.wait_for_reply`.

:class:`BytePacer` optionally releases a frame's bytes at the configured baud rate
(10 bits per byte for 8N1), again from an absolute schedule.
"""

from __future__ import annotations

import abc
import logging
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .cpu_isolation import CpuIsolation
from .errors import LockstepTimeoutError

__all__ = ["BytePacer", "LockstepPacer", "Pacer", "PacingSummary", "RealTimePacer"]

log = logging.getLogger("firmware_bridge")

Service = Callable[[float], None]

_HIST_EDGES_US = (0, 50, 100, 200, 500, 1000, 2000, 5000, 10000, 50000)


@dataclass
class PacingSummary:
    """What the run summary reports about timing."""

    mode: str
    events: int = 0
    overruns: int = 0
    lateness_median_us: float = 0.0
    lateness_p99_us: float = 0.0
    lateness_max_us: float = 0.0
    histogram_us: dict[str, int] = field(default_factory=dict)
    wall_s: float = 0.0
    sim_s: float = 0.0
    reply_timeouts: int = 0
    skipped: int = 0
    clock_lag_max_us: float = 0.0
    cpu_isolation: str = ""

    @property
    def real_time_factor(self) -> float:
        return self.sim_s / self.wall_s if self.wall_s > 0 else float("inf")

    def lines(self) -> list[str]:
        out = [f"pacing {self.mode}: {self.events} events, {self.sim_s:.1f} s simulated in {self.wall_s:.2f} s "
               f"wall ({self.real_time_factor:.1f}x real time), overruns {self.overruns}"]
        if self.mode == "realtime":
            out.append(f"  emission lateness: median {self.lateness_median_us:.0f} us, p99 "
                       f"{self.lateness_p99_us:.0f} us, max {self.lateness_max_us:.0f} us")
            out.append("  histogram (us): " + ", ".join(f"{k}: {v}" for k, v in self.histogram_us.items()))
            out.append(f"  frames skipped (processor busy when the next exposure ended): {self.skipped}; "
                       f"clock lag max {self.clock_lag_max_us / 1e3:.1f} ms")
            if self.cpu_isolation:
                out.append(f"  {self.cpu_isolation}")
        return out


class Pacer(abc.ABC):
    """When to run an event of scenario time ``t_ns``."""

    mode = ""

    def __init__(self) -> None:
        self._wall0 = 0
        self._started = False
        self._sim0 = 0
        self._sim_last = 0
        self.lateness_ns: list[int] = []
        self.overruns = 0
        self.reply_timeouts = 0
        self.skipped = 0
        self.clock_lag_max_ns = 0

    def start(self, t_start_ns: int = 0) -> None:
        """Fix the origin: scenario time ``t_start_ns`` is now."""
        self._wall0 = time.perf_counter_ns()
        self._sim0 = self._sim_last = t_start_ns
        self._started = True

    def origin_ns(self) -> tuple[int, int]:
        """(``perf_counter_ns`` at the start, scenario time then): the origin :meth:`start` fixed."""
        return self._wall0, self._sim0

    def stop(self) -> None:  # noqa: B027 - optional hook, a no-op unless a pacer overrides it
        """End of the run (restores anything ``start`` changed)."""

    @abc.abstractmethod
    def wait_until(self, t_ns: int, service: Service, *, output: bool = True) -> None:
        """Return when the event at ``t_ns`` is due, calling ``service`` while waiting.

        ``output``: the event emits something (its lateness and overruns are counted); otherwise
        only how late the loop reached it counts (the clock lag).
        """

    def sim_now_ns(self) -> int:
        """Scenario time that corresponds to now (for stamping received bytes)."""
        return self._sim_last

    def summary(self) -> PacingSummary:
        lat = np.asarray(self.lateness_ns, dtype=float) / 1e3
        hist: dict[str, int] = {}
        if lat.size:
            counts, _ = np.histogram(lat, bins=[*_HIST_EDGES_US, np.inf])
            labels = [f"{a}-{b}" for a, b in zip(_HIST_EDGES_US[:-1], _HIST_EDGES_US[1:], strict=True)]
            labels.append(f">{_HIST_EDGES_US[-1]}")
            hist = {k: int(c) for k, c in zip(labels, counts, strict=True)}
        return PacingSummary(
            mode=self.mode, events=len(self.lateness_ns), overruns=self.overruns,
            lateness_median_us=float(np.median(lat)) if lat.size else 0.0,
            lateness_p99_us=float(np.percentile(lat, 99)) if lat.size else 0.0,
            lateness_max_us=float(lat.max()) if lat.size else 0.0,
            histogram_us=hist, wall_s=(time.perf_counter_ns() - self._wall0) / 1e9,
            sim_s=(self._sim_last - self._sim0) / 1e9, reply_timeouts=self.reply_timeouts,
            skipped=self.skipped, clock_lag_max_us=self.clock_lag_max_ns / 1e3,
        )


class RealTimePacer(Pacer):
    """Absolute-deadline real-time pacing; ``spin_s`` is the busy-wait tail before a deadline."""

    mode = "realtime"

    def __init__(self, spin_s: float = 0.0004, overrun_threshold_s: float = 0.0,
                 priority: int | None = None, nice: int | None = None,
                 isolate: bool | CpuIsolation = False) -> None:
        super().__init__()
        if not 0 <= spin_s <= 0.01:
            raise ValueError(f"spin_s must be in [0, 0.01] s, got {spin_s}")
        if priority is not None and not 1 <= priority <= 99:
            raise ValueError(f"priority must be None or a SCHED_FIFO priority 1..99, got {priority}")
        if nice is not None and not -20 <= nice <= 19:
            raise ValueError(f"nice must be None or a nice value -20..19, got {nice}")
        self.spin_ns = int(spin_s * 1e9)
        self.overrun_threshold_ns = int(overrun_threshold_s * 1e9)
        self.priority = priority
        self.nice = nice
        self.priority_granted = False
        self._saved_policy: dict[int, tuple[int, os.sched_param]] = {}
        self._saved_nice: dict[int, int] = {}
        self.isolate = isolate
        self.isolation: CpuIsolation | None = None

    def start(self, t_start_ns: int = 0) -> None:
        """Fix the origin and ask the OS for the scheduling of the run's threads (refused -> one log
        line, normal policy).

        ``priority`` alone: SCHED_FIFO for every thread of the process that runs the normal policy
        (the frame thread, the noise worker): a worker holding the interpreter lock while preempted
        by other programs would otherwise hold up the real-time threads waiting for it.

        ``nice`` alone: those threads stay in the normal policy with a larger share of the CPU
        (``setpriority``, per thread on Linux). Real-time threads that compute for tens of
        milliseconds starve the kernel's own normal-policy workers while they run, and one of them
        carries every byte of a pty from one side to the other (``bench/pty_latency.py``): two
        SCHED_FIFO threads busy on both cores delay the flight computer's bytes by up to a frame's
        processing time (issue 16).

        Both: SCHED_FIFO for the calling thread (the frame thread) only, ``nice`` for the others,
        so at most one core is held by a computing real-time thread (measured no better than
        ``priority`` alone: the kernel worker is woken on the real-time thread's core).

        The session uses ``priority`` alone; in the normal policy the frame thread, preempted by
        other programs while it holds the interpreter lock, holds up the I/O thread instead
        (BENCHMARKS.md, issue 16).

        ``isolate`` (with ``priority``, once SCHED_FIFO is granted): the threads made real time are
        pinned to one CPU and the kernel's unbound workers (the pty's) moved to the others for the
        run (:class:`~firmware_bridge.cpu_isolation.CpuIsolation`, all or nothing), so the frame
        thread no longer starves the worker that carries the flight computer's bytes (a
        ``CpuIsolation`` given: that one, e.g. with a mask file of a test's own)."""
        if (self.priority is not None or self.nice is not None) and hasattr(os, "sched_setscheduler"):
            self._set_policies()
        super().start(t_start_ns)

    def _set_policies(self) -> None:
        caller = threading.get_native_id()
        try:
            for tid in _thread_ids():
                if os.sched_getscheduler(tid) != os.SCHED_OTHER:
                    continue  # already real time (the device I/O thread): keep its priority
                fifo = self.priority is not None and (self.nice is None or tid == caller)
                if fifo:
                    saved = (os.sched_getscheduler(tid), os.sched_getparam(tid))
                    os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(self.priority))
                    self._saved_policy[tid] = saved
                elif self.nice is not None and os.getpriority(os.PRIO_PROCESS, tid) > self.nice:
                    self._saved_nice[tid] = os.getpriority(os.PRIO_PROCESS, tid)
                    os.setpriority(os.PRIO_PROCESS, tid, self.nice)
            self.priority_granted = self.priority is not None or self.nice is not None
            if self.isolate and self._saved_policy:
                self.isolation = self.isolate if isinstance(self.isolate, CpuIsolation) else CpuIsolation()
                self.isolation.apply(list(self._saved_policy))
        except (PermissionError, OSError) as exc:
            log.warning("real-time priority %s / nice %s refused (%s); pacing with the normal scheduler",
                        self.priority, self.nice, exc)

    def summary(self) -> PacingSummary:
        out = super().summary()
        if self.isolation is not None:
            out.cpu_isolation = self.isolation.report.line()
        return out

    def stop(self) -> None:
        if self.isolation is not None:
            self.isolation.restore()
        for tid, (policy, param) in self._saved_policy.items():
            try:
                os.sched_setscheduler(tid, policy, param)
            except OSError:  # the thread has ended
                pass
        self._saved_policy = {}
        for tid, value in self._saved_nice.items():
            try:
                os.setpriority(os.PRIO_PROCESS, tid, value)
            except OSError:  # the thread has ended
                pass
        self._saved_nice = {}

    def deadline_ns(self, t_ns: int) -> int:
        """``perf_counter_ns`` value at which scenario time ``t_ns`` happens."""
        return self._wall0 + (t_ns - self._sim0)

    def sim_now_ns(self) -> int:
        if not self._started:  # not started yet (the device I/O thread may serve before): the clock stands
            return self._sim_last
        return self._sim0 + (time.perf_counter_ns() - self._wall0)

    def wait_until(self, t_ns: int, service: Service, *, output: bool = True) -> None:
        deadline = self.deadline_ns(t_ns)
        behind = time.perf_counter_ns() - deadline
        self.clock_lag_max_ns = max(self.clock_lag_max_ns, behind)
        if output and behind > self.overrun_threshold_ns:
            self.overruns += 1
        while True:
            remaining = deadline - time.perf_counter_ns()
            if remaining <= self.spin_ns:
                break
            service(min(remaining - self.spin_ns, 20_000_000) / 1e9)
        while time.perf_counter_ns() < deadline:
            pass
        if output:
            self.lateness_ns.append(time.perf_counter_ns() - deadline)
        self._sim_last = max(self._sim_last, t_ns)

    def wait_for_reply(self, done: Callable[[], bool], service: Service, frame: int, what: str) -> bool:
        """Real time never waits for the flight computer: only report whether it answered."""
        return done()


def _thread_ids() -> list[int]:
    """The process's thread ids (Linux), the calling thread (0) elsewhere."""
    try:
        return sorted(int(t) for t in os.listdir("/proc/self/task"))
    except OSError:
        return [0]


class LockstepPacer(Pacer):
    """As fast as possible; each step waits for the flight computer's reply (``timeout_s``)."""

    mode = "lockstep"

    def __init__(self, timeout_s: float = 5.0) -> None:
        super().__init__()
        if not 0 < timeout_s <= 3600:
            raise ValueError(f"timeout_s must be in (0, 3600] s, got {timeout_s}")
        self.timeout_s = timeout_s

    def wait_until(self, t_ns: int, service: Service, *, output: bool = True) -> None:
        service(0.0)
        self._sim_last = max(self._sim_last, t_ns)

    def wait_for_reply(self, done: Callable[[], bool], service: Service, frame: int, what: str) -> bool:
        """Service the links until ``done()``; raise :class:`LockstepTimeoutError` after ``timeout_s``."""
        deadline = time.monotonic() + self.timeout_s
        while not done():
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                self.reply_timeouts += 1
                raise LockstepTimeoutError(
                    f"lockstep frame {frame}: the flight computer sent no {what} within {self.timeout_s} s; "
                    "is it running and connected? (raise flight_computer.reply_timeout_s if it is slow)",
                    link=None, frame=frame, waited_s=self.timeout_s)
            service(min(remaining, 0.05))
        return True


class BytePacer:
    """Releases queued bytes at ``baud`` (``bits_per_byte`` per byte) from an absolute schedule.

    A byte is handed to ``write`` when its last bit is due (as a UART's receiver would have it):
    byte ``i`` of a burst that started at ``t0`` at ``t0 + (i + 1) * byte_ns``. A burst starts when
    bytes are sent to an idle wire. ``capacity`` bounds the queue (a driver's transmit buffer):
    :meth:`send` refuses a write that does not fit, whole. ``clock`` is a ``perf_counter_ns``-like
    callable (injectable for tests).
    """

    def __init__(self, write: Callable[[bytes], int], baud: int, bits_per_byte: int = 10, *,
                 capacity: int | None = None, clock: Callable[[], int] = time.perf_counter_ns) -> None:
        if not 50 <= baud <= 10_000_000:
            raise ValueError(f"baud must be 50..10000000, got {baud}")
        if capacity is not None and capacity < 1:
            raise ValueError(f"capacity must be None or >= 1 byte, got {capacity}")
        self._write = write
        self._clock = clock
        self.capacity = capacity
        self.byte_ns = bits_per_byte * 1_000_000_000 // baud
        self._queue = bytearray()
        self._t0 = 0
        self._released = 0

    def send(self, data: bytes) -> bool:
        """Queue ``data``; False (nothing queued) if it does not fit in ``capacity``."""
        if self.capacity is not None and len(self._queue) + len(data) > self.capacity:
            return False
        if not self._queue:
            self._t0 = self._clock()
            self._released = 0
        self._queue += data
        return True

    @property
    def pending(self) -> int:
        return len(self._queue)

    def busy_until_ns(self) -> int:
        """Clock value at which the last queued byte will have left (now if the wire is idle)."""
        if not self._queue:
            return self._clock()
        return self._t0 + (self._released + len(self._queue)) * self.byte_ns

    def pump(self) -> int:
        """Write every byte whose time has come; return how many."""
        if not self._queue:
            return 0
        due = min((self._clock() - self._t0) // self.byte_ns - self._released, len(self._queue))
        if due <= 0:
            return 0
        chunk = bytes(self._queue[:due])
        del self._queue[:due]
        self._write(chunk)
        self._released += len(chunk)
        return len(chunk)

    def next_due_ns(self, chunk_ns: int = 0) -> int | None:
        """When :meth:`pump` should next run: the end of the next ``chunk_ns`` of bytes, or of the
        queue if sooner (a reader acts on whole frames: the last byte is released on time)."""
        if not self._queue:
            return None
        n = min(max(1, chunk_ns // self.byte_ns), len(self._queue))
        return self._t0 + (self._released + n) * self.byte_ns

    def next_due_s(self) -> float:
        due = self.next_due_ns()
        if due is None:
            return float("inf")
        return max(0.0, (due - self._clock()) / 1e9)
