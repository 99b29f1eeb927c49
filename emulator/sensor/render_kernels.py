"""Compiled passes of the renderer: the stars, the stray-light noise maps and the ADC, and the
same over the boxes of a windowed frame (boxes are int64 rows ``(x0, y0, x1, y1)``, half-open).

Each is one pass, compiled with Numba (``nogil``: the renderer's worker thread builds maps
while the frame thread runs; no fast-math). The noise maps and the ADC were seven and two
OpenCV/NumPy passes, each reading and writing whole 4 MB arrays: on this class of machine
memory traffic, not arithmetic, is what a full-frame pass costs. The stars were a dozen NumPy
calls over their stacked windows (PSF, Poisson draw, scatter-add, clip).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from emulator.sensor.camera_kernels import pinhole_project

__all__ = ["add_stars", "add_stars_pooled", "clip_and_merge", "compose_boxes", "digitise", "digitise_boxes",
           "first_empty", "glare_compose_boxes", "glare_in_boxes", "glare_levels", "lit_compose_boxes",
           "lit_noise_maps", "merge_boxes", "near_windows", "pinhole_tracks", "POISSON_INVERSION_BELOW",
           "poisson_by_inversion", "stamp_boxes", "window_stamps", "window_stars"]


@numba.njit(cache=True, nogil=True)
def lit_noise_maps(light: np.ndarray, prnu: np.ndarray, dark: np.ndarray, offset: np.ndarray, exposure_s: float,
                   gain_e_per_adu: float, read_noise_e: float, full_well_e: float, mean_out: np.ndarray,
                   sigma_out: np.ndarray) -> None:
    """Per pixel, with ``e = min(light * prnu * t + dark, full well)`` electrons:
    ``mean_out = e / g + offset`` (offset: DSNU / g + bias, in ADU) and
    ``sigma_out = sqrt(read^2 + e) / g`` (ADU). ``light`` in e-/s/px, ``dark`` in e-, 2-D float32."""
    t = np.float32(exposure_s)
    ig = np.float32(1.0 / gain_e_per_adu)
    ig2 = np.float32(1.0 / gain_e_per_adu ** 2)
    r2 = np.float32((read_noise_e / gain_e_per_adu) ** 2)
    fw = np.float32(full_well_e)
    for i in range(light.shape[0]):
        for j in range(light.shape[1]):
            e = min(light[i, j] * prnu[i, j] * t + dark[i, j], fw)
            mean_out[i, j] = e * ig + offset[i, j]
            sigma_out[i, j] = np.sqrt(e * ig2 + r2)


@numba.njit(cache=True, nogil=True)
def digitise(frame: np.ndarray, adc_max: int) -> np.ndarray:
    """ADU codes of a float32 frame: rounded to the nearest code (ties to even), clamped to
    [0, ``adc_max``], as uint16 (a new array)."""
    out = np.empty(frame.shape, np.uint16)
    top = np.float32(adc_max)
    for i in range(frame.shape[0]):
        for j in range(frame.shape[1]):
            out[i, j] = np.uint16(min(max(np.rint(frame[i, j]), np.float32(0.0)), top))
    return out


@numba.njit(cache=True, nogil=True)
def _edge_erf_differences(lo: int, centre: float, k: float, out: np.ndarray) -> None:
    """``out[j] = erf(k (lo + j + 0.5 - centre)) - erf(k (lo + j - 0.5 - centre))``: twice the
    pixel integrals of a unit 1-D Gaussian (``k = 1 / (sqrt(2) sigma)``) along one axis."""
    c0 = math.erf((lo - 0.5 - centre) * k)
    for j in range(out.size):
        c1 = math.erf((lo + j + 0.5 - centre) * k)
        out[j] = c1 - c0
        c0 = c1


POISSON_INVERSION_BELOW = 10.0
"""In a windowed frame (pooled draws), a pixel of mean in [``pooled_below``, this) e- gets its
Poisson count by inversion (:func:`poisson_by_inversion`); above it, Numba's Poisson (PTRS)."""


