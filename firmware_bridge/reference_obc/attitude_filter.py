"""The reference flight computer's attitude and rate filter (no gyro: star tracker only).

A constant-gain (alpha-beta) filter on SO(3). Between measurements it propagates the
attitude with the estimated body rate and the rate with the commanded torque through Euler's
equation (the controller knows what it asked for); at a valid tracker measurement it forms the
residual rotation vector ``r = log(measured * predicted^-1)`` and corrects
``attitude <- exp(alpha r) * predicted`` and ``rate <- rate + beta r / dt``.

Rotations are 3x3 matrices ``body_from_icrf`` (numpy only, so this module is a plain example
for users writing their own flight software).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["AttitudeFilter", "cross", "exp_so3", "log_so3", "matrix_from_xyzw", "xyzw_from_matrix"]


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a x b`` of two 3-vectors (``np.cross`` handles any shape and costs ~10x more on these)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def exp_so3(v: np.ndarray) -> np.ndarray:
    """Rotation matrix of rotation vector ``v`` (Rodrigues)."""
    theta = float(np.linalg.norm(v))
    k = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    if theta < 1e-9:
        return np.eye(3) + k
    return np.eye(3) + math.sin(theta) / theta * k + (1 - math.cos(theta)) / theta**2 * (k @ k)


def log_so3(r: np.ndarray) -> np.ndarray:
    """Rotation vector of rotation matrix ``r`` (angle in [0, pi])."""
    q = xyzw_from_matrix(r)
    s = float(np.linalg.norm(q[:3]))
    if s < 1e-12:
        return np.zeros(3)
    angle = 2.0 * math.atan2(s, q[3])
    return q[:3] / s * angle


def matrix_from_xyzw(q) -> np.ndarray:
    x, y, z, w = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def xyzw_from_matrix(r: np.ndarray) -> np.ndarray:
    """Scalar-last unit quaternion with w >= 0 of a rotation matrix (Shepperd's method)."""
    tr = np.trace(r)
    cands = [tr, r[0, 0], r[1, 1], r[2, 2]]
    i = int(np.argmax(cands))
    if i == 0:
        w = math.sqrt(1 + tr) / 2
        q = np.array([(r[2, 1] - r[1, 2]) / (4 * w), (r[0, 2] - r[2, 0]) / (4 * w),
                      (r[1, 0] - r[0, 1]) / (4 * w), w])
    else:
        j, k = (i % 3), ((i + 1) % 3)
        a = i - 1
        s = math.sqrt(1 + 2 * r[a, a] - tr) * 2
        q = np.zeros(4)
        q[a] = s / 4
        q[3] = (r[k, j] - r[j, k]) / s
        q[j] = (r[j, a] + r[a, j]) / s
        q[k] = (r[k, a] + r[a, k]) / s
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


class AttitudeFilter:
    """Alpha-beta filter of ``body_from_icrf`` and the body rate (rad/s)."""

    def __init__(self, inertia_kg_m2: np.ndarray, alpha: float = 0.2, beta: float = 0.02,
                 max_coast_s: float = 30.0) -> None:
        if not (0 < alpha <= 1 and 0 <= beta < 1):
            raise ValueError(f"alpha must be in (0, 1] and beta in [0, 1), got {alpha}, {beta}")
        self.inertia = np.asarray(inertia_kg_m2, dtype=float).reshape(3, 3)
        self.inertia_inv = np.linalg.inv(self.inertia)
        self.alpha = alpha
        self.beta = beta
        self.max_coast_s = max_coast_s
        self.body_from_icrf: np.ndarray | None = None
        self.rate = np.zeros(3)
        self.t_s: float | None = None
        self.t_measured_s: float | None = None
        self.measurements = 0

    @property
    def locked(self) -> bool:
        """A recent measurement backs the estimate."""
        return (self.body_from_icrf is not None and self.t_measured_s is not None and self.t_s is not None
                and self.t_s - self.t_measured_s <= self.max_coast_s)

    def propagate(self, t_s: float, torque_body_nm: np.ndarray, wheel_momentum_body: np.ndarray) -> None:
        """Advance the estimate to ``t_s`` under the commanded torque (4 sub-steps)."""
        if self.t_s is None or self.body_from_icrf is None:
            self.t_s = t_s
            return
        dt = t_s - self.t_s
        if dt <= 0:
            return
        n = 4
        h = dt / n
        for _ in range(n):
            w = self.rate
            gyro = cross(w, self.inertia @ w + wheel_momentum_body)
            self.rate = w + h * (self.inertia_inv @ (torque_body_nm - gyro))
            # body_from_icrf evolves as R' = -[w]x R: the body turns by +w, inertial vectors by -w.
            self.body_from_icrf = exp_so3(-0.5 * h * (w + self.rate)) @ self.body_from_icrf
        self.t_s = t_s

    def update(self, t_s: float, measured_body_from_icrf: np.ndarray) -> np.ndarray:
        """Correct with a valid measurement at ``t_s`` (after :meth:`propagate`); return residual."""
        if self.body_from_icrf is None or not self.locked_or_first(t_s):
            self.body_from_icrf = measured_body_from_icrf.copy()
            self.t_s = self.t_measured_s = t_s
            self.measurements = 1
            return np.zeros(3)
        dt = max(t_s - (self.t_measured_s or t_s), 1e-3)
        r = log_so3(measured_body_from_icrf @ self.body_from_icrf.T)
        self.body_from_icrf = exp_so3(self.alpha * r) @ self.body_from_icrf
        # A residual r (inertial vectors turned by r in body coordinates) means the body turned by -r.
        self.rate = self.rate - self.beta * r / dt
        self.t_measured_s = t_s
        self.measurements += 1
        return r

    def locked_or_first(self, t_s: float) -> bool:
        return self.t_measured_s is not None and t_s - self.t_measured_s <= self.max_coast_s
