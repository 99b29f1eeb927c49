"""Every shipped scenario runs (lockstep), shows what its description says, and replays byte for byte.

Each test records the scenario as shipped through the live session (reference flight computer
over ptys, or a polling flight computer for ``st16-poll``), checks the description's claim
against the recorded **truth** (not the tracker's own word), then re-runs the recording with
``replay verify`` and requires identical outbound bytes. For the long scenarios (``VERIFY_S``) the
replay re-runs the recording's first seconds, cut after a tracker output the way a run stopped
there records it: the gyro's start-up and the MEKF taking over, the attitude command, the slew
above the tracker's limit with the tracker lost and (``gyro-slew``) its reacquisition, the first
seconds of a blinding (one head, both heads). The end of a blinding is replayed in ``faults``,
which (like every short scenario) is replayed whole; every figure of the long scenarios is still
checked on the full run.
"""

from __future__ import annotations

import json
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from emulator.app.cli import main as stemu
from emulator.app.record import record_session
from emulator.app.recording import Recording, epoch_unix_ns
from emulator.app.replay import verify_recording
from emulator.sim.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[3]
SCENARIOS = ROOT / "scenarios"
SHIPPED = ("hold", "slew", "detumble", "sun-exclusion", "high-rate", "st16-poll", "faults", "gyro-slew",
           "two-heads", "two-heads-coast")
# replay verify covers the first seconds of these (the full run's figures are checked on the full run)
VERIFY_S = {"gyro-slew": 17.0, "high-rate": 17.0, "two-heads": 24.0, "two-heads-coast": 19.0}


def _deg(rotation: Rotation) -> float:
    return float(np.degrees(rotation.magnitude()))


def _frames(recording: Recording) -> list[tuple]:
    truth = {t.t_ns: t for t in recording.truth()}
    return [(o, truth[o.t_ns]) for o in recording.outputs()]


def _sun_angle_deg(truth) -> float:
    boresight = Rotation.from_quat(truth.sensor_from_icrf_xyzw).inv().apply([0.0, 0.0, 1.0])
    return float(np.degrees(np.arccos(np.clip(np.dot(boresight, truth.sun_icrf), -1.0, 1.0))))


def _rate_deg_s(truth) -> float:
    return float(np.degrees(np.linalg.norm(truth.rate_body_rad_s)))


def _error_deg(out, truth) -> float:
    return _deg(Rotation.from_quat(out.quaternion_xyzw) * Rotation.from_quat(truth.sensor_from_icrf_xyzw).inv())


def check_hold(scenario, frames) -> None:
    assert all(o.valid for o, _ in frames)
    assert max(_error_deg(o, t) for o, t in frames) < 60 / 3600
    first = Rotation.from_quat(frames[0][1].body_from_icrf_xyzw)
    assert max(_deg(Rotation.from_quat(t.body_from_icrf_xyzw) * first.inv()) for _, t in frames) < 0.01


def check_slew(scenario, frames) -> None:
    target = Rotation.from_quat(scenario.flight_computer.target_xyzw)
    start = _deg(Rotation.from_quat(frames[0][1].body_from_icrf_xyzw) * target.inv())
    end = _deg(Rotation.from_quat(frames[-1][1].body_from_icrf_xyzw) * target.inv())
    assert start == pytest.approx(2.0, abs=0.01)
    assert end < start / 3
    assert all(o.valid for o, _ in frames[1:])
    peak = max(_rate_deg_s(t) for _, t in frames)
    assert 0.2 < peak < 0.45
    # it turned about the commanded axis: the remaining error is about the same axis
    axis = (target * Rotation.from_quat(frames[0][1].body_from_icrf_xyzw).inv()).as_rotvec()
    left = (target * Rotation.from_quat(frames[-1][1].body_from_icrf_xyzw).inv()).as_rotvec()
    assert np.degrees(np.arccos(np.dot(axis, left) / np.linalg.norm(axis) / np.linalg.norm(left))) < 10


def check_detumble(scenario, frames) -> None:
    start, end = _rate_deg_s(frames[0][1]), _rate_deg_s(frames[-1][1])
    assert start == pytest.approx(0.44, abs=0.01)
    assert end < 0.05 and end < start / 10


