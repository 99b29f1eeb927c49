"""A frame's background in ADU — dark, sky, stray light and read noise — behind one interface.

:class:`BackgroundField` answers one question per frame, :meth:`~BackgroundField.draw`: "the
background of this frame, for this seed, exposure and bodies (and windows)", and is told when
the frame is done, :meth:`~BackgroundField.prefetch`, with the next frame's seed. Behind it:

- the noise maps (:mod:`emulator.sensor.detector`): cached per exposure without stray light;
  with stray light (:mod:`emulator.sensor.stray_light`) cached while the bodies stay put
  (every body within ``LIT_CACHE_RAD`` of the directions the maps were built for, the same
  exposure, disc and washout flags: the field then differs by < 1 % of itself, far below the
  shot noise it feeds), in three reused sets of buffers;
- the worker thread (:class:`emulator.sensor.noise.NoiseField`): after a full frame it draws
  the next full frame's field and, when the bodies are moving, first builds the maps for their
  directions extrapolated from the last two frames, so moving bodies rarely cost a rebuild on
  the frame's thread. The bits never depend on the thread (see :mod:`emulator.sensor.noise`).

Windowed frames (the readout of a tracking star tracker) get the same per-pixel physics in
their windows only: noise maps sliced (dark) or evaluated there (stray light), and unit normals
from a ``numpy`` generator seeded with the frame's seed, one draw per window in order. Nothing
is drawn ahead for or after a windowed frame (its windows are not known in advance, and a
full-frame field drawn for the next frame would most likely be thrown away); after a full frame
that followed a windowed one nothing is drawn ahead either (a periodic full-frame search is a
single frame), so in tracking the worker is idle.
"""

from __future__ import annotations

import math
import operator
from dataclasses import replace

import numpy as np

from emulator.sensor.detector import Detector, NoiseMaps
from emulator.sensor.noise import NoiseField, draw_normals, peek_seed
from emulator.sensor.render_kernels import compose_boxes, glare_compose_boxes, lit_compose_boxes
from emulator.sensor.sky import BodyStatus
from emulator.sensor.stray_light import StrayLight

__all__ = ["LIT_CACHE_RAD", "BackgroundField"]

LIT_CACHE_RAD = 5e-4
"""Body motion (rad, sensor frame) below which the stray-light maps are reused: glare goes as
angle^-3 with the angle floored at 10 deg, so 5e-4 rad changes it by at most 0.9 %."""

_SKIP = 2
"""Unit normals dropped at the start of a windowed frame's draw: the first value after
``cv2.setRNGSeed`` is not N(0, 1) (over 4000 seeds: mean 0.79, rms 0.63; from the second on,
mean 0 and rms 1 within their errors). A full frame's pixel (0, 0) has that first value (kept:
full frames stay bit-identical)."""

_LIT_BUFFERS = ("light", "mean", "sigma")  # the full-frame float32 arrays of one set of stray-light maps


def _lit_key(bodies: BodyStatus, exposure_s: float) -> tuple:
    """What must be equal for stray-light maps to be reused (besides the body directions)."""
    return (exposure_s, bodies.sun.excluded, bodies.earth.in_fov, bodies.moon.in_fov,
            round(float(bodies.sunlit_fraction), 3))


def _moved(a: np.ndarray | list, b: np.ndarray | list) -> float:
    """``np.max(np.abs(a - b))`` of two 11-vectors of body directions (arrays or lists of floats;
    NaN if any difference is NaN, as NumPy's max gives) on plain floats: a few NumPy calls on tiny
    arrays cost microseconds."""
    a = a.tolist() if type(a) is np.ndarray else a
    b = b.tolist() if type(b) is np.ndarray else b
    d = list(map(abs, map(operator.sub, a, b)))
    total = sum(d)  # (NaN exactly when some difference is: they are all >= 0)
    return max(d) if total == total else math.nan


def _body_dirs(bodies: BodyStatus) -> np.ndarray:
    """Sun, Earth, Moon directions (sensor frame) and the Earth and Moon radii, in one vector."""
    return np.concatenate([bodies.sun.v_sensor, bodies.earth.v_sensor, bodies.moon.v_sensor,
                           [bodies.earth.radius_rad, bodies.moon.radius_rad]])