@numba.njit(cache=True, nogil=True)
def poisson_by_inversion(lam: float) -> int:
    """A Poisson count of mean ``lam`` (0 <= lam < ~30) from one uniform of Numba's generator:
    the smallest ``k`` whose cumulative probability exceeds it (the pmf by its recurrence
    ``p(k) = p(k - 1) lam / k`` from ``exp(-lam)``). Exact in distribution up to the float64
    rounding of the cumulative sum (< 1e-14); Numba's own sampler below 10 (Knuth's product of
    uniforms) draws ``lam + 1`` uniforms per count, ~4x the time at the windowed frames' means."""
    u = np.random.random()
    p = math.exp(-lam)
    c = p
    k = 0
    while u >= c and k < 400:  # (P(K >= 400) < 1e-300 for lam < 30: the cap only guards rounding)
        k += 1
        p *= lam / k
        c += p
    return k


@numba.njit(cache=True, nogil=True)
def _add_stars(frame: np.ndarray, prnu: np.ndarray, x0: np.ndarray, y0: np.ndarray, sigma_x: float, sigma_y: float,
               x_lo: np.ndarray, y_lo: np.ndarray, wx: int, wy: int, electrons: np.ndarray, gain_e_per_adu: float,
               sat_adu: float, seed: int, pooled_below: float) -> None:
    """:func:`add_stars`, and :func:`add_stars_pooled` when ``pooled_below`` > 0."""
    np.random.seed(seed)
    m, k = x0.shape
    kx, ky = 1.0 / (np.sqrt(2.0) * sigma_x), 1.0 / (np.sqrt(2.0) * sigma_y)
    ex, ey = np.empty((k, wx)), np.empty((k, wy))
    psf = np.empty(wx)
    inv_g = 1.0 / gain_e_per_adu
    scale = 0.25 / k
    n_px = wx * wy
    cum, pool_y, pool_x = np.empty(n_px), np.empty(n_px, np.int64), np.empty(n_px, np.int64)
    counts = np.zeros(n_px, np.int64)
    for s in range(m):
        for q in range(k):
            _edge_erf_differences(x_lo[s], x0[s, q], kx, ex[q])
            _edge_erf_differences(y_lo[s], y0[s, q], ky, ey[q])
        e = electrons[s] * scale
        n_pool, pool = 0, 0.0
        for i in range(wy):
            y = y_lo[s] + i
            # each pixel's sum over the sub-positions in order q = 0, 1, ..., a row at a time
            # (the same additions as pixel by pixel, but independent across the row: vectorised)
            psf[:] = 0.0
            for q in range(k):
                a = ey[q, i]
                for j in range(wx):
                    psf[j] += a * ex[q, j]
            for j in range(wx):
                lam = e * psf[j] * prnu[y, x_lo[s] + j]
                if lam > 0.0:
                    if lam < pooled_below:  # into the star's pool (drawn below)
                        pool += lam
                        cum[n_pool], pool_y[n_pool], pool_x[n_pool] = pool, y, x_lo[s] + j
                        n_pool += 1
                    elif pooled_below > 0.0 and lam < POISSON_INVERSION_BELOW:
                        frame[y, x_lo[s] + j] += np.float32(poisson_by_inversion(lam) * inv_g)
                    else:
                        frame[y, x_lo[s] + j] += np.float32(np.random.poisson(lam) * inv_g)
        if n_pool > 0:
            # independent Poisson counts of means lam_i are, in distribution, a Poisson total of
            # mean sum(lam_i) spread over the pixels multinomially with probabilities lam_i / sum
            for _ in range(np.random.poisson(pool)):
                u = np.random.random() * pool
                lo, hi = 0, n_pool - 1  # the first pixel whose cumulative mean exceeds u
                while lo < hi:
                    mid = (lo + hi) // 2
                    if cum[mid] > u:
                        hi = mid
                    else:
                        lo = mid + 1
                counts[lo] += 1
            for c in range(n_pool):
                if counts[c]:
                    frame[pool_y[c], pool_x[c]] += np.float32(counts[c] * inv_g)
                    counts[c] = 0
    top = np.float32(sat_adu)
    for s in range(m):
        for i in range(wy):
            for j in range(wx):
                y, x = y_lo[s] + i, x_lo[s] + j
                frame[y, x] = min(frame[y, x], top)