def check_sun_exclusion(scenario, frames) -> None:
    angles = np.array([_sun_angle_deg(t) for _, t in frames])
    assert angles[0] == pytest.approx(42.5, abs=0.1) and angles[-1] < 39.5
    far = [o for (o, _), a in zip(frames, angles, strict=True) if a > 42.0]
    near = [o for (o, _), a in zip(frames, angles, strict=True) if a < 40.0]
    assert len(far) >= 10 and len(near) >= 5
    assert all(o.valid for o in far)
    assert all(not o.valid and o.reason == "sun_in_fov" for o in near)


def check_st16_poll(scenario, frames, polled) -> None:
    from protocol.st16 import ReturnCode

    truth = {t.t_ns: t for _, t in frames}
    assert len(polled) >= len(frames) // 2
    consistent = [r for r in polled if r.return_code & ReturnCode.CONSISTENT_SOLUTION]
    assert len(consistent) >= 0.8 * len(polled)
    sequences = [r.sequence for r in polled]
    assert sequences == sorted(sequences) and sequences[-1] >= len(frames) - 2
    for r in consistent:
        t = truth[round(r.epoch * 1e9)]
        # the wire quaternion is passive (COSMOS q* v q): scipy's icrf_from_sensor, the inverse
        err = _deg(Rotation.from_quat(r.quaternion_xyzw).inv() * Rotation.from_quat(t.sensor_from_icrf_xyzw).inv())
        assert err < 0.02


def record_live(scenario, path, **kwargs):
    """``record_session`` once: the pty start-up race the old retry covered is fixed in
    ``firmware_bridge/pty_link.py`` (reconnect flushes only output), so a timeout is a failure."""
    return record_session(scenario, path, print_links=None, obc_stderr=subprocess.DEVNULL, **kwargs)


def check_faults(scenario, frames, recording, decoded_t_ns) -> None:
    events = [(m.t_ns, *m.value) for m in recording.messages("event")]
    names = [n for _, n, _ in events]
    by_t = {o.t_ns: (o, t) for o, t in frames}
    sun = [o for o, _ in frames if 1.2e9 <= o.t_ns < 1.5e9]
    assert len(sun) == 3 and all(not o.valid and o.reason == "sun_in_fov" for o in sun)
    burst = [(o, t) for o, t in frames if 0.5e9 <= o.t_ns < 1.0e9]
    assert len(burst) == 5 and all(o.valid and _error_deg(o, t) < 60 / 3600 for o, t in burst)
    dropped = [t for t, n, _ in events if n == "frame_dropped"]
    assert dropped == [1_800_000_000, 1_900_000_000] and not set(dropped) & set(by_t)
    corrupted = [(t, f) for t, n, f in events if n == "bytes_corrupted"]
    assert len(corrupted) == 2 and all(f["telemetry"] and len(f["bits"]) == 1 for _, f in corrupted)
    half_and_latency = round((scenario.tracker.exposure_s / 2 + scenario.tracker.latency_s) * 1e9)
    corrupted_frames = {t - half_and_latency for t, _ in corrupted}
    held = [f for _, n, f in events if n == "bytes_held"]
    assert len(held) == 6 and all(f["telemetry"] for f in held)
    # before the power cycle the flight computer decoded every pushed frame except the corrupted ones
    # (delayed and baud-skewed frames arrive late but intact)
    before = {t for t in by_t if 0 < t < 3.5e9}  # the flight computer subscribes during frame 0
    assert {t for t in decoded_t_ns if t < 3.5e9} == before - corrupted_frames
    assert "tracker_power_cycle" in names
    after = sorted(t for t in decoded_t_ns if t >= 3.5e9)
    assert after and after[0] <= 4.5e9 and by_t[after[0]][0].valid
    target = Rotation.from_quat(scenario.timeline[-1].params["target_xyzw"])
    err = [(t.t_ns, _deg(Rotation.from_quat(t.body_from_icrf_xyzw) * target.inv())) for _, t in frames]
    assert all(e > 0.29 for t, e in err if t <= 4.0e9)
    assert err[-1][1] < 0.2


