"""One tracker frame, end to end: clock -> dynamics -> sky -> render -> tracker.

:class:`Simulation` owns the scenario's pieces and advances them one camera frame at a time.
It never touches bytes or links (that is ``firmware_bridge``) and never reads the wall clock.
Frame ``k`` is exposed around ``t_k = k * interval``; the attitude and rate at ``t_k`` are the
mid-exposure truth, and the render integrates the smear of the body rate over the exposure.
Before the render the tracker plans the frame's readout (``Tracker.plan``: windows around its
predicted stars in TRACKING, else the full frame); the renderer renders those windows
(``Renderer.render(..., windows=...)``: only those pixels are read out and rendered) and the
tracker processes the same plan.

The scenario's frame events (Sun in the field, false stars, frame drops, tracker reboots) are
applied in :meth:`Simulation.step_frame` by an :class:`emulator.sim.timeline.FrameTimeline`; each
effect is reported to ``Simulation.event_listeners`` (``(name, t_ns, fields)`` callables, e.g.
a recorder's ``on_event``) and listed in ``FrameResult.events``. A dropped frame has
``output = None``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from datetime import datetime

import numpy as np
from scipy.spatial.transform import Rotation

from emulator.firmware.tracker import TrackerOutput
from emulator.frames import ARCSEC_PER_RAD, compose_xyzw, matrix_from_xyzw, nanoseconds
from emulator.sensor.sky import StarsInView, bright_body_check
from emulator.sim.heads import HeadFrame, build_head
from emulator.sim.scenario import Scenario

__all__ = ["FrameResult", "Simulation", "Truth", "attitude_error_arcsec", "julian_year"]


@dataclass(frozen=True)
class Truth:
    """What really happened at a frame's mid-exposure (for recording and scoring)."""

    t_ns: int
    sensor_from_icrf_xyzw: tuple[float, float, float, float]
    body_from_icrf_xyzw: tuple[float, float, float, float]
    rate_body_rad_s: tuple[float, float, float]
    wheel_speeds_rad_s: tuple[float, ...]
    n_stars_in_view: int
    sun_icrf: tuple[float, float, float] = (1.0, 0.0, 0.0)
    moon_icrf: tuple[float, float, float] = (0.0, 1.0, 0.0)
    earth_icrf: tuple[float, float, float] = (0.0, 0.0, -1.0)
    blinded_by: str | None = None


@dataclass(frozen=True)
class FrameResult:
    """One frame: head 0's output (``None`` when the timeline dropped the frame), the truth, head 0's
    image (with ``keep_images``), the names of the timeline events that hit the frame, and every
    head's part (``heads``)."""

    output: TrackerOutput | None
    truth: Truth
    image: np.ndarray | None = None
    events: tuple[str, ...] = ()
    heads: tuple[HeadFrame, ...] = ()
    """Every head's part of the frame, head 0 first (its output, image and truth are the ones above)."""

    def head(self, name: str) -> HeadFrame:
        """The part of head ``name`` (KeyError naming the heads there are)."""
        for h in self.heads:
            if h.name == name:
                return h
        raise KeyError(f"no tracker head {name!r} in this frame; heads: {[h.name for h in self.heads]}")

    @property
    def dropped(self) -> bool:
        """The frame never reached the firmware (a ``frame_drop`` event)."""
        return self.output is None

    @property
    def error_arcsec(self) -> float | None:
        """Boresight-plus-roll attitude error of a valid output against the truth (arcsec)."""
        if self.output is None or not self.output.valid:
            return None
        return attitude_error_arcsec(self.output.quaternion_xyzw, self.truth.sensor_from_icrf_xyzw)


def attitude_error_arcsec(q_est_xyzw, q_true_xyzw) -> float:
    """Angle of the rotation between two attitudes, in arcsec."""
    d = Rotation.from_quat(q_est_xyzw) * Rotation.from_quat(q_true_xyzw).inv()
    return float(d.magnitude() * ARCSEC_PER_RAD)


