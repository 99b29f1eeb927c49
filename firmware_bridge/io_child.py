"""The device I/O process (real time): the tracker links served outside the frame process.

Started by :class:`firmware_bridge.io_process.IOProcess` as ``python -m firmware_bridge.io_child
CONTROL_FD PARENT_PID`` with the transports' descriptors inherited. It owns, per tracker link,
the transport (a pty master or a TCP server), its :class:`~firmware_bridge.wire.WireLink`
(wire timing, flood limits) and the sans-I/O device state machine (``protocol``) behind a
:class:`~firmware_bridge.endpoints.TrackerEndpoint`, and answers requests at once with the latest
completed solution: no interpreter lock is shared with the frame pipeline, which may compute
for tens of milliseconds.

Control messages (pickled, :class:`multiprocessing.connection.Connection` over a socket pair):

* parent -> child: ``("init", spec)``, ``("clock", wall0_ns, sim0_ns)`` (the real-time pacer's
  origin: ``perf_counter_ns`` is CLOCK_MONOTONIC, the same clock in both processes),
  ``("frame", name, report, t_ns, t_out_ns)`` (a completed frame: push its telemetry),
  ``("device", name, device)`` (a power cycle), ``("stop",)``;
* child -> parent: ``("ready", priority_granted)``, ``("bytes", link, "rx"|"tx", data, t_ns,
  wall_ns)`` (for the recording, stamped here with the service time), ``("timing", name,
  exposure_s, interval_s)`` (the flight computer changed the Camera parameter), ``("log",
  levelno, logger, text)``, ``("final", {name: state})`` and ``("error", text)``.

The process dies with its parent: ``PR_SET_PDEATHSIG`` (SIGKILL) on Linux, and the control
socket's end of file everywhere. SIGINT and SIGHUP are ignored (a terminal sends them to the
whole process group; the parent stops the run and then this process); SIGTERM stops it cleanly.
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import sys
import time
from multiprocessing.connection import Connection

from .endpoints import TrackerEndpoint
from .link import Link, LinkStats, wait_readable
from .pty_link import PtyLink
from .spy_link import SpyLink
from .tcp_link import TcpLink
from .wire import WireLink

__all__ = ["main"]

log = logging.getLogger("firmware_bridge")

IDLE_WAIT_S = 0.02


class _ControlLink(Link):
    """The control connection in the select set (only its descriptor is used)."""

    scheme = "control"

    def __init__(self, conn: Connection) -> None:
        super().__init__("control://", "control")
        self.conn = conn

    @classmethod
    def from_url(cls, *args):  # pragma: no cover - never opened by URL
        raise NotImplementedError

    def fileno(self) -> int | None:
        return self.conn.fileno()

    def _read_some(self, size: int, timeout_s: float) -> bytes:  # pragma: no cover - never read as a link
        return b""

    def _write_some(self, data: bytes) -> int:  # pragma: no cover
        return 0

    def _close(self) -> None:  # the connection is closed by its owner
        pass


class _Forward(logging.Handler):
    """Log records go to the parent, which logs them with its own configuration."""

    def __init__(self, send) -> None:
        super().__init__()
        self._send = send

    def emit(self, record: logging.LogRecord) -> None:
        try:
            self._send(("log", record.levelno, record.name, record.getMessage()))
        except Exception:  # noqa: BLE001 - the parent is gone: nothing to tell
            pass


def _transport(spec: dict) -> Link:
    if spec["scheme"] == "pty":
        link: Link = PtyLink.adopt(spec["fd"], spec["device_path"], name=spec["name"], url=spec["url"],
                                   connected=spec["connected"])
    else:
        link = TcpLink.adopt(spec["server_fd"], spec["client_fd"], name=spec["name"], url=spec["url"])
    link.baud = spec["baud"]
    link.stats = LinkStats(**spec["stats"])
    return link


def _die_with_parent(parent_pid: int) -> None:
    if sys.platform.startswith("linux"):
        import ctypes

        try:
            ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL), 0, 0, 0)  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):  # pragma: no cover - no prctl: the socket's EOF still ends us
            pass
    if os.getppid() != parent_pid:  # the parent died before the death signal was armed
        raise SystemExit(0)


class _Server:
    """The child's state: the endpoints, their wires, the service clock."""

    def __init__(self, conn: Connection, spec: dict) -> None:
        self.conn = conn
        self.wall0 = self.sim0 = 0
        self.clocked = False
        self.t_service_ns = 0
        self.stopping = False
        self.endpoints: dict[str, TrackerEndpoint] = {}
        self.wires: list[WireLink] = []
        self.transports: dict[str, Link] = {}
        self._timing: dict[str, tuple] = {}
        for link_spec in spec["links"]:
            transport = _transport(link_spec)
            wire = WireLink(transport, capacity_s=link_spec["capacity_s"], rx_burst_s=link_spec["rx_burst_s"])
            top: Link = SpyLink(wire, [self], sim_time_ns=self.now_ns) if link_spec["spy"] else wire
            name = link_spec["endpoint"]
            self.endpoints[name] = TrackerEndpoint(name, top, link_spec["device"], backlog_ns=wire.backlog_ns,
                                                   max_reply_wait_s=link_spec["max_reply_wait_ns"] / 1e9)
            self.endpoints[name].commands = link_spec["commands"]
            self.endpoints[name].frames_out = link_spec["frames_out"]
            self.endpoints[name].replies_dropped = link_spec["replies_dropped"]
            self.wires.append(wire)
            self.transports[name] = transport
            self._timing[name] = _timing(link_spec["device"])
        self.control = _ControlLink(conn)

    def now_ns(self) -> int:
        if not self.clocked:
            return self.t_service_ns
        return max(self.t_service_ns, self.sim0 + (time.perf_counter_ns() - self.wall0))

    def on_bytes(self, link_name: str, direction: str, data: bytes, t_ns: int, wall_ns: int) -> None:
        self.conn.send(("bytes", link_name, direction, bytes(data), t_ns, wall_ns))

    def _timeout_s(self) -> float:
        dues = [d for d in (w.next_due_ns() for w in self.wires) if d is not None]
        if not dues:
            return IDLE_WAIT_S
        return min(IDLE_WAIT_S, max(0.0, (min(dues) - time.perf_counter_ns()) / 1e9))

    def handle(self, msg: tuple) -> None:
        kind = msg[0]
        if kind == "frame":
            _, name, report, t_ns, t_out = msg
            self.t_service_ns = max(self.t_service_ns, t_out)
            self.endpoints[name].on_frame(report, t_ns)
        elif kind == "clock":
            self.wall0, self.sim0, self.clocked = msg[1], msg[2], True
        elif kind == "device":
            self.endpoints[msg[1]].replace_device(msg[2])
            self._timing[msg[1]] = _timing(msg[2])
        elif kind == "stop":
            self.stopping = True
        else:
            raise ValueError(f"device I/O process: unknown control message {kind!r}; accepted: frame, clock, "
                             "device, stop")

    def _report_timing(self) -> None:
        for name, ep in self.endpoints.items():
            now = _timing(ep.device)
            if now != self._timing[name]:
                self._timing[name] = now
                self.conn.send(("timing", name, *now))

    def run(self) -> None:
        watched = [*(ep.link for ep in self.endpoints.values()), self.control]
        by_link = {id(ep.link): ep for ep in self.endpoints.values()}
        while not self.stopping:
            timeout = self._timeout_s()
            ready = wait_readable(watched, timeout) if timeout > 0 else []
            if self.control in ready:
                while not self.stopping and self.conn.poll(0):
                    self.handle(self.conn.recv())  # EOFError: the parent is gone
            t_ns = self.now_ns()
            for link in ready:
                ep = by_link.get(id(link))
                if ep is not None:
                    while ep.service(t_ns):
                        pass
            self._report_timing()
            for wire in self.wires:
                wire.pump()
        self._drain_wires()

    def _drain_wires(self) -> None:
        """At the stop, the bytes already queued finish crossing the wire (at most its queue's
        capacity in time, ~0.25 s): what the recording saw written reaches the flight computer."""
        deadline = time.perf_counter_ns() + int(max(w.capacity_s for w in self.wires) * 1e9) + 50_000_000
        while any(w.pending for w in self.wires) and time.perf_counter_ns() < deadline:
            dues = [d for d in (w.next_due_ns() for w in self.wires) if d is not None]
            time.sleep(max(0.0, min(0.01, (min(dues) - time.perf_counter_ns()) / 1e9)))
            for wire in self.wires:
                wire.pump()

    def final(self) -> dict:
        return {name: {"device": ep.device, "stats": vars(self.transports[name].stats).copy(),
                       "commands": ep.commands, "replies_dropped": ep.replies_dropped,
                       "frames_out": ep.frames_out}
                for name, ep in self.endpoints.items()}


