"""Compiled per-frame passes of the tracker firmware (``emulator.firmware.tracker``).

A windowed TRACKING frame was ~100 small NumPy and Python calls (the plan's projections, the
de-aberrated attitude, the rate fit, the zero point, the predicted positions): a few microseconds
of call overhead each, much more than their arithmetic on a dozen stars. Here they are a few
compiled calls on plain arrays (Numba, ``cache=True, nogil=True``, no fast-math), with the same
formulas as the NumPy code they replace (``emulator.firmware.attitude``, ``emulator.sensor.sky.
aberrate``, ``emulator.firmware.readout.project``), so the results agree to float round-off:

* :func:`rotvec_matrix_nb` and :func:`quaternion_from_matrix_nb`: Rodrigues and Shepperd;
* :func:`accept_attitude`: the accepted frame's attitude -- pinhole directions of the matched
  centroids, their catalogue directions aberrated for the observer's velocity, the Wahba
  solution (SVD of the attitude profile matrix), its quaternion; the attitude rate fitted over
  the locked history with the new attitude; the magnitude zero point; the predicted pixels of the
  first 16 matched stars;
* :func:`rate_fit`: the least-squares slope of the rotation vectors of the history;
* :func:`propagate`: the lock carried to the frame's time at the estimated rate (the prior);
* :func:`centroid_table`: the reported centroids (x, y, magnitude) of a frame's detections.

Pinhole cameras only (``Camera.has_distortion`` False); the tracker keeps the general NumPy path
for a camera with distortion.
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["accept_attitude", "accept_matched", "accept_matched_packed", "centroid_table", "propagate",
           "quaternion_from_matrix_nb", "rate_fit", "rotvec_matrix_nb"]


@numba.njit(cache=True, nogil=True)
def rotvec_matrix_nb(x: float, y: float, z: float) -> np.ndarray:
    """exp([w]x) of a rotation vector (Rodrigues): ``emulator.firmware.attitude.rotvec_matrix``."""
    t2 = x * x + y * y + z * z
    if t2 < 1e-8:
        s, c = 1.0 - t2 / 6.0, 0.5 - t2 / 24.0
    else:
        t = np.sqrt(t2)
        s, c = np.sin(t) / t, (1.0 - np.cos(t)) / t2
    r = np.empty((3, 3))
    r[0, 0], r[0, 1], r[0, 2] = 1.0 - c * (y * y + z * z), c * x * y - s * z, c * x * z + s * y
    r[1, 0], r[1, 1], r[1, 2] = c * x * y + s * z, 1.0 - c * (x * x + z * z), c * y * z - s * x
    r[2, 0], r[2, 1], r[2, 2] = c * x * z - s * y, c * y * z + s * x, 1.0 - c * (x * x + y * y)
    return r


@numba.njit(cache=True, nogil=True)
def matmul3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a @ b of two 3x3 matrices."""
    out = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            out[i, j] = a[i, 0] * b[0, j] + a[i, 1] * b[1, j] + a[i, 2] * b[2, j]
    return out


@numba.njit(cache=True, nogil=True)
def propagate(m: np.ndarray, rate: np.ndarray, dt: float) -> np.ndarray:
    """``rotvec_matrix(-rate dt) @ m``: the attitude ``m`` (sensor_from_icrf) carried over ``dt``
    seconds at the sensor-frame rate ``rate`` (rad/s)."""
    return matmul3(rotvec_matrix_nb(-rate[0] * dt, -rate[1] * dt, -rate[2] * dt), m)