@numba.njit(cache=True, nogil=True)
def add_stars(frame: np.ndarray, prnu: np.ndarray, x0: np.ndarray, y0: np.ndarray, sigma_x: float, sigma_y: float,
              x_lo: np.ndarray, y_lo: np.ndarray, wx: int, wy: int, electrons: np.ndarray, gain_e_per_adu: float,
              sat_adu: float, seed: int) -> None:
    """Add the photo-electrons of M stars to ``frame`` (ADU, float32), in place.

    Star m's mean electrons in pixel (y, x) of its ``wy`` x ``wx`` window at (``y_lo[m]``,
    ``x_lo[m]``) are ``electrons[m] * prnu[y, x] * PSF``, the PSF the mean over the star's
    sub-positions ``(x0[m, k], y0[m, k])`` (smear) of a Gaussian (``sigma_x``, ``sigma_y``)
    integrated over the pixel; each pixel gets a Poisson draw of that mean (Numba's generator,
    seeded with ``seed`` here, so a frame is a function of its seed), divided by the gain.
    Windows may overlap (the draws add); every window pixel is clipped at the full well
    ``sat_adu`` once all stars are in (counts are >= 0, so clipping once is exact).
    """
    _add_stars(frame, prnu, x0, y0, sigma_x, sigma_y, x_lo, y_lo, wx, wy, electrons, gain_e_per_adu, sat_adu, seed,
               0.0)


@numba.njit(cache=True, nogil=True)
def add_stars_pooled(frame: np.ndarray, prnu: np.ndarray, x0: np.ndarray, y0: np.ndarray, sigma_x: float,
                     sigma_y: float, x_lo: np.ndarray, y_lo: np.ndarray, wx: int, wy: int, electrons: np.ndarray,
                     gain_e_per_adu: float, sat_adu: float, seed: int, pooled_below: float) -> None:
    """:func:`add_stars` with the same distribution and fewer draws: a star's pixels whose mean is
    below ``pooled_below`` electrons (most of a stamp: its Gaussian tails) are not drawn one by
    one; their counts are one Poisson draw of their summed mean, each count then placed in one of
    them with probability proportional to its mean (a binary search of the cumulative means).
    Independent Poisson counts given their sum are multinomial, so every pixel's count has the
    same joint distribution as per-pixel draws: the statistics are identical, the bits are not.
    The other pixels of mean below :data:`POISSON_INVERSION_BELOW` draw by inversion
    (:func:`poisson_by_inversion`: one uniform each, the same distribution).
    (~4300 draws of 40-100 ns for a windowed frame's ~20 stars become ~900 + ~150 placements.)"""
    _add_stars(frame, prnu, x0, y0, sigma_x, sigma_y, x_lo, y_lo, wx, wy, electrons, gain_e_per_adu, sat_adu, seed,
               pooled_below)


@numba.njit(cache=True, nogil=True)
def digitise_boxes(frame: np.ndarray, boxes: np.ndarray, adc_max: int, out: np.ndarray,
                   clear: np.ndarray) -> None:
    """:func:`digitise` of the pixels of each box ``(x0, y0, x1, y1)`` (rows of an int64 array)
    of ``frame`` into the same pixels of ``out`` (uint16, the frame's shape); others untouched,
    except those of the boxes ``clear`` (a reused image's last windows), set to 0 first. (Nothing
    returned: a returned array costs the caller a boxing.)"""
    for b in range(clear.shape[0]):
        for i in range(clear[b, 1], clear[b, 3]):
            for j in range(clear[b, 0], clear[b, 2]):
                out[i, j] = 0
    top = np.float32(adc_max)
    for b in range(boxes.shape[0]):
        x0, x1 = boxes[b, 0], boxes[b, 2]
        for i in range(boxes[b, 1], boxes[b, 3]):
            src, dst = frame[i, x0:x1], out[i, x0:x1]  # (a loop over contiguous slices: vectorised)
            for j in range(x1 - x0):
                dst[j] = np.uint16(min(max(np.rint(src[j]), np.float32(0.0)), top))


@numba.njit(cache=True, nogil=True)
def compose_boxes(out: np.ndarray, boxes: np.ndarray, raw: np.ndarray, mean: np.ndarray, sigma: np.ndarray,
                  clip: float) -> None:
    """``out = min(mean + sigma * raw, clip)`` over the pixels of each box ``(x0, y0, x1, y1)``;
    ``mean``, ``sigma`` and ``out`` are full-frame float32 maps, ``raw`` holds the boxes' unit
    normals one after the other (row-major within a box)."""
    c = np.float32(clip)
    n = 0
    for b in range(boxes.shape[0]):
        x0, x1 = boxes[b, 0], boxes[b, 2]
        w = x1 - x0
        for i in range(boxes[b, 1], boxes[b, 3]):
            m, sg, o, rw = mean[i, x0:x1], sigma[i, x0:x1], out[i, x0:x1], raw[n:n + w]  # (vectorised)
            for j in range(w):
                o[j] = min(m[j] + sg[j] * rw[j], c)
            n += w


