"""Several tracker heads in a session: each head's device on its own link, the reference flight
computer reading every head, per-head recording topics, and ``replay verify`` byte for byte."""

from __future__ import annotations

import math

import numpy as np
import pytest

from emulator.app.record import record_session
from emulator.app.recording import Recording
from emulator.app.replay import verify_recording
from emulator.app.session import run_session
from emulator.sim.scenario import scenario_from_dict
from firmware_bridge import BridgeError

ORION = [-0.66907604, 0.07268492, 0.0, 0.73963109]
MOUNT_B = [math.sqrt(3) / 2, 0.0, 0.0, 0.5]  # the default mount turned -60 deg about body x (R_x(120))


def _scenario(tag: str, device_b: str = "sagitta", kind: str = "reference", timeline=None):
    return scenario_from_dict({
        "name": "two", "seed": 5, "duration_s": 2.0,
        "spacecraft": {"initial_attitude_xyzw": ORION},
        "trackers": [{"name": "a", "link": "tracker"},
                     {"name": "b", "link": "tracker_b", "device": device_b, "body_from_sensor_xyzw": MOUNT_B}],
        "links": {"tracker": f"mem://{tag}-a?baud=115200", "tracker_b": f"mem://{tag}-b?baud=115200",
                  "wheels": f"mem://{tag}-w?baud=115200"},
        "flight_computer": {"kind": kind, "controller": "hold"},
        "timeline": timeline or [],
    })


def test_two_sagittas_fly_in_process_record_per_head_and_replay_byte_for_byte(tmp_path):
    """Head a is blinded from 0.55 s: the flight computer keeps its filter on head b (the first
    valid head), every cycle has a measurement, and the run replays byte for byte."""
    blind = [{"t_s": 0.55, "event": "sun_in_fov", "duration_s": 10.0, "head": "a"}]
    scenario = _scenario(f"rec{id(tmp_path)}", timeline=blind)
    obcs = []
    path = tmp_path / "two.mcap"
    summary = record_session(scenario, path, obc_in_process=True, on_obc=obcs.append, print_links=None)
    assert summary.loop.timed_out is None and summary.frames == 21
    fc = obcs[0].fc
    recording = Recording(path)
    out_a, out_b = recording.outputs(), recording.outputs("b")
    assert len(out_a) == len(out_b) == 21
    assert [o.valid for o in out_a] == [o.t_ns < 550_000_000 for o in out_a]
    assert all(o.reason == "sun_in_fov" for o in out_a if o.t_ns >= 550_000_000)
    assert all(o.valid for o in out_b)
    # head b's truth is recorded beside head 0's
    truths = [m.value for m in recording if m.kind == "head_truth"]
    assert len(truths) == 21 and all(t["head"] == "b" and t["blinded_by"] is None for t in truths)
    # the flight computer used head a while it was valid and head b throughout (frame 0 goes by
    # before it has booted the heads: each head pushes 20 Solutions)
    assert summary.loop.frames_pushed == 2 * 20 and fc.cycles == 20
    assert fc.head_updates == [sum(o.valid for o in out_a[1:]), 20]
    assert fc.filter.measurements == 20
    # it configured both heads over their own links (boot, mounting, subscription)
    assert recording.link_bytes("tracker_b", "rx") and recording.link_bytes("tracker_b", "tx")
    result = verify_recording(path)
    assert result.ok, "\n".join(result.lines())
    assert result.bytes_compared["tracker_b"] > 0 and result.bytes_compared["tracker"] > 0


def test_the_flight_computer_gets_every_head_mount_in_its_configuration():
    scenario = _scenario(f"cfg{id(object())}")
    configs = []
    run_session(scenario, pacing="lockstep", obc_in_process=True, on_obc=lambda o: configs.append(o.cfg),
                print_links=None, duration_s=0.2)
    heads = configs[0]["heads"]
    assert [h["name"] for h in heads] == ["a", "b"]
    assert np.allclose(heads[0]["body_from_sensor_xyzw"], [1.0, 0.0, 0.0, 0.0], atol=1e-9)
    assert np.allclose(heads[1]["body_from_sensor_xyzw"], MOUNT_B, atol=1e-9)


def test_a_sagitta_and_an_st16_on_one_spacecraft_each_get_their_device():
    lines = []
    scenario = _scenario(f"mix{id(lines)}", device_b="st16", kind="none")
    summary = run_session(scenario, pacing="lockstep", print_links=lines.append)
    assert summary.frames == 21
    kinds = {line.split()[0]: line.split()[1] for line in lines}
    assert kinds["tracker"] == "sagitta" and kinds["tracker_b"] == "st16"


def test_the_reference_flight_computer_refuses_an_st16_head_naming_it():
    scenario = _scenario(f"ref{id(object())}", device_b="st16")
    with pytest.raises(BridgeError, match=r"trackers\[1\]\.device \('b'\) = 'sagitta'"):
        run_session(scenario, pacing="lockstep", obc_in_process=True, print_links=None)