@numba.njit(cache=True, nogil=True)
def quaternion_from_matrix_nb(m: np.ndarray) -> np.ndarray:
    """Scalar-last unit quaternion (w >= 0) of an orthonormal 3x3 matrix (Shepperd's method):
    ``emulator.firmware.attitude.quaternion_from_matrix``."""
    a, b, c = m[0, 0], m[0, 1], m[0, 2]
    d, e, f = m[1, 0], m[1, 1], m[1, 2]
    g, h, i = m[2, 0], m[2, 1], m[2, 2]
    tr = a + e + i
    q = np.empty(4)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q[0], q[1], q[2], q[3] = (h - f) / s, (c - g) / s, (d - b) / s, 0.25 * s
    elif a > e and a > i:
        s = 2.0 * np.sqrt(1.0 + a - e - i)
        q[0], q[1], q[2], q[3] = 0.25 * s, (b + d) / s, (c + g) / s, (h - f) / s
    elif e > i:
        s = 2.0 * np.sqrt(1.0 + e - a - i)
        q[0], q[1], q[2], q[3] = (b + d) / s, 0.25 * s, (f + h) / s, (c - g) / s
    else:
        s = 2.0 * np.sqrt(1.0 + i - a - e)
        q[0], q[1], q[2], q[3] = (c + g) / s, (f + h) / s, 0.25 * s, (d - b) / s
    n = np.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if q[3] < 0:
        n = -n
    for k in range(4):
        q[k] /= n
    return q


@numba.njit(cache=True, nogil=True, inline="always")
def _det3(a: np.ndarray) -> float:
    """The determinant of a 3x3 matrix by cofactors along the first row."""
    return (a[0, 0] * (a[1, 1] * a[2, 2] - a[1, 2] * a[2, 1]) - a[0, 1] * (a[1, 0] * a[2, 2] - a[1, 2] * a[2, 0])
            + a[0, 2] * (a[1, 0] * a[2, 1] - a[1, 1] * a[2, 0]))


@numba.njit(cache=True, nogil=True)
def polar_rotation(b: np.ndarray) -> tuple[bool, np.ndarray]:
    """The rotation U V^T of the SVD B = U S V^T of a 3x3 matrix (its orthogonal polar factor, the
    Wahba solution when it is a rotation) by one-sided Jacobi: plane rotations of B's columns until
    they are orthogonal (V the product of the rotations), U = B V with unit columns. False (and
    the identity) when B is degenerate (a singular value below 1e-12 of the largest) or U V^T is a
    reflection: the caller then takes LAPACK's SVD, which handles both. The same rotation as
    U V^T from ``np.linalg.svd`` to ~1e-15 per element for a tracker's star geometry (a few deg
    across, condition ~1e2-1e3); no LAPACK call (~5 us warm, several times that cold)."""
    a = b.copy()
    v = np.eye(3)
    for _ in range(60):
        rotated = False
        for p, q in ((0, 1), (0, 2), (1, 2)):
            alpha = a[0, p] * a[0, p] + a[1, p] * a[1, p] + a[2, p] * a[2, p]
            beta = a[0, q] * a[0, q] + a[1, q] * a[1, q] + a[2, q] * a[2, q]
            gamma = a[0, p] * a[0, q] + a[1, p] * a[1, q] + a[2, p] * a[2, q]
            if gamma == 0.0 or abs(gamma) <= 1e-16 * np.sqrt(alpha * beta):
                continue
            rotated = True
            zeta = (beta - alpha) / (2.0 * gamma)
            t = (1.0 if zeta >= 0.0 else -1.0) / (abs(zeta) + np.sqrt(1.0 + zeta * zeta))
            c = 1.0 / np.sqrt(1.0 + t * t)
            s = c * t
            for i in range(3):
                ap, aq = a[i, p], a[i, q]
                a[i, p], a[i, q] = c * ap - s * aq, s * ap + c * aq
                vp, vq = v[i, p], v[i, q]
                v[i, p], v[i, q] = c * vp - s * vq, s * vp + c * vq
        if not rotated:
            break
    norms = np.empty(3)
    for j in range(3):
        norms[j] = np.sqrt(a[0, j] * a[0, j] + a[1, j] * a[1, j] + a[2, j] * a[2, j])
    out = np.eye(3)
    if not norms.min() > 1e-12 * norms.max():
        return False, out
    for i in range(3):
        for j in range(3):
            out[i, j] = (a[i, 0] / norms[0] * v[j, 0] + a[i, 1] / norms[1] * v[j, 1] + a[i, 2] / norms[2] * v[j, 2])
    if not _det3(out) > 0.0:
        return False, np.eye(3)
    return True, out


