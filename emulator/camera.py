"""Star-tracker optics: pinhole projection between sensor-frame unit vectors and pixels.

Sensor frame: +Z boresight, +X toward increasing column, +Y toward increasing row; pixel
(x, y) = (column, row), centre of pixel (r, c) at (c, r). A direction ``v`` lands at
``x = cx + f * v_x / v_z``, ``y = cy + f * v_y / v_z`` with ``f`` the focal length in pixels.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Camera", "PRESETS"]


@dataclass(frozen=True)
class Camera:
    """A pinhole camera.

    Attributes:
        width, height: detector size in pixels.
        focal_length_px: focal length expressed in pixels.
        pixel_pitch_m: pixel size (for photometry and reporting the focal length in mm).
        cx, cy: principal point in pixels; ``None`` puts it at the detector centre.
    """

    width: int
    height: int
    focal_length_px: float
    pixel_pitch_m: float = 5.5e-6
    cx: float | None = None
    cy: float | None = None

    def __post_init__(self) -> None:
        if int(self.width) < 8 or int(self.height) < 8:
            raise ValueError(f"width and height must be >= 8 px, got {self.width}x{self.height}")
        if not (np.isfinite(self.focal_length_px) and self.focal_length_px > 0):
            raise ValueError(f"focal_length_px must be > 0, got {self.focal_length_px}")
        if not (np.isfinite(self.pixel_pitch_m) and self.pixel_pitch_m > 0):
            raise ValueError(f"pixel_pitch_m must be > 0, got {self.pixel_pitch_m}")
        if self.cx is None:
            object.__setattr__(self, "cx", (self.width - 1) / 2.0)
        if self.cy is None:
            object.__setattr__(self, "cy", (self.height - 1) / 2.0)

    @classmethod
    def from_fov(cls, width: int, height: int, fov_deg: float, **kw: float) -> Camera:
        """A camera whose horizontal field of view (edge to edge of the detector) is ``fov_deg``."""
        if not (np.isfinite(fov_deg) and 0.0 < fov_deg < 180.0):
            raise ValueError(f"fov_deg must be in (0, 180) deg, got {fov_deg}")
        f = (width / 2.0) / np.tan(np.deg2rad(fov_deg) / 2.0)
        return cls(width, height, f, **kw)

    @classmethod
    def preset(cls, name: str) -> Camera:
        """A named camera: one of :data:`PRESETS`."""
        try:
            return PRESETS[name]()
        except KeyError:
            raise ValueError(f"unknown camera preset {name!r}; known: {sorted(PRESETS)}") from None

    @property
    def fov_deg(self) -> tuple[float, float]:
        """Horizontal and vertical field of view, edge to edge, in degrees."""
        fx = 2 * np.degrees(np.arctan(self.width / 2.0 / self.focal_length_px))
        fy = 2 * np.degrees(np.arctan(self.height / 2.0 / self.focal_length_px))
        return float(fx), float(fy)

    @property
    def half_diagonal_rad(self) -> float:
        """Angle from the boresight to the farthest detector corner."""
        dx = max(self.cx + 0.5, self.width - 0.5 - self.cx)
        dy = max(self.cy + 0.5, self.height - 0.5 - self.cy)
        return float(np.arctan(np.hypot(dx, dy) / self.focal_length_px))

    def project(self, v_sensor: np.ndarray) -> np.ndarray:
        """Pixel coordinates (N, 2) of sensor-frame directions (N, 3); NaN behind the camera."""
        v = np.atleast_2d(np.asarray(v_sensor, dtype=float))
        with np.errstate(divide="ignore", invalid="ignore"):
            z = np.where(v[:, 2] > 0, v[:, 2], np.nan)
            x = self.cx + self.focal_length_px * v[:, 0] / z
            y = self.cy + self.focal_length_px * v[:, 1] / z
        return np.stack([x, y], axis=1)

    def unproject(self, xy: np.ndarray) -> np.ndarray:
        """Sensor-frame unit vectors (N, 3) of pixel coordinates (N, 2)."""
        xy = np.atleast_2d(np.asarray(xy, dtype=float))
        v = np.stack(
            [(xy[:, 0] - self.cx) / self.focal_length_px,
             (xy[:, 1] - self.cy) / self.focal_length_px,
             np.ones(len(xy))], axis=1)
        return v / np.linalg.norm(v, axis=1, keepdims=True)

    def in_image(self, xy: np.ndarray, margin_px: float = 0.0) -> np.ndarray:
        """True where pixel coordinates fall on the detector (pixel edges at -0.5 and W-0.5)."""
        xy = np.atleast_2d(xy)
        return (
            (xy[:, 0] >= -0.5 + margin_px) & (xy[:, 0] <= self.width - 0.5 - margin_px)
            & (xy[:, 1] >= -0.5 + margin_px) & (xy[:, 1] <= self.height - 0.5 - margin_px)
        )

    def in_fov(self, v_sensor: np.ndarray, margin_px: float = 0.0) -> np.ndarray:
        """True where directions project onto the detector."""
        xy = self.project(v_sensor)
        return np.isfinite(xy[:, 0]) & self.in_image(xy, margin_px)


def _paper() -> Camera:
    """The seed paper's sensor (Yan et al. 2021): 1024 x 1024 px, 12 x 12 deg."""
    return Camera.from_fov(1024, 1024, 12.0, pixel_pitch_m=5.5e-6)


def _sagitta() -> Camera:
    """Arcsec Sagitta. Assumptions (no public ICD): CMV4000 detector 2048 x 2048 px at
    5.5 um (ams datasheet), 25.6 deg FOV (arcsec.space product page: 25.6 deg circular)
    taken as edge to edge; binned 2x2 to 1024 x 1024 is our assumption for the emulator."""
    return Camera.from_fov(1024, 1024, 25.6 / np.sqrt(2), pixel_pitch_m=11.0e-6)


def _st16rt2() -> Camera:
    """Sinclair/Rocket Lab ST-16RT2. Assumptions: 2592 x 1944 px at 2.2 um (Aptina MT9P031,
    named in Sinclair's ST-16 papers), 7.5 x 10 deg FOV (datasheet: 'FOV 7.5 x 10 deg'),
    binned 2x2 to 1296 x 972 px for the emulator."""
    return Camera.from_fov(1296, 972, 10.0, pixel_pitch_m=4.4e-6)


PRESETS = {"paper": _paper, "sagitta": _sagitta, "st16rt2": _st16rt2}