def check_gyro_slew(scenario, frames) -> None:
    """Through the 5 deg/s part the tracker has no valid frame; 30 s after it, and to the end of
    the run, the truth is within 30 arcsec of the commanded target (``gyro-slew``, ``high-rate``)."""
    target = Rotation.from_quat(scenario.timeline[-1].params["target_xyzw"])
    t = np.array([tr.t_ns for _, tr in frames]) * 1e-9
    rate = np.array([_rate_deg_s(tr) for _, tr in frames])
    err = np.array([_deg(Rotation.from_quat(tr.body_from_icrf_xyzw) * target.inv()) * 3600 for _, tr in frames])
    fast = rate > 3.0
    assert rate.max() > 4.8  # the slew reached 5 deg/s (the controller's limit)
    t_end = t[fast].max()  # the end of the part the tracker cannot follow
    # the tracker lost lock: most frames above 4 deg/s are invalid, so the gyro carried the attitude
    faster = rate > 4.0
    assert sum(1 for (o, _), f in zip(frames, faster, strict=True) if f and not o.valid) > 0.8 * faster.sum()
    # the first frame from which the error stays below 30 arcsec to the end
    outside = np.flatnonzero(err >= 30.0)
    assert outside.size and outside.max() + 1 < len(t), "never settled below 30 arcsec"
    t_settle = t[outside.max() + 1]
    assert t_settle - t_end < 30.0
    assert t[-1] - t_settle > 3.0  # and it stayed there for seconds, not one frame


def check_two_heads(scenario, frames, recording, estimates) -> None:
    """The Sun blinds head a for 60 s: head b and the gyro carry the attitude, pointing (truth against
    the held target) stays below 30 arcsec in every frame, and the flight computer's attitude
    knowledge (its MEKF estimate against the truth) is better with both heads than with one."""
    blind = scenario.timeline[0]
    start, end = blind.window_ns()
    target = Rotation.from_quat(scenario.flight_computer.target_xyzw)
    pointing = [_deg(Rotation.from_quat(tr.body_from_icrf_xyzw) * target.inv()) * 3600 for _, tr in frames]
    assert max(pointing) < 30.0, f"pointing reached {max(pointing):.1f} arcsec"
    inside = [o for o, _ in frames if start <= o.t_ns < end]
    assert len(inside) == 600 and all(not o.valid and o.reason == "sun_in_fov" for o in inside)
    outside = [o for o, _ in frames if not start <= o.t_ns < end]
    assert sum(o.valid for o in outside) >= 0.95 * len(outside)
    head_b = recording.outputs("b")
    assert len(head_b) == len(frames) and sum(o.valid for o in head_b) >= 0.95 * len(head_b)
    truth = {tr.t_ns: Rotation.from_quat(tr.body_from_icrf_xyzw) for _, tr in frames}
    errors: dict[int, list[float]] = {1: [], 2: []}
    for t_ns, estimator, n_valid, q in estimates:
        assert estimator == "mekf" or t_ns < 6e9  # the MEKF flies from the gyro's start-up on
        if estimator == "mekf" and t_ns in truth and n_valid:
            errors[n_valid].append((Rotation.from_quat(q) * truth[t_ns].inv()).magnitude() * 206264.806)
    rms = {n: float(np.sqrt(np.mean(np.square(e)))) for n, e in errors.items()}
    assert len(errors[1]) >= 590 and len(errors[2]) >= 300
    assert rms[2] < rms[1], f"two heads {rms[2]:.2f} arcsec rms, one head {rms[1]:.2f}"


def _estimates(out, scenario) -> list[tuple]:
    """The reference OBC's estimate log: (t_ns, estimator, heads valid, body_from_icrf x y z w) per cycle."""
    epoch_us = round(epoch_unix_ns(scenario.epoch_utc) / 1000)
    rows = [r.split() for r in (out / "estimates.txt").read_text().split("\n") if r.strip()]
    return [((int(r[0]) - epoch_us) * 1000, r[1], int(r[2]), [float(v) for v in r[3:]]) for r in rows]


