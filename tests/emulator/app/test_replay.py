"""Replay: verify byte for byte (and fail on a changed encoder), serve to the reference OBC, plugin, bad input.

One live lockstep recording (the ``hold`` scenario cut to 1.5 s, reference OBC over ptys) is
made once for the module; the tests replay it.
"""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from emulator.app.cli import main as stemu
from emulator.app.record import record_session
from emulator.app.recording import Recorder, Recording, RecordingTruncatedWarning
from emulator.app.replay import ReplayServer, verify_recording
from emulator.sim.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[3]
DURATION_S = 1.5


def record_live(scenario, path):
    """``record_session`` once (the pty start-up race the old retry covered is fixed in pty_link)."""
    return record_session(scenario, path, print_links=None, obc_stderr=subprocess.DEVNULL)


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    """(recording path, scenario) of a short live run with the reference flight computer."""
    scenario = dataclasses.replace(load_scenario(ROOT / "scenarios" / "hold.toml"), duration_s=DURATION_S)
    path = tmp_path_factory.mktemp("live") / "hold.mcap"
    summary = record_live(scenario, path)
    assert summary.loop.timed_out is None and summary.frames >= 14
    assert len(Recording(path).outputs()) == summary.frames
    return path, scenario


def test_verify_passes_byte_for_byte(live, capsys):
    path, _ = live
    assert stemu(["replay", "verify", str(path)]) == 0
    out = capsys.readouterr().out
    assert "verify: identical, byte for byte" in out
    recording = Recording(path)
    assert f"{len(recording.outputs())} frames re-run" in out
    for link in ("tracker", "wheels"):
        recorded = b"".join(m.value for m in recording.link_bytes(link, "tx"))
        assert len(recorded) > 100 and f"{link} {len(recorded)} B" in out


def test_a_changed_encoder_fails_verify_at_the_first_differing_frame(live, monkeypatch, capsys):
    import protocol.sagitta_mapping as mapping

    path, _ = live
    original = mapping.solution
    changed_from = 6

    def changed(report, *args, **kwargs):  # a deliberate encoder change: n_matched off by one
        sol = original(report, *args, **kwargs)
        if report.frame >= changed_from:
            sol = dataclasses.replace(sol, n_matched=(sol.n_matched + 1) % 256)
        return sol

    monkeypatch.setattr(mapping, "solution", changed)
    result = verify_recording(path)
    assert not result.ok
    diff = result.difference
    assert diff.link == "tracker"
    assert diff.tracker_frame == changed_from
    assert diff.expected_frame != diff.actual_frame
    assert diff.expected_frame[:1] == diff.actual_frame[:1] == b"\xc0" and len(diff.expected_frame) > 60
    # the expected frame is the recorded one: it decodes to the live Solution of that frame
    from protocol.sagitta import SagittaReader

    (msg,) = SagittaReader().feed(diff.expected_frame)
    outputs = Recording(path).outputs()
    assert msg.value.n_matched == outputs[changed_from - 1].n_identified
    assert stemu(["replay", "verify", str(path)]) == 1
    out = capsys.readouterr().out
    assert "verify: FAILED" in out and f"tracker frame {changed_from}" in out and "first difference" in out


def test_serve_feeds_the_reference_obc_the_live_session(live):
    """The reference OBC, fed the replay over ptys, sends exactly the bytes it sent live."""
    from emulator.app.session import obc_config
    from emulator.sim.loop import Simulation

    path, scenario = live
    recording = Recording(path)
    sim = Simulation(scenario)
    cfg = obc_config(sim, [0x20, 0x21, 0x22, 0x23], "rw4-12", scenario)
    with ReplayServer(recording, timing="fast") as server:
        paths = server.device_paths
        assert sorted(paths) == ["tracker", "wheels"] and all(p.startswith("/dev/") for p in paths.values())
        cfg["solution_timeout_s"] = 3.0
        obc = subprocess.Popen([sys.executable, "-m", "firmware_bridge.reference_obc", "--tracker", paths["tracker"],
                                "--wheels", paths["wheels"], "--config", json.dumps(cfg)],
                               cwd=ROOT, stderr=subprocess.DEVNULL)
        try:
            server.run()
            while server._drain(0.5):  # the last cycle's unacknowledged writes come after the last reply
                pass
        finally:
            obc.kill()
            obc.wait()
        for link in ("tracker", "wheels"):
            live_rx = b"".join(m.value for m in recording.link_bytes(link, "rx"))
            assert bytes(server.received[link]) == live_rx, link


def test_serve_delivers_the_live_attitudes_to_the_obc_driver(live):
    """Attitudes decoded by the reference OBC's Sagitta driver from ``replay serve`` (original
    timing) equal the live run's tracker outputs, expressed in the body frame as on the wire."""
    import serial

    from firmware_bridge.reference_obc.drivers import SagittaClient

    path, scenario = live
    recording = Recording(path)
    outputs = [o for o in recording.outputs()]
    with ReplayServer(recording, timing="original", only=["tracker"]) as server:
        port = serial.Serial(server.device_paths["tracker"], timeout=0.05)
        try:
            server.start()
            client = SagittaClient(port)
            solutions = []
            while (got := client.next_solution(1.0)) is not None:
                solutions.append(got[0])
            assert server.wait(5)
        finally:
            port.close()
    body_from_sensor = Rotation.from_quat([1.0, 0.0, 0.0, 0.0])  # the hold scenario's default mount
    # every output from the subscription on is pushed: the Solutions are the outputs' tail (in
    # real time the subscription lands before or after frame 1's push, as the wall clock falls)
    assert len(outputs) - 1 <= len(solutions) <= len(outputs) and len(solutions) >= 13
    pushed = outputs[len(outputs) - len(solutions):]
    for sol, out in zip(solutions, pushed, strict=True):
        assert sol.valid == out.valid
        expected = (body_from_sensor * Rotation.from_quat(out.quaternion_xyzw)).as_matrix()
        assert sol.body_from_icrf == pytest.approx(expected, abs=1e-6)  # A(q_i2b), the OBC's own reading


