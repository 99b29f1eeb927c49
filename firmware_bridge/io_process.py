"""Device I/O in a process of its own (real time): the frame process's side.

Inside one process two causes of reply latency trade against each other (BENCHMARKS.md, issue
16): a real-time (SCHED_FIFO) frame thread starves the kernel's normal-policy worker that
carries a pty's bytes, and a normal-policy frame thread, preempted while it holds the
interpreter lock, holds up the device I/O thread. :class:`IOProcess` takes the tracker links
out of the frame process: a child (:mod:`firmware_bridge.io_child`) owns their transports, wire
pacing and device state machines, at SCHED_FIFO when permitted, with an interpreter of its own.

The child is a plain ``subprocess`` (``python -m firmware_bridge.io_child``), not
``multiprocessing``: it imports only ``firmware_bridge`` and ``protocol`` (never the caller's
``__main__``, the catalogue or Numba), its descriptors are passed explicitly (``pass_fds``: the
transports and one end of a control socket pair) and nothing else is inherited.

What crosses the control socket (pickled): each completed frame's report (a
:class:`protocol.FrameReport`: the attributes the devices read) with its time stamps, a power
cycle's fresh device, the pacer's clock origin and the stop; back: every byte in and out with
its service time and wall time (handed to the frame process's recording listeners, so the
recording stays complete), Camera-timing changes (the frame clock is the simulation's), log
lines, and at the end each device and its counters (the closed loop's summary and the caller's
endpoints see the final state).

Eligible: a :class:`~firmware_bridge.endpoints.TrackerEndpoint` whose link is a
:class:`~firmware_bridge.wire.WireLink` (optionally under a recording
:class:`~firmware_bridge.spy_link.SpyLink`) on a ``pty://`` or ``tcp://`` transport. Links with
timeline faults, ``mem://`` links, the wheels and the gyro (which act on the simulated
spacecraft) stay on the in-process device I/O thread.
"""

from __future__ import annotations

import logging
import os
import socket
import subprocess
import sys
import time
from dataclasses import fields
from multiprocessing.connection import Connection
from pathlib import Path

from protocol import FrameReport

from .endpoints import TrackerEndpoint
from .errors import BridgeError
from .io_child import _ControlLink
from .link import Link, innermost
from .spy_link import SpyLink
from .wire import WireLink

__all__ = ["IOProcess", "io_process_eligible"]

log = logging.getLogger("firmware_bridge")

START_TIMEOUT_S = 60.0
"""Generous: a loaded machine may take seconds to start an interpreter."""
STOP_TIMEOUT_S = 10.0

_REPORT_FIELDS = tuple(f.name for f in fields(FrameReport))


def _chain(ep: TrackerEndpoint) -> tuple[SpyLink | None, WireLink, Link] | None:
    link = ep.link
    spy = None
    if type(link) is SpyLink:
        spy, link = link, link.inner
    if type(link) is not WireLink:
        return None
    transport = link.inner
    if transport.scheme not in ("pty", "tcp") or transport.closed:
        return None
    return spy, link, transport


def io_process_eligible(ep: TrackerEndpoint) -> bool:
    """Whether ``ep`` can be served by the device I/O process (see the module docstring)."""
    return _chain(ep) is not None


def _transport_spec(transport: Link) -> tuple[dict, list[int]]:
    base = {"scheme": transport.scheme, "name": transport.name, "url": transport.url, "baud": transport.baud,
            "stats": vars(transport.stats).copy()}
    if transport.scheme == "pty":
        fd = transport.fileno()
        return {**base, "fd": fd, "device_path": transport.device_path,
                "connected": transport._was_connected}, [fd]
    server = transport._server.fileno()
    client = transport._client.fileno() if transport._client is not None else None
    return {**base, "server_fd": server, "client_fd": client}, [server] + ([client] if client is not None else [])


def as_frame_report(report) -> FrameReport:
    """The attributes of ``report`` the devices read, as a plain picklable ``FrameReport``."""
    return FrameReport(**{name: getattr(report, name) for name in _REPORT_FIELDS})


