"""The reference flight computer's own reading and writing of the bytes (no ``protocol`` import).

Written from the definitions in ``docs/protocol-mapping.md`` and the shared specs, not from the
emulator's encoders, so that a sign or order error in an encoder shows up as a wrong attitude
here instead of cancelling out. Only the framing primitives are shared knowledge: SLIP (RFC 1055
escapes), XXH32 seed 1425 (the ``xxhash`` library, as c2a-aobc uses Yann Collet's reference code)
and CRC-16/MCRF4XX (written out below).

Attitude: the Sagitta Solution quaternion is q_i2b, scalar first, in the passive sense of
c2a-aobc ``quaternion.c``: ``v_body = A(q) v_icrf`` with
``A(q) = (q4^2 - |q|^2) I + 2 q q^T - 2 q4 [q x]`` (:func:`attitude_matrix`). The Mounting
parameter is q_c2b in the same sense, ``v_body = A(q_c2b) v_sensor``.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

import numpy as np
import xxhash

__all__ = [
    "NspFrame", "NspReader", "SagittaFrames", "Solution", "TelemetryFrame", "attitude_matrix", "crc16",
    "mounting_wxyz", "nsp_command", "sagitta_command", "slip_escape", "slip_unescape",
]

FEND, FESC, TFEND, TFESC = 0xC0, 0xDB, 0xDC, 0xDD
SAGITTA_SEED = 1425


def slip_escape(data: bytes) -> bytes:
    return data.replace(b"\xdb", b"\xdb\xdd").replace(b"\xc0", b"\xdb\xdc")


def slip_unescape(data: bytes) -> bytes | None:
    """The unescaped bytes, or None for a bad escape (DB not followed by DC or DD)."""
    if FESC not in data:  # nothing escaped (most frames)
        return bytes(data)
    out = bytearray()
    i = 0
    while i < len(data):
        b = data[i]
        if b == FESC:
            if i + 1 >= len(data) or data[i + 1] not in (TFEND, TFESC):
                return None
            out.append(FEND if data[i + 1] == TFEND else FESC)
            i += 2
        else:
            out.append(b)
            i += 1
    return bytes(out)


class _Splitter:
    """Cuts a byte stream into the frames between 0xC0 delimiters (unescaped, non-empty)."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self._started = False
        self.bad_frames = 0

    def feed(self, data: bytes) -> list[bytes]:
        frames = []
        parts = bytes(data).split(b"\xc0")  # the pieces between delimiters (a reply is one piece)
        for k, part in enumerate(parts):
            if k > 0:  # a delimiter before this piece closes the frame in progress
                if self._started and self._buf:
                    raw = slip_unescape(bytes(self._buf))
                    if raw is None:
                        self.bad_frames += 1
                    else:
                        frames.append(raw)
                self._buf.clear()
                self._started = True
            if self._started:
                self._buf += part
        return frames


# ---- Sagitta ----

def sagitta_command(kind: int, ident: int, payload: bytes = b"", address: int = 0x21) -> bytes:
    """``C0 | escaped(address kind ident payload | xxh32 LE) | C0`` (sagitta.md §2-4)."""
    body = bytes((address, kind, ident)) + payload
    return b"\xc0" + slip_escape(body + struct.pack("<I", xxhash.xxh32_intdigest(body, SAGITTA_SEED))) + b"\xc0"


def mounting_wxyz(body_from_sensor_xyzw) -> tuple[float, float, float, float]:
    """The Mounting parameter (w, x, y, z) for a mount given as a scalar-last Hamilton rotation
    that turns sensor components into body components (scipy's ``body_from_sensor``): the
    passive q_c2b with A(q_c2b) = that matrix is its conjugate."""
    x, y, z, w = (float(c) for c in body_from_sensor_xyzw)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    return (w / n, -x / n, -y / n, -z / n)


def attitude_matrix(w: float, x: float, y: float, z: float) -> np.ndarray:
    """A(q) = (q4^2 - |q|^2) I + 2 q q^T - 2 q4 [q x] of a unit quaternion, scalar ``w``."""
    v = np.array([x, y, z], dtype=float)
    qx = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]], dtype=float)
    return (w * w - v @ v) * np.eye(3) + 2.0 * np.outer(v, v) - 2.0 * w * qx


@dataclass(frozen=True)
class Solution:
    """Solution telemetry (ID 24) as the flight software reads it."""

    attitude_wxyz: tuple[float, float, float, float]
    confidence: float
    n_matched: int
    tracker_mode: int
    valid_flag: int
    stable_count: int
    strategy: int

    @property
    def valid(self) -> bool:
        """Valid flag 1 and a unit quaternion (c2a-aobc rejects a valid flag with a bad norm)."""
        n = sum(c * c for c in self.attitude_wxyz)
        return self.valid_flag == 1 and abs(n - 1.0) < 1e-3

    @property
    def body_from_icrf(self) -> np.ndarray:
        """A(q_i2b): maps ICRF components to body components."""
        return attitude_matrix(*self.attitude_wxyz)