@numba.njit(cache=True, nogil=True, inline="always")
def _lit_constants(exposure_s, gain_e_per_adu, read_noise_e, full_well_e, clip):
    """The float32 constants of :func:`_lit_compose_row`: exposure, 1 / gain, 1 / gain**2, (read noise /
    gain)**2 (ADU**2), full well, clip."""
    return (np.float32(exposure_s), np.float32(1.0 / gain_e_per_adu), np.float32(1.0 / gain_e_per_adu ** 2),
            np.float32((read_noise_e / gain_e_per_adu) ** 2), np.float32(full_well_e), np.float32(clip))


@numba.njit(cache=True, nogil=True, inline="always")
def _lit_compose_row(o, light, prnu, dark, offset, raw, t, fw, ig, ig2, r2, c) -> None:
    """One box row of :func:`lit_compose_boxes` (contiguous slices, float32): ``o[j] = min(mean +
    sigma * raw[j], clip)`` for the electrons ``min(light * prnu * t + dark, full well)``."""
    for j in range(o.shape[0]):
        e = min(light[j] * prnu[j] * t + dark[j], fw)
        mean = np.float32(e * ig + offset[j])
        sigma = np.float32(np.sqrt(e * ig2 + r2))
        o[j] = min(mean + sigma * raw[j], c)


@numba.njit(cache=True, nogil=True)
def lit_compose_boxes(out: np.ndarray, boxes: np.ndarray, raw: np.ndarray, light: np.ndarray, prnu: np.ndarray,
                      dark: np.ndarray, offset: np.ndarray, exposure_s: float, gain_e_per_adu: float,
                      read_noise_e: float, full_well_e: float, clip: float) -> None:
    """:func:`lit_noise_maps` then :func:`compose_boxes`, per pixel of each box, with the same
    float32 arithmetic; ``light`` (e-/s/px) and ``raw`` hold the boxes' pixels one after the other."""
    t, ig, ig2, r2, fw, c = _lit_constants(exposure_s, gain_e_per_adu, read_noise_e, full_well_e, clip)
    n = 0
    for b in range(boxes.shape[0]):
        x0, x1 = boxes[b, 0], boxes[b, 2]
        w = x1 - x0
        for i in range(boxes[b, 1], boxes[b, 3]):
            pr, dk, of, o = prnu[i, x0:x1], dark[i, x0:x1], offset[i, x0:x1], out[i, x0:x1]  # (vectorised)
            _lit_compose_row(o, light[n:n + w], pr, dk, of, raw[n:n + w], t, fw, ig, ig2, r2, c)
            n += w


@numba.njit(cache=True, nogil=True)
def glare_compose_boxes(out: np.ndarray, boxes: np.ndarray, raw: np.ndarray, coarse: np.ndarray, height: int,
                        width: int, prnu: np.ndarray, dark: np.ndarray, offset: np.ndarray, exposure_s: float,
                        gain_e_per_adu: float, read_noise_e: float, full_well_e: float, clip: float) -> None:
    """:func:`glare_in_boxes` then :func:`lit_compose_boxes` in one pass, for a stray-light field
    that is the glare alone (no disc, no washout): each pixel's glare computed as the former
    computes it (float32) and used at once as the latter uses it, the same bits without the
    intermediate array. The grid's two rows interpolated along a box's columns are computed once
    per grid cell row (they change every ~60 pixel rows), and each pixel row is one loop over
    contiguous slices (vectorised): 2.4x faster than the two passes' per-pixel gathers."""
    ny, nx = coarse.shape
    t, ig, ig2, r2, fw, c = _lit_constants(exposure_s, gain_e_per_adu, read_noise_e, full_well_e, clip)
    n = 0
    cols, weights = np.empty(width, np.int64), np.empty(width)  # per column of a box
    top, bottom = np.empty(width), np.empty(width)  # the grid's rows i0 and i0 + 1 at those columns
    light = np.empty(width, np.float32)
    for b in range(boxes.shape[0]):
        x0, x1 = boxes[b, 0], boxes[b, 2]
        w = x1 - x0
        for j in range(w):
            u = min(max((x0 + j + 0.5) * nx / width - 0.5, 0.0), nx - 1.0)
            cols[j] = min(int(u), nx - 2)
            weights[j] = u - cols[j]
        last_i0 = -1
        for i in range(boxes[b, 1], boxes[b, 3]):
            v = min(max((i + 0.5) * ny / height - 0.5, 0.0), ny - 1.0)
            i0 = min(int(v), ny - 2)
            tv = v - i0
            if i0 != last_i0:
                for j in range(w):
                    j0, tu = cols[j], weights[j]
                    top[j] = coarse[i0, j0] * (1.0 - tu) + coarse[i0, j0 + 1] * tu
                    bottom[j] = coarse[i0 + 1, j0] * (1.0 - tu) + coarse[i0 + 1, j0 + 1] * tu
                last_i0 = i0
            for j in range(w):
                light[j] = np.float32(top[j] * (1.0 - tv) + bottom[j] * tv)
            _lit_compose_row(out[i, x0:x1], light, prnu[i, x0:x1], dark[i, x0:x1], offset[i, x0:x1], raw[n:n + w], t,
                             fw, ig, ig2, r2, c)
            n += w


