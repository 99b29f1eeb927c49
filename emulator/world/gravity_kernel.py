"""The gravity-gradient torque of a dynamics substep, compiled (it is evaluated at every 10 ms
substep: ~12 us in Python floats, mostly the interpreter's, against ~1 us here).

The formula is :func:`emulator.world.disturbances.gravity_gradient_torque_body`'s, rotated to
ICRF; the arithmetic is that of the plain-float method it replaces (session 5's
``Spacecraft._gravity_gradient_icrf``), in the same order in float64, compiled without fast-math
(``r ** 5`` as ``pow(r, 5.0)``, as Python evaluates a float to an int power): the same bits on
20 000 random attitudes and times.
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["gravity_gradient_into"]


@numba.njit(cache=True, nogil=True)
def gravity_gradient_into(out: np.ndarray, qpos: np.ndarray, q0: int, x: float, y: float, z: float,
                          inertia: np.ndarray, mu: float) -> None:
    """``out[0:3]`` = the gravity-gradient torque (N m, ICRF axes) on a bus whose MuJoCo
    (scalar-first) quaternion is ``qpos[q0:q0 + 4]``, at geocentric position ``(x, y, z)`` (m),
    with inertia ``inertia`` (3, 3, bus axes): ``icrf_from_body @ 3 mu / r^5 (r_b x I r_b)``."""
    w, qx, qy, qz = qpos[q0], qpos[q0 + 1], qpos[q0 + 2], qpos[q0 + 3]
    r00, r01, r02 = 1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qz * w), 2 * (qx * qz + qy * w)
    r10, r11, r12 = 2 * (qx * qy + qz * w), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qx * w)
    r20, r21, r22 = 2 * (qx * qz - qy * w), 2 * (qy * qz + qx * w), 1 - 2 * (qx * qx + qy * qy)
    bx, by, bz = r00 * x + r10 * y + r20 * z, r01 * x + r11 * y + r21 * z, r02 * x + r12 * y + r22 * z
    ix = inertia[0, 0] * bx + inertia[0, 1] * by + inertia[0, 2] * bz
    iy = inertia[1, 0] * bx + inertia[1, 1] * by + inertia[1, 2] * bz
    iz = inertia[2, 0] * bx + inertia[2, 1] * by + inertia[2, 2] * bz
    k = 3.0 * mu / math.sqrt(bx * bx + by * by + bz * bz) ** 5.0
    tx, ty, tz = k * (by * iz - bz * iy), k * (bz * ix - bx * iz), k * (bx * iy - by * ix)
    out[0] = r00 * tx + r01 * ty + r02 * tz
    out[1] = r10 * tx + r11 * ty + r12 * tz
    out[2] = r20 * tx + r21 * ty + r22 * tz
