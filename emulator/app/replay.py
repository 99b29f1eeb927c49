"""Replaying recordings: serve the recorded tracker bytes, or verify the emulator reproduces them.

``stemu replay serve REC --link pty://`` (:class:`ReplayServer`) plays the bytes the emulator
sent (``tx``) on each recorded link to a flight computer, with no simulation:

* ``timing="original"`` sends each chunk at its recorded simulation time, scheduled from one
  absolute start (a real-time pacer), whatever the flight computer does;
* ``timing="fast"`` sends a chunk as soon as the flight computer has sent as many wire frames
  as it had before that chunk in the recording (its request, its previous cycle), so a
  request/reply or lockstep flight computer runs as fast as it reads. When the flight computer
  stays silent for ``idle_s`` the next chunk goes anyway (a changed flight software may send
  fewer frames than the recorded one).

``stemu replay verify REC`` (:func:`verify_recording`) re-runs the recorded scenario (same seed)
in lockstep, with the **recorded inbound bytes** as the flight computer, and compares every
outbound byte with the recording. A :class:`ReplayLink` stands in for each link: it hands the
closed loop an inbound chunk when (a) the simulation clock (the closed loop's service time,
``ClosedLoop.now_ns()``, the clock the live spies stamped with) has reached the chunk's
recorded time and (b) the emulator has written at least as many bytes on every link as it had
when the chunk arrived in the live run; it checks
each outbound byte against the recording and stops the run at the first difference, which is
reported with its link, byte offset, tracker frame and both wire frames.

Pieces composed (no session internals changed): :class:`emulator.sim.loop.Simulation`, the device
endpoints and :class:`~firmware_bridge.closed_loop.ClosedLoop` with a
:class:`~firmware_bridge.pacing.LockstepPacer`, built the way :func:`emulator.app.session.run_session`
builds them. Recording a live session is :func:`emulator.app.record.record_session`.
"""

from __future__ import annotations

import argparse
import logging
import threading
import time
import warnings
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import SplitResult

from emulator.app.recording import Recording, RecordingError, RecordingTruncatedWarning
from firmware_bridge.errors import BridgeError
from firmware_bridge.link import Link, wait_readable
from firmware_bridge.registry import link_baud, open_link

__all__ = [
    "Difference",
    "ReplayLink",
    "ReplayServer",
    "VerifyResult",
    "cli_replay",
    "verify_recording",
]

log = logging.getLogger("firmware_bridge")

TIMINGS = ("original", "fast")
FEND = 0xC0


# --- the recorded byte script ----------------------------------------------------------------

@dataclass
class _Chunk:
    link: str
    direction: str
    data: bytes
    t_ns: int
    before: dict[str, int]      # bytes written by the emulator per link before this chunk arrived
    frames_before: dict[str, int] = field(default_factory=dict)  # wire frames received per link before


class _Script:
    """The recorded byte traffic of one recording, by link and direction."""

    def __init__(self, recording: Recording) -> None:
        self.rx: dict[str, deque[_Chunk]] = {}
        self.tx: dict[str, list[_Chunk]] = {}
        self.expected: dict[str, bytes] = {}
        self.outputs: list[tuple[int, int]] = []   # (t_ns, frame) of each tracker output
        self.dropped = 0                             # frames the timeline dropped (no output)
        sent: dict[str, int] = {}
        received_frames: dict[str, int] = {}
        order: list[_Chunk] = []
        for m in recording:
            if m.kind == "output":
                self.outputs.append((m.t_ns, m.value.frame))
            if m.kind == "event" and m.value[0] == "frame_dropped":
                self.dropped += 1
            if m.kind != "bytes":
                continue
            chunk = _Chunk(m.link, m.direction, m.value, m.t_ns, dict(sent), dict(received_frames))
            if m.direction == "rx":
                self.rx.setdefault(m.link, deque()).append(chunk)
                received_frames[m.link] = received_frames.get(m.link, 0) + m.value.count(FEND)
            else:
                self.tx.setdefault(m.link, []).append(chunk)
                sent[m.link] = sent.get(m.link, 0) + len(m.value)
            order.append(chunk)
        self.order = order
        self.expected = {k: b"".join(c.data for c in v) for k, v in self.tx.items()}
        self.links = sorted(set(self.rx) | set(self.tx))

    def frame_at(self, t_ns: int) -> tuple[int, int] | None:
        """(frame, t_ns) of the last tracker output at or before ``t_ns``."""
        best = None
        for t, frame in self.outputs:
            if t <= t_ns:
                best = (frame, t)
        return best


