"""Closed loop over real pseudo-terminals: the reference OBC in its own process, lockstep pacing.

Pointing error is scored against the MuJoCo truth (body_from_icrf vs the commanded target).
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest
import serial
from scipy.spatial.transform import Rotation

from emulator.app.session import run_session, tracker_device
from emulator.sim.scenario import scenario_from_dict
from firmware_bridge import RealTimePacer, open_link
from firmware_bridge.closed_loop import ClosedLoop
from firmware_bridge.endpoints import TrackerEndpoint
from protocol import sagitta
from protocol.sagitta_params import Subscription

START_XYZW = (1.0, 0.0, 0.0, 0.0)  # tracker boresight (body -Z) toward the north celestial pole
ARCSEC = 180 / math.pi * 3600


def _target(angle_deg: float) -> tuple[float, ...]:
    r = Rotation.from_rotvec(np.radians(angle_deg) * np.array([0.0, 0.6, 0.8])) * Rotation.from_quat(START_XYZW)
    q = r.as_quat()
    return tuple(float(x) for x in (q if q[3] >= 0 else -q))


def _scenario(duration_s: float, **fc) -> object:
    spacecraft = fc.pop("spacecraft", {})
    return scenario_from_dict({
        "name": "closed-loop-test", "seed": 5, "duration_s": duration_s,
        "spacecraft": {"initial_attitude_xyzw": list(START_XYZW), "gravity_gradient": False, **spacecraft},
        "links": {"tracker": "pty://", "wheels": "pty://"},
        "flight_computer": {"kind": "reference", **fc},
    })


def fly_slew_30_deg(out, duration_s: float) -> tuple:
    """A 30 deg slew with the reference OBC over ptys (background job): (target, timed-out message,
    valid and all frames, rows of (t s, pointing error arcsec), the OBC's stderr)."""
    target = _target(30.0)
    rows = []

    def on_frame(result, _t):
        err = Rotation.from_quat(result.truth.body_from_icrf_xyzw) * Rotation.from_quat(target).inv()
        rows.append((result.truth.t_ns * 1e-9, err.magnitude() * ARCSEC))

    with open(out / "obc.log", "w") as obc_log:
        summary = run_session(_scenario(duration_s, controller="slew", target_xyzw=list(target)), pacing="lockstep",
                              on_frame=on_frame, obc_stderr=obc_log, print_links=None)
    return summary.loop.timed_out, summary.loop.valid, summary.loop.frames, rows, (out / "obc.log").read_text()


@pytest.mark.background(fly_slew_30_deg, 60.0)
def test_slew_30_deg_settles_below_30_arcsec_and_stays(background):
    timed_out, valid, frames, rows, obc_log = background
    assert timed_out is None, obc_log[-2000:]
    t, err = np.array(rows).T
    assert err[0] == pytest.approx(30 * 3600, rel=1e-3)
    above = np.nonzero(err >= 30.0)[0]
    settle_t = t[above[-1] + 1] if above.size else t[0]
    assert settle_t < t[-1] - 10.0, f"never settled below 30 arcsec for 10 s; last error {err[-1]:.1f}"
    assert valid > 0.8 * frames


def fly_tumble(out, rate_deg_s: float) -> tuple:
    """A tumble at ``rate_deg_s`` detumbled by the reference OBC over ptys, 40 s (background job):
    (timed-out message, rows of (t s, |rate| rad/s, tracker valid), the OBC's stderr)."""
    rate = np.radians(rate_deg_s) * np.array([0.6, -0.48, 0.64])
    rows = []

    def on_frame(result, _t):
        rows.append((result.truth.t_ns * 1e-9, np.linalg.norm(result.truth.rate_body_rad_s), result.output.valid))

    with open(out / "obc.log", "w") as obc_log:
        summary = run_session(
            _scenario(40.0, controller="detumble",
                      spacecraft={"initial_rate_deg_s": np.degrees(rate).tolist()}),
            pacing="lockstep", on_frame=on_frame, obc_stderr=obc_log, print_links=None)
    return summary.loop.timed_out, rows, (out / "obc.log").read_text()


@pytest.mark.background(fly_tumble, 1.0)
def test_tumble_1_deg_s_is_detumbled_and_lock_recovered(background):
    timed_out, rows, obc_log = background
    assert timed_out is None, obc_log[-2000:]
    t, w, valid = np.array(rows).T
    assert np.degrees(w[0]) == pytest.approx(1.0, rel=0.02)
    last = t > t[-1] - 5.0
    assert np.degrees(w[last]).max() < 0.02  # rate under 0.02 deg/s over the last 5 s
    assert valid[last].all()                  # and the tracker holds a valid solution


def test_obc_that_never_answers_gets_a_clear_lockstep_timeout(capsys):
    scenario = _scenario(5.0)
    summary = run_session(scenario, pacing="lockstep", obc="external", reply_timeout_s=0.3, print_links=None)
    assert summary.loop.frames == 0
    assert "lockstep frame" in summary.loop.timed_out
    assert "WRITE FILE to every wheel" in summary.loop.timed_out
    assert "0.3 s" in summary.loop.timed_out


def _subscribe(path: str) -> serial.Serial:
    port = serial.Serial(path, 115200, timeout=0.2)
    port.write(sagitta.encode_boot(1) + sagitta.encode_set_parameter(Subscription.of(24)))
    return port


def _solutions(port: serial.Serial, n: int, timeout_s: float = 120.0) -> int:  # ends at n: only a failure waits
    reader = sagitta.SagittaReader()
    got = 0
    deadline = time.monotonic() + timeout_s
    while got < n and time.monotonic() < deadline:
        got += sum(isinstance(m, sagitta.TelemetryReply) and m.tlm_id == 24 for m in reader.feed(port.read(4096)))
    return got


def test_unplugging_the_obc_then_reconnecting_resumes_the_stream():
    from emulator.sim.loop import Simulation

    scenario = _scenario(60.0)
    sim = Simulation(scenario)
    link = open_link("pty://", name="tracker")
    tracker = TrackerEndpoint("tracker", link, tracker_device(scenario))
    stop = threading.Event()
    loop = ClosedLoop(sim, tracker, [], RealTimePacer(), reply="none")
    sim.done = stop.is_set  # end the run from the test
    runner = threading.Thread(target=loop.run)
    runner.start()
    try:
        port = _subscribe(link.device_path)
        assert _solutions(port, 3) >= 3
        port.close()  # unplug
        time.sleep(0.5)
        frames_before = tracker.frames_out
        port = serial.Serial(link.device_path, 115200, timeout=0.2)  # plug back in, no re-subscription
        assert _solutions(port, 3) >= 3
        port.close()
        assert tracker.frames_out > frames_before
        assert link.stats.disconnects >= 1 and link.stats.bytes_dropped > 0
    finally:
        stop.set()
        runner.join(30)
        link.close()
    assert not runner.is_alive()
