"""The detector: its fixed pattern, and electrons -> ADU for the background of a frame.

Fixed pattern (drawn once from the renderer's seed): PRNU (multiplicative), DSNU (fixed
offset), hot pixels (extra dark current) and dead pixels (no response). Per exposure the mean
background electrons are dark current + hot pixels + sky (+ stray light, see
:mod:`emulator.sensor.stray_light`), clipped at the full well; the background is then one
Gaussian per pixel with the exact mean and variance, ``mean_adu = (e + dsnu) / g + bias`` and
``sigma_adu = sqrt(read^2 + e) / g`` — exact in the first two moments, and accurate as a
distribution whenever the read noise or the background dominates (as in every preset: read
noise >= 4 e-). These *noise maps* are what :mod:`emulator.sensor.background_field` draws from.
Cosmic-ray hits are charge deposits along short tracks, clipped at the full well.
"""

from __future__ import annotations

import math

import numpy as np

from emulator.sensor.camera import Camera
from emulator.sensor.model import SensorModel
from emulator.sensor.render_kernels import lit_noise_maps

__all__ = ["Detector", "NoiseMaps"]

_NO_HITS = np.zeros((0, 2))
_NO_HITS.flags.writeable = False

NoiseMaps = tuple[np.ndarray, np.ndarray, np.float32]
"""``(mean_adu, sigma_adu, sat_adu)``: per-pixel mean and rms of the background, and the full well, in ADU."""