def _timing(device) -> tuple:
    config = getattr(device, "config", None)
    return getattr(config, "exposure_s", None), getattr(config, "interval_s", None)


def _raise_priority(priority: int | None) -> bool:
    if priority is None or not hasattr(os, "sched_setscheduler"):
        return False
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return True
    except (PermissionError, OSError) as exc:
        log.info("device I/O process: real-time priority %d refused (%s); normal scheduler", priority, exc)
        return False


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    control_fd, parent_pid = int(args[0]), int(args[1])
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if hasattr(signal, "SIGHUP"):
        signal.signal(signal.SIGHUP, signal.SIG_IGN)
    _die_with_parent(parent_pid)
    sock = socket.socket(fileno=control_fd)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
    conn = Connection(sock.detach())
    server: _Server | None = None

    def on_term(_signum, _frame) -> None:
        if server is not None:
            server.stopping = True

    signal.signal(signal.SIGTERM, on_term)
    try:
        kind, spec = conn.recv()
        if kind != "init":
            raise ValueError(f"device I/O process: expected the init message, got {kind!r}")
        logging.getLogger("firmware_bridge").setLevel(spec["log_level"])
        logging.getLogger("firmware_bridge").addHandler(_Forward(conn.send))
        logging.getLogger("firmware_bridge").propagate = False
        server = _Server(conn, spec)
        conn.send(("ready", _raise_priority(spec["priority"])))
        server.run()
        conn.send(("final", server.final()))
        return 0
    except (EOFError, BrokenPipeError, ConnectionResetError):
        return 0  # the parent is gone (or closed the control socket): nothing left to serve
    except Exception as exc:  # noqa: BLE001 - reported to the parent, which stops the run with it
        try:
            conn.send(("error", f"{type(exc).__name__}: {exc}"))
        except OSError:
            pass
        return 1


if __name__ == "__main__":
    sys.exit(main())
