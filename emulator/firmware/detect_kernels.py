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

from emulator.firmware.psf_fit import _fit_scratch, _fit_stars_with

__all__ = ["decide_fits", "fit_spots", "label_boxes", "peaks", "psf_sigma_estimate", "threshold_windows",
           "unique_positions", "window_background"]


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
    of all the boxes' pixels from their box's median.

    Integer images with values in [0, 65535] are counted in histograms (an order statistic
    by a cumulative count: exact, and linear in the pixels); other images use quickselect. The
    deviations' histogram is filled from each window's value histogram where the window spans
    fewer values than it has pixels (background), from its pixels otherwise (a bright star)."""
    k = boxes.shape[0]
    total = 0
    for i in range(k):
        total += (boxes[i, 2] - boxes[i, 0]) * (boxes[i, 3] - boxes[i, 1])
    medians = np.empty(k, np.float32)
    vmax = 0
    counted = img.dtype.kind in "ui"  # noqa: SIM108 - compile-time constant for numba
    box_lo = np.empty(k, np.int64)
    box_hi = np.empty(k, np.int64)
    if counted:
        for i in range(k):
            lo, hi = 1 << 62, -(1 << 62)
            for y in range(boxes[i, 1], boxes[i, 3]):
                row = img[y]
                for x in range(boxes[i, 0], boxes[i, 2]):
                    v = int(row[x])
                    lo, hi = min(lo, v), max(hi, v)
            box_lo[i], box_hi[i] = lo, hi
            if lo < 0 or hi > 65535:
                counted = False
            vmax = max(vmax, hi)
    if counted:
        hist = np.zeros(vmax + 1, np.int32)
        dev_hist = np.zeros(vmax + 1, np.int32)
        for i in range(k):
            n = (boxes[i, 2] - boxes[i, 0]) * (boxes[i, 3] - boxes[i, 1])
            lo, hi = (box_lo[i], box_hi[i]) if n > 0 else (vmax, 0)
            for y in range(boxes[i, 1], boxes[i, 3]):
                row = img[y]
                for x in range(boxes[i, 0], boxes[i, 2]):
                    hist[int(row[x])] += 1
            med, c = lo, 0
            for v in range(lo, hi + 1):
                c += hist[v]
                if c > n // 2:
                    med = v
                    break
            medians[i] = med
            if hi - lo < n:  # by value: a window of background spans a few dozen values
                for v in range(lo, hi + 1):
                    dev_hist[abs(v - med)] += hist[v]
                    hist[v] = 0
            else:  # by pixel: a bright star's window spans thousands of values
                for y in range(boxes[i, 1], boxes[i, 3]):
                    row = img[y]
                    for x in range(boxes[i, 0], boxes[i, 2]):
                        v = int(row[x])
                        dev_hist[abs(v - med)] += 1
                        hist[v] = 0
        c = 0
        for d in range(vmax + 1):
            c += dev_hist[d]
            if c > total // 2:
                return medians, float(d)
        return medians, 0.0
    dev = np.empty(total, np.float32)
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
    if b == 2:  # the default binning written out (the same sums in the same order): ~3x faster
        for i in range(boxes.shape[0]):
            lev = levels[i]
            for yb in range(boxes[i, 1] // 2, boxes[i, 3] // 2):
                row0, row1, out = img[2 * yb], img[2 * yb + 1], mask[yb]
                for xb in range(boxes[i, 0] // 2, boxes[i, 2] // 2):
                    s = (((np.float32(0.0) + np.float32(row0[2 * xb])) + np.float32(row0[2 * xb + 1]))
                         + np.float32(row1[2 * xb])) + np.float32(row1[2 * xb + 1])
                    on = s * inv > lev
                    out[xb] = on
                    n_on += on
        return n_on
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
def _root(parent: np.ndarray, a: int) -> int:
    while parent[a] != a:
        parent[a] = parent[parent[a]]  # path halving
        a = parent[a]
    return a


@numba.njit(cache=True, nogil=True)
def label_boxes(mask: np.ndarray, boxes: np.ndarray, labels: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """8-connected components of ``mask`` (uint8, 2-D) inside each of ``boxes`` (mask
    coordinates, half-open; components do not cross boxes). Writes ``labels`` (int32, like
    ``mask``) inside the boxes and returns per component (1, 2, ...): statistics (K, 5: left, top,
    width, height, area, as OpenCV's ``CC_STAT_*``), centroids (K, 2: x, y) and box index (K).

    Two raster passes with union-find: provisional labels from the west, north-west, north and
    north-east neighbours, then each pixel takes its set's final number (in order of the set's
    first pixel in the raster scan) and adds to its statistics."""
    cap = 256
    parent = np.empty(cap, np.int64)
    final = np.empty(cap, np.int64)
    stats = np.empty((0, 5), np.int32)
    cents = np.empty((0, 2))
    box_of = np.empty(0, np.int64)
    acc = np.empty((cap, 7), np.int64)  # area, sum x, sum y, min x, min y, max x, max y
    n_final = 0
    out_stats = []
    out_cents = []
    out_box = []
    for i in range(boxes.shape[0]):
        x0, y0, x1, y1 = boxes[i, 0], boxes[i, 1], boxes[i, 2], boxes[i, 3]
        n = 0
        for y in range(y0, y1):
            for x in range(x0, x1):
                if mask[y, x] == 0:
                    labels[y, x] = 0
                    continue
                lab = 0
                if x > x0 and labels[y, x - 1] > 0:
                    lab = labels[y, x - 1]
                if y > y0:
                    for dx in (-1, 0, 1):
                        xx = x + dx
                        if x0 <= xx < x1:
                            other = labels[y - 1, xx]
                            if other > 0:
                                if lab == 0:
                                    lab = other
                                elif other != lab:
                                    ra, rb = _root(parent, lab), _root(parent, other)
                                    if ra < rb:
                                        parent[rb] = ra
                                    elif rb < ra:
                                        parent[ra] = rb
                if lab == 0:
                    n += 1
                    if n >= cap:
                        cap *= 2
                        p2 = np.empty(cap, np.int64)
                        p2[:n] = parent[:n]
                        parent = p2
                        final = np.empty(cap, np.int64)
                        acc = np.empty((cap, 7), np.int64)
                    parent[n] = n
                    lab = n
                labels[y, x] = lab
        if n == 0:
            continue
        for a in range(1, n + 1):
            final[a] = 0
        k0 = n_final
        for y in range(y0, y1):
            for x in range(x0, x1):
                lab = labels[y, x]
                if lab == 0:
                    continue
                r = _root(parent, lab)
                f = final[r]
                if f == 0:
                    n_final += 1
                    f = n_final
                    final[r] = f
                    j = f - k0 - 1
                    acc[j, 0], acc[j, 1], acc[j, 2] = 0, 0, 0
                    acc[j, 3], acc[j, 4], acc[j, 5], acc[j, 6] = x, y, x, y
                labels[y, x] = f
                j = f - k0 - 1
                acc[j, 0] += 1
                acc[j, 1] += x
                acc[j, 2] += y
                acc[j, 3] = min(acc[j, 3], x)
                acc[j, 5] = max(acc[j, 5], x)
                acc[j, 6] = y  # rows are scanned in order: the last is the lowest
        m = n_final - k0
        st = np.empty((m, 5), np.int32)
        ce = np.empty((m, 2))
        for j in range(m):
            st[j, 0], st[j, 1] = acc[j, 3], acc[j, 4]
            st[j, 2], st[j, 3], st[j, 4] = acc[j, 5] - acc[j, 3] + 1, acc[j, 6] - acc[j, 4] + 1, acc[j, 0]
            ce[j, 0], ce[j, 1] = acc[j, 1] / acc[j, 0], acc[j, 2] / acc[j, 0]
        out_stats.append(st)
        out_cents.append(ce)
        out_box.append(np.full(m, i, np.int64))
    if n_final:
        stats = np.empty((n_final, 5), np.int32)
        cents = np.empty((n_final, 2))
        box_of = np.empty(n_final, np.int64)
        at = 0
        for q in range(len(out_stats)):
            m = out_stats[q].shape[0]
            stats[at:at + m] = out_stats[q]
            cents[at:at + m] = out_cents[q]
            box_of[at:at + m] = out_box[q]
            at += m
    return stats, cents, box_of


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
    n_max = 1
    for s in range(m):
        n_max = max(n_max, 2 * radius[s] + 1)
    work = _fit_scratch(n_max)  # one set of work arrays (zeroed per star, as a fresh fit's are)
    win_buf = np.empty(n_max * n_max)
    unsat_buf = np.empty(n_max * n_max, np.bool_)
    p = np.empty((1, 5))
    for s in range(m):
        r = radius[s]
        n = 2 * r + 1
        x0 = min(max(min(max(peak[s, 0] - r, bounds[s, 0]), bounds[s, 2] - n), 0), w - n)
        y0 = min(max(min(max(peak[s, 1] - r, bounds[s, 1]), bounds[s, 3] - n), 0), h - n)
        ox[s], oy[s] = x0, y0
        win = win_buf[:n * n].reshape((1, n, n))
        unsat = unsat_buf[:n * n].reshape((1, n, n))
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
        p[0, 0], p[0, 1], p[0, 2], p[0, 3], p[0, 4] = mx / t3, my / t3, max(tot, 1.0), b, sigma0
        work[:work.shape[0] - 6 * n_max * n_max] = 0.0  # (not the per-pixel terms: written before read)
        _fit_stars_with(win, unsat, p, noise, gain, fit_sigma, iterations, abs_tol, rel_tol, lower, upper, work)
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


@numba.njit(cache=True, nogil=True)
def peaks(img: np.ndarray, cents: np.ndarray, b: int, bounds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each component's full-resolution peak: the brightest pixel (the first in raster order)
    of the ``2 (b + 1) + 1`` square around its binned centroid ``cents`` (x, y), shifted to stay
    on its readable area ``bounds`` (x0, y0, x1, y1) and on the image. Returns (K, 2) x, y and
    the peak values."""
    h, w = img.shape
    k = cents.shape[0]
    r = b + 1
    n = 2 * r + 1
    pk = np.empty((k, 2), np.int64)
    val = np.empty(k)
    for i in range(k):
        cx = np.int64(np.rint((cents[i, 0] + 0.5) * b - 0.5)) - r
        cy = np.int64(np.rint((cents[i, 1] + 0.5) * b - 0.5)) - r
        cx = min(max(min(max(cx, bounds[i, 0]), bounds[i, 2] - n), 0), w - n)
        cy = min(max(min(max(cy, bounds[i, 1]), bounds[i, 3] - n), 0), h - n)
        best, bx, by = img[cy, cx], cx, cy
        for y in range(cy, cy + n):
            for x in range(cx, cx + n):
                if img[y, x] > best:
                    best, bx, by = img[y, x], x, y
        pk[i, 0], pk[i, 1], val[i] = bx, by, float(best)
    return pk, val


