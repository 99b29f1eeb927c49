"""Compiled full-frame passes of the renderer: the stray-light noise maps and the ADC.

Each is one pass over a megapixel frame in float32, compiled with Numba (``nogil``: the
renderer's worker thread builds maps while the frame thread runs; no fast-math). Written as
OpenCV/NumPy calls they were seven and two passes, each reading and writing whole 4 MB arrays:
on this class of machine memory traffic, not arithmetic, is what a full-frame pass costs.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["lit_noise_maps", "digitise"]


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
