"""The windowed detector (``emulator.firmware.detect_windows``) in one compiled call, :func:`windows_detect`.

:func:`windows_front` takes the readout windows to the fit candidates: the windows shrunk to
whole bins and merged (``readout._merge``), each window's median and the pixels' MAD
(``detect_kernels.window_background``), the binned threshold (``threshold_windows``), the
labelling (``label_boxes``), the area cut, the shape of each component longer than a streak's
minimum (``streak_min_px``: a bright star's blob, a blend, a trail) from its intensity-weighted
second moments (:func:`moment_shape`, OpenCV's moments bit for bit), then
(:func:`windows_candidates`) -- the same rules and the same arithmetic as
``detect._from_components`` and ``detect._Candidates`` -- the extended blobs' rejection, each
component's peak (``peaks``), the automatic saturation level (a full-scale peak shared by two
pixels), the single-pixel-event rejection, the brightest-3x3-flux order and the frame's PSF
sigma (``psf_sigma_estimate``). :func:`windows_fit` fits them (``fit_spots``; blends in windows
sized to their extent) in the same batches as ``detect._fit_brightest``, applies the decision
(``decide_fits``) and the split-detection rule (``unique_positions``) and orders the detections
brightest first.

Between the two :func:`windows_detect` computes the SNR threshold (``detect.snr_for_false_alarms``
with scipy's normal quantile, the C function ``scipy.special.ndtri`` runs, called by its address),
so that a frame is one call (two calls, their arguments, the 14 arrays they returned and the
Python between them cost ~20 us more). The compiled path covers every windowed frame of an
integer image but one holding a streak (a narrow component longer than ``streak_min_px``: its centroid
is the trail's mean position), and of a float image one with a large component: for those
:func:`windows_front` says so (status 2) and the caller runs the general NumPy path
(``detect._from_components``) on its labelled components, so every frame follows the same rules.
One difference of reading windows: when no component's box holds two full-scale pixels, the
automatic saturation level looks for them in the readout windows, where the full frame's rule
looks in the whole image (pixels a windowed readout does not have).
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba.extending import get_cython_function_address

from emulator.firmware.detect_kernels import (
    decide_fits,
    fit_spots,
    label_boxes,
    peaks,
    psf_sigma_estimate,
    threshold_windows,
    unique_positions,
    window_background,
)
from emulator.firmware.readout import _merge
from emulator.native import call_double1

__all__ = ["NDTRI_ADDRESS", "moment_shape", "windows_candidates", "windows_detect", "windows_fit", "windows_front"]

_FULL_SCALES = (255, 1023, 4095, 16383, 65535)

# scipy's normal quantile (``scipy.special.ndtri``, the C function its ufunc runs), called from
# compiled code by its address, a run-time argument (an address compiled in would stop Numba
# caching the kernel): the SNR threshold of detect.snr_for_false_alarms, bit for bit
NDTRI_ADDRESS = get_cython_function_address("scipy.special.cython_special", "ndtri")


@numba.njit(cache=True, nogil=True)
def _tile_moments(img: np.ndarray, bg: float, x0: int, y0: int, tw: int, th: int, mom: np.ndarray) -> None:
    """Raw moments m00, m10, m01, m20, m11, m02 (``mom[0:6]``) of max(img - bg, 0) over the tile
    [y0:y0 + th, x0:x0 + tw], in tile coordinates: OpenCV's ``momentsInTile`` for a float64
    image, term by term in its order (row sums first, then the rows' weighted sums)."""
    for q in range(6):
        mom[q] = 0.0
    for y in range(th):
        s0 = s1 = s2 = 0.0
        for x in range(tw):
            p = max(float(img[y0 + y, x0 + x]) - bg, 0.0)
            xp = x * p
            s0 += p
            s1 += xp
            s2 += xp * x
        py = y * s0
        sy = float(y * y)
        mom[5] += s0 * sy
        mom[4] += s1 * y
        mom[3] += s2
        mom[2] += py
        mom[1] += s1
        mom[0] += s0


@numba.njit(cache=True, nogil=True)
def moment_shape(img: np.ndarray, bg: float, xa: int, ya: int, xb: int, yb: int, streak_min_px: float,
                 max_sigma_px: float) -> tuple[bool, float, bool, bool]:
    """``detect._Candidates``'s shape of a large component from the second moments of
    ``np.maximum(img[ya:yb, xa:xb] - bg, 0.0)`` (an integer image; ``bg`` its background) as
    ``cv2.moments`` takes them (32 x 32 tiles accumulated as OpenCV does, the central moments by
    its ``completeMomentState``; the same sums bit for bit, tests/emulator/firmware checks it).
    Returns (any flux, RMS extent along the major axis, a streak, an extended blob)."""
    m00 = m10 = m01 = m20 = m11 = m02 = 0.0
    mom = np.empty(6)
    for y in range(0, yb - ya, 32):
        th = min(32, yb - ya - y)
        for x in range(0, xb - xa, 32):
            tw = min(32, xb - xa - x)
            _tile_moments(img, bg, xa + x, ya + y, tw, th, mom)
            xm, ym = x * mom[0], y * mom[0]
            m00 += mom[0]
            m10 += mom[1] + xm
            m01 += mom[2] + ym
            m20 += mom[3] + x * (mom[1] * 2 + xm)
            m11 += mom[4] + x * (mom[2] + ym) + y * mom[1]
            m02 += mom[5] + y * (mom[2] * 2 + ym)
    if m00 <= 0:
        return False, 0.0, False, False
    cx = cy = 0.0
    if abs(m00) > 2.220446049250313e-16:  # DBL_EPSILON
        inv = 1.0 / m00
        cx, cy = m10 * inv, m01 * inv
    mu20, mu11, mu02 = m20 - m10 * cx, m11 - m10 * cy, m02 - m01 * cy
    # eigenvalues of the covariance [[cxx, cxy], [cxy, cyy]]; the smaller as det / larger
    cxx, cyy, cxy = mu20 / m00, mu02 / m00, mu11 / m00
    lam1 = 0.5 * (cxx + cyy) + math.hypot(0.5 * (cxx - cyy), cxy)
    lam0 = (cxx * cyy - cxy * cxy) / lam1 if lam1 > 0 else 0.0
    width = math.sqrt(max(lam0, 0.0))
    streak = math.sqrt(12.0 * max(lam1 - lam0, 0.0)) > streak_min_px and width <= 1.75
    return True, math.sqrt(max(lam1, 0.0)), streak, width > max_sigma_px


@numba.njit(cache=True, nogil=True)
def windows_front(img: np.ndarray, windows: np.ndarray, b: int, threshold_sigma: float, mask: np.ndarray,
                  labels: np.ndarray, min_pixels: int, streak_min_px: float, max_sigma_px: float, sat_adu: float,
                  dtype_max: float, max_peak_fraction: float, psf_sigma: float, max_stars: int):
    """Windows to ordered fit candidates. ``sat_adu`` NaN: automatic (``dtype_max`` the integer
    image type's maximum, 0 for a float image); ``psf_sigma`` NaN: estimated.

    Returns (status, boxes, medians, noise, bg_med, stats, cents, box_of, peak, bounds, bg0,
    psf_sigma, sat_adu, n_rejected, major): status 0 nothing to fit (no window, nothing above the
    threshold, no component, every one rejected), 1 the ordered candidates (peak, bounds, bg0,
    major: their RMS major-axis extents, 0 for the small ones), 2 the general path is needed
    (the labelled components are in stats, cents, box_of)."""
    h, w = img.shape
    hb, wb = h // b, w // b
    empty_i = np.empty((0, 2), np.int64)
    empty_b = np.empty((0, 4), np.int64)
    empty_f = np.empty(0)
    empty_s = np.empty((0, 5), np.int32)
    empty_c = np.empty((0, 2))
    empty_k = np.empty(0, np.int64)
    boxes = _merge(windows, wb * b, hb * b, b, True)
    medians = np.empty(0, np.float32)
    if boxes.shape[0] == 0:
        return (0, boxes, medians, 0.3, 0.0, empty_s, empty_c, empty_k, empty_i, empty_b, empty_f, 1.0, np.inf, 0,
                empty_f)
    medians, mad = window_background(img, boxes)
    noise = max(1.4826 * mad, 0.3)
    thr = threshold_sigma * noise / b
    bg_med = float(np.sort(medians)[medians.shape[0] // 2])
    levels = (medians + np.float32(thr)).astype(np.float32)
    if threshold_windows(img, boxes, levels, b, mask) == 0:
        return (0, boxes, medians, noise, bg_med, empty_s, empty_c, empty_k, empty_i, empty_b, empty_f, 1.0,
                np.inf, 0, empty_f)
    stats, cents, box_of = label_boxes(mask, boxes // b, labels)
    k_all = stats.shape[0]
    big_at = max(streak_min_px, 6.0)
    big = np.empty(k_all, np.int64)
    n_big = 0
    n_kept = 0
    for i in range(k_all):
        if stats[i, 4] >= min_pixels:
            n_kept += 1
            x0, y0 = stats[i, 0] * b, stats[i, 1] * b
            x1, y1 = min(x0 + stats[i, 2] * b, w), min(y0 + stats[i, 3] * b, h)
            if max(x1 - x0, y1 - y0) > big_at:  # a blend, a streak or a blob: its moments are needed
                big[n_big] = i
                n_big += 1
    if n_kept == 0:
        return (0, boxes, medians, noise, bg_med, stats, cents, box_of, empty_i, empty_b, empty_f, 1.0, np.inf, 0,
                empty_f)
    major_all = np.zeros(k_all)
    extended_all = np.zeros(k_all, np.bool_)
    if n_big > 0:
        if dtype_max <= 0:  # a float image: the general path (its moments in the image's own precision)
            return (2, boxes, medians, noise, bg_med, stats, cents, box_of, empty_i, empty_b, empty_f, 1.0, np.inf,
                    0, empty_f)
        for q in range(n_big):  # as detect._Candidates: the box padded by 3 px within its readout window
            i = big[q]
            x0, y0 = stats[i, 0] * b, stats[i, 1] * b
            x1, y1 = min(x0 + stats[i, 2] * b, w), min(y0 + stats[i, 3] * b, h)
            j = box_of[i]
            ya, yb = max(y0 - 3, boxes[j, 1]), min(y1 + 3, boxes[j, 3])
            xa, xb = max(x0 - 3, boxes[j, 0]), min(x1 + 3, boxes[j, 2])
            ok, major, streak, extended = moment_shape(img, float(medians[j]), xa, ya, xb, yb, streak_min_px,
                                                       max_sigma_px)
            if ok:
                if streak:  # a trail: the general path centroids it
                    return (2, boxes, medians, noise, bg_med, stats, cents, box_of, empty_i, empty_b, empty_f, 1.0,
                            np.inf, 0, empty_f)
                major_all[i], extended_all[i] = major, extended
    (status, peak, bnd, bg0, psf_sigma, sat_adu, n_rejected,
     major) = windows_candidates(img, boxes, medians, stats, cents, box_of, b, min_pixels, major_all, extended_all,
                                 sat_adu, dtype_max, max_peak_fraction, psf_sigma, max_stars, noise)
    return (status, boxes, medians, noise, bg_med, stats, cents, box_of, peak, bnd, bg0, psf_sigma, sat_adu,
            n_rejected, major)


@numba.njit(cache=True, nogil=True)
def windows_candidates(img: np.ndarray, boxes: np.ndarray, medians: np.ndarray, stats: np.ndarray,
                       cents: np.ndarray, box_of: np.ndarray, b: int, min_pixels: int, major_all: np.ndarray,
                       extended_all: np.ndarray, sat_adu: float, dtype_max: float, max_peak_fraction: float,
                       psf_sigma: float, max_stars: int, noise: float):
    """The labelled components of :func:`windows_front` to ordered fit candidates, given each
    component's RMS major-axis extent ``major_all`` (0 where not measured: components no longer
    than a streak's minimum) and whether it is an extended blob (``extended_all``: rejected);
    none may be a streak (those take the general path). Returns (status, peak, bounds, bg0,
    psf_sigma, sat_adu, n_rejected, major): status as :func:`windows_front`'s (0 or 1),
    ``major`` the ordered candidates' extents (their fit windows)."""
    empty_i = np.empty((0, 2), np.int64)
    empty_b = np.empty((0, 4), np.int64)
    empty_f = np.empty(0)
    k_all = stats.shape[0]
    keep = np.empty(k_all, np.int64)
    k = 0
    n_ext = 0
    for i in range(k_all):
        if stats[i, 4] >= min_pixels:
            if extended_all[i]:  # glow, not a star (detect._Candidates)
                n_ext += 1
            else:
                keep[k] = i
                k += 1
    if k == 0:
        return 0, empty_i, empty_b, empty_f, 1.0, np.inf, n_ext, empty_f
    keep = keep[:k]
    bounds = np.empty((k, 4), np.int64)
    cbg = np.empty(k)
    kc = np.empty((k, 2))
    for j in range(k):
        i = keep[j]
        for a in range(4):
            bounds[j, a] = boxes[box_of[i], a]
        cbg[j] = float(medians[box_of[i]])
        kc[j, 0], kc[j, 1] = cents[i, 0], cents[i, 1]
    pk, pv = peaks(img, kc, b, bounds)
    if np.isnan(sat_adu):
        sat_adu = _auto_saturation(img, pv, stats, keep, b, dtype_max, boxes)
    # single-pixel events: the peak holds most of the 3x3 flux (detect._Candidates.reject_sharp)
    flux3 = np.empty(k)
    good = np.empty(k, np.int64)
    n_good = 0
    for j in range(k):
        px = min(max(pk[j, 0], bounds[j, 0] + 1), bounds[j, 2] - 2)
        py = min(max(pk[j, 1], bounds[j, 1] + 1), bounds[j, 3] - 2)
        s3 = 0.0
        for dy in range(-1, 2):
            for dx in range(-1, 2):
                s3 += float(img[py + dy, px + dx])
        s3 -= 9.0 * cbg[j]
        flux3[j] = s3
        if not (pv[j] - cbg[j] > max_peak_fraction * max(s3, 1e-9)):
            good[n_good] = j
            n_good += 1
    n_rejected = n_ext + k - n_good
    if n_good == 0:
        return 0, empty_i, empty_b, empty_f, 1.0, sat_adu, n_rejected, empty_f
    good = good[:n_good]
    order = good[np.argsort(-flux3[good], kind="mergesort")]
    peak = np.empty((n_good, 2), np.int64)
    bnd = np.empty((n_good, 4), np.int64)
    bg0 = np.empty(n_good)
    major = np.empty(n_good)
    for q in range(n_good):
        j = order[q]
        peak[q, 0], peak[q, 1] = pk[j, 0], pk[j, 1]
        for a in range(4):
            bnd[q, a] = bounds[j, a]
        bg0[q] = cbg[j]
        major[q] = major_all[keep[j]]
    if np.isnan(psf_sigma):
        m = min(n_good, max_stars + 20)
        psf_sigma = psf_sigma_estimate(img, peak[:m], bnd[:m], bg0[:m], sat_adu, noise)
    return 1, peak, bnd, bg0, psf_sigma, sat_adu, n_rejected, major


@numba.njit(cache=True, nogil=True)
def _auto_saturation(img: np.ndarray, pv: np.ndarray, stats: np.ndarray, keep: np.ndarray, b: int,
                     dtype_max: float, boxes: np.ndarray) -> float:
    """``detect._auto_saturation`` on what a windowed frame reads: the largest candidate peak
    (``pv``) if it is an integer image's full scale (or within 1 % of its type's maximum
    ``dtype_max``; 0 for a float image) shared by >= 2 pixels, looked for in the boxes of the
    components (``stats[keep]``) peaking there first, then in all the readout windows
    (``boxes``; the full frame's rule searches the whole image there, which a windowed readout
    does not have); inf otherwise."""
    if dtype_max <= 0:
        return np.inf
    h, w = img.shape
    vmax = int(pv.max())
    full = vmax >= 0.99 * dtype_max
    for fs in _FULL_SCALES:
        full = full or vmax == fs
    if not full:
        return np.inf
    for j in range(pv.shape[0]):
        if pv[j] == vmax:
            i = keep[j]
            x0, y0 = stats[i, 0] * b, stats[i, 1] * b
            x1, y1 = min(x0 + stats[i, 2] * b, w), min(y0 + stats[i, 3] * b, h)
            n = 0
            for y in range(y0, y1):
                for x in range(x0, x1):
                    if img[y, x] == vmax:
                        n += 1
            if n >= 2:
                return float(vmax)
    n = 0
    for q in range(boxes.shape[0]):  # the readout windows (merged: disjoint), not the pixels outside them
        for y in range(boxes[q, 1], boxes[q, 3]):
            for x in range(boxes[q, 0], boxes[q, 2]):
                if img[y, x] == vmax:
                    n += 1
                    if n >= 2:
                        return float(vmax)
    return np.inf


@numba.njit(cache=True, nogil=True)
def windows_fit(img: np.ndarray, peak: np.ndarray, bounds: np.ndarray, bg0: np.ndarray, major: np.ndarray,
                psf_sigma: float, fit_sigma: bool, sat_adu: float, noise: float, gain: float, iterations: int,
                abs_tol: np.ndarray, rel_tol: np.ndarray, lower: np.ndarray, upper: np.ndarray, min_sigma: float,
                max_sigma: float, min_snr: float, max_stars: int, merge_radius_sigma: float):
    """Fit the ordered candidates of :func:`windows_front` in batches of ``max_stars`` plus a
    margin until ``max_stars`` are accepted, decide, drop split detections, order by flux. A
    candidate whose RMS major-axis extent (``major``) is over 1.5 PSF sigmas (a blend, a short
    or broad trail) is fitted in a window of +-3.5 times that extent (at most 10 px), as
    ``detect._fit_brightest`` does.

    Returns (xy (N, 2), flux, snr, sigma, saturated, rejected fits)."""
    h, w = img.shape
    r0 = int(min(max(np.ceil(3.5 * psf_sigma + 0.5), 3), 10))
    n_all = peak.shape[0]
    sel = np.empty(n_all, np.int64)
    radius = np.empty(n_all, np.int64)
    n = 0
    for i in range(n_all):
        r_max = (min(bounds[i, 2] - bounds[i, 0], bounds[i, 3] - bounds[i, 1]) - 1) // 2
        if r_max >= 2:  # a window under 5 px across holds no fit: dropped by rule
            r_own = r0
            if major[i] > 1.5 * psf_sigma:
                r_own = int(min(max(np.ceil(3.5 * major[i] + 0.5), r0), 10))
            sel[n] = i
            radius[n] = min(r_own, r_max)
            n += 1
    xy_all = np.empty((n, 2))
    flux_all = np.empty(n)
    snr_all = np.empty(n)
    sig_all = np.empty(n)
    sat_all = np.empty(n, np.bool_)
    n_ok = 0
    n_bad = 0
    batch = max_stars + max(10, max_stars // 4)
    start = 0
    while start < n and n_ok < max_stars:
        stop = min(start + batch, n)
        ii = sel[start:stop]
        r = radius[start:stop].copy()
        pk = np.ascontiguousarray(peak[ii])
        bb = np.ascontiguousarray(bounds[ii])
        p, x0, y0, sat = fit_spots(img, pk, bb, bg0[ii], r, psf_sigma, sat_adu, noise, gain, fit_sigma, iterations,
                                   abs_tol, rel_tol, lower, upper)
        ok, xy, snr = decide_fits(p, 2 * r + 1, x0, y0, bb, w, h, psf_sigma, noise, gain, min_sigma, max_sigma,
                                  min_snr)
        for q in range(stop - start):
            if ok[q]:
                xy_all[n_ok, 0], xy_all[n_ok, 1] = xy[q, 0], xy[q, 1]
                flux_all[n_ok], snr_all[n_ok], sig_all[n_ok], sat_all[n_ok] = p[q, 2], snr[q], p[q, 4], sat[q]
                n_ok += 1
            else:
                n_bad += 1
        start += batch
    order = np.argsort(-flux_all[:n_ok], kind="mergesort")
    xo = np.empty((n_ok, 2))
    for q in range(n_ok):
        xo[q, 0], xo[q, 1] = xy_all[order[q], 0], xy_all[order[q], 1]
    keep = unique_positions(xo, max(1.0, merge_radius_sigma * psf_sigma))
    m = min(int(np.count_nonzero(keep)), max_stars)
    out_xy = np.empty((m, 2))
    out_f = np.empty(m)
    out_snr = np.empty(m)
    out_sig = np.empty(m)
    out_sat = np.empty(m, np.bool_)
    q = 0
    for j in range(n_ok):
        if q == m:
            break
        if keep[j]:
            i = order[j]
            out_xy[q, 0], out_xy[q, 1] = xo[j, 0], xo[j, 1]
            out_f[q], out_snr[q], out_sig[q], out_sat[q] = flux_all[i], snr_all[i], sig_all[i], sat_all[i]
            q += 1
    return out_xy, out_f, out_snr, out_sig, out_sat, n_bad


@numba.njit(cache=True, nogil=True)
def windows_detect(img: np.ndarray, windows: np.ndarray, mask: np.ndarray, labels: np.ndarray, dtype_max: float,
                   b: int, threshold_sigma: float, min_pixels: int, streak_min_px: float, max_sigma_px: float,
                   sat_adu: float, max_peak_fraction: float, psf_sigma: float, max_stars: int, fit_sigma: bool,
                   min_sigma_px: float, min_sigma_fraction: float, false_alarms: float, gain: float, iterations: int,
                   tol: np.ndarray, merge_radius_sigma: float, ndtri_address: int, two: float):
    """:func:`windows_front`, the SNR threshold (``detect.snr_for_false_alarms`` for ``false_alarms``
    per full frame of ``img``'s size, NaN for none; ``ndtri_address``: :data:`NDTRI_ADDRESS`; ``two``:
    2.0, the exponent of the PSF sigma there, a run-time value so that ``math.pow`` stays libm's
    ``pow`` as CPython's ``float ** 2`` is: LLVM folds a constant 2.0 into ``x * x``, which differs
    from it in ~1 of 1000 values) and
    :func:`windows_fit` in one call; ``tol`` (4, 5) the fit's absolute and relative step tolerances
    and its lower and upper bounds (``psf_fit._ABS_TOL``, ``_REL_TOL``, ``_LOWER``, ``_UPPER``).

    Returns (status, xy, flux, snr, sigma, saturated, n_rejected, noise, bg_med): status as
    :func:`windows_front`'s; with status 1 the detections, brightest first (``n_rejected`` counts
    the rejected components and fits); with status 2 ``xy`` is instead the (K, 12) array of what
    the general path takes, per labelled component: its statistics (5, as ``label_boxes`` gives
    them), centroid (2), readout window (4) and that window's median (one 2-D array in both
    cases: each array a compiled call returns costs its caller ~1 us of boxing)."""
    (status, boxes, medians, noise, bg_med, stats, cents, box_of, peak, bnd, bg0, s_est, sat_level, n_rejected,
     major) = windows_front(img, windows, b, threshold_sigma, mask, labels, min_pixels, streak_min_px, max_sigma_px,
                            sat_adu, dtype_max, max_peak_fraction, psf_sigma, max_stars)
    e1 = np.empty(0)
    if status != 1:
        k = stats.shape[0] if status == 2 else 0
        comps = np.empty((k, 12))
        for i in range(k):
            j = box_of[i]
            for a in range(5):
                comps[i, a] = stats[i, a]
            comps[i, 5], comps[i, 6] = cents[i, 0], cents[i, 1]
            for a in range(4):
                comps[i, 7 + a] = boxes[j, a]
            comps[i, 11] = medians[j]
        return status, comps, e1, e1, e1, np.empty(0, np.bool_), n_rejected, noise, bg_med
    min_sig = max(min_sigma_px, min_sigma_fraction * s_est) if fit_sigma else min_sigma_px
    min_snr = 0.0
    if not np.isnan(false_alarms):  # detect.snr_for_false_alarms, the same operations
        h, w = img.shape
        cells = max((h * w) / (4.0 * math.pi * math.pow(s_est, two)), 1.0)
        min_snr = -call_double1(ndtri_address, min(false_alarms / cells, 0.5))
    xy, flux, snr, sig, sat, n_bad = windows_fit(img, peak, bnd, bg0, major, s_est, fit_sigma, sat_level, noise, gain,
                                                 iterations, tol[0], tol[1], tol[2], tol[3], min_sig, max_sigma_px,
                                                 min_snr, max_stars, merge_radius_sigma)
    return 1, xy, flux, snr, sig, sat, n_rejected + n_bad, noise, bg_med
