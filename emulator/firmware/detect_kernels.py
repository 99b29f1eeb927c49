"""Compiled passes of the detectors, shared by the full-frame and the windowed one.

* :func:`label_boxes`: 8-connected components of a binned threshold mask inside boxes (the
  whole binned image for a full frame, the readout windows for a windowed one), with their
  statistics (left, top, width, height, area; centroid) and the box each lies in. Components
  are numbered 1, 2, ... in box order, then raster order of their first pixel; the label image
  is written inside the boxes (0: below threshold).
* :func:`threshold_windows`: the binned threshold mask of a windowed frame (each window's
  binned pixels against its own level) and :func:`window_background`: each window's median and
  the median absolute deviation of all window pixels from their window's median.
* :func:`fit_spots`: every point candidate's fit window gathered, started (3x3
  intensity-weighted centre, the frame's PSF sigma) and fitted
  (:func:`emulator.firmware.psf_fit` 's maximum-likelihood kernel) in one call.
* :func:`unique_positions`: the split-detection rule (a detection within a radius of a
  brighter kept one is dropped).

Compiled with Numba (``cache=True, nogil=True``, no fast-math): each was a few dozen NumPy calls
per frame (or one Python iteration per candidate), which on a windowed frame of a dozen stars
cost more than the arithmetic.
"""

from __future__ import annotations

import numba
import numpy as np

from emulator.firmware.psf_fit import _fit_stars

__all__ = ["fit_spots", "label_boxes", "threshold_windows", "unique_positions", "window_background"]


@numba.njit(cache=True, nogil=True)
def _select(a: np.ndarray, k: int) -> float:
    """The k-th smallest element of ``a`` (0-based; ``a`` is reordered): Hoare's quickselect
    with a median-of-three pivot (the same value as ``np.partition(a, k)[k]``)."""
    lo, hi = 0, a.size - 1
    while hi > lo:
        mid = (lo + hi) // 2
        x, y, z = a[lo], a[mid], a[hi]
        pivot = max(min(x, y), min(max(x, y), z))
        i, j = lo, hi
        while i <= j:
            while a[i] < pivot:
                i += 1
            while a[j] > pivot:
                j -= 1
            if i <= j:
                a[i], a[j] = a[j], a[i]
                i += 1
                j -= 1
        if k <= j:
            hi = j
        elif k >= i:
            lo = i
        else:
            return a[k]
    return a[k]