@numba.njit(cache=True, nogil=True)
def glare_in_boxes(coarse: np.ndarray, boxes: np.ndarray, height: int, width: int, out: np.ndarray) -> None:
    """The (17 x 17) glare grid ``coarse`` interpolated bilinearly at the pixels of each box,
    one box after the other into ``out``, with ``cv2.resize``'s mapping of a grid onto a
    ``height`` x ``width`` image (``u = (p + 0.5) * n / size - 0.5``, clamped to the grid)."""
    ny, nx = coarse.shape
    n = 0
    cols, weights = np.empty(width, np.int64), np.empty(width)  # per column of a box (computed once per box)
    for b in range(boxes.shape[0]):
        for j in range(boxes[b, 0], boxes[b, 2]):
            u = min(max((j + 0.5) * nx / width - 0.5, 0.0), nx - 1.0)
            cols[j] = min(int(u), nx - 2)
            weights[j] = u - cols[j]
        for i in range(boxes[b, 1], boxes[b, 3]):
            v = min(max((i + 0.5) * ny / height - 0.5, 0.0), ny - 1.0)
            i0 = min(int(v), ny - 2)
            tv = v - i0
            for j in range(boxes[b, 0], boxes[b, 2]):
                j0, tu = cols[j], weights[j]
                top = coarse[i0, j0] * (1.0 - tu) + coarse[i0, j0 + 1] * tu
                bottom = coarse[i0 + 1, j0] * (1.0 - tu) + coarse[i0 + 1, j0 + 1] * tu
                out[n] = np.float32(top * (1.0 - tv) + bottom * tv)
                n += 1


@numba.njit(cache=True, nogil=True)
def stamp_boxes(xs: np.ndarray, ys: np.ndarray, pad_x: int, pad_y: int, width: int, height: int,
                windows: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, int]:
    """The stamps of N stars from their tracks ``xs``, ``ys`` (K, N) in pixels: a star's stamp is
    its track's bounding box grown by ``pad_x``, ``pad_y``; stars with a non-finite track point
    or whose stamp misses the detector (or, when ``windows`` has rows ``(x0, y0, x1, y1)``,
    misses every window) are left out. Returns ``(index, x_lo, y_lo, wx, wy)``: the stars kept,
    their stamps' corners and the common stamp size (the largest stamp, clipped to the detector),
    the corners moved so that every stamp lies on the detector."""
    k, n = xs.shape
    keep = np.empty(n, np.int64)
    lo_x, lo_y = np.empty(n, np.int64), np.empty(n, np.int64)
    hi_x, hi_y = np.empty(n, np.int64), np.empty(n, np.int64)
    m = 0
    for s in range(n):
        finite = True
        x_min, x_max, y_min, y_max = np.inf, -np.inf, np.inf, -np.inf
        for q in range(k):
            x, y = xs[q, s], ys[q, s]
            if not (np.isfinite(x) and np.isfinite(y)):
                finite = False
                break
            x_min, x_max = min(x_min, x), max(x_max, x)
            y_min, y_max = min(y_min, y), max(y_max, y)
        if not finite:
            continue
        x_lo, x_hi = int(np.floor(x_min)) - pad_x, int(np.ceil(x_max)) + pad_x
        y_lo, y_hi = int(np.floor(y_min)) - pad_y, int(np.ceil(y_max)) + pad_y
        if x_hi < 0 or x_lo > width - 1 or y_hi < 0 or y_lo > height - 1:
            continue
        if windows.shape[0] > 0:
            hit = False
            for b in range(windows.shape[0]):
                if x_hi >= windows[b, 0] and x_lo < windows[b, 2] and y_hi >= windows[b, 1] and y_lo < windows[b, 3]:
                    hit = True
                    break
            if not hit:
                continue
        keep[m], lo_x[m], hi_x[m], lo_y[m], hi_y[m] = s, max(x_lo, 0), x_hi, max(y_lo, 0), y_hi
        m += 1
    wx, wy = 0, 0
    for i in range(m):
        wx = max(wx, min(hi_x[i], width - 1) - lo_x[i] + 1)
        wy = max(wy, min(hi_y[i], height - 1) - lo_y[i] + 1)
    wx, wy = min(wx, width), min(wy, height)
    for i in range(m):
        lo_x[i] = min(lo_x[i], width - wx)
        lo_y[i] = min(lo_y[i], height - wy)
    return keep[:m], lo_x[:m], lo_y[:m], wx, wy


