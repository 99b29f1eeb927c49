"""Attitude from matched star directions: the weighted Wahba problem, its covariance, residuals.

Given unit vectors ``b_i`` measured in the sensor frame and the catalogue unit vectors ``r_i``
(ICRF) they were matched to, find the rotation ``A = sensor_from_icrf`` that minimises

    L(A) = 1/2 sum_i w_i |b_i - A r_i|^2,        w_i = 1 / sigma_i^2.

This is solved with the SVD of the attitude profile matrix ``B = sum_i w_i b_i r_i^T``
(Markley 1988): ``A = U diag(1, 1, det U det V) V^T``. With the QUEST measurement model
(each ``b_i`` perturbed isotropically in its tangent plane with standard deviation
``sigma_i`` rad per axis) the covariance of the small-angle attitude error ``theta``, defined by
``A_true = exp([theta]x) A_est`` and expressed in the sensor frame, is

    P = ( sum_i w_i (I - b_i b_i^T) )^-1            (rad^2, sensor frame)

(Shuster & Oh 1981; Markley & Crassidis, *Fundamentals of Spacecraft Attitude Determination
and Control*, 2014, sec. 5.5). Its third diagonal element is the roll (about the boresight +Z)
variance; the first two are the cross-boresight variances.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = ["AttitudeSolution", "fisher_covariance", "solve_wahba", "wahba_matrix"]


@dataclass(frozen=True)
class AttitudeSolution:
    """A Wahba solution.

    Attributes:
        sensor_from_icrf: the estimated rotation.
        covariance_rad2: 3x3 attitude-error covariance in the sensor frame (rad^2).
        residuals_rad: angle between each measured direction and its rotated catalogue vector.
    """

    sensor_from_icrf: Rotation
    covariance_rad2: np.ndarray
    residuals_rad: np.ndarray


def wahba_matrix(v_sensor: np.ndarray, v_icrf: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """The 3x3 rotation matrix sensor_from_icrf minimising the weighted Wahba loss (no checks)."""
    if weights is None:
        b = v_sensor.T @ v_icrf
    else:
        b = (v_sensor * weights[:, None]).T @ v_icrf
    u, _, vt = np.linalg.svd(b)
    a = u @ vt
    if np.linalg.det(a) < 0.0:  # a reflection: flip the weakest axis
        u[:, 2] = -u[:, 2]
        a = u @ vt
    return a


def fisher_covariance(v_sensor: np.ndarray, sigma_rad: np.ndarray) -> np.ndarray:
    """QUEST covariance (sensor frame, rad^2) of directions ``v_sensor`` with per-star ``sigma_rad``.

    Returns an all-``inf`` matrix when the geometry does not fix the attitude (fewer than two
    non-parallel directions).
    """
    w = 1.0 / np.square(sigma_rad)
    info = np.eye(3) * w.sum() - (v_sensor * w[:, None]).T @ v_sensor
    det = np.linalg.det(info)
    if not np.isfinite(det) or det <= 1e-12 * np.trace(info) ** 3:
        return np.full((3, 3), np.inf)
    return np.linalg.inv(info)


def _check_vectors(name: str, v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"{name} must be an (M, 3) array of unit vectors, got shape {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be finite")
    norm = np.linalg.norm(v, axis=1)
    if np.any(norm < 1e-12):
        raise ValueError(f"{name} has a zero vector; expected unit vectors")
    return v / norm[:, None]


def solve_wahba(
    v_sensor: np.ndarray,
    v_icrf: np.ndarray,
    sigma_rad: float | np.ndarray | None = None,
) -> AttitudeSolution:
    """Least-squares attitude from M >= 2 matched direction pairs.

    Args:
        v_sensor: (M, 3) measured directions in the sensor frame.
        v_icrf: (M, 3) catalogue directions in ICRF, same order.
        sigma_rad: per-axis measurement noise, a scalar or one value per star (rad, > 0).
            ``None`` gives equal weights and scales the covariance by the a-posteriori noise
            estimated from the residuals (``sum r^2 / (2M - 3)``, needs M >= 2).

    Raises:
        ValueError: shapes disagree, fewer than 2 pairs, non-finite input, or sigma <= 0.
    """
    b = _check_vectors("v_sensor", v_sensor)
    r = _check_vectors("v_icrf", v_icrf)
    if b.shape != r.shape:
        raise ValueError(f"v_sensor {b.shape} and v_icrf {r.shape} must have the same shape")
    m = len(b)
    if m < 2:
        raise ValueError(f"need at least 2 matched directions, got {m}")
    if sigma_rad is None:
        sig = np.ones(m)
    else:
        sig = np.broadcast_to(np.asarray(sigma_rad, dtype=float), (m,)).copy()
        if not np.all(np.isfinite(sig) & (sig > 0)):
            raise ValueError("sigma_rad must be finite and > 0 (rad)")
    w = 1.0 / np.square(sig)
    a = wahba_matrix(b, r, w)
    pred = r @ a.T
    residuals = np.arctan2(np.linalg.norm(np.cross(b, pred), axis=1), np.sum(b * pred, axis=1))
    cov = fisher_covariance(b, sig)
    if sigma_rad is None:
        dof = 2 * m - 3
        scale = float(np.sum(residuals**2) / dof) if dof > 0 else np.inf
        cov = cov * scale if np.isfinite(scale) else np.full((3, 3), np.inf)
    return AttitudeSolution(Rotation.from_matrix(a), cov, residuals)