_SOLUTION = struct.Struct("<4ff4fBBB4ffBBBIB")


@dataclass(frozen=True)
class TelemetryFrame:
    """A telemetry reply (130) or push (132): id, status, counter, Unix time (µs) and payload."""

    asynchronous: bool
    tlm_id: int
    status: int
    counter: int
    unix_time_us: int
    payload: bytes

    def solution(self) -> Solution | None:
        if self.tlm_id != 24 or len(self.payload) != _SOLUTION.size:
            return None
        f = _SOLUTION.unpack(self.payload)
        return Solution(attitude_wxyz=tuple(f[0:4]), confidence=f[4], n_matched=f[11], tracker_mode=f[18],
                        valid_flag=f[19], stable_count=f[20], strategy=f[21])


@dataclass(frozen=True)
class ReplyFrame:
    """A set-parameter (128), parameter (129) or action (131) reply: type, id, status."""

    kind: int
    ident: int
    status: int


class SagittaFrames:
    """Sagitta replies from a byte stream; frames with a bad hash or address are counted and dropped."""

    def __init__(self, address: int = 0x21) -> None:
        self.address = address
        self._split = _Splitter()
        self.bad_hash = 0

    def feed(self, data: bytes) -> list[TelemetryFrame | ReplyFrame]:
        out: list[TelemetryFrame | ReplyFrame] = []
        for raw in self._split.feed(data):
            if len(raw) < 7 or raw[0] != self.address:
                continue
            body, digest = raw[:-4], struct.unpack("<I", raw[-4:])[0]
            if xxhash.xxh32_intdigest(body, SAGITTA_SEED) != digest:
                self.bad_hash += 1
                continue
            kind = body[1]
            if kind in (130, 132) and len(body) >= 16:
                counter, unix_us = struct.unpack_from("<IQ", body, 4)
                out.append(TelemetryFrame(kind == 132, body[2], body[3], counter, unix_us, body[16:]))
            elif kind in (128, 131) and len(body) >= 4:
                out.append(ReplyFrame(kind, body[2], body[3]))
            elif kind == 129:
                out.append(ReplyFrame(kind, body[2], 0))
        return out


# ---- NSP (wheels) ----

def _crc16_bitwise(data: bytes) -> int:
    """CRC-16/MCRF4XX bit by bit (the definition; builds :data:`_CRC16_TABLE`)."""
    crc = 0xFFFF
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = (crc >> 1) ^ 0x8408 if crc & 1 else crc >> 1
    return crc


def _table_entry(byte: int) -> int:
    crc = byte
    for _ in range(8):
        crc = (crc >> 1) ^ 0x8408 if crc & 1 else crc >> 1
    return crc


_CRC16_TABLE = tuple(_table_entry(b) for b in range(256))
"""The register after shifting one byte's eight bits through (``crc ^= byte`` then eight steps is
``(crc >> 8) ^ _CRC16_TABLE[(crc ^ byte) & 0xFF]``): a byte per lookup instead of eight bit steps."""


def crc16(data: bytes) -> int:
    """CRC-16/MCRF4XX: polynomial 0x1021 reflected (0x8408), initial 0xFFFF, no final XOR
    (table-driven: one lookup per byte; every wheel request and reply of a cycle is checked)."""
    crc = 0xFFFF
    table = _CRC16_TABLE
    for b in data:
        crc = (crc >> 8) ^ table[(crc ^ b) & 0xFF]
    return crc


def nsp_command(dst: int, code: int, data: bytes = b"", *, poll: bool = True, src: int = 0x11) -> bytes:
    """``C0 | escaped(dst src MCF data | CRC LE) | C0``; MCF = Poll (0x80) | code."""
    msg = bytes((dst, src, (0x80 if poll else 0) | code)) + data
    return b"\xc0" + slip_escape(msg + struct.pack("<H", crc16(msg))) + b"\xc0"


@dataclass(frozen=True)
class NspFrame:
    dst: int
    src: int
    ack: bool
    final: bool
    code: int
    data: bytes


class NspReader:
    """NSP replies from a byte stream; a bad CRC or a short frame is counted and dropped."""

    def __init__(self) -> None:
        self._split = _Splitter()
        self.crc_errors = 0

    def feed(self, data: bytes) -> list[NspFrame]:
        out = []
        for raw in self._split.feed(data):
            if len(raw) < 5 or crc16(raw[:-2]) != struct.unpack("<H", raw[-2:])[0]:
                self.crc_errors += 1
                continue
            mcf = raw[2]
            out.append(NspFrame(raw[0], raw[1], bool(mcf & 0x20), bool(mcf & 0x80), mcf & 0x1F, raw[3:-2]))
        return out