@numba.njit(cache=True, nogil=True)
def wahba_nb(b: np.ndarray, r: np.ndarray) -> np.ndarray:
    """The unweighted Wahba solution (sensor_from_icrf) of directions ``b`` (sensor) matched to
    ``r`` (ICRF): ``emulator.firmware.attitude.wahba_matrix`` (SVD of B = sum b r^T)."""
    prof = np.zeros((3, 3))
    for k in range(b.shape[0]):
        for i in range(3):
            for j in range(3):
                prof[i, j] += b[k, i] * r[k, j]
    ok, a = polar_rotation(prof)
    if ok:
        return a
    u, _, vt = np.linalg.svd(prof)  # a reflection or a degenerate geometry: LAPACK's SVD
    a = u @ vt
    # (the determinant of an orthogonal matrix is +-1: its sign by cofactors, not an LU through LAPACK)
    if _det3(a) < 0.0:  # a reflection: flip the weakest axis
        for i in range(3):
            u[i, 2] = -u[i, 2]
        a = u @ vt
    return a


@numba.njit(cache=True, nogil=True)
def rate_fit(t_s: np.ndarray, ms: np.ndarray) -> np.ndarray:
    """Sensor-frame inertial rate from attitudes ``ms`` (N, 3, 3, sensor_from_icrf) at times
    ``t_s`` (N, s): the least-squares slope of the rotation vectors of ``ms[i] ms[-1]^T``
    against time, negated (``sensor_from_icrf(t) ~= exp(-[w] (t - t0)) sensor_from_icrf(t0)``).
    Zero for fewer than two attitudes or no spread in time."""
    n = t_s.shape[0]
    out = np.zeros(3)
    if n < 2:
        return out
    last = ms[n - 1]
    v = np.empty((n, 3))
    for k in range(n):
        d = np.empty((3, 3))
        for i in range(3):
            for j in range(3):
                d[i, j] = ms[k, i, 0] * last[j, 0] + ms[k, i, 1] * last[j, 1] + ms[k, i, 2] * last[j, 2]
        ax = 0.5 * (d[2, 1] - d[1, 2])
        ay = 0.5 * (d[0, 2] - d[2, 0])
        az = 0.5 * (d[1, 0] - d[0, 1])
        sin = np.sqrt(ax * ax + ay * ay + az * az)
        cos = (d[0, 0] + d[1, 1] + d[2, 2] - 1.0) * 0.5
        theta = np.arctan2(sin, cos)
        scale = theta / sin if sin > 1e-12 else 1.0 + sin * sin / 6.0
        v[k, 0], v[k, 1], v[k, 2] = ax * scale, ay * scale, az * scale
    tl = t_s[n - 1]
    tm = 0.0
    for k in range(n):
        tm += t_s[k] - tl
    tm /= n
    denom = 0.0
    for k in range(n):
        tc = (t_s[k] - tl) - tm
        denom += tc * tc
    if denom <= 0:
        return out
    for a in range(3):
        vm = 0.0
        for k in range(n):
            vm += v[k, a]
        vm /= n
        s = 0.0
        for k in range(n):
            s += ((t_s[k] - tl) - tm) * (v[k, a] - vm)
        out[a] = -s / denom
    return out


