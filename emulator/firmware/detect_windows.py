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
pixels (``emulator.firmware.detect_kernels``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from emulator.firmware.detect import (
    Detections,
    _check_image,
    _from_components,
    _no_detections,
    _options,
    _scratch,
)
from emulator.firmware.detect_kernels import label_boxes, threshold_windows, window_background
from emulator.firmware.readout import merge_windows

__all__ = ["detect_windows"]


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
    opts = _options(threshold_sigma, min_pixels, max_stars, bin_factor, psf_sigma_px, gain_e_per_adu,
                    max_peak_fraction, min_sigma_px, max_sigma_px, streak_min_px, saturation_adu, iterations,
                    false_alarms_per_frame, min_sigma_fraction, merge_radius_sigma)
    h, w = img.shape
    b = bin_factor
    hb, wb = h // b, w // b
    boxes = merge_windows(windows, wb * b, hb * b, b, inward=True)  # whole bins of the windows only
    if not boxes:
        return _no_detections(0.0, 0.3, 0)
    box_arr = np.array(boxes, dtype=np.int64)
    medians, mad = window_background(img, box_arr)
    noise = max(1.4826 * mad, 0.3)
    thr = threshold_sigma * noise / b
    bg_med = float(np.sort(medians)[len(medians) // 2])
    mask = _scratch("wmask", (hb, wb), np.uint8)  # defined inside the windows only
    if threshold_windows(img, box_arr, (medians + np.float32(thr)).astype(np.float32), b, mask) == 0:
        return _no_detections(bg_med, noise, 0)
    labels = _scratch("wlabels", (hb, wb), np.int32)
    stats, cents, box_of = label_boxes(mask, box_arr // b, labels)
    return _from_components(img, stats, cents, labels, opts, None, bg_med, noise,
                            bounds=box_arr[box_of], cand_bg=medians[box_of].astype(np.float64))
