"""Fuzzing the device models and readers: random bytes, bit flips, truncations, oversized
frames and interleaved garbage never raise, never wedge a decoder, and the next valid frame
is always answered; a stream with 10 % corrupted frames yields every intact frame and counts
every bad one."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from protocol import nsp, sagitta, slip, st16, wheel
from protocol.report import FrameReport
from protocol.sagitta_device import SagittaDevice
from protocol.sagitta_params import Camera, Mounting, Subscription
from protocol.st16_device import ST16Device
from protocol.wheel import WheelTelemetry
from protocol.wheel_device import WheelDevice

TLM = WheelTelemetry(speed_rad_s=12.5)


class Harness:
    """A device plus a probe command whose reply does not depend on the device state."""

    def __init__(self, kind: str) -> None:
        self.kind = kind
        if kind == "sagitta":
            self.device = SagittaDevice(booted=True)
            self.device.on_frame(FrameReport(), 0)
            self.probe = sagitta.encode_action(0)
            self.expected = sagitta.ActionReply(0).encode()
        elif kind == "st16":
            self.device = ST16Device(start_in_application=True)
            self.probe = st16.encode_ping()
            self.expected = nsp.NspMessage(0x11, 0x0E, 0, b"ST16", ack=True).encode()
        else:
            self.device = WheelDevice(kind, initialised=True)
            file = 0x05 if kind == "classic" else 0x15  # speed
            self.probe = wheel.encode_read(file, kind)
            p = self.device.profile
            reply = nsp.NspMessage(0x11, p.default_address, 7, bytes((file,)) + b"\x00\x00\x48\x41", ack=True)
            self.expected = nsp.encode_i2c_reply(reply) if p.i2c else reply.encode()

    def feed(self, data: bytes) -> list[bytes]:
        if self.kind in ("sagitta", "st16"):
            return self.device.receive(data, 0)
        return self.device.receive(data, 0, TLM)

    def recovers(self, garbage: bytes) -> None:
        self.feed(garbage)
        assert self.device._slip.pending <= self.device._slip.max_frame
        # the I2C profile has no start delimiter: a FEND ends whatever the garbage left open
        lead = b"\xc0" if self.kind == "rw0003-i2c" else b""
        assert self.feed(lead + self.probe)[-1:] == [self.expected]

    def valid_stream(self) -> bytes:
        if self.kind == "sagitta":
            return (sagitta.encode_request_telemetry(24) + sagitta.encode_set_parameter(Subscription.of(24))
                    + sagitta.encode_request_parameter(9) + sagitta.encode_set_time(10**15))
        if self.kind == "st16":
            return (st16.encode_combination(0x0B, 0x7F) + st16.encode_read_result(0, 200) + st16.encode_time()
                    + st16.encode_read_edac(0x4C, 4))
        return (wheel.encode_read(0x03, self.kind) + wheel.encode_write_mode("speed", 10.0, self.kind)
                + wheel.encode_ping(self.kind) + wheel.encode_write_mode("idle", 0.0, self.kind))


KINDS = ["sagitta", "st16", "rw4-12", "classic", "rw0003-i2c"]


@pytest.mark.parametrize("kind", KINDS)
@settings(max_examples=60)
@given(garbage=st.binary(max_size=1500))
def test_random_bytes_then_a_valid_frame(kind, garbage):
    Harness(kind).recovers(garbage)


@pytest.mark.parametrize("kind", KINDS)
@settings(max_examples=60)
@given(data=st.data())
def test_bit_flips_and_truncations(kind, data):
    h = Harness(kind)
    stream = bytearray(h.valid_stream())
    for _ in range(data.draw(st.integers(1, 8))):
        i = data.draw(st.integers(0, len(stream) - 1))
        stream[i] ^= 1 << data.draw(st.integers(0, 7))
    cut = data.draw(st.integers(0, len(stream)))
    h.recovers(bytes(stream[:cut]))


@pytest.mark.parametrize("kind", KINDS)
def test_oversized_frames_and_interleaved_garbage(kind):
    h = Harness(kind)
    rng = np.random.default_rng(5)
    noise = rng.integers(0, 256, 5000, dtype=np.uint8).tobytes().replace(b"\xc0", b"\x00")
    h.recovers(b"\xc0" + noise)  # one endless frame: dropped as oversized, decoder stays bounded
    assert h.device.stats.oversized >= 1
    for _ in range(20):
        chunk = rng.integers(0, 256, int(rng.integers(0, 300)), dtype=np.uint8).tobytes()
        h.recovers(chunk)


def _corrupt(frame_wire: bytes, how: int, rng: np.random.Generator) -> bytes:
    inner = slip.decode(frame_wire)
    if how == 0:  # one bit flipped anywhere in body or check, before escaping
        b = bytearray(inner)
        b[int(rng.integers(0, len(b)))] ^= 1 << int(rng.integers(0, 8))
        return slip.encode(bytes(b))
    if how == 1:  # an invalid escape sequence inserted
        i = int(rng.integers(1, len(frame_wire) - 1))
        return frame_wire[:i] + b"\xdb\x01" + frame_wire[i:]
    return frame_wire[: int(rng.integers(2, len(frame_wire) - 1))]  # truncated: end delimiter lost


def _mixed_stream(frames: list[bytes], rng: np.random.Generator):
    out, intact, n_bad = [], [], 0
    for f in frames:
        if rng.random() < 0.10:
            out.append(_corrupt(f, int(rng.integers(0, 3)), rng))
            n_bad += 1
        else:
            out.append(f)
            intact.append(f)
    return out, intact, n_bad


def _chunked(stream: bytes, rng: np.random.Generator) -> list[bytes]:
    cuts = np.sort(rng.integers(0, len(stream), 400))
    return [stream[a:b] for a, b in zip(np.r_[0, cuts], np.r_[cuts, len(stream)], strict=True)]


def test_sagitta_device_mixed_stream_with_10_percent_corrupted():
    rng = np.random.default_rng(2026)
    pool = [sagitta.encode_request_telemetry(t) for t in (1, 11, 24, 27, 37, 40)] + [
        sagitta.encode_request_parameter(6), sagitta.encode_set_parameter(Camera()),
        sagitta.encode_set_parameter(Mounting((1.0, 0.0, 0.0, 0.0))), sagitta.encode_action(0)]
    frames = [pool[int(i)] for i in rng.integers(0, len(pool), 1000)]
    stream, intact, n_bad = _mixed_stream(frames, rng)
    device, twin = SagittaDevice(booted=True), SagittaDevice(booted=True)
    for d in (device, twin):
        d.on_frame(FrameReport(centroids=((1.0, 2.0, 3.0),)), 0)
    got = []
    for chunk in _chunked(b"".join(stream), rng):
        got += device.receive(chunk, 0)
    expected = [r for f in intact for r in twin.receive(f, 0)]
    assert got == expected and len(got) == len(intact)
    s = device.stats
    assert 80 <= n_bad <= 120
    assert s.bad_checksum + s.bad_escape + s.short_frame == n_bad
    assert s.frames_ok == len(intact)


def test_st16_device_mixed_stream_with_10_percent_corrupted():
    rng = np.random.default_rng(16)
    pool = [st16.encode_ping(), st16.encode_combination(0x0B, 0x3F), st16.encode_read_result(0x48, 0x38),
            st16.encode_read_edac(0x4C, 4), st16.encode_go(0x0B), st16.encode_time()]
    frames = [pool[int(i)] for i in rng.integers(0, len(pool), 1000)]
    stream, intact, n_bad = _mixed_stream(frames, rng)
    device, twin = ST16Device(start_in_application=True), ST16Device(start_in_application=True)
    for d in (device, twin):
        d.on_frame(FrameReport(), 0)
    got = []
    for chunk in _chunked(b"".join(stream), rng):
        got += device.receive(chunk, 0)
    assert got == [r for f in intact for r in twin.receive(f, 0)]
    s = device.stats
    assert s.bad_crc + s.bad_escape + s.short_frame == n_bad and s.frames_ok == len(intact)


def test_sagitta_reader_mixed_reply_stream():
    rng = np.random.default_rng(3)
    device = SagittaDevice(booted=True)
    device.receive(sagitta.encode_set_parameter(Subscription.of(24, 27, 37)), 0)
    frames = []
    for k in range(400):
        frames += device.on_frame(FrameReport(t_ns=k * 10**8, frame=k), k * 10**8)
    stream, intact, n_bad = _mixed_stream(frames, rng)
    reader = sagitta.SagittaReader()
    msgs = []
    for chunk in _chunked(b"".join(stream), rng):
        msgs += reader.feed(chunk)
    assert [m.encode() for m in msgs] == intact
    s = reader.stats
    assert s.bad_checksum + s.bad_escape + s.bad_length == n_bad


WEIRD = st.one_of(st.none(), st.text(max_size=3), st.floats(), st.integers(-(2**70), 2**70), st.booleans(),
                  st.tuples(), st.lists(st.floats(), max_size=6).map(tuple),
                  st.lists(st.lists(st.floats(), max_size=5).map(tuple), max_size=18).map(tuple),
                  st.just(np.zeros(3)))
FIELDS = [f for f in FrameReport.__dataclass_fields__]


@settings(max_examples=150, suppress_health_check=[HealthCheck.too_slow])
@given(st.dictionaries(st.sampled_from(FIELDS), WEIRD, max_size=8))
def test_malformed_reports_never_raise(overrides):
    report = FrameReport(**overrides)
    sag = SagittaDevice(booted=True)
    sag.receive(sagitta.encode_set_parameter(Subscription.of(24, 27, 36, 37, 40, 49)), 0)
    frames = sag.on_frame(report, 0)
    assert len(frames) == 6
    for tid in (1, 2, 11, 24, 27, 28, 36, 37, 39, 40, 49):
        (reply,) = sag.receive(sagitta.encode_request_telemetry(tid), 0)
        msg = sagitta.decode(slip.decode(reply))
        assert msg.tlm_id == tid
        if tid == 24 and msg.value.valid:
            q = msg.value.attitude_wxyz
            assert abs(sum(c * c for c in q) - 1) < 1e-5  # valid is never sent with a bad quaternion
    dev = ST16Device(start_in_application=True)
    dev.on_frame(report, 0)
    assert len(dev.receive(st16.encode_combination(0x0B, 0x3F), 0)) == 2
