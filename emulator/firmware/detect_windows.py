"""Star detection in readout windows: what a windowed tracker reads is all it has.

The same pipeline as :func:`emulator.firmware.detect.detect` (binned threshold, labelling,
rejection, the maximum-likelihood PSF fit, the same decision rules: one code path from the
labelled components on, ``detect._from_components``, and the same compiled labelling,
``detect_kernels.label_boxes``), on the pixels of the windows only; nothing outside them is
read, so an image rendered only in its windows (zeros elsewhere) gives the same detections as
the full render in those windows:

* background: the median of each window's pixels (a window is a few hundred pixels around one
  or two stars: the star moves the median by a few hundredths of the noise, and the fit has
  its own background term); noise: 1.4826 x the median absolute deviation of all the windows'
  pixels from their windows' medians (thousands of pixels, as robust as the full frame's);
* candidates: the binned threshold inside the windows (aligned to the binning by the plan;
  other windows are shrunk to whole bins), labelled as on the full frame (components cannot
  cross windows: merged windows do not overlap, and touching ones are labelled apart);
* the fit windows, the PSF-width stencil, the hot-pixel test and the streak rings stay inside
  each candidate's readout window, and the border rule (a centre at least half a pixel inside
  the readable area's outer edge) applies at the window's edges as at the image's;
* the SNR decision is the full frame's (the same :func:`emulator.firmware.detect.snr_for_false_alarms`
  threshold): a windowed frame reads a small part of the sky, so its false alarms are fewer
  in proportion.

The window statistics, the threshold and the labelling are compiled passes over the window
pixels (``emulator.firmware.detect_kernels``), and so is the rest of a tracking frame's
detection, in one call (``emulator.firmware.window_kernels.windows_detect``: the same rules and arithmetic as
the full frame's ``_from_components``, which still takes frames holding a streak, and float
images with a large component).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable, Sequence

import numpy as np

from emulator.firmware.detect import (
    Detections,
    _check_image,
    _from_components,
    _no_detections,
    _options,
    _scratch,
)
from emulator.firmware.psf_fit import _ABS_TOL, _LOWER, _REL_TOL, _UPPER
from emulator.firmware.window_kernels import NDTRI_ADDRESS, windows_detect

__all__ = ["detect_windows", "windows_detector"]

# the PSF fit's step tolerances and bounds as one (4, 5) array (one argument of the compiled call)
_FIT_TOL = np.ascontiguousarray(np.stack([_ABS_TOL, _REL_TOL, _LOWER, _UPPER]), dtype=np.float64)


def detect_windows(
    image: np.ndarray,
    windows: Sequence[Sequence[int]],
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
    """Stars in the ``windows`` ((x0, y0, x1, y1) half-open pixel boxes; clipped, shrunk to whole
    bins and merged here: no pixel outside them is read) of ``image``, brightest first. Options as
    :func:`emulator.firmware.detect.detect`; ``false_alarms_per_frame`` is per *full* frame.
    """
    img = _check_image(image)
    opts = _options_cached(threshold_sigma, min_pixels, max_stars, bin_factor, psf_sigma_px, gain_e_per_adu,
                           max_peak_fraction, min_sigma_px, max_sigma_px, streak_min_px, saturation_adu, iterations,
                           false_alarms_per_frame, min_sigma_fraction, merge_radius_sigma)
    arr = np.asarray(windows)
    if arr.size == 0:
        return _no_detections(0.0, 0.3, 0)
    if arr.ndim != 2 or arr.shape[1] != 4 or arr.dtype.kind not in "iu":
        raise ValueError(f"windows must be (x0, y0, x1, y1) integer boxes, got an array of shape {arr.shape} "
                         f"and dtype {arr.dtype}")
    return _detect(img, arr if arr.dtype == np.int64 else arr.astype(np.int64), opts)


def windows_detector(**options) -> Callable[[np.ndarray, np.ndarray], Detections]:
    """:func:`detect_windows` with its ``options`` checked and resolved once: a function of
    (image, windows as an (M, 4) int64 array) giving the same :class:`Detections` (the
    tracker's per-frame call; ValueError for a bad option here, for a bad image at the call)."""
    names = ("threshold_sigma", "min_pixels", "max_stars", "bin_factor", "psf_sigma_px", "gain_e_per_adu",
             "max_peak_fraction", "min_sigma_px", "max_sigma_px", "streak_min_px", "saturation_adu", "iterations",
             "false_alarms_per_frame", "min_sigma_fraction", "merge_radius_sigma")
    unknown = sorted(set(options) - set(names))
    if unknown:
        raise ValueError(f"unknown detection options {unknown}; accepted: {', '.join(names)}")
    defaults = detect_windows.__kwdefaults__
    opts = _options_cached(*(options.get(k, defaults[k]) for k in names))
    args = _kernel_args(opts)

    def run(image: np.ndarray, boxes: np.ndarray) -> Detections:
        img = _check_image(image)
        if boxes.shape[0] == 0:
            return _no_detections(0.0, 0.3, 0)
        return _detect(img, boxes, opts, args)

    return run


def _kernel_args(opts: dict) -> tuple:
    """``windows_detect``'s arguments after the image's (from ``b`` on) for resolved options."""
    saturation_adu, psf_sigma_px, fa = opts["saturation_adu"], opts["psf_sigma_px"], opts["false_alarms"]
    return (int(opts["bin_factor"]), float(opts["threshold_sigma"]), int(opts["min_pixels"]),
            float(opts["streak_min_px"]), float(opts["max_sigma_px"]),
            math.nan if saturation_adu is None else float(saturation_adu), float(opts["max_peak_fraction"]),
            math.nan if psf_sigma_px is None else float(psf_sigma_px), int(opts["max_stars"]), psf_sigma_px is None,
            float(opts["min_sigma_px"]), float(opts["min_sigma_fraction"]), math.nan if fa is None else float(fa),
            float(opts["gain"]), int(opts["iterations"]), _FIT_TOL, float(opts["merge_radius_sigma"]), NDTRI_ADDRESS,
            2.0)


def _detect(img: np.ndarray, arr: np.ndarray, opts: dict, args: tuple | None = None) -> Detections:
    """The windowed detection of checked image and (M, 4) int64 windows with resolved options
    (``args``: their :func:`_kernel_args`, made here when not given)."""
    h, w = img.shape
    b = opts["bin_factor"]
    hb, wb = h // b, w // b
    mask = _scratch("wmask", (hb, wb), np.uint8)  # defined inside the windows only
    labels = _scratch("wlabels", (hb, wb), np.int32)
    status, xy, flux, snr, sig, sat, n_rejected, noise, bg_med = windows_detect(
        img, arr, mask, labels, _dtype_max(img.dtype), *(_kernel_args(opts) if args is None else args))
    if status == 1:
        return _detections(xy, flux, snr, sig, np.zeros(len(xy), bool), sat, bg_med, noise, n_rejected)
    if status == 0:
        return _no_detections(bg_med, noise, n_rejected)
    # a streak (or a float image's large component): the general path on the same components
    comps = xy  # (K, 12) with status 2
    return _from_components(img, comps[:, :5].astype(np.int32), np.ascontiguousarray(comps[:, 5:7]), labels, opts,
                            None, bg_med, noise, bounds=comps[:, 7:11].astype(np.int64), cand_bg=comps[:, 11].copy())


_DETECTIONS_FIELDS = tuple(f.name for f in dataclasses.fields(Detections))


def _detections(*values: object) -> Detections:
    """``Detections(*values)`` (all nine fields, in order) with its ``__dict__`` filled at once: the
    frozen ``__init__``'s nine ``object.__setattr__`` calls cost ~2 us a windowed frame."""
    out = object.__new__(Detections)
    out.__dict__.update(zip(_DETECTIONS_FIELDS, values, strict=True))
    return out


_DTYPE_MAX: dict = {}


def _dtype_max(dtype: np.dtype) -> float:
    """The largest value of an integer image type (0 for a float one), once per type."""
    v = _DTYPE_MAX.get(dtype)
    if v is None:
        v = _DTYPE_MAX[dtype] = float(np.iinfo(dtype).max) if dtype.kind in "ui" else 0.0
    return v


@functools.lru_cache(maxsize=64)
def _options_cached(*args) -> dict:
    """``detect._options`` (the checks, ValueError on a bad option) once per set of options."""
    return _options(*args)
