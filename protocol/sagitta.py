"""Arcsec Sagitta serial protocol: frames, messages, encoders and decoders (``sagitta.md``).

Wire frame in both directions: ``C0 | SLIP(body | xxh32_LE(body, seed 1425)) | C0``;
the body starts with the device address 0x21, then the command or reply-type byte, then
the parameter / telemetry / action id. Messages are frozen dataclasses with ``body()`` and
``encode()``; :func:`decode` turns one unescaped frame into a message; :class:`SagittaReader`
does it incrementally for a byte stream (the flight computer's side).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from enum import IntEnum

from . import slip
from .checks import SAGITTA_XXH32_SEED, xxh32
from .errors import ChecksumError, LengthError, ParameterError, UnknownMessageError
from .sagitta_params import Parameter, decode_parameter
from .sagitta_tlm import SagittaSolution, Telemetry, decode_telemetry

__all__ = [
    "ADDRESS", "MAX_COMMAND_FRAME", "MAX_REPLY_FRAME", "ActionCommand", "ActionId", "ActionReply",
    "CommandType", "ParameterReply", "ReaderStats", "ReplyType", "RequestParameter",
    "RequestTelemetry", "SagittaMessage", "SagittaReader", "SetParameter", "SetParameterReply",
    "Status", "TelemetryReply", "decode", "decode_body", "decode_solution", "encode_action",
    "encode_boot", "encode_frame", "encode_request_parameter", "encode_request_telemetry",
    "encode_set_parameter", "encode_set_time", "split_frame",
]

ADDRESS = 0x21
MAX_COMMAND_FRAME = 80
"""Largest command frame the c2a-aobc client sends (wire bytes)."""
MAX_REPLY_FRAME = 368
"""Largest reply frame the c2a-aobc client accepts (wire bytes)."""

_HASH = struct.Struct("<I")
_TLM_HEADER = struct.Struct("<BBBBIQ")


class CommandType(IntEnum):
    SET_PARAMETER = 0x00
    REQUEST_PARAMETER = 0x01
    REQUEST_TELEMETRY = 0x02
    ACTION = 0x03


class ReplyType(IntEnum):
    SET_PARAMETER = 128
    PARAMETER = 129
    TELEMETRY = 130
    ACTION = 131
    ASYNC_TELEMETRY = 132


class ActionId(IntEnum):
    PING = 0
    BOOT = 1
    REBOOT = 7
    ENABLE_PROTECTION = 8
    DOWNLOAD = 9
    SET_TIME = 14
    CAMERA = 15
    OPEN_FILE = 33
    CLOSE_FILE = 34
    WRITE_FILE = 35


class Status(IntEnum):
    """Reply status byte: 0 OK, 1 not implemented, 2-255 error (s2e-aobc comment)."""

    OK = 0
    NOT_IMPLEMENTED = 1
    ERROR = 2


def _byte(name: str, value: int) -> None:
    if not 0 <= value <= 255:
        raise ParameterError(f"{name} must be in 0..255, got {value}", device="sagitta")


def encode_frame(body: bytes) -> bytes:
    """Wire bytes for ``body``: append xxh32 LE, SLIP-escape, delimit with 0xC0."""
    return slip.encode(body + _HASH.pack(xxh32(body, SAGITTA_XXH32_SEED)))


def split_frame(frame: bytes, *, verify: bool = True) -> bytes:
    """Check an unescaped frame (body + hash) and return its body."""
    if len(frame) < 7:
        raise LengthError(f"Sagitta frame must be >= 7 bytes (address, type, id, 4-byte hash), "
                          f"got {len(frame)}", expected=">= 7", actual=len(frame), device="sagitta")
    body = frame[:-4]
    if verify:
        actual = xxh32(body, SAGITTA_XXH32_SEED)
        (expected,) = _HASH.unpack_from(frame, len(frame) - 4)
        if actual != expected:
            raise ChecksumError(f"xxh32 mismatch: frame says 0x{expected:08X}, body hashes to 0x{actual:08X}",
                                expected=expected, actual=actual, device="sagitta")
    return body


@dataclass(frozen=True)
class SetParameter:
    """Command 0x00: set parameter ``param_id`` to ``payload`` (raw bytes after the id)."""

    param_id: int
    payload: bytes = b""
    address: int = ADDRESS

    def body(self) -> bytes:
        return bytes((self.address, CommandType.SET_PARAMETER, self.param_id)) + self.payload

    def encode(self) -> bytes:
        return encode_frame(self.body())

    @property
    def value(self) -> Parameter:
        """The payload decoded as its parameter record."""
        return decode_parameter(self.param_id, self.payload)


@dataclass(frozen=True)
class RequestParameter:
    """Command 0x01: request the value of parameter ``param_id``."""

    param_id: int
    address: int = ADDRESS

    def body(self) -> bytes:
        return bytes((self.address, CommandType.REQUEST_PARAMETER, self.param_id))

    def encode(self) -> bytes:
        return encode_frame(self.body())


@dataclass(frozen=True)
class RequestTelemetry:
    """Command 0x02: request telemetry ``tlm_id``."""

    tlm_id: int
    address: int = ADDRESS

    def body(self) -> bytes:
        return bytes((self.address, CommandType.REQUEST_TELEMETRY, self.tlm_id))

    def encode(self) -> bytes:
        return encode_frame(self.body())


@dataclass(frozen=True)
class ActionCommand:
    """Command 0x03: action ``action_id`` with ``payload``."""

    action_id: int
    payload: bytes = b""
    address: int = ADDRESS

    def body(self) -> bytes:
        return bytes((self.address, CommandType.ACTION, self.action_id)) + self.payload

    def encode(self) -> bytes:
        return encode_frame(self.body())


@dataclass(frozen=True)
class SetParameterReply:
    """Reply 128: ``21 80 <param id> <status>``."""

    param_id: int
    status: int = Status.OK
    address: int = ADDRESS

    def body(self) -> bytes:
        return bytes((self.address, ReplyType.SET_PARAMETER, self.param_id, self.status))

    def encode(self) -> bytes:
        return encode_frame(self.body())


@dataclass(frozen=True)
class ParameterReply:
    """Reply 129: ``21 81 <param id>`` + the parameter payload (no status byte)."""

    param_id: int
    payload: bytes = b""
    address: int = ADDRESS

    def body(self) -> bytes:
        return bytes((self.address, ReplyType.PARAMETER, self.param_id)) + self.payload

    def encode(self) -> bytes:
        return encode_frame(self.body())

    @property
    def value(self) -> Parameter:
        return decode_parameter(self.param_id, self.payload)


@dataclass(frozen=True)
class TelemetryReply:
    """Reply 130 (requested) or 132 (asynchronous): 16-byte header + payload.

    Header: address, type, telemetry id, status, u32 counter (undocumented; this emulator
    puts the camera frame counter there), u64 Unix time in µs.
    """

    tlm_id: int
    status: int = Status.OK
    counter: int = 0
    unix_time_us: int = 0
    payload: bytes = b""
    asynchronous: bool = False
    address: int = ADDRESS

    def __post_init__(self) -> None:
        if not 0 <= self.counter <= 0xFFFFFFFF:
            raise ParameterError(f"counter must be in 0..2**32-1, got {self.counter}", device="sagitta")
        if not 0 <= self.unix_time_us < 1 << 64:
            raise ParameterError(f"unix_time_us must be in 0..2**64-1, got {self.unix_time_us}",
                                 device="sagitta")

    def body(self) -> bytes:
        kind = ReplyType.ASYNC_TELEMETRY if self.asynchronous else ReplyType.TELEMETRY
        return _TLM_HEADER.pack(self.address, kind, self.tlm_id, self.status, self.counter,
                                self.unix_time_us) + self.payload

    def encode(self) -> bytes:
        return encode_frame(self.body())

    @property
    def value(self) -> Telemetry:
        """The payload decoded as its telemetry record."""
        return decode_telemetry(self.tlm_id, self.payload)


@dataclass(frozen=True)
class ActionReply:
    """Reply 131: ``21 83 <action id> <status>`` + payload (the hash is sent; [I])."""

    action_id: int
    status: int = Status.OK
    payload: bytes = b""
    address: int = ADDRESS

    def body(self) -> bytes:
        return bytes((self.address, ReplyType.ACTION, self.action_id, self.status)) + self.payload

    def encode(self) -> bytes:
        return encode_frame(self.body())


SagittaMessage = (SetParameter | RequestParameter | RequestTelemetry | ActionCommand
                  | SetParameterReply | ParameterReply | TelemetryReply | ActionReply)


def _need(body: bytes, n: int, what: str) -> None:
    if len(body) < n:
        raise LengthError(f"{what} body must be >= {n} bytes, got {len(body)}", expected=f">= {n}",
                          actual=len(body), device="sagitta")


def decode_body(body: bytes) -> SagittaMessage:
    """Decode a frame body (hash removed) into a message."""
    _need(body, 3, "Sagitta")
    address, kind, ident = body[0], body[1], body[2]
    rest = body[3:]
    if kind == CommandType.SET_PARAMETER:
        return SetParameter(ident, rest, address)
    if kind == CommandType.REQUEST_PARAMETER:
        return RequestParameter(ident, address)
    if kind == CommandType.REQUEST_TELEMETRY:
        return RequestTelemetry(ident, address)
    if kind == CommandType.ACTION:
        return ActionCommand(ident, rest, address)
    if kind == ReplyType.SET_PARAMETER:
        _need(body, 4, "set-parameter reply")
        return SetParameterReply(ident, body[3], address)
    if kind == ReplyType.PARAMETER:
        return ParameterReply(ident, rest, address)
    if kind in (ReplyType.TELEMETRY, ReplyType.ASYNC_TELEMETRY):
        _need(body, 16, "telemetry reply")
        _, _, _, status, counter, unix_us = _TLM_HEADER.unpack_from(body)
        return TelemetryReply(ident, status, counter, unix_us, body[16:],
                              kind == ReplyType.ASYNC_TELEMETRY, address)
    if kind == ReplyType.ACTION:
        _need(body, 4, "action reply")
        return ActionReply(ident, body[3], body[4:], address)
    raise UnknownMessageError(f"unknown Sagitta command/reply type 0x{kind:02X}; commands 0x00-0x03, "
                              "replies 128-132", device="sagitta", message_id=kind, offset=1)


def decode(frame: bytes, *, verify: bool = True) -> SagittaMessage:
    """Decode one unescaped frame (body + xxh32); ``verify=False`` skips the hash check."""
    return decode_body(split_frame(frame, verify=verify))


def decode_solution(frame: bytes) -> SagittaSolution:
    """Decode a Solution telemetry frame (type 130 or 132, id 24) given unescaped or on the wire."""
    if frame[:1] == b"\xc0":
        frame = slip.decode(frame)
    msg = decode(frame)
    if not isinstance(msg, TelemetryReply) or msg.tlm_id != SagittaSolution.TLM_ID:
        raise UnknownMessageError(f"not a Solution telemetry frame: {msg!r}", device="sagitta")
    value = msg.value
    assert isinstance(value, SagittaSolution)
    return value


# ---- client-side encoders (the flight computer's commands) ----

def encode_set_parameter(param: Parameter, *, address: int = ADDRESS) -> bytes:
    """Wire bytes of a set-parameter command for a parameter record."""
    return SetParameter(param.PARAM_ID, param.pack(), address).encode()


def encode_request_parameter(param_id: int, *, address: int = ADDRESS) -> bytes:
    """Wire bytes of a request-parameter command."""
    _byte("param_id", param_id)
    return RequestParameter(param_id, address).encode()


def encode_request_telemetry(tlm_id: int, *, address: int = ADDRESS) -> bytes:
    """Wire bytes of a request-telemetry command (e.g. 24 for Solution)."""
    _byte("tlm_id", tlm_id)
    return RequestTelemetry(tlm_id, address).encode()


def encode_action(action_id: int, payload: bytes = b"", *, address: int = ADDRESS) -> bytes:
    """Wire bytes of an action command."""
    _byte("action_id", action_id)
    return ActionCommand(action_id, payload, address).encode()


def encode_boot(region: int = 1, *, address: int = ADDRESS) -> bytes:
    """Boot action (id 1) with the region byte (1 = main firmware, as c2a-aobc sends)."""
    _byte("region", region)
    return encode_action(ActionId.BOOT, bytes((region,)), address=address)


def encode_set_time(unix_time_us: int, *, address: int = ADDRESS) -> bytes:
    """SetTime action (id 14): u64 LE Unix time in µs."""
    if not 0 <= unix_time_us < 1 << 64:
        raise ParameterError(f"unix_time_us must be in 0..2**64-1, got {unix_time_us}", device="sagitta")
    return encode_action(ActionId.SET_TIME, struct.pack("<Q", unix_time_us), address=address)


@dataclass(frozen=True)
class ReaderStats:
    """Counters of a :class:`SagittaReader`."""

    frames_ok: int = 0
    bad_checksum: int = 0
    bad_length: int = 0
    unknown_type: int = 0
    bad_escape: int = 0
    oversized: int = 0
    garbage_bytes: int = 0


class SagittaReader:
    """Incremental decoder for a Sagitta byte stream: ``feed(bytes) -> list[message]``.

    Frames with a bad hash, bad escape, too short, or an unknown type are dropped and counted.
    """

    def __init__(self, *, max_frame: int = 2 * MAX_REPLY_FRAME, verify: bool = True) -> None:
        self._slip = slip.SlipDecoder(max_frame=max_frame)
        self._verify = verify
        self._ok = self._bad_hash = self._bad_len = self._unknown = 0

    def feed(self, data: bytes) -> list[SagittaMessage]:
        out: list[SagittaMessage] = []
        for frame in self._slip.feed(data):
            try:
                out.append(decode(frame, verify=self._verify))
            except ChecksumError:
                self._bad_hash += 1
            except LengthError:
                self._bad_len += 1
            except UnknownMessageError:
                self._unknown += 1
            else:
                self._ok += 1
        return out

    @property
    def stats(self) -> ReaderStats:
        s = self._slip.stats
        return ReaderStats(self._ok, self._bad_hash, self._bad_len, self._unknown, s.bad_escape,
                           s.oversized, s.garbage_bytes)