def julian_year(epoch_utc: str | datetime) -> float:
    """Julian epoch (e.g. 2026.2) of a UTC time, for catalogue proper motion."""
    if isinstance(epoch_utc, str):
        epoch_utc = datetime.fromisoformat(epoch_utc.replace("Z", "+00:00"))
    j2000 = datetime.fromisoformat("2000-01-01T12:00:00+00:00")
    return 2000.0 + (epoch_utc - j2000).total_seconds() / (365.25 * 86400.0)


class Simulation:
    """The emulator's world for one scenario, advanced one tracker frame at a time."""

    def __init__(self, scenario: Scenario, *, keep_images: bool = False, wheel: dict | None = None,
                 full_image_every: int | None = None) -> None:
        """``wheel``: WheelConfig fields for every rotor (the session passes the wheel device's own
        inertia and limits, so the simulated motor is the wheel the flight computer talks to).
        ``full_image_every``: with ``keep_images``, head 0's kept image is a full frame at least every
        this many frames (:meth:`_kept_image`; None: the tracker's search interval, 0: never)."""
        from emulator.world import OrbitConfig, Spacecraft

        self.scenario = scenario
        self.keep_images = keep_images
        if full_image_every is not None and not (isinstance(full_image_every, int) and full_image_every >= 0):
            raise ValueError(f"full_image_every must be an integer >= 0 frames, got {full_image_every!r}")
        self.full_image_every, self._since_full_image, self._twin = full_image_every, 0, None
        self._since_full_readout = 0  # windowed frames of head 0 since its last full-frame readout
        tcfg = scenario.tracker
        self.spacecraft = Spacecraft(
            spacecraft_config(scenario, wheel),
            orbit=OrbitConfig.circular(
                altitude_m=scenario.orbit.altitude_km * 1e3,
                i_rad=math.radians(scenario.orbit.inclination_deg),
                raan_rad=math.radians(scenario.orbit.raan_deg),
            ) if scenario.orbit.tle_line1 is None else OrbitConfig(
                tle_line1=scenario.orbit.tle_line1, tle_line2=scenario.orbit.tle_line2),
            epoch_utc=scenario.epoch_utc,
        )
        year = julian_year(scenario.epoch_utc)
        skies: dict = {}
        # head 0 keeps the scenario's streams; every other head has its own (emulator/sim/heads.py)
        self.heads = [build_head(h, k, scenario.seed, year, skies) for k, h in enumerate(scenario.heads)]
        head0 = self.heads[0]
        self.camera, self.nav_catalog, self.sky = head0.camera, head0.nav_catalog, head0.sky
        self.sensor_model, self.renderer, self.tracker = head0.sensor_model, head0.renderer, head0.tracker
        self.rng = head0.rng
        for head in self.heads:  # each image goes to its tracker and is dropped before the next render unless kept
            head.renderer.reuse_window_image = not keep_images
        self.interval_ns = nanoseconds(tcfg.interval_s)
        self.exposure_s = tcfg.exposure_s
        self.frame_index = 0
        self.frames_stepped = 0
        self.forced_blinding: str | None = None
        from emulator.sim.timeline import FrameTimeline

        self.timeline = FrameTimeline(scenario.timeline, scenario.seed, self.camera.width, self.camera.height)
        self.event_listeners = self.timeline.listeners
        self._warm_up_frame()

    def _warm_up_frame(self) -> None:
        """Render and detect one throwaway frame of the initial attitude per head (its own generator;
        the scenario's are not touched), so the first real frame costs what the others cost: the
        stray-light maps of the start, the detector's work arrays and the noise buffers exist."""
        from emulator.firmware.detect import detect
        from emulator.firmware.detect_windows import detect_windows

        sc = self.spacecraft
        mount = sc.sensor_from_body_xyzw(self.scenario.tracker.sensor)
        sc.sensor_geometry(mount, self._mount_matrix(mount))  # (its compiled call loaded: answer unused)
        for head in self.heads:
            sensor_from_icrf = sc.sensor_from_icrf(head.sensor)
            bodies = bright_body_check(sensor_from_icrf, head.camera, sc.environment())
            stars = head.sky.stars_in_view(sensor_from_icrf, head.camera)
            image = head.renderer.render(stars, rng=np.random.default_rng(0), exposure_s=self.exposure_s,
                                         bodies=bodies).image
            options = {"max_stars": head.tracker.settings.max_stars, **head.tracker.settings.detect_options}
            det = detect(image, **options)
            boxes = [(int(x) - 8, int(y) - 8, int(x) + 9, int(y) + 9) for x, y in det.xy[:16]]
            detect_windows(image, boxes or [(0, 0, 32, 32)], **options)  # the windowed path's work arrays
            # the windowed renderer's compiled kernels (with and without stray light), on a twin:
            # this renderer's state and bits are untouched, and the first TRACKING frame of the
            # paced loop no longer loads ~0.2 s of kernels
            twin = head.renderer.twin()
            for lit, rate in ((bodies, None), (None, np.array([1e-3, 0.0, 0.0]))):  # a turn: the tracks' kernel
                twin.render(stars, rng=np.random.default_rng(0), rate_sensor_rad_s=rate, exposure_s=self.exposure_s,
                            bodies=lit, windows=boxes or [(0, 0, 32, 32)])
            # the sky's compiled passes of a frame (attitude matrix check, aberration), answer unused
            head.sky.stars_in_view(sensor_from_icrf.as_matrix(), head.camera,
                                   observer_velocity_icrf_m_s=np.array([7.5e3, 0.0, 0.0]))
            # the occlusion rays' data (the first cast) and their compiled casts (the next ones),
            # answers unused (with rigid occluders the rays' data is the same whenever it is made)
            for _ in range(2):
                self._occlude(head, stars)

    # -- control hooks (used by firmware_bridge and the scenario timeline) ------------------
    def set_tracker_timing(self, *, exposure_s: float | None = None, interval_s: float | None = None,
                           wire_rounded: bool = False) -> None:
        """Apply camera exposure/interval set by the flight computer (Sagitta Camera parameter).

        ``wire_rounded``: the values came off the wire as float32 (0.1 s is 0.100000001 s), so
        they are rounded to whole microseconds first, the resolution a camera timer has.
        """
        if exposure_s is not None:
            if not (math.isfinite(exposure_s) and 0 < exposure_s <= 10):
                raise ValueError(f"exposure_s must be in (0, 10] s, got {exposure_s!r}")
            self.exposure_s = round(exposure_s * 1e6) / 1e6 if wire_rounded else float(exposure_s)
        if interval_s is not None:
            if not (math.isfinite(interval_s) and 0.01 <= interval_s <= 10):
                raise ValueError(f"interval_s must be in [0.01, 10] s, got {interval_s!r}")
            t_next = self.next_frame_time_ns()
            self.interval_ns = round(interval_s * 1e6) * 1000 if wire_rounded else nanoseconds(interval_s)
            self._origin_ns, self.frame_index = t_next, 0

    _origin_ns: int = 0

    def next_frame_time_ns(self) -> int:
        """Scenario time of the next frame's mid-exposure."""
        return self._origin_ns + self.frame_index * self.interval_ns

    @property
    def duration_ns(self) -> int:
        return nanoseconds(self.scenario.duration_s)

    def done(self) -> bool:
        return self.next_frame_time_ns() > self.duration_ns

    # -- one frame -------------------------------------------------------------------------------
    def step_frame(self) -> FrameResult:
        """Advance the dynamics to the next frame, render it and run the tracker on it."""
        return self.finish_frame(self.begin_frame())

    def begin_frame(self) -> _Exposure:
        """The part of a frame that reads the spacecraft: dynamics to ``t_k``, geometry, truth.

        :meth:`finish_frame` (render, firmware) then needs nothing of the spacecraft, so a real-time
        loop holds the spacecraft's lock only for this part (``firmware_bridge.closed_loop``).
        """
        t_ns = self.next_frame_time_ns()
        self.frame_index += 1
        self.frames_stepped += 1
        effects = self.timeline.effects(t_ns, self.frames_stepped - 1) if self.timeline else None
        if effects is not None and effects.reboot:
            self.tracker.reboot(t_ns)
        sc = self.spacecraft
        sc.step_to(t_ns)
        # the attitudes in plain floats (one quaternion product, one matrix per head): scipy's
        # Rotation costs ~30-70 us a call here, and the frame made a dozen of them
        sensor_from_body = sc.sensor_from_body_xyzw(self.scenario.tracker.sensor)  # the fixed mount
        geometry = sc.sensor_geometry(sensor_from_body, self._mount_matrix(sensor_from_body))
        if geometry is not None:  # one compiled call (world/geometry_kernel.py), the same values
            m, body_from_icrf, sensor_from_icrf_xyzw, rate_body = geometry
            sensor_from_icrf, rate_sensor = m[:3], m[3]
        else:
            body_from_icrf = sc.attitude_xyzw()
            sensor_from_icrf_xyzw = compose_xyzw(sensor_from_body, body_from_icrf)
            sensor_from_icrf = matrix_from_xyzw(sensor_from_icrf_xyzw)
            rate_body = sc.rate_body_tuple()
            rate_sensor = self._mount_matrix(sensor_from_body) @ rate_body
        env = sc.environment()
        velocity = None
        if self.scenario.tracker.aberration:
            velocity = np.asarray(env.earth_velocity_icrf_m_s) + np.asarray(env.velocity_icrf_m_s)
        bodies = bright_body_check(sensor_from_icrf, self.camera, env)
        others = []
        for head in self.heads[1:]:
            mount = sc.sensor_from_body_xyzw(head.sensor)
            head_xyzw = compose_xyzw(mount, body_from_icrf)
            head_from_icrf = matrix_from_xyzw(head_xyzw)
            others.append((head_from_icrf, bright_body_check(head_from_icrf, head.camera, env),
                           matrix_from_xyzw(mount) @ rate_body, head_xyzw))
        return _Exposure(t_ns, effects, sensor_from_icrf, sensor_from_icrf_xyzw, body_from_icrf, env, velocity,
                         bodies, rate_sensor, rate_body, sc.wheel_speeds_tuple(), self.exposure_s, tuple(others))

    _mount: tuple = ((), None)

    def _mount_matrix(self, sensor_from_body: tuple) -> np.ndarray:
        """``matrix_from_xyzw`` of head 0's fixed mount, rebuilt only when the spacecraft hands a
        new mount quaternion (its cache gives the same tuple while the mount is unchanged)."""
        if self._mount[0] is not sensor_from_body:
            self._mount = (sensor_from_body, matrix_from_xyzw(sensor_from_body))
        return self._mount[1]

    def finish_frame(self, exp: _Exposure) -> FrameResult:
        """Render the exposure :meth:`begin_frame` prepared and run the tracker on it."""
        t_ns, effects, sensor_from_icrf, env, velocity = (exp.t_ns, exp.effects, exp.sensor_from_icrf,
                                                           exp.env, exp.velocity)
        bodies = exp.bodies
        stars = self.sky.stars_in_view(sensor_from_icrf, self.camera, observer_velocity_icrf_m_s=velocity)
        stars = self._occlude(self.heads[0], stars)
        shown = stars
        forced = self.forced_blinding
        head0 = self.heads[0].name
        if effects is not None:
            if effects.sun_on(head0):  # washed out: the renderer floods an excluded Sun's frame with stray light
                bodies = dataclasses.replace(bodies, sun=dataclasses.replace(bodies.sun, excluded=True))
                forced = forced or "sun"
            if len(effects.false_mag):
                n = len(effects.false_mag)
                shown = StarsInView(
                    np.concatenate([np.asarray(stars.ids), -1 - np.arange(n)]),
                    np.vstack([np.asarray(stars.v_sensor, float).reshape(-1, 3),
                               self.camera.unproject(effects.false_xy)]),
                    np.concatenate([np.asarray(stars.mag, float), effects.false_mag]),
                    np.vstack([np.asarray(stars.xy, float).reshape(-1, 2), effects.false_xy]))
        # the tracker's readout plan before the exposure is read: windows in TRACKING
        readout = self.tracker.plan(t_ns, exp.exposure_s)
        result = self._render(shown, readout.windows, rng=self.rng, rate_sensor_rad_s=exp.rate_sensor,
                              exposure_s=exp.exposure_s, bodies=bodies,
                              window_rows=self.tracker.plan_boxes(readout) if readout.windows else None)
        blinded = forced or bodies.blinded_by
        if effects is not None and effects.drop:
            output = None
        else:
            output = self.tracker.process(result.image, t_ns, blinded_by=blinded,
                                          observer_velocity_icrf_m_s=velocity, readout=readout)
        self._foresee_search(result)
        # Truth(...) of these values, its __dict__ at once (the frozen __init__'s ten object.__setattr__)
        truth = _frozen(Truth, _TRUTH_FIELDS, t_ns, _canonical(exp.sensor_from_icrf_xyzw),
                        _canonical(exp.body_from_icrf), exp.rate_body, exp.wheel_speeds, len(stars.ids),
                        _tuple(env.sun_icrf), _tuple(env.moon_icrf), _tuple(env.earth_icrf), blinded)
        names: tuple[str, ...] = ()
        if effects is not None:
            names = tuple(n for n, on in (("sun_in_fov", effects.sun), ("false_stars", len(effects.false_mag) > 0),
                                          ("frame_drop", effects.drop), ("tracker_reboot", effects.reboot)) if on)
        image = self._kept_image(result, shown, exp, bodies) if self.keep_images else None
        parts = [_frozen(HeadFrame, _HEAD_FIELDS, head0, output, truth.sensor_from_icrf_xyzw,
                         truth.n_stars_in_view, blinded, image)]
        for head, geometry in zip(self.heads[1:], exp.heads, strict=True):
            parts.append(self._finish_head(head, geometry, exp))
        return _frozen(FrameResult, _RESULT_FIELDS, output, truth, image, names, tuple(parts))

    def _foresee_search(self, result) -> None:
        """After a windowed frame of head 0 that the tracker's periodic search should follow (its
        ``search_interval``: windowed frames since the last full readout, as the tracker counts
        them), have the renderer draw the full frame's noise ahead on its worker, while the rest of
        this frame (telemetry, the flight computer's turn) goes on. A wrong guess costs only the
        worker's time: the bits never depend on it."""
        if result.windows is None:
            self._since_full_readout = 0
            return
        self._since_full_readout += 1
        every = self.tracker.settings.search_interval
        if every and self._since_full_readout + 1 >= every:
            self.renderer.prefetch_full(self.rng)

    def _kept_image(self, result, stars, exp: _Exposure, bodies):
        """The frame's image as kept (``keep_images``, e.g. an ``--images`` recording). A windowed
        frame is zeros outside its windows; at least every ``full_image_every`` frames a full frame
        is kept instead: rendered beside the windowed one by a twin renderer
        (``Renderer.twin``, with its own noise stream, so the simulated frames, the tracker and
        every RNG stream of the run are untouched) with the windows' pixels, as the tracker read
        them, pasted in. The full frames the tracker reads itself (lost-in-space, search) count."""
        every = self.full_image_every
        if every is None:
            every = self.tracker.settings.search_interval or 10
        if result.windows is None:
            self._since_full_image = 0
            return result.image
        self._since_full_image += 1
        if every == 0 or self._since_full_image < every:
            return result.image
        self._since_full_image = 0
        if self._twin is None:
            self._twin = self.renderer.twin()
        rng = np.random.default_rng([self.scenario.seed, 0x17F, self.frames_stepped])
        full = self._twin.render(stars, rng=rng, rate_sensor_rad_s=exp.rate_sensor, exposure_s=exp.exposure_s,
                                 bodies=bodies).image
        for x0, y0, x1, y1 in result.windows:
            full[y0:y1, x0:x1] = result.image[y0:y1, x0:x1]
        return full

    def _finish_head(self, head, geometry: tuple, exp: _Exposure) -> HeadFrame:
        """Render and process one head after the first: the shared sky through its own camera."""
        sensor_from_icrf, bodies, rate_sensor, sensor_from_icrf_xyzw = geometry
        effects = exp.effects
        stars = self._occlude(head, head.sky.stars_in_view(sensor_from_icrf, head.camera,
                                                           observer_velocity_icrf_m_s=exp.velocity))
        forced = None
        if effects is not None and effects.sun_on(head.name):
            bodies = dataclasses.replace(bodies, sun=dataclasses.replace(bodies.sun, excluded=True))
            forced = "sun"
        readout = head.tracker.plan(exp.t_ns, exp.exposure_s)
        result = self._render(stars, readout.windows, rng=head.rng, rate_sensor_rad_s=rate_sensor,
                              exposure_s=exp.exposure_s, bodies=bodies, renderer=head.renderer,
                              window_rows=head.tracker.plan_boxes(readout) if readout.windows else None)
        blinded = forced or bodies.blinded_by
        output = None
        if effects is None or not effects.drop:
            output = head.tracker.process(result.image, exp.t_ns, blinded_by=blinded,
                                          observer_velocity_icrf_m_s=exp.velocity, readout=readout)
        return HeadFrame(head.name, output, _canonical(sensor_from_icrf_xyzw), len(stars.ids),
                         blinded, result.image if self.keep_images else None)

    def _occlude(self, head, stars):
        """The stars in ``head``'s view that the spacecraft's own geometry (its panels, MuJoCo ray
        casts from the head's site) does not hide, when the head's ``occlusion`` is on."""
        if not head.config.occlusion or not self.spacecraft.config.panels or len(stars.ids) == 0:
            return stars
        distance, none = self.spacecraft.ray_distances_none(stars.v_sensor, head.sensor)
        if none:  # nothing hit (-1 each): every star seen
            return stars
        seen = ~(distance >= 0.0)
        return StarsInView(np.asarray(stars.ids)[seen], np.asarray(stars.v_sensor)[seen],
                           np.asarray(stars.mag)[seen], np.asarray(stars.xy)[seen])

    def _render(self, stars, windows: tuple, renderer=None, **kwargs):
        """The renderer's frame (head 0's, or ``renderer``): the full frame, or only the readout
        ``windows`` in TRACKING."""
        return (renderer or self.renderer).render(stars, windows=windows or None, **kwargs)

    def skip_frames(self, n: int) -> None:
        """The firmware was still busy when the next ``n`` exposures ended: they are never processed.

        The frame counter the tracker reports advances over them (the gap is what the devices
        report), the camera's noise stream does not (no image was read out).
        """
        if n < 0:
            raise ValueError(f"frames to skip must be >= 0, got {n}")
        self.frame_index += n
        for head in self.heads:
            head.tracker.skip_frames(n)

    def run(self, n_frames: int | None = None) -> list[FrameResult]:
        """Open-loop: step frames until the scenario ends (or ``n_frames``)."""
        out = []
        while not self.done() and (n_frames is None or len(out) < n_frames):
            out.append(self.step_frame())
        return out


