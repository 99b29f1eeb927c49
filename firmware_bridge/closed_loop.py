"""The frame loop with the flight computer in it: simulation + endpoints + pacer.

Per camera frame ``k`` (mid-exposure ``t_k``), with ``exposure`` and the tracker's processing
``latency`` from the scenario:

1. wait until the exposure ends, ``t_k + exposure/2``, answering the flight computer meanwhile;
2. ``Simulation.step_frame()``: dynamics to ``t_k``, render, detect, identify, attitude;
3. wait until the output time ``t_out = t_k + exposure/2 + latency``, then push the tracker's
   telemetry (a real-time *overrun* is step 2 finishing after ``t_out``);
4. advance the dynamics to ``t_out``: wheel commands that answer this frame act from then on;
5. **lockstep only**: wait, with a timeout, for the flight computer's per-step reply.

The lockstep reply ("done" signal), ``reply="wheels"``: after frame ``k``'s output, the flight
computer sends one WRITE FILE (any mode; a NACKed one counts) to **every** emulated wheel, and
that write to the last wheel is the last thing it sends in its cycle. When every wheel has been
written since the output, step ``k`` is complete and simulation time moves on. Before the
tracker pushes anything (not booted, not subscribed), the same rule marks the flight
computer's start-up as finished. ``reply="tracker"``: one well-formed tracker command per step
(a polling reader). ``reply="none"``: no waiting (an open-loop reader).
Because everything the flight computer sends within a step is applied at that step's fixed
simulation time, a lockstep run is deterministic whatever the machine load.

**Service time.** Bytes are read, answered and recorded at the loop's service time
(:meth:`ClosedLoop.now_ns`): in lockstep the output time ``t_out`` of the current step, from its
telemetry push on (before that, the previous step's; before the first push, 0); in real time the
pacer's simulation clock. Spies, fault links and replay links all use it.

**Timeline faults** (``firmware_bridge.timeline``): bytes a :class:`FaultLink` holds back are
released at each service; in lockstep the loop adds a service point at each release time up to
the next frame, so a delayed frame reaches the flight computer at its simulation time. A step
waits for the reply only if intact telemetry went out during it, or if nothing was sent
because nothing was due (start-up, a tracker in its bootloader after a ``tracker_reboot``); a
step whose telemetry was dropped (``frame_drop``), corrupted or is still held does not wait,
since a flight computer that never got a solution has nothing to answer. A ``tracker_reboot``
power-cycles the device (``device_factory``).
"""

from __future__ import annotations

import gc
import logging
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from emulator.frames import nanoseconds

from .device_io import DeviceIO
from .endpoints import TrackerEndpoint, WheelEndpoint
from .errors import BridgeError, LockstepTimeoutError
from .io_process import START_TIMEOUT_S, IOProcess
from .link import Link, innermost, wait_readable
from .pacing import LockstepPacer, Pacer, PacingSummary
from .stop import StopRequest, StopRequestedError
from .timeline import FaultLink, LinkStep
from .wire import WireLink

__all__ = ["ClosedLoop", "LoopSummary"]

log = logging.getLogger("firmware_bridge")

REPLIES = ("wheels", "tracker", "none")

SWITCH_INTERVAL_S = 0.0002
"""The interpreter's switch interval while a real-time loop runs (``ClosedLoop(switch_interval_s=)``
overrides it): how long the device I/O thread, back from a system call, waits before the frame
thread must hand it the interpreter lock. It pays that wait at every system call of a reply
(read, poll, write): 0.2 ms against 0.5 ms took the replies' p99 beyond the wire over TCP from
4.9-5.1 to 3.3-3.7 ms (0.1 ms: 3.0-3.1, at some cost in frame time; BENCHMARKS.md, issue 16)."""


