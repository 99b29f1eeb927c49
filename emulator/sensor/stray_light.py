"""Stray light: the glare of the Sun, Earth and Moon near the field, their discs in it, washout.

The glare of each body is ``level * (glare_reference / angle)^3`` e-/s/px (the angle from the
Sun's centre or from the Earth's and Moon's limbs, floored at 10 deg; the Sun's scaled by the
sunlit fraction), evaluated on a 17 x 17 grid of directions (pixel corners and every 64th edge
of a 1024 px side) and interpolated bilinearly: the field is smooth. (``cv2.resize`` puts grid point ``i`` at pixel
``(i + 0.5) * 1024 / 17 - 0.5``, not at the corner ``64 i - 0.5`` its direction was computed
for: an offset of up to ~30 px in a smooth field, kept because every full frame has had it.) An Earth or Moon disc in
the field adds its surface brightness over the pixels whose direction lies within its angular
radius, blurred by the PSF. A Sun inside its exclusion cone floods the frame (washout: four full
wells per second of exposure). The field feeds the background noise maps
(:meth:`emulator.sensor.detector.Detector.lit_noise_maps`).

A full frame evaluates it everywhere (:meth:`StrayLight.parts` then :meth:`StrayLight.field`);
a windowed frame only in its windows (:meth:`StrayLight.field_in`), with the same physics.
"""

from __future__ import annotations

from typing import NamedTuple

import cv2
import numpy as np

from emulator.sensor.camera import Camera
from emulator.sensor.model import SensorModel
from emulator.sensor.render_kernels import glare_in_boxes, glare_levels
from emulator.sensor.sky import BodyStatus, BodyView

__all__ = ["DISC_CELL_PX", "GRID", "LightParts", "StrayLight"]

DISC_CELL_PX = 16
"""Coarse cell (px) of the search for the pixels an Earth or Moon disc covers (:meth:`StrayLight.disc_patch`)."""

GRID = 17
"""Glare grid points per side."""

_GLARE_FLOOR_RAD = float(np.deg2rad(10.0))
"""The angle (from a body's centre or limb) below which glare grows no more."""

Box = tuple[int, int, int, int]
"""``(y0, y1, x0, x1)``: rows ``y0:y1`` and columns ``x0:x1`` of the detector."""


class LightParts(NamedTuple):
    """The small pieces of a full-frame stray-light field (see :meth:`StrayLight.parts`)."""

    coarse: np.ndarray                      # (17, 17) float32 glare, e-/s/px
    discs: list[tuple[Box, np.ndarray]]     # blurred disc patches, e-/s/px
    washout: np.float32 | None              # the washout level, e-/s/px, or None


