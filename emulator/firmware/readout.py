"""The tracker's readout plan: the full frame, or windows around the stars it expects.

In TRACKING many APS trackers read out and process only small windows around the catalogue
stars predicted from the last attitude, and go back to the full frame for lost-in-space and
for a periodic search. :func:`plan_windows` is that prediction for one frame:

* the attitude prior (last solution propagated with the estimated rate to the frame's
  mid-exposure) puts the catalogue's navigation stars on the detector;
* each star's window covers its track over the exposure (the prior rotated by the rate to the
  exposure's start and end: the smear), plus the PSF's reach (3.5 sigma + 1 px) and three times
  the prediction's 1-sigma uncertainty; all windows take the largest such size (per axis);
* the brightest ``max_windows`` predicted stars get windows; windows are clipped to the image,
  aligned outwards to the detector's binning grid and merged where they overlap
  (:func:`merge_windows`);
* a prior that puts fewer than ``min_stars`` catalogue stars on the detector, or a window
  wider than ``max_window_px`` (a rate beyond the tracking limit), gives no windows and a
  reason: the tracker then goes back to lost-in-space on the full frame.

Boxes are ``(x0, y0, x1, y1)``: half-open pixel ranges, x = column, y = row. Pure functions of
their inputs: no clock, no state.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numba
import numpy as np

from emulator.firmware.attitude import rotvec_matrix
from emulator.firmware.tracker_kernels import matmul3, rotvec_matrix_nb
from emulator.sensor.camera import Camera

__all__ = ["DEFAULT_MAX_WINDOWS", "Readout", "default_max_windows", "merge_windows", "plan_windows", "project"]

Box = tuple[int, int, int, int]

# Windows tracked at once, per device preset. Assumptions (no datasheet gives the figure for
# these units): enough for a well-conditioned attitude (>= 10 stars) and far fewer than the
# identifier's 30; the ST-16RT2's smaller field holds fewer bright stars.
DEFAULT_MAX_WINDOWS = {"paper": 16, "sagitta": 16, "st16rt2": 12}

# why a frame is read out in full (Readout.reason)
READOUT_REASONS = ("tracking", "lost_in_space", "acquiring", "search", "no_star_predicted", "too_few_predicted",
                   "rate_beyond_tracking_limit", "windowing_off")


def default_max_windows(device: str) -> int:
    """The window cap of a device preset (16 for presets without a figure)."""
    return DEFAULT_MAX_WINDOWS.get(device, 16)


@dataclass(frozen=True)
class Readout:
    """What the detector reads out for one frame.

    ``windows`` is empty for a full frame; ``reason`` says why (``READOUT_REASONS``):
    ``tracking`` (windows), ``lost_in_space``, ``acquiring`` (locked on one frame only: no rate
    estimate yet to predict with), ``search`` (the periodic full frame),
    ``no_star_predicted`` / ``too_few_predicted`` (the prior puts (almost) no catalogue star on
    the detector), ``rate_beyond_tracking_limit`` (the windows would exceed their size limit),
    ``windowing_off``. ``predicted`` is the number of predicted stars given windows.
    """

    windows: tuple[Box, ...] = ()
    reason: str = "lost_in_space"
    predicted: int = 0

    def __post_init__(self) -> None:
        if self.reason not in READOUT_REASONS:
            raise ValueError(f"reason must be one of {READOUT_REASONS}, got {self.reason!r}")

    @property
    def full_frame(self) -> bool:
        return not self.windows

    @property
    def n_pixels(self) -> int:
        return sum((x1 - x0) * (y1 - y0) for x0, y0, x1, y1 in self.windows)


def merge_windows(boxes: Sequence[Sequence[int]], width: int, height: int, align: int = 1,
                  inward: bool = False) -> tuple[Box, ...]:
    """Boxes clipped to a ``width`` x ``height`` image, their edges moved outwards (``inward``:
    inwards) to multiples of ``align``, and overlapping ones replaced by their bounding box until
    none overlap. Sorted by (y0, x0); empty boxes are dropped.

    Raises ValueError for boxes that are not rows of four integers.
    """
    if align < 1:
        raise ValueError(f"align must be >= 1, got {align}")
    arr = np.asarray(boxes)
    if arr.size == 0:
        return ()
    if arr.ndim != 2 or arr.shape[1] != 4 or arr.dtype.kind not in "iu":
        raise ValueError(f"windows must be (x0, y0, x1, y1) integer boxes, got an array of shape {arr.shape} "
                         f"and dtype {arr.dtype}")
    return tuple(map(tuple, _merge(arr.astype(np.int64), width, height, align, inward).tolist()))


@numba.njit(cache=True, nogil=True)
def _merge(arr: np.ndarray, width: int, height: int, align: int, inward: bool) -> np.ndarray:
    """:func:`merge_windows` on an (N, 4) int64 array: clip, align, drop empty boxes, then
    replace any two overlapping boxes by their bounding box until none overlap (the connected
    groups of overlapping boxes, repeated while merged boxes overlap: the same fixpoint); sorted
    by (y0, x0)."""
    n = arr.shape[0]
    out = np.empty((n, 4), np.int64)
    k = 0
    for i in range(n):
        if inward:
            x0, y0 = max(-(-arr[i, 0] // align) * align, 0), max(-(-arr[i, 1] // align) * align, 0)
            x1, y1 = min(arr[i, 2] // align * align, width), min(arr[i, 3] // align * align, height)
        else:
            x0, y0 = max(arr[i, 0] // align * align, 0), max(arr[i, 1] // align * align, 0)
            x1, y1 = min(-(-arr[i, 2] // align) * align, width), min(-(-arr[i, 3] // align) * align, height)
        if x1 > x0 and y1 > y0:
            out[k, 0], out[k, 1], out[k, 2], out[k, 3] = x0, y0, x1, y1
            k += 1
    merged = True
    while merged:
        merged = False
        for i in range(k):
            j = i + 1
            while j < k:
                if out[i, 0] < out[j, 2] and out[j, 0] < out[i, 2] and out[i, 1] < out[j, 3] and out[j, 1] < out[i, 3]:
                    out[i, 0], out[i, 1] = min(out[i, 0], out[j, 0]), min(out[i, 1], out[j, 1])
                    out[i, 2], out[i, 3] = max(out[i, 2], out[j, 2]), max(out[i, 3], out[j, 3])
                    out[j] = out[k - 1]
                    k -= 1
                    merged = True
                else:
                    j += 1
    res = out[:k]
    key = res[:, 1] * (np.int64(1) << 32) + res[:, 0]
    return res[np.argsort(key, kind="mergesort")].copy()


@functools.lru_cache(maxsize=16)
def _cos_reach(camera: Camera) -> float:
    """cos of 1.05 x the camera's half diagonal (the plan's first cut; a Camera is frozen)."""
    return math.cos(min(camera.half_diagonal_rad * 1.05, math.pi / 2))


def project(camera: Camera, v: np.ndarray) -> np.ndarray:
    """``camera.project(v)`` for (N, 3) float64 directions, the same numbers, in a few array
    operations for a pinhole camera (NaN behind the camera)."""
    if camera.has_distortion:
        return camera.project(v)
    out = np.empty((len(v), 2))
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(v[:, 2] > 0, v[:, 2], np.nan)
        np.divide(v[:, 0], z, out=out[:, 0])
        np.divide(v[:, 1], z, out=out[:, 1])
    out *= camera.focal_length_px
    out += (camera.cx, camera.cy)
    return out


def plan_windows(unit_icrf: np.ndarray, mag: np.ndarray, camera: Camera, sensor_from_icrf: np.ndarray,
                 rate_sensor_rad_s: np.ndarray, exposure_s: float, *, uncertainty_px: float,
                 psf_sigma_px: float = 1.0, max_windows: int = 16, min_stars: int = 4,
                 max_window_px: int = 96, align: int = 2) -> Readout:
    """Windows for one frame from the attitude prior at its mid-exposure.

    Args:
        unit_icrf, mag: the navigation catalogue (N, 3) and its magnitudes (N,).
        sensor_from_icrf: the prior (3x3 matrix) at the frame's mid-exposure.
        rate_sensor_rad_s: the estimated inertial rate in the sensor frame (smear over the exposure).
        exposure_s: exposure time.
        uncertainty_px: 1-sigma uncertainty of the predicted positions; windows extend 3 sigma.
        psf_sigma_px: the PSF's sigma (windows extend 3.5 sigma + 1 px beyond the track).
        max_windows: brightest predicted stars given windows.
        min_stars: fewer predicted stars than this: no windows (``too_few_predicted``).
        max_window_px: a window wider than this (along either axis, before merging): no
            windows (``rate_beyond_tracking_limit``).
        align: window edges on multiples of this (the detector's binning).
    """
    if not (math.isfinite(uncertainty_px) and uncertainty_px >= 0):
        raise ValueError(f"uncertainty_px must be finite and >= 0, got {uncertainty_px}")
    if max_windows < 1:
        raise ValueError(f"max_windows must be >= 1, got {max_windows}")
    m = np.asarray(sensor_from_icrf, dtype=float)
    rate = np.asarray(rate_sensor_rad_s, dtype=float).reshape(3)
    if m.shape != (3, 3) or not np.all(np.isfinite(m)) or not np.all(np.isfinite(rate)):
        raise ValueError("sensor_from_icrf must be a finite 3x3 matrix and the rate 3 finite numbers")
    w, h = camera.width, camera.height
    cos_reach = _cos_reach(camera)
    pad = 3.5 * psf_sigma_px + 1.0 + 3.0 * uncertainty_px
    if not camera.has_distortion:  # one compiled pass: the same prediction and windows
        status, n_pred, boxes = _plan_pinhole(np.ascontiguousarray(unit_icrf, dtype=np.float64),
                                              np.ascontiguousarray(mag, dtype=np.float64), np.ascontiguousarray(m),
                                              rate, float(exposure_s), float(camera.focal_length_px),
                                              float(camera.cx), float(camera.cy), w, h, cos_reach, pad,
                                              int(max_windows), int(min_stars), int(max_window_px), int(align))
        return _readout(status, n_pred, boxes)
    boresight = m[2]
    near = np.flatnonzero(unit_icrf @ boresight > cos_reach)
    if near.size == 0:
        return Readout((), "no_star_predicted", 0)
    v_mid = unit_icrf[near] @ m.T
    half = 0.5 * exposure_s * rate
    ends = [rotvec_matrix(*(-s * half).tolist()) @ m for s in (1.0, -1.0)]  # exposure start, end
    k = len(near)  # mid-exposure, start and end positions in one projection
    xy = project(camera, np.concatenate([v_mid, unit_icrf[near] @ ends[0].T, unit_icrf[near] @ ends[1].T]))
    status, n_pred, boxes = _windows_from_tracks(xy.reshape(3, k, 2), mag[near], w, h, pad, max_windows, min_stars,
                                                 max_window_px, align)
    return _readout(status, n_pred, boxes)


def plan_pinhole(unit_icrf: np.ndarray, mag: np.ndarray, sensor_from_icrf: np.ndarray, rate_sensor_rad_s: np.ndarray,
                 exposure_s: float, f: float, cx: float, cy: float, width: int, height: int, cos_reach: float,
                 pad: float, max_windows: int, min_stars: int, max_window_px: int, align: int
                 ) -> tuple[Readout, np.ndarray]:
    """:func:`plan_windows` for a pinhole camera with its constants resolved by the caller (the
    tracker, once per camera): float64 C-contiguous ``unit_icrf`` (N, 3), ``mag`` (N),
    ``sensor_from_icrf`` (3, 3) and ``rate_sensor_rad_s`` (3), the focal length and principal
    point in pixels, ``cos_reach`` (``_cos_reach(camera)``) and the windows' ``pad`` (3.5 PSF
    sigmas + 1 px + 3 sigmas of the prediction). The same plan, and its merged boxes as an
    (M, 4) int64 array as well (what the windowed detector reads).

    Raises ValueError for a non-finite attitude or rate, as :func:`plan_windows` does."""
    status, n_pred, boxes = _plan_pinhole(unit_icrf, mag, sensor_from_icrf, rate_sensor_rad_s, exposure_s, f, cx, cy,
                                          width, height, cos_reach, pad, max_windows, min_stars, max_window_px, align)
    if status == 4:
        raise ValueError("sensor_from_icrf must be a finite 3x3 matrix and the rate 3 finite numbers")
    return _readout(status, n_pred, boxes), boxes


def _readout(status: int, n_pred: int, boxes: np.ndarray) -> Readout:
    """The :class:`Readout` of a plan's status (see :func:`_windows_from_tracks`)."""
    if status == 0 and len(boxes) == 0:
        status = 1
    if status:
        return Readout((), ("no_star_predicted", "too_few_predicted", "rate_beyond_tracking_limit")[status - 1],
                       0 if status == 1 else n_pred)
    # Readout(windows, "tracking", n_pred) with its __dict__ filled at once (a literal reason:
    # the frozen __init__'s three object.__setattr__ calls and the check are ~1.5 us a frame)
    out = object.__new__(Readout)
    out.__dict__.update(windows=tuple(map(tuple, boxes.tolist())), reason="tracking", predicted=n_pred)
    return out


