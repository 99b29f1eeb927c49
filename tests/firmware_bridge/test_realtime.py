"""Real time that holds under load: device I/O beside the frame pipeline, the overload policy.

The frame pipeline here is a stand-in (:class:`FakeSimulation`) whose processing is held on an
event or lasts a set time, so the tests can put the loop exactly in the situation they check;
the devices, endpoints, wire queues, pacer and closed loop are the real ones.
"""

from __future__ import annotations

import threading
import time

import pytest

from emulator.firmware.tracker import TrackerOutput
from emulator.sim.loop import FrameResult
from firmware_bridge import open_link
from firmware_bridge.closed_loop import ClosedLoop
from firmware_bridge.endpoints import TrackerEndpoint
from firmware_bridge.pacing import RealTimePacer
from firmware_bridge.wire import WireLink
from protocol import sagitta
from protocol.sagitta_device import SagittaDevice
from protocol.sagitta_params import Subscription

INTERVAL_NS = 100_000_000
EXPOSURE_S = 0.02


class _Tracker:
    def __init__(self) -> None:
        self.frame = 0

    def skip_frames(self, n: int) -> None:
        self.frame += n


class _Cfg:
    latency_s = 0.02


class _Scenario:
    tracker = _Cfg()


class FakeSimulation:
    """The Simulation interface the closed loop uses; ``work(k)`` is frame k's processing."""

    def __init__(self, n_frames: int, work=None, interval_ns: int = INTERVAL_NS) -> None:
        self.scenario = _Scenario()
        self.interval_ns = interval_ns
        self.exposure_s = EXPOSURE_S
        self.frame_index = 0
        self.frames_stepped = 0
        self.n_frames = n_frames
        self.work = work or (lambda k: None)
        self.tracker = _Tracker()
        self.processed: list[int] = []

    def next_frame_time_ns(self) -> int:
        return self.frame_index * self.interval_ns

    def done(self) -> bool:
        return self.frame_index >= self.n_frames

    def begin_frame(self):
        t = self.next_frame_time_ns()
        self.frame_index += 1
        self.frames_stepped += 1
        self.tracker.frame += 1
        return t, self.tracker.frame

    def finish_frame(self, exposure) -> FrameResult:
        t_ns, counter = exposure
        self.work(counter)
        self.processed.append(counter)
        out = TrackerOutput(t_ns=t_ns, frame=counter, mode="TRACKING", valid=True, reason="ok",
                            quaternion_xyzw=(0.0, 0.0, 0.0, 1.0), n_detected=20, n_identified=20)
        return FrameResult(out, None)

    def skip_frames(self, n: int) -> None:
        self.frame_index += n
        self.tracker.skip_frames(n)

    def set_tracker_timing(self, **kw) -> None:  # the device's Camera parameter matches already
        pass


def _device() -> SagittaDevice:
    device = SagittaDevice(booted=True)
    device.receive(sagitta.encode_set_parameter(Subscription.of(24)), 0)
    return device


class _Session:
    """A real-time closed loop on a mem:// pair, run on a thread; ``far`` is the flight computer."""

    def __init__(self, sim: FakeSimulation, name: str, baud: int | None = None, subscribe: bool = True,
                 interval_s: float | None = None) -> None:
        query = f"?baud={baud}" if baud else ""
        inner = open_link(f"mem://{name}{query}", name="tracker")
        self.far = open_link(f"mem://{name}", name="far")
        self.wire = WireLink(inner)
        device = _device() if subscribe else SagittaDevice(booted=True)
        if interval_s is not None:
            device.receive(sagitta.encode_set_parameter(_camera(interval_s)), 0)
        self.endpoint = TrackerEndpoint("tracker", self.wire, device, backlog_ns=self.wire.backlog_ns)
        self.loop = ClosedLoop(sim, self.endpoint, [], RealTimePacer(), reply="none")
        # _sync_camera compares the device's Camera parameter with the simulation's timing
        sim.exposure_s = device.config.exposure_s
        sim.interval_ns = round(device.config.interval_s * 1e6) * 1000
        self.summary = None
        self.reader = sagitta.SagittaReader()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        self.summary = self.loop.run()

    def start(self) -> _Session:
        self._thread.start()
        return self

    def messages(self, timeout_s: float, until=lambda msgs: False) -> list:
        got: list = []
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and not until(got):
            got += self.reader.feed(self.far.read(4096, timeout=0.05))
        return got

    def until_done(self) -> list:
        got = self.messages(60, until=lambda m: not self._thread.is_alive())
        return got + self.messages(0.3)  # what was still on its way

    def join(self):
        self._thread.join(60)
        assert not self._thread.is_alive()
        self.wire.close()
        self.far.close()
        return self.summary


