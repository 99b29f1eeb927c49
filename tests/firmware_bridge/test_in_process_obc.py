"""The reference flight computer in process is the same lockstep counterpart as its own process.

Truth: ``stemu run``'s path, the reference OBC as a separate process over real pseudo-terminals.
The same scenario flown with the flight computer in process over ``mem://`` links must give the
same simulation, frame by frame, and the same bytes at the same simulation times on every link.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from emulator.app.session import run_session
from emulator.sim.scenario import load_scenario
from firmware_bridge import LockstepTimeoutError, memory_pair
from firmware_bridge.memory_link import open_names
from firmware_bridge.reference_obc.in_process import InProcessPacer, LinkPort
from firmware_bridge.spy_link import ByteLog

ROOT = Path(__file__).resolve().parents[2]


def _fly(scenario, links, **kwargs):
    frames, log = [], ByteLog()

    def on_frame(result, t_out):
        out = result.output
        frames.append((result.truth.t_ns, t_out, tuple(result.truth.body_from_icrf_xyzw),
                       tuple(result.truth.rate_body_rad_s),
                       None if out is None else (out.valid, out.mode, tuple(out.quaternion_xyzw))))

    summary = run_session(scenario, links, "lockstep", on_frame=on_frame, listeners=[log], print_links=None,
                          **kwargs)
    per_byte = {}
    for e in log.events:  # chunking differs between transports; each byte's service time may not
        per_byte.setdefault((e.link_name, e.direction), []).extend((e.t_ns, b) for b in e.data)
    return summary, frames, per_byte


def fly_both_ways(_out, name: str, **quiet) -> tuple:
    """The shipped scenario ``name`` flown over ptys (the reference OBC's own process), then in
    process over ``mem://`` links with the ptys' wire time (a background job,
    ``tests/background_jobs.py``): (summary, frames, bytes) of each."""
    scenario = load_scenario(ROOT / "scenarios" / f"{name}.toml")
    with open(os.devnull, "w") as devnull:
        ref = _fly(scenario, None, obc_stderr=devnull, **quiet)
    # the ptys' wire time (115200 8N1) on the in-process links too: the turns start at the same times
    bauds = {"tracker": 115200, "wheels": 115200, "gyro": 460800}
    got = _fly(scenario, {k: f"mem://ip-{name}-{k}?baud={bauds[k]}" for k in scenario.links}, obc_in_process=True,
               **quiet)
    assert open_names() == []  # both ends of every mem:// pair closed
    return ref, got


# The process checks the tracker's Version after recover_after_s of *wall* time without a
# Solution; on a loaded machine the two corrupted frames (a step the loop does not wait on)
# can take longer than 1 s, and the process then sends an extra Version request. 4 s keeps
# that wall-clock dependence out of the truth path; the power cycle's recovery (where the
# loop does wait) then takes 4 s of wall time, inside the 30 s reply timeout.
QUIET = {"obc_overrides": {"recover_after_s": 4.0}, "reply_timeout_s": 30.0}


@pytest.mark.background(fly_both_ways, "faults", **QUIET)
def test_faults_scenario_is_identical_in_process_and_over_ptys(background):
    """Every timeline fault (drops, corrupted, delayed and baud-skewed telemetry, a tracker power
    cycle the flight computer recovers from, an attitude command) on both paths."""
    (ref, ref_frames, ref_bytes), (got, frames, got_bytes) = background
    assert ref.loop.timed_out is None and got.loop.timed_out is None
    assert ref.loop.reboots == 1 and ref.loop.dropped == 2 and ref.loop.corrupted_writes == 2
    assert len(frames) == len(ref_frames) == 65 + 1
    assert frames == ref_frames  # bit for bit: attitude, rate, every tracker output
    assert got_bytes.keys() == ref_bytes.keys() == {(n, d) for n in ("tracker", "wheels") for d in ("rx", "tx")}
    for key in ref_bytes:
        assert got_bytes[key] == ref_bytes[key], key
    for name, stats in ref.loop.link_stats.items():  # (a pty also counts its far end's open as a reconnect)
        counts = ("bytes_in", "bytes_out", "bytes_dropped")
        assert [got.loop.link_stats[name][c] for c in counts] == [stats[c] for c in counts], name


def test_in_process_needs_lockstep_and_memory_links():
    scenario = load_scenario(ROOT / "scenarios" / "slew.toml")
    with pytest.raises(ValueError, match="lockstep only"):
        run_session(scenario, {"tracker": "mem://a", "wheels": "mem://b"}, "realtime", obc_in_process=True,
                    print_links=None)
    from firmware_bridge.errors import BridgeError

    with pytest.raises(BridgeError, match=r"needs mem:// links, got tcp://"):
        run_session(scenario, {"tracker": "tcp://127.0.0.1:0", "wheels": "mem://b"}, "lockstep",
                    obc_in_process=True, print_links=None)
    assert open_names() == []


def test_link_port_lets_the_emulator_answer_before_reporting_nothing():
    near, far = memory_pair("port-test")
    pumps = []

    def pump():
        pumps.append(1)
        if len(pumps) == 1:
            near.write(b"reply")

    try:
        port = LinkPort(far, pump)
        assert port.read(2) == b"re" and len(pumps) == 1  # empty: the emulator was serviced first
        assert port.in_waiting == 3 and port.read(10) == b"ply" and len(pumps) == 1
        assert port.read(1) == b"" and len(pumps) == 2  # nothing more to come: no wait
        port.write(b"cmd")
        assert near.read(10, timeout=1.0) == b"cmd"
    finally:
        near.close()
        far.close()


class _SilentObc:
    stopped = False

    def __init__(self) -> None:
        self.turns = []

    def turn(self, service, t_ns, waiting):
        self.turns.append((t_ns, waiting))


def test_a_step_the_flight_computer_cannot_complete_fails_at_once_naming_the_frame():
    obc = _SilentObc()
    pacer = InProcessPacer(obc, timeout_s=3600)
    pacer.start(0)
    pacer.wait_until(150_000_000, lambda _t: None)
    with pytest.raises(LockstepTimeoutError, match=r"frame 7: the in-process reference flight computer sent no "
                                                   r"WRITE FILE to every wheel \(it has nothing to answer\)"):
        pacer.wait_for_reply(lambda: False, lambda _t: None, 7, "WRITE FILE to every wheel")
    assert obc.turns == [(150_000_000, True)] and pacer.reply_timeouts == 1
    assert pacer.wait_for_reply(lambda: True, lambda _t: None, 8, "x")  # nothing awaited: a turn, no wait
    assert obc.turns[-1] == (150_000_000, False)


def test_the_flight_computers_console_lines_go_to_the_stream_given():
    import io

    scenario = load_scenario(ROOT / "scenarios" / "slew.toml")
    console = io.StringIO()
    summary = run_session(scenario, {"tracker": "mem://console-t", "wheels": "mem://console-w"}, "lockstep",
                          duration_s=0.3, obc_in_process=True, obc_stderr=console, print_links=None)
    assert summary.loop.timed_out is None and summary.frames == 4
    lines = console.getvalue().splitlines()
    assert "obc: wheel 0x20: " in lines[0] and "obc: ready" in lines and len(lines) >= 6


@pytest.mark.background(fly_both_ways, "gyro-slew", **QUIET, duration_s=9.0)
def test_gyro_slew_is_identical_in_process_and_over_ptys(background):
    """The gyro-stellar flight computer (STIM210 on its own link, MEKF) in process: the same
    frames and the same bytes at the same simulation times on every link, the gyro's included,
    through the gyro's start-up and into the 5 deg/s slew."""
    (ref, ref_frames, ref_bytes), (got, frames, got_bytes) = background
    assert ref.loop.timed_out is None and got.loop.timed_out is None
    assert len(frames) == len(ref_frames) == 91
    assert frames == ref_frames
    assert got_bytes.keys() == ref_bytes.keys() == {(n, d) for n in ("tracker", "wheels", "gyro")
                                                    for d in ("rx", "tx")}
    for key in ref_bytes:
        assert got_bytes[key] == ref_bytes[key], key
    # the gyro streamed (one 18-byte flight datagram per 100 ms from 1 s on) and the slew began
    assert len(ref_bytes[("gyro", "tx")]) == 18 * 81  # 1.045 s .. 9.045 s, at the output times
    rates = [sum(w * w for w in f[3]) ** 0.5 for f in frames]
    assert max(rates) > 0.05  # rad/s: about 3 deg/s, above the tracker's limit by 9 s