# --- verify ----------------------------------------------------------------------------------

@dataclass(frozen=True)
class Difference:
    """The first outbound byte that differs from the recording."""

    link: str
    offset: int
    expected_frame: bytes
    actual_frame: bytes
    t_ns: int | None
    tracker_frame: int | None
    what: str

    def line(self) -> str:
        where = f"link {self.link!r}, byte {self.offset}"
        if self.tracker_frame is not None and self.t_ns is not None:
            where += f", tracker frame {self.tracker_frame} (t = {self.t_ns / 1e9:.3f} s)"
        return (f"first difference: {where}: {self.what}; expected wire frame "
                f"{self.expected_frame.hex(' ') or '(none)'}, got {self.actual_frame.hex(' ') or '(none)'}")


@dataclass
class VerifyResult:
    path: Path
    frames: int = 0
    bytes_compared: dict[str, int] = field(default_factory=dict)
    difference: Difference | None = None
    note: str = ""

    @property
    def ok(self) -> bool:
        return self.difference is None

    def lines(self) -> list[str]:
        counts = ", ".join(f"{k} {v} B" for k, v in sorted(self.bytes_compared.items())) or "no bytes"
        head = f"{self.path}: {self.frames} frames re-run, outbound bytes compared: {counts}"
        out = [head, "verify: identical, byte for byte" if self.ok else "verify: FAILED"]
        if self.difference is not None:
            out.append(self.difference.line())
        if self.note:
            out.append(self.note)
        return out


class _DivergedError(Exception):
    def __init__(self, difference: Difference) -> None:
        super().__init__(difference.line())
        self.difference = difference


class _Verifier:
    """Shared state of the replay links of one verify run: gates inbound chunks, checks outbound."""

    def __init__(self, script: _Script, clock: Callable[[], int]) -> None:
        self.script = script
        self.clock = clock
        self.written: dict[str, bytearray] = {name: bytearray() for name in script.links}

    def next_inbound(self, link: str) -> bytes:
        queue = self.script.rx.get(link)
        if not queue:
            return b""
        chunk = queue[0]
        if self.clock() < chunk.t_ns:
            return b""
        if any(len(self.written.get(k, b"")) < n for k, n in chunk.before.items()):
            return b""
        queue.popleft()
        return chunk.data

    def outbound(self, link: str, data: bytes) -> None:
        have = self.written.setdefault(link, bytearray())
        start = len(have)
        have += data
        expected = self.script.expected.get(link, b"")
        n = min(len(have), len(expected))
        if have[start:n] == expected[start:n] and len(have) <= len(expected):
            return
        offset = next((i for i in range(start, n) if have[i] != expected[i]), n)
        what = "different byte" if offset < len(expected) else "bytes beyond the end of the recording"
        raise _DivergedError(self.difference(link, offset, bytes(have), what))

    def difference(self, link: str, offset: int, actual: bytes, what: str) -> Difference:
        expected = self.script.expected.get(link, b"")
        t_ns = None
        seen = 0
        for chunk in self.script.tx.get(link, []):
            if seen + len(chunk.data) > offset:
                t_ns = chunk.t_ns
                break
            seen += len(chunk.data)
        if t_ns is None and self.script.tx.get(link):
            t_ns = self.script.tx[link][-1].t_ns
        frame = self.script.frame_at(t_ns) if t_ns is not None else None
        return Difference(link, offset, _wire_frame(expected, offset), _wire_frame(actual, offset),
                          t_ns, frame[0] if frame else None, what)


def _wire_frame(stream: bytes, offset: int) -> bytes:
    """The SLIP-delimited frame (0xC0 ... 0xC0) of ``stream`` around byte ``offset``."""
    if offset >= len(stream):
        return b""
    start = stream.rfind(bytes([FEND]), 0, offset + 1)
    if start > 0 and stream[start - 1] == FEND:
        start -= 1
    start = max(start, 0)
    end = stream.find(bytes([FEND]), max(offset, start + 1))
    return stream[start:(end + 1 if end >= 0 else len(stream))]