def test_truncated_recording_verifies_up_to_its_last_chunk(live, tmp_path, capsys):
    path, _ = live
    recording = Recording(path)
    cut = tmp_path / "cut.mcap"
    # re-write the live recording in small chunks, then cut it mid-way
    # (no wall-clock flushes: re-reading the recording for each frame can take longer than 0.5 s)
    with Recorder(tmp_path / "chunked.mcap", recording.scenario, metadata=dict(recording.metadata),
                  flush_interval_s=3600) as rec:
        sent = 0
        for m in recording:
            if m.kind == "bytes":
                rec.on_bytes(m.link, m.direction, m.value, m.t_ns, m.wall_ns)
            elif m.kind in ("truth", "output"):
                if m.kind == "output":
                    truth = next(t for t in recording.truth() if t.t_ns == m.t_ns)
                    from emulator.sim.loop import FrameResult

                    rec.on_frame(FrameResult(m.value, truth), wall_ns=m.wall_ns)
                    sent += 1
                    if sent % 4 == 0:
                        rec.flush()
    data = (tmp_path / "chunked.mcap").read_bytes()
    cut.write_bytes(data[: int(len(data) * 0.6)])
    with pytest.warns(RecordingTruncatedWarning):
        result = verify_recording(cut)
    assert result.ok, result.lines()
    assert 4 <= result.frames < len(recording.outputs()) and result.frames % 4 == 0
    assert stemu(["replay", "verify", str(cut)]) == 0
    out = capsys.readouterr().out
    assert out.count("warning:") == 1 and "last intact chunk" in out


def test_bad_recordings_and_links_give_one_clear_line(tmp_path, live, capsys):
    foreign = tmp_path / "foreign.mcap"
    foreign.write_bytes(b"PK\x03\x04 a zip file, not MCAP")
    assert stemu(["replay", "verify", str(foreign)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not an MCAP recording" in err[0]
    assert stemu(["replay", "serve", str(tmp_path / "missing.mcap")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no such recording" in err[0]
    path, _ = live
    assert stemu(["replay", "serve", str(path), "--link", "bogus://x"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unknown link scheme 'bogus'" in err[0]
    assert stemu(["replay", "serve", str(path), "--link", "serial:///dev/no-such-tty"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no-such-tty" in err[0]


def test_pytest_plugin_serves_a_replay_on_a_pty(live, tmp_path):
    path, _ = live
    test_file = tmp_path / "test_user_suite.py"
    test_file.write_text(textwrap.dedent(f"""
        import os, serial
        from protocol.sagitta import SagittaReader

        def test_reads_recorded_tracker(stemu_replay):
            replay = stemu_replay({str(path)!r}, timing="original", only=["tracker"])
            dev = replay.device_paths["tracker"]
            assert os.path.exists(dev)
            port = serial.Serial(dev, timeout=0.2)
            reader, frames = SagittaReader(), []
            while not replay.wait(0) or port.in_waiting:
                frames += reader.feed(port.read(4096))
            port.close()
            assert len(frames) >= 13
    """))
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q",  # the plugin loads through its pytest11 entry point
                           "-p", "no:cacheprovider", str(test_file)], cwd=ROOT, capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "1 passed" in proc.stdout


def test_replay_server_rejects_bad_options(live):
    path, _ = live
    with pytest.raises(ValueError, match="timing"):
        ReplayServer(path, timing="slow")
    with pytest.raises(ValueError, match="idle_s"):
        ReplayServer(path, timing="fast", idle_s=0)
    from firmware_bridge.errors import BridgeError

    with pytest.raises(BridgeError, match="no link 'gyro'"):
        ReplayServer(path, {"gyro": "pty://"})


def test_recorded_bytes_are_the_spied_bytes(live):
    """The recording holds every byte both ways: the counts equal the session's link statistics."""
    path, _ = live
    recording = Recording(path)
    rx = sum(len(m.value) for m in recording.link_bytes("tracker", "rx"))
    tx = sum(len(m.value) for m in recording.link_bytes("tracker", "tx"))
    assert rx > 0 and tx > 0
    assert np.all(np.diff([m.t_ns for m in recording.link_bytes("wheels", "rx")]) >= 0)
    assert Recording(path).metadata["pacing"] == "lockstep"


def test_pytest_plugin_starts_the_emulator_on_stable_ptys(tmp_path):
    """``start_emulator`` (the ``stemu_emulator`` fixture's worker): ``stemu run`` in its own
    process, links on stable pty paths; a flight computer opens them and reads solutions."""
    import serial

    from emulator.app.pytest_plugin import start_emulator
    from firmware_bridge.reference_obc.drivers import SagittaClient

    emu = start_emulator("hold", tmp_path / "emu", links=["tracker", "wheels"], duration_s=4.0)
    try:
        assert sorted(emu.device_paths) == ["tracker", "wheels"]
        port = serial.Serial(emu.device_paths["tracker"], timeout=0.1)
        try:
            client = SagittaClient(port)
            booted = any(client.boot() for _ in range(5))  # retried: see the pty first-connect race
            assert booted and client.subscribe(24)
            got = client.next_solution(5.0)
            assert got is not None and got[0].valid and got[1] >= 1_774_008_000_000_000  # Unix us, from the epoch
        finally:
            port.close()
    finally:
        code = emu.stop()
    assert code in (0, 1, 130, -2), emu.log()