def _body_dirs_list(bodies: BodyStatus) -> list[float]:
    """:func:`_body_dirs` as a list of the same floats (what :func:`_moved` compares; ~4x cheaper)."""
    return [*bodies.sun.v_sensor.tolist(), *bodies.earth.v_sensor.tolist(), *bodies.moon.v_sensor.tolist(),
            float(bodies.earth.radius_rad), float(bodies.moon.radius_rad)]


class BackgroundField:
    """The background of each frame of one detector (see the module docstring)."""

    def __init__(self, detector: Detector, stray_light: StrayLight, *, ahead: bool = True) -> None:
        """``ahead=False``: never draw ahead (for occasional frames, whose next seed is unknown)."""
        self.detector, self.stray_light, self.ahead = detector, stray_light, ahead
        cam = detector.camera
        self.shape = (cam.height, cam.width)
        self.noise = NoiseField(self.shape)
        self.lit_cache: tuple | None = None    # (key, body dirs, light, maps) in use
        self.lit_ahead: tuple | None = None    # the same, built ahead by the worker
        self._lit_sets: list[dict | None] = [None, None, None]  # reused map buffers (_lit_buffers)
        self._body_track: list[tuple] = []     # (key, body dirs) of the last two lit full frames
        self._last_bodies: BodyStatus | None = None
        self._work: np.ndarray | None = None   # the full-size frame windowed frames are drawn into
        self._raw: np.ndarray | None = None    # their unit normals
        self._glare: tuple | None = None       # (key, body dirs, glare grid) of windowed frames
        self._frame: tuple | None = None       # (exposure, bodies, maps or None) of the frame drawn
        self._windowed = (False, False)        # (this frame, the one before) were windowed

    # -- the interface ---------------------------------------------------------------------

    def prepare(self, exposure_s: float) -> None:
        """Build the per-exposure dark and noise maps now (they are cached), so the first frame of
        a real-time run costs what every other frame costs."""
        self.detector.prepare(float(exposure_s))
        for k in range(len(self._lit_sets)):  # the stray-light buffers, touched (their pages mapped) now
            self._lit_sets[k] = {name: np.zeros(self.shape, np.float32) + 0.0 for name in _LIT_BUFFERS}

    def draw(self, seed: int, exposure_s: float, bodies: BodyStatus | None,
             boxes: np.ndarray | None = None, n_px: int | None = None) -> tuple[np.ndarray, np.float32]:
        """``(frame, sat_adu)``: the background in ADU, ``min(mean + sigma * N(0, 1), full well)``
        per pixel, drawn from ``seed`` (the prefetched field when it was foreseen). With
        ``boxes`` (rows ``(x0, y0, x1, y1)`` of an int64 array, disjoint, on the detector) only
        their pixels are drawn, and the rest of the returned full-size frame is meaningless
        (``n_px``: their number of pixels, if known). The frame is the caller's until the next
        :meth:`prefetch` but one."""
        ahead = self.noise.settle()  # maps the worker built ahead for this frame, if any
        if ahead is not None:
            self.lit_ahead = ahead
        self._windowed = (boxes is not None, self._windowed[0])
        if boxes is not None:
            return self._draw_windows(seed, exposure_s, bodies, boxes, n_px)
        maps = self.detector.noise_maps(exposure_s) if bodies is None else self._lit_maps(bodies, exposure_s)
        self._frame = (exposure_s, bodies, maps)
        return self.noise.take(seed, *maps), maps[2]

    def prefetch(self, rng: np.random.Generator) -> None:
        """The frame drawn last is done: start the next one's field (and stray-light maps, if the
        bodies are moving) on the worker, for the seed ``rng`` will give next (peeked, ``rng``
        does not move), when the next frame is probably a full frame alike."""
        exposure_s, bodies, maps = self._frame
        if bodies is not None:
            self._last_bodies = bodies
        if any(self._windowed) or not self.ahead:
            return
        build = self._predict_lit(exposure_s) if bodies is not None else None
        self.noise.prefetch(peek_seed(rng), *maps, maps=build)

    def prefetch_full(self, rng: np.random.Generator) -> None:
        """The frame drawn last was windowed and the next one is expected to be a full frame (a
        windowed tracker's periodic search): start drawing its megapixel of unit normals on the
        worker now, for the seed ``rng`` will give next, composed with the maps the next frame
        most likely uses (the cached stray-light maps, else the dark maps). If the next frame asks
        for other maps the composition alone is redone (``NoiseField.take``); if it is windowed
        after all, the field is dropped. The bits never depend on it."""
        if not self.ahead or self._frame is None or not self._windowed[0]:
            return
        exposure_s, bodies, _ = self._frame
        if bodies is not None:
            self._last_bodies = bodies
        maps = self._cached_lit_maps(bodies, exposure_s) if bodies is not None else None
        if maps is None:
            maps = self.detector.noise_maps(exposure_s)
        self.noise.prefetch(peek_seed(rng), *maps)

    # -- full frames with stray light ------------------------------------------------------

    def _lit_buffers(self) -> dict:
        """A set of full-frame float32 arrays for stray-light maps that neither the maps in use
        nor the ones built ahead occupy (three sets, reused: fresh 4 MB arrays cost thousands of
        page faults, ~10-30 ms on this class of VM, at every rebuild)."""
        busy = {id(c[3][0]) for c in (self.lit_cache, self.lit_ahead) if c is not None}
        for k, buffers in enumerate(self._lit_sets):
            if buffers is None:
                buffers = self._lit_sets[k] = {name: np.empty(self.shape, np.float32) for name in _LIT_BUFFERS}
            if id(buffers["mean"]) not in busy:
                return buffers
        raise RuntimeError("no free stray-light buffer set")  # unreachable: two sets at most are busy

    def _lit_maps(self, bodies: BodyStatus, exposure_s: float) -> NoiseMaps:
        """Noise maps of a full frame with stray light, reused while the bodies stay put (also the
        maps the worker built ahead, under the same rule)."""
        key = _lit_key(bodies, exposure_s)
        dirs = _body_dirs(bodies)
        self._body_track = (self._body_track[-1:] if self._body_track else []) + [(key, dirs)]
        for cached in (self.lit_cache, self.lit_ahead):
            if cached is not None and cached[0] == key and np.max(np.abs(cached[1] - dirs)) < LIT_CACHE_RAD:
                self.lit_cache = cached
                return cached[3]
        buffers = self._lit_buffers()
        light = self.stray_light.field(self.stray_light.parts(bodies, exposure_s), buffers["light"])
        maps = self.detector.lit_noise_maps(exposure_s, light, out=buffers)
        self.lit_cache = (key, dirs, light, maps)
        return maps

    def _predict_lit(self, exposure_s: float):
        """A maps builder for the next frame's bodies (their directions extrapolated linearly from
        the last two frames), or None when the current maps will probably do or there is no
        history; run on the worker thread, it returns ``(mean, sigma, clip, cache entry)``."""
        track, cached = self._body_track, self.lit_cache
        if len(track) < 2 or cached is None or track[0][0] != track[1][0] or track[1][0] != cached[0]:
            return None
        (key, d0), (_, d1) = track
        ahead = 2.0 * d1 - d0
        if np.max(np.abs(ahead - cached[1])) < LIT_CACHE_RAD:
            return None  # the cached maps will (most likely) still hold
        bodies = self._bodies_at(ahead)
        dark = self.detector.dark_frame(exposure_s)
        parts = self.stray_light.parts(bodies, exposure_s)  # here; the worker does the big passes
        buffers = self._lit_buffers()  # chosen here, while the worker is idle
        stray, det = self.stray_light, self.detector

        def build():
            light = stray.field(parts, buffers["light"])
            maps = det.lit_noise_maps(exposure_s, light, dark, out=buffers)
            return (*maps, (key, ahead, light, maps))

        return build

    def _bodies_at(self, dirs: np.ndarray) -> BodyStatus:
        """The last frame's bodies moved to directions ``dirs`` (as :func:`_body_dirs` packs them)."""
        b = self._last_bodies
        views = []
        for i, view in enumerate((b.sun, b.earth, b.moon)):
            v = dirs[3 * i: 3 * i + 3]
            views.append(replace(view, v_sensor=v / np.linalg.norm(v)))
        views[1] = replace(views[1], radius_rad=float(dirs[9]))
        views[2] = replace(views[2], radius_rad=float(dirs[10]))
        return replace(b, sun=views[0], earth=views[1], moon=views[2])

    # -- windowed frames -------------------------------------------------------------------

    def _cached_lit_maps(self, bodies: BodyStatus, exposure_s: float,
                         key_dirs: tuple | None = None) -> NoiseMaps | None:
        """Full-frame stray-light maps (in use or built ahead) that hold for ``bodies`` under the
        reuse rule, or None (``key_dirs``: their :func:`_lit_key` and :func:`_body_dirs`, if known)."""
        key, dirs = (_lit_key(bodies, exposure_s), _body_dirs(bodies)) if key_dirs is None else key_dirs
        for cached in (self.lit_cache, self.lit_ahead):
            if cached is not None and cached[0] == key and _moved(cached[1], dirs) < LIT_CACHE_RAD:
                return cached[3]
        return None

    def _window_glare(self, bodies: BodyStatus, exposure_s: float, key_dirs: tuple | None = None) -> np.ndarray:
        """The glare grid of ``bodies``, reused under the same rule as the full-frame maps."""
        key, dirs = (_lit_key(bodies, exposure_s), _body_dirs(bodies)) if key_dirs is None else key_dirs
        cached = self._glare
        if cached is None or cached[0] != key or _moved(cached[1], dirs) >= LIT_CACHE_RAD:
            cached = self._glare = (key, dirs, self.stray_light.glare_grid(bodies))
        return cached[2]

    def _draw_windows(self, seed: int, exposure_s: float, bodies: BodyStatus | None,
                      boxes: np.ndarray, n_px: int | None) -> tuple[np.ndarray, np.float32]:
        self.noise.discard()  # a field drawn ahead for a full frame is not this frame's
        self._body_track = []  # the lit-map history of full frames restarts after windows
        det, s = self.detector, self.detector.sensor
        if self._work is None:
            self._work = np.zeros(self.shape, np.float32) + 0.0  # pages mapped once, reused
        n = sum((x1 - x0) * (y1 - y0) for x0, y0, x1, y1 in boxes.tolist()) if n_px is None else n_px
        if self._raw is None or self._raw.size < n + _SKIP:
            self._raw = np.empty(max(n + _SKIP, 1 << 16), np.float32)
        raw = draw_normals(self._raw[:n + _SKIP], seed)[_SKIP:]
        key_dirs = None if bodies is None else (_lit_key(bodies, exposure_s), _body_dirs_list(bodies))
        maps = det.noise_maps(exposure_s) if bodies is None else self._cached_lit_maps(bodies, exposure_s, key_dirs)
        if maps is not None:  # the full frame's maps hold here: read them at the window pixels
            sat = maps[2]
            compose_boxes(self._work, boxes, raw, maps[0], maps[1], float(sat))
        elif not (bodies.earth.in_fov or bodies.moon.in_fov or bodies.sun.excluded):
            # the stray light of the windows is their glare alone: interpolated and composed in one pass
            sat = det.sat_adu
            cam = det.camera
            glare_compose_boxes(self._work, boxes, raw, self._window_glare(bodies, exposure_s, key_dirs), cam.height,
                                cam.width, det.prnu_map, det.dark_frame(exposure_s), det.offset_adu, float(exposure_s),
                                float(s.gain_e_per_adu), float(s.read_noise_e), float(s.full_well_e), float(sat))
        else:  # the stray light of the windows only
            sat = det.sat_adu
            light = self.stray_light.field_in(bodies, exposure_s, boxes,
                                              self._window_glare(bodies, exposure_s, key_dirs))
            lit_compose_boxes(self._work, boxes, raw, light, det.prnu_map, det.dark_frame(exposure_s), det.offset_adu,
                              float(exposure_s), float(s.gain_e_per_adu), float(s.read_noise_e), float(s.full_well_e),
                              float(sat))
        self._frame = (exposure_s, bodies, None)
        return self._work, sat