@dataclass(slots=True)
class _Exposure:
    """What :meth:`Simulation.begin_frame` read of the world for one frame (not frozen: nothing
    writes it after, and a frozen dataclass's ``__init__``, an ``object.__setattr__`` a field,
    cost ~3 us a frame more)."""

    t_ns: int
    effects: object
    sensor_from_icrf: np.ndarray  # (3, 3) rotation matrix
    sensor_from_icrf_xyzw: tuple  # the same, as a scalar-last quaternion
    body_from_icrf: tuple  # scalar-last quaternion
    env: object
    velocity: np.ndarray | None
    bodies: object
    rate_sensor: np.ndarray
    rate_body: tuple
    wheel_speeds: tuple
    exposure_s: float
    heads: tuple = ()  # (sensor_from_icrf matrix, bodies, rate_sensor, its xyzw) of every head after the first


def spacecraft_config(scenario: Scenario, wheel: dict | None = None):
    """The dynamics configuration of a scenario's spacecraft section (``wheel``: WheelConfig
    fields applied to every rotor, e.g. a wheel device profile's inertia and limits)."""
    from emulator.world import SensorMount, SpacecraftConfig
    from emulator.world.config import pyramid_wheels

    spec = scenario.spacecraft
    kwargs: dict = {
        "mass_kg": spec.mass_kg,
        "initial_body_from_icrf_xyzw": spec.initial_attitude_xyzw,
        "initial_rate_body_rad_s": tuple(math.radians(w) for w in spec.initial_rate_deg_s),
        "gravity_gradient": spec.gravity_gradient,
        "timestep_s": spec.timestep_s,
    }
    if spec.inertia_kg_m2 is not None:
        kwargs["inertia_kg_m2"] = spec.inertia_kg_m2
    wheels = pyramid_wheels(**(wheel or {}))
    kwargs["wheels"] = wheels if spec.wheels == 4 else wheels[: spec.wheels]
    if scenario.trackers:  # every head's mount ([[trackers]])
        kwargs["sensors"] = tuple(SensorMount(h.config.sensor, h.mount_xyzw, h.position_m) for h in scenario.trackers)
    elif spec.tracker_body_from_sensor_xyzw is not None:
        kwargs["sensors"] = (SensorMount(scenario.tracker.sensor, spec.tracker_body_from_sensor_xyzw, (0, 0, -0.3)),)
    return SpacecraftConfig(**kwargs)


