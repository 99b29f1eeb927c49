"""`stemu run --record/--images`, the scenario's camera timing, and the service-time stamps of bytes."""

from __future__ import annotations

import argparse
from pathlib import Path

from emulator.app.commands import cli_run
from emulator.app.recording import Recording
from emulator.app.replay import verify_recording

ROOT = Path(__file__).resolve().parents[3]

SCENARIO = """
name = "timing"
seed = 9
duration_s = 1.0

[spacecraft]
initial_attitude_xyzw = [-0.66907604, 0.07268492, 0.0, 0.73963109]

[tracker]
interval_s = 0.2
exposure_s = 0.08
latency_s = 0.03

[links]
tracker = "pty://"
wheels = "pty://"

[flight_computer]
kind = "reference"
controller = "hold"
"""


def test_run_records_images_with_the_scenario_timing_and_stamps_bytes_with_the_service_time(tmp_path, capsys):
    path = tmp_path / "timing.toml"
    path.write_text(SCENARIO)
    rec_path = tmp_path / "run.mcap"
    args = argparse.Namespace(scenario=str(path), link=[], pacing="lockstep", record=str(rec_path), images=True,
                              duration=None, obc=None)
    assert cli_run(args) == 0
    assert f"recorded to {rec_path} (with images)" in capsys.readouterr().out
    rec = Recording(rec_path)
    outputs = rec.outputs()
    # the scenario's 0.2 s interval (not the Sagitta default 0.1 s), in whole microseconds
    assert [o.t_ns for o in outputs] == [k * 200_000_000 for k in range(6)]
    images = rec.messages("image")
    assert len(images) == len(outputs) and images[0].value.dtype.kind == "u"
    assert rec.metadata["images"] == "true"
    t_out = {m.extra["t_out_ns"] for m in rec.messages("output")}
    assert t_out == {k * 200_000_000 + 40_000_000 + 30_000_000 for k in range(6)}
    # telemetry goes out at t_out, the service time; the flight computer's replies are stamped
    # with the service time at which the emulator read them: its turn starts when the pushed
    # telemetry has crossed the 115200-baud wire (10 bits a byte: n * 86805.5 ns after t_out),
    # or 0 before the first push
    tx = rec.link_bytes("tracker", "tx")
    assert {m.t_ns for m in tx[-6:]} <= t_out
    pushed = {m.t_ns: len(m.value) for m in tx if m.t_ns in t_out and len(m.value) >= 87}  # Solution frames
    assert len(pushed) >= 5
    turns = {t + n * 10 * 10**9 // 115200 for t, n in pushed.items()} | (t_out - set(pushed))
    rx = {m.t_ns for m in rec.link_bytes("wheels", "rx")}
    assert rx <= turns | {0} and len(rx & turns) >= 5
    result = verify_recording(rec)
    assert result.ok, "\n".join(result.lines())


def test_full_image_every_records_full_frames_and_replays_byte_for_byte(tmp_path, capsys):
    """`--images --full-image-every 1`: every recorded image is a full frame (windowed TRACKING
    frames included), and the replay without the extra renders gives the same outbound bytes."""
    import numpy as np

    path = tmp_path / "timing.toml"
    path.write_text(SCENARIO.replace("duration_s = 1.0", "duration_s = 2.0"))
    rec_path = tmp_path / "run.mcap"
    args = argparse.Namespace(scenario=str(path), link=[], pacing="lockstep", record=str(rec_path), images=True,
                              duration=None, obc=None, full_image_every=1)
    assert cli_run(args) == 0
    rec = Recording(rec_path)
    outputs = rec.outputs()
    assert sum(o.readout == "tracking" for o in outputs) >= 3  # windowed frames were recorded
    images = rec.messages("image")
    assert len(images) == len(outputs)
    for m in images:  # the sky everywhere, not zeros outside the windows
        assert np.count_nonzero(m.value == 0) < 0.01 * m.value.size
    result = verify_recording(rec)
    assert result.ok, "\n".join(result.lines())
