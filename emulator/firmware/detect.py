"""Star detection: threshold, labelling, rejection and sub-pixel centroids.

1. Background and noise: ``emulator.firmware.background`` (tile medians of a subsampled image and the
   noise from their median absolute deviation; a smooth map when the tiles differ by more than a
   quarter of the noise, e.g. stray-light gradients, built only at the binned resolution).
2. Candidates: the image binned ``bin_factor`` x ``bin_factor`` (a cheap matched filter),
   thresholded at ``threshold_sigma`` times the binned noise, 8-connected components labelled
   by ``emulator.firmware.detect_kernels.label_boxes`` (the windowed detector's labelling too).
3. Rejection: single-pixel events (hot pixels, short cosmic-ray hits) whose peak holds more
   than ``max_peak_fraction`` of the 3x3 flux, fits narrower than ``min_sigma_px`` and
   extended blobs (clouds, glow) wider than ``max_sigma_px``.
4. Centroids: point sources by the maximum-likelihood fit of a pixel-integrated Gaussian plus a
   flat background (``emulator.firmware.psf_fit``, batched over all stars). The fit starts from the 3x3
   intensity-weighted centre and one PSF sigma for the frame (log-parabola curvature of the
   brightest peaks); candidates are fitted brightest (3x3 flux) first, in batches of
   ``max_stars`` plus a margin, so a frame with hundreds of candidates fits only as many as it
   returns. Streaks (intensity-weighted length above ``streak_min_px``) take the
   intensity-weighted centre of the background-subtracted pixels of the dilated component, i.e.
   the star's mean position over the exposure; a streak must be narrow (second-moment width
   <= 1.75 px), wider elongated blobs go to the point fit (in windows sized to the blob), which
   rejects them if wider than ``max_sigma_px``.
5. Flux (ADU above background) and SNR ``flux / sqrt(flux / gain + n_eff noise^2)``, brightest first.
6. The decision (issue 17: fewer false detections at the same completeness):
   - false-alarm rate: a fit is kept only if its SNR on the frame PSF's matched filter reaches
     :func:`snr_for_false_alarms` of ``false_alarms_per_frame`` (default 0.05 per full frame):
     the normal quantile of that rate over the frame's ``n_px / (4 pi sigma^2)`` independent
     positions, from the measured noise (4.86 at sigma 1 px on 1024 x 1024). The candidate
     threshold (``threshold_sigma``, 4.75 binned sigmas) is set below it, so stars the old 5.0
     missed are found and the SNR decides;
   - cosmic-ray tracks and hot-pixel pairs: point fits narrower than ``min_sigma_fraction``
     (0.6) of the frame's PSF sigma are rejected;
   - edges and corners: a fit whose centre lies less than half a pixel inside the outer edge of
     the readable area (the image, or the readout window) is rejected; further in, the partial
     PSF is fitted on the pixels that exist (the fit window slides to stay on the image);
   - split detections: a detection within ``merge_radius_sigma`` (2) PSF sigmas of a brighter
     one is dropped (one star, fitted twice or split into two components by the noise).
   ``bench/sensor.py`` measures the rate, the completeness and the centroid error against the
   Cramér–Rao bound on the issue's protocol (100 rendered frames, Hp < 7, sigma 1 px).

From the labelled components on, the full frame and the readout windows share one code path
(:func:`_from_components`: peaks, rejection, the PSF-sigma estimate, the fits and the decision),
the per-candidate work compiled in ``emulator.firmware.detect_kernels`` (labelling, peaks, the
sigma estimate, every spot's fit in one call, the decision rules, the split-detection rule).

Speed: the threshold map is the background module's binned map (``tile_map``); megabyte work
arrays are kept per thread from frame to frame (:func:`_scratch`).
"""

from __future__ import annotations

import functools
import math
import threading
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.special import ndtri

from emulator.firmware.background import axis_weights, estimate_background, tile_map
from emulator.firmware.detect_kernels import (
    decide_fits,
    fit_spots,
    label_boxes,
    peaks,
    psf_sigma_estimate,
    unique_positions,
)
from emulator.firmware.psf_fit import _ABS_TOL, _LOWER, _REL_TOL, _UPPER

__all__ = ["Detections", "detect", "estimate_background", "snr_for_false_alarms"]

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


