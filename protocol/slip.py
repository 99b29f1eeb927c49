"""SLIP framing (RFC 1055 byte stuffing) shared by Sagitta and NSP.

Wire form: ``C0 | escaped(frame) | C0`` where 0xC0 becomes ``DB DC`` and 0xDB becomes
``DB DD``. :class:`SlipDecoder` is incremental: :meth:`SlipDecoder.feed` takes any chunk of
wire bytes and returns the complete, unescaped frames it closed. Its buffer is bounded
(``max_frame`` escaped bytes); an oversized or badly escaped frame is dropped, counted, and
the decoder resynchronises on the next 0xC0, so one bad frame never hides the next good one.
"""

from __future__ import annotations

from dataclasses import dataclass

from .errors import FramingError

__all__ = ["END", "ESC", "ESC_END", "ESC_ESC", "SlipDecoder", "SlipStats", "decode", "encode",
           "escape", "unescape"]

END = 0xC0
ESC = 0xDB
ESC_END = 0xDC
ESC_ESC = 0xDD

_END_B = b"\xc0"
_ESC_B = b"\xdb"


def escape(data: bytes) -> bytes:
    """Byte-stuff ``data``: 0xDB -> DB DD, then 0xC0 -> DB DC."""
    return data.replace(_ESC_B, b"\xdb\xdd").replace(_END_B, b"\xdb\xdc")


def unescape(data: bytes) -> bytes:
    """Undo :func:`escape`; raise :class:`FramingError` on a DB not followed by DC/DD or a raw C0."""
    if _END_B in data:
        raise FramingError(f"raw 0xC0 inside a frame at offset {data.index(_END_B)}",
                           offset=data.index(_END_B))
    if _ESC_B not in data:
        return data
    parts = data.split(_ESC_B)
    out = [parts[0]]
    offset = len(parts[0])
    for part in parts[1:]:
        code = part[:1]
        if code == b"\xdc":
            out.append(_END_B)
        elif code == b"\xdd":
            out.append(_ESC_B)
        else:
            raise FramingError(
                f"escape byte 0xDB at offset {offset} followed by {part[:1].hex() or 'end of frame'}; "
                "expected 0xDC or 0xDD", offset=offset)
        out.append(part[1:])
        offset += len(part) + 1
    return b"".join(out)


def encode(frame: bytes, *, leading_end: bool = True) -> bytes:
    """Wire bytes of ``frame``: ``C0 + escaped + C0`` (``leading_end=False``: ``escaped + C0``)."""
    body = escape(frame) + _END_B
    return _END_B + body if leading_end else body


def decode(wire: bytes) -> bytes:
    """Unescape exactly one frame given with or without its delimiters (strict)."""
    inner = wire[1:] if wire[:1] == _END_B else wire
    inner = inner[:-1] if inner[-1:] == _END_B else inner
    return unescape(inner)


@dataclass(frozen=True)
class SlipStats:
    """Counters of a :class:`SlipDecoder` (snapshot)."""

    frames: int = 0
    bad_escape: int = 0
    oversized: int = 0
    garbage_bytes: int = 0
    raw_fallback: int = 0


class SlipDecoder:
    """Incremental SLIP decoder with a bounded buffer.

    ``require_start=True`` (serial links): bytes before the first 0xC0 ever seen are counted
    as ``garbage_bytes`` and discarded, since a frame must start with 0xC0. ``False`` (the
    I2C-style profile of the RW-0.003): every 0xC0-terminated run of bytes is a frame.
    Empty frames (back-to-back 0xC0) are ignored. A frame with a bad escape is dropped and
    counted; with ``lenient=True`` it is returned raw instead (the C2A RW-0.003 driver sends
    INIT unescaped) and counted as ``raw_fallback``.
    """

    def __init__(self, *, max_frame: int = 1024, require_start: bool = True,
                 lenient: bool = False) -> None:
        if max_frame < 1:
            raise ValueError(f"max_frame must be >= 1 byte, got {max_frame}")
        self.max_frame = max_frame
        self.lenient = lenient
        self._buf = bytearray()
        self._started = not require_start
        self._skipping = False
        self._frames = 0
        self._bad_escape = 0
        self._oversized = 0
        self._garbage = 0
        self._raw = 0

    @property
    def stats(self) -> SlipStats:
        """Counters so far."""
        return SlipStats(self._frames, self._bad_escape, self._oversized, self._garbage, self._raw)

    @property
    def dropped(self) -> int:
        """Bad escapes + oversized frames + garbage bytes so far: one cheap number that grows
        whenever input is dropped (watch it; read :attr:`stats` when it changed)."""
        return self._bad_escape + self._oversized + self._garbage

    @property
    def pending(self) -> int:
        """Escaped bytes buffered for the frame in progress."""
        return len(self._buf)

    def reset(self) -> None:
        """Drop the frame in progress (counters are kept)."""
        self._buf.clear()
        self._skipping = False

    def feed(self, data: bytes) -> list[bytes]:
        """Consume ``data``; return the unescaped frames it completed, oldest first."""
        out: list[bytes] = []
        start = 0
        while True:
            i = data.find(END, start)
            if i < 0:
                self._append(data, start, len(data))
                return out
            self._append(data, start, i)
            self._close(out)
            start = i + 1

    def _append(self, data: bytes, start: int, stop: int) -> None:
        if stop <= start or self._skipping:
            return
        if not self._started:
            self._garbage += stop - start
            return
        self._buf += data[start:stop]
        if len(self._buf) > self.max_frame:
            self._oversized += 1
            self._skipping = True
            self._buf.clear()

    def _close(self, out: list[bytes]) -> None:
        self._started = True
        if self._skipping:
            self._skipping = False
            return
        if not self._buf:
            return
        raw = bytes(self._buf)
        self._buf.clear()
        try:
            frame = unescape(raw)
        except FramingError:
            if not self.lenient:
                self._bad_escape += 1
                return
            self._raw += 1
            frame = raw
        self._frames += 1
        out.append(frame)