@dataclass
class LoopSummary:
    frames: int = 0
    valid: int = 0
    frames_pushed: int = 0
    pacing: PacingSummary | None = None
    link_stats: dict[str, dict[str, int]] = field(default_factory=dict)
    wheel_clipped: int = 0
    timed_out: str | None = None
    dropped: int = 0
    corrupted_writes: int = 0
    reboots: int = 0
    skipped: int = 0
    replies_dropped: int = 0
    stopped: str | None = None
    stopped_signum: int | None = None

    def lines(self) -> list[str]:
        out = [f"frames {self.frames}, valid {self.valid}, telemetry frames pushed {self.frames_pushed}"]
        if self.pacing is not None:
            out += self.pacing.lines()
        for name, st in self.link_stats.items():
            line = (f"link {name}: in {st['bytes_in']} B, out {st['bytes_out']} B, dropped "
                    f"{st['bytes_dropped']} B, unplugged {st['disconnects']}x")
            if st.get("writes_dropped") or st.get("bytes_ignored"):
                line += (f"; flood: {st.get('writes_dropped', 0)} writes refused (wire busy), "
                         f"{st.get('bytes_ignored', 0)} B in beyond the wire rate ignored")
            out.append(line)
        if self.replies_dropped:
            out.append(f"tracker requests not answered (wire still busy with earlier replies): {self.replies_dropped}")
        if self.wheel_clipped:
            out.append(f"wheel commands clipped at the wheel limits: {self.wheel_clipped}")
        if self.dropped or self.corrupted_writes or self.reboots:
            out.append(f"timeline faults: {self.dropped} frames dropped, {self.corrupted_writes} writes corrupted, "
                       f"{self.reboots} tracker power cycles")
        if self.timed_out:
            out.append(f"stopped: {self.timed_out}")
        if self.stopped:
            out.append(f"stopped by {self.stopped} after {self.frames} frames")
        return out