class StrayLight:
    """The stray-light field of one camera + sensor (pixel and grid directions cached)."""

    def __init__(self, camera: Camera, sensor: SensorModel) -> None:
        self.camera, self.sensor = camera, sensor
        self._dirs: np.ndarray | None = None
        self._grid: np.ndarray | None = None

    def pixel_dirs(self) -> np.ndarray:
        """Unit directions (H*W, 3) float32 of every pixel centre, cached."""
        if self._dirs is None:
            cam = self.camera
            yy, xx = np.mgrid[0:cam.height, 0:cam.width]
            self._dirs = cam.unproject(np.stack([xx.ravel(), yy.ravel()], 1)).astype(np.float32)
        return self._dirs

    def grid_dirs(self) -> np.ndarray:
        """Directions of the 17 x 17 glare grid (pixel corners and every 64th edge), cached."""
        if self._grid is None:
            cam = self.camera
            gxx, gyy = np.meshgrid(np.linspace(-0.5, cam.width - 0.5, GRID), np.linspace(-0.5, cam.height - 0.5, GRID))
            self._grid = cam.unproject(np.stack([gxx.ravel(), gyy.ravel()], 1))
        return self._grid

    def disc_box(self, view: BodyView) -> Box | None:
        """The smallest box of coarse cells (plus the blur's reach) that can hold any pixel of a
        body's disc, or None: a grid every ``DISC_CELL_PX`` pixels is tested against the radius
        enlarged by more than a cell's angular reach, so no disc pixel lies outside the box."""
        cam, s = self.camera, self.sensor
        h, w = cam.height, cam.width
        cell = DISC_CELL_PX
        coarse = self.pixel_dirs().reshape(h, w, 3)[cell // 2::cell, cell // 2::cell]
        reach = 2.0 * cell / cam.focal_length_px  # > a cell's half-diagonal at the widest pixel scale
        near = coarse @ view.v_sensor.astype(np.float32) >= np.cos(min(view.radius_rad + reach, np.pi))
        if not np.any(near):
            return None
        rows, cols = np.flatnonzero(near.any(axis=1)), np.flatnonzero(near.any(axis=0))
        pad = cell + int(np.ceil(4.0 * s.psf_sigma_px)) + 2
        return (max(int(rows[0]) * cell - pad, 0), min((int(rows[-1]) + 1) * cell + pad, h),
                max(int(cols[0]) * cell - pad, 0), min((int(cols[-1]) + 1) * cell + pad, w))

    def disc_patch(self, view: BodyView, region: Box | None = None,
                   box: Box | None = None) -> tuple[Box, np.ndarray] | None:
        """A body's disc on the detector, blurred by the PSF: ``((y0, y1, x0, x1), patch)`` over
        its :meth:`disc_box` (``box``, when already known), or None; with ``region``, the same
        disc over the part of that box inside ``region`` only.

        The per-pixel test (pixel direction within the disc's angular radius) runs only inside
        the box, so the result equals the full-frame test and a disc just grazing the field
        costs ~0.1 ms, not ~30 ms (full-frame mask and blur). In a region the mask is evaluated
        over the region grown by the blur's reach, so the blur inside it is the whole box's.
        """
        cam = self.camera
        box = self.disc_box(view) if box is None else box
        if box is None:
            return None
        y0, y1, x0, x1 = box
        if region is not None:
            blur = int(np.ceil(4.0 * self.sensor.psf_sigma_px)) + 2
            ry0, ry1, rx0, rx1 = region
            inner = (max(y0, ry0), min(y1, ry1), max(x0, rx0), min(x1, rx1))
            if inner[0] >= inner[1] or inner[2] >= inner[3]:
                return None
            y0, y1 = max(y0, inner[0] - blur), min(y1, inner[1] + blur)
            x0, x1 = max(x0, inner[2] - blur), min(x1, inner[3] + blur)
        dirs = self.pixel_dirs().reshape(cam.height, cam.width, 3)
        inside = dirs[y0:y1, x0:x1] @ view.v_sensor.astype(np.float32) >= np.cos(view.radius_rad)
        if not np.any(inside):
            return None
        patch = cv2.GaussianBlur(inside.astype(np.float32), (0, 0), self.sensor.psf_sigma_px)
        if region is None:
            return (y0, y1, x0, x1), patch
        iy0, iy1, ix0, ix1 = inner
        return inner, patch[iy0 - y0:iy1 - y0, ix0 - x0:ix1 - x0]

    def glare_grid(self, bodies: BodyStatus) -> np.ndarray:
        """The glare of the three bodies on the 17 x 17 grid (e-/s/px), float32."""
        s = self.sensor
        grid_dirs = self.grid_dirs()
        levels = np.array([bodies.sunlit_fraction * s.sun_glare_e_s_px, 1.0 * s.earth_glare_e_s_px,
                           1.0 * s.moon_glare_e_s_px])
        return glare_levels(grid_dirs @ bodies.sun.v_sensor, grid_dirs @ bodies.earth.v_sensor,
                            grid_dirs @ bodies.moon.v_sensor, float(bodies.earth.radius_rad),
                            float(bodies.moon.radius_rad), levels, float(s.glare_reference_rad),
                            _GLARE_FLOOR_RAD).reshape(GRID, GRID)

    def _discs(self, bodies: BodyStatus) -> list[tuple[Box, np.ndarray]]:
        s, cam = self.sensor, self.camera
        discs = []
        for view, mag in ((bodies.earth, s.earth_disc_mag_arcsec2), (bodies.moon, s.moon_disc_mag_arcsec2)):
            if view.in_fov:
                patch = self.disc_patch(view)
                if patch is not None:
                    box, disc = patch
                    discs.append((box, disc * np.float32(s.surface_e_s_px(mag, cam))))
        return discs

    def _washout(self, bodies: BodyStatus, exposure_s: float) -> np.float32 | None:
        return np.float32(4.0 * self.sensor.full_well_e / min(exposure_s, 1.0)) if bodies.sun.excluded else None

    def parts(self, bodies: BodyStatus, exposure_s: float) -> LightParts:
        """The small pieces of the full-frame field: the glare grid, the blurred disc patches and
        the washout level (the Python-heavy part, kept on the frame's thread: the worker would
        wait for the interpreter between each of its many small steps)."""
        return LightParts(self.glare_grid(bodies), self._discs(bodies), self._washout(bodies, exposure_s))

    def field(self, parts: LightParts, out: np.ndarray | None = None) -> np.ndarray:
        """The full-resolution field (e-/s/px, float32) from :meth:`parts` (a few large passes)."""
        coarse, discs, washout = parts
        cam = self.camera
        light = cv2.resize(coarse, (cam.width, cam.height), dst=out, interpolation=cv2.INTER_LINEAR)
        for (y0, y1, x0, x1), disc in discs:
            light[y0:y1, x0:x1] += disc
        if washout is not None:
            light += washout
        return light

    def full_field(self, bodies: BodyStatus, exposure_s: float) -> np.ndarray:
        """The full-resolution field of ``bodies`` (e-/s/px, float32), in one call."""
        return self.field(self.parts(bodies, exposure_s))

    def field_in(self, bodies: BodyStatus, exposure_s: float, boxes: np.ndarray,
                 glare: np.ndarray | None = None) -> np.ndarray:
        """The field (e-/s/px, float32) at the pixels of each box ``(x0, y0, x1, y1)`` (rows of an
        int64 array), one box after the other (row-major within a box), computed there only: the
        glare grid interpolated bilinearly as :meth:`field` does, the discs over the boxes they
        touch, the washout (``glare``: the bodies' :meth:`glare_grid`, if already known)."""
        cam, s = self.camera, self.sensor
        rows = boxes.tolist()
        sizes = [(x1 - x0) * (y1 - y0) for x0, y0, x1, y1 in rows]
        light = np.empty(sum(sizes), np.float32)
        glare_in_boxes(self.glare_grid(bodies) if glare is None else glare, boxes, cam.height, cam.width, light)
        for view, mag in ((bodies.earth, s.earth_disc_mag_arcsec2), (bodies.moon, s.moon_disc_mag_arcsec2)):
            disc_box = self.disc_box(view) if view.in_fov else None
            if disc_box is None:
                continue
            starts = np.concatenate([[0], np.cumsum(sizes)])
            level = np.float32(s.surface_e_s_px(mag, cam))
            for k, (x0, y0, x1, y1) in enumerate(rows):
                patch = self.disc_patch(view, (y0, y1, x0, x1), disc_box)
                if patch is not None:
                    (py0, py1, px0, px1), disc = patch
                    here = light[starts[k]:starts[k + 1]].reshape(y1 - y0, x1 - x0)
                    here[py0 - y0:py1 - y0, px0 - x0:px1 - x0] += disc * level
        washout = self._washout(bodies, exposure_s)
        if washout is not None:
            light += washout
        return light
