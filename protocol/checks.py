"""Frame checks: XXH32 (Arcsec Sagitta) and CRC-16/MCRF4XX (Sinclair/Rocket Lab NSP).

XXH32 comes from the ``xxhash`` package (seed 1425 for Sagitta). CRC-16/MCRF4XX
(poly 0x1021 reflected = 0x8408, init 0xFFFF, no final XOR, check value 0x6F91 over
b"123456789") has two implementations:

* :func:`crc16_mcrf4xx_reference` uses the ``crc`` package (a maintained CRC library).
  It is pure Python and was measured at about 210 µs for an 80-byte frame, ten times the
  whole frame budget of 50 µs (20 000 frames/s), so it is the reference, not the hot path.
* :func:`crc16_mcrf4xx` is the hot path and contains no CRC loop of ours: a reflected CRC
  equals the bit-reversed unreflected CRC of the bit-reversed bytes, so it calls the
  C implementation of CRC-16/XMODEM-style updating in :func:`binascii.crc_hqx` (stdlib) on
  ``data.translate(bit-reversal table)``. Tests check it against the reference on random
  data and against the published check value; ``bench/protocol.py`` measures both.
"""

from __future__ import annotations

import binascii

import crc
import xxhash

__all__ = [
    "CRC16_MCRF4XX_CHECK",
    "SAGITTA_XXH32_SEED",
    "crc16_mcrf4xx",
    "crc16_mcrf4xx_reference",
    "xxh32",
]

SAGITTA_XXH32_SEED = 1425
"""Seed of the Sagitta frame hash (0x0591)."""

CRC16_MCRF4XX_CHECK = 0x6F91
"""CRC-16/MCRF4XX of b"123456789" (the catalogue check value)."""

_REV8 = bytes(int(f"{i:08b}"[::-1], 2) for i in range(256))

_MCRF4XX = crc.Configuration(
    width=16,
    polynomial=0x1021,
    init_value=0xFFFF,
    final_xor_value=0x0000,
    reverse_input=True,
    reverse_output=True,
)
_REFERENCE = crc.Calculator(_MCRF4XX, optimized=True)


def xxh32(data: bytes, seed: int = SAGITTA_XXH32_SEED) -> int:
    """XXH32 of ``data`` with ``seed`` (default: the Sagitta seed 1425)."""
    return xxhash.xxh32_intdigest(data, seed)


def _rev16(value: int) -> int:
    return (_REV8[value & 0xFF] << 8) | _REV8[value >> 8]


def crc16_mcrf4xx(data: bytes, init: int = 0xFFFF) -> int:
    """CRC-16/MCRF4XX of ``data`` (fast path through :func:`binascii.crc_hqx`).

    ``init`` is the register value in the reflected domain (0xFFFF for NSP); passing a
    previous result continues a running CRC.
    """
    return _rev16(binascii.crc_hqx(data.translate(_REV8), _rev16(init)))


def crc16_mcrf4xx_reference(data: bytes) -> int:
    """CRC-16/MCRF4XX of ``data`` computed by the ``crc`` package (slow, the reference)."""
    return int(_REFERENCE.checksum(data))