@numba.njit(cache=True, nogil=True)
def _plan_pinhole(unit: np.ndarray, mag: np.ndarray, m: np.ndarray, rate: np.ndarray, exposure_s: float, f: float,
                  cx: float, cy: float, w: int, h: int, cos_reach: float, pad: float, max_windows: int,
                  min_stars: int, max_window_px: int, align: int) -> tuple[int, int, np.ndarray]:
    """:func:`plan_windows` for a pinhole camera in one pass: the catalogue stars within the
    reach of the prior ``m``'s boresight, their mid-exposure, start and end positions (the prior
    turned by -/+ half the exposure's rotation, ``rotvec_matrix(-/+ exposure/2 rate) @ m``, projected
    as :func:`project` does), then :func:`_windows_from_tracks`; status 4 for a non-finite ``m``
    or ``rate``."""
    for i in range(3):
        ok = np.isfinite(rate[i])
        for j in range(3):
            ok = ok and np.isfinite(m[i, j])
        if not ok:
            return 4, 0, np.empty((0, 4), np.int64)
    n = unit.shape[0]
    near = np.empty(n, np.int64)
    k = 0
    for i in range(n):
        if unit[i, 0] * m[2, 0] + unit[i, 1] * m[2, 1] + unit[i, 2] * m[2, 2] > cos_reach:
            near[k] = i
            k += 1
    if k == 0:
        return 1, 0, np.empty((0, 4), np.int64)
    hx, hy, hz = 0.5 * exposure_s * rate[0], 0.5 * exposure_s * rate[1], 0.5 * exposure_s * rate[2]
    mats = (m, matmul3(rotvec_matrix_nb(-hx, -hy, -hz), m), matmul3(rotvec_matrix_nb(hx, hy, hz), m))
    xy = np.empty((3, k, 2))
    mg = np.empty(k)
    for e in range(3):
        a = mats[e]
        for j in range(k):
            i = near[j]
            vx = unit[i, 0] * a[0, 0] + unit[i, 1] * a[0, 1] + unit[i, 2] * a[0, 2]
            vy = unit[i, 0] * a[1, 0] + unit[i, 1] * a[1, 1] + unit[i, 2] * a[1, 2]
            vz = unit[i, 0] * a[2, 0] + unit[i, 1] * a[2, 1] + unit[i, 2] * a[2, 2]
            if vz > 0:
                xy[e, j, 0], xy[e, j, 1] = vx / vz * f + cx, vy / vz * f + cy
            else:
                xy[e, j, 0], xy[e, j, 1] = np.nan, np.nan
    for j in range(k):
        mg[j] = mag[near[j]]
    return _windows_from_tracks(xy, mg, w, h, pad, max_windows, min_stars, max_window_px, align)


