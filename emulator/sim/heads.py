"""Tracker heads: each head's camera, detector, noise stream and firmware, on one shared sky.

A scenario's heads (``Scenario.heads``: the ``[[trackers]]`` tables, or the single ``[tracker]``
as one head named ``tracker``) each get a :class:`Head`: their own :class:`Camera`, sensor
model, :class:`Renderer` (fixed pattern and noise), per-frame noise generator and
:class:`Tracker` firmware. They share the spacecraft (one attitude, each head's mount on it) and
the star catalogue's sky.

Randomness. Head 0 keeps the scenario's own streams (renderer seed = the scenario seed, frame
noise ``default_rng(seed)``), so a one-head scenario renders exactly what it rendered before heads
existed. Every other head's streams come from ``(seed, crc32(name))``
(:func:`head_seed`): adding, removing or reordering the other heads never changes a head's
images.

One frame clock: the heads share the scenario's interval, exposure and latency (validated in
``emulator.sim.scenario``), so they expose together and their telemetry goes out together.
"""

from __future__ import annotations

import dataclasses
import zlib
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

import catalog
from emulator.firmware.readout import default_max_windows
from emulator.firmware.tracker import Tracker, TrackerOutput, TrackerSettings
from emulator.frames import ARCSEC_PER_RAD
from emulator.sensor.camera import Camera
from emulator.sim.scenario import TrackerHead

__all__ = ["Head", "HeadFrame", "build_head", "head_seed"]

_HEAD_STREAM = 0x4EAD


def head_seed(seed: int, name: str) -> np.random.SeedSequence:
    """The seed sequence of head ``name``'s streams (every head after the first)."""
    return np.random.SeedSequence([int(seed), _HEAD_STREAM, zlib.crc32(name.encode())])


@dataclass(frozen=True)
class HeadFrame:
    """One head's part of a frame: its output (``None`` when the frame was dropped), its truth
    (``sensor_from_icrf``, stars in view, what blinded it) and its image (with ``keep_images``)."""

    name: str
    output: TrackerOutput | None
    sensor_from_icrf_xyzw: tuple[float, float, float, float]
    n_stars_in_view: int
    blinded_by: str | None = None
    image: np.ndarray | None = None

    @property
    def error_arcsec(self) -> float | None:
        """Attitude error of a valid output against this head's truth (arcsec)."""
        if self.output is None or not self.output.valid:
            return None
        d = Rotation.from_quat(self.output.quaternion_xyzw) * Rotation.from_quat(self.sensor_from_icrf_xyzw).inv()
        return float(d.magnitude() * ARCSEC_PER_RAD)


class Head:
    """A tracker head's hardware and firmware."""

    def __init__(self, head: TrackerHead, index: int, seed: int, sky_for) -> None:
        from emulator.sensor.render import Renderer, SensorModel

        tcfg = head.config
        self.spec = head
        self.name = head.name
        self.index = index
        self.config = tcfg
        self.sensor = tcfg.sensor
        self.camera = Camera.preset(tcfg.camera)
        self.nav_catalog, self.sky = sky_for(tcfg)
        sensor = SensorModel.preset(tcfg.camera)
        overrides = {k: v for k, v in (("psf_sigma_px", tcfg.psf_sigma_px), ("read_noise_e", tcfg.read_noise_e),
                                       ("exposure_s", tcfg.exposure_s)) if v is not None}
        self.sensor_model = dataclasses.replace(sensor, **overrides)
        if index == 0:
            render_seed, self.rng = seed, np.random.default_rng(seed)
        else:
            seq = head_seed(seed, head.name)
            render_seed = int(seq.generate_state(1, np.uint32)[0] & 0x7FFF_FFFF)
            self.rng = np.random.default_rng(seq.spawn(1)[0])
        self.renderer = Renderer(self.camera, self.sensor_model, seed=render_seed)
        self.tracker = Tracker(
            self.nav_catalog, self.camera,
            TrackerSettings(
                identifier=tcfg.identifier, boot_time_s=tcfg.boot_time_s,
                detect_options={"gain_e_per_adu": self.sensor_model.gain_e_per_adu},
                max_windows=tcfg.max_windows or default_max_windows(tcfg.camera), exposure_s=tcfg.exposure_s,
                windowed=tcfg.windowed, search_interval=tcfg.search_interval, max_window_px=tcfg.max_window_px,
                lost_after=tcfg.lost_after,
            ),
        )
        self.tracker.warm_up()
        self.renderer.prepare(tcfg.exposure_s)


def build_head(head: TrackerHead, index: int, seed: int, year: float, skies: dict) -> Head:
    """A :class:`Head`; ``skies`` caches the (navigation catalogue, render sky) per magnitude limits."""
    from emulator.sensor.sky import Sky

    def sky_for(tcfg):
        key = (tcfg.mag_limit, tcfg.render_mag_limit)
        if key not in skies:
            nav = catalog.load(mag_limit=tcfg.mag_limit, epoch=round(year, 3))
            skies[key] = (nav, Sky(catalog.load(mag_limit=tcfg.render_mag_limit, epoch=round(year, 3))))
        return skies[key]

    return Head(head, index, seed, sky_for)