class IOProcess:
    """The device I/O process serving ``endpoints`` (name -> endpoint), started by :meth:`start`.

    ``control`` is a link to put in the frame process's select set: when it is readable call
    :meth:`drain`, which hands byte events to the recording listeners and updates ``timing``.
    ``priority``: SCHED_FIFO priority asked for in the child (refused: the normal scheduler).
    """

    def __init__(self, endpoints: dict[str, TrackerEndpoint], priority: int | None = None) -> None:
        if priority is not None and not 1 <= priority <= 99:
            raise ValueError(f"priority must be None or a SCHED_FIFO priority 1..99, got {priority}")
        self.endpoints = dict(endpoints)
        self.priority = priority
        self.priority_granted = False
        self.timing: dict[str, tuple] = {}
        self.error: BaseException | None = None
        self.frames_out_start = {name: ep.frames_out for name, ep in self.endpoints.items()}
        self._chains = {}
        for name, ep in self.endpoints.items():
            config = getattr(ep.device, "config", None)
            self.timing[name] = (getattr(config, "exposure_s", None), getattr(config, "interval_s", None))
            chain = _chain(ep)
            if chain is None:
                raise ValueError(f"endpoint {name!r} cannot be served by the device I/O process: its link must "
                                 "be a WireLink (under at most a SpyLink) on a pty:// or tcp:// transport")
            self._chains[name] = chain
        self._proc: subprocess.Popen | None = None
        self._conn: Connection | None = None
        self.control: _ControlLink | None = None
        self._final: dict | None = None
        self._ended = False
        self._ready = False

    @property
    def pid(self) -> int | None:
        return self._proc.pid if self._proc is not None else None

    def start(self) -> IOProcess:
        """Start the child (it imports while the caller prepares; then :meth:`wait_ready`)."""
        links, fds = [], []
        for name, ep in self.endpoints.items():
            spy, wire, transport = self._chains[name]
            spec, link_fds = _transport_spec(transport)
            fds += link_fds
            links.append({**spec, "endpoint": name, "device": ep.device, "spy": spy is not None and bool(spy.listeners),
                          "capacity_s": wire.capacity_s, "rx_burst_s": wire.rx_burst_s,
                          "max_reply_wait_ns": ep.max_reply_wait_ns, "commands": ep.commands,
                          "frames_out": ep.frames_out, "replies_dropped": ep.replies_dropped})
        ours, theirs = socket.socketpair()
        try:
            env = dict(os.environ)
            root = str(Path(__file__).resolve().parent.parent)
            env["PYTHONPATH"] = os.pathsep.join([root, *filter(None, [env.get("PYTHONPATH")])])
            self._proc = subprocess.Popen(
                [sys.executable, "-m", "firmware_bridge.io_child", str(theirs.fileno()), str(os.getpid())],
                pass_fds=[theirs.fileno(), *fds], env=env, stdin=subprocess.DEVNULL, close_fds=True)
        except OSError as exc:
            ours.close()
            raise BridgeError(f"cannot start the device I/O process: {exc}") from exc
        finally:
            theirs.close()
        self._conn = Connection(ours.detach())
        self.control = _ControlLink(self._conn)
        try:
            self._conn.send(("init", {"links": links, "priority": self.priority,
                                      "log_level": log.getEffectiveLevel()}))
        except OSError:
            pass  # the child is gone already: wait_ready says so
        return self

    @classmethod
    def for_endpoints(cls, endpoints: list[TrackerEndpoint | None], priority: int | None = None) -> IOProcess | None:
        """Start one for the eligible ``endpoints`` (None: none is eligible, or it could not start:
        one warning, and they stay on the device I/O thread)."""
        eps = [ep for ep in endpoints if ep is not None and io_process_eligible(ep)]
        if not eps:
            return None
        try:
            return cls({ep.name: ep for ep in eps}, priority=priority).start()
        except BridgeError as exc:
            log.warning("%s; serving the tracker links on the device I/O thread instead", exc)
            return None

    @property
    def ready(self) -> bool:
        """The child has started serving (its first message arrived)."""
        return self._ready

    def wait_ready(self) -> IOProcess:
        """Wait until the child serves (raises :class:`BridgeError` if it cannot). The closed loop
        waits for :attr:`ready` itself, its device I/O thread serving the other links meanwhile."""
        if self._ready:
            return self
        try:
            deadline = time.monotonic() + START_TIMEOUT_S
            while True:
                remaining = deadline - time.monotonic()
                if remaining <= 0 or not self._conn.poll(remaining):
                    raise BridgeError(f"the device I/O process did not start within {START_TIMEOUT_S:.0f} s")
                self._dispatch(self._conn.recv())
                if self.error is not None:
                    raise self.error
                if self._ready:
                    break
        except (EOFError, OSError, BridgeError) as exc:
            self._kill()
            self._conn.close()
            self._conn = self.control = None
            if isinstance(exc, BridgeError):
                raise
            raise BridgeError(f"the device I/O process ended while starting (exit status "
                              f"{self._proc.returncode})") from exc
        return self

    def set_clock(self, wall0_ns: int, sim0_ns: int) -> None:
        """The real-time pacer's origin: simulation time ``sim0_ns`` is ``perf_counter_ns`` ``wall0_ns``."""
        self._send(("clock", wall0_ns, sim0_ns))

    def push(self, name: str, report, t_ns: int, t_out_ns: int) -> None:
        """A completed frame: the child pushes ``name``'s telemetry for it, at service time ``t_out_ns``."""
        self._send(("frame", name, as_frame_report(report), t_ns, t_out_ns))

    def replace_device(self, name: str, device) -> None:
        self._send(("device", name, device))

    def _send(self, msg: tuple) -> None:
        if self._conn is None or self._ended:
            return
        try:
            self._conn.send(msg)
        except OSError:
            self._gone()

    def drain(self) -> None:
        """Dispatch every message waiting from the child (never blocks)."""
        conn = self._conn
        if conn is None or self._ended:
            return
        try:
            while conn.poll(0):
                self._dispatch(conn.recv())
        except (EOFError, OSError):
            self._gone()

    def _gone(self) -> None:
        if not self._ended:
            self._ended = True
            if self._final is None and self.error is None:
                code = self._proc.poll() if self._proc is not None else None
                self.error = BridgeError(f"the device I/O process ended unexpectedly (exit status {code}); "
                                         "the tracker links are no longer served")

    def _dispatch(self, msg: tuple) -> None:
        kind = msg[0]
        if kind == "bytes":
            _, link_name, direction, data, t_ns, wall_ns = msg
            for spy, _, transport in self._chains.values():
                if spy is not None and transport.name == link_name:
                    for listener in spy.listeners:
                        listener.on_bytes(link_name, direction, data, t_ns, wall_ns)
                    break
        elif kind == "timing":
            self.timing[msg[1]] = (msg[2], msg[3])
        elif kind == "log":
            logging.getLogger(msg[2]).log(msg[1], "%s", msg[3])
        elif kind == "ready":
            self._ready, self.priority_granted = True, bool(msg[1])
            log.info("device I/O process %d serves %s (SCHED_FIFO %s)", self.pid, ", ".join(self.endpoints),
                     "granted" if self.priority_granted else "not granted")
        elif kind == "final":
            self._final = msg[1]
        elif kind == "error":
            self.error = BridgeError(f"device I/O process stopped: {msg[1]}")
            log.error("%s", self.error)

    def stop(self) -> None:
        """Stop the child, collect its final state into the endpoints, release everything (idempotent)."""
        if self._conn is None:
            return
        conn = self._conn
        self._send(("stop",))
        deadline = time.monotonic() + STOP_TIMEOUT_S
        try:
            while self._final is None and not self._ended:
                remaining = deadline - time.monotonic()
                if remaining <= 0 or not conn.poll(remaining):
                    log.warning("the device I/O process sent no final state within %.0f s; its counters are "
                                "missing from the summary", STOP_TIMEOUT_S)
                    break
                self._dispatch(conn.recv())
        except (EOFError, OSError):
            pass
        self._ended = True
        if self._proc is not None:
            try:
                self._proc.wait(STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                self._kill()
        conn.close()
        self._conn = None
        if self._final is not None:
            self._apply(self._final)

    def _apply(self, final: dict) -> None:
        for name, state in final.items():
            ep = self.endpoints[name]
            ep.replace_device(state["device"])
            ep.commands = state["commands"]
            ep.replies_dropped = state["replies_dropped"]
            ep.frames_out = state["frames_out"]
            stats = innermost(ep.link).stats
            for key, value in state["stats"].items():
                setattr(stats, key, value)

    def frames_pushed(self) -> int:
        """Telemetry frames the child wrote during the run (known after :meth:`stop`)."""
        return sum(ep.frames_out - self.frames_out_start[name] for name, ep in self.endpoints.items())

    def _kill(self) -> None:
        if self._proc is not None and self._proc.poll() is None:
            self._proc.kill()
            self._proc.wait()
