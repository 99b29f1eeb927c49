"""Star-tracker optics: pinhole projection with Brown–Conrady distortion.

Sensor frame: +Z boresight, +X toward increasing column, +Y toward increasing row; pixel
(x, y) = (column, row), centre of pixel (r, c) at (c, r). A direction ``v`` has ideal
(normalised) image coordinates ``(a, b) = (v_x / v_z, v_y / v_z)``; Brown–Conrady distortion
(the OpenCV convention) moves them to

    r2 = a^2 + b^2,  g = 1 + k1 r2 + k2 r2^2 + k3 r2^3
    a_d = a g + 2 p1 a b + p2 (r2 + 2 a^2)
    b_d = b g + p1 (r2 + 2 b^2) + 2 p2 a b

and the pixel is ``x = cx + f a_d``, ``y = cy + f b_d`` with ``f`` the focal length in pixels.
:meth:`Camera.unproject` inverts this by Newton's method to better than 1e-9 px.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from emulator.sensor.camera_kernels import pinhole_project

__all__ = ["Camera", "PRESETS"]

_NEWTON_TOL = 1e-12  # in normalised units: 1e-12 * f (< 1e4 px) = 1e-8 px


@dataclass(frozen=True)
class Camera:
    """A pinhole camera with optional Brown–Conrady distortion.

    Attributes:
        width, height: detector size in pixels.
        focal_length_px: focal length expressed in pixels.
        pixel_pitch_m: pixel size (for photometry and reporting the focal length in mm).
        cx, cy: principal point in pixels; ``None`` puts it at the detector centre.
        k1, k2, k3: radial distortion coefficients (OpenCV convention, normalised coordinates).
        p1, p2: tangential (decentring) distortion coefficients.
    """

    width: int
    height: int
    focal_length_px: float
    pixel_pitch_m: float = 5.5e-6
    cx: float | None = None
    cy: float | None = None
    k1: float = 0.0
    k2: float = 0.0
    k3: float = 0.0
    p1: float = 0.0
    p2: float = 0.0

    def __post_init__(self) -> None:
        if int(self.width) != self.width or int(self.height) != self.height:
            raise ValueError(f"width and height must be integers, got {self.width}x{self.height}")
        if int(self.width) < 8 or int(self.height) < 8:
            raise ValueError(f"width and height must be >= 8 px, got {self.width}x{self.height}")
        if not (np.isfinite(self.focal_length_px) and self.focal_length_px > 0):
            raise ValueError(f"focal_length_px must be finite and > 0, got {self.focal_length_px}")
        if not (np.isfinite(self.pixel_pitch_m) and 0 < self.pixel_pitch_m < 1e-3):
            raise ValueError(f"pixel_pitch_m must be in (0, 1e-3) m, got {self.pixel_pitch_m}")
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))
        if self.cx is None:
            object.__setattr__(self, "cx", (self.width - 1) / 2.0)
        if self.cy is None:
            object.__setattr__(self, "cy", (self.height - 1) / 2.0)
        for name, lo, hi in (("cx", -0.5, self.width - 0.5), ("cy", -0.5, self.height - 0.5)):
            value = getattr(self, name)
            if not (np.isfinite(value) and lo <= value <= hi):
                raise ValueError(f"{name} must be on the detector, in [{lo}, {hi}] px, got {value}")
        for name in ("k1", "k2", "k3", "p1", "p2"):
            value = getattr(self, name)
            if not (np.isfinite(value) and abs(value) <= 10.0):
                raise ValueError(f"{name} must be finite with |{name}| <= 10, got {value}")
        if self.has_distortion:
            with np.errstate(all="ignore"):
                self._check_invertible()
        fx, fy = self.fov_deg
        if not (0.0 < fx < 180.0 and 0.0 < fy < 180.0):
            raise ValueError(f"field of view must be in (0, 180) deg, got {fx:.3f} x {fy:.3f} deg")

    # -- construction -------------------------------------------------------------------

    @classmethod
    def from_fov(cls, width: int, height: int, fov_deg: float, **kw: float) -> Camera:
        """A camera whose horizontal field of view (edge to edge of the detector) is ``fov_deg``.

        The focal length is that of the pinhole; distortion keywords (``k1`` ...) are passed on.
        """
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

    # -- geometry -----------------------------------------------------------------------

    @cached_property  # the fields are frozen: computed once per camera (it is asked per star batch)
    def has_distortion(self) -> bool:
        return any(getattr(self, n) != 0.0 for n in ("k1", "k2", "k3", "p1", "p2"))

    @property
    def focal_length_m(self) -> float:
        return self.focal_length_px * self.pixel_pitch_m

    @property
    def fov_deg(self) -> tuple[float, float]:
        """Horizontal and vertical field of view, edge to edge through the principal point, in degrees."""
        if not self.has_distortion:
            fx = 2 * np.degrees(np.arctan(self.width / 2.0 / self.focal_length_px))
            fy = 2 * np.degrees(np.arctan(self.height / 2.0 / self.focal_length_px))
            return float(fx), float(fy)
        edges = np.array([[-0.5, self.cy], [self.width - 0.5, self.cy],
                          [self.cx, -0.5], [self.cx, self.height - 0.5]])
        ang = np.arccos(np.clip(self.unproject(edges)[:, 2], -1.0, 1.0))
        return float(np.degrees(ang[0] + ang[1])), float(np.degrees(ang[2] + ang[3]))

    @cached_property
    def half_diagonal_rad(self) -> float:
        """Angle from the boresight to the farthest point of the detector."""
        if not self.has_distortion:
            dx = max(self.cx + 0.5, self.width - 0.5 - self.cx)
            dy = max(self.cy + 0.5, self.height - 0.5 - self.cy)
            return float(np.arctan(np.hypot(dx, dy) / self.focal_length_px))
        border = self._border_points(65)
        return float(np.max(np.arccos(np.clip(self.unproject(border)[:, 2], -1.0, 1.0))))

    def distort(self, ab: np.ndarray) -> np.ndarray:
        """Distorted normalised coordinates (N, 2) of ideal normalised coordinates (N, 2)."""
        ab = np.atleast_2d(np.asarray(ab, dtype=float))
        a, b = ab[:, 0], ab[:, 1]
        r2 = a * a + b * b
        g = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3))
        ad = a * g + 2.0 * self.p1 * a * b + self.p2 * (r2 + 2.0 * a * a)
        bd = b * g + self.p1 * (r2 + 2.0 * b * b) + 2.0 * self.p2 * a * b
        return np.stack([ad, bd], axis=1)

    def undistort(self, ab_d: np.ndarray) -> np.ndarray:
        """Ideal normalised coordinates of distorted ones (Newton's method on :meth:`distort`)."""
        target = np.atleast_2d(np.asarray(ab_d, dtype=float))
        if not self.has_distortion:
            return target.copy()
        ab = target.copy()
        with np.errstate(all="ignore"):
            self._newton(ab, target)
        return ab

    def _newton(self, ab: np.ndarray, target: np.ndarray) -> None:
        for _ in range(50):
            err = self.distort(ab) - target
            j = self._jacobian(ab)
            det = j[:, 0, 0] * j[:, 1, 1] - j[:, 0, 1] * j[:, 1, 0]
            da = (j[:, 1, 1] * err[:, 0] - j[:, 0, 1] * err[:, 1]) / det
            db = (-j[:, 1, 0] * err[:, 0] + j[:, 0, 0] * err[:, 1]) / det
            ab[:, 0] -= da
            ab[:, 1] -= db
            if not np.any(np.abs(da) + np.abs(db) >= _NEWTON_TOL):
                break

    def _jacobian(self, ab: np.ndarray) -> np.ndarray:
        a, b = ab[:, 0], ab[:, 1]
        r2 = a * a + b * b
        g = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3))
        dg = self.k1 + r2 * (2.0 * self.k2 + 3.0 * self.k3 * r2)  # dg/d(r2)
        j = np.empty((len(a), 2, 2))
        j[:, 0, 0] = g + 2 * a * a * dg + 2 * self.p1 * b + 6 * self.p2 * a
        j[:, 0, 1] = 2 * a * b * dg + 2 * self.p1 * a + 2 * self.p2 * b
        j[:, 1, 0] = 2 * a * b * dg + 2 * self.p1 * a + 2 * self.p2 * b
        j[:, 1, 1] = g + 2 * b * b * dg + 6 * self.p1 * b + 2 * self.p2 * a
        return j

    def project(self, v_sensor: np.ndarray) -> np.ndarray:
        """Pixel coordinates (N, 2) of sensor-frame directions (N, 3).

        NaN behind the camera, and (with distortion) outside the region where the distortion
        polynomial is one-to-one (well beyond the detector).
        """
        v = np.atleast_2d(np.asarray(v_sensor, dtype=float))
        if v.shape[-1] != 3:
            raise ValueError(f"v_sensor must have shape (N, 3), got {v.shape}")
        if not self.has_distortion:  # the same arithmetic in one compiled pass (the same bits)
            return pinhole_project(np.ascontiguousarray(v), float(self.focal_length_px), float(self.cx),
                                   float(self.cy))
        with np.errstate(divide="ignore", invalid="ignore"):
            z = np.where(v[:, 2] > 0, v[:, 2], np.nan)
            ab = np.stack([v[:, 0] / z, v[:, 1] / z], axis=1)
        if self.has_distortion:
            r2 = np.sum(ab * ab, axis=1)
            ab = self.distort(ab)
            ab[~(r2 <= self._valid_r2)] = np.nan
        return np.stack([self.cx + self.focal_length_px * ab[:, 0],
                         self.cy + self.focal_length_px * ab[:, 1]], axis=1)

    def unproject(self, xy: np.ndarray) -> np.ndarray:
        """Sensor-frame unit vectors (N, 3) of pixel coordinates (N, 2)."""
        xy = np.atleast_2d(np.asarray(xy, dtype=float))
        if xy.shape[-1] != 2:
            raise ValueError(f"xy must have shape (N, 2), got {xy.shape}")
        ab_d = np.stack([(xy[:, 0] - self.cx) / self.focal_length_px,
                         (xy[:, 1] - self.cy) / self.focal_length_px], axis=1)
        ab = self.undistort(ab_d)
        v = np.concatenate([ab, np.ones((len(ab), 1))], axis=1)
        return v / np.linalg.norm(v, axis=1, keepdims=True)

    def in_image(self, xy: np.ndarray, margin_px: float = 0.0) -> np.ndarray:
        """True where pixel coordinates fall on the detector (pixel edges at -0.5 and W-0.5).

        A positive ``margin_px`` shrinks the accepted area, a negative one grows it.
        """
        xy = np.atleast_2d(xy)
        return (
            (xy[:, 0] >= -0.5 + margin_px) & (xy[:, 0] <= self.width - 0.5 - margin_px)
            & (xy[:, 1] >= -0.5 + margin_px) & (xy[:, 1] <= self.height - 0.5 - margin_px)
        )

    def in_fov(self, v_sensor: np.ndarray, margin_px: float = 0.0) -> np.ndarray:
        """True where directions project onto the detector."""
        xy = self.project(v_sensor)
        return np.isfinite(xy[:, 0]) & self.in_image(xy, margin_px)

    # -- validation helpers -------------------------------------------------------------

    def _border_points(self, n: int) -> np.ndarray:
        xs = np.linspace(-0.5, self.width - 0.5, n)
        ys = np.linspace(-0.5, self.height - 0.5, n)
        return np.concatenate([
            np.stack([xs, np.full(n, -0.5)], 1), np.stack([xs, np.full(n, self.height - 0.5)], 1),
            np.stack([np.full(n, -0.5), ys], 1), np.stack([np.full(n, self.width - 0.5), ys], 1),
        ])

    @property
    def _valid_r2(self) -> float:
        return self.__dict__.get("_valid_r2_cache", np.inf)

    def _check_invertible(self) -> None:
        """Require a one-to-one distortion over the detector plus a 50 % margin."""
        dx = max(self.cx + 0.5, self.width - 0.5 - self.cx) / self.focal_length_px
        dy = max(self.cy + 0.5, self.height - 0.5 - self.cy) / self.focal_length_px
        # distorted corner radius -> search ideal radius out to 2x that (generous)
        r_max = 2.0 * np.hypot(dx, dy)
        g = np.linspace(-r_max, r_max, 81)
        ab = np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2)
        j = self._jacobian(ab)
        det = j[:, 0, 0] * j[:, 1, 1] - j[:, 0, 1] * j[:, 1, 0]
        r2 = np.sum(ab * ab, axis=1)
        bad = det <= 0.05
        valid_r2 = float(np.min(r2[bad])) if np.any(bad) else float(r_max * r_max)
        object.__setattr__(self, "_valid_r2_cache", valid_r2 * 0.98)
        corners = self.undistort(np.array([[-dx, -dy], [dx, -dy], [-dx, dy], [dx, dy]]))
        ok = np.allclose(self.distort(corners), [[-dx, -dy], [dx, -dy], [-dx, dy], [dx, dy]],
                         atol=1e-9)
        if not ok or np.max(np.sum(corners * corners, axis=1)) * 1.5 ** 2 > valid_r2:
            raise ValueError(
                "distortion (k1, k2, k3, p1, p2) must be one-to-one over the detector plus a 50 % "
                f"margin; got k=({self.k1}, {self.k2}, {self.k3}), p=({self.p1}, {self.p2}) which "
                "folds over inside that region"
            )