class ClosedLoop:
    """Runs a :class:`emulator.sim.loop.Simulation` against the flight computer's links."""

    def __init__(self, simulation, tracker: TrackerEndpoint | None, wheels: list[WheelEndpoint], pacer: Pacer,
                 *, reply: str | None = None, latency_s: float | None = None,
                 on_frame: Callable[[object, int], None] | None = None,
                 first_reply_timeout_s: float = 30.0, device_factory: Callable[[], object] | None = None,
                 on_event: Callable[[str, int, dict], None] | None = None,
                 stop: StopRequest | None = None, switch_interval_s: float | None = None,
                 io_priority: int | None = None, gyros: list | None = None,
                 heads: dict[str, TrackerEndpoint] | None = None, io_process: bool | IOProcess = True) -> None:
        reply = reply or ("wheels" if wheels else "none")
        if reply not in REPLIES:
            raise ValueError(f"reply must be one of {REPLIES}, got {reply!r}")
        if reply == "wheels" and not wheels:
            raise ValueError("reply='wheels' needs at least one wheel link")
        if reply == "tracker" and tracker is None:
            raise ValueError("reply='tracker' needs a tracker link")
        self.sim = simulation
        self.tracker = tracker
        self.wheel_endpoints = wheels
        self.pacer = pacer
        self.reply = reply
        self.latency_ns = nanoseconds(simulation.scenario.tracker.latency_s if latency_s is None else latency_s)
        self.on_frame = on_frame
        self.first_reply_timeout_s = first_reply_timeout_s
        self.gyros = list(gyros or [])  # GyroEndpoint: serviced at every service point, free-running
        # the tracker heads after the first (head name -> endpoint): served like the first, their
        # telemetry pushed with it; head 0 alone sets the frame clock and answers reply="tracker"
        self.heads = dict(heads or {})
        self._links = ([tracker.link] if tracker else []) + [w.link for w in wheels] + [g.link for g in self.gyros]
        self._links += [ep.link for ep in self.heads.values()]
        self._faulty = [link for link in self._links if isinstance(link, FaultLink)]
        self._t_service_ns = 0
        self._limit_ns = 0
        self.device_factory = device_factory
        self.on_event = on_event
        self.stop = stop or StopRequest()
        self.lock = threading.Lock()
        """Guards the devices, endpoints, fault links and wire queues (real time)."""
        self.world_lock = threading.Lock()
        """Guards the spacecraft and the frame clock (taken inside ``lock`` when both are needed,
        never the other way round): the frame thread's dynamics step holds up no tracker reply."""
        self.switch_interval_s = switch_interval_s
        self.io_priority = io_priority
        self._wires = [w for w in (_find_wire(link) for link in self._links) if w is not None]
        self._io: DeviceIO | None = None
        self.io_process = io_process
        """Real time: serve the eligible tracker links (pty/tcp, no timeline faults) from a device
        I/O process of their own (:mod:`firmware_bridge.io_process`); False: all on the thread; an
        :class:`IOProcess` started earlier (the session starts it before the flight computer, so
        it is serving by the time the flight computer talks): that one (``run`` stops it)."""
        self._remote: IOProcess | None = None
        self._camera_seen: tuple = (None, None)

    def now_ns(self) -> int:
        """The service time: when the devices see (and the recordings stamp) the bytes of now."""
        if self.pacer.mode == "lockstep":
            return self._t_service_ns
        return max(self._t_service_ns, self.pacer.sim_now_ns())

    # -- servicing the links -----------------------------------------------------------------
    def _advance_dynamics(self) -> None:
        """Commands arriving now act from the current simulation time (never past the next frame)."""
        sc = self.sim.spacecraft
        t = min(self._t_service_ns if self.pacer.mode == "lockstep" else self.pacer.sim_now_ns(), self._limit_ns)
        if t > sc.t_ns:
            sc.step_to(t)

    def _pump(self, t_ns: int) -> None:
        for link in self._faulty:
            link.pump(t_ns)

    def service(self, timeout_s: float) -> None:
        """Lockstep (and real time without the I/O thread): wait up to ``timeout_s``, answer."""
        if self.stop.is_set():
            raise StopRequestedError(self.stop.reason)
        if self._faulty:
            self._pump(self.now_ns())
            dues = [d for d in (link.next_due_ns() for link in self._faulty) if d is not None]
            if dues and self.pacer.mode != "lockstep":
                timeout_s = max(0.0, min(timeout_s, (min(dues) - self.now_ns()) / 1e9))
        ready = wait_readable(self._links, timeout_s) if timeout_s > 0 else self._links
        self.serve(ready)
        lockstep = self.pacer.mode == "lockstep"
        for gyro in self.gyros:  # lockstep: datagrams go out only before each push (see _frame)
            gyro.service(self.now_ns(), emit=not lockstep)

    def _between_turns(self, timeout_s: float) -> None:
        """Service between the flight computer's lockstep turns: in lockstep with a reply
        handshake, nothing is read then. Bytes the flight computer sends after its turn's last
        write (or before its first turn, at start-up) wait in the OS buffer and are read in its
        next turn, at that turn's service time, whenever they arrived on the wall clock: the
        same inbound bytes get the same service times on any machine, as with the in-process
        flight computer (whose bytes only exist in its turn). Otherwise: :meth:`service`."""
        if self.pacer.mode == "lockstep" and self.reply != "none":
            if self.stop.is_set():
                raise StopRequestedError(self.stop.reason)
            return
        self.service(timeout_s)

    def serve(self, ready: list[Link]) -> None:
        """Answer the links in ``ready`` at the service time (the device I/O thread calls it locked)."""
        if self._faulty and self._io is not None:
            self._pump(self.now_ns())
        t_ns = self.now_ns()
        remote = self._remote
        if remote is not None and remote.control in ready:
            remote.drain()
            if self.tracker is not None and self._camera_changed():
                with self.world_lock:
                    self._sync_camera()
        for link in ready:
            if self.tracker is not None and link is self.tracker.link:
                while self.tracker.service(t_ns):
                    pass
                if self._camera_changed():  # the frame clock only when the flight computer changed it
                    with self.world_lock:
                        self._sync_camera()
            for ep in self.wheel_endpoints:
                if link is ep.link:
                    with self.world_lock:
                        while ep.service(t_ns, prepare=self._advance_dynamics):
                            pass
            for ep in self.heads.values():
                if link is ep.link:
                    while ep.service(t_ns):
                        pass
        if self._io is not None:  # real time: the gyro streams at its own rate, between the frames too
            self._serve_gyros(t_ns)

    def _serve_gyros(self, t_ns: int) -> None:
        for gyro in self.gyros:
            due = gyro.next_due_ns()
            if due is not None and due <= t_ns:
                with self.world_lock:  # sampled at the current simulation time (never past the next frame)
                    self._advance_dynamics()
                    gyro.service(t_ns)
            else:
                gyro.service(t_ns, emit=False)

    def _next_due_ns(self) -> int | None:
        """``perf_counter_ns`` time of the next held fault-link write or gyro datagram (real time,
        under the lock): the device I/O thread wakes for it."""
        dues = [d for d in (link.next_due_ns() for link in self._faulty) if d is not None]
        dues += [d for d in (g.next_due_ns() for g in self.gyros) if d is not None]
        if not dues:
            return None
        return time.perf_counter_ns() + max(0, min(dues) - self.now_ns())

    def _sleep(self, timeout_s: float) -> None:
        """The frame thread's wait in real time (the I/O thread serves the links meanwhile)."""
        if self.stop.wait(timeout_s):
            raise StopRequestedError(self.stop.reason)
        if self._io is not None and self._io.error is not None:
            raise self._io.error
        if self._remote is not None and self._remote.error is not None:
            raise self._remote.error

    def _camera_timing(self) -> tuple:
        """(exposure_s, interval_s) of the tracker device's Camera parameter (None: it has none); from
        the device I/O process's last report while it serves the tracker."""
        if self._remote is not None and self.tracker.name in self._remote.endpoints:
            return self._remote.timing.get(self.tracker.name, self._camera_seen)
        config = getattr(self.tracker.device, "config", None)
        return getattr(config, "exposure_s", None), getattr(config, "interval_s", None)

    def _camera_changed(self) -> bool:
        """Whether the device's Camera parameter differs from the one last applied (cheap, no lock
        of the world: a reply is not held up behind the frame thread's dynamics step)."""
        now = self._camera_timing()
        if now == self._camera_seen:
            return False
        self._camera_seen = now
        return True

    def _sync_camera(self) -> None:
        exposure, interval = self._camera_timing()
        sim = self.sim
        if exposure is None or interval is None:
            return
        # float32 on the wire: compare and apply in whole microseconds (0.1 s is not 100000001 ns)
        if round(exposure * 1e6) != round(sim.exposure_s * 1e6) or round(interval * 1e6) * 1000 != sim.interval_ns:
            try:
                sim.set_tracker_timing(exposure_s=exposure, interval_s=interval, wire_rounded=True)
                log.info("[%s] camera timing set by the flight computer: exposure %.3f s, interval %.3f s",
                         self.tracker.link.name, exposure, interval)
            except ValueError as exc:
                log.warning("[%s] camera timing from the flight computer not applied: %s",
                            self.tracker.link.name, exc)

    def _release_due(self, limit_ns: int) -> None:
        """Lockstep: a service point at each held write's release time up to ``limit_ns``."""
        while self._faulty:
            dues = [d for d in (link.next_due_ns() for link in self._faulty) if d is not None]
            if not dues or min(dues) > limit_ns:
                return
            self._t_service_ns = max(self._t_service_ns, min(dues))
            self._limit_ns = max(self._limit_ns, min(self._t_service_ns, limit_ns))
            self._advance_dynamics()
            self.service(0.0)

    def _power_cycle(self, summary: LoopSummary, t_ns: int) -> None:
        """``tracker_reboot``: a fresh protocol device (bootloader, default parameters)."""
        summary.reboots += 1
        if self.tracker is None or self.device_factory is None:
            return
        self.tracker.replace_device(self.device_factory())
        if self._remote is not None and self.tracker.name in self._remote.endpoints:
            self._remote.replace_device(self.tracker.name, self.tracker.device)
        if self.on_event is not None:
            self.on_event("tracker_power_cycle", t_ns, {"device": type(self.tracker.device).__name__,
                                                        "booted": bool(getattr(self.tracker.device, "booted", True))})
        log.info("[%s] tracker power-cycled at t = %.3f s (timeline): back in its bootloader",
                 self.tracker.link.name, t_ns / 1e9)

    # -- the loop ----------------------------------------------------------------------------
    def _done_marker(self) -> Callable[[], bool]:
        if self.reply == "wheels":
            start = [w.writes for ep in self.wheel_endpoints for w in ep.wheels]
            wheels = [w for ep in self.wheel_endpoints for w in ep.wheels]
            return lambda: all(w.writes > s for w, s in zip(wheels, start, strict=True))
        if self.reply == "tracker":
            start = self.tracker.commands
            return lambda: self.tracker.commands > start
        return lambda: True

    def run(self, n_frames: int | None = None) -> LoopSummary:
        sim = self.sim
        summary = LoopSummary()
        half_exposure = lambda: nanoseconds(sim.exposure_s / 2)  # noqa: E731 - the OBC may change it
        realtime = self.pacer.mode != "lockstep"
        self._remote = self._start_io_process() if realtime else None  # it starts up meanwhile
        # The ~170k long-lived objects (modules, the catalogue, Numba's type system) leave the
        # collector's scans while the loop runs: a full collection over them takes ~30 ms of the
        # frame thread, which overran a real-time frame's 20 ms budget now and then (measured).
        gc.collect()
        gc.freeze()
        self.stop.armed = True
        switch = sys.getswitchinterval()
        if realtime:
            # a request arriving while the frame thread runs Python waits for the interpreter lock
            # at most this long (the default 5 ms would be most of a reply's latency budget)
            sys.setswitchinterval(self.switch_interval_s or SWITCH_INTERVAL_S)
            links, wires = self._links, self._wires
            if self._remote is not None:
                served = {id(ep.link) for ep in self._remote.endpoints.values()}
                links = [link for link in links if id(link) not in served] + [self._remote.control]
                wires = [w for w in wires if id(w) not in {id(_find_wire(ep.link)) for ep in
                                                            self._remote.endpoints.values()}]
            self._io = DeviceIO(links, wires, self.lock, self.serve,
                                self._next_due_ns if self._faulty or self.gyros else None,
                                priority=self.io_priority)
        try:
            if self._io is not None:  # serving the other links (the clock stands until the pacer starts)
                self._io.start()
            if self._remote is not None:
                self._wait_for_io_process()
            self.pacer.start(sim.next_frame_time_ns())
            if self._remote is not None:
                self._remote.set_clock(*self.pacer.origin_ns())
            while not sim.done() and (n_frames is None or summary.frames < n_frames):
                if realtime:
                    self._frame_realtime(summary, half_exposure())
                else:
                    self._frame(summary, half_exposure())
        except LockstepTimeoutError as exc:
            summary.timed_out = str(exc)
            log.error("%s", exc)
        except StopRequestedError:
            summary.stopped, summary.stopped_signum = self.stop.reason, self.stop.signum
            log.warning("stopping: %s after %d frames", self.stop.reason, summary.frames)
        finally:
            if self._io is not None:
                self._io.stop()
                self._io = None
            if self._remote is not None:
                self._remote.stop()
                summary.frames_pushed += self._remote.frames_pushed()
                self._remote = None
            sys.setswitchinterval(switch)
            self.pacer.stop()
            gc.unfreeze()
        if self.tracker is not None:
            summary.replies_dropped = self.tracker.replies_dropped + sum(ep.replies_dropped
                                                                        for ep in self.heads.values())
        summary.pacing = self.pacer.summary()
        summary.link_stats = {link.name: vars(link.stats).copy() for link in self._links}
        summary.wheel_clipped = sum(w.clipped for ep in self.wheel_endpoints for w in ep.wheels)
        return summary

    def _push(self, summary: LoopSummary, result, tracker_fault: FaultLink | None) -> tuple[int, int]:
        """Push the frame's telemetry; return (frames written, their wire time in ns)."""
        pushed = wire_ns = 0
        if self.tracker is not None and result.output is not None:
            if tracker_fault is not None:
                tracker_fault.telemetry = True
            before = self.tracker.link.stats.bytes_out
            try:
                # Stamped with the measurement time (mid-exposure), as the attitude refers to it.
                pushed = self._on_frame(self.tracker, result.output)
            finally:
                if tracker_fault is not None:
                    tracker_fault.telemetry = False
            wire_ns = innermost(self.tracker.link).wire_ns(self.tracker.link.stats.bytes_out - before)
            summary.frames_pushed += pushed
        for part in result.heads[1:]:  # the other heads' telemetry, on their own links (in parallel)
            ep = self.heads.get(part.name)
            if ep is None or part.output is None:
                continue
            before = ep.link.stats.bytes_out
            summary.frames_pushed += self._on_frame(ep, part.output)
            wire_ns = max(wire_ns, innermost(ep.link).wire_ns(ep.link.stats.bytes_out - before))
        if result.output is None:
            summary.dropped += 1
        return pushed, wire_ns

    def _on_frame(self, ep: TrackerEndpoint, output) -> int:
        """Push ``output``'s telemetry on ``ep``: here, or by the device I/O process serving it (which
        counts what it writes; 0 here)."""
        if self._remote is not None and ep.name in self._remote.endpoints:
            self._remote.push(ep.name, output, output.t_ns, self._t_service_ns)
            return 0
        return ep.on_frame(output, output.t_ns)

    def _start_io_process(self) -> IOProcess | None:
        """The device I/O process for the eligible tracker endpoints (None: none, or not wanted)."""
        if isinstance(self.io_process, IOProcess):
            return self.io_process
        if not self.io_process:
            return None
        return IOProcess.for_endpoints([self.tracker, *self.heads.values()], priority=self.io_priority)

    def _wait_for_io_process(self) -> None:
        """Before the clock starts: the device I/O process serves (a stop request ends the wait; a
        process that does not start stops the run with its error)."""
        remote = self._remote
        deadline = time.monotonic() + START_TIMEOUT_S
        while not remote.ready:
            if self.stop.wait(0.01):
                raise StopRequestedError(self.stop.reason)
            if remote.error is not None:
                raise remote.error
            if time.monotonic() > deadline:
                raise BridgeError(f"the device I/O process did not start within {START_TIMEOUT_S:.0f} s")

    def _frame_realtime(self, summary: LoopSummary, half_exposure_ns: int) -> None:
        """One frame in real time: the clock is the wall clock, the links are served meanwhile.

        Overload policy: a frame finished after its output time goes out at once, late, with its
        true time stamps (an overrun, in the lateness distribution). A frame whose exposure ended
        while the previous one was still being processed is skipped, as a tracker whose processor
        cannot keep up drops frames: the next frame processed is the one whose exposure is current
        (its frame counter jumps, which is how the devices report it).
        """
        sim, pacer = self.sim, self.pacer
        t_k = sim.next_frame_time_ns()
        late_ns = pacer.sim_now_ns() - (t_k + half_exposure_ns)
        if late_ns > 0:
            n = late_ns // sim.interval_ns + 1
            with self.world_lock:
                sim.skip_frames(n)
            summary.skipped += n
            pacer.skipped += n
            if self.on_event is not None:
                self.on_event("frames_skipped", t_k, {"count": int(n), "first_t_ns": int(t_k),
                                                      "late_ns": int(late_ns)})
            # one warning; the rest are counted in the run summary (an overloaded machine skips often)
            (log.warning if summary.skipped == n else log.debug)(
                "frames skipped: %d (the processor was %.1f ms behind the camera at t = %.3f s); "
                "further skips are counted in the run summary", n, late_ns / 1e6, t_k / 1e9)
            return
        with self.world_lock:
            self._limit_ns = t_k
        pacer.wait_until(t_k + half_exposure_ns, self._sleep, output=False)
        with self.world_lock:
            exposure = sim.begin_frame()
        result = sim.finish_frame(exposure)  # render, detect, identify: the links are served meanwhile
        t_out = t_k + half_exposure_ns + self.latency_ns
        if "tracker_reboot" in result.events:
            with self.lock:
                self._power_cycle(summary, t_k)
        with self.world_lock:
            self._limit_ns = max(t_k, min(t_out, sim.next_frame_time_ns()))
        pacer.wait_until(t_out, self._sleep)
        with self.lock:
            self._t_service_ns = max(self._t_service_ns, t_out)
            tracker_fault = self.tracker.link if self.tracker is not None and isinstance(
                self.tracker.link, FaultLink) else None
            if tracker_fault is not None:
                tracker_fault.take_step()
            if self.gyros:  # the gyro's datagrams due by now go before the Solution, as in lockstep
                with self.world_lock:
                    self._advance_dynamics()
                    for gyro in self.gyros:
                        gyro.service(self.now_ns())
            self._push(summary, result, tracker_fault)
            with self.world_lock:  # commands that answer this frame act when they arrive, up to the next frame
                self._limit_ns = max(self._limit_ns, sim.next_frame_time_ns())
            summary.corrupted_writes = sum(link.corrupted_writes for link in self._faulty)
        summary.frames += 1
        summary.valid += bool(result.output is not None and result.output.valid)
        if self.on_frame is not None:
            self.on_frame(result, t_out)

    def _frame(self, summary: LoopSummary, half_exposure_ns: int) -> None:
        sim = self.sim
        t_k = sim.next_frame_time_ns()
        self._limit_ns = t_k
        between = self._between_turns
        self.pacer.wait_until(t_k + half_exposure_ns, between)
        result = sim.step_frame()
        if "tracker_reboot" in result.events:
            self._power_cycle(summary, t_k)
        t_out = t_k + half_exposure_ns + self.latency_ns
        self._limit_ns = max(t_k, min(t_out, sim.next_frame_time_ns()))
        done = self._done_marker()
        # Bytes read while waiting for t_out keep the earlier service time: in lockstep, t_out
        # stamps exactly what the device saw after this frame's push (replay verify relies on it).
        self.pacer.wait_until(t_out, between)
        self._t_service_ns = max(self._t_service_ns, t_out)
        if self.gyros:  # the gyro's datagrams due by t_out reach the flight computer before the Solution
            self._advance_dynamics()
            for gyro in self.gyros:
                gyro.service(self.now_ns())
        tracker_fault = self.tracker.link if self.tracker is not None and isinstance(self.tracker.link,
                                                                                    FaultLink) else None
        if tracker_fault is not None:
            tracker_fault.take_step()
        pushed, wire_ns = self._push(summary, result, tracker_fault)
        if self.pacer.mode == "lockstep":
            # the flight computer's turn starts when the telemetry has crossed the wire
            self._t_service_ns = max(self._t_service_ns, t_out + wire_ns)
            self._limit_ns = max(t_k, min(t_out + wire_ns, sim.next_frame_time_ns()))
            self._advance_dynamics()
            self._release_due(sim.next_frame_time_ns())
            step = tracker_fault.take_step() if tracker_fault is not None else LinkStep(intact=pushed)
            faulted = result.output is None or step.damaged > 0 or step.held > 0
            expect = self.reply != "wheels" or self.tracker is None or step.intact > 0 or not faulted
            pacer = self.pacer
            assert isinstance(pacer, LockstepPacer)
            timeout = pacer.timeout_s
            if summary.frames == 0:
                pacer.timeout_s = self.first_reply_timeout_s
            try:
                what = {"wheels": "WRITE FILE to every wheel", "tracker": "tracker command",
                        "none": "reply"}[self.reply]
                frame = result.output.frame if result.output is not None else sim.frames_stepped
                pacer.wait_for_reply(done if expect else (lambda: True), self.service, frame, what)
            finally:
                pacer.timeout_s = timeout
        summary.frames += 1
        summary.valid += bool(result.output is not None and result.output.valid)
        summary.corrupted_writes = sum(link.corrupted_writes for link in self._faulty)
        if self.on_frame is not None:
            self.on_frame(result, t_out)


def _find_wire(link: Link) -> WireLink | None:
    while True:
        if isinstance(link, WireLink):
            return link
        if not hasattr(link, "inner"):
            return None
        link = link.inner
