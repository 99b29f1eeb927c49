"""Sagitta messages, parameter and telemetry codecs, the client-side reader."""

from __future__ import annotations

import struct
from dataclasses import fields

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from record_strategies import record

from protocol import sagitta, slip
from protocol.errors import ChecksumError, LengthError, ParameterError, UnknownMessageError
from protocol.sagitta_params import PARAMETERS, BlobFilter, Camera, Subscription, decode_parameter
from protocol.sagitta_tlm import TELEMETRY, SagittaSolution, decode_telemetry

SPEC_PARAMETER_IDS = {3, 5, 6, 8, 9, 10, 11, 12, 13, 14, 15, 16, 18, 23, 25, 30, 31}
SPEC_TELEMETRY_IDS = {1, 2, 11, 24, 27, 28, 36, 37, 39, 40, 49}
# payload sizes computed by hand from the tables of sagitta.md §6 and §7
SPEC_PARAMETER_SIZES = {3: 16, 5: 41, 6: 16, 8: 65, 9: 37, 10: 7, 11: 49, 12: 50, 13: 8, 14: 13, 15: 10,
                        16: 11, 18: 16, 23: 10, 25: 8, 30: 8, 31: 43}
SPEC_TELEMETRY_SIZES = {1: 12, 11: 64, 24: 67, 27: 12, 28: 144, 36: 38, 37: 146, 39: 4, 40: 321, 49: 65}


def test_every_spec_id_has_a_codec_of_the_spec_size():
    assert set(PARAMETERS) == SPEC_PARAMETER_IDS
    assert set(TELEMETRY) == SPEC_TELEMETRY_IDS
    assert {k: c.size() for k, c in PARAMETERS.items()} == SPEC_PARAMETER_SIZES
    assert {k: c.size() for k, c in TELEMETRY.items() if k != 2} == SPEC_TELEMETRY_SIZES
    # Solution: body 83 bytes = 16-byte header + 67 (sagitta.md §7)
    assert 16 + SagittaSolution.size() == 83


@pytest.mark.parametrize("cls", list(PARAMETERS.values()) + list(TELEMETRY.values()), ids=lambda c: c.__name__)
def test_layout_names_every_field(cls):
    assert [f.name for f in fields(cls)] == [name for name, _, _ in cls.LAYOUT]


@pytest.mark.parametrize("cls", list(PARAMETERS.values()), ids=lambda c: c.__name__)
@settings(max_examples=40)
@given(data=st.data())
def test_parameter_round_trip(cls, data):
    p = data.draw(record(cls))
    payload = p.pack()
    assert decode_parameter(cls.PARAM_ID, payload) == p
    cmd = sagitta.decode(slip.decode(sagitta.encode_set_parameter(p)))
    assert cmd == sagitta.SetParameter(cls.PARAM_ID, payload) and cmd.value == p
    reply = sagitta.ParameterReply(cls.PARAM_ID, payload)
    assert sagitta.decode(slip.decode(reply.encode())) == reply and reply.value == p


@pytest.mark.parametrize("cls", list(TELEMETRY.values()), ids=lambda c: c.__name__)
@settings(max_examples=25)
@given(data=st.data())
def test_telemetry_round_trip(cls, data):
    t = data.draw(record(cls))
    counter = data.draw(st.integers(0, 2**32 - 1))
    stamp = data.draw(st.integers(0, 2**64 - 1))
    asynchronous = data.draw(st.booleans())
    msg = sagitta.TelemetryReply(cls.TLM_ID, 0, counter, stamp, t.pack(), asynchronous)
    back = sagitta.decode(slip.decode(msg.encode()))
    assert back == msg and back.value == t and decode_telemetry(cls.TLM_ID, t.pack()) == t


byte = st.integers(0, 255)
messages = st.one_of(
    st.builds(sagitta.SetParameter, byte, st.binary(max_size=70), byte),
    st.builds(sagitta.RequestParameter, byte, byte),
    st.builds(sagitta.RequestTelemetry, byte, byte),
    st.builds(sagitta.ActionCommand, byte, st.binary(max_size=70), byte),
    st.builds(sagitta.SetParameterReply, byte, byte, byte),
    st.builds(sagitta.ParameterReply, byte, st.binary(max_size=70), byte),
    st.builds(sagitta.TelemetryReply, byte, byte, st.integers(0, 2**32 - 1), st.integers(0, 2**64 - 1),
              st.binary(max_size=300), st.booleans(), byte),
    st.builds(sagitta.ActionReply, byte, byte, st.binary(max_size=70), byte),
)


@given(messages)
def test_every_message_type_round_trips(msg):
    wire = msg.encode()
    assert wire[0] == 0xC0 and wire[-1] == 0xC0 and b"\xc0" not in wire[1:-1]
    assert sagitta.decode(slip.decode(wire)) == msg


