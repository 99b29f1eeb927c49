"""Sagitta telemetry payloads (after the 16-byte telemetry header), one record per ID of
``sagitta.md`` §7. Quaternions keep the wire's scalar-first order in ``*_wxyz`` fields;
properties give the project's scalar-last ``*_xyzw`` form.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from .errors import UnknownMessageError
from .record import Record

__all__ = [
    "TELEMETRY", "AutoBlob", "BlobStats", "Blobs", "Centroids", "Histogram", "MatchedCentroids",
    "Power", "SagittaSolution", "Telemetry", "Temperature", "TimeTlm", "Version", "decode_telemetry",
    "wxyz_to_xyzw",
]


def wxyz_to_xyzw(q: tuple[float, ...]) -> tuple[float, float, float, float]:
    """Scalar-first wire order -> scalar-last project order."""
    return (q[1], q[2], q[3], q[0])


@dataclass(frozen=True)
class Telemetry(Record):
    """Base of telemetry payload records; ``TLM_ID`` is the wire id. Floats are kept as given
    (no binary32 normalisation): ``decode_telemetry(id, t.pack())`` holds the rounded values."""

    TLM_ID: ClassVar[int] = -1
    NORMALISE: ClassVar[bool] = False


@dataclass(frozen=True)
class TimeTlm(Telemetry):
    """ID 1 (S2E only): runtime since power-on and Unix time."""

    TLM_ID: ClassVar[int] = 1
    LAYOUT = (("runtime_ms", "I", 1), ("unix_time_us", "Q", 1))
    runtime_ms: int = 0
    unix_time_us: int = 0


@dataclass(frozen=True)
class Version(Telemetry):
    """ID 2. Only ``program`` (1 bootloader, 2 main firmware) is sourced (HS2); the
    u8 program, u8 major, u8 minor, u8 patch layout is this emulator's [I]."""

    TLM_ID: ClassVar[int] = 2
    LAYOUT = (("program", "B", 1), ("major", "B", 1), ("minor", "B", 1), ("patch", "B", 1))
    program: int = 2
    major: int = 1
    minor: int = 0
    patch: int = 0


POWER_RAILS = ("mcu", "fpga_core", "fpga_1v8", "fpga_2v5", "cmv_2v1", "cmv_vddpix", "cmv_3v3", "cmv_vres")


@dataclass(frozen=True)
class Power(Telemetry):
    """ID 11: (current A, voltage V) per rail, in the order of ``POWER_RAILS``."""

    TLM_ID: ClassVar[int] = 11
    LAYOUT = (("rails", "ff", 8),)
    rails: tuple[tuple[float, float], ...] = ((0.0, 0.0),) * 8


@dataclass(frozen=True)
class SagittaSolution(Telemetry):
    """ID 24, the attitude solution (67 bytes)."""

    TLM_ID: ClassVar[int] = 24
    LAYOUT = (("attitude_wxyz", "f", 4), ("confidence", "f", 1), ("tracking_wxyz", "f", 4),
              ("n_removed", "B", 1), ("n_centroided", "B", 1), ("n_matched", "B", 1),
              ("lisa_wxyz", "f", 4), ("lisa_percentage_close", "f", 1), ("lisa_n_close", "B", 1),
              ("tracker_mode", "B", 1), ("valid_flag", "B", 1), ("stable_count", "I", 1),
              ("strategy", "B", 1))
    attitude_wxyz: tuple[float, ...] = (1.0, 0.0, 0.0, 0.0)
    confidence: float = 0.0
    tracking_wxyz: tuple[float, ...] = (1.0, 0.0, 0.0, 0.0)
    n_removed: int = 0
    n_centroided: int = 0
    n_matched: int = 0
    lisa_wxyz: tuple[float, ...] = (1.0, 0.0, 0.0, 0.0)
    lisa_percentage_close: float = 0.0
    lisa_n_close: int = 0
    tracker_mode: int = 1
    valid_flag: int = 0
    stable_count: int = 0
    strategy: int = 0

    @property
    def quaternion_xyzw(self) -> tuple[float, float, float, float]:
        """Attitude (body_from_icrf, mounting applied onboard), scalar last."""
        return wxyz_to_xyzw(self.attitude_wxyz)

    @property
    def tracking_quaternion_xyzw(self) -> tuple[float, float, float, float]:
        return wxyz_to_xyzw(self.tracking_wxyz)

    @property
    def lisa_quaternion_xyzw(self) -> tuple[float, float, float, float]:
        return wxyz_to_xyzw(self.lisa_wxyz)

    @property
    def valid(self) -> bool:
        """The valid flag, as the c2a-aobc client reads it (byte == 1)."""
        return self.valid_flag == 1