@numba.njit(cache=True, nogil=True)
def near_windows(xy: np.ndarray, windows: np.ndarray, margin: float) -> np.ndarray:
    """Which points (N, 2) lie within ``margin`` px of a window ``(x0, y0, x1, y1)`` (NaN: none)."""
    out = np.zeros(xy.shape[0], np.bool_)
    for s in range(xy.shape[0]):
        x, y = xy[s, 0], xy[s, 1]
        for b in range(windows.shape[0]):
            if (windows[b, 0] - margin <= x < windows[b, 2] + margin
                    and windows[b, 1] - margin <= y < windows[b, 3] + margin):
                out[s] = True
                break
    return out


@numba.njit(cache=True, nogil=True)
def clip_and_merge(boxes: np.ndarray, width: int, height: int) -> np.ndarray:
    """Boxes ``(x0, y0, x1, y1)`` (int64 rows, half-open) clipped to the detector, the empty ones
    dropped, overlapping ones replaced by their bounding box until none overlap, sorted by
    ``(y0, x0, y1, x1)``."""
    b = boxes.copy()
    n = 0
    for i in range(b.shape[0]):
        x0, y0 = max(b[i, 0], 0), max(b[i, 1], 0)
        x1, y1 = min(b[i, 2], width), min(b[i, 3], height)
        if x1 > x0 and y1 > y0:
            b[n, 0], b[n, 1], b[n, 2], b[n, 3] = x0, y0, x1, y1
            n += 1
    merged = True
    while merged:
        merged = False
        for i in range(n):
            for j in range(i + 1, n):
                if b[i, 0] < b[j, 2] and b[j, 0] < b[i, 2] and b[i, 1] < b[j, 3] and b[j, 1] < b[i, 3]:
                    b[i, 0], b[i, 1] = min(b[i, 0], b[j, 0]), min(b[i, 1], b[j, 1])
                    b[i, 2], b[i, 3] = max(b[i, 2], b[j, 2]), max(b[i, 3], b[j, 3])
                    b[j, :] = b[n - 1, :]
                    n -= 1
                    merged = True
                    break
            if merged:
                break
    out = b[:n].copy()
    for i in range(1, n):  # insertion sort on (y0, x0, y1, x1)
        j = i
        while j > 0 and (out[j, 1], out[j, 0], out[j, 3], out[j, 2]) < (out[j - 1, 1], out[j - 1, 0], out[j - 1, 3],
                                                                          out[j - 1, 2]):
            for c in range(4):
                out[j, c], out[j - 1, c] = out[j - 1, c], out[j, c]
            j -= 1
    return out


@numba.njit(cache=True, nogil=True)
def merge_boxes(boxes: np.ndarray, width: int, height: int) -> tuple[int, np.ndarray, int, bool]:
    """:func:`first_empty` then :func:`clip_and_merge` in one call: ``(k, merged, n_px, same)``
    with ``k`` the first empty box's index (-1 if none; then ``merged`` is empty), the merged
    boxes, their number of pixels and whether they are the input boxes unchanged (in order)."""
    k = first_empty(boxes)
    if k >= 0:
        return k, boxes[:0].copy(), 0, False
    out = clip_and_merge(boxes, width, height)
    n_px = 0
    for i in range(out.shape[0]):
        n_px += (out[i, 2] - out[i, 0]) * (out[i, 3] - out[i, 1])
    same = out.shape[0] == boxes.shape[0]
    if same:
        for i in range(out.shape[0]):
            for c in range(4):
                if out[i, c] != boxes[i, c]:
                    same = False
    return -1, out, n_px, same


