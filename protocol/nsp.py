"""NSP (Nearspace/Sinclair protocol): the message layer shared by the ST-16RT2 and the wheels.

Unescaped message: ``dst | src | MCF | data... | CRC-16/MCRF4XX LE`` (CRC over dst..data).
MCF bit 7 Poll/Final, bit 6 B, bit 5 ACK, bits 4-0 command code. Serial links carry
``C0 | SLIP(message) | C0``. The I2C-style profile (RW-0.003 under C2A) carries no address
bytes on the wire but includes them in the CRC, and has no leading FEND: see
:func:`encode_i2c_command`, :func:`decode_i2c_command`, :func:`encode_i2c_reply`,
:func:`decode_i2c_reply`.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

from . import slip
from .checks import crc16_mcrf4xx
from .errors import ChecksumError, LengthError, ParameterError

__all__ = [
    "ACK", "B_BIT", "CODE_MASK", "HOST_ADDRESS", "I2C_REPLY_LENGTH", "POLL", "NspCode", "NspMessage",
    "decode", "decode_i2c_command", "decode_i2c_reply", "encode_i2c_command", "encode_i2c_reply",
    "reply_to",
]

POLL = 0x80
"""MCF Poll (command: reply wanted) / Final (reply: last frame) bit."""
B_BIT = 0x40
"""MCF B bit, copied from command to reply."""
ACK = 0x20
"""MCF ACK bit (reply: 1 = executed, 0 = NACK)."""
CODE_MASK = 0x1F

HOST_ADDRESS = 0x11
"""Flight-computer address used by COSMOS, rxnReflect and C2A."""

I2C_REPLY_LENGTH = 15
"""The C2A RW-0.003 driver reads exactly 15 bytes per reply (9 + 6 for worst-case escaping)."""


class NspCode(IntEnum):
    PING = 0x00
    INIT = 0x01
    PEEK = 0x02
    POKE = 0x03
    TELEMETRY = 0x04
    CRC = 0x06
    READ_FILE = 0x07
    WRITE_FILE = 0x08
    READ_EDAC = 0x09
    WRITE_EDAC = 0x0A
    GO = 0x0B
    READ_RESULT = 0x0D
    IMAGE = 0x10
    COMBINATION = 0x12
    TIME = 0x13


def _check_byte(name: str, value: int, hi: int = 255) -> None:
    if not 0 <= value <= hi:
        raise ParameterError(f"{name} must be in 0..{hi}, got {value}", device="nsp")


@dataclass(frozen=True)
class NspMessage:
    """One NSP message. ``poll`` is the Poll/Final bit, ``b`` the B bit, ``ack`` the ACK bit."""

    dst: int
    src: int
    code: int
    data: bytes = b""
    poll: bool = True
    ack: bool = False
    b: bool = False

    def __post_init__(self) -> None:
        if not (0 <= self.dst <= 255 and 0 <= self.src <= 255 and 0 <= self.code <= CODE_MASK):
            _check_byte("dst", self.dst)
            _check_byte("src", self.src)
            _check_byte("code", self.code, CODE_MASK)

    @property
    def mcf(self) -> int:
        """The message control field byte."""
        return (POLL if self.poll else 0) | (B_BIT if self.b else 0) | (ACK if self.ack else 0) | self.code

    @classmethod
    def from_mcf(cls, dst: int, src: int, mcf: int, data: bytes = b"") -> NspMessage:
        return cls(dst, src, mcf & CODE_MASK, data, bool(mcf & POLL), bool(mcf & ACK), bool(mcf & B_BIT))

    def message(self) -> bytes:
        """Unescaped message bytes including the CRC."""
        head = bytes((self.dst, self.src, self.mcf)) + self.data
        crc = crc16_mcrf4xx(head)
        return head + bytes((crc & 0xFF, crc >> 8))

    def encode(self) -> bytes:
        """Serial wire bytes: ``C0 | SLIP(message) | C0``."""
        return slip.encode(self.message())


def reply_to(command: NspMessage, own_address: int, data: bytes = b"", *, ack: bool = True,
             final: bool = True) -> NspMessage:
    """The reply to ``command``: addresses swapped (dst = its src), B copied, same code."""
    return NspMessage(command.src, own_address, command.code, data, final, ack, command.b)


def _check_crc(covered: bytes, crc_bytes: bytes) -> None:
    actual = crc16_mcrf4xx(covered)
    expected = crc_bytes[0] | (crc_bytes[1] << 8)
    if actual != expected:
        raise ChecksumError(f"CRC-16 mismatch: frame says 0x{expected:04X}, data gives 0x{actual:04X}",
                            expected=expected, actual=actual, device="nsp")


def decode(frame: bytes) -> NspMessage:
    """Decode one unescaped serial NSP message (>= 5 bytes, CRC checked)."""
    if len(frame) < 5:
        raise LengthError(f"NSP message must be >= 5 bytes (dst, src, MCF, CRC16), got {len(frame)}",
                          expected=">= 5", actual=len(frame), device="nsp")
    _check_crc(frame[:-2], frame[-2:])
    return NspMessage.from_mcf(frame[0], frame[1], frame[2], frame[3:-2])


def encode_i2c_command(msg: NspMessage, *, escape: bool = True) -> bytes:
    """I2C-profile command bytes after the bus address: ``SLIP(src MCF data CRC) C0``.

    The CRC covers ``dst src MCF data`` (dst = the bus address, not transmitted).
    ``escape=False`` reproduces the C2A INIT, which is sent without SLIP escaping.
    """
    crc_bytes = msg.message()[-2:]
    inner = bytes((msg.src, msg.mcf)) + msg.data + crc_bytes
    return (slip.escape(inner) if escape else inner) + b"\xc0"


def decode_i2c_command(frame: bytes, bus_address: int) -> NspMessage:
    """Decode an unescaped I2C-profile command (``src MCF data CRC``) sent to ``bus_address``."""
    if len(frame) < 4:
        raise LengthError(f"I2C NSP command must be >= 4 bytes (src, MCF, CRC16), got {len(frame)}",
                          expected=">= 4", actual=len(frame), device="nsp")
    _check_crc(bytes((bus_address,)) + frame[:-2], frame[-2:])
    return NspMessage.from_mcf(bus_address, frame[0], frame[1], frame[2:-2])


def encode_i2c_reply(msg: NspMessage, *, pad_to: int = I2C_REPLY_LENGTH, pad: int = 0x00) -> bytes:
    """I2C-profile reply: ``SLIP(MCF data CRC) C0`` padded to ``pad_to`` bytes.

    The CRC covers ``dst src MCF data`` (host address, wheel address; neither transmitted).
    """
    crc_bytes = msg.message()[-2:]
    body = slip.escape(bytes((msg.mcf,)) + msg.data + crc_bytes) + b"\xc0"
    return body + bytes((pad,)) * max(0, pad_to - len(body))


def decode_i2c_reply(raw: bytes, *, host: int, wheel: int) -> NspMessage:
    """Decode an I2C-profile reply read (up to the first 0xC0; padding ignored)."""
    end = raw.find(b"\xc0")
    if end < 0:
        raise LengthError("I2C NSP reply holds no 0xC0 terminator", expected="a 0xC0 byte",
                          actual=len(raw), device="nsp")
    frame = slip.unescape(raw[:end])
    if len(frame) < 3:
        raise LengthError(f"I2C NSP reply must be >= 3 bytes (MCF, CRC16), got {len(frame)}",
                          expected=">= 3", actual=len(frame), device="nsp")
    _check_crc(bytes((host, wheel)) + frame[:-2], frame[-2:])
    return NspMessage.from_mcf(host, wheel, frame[0], frame[1:-2])