@numba.njit(cache=True, nogil=True)
def accept_attitude(xy: np.ndarray, unit: np.ndarray, mag: np.ndarray, flux: np.ndarray, beta: np.ndarray,
                    matrix: np.ndarray, f: float, cx: float, cy: float, hist_t: np.ndarray, hist_m: np.ndarray,
                    t_s: float, n_pred: int
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, np.ndarray]:
    """One accepted frame's attitude work, pinhole camera.

    ``xy`` (K, 2) the matched centroids, ``unit`` (K, 3) and ``mag`` (K) their catalogue stars,
    ``flux`` (K) their fluxes; ``beta`` (3) the observer's velocity over c, or empty for no
    aberration correction (then ``matrix`` is the identifier's attitude and is kept); the history
    ``hist_t`` (N, s), ``hist_m`` (N, 3, 3) of earlier locked attitudes, to which the new one at
    ``t_s`` is appended for the rate.

    Returns the attitude (3x3 sensor_from_icrf), its quaternion (x, y, z, w; w >= 0), the rate
    (3, rad/s, sensor frame), the magnitude zero point (NaN when no matched flux is positive)
    and the predicted pixels (``n_pred``, 2) of the first ``n_pred`` matched stars.
    """
    k = xy.shape[0]
    if beta.shape[0] == 3:
        obs = np.empty((k, 3))
        for i in range(k):
            ox, oy, oz = xy[i, 0] - cx, xy[i, 1] - cy, f
            nrm = np.sqrt(ox * ox + oy * oy + oz * oz)
            obs[i, 0], obs[i, 1], obs[i, 2] = ox / nrm, oy / nrm, oz / nrm
        b2 = beta[0] * beta[0] + beta[1] * beta[1] + beta[2] * beta[2]
        gamma = 1.0 / np.sqrt(1.0 - b2)
        g1 = gamma / (1.0 + gamma)
        app = np.empty((k, 3))
        for i in range(k):
            ub = unit[i, 0] * beta[0] + unit[i, 1] * beta[1] + unit[i, 2] * beta[2]
            nx = (unit[i, 0] / gamma + beta[0] + g1 * ub * beta[0]) / (1.0 + ub)
            ny = (unit[i, 1] / gamma + beta[1] + g1 * ub * beta[1]) / (1.0 + ub)
            nz = (unit[i, 2] / gamma + beta[2] + g1 * ub * beta[2]) / (1.0 + ub)
            nrm = np.sqrt(nx * nx + ny * ny + nz * nz)
            app[i, 0], app[i, 1], app[i, 2] = nx / nrm, ny / nrm, nz / nrm
        m = wahba_nb(obs, app)
    else:
        m = matrix.copy()
    q = quaternion_from_matrix_nb(m)
    n = hist_t.shape[0]
    ts = np.empty(n + 1)
    ms = np.empty((n + 1, 3, 3))
    ts[:n] = hist_t
    ms[:n] = hist_m
    ts[n] = t_s
    ms[n] = m
    rate = rate_fit(ts, ms)
    zps = np.empty(k)
    nz = 0
    for i in range(k):
        if flux[i] > 0:
            zps[nz] = mag[i] + 2.5 * np.log10(flux[i])
            nz += 1
    zp = np.nan
    if nz:
        s = np.sort(zps[:nz])
        zp = s[nz // 2] if nz % 2 else 0.5 * (s[nz // 2 - 1] + s[nz // 2])
    npr = min(n_pred, k)
    pred = np.empty((npr, 2))
    for i in range(npr):
        vx = m[0, 0] * unit[i, 0] + m[0, 1] * unit[i, 1] + m[0, 2] * unit[i, 2]
        vy = m[1, 0] * unit[i, 0] + m[1, 1] * unit[i, 1] + m[1, 2] * unit[i, 2]
        vz = m[2, 0] * unit[i, 0] + m[2, 1] * unit[i, 1] + m[2, 2] * unit[i, 2]
        if vz > 0:
            pred[i, 0], pred[i, 1] = vx / vz * f + cx, vy / vz * f + cy
        else:
            pred[i, 0], pred[i, 1] = np.nan, np.nan
    return m, q, rate, zp, pred


@numba.njit(cache=True, nogil=True)
def accept_matched(xy: np.ndarray, flux: np.ndarray, matches: np.ndarray, rows: np.ndarray, unit: np.ndarray,
                   mag: np.ndarray, beta: np.ndarray, matrix: np.ndarray, f: float, cx: float, cy: float,
                   hist_t: np.ndarray, hist_m: np.ndarray, n_pred: int):
    """:func:`accept_attitude` of the matched stars gathered here: observations ``matches[:, 0]``
    (K) of the frame's centroids ``xy`` (N, 2) and fluxes ``flux`` (N), catalogue rows ``rows`` (K) of
    ``unit`` (C, 3) and ``mag`` (C); the new attitude at time 0 after the history.

    Returns its (attitude, quaternion, rate, zero point) and, for the first ``n_pred`` matches,
    (x, y, x - predicted x, y - predicted y) as rows of an (min(n_pred, K), 4) array."""
    k = matches.shape[0]
    mxy = np.empty((k, 2))
    mflux = np.empty(k)
    munit = np.empty((k, 3))
    mmag = np.empty(k)
    for i in range(k):
        o, r = matches[i, 0], rows[i]
        mxy[i, 0], mxy[i, 1], mflux[i] = xy[o, 0], xy[o, 1], flux[o]
        munit[i, 0], munit[i, 1], munit[i, 2], mmag[i] = unit[r, 0], unit[r, 1], unit[r, 2], mag[r]
    m, q, rate, zp, pred = accept_attitude(mxy, munit, mmag, mflux, beta, matrix, f, cx, cy, hist_t, hist_m, 0.0,
                                           n_pred)
    out = np.empty((pred.shape[0], 4))
    for i in range(pred.shape[0]):
        out[i, 0], out[i, 1] = mxy[i, 0], mxy[i, 1]
        out[i, 2], out[i, 3] = mxy[i, 0] - pred[i, 0], mxy[i, 1] - pred[i, 1]
    return m, q, rate, zp, out


@numba.njit(cache=True, nogil=True)
def accept_matched_packed(xy: np.ndarray, flux: np.ndarray, matches: np.ndarray, rows: np.ndarray, unit: np.ndarray,
                          mag: np.ndarray, beta: np.ndarray, matrix: np.ndarray, f: float, cx: float, cy: float,
                          hist_t: np.ndarray, hist_m: np.ndarray, n_pred: int) -> np.ndarray:
    """:func:`accept_matched`'s results in one float64 array (one returned array: each array a
    compiled call returns costs its caller ~1.3 us of boxing): the attitude (9, row by row), the
    quaternion (4), the rate (3), the zero point (1), then the (x, y, dx, dy) rows (4 each)."""
    m, q, rate, zp, out = accept_matched(xy, flux, matches, rows, unit, mag, beta, matrix, f, cx, cy, hist_t,
                                         hist_m, n_pred)
    k = out.shape[0]
    packed = np.empty(17 + 4 * k)
    for i in range(3):
        for j in range(3):
            packed[3 * i + j] = m[i, j]
        packed[13 + i] = rate[i]
    for i in range(4):
        packed[9 + i] = q[i]
    packed[16] = zp
    for i in range(k):
        for j in range(4):
            packed[17 + 4 * i + j] = out[i, j]
    return packed


@numba.njit(cache=True, nogil=True)
def centroid_table(xy: np.ndarray, flux: np.ndarray, zero_point: float, n: int) -> tuple[np.ndarray, bool]:
    """The first ``n`` detections' rows (x, y, ``zero_point - 2.5 log10(max(flux, 1e-9))``) --
    ``TrackerOutput.centroids`` -- and whether every centre of ``xy`` (N, 2) is finite. The same
    operations as the Python expression it replaces (libm's ``log10``, Python's ``max``)."""
    m = min(n, xy.shape[0])
    out = np.empty((m, 3))
    for i in range(m):
        v = flux[i]
        out[i, 0], out[i, 1] = xy[i, 0], xy[i, 1]
        out[i, 2] = zero_point - 2.5 * math.log10(1e-9 if 1e-9 > v else v)
    finite = True
    for i in range(xy.shape[0]):
        finite = finite and np.isfinite(xy[i, 0]) and np.isfinite(xy[i, 1])
    return out, finite