def detect(
    image: np.ndarray,
    *,
    threshold_sigma: float = 4.75,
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
    false_alarms_per_frame: float | None = 0.05,
    min_sigma_fraction: float = 0.6,
    merge_radius_sigma: float = 2.0,
) -> Detections:
    """Stars in ``image`` (2-D, uint8/uint16/int/float), brightest first.

    Args:
        threshold_sigma: candidate threshold over the background, in binned-noise sigmas (4.75:
            a candidate search deep enough that the SNR decision below, not this, sets the
            false-alarm rate; bench/sensor.py measures both).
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
        false_alarms_per_frame: noise detections allowed per full frame: a detection's SNR must
            reach :func:`snr_for_false_alarms` of it (the measured noise, the frame's PSF sigma
            and the image's pixel count; ``None``: no SNR cut). Candidates come from the lower
            binned threshold ``threshold_sigma``; this is the decision.
        min_sigma_fraction: reject point fits narrower than this fraction of the frame's PSF
            sigma (when the sigma is fitted): cosmic-ray tracks and hot-pixel pairs.
        merge_radius_sigma: a detection within this many PSF sigmas (and >= 1 px) of a brighter
            one is the same star (a split blob, or a second fit of it) and is dropped.
    """
    img = _check_image(image)
    opts = _options(threshold_sigma, min_pixels, max_stars, bin_factor, psf_sigma_px, gain_e_per_adu,
                    max_peak_fraction, min_sigma_px, max_sigma_px, streak_min_px, saturation_adu, iterations,
                    false_alarms_per_frame, min_sigma_fraction, merge_radius_sigma)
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
        level = tile_map(bg_tiles + np.float32(thr), (h, w), b, (hb, wb),
                          out=_scratch("level", (hb, wb), np.float32))  # the weights sum to 1
        mask = np.greater(binned, level, out=_scratch("mask", (hb, wb), bool))
    if cv2.countNonZero(mask.view(np.uint8)) == 0:
        return _no_detections(bg_med, noise, 0)
    labels = _scratch("labels", (hb, wb), np.int32)
    stats, cents, _ = label_boxes(mask.view(np.uint8), np.array([[0, 0, wb, hb]], np.int64), labels)
    return _from_components(img, stats, cents, labels, opts, bg_tiles, bg_med, noise)


def _options(threshold_sigma, min_pixels, max_stars, bin_factor, psf_sigma_px, gain_e_per_adu, max_peak_fraction,
             min_sigma_px, max_sigma_px, streak_min_px, saturation_adu, iterations, false_alarms_per_frame,
             min_sigma_fraction, merge_radius_sigma) -> dict:
    """The detectors' options, checked (ValueError naming the option and its accepted range)."""
    _check_options(threshold_sigma, min_pixels, max_stars, bin_factor, psf_sigma_px, gain_e_per_adu,
                   max_peak_fraction, min_sigma_px, streak_min_px, iterations)
    if not (np.isfinite(max_sigma_px) and min_sigma_px < max_sigma_px <= 20.0):
        raise ValueError(f"max_sigma_px must be in (min_sigma_px, 20], got {max_sigma_px}")
    _check_decision(false_alarms_per_frame, min_sigma_fraction, merge_radius_sigma)
    return {"threshold_sigma": threshold_sigma, "min_pixels": min_pixels, "max_stars": max_stars,
            "bin_factor": bin_factor, "psf_sigma_px": psf_sigma_px, "gain": gain_e_per_adu,
            "max_peak_fraction": max_peak_fraction, "min_sigma_px": min_sigma_px, "max_sigma_px": max_sigma_px,
            "streak_min_px": streak_min_px, "saturation_adu": saturation_adu, "iterations": iterations,
            "false_alarms": false_alarms_per_frame, "min_sigma_fraction": min_sigma_fraction,
            "merge_radius_sigma": merge_radius_sigma}