@numba.njit(cache=True, nogil=True)
def first_empty(boxes: np.ndarray) -> int:
    """The index of the first box ``(x0, y0, x1, y1)`` with ``x1 <= x0`` or ``y1 <= y0``, or -1."""
    for i in range(boxes.shape[0]):
        if boxes[i, 2] <= boxes[i, 0] or boxes[i, 3] <= boxes[i, 1]:
            return i
    return -1


@numba.njit(cache=True, nogil=True)
def pinhole_tracks(v: np.ndarray, rate: np.ndarray, t: np.ndarray, focal_px: float, cx: float,
                   cy: float) -> tuple[np.ndarray, np.ndarray]:
    """Pixel tracks ``(xs, ys)``, each (K, N), of N sensor-frame directions ``v`` (N, 3) seen by a
    pinhole camera without distortion at K times ``t`` (s) while the sensor turns at ``rate``
    (rad/s, its own axes): ``v`` rotated by the rotation vector ``-t[k] * rate`` and projected,
    ``x = cx + f (v_x / v_z)`` (NaN behind the camera). The arithmetic is scipy's
    ``Rotation.from_rotvec(..).as_matrix()`` (Taylor scale below 1e-3 rad, the quaternion's
    matrix), the 3-term dot products in the order ``np.einsum`` adds them, and
    :meth:`emulator.sensor.camera.Camera.project`'s, in the same order: the tracks are those bits."""
    k, n = t.shape[0], v.shape[0]
    xs, ys = np.empty((k, n)), np.empty((k, n))
    for q in range(k):
        rx, ry, rz = -t[q] * rate[0], -t[q] * rate[1], -t[q] * rate[2]
        angle = np.sqrt(rx * rx + ry * ry + rz * rz)
        if angle <= 1e-3:
            a2 = angle * angle
            scale = 0.5 - a2 / 48 + a2 * a2 / 3840
        else:
            scale = np.sin(angle / 2) / angle
        x, y, z, w = rx * scale, ry * scale, rz * scale, np.cos(angle / 2)
        x2, y2, z2, w2 = x * x, y * y, z * z, w * w
        xy, zw, xz, yw, yz, xw = x * y, z * w, x * z, y * w, y * z, x * w
        m00, m01, m02 = x2 - y2 - z2 + w2, 2 * (xy - zw), 2 * (xz + yw)
        m10, m11, m12 = 2 * (xy + zw), -x2 + y2 - z2 + w2, 2 * (yz - xw)
        m20, m21, m22 = 2 * (xz - yw), 2 * (yz + xw), -x2 - y2 + z2 + w2
        for s in range(n):
            a, b, c = v[s, 0], v[s, 1], v[s, 2]
            vz = (m20 * a + m22 * c) + m21 * b  # (NumPy 2.4's einsum adds terms 0 and 2 first)
            if vz > 0:
                xs[q, s] = cx + focal_px * (((m00 * a + m02 * c) + m01 * b) / vz)
                ys[q, s] = cy + focal_px * (((m10 * a + m12 * c) + m11 * b) / vz)
            else:
                xs[q, s] = np.nan
                ys[q, s] = np.nan
    return xs, ys