@numba.njit(cache=True, nogil=True)
def _windows_from_tracks(xy: np.ndarray, mag: np.ndarray, w: int, h: int, pad: float, max_windows: int,
                         min_stars: int, max_window_px: int, align: int) -> tuple[int, int, np.ndarray]:
    """The plan from the predicted tracks ``xy`` (3, K, 2: mid-exposure, start, end) of stars of
    magnitudes ``mag``: status (0 windows, 1 no star predicted, 2 too few, 3 beyond the tracking
    limit), the number of predicted stars given windows and the merged boxes (M, 4).

    A star is predicted when its mid-exposure position lies on the detector and its whole track
    is finite; the brightest ``max_windows`` get windows, all of one size per axis (the largest
    track's extent + ``pad`` on each side, a whole number of ``align`` bins with a bin to spare
    for the alignment: windows of one size are detected together), clipped, aligned and merged."""
    k = xy.shape[1]
    on = np.empty(k, np.int64)
    n_on = 0
    for i in range(k):
        x, y = xy[0, i, 0], xy[0, i, 1]
        ok = x >= -0.5 and x <= w - 0.5 and y >= -0.5 and y <= h - 0.5
        for e in range(3):
            ok = ok and np.isfinite(xy[e, i, 0]) and np.isfinite(xy[e, i, 1])
        if ok:
            on[n_on] = i
            n_on += 1
    empty = np.empty((0, 4), np.int64)
    if n_on == 0:
        return 1, 0, empty
    if n_on < min_stars:
        return 2, n_on, empty
    on = on[:n_on]
    idx = on[np.argsort(mag[on], kind="mergesort")][:max_windows]  # stable: the catalogue's order on ties
    n = len(idx)
    lo_t = np.empty((n, 2))
    hi_t = np.empty((n, 2))
    half = np.zeros(2)
    for j in range(n):
        for a in range(2):
            lo_v = min(xy[0, idx[j], a], xy[1, idx[j], a], xy[2, idx[j], a])
            hi_v = max(xy[0, idx[j], a], xy[1, idx[j], a], xy[2, idx[j], a])
            lo_t[j, a], hi_t[j, a] = lo_v, hi_v
            half[a] = max(half[a], hi_v - lo_v)
    size = np.empty(2, np.int64)
    for a in range(2):
        half[a] = 0.5 * half[a] + pad
        size[a] = align * np.int64(np.ceil((2.0 * half[a] + 2.0) / align)) + align
    if max(size[0], size[1]) > max_window_px:
        return 3, n, empty
    boxes = np.empty((n, 4), np.int64)
    for j in range(n):
        for a in range(2):
            lo = np.int64(np.floor((0.5 * (lo_t[j, a] + hi_t[j, a]) - half[a]) / align)) * align
            boxes[j, a], boxes[j, 2 + a] = lo, lo + size[a]
    return 0, n, _merge(boxes, w, h, align, False)