def check_two_heads_coast(scenario, frames, recording, estimates) -> None:
    """Both heads blinded for 60 s: the MEKF carries the attitude on the gyro alone (every cycle of the
    coast flies on it, with no head valid), the heads reacquire within 2 s of the end, and pointing
    is below 30 arcsec from 5 s after it to the end. (The coast's drift against the configured ARW
    and bias instability, within 2 sigma of the prediction, is checked where the gyro is tested.)"""
    start, end = scenario.timeline[0].window_ns()
    outputs = {"a": [o for o, _ in frames], "b": recording.outputs("b")}
    for name, outs in outputs.items():
        assert len(outs) == len(frames)
        coast = [o for o in outs if start <= o.t_ns < end]
        assert len(coast) == 600 and all(not o.valid and o.reason == "sun_in_fov" for o in coast), name
        back = [o.t_ns for o in outs if o.t_ns >= end and o.valid]
        assert back and back[0] - end <= 2e9, name
        after = [o for o in outs if o.t_ns >= back[0]]
        assert sum(o.valid for o in after) >= 0.95 * len(after), name
    coast_cycles = [e for e in estimates if start + 1e9 <= e[0] < end]
    assert len(coast_cycles) >= 580 and all(e[1] == "mekf" and e[2] == 0 for e in coast_cycles)
    assert any(e[2] == 2 for e in estimates if e[0] >= end)  # both heads update the MEKF again
    target = Rotation.from_quat(scenario.flight_computer.target_xyzw)
    settled = [_deg(Rotation.from_quat(tr.body_from_icrf_xyzw) * target.inv()) * 3600 for _, tr in frames
               if tr.t_ns >= end + 5e9]
    assert settled and max(settled) < 30.0, f"pointing reached {max(settled):.1f} arcsec after the coast"


def first_seconds(path: Path, seconds: float, out: Path) -> Path:
    """The recording ``path`` cut right after head 0's last tracker output at or before ``seconds``
    (every record copied in file order up to there): what a run stopped after that frame records."""
    from mcap.stream_reader import StreamReader
    from mcap.writer import Writer

    cut_ns = round(seconds * 1e9)
    records, channels, last = [], {}, None
    with path.open("rb") as fobj:
        for rec in StreamReader(fobj).records:  # up to the first output after the cut
            kind = type(rec).__name__
            if kind == "Channel":
                channels[rec.id] = rec.topic
            elif kind == "Message" and channels[rec.channel_id] == "/tracker/output":
                if json.loads(rec.data)["t_ns"] > cut_ns:
                    break
                last = len(records)
            records.append(rec)
        else:
            raise AssertionError(f"{path} ends before {seconds} s")
    assert last is not None
    with out.open("wb") as fobj:
        writer = Writer(fobj)
        schemas, chans = {0: 0}, {}
        for rec in records[:last + 1]:
            kind = type(rec).__name__
            if kind == "Header":
                writer.start(profile=rec.profile, library=rec.library)
            elif kind == "Schema":
                schemas[rec.id] = writer.register_schema(rec.name, rec.encoding, rec.data)
            elif kind == "Channel":
                chans[rec.id] = writer.register_channel(rec.topic, rec.message_encoding, schemas[rec.schema_id],
                                                        dict(rec.metadata))
            elif kind == "Message":
                writer.add_message(chans[rec.channel_id], rec.log_time, rec.data, rec.publish_time, rec.sequence)
            elif kind == "Attachment":
                writer.add_attachment(rec.create_time, rec.log_time, rec.name, rec.media_type, rec.data)
            elif kind == "Metadata":
                writer.add_metadata(rec.name, dict(rec.metadata))
        writer.finish()
    return out


CHECKS = {"hold": check_hold, "gyro-slew": check_gyro_slew, "slew": check_slew, "detumble": check_detumble,
          "sun-exclusion": check_sun_exclusion, "high-rate": check_gyro_slew}