@numba.njit(cache=True, nogil=True)
def window_stamps(xy: np.ndarray, v: np.ndarray, electrons: np.ndarray, windows: np.ndarray, margin: float,
                  rate: np.ndarray, t: np.ndarray, focal_px: float, cx: float, cy: float, pad_x: int, pad_y: int,
                  width: int, height: int, out: np.ndarray, corners: np.ndarray) -> tuple[int, int, int, int]:
    """The stamps of a windowed frame's stars seen by a pinhole camera without distortion or
    defocus, in one pass: their mid-exposure pixels, written into ``xy`` (N, 2)
    (:func:`~emulator.sensor.camera_kernels.pinhole_project` of their directions ``v``), the
    stars within ``margin`` px of a window (:func:`near_windows` of those pixels), their tracks
    at the times ``t`` (:func:`pinhole_tracks` of their directions ``v`` when ``t`` has several
    times and the sensor turns, else ``xy``), their stamps (:func:`stamp_boxes`).

    Returns ``(m, k, wx, wy)``: the ``m`` stars kept, the ``k`` points of each track and the
    common stamp size. :func:`add_stars`' other arguments of those stars go into the caller's
    buffers (no array returned: each costs the caller a boxing): ``out`` (float64, at least
    ``m * (2 k + 1)``) gets ``x0`` (m, k) row-major, then ``y0`` (m, k), then the electrons
    (m); ``corners`` (int64, at least ``2 m``) gets ``x_lo`` then ``y_lo``. The same values,
    gathered by index, the NumPy glue did (see :func:`window_stars`)."""
    xy[:, :] = pinhole_project(v, focal_px, cx, cy)
    near = np.flatnonzero(near_windows(xy, windows, margin))
    n = near.size
    moving = rate[0] != 0.0 or rate[1] != 0.0 or rate[2] != 0.0
    if t.size > 1 and moving:
        vn = np.empty((n, 3))
        for a in range(n):
            vn[a, 0], vn[a, 1], vn[a, 2] = v[near[a], 0], v[near[a], 1], v[near[a], 2]
        xs, ys = pinhole_tracks(vn, rate, t, focal_px, cx, cy)
    else:
        xs, ys = np.empty((1, n)), np.empty((1, n))
        for a in range(n):
            xs[0, a], ys[0, a] = xy[near[a], 0], xy[near[a], 1]
    index, x_lo, y_lo, wx, wy = stamp_boxes(xs, ys, pad_x, pad_y, width, height, windows)
    m, k = index.size, xs.shape[0]
    for a in range(m):
        for q in range(k):
            out[a * k + q], out[(m + a) * k + q] = xs[q, index[a]], ys[q, index[a]]
        out[2 * m * k + a] = electrons[near[index[a]]]
        corners[a], corners[m + a] = x_lo[a], y_lo[a]
    return m, k, wx, wy


@numba.njit(cache=True, nogil=True)
def window_stars(frame: np.ndarray, prnu: np.ndarray, stamps: np.ndarray, corners: np.ndarray, m: int, k: int,
                 wx: int, wy: int, sigma_x: float, sigma_y: float, gain_e_per_adu: float, sat_adu: float, seed: int,
                 pooled_below: float) -> None:
    """:func:`add_stars_pooled` of the ``m`` stars whose stamps :func:`window_stamps` wrote into
    ``stamps`` and ``corners`` (tracks of ``k`` points, stamps ``wy`` x ``wx``)."""
    mk = m * k
    add_stars_pooled(frame, prnu, stamps[:mk].reshape((m, k)), stamps[mk:2 * mk].reshape((m, k)), sigma_x, sigma_y,
                     corners[:m], corners[m:2 * m], wx, wy, stamps[2 * mk:2 * mk + m], gain_e_per_adu, sat_adu, seed,
                     pooled_below)


@numba.njit(cache=True, nogil=True)
def glare_levels(cos_sun: np.ndarray, cos_earth: np.ndarray, cos_moon: np.ndarray, radius_earth: float,
                 radius_moon: float, levels: np.ndarray, reference_rad: float, floor_rad: float) -> np.ndarray:
    """The glare (float32) at grid points whose directions make cosines ``cos_*`` with the Sun,
    Earth and Moon: per body ``levels[b] * (reference / max(angle, floor))^3``, the angle from the
    Sun's centre and from the Earth's and Moon's limbs (``arccos`` of the cosine clipped to
    [-1, 1], minus the radius), summed Sun, Earth, Moon. NumPy's arithmetic in NumPy's order
    (``pow`` and ``acos`` from the same C library), one pass instead of two dozen NumPy calls."""
    n = cos_sun.size
    out = np.empty(n, np.float32)
    for i in range(n):
        a = math.acos(min(max(cos_sun[i], -1.0), 1.0))
        c = 0.0 + levels[0] * (reference_rad / max(a, floor_rad)) ** 3.0
        a = math.acos(min(max(cos_earth[i], -1.0), 1.0)) - radius_earth
        c += levels[1] * (reference_rad / max(a, floor_rad)) ** 3.0
        a = math.acos(min(max(cos_moon[i], -1.0), 1.0)) - radius_moon
        c += levels[2] * (reference_rad / max(a, floor_rad)) ** 3.0
        out[i] = np.float32(c)
    return out
