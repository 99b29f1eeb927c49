"""Conventions of the whole emulator, written once.

Frames
    ``icrf``   inertial; the star catalogue's frame.
    ``body``   the MuJoCo bus body.
    ``sensor`` a star tracker: +Z boresight, +X toward increasing pixel column, +Y toward
               increasing pixel row. Mounting is ``body_from_sensor``.

Rotations are named ``a_from_b``: the rotation that maps a vector's coordinates in frame ``b``
into frame ``a`` (``v_sensor = sensor_from_icrf.apply(v_icrf)``); compose them like matrices,
``sensor_from_icrf = sensor_from_body * body_from_icrf``.

Raw quaternions are scalar-last ``(x, y, z, w)`` with ``w >= 0`` (scipy's order). A wire
format or library that is scalar-first (Sagitta, MuJoCo) converts at that boundary, with
:func:`wxyz_from_xyzw` / :func:`xyzw_from_wxyz`, and nowhere else.

Pixels are ``(x, y) = (column, row)``; the centre of pixel (row r, column c) is at ``(c, r)``
(OpenCV's convention); the optical axis defaults to ``((W - 1) / 2, (H - 1) / 2)``.

Time is integer nanoseconds since the scenario epoch (``t_ns``); :func:`seconds` gives float
seconds where arithmetic needs them.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = [
    "ARCSEC_PER_RAD",
    "NS_PER_S",
    "angle_between",
    "canonical_xyzw",
    "compose_xyzw",
    "matrix_from_xyzw",
    "nanoseconds",
    "pixel_centre",
    "radec_to_unit",
    "rotation_from_xyzw",
    "seconds",
    "unit_to_radec",
    "wxyz_from_xyzw",
    "xyzw_from_rotation",
    "xyzw_from_wxyz",
]

NS_PER_S = 1_000_000_000
ARCSEC_PER_RAD = 180.0 / np.pi * 3600.0


def canonical_xyzw(q: np.ndarray) -> np.ndarray:
    """Return the unit scalar-last quaternion with ``w >= 0`` that represents ``q``."""
    q = np.asarray(q, dtype=float)
    if q.shape == (4,):  # one quaternion (every frame, several times): the same arithmetic in floats
        x, y, z, w = q.tolist()
        if not all(math.isfinite(c) for c in (x, y, z, w)):
            raise ValueError(f"quaternion must be 4 finite numbers (x, y, z, w), got {q!r}")
        n = math.sqrt(x * x + y * y + z * z + w * w)
        if n < 1e-12:
            raise ValueError("quaternion has zero norm; expected a unit quaternion (x, y, z, w)")
        x, y, z, w = x / n, y / n, z / n, w / n
        return np.array([-x, -y, -z, -w] if w < 0.0 else [x, y, z, w])
    if q.shape[-1] != 4 or not np.all(np.isfinite(q)):
        raise ValueError(f"quaternion must be 4 finite numbers (x, y, z, w), got {q!r}")
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(norm < 1e-12):
        raise ValueError("quaternion has zero norm; expected a unit quaternion (x, y, z, w)")
    q = q / norm
    sign = np.where(q[..., 3:4] < 0.0, -1.0, 1.0)
    return q * sign


def compose_xyzw(a: tuple[float, float, float, float],
                 b: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
    """The scalar-last quaternion of ``a * b`` (apply ``b`` first: ``sensor_from_icrf =
    compose_xyzw(sensor_from_body, body_from_icrf)``), the Hamilton product in plain floats (the
    frame loop composes one pair per frame: ~30x cheaper than scipy's ``Rotation.__mul__``)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz)


def matrix_from_xyzw(q: tuple[float, float, float, float]) -> np.ndarray:
    """The rotation matrix (3, 3) of a unit scalar-last quaternion (``v_a = M @ v_b`` for ``a_from_b``)."""
    x, y, z, w = q
    return np.array([[1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - z * w), 2.0 * (x * z + y * w)],
                     [2.0 * (x * y + z * w), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - x * w)],
                     [2.0 * (x * z - y * w), 2.0 * (y * z + x * w), 1.0 - 2.0 * (x * x + y * y)]])


def rotation_from_xyzw(q: np.ndarray) -> Rotation:
    """A scipy ``Rotation`` from a scalar-last quaternion (normalised here)."""
    return Rotation.from_quat(canonical_xyzw(q))


def xyzw_from_rotation(rotation: Rotation) -> np.ndarray:
    """The scalar-last quaternion of ``rotation`` with ``w >= 0``."""
    return canonical_xyzw(rotation.as_quat())


def wxyz_from_xyzw(q: np.ndarray) -> np.ndarray:
    """Scalar-last -> scalar-first (for MuJoCo and scalar-first wire formats only)."""
    q = np.asarray(q, dtype=float)
    return np.concatenate([q[..., 3:4], q[..., :3]], axis=-1)


def xyzw_from_wxyz(q: np.ndarray) -> np.ndarray:
    """Scalar-first -> scalar-last (for MuJoCo and scalar-first wire formats only)."""
    q = np.asarray(q, dtype=float)
    return np.concatenate([q[..., 1:4], q[..., 0:1]], axis=-1)


def radec_to_unit(ra_rad: np.ndarray, dec_rad: np.ndarray) -> np.ndarray:
    """ICRF unit vectors (N, 3) from right ascension and declination in radians."""
    ra = np.asarray(ra_rad, dtype=float)
    dec = np.asarray(dec_rad, dtype=float)
    cd = np.cos(dec)
    return np.stack([cd * np.cos(ra), cd * np.sin(ra), np.sin(dec)], axis=-1)


def unit_to_radec(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Right ascension in [0, 2 pi) and declination of unit vectors (..., 3)."""
    v = np.asarray(v, dtype=float)
    ra = np.mod(np.arctan2(v[..., 1], v[..., 0]), 2 * np.pi)
    dec = np.arcsin(np.clip(v[..., 2] / np.linalg.norm(v, axis=-1), -1.0, 1.0))
    return ra, dec


def angle_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle in radians between vectors (stable for tiny angles)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    cross = np.linalg.norm(np.cross(a, b), axis=-1)
    dot = np.sum(a * b, axis=-1)
    return np.arctan2(cross, dot)


def pixel_centre(row: int, col: int) -> tuple[float, float]:
    """The (x, y) coordinates of the centre of pixel (row, col)."""
    return float(col), float(row)


def seconds(t_ns: int) -> float:
    """Float seconds from integer nanoseconds."""
    return t_ns / NS_PER_S


def nanoseconds(t_s: float) -> int:
    """Integer nanoseconds from float seconds, rounded to the nearest nanosecond."""
    return int(round(t_s * NS_PER_S))