class ReplayLink(Link):
    """A link whose far end is a recording: inbound chunks come from it, outbound bytes are checked.

    Made by :func:`verify_recording`; not opened by URL.
    """

    scheme = "replay"

    def __init__(self, name: str, verifier: _Verifier) -> None:
        super().__init__(f"replay://{name}", name)
        self._verifier = verifier

    @classmethod
    def from_url(cls, url: str, parts: SplitResult, options: dict[str, str], name: str | None) -> ReplayLink:
        raise BridgeError("replay links are made by verify_recording(), not opened by URL", link=name or url)

    def _read_some(self, size: int, timeout_s: float) -> bytes:
        data = self._verifier.next_inbound(self.name)
        if len(data) > size:  # pragma: no cover - endpoints read 4096 B, chunks are smaller
            raise BridgeError(f"a recorded chunk of {len(data)} B exceeds the read size {size}", link=self.name)
        return data

    def _write_some(self, data: bytes) -> int:
        self._verifier.outbound(self.name, data)
        return len(data)

    def _close(self) -> None:
        pass


def verify_recording(recording: Recording | str | Path, *, reply_timeout_s: float = 2.0) -> VerifyResult:
    """Re-run a recording's scenario from its inbound bytes; compare the outbound bytes.

    The recording must come from a lockstep run. Raises :class:`RecordingError` for a file
    that cannot be verified; a mismatch is reported in the result (``ok`` False).
    """
    from emulator.app.session import tracker_device, tracker_endpoints, wheel_links
    from emulator.sim.loop import Simulation
    from firmware_bridge.closed_loop import ClosedLoop
    from firmware_bridge.endpoints import WheelEndpoint, emulated_wheels, wheel_config_overrides
    from firmware_bridge.pacing import LockstepPacer
    from firmware_bridge.timeline import fault_links

    if not isinstance(recording, Recording):
        recording = Recording(recording)
    pacing = recording.metadata.get("pacing", "lockstep")
    if pacing != "lockstep":
        raise RecordingError(f"{recording.path}: recorded with {pacing} pacing; replay verify needs a lockstep "
                             "recording (stemu run --pacing lockstep --record ...)")
    scenario = recording.scenario
    script = _Script(recording)
    result = VerifyResult(recording.path)
    wheel_profile = recording.metadata.get("wheel_profile", "rw4-12")
    sim = Simulation(scenario, wheel=wheel_config_overrides(wheel_profile))
    loop_ref: list = []

    def service_time_ns() -> int:  # the closed loop's service time, the clock the live spies used
        return loop_ref[0].now_ns() if loop_ref else 0

    verifier = _Verifier(script, service_time_ns)
    replay_links = {name: ReplayLink(name, verifier) for name in scenario.links}
    for name, link in replay_links.items():  # the live links' wire time went into simulation time
        link.baud = link_baud(scenario.links[name], name)
    links = fault_links(scenario, replay_links, service_time_ns)
    tracker, heads = tracker_endpoints(scenario, links)  # every head on its own link
    endpoints = [WheelEndpoint(name, links[name], emulated_wheels(wheel_profile, sim.spacecraft, indices))
                 for name, indices in wheel_links(links, len(sim.spacecraft.config.wheels))]
    gyros = []
    if scenario.gyro is not None and scenario.gyro.link in links:
        from emulator.app.gyro import gyro_endpoint

        gyros.append(gyro_endpoint(scenario, links[scenario.gyro.link], sim.spacecraft))
    kind = recording.metadata.get("obc", scenario.flight_computer.kind)
    loop = ClosedLoop(sim, tracker, endpoints, LockstepPacer(reply_timeout_s), gyros=gyros, heads=heads,
                      reply="none" if kind == "none" else None,
                      on_frame=lambda r, t: setattr(result, "frames", result.frames + 1),
                      device_factory=lambda: tracker_device(scenario))
    loop_ref.append(loop)
    n_frames = len(script.outputs) + script.dropped
    try:
        summary = loop.run(n_frames)
    except _DivergedError as exc:
        result.difference = exc.difference
    else:
        if summary.timed_out:
            result.note = f"the re-run stalled: {summary.timed_out}"
        result.difference = _missing(verifier, script)
    finally:
        for link in links.values():
            link.close()
    result.bytes_compared = {k: len(v) for k, v in verifier.written.items()}
    if recording.truncated:
        result.note = (result.note + "; " if result.note else "") + recording.truncation_note
    return result


