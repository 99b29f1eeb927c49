"""The ``tracking`` identifier's per-frame association and refinement, compiled.

:func:`track_core` is the body of ``TrackingIdentifier._track`` from the predicted attitude to
the refined one: the predicted sensor-frame directions of the region's catalogue stars, the
observed directions (pinhole), each observation's nearest predicted star inside the gate, one
catalogue star per observation (the closest observation keeps it), one or two Gauss-Newton
steps of the Wahba problem, the drop of matches whose residual exceeds the match radius and a
last step. The same operations as the NumPy code it replaced
(``emulator.firmware.attitude.gauss_newton_update``), in loops over a few dozen stars: equal
to float round-off. Compiled with Numba (``cache=True, nogil=True``, no fast-math).
"""

from __future__ import annotations

import numba
import numpy as np

from emulator.firmware.tracker_kernels import matmul3, rotvec_matrix_nb

__all__ = ["track_core", "track_frame"]


@numba.njit(cache=True, nogil=True)
def _gn_update(b: np.ndarray, p: np.ndarray, info: np.ndarray) -> tuple[np.ndarray, bool, float]:
    """``attitude.gauss_newton_update``: the small rotation R (A <- R A), M^-1 written into
    ``info`` (False when the geometry does not fix the attitude; R is then the identity) and the
    squared size of the correction (rad^2)."""
    s = np.zeros((3, 3))
    bb = np.zeros((3, 3))
    n = b.shape[0]
    for q in range(n):
        for i in range(3):
            for j in range(3):
                s[i, j] += b[q, i] * p[q, j]
                bb[i, j] += b[q, i] * b[q, j]
    k = float(n)
    m00, m11, m22, m01, m02, m12 = k - bb[0, 0], k - bb[1, 1], k - bb[2, 2], -bb[0, 1], -bb[0, 2], -bb[1, 2]
    c00 = m11 * m22 - m12 * m12
    c01 = m02 * m12 - m01 * m22
    c02 = m01 * m12 - m02 * m11
    det = m00 * c00 + m01 * c01 + m02 * c02
    if not (np.isfinite(det) and det > 1e-12 * k**3):
        return np.eye(3), False, np.inf
    inv = 1.0 / det
    c00, c01, c02 = c00 * inv, c01 * inv, c02 * inv
    c11 = (m00 * m22 - m02 * m02) * inv
    c12 = (m01 * m02 - m00 * m12) * inv
    c22 = (m00 * m11 - m01 * m01) * inv
    g0, g1, g2 = s[2, 1] - s[1, 2], s[0, 2] - s[2, 0], s[1, 0] - s[0, 1]
    x = c00 * g0 + c01 * g1 + c02 * g2
    y = c01 * g0 + c11 * g1 + c12 * g2
    z = c02 * g0 + c12 * g1 + c22 * g2
    info[0, 0], info[0, 1], info[0, 2] = c00, c01, c02
    info[1, 0], info[1, 1], info[1, 2] = c01, c11, c12
    info[2, 0], info[2, 1], info[2, 2] = c02, c12, c22
    return rotvec_matrix_nb(x, y, z), True, x * x + y * y + z * z


@numba.njit(cache=True, nogil=True)
def _rotate_rows(p: np.ndarray, rot: np.ndarray) -> None:
    """p <- p @ rot.T in place."""
    for q in range(p.shape[0]):
        x, y, z = p[q, 0], p[q, 1], p[q, 2]
        p[q, 0] = rot[0, 0] * x + rot[0, 1] * y + rot[0, 2] * z
        p[q, 1] = rot[1, 0] * x + rot[1, 1] * y + rot[1, 2] * z
        p[q, 2] = rot[2, 0] * x + rot[2, 1] * y + rot[2, 2] * z


