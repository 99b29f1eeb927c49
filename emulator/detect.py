"""Star detection: background, threshold, labelling, rejection and sub-pixel centroids.

1. Background and noise: medians of 128 px tiles of an 8x-subsampled image (a smooth map when the
   tiles differ by more than a quarter of the noise, e.g. stray-light gradients, interpolated
   bilinearly; it is only ever built at the binned resolution, and evaluated at single pixels
   elsewhere) and the noise as 1.4826 x the median absolute deviation from it.
2. Candidates: the image binned ``bin_factor`` x ``bin_factor`` (a cheap matched filter),
   thresholded at ``threshold_sigma`` times the binned noise, labelled with OpenCV's
   ``connectedComponentsWithStats``.
3. Rejection: single-pixel events (hot pixels, short cosmic-ray hits) whose peak holds more
   than ``max_peak_fraction`` of the 3x3 flux, fits narrower than ``min_sigma_px`` and
   extended blobs (clouds, glow) wider than ``max_sigma_px``.
4. Centroids: point sources by a weighted least-squares fit (Gauss–Newton with
   Levenberg–Marquardt damping, batched over all stars) of a pixel-integrated Gaussian plus a
   flat background, weights ``1 / (noise^2 + signal / gain)`` — the maximum-likelihood
   estimate for shot plus read noise, which reaches the Cramér–Rao bound and has no pixel-phase
   bias on Gaussian PSFs (``bench/sensor.py``). The fit starts from the 3x3 intensity-weighted
   centre and one PSF sigma for the frame (log-parabola curvature of the brightest peaks) and
   takes 2-4 iterations; candidates are fitted brightest (3x3 flux) first, in batches of
   ``max_stars`` plus a margin, so a frame with hundreds of candidates fits only as many as it
   returns. Intensity-weighted centres were measured too and are biased toward the pixel centre
   (~0.02-0.05 px at sigma 0.7 px) and far noisier at low SNR. Streaks (intensity-weighted length above
   ``streak_min_px``) take the intensity-weighted centre of the background-subtracted pixels
   of the dilated component, i.e. the star's mean position over the exposure; a streak must be
   narrow (second-moment width <= 1.75 px), wider elongated blobs go to the point fit (in
   windows sized to the blob), which rejects them if wider than ``max_sigma_px``.
5. Flux (ADU above background) and SNR ``flux / sqrt(flux / gain + n_eff noise^2)``, brightest first.

Speed (the same results, ~1e-13 px): the threshold map is OpenCV's INTER_LINEAR resize of the
tiles between the outer tile centres (the same mapping as the stencil) with only the extrapolated
border strips recomputed; component statistics come from the set pixels; the Gauss–Newton state
is carried for the stars still iterating only, both window sizes share one loop (a few leftover
small windows join the large ones, zero-weight padded); megabyte work arrays are kept per thread
from frame to frame.
"""

from __future__ import annotations

import functools
import math
import threading
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.special import erf

__all__ = ["Detections", "detect", "estimate_background"]

_SQRT2 = np.sqrt(2.0)
_INV_SQRT2PI = 1.0 / np.sqrt(2.0 * np.pi)
_DTYPES = (np.uint8, np.uint16, np.int16, np.int32, np.float32, np.float64)


@dataclass(frozen=True, eq=False)
class Detections:
    """Detected stars, brightest first.

    Attributes:
        xy: centroids (N, 2) in pixels (x = column, y = row).
        flux: background-subtracted flux in ADU (N,).
        snr: signal-to-noise ratio (N,).
        sigma_px: fitted Gaussian sigma (point sources) or RMS length / sqrt(12) proxy (streaks).
        streak: True where the centroid is a streak's mean position.
        saturated: True where the star has saturated pixels (they are left out of the fit).
        background: median background (ADU); noise: background noise sigma (ADU).
        n_rejected: candidates rejected as hot pixels or cosmic rays.
    """

    xy: np.ndarray
    flux: np.ndarray
    snr: np.ndarray
    sigma_px: np.ndarray
    streak: np.ndarray
    saturated: np.ndarray
    background: float
    noise: float
    n_rejected: int = 0

    def __len__(self) -> int:
        return len(self.xy)


def _check_image(image: np.ndarray) -> np.ndarray:
    if not isinstance(image, np.ndarray):
        raise ValueError(f"image must be a numpy array, got {type(image)!r}")
    if image.dtype.type not in _DTYPES:
        raise ValueError(f"image dtype must be one of uint8, uint16, int16, int32, float32, float64; got {image.dtype}")
    if image.ndim != 2 or min(image.shape) < 16:
        raise ValueError(f"image must be 2-D with both sides >= 16 px, got shape {image.shape}")
    if image.dtype.kind == "f" and not np.all(np.isfinite(image)):
        raise ValueError("image must be finite (no NaN or inf)")
    return image


