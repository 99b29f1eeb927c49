"""``stemu run --live`` against a real Foxglove WebSocket client (subprotocol ``foxglove.sdk.v1``).

One lockstep run of a short hold scenario (a ``false_stars`` burst and a dropped frame in its
timeline) in a subprocess, serving on 127.0.0.1 port 0 (the OS picks a free port) and recording
to MCAP at the same time. A client subscribes to every advertised channel and checks what it
receives against independent facts: images that decode to the detector's size, annotations
inside the image, transforms that are unit quaternions and compose to the ``/truth`` attitudes,
counters that add up to the raw bytes. Meanwhile a second client connects and disconnects 20
times (half of them without a closing handshake) and a third sends garbage; the run must end
normally with every frame published, and the recording must have the live view's schemas.
"""

from __future__ import annotations

import asyncio
import base64
import json
import os
import re
import struct
import subprocess
import sys
import textwrap
from pathlib import Path

import cv2
import numpy as np
import pytest
import websockets
from scipy.spatial.transform import Rotation

from emulator.app.live import LiveReplay

ROOT = Path(__file__).resolve().parents[3]
SUBPROTOCOL = "foxglove.sdk.v1"

SCENARIO = textwrap.dedent("""
    name = "live"
    seed = 5
    duration_s = 20.0

    [spacecraft]
    initial_attitude_xyzw = [-0.66907604, 0.07268492, 0.0, 0.73963109]

    [tracker]
    device = "sagitta"
    camera = "paper"
    interval_s = 0.1

    [links]
    tracker = "pty://"
    wheels = "pty://"

    [flight_computer]
    kind = "reference"
    controller = "hold"

    [[timeline]]
    t_s = 0.5
    event = "false_stars"
    count = 4
    duration_s = 0.3

    [[timeline]]
    t_s = 1.5
    event = "frame_drop"
    count = 1
""")


def _env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


async def _hello(port: int):
    ws = await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL], max_size=None)
    info = json.loads(await asyncio.wait_for(ws.recv(), 10))
    assert info["op"] == "serverInfo"
    adv = json.loads(await asyncio.wait_for(ws.recv(), 10))
    assert adv["op"] == "advertise"
    return ws, {c["id"]: c for c in adv["channels"]}


async def _subscribe(ws, channels) -> None:
    await ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": i, "channelId": i} for i in channels]}))


LATE_NS = 12_000_000_000  # the churn stops when the viewer sees this frame (8 s before the run's end)


async def _viewer(port: int, first_truth: asyncio.Event, run_late: asyncio.Event):
    """Subscribe to everything; collect (topic, log_time, body) until the server goes away."""
    ws, channels = await _hello(port)
    await _subscribe(ws, channels)
    got: list[tuple[str, int, dict]] = []
    try:
        while True:
            m = await asyncio.wait_for(ws.recv(), 600)
            if isinstance(m, bytes) and m[0] == 1:  # message data: opcode, subscription id, log time, payload
                sid, log_time = struct.unpack_from("<IQ", m, 1)
                topic = channels[sid]["topic"]
                got.append((topic, log_time, json.loads(m[13:])))
                if topic == "/truth":
                    first_truth.set()
                    if got[-1][2]["t_ns"] >= LATE_NS:
                        run_late.set()
    except websockets.ConnectionClosed:
        pass
    return channels, got


async def _churn(port: int, first_truth: asyncio.Event, run_late: asyncio.Event, cycles: int = 20) -> int:
    """Connect, subscribe, maybe read one message, disconnect (every other time abruptly), up to
    ``cycles`` times while the run is on. It stops early once the viewer has seen the run's late
    frames (``run_late``), so that no cycle races the server's shutdown on a slow machine."""
    await first_truth.wait()
    done = 0
    for k in range(cycles):
        if run_late.is_set():
            break
        ws, channels = await _hello(port)
        await _subscribe(ws, channels)
        try:
            await asyncio.wait_for(ws.recv(), 0.05)
        except (TimeoutError, websockets.ConnectionClosed):
            pass
        if k % 2:
            ws.transport.abort()
        else:
            await ws.close()
        done += 1
    return done