@numba.njit(cache=True, nogil=True)
def window_background(img: np.ndarray, boxes: np.ndarray) -> tuple[np.ndarray, float]:
    """Each box's median (the upper median, float32) and the median absolute deviation (upper)
    of all the boxes' pixels from their box's median."""
    k = boxes.shape[0]
    total = 0
    for i in range(k):
        total += (boxes[i, 2] - boxes[i, 0]) * (boxes[i, 3] - boxes[i, 1])
    dev = np.empty(total, np.float32)
    medians = np.empty(k, np.float32)
    at = 0
    for i in range(k):
        x0, y0, x1, y1 = boxes[i, 0], boxes[i, 1], boxes[i, 2], boxes[i, 3]
        n = (x1 - x0) * (y1 - y0)
        buf = dev[at:at + n]
        q = 0
        for y in range(y0, y1):
            for x in range(x0, x1):
                buf[q] = np.float32(img[y, x])
                q += 1
        med = np.float32(_select(buf.copy(), n // 2))
        medians[i] = med
        for q in range(n):
            buf[q] = abs(buf[q] - med)
        at += n
    return medians, float(_select(dev, total // 2))


@numba.njit(cache=True, nogil=True)
def threshold_windows(img: np.ndarray, boxes: np.ndarray, levels: np.ndarray, b: int, mask: np.ndarray) -> int:
    """Write the binned threshold mask inside each box (full-resolution, aligned to ``b``) into
    ``mask`` (binned, uint8): 1 where the mean of a ``b`` x ``b`` bin exceeds the box's
    ``levels`` (float32). Returns the number of set bins."""
    n_on = 0
    inv = np.float32(1.0 / (b * b))
    for i in range(boxes.shape[0]):
        lev = levels[i]
        for yb in range(boxes[i, 1] // b, boxes[i, 3] // b):
            for xb in range(boxes[i, 0] // b, boxes[i, 2] // b):
                s = np.float32(0.0)
                for dy in range(b):
                    for dx in range(b):
                        s += np.float32(img[yb * b + dy, xb * b + dx])
                on = s * inv > lev
                mask[yb, xb] = on
                n_on += on
    return n_on


@numba.njit(cache=True, nogil=True)
def label_boxes(mask: np.ndarray, boxes: np.ndarray, labels: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """8-connected components of ``mask`` (uint8, 2-D) inside each of ``boxes`` (mask
    coordinates, half-open; components do not cross boxes). Writes ``labels`` (int32, like
    ``mask``) inside the boxes and returns per component (1, 2, ...): statistics (K, 5: left, top,
    width, height, area, as OpenCV's ``CC_STAT_*``), centroids (K, 2: x, y) and box index (K)."""
    cap = 64
    stats = np.empty((cap, 5), np.int32)
    cents = np.empty((cap, 2))
    box_of = np.empty(cap, np.int64)
    stack = np.empty(64, np.int64)
    n = 0
    for i in range(boxes.shape[0]):
        x0, y0, x1, y1 = boxes[i, 0], boxes[i, 1], boxes[i, 2], boxes[i, 3]
        for y in range(y0, y1):
            for x in range(x0, x1):
                labels[y, x] = 0
        for y in range(y0, y1):
            for x in range(x0, x1):
                if mask[y, x] == 0 or labels[y, x] != 0:
                    continue
                n += 1
                if n > cap:
                    cap *= 2
                    stats2, cents2, box2 = np.empty((cap, 5), np.int32), np.empty((cap, 2)), np.empty(cap, np.int64)
                    stats2[:n - 1] = stats[:n - 1]
                    cents2[:n - 1] = cents[:n - 1]
                    box2[:n - 1] = box_of[:n - 1]
                    stats, cents, box_of = stats2, cents2, box2
                labels[y, x] = n
                top = 0
                stack[0] = y * labels.shape[1] + x
                top = 1
                area, sx, sy = 0, 0, 0
                lx, ly, hx, hy = x, y, x, y
                while top > 0:
                    top -= 1
                    p = stack[top]
                    py, px = p // labels.shape[1], p % labels.shape[1]
                    area += 1
                    sx += px
                    sy += py
                    lx, hx, ly, hy = min(lx, px), max(hx, px), min(ly, py), max(hy, py)
                    for qy in range(max(py - 1, y0), min(py + 2, y1)):
                        for qx in range(max(px - 1, x0), min(px + 2, x1)):
                            if mask[qy, qx] != 0 and labels[qy, qx] == 0:
                                labels[qy, qx] = n
                                if top == stack.size:
                                    bigger = np.empty(2 * stack.size, np.int64)
                                    bigger[:top] = stack[:top]
                                    stack = bigger
                                stack[top] = qy * labels.shape[1] + qx
                                top += 1
                k = n - 1
                stats[k, 0], stats[k, 1], stats[k, 2], stats[k, 3], stats[k, 4] = lx, ly, hx - lx + 1, hy - ly + 1, area
                cents[k, 0], cents[k, 1] = sx / area, sy / area
                box_of[k] = i
    return stats[:n].copy(), cents[:n].copy(), box_of[:n].copy()


@numba.njit(cache=True, nogil=True)
def fit_spots(img: np.ndarray, peak: np.ndarray, bounds: np.ndarray, bg0: np.ndarray, radius: np.ndarray,
              sigma0: float, sat_adu: float, noise: float, gain: float, fit_sigma: bool, iterations: int,
              abs_tol: np.ndarray, rel_tol: np.ndarray, lower: np.ndarray, upper: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Fit every candidate: its ``2 r + 1`` window centred on its ``peak`` (x, y), shifted to
    stay on its readable area ``bounds`` (x0, y0, x1, y1) and on the image; start at the 3x3
    intensity-weighted centre above ``bg0``, the window's flux above ``bg0`` (>= 1), ``bg0`` and
    ``sigma0``; pixels at or above ``sat_adu`` left out. Returns the fitted parameters (M, 5: x,
    y, flux, background, sigma in window coordinates), the window origins x0, y0 (M) and whether
    the window holds a saturated pixel (M)."""
    h, w = img.shape
    m = peak.shape[0]
    params = np.empty((m, 5))
    ox = np.empty(m, np.int64)
    oy = np.empty(m, np.int64)
    sat = np.zeros(m, np.bool_)
    for s in range(m):
        r = radius[s]
        n = 2 * r + 1
        x0 = min(max(min(max(peak[s, 0] - r, bounds[s, 0]), bounds[s, 2] - n), 0), w - n)
        y0 = min(max(min(max(peak[s, 1] - r, bounds[s, 1]), bounds[s, 3] - n), 0), h - n)
        ox[s], oy[s] = x0, y0
        win = np.empty((1, n, n))
        unsat = np.empty((1, n, n), np.bool_)
        tot = 0.0
        b = bg0[s]
        for i in range(n):
            for j in range(n):
                v = float(img[y0 + i, x0 + j])
                win[0, i, j] = v
                u = v < sat_adu
                unsat[0, i, j] = u
                if not u:
                    sat[s] = True
                tot += v - b
        px, py = peak[s, 0] - x0, peak[s, 1] - y0
        t3, mx, my = 0.0, 0.0, 0.0
        for dy in range(-1, 2):
            yy = min(max(py + dy, 0), n - 1)
            for dx in range(-1, 2):
                xx = min(max(px + dx, 0), n - 1)
                v = max(win[0, yy, xx] - b, 0.0)
                t3 += v
                mx += v * xx
                my += v * yy
        t3 += 1e-9
        p = np.empty((1, 5))
        p[0, 0], p[0, 1], p[0, 2], p[0, 3], p[0, 4] = mx / t3, my / t3, max(tot, 1.0), b, sigma0
        _fit_stars(win, unsat, p, noise, gain, fit_sigma, iterations, abs_tol, rel_tol, lower, upper)
        params[s] = p[0]
    return params, ox, oy, sat


@numba.njit(cache=True, nogil=True)
def unique_positions(xy: np.ndarray, min_separation_px: float) -> np.ndarray:
    """Mask keeping each detection of ``xy`` (brightest first) unless a brighter kept one lies
    closer than ``min_separation_px``."""
    n = xy.shape[0]
    keep = np.ones(n, np.bool_)
    r2 = min_separation_px * min_separation_px
    for j in range(n):
        for i in range(j):
            if keep[i]:
                dx, dy = xy[i, 0] - xy[j, 0], xy[i, 1] - xy[j, 1]
                if dx * dx + dy * dy < r2:
                    keep[j] = False
                    break
    return keep