_TRUTH_FIELDS = tuple(f.name for f in dataclasses.fields(Truth))
_RESULT_FIELDS = tuple(f.name for f in dataclasses.fields(FrameResult))
_HEAD_FIELDS = tuple(f.name for f in dataclasses.fields(HeadFrame))


def _frozen(cls: type, names: tuple[str, ...], *values: object):
    """``cls(*values)`` of a frozen dataclass without ``__post_init__`` (every field given, in
    order), its ``__dict__`` filled at once instead of one ``object.__setattr__`` per field."""
    out = object.__new__(cls)
    out.__dict__.update(zip(names, values, strict=True))
    return out


def _canonical(q: tuple) -> tuple[float, float, float, float]:
    """``canonical_xyzw`` of one quaternion of floats, as floats (unit, w >= 0)."""
    x, y, z, w = q
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not (math.isfinite(n) and n > 1e-12):
        raise ValueError(f"attitude quaternion must be finite and non-zero, got {q!r}")
    if w < 0.0:
        return (-x / n, -y / n, -z / n, -w / n)
    return (x / n, y / n, z / n, w / n)


def _tuple(v) -> tuple:
    """The values of ``v`` as a flat tuple of Python floats (one ``tolist``, not a float per value)."""
    if type(v) is np.ndarray and v.dtype == _F8 and v.ndim == 1:  # (already a flat float64 array)
        return tuple(v.tolist())
    return tuple(np.asarray(v, dtype=float).ravel().tolist())


_F8 = np.dtype(np.float64)