def estimate_background(image: np.ndarray, tile_px: int = 64) -> tuple[np.ndarray, float, float]:
    """Coarse background map (tiles), its median and the noise sigma, all in ADU.

    The map is read between tile centres bilinearly and *extrapolated* linearly beyond the outer
    centres, so a steep glare gradient at the image edge (Earth limb or Sun just outside the
    field) is followed instead of flattened into a band of false detections.
    """
    step = 8 if min(image.shape) >= 512 else (4 if min(image.shape) >= 128 else 1)
    sub = image[::step, ::step].astype(np.float32)
    t = max(tile_px // step, 4)
    th, tw = sub.shape[0] // t, sub.shape[1] // t
    if th == 0 or tw == 0:
        th, tw, t = 1, 1, min(sub.shape)
    tiles = np.sort(sub[: th * t, : tw * t].reshape(th, t, tw, t).swapaxes(1, 2).reshape(th, tw, t * t), axis=2)
    k = t * t // 2  # medians from sorted tiles (NumPy's vectorised sort beats its partition here)
    bg = tiles[:, :, k] if t * t % 2 else 0.5 * (tiles[:, :, k - 1] + tiles[:, :, k])
    resid = tiles - bg[:, :, None]
    dev = np.sort(np.abs(resid).ravel())
    noise = 1.4826 * float(0.5 * (dev[(dev.size - 1) // 2] + dev[dev.size // 2]))
    if noise <= 0.0:  # quantised, very quiet images: fall back to the standard deviation of the core
        core = resid[np.abs(resid) < 3.0 * max(np.std(resid), 1e-3)]
        noise = float(np.std(core)) if core.size else 0.0
    bs = np.sort(bg, axis=None)  # the median of the tiles (as np.median, without its overhead)
    med = bs[bs.size // 2] if bs.size % 2 else 0.5 * (bs[bs.size // 2 - 1] + bs[bs.size // 2])
    return bg, float(med), max(noise, 0.3)


def _stencil(n_tiles: int, n_px: int, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Indices and weights (..., 3) reading a tile grid stretched over ``n_px`` pixels at ``v``.

    Tile centres sit at the centres of their pixel spans (as cv2.INTER_LINEAR). Between centres
    the reading is linear; beyond the outer centres it is the quadratic through the three outer
    centres, which follows the curvature of a glare profile at the image edge.
    """
    t = (np.asarray(v, float) + 0.5) * (n_tiles / n_px) - 0.5
    shape = np.shape(t) + (3,)
    idx = np.zeros(shape, dtype=np.int64)
    wts = np.zeros(shape)
    if n_tiles == 1:
        wts[..., 0] = 1.0
        return idx, wts
    i0 = np.clip(np.floor(t).astype(np.int64), 0, n_tiles - 2)
    f = t - i0
    idx[..., 0], idx[..., 1], idx[..., 2] = i0, i0 + 1, i0 + 1
    wts[..., 0], wts[..., 1] = 1.0 - f, f
    if n_tiles >= 3:
        for outside, base, u in ((t < 0, 0, t), (t > n_tiles - 1, n_tiles - 3, t - (n_tiles - 3))):
            if np.any(outside):  # Lagrange weights on centres base, base+1, base+2 at offset u
                uu = u[outside]
                idx[outside] = base + np.arange(3)
                wts[outside] = np.stack([(uu - 1) * (uu - 2) / 2, -uu * (uu - 2), uu * (uu - 1) / 2], axis=-1)
    return idx, wts


@functools.lru_cache(maxsize=32)
def _axis_weights(n_tiles: int, n_px: int, b: int = 1, n_out: int | None = None) -> np.ndarray:
    """Dense (n_out, n_tiles) :func:`_stencil` weights at the centres of the ``b``-px bins of an
    axis of ``n_px`` pixels (every pixel for ``b = 1``); the same for every frame of a camera,
    so cached (read-only)."""
    n_out = n_px // b if n_out is None else n_out
    idx, wts = _stencil(n_tiles, n_px, np.arange(n_out) * b + (b - 1) / 2.0)
    dense = np.zeros((n_out, n_tiles))
    np.add.at(dense, (np.repeat(np.arange(n_out), 3), idx.ravel()), wts.ravel())
    dense.flags.writeable = False
    return dense


def _interp_tiles(bg_tiles: np.ndarray, shape: tuple[int, int], x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The smooth background map (tiles stretched over ``shape``) at pixels (x, y) (broadcastable)."""
    ix, wx = _stencil(bg_tiles.shape[1], shape[1], x)
    iy, wy = _stencil(bg_tiles.shape[0], shape[0], y)
    out = np.zeros(np.broadcast_shapes(np.shape(x), np.shape(y)))
    taps_y = 3 if np.any(wy[..., 2]) else 2   # the third tap is used only beyond the outer centres
    taps_x = 3 if np.any(wx[..., 2]) else 2
    for a in range(taps_y):
        for c in range(taps_x):
            out += wy[..., a] * wx[..., c] * bg_tiles[iy[..., a], ix[..., c]]
    return out


def _tile_map(bg_tiles: np.ndarray, shape: tuple[int, int], b: int, out_shape: tuple[int, int],
              out: np.ndarray | None = None) -> np.ndarray:
    """The smooth background map (same stencil as :func:`_interp_tiles`) on the binned pixel grid,
    float32, C order.

    Between the outer tile centres the stencil is OpenCV's INTER_LINEAR mapping
    (``src = (dst + 0.5) n / N - 0.5``) whenever the bins tile the image exactly, so
    ``cv2.resize`` builds the map there; only the strips beyond the outer centres (the
    extrapolated edges) are recomputed, as small products ``Wy @ tiles @ Wx.T`` of the per-axis
    weights. (The whole map as one such product is pathologically slow on some OpenBLAS builds,
    and so is left to the separable gather when the bins overhang the image.) ``out``: a float32
    array of ``out_shape`` to write into (the fast path only).
    """
    (nty, ntx), (hb, wb) = bg_tiles.shape, out_shape
    tiles = bg_tiles.astype(np.float32)
    if hb * b != shape[0] or wb * b != shape[1]:  # rows first (a small product), three gathered columns
        iy, wy = _stencil(nty, shape[0], np.arange(hb) * b + (b - 1) / 2.0)
        ix, wx = _stencil(ntx, shape[1], np.arange(wb) * b + (b - 1) / 2.0)
        rows = (tiles[iy[:, 0]] * wy[:, :1] + tiles[iy[:, 1]] * wy[:, 1:2] + tiles[iy[:, 2]] * wy[:, 2:3])
        rows = rows.astype(np.float32)
        wx = wx.astype(np.float32)
        out = rows[:, ix[:, 0]] * wx[:, 0]
        out += rows[:, ix[:, 1]] * wx[:, 1]
        out += rows[:, ix[:, 2]] * wx[:, 2]
        return np.ascontiguousarray(out)
    out = cv2.resize(tiles, (wb, hb), dst=out, interpolation=cv2.INTER_LINEAR)
    wy, wx = _axis_weights(nty, shape[0], b, hb), _axis_weights(ntx, shape[1], b, wb)
    (y_lo, y_hi), (x_lo, x_hi) = _inner_span(nty, hb), _inner_span(ntx, wb)
    rows = wy @ bg_tiles.astype(float)  # (hb, ntx)
    for cols in (slice(0, x_lo), slice(x_hi, wb)):
        if cols.stop > cols.start:
            out[:, cols] = rows @ wx[cols].T
    for rr in (slice(0, y_lo), slice(y_hi, hb)):
        if rr.stop > rr.start:
            out[rr] = rows[rr] @ wx.T
    return out


@functools.lru_cache(maxsize=32)
def _inner_span(n_tiles: int, n_out: int) -> tuple[int, int]:
    """[lo, hi): the indices of an ``n_out``-px axis resized from ``n_tiles`` between the outer
    tile centres (beyond them :func:`_stencil` extrapolates where INTER_LINEAR clamps)."""
    if n_tiles == 1:
        return 0, n_out
    t = (np.arange(n_out) + 0.5) * (n_tiles / n_out) - 0.5
    inside = np.flatnonzero((t >= 0) & (t <= n_tiles - 1))
    return (int(inside[0]), int(inside[-1]) + 1) if inside.size else (0, 0)


def detect(
    image: np.ndarray,
    *,
    threshold_sigma: float = 5.0,
    min_pixels: int = 1,
    max_stars: int = 100,
    bin_factor: int = 2,
    psf_sigma_px: float | None = None,
    gain_e_per_adu: float = 1.0,
    max_peak_fraction: float = 0.6,
    min_sigma_px: float = 0.35,
    max_sigma_px: float = 3.0,
    streak_min_px: float = 6.0,
    saturation_adu: float | None = None,
    iterations: int = 8,
) -> Detections:
    """Stars in ``image`` (2-D, uint8/uint16/int/float), brightest first.

    Args:
        threshold_sigma: detection threshold over the background, in binned-noise sigmas.
        min_pixels: smallest component (binned pixels) kept.
        max_stars: at most this many detections are returned (the brightest).
        bin_factor: candidate search on an image binned by 1, 2 or 4.
        psf_sigma_px: fix the PSF sigma in the fit (``None`` fits it per star).
        gain_e_per_adu: for the shot-noise weights and SNR (1.0 if unknown).
        max_peak_fraction: reject candidates whose peak pixel holds more of the 3x3 flux.
        min_sigma_px: reject fits narrower than this (cosmic rays, hot pixel pairs).
        max_sigma_px: reject fits wider than this (clouds, glow, blends); raise it for defocused optics.
        streak_min_px: components whose intensity-weighted length (sqrt(12 x the difference of the
            second-moment eigenvalues)) exceeds this (full-resolution px) are streaks.
        saturation_adu: pixels at or above are left out of fits; ``None``: the image maximum if
            at least two pixels share it.
        iterations: at most this many Gauss–Newton iterations per star (1 to 100); Gaussian PSFs
            converge in 3-5, the cap stops blends sliding along flat likelihood valleys.
    """
    img = _check_image(image)
    _check_options(threshold_sigma, min_pixels, max_stars, bin_factor, psf_sigma_px, gain_e_per_adu,
                   max_peak_fraction, min_sigma_px, streak_min_px, iterations)
    if not (np.isfinite(max_sigma_px) and min_sigma_px < max_sigma_px <= 20.0):
        raise ValueError(f"max_sigma_px must be in (min_sigma_px, 20], got {max_sigma_px}")
    h, w = img.shape
    bg_tiles, bg_med, noise = estimate_background(img)
    flat = float(bg_tiles.max() - bg_tiles.min()) < 0.25 * noise
    b = bin_factor
    hb, wb = h // b, w // b
    base = img if img.dtype in (np.uint8, np.uint16) else img.astype(np.float32)
    binned = base[: hb * b, : wb * b]
    if b > 1:
        binned = cv2.resize(binned, (wb, hb), dst=_scratch("binned", (hb, wb), binned.dtype),
                            interpolation=cv2.INTER_AREA)
    thr = threshold_sigma * noise / b
    if flat:
        mask = np.greater(binned, bg_med + thr, out=_scratch("mask", (hb, wb), bool))
        bg_tiles = None
    else:  # the smooth map at the binned resolution only (the full-resolution one is never built)
        level = _tile_map(bg_tiles + np.float32(thr), (h, w), b, (hb, wb),
                          out=_scratch("level", (hb, wb), np.float32))  # the weights sum to 1
        mask = np.greater(binned, level, out=_scratch("mask", (hb, wb), bool))
    n_on = cv2.countNonZero(mask.view(np.uint8))
    if n_on == 0:
        return _no_detections(bg_med, noise, 0)
    labels, stats, cents = _components(mask.view(np.uint8), n_on)
    keep = stats[:, cv2.CC_STAT_AREA] >= min_pixels
    label_ids = np.flatnonzero(keep) + 1
    stats, cents = stats[keep], cents[keep]
    if len(stats) == 0:
        return _no_detections(bg_med, noise, 0)
    cand = _Candidates(img, bg_tiles, bg_med, noise, stats, cents, label_ids, b, streak_min_px, labels, max_sigma_px)
    if saturation_adu is None:
        saturation_adu = _auto_saturation(img, cand.peak_val, cand.box)
    cand.reject_sharp(max_peak_fraction)
    points = _fit_brightest(cand, max_stars, psf_sigma_px, gain_e_per_adu, saturation_adu, iterations,
                            min_sigma_px, max_sigma_px)
    streaks = _streak_centroids(cand, gain_e_per_adu)
    rows = [r for r in (points, streaks) if r is not None]
    if not rows:
        return _no_detections(bg_med, noise, cand.n_rejected)
    xy, flux, snr, sig, streak, sat, n_bad = (np.concatenate([r[i] for r in rows]) if i < 6 else
                                               sum(r[6] for r in rows) for i in range(7))
    order = np.argsort(-flux, kind="stable")
    order = order[_unique_positions(xy[order])][:max_stars]
    return Detections(xy[order], flux[order], snr[order], sig[order], streak[order].astype(bool),
                      sat[order].astype(bool), bg_med, noise, cand.n_rejected + int(n_bad))


def _no_detections(background: float, noise: float, n_rejected: int) -> Detections:
    return Detections(np.zeros((0, 2)), np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0, bool),
                      np.zeros(0, bool), background, noise, n_rejected)


def _components(mask: np.ndarray, n_on: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """8-connected components of a uint8 mask with ``n_on`` set pixels: labels, and per label
    1, 2, ... the ``connectedComponentsWithStats`` statistics (K, 5) and centroids (K, 2).

    OpenCV labels the image (the same labels as ``connectedComponentsWithStats``); the
    statistics come from the set pixels only (``findNonZero``), which on a sparse star mask is
    several times cheaper than OpenCV's pass over every pixel.
    """
    ltype = cv2.CV_16U if n_on < 65000 else cv2.CV_32S
    labels = _scratch("labels", mask.shape, np.uint16 if ltype == cv2.CV_16U else np.int32)
    n_lab, labels = cv2.connectedComponents(mask, labels, 8, ltype)
    xy = cv2.findNonZero(mask).reshape(-1, 2)  # row-major order
    x, y = xy[:, 0], xy[:, 1]
    lab = labels[y, x]
    area = np.bincount(lab, minlength=n_lab)[1:]  # every label 1..n-1 has pixels
    cents = np.column_stack([np.bincount(lab, x, n_lab)[1:], np.bincount(lab, y, n_lab)[1:]])
    cents /= area[:, None]
    order = np.argsort(lab, kind="stable")
    x, y = x[order], y[order]
    starts = np.concatenate(([0], np.cumsum(area[:-1])))
    left, top = np.minimum.reduceat(x, starts), np.minimum.reduceat(y, starts)
    width = np.maximum.reduceat(x, starts) - left + 1
    height = np.maximum.reduceat(y, starts) - top + 1
    stats = np.empty((n_lab - 1, 5), np.int32)
    stats[:, cv2.CC_STAT_LEFT], stats[:, cv2.CC_STAT_TOP] = left, top
    stats[:, cv2.CC_STAT_WIDTH], stats[:, cv2.CC_STAT_HEIGHT], stats[:, cv2.CC_STAT_AREA] = width, height, area
    return labels, stats, cents


_SCRATCH = threading.local()


def _scratch(name: str, shape: tuple[int, ...], dtype) -> np.ndarray:
    """A per-thread work array kept from frame to frame (contents undefined): a fresh
    megabyte-sized array per frame costs its page faults every frame."""
    bufs = getattr(_SCRATCH, "bufs", None)
    if bufs is None:
        bufs = _SCRATCH.bufs = {}
    key = (name, shape, np.dtype(dtype).str)
    buf = bufs.get(key)
    if buf is None:
        if len(bufs) >= 16:  # many image sizes in one thread: start over
            bufs.clear()
        buf = bufs[key] = np.empty(shape, dtype)
    return buf


def _unique_positions(xy: np.ndarray, min_separation_px: float = 1.0) -> np.ndarray:
    """Mask keeping each detection (brightest first) unless a brighter one lies within
    ``min_separation_px``: two fits that converged on the same star are one star."""
    keep = np.ones(len(xy), dtype=bool)
    if len(xy) < 2:
        return keep
    x, y = xy[:, 0], xy[:, 1]
    close = np.square(x[:, None] - x) + np.square(y[:, None] - y) < min_separation_px ** 2
    for j in np.flatnonzero(np.count_nonzero(close, axis=0) > 1):  # near another detection
        if np.any(close[:j, j] & keep[:j]):  # ... that is brighter and kept
            keep[j] = False
    return keep


def _auto_saturation(img: np.ndarray, peaks: np.ndarray, boxes: np.ndarray | None = None) -> float:
    """The image maximum if it looks like a clipping level (an ADC full scale shared by >= 2 pixels).

    Every pixel at the image maximum is above the detection threshold, so the maximum is the
    largest candidate peak (``peaks``); when that is a full scale, the candidates' boxes
    (``boxes``, x0 y0 x1 y1, one per peak) are searched one at a time for two such pixels first, the
    whole image only if none holds two.
    """
    if img.dtype.kind not in "ui" or peaks.size == 0:
        return np.inf
    vmax = int(peaks.max())
    full_scales = [(1 << bits) - 1 for bits in (8, 10, 12, 14, 16)]
    if vmax not in full_scales and vmax < 0.99 * np.iinfo(img.dtype).max:
        return np.inf
    if boxes is not None:  # a saturated star usually clips >= 2 pixels of its own component's box
        for x0, y0, x1, y1 in boxes[peaks == vmax]:
            if np.count_nonzero(img[y0:y1, x0:x1] == vmax) >= 2:
                return float(vmax)
    return float(vmax) if np.count_nonzero(img == vmax) >= 2 else np.inf


def _check_options(threshold_sigma, min_pixels, max_stars, bin_factor, psf_sigma_px, gain,
                   max_peak_fraction, min_sigma_px, streak_min_px, iterations) -> None:
    checks = [
        ("threshold_sigma", threshold_sigma, 1.0, 1000.0),
        ("min_pixels", min_pixels, 1, 10000),
        ("max_stars", max_stars, 1, 100000),
        ("gain_e_per_adu", gain, 1e-3, 1e4),
        ("max_peak_fraction", max_peak_fraction, 0.1, 1.0),
        ("min_sigma_px", min_sigma_px, 0.0, 10.0),
        ("streak_min_px", streak_min_px, 2.0, 10000.0),
        ("iterations", iterations, 1, 100),
    ]
    if psf_sigma_px is not None:
        checks.append(("psf_sigma_px", psf_sigma_px, 0.3, 20.0))
    for name, v, lo, hi in checks:
        if not (math.isfinite(v) and lo <= v <= hi):
            raise ValueError(f"{name} must be in [{lo}, {hi}], got {v}")
    if bin_factor not in (1, 2, 4):
        raise ValueError(f"bin_factor must be 1, 2 or 4, got {bin_factor}")


class _Candidates:
    """Connected components mapped back to full resolution."""

    def __init__(self, img, bg_tiles, bg_med, noise, stats, cents, label_ids, b, streak_min_px, labels,
                 max_sigma_px) -> None:
        self.img, self.bg_tiles, self.bg_med, self.noise = img, bg_tiles, bg_med, noise
        self.labels, self.b = labels, b
        h, w = img.shape
        if bg_tiles is not None:  # the map is Wy @ tiles @ Wx.T with per-axis weights for every pixel
            self._wy = _axis_weights(bg_tiles.shape[0], h)
            self._wx = _axis_weights(bg_tiles.shape[1], w)
            self._tiles = bg_tiles.astype(float)
        x0 = stats[:, cv2.CC_STAT_LEFT] * b
        y0 = stats[:, cv2.CC_STAT_TOP] * b
        x1 = np.minimum(x0 + stats[:, cv2.CC_STAT_WIDTH] * b, w)
        y1 = np.minimum(y0 + stats[:, cv2.CC_STAT_HEIGHT] * b, h)
        self.box = np.stack([x0, y0, x1, y1], axis=1)
        self.label_ids = label_ids
        self.is_streak = np.zeros(len(stats), bool)
        self.major = np.zeros(len(stats))  # RMS extent along the major axis (large components only)
        extended = np.zeros(len(stats), bool)
        big = np.flatnonzero(np.maximum(x1 - x0, y1 - y0) > max(streak_min_px, 6))
        for i in big:  # streak length from the intensity-weighted second moments of the component
            ya, yb, xa, xb = max(y0[i] - 3, 0), min(y1[i] + 3, h), max(x0[i] - 3, 0), min(x1[i] + 3, w)
            sub = np.maximum(img[ya:yb, xa:xb] - self.bg_window(xa, ya, xb, yb), 0.0)
            mom = cv2.moments(sub)
            tot = mom["m00"]
            if tot <= 0:
                continue
            # eigenvalues of the covariance [[cxx, cxy], [cxy, cyy]]; the smaller as det / larger
            cxx, cyy, cxy = mom["mu20"] / tot, mom["mu02"] / tot, mom["mu11"] / tot
            lam1 = 0.5 * (cxx + cyy) + math.hypot(0.5 * (cxx - cyy), cxy)
            lam0 = (cxx * cyy - cxy * cxy) / lam1 if lam1 > 0 else 0.0
            width = math.sqrt(max(lam0, 0.0))
            self.major[i] = math.sqrt(max(lam1, 0.0))
            self.is_streak[i] = math.sqrt(12.0 * max(lam1 - lam0, 0.0)) > streak_min_px and width <= 1.75
            extended[i] = width > max_sigma_px  # glow, not a trail
        # full-resolution peak: the brightest pixel within b + 1 px of the component's centroid
        r = b + 1
        n = 2 * r + 1
        cx = _clamp(np.rint((cents[:, 0] + 0.5) * b - 0.5).astype(np.int64) - r, 0, w - n)
        cy = _clamp(np.rint((cents[:, 1] + 0.5) * b - 0.5).astype(np.int64) - r, 0, h - n)
        win = _gather(img, cy, cx, n)
        k = np.argmax(win.reshape(len(cx), -1), axis=1)
        self.peak = np.stack([cx + k % n, cy + k // n], axis=1)
        self.peak_val = win.reshape(len(cx), -1)[np.arange(len(cx)), k].astype(float)
        self.flux3 = self.peak_val.copy()
        self.n_rejected = int(np.count_nonzero(extended))
        if self.n_rejected:
            self._keep(~extended)

    def bg_at(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Background (ADU) at full-resolution pixels (x, y) (1-D integer arrays, on the image)."""
        if self.bg_tiles is None:
            return np.full(np.shape(x), self.bg_med, dtype=float)
        return ((self._wy[y] @ self._tiles) * self._wx[x]).sum(axis=1)

    def bg_window(self, xa: int, ya: int, xb: int, yb: int) -> np.ndarray | float:
        """Background over the full-resolution window [ya:yb, xa:xb] (a scalar on flat frames)."""
        if self.bg_tiles is None:
            return self.bg_med
        return self._wy[ya:yb] @ self._tiles @ self._wx[xa:xb].T

    def _keep(self, keep: np.ndarray) -> None:
        for name in ("box", "is_streak", "major", "peak", "peak_val", "flux3", "label_ids"):
            setattr(self, name, getattr(self, name)[keep])

    def reject_sharp(self, max_peak_fraction: float) -> None:
        """Drop single-pixel events: the peak holds most of the 3x3 flux (a PSF cannot)."""
        h, w = self.img.shape
        px = _clamp(self.peak[:, 0], 1, w - 2)
        py = _clamp(self.peak[:, 1], 1, h - 2)
        bg = self.bg_at(px, py)
        s3 = _gather(self.img, py - 1, px - 1, 3)
        s3 = s3.reshape(len(px), 9).sum(axis=1, dtype=float) - 9.0 * bg
        peak = self.peak_val - bg
        sharp = (peak > max_peak_fraction * np.maximum(s3, 1e-9)) & ~self.is_streak
        self.flux3 = s3
        self.n_rejected += int(np.count_nonzero(sharp))
        self._keep(~sharp)


def _clamp(a: np.ndarray, lo, hi) -> np.ndarray:
    """``np.clip(a, lo, hi)`` for lo <= hi, without its per-call overhead."""
    return np.minimum(np.maximum(a, lo), hi)


def _windows(cand: _Candidates, idx: np.ndarray, r: int):
    """Stacked (M, n, n) windows centred on the peaks (shifted to stay on the image)."""
    h, w = cand.img.shape
    n = 2 * r + 1
    x0 = _clamp(cand.peak[idx, 0] - r, 0, w - n)
    y0 = _clamp(cand.peak[idx, 1] - r, 0, h - n)
    return _gather(cand.img, y0, x0, n).astype(float), x0, y0


def _gather(img: np.ndarray, y0: np.ndarray, x0: np.ndarray, n: int) -> np.ndarray:
    """Stacked (M, n, n) windows img[y0:y0 + n, x0:x0 + n] (origins on the image), by one flat take."""
    if not img.flags.c_contiguous:
        off = np.arange(n)
        return img[y0[:, None, None] + off[None, :, None], x0[:, None, None] + off[None, None, :]]
    w = img.shape[1]
    return img.ravel().take((y0 * w + x0)[:, None, None] + _window_offsets(n, w))


@functools.lru_cache(maxsize=32)
def _window_offsets(n: int, w: int) -> np.ndarray:
    """Flat offsets (n, n) of an n x n window in a C-order image ``w`` pixels wide (read-only)."""
    off = np.arange(n)[:, None] * w + np.arange(n)[None, :]
    off.flags.writeable = False
    return off


def _fit_brightest(cand, max_stars, psf_sigma, gain, sat_adu, iterations, min_sigma_px, max_sigma_px):
    """Fit point candidates in batches, brightest 3x3 flux first, until ``max_stars`` are accepted.

    Only the brightest ``max_stars`` are returned, so fainter candidates are fitted only when
    rejections leave the first batch short; the batch keeps a margin (a quarter, >= 10) for the
    difference between the 3x3 flux order and the fitted flux order.
    """
    idx = np.flatnonzero(~cand.is_streak)
    if idx.size == 0:
        return None
    idx = idx[np.argsort(-cand.flux3[idx], kind="stable")]
    bg0 = cand.bg_at(cand.peak[idx, 0], cand.peak[idx, 1])
    s_est = _psf_sigma_estimate(cand, idx[: max_stars + 20], bg0[: max_stars + 20], sat_adu) \
        if psf_sigma is None else psf_sigma
    # windows of +-3.5 sigma; components more than 1.5x wider than the PSF (blends, short or broad
    # trails) get windows of +-3.5 times their RMS major-axis extent, fitted as a second group
    r0 = int(np.clip(np.ceil(3.5 * s_est + 0.5), 3, 10))
    major = cand.major[idx]
    r_own = np.where(major > 1.5 * s_est, _clamp(np.ceil(3.5 * major + 0.5), r0, 10), r0).astype(int)
    batch = max_stars + max(10, max_stars // 4)
    rows, n_ok, start = [], 0, 0
    while start < idx.size and n_ok < max_stars:
        sl = np.arange(start, min(start + batch, idx.size))
        wide = r_own[sl] > r0
        groups = [_fit_start(cand, idx[group], bg0[group], s_est, r, sat_adu)
                  for group, r in ((sl[~wide], r0), (sl[wide], int(r_own[sl].max()))) if group.size]
        fitted = _gauss_newton([(g[0], g[3], g[4]) for g in groups], cand.noise, gain, psf_sigma is None, iterations)
        row = _fit_finish(cand, [g[0].shape[1] for g in groups], [g[1] for g in groups], [g[2] for g in groups],
                          fitted, [g[4] for g in groups], gain, min_sigma_px, max_sigma_px)
        rows.append(row)
        n_ok += len(row[0])
        start += batch
    return tuple(np.concatenate([r[i] for r in rows]) for i in range(6)) + (sum(r[6] for r in rows),)


def _psf_sigma_estimate(cand, idx, bg, sat_adu) -> float:
    """The PSF sigma from the brightest unsaturated candidates: Gaussian (log-parabola) curvature
    through the peak along each axis, from the pixels +-1 away, or +-2 away where the PSF is broad
    (variance > 1 px^2: the +-1 contrast is then too small for the noise), corrected for the
    pixel width (var + 1/12); the median over the candidates."""
    img = cand.img
    h, w = img.shape
    px = _clamp(cand.peak[idx, 0], 2, w - 3)
    py = _clamp(cand.peak[idx, 1], 2, h - 3)
    # the cross through the peak: centre, x -1 +1 -2 +2, y -1 +1 -2 +2 (one gather)
    v = img.ravel().take((py * w + px)[:, None] + (_CROSS_DY * w + _CROSS_DX)) - bg[:, None] \
        if img.flags.c_contiguous else img[py[:, None] + _CROSS_DY, px[:, None] + _CROSS_DX] - bg[:, None]
    c = v[:, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        lv = np.log(np.maximum(v, 1e-30))
        curv = 2.0 * lv[:, :1] - (lv[:, 1::2] + lv[:, 2::2])  # (M, 4): x1, x2, y1, y2
        var1 = 0.5 * (1.0 / curv[:, 0] + 1.0 / curv[:, 2])
        var2 = 2.0 * (1.0 / curv[:, 1] + 1.0 / curv[:, 3])
    pos = v > 0
    unsat = img[py, px] < sat_adu
    ok1 = pos[:, _CROSS_INNER].all(axis=1) & unsat & np.isfinite(var1) & (var1 > 0)
    ok2 = pos.all(axis=1) & unsat & np.isfinite(var2) & (var2 > 0)
    broad = ~(ok1 & (var1 <= 1.0))  # failed or broad: the +-2 stencil where it works
    var = np.where(broad & ok2, var2, np.where(ok1, var1, np.nan))
    good = np.isfinite(var)
    bright = good & (c > 20.0 * cand.noise)
    if np.count_nonzero(bright) >= 3:
        good = bright
    if not np.any(good):
        return 1.0
    vs = np.sort(var[good])
    median = 0.5 * (vs[(vs.size - 1) // 2] + vs[vs.size // 2])
    return min(max(math.sqrt(max(median - 1.0 / 12.0, 0.0)), 0.4), 8.0)


_CROSS_DX = np.array([0, -1, 1, -2, 2, 0, 0, 0, 0])
_CROSS_DY = np.array([0, 0, 0, 0, 0, -1, 1, -2, 2])
_CROSS_INNER = np.array([0, 1, 2, 5, 6])  # the centre and the +-1 pixels


def _fit_start(cand, idx, bg0, s_est, r, sat_adu):
    """Windows (M, n, n), their origins, start parameters (M, 5: x, y, flux, background, sigma;
    window coordinates) and saturated-pixel masks for the candidates ``idx``."""
    win, x0, y0 = _windows(cand, idx, r)
    sat = win >= sat_adu
    # start: the intensity-weighted centre of the 3x3 pixels around the peak
    px, py = cand.peak[idx, 0] - x0, cand.peak[idx, 1] - y0
    m = len(idx)
    off = np.arange(-1, 2)
    yy = _clamp(py[:, None] + off, 0, 2 * r)
    xx = _clamp(px[:, None] + off, 0, 2 * r)
    s3 = np.maximum(win[np.arange(m)[:, None, None], yy[:, :, None], xx[:, None, :]] - bg0[:, None, None], 0.0)
    t3 = s3.sum(axis=(1, 2)) + 1e-9
    mx = (s3.sum(axis=1) * xx).sum(axis=1) / t3
    my = (s3.sum(axis=2) * yy).sum(axis=1) / t3
    p = np.empty((m, 5))
    p[:, 0], p[:, 1], p[:, 3], p[:, 4] = mx, my, bg0, s_est
    np.maximum((win - bg0[:, None, None]).sum(axis=(1, 2)), 1.0, out=p[:, 2])
    return win, x0, y0, p, sat


def _fit_finish(cand, ns, x0s, y0s, ps, sats, gain, min_sigma_px, max_sigma_px):
    """Accepted fits (in the window, width within limits) as detection rows, and the rejected
    count, for the window groups (window sizes ``ns``, origins, fitted parameters, saturation
    masks) together."""
    n = np.concatenate([np.full(len(p), k) for k, p in zip(ns, ps, strict=True)]) if len(ps) > 1 else ns[0]
    p = np.concatenate(ps) if len(ps) > 1 else ps[0]
    x0 = np.concatenate(x0s) if len(ps) > 1 else x0s[0]
    y0 = np.concatenate(y0s) if len(ps) > 1 else y0s[0]
    sat = np.concatenate([s.any(axis=(1, 2)) for s in sats]) if len(ps) > 1 else sats[0].any(axis=(1, 2))
    xy = np.column_stack([x0 + p[:, 0], y0 + p[:, 1]])
    flux, sig = p[:, 2], p[:, 4]
    ok = (np.isfinite(xy).all(axis=1) & (flux > 0) & (sig >= min_sigma_px) & (sig <= max_sigma_px)
          & (p[:, 0] > -0.5) & (p[:, 0] < n - 0.5) & (p[:, 1] > -0.5) & (p[:, 1] < n - 0.5))
    n_eff = 4.0 * np.pi * sig ** 2
    snr = flux / np.sqrt(np.maximum(flux, 0.0) / gain + n_eff * cand.noise ** 2)
    return (xy[ok], flux[ok], snr[ok], sig[ok], np.zeros(ok.sum(), bool), sat[ok], int(np.count_nonzero(~ok)))


# Jacobian planes are outer products of a y (row) and an x (column) profile. Profiles per axis,
# as indices into the differenced base of :func:`_model`: 0 erf(v), 1 exp(-v^2), 2 v exp(-v^2),
# 3 ones (v = (pixel edge - centre) / (sqrt(2) sigma)). Planes: x0, y0, flux, background, then
# (sigma fitted) the y and x halves of the sigma column. The constant factors of the profiles
# (e = d erf / 2, de/dcentre = -d exp / (sqrt(2 pi) sigma), de/dsigma = -d (v exp) / (sqrt(pi) sigma))
# and the flux are folded into one factor per plane: flux / sigma * _PLANE_A + _PLANE_C.
_ROW_PROFILE = np.array([0, 1, 0, 3, 2, 0])
_COL_PROFILE = np.array([1, 0, 0, 3, 0, 2])
_PLANE_A = np.array([-0.5 * _INV_SQRT2PI, -0.5 * _INV_SQRT2PI, 0.0, 0.0, -0.5 / np.sqrt(np.pi), -0.5 / np.sqrt(np.pi)])
_PLANE_C = np.array([0.0, 0.0, 0.25, 1.0, 0.0, 0.0])


def _model_base(m: int, n: int) -> np.ndarray:
    """Work array (M, 2 axes, 4, n + 1) for :func:`_model`. Its last plane holds the pixel-edge
    index, whose differences are the background plane's ones."""
    base = np.zeros((m, 2, 4, n + 1))
    base[:, :, 3] = np.arange(n + 1)
    return base


def _model(p: np.ndarray, n: int, fit_sigma: bool, base: np.ndarray | None = None
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixel-integrated Gaussian model (M, n*n), its unit-flux profile (M, n*n) and Jacobian
    (M, P, n*n), P = 5 (or 4, sigma fixed), for parameters ``p`` (M, 5: x, y, flux, background,
    sigma; pixel (i, j) spans [j - 0.5, j + 0.5] x [i - 0.5, i + 0.5]); ``base``
    (:func:`_model_base`) is reused scratch.

    Both axes in one pass: the antiderivatives (erf, Gaussian, v x Gaussian) at the pixel edges
    are differenced in one operation, and every Jacobian column is an outer product of per-axis
    profiles (the sigma column a sum of two), so one gather per axis and one broadcast product
    build them all.
    """
    m = len(p)
    if base is None:
        base = _model_base(m, n)
    k = (1.0 / _SQRT2) / p[:, 4]
    v = (_edges(n) - p[:, :2, None]) * k[:, None, None]  # (M, 2, n + 1): x then y
    erf(v, out=base[:, :, 0])
    g = base[:, :, 1]
    np.multiply(v, v, out=g)
    np.negative(g, out=g)
    np.exp(g, out=g)
    if fit_sigma:
        np.multiply(v, g, out=base[:, :, 2])
    prof = base[..., 1:] - base[..., :-1]  # (M, 2, 4, n)
    planes = 6 if fit_sigma else 4
    rows = prof[:, 1][:, _ROW_PROFILE[:planes]]
    rows *= ((p[:, 2] / p[:, 4])[:, None] * _PLANE_A[:planes] + _PLANE_C[:planes])[:, :, None]
    cols = prof[:, 0][:, _COL_PROFILE[:planes]]
    if m >= 8:  # the same products; einsum's loop is faster on many stars, broadcasting on few
        jac = np.einsum("mki,mkj->mkij", rows, cols)  # (M, planes, n, n)
    else:
        jac = rows[:, :, :, None] * cols[:, :, None, :]
    psf = jac[:, 2].reshape(m, n * n)
    model = psf * p[:, 2, None]
    model += p[:, 3, None]
    if fit_sigma:
        jac[:, 4] += jac[:, 5]
        return model, psf, jac[:, :5].reshape(m, 5, n * n)
    return model, psf, jac.reshape(m, 4, n * n)


@functools.lru_cache(maxsize=32)
def _edges(n: int) -> np.ndarray:
    """Pixel edges -0.5 .. n - 0.5 (read-only)."""
    e = np.arange(n + 1.0) - 0.5
    e.flags.writeable = False
    return e


class _Pixels:
    """The windows of one size of the stars still iterating (rows ``lo:lo + count`` of the
    joint Gauss–Newton state)."""

    def __init__(self, win: np.ndarray, sat: np.ndarray) -> None:
        m, self.n = win.shape[0], win.shape[1]
        self.count = m
        self.data = win.reshape(m, -1)
        self.unsat = (~sat.reshape(m, -1)).astype(float) if sat.any() else None
        self.base = _model_base(m, self.n)

    def select(self, keep: np.ndarray) -> None:
        self.data, self.base = self.data[keep], self.base[keep]
        if self.unsat is not None:
            self.unsat = self.unsat[keep]
        self.count = len(self.data)

    def padded(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Data and weights mask in windows of ``n >= self.n`` px, padded at the far sides with
        zero-weight pixels (which change none of the fit's sums)."""
        k, n0 = self.count, self.n
        data = np.zeros((k, n, n))
        data[:, :n0, :n0] = self.data.reshape(k, n0, n0)
        unsat = np.zeros((k, n, n))
        unsat[:, :n0, :n0] = 1.0 if self.unsat is None else self.unsat.reshape(k, n0, n0)
        return data.reshape(k, -1), unsat.reshape(k, -1)

    def absorb(self, other: _Pixels) -> None:
        """Append the stars of ``other`` (windows no larger), zero-weight padded."""
        data, unsat = other.padded(self.n)
        self.unsat = np.concatenate([np.ones_like(self.data) if self.unsat is None else self.unsat, unsat])
        self.data = np.concatenate([self.data, data])
        self.base = np.concatenate([self.base, _model_base(other.count, self.n)])
        self.count += other.count


class _State:
    """Per-star Gauss–Newton state of the stars still iterating, all window sizes together."""

    _PER_STAR = ("ids", "group", "trial", "kept", "nll", "hess", "grad", "lam")

    def __init__(self, params: np.ndarray, group: np.ndarray, npar: int) -> None:
        m = len(params)
        self.ids = np.arange(m)             # rows of the joint parameter array
        self.group = group                  # the window group each star came from
        self.trial, self.kept = params.copy(), params.copy()   # next trial point, last kept point
        self.nll = np.full(m, np.inf)
        self.hess = np.zeros((m, npar, npar))
        self.grad = np.zeros((m, npar))
        self.lam = np.full(m, 1e-4)

    def select(self, keep: np.ndarray) -> None:
        for name in self._PER_STAR:
            setattr(self, name, getattr(self, name)[keep])


def _gauss_newton(groups, noise, gain, fit_sigma, iterations):
    """Iteratively reweighted Gauss–Newton with Levenberg–Marquardt damping; saturated pixels get
    zero weight. ``groups``: (windows (M, n, n), start parameters (M, 5), saturated (M, n, n))
    per window size; returns the fitted parameters per group.

    Each trial point is kept only if it lowers the negative log-likelihood
    ``sum(r^2 / v + ln v)`` (v = noise^2 + model / gain); otherwise the damping grows tenfold
    and the step is retried from the last kept point, so noise blobs settle instead of wandering.
    A star stops when each step is below 0.3 of that parameter's standard error (from the
    inverse of the damped normal matrix), or below 1e-5 px in position and 0.5 % in flux and
    sigma (noise-free images); the background is a nuisance parameter. From the 3x3 centre and
    a common sigma estimate that takes 2-4 iterations on Gaussian PSFs; on real, non-Gaussian
    PSFs flux and background trade slowly, which the relative criterion stops. A singular
    normal matrix stops its star's whole group at the last kept points.

    Only the stars still iterating are carried, the steps of all window sizes are taken
    together, and once a group of small windows is down to a few stars it joins the larger
    windows (zero-weight padding), so the slow stars of a frame share one loop of per-iteration
    overhead.
    """
    npar = 5 if fit_sigma else 4
    params = np.concatenate([p for _, p, _ in groups])
    sizes = [len(p) for _, p, _ in groups]
    st = _State(params, np.repeat(np.arange(len(groups)), sizes), npar)
    pixels = [_Pixels(win, sat) for win, _, sat in groups]
    stopped: set[int] = set()
    for _ in range(iterations):
        if len(pixels) == 2:  # join a small leftover to the larger windows (cheap when few)
            small, big = sorted(pixels, key=lambda px: px.n)
            if small.count * big.n * big.n <= 2048:
                if small is pixels[1]:  # keep the state's row order: pixels[0] rows come first
                    big.absorb(small)
                else:
                    small.data, small.unsat = small.padded(big.n)
                    small.base, small.n = _model_base(small.count, big.n), big.n
                    small.absorb(big)
                    big = small
                pixels = [big]
        better = [_gn_evaluate(st, px, lo, hi, noise, gain, fit_sigma, npar)
                  for px, lo, hi in _row_ranges(pixels)]
        better = better[0] if len(better) == 1 else np.concatenate(better)
        if not _gn_step(st, better, params, fit_sigma, npar, stopped, pixels):
            break
    params[st.ids] = st.kept
    return np.split(params, np.cumsum(sizes)[:-1])


def _row_ranges(pixels: list[_Pixels]):
    """(window group, first row, end row) in the state's row order."""
    lo = 0
    for px in pixels:
        yield px, lo, lo + px.count
        lo += px.count


def _gn_evaluate(st: _State, px: _Pixels, lo: int, hi: int, noise: float, gain: float, fit_sigma: bool,
                 npar: int) -> np.ndarray:
    """Model, likelihood and (where it improved) normal equations of rows lo:hi; returns ``better``."""
    diag = slice(None, None, npar + 1)  # the diagonal of a flattened (npar, npar) matrix
    trial = st.trial[lo:hi]
    model, psf, jac = _model(trial, px.n, fit_sigma, px.base)
    var = psf * (trial[:, 2, None] / gain)  # the model above its background, >= 0
    var += noise * noise
    resid = px.data - model
    wts = 1.0 / var if px.unsat is None else px.unsat / var
    wr = wts * resid
    logv = np.log(var)
    if px.unsat is not None:
        logv *= px.unsat
    logv += wr * resid
    nll = logv.sum(axis=1)  # sum(w r^2 + ln v) over the unsaturated pixels
    better = nll <= st.nll[lo:hi]
    if better.all():
        hess = (jac * wts[:, None, :]) @ jac.transpose(0, 2, 1)
        grad = (jac @ wr[:, :, None])[:, :, 0]
        sel = slice(lo, hi)
    else:
        bi = np.flatnonzero(better)
        if not bi.size:
            return better
        jac, nll, trial = jac[bi], nll[bi], trial[bi]
        hess = (jac * wts[bi, None, :]) @ jac.transpose(0, 2, 1)
        grad = (jac @ wr[bi, :, None])[:, :, 0]
        sel = bi + lo
    hd = hess.reshape(-1, npar * npar)[:, diag]  # regularised: 1e-9 of the largest diagonal
    hd += 1e-9 * hd.max(axis=1, keepdims=True)
    st.hess[sel], st.grad[sel], st.nll[sel], st.kept[sel] = hess, grad, nll, trial
    return better


def _gn_step(st: _State, better: np.ndarray, params: np.ndarray, fit_sigma: bool, npar: int,
             stopped: set[int], pixels: list[_Pixels]) -> bool:
    """Damping update, step and stopping test for every star; stars that stop are written to
    ``params`` and leave the state. False when none is left."""
    diag = slice(None, None, npar + 1)
    if better.all():
        st.lam *= 0.3
        np.maximum(st.lam, 1e-7, out=st.lam)
    else:
        st.lam[better] = np.maximum(st.lam[better] * 0.3, 1e-7)
        st.lam[~better] *= 10.0
    damped = st.hess.copy()
    dd = damped.reshape(-1, npar * npar)[:, diag]
    dd += st.lam[:, None] * dd
    while True:
        try:
            cov = np.linalg.inv(damped)
            break
        except np.linalg.LinAlgError:  # stop the groups of the singular stars at their kept points
            for i in range(len(damped)):
                try:
                    np.linalg.inv(damped[i])
                except np.linalg.LinAlgError:
                    stopped.add(int(st.group[i]))
            off = np.isin(st.group, list(stopped))
            params[st.ids[off]] = st.kept[off]
            if not _gn_select(st, ~off, pixels):
                return False
            damped = damped[~off]
    step = (cov @ st.grad[:, :, None])[:, :, 0]
    kept = st.kept
    ast = np.abs(step)
    # converged: 0.3 standard errors, or the absolute / relative floors (background: a nuisance,
    # its relative floor is infinite)
    tiny = step * step <= 0.09 * np.abs(cov.reshape(-1, npar * npar)[:, diag])
    tiny |= ast <= np.fmax(_ABS_TOL[:npar], _REL_TOL[:npar] * np.abs(kept[:, :npar]))
    done = tiny.all(axis=1)
    done |= st.lam > 1e6
    # trust region: at most 1 px in position and 30 % in sigma, the whole step scaled alike
    # (clipping one component would break the joint flux/background/sigma step)
    if fit_sigma:
        ast[:, 4] /= 0.3 * kept[:, 4]
        ast[:, 2:4] = 1.0
    else:
        ast[:, 2:] = 1.0
    step /= ast.max(axis=1, keepdims=True)  # max(1, position step, sigma step / 0.3 sigma)
    if fit_sigma:
        trial = kept + step
    else:
        trial = kept.copy()
        trial[:, :npar] += step
    np.maximum(trial, _LOWER, out=trial)   # flux >= 1e-3, 0.2 <= sigma <= 8
    np.minimum(trial, _UPPER, out=trial)
    st.trial = trial
    if done.any():
        params[st.ids[done]] = trial[done]  # the last step is below the noise: take it unverified
        return _gn_select(st, ~done, pixels)
    return True


def _gn_select(st: _State, keep: np.ndarray, pixels: list[_Pixels]) -> bool:
    """Keep the rows ``keep`` of the state and of each window group; False when none is left."""
    st.select(keep)
    for px, lo, hi in list(_row_ranges(pixels)):
        seg = keep[lo:hi]
        if not seg.all():
            px.select(seg)
    pixels[:] = [px for px in pixels if px.count]
    return bool(pixels)


_REL_TOL = np.array([0.0, 0.0, 5e-3, np.inf, 5e-3])
_ABS_TOL = np.array([1e-5, 1e-5, 0.0, 0.0, 0.0])
_LOWER = np.array([-np.inf, -np.inf, 1e-3, -np.inf, 0.2])
_UPPER = np.array([np.inf, np.inf, np.inf, np.inf, 8.0])


_KERNEL3 = np.ones((3, 3), np.uint8)


def _streak_centroids(cand, gain):
    idx = np.flatnonzero(cand.is_streak)
    if idx.size == 0:
        return None
    img, b = cand.img, cand.b
    h, w = img.shape
    out = []
    for i in idx:
        x0, y0, x1, y1 = cand.box[i]
        pad = 3
        xa, ya, xb, yb = max(x0 - pad, 0), max(y0 - pad, 0), min(x1 + pad, w), min(y1 + pad, h)
        lab_val = cand.label_ids[i]
        lab = (cand.labels[ya // b:(yb + b - 1) // b, xa // b:(xb + b - 1) // b] == lab_val).astype(np.uint8)
        lab = cv2.dilate(lab, _KERNEL3, iterations=2)
        if b > 1:  # each binned pixel as its b x b full-resolution pixels
            lab = cv2.resize(lab, (lab.shape[1] * b, lab.shape[0] * b), interpolation=cv2.INTER_NEAREST)
        lab = lab[: yb - ya, : xb - xa]
        sub = img[ya:yb, xa:xb]
        ring = np.sort(sub[lab == 0])
        if ring.size > 8:  # the median of the ring around the dilated trail
            k = ring.size // 2
            bg = float(ring[k]) if ring.size % 2 else 0.5 * (float(ring[k - 1]) + float(ring[k]))
        else:
            bg = float(cand.bg_at(np.array([x0]), np.array([y0]))[0])
        s = (sub - bg) * lab
        mom = cv2.moments(s)  # intensity-weighted sums over the trail pixels
        tot = mom["m00"]
        if tot <= 0:
            continue
        cx, cy = xa + mom["m10"] / tot, ya + mom["m01"] / tot
        npx = cv2.countNonZero(lab)
        length = math.sqrt(max((mom["mu20"] + mom["mu02"]) / tot, 0.0))
        snr = tot / math.sqrt(tot / gain + npx * cand.noise ** 2)
        out.append((cx, cy, tot, snr, length))
    if not out:
        return None
    a = np.array(out)
    return a[:, :2], a[:, 2], a[:, 3], a[:, 4], np.ones(len(a), bool), np.zeros(len(a), bool), 0