@numba.njit(cache=True, nogil=True, error_model="numpy")
def psf_sigma_estimate(img: np.ndarray, peak: np.ndarray, bounds: np.ndarray, bg: np.ndarray, sat_adu: float,
                       noise: float) -> float:
    """The frame's PSF sigma from candidates (peaks (M, 2), their readable areas, backgrounds):
    per candidate the Gaussian (log-parabola) curvature through the peak along each axis from
    the pixels +-1 away, or +-2 away where the PSF is broad (variance > 1 px^2) or the +-1
    stencil fails, corrected for the pixel width (var - 1/12 after the median); the median over
    the candidates (over those brighter than 20 noise sigmas when there are >= 3), clipped to
    [0.4, 8] px; 1.0 px when no candidate gives one. Saturated peaks are left out."""
    m = peak.shape[0]
    var = np.empty(m)
    bright = np.zeros(m, np.bool_)
    n_good = 0
    n_bright = 0
    v = np.empty(9)
    lv = np.empty(9)
    for i in range(m):
        px = min(max(peak[i, 0], bounds[i, 0] + 2), bounds[i, 2] - 3)
        py = min(max(peak[i, 1], bounds[i, 1] + 2), bounds[i, 3] - 3)
        b = bg[i]
        v[0] = img[py, px] - b
        v[1], v[2], v[3], v[4] = img[py, px - 1] - b, img[py, px + 1] - b, img[py, px - 2] - b, img[py, px + 2] - b
        v[5], v[6], v[7], v[8] = img[py - 1, px] - b, img[py + 1, px] - b, img[py - 2, px] - b, img[py + 2, px] - b
        for q in range(9):
            lv[q] = np.log(max(v[q], 1e-30))
        var1 = 0.5 * (1.0 / (2.0 * lv[0] - (lv[1] + lv[2])) + 1.0 / (2.0 * lv[0] - (lv[5] + lv[6])))
        var2 = 2.0 * (1.0 / (2.0 * lv[0] - (lv[3] + lv[4])) + 1.0 / (2.0 * lv[0] - (lv[7] + lv[8])))
        unsat = img[py, px] < sat_adu
        inner = v[0] > 0 and v[1] > 0 and v[2] > 0 and v[5] > 0 and v[6] > 0
        outer = inner and v[3] > 0 and v[4] > 0 and v[7] > 0 and v[8] > 0
        ok1 = inner and unsat and np.isfinite(var1) and var1 > 0
        ok2 = outer and unsat and np.isfinite(var2) and var2 > 0
        broad = not (ok1 and var1 <= 1.0)
        if broad and ok2:
            var[i] = var2
        elif ok1:
            var[i] = var1
        else:
            var[i] = np.nan
        if np.isfinite(var[i]):
            n_good += 1
            if v[0] > 20.0 * noise:
                bright[i] = True
                n_bright += 1
    if n_good == 0:
        return 1.0
    sel = np.empty(n_bright if n_bright >= 3 else n_good)
    k = 0
    for i in range(m):
        if np.isfinite(var[i]) and (bright[i] or n_bright < 3):
            sel[k] = var[i]
            k += 1
    sel.sort()
    median = 0.5 * (sel[(k - 1) // 2] + sel[k // 2])
    return min(max(np.sqrt(max(median - 1.0 / 12.0, 0.0)), 0.4), 8.0)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def decide_fits(p: np.ndarray, n: np.ndarray, x0: np.ndarray, y0: np.ndarray, bounds: np.ndarray, width: int,
                height: int, psf_sigma: float, noise: float, gain: float, min_sigma: float, max_sigma: float,
                min_snr: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The acceptance rules of fitted spots (parameters ``p`` in windows of ``n`` px at
    ``x0``, ``y0``; readable areas ``bounds``): converged inside the fit window, flux > 0,
    sigma within [min_sigma, max_sigma], the matched-filter SNR of the frame's PSF at least
    ``min_snr``, the centre on the readable area half a pixel inside an image edge and two PSF
    sigmas inside a readout window's edge within the image (the plan centres its stars in their
    windows, so a fit that close to a window's edge is the wing of a star the readout did not
    read, its centre biased towards the window). Returns accepted (M), centres (M, 2) and each
    fit's own SNR (M)."""
    m = p.shape[0]
    ok = np.zeros(m, np.bool_)
    xy = np.empty((m, 2))
    snr = np.empty(m)
    noise2 = noise * noise
    n_psf = 4.0 * np.pi * max(psf_sigma, 0.3) ** 2
    mg = 2.0 * psf_sigma - 0.5
    for i in range(m):
        x, y, flux, sig = x0[i] + p[i, 0], y0[i] + p[i, 1], p[i, 2], p[i, 4]
        xy[i, 0], xy[i, 1] = x, y
        fpos = max(flux, 0.0) / gain
        snr[i] = flux / np.sqrt(fpos + 4.0 * np.pi * sig * sig * noise2)
        snr_psf = flux / np.sqrt(fpos + n_psf * noise2)
        lx = bounds[i, 0] + mg if bounds[i, 0] > 0 else 0.0
        ly = bounds[i, 1] + mg if bounds[i, 1] > 0 else 0.0
        hx = bounds[i, 2] - 1 - mg if bounds[i, 2] < width else width - 1.0
        hy = bounds[i, 3] - 1 - mg if bounds[i, 3] < height else height - 1.0
        ok[i] = (np.isfinite(x) and np.isfinite(y) and flux > 0 and sig >= min_sigma and sig <= max_sigma
                 and p[i, 0] > -0.5 and p[i, 0] < n[i] - 0.5 and p[i, 1] > -0.5 and p[i, 1] < n[i] - 0.5
                 and snr_psf >= min_snr and lx <= x <= hx and ly <= y <= hy)
    return ok, xy, snr