def _missing(verifier: _Verifier, script: _Script) -> Difference | None:
    for link in script.links:
        have = bytes(verifier.written.get(link, b""))
        expected = script.expected.get(link, b"")
        if len(have) < len(expected):
            return verifier.difference(link, len(have), have, "the re-run sent fewer bytes than the recording")
    return None


# --- serve -----------------------------------------------------------------------------------

class ReplayServer:
    """Plays a recording's outbound bytes to a flight computer on real links (no simulation).

    Args:
        recording: the recording (or its path).
        links: link name -> URL to serve it on; recorded links not named get ``default_url``.
        timing: ``original`` (recorded simulation times, real-time paced) or ``fast``.
        idle_s: in ``fast`` timing, send the next chunk anyway after this much silence.
        only: serve only these recorded links (default: all that have outbound bytes).
        speed: ``original`` timing runs this many times faster than recorded.
        connect_timeout_s: how long :meth:`run` waits for the flight computer to open every link.
    """

    def __init__(self, recording: Recording | str | Path, links: dict[str, str] | None = None, *,
                 timing: str = "original", idle_s: float = 0.5, default_url: str = "pty://",
                 only: list[str] | None = None, speed: float = 1.0, connect_timeout_s: float = 60.0) -> None:
        if timing not in TIMINGS:
            raise ValueError(f"timing must be one of {TIMINGS}, got {timing!r}")
        if not 0 < idle_s <= 60:
            raise ValueError(f"idle_s must be in (0, 60] s, got {idle_s}")
        if not 0 < speed <= 1000:
            raise ValueError(f"speed must be in (0, 1000], got {speed}")
        self.recording = recording if isinstance(recording, Recording) else Recording(recording)
        self.script = _Script(self.recording)
        names = only or [n for n in self.script.links if n in self.script.tx]
        unknown = sorted(set(links or {}) - set(self.script.links))
        if unknown:
            raise BridgeError(f"the recording has no link {unknown[0]!r}; it has {self.script.links}")
        self.timing = timing
        self.idle_s = idle_s
        self.speed = speed
        self.connect_timeout_s = connect_timeout_s
        self.links: dict[str, Link] = {}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.error: BaseException | None = None
        try:
            for name in names:
                self.links[name] = open_link((links or {}).get(name, default_url), name=name)
        except Exception:
            self.close()
            raise
        self.received: dict[str, bytearray] = {name: bytearray() for name in self.links}
        self.received_frames: dict[str, int] = dict.fromkeys(self.links, 0)
        self.sent_chunks = 0
        self.dropped: dict[str, int] = {}
        """Link name -> replay bytes dropped because the flight computer was not reading it."""

    @property
    def device_paths(self) -> dict[str, str]:
        """Link name -> what the flight computer opens (the pty slave path, host:port...)."""
        return {name: getattr(link, "device_path", link.description) for name, link in self.links.items()}

    def describe(self) -> list[str]:
        return [f"{name:8s} {link.url} -> {link.description}" for name, link in self.links.items()]

    # -- running --------------------------------------------------------------------------
    def run(self) -> int:
        """Wait for the flight computer to open the links, play every chunk; return the number sent."""
        chunks = [c for c in self.script.order if c.link in self.links and c.direction == "tx"]
        if not chunks or not self._wait_connected():
            return 0
        t0_ns = chunks[0].t_ns
        wall0 = time.perf_counter_ns()
        last_rx = time.monotonic()
        for chunk in chunks:
            if self._stop.is_set():
                break
            if self.timing == "original":
                deadline = wall0 + int((chunk.t_ns - t0_ns) / self.speed)
                while not self._stop.is_set() and time.perf_counter_ns() < deadline:
                    self._drain(min((deadline - time.perf_counter_ns()) / 1e9, 0.02))
            else:
                while not self._stop.is_set() and not self._due(chunk):
                    if self._drain(0.02):
                        last_rx = time.monotonic()
                    elif time.monotonic() - last_rx > self.idle_s:
                        break
            self._send(chunk)
            last_rx = time.monotonic()
        return self.sent_chunks

    def _wait_connected(self) -> bool:
        """Wait until the flight computer has opened a link (then 0.2 s for it to open the others)."""
        deadline = time.monotonic() + self.connect_timeout_s
        while not any(link.connected for link in self.links.values()):
            if self._stop.is_set() or time.monotonic() > deadline:
                log.warning("replay: no flight computer opened %s within %.0f s", sorted(self.links),
                            self.connect_timeout_s)
                return False
            time.sleep(0.01)
        grace = time.monotonic() + 0.2
        while not all(link.connected for link in self.links.values()) and time.monotonic() < grace:
            time.sleep(0.01)
        return True

    def _due(self, chunk: _Chunk) -> bool:
        return all(self.received_frames[k] >= n for k, n in chunk.frames_before.items() if k in self.received)

    def _drain(self, timeout_s: float) -> bool:
        got = False
        for link in wait_readable(list(self.links.values()), max(0.0, timeout_s)):
            data = link.read(4096, timeout=0)
            if data:
                self.received[link.name] += data
                self.received_frames[link.name] += data.count(FEND)
                got = True
        return got

    def _send(self, chunk: _Chunk) -> None:
        """Write a chunk whole; a transport that takes part of it gets the rest as it drains (1 s at most).

        A flight computer that closed its port loses the chunk, as with a real device.
        """
        link = self.links[chunk.link]
        data = chunk.data
        deadline = time.monotonic() + 1.0
        while data and not self._stop.is_set() and link.connected:
            data = data[link.write(data):]
            if data:
                if time.monotonic() > deadline:
                    break
                self._drain(0.002)
        if data:
            if not self.dropped.get(link.name):
                log.warning("[%s] the flight computer is not reading this link; its replay bytes are dropped "
                            "(counted) until it does", link.name)
            self.dropped[link.name] = self.dropped.get(link.name, 0) + len(data)
        self.sent_chunks += 1

    def start(self) -> ReplayServer:
        """Run in a background thread (the pytest fixture's way)."""
        def target() -> None:
            try:
                self.run()
            except BaseException as exc:  # noqa: BLE001 - reported by wait()
                self.error = exc

        self._thread = threading.Thread(target=target, name="stemu-replay", daemon=True)
        self._thread.start()
        return self

    def wait(self, timeout_s: float | None = None) -> bool:
        """Wait for a started replay to finish; True if it did. Re-raises its error."""
        if self._thread is not None:
            self._thread.join(timeout_s)
            if self._thread.is_alive():
                return False
        if self.error is not None:
            raise self.error
        return True

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(5.0)
        for link in self.links.values():
            link.close()

    def __enter__(self) -> ReplayServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# --- the command line ------------------------------------------------------------------------