class Detector:
    """The fixed pattern of one detector and its background noise maps."""

    def __init__(self, camera: Camera, sensor: SensorModel, seed: int) -> None:
        self.camera, self.sensor = camera, sensor
        h, w = camera.height, camera.width
        fp = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5EED]))
        self.prnu_map = (1.0 + sensor.prnu * fp.standard_normal((h, w))).astype(np.float32)
        self.dsnu_map = (sensor.dsnu_e * fp.standard_normal((h, w))).astype(np.float32)
        n = h * w
        self.hot_pixels = fp.choice(n, size=int(round(sensor.hot_pixel_fraction * n)), replace=False)
        self.dead_pixels = fp.choice(n, size=int(round(sensor.dead_pixel_fraction * n)), replace=False)
        self.prnu_map.reshape(-1)[self.dead_pixels] = 0.0
        # constant parts of the ADU maps: DSNU / gain + bias, and the full well
        g = sensor.gain_e_per_adu
        self.offset_adu = (self.dsnu_map / np.float32(g) + np.float32(sensor.bias_adu)).astype(np.float32)
        self.sat_adu = np.float32(sensor.bias_adu + sensor.full_well_e / g)
        self._maps: dict[float, NoiseMaps] = {}
        self._hits_mean: tuple = (None, 0.0)  # (exposure, mean cosmic-ray hits on the detector)
        self._dark_e: dict[float, np.ndarray] = {}

    def background_e(self, exposure_s: float, extra_e_s: np.ndarray | float = 0.0) -> np.ndarray:
        """Mean background electrons per pixel (dark, hot pixels, sky, ``extra_e_s`` light)."""
        s, cam = self.sensor, self.camera
        sky = 0.0 if s.sky_background_mag_arcsec2 is None else s.surface_e_s_px(s.sky_background_mag_arcsec2, cam)
        dark = np.full((cam.height, cam.width), s.dark_current_e_s * exposure_s, np.float32)
        dark.reshape(-1)[self.hot_pixels] = s.hot_pixel_dark_e_s * exposure_s
        dark.reshape(-1)[self.dead_pixels] = 0.0
        return dark + (sky + extra_e_s) * exposure_s * self.prnu_map

    def noise_maps(self, exposure_s: float) -> NoiseMaps:
        """Noise maps of a frame without stray light (cached per exposure)."""
        key = float(exposure_s)
        if key in self._maps:
            return self._maps[key]
        s = self.sensor
        mean_e = self.background_e(exposure_s, 0.0)
        np.minimum(mean_e, s.full_well_e, out=mean_e)
        sigma_adu = (np.sqrt(s.read_noise_e ** 2 + mean_e) / s.gain_e_per_adu).astype(np.float32)
        mean_adu = ((mean_e + self.dsnu_map) / s.gain_e_per_adu + s.bias_adu).astype(np.float32)
        sat_adu = np.float32(s.bias_adu + s.full_well_e / s.gain_e_per_adu)
        maps = (mean_adu, sigma_adu, sat_adu)
        if len(self._maps) > 4:
            self._maps.clear()
        self._maps[key] = maps
        return maps

    def dark_frame(self, exposure_s: float) -> np.ndarray:
        """Dark + hot pixels + sky electrons of an exposure (cached; built on the caller's thread)."""
        dark = self._dark_e.get(exposure_s)
        if dark is None:
            dark = self.background_e(exposure_s, 0.0).astype(np.float32)
            self._dark_e = {exposure_s: dark}
        return dark

    def prepare(self, exposure_s: float) -> None:
        """Build (again) the noise maps and the dark frame of an exposure now."""
        self.noise_maps(exposure_s)
        self._dark_e = {exposure_s: self.background_e(exposure_s, 0.0).astype(np.float32)}

    def lit_noise_maps(self, exposure_s: float, light_e_s: np.ndarray, dark: np.ndarray | None = None,
                       *, out: dict | None = None, region: tuple[int, int, int, int] | None = None) -> NoiseMaps:
        """Noise maps with a stray-light field ``light_e_s`` (e-/s/px): the same arithmetic as the
        dark case on the cached dark frame, in one compiled pass
        (:func:`emulator.sensor.render_kernels.lit_noise_maps`; ~1 ms, not ~30). Pure given
        ``dark`` (the worker thread calls it so); ``out`` (``{"mean": .., "sigma": ..}``) receives
        the maps instead of fresh arrays; ``region = (y0, y1, x0, x1)`` says which pixels of the
        detector ``light_e_s`` covers (default: all)."""
        s = self.sensor
        if dark is None:
            dark = self.dark_frame(exposure_s)
        prnu, offset = self.prnu_map, self.offset_adu
        if region is not None:
            y0, y1, x0, x1 = region
            prnu, dark, offset = prnu[y0:y1, x0:x1], dark[y0:y1, x0:x1], offset[y0:y1, x0:x1]
        shape = light_e_s.shape
        mean = np.empty(shape, np.float32) if out is None else out["mean"]
        sigma = np.empty(shape, np.float32) if out is None else out["sigma"]
        lit_noise_maps(light_e_s, prnu, dark, offset, float(exposure_s), float(s.gain_e_per_adu),
                       float(s.read_noise_e), float(s.full_well_e), mean, sigma)
        return mean, sigma, self.sat_adu

    def add_cosmic_rays(self, frame: np.ndarray, exposure_s: float, rng: np.random.Generator,
                        sat_adu: np.float32, *, windowed: bool = False) -> np.ndarray:
        """Cosmic-ray hits over the whole detector added to ``frame`` (ADU); their centres (x, y).
        ``windowed``: a frame without hits returns at once (a full frame draws its empty
        positions too, as it always has, so its generator moves as it did)."""
        s, cam = self.sensor, self.camera
        if windowed:  # (the mean hits of the last exposure kept: the same float; a windowed frame is short of time)
            last = self._hits_mean
            if last[0] != exposure_s:
                area_cm2 = cam.width * cam.height * (cam.pixel_pitch_m * 100.0) ** 2
                last = self._hits_mean = (exposure_s, s.cosmic_ray_rate_per_cm2_s * area_cm2 * exposure_s)
            n = rng.poisson(last[1])
            if n == 0:
                return _NO_HITS
        else:
            area_cm2 = cam.width * cam.height * (cam.pixel_pitch_m * 100.0) ** 2
            n = rng.poisson(s.cosmic_ray_rate_per_cm2_s * area_cm2 * exposure_s)
        xy = np.column_stack([rng.uniform(0, cam.width - 1, n), rng.uniform(0, cam.height - 1, n)])
        for x, y in xy.tolist():
            length = rng.uniform(0.0, 4.0)
            ang = rng.uniform(0.0, np.pi)
            m = max(math.ceil(length * 2), 1)
            cos, sin = float(np.cos(ang)), float(np.sin(ang))  # (NumPy's, as the track always had)
            # the track's m points, to the nearest pixel (ties to even, as np.rint) on the detector:
            # plain floats, the same operations in the same order as the array expressions they
            # replace (a dozen NumPy calls on arrays of 1-8 values cost ~0.2 ms a hit)
            track = []
            for k in range(m):
                f = (k + 0.5) / m - 0.5
                track.append((min(max(round(y + f * length * sin), 0), cam.height - 1),
                              min(max(round(x + f * length * cos), 0), cam.width - 1)))
            charge = np.float32(rng.exponential(s.cosmic_ray_mean_e) / m / s.gain_e_per_adu)
            for p in track:  # np.add.at: in order, repeated pixels adding up (float32)
                frame[p] += charge
            for p in track:  # then clipped at the full well
                if frame[p] > sat_adu:
                    frame[p] = sat_adu
        return xy