def _from_components(img, stats, cents, labels, o: dict, bg_tiles, bg_med: float, noise: float,
                     bounds: np.ndarray | None = None, cand_bg: np.ndarray | None = None) -> Detections:
    """The decision, the same for the full frame and the readout windows: from the labelled
    components (``label_boxes``) to the detections. ``bounds`` (K, 4) each component's readout
    window (None: the image); ``cand_bg`` (K) each component's background (None: the frame's map)."""
    keep = stats[:, cv2.CC_STAT_AREA] >= o["min_pixels"]
    label_ids = np.flatnonzero(keep) + 1
    if not keep.all():
        stats, cents = stats[keep], cents[keep]
        bounds = None if bounds is None else bounds[keep]
        cand_bg = None if cand_bg is None else cand_bg[keep]
    if len(stats) == 0:
        return _no_detections(bg_med, noise, 0)
    cand = _Candidates(img, bg_tiles, bg_med, noise, stats, cents, label_ids, o["bin_factor"], o["streak_min_px"],
                       labels, o["max_sigma_px"], bounds, cand_bg)
    sat_adu = o["saturation_adu"]
    if sat_adu is None:
        sat_adu = _auto_saturation(img, cand.peak_val, cand.box)
    cand.reject_sharp(o["max_peak_fraction"])
    points = _fit_brightest(cand, o["max_stars"], o["psf_sigma_px"], o["gain"], sat_adu, o["iterations"],
                            o["min_sigma_px"], o["max_sigma_px"], o["min_sigma_fraction"], o["false_alarms"])
    streaks = _streak_centroids(cand, o["gain"])
    rows = [r for r in (points, streaks) if r is not None]
    if not rows:
        return _no_detections(bg_med, noise, cand.n_rejected)
    if len(rows) == 1:
        xy, flux, snr, sig, streak, sat, n_bad = rows[0]
    else:
        xy, flux, snr, sig, streak, sat, n_bad = (np.concatenate([r[i] for r in rows]) if i < 6 else
                                                   sum(r[6] for r in rows) for i in range(7))
    order = np.argsort(-flux, kind="stable")
    order = order[_unique_positions(xy[order], max(1.0, o["merge_radius_sigma"] * cand.psf_sigma))][:o["max_stars"]]
    return Detections(xy[order], flux[order], snr[order], sig[order], streak[order].astype(bool),
                      sat[order].astype(bool), bg_med, noise, cand.n_rejected + int(n_bad))


def _no_detections(background: float, noise: float, n_rejected: int) -> Detections:
    return Detections(np.zeros((0, 2)), np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0, bool),
                      np.zeros(0, bool), background, noise, n_rejected)


_SCRATCH = threading.local()


def _scratch(name: str, shape: tuple[int, ...], dtype) -> np.ndarray:
    """A per-thread work array kept from frame to frame (contents undefined): a fresh
    megabyte-sized array per frame costs its page faults every frame."""
    bufs = getattr(_SCRATCH, "bufs", None)
    if bufs is None:
        bufs = _SCRATCH.bufs = {}
    buf = bufs.get((name, shape, dtype))  # (the dtype as the caller spells it: another spelling is another buffer)
    if buf is None:
        key = (name, shape, dtype)
        if len(bufs) >= 16:  # many image sizes in one thread: start over
            bufs.clear()
        buf = bufs[key] = np.empty(shape, dtype)
    return buf


def snr_for_false_alarms(false_alarms_per_frame: float | None, n_pixels: int, psf_sigma_px: float) -> float:
    """The SNR a detection needs so that pure noise passes ``false_alarms_per_frame`` times per
    frame of ``n_pixels`` (0 for ``None``).

    A fit's SNR is its flux over the flux's noise on the background (``sqrt(n_eff) noise``,
    ``n_eff = 4 pi sigma^2``), a matched filter: on Gaussian noise it is a unit normal at each
    position, and a frame holds about ``n_pixels / n_eff`` independent positions, so the
    threshold is the normal quantile ``Q^-1(rate / (n_pixels / n_eff))`` (4.86 sigma for 0.05
    per 1024 x 1024 frame at sigma 1 px)."""
    if false_alarms_per_frame is None:
        return 0.0
    cells = max(n_pixels / (4.0 * math.pi * psf_sigma_px ** 2), 1.0)
    return float(-ndtri(min(false_alarms_per_frame / cells, 0.5)))


