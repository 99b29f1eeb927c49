"""The reference flight computer's attitude controller and wheel torque allocation.

Quaternion (rotation-vector) feedback in cascade: the attitude error ``phi`` (how far the body
is turned from the target, body axes) sets a rate command ``w_c = -sat(k_att * phi, max_rate)``
along the eigen-axis; the rate loop asks for the body torque
``tau = J k_rate (w_c - w) + w x (J w + h)`` (gyroscopic compensation), scaled down as a whole
vector, keeping its direction, when a wheel would exceed its torque.
With ``target = None`` (detumble) the rate command is zero.

Allocation: a wheel's motor torque ``u_i`` spins it along its axis ``a_i`` and pushes the body
by ``-u_i a_i``, so ``tau = -A u``; ``u = -A^+ tau`` is the minimum-norm solution.
**Momentum management**: with four wheels for three axes the null space of ``A`` lets the
controller move the wheel speeds without touching the body; it drives the wheel momenta toward
``A^+``'s minimum-norm distribution plus a bias that keeps every wheel away from zero speed
(zero crossings are where friction steps), with a small gain ``k_null``. The spacecraft has no
magnetorquers in this model, so total angular momentum cannot be dumped; the controller
reports it (``stored_momentum``) so a scenario can check it stays inside the wheel envelope.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .attitude_filter import cross, log_so3

__all__ = ["AttitudeController", "ControllerGains"]


@dataclass(frozen=True)
class ControllerGains:
    k_att: float = 0.3            # 1/s: attitude error -> rate command
    k_rate: float = 1.2           # 1/s: rate error -> angular acceleration
    max_rate_rad_s: float = math.radians(1.0)
    torque_margin: float = 0.8    # fraction of each wheel's torque limit the controller uses
    k_null: float = 0.05          # 1/s: null-space momentum management
    bias_speed_rad_s: float = 30.0


class AttitudeController:
    def __init__(self, inertia_kg_m2, wheel_axes_body, wheel_inertia_kg_m2, max_torque_nm,
                 gains: ControllerGains = ControllerGains()) -> None:
        self.inertia = np.asarray(inertia_kg_m2, dtype=float).reshape(3, 3)
        self.axes = np.asarray(wheel_axes_body, dtype=float).reshape(-1, 3).T  # 3 x n
        n = self.axes.shape[1]
        self.wheel_inertia = np.broadcast_to(np.asarray(wheel_inertia_kg_m2, dtype=float), (n,)).copy()
        self.max_torque = np.broadcast_to(np.asarray(max_torque_nm, dtype=float), (n,)).copy()
        self.gains = gains
        self.pinv = np.linalg.pinv(self.axes)
        if n > 3:
            _, _, vt = np.linalg.svd(self.axes)
            self.null = vt[3:].T  # n x (n-3)
            # Bias: the null vector with all wheels spinning, sign chosen positive on average.
            v = self.null[:, 0]
            self.bias = v * math.copysign(1.0, v.sum()) * gains.bias_speed_rad_s
        else:
            self.null = np.zeros((n, 0))
            self.bias = np.zeros(n)

    def wheel_momentum_body(self, wheel_speeds_rad_s) -> np.ndarray:
        return self.axes @ (self.wheel_inertia * np.asarray(wheel_speeds_rad_s, dtype=float))

    def body_torque(self, body_from_icrf: np.ndarray, rate: np.ndarray, wheel_speeds_rad_s,
                    target_body_from_icrf: np.ndarray | None) -> np.ndarray:
        g = self.gains
        if target_body_from_icrf is None:
            w_c = np.zeros(3)
        else:
            # log(R_err), R_err = body_from_icrf * target^-1: inertial vectors turned by it, so
            # the body is turned by phi = -log(R_err) from the target.
            phi = -log_so3(body_from_icrf @ target_body_from_icrf.T)
            w_c = -g.k_att * phi
            norm = float(np.linalg.norm(w_c))
            if norm > g.max_rate_rad_s:
                w_c *= g.max_rate_rad_s / norm
        h = self.wheel_momentum_body(wheel_speeds_rad_s)
        return self.inertia @ (g.k_rate * (w_c - rate)) + cross(rate, self.inertia @ rate + h)

    def wheel_torques(self, body_torque_nm: np.ndarray, wheel_speeds_rad_s) -> np.ndarray:
        """Motor torques (N m, per wheel) realising ``body_torque_nm`` plus momentum management."""
        u = -self.pinv @ body_torque_nm
        speeds = np.asarray(wheel_speeds_rad_s, dtype=float)
        if self.null.shape[1]:
            # Null-space component of the speed error w.r.t. the biased minimum-norm distribution.
            err = speeds - self.bias
            err_null = self.null @ (self.null.T @ (self.wheel_inertia * err))
            u = u - self.gains.k_null * err_null
        limit = self.gains.torque_margin * self.max_torque
        worst = float(np.max(np.abs(u) / limit))
        if worst > 1.0:
            u = u / worst
        return u

    def stored_momentum(self, wheel_speeds_rad_s) -> float:
        return float(np.linalg.norm(self.wheel_momentum_body(wheel_speeds_rad_s)))