def _solutions(msgs) -> list:
    return [m for m in msgs if isinstance(m, sagitta.TelemetryReply) and m.tlm_id == 24]


def test_a_request_is_answered_while_the_frame_pipeline_is_busy():
    release = threading.Event()
    busy = threading.Event()

    def work(k: int) -> None:
        if k == 2:  # frame 2's processing holds until the test has its answer
            busy.set()
            release.wait(30)

    sim = FakeSimulation(4, work, interval_ns=0)  # interval set from the device below
    s = _Session(sim, "rt-busy").start()
    try:
        pushed = s.messages(30, until=lambda m: any(x.asynchronous for x in _solutions(m)))
        first = [m for m in _solutions(pushed) if m.asynchronous]
        assert first and first[0].counter == 1
        assert busy.wait(30)
        s.far.write(sagitta.encode_request_telemetry(24))
        replies = [m for m in _solutions(s.messages(30, until=lambda m: any(not x.asynchronous for x in
                                                                               _solutions(m)))) if not m.asynchronous]
        # answered while frame 2 is still being processed, with the latest completed solution (frame 1)
        assert not release.is_set() and len(replies) == 1
        assert replies[0].counter == 1 and replies[0].unix_time_us == first[0].unix_time_us
    finally:
        release.set()
        summary = s.join()
    assert summary.frames + summary.skipped == 4
    assert summary.pacing.skipped == summary.skipped


def test_a_frame_still_processing_when_the_next_exposure_ends_makes_the_tracker_skip():
    # frame 2 takes 2.5 intervals: the exposures of frames 3 and 4 end while it is processed
    sim = FakeSimulation(8, lambda k: time.sleep(0.25) if k == 2 else None, interval_ns=0)
    events = []
    s = _Session(sim, "rt-skip")
    s.loop.on_event = lambda name, t, fields: events.append((name, fields))
    s.start()
    msgs = s.until_done()
    summary = s.join()
    counters = [m.counter for m in _solutions(msgs)]
    assert summary.skipped >= 2
    # every frame of the scenario was either output or counted as skipped, never silently lost
    assert summary.frames + summary.skipped == 8 == summary.frames_pushed + summary.skipped
    # the device reports the skip the way its telemetry allows: the frame counter jumps over it
    gaps = sum(b - a - 1 for a, b in zip(counters, counters[1:], strict=False))
    assert counters[0] == 1 and gaps == summary.skipped
    assert sum(f["count"] for name, f in events if name == "frames_skipped") == summary.skipped
    # the late frame itself still went out (an overrun), with its own time stamp
    assert summary.pacing.overruns >= 1 and 2 in counters
    assert sim.processed == counters


def test_a_merely_slow_machine_sends_every_frame_late_and_counted():
    # 60 ms of processing against a 20 ms latency, 500 ms interval: late, never skipped
    sim = FakeSimulation(4, lambda k: time.sleep(0.06), interval_ns=0)
    s = _Session(sim, "rt-slow", interval_s=0.5).start()
    msgs = s.until_done()
    summary = s.join()
    assert [m.counter for m in _solutions(msgs)] == [1, 2, 3, 4]
    assert summary.skipped == 0 and summary.frames == 4
    assert summary.pacing.overruns == 4 and summary.pacing.events == 4
    assert summary.pacing.lateness_median_us >= 40_000  # at least 60 - 20 ms late, by construction


def _camera(interval_s: float):
    from protocol.sagitta_params import Camera

    return Camera(exposure_s=EXPOSURE_S, interval_s=interval_s, focal_length_mm=Camera().focal_length_mm)