def _open_recording(path: str) -> Recording:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", RecordingTruncatedWarning)
        recording = Recording(path)
    for w in caught:
        print(f"stemu replay: warning: {w.message}")
    return recording


def cli_replay(args: argparse.Namespace) -> int:
    recording = _open_recording(args.recording)
    if args.replay_command == "verify":
        result = verify_recording(recording)
        for line in result.lines():
            print(line)
        return 0 if result.ok else 1
    if getattr(args, "live", None) is not None:
        return _serve_with_live(recording, args)
    return _serve_bytes(recording, args)


def _serve_bytes(recording: Recording, args: argparse.Namespace) -> int:
    """``replay serve``: the recorded tracker bytes to a flight computer on ``args.link``."""
    script_links = [n for n in _Script(recording).links]
    target = "tracker" if "tracker" in script_links else (script_links[0] if script_links else "tracker")
    with ReplayServer(recording, {target: args.link}, timing=args.timing) as server:
        for line in server.describe():
            print(line, flush=True)
        sent = server.run()
        print(f"stemu replay: sent {sent} recorded chunks ({args.timing} timing)")
        for name, n in server.dropped.items():
            print(f"stemu replay: link {name}: {n} bytes dropped (nobody was reading it)")
    return 0


def _serve_with_live(recording: Recording, args: argparse.Namespace) -> int:
    """``replay serve --live``: the recording's messages to a live view, while its bytes go to the link."""
    from emulator.app.live import LiveReplay

    with LiveReplay(recording.path, args.live, allow_remote=bool(getattr(args, "live_allow_remote", False))) as live:
        print(f"live view: {live.url} (Foxglove: open connection, Foxglove WebSocket)", flush=True)
        live.start()
        code = _serve_bytes(recording, args)
        live.wait()
        print(f"stemu replay: {live.published} recorded messages published to the live view")
    return code
