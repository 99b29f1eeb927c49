"""A frame's sensor geometry in one compiled call (``Simulation.begin_frame``'s fast path).

From MuJoCo's state (the bus's free-joint quaternion, scalar-first, and its body rate) and a
head's fixed mount: the scalar-last ``body_from_icrf`` (``Spacecraft.attitude_xyzw``),
``sensor_from_icrf`` as a quaternion (``emulator.frames.compose_xyzw``) and as a matrix
(``emulator.frames.matrix_from_xyzw``), the body rate (``Spacecraft.rate_body_tuple``) and the
sensor-frame rate ``mount_matrix @ rate_body``, by NumPy's own BLAS ``dgemv`` as its matmul
calls it. The arithmetic is the Python's, in its order in float64 without fast-math: the same
bits (tests/emulator/world/test_geometry_kernel.py). Five Python calls and three small NumPy
conversions fewer a frame.
"""

from __future__ import annotations

import numba
import numpy as np

from emulator.native import BLAS, gemv_rows

__all__ = ["DGEMV_ADDRESS", "sensor_geometry"]

DGEMV_ADDRESS: int | None = None if BLAS is None else BLAS[1]
"""NumPy's ``cblas_dgemv`` (None: the frame loop's Python path)."""


@numba.njit(cache=True, nogil=True)
def sensor_geometry(dgemv: int, qpos: np.ndarray, q0: int, qvel: np.ndarray, v0: int, mount: tuple,
                    mount_matrix: np.ndarray):
    """``qpos[q0 + 3 : q0 + 7]`` (icrf_from_body, w x y z), ``qvel[v0 + 3 : v0 + 6]`` (the body
    rate) and ``mount`` (sensor_from_body, x y z w) with its (3, 3) C-contiguous matrix: returns a
    new (4, 3) array (rows 0-2 the sensor_from_icrf matrix, row 3 the sensor-frame rate),
    ``body_from_icrf``, ``sensor_from_icrf`` (scalar-last) and the body rate as tuples."""
    w, x, y, z = qpos[q0 + 3], qpos[q0 + 4], qpos[q0 + 5], qpos[q0 + 6]
    bx, by, bz, bw = -x, -y, -z, w  # attitude_xyzw: the inverse of icrf_from_body
    ax, ay, az, aw = mount
    sx = aw * bx + ax * bw + ay * bz - az * by  # compose_xyzw(mount, body_from_icrf)
    sy = aw * by - ax * bz + ay * bw + az * bx
    sz = aw * bz + ax * by - ay * bx + az * bw
    sw = aw * bw - ax * bx - ay * by - az * bz
    out = np.empty((4, 3))
    out[0, 0] = 1.0 - 2.0 * (sy * sy + sz * sz)  # matrix_from_xyzw
    out[0, 1] = 2.0 * (sx * sy - sz * sw)
    out[0, 2] = 2.0 * (sx * sz + sy * sw)
    out[1, 0] = 2.0 * (sx * sy + sz * sw)
    out[1, 1] = 1.0 - 2.0 * (sx * sx + sz * sz)
    out[1, 2] = 2.0 * (sy * sz - sx * sw)
    out[2, 0] = 2.0 * (sx * sz - sy * sw)
    out[2, 1] = 2.0 * (sy * sz + sx * sw)
    out[2, 2] = 1.0 - 2.0 * (sx * sx + sy * sy)
    rate = np.empty(3)
    rate[0], rate[1], rate[2] = qvel[v0 + 3], qvel[v0 + 4], qvel[v0 + 5]
    y3 = np.empty(3)
    gemv_rows(dgemv, mount_matrix, rate, y3)
    out[3, 0], out[3, 1], out[3, 2] = y3[0], y3[1], y3[2]
    return out, (bx, by, bz, bw), (sx, sy, sz, sw), (rate[0], rate[1], rate[2])
