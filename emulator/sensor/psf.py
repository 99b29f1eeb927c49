"""Star images: where each star's photo-electrons land on the detector (photons -> electrons).

The PSF is a pixel-integrated Gaussian (``psf_sigma_px``, optional aspect ratio and a defocus
disc), averaged over sub-exposures along the star's track on the detector (body rate smear,
integrated with the midpoint rule at <= 0.2 sigma steps), optionally at the star's own row time
(rolling shutter). Each pixel of a star's stamp gets an exact Poisson draw of its mean
electrons times the pixel's response (PRNU); in a windowed frame the pixels of mean < 1 e- (the
PSF's tails) share one pooled draw per star with the same joint distribution, and those below
10 e- draw by inversion (:func:`emulator.sensor.render_kernels.add_stars_pooled`). The stamps of
a frame are one batch (a common stamp size, one compiled pass:
:func:`emulator.sensor.render_kernels.add_stars`).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation
from scipy.special import erf

from emulator.sensor.camera import Camera
from emulator.sensor.camera_kernels import pinhole_project
from emulator.sensor.model import SensorModel
from emulator.sensor.render_kernels import (
    add_stars,
    near_windows,
    pinhole_tracks,
    stamp_boxes,
    window_stamps,
    window_stars,
)
from emulator.sensor.sky import StarsInView

__all__ = ["POOLED_BELOW_E", "StarImager", "pixel_psf"]

_NO_BOXES = np.zeros((0, 4), np.int64)

POOLED_BELOW_E = 1.0
"""A windowed frame's stamp pixels of mean below this (e-) get their Poisson counts pooled per star
(:func:`~emulator.sensor.render_kernels.add_stars_pooled`: the same distribution, fewer draws);
full frames draw every pixel (their bits are pinned)."""


def pixel_psf(x0: np.ndarray, y0: np.ndarray, sigma_x: float, sigma_y: float,
              x_lo: int, y_lo: int, wx: int, wy: int) -> np.ndarray:
    """Mean over sub-positions (x0[k], y0[k]) of a unit-flux Gaussian integrated over pixels.

    Returns the (wy, wx) window whose pixel (0, 0) is pixel (row y_lo, col x_lo).
    """
    xe = np.arange(x_lo, x_lo + wx + 1, dtype=float) - 0.5
    ye = np.arange(y_lo, y_lo + wy + 1, dtype=float) - 0.5
    cx = 0.5 * erf((xe[None, :] - np.asarray(x0)[:, None]) / (np.sqrt(2.0) * sigma_x))
    cy = 0.5 * erf((ye[None, :] - np.asarray(y0)[:, None]) / (np.sqrt(2.0) * sigma_y))
    ex = np.diff(cx, axis=1)
    ey = np.diff(cy, axis=1)
    return ey.T @ ex / len(ex)


def disc_offsets(radius_px: float) -> np.ndarray:
    """Points uniformly covering a disc (sunflower pattern) for the defocus blur."""
    if radius_px <= 0:
        return np.zeros((1, 2))
    n = int(np.clip(np.ceil(4 * radius_px ** 2), 7, 200))
    k = np.arange(n) + 0.5
    r = radius_px * np.sqrt(k / n)
    a = k * np.pi * (3.0 - np.sqrt(5.0))
    return np.stack([r * np.cos(a), r * np.sin(a)], axis=1)


class StarImager:
    """The stars of a frame, drawn into a frame held in ADU (background already in it)."""

    def __init__(self, camera: Camera, sensor: SensorModel) -> None:
        self.camera, self.sensor = camera, sensor
        self._half_diagonal_rad = camera.half_diagonal_rad  # (computed from the border; the camera is frozen)
        # the per-frame constants of the frozen camera and sensor, resolved once (floats, as each frame made them)
        self._pinhole = (float(camera.focal_length_px), float(camera.cx), float(camera.cy))
        sx, sy = float(sensor.psf_sigma_px), float(sensor.psf_sigma_px * sensor.psf_aspect)
        self._stamp = (sx, sy, int(np.ceil(4.5 * sx + sensor.psf_defocus_px)) + 1,
                       int(np.ceil(4.5 * sy + sensor.psf_defocus_px)) + 1)
        self._gain = float(sensor.gain_e_per_adu)
        self._times: tuple = (0, 0.0, None)  # (k, exposure, the last track times): the same array again
        self._last_electrons: tuple | None = None  # ((magnitudes' bytes, exposure), electrons)
        self._stamps = (np.empty(0), np.empty(0, np.int64))  # window_stamps' output buffers, grown as needed

    def _electrons(self, mag: np.ndarray, exposure_s: float) -> np.ndarray:
        """``sensor.electrons_per_s(mag) * exposure_s``, a fresh array; the last one's values again
        when the magnitudes and exposure are those of the last call (a tracked field: the same
        stars frame after frame; the check costs a tenth of the NumPy chain)."""
        m = np.asarray(mag, float)
        key = (m.shape, m.tobytes(), exposure_s)
        last = self._last_electrons
        if last is not None and last[0] == key:
            return last[1].copy()
        electrons = self.sensor.electrons_per_s(m) * exposure_s
        self._last_electrons = (key, electrons.copy())
        return electrons

    def smear_px(self, rate: np.ndarray, exposure_s: float) -> float:
        """An upper bound of how far (px) a star moves on the detector during the exposure."""
        cam = self.camera
        # (np.linalg.norm of a vector is sqrt(x.dot(x)): the same bits on plain floats, without its overhead)
        rate = np.asarray(rate, float)
        xy = rate[:2]
        return float(math.sqrt(float(xy.dot(xy))) * exposure_s * cam.focal_length_px
                     + abs(float(rate[2])) * exposure_s * self._half_diagonal_rad * cam.focal_length_px)

    def tracks(self, v: np.ndarray, rate: np.ndarray, exposure_s: float,
               xy_mid: np.ndarray | None = None) -> np.ndarray:
        """Pixel positions (K, N, 2) of the stars at K midpoint times over the exposure
        (``xy_mid``: the stars' projections at mid-exposure, if already known)."""
        cam = self.camera
        t = self._track_times(self.smear_px(rate, exposure_s), exposure_s)
        k = len(t)
        if k == 1 or not np.any(rate):
            return (cam.project(v) if xy_mid is None else xy_mid)[None, :, :]
        rot = Rotation.from_rotvec(-np.outer(t, rate)).as_matrix()  # (K, 3, 3)
        vk = np.einsum("kij,nj->kni", rot, v)
        return cam.project(vk.reshape(-1, 3)).reshape(k, len(v), 2)

    def _track_times(self, smear_px: float, exposure_s: float) -> np.ndarray:
        """The midpoint times (s from mid-exposure) of the track: steps of <= 0.2 sigma."""
        k = min(max(math.ceil(smear_px / (0.2 * self.sensor.psf_sigma_px)), 1), 2000)  # (floats: np.clip costs us)
        last = self._times
        if last[0] == k and last[1] == exposure_s:  # (read only by its callers: the same values)
            return last[2]
        t = (np.arange(k) + 0.5) / k * exposure_s - exposure_s / 2.0
        self._times = (k, exposure_s, t)
        return t

    def _track_xy(self, v: np.ndarray, rate: np.ndarray, exposure_s: float, xy_mid: np.ndarray,
                  smear_px: float) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`tracks` as two contiguous (K, N) arrays ``(xs, ys)``; without distortion in one
        compiled pass (:func:`~emulator.sensor.render_kernels.pinhole_tracks`, the same bits)."""
        cam = self.camera
        t = self._track_times(smear_px, exposure_s)
        if len(t) > 1 and not cam.has_distortion and np.any(rate):
            return pinhole_tracks(np.ascontiguousarray(v, dtype=float), rate, t, float(cam.focal_length_px),
                                  float(cam.cx), float(cam.cy))
        tracks = self.tracks(v, rate, exposure_s, xy_mid)
        return np.ascontiguousarray(tracks[:, :, 0]), np.ascontiguousarray(tracks[:, :, 1])

    def star_times(self, v: np.ndarray, rate: np.ndarray) -> np.ndarray:
        """Rolling shutter: each star is imaged at its own row's mid-exposure (2 fixed-point passes)."""
        line_s = self.sensor.rolling_shutter_line_s
        t = np.zeros(len(v))
        if not line_s or not np.any(rate):
            return t
        for _ in range(3):
            vt = Rotation.from_rotvec(-t[:, None] * rate[None, :]).apply(v)
            t = (self.camera.project(vt)[:, 1] - self.camera.cy) * line_s
        return t

    def add(self, frame: np.ndarray, prnu: np.ndarray, stars: StarsInView, rate: np.ndarray, exposure_s: float,
            rng: np.random.Generator, sat_adu: np.float32,
            boxes: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Add the photo-electrons of all stars (of the stars whose stamps touch ``boxes``, int64
        rows ``(x0, y0, x1, y1)``, if given) to ``frame`` (ADU), clipped at the full well
        ``sat_adu``; returns the truth ``(xy at mid-exposure, mean electrons)`` of every star.

        One stamp size for the batch (the largest track's box); the Poisson draws come from one
        seed taken from ``rng`` (only when some stamp is on the detector)."""
        s, cam = self.sensor, self.camera
        v = np.asarray(stars.v_sensor, float).reshape(-1, 3)
        if s.rolling_shutter_line_s:
            t_star = self.star_times(v, rate)
            v_mid = Rotation.from_rotvec(-t_star[:, None] * rate[None, :]).apply(v) if np.any(t_star) else v
        else:  # a global shutter: every star at mid-exposure
            v_mid = v
        electrons = self._electrons(stars.mag, exposure_s)
        sx, sy, pad_x, pad_y = self._stamp
        smear = self.smear_px(rate, exposure_s)
        h, w = frame.shape
        if boxes is not None and not cam.has_distortion and s.psf_defocus_px <= 0:
            # a windowed frame, the common case: projection, selection, tracks and stamps in one compiled pass
            t = self._track_times(smear, exposure_s)
            stamps, corners = self._stamps
            n = len(v)
            if corners.size < 2 * n or stamps.size < n * (2 * t.size + 1):
                stamps, corners = self._stamps = (np.empty(n * (2 * t.size + 1)), np.empty(2 * n, np.int64))
            truth_xy = np.empty((n, 2))
            m, k, wx, wy = window_stamps(truth_xy, np.ascontiguousarray(v_mid), electrons, boxes,
                                         2.0 * smear + max(pad_x, pad_y) + 4.0, rate, t, *self._pinhole, pad_x, pad_y,
                                         w, h, stamps, corners)
            if m:
                window_stars(frame, prnu, stamps, corners, m, k, wx, wy, sx, sy, self._gain, float(sat_adu),
                             int(rng.integers(0, 2**32)), POOLED_BELOW_E)
            return truth_xy, electrons
        truth_xy = (cam.project(v_mid) if cam.has_distortion
                    else pinhole_project(np.ascontiguousarray(v_mid), *self._pinhole))  # (what project calls)
        if boxes is None:
            xy_mid, e_near, boxes = truth_xy, electrons, _NO_BOXES
        else:  # a windowed frame: first the stars that may reach a window (a generous margin)
            margin = 2.0 * smear + max(pad_x, pad_y) + 4.0
            near = near_windows(truth_xy, boxes, margin)
            v_mid, xy_mid, e_near = v_mid[near], truth_xy[near], electrons[near]
        xs, ys = self._track_xy(v_mid, rate, exposure_s, xy_mid, smear)  # (K, N) each
        offsets = disc_offsets(s.psf_defocus_px)
        if len(offsets) > 1:
            n = xs.shape[1]
            xs = (xs[:, None, :] + offsets[None, :, 0, None]).reshape(-1, n)
            ys = (ys[:, None, :] + offsets[None, :, 1, None]).reshape(-1, n)
        index, x_lo, y_lo, wx, wy = stamp_boxes(xs, ys, pad_x, pad_y, w, h, boxes)
        if len(index) == 0:
            return truth_xy, electrons
        # one compiled pass: PSF windows, Poisson draws, scatter-add, full-well clip
        add_stars(frame, prnu, np.ascontiguousarray(xs[:, index].T), np.ascontiguousarray(ys[:, index].T),
                  float(sx), float(sy), x_lo, y_lo, wx, wy, np.asarray(e_near[index], dtype=float),
                  float(s.gain_e_per_adu), float(sat_adu), int(rng.integers(0, 2**32)))
        return truth_xy, electrons