def _paper() -> Camera:
    """The seed paper's sensor (Yan et al. 2021): 1024 x 1024 px, 12 x 12 deg, 5.5 um pixels
    (pixel pitch is our assumption, the paper gives only the format and FOV); no distortion."""
    return Camera.from_fov(1024, 1024, 12.0, pixel_pitch_m=5.5e-6)


def _sagitta() -> Camera:
    """Arcsec Sagitta. Assumptions (no public ICD): CMV4000 detector 2048 x 2048 px at
    5.5 um (ams datasheet), 25.6 deg FOV (arcsec.space product page: 25.6 deg circular)
    taken as the diagonal, i.e. 25.6/sqrt(2) deg edge to edge; binned 2x2 to 1024 x 1024
    (11 um effective pixels) is our assumption for the emulator; no distortion modelled."""
    return Camera.from_fov(1024, 1024, 25.6 / np.sqrt(2), pixel_pitch_m=11.0e-6)


def _st16rt2() -> Camera:
    """Sinclair/Rocket Lab ST-16RT2. Assumptions: 2592 x 1944 px at 2.2 um (Aptina MT9P031,
    named in Sinclair's ST-16 papers), 7.5 x 10 deg FOV (datasheet: 'FOV 7.5 x 10 deg'),
    binned 2x2 to 1296 x 972 px (4.4 um effective pixels) for the emulator; no distortion."""
    return Camera.from_fov(1296, 972, 10.0, pixel_pitch_m=4.4e-6)


PRESETS = {"paper": _paper, "sagitta": _sagitta, "st16rt2": _st16rt2}
