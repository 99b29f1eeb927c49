"""The tracker head's hardware: what the camera sees and how the detector records it.

Owns the optics (``camera``: pinhole + distortion, presets), the stars and bright bodies in view
(``sky``: catalogue query, aberration, Sun/Earth/Moon geometry, self-occlusion), and image
formation, one frame as one pipeline in ``render`` (photons -> electrons -> ADU): ``model`` (the
sensor's datasheet and photometry), ``psf`` (the stars' photo-electrons: PSF, smear, rolling
shutter), ``stray_light`` (glare, Earth/Moon discs, washout), ``detector`` (fixed pattern, noise
maps, cosmic rays), ``background_field`` (each frame's background behind one interface: the map
caches and ``noise``, the field drawn ahead on a worker thread), ``windows`` (a windowed
readout's boxes), ``render_kernels`` (the compiled per-pixel passes), ``camera_kernels`` (the
compiled per-star geometry: projection, detector test, aberration) and ``sky_kernels`` (the sky
query's compiled cone filter, in-view selection and bright-body vectors). Also the spacecraft's
rate gyro: ``gyro`` (the STIM210 error model: true body rate -> measured rate) and ``allan``
(Allan deviation and its noise-term fit) and ``whittle`` (the periodogram's Whittle likelihood:
the Cramer-Rao bound of the noise terms from one record, and their maximum-likelihood fit). It may import
``emulator.frames``, ``catalog``, numpy, scipy, OpenCV and Numba. It knows nothing of the
firmware that reads its images, nor of bytes.
"""

from emulator.sensor.allan import FLICKER_FLOOR, NoiseFit, allan_deviation, fit_noise_terms
from emulator.sensor.camera import PRESETS, Camera
from emulator.sensor.gyro import DEVICE_RANGE_DEG_S, GyroErrorConfig, GyroModel, GyroSample
from emulator.sensor.noise import NoiseField
from emulator.sensor.render import SENSOR_PRESETS, Renderer, RenderResult, SensorModel, StarTruth, pixel_psf
from emulator.sensor.sky import BodyStatus, Exclusion, Sky, StarsInView, aberrate, bright_body_check
from emulator.sensor.whittle import WhittleFit, cramer_rao_bound, fit_whittle
from emulator.sensor.windows import merge_windows

__all__ = [
    "DEVICE_RANGE_DEG_S",
    "FLICKER_FLOOR",
    "PRESETS",
    "SENSOR_PRESETS",
    "BodyStatus",
    "Camera",
    "Exclusion",
    "NoiseField",
    "GyroErrorConfig",
    "GyroModel",
    "GyroSample",
    "NoiseFit",
    "RenderResult",
    "Renderer",
    "SensorModel",
    "Sky",
    "StarTruth",
    "StarsInView",
    "aberrate",
    "WhittleFit",
    "allan_deviation",
    "cramer_rao_bound",
    "fit_whittle",
    "bright_body_check",
    "merge_windows",
    "fit_noise_terms",
    "pixel_psf",
]
