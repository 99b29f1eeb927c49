"""SLIP framing and the two frame checks."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol import slip
from protocol.checks import CRC16_MCRF4XX_CHECK, crc16_mcrf4xx, crc16_mcrf4xx_reference, xxh32
from protocol.errors import FramingError
from protocol.slip import SlipDecoder, SlipStats


def test_crc_check_value_and_residue():
    assert crc16_mcrf4xx(b"123456789") == CRC16_MCRF4XX_CHECK == 0x6F91
    msg = b"\x0e\x11\x80"
    crc = crc16_mcrf4xx(msg)
    # the receiver-side residue check used by C2A and S2E: CRC over message + CRC (LE) is 0
    assert crc16_mcrf4xx(msg + bytes((crc & 0xFF, crc >> 8))) == 0


@given(st.binary(max_size=300))
def test_fast_crc_equals_crc_library(data):
    assert crc16_mcrf4xx(data) == crc16_mcrf4xx_reference(data)


@given(st.binary(max_size=100), st.binary(max_size=100))
def test_crc_continues_a_running_value(a, b):
    assert crc16_mcrf4xx(b, crc16_mcrf4xx(a)) == crc16_mcrf4xx(a + b)


def test_xxh32_seed_matters():
    assert xxh32(b"\x21\x02\x18") == 0x76E115AC  # Sagitta request Solution (sagitta.md §10)
    assert xxh32(b"\x21\x02\x18", 0) != 0x76E115AC


def test_escape_examples():
    assert slip.escape(b"\xc0\xdb\x01") == b"\xdb\xdc\xdb\xdd\x01"
    assert slip.encode(b"\xc0") == b"\xc0\xdb\xdc\xc0"
    assert slip.encode(b"\x01", leading_end=False) == b"\x01\xc0"
    assert slip.decode(b"\xc0\xdb\xdd\xc0") == b"\xdb"
    assert slip.decode(b"\xdb\xdc") == b"\xc0"


@given(st.binary(max_size=400))
def test_escape_round_trip_and_no_delimiter_inside(data):
    esc = slip.escape(data)
    assert b"\xc0" not in esc
    assert slip.unescape(esc) == data
    assert slip.decode(slip.encode(data)) == data


@pytest.mark.parametrize("bad, offset", [(b"ab\xdb", 2), (b"\xdb\x00", 0), (b"a\xdb\xdc\xdb\x41", 3),
                                         (b"x\xc0y", 1)])
def test_unescape_rejects_bad_escapes(bad, offset):
    with pytest.raises(FramingError) as info:
        slip.unescape(bad)
    assert info.value.offset == offset
    assert isinstance(info.value, ValueError)


def test_decoder_counts_and_resyncs():
    d = SlipDecoder(max_frame=10)
    stream = b"xx\xc0abc\xdb\xdc\xc0\xc0\xdb\x00\xc0" + b"y" * 20 + b"\xc0ok\xc0"
    assert d.feed(stream) == [b"abc\xc0", b"ok"]
    assert d.stats == SlipStats(frames=2, bad_escape=1, oversized=1, garbage_bytes=2, raw_fallback=0)
    assert d.pending == 0


def test_decoder_byte_by_byte_and_reset():
    d = SlipDecoder()
    wire = slip.encode(b"\x01\xc0\x02") * 3
    frames = []
    for i in range(len(wire)):
        frames += d.feed(wire[i:i + 1])
    assert frames == [b"\x01\xc0\x02"] * 3
    d.feed(b"\xc0partial")
    assert d.pending == 7
    d.reset()
    assert d.pending == 0 and d.feed(b"\xc0") == []


def test_decoder_without_start_and_lenient():
    d = SlipDecoder(require_start=False, lenient=True)
    assert d.feed(b"\x11\x01\xdb\x00\xc0\x11\xdb\xdd\xc0") == [b"\x11\x01\xdb\x00", b"\x11\xdb"]
    assert d.stats.raw_fallback == 1 and d.stats.bad_escape == 0


def test_decoder_rejects_bad_size():
    with pytest.raises(ValueError, match="max_frame"):
        SlipDecoder(max_frame=0)


frames_st = st.lists(st.binary(min_size=1, max_size=60), max_size=20)


@given(frames_st, st.data())
def test_decoder_any_chunking_yields_all_frames(frames, data):
    wire = b"".join(slip.encode(f) for f in frames)
    cuts = sorted(data.draw(st.lists(st.integers(0, len(wire)), max_size=10)))
    d = SlipDecoder(max_frame=200)
    out = []
    prev = 0
    for c in cuts + [len(wire)]:
        out += d.feed(wire[prev:c])
        prev = c
    assert out == frames


@settings(max_examples=200)
@given(st.lists(st.binary(min_size=1, max_size=60), min_size=1, max_size=10), st.binary(max_size=300),
       st.integers(0, 2**32 - 1))
def test_decoder_recovers_after_garbage(frames, garbage, seed):
    """Random garbage (possibly with delimiters, bad escapes, oversized runs) never hides the
    frames that follow it, never raises, and leaves the buffer bounded."""
    d = SlipDecoder(max_frame=128)
    d.feed(garbage)
    assert d.pending <= 128
    wire = b"".join(slip.encode(f) for f in frames)
    out = d.feed(wire)
    # each frame's leading 0xC0 closes whatever the garbage left open, so all frames come out
    assert out[-len(frames):] == frames
    assert d.feed(slip.encode(b"\x01next")) == [b"\x01next"]