class _St16Poller(threading.Thread):
    """A polling flight computer: INIT, then READ RESULT (the first 128 bytes) again as soon as
    each reply is in. (An external flight computer paces nothing in lockstep, so a poller that
    paused between polls fell behind once frames took less than its pause.)"""

    def __init__(self, url: str) -> None:
        super().__init__(daemon=True)
        from firmware_bridge.registry import open_link

        self.link = open_link(url, name="poller")
        self.results: list = []
        self.stop = threading.Event()

    def _ask(self, frame: bytes):
        from protocol import nsp
        from protocol.slip import SlipDecoder

        self.link.write(frame)
        decoder, deadline = SlipDecoder(), time.monotonic() + 300  # a loaded machine's slow frame; stop ends it
        while time.monotonic() < deadline and not self.stop.is_set():
            for raw in decoder.feed(self.link.read(4096, timeout=0.05)):
                return nsp.decode(raw)
        return None

    def run(self) -> None:
        from protocol import st16

        while not self.link.connected and not self.stop.is_set():  # the emulator opens its end
            time.sleep(0.01)
        self._ask(st16.encode_init())
        while not self.stop.is_set():
            reply = self._ask(st16.encode_read_result(0, 0x80))
            if reply is None:
                break
            block = st16.decode_result_block(reply)
            result = st16.ST16Result.from_memory(block.data)
            if result.sequence > 0:
                self.results.append(result)
        self.link.close()


def fly_shipped(out: Path, name: str) -> dict:
    """The shipped scenario ``name`` recorded live (background job, ``tests/background_jobs.py``),
    then replayed with ``replay verify``: the whole recording, or (``VERIFY_S``) its first seconds.
    Returns what the test asserts on: the recording's path, the loop's summary, the replay's result."""
    scenario = load_scenario(SCENARIOS / f"{name}.toml")
    path = out / f"{name}.mcap"
    poller = None
    links = {k: "pty://" for k in scenario.links}
    kwargs = {}
    if name == "faults":
        kwargs["obc_overrides"] = {"attitude_log": str(out / "decoded.txt")}
    if name.startswith("two-heads"):
        kwargs["obc_overrides"] = {"estimate_log": str(out / "estimates.txt")}
    if name == "st16-poll":
        links = {"tracker": f"mem://{name}-{id(out)}"}
        poller = _St16Poller(links["tracker"])
        poller.start()
    try:
        summary = record_live(scenario.with_links(links), path, **kwargs)
    finally:
        if poller is not None:
            poller.stop.set()
            poller.join(10)
    flown = {"path": path, "timed_out": summary.loop.timed_out, "dropped": summary.loop.dropped,
             "frames": summary.frames, "polled": None if poller is None else poller.results, "first": None}
    if name in VERIFY_S:  # the first seconds: every frame up to the cut, byte for byte
        flown["first"] = first_seconds(path, VERIFY_S[name], out / f"{name}-first.mcap")
        flown["verify"] = verify_recording(Recording(flown["first"]))
    else:
        flown["verify"] = verify_recording(Recording(path))
    return flown


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.background(fly_shipped, n)) for n in SHIPPED])
def test_shipped_scenario_shows_its_sentence_and_replays_byte_for_byte(name, background):
    scenario = load_scenario(SCENARIOS / f"{name}.toml")
    assert scenario.description.endswith(".") and len(scenario.description) > 60
    flown = background
    out = flown["path"].parent
    assert flown["timed_out"] is None
    recording = Recording(flown["path"])
    frames = _frames(recording)
    expected_frames = 0.9 * scenario.duration_s / scenario.tracker.interval_s
    assert len(frames) + flown["dropped"] == flown["frames"] >= expected_frames
    if flown["polled"] is not None:
        check_st16_poll(scenario, frames, flown["polled"])
    elif name == "faults":
        epoch_us = round(epoch_unix_ns(scenario.epoch_utc) / 1000)
        rows = (out / "decoded.txt").read_text().split("\n")
        decoded = [(int(r.split()[0]) - epoch_us) * 1000 for r in rows if r.strip()]
        check_faults(scenario, frames, recording, decoded)
    elif name == "two-heads":
        check_two_heads(scenario, frames, recording, _estimates(out, scenario))
    elif name == "two-heads-coast":
        check_two_heads_coast(scenario, frames, recording, _estimates(out, scenario))
    else:
        CHECKS[name](scenario, frames)
    result = flown["verify"]
    if name in VERIFY_S:  # the first seconds: every frame up to the cut, byte for byte
        first = Recording(flown["first"])
        n_first = round(VERIFY_S[name] / scenario.tracker.interval_s) + 1
        assert len(first.outputs()) == n_first and first.links() == sorted(scenario.links)
        assert result.ok, "\n".join(result.lines())
        assert result.frames == n_first + sum(1 for m in first.messages("event") if m.value[0] == "frame_dropped")
    else:
        assert result.ok, "\n".join(result.lines())
        assert result.frames == len(frames) + flown["dropped"]
    assert sum(result.bytes_compared.values()) > 0


