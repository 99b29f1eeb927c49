"""The windowed detector (``emulator.firmware.detect_windows``) in two compiled calls.

:func:`windows_front` takes the readout windows to the fit candidates: the windows shrunk to
whole bins and merged (``readout._merge``), each window's median and the pixels' MAD
(``detect_kernels.window_background``), the binned threshold (``threshold_windows``), the
labelling (``label_boxes``), then for the components -- the same rules and the same arithmetic
as ``detect._from_components`` and ``detect._Candidates`` -- the area cut, each one's peak
(``peaks``), the single-pixel-event rejection, the brightest-3x3-flux order and the frame's PSF
sigma (``psf_sigma_estimate``). :func:`windows_fit` fits them (``fit_spots``) in the same
batches as ``detect._fit_brightest``, applies the decision (``decide_fits``) and the
split-detection rule (``unique_positions``) and orders the detections brightest first.

Between the two the caller computes the SNR threshold (``detect.snr_for_false_alarms``, which
needs scipy's normal quantile). The compiled path covers the windowed frames of tracking: no
component longer than a streak's minimum (``streak_min_px``), no candidate peak at a full
scale when the saturation level is automatic. Otherwise :func:`windows_front` says so (status
2) and the caller runs the general NumPy path (``detect._from_components``) on its labelled
components, so every frame follows the same rules.
"""

from __future__ import annotations

import numba
import numpy as np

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

__all__ = ["windows_fit", "windows_front"]

_FULL_SCALES = (255, 1023, 4095, 16383, 65535)


@numba.njit(cache=True, nogil=True)
def windows_front(img: np.ndarray, windows: np.ndarray, b: int, threshold_sigma: float, mask: np.ndarray,
                  labels: np.ndarray, min_pixels: int, streak_min_px: float, sat_adu: float, dtype_max: float,
                  max_peak_fraction: float, psf_sigma: float, max_stars: int):
    """Windows to ordered fit candidates. ``sat_adu`` NaN: automatic (``dtype_max`` the integer
    image type's maximum, 0 for a float image); ``psf_sigma`` NaN: estimated.

    Returns (status, boxes, medians, noise, bg_med, stats, cents, box_of, peak, bounds, bg0,
    psf_sigma, sat_adu, n_rejected): status 0 nothing to fit (no window, nothing above the
    threshold, no component, every one rejected), 1 the ordered candidates (peak, bounds, bg0),
    2 the general path is needed (the labelled components are in stats, cents, box_of)."""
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
        return (0, boxes, medians, 0.3, 0.0, empty_s, empty_c, empty_k, empty_i, empty_b, empty_f, 1.0, np.inf, 0)
    medians, mad = window_background(img, boxes)
    noise = max(1.4826 * mad, 0.3)
    thr = threshold_sigma * noise / b
    bg_med = float(np.sort(medians)[medians.shape[0] // 2])
    levels = (medians + np.float32(thr)).astype(np.float32)
    if threshold_windows(img, boxes, levels, b, mask) == 0:
        return (0, boxes, medians, noise, bg_med, empty_s, empty_c, empty_k, empty_i, empty_b, empty_f, 1.0,
                np.inf, 0)
    stats, cents, box_of = label_boxes(mask, boxes // b, labels)
    k_all = stats.shape[0]
    keep = np.empty(k_all, np.int64)
    k = 0
    big_at = max(streak_min_px, 6.0)
    general = False
    for i in range(k_all):
        if stats[i, 4] >= min_pixels:
            keep[k] = i
            k += 1
            x0, y0 = stats[i, 0] * b, stats[i, 1] * b
            x1, y1 = min(x0 + stats[i, 2] * b, w), min(y0 + stats[i, 3] * b, h)
            if max(x1 - x0, y1 - y0) > big_at:  # a streak or a blob: the general path
                general = True
    if k == 0:
        return (0, boxes, medians, noise, bg_med, stats, cents, box_of, empty_i, empty_b, empty_f, 1.0, np.inf, 0)
    if general:
        return (2, boxes, medians, noise, bg_med, stats, cents, box_of, empty_i, empty_b, empty_f, 1.0, np.inf, 0)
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
    if np.isnan(sat_adu):  # automatic: the image maximum if it is a full scale (then: the general path)
        sat_adu = np.inf
        if dtype_max > 0:
            vmax = int(pv.max())
            full = vmax >= 0.99 * dtype_max
            for fs in _FULL_SCALES:
                full = full or vmax == fs
            if full:
                return (2, boxes, medians, noise, bg_med, stats, cents, box_of, empty_i, empty_b, empty_f, 1.0,
                        np.inf, 0)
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
    n_rejected = k - n_good
    if n_good == 0:
        return (0, boxes, medians, noise, bg_med, stats, cents, box_of, empty_i, empty_b, empty_f, 1.0, sat_adu,
                n_rejected)
    good = good[:n_good]
    order = good[np.argsort(-flux3[good], kind="mergesort")]
    peak = np.empty((n_good, 2), np.int64)
    bnd = np.empty((n_good, 4), np.int64)
    bg0 = np.empty(n_good)
    for q in range(n_good):
        j = order[q]
        peak[q, 0], peak[q, 1] = pk[j, 0], pk[j, 1]
        for a in range(4):
            bnd[q, a] = bounds[j, a]
        bg0[q] = cbg[j]
    if np.isnan(psf_sigma):
        m = min(n_good, max_stars + 20)
        psf_sigma = psf_sigma_estimate(img, peak[:m], bnd[:m], bg0[:m], sat_adu, noise)
    return (1, boxes, medians, noise, bg_med, stats, cents, box_of, peak, bnd, bg0, psf_sigma, sat_adu, n_rejected)


@numba.njit(cache=True, nogil=True)
def windows_fit(img: np.ndarray, peak: np.ndarray, bounds: np.ndarray, bg0: np.ndarray, psf_sigma: float,
                fit_sigma: bool, sat_adu: float, noise: float, gain: float, iterations: int, abs_tol: np.ndarray,
                rel_tol: np.ndarray, lower: np.ndarray, upper: np.ndarray, min_sigma: float, max_sigma: float,
                min_snr: float, max_stars: int, merge_radius_sigma: float):
    """Fit the ordered candidates of :func:`windows_front` in batches of ``max_stars`` plus a
    margin until ``max_stars`` are accepted, decide, drop split detections, order by flux.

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
            sel[n] = i
            radius[n] = min(r0, r_max)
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