def test_a_flooding_flight_computer_gets_answers_at_wire_speed_and_the_excess_is_counted():
    baud = 19200  # 1920 B/s: a 89-byte Solution reply takes 46 ms on the wire
    sim = FakeSimulation(10, interval_ns=0)
    s = _Session(sim, "rt-flood", baud=baud, subscribe=False).start()
    request = sagitta.encode_request_telemetry(24)
    replies = []
    t0 = time.monotonic()
    sent = 0
    while s._thread.is_alive():  # 10x the wire rate of requests, for the whole run (about 1 s)
        s.far.write(request * 2)
        sent += 2
        replies += s.reader.feed(s.far.read(4096, timeout=0.001))
        time.sleep(0.0005)
    wall = time.monotonic() - t0
    summary = s.join()
    answered = len(_solutions(replies))
    stats = summary.link_stats["tracker"]
    # the wire carries at most ~21 Solutions a second at 19200 baud (plus the queued backlog)
    assert 0 < answered <= wall * baud / 10 / 89 + 2
    assert sent > 10 * answered
    assert summary.replies_dropped + stats["bytes_ignored"] // len(request) > sent / 2
    # the frame pipeline kept its pace: every frame processed, none skipped
    assert summary.skipped == 0 and sim.processed == list(range(1, 11))


def _open_fds() -> set[str]:
    import os

    return set(os.listdir("/proc/self/fd"))


@pytest.mark.parametrize("scheme", ["pty", "tcp"])
def test_opening_and_closing_the_port_100_times_leaks_no_descriptor_or_thread(scheme):
    import os
    import socket

    fds, threads = _open_fds(), threading.active_count()
    inner = open_link("pty://" if scheme == "pty" else "tcp://127.0.0.1:0", name="tracker")
    wire = WireLink(inner)
    endpoint = TrackerEndpoint("tracker", wire, _device(), backlog_ns=wire.backlog_ns)
    sim = FakeSimulation(1000)
    sim.interval_ns = 100_000_000
    sim.exposure_s = endpoint.device.config.exposure_s
    loop = ClosedLoop(sim, endpoint, [], RealTimePacer(), reply="none")
    done = threading.Event()
    answered = []

    def client() -> None:
        for k in range(100):
            if scheme == "pty":
                fd = os.open(inner.device_path, os.O_RDWR | os.O_NOCTTY)
                os.write(fd, sagitta.encode_request_telemetry(24))
                if k % 10 == 0:  # now and then wait for the answer before hanging up
                    answered.append(_read_reply(lambda fd=fd: os.read(fd, 4096), fd))
                os.close(fd)
            else:
                with socket.create_connection(("127.0.0.1", inner.port), timeout=5) as sock:
                    sock.sendall(sagitta.encode_request_telemetry(24))
                    if k % 10 == 0:
                        answered.append(_read_reply(lambda: sock.recv(4096), None))
        done.set()
        sim.n_frames = 0  # end the run

    t = threading.Thread(target=client, daemon=True)
    t.start()
    summary = loop.run()
    t.join(30)
    wire.close()
    assert done.is_set() and summary.stopped is None
    assert all(answered) and len(answered) == 10  # the device kept answering across the re-plugs
    assert summary.link_stats["tracker"]["reconnects"] >= 1  # (a quick open-close may go unseen)
    assert threading.active_count() == threads
    assert _open_fds() == fds


def _read_reply(read, fd) -> bool:
    import select

    reader = sagitta.SagittaReader()
    deadline = time.monotonic() + 60  # ends at the first reply: only a failure waits this long
    while time.monotonic() < deadline:
        if fd is not None:
            select.select([fd], [], [], 0.1)
        try:
            data = read()
        except (BlockingIOError, OSError):
            continue
        if any(isinstance(m, sagitta.TelemetryReply) and not m.asynchronous for m in reader.feed(data)):
            return True
    return False


class _Spacecraft:
    t_ns = 0

    def step_to(self, t_ns: int) -> None:
        self.t_ns = t_ns