async def _garbage(port: int, first_truth: asyncio.Event) -> list[str]:
    await first_truth.wait()
    ws, _ = await _hello(port)
    for junk in ("garbage{", json.dumps({"op": "nonsense"}), b"\x99\x00\x01", json.dumps({"op": "subscribe"})):
        await ws.send(junk)
    replies = []
    try:
        for _ in range(4):
            replies.append(await asyncio.wait_for(ws.recv(), 2))
    except TimeoutError:
        pass
    await ws.close()
    return [r for r in replies if isinstance(r, str)]


async def _clients(port: int):
    first_truth, run_late = asyncio.Event(), asyncio.Event()
    return await asyncio.gather(_viewer(port, first_truth, run_late), _churn(port, first_truth, run_late),
                                _garbage(port, first_truth))


@pytest.fixture(scope="module")
def live_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("live")
    scenario = tmp / "live.toml"
    scenario.write_text(SCENARIO)
    rec = tmp / "live.mcap"
    cmd = [sys.executable, "-m", "emulator.app.cli", "run", str(scenario), "--pacing", "lockstep", "--live",
           "127.0.0.1:0", "--live-image-every", "3", "--record", str(rec), "--images"]
    proc = subprocess.Popen(cmd, cwd=ROOT, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        first = proc.stdout.readline()
        m = re.match(r"live view: ws://127\.0\.0\.1:(\d+) ", first)
        assert m, first + proc.stderr.read()
        try:
            (channels, got), churned, garbage_replies = asyncio.run(asyncio.wait_for(_clients(int(m.group(1))), 900))
        except OSError as exc:  # the server went away: show why
            proc.kill()
            out, err = proc.communicate(timeout=60)
            raise AssertionError(f"{exc}\n--- run stdout:\n{first}{out}\n--- run stderr:\n{err}") from exc
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return {"rc": proc.returncode, "stdout": first + out, "stderr": err, "channels": channels, "got": got,
            "churned": churned, "garbage": garbage_replies, "recording": rec}


def _by_topic(run) -> dict[str, list[tuple[int, dict]]]:
    out: dict[str, list] = {}
    for topic, log_time, body in run["got"]:
        out.setdefault(topic, []).append((log_time, body))
    return out


def test_the_run_is_undisturbed_and_every_frame_reaches_the_viewer(live_run):
    assert live_run["rc"] == 0, live_run["stderr"]
    # the churn ran while the run was on: all 20 cycles on a quiet machine, fewer on a slow one
    assert live_run["churned"] >= 3, live_run["churned"]
    frames, valid = map(int, re.search(r"frames (\d+), valid (\d+)", live_run["stdout"]).groups())
    assert frames == 201  # 20 s at 0.1 s, both ends
    truth_t = [b["t_ns"] for _, b in _by_topic(live_run)["/truth"]]
    # every frame but the dropped one (t = 1.5 s), in order, none lost to the viewer churn
    assert truth_t == [k * 100_000_000 for k in range(frames) if k != 15]
    assert valid >= frames - 6  # the false stars may cost a few frames; the drop costs one


def test_every_advertised_channel_carries_well_formed_messages(live_run):
    by = _by_topic(live_run)
    advertised = {c["topic"] for c in live_run["channels"].values()}
    assert advertised == set(by), advertised ^ set(by)
    for c in live_run["channels"].values():
        assert c["encoding"] == "json" and c["schemaEncoding"] == "jsonschema"
        assert json.loads(c["schema"])["title"] == c["schemaName"]
    names = {c["topic"]: c["schemaName"] for c in live_run["channels"].values()}
    assert names["/tracker/image/preview"] == names["/tracker/image"] == "foxglove.CompressedImage"
    assert names["/tracker/annotations"] == "foxglove.ImageAnnotations"
    assert names["/tf"] == "foxglove.FrameTransforms" and names["/tracker/log"] == "foxglove.Log"
    epoch_ns = 1_774_008_000 * 10**9  # 2026-03-20T12:00:00Z
    for topic, log_time, body in live_run["got"]:
        assert log_time == epoch_ns + body["t_ns"], topic


def test_images_decode_to_the_detector_size(live_run):
    by = _by_topic(live_run)
    previews, raws = by["/tracker/image/preview"], by["/tracker/image"]
    assert len(previews) == len(raws) >= 19  # every 3rd of 201 frames (the dropped one has no image)
    for (_, p), (_, r) in zip(previews, raws, strict=True):
        assert p["format"] == "jpeg" and r["format"] == "png" and p["frame_id"] == "tracker"
        jpeg = cv2.imdecode(np.frombuffer(base64.b64decode(p["data"]), np.uint8), cv2.IMREAD_UNCHANGED)
        png = cv2.imdecode(np.frombuffer(base64.b64decode(r["data"]), np.uint8), cv2.IMREAD_UNCHANGED)
        assert jpeg.shape == png.shape == (1024, 1024) and jpeg.dtype == np.uint8 and png.dtype == np.uint16
        assert jpeg.max() >= 200 and np.median(jpeg) < 40  # stars bright on a dark stretched sky
        assert p["timestamp"]["sec"] * 10**9 + p["timestamp"]["nsec"] == 1_774_008_000 * 10**9 + p["t_ns"]


def test_annotations_lie_inside_the_image_and_mark_what_the_tracker_reported(live_run):
    by = _by_topic(live_run)
    outputs = {b["t_ns"]: b for _, b in by["/tracker/output"]}
    n_labels = 0
    for _, ann in by["/tracker/annotations"]:
        pts = [c["position"] for c in ann["circles"]] + [t["position"] for t in ann["texts"]]
        pts += [q for p in ann["points"] for q in p["points"]]
        for q in pts:
            assert 0 <= q["x"] <= 1024 and 0 <= q["y"] <= 1024
        out = outputs[ann["t_ns"]]
        labels = {t["text"] for t in ann["texts"] if t["text"].startswith("HIP ")}
        assert labels == {f"HIP {m[0]}" for m in out["matched"]}
        n_labels += len(labels)
        centres = {(round(c["position"]["x"] - 0.5, 6), round(c["position"]["y"] - 0.5, 6)) for c in ann["circles"]}
        assert {(round(x, 6), round(y, 6)) for x, y, _ in out["centroids"]} <= centres
    assert n_labels > 100


def test_transforms_are_unit_quaternions_that_agree_with_the_truth(live_run):
    by = _by_topic(live_run)
    truth = {b["t_ns"]: b for _, b in by["/truth"]}
    outputs = {b["t_ns"]: b for _, b in by["/tracker/output"]}
    arcsec = np.pi / 180 / 3600
    n_solutions = 0
    for _, msg in by["/tf"]:
        t = msg["t_ns"]
        if t not in truth:  # the dropped frame: transforms of the truth, no /truth message
            continue
        rot = {}
        for tf in msg["transforms"]:
            q = tf["rotation"]
            assert abs(np.linalg.norm([q["x"], q["y"], q["z"], q["w"]]) - 1) < 1e-12
            rot[(tf["parent_frame_id"], tf["child_frame_id"])] = Rotation.from_quat([q["x"], q["y"], q["z"], q["w"]])
        body_from_icrf = Rotation.from_quat(truth[t]["body_from_icrf_xyzw"])
        sensor_from_icrf = Rotation.from_quat(truth[t]["sensor_from_icrf_xyzw"])
        # parent_from_child: icrf_from_body is the inverse of the truth's body_from_icrf
        assert (rot[("icrf", "body")] * body_from_icrf).magnitude() < 1e-9
        assert (rot[("icrf", "body")] * rot[("body", "tracker")] * sensor_from_icrf).magnitude() < 1e-9
        if outputs[t]["valid"]:
            est = rot[("icrf", "body_solution")] * rot[("body_solution", "tracker_solution")]
            assert (est * Rotation.from_quat(outputs[t]["quaternion_xyzw"])).magnitude() < 1e-9
            assert (est * sensor_from_icrf).magnitude() < 120 * arcsec  # the tracker is that good here
            n_solutions += 1
    assert n_solutions >= 40


def test_metrics_state_log_and_link_counters_add_up(live_run):
    by = _by_topic(live_run)
    truth = {b["t_ns"]: b for _, b in by["/truth"]}
    outputs = {b["t_ns"]: b for _, b in by["/tracker/output"]}
    for _, m in by["/tracker/metrics"]:
        if m["t_ns"] in outputs:
            out = outputs[m["t_ns"]]
            assert m["n_identified"] == out["n_identified"] and m["n_detected"] == out["n_detected"]
            assert (m["error_cross_boresight_arcsec"] is None) == (not out["valid"])
            speeds = np.asarray(truth[m["t_ns"]]["wheel_speeds_rad_s"]) * 60 / (2 * np.pi)
            assert m["wheel_speeds_rpm"] == pytest.approx(speeds.tolist())
        assert m["lateness_us"] is None  # lockstep
    states = [b for _, b in by["/tracker/state"]]
    assert [s["dropped"] for s in states].count(True) == 1
    assert [s["mode"] for s in states if s["dropped"]] == ["DROPPED"]
    logs = [b["message"] for _, b in by["/tracker/log"]]
    assert any(line.startswith("event frame_drop") for line in logs)
    assert any(line.startswith("event false_stars") for line in logs)
    assert [b["name"] for _, b in by["/events"]].count("frame_drop") == 1
    for link in ("tracker", "wheels"):
        stats = by[f"/link/{link}/stats"][-1][1]
        for d in ("rx", "tx"):
            raw = sum(len(base64.b64decode(b["data"])) for _, b in by[f"/link/{link}/{d}"])
            # the last counters are published with the last frame; bytes after it are not in them
            assert 0 < stats[f"{d}_bytes"] <= raw
            assert stats[f"{d}_messages"] <= len(by[f"/link/{link}/{d}/decoded"])
        assert stats["errors"] == 0
    telemetry = [b for _, b in by["/link/tracker/tx/decoded"] if b["fields"].get("telemetry") == "SagittaSolution"]
    assert len(telemetry) >= 50 and all(len(b["fields"]["quaternion_xyzw"]) == 4 for b in telemetry)
    writes = [b for _, b in by["/link/wheels/rx/decoded"] if b["name"] == "WRITE_FILE"]
    assert len(writes) >= 4 * 50  # four wheels, every lockstep frame


def test_garbage_from_a_viewer_is_ignored_and_logged_once(live_run):
    assert len(live_run["garbage"]) >= 1 and all('"op":"status"' in r for r in live_run["garbage"])
    assert live_run["stderr"].count("ignored a message a viewer sent") == 1, live_run["stderr"]


def test_the_recording_has_the_live_channels_with_the_same_schemas(live_run):
    from mcap.reader import make_reader

    with open(live_run["recording"], "rb") as f:
        summary = make_reader(f).get_summary()
    recorded = {c.topic: summary.schemas[c.schema_id] for c in summary.channels.values()}
    live = {c["topic"]: c for c in live_run["channels"].values()}
    assert set(recorded) == set(live)
    for topic, schema in recorded.items():
        assert schema.name == live[topic]["schemaName"] and schema.data.decode() == live[topic]["schema"], topic


def test_replay_serve_live_publishes_the_recorded_messages_unchanged(live_run):
    from mcap.reader import make_reader

    with open(live_run["recording"], "rb") as f:
        recorded = [(ch.topic, msg.log_time, msg.data) for _, ch, msg in make_reader(f).iter_messages()]

    async def client(port: int, n: int):
        ws, channels = await _hello(port)
        await _subscribe(ws, channels)
        got = []
        while len(got) < n:
            m = await asyncio.wait_for(ws.recv(), 30)
            if isinstance(m, bytes) and m[0] == 1:
                sid, log_time = struct.unpack_from("<IQ", m, 1)
                got.append((channels[sid]["topic"], log_time, m[13:]))
        await ws.close()
        return got

    # the channels are advertised as the replay reaches them: wait for the first, then play fast
    # (a backlog that holds every message: a loaded machine's slow client must not lose the oldest)
    with LiveReplay(live_run["recording"], "127.0.0.1:0", speed=1000, backlog=len(recorded) + 1) as replay:
        port = replay.port

        async def run():
            task = asyncio.ensure_future(client(port, len(recorded)))
            subscribed = await asyncio.to_thread(replay.wait_subscribed, 60)
            assert subscribed, "the client never subscribed to every channel"
            replay.start()
            return await task
        got = asyncio.run(asyncio.wait_for(run(), 120))
        assert replay.wait(30)
    assert sorted(got) == sorted(recorded)


def test_a_port_in_use_and_a_public_address_are_one_line_each(tmp_path, capsys):
    import socket

    from emulator.app.cli import main

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        assert main(["run", "hold", "--live", f"127.0.0.1:{port}", "--duration", "0.1"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"port {port}" in err[0] and "in use" in err[0]
    assert main(["run", "hold", "--live", "0.0.0.0:8765", "--duration", "0.1"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--live-allow-remote" in err[0] and "unauthenticated" in err[0]