@numba.njit(cache=True, nogil=True)
def track_core(xy: np.ndarray, b_in: np.ndarray, pinhole: bool, f: float, cx: float, cy: float, a0: np.ndarray,
               unit: np.ndarray, cos_gate: float, match_rad2: float, min_matches: int, cos_half_diag: float):
    """Associate and refine. ``xy`` (N, 2) centroids (pinhole) or ``b_in`` (N, 3) their unit
    directions; ``a0`` the predicted sensor_from_icrf; ``unit`` (R, 3) the region's catalogue
    directions (ICRF).

    Returns (ok, attitude (3x3), observation indices (K), region rows (K), squared residuals
    (K), M^-1 (3x3), predicted stars within the half diagonal (>= K)); ``ok`` False: too few
    matches, or a geometry that does not fix the attitude.
    """
    n = xy.shape[0] if pinhole else b_in.shape[0]
    r = unit.shape[0]
    vp = np.empty((r, 3))
    for j in range(r):
        for i in range(3):
            vp[j, i] = unit[j, 0] * a0[i, 0] + unit[j, 1] * a0[i, 1] + unit[j, 2] * a0[i, 2]
    if pinhole:
        b = np.empty((n, 3))
        for q in range(n):
            hx, hy = xy[q, 0] - cx, xy[q, 1] - cy
            nb = np.sqrt(hx * hx + hy * hy + f * f)
            b[q, 0], b[q, 1], b[q, 2] = hx / nb, hy / nb, f / nb
    else:
        b = b_in
    best = np.empty(n, np.int64)
    close = np.empty(n)
    for q in range(n):
        bj, bv = 0, -np.inf
        for j in range(r):
            d = b[q, 0] * vp[j, 0] + b[q, 1] * vp[j, 1] + b[q, 2] * vp[j, 2]
            if d > bv:
                bj, bv = j, d
        best[q], close[q] = bj, bv
    info = np.zeros((3, 3))
    fail = (False, a0, np.empty(0, np.int64), np.empty(0, np.int64), np.empty(0), info, 0)
    obs = np.empty(n, np.int64)
    k = 0
    for q in range(n):
        if close[q] > cos_gate:
            obs[k] = q
            k += 1
    if k < n and k < min_matches:
        return fail
    # one catalogue star per observation: the closest keeps it (ties: the earlier observation)
    keep = np.ones(k, np.bool_)
    for u in range(k):
        for v in range(k):
            if v != u and best[obs[v]] == best[obs[u]]:
                cu, cv = close[obs[u]], close[obs[v]]
                if cv > cu or (cv == cu and v < u):
                    keep[u] = False
                    break
    kk = 0
    for u in range(k):
        if keep[u]:
            obs[kk] = obs[u]
            kk += 1
    k = kk
    if k < min_matches:
        return fail
    obs = obs[:k].copy()
    rows = np.empty(k, np.int64)
    bo = np.empty((k, 3))
    p = np.empty((k, 3))
    for u in range(k):
        rows[u] = best[obs[u]]
        for i in range(3):
            bo[u, i] = b[obs[u], i]
            p[u, i] = vp[rows[u], i]
    a = a0.copy()
    rot, ok, t2 = _gn_update(bo, p, info)
    a = matmul3(rot, a)
    _rotate_rows(p, rot)
    if t2 > 1e-6:  # a correction above 1 mrad: once more (a step leaves an error of order t2 / 2 rad)
        rot, ok, _ = _gn_update(bo, p, info)
        a = matmul3(rot, a)
        _rotate_rows(p, rot)
    res2 = np.empty(k)
    worst2 = 0.0
    for u in range(k):
        dx, dy, dz = bo[u, 0] - p[u, 0], bo[u, 1] - p[u, 1], bo[u, 2] - p[u, 2]
        res2[u] = dx * dx + dy * dy + dz * dz
        worst2 = max(worst2, res2[u])
    if worst2 > match_rad2:
        kk = 0
        for u in range(k):
            if res2[u] <= match_rad2:
                obs[kk], rows[kk] = obs[u], rows[u]
                for i in range(3):
                    bo[kk, i], p[kk, i] = bo[u, i], p[u, i]
                kk += 1
        k = kk
        if k < min_matches:
            return fail
        obs, rows, bo, p = obs[:k].copy(), rows[:k].copy(), bo[:k].copy(), p[:k].copy()
        rot, ok, _ = _gn_update(bo, p, info)
        a = matmul3(rot, a)
        _rotate_rows(p, rot)
        res2 = np.empty(k)
        for u in range(k):
            dx, dy, dz = bo[u, 0] - p[u, 0], bo[u, 1] - p[u, 1], bo[u, 2] - p[u, 2]
            res2[u] = dx * dx + dy * dy + dz * dz
    if not ok:
        return fail
    m = 0
    for j in range(r):
        if vp[j, 2] > cos_half_diag:
            m += 1
    return True, a, obs, rows, res2, info, max(m, k)


@numba.njit(cache=True, nogil=True)
def track_frame(xy: np.ndarray, f: float, cx: float, cy: float, a0: np.ndarray, unit: np.ndarray, cos_gate: float,
                match_rad2: float, min_matches: int, cos_half_diag: float, region_ids: np.ndarray,
                region_rows: np.ndarray, sigma2: float, floor2: float):
    """:func:`track_core` for a pinhole camera with the result assembled: the matches (K, 2:
    observation index, catalogue id ``region_ids[row]``), their catalogue rows
    (``region_rows[row]``), the residuals (K, rad), the covariance (M^-1 times ``sigma2``, or,
    for ``sigma2`` NaN, times the residuals' variance ``sum(res^2) / max(2K - 3, 1)`` but at
    least ``floor2``), the predicted-star count and the largest squared residual; the
    arithmetic of ``TrackingIdentifier._track_core``'s NumPy and float code.

    Returns (ok, attitude, matches, rows, residuals, covariance, predicted count, worst^2)."""
    ok, a, obs, best, res2, info, m = track_core(xy, np.empty((0, 3)), True, f, cx, cy, a0, unit, cos_gate,
                                                 match_rad2, min_matches, cos_half_diag)
    k = obs.shape[0]
    matches = np.empty((k, 2), np.int64)
    rows = np.empty(k, np.int64)
    res = np.empty(k)
    worst2 = 0.0
    total = 0.0
    for u in range(k):
        matches[u, 0], matches[u, 1] = obs[u], region_ids[best[u]]
        rows[u] = region_rows[best[u]]
        worst2 = max(worst2, res2[u])
        total += res2[u]
        res[u] = np.sqrt(res2[u])
    s2 = sigma2 if not np.isnan(sigma2) else max(total / max(2 * k - 3, 1), floor2)
    cov = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            cov[i, j] = info[i, j] * s2
    return ok, a, matches, rows, res, cov, m, worst2
