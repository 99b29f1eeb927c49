"""A physically based star-field renderer, one frame as one pipeline: photons -> electrons -> ADU.

Per frame (all draws from the ``rng`` passed in; the fixed pattern from the ``seed``):

1. background (:mod:`~emulator.sensor.background_field`): dark current with hot pixels, sky,
   stray light from bright bodies near the field (:mod:`~emulator.sensor.stray_light`:
   glare, Earth/Moon discs, a washed-out frame when the Sun is in its exclusion cone) through
   the detector's PRNU, DSNU, bias and read noise (:mod:`~emulator.sensor.detector`), in ADU,
   clipped at the full well; drawn ahead on a worker thread when foreseeable;
2. stars (:mod:`~emulator.sensor.psf`): photometry (:mod:`~emulator.sensor.model`), the
   pixel-integrated PSF with smear, rolling shutter and defocus, exact Poisson photo-electrons
   through the PRNU, added in ADU and clipped at the full well;
3. cosmic-ray hits (:meth:`~emulator.sensor.detector.Detector.add_cosmic_rays`);
4. the ADC: to the nearest code, clipped to ``adc_bits`` (:mod:`~emulator.sensor.render_kernels`).

``windows`` renders a windowed readout (a tracking star tracker's): only the window pixels, with
the same per-pixel physics and noise statistics; the image is still full size, zero outside the
windows. The same scenario, seed and sequence of calls give the same bits.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, fields

import numpy as np

from emulator.sensor.background_field import LIT_CACHE_RAD, BackgroundField
from emulator.sensor.camera import Camera
from emulator.sensor.detector import Detector
from emulator.sensor.model import SENSOR_PRESETS, ZERO_POINT_HP, SensorModel
from emulator.sensor.noise import SEED_BOUND
from emulator.sensor.psf import StarImager, pixel_psf
from emulator.sensor.render_kernels import digitise, digitise_boxes
from emulator.sensor.sky import BodyStatus, StarsInView
from emulator.sensor.stray_light import StrayLight
from emulator.sensor.windows import Window, merged_boxes

__all__ = ["LIT_CACHE_RAD", "SENSOR_PRESETS", "ZERO_POINT_HP", "RenderResult", "Renderer", "SensorModel",
           "StarTruth", "pixel_psf"]

_NO_BOXES = np.zeros((0, 4), np.int64)


@dataclass(frozen=True, eq=False)
class StarTruth:
    """Rendered stars: catalogue ids, true centroids (px, at the star's mid-exposure), mean electrons."""

    ids: np.ndarray
    xy: np.ndarray
    electrons: np.ndarray
    mag: np.ndarray

    def __len__(self) -> int:
        return len(self.ids)


@dataclass(frozen=True, eq=False)
class RenderResult:
    """The image (H, W) uint16 and the truth behind it.

    ``truth`` lists every star in view (windowed or not); ``cosmic_ray_xy`` the hits on the
    pixels rendered; ``windows`` the merged ``(x0, y0, x1, y1)`` boxes of a windowed frame
    (the only pixels rendered; all others are 0), or None for a full frame.
    """

    image: np.ndarray
    truth: StarTruth
    exposure_s: float
    cosmic_ray_xy: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    washed_out: bool = False
    windows: tuple[Window, ...] | None = None


class Renderer:
    """Renders frames of one camera + sensor; the fixed pattern is drawn once from ``seed``."""

    def __init__(self, camera: Camera, sensor: SensorModel, seed: int) -> None:
        if not isinstance(camera, Camera) or not isinstance(sensor, SensorModel):
            raise ValueError("camera must be a Camera and sensor a SensorModel")
        self.camera, self.sensor, self.seed = camera, sensor, int(seed)
        self.detector = Detector(camera, sensor, self.seed)
        self.stray_light = StrayLight(camera, sensor)
        self.background = BackgroundField(self.detector, self.stray_light)
        self.stars = StarImager(camera, sensor)
        self.reuse_window_image = False
        """True: a windowed frame's image is one buffer, reused (only the last frame's windows are
        zeroed again), valid until the next :meth:`render`: for a caller that is done with each
        image before it renders the next (the simulation without ``keep_images``). A fresh
        2 MB zeroed image per frame cost ~0.3 ms (glibc serves it from the heap and clears it)."""
        self._window_image: tuple[np.ndarray, np.ndarray] | None = None  # (image, its windows)

    def twin(self) -> Renderer:
        """A renderer of the same camera, sensor and fixed pattern (shared, read-only) with caches
        and worker of its own: its frames are those a fresh ``Renderer(camera, sensor, seed)``
        would render, and rendering with it does not change this renderer's next bits (e.g. the
        periodic full frames an ``--images`` recording keeps while the tracker reads windows).
        It draws nothing ahead on the worker: its frames are occasional."""
        other = object.__new__(Renderer)
        other.camera, other.sensor, other.seed = self.camera, self.sensor, self.seed
        other.detector, other.stray_light, other.stars = self.detector, self.stray_light, self.stars
        other.background = BackgroundField(self.detector, self.stray_light, ahead=False)
        other.reuse_window_image, other._window_image = False, None  # its images are kept
        return other

    # the detector's fixed pattern, as it has always been reachable
    @property
    def prnu_map(self) -> np.ndarray:
        return self.detector.prnu_map

    @property
    def dsnu_map(self) -> np.ndarray:
        return self.detector.dsnu_map

    @property
    def hot_pixels(self) -> np.ndarray:
        return self.detector.hot_pixels

    @property
    def dead_pixels(self) -> np.ndarray:
        return self.detector.dead_pixels

    def background_e(self, exposure_s: float, extra_e_s: np.ndarray | float = 0.0) -> np.ndarray:
        """Mean background electrons per pixel (dark, hot pixels, sky, ``extra_e_s`` light)."""
        return self.detector.background_e(exposure_s, extra_e_s)

    def prepare(self, exposure_s: float) -> None:
        """Build the per-exposure maps and buffers now, so the first frame of a real-time run
        costs what every other frame costs."""
        self.background.prepare(float(exposure_s))

    def render(
        self,
        stars: StarsInView,
        *,
        rng: np.random.Generator,
        rate_sensor_rad_s: np.ndarray | None = None,
        exposure_s: float | None = None,
        bodies: BodyStatus | None = None,
        cosmic_rays: bool = True,
        windows: Sequence[tuple[int, int, int, int]] | None = None,
        window_rows: np.ndarray | None = None,
    ) -> RenderResult:
        """One frame of ``stars`` (apparent sensor-frame directions at mid-exposure).

        ``rate_sensor_rad_s`` is the sensor's angular velocity in its own frame (smear);
        ``exposure_s`` overrides the sensor's exposure; ``bodies`` adds stray light and discs;
        ``windows`` (``(x0, y0, x1, y1)`` half-open pixel boxes, clipped and merged) renders those
        pixels only (:mod:`emulator.sensor.windows`); None is the full frame. ``window_rows``: the
        same ``windows`` (a tuple of 4-tuples) as an int64 (N, 4) array, row for row (a readout
        plan's boxes), spares converting them (see :func:`emulator.sensor.windows.merged_boxes`).
        """
        t_exp, rate = self._check(stars, rng, rate_sensor_rad_s, exposure_s)
        cam = self.camera
        if windows is None:
            boxes = n_px = merged = None
        else:  # merged, int64 rows; their pixels; as a tuple of tuples
            boxes, n_px, merged = merged_boxes(windows, cam.width, cam.height, window_rows)
        # 1. background: electrons of dark, sky and stray light -> ADU with read noise
        frame, sat_adu = self.background.draw(int(rng.integers(0, SEED_BOUND)), t_exp, bodies, boxes, n_px)
        # 2. stars: photons -> photo-electrons (Poisson) -> ADU, into the frame
        truth_xy, electrons = self.stars.add(frame, self.detector.prnu_map, stars, rate, t_exp, rng, sat_adu, boxes)
        # 3. cosmic rays, 4. the ADC
        cr_xy = (self.detector.add_cosmic_rays(frame, t_exp, rng, sat_adu, windowed=boxes is not None)
                 if cosmic_rays else np.zeros((0, 2)))
        if boxes is None:
            image = digitise(frame, self.sensor.adc_max)
        else:
            image, clear = self._window_buffer(frame.shape, boxes)
            digitise_boxes(frame, boxes, self.sensor.adc_max, image, clear)
            if len(cr_xy):
                cr_xy = cr_xy[_inside(cr_xy, boxes)]
        self.background.prefetch(rng)  # the next frame's field, if it asks alike
        truth = _frozen(StarTruth, _TRUTH_FIELDS, np.asarray(stars.ids), truth_xy, electrons,
                        np.asarray(stars.mag, float))
        washed = bool(bodies is not None and bodies.sun.excluded)
        return _frozen(RenderResult, _RESULT_FIELDS, image, truth, t_exp, cr_xy, washed, merged)

    def prefetch_full(self, rng: np.random.Generator) -> None:
        """After a windowed frame, when the caller expects the next frame to be read in full (a
        tracker's periodic search): its background noise is drawn ahead on the worker
        (:meth:`emulator.sensor.background_field.BackgroundField.prefetch_full`); the next frame's
        bits are the same either way, and a wrong guess only costs the worker's time."""
        self.background.prefetch_full(rng)

    def _window_buffer(self, shape: tuple[int, int], boxes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A zero image for a windowed frame (see :attr:`reuse_window_image`), as ``(image, boxes
        to clear)``: a reused image's last windows are zeroed by the ADC pass itself."""
        if not self.reuse_window_image:
            self._window_image = None
            return np.zeros(shape, np.uint16), _NO_BOXES
        if self._window_image is None or self._window_image[0].shape != shape:
            self._window_image = (np.zeros(shape, np.uint16), boxes)
            return self._window_image[0], _NO_BOXES
        image, last = self._window_image
        self._window_image = (image, boxes)
        return image, last

    def _check(self, stars: StarsInView, rng: object, rate_sensor_rad_s: object,
               exposure_s: object) -> tuple[float, np.ndarray]:
        if not isinstance(rng, np.random.Generator):
            raise ValueError(f"rng must be a numpy.random.Generator, got {type(rng)!r}")
        t_exp = self.sensor.exposure_s if exposure_s is None else exposure_s
        if not (isinstance(t_exp, (int, float, np.floating)) and math.isfinite(t_exp) and 0 < t_exp <= 100):
            raise ValueError(f"exposure_s must be in (0, 100] s, got {t_exp}")
        rate = np.zeros(3) if rate_sensor_rad_s is None else np.asarray(rate_sensor_rad_s, float)
        # (plain floats: NumPy calls on a 3-vector cost microseconds each; a check, not bits)
        r = rate.tolist() if rate.shape == (3,) else None
        if r is None or not all(map(math.isfinite, r)) or math.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2]) > 10.0:
            raise ValueError(f"rate_sensor_rad_s must be 3 finite numbers with norm <= 10 rad/s, got {rate}")
        v = np.asarray(stars.v_sensor, float)
        if not math.isfinite(np.add.reduce(v, None)):  # (a NaN or inf anywhere makes the sum one: 3x cheaper)
            raise ValueError("stars.v_sensor must be finite unit vectors")
        return float(t_exp), rate


_TRUTH_FIELDS = tuple(f.name for f in fields(StarTruth))
_RESULT_FIELDS = tuple(f.name for f in fields(RenderResult))


def _frozen(cls: type, names: tuple[str, ...], *values: object):
    """``cls(*values)`` of a frozen dataclass with no ``__post_init__`` (every field given, in
    order), its ``__dict__`` filled at once instead of one ``object.__setattr__`` per field."""
    out = object.__new__(cls)
    out.__dict__.update(zip(names, values, strict=True))
    return out


def _inside(xy: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Which points (x, y) fall on a pixel of the boxes ``(x0, y0, x1, y1)`` (pixel k spans k +- 0.5)."""
    px, py = np.rint(xy[:, 0])[:, None], np.rint(xy[:, 1])[:, None]
    return np.any((px >= boxes[:, 0]) & (px < boxes[:, 2]) & (py >= boxes[:, 1]) & (py < boxes[:, 3]), axis=1)