def test_the_gyro_streams_at_its_own_rate_between_sparse_frames():
    """Frames every 0.5 s, the STIM210 free-running at 10 Hz: its datagrams leave at their own
    times (the device I/O thread wakes for them), not in bursts at the frame pushes."""
    import numpy as np

    from emulator.sensor.gyro import GyroErrorConfig, GyroModel
    from firmware_bridge.gyro_endpoint import GyroEndpoint
    from protocol.stim210_device import Stim210Config, Stim210Device

    sim = FakeSimulation(7, interval_ns=500_000_000)
    sim.spacecraft = _Spacecraft()
    inner = open_link("mem://rt-gyro", name="gyro")
    far = open_link("mem://rt-gyro", name="far")
    far.write(b"SERVICEMODE\rd j\ru m\rm 0\rf 16\rx N\r")
    stamps: list[int] = []
    loop_ref: list[ClosedLoop] = []

    def write(data: bytes) -> int:
        stamps.append(loop_ref[0].now_ns())
        return inner.write(data)

    model = GyroModel(GyroErrorConfig(), np.random.default_rng(0))
    gyro = GyroEndpoint("gyro", inner, Stim210Device(Stim210Config(trigger_wired=False), power_on_ns=0), model,
                        lambda t_ns: np.zeros(3), write=write)
    loop = ClosedLoop(sim, None, [], RealTimePacer(), reply="none", gyros=[gyro])
    loop_ref.append(loop)
    loop.run()
    received = far.read(65536, timeout=0.2)
    inner.close()
    far.close()
    # 3.0 s of frames (7 at 0.5 s, the last one's output at 3.04 s): datagrams due 1.0 s .. 3.0 s
    assert len(stamps) >= 18 and len(received) == 18 * len(stamps)
    outputs = {k * 500_000_000 + 10_000_000 + 20_000_000 for k in range(7)}  # t_k + exposure/2 + latency
    between = [t for t in stamps if all(abs(t - o) > 20_000_000 for o in outputs)]
    assert len(set(stamps)) >= 12 and len(between) >= 10  # one burst per frame would give <= 7 times


# -- the device I/O process (pty and tcp tracker links are served by a process of their own) ----
class _PtySession:
    """A real-time closed loop with the tracker on a pty (served by the device I/O process), run on
    a thread; ``fd`` is the flight computer's end (the slave), ``log`` the recording listener."""

    def __init__(self, sim: FakeSimulation) -> None:
        import os

        from firmware_bridge.spy_link import ByteLog, SpyLink

        self.inner = open_link("pty://", name="tracker")
        self.fd = os.open(self.inner.device_path, os.O_RDWR | os.O_NOCTTY)
        self.log = ByteLog()
        wire = WireLink(self.inner)
        loop_ref: list[ClosedLoop] = []
        spy = SpyLink(wire, [self.log], sim_time_ns=lambda: loop_ref[0].now_ns())
        self.endpoint = TrackerEndpoint("tracker", spy, _device(), backlog_ns=wire.backlog_ns)
        sim.exposure_s = self.endpoint.device.config.exposure_s
        sim.interval_ns = round(self.endpoint.device.config.interval_s * 1e6) * 1000
        self.loop = ClosedLoop(sim, self.endpoint, [], RealTimePacer(), reply="none")
        loop_ref.append(self.loop)
        self.reader = sagitta.SagittaReader()
        self.received = bytearray()
        self.summary = None
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        self.summary = self.loop.run()

    def messages(self, timeout_s: float, until=lambda msgs: False) -> list:
        import os
        import select

        got: list = []
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and not until(got):
            if select.select([self.fd], [], [], 0.05)[0]:
                data = os.read(self.fd, 4096)
                self.received += data
                got += self.reader.feed(data)
        return got

    def close(self):
        import os

        self._thread.join(60)
        assert not self._thread.is_alive()
        os.close(self.fd)
        self.inner.close()
        return self.summary