@dataclass(frozen=True)
class Temperature(Telemetry):
    """ID 27, °C."""

    TLM_ID: ClassVar[int] = 27
    LAYOUT = (("mcu_c", "f", 1), ("cmos_c", "f", 1), ("fpga_c", "f", 1))
    mcu_c: float = 0.0
    cmos_c: float = 0.0
    fpga_c: float = 0.0


@dataclass(frozen=True)
class Histogram(Telemetry):
    """ID 28: sections A-D, 9 bins each."""

    TLM_ID: ClassVar[int] = 28
    LAYOUT = (("sections", "I" * 9, 4),)
    sections: tuple[tuple[int, ...], ...] = ((0,) * 9,) * 4


@dataclass(frozen=True)
class Blobs(Telemetry):
    """ID 36: blob counts and the first 8 blob positions (integer pixels)."""

    TLM_ID: ClassVar[int] = 36
    LAYOUT = (("count", "H", 1), ("count_used", "H", 1), ("four_lines_skipped", "H", 1),
              ("blobs", "HH", 8))
    count: int = 0
    count_used: int = 0
    four_lines_skipped: int = 0
    blobs: tuple[tuple[int, int], ...] = ((0, 0),) * 8


@dataclass(frozen=True)
class Centroids(Telemetry):
    """ID 37: count and 16 (x_px, y_px, u8 magnitude code)."""

    TLM_ID: ClassVar[int] = 37
    LAYOUT = (("count", "H", 1), ("centroids", "ffB", 16))
    count: int = 0
    centroids: tuple[tuple[float, float, int], ...] = ((0.0, 0.0, 0),) * 16


@dataclass(frozen=True)
class AutoBlob(Telemetry):
    """ID 39: the current blob threshold."""

    TLM_ID: ClassVar[int] = 39
    LAYOUT = (("threshold", "f", 1),)
    threshold: float = 0.0


@dataclass(frozen=True)
class MatchedCentroids(Telemetry):
    """ID 40: count and 16 (catalog id, x_px, y_px, err_x_px, err_y_px)."""

    TLM_ID: ClassVar[int] = 40
    LAYOUT = (("count", "B", 1), ("stars", "Iffff", 16))
    count: int = 0
    stars: tuple[tuple[int, float, float, float, float], ...] = ((0, 0.0, 0.0, 0.0, 0.0),) * 16


@dataclass(frozen=True)
class BlobStats(Telemetry):
    """ID 49: count byte, then 16 (noise_limit, threshold, valid_blobs, overflows)."""

    TLM_ID: ClassVar[int] = 49
    LAYOUT = (("count", "B", 1), ("sections", "BBBB", 16))
    count: int = 16
    sections: tuple[tuple[int, int, int, int], ...] = ((0, 0, 0, 0),) * 16


TELEMETRY: dict[int, type[Telemetry]] = {
    cls.TLM_ID: cls for cls in (TimeTlm, Version, Power, SagittaSolution, Temperature, Histogram,
                                Blobs, Centroids, AutoBlob, MatchedCentroids, BlobStats)
}
"""Telemetry ID -> record class, for every telemetry ID of the spec."""


def decode_telemetry(tlm_id: int, payload: bytes) -> Telemetry:
    """Decode a telemetry payload (after the 16-byte header) into its record."""
    cls = TELEMETRY.get(tlm_id)
    if cls is None:
        raise UnknownMessageError(f"unknown Sagitta telemetry id {tlm_id}; known: {sorted(TELEMETRY)}",
                                  device="sagitta", message_id=tlm_id)
    return cls.unpack(payload)