def test_quaternion_order_is_scalar_first_on_the_wire():
    sol = SagittaSolution(attitude_wxyz=(0.5, 0.5, -0.5, 0.5))
    assert struct.unpack_from("<4f", sol.pack()) == (0.5, 0.5, -0.5, 0.5)
    assert sol.quaternion_xyzw == (0.5, -0.5, 0.5, 0.5)
    assert SagittaSolution(valid_flag=2).valid is False  # the client compares with 1


def test_decode_errors():
    with pytest.raises(LengthError, match=">= 7"):
        sagitta.decode(b"\x21\x02\x18\x00")
    good = slip.decode(sagitta.encode_request_telemetry(24))
    with pytest.raises(ChecksumError) as info:
        sagitta.decode(good[:-1] + bytes((good[-1] ^ 1,)))
    assert info.value.expected != info.value.actual
    assert sagitta.decode(good[:-1] + b"\x00", verify=False) == sagitta.RequestTelemetry(24)
    with pytest.raises(UnknownMessageError, match="0x05"):
        sagitta.decode_body(b"\x21\x05\x00")
    for kind, n in ((0x80, 4), (0x82, 16), (0x83, 4)):
        with pytest.raises(LengthError):
            sagitta.decode_body(bytes((0x21, kind, 1)))
        assert n > 3
    with pytest.raises(LengthError):
        sagitta.decode_body(b"\x21\x02")


def test_unknown_ids_are_named():
    with pytest.raises(UnknownMessageError, match="parameter id 99"):
        decode_parameter(99, b"")
    with pytest.raises(UnknownMessageError, match="telemetry id 99"):
        decode_telemetry(99, b"")
    with pytest.raises(LengthError, match="16 bytes"):
        decode_parameter(6, b"\x00")


def test_decode_solution_rejects_other_frames():
    with pytest.raises(UnknownMessageError, match="not a Solution"):
        sagitta.decode_solution(slip.decode(sagitta.encode_request_telemetry(24)))


def test_encoders_validate_ranges():
    for call in (lambda: sagitta.encode_request_telemetry(256), lambda: sagitta.encode_request_parameter(-1),
                 lambda: sagitta.encode_action(300), lambda: sagitta.encode_boot(256),
                 lambda: sagitta.encode_set_time(-1), lambda: sagitta.TelemetryReply(1, counter=2**32),
                 lambda: sagitta.TelemetryReply(1, unix_time_us=-1)):
        with pytest.raises(ParameterError, match="must be in"):
            call()


def test_record_validation_messages():
    with pytest.raises(ParameterError, match="does not fit"):
        Camera(mode=256)
    with pytest.raises(ParameterError, match="does not fit"):
        Camera(exposure_s=1e39)
    with pytest.raises(ParameterError, match="tuple of 16"):
        Subscription((1, 2))
    with pytest.raises(ParameterError, match="16 tuples of 3 values"):
        TELEMETRY[37](0, ((0.0, 0.0),) * 16)
    with pytest.raises(LengthError, match="at most 16"):
        Subscription.of(*range(1, 18))
    assert Subscription.of(24, 27).active == (24, 27)
    assert Camera(exposure_s=0.05).exposure_s == struct.unpack("<f", struct.pack("<f", 0.05))[0]


def test_blob_filter_high_word_first():
    bf = BlobFilter.from_u64((1 << 32 | 2, 3, 0, 0, 2**64 - 1), 1, 2, 3)
    assert bf.words[:4] == (1, 2, 0, 3)
    assert bf.values_u64 == (1 << 32 | 2, 3, 0, 0, 2**64 - 1)
    with pytest.raises(LengthError):
        BlobFilter.from_u64((1,), 1, 2, 3)


def test_reader_counts_every_kind_of_bad_frame():
    r = sagitta.SagittaReader()
    good = sagitta.SetParameterReply(18).encode()
    bad_hash = good[:-2] + bytes((good[-2] ^ 0xFF,)) + b"\xc0"
    short = slip.encode(b"\x21\x80\x12")
    unknown = sagitta.encode_frame(b"\x21\x7f\x00")
    bad_escape = b"\xc0\x21\xdb\x01\xc0"
    msgs = r.feed(b"junk" + good + bad_hash + short + unknown + bad_escape + good)
    assert msgs == [sagitta.SetParameterReply(18)] * 2
    s = r.stats
    assert (s.frames_ok, s.bad_checksum, s.bad_length, s.unknown_type, s.bad_escape, s.garbage_bytes) == (
        2, 1, 1, 1, 1, 4)
    assert s.oversized == 0
