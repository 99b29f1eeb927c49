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
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field

from emulator.frames import nanoseconds

from .endpoints import TrackerEndpoint, WheelEndpoint
from .errors import LockstepTimeoutError
from .link import wait_readable
from .pacing import LockstepPacer, Pacer, PacingSummary

__all__ = ["ClosedLoop", "LoopSummary"]

log = logging.getLogger("firmware_bridge")

REPLIES = ("wheels", "tracker", "none")


@dataclass
class LoopSummary:
    frames: int = 0
    valid: int = 0
    frames_pushed: int = 0
    pacing: PacingSummary | None = None
    link_stats: dict[str, dict[str, int]] = field(default_factory=dict)
    wheel_clipped: int = 0
    timed_out: str | None = None

    def lines(self) -> list[str]:
        out = [f"frames {self.frames}, valid {self.valid}, telemetry frames pushed {self.frames_pushed}"]
        if self.pacing is not None:
            out += self.pacing.lines()
        for name, st in self.link_stats.items():
            out.append(f"link {name}: in {st['bytes_in']} B, out {st['bytes_out']} B, dropped "
                       f"{st['bytes_dropped']} B, unplugged {st['disconnects']}x")
        if self.wheel_clipped:
            out.append(f"wheel commands clipped at the wheel limits: {self.wheel_clipped}")
        if self.timed_out:
            out.append(f"stopped: {self.timed_out}")
        return out


class ClosedLoop:
    """Runs a :class:`emulator.loop.Simulation` against the flight computer's links."""

    def __init__(self, simulation, tracker: TrackerEndpoint | None, wheels: list[WheelEndpoint], pacer: Pacer,
                 *, reply: str | None = None, latency_s: float | None = None,
                 on_frame: Callable[[object, int], None] | None = None,
                 first_reply_timeout_s: float = 30.0) -> None:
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
        self._links = ([tracker.link] if tracker else []) + [w.link for w in wheels]
        self._t_service_ns = 0
        self._limit_ns = 0

    # -- servicing the links -----------------------------------------------------------------
    def _advance_dynamics(self) -> None:
        """Commands arriving now act from the current simulation time (never past the next frame)."""
        sc = self.sim.spacecraft
        t = min(self._t_service_ns if self.pacer.mode == "lockstep" else self.pacer.sim_now_ns(), self._limit_ns)
        if t > sc.t_ns:
            sc.step_to(t)

    def service(self, timeout_s: float) -> None:
        ready = wait_readable(self._links, timeout_s) if timeout_s > 0 else self._links
        t_ns = self._t_service_ns if self.pacer.mode == "lockstep" else max(self._t_service_ns,
                                                                            self.pacer.sim_now_ns())
        for link in ready:
            if self.tracker is not None and link is self.tracker.link:
                while self.tracker.service(t_ns):
                    pass
                self._sync_camera()
            for ep in self.wheel_endpoints:
                if link is ep.link:
                    while ep.service(t_ns, prepare=self._advance_dynamics):
                        pass

    def _sync_camera(self) -> None:
        config = getattr(self.tracker.device, "config", None)
        exposure = getattr(config, "exposure_s", None)
        interval = getattr(config, "interval_s", None)
        sim = self.sim
        if exposure is None or interval is None:
            return
        if abs(exposure - sim.exposure_s) > 1e-9 or abs(interval * 1e9 - sim.interval_ns) > 1:
            try:
                sim.set_tracker_timing(exposure_s=exposure, interval_s=interval)
                log.info("[%s] camera timing set by the flight computer: exposure %.3f s, interval %.3f s",
                         self.tracker.link.name, exposure, interval)
            except ValueError as exc:
                log.warning("[%s] camera timing from the flight computer not applied: %s",
                            self.tracker.link.name, exc)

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
        self.pacer.start(sim.next_frame_time_ns())
        try:
            while not sim.done() and (n_frames is None or summary.frames < n_frames):
                self._frame(summary, half_exposure())
        except LockstepTimeoutError as exc:
            summary.timed_out = str(exc)
            log.error("%s", exc)
        finally:
            self.pacer.stop()
        summary.pacing = self.pacer.summary()
        summary.link_stats = {link.name: vars(link.stats).copy() for link in self._links}
        summary.wheel_clipped = sum(w.clipped for ep in self.wheel_endpoints for w in ep.wheels)
        return summary

    def _frame(self, summary: LoopSummary, half_exposure_ns: int) -> None:
        sim = self.sim
        t_k = sim.next_frame_time_ns()
        self._limit_ns = t_k
        self.pacer.wait_until(t_k + half_exposure_ns, self.service)
        result = sim.step_frame()
        t_out = t_k + half_exposure_ns + self.latency_ns
        self._t_service_ns = t_out
        self._limit_ns = max(t_k, min(t_out, sim.next_frame_time_ns()))
        done = self._done_marker()
        self.pacer.wait_until(t_out, self.service)
        if self.tracker is not None:
            # Stamped with the measurement time (mid-exposure), as the attitude refers to it.
            summary.frames_pushed += self.tracker.on_frame(result.output, result.output.t_ns)
        if self.pacer.mode == "lockstep":
            self._advance_dynamics()
            pacer = self.pacer
            assert isinstance(pacer, LockstepPacer)
            timeout = pacer.timeout_s
            if summary.frames == 0:
                pacer.timeout_s = self.first_reply_timeout_s
            try:
                what = {"wheels": "WRITE FILE to every wheel", "tracker": "tracker command",
                        "none": "reply"}[self.reply]
                pacer.wait_for_reply(done, self.service, result.output.frame, what)
            finally:
                pacer.timeout_s = timeout
        summary.frames += 1
        summary.valid += bool(result.output.valid)
        if self.on_frame is not None:
            self.on_frame(result, t_out)