def test_every_shipped_scenario_validates():
    assert sorted(p.stem for p in SCENARIOS.glob("*.toml")) == sorted(SHIPPED)
    for name in SHIPPED:
        assert stemu(["validate", str(SCENARIOS / f"{name}.toml")]) == 0


@pytest.mark.parametrize(("text", "expected"), [
    ('name = "x"\n[tracker]\ninterval_ss = 0.1\n', "unknown key tracker.'interval_ss'"),
    ('name = "x"\n[[timeline]]\nt_s = -1.0\nevent = "frame_drop"\n', "t_s must be >= 0"),
    ('name = "x"\nduration_s = "long"\n', "duration_s must be a number"),
])
def test_bad_scenarios_give_one_clear_line(tmp_path, capsys, text, expected):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    assert stemu(["validate", str(path)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(path) in err[0] and expected in err[0]


def test_unopenable_link_fails_before_anything_starts(tmp_path, capsys):
    path = tmp_path / "run.mcap"
    scenario = load_scenario(SCENARIOS / "hold.toml").with_links({"tracker": "serial:///dev/no-such-tty"})
    from firmware_bridge.errors import BridgeError

    with pytest.raises(BridgeError, match="no-such-tty"):
        record_session(scenario, path, print_links=None)
    assert Recording(path).message_count == 0  # nothing ran: no frame, no byte


def fly_without_the_gyro(out: Path, name: str) -> tuple:
    """The shipped scenario ``name`` without its gyro, flown in process (background job):
    (scenario, the truth of every frame)."""
    import tomllib

    from emulator.app.session import run_session
    from emulator.sim.scenario import scenario_from_dict

    data = tomllib.loads((SCENARIOS / f"{name}.toml").read_text())
    del data["gyro"], data["links"]["gyro"]
    scenario = scenario_from_dict(data, f"{name} without the gyro")
    rows = []
    run_session(scenario, {"tracker": "mem://hr-tracker?baud=115200", "wheels": "mem://hr-wheels?baud=115200"},
                "lockstep", obc_in_process=True, print_links=None,
                on_frame=lambda r, t: rows.append(r.truth))
    return scenario, rows


@pytest.mark.background(fly_without_the_gyro, "high-rate")
def test_high_rate_needs_the_gyro(background):
    """What the gyro buys in ``high-rate``: the same scenario and flight computer without the
    gyro (tracker only, in process) has no measurement while the tracker is lost above 3 deg/s;
    its model-based coast with the 10 % inertia error overshoots the commanded 5 deg/s, the
    tracker never gets it back, and the pointing never settles (with the gyro it settles, see
    the shipped-scenario test)."""
    scenario, rows = background
    assert scenario.gyro is None and "gyro" not in scenario.links
    target = Rotation.from_quat(scenario.timeline[-1].params["target_xyzw"])
    rate = np.array([_rate_deg_s(tr) for tr in rows])
    err = np.array([_deg(Rotation.from_quat(tr.body_from_icrf_xyzw) * target.inv()) * 3600 for tr in rows])
    assert rate.max() > 6.0  # the commanded limit is 5 deg/s: the coast lost the rate
    assert err[-1] > 3600.0 and np.all(err[-50:] > 30.0)  # more than a degree off at the end