def _unique_positions(xy: np.ndarray, min_separation_px: float = 1.0) -> np.ndarray:
    """Mask keeping each detection (brightest first) unless a brighter one lies within
    ``min_separation_px``: two fits that converged on the same star, or the two halves of a
    star's blob split by the noise, are one star."""
    return unique_positions(np.ascontiguousarray(xy, dtype=np.float64), float(min_separation_px))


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


def _check_decision(false_alarms_per_frame, min_sigma_fraction, merge_radius_sigma) -> None:
    if false_alarms_per_frame is not None and not (
            math.isfinite(false_alarms_per_frame) and 0.0 < false_alarms_per_frame <= 1000.0):
        raise ValueError(f"false_alarms_per_frame must be None or in (0, 1000], got {false_alarms_per_frame}")
    if not (math.isfinite(min_sigma_fraction) and 0.0 <= min_sigma_fraction < 1.0):
        raise ValueError(f"min_sigma_fraction must be in [0, 1), got {min_sigma_fraction}")
    if not (math.isfinite(merge_radius_sigma) and 0.0 <= merge_radius_sigma <= 10.0):
        raise ValueError(f"merge_radius_sigma must be in [0, 10], got {merge_radius_sigma}")


class _Candidates:
    """Connected components mapped back to full resolution."""

    def __init__(self, img, bg_tiles, bg_med, noise, stats, cents, label_ids, b, streak_min_px, labels,
                 max_sigma_px, bounds: np.ndarray | None = None, cand_bg: np.ndarray | None = None) -> None:
        self.img, self.bg_tiles, self.bg_med, self.noise = img, bg_tiles, bg_med, noise
        self.cand_bg = None if cand_bg is None else np.asarray(cand_bg, dtype=float)  # (K) per candidate
        self.labels, self.b = labels, b
        h, w = img.shape
        if bg_tiles is not None:  # the map is Wy @ tiles @ Wx.T with per-axis weights for every pixel
            self._wy = axis_weights(bg_tiles.shape[0], h)
            self._wx = axis_weights(bg_tiles.shape[1], w)
            self._tiles = bg_tiles.astype(float)
        x0 = stats[:, cv2.CC_STAT_LEFT] * b
        y0 = stats[:, cv2.CC_STAT_TOP] * b
        x1 = np.minimum(x0 + stats[:, cv2.CC_STAT_WIDTH] * b, w)
        y1 = np.minimum(y0 + stats[:, cv2.CC_STAT_HEIGHT] * b, h)
        self.box = np.stack([x0, y0, x1, y1], axis=1)
        self.label_ids = label_ids
        self.bounds = bounds  # (K, 4) each component's readout window; None: the image
        self.is_streak = np.zeros(len(stats), bool)
        self.major = np.zeros(len(stats))  # RMS extent along the major axis (large components only)
        extended = np.zeros(len(stats), bool)
        big = np.flatnonzero(np.maximum(x1 - x0, y1 - y0) > max(streak_min_px, 6))
        ax0, ay0, ax1, ay1 = ((np.zeros(len(stats), int), np.zeros(len(stats), int), np.full(len(stats), w),
                               np.full(len(stats), h)) if bounds is None else bounds.T)
        for i in big:  # streak length from the intensity-weighted second moments of the component
            ya, yb = max(y0[i] - 3, ay0[i]), min(y1[i] + 3, ay1[i])
            xa, xb = max(x0[i] - 3, ax0[i]), min(x1[i] + 3, ax1[i])
            sub = np.maximum(img[ya:yb, xa:xb] - self.bg_window(i, xa, ya, xb, yb), 0.0)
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
        self.peak, self.peak_val = peaks(img, np.ascontiguousarray(cents, dtype=np.float64), int(b),
                                         self.readable(len(stats)))
        self.flux3 = self.peak_val.copy()
        self.n_rejected = int(np.count_nonzero(extended))
        if self.n_rejected:
            self._keep(~extended)

    bounds: np.ndarray | None = None  # (K, 4) readout window of each candidate; None: the image
    psf_sigma: float = 1.0

    def readable(self, k: int, idx=None) -> np.ndarray:
        """(K, 4) int64 readable area (x0, y0, x1, y1) of candidates ``idx`` (all ``k``: None)."""
        if self.bounds is None:
            h, w = self.img.shape
            return np.broadcast_to(np.array([0, 0, w, h], np.int64), (k if idx is None else len(idx), 4))
        b = self.bounds if idx is None else self.bounds[idx]
        return np.ascontiguousarray(b, dtype=np.int64)

    def bounds_of(self, idx: np.ndarray) -> tuple:
        """x0, y0, x1, y1 (half-open) of the readable area around candidates ``idx``."""
        if self.bounds is None:
            h, w = self.img.shape
            return 0, 0, w, h
        b = self.bounds[idx]
        return b[:, 0], b[:, 1], b[:, 2], b[:, 3]

    def bg_at(self, idx, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Background (ADU) for candidates ``idx`` at full-resolution pixels (x, y) (1-D integer
        arrays, on the image): their readout window's, or the frame's map there."""
        if self.cand_bg is not None:
            return self.cand_bg[idx]
        if self.bg_tiles is None:
            return np.full(np.shape(x), self.bg_med, dtype=float)
        return ((self._wy[y] @ self._tiles) * self._wx[x]).sum(axis=1)

    def bg_window(self, i: int, xa: int, ya: int, xb: int, yb: int) -> np.ndarray | float:
        """Background of candidate ``i`` over the full-resolution window [ya:yb, xa:xb] (a scalar
        on flat frames and in readout windows)."""
        if self.cand_bg is not None:
            return float(self.cand_bg[i])
        if self.bg_tiles is None:
            return self.bg_med
        return self._wy[ya:yb] @ self._tiles @ self._wx[xa:xb].T

    def _keep(self, keep: np.ndarray) -> None:
        for name in ("box", "is_streak", "major", "peak", "peak_val", "flux3", "label_ids", "bounds", "cand_bg"):
            if getattr(self, name) is not None:
                setattr(self, name, getattr(self, name)[keep])

    def reject_sharp(self, max_peak_fraction: float) -> None:
        """Drop single-pixel events: the peak holds most of the 3x3 flux (a PSF cannot)."""
        h, w = self.img.shape
        bx0, by0, bx1, by1 = self.bounds_of(np.arange(len(self.peak)))
        px = _clamp(self.peak[:, 0], bx0 + 1, bx1 - 2)
        py = _clamp(self.peak[:, 1], by0 + 1, by1 - 2)
        bg = self.bg_at(slice(None), px, py)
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


def _fit_brightest(cand, max_stars, psf_sigma, gain, sat_adu, iterations, min_sigma_px, max_sigma_px,
                   min_sigma_fraction=0.0, false_alarms=None):
    """Fit point candidates in batches, brightest 3x3 flux first, until ``max_stars`` are accepted.

    Only the brightest ``max_stars`` are returned, so fainter candidates are fitted only when
    rejections leave the first batch short; the batch keeps a margin (a quarter, >= 10) for the
    difference between the 3x3 flux order and the fitted flux order.
    """
    idx = np.flatnonzero(~cand.is_streak)
    if idx.size == 0:
        return None
    idx = idx[np.argsort(-cand.flux3[idx], kind="stable")]
    bg0 = cand.bg_at(idx, cand.peak[idx, 0], cand.peak[idx, 1])
    s_est = _psf_sigma_estimate(cand, idx[: max_stars + 20], bg0[: max_stars + 20], sat_adu) \
        if psf_sigma is None else psf_sigma
    # windows of +-3.5 sigma; components more than 1.5x wider than the PSF (blends, short or broad
    # trails) get windows of +-3.5 times their RMS major-axis extent, fitted as a second group
    cand.psf_sigma = s_est
    # narrower than a fraction of the frame's PSF: cosmic-ray tracks and hot-pixel pairs (a fitted
    # star's sigma scatters by ~10 % at SNR 10; 0.6 keeps 99.9 % of the stars of bench/sensor.py)
    min_sig = max(min_sigma_px, min_sigma_fraction * s_est) if psf_sigma is None else min_sigma_px
    min_snr = snr_for_false_alarms(false_alarms, cand.img.size, s_est)
    r0 = int(np.clip(np.ceil(3.5 * s_est + 0.5), 3, 10))
    major = cand.major[idx]
    r_own = np.where(major > 1.5 * s_est, _clamp(np.ceil(3.5 * major + 0.5), r0, 10), r0).astype(int)
    if cand.bounds is not None:  # a fit window never reaches out of its readout window
        bb = cand.bounds[idx]
        r_max = (np.minimum(bb[:, 2] - bb[:, 0], bb[:, 3] - bb[:, 1]) - 1) // 2
        fits = r_max >= 2  # a window under 5 px across holds no fit: dropped by rule
        idx, bg0, r_own = idx[fits], bg0[fits], np.minimum(r_own, r_max)[fits]
        if idx.size == 0:
            return None
    batch = max_stars + max(10, max_stars // 4)
    rows, n_ok, start = [], 0, 0
    h, w = cand.img.shape
    while start < idx.size and n_ok < max_stars:
        sl = slice(start, min(start + batch, idx.size))
        ii, r = idx[sl], r_own[sl]
        if cand.bounds is None:  # the wide ones share the widest window of the batch
            if r.max() > r0:
                r = np.where(r > r0, r.max(), r0)
            bounds = np.broadcast_to(np.array([0, 0, w, h], np.int64), (len(ii), 4))
        else:  # each within its readout window
            bounds = cand.bounds[ii]
        p, x0, y0, sat = fit_spots(cand.img, np.ascontiguousarray(cand.peak[ii], dtype=np.int64),
                                   np.ascontiguousarray(bounds, dtype=np.int64), bg0[sl].astype(np.float64),
                                   r.astype(np.int64), float(s_est), float(sat_adu), float(cand.noise), float(gain),
                                   psf_sigma is None, int(iterations), _ABS_TOL, _REL_TOL, _LOWER, _UPPER)
        row = _fit_finish(cand, 2 * r + 1, x0, y0, p, sat, gain, min_sig, max_sigma_px, ii, min_snr)
        rows.append(row)
        n_ok += len(row[0])
        start += batch
    if len(rows) == 1:
        return rows[0]
    return tuple(np.concatenate([r[i] for r in rows]) for i in range(6)) + (sum(r[6] for r in rows),)


def _psf_sigma_estimate(cand, idx, bg, sat_adu) -> float:
    """The PSF sigma from the brightest unsaturated candidates ``idx`` (backgrounds ``bg``):
    ``detect_kernels.psf_sigma_estimate`` (log-parabola curvature through each peak)."""
    return float(psf_sigma_estimate(cand.img, np.ascontiguousarray(cand.peak[idx], dtype=np.int64),
                                    cand.readable(0, idx), np.ascontiguousarray(bg, dtype=np.float64),
                                    float(sat_adu), float(cand.noise)))


def _fit_finish(cand, n, x0, y0, p, sat, gain, min_sigma_px, max_sigma_px, idx, min_snr):
    """Accepted fits as detection rows, and the rejected count, for the fitted candidates ``idx``
    (window sizes ``n``, origins ``x0``, ``y0``, fitted parameters ``p``, saturated ``sat``).

    A fit is accepted when it converged inside its fit window, its width is within limits, its
    SNR is at least ``min_snr`` and its centre lies on the readable area (the image, or the
    candidate's readout window) at least half a pixel inside its outer edge: a star centred in
    the outer half of the border pixel, or beyond, has a third or more of its flux off the
    readable area and is rejected by that rule; closer in, the partial PSF is fitted on the
    pixels that exist (the model is pixel-integrated, so the cut-off costs precision, not bias)."""
    h, w = cand.img.shape
    ok, xy, snr = decide_fits(p, np.ascontiguousarray(n, dtype=np.int64), x0, y0, cand.readable(0, idx), w, h,
                              float(cand.psf_sigma), float(cand.noise), float(gain), float(min_sigma_px),
                              float(max_sigma_px), float(min_snr))
    n_ok = int(np.count_nonzero(ok))
    return (xy[ok], p[ok, 2], snr[ok], p[ok, 4], np.zeros(n_ok, bool), sat[ok], len(ok) - n_ok)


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
        ax0, ay0, ax1, ay1 = (0, 0, w, h) if cand.bounds is None else (int(v) for v in cand.bounds[i])
        xa, ya, xb, yb = max(x0 - pad, ax0), max(y0 - pad, ay0), min(x1 + pad, ax1), min(y1 + pad, ay1)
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
            bg = float(cand.bg_at(np.array([i]), np.array([x0]), np.array([y0]))[0])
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
