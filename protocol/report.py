"""What the tracker model hands to a device model once per camera frame.

:class:`TrackerReport` is structural (a :class:`typing.Protocol`): the emulator's
``TrackerOutput`` satisfies it without conversion. :class:`FrameReport` is a plain frozen
implementation for tests, benchmarks and the reference flight computer.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

__all__ = ["MODES", "REASONS", "STRATEGIES", "FrameReport", "TrackerReport", "as_bool", "as_float", "as_int",
           "as_items", "as_str"]

MODES = ("BOOT", "STANDBY", "LOST_IN_SPACE", "TRACKING", "FAULT")
REASONS = ("ok", "too_few_stars", "no_match", "low_confidence", "sun_in_fov", "earth_in_fov",
           "moon_in_fov", "rate_too_high", "booting", "standby")
STRATEGIES = ("lisa", "tracking")


@runtime_checkable
class TrackerReport(Protocol):
    """The tracker's output for one frame (attribute names fixed with the emulator).

    ``quaternion_xyzw`` is sensor_from_icrf, scalar last, w >= 0; ``rate_rad_s`` and
    ``sigma_arcsec`` are about the sensor axes; ``centroids`` are (x_px, y_px, magnitude)
    brightest first; ``matched`` are (catalog_id, x_px, y_px, err_x_px, err_y_px).
    """

    t_ns: int
    frame: int
    mode: str
    valid: bool
    reason: str
    quaternion_xyzw: tuple[float, float, float, float]
    rate_rad_s: tuple[float, float, float]
    confidence: float
    n_detected: int
    n_identified: int
    n_removed: int
    stable_count: int
    centroids: tuple[tuple[float, float, float], ...]
    matched: tuple[tuple[int, float, float, float, float], ...]
    sigma_arcsec: tuple[float, float, float]
    temperature_c: float
    strategy: str


@dataclass(frozen=True)
class FrameReport:
    """A concrete :class:`TrackerReport` (defaults: a valid tracked identity attitude)."""

    t_ns: int = 0
    frame: int = 0
    mode: str = "TRACKING"
    valid: bool = True
    reason: str = "ok"
    quaternion_xyzw: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    rate_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    confidence: float = 1.0
    n_detected: int = 12
    n_identified: int = 10
    n_removed: int = 0
    stable_count: int = 10
    centroids: tuple[tuple[float, float, float], ...] = ()
    matched: tuple[tuple[int, float, float, float, float], ...] = ()
    sigma_arcsec: tuple[float, float, float] = (5.0, 5.0, 40.0)
    temperature_c: float = 20.0
    strategy: str = "tracking"


# ---- coercions: device models must survive a malformed report (never raise on bad input) ----

def as_int(value: object, default: int = 0) -> int:
    """``int(value)``, or ``default`` for None, NaN, inf, strings and other non-numbers."""
    try:
        return int(value)  # type: ignore[call-overload]
    except (TypeError, ValueError, OverflowError):
        return default


def as_float(value: object, default: float = float("nan")) -> float:
    """``float(value)``, or ``default`` (NaN) for non-numbers."""
    try:
        return float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return default


def as_str(value: object) -> str:
    """``value`` if it is a string, else "" (so comparisons with mode names never raise)."""
    return value if isinstance(value, str) else ""


def as_bool(value: object) -> bool:
    """``bool(value)``, False for objects without a truth value (e.g. numpy arrays)."""
    try:
        return bool(value)
    except (TypeError, ValueError):
        return False


def as_items(value: object, limit: int) -> tuple[object, ...]:
    """The first ``limit`` items of a sequence, or () for a non-sequence."""
    try:
        return tuple(value)[:limit]  # type: ignore[call-overload]
    except TypeError:
        return ()