def test_the_device_io_process_answers_while_the_frame_process_holds_every_lock():
    """Frame 2's processing holds the closed loop's lock (which the in-process device I/O thread
    needs for every reply): the request is still answered, by the device I/O process, with the
    latest completed solution (frame 1)."""
    import os

    release, busy = threading.Event(), threading.Event()
    session_ref: list[_PtySession] = []

    def work(k: int) -> None:
        if k == 2:
            with session_ref[0].loop.lock, session_ref[0].loop.world_lock:
                busy.set()
                release.wait(30)

    s = _PtySession(FakeSimulation(4, work, interval_ns=0))
    session_ref.append(s)
    s._thread.start()
    try:
        pushed = s.messages(60, until=lambda m: any(x.asynchronous for x in _solutions(m)))
        first = [m for m in _solutions(pushed) if m.asynchronous]
        assert first and first[0].counter == 1
        assert busy.wait(30)
        os.write(s.fd, sagitta.encode_request_telemetry(24))
        replies = [m for m in _solutions(s.messages(30, until=lambda m: any(not x.asynchronous for x in
                                                                               _solutions(m))))
                   if not m.asynchronous]
        assert not release.is_set() and len(replies) == 1
        assert replies[0].counter == 1 and replies[0].unix_time_us == first[0].unix_time_us
    finally:
        release.set()
    s.messages(30, until=lambda m: not s._thread.is_alive())
    s.messages(0.5)
    summary = s.close()
    assert summary.frames + summary.skipped == 4
    # the recording saw every byte both ways: what the flight computer sent and what it received
    assert s.log.joined("tracker", "rx").startswith(sagitta.encode_request_telemetry(24))
    assert s.log.joined("tracker", "tx") == bytes(s.received)
    stamps = [e.t_ns for e in s.log.events]
    assert stamps == sorted(stamps)
    # the final device state came back into the caller's endpoint; the counters into the summary
    assert s.endpoint.commands >= 1 and s.endpoint.frames_out == summary.frames_pushed == summary.frames
    assert summary.link_stats["tracker"]["bytes_out"] == len(s.received)


def test_the_device_io_process_applies_the_flight_computers_camera_timing():
    """A Camera parameter set over the link (in the device I/O process) reaches the frame clock."""
    import os

    applied = []

    class _Sim(FakeSimulation):
        def set_tracker_timing(self, **kw) -> None:
            applied.append(kw)
            self.interval_ns = round(kw["interval_s"] * 1e6) * 1000

    s = _PtySession(_Sim(6, interval_ns=0))
    s._thread.start()
    s.messages(60, until=lambda m: any(x.asynchronous for x in _solutions(m)))
    os.write(s.fd, sagitta.encode_set_parameter(_camera(0.2)))
    s.messages(60, until=lambda m: not s._thread.is_alive())
    s.close()
    assert applied and applied[0]["interval_s"] == pytest.approx(0.2) and applied[0]["wire_rounded"]


_ORPHAN_SCRIPT = r"""
import os, sys, threading, time
sys.path.insert(0, sys.argv[1])
from test_realtime import FakeSimulation, _device
from firmware_bridge import open_link
from firmware_bridge.closed_loop import ClosedLoop
from firmware_bridge.endpoints import TrackerEndpoint
from firmware_bridge.pacing import RealTimePacer
from firmware_bridge.wire import WireLink
inner = open_link("pty://", name="tracker")
wire = WireLink(inner)
ep = TrackerEndpoint("tracker", wire, _device(), backlog_ns=wire.backlog_ns)
sim = FakeSimulation(10**6, interval_ns=100_000_000)
sim.exposure_s = ep.device.config.exposure_s
loop = ClosedLoop(sim, ep, [], RealTimePacer(), reply="none")
def report():
    while loop._remote is None or loop._remote.pid is None:
        time.sleep(0.01)
    print(loop._remote.pid, flush=True)
threading.Thread(target=report, daemon=True).start()
loop.run()
"""


def test_the_device_io_process_dies_with_its_parent():
    import os
    import signal
    import subprocess
    import sys
    from pathlib import Path

    parent = subprocess.Popen([sys.executable, "-c", _ORPHAN_SCRIPT, str(Path(__file__).parent)],
                              stdout=subprocess.PIPE, text=True)
    try:
        child = int(parent.stdout.readline())
        assert _alive(child)
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait(60)
        deadline = time.monotonic() + 60  # generous: only that it goes, not how fast
        while _alive(child) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not _alive(child)
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait()


def _alive(pid: int) -> bool:
    """Running (a zombie waiting for a reaper counts as gone)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except (FileNotFoundError, ProcessLookupError):
        return False
