"""The star tracker's firmware: modes, detection, identification, attitude and validity.

One call per camera frame, :meth:`Tracker.process`, turns an image into a
:class:`TrackerOutput`. The modes form a small table-driven state machine::

    BOOT --(boot time elapsed)--> LOST_IN_SPACE --(solved)--> TRACKING
      ^                               ^                          |
      |                               +--(lost N frames)---------+
    reboot()          STANDBY <--> standby(True/False)      FAULT (internal error; reboot clears)

In TRACKING the attitude prior (last solution propagated with the estimated rate) drives the
``tracking`` identifier; on loss the tracker falls back to lost-in-space (``fast``).
Nothing here reads a clock: time is the ``t_ns`` the caller passes.

Readout (``emulator.firmware.readout``): in TRACKING the tracker reads out and processes only
windows around the catalogue stars the prior predicts (:meth:`Tracker.plan`, called before the
exposure is read out so that the renderer draws only those windows; :meth:`Tracker.process`
makes the same plan itself when not given one). The full frame is read for lost-in-space, every
``search_interval`` frames in TRACKING (the periodic search, which also checks the track on
every star in the field), and whenever the plan fails: a prior that puts (almost) no catalogue
star on the detector, or a rate whose smear would need windows beyond ``max_window_px``, sends
the tracker to lost-in-space with that reason (``TrackerOutput.readout``). The frame after a
lost-in-space lock is read in full too (``acquiring``): one solution gives no rate estimate. A tracking miss in a
windowed frame coasts; at the ``lost_after``-th the next frame is a full lost-in-space frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import numpy as np
from scipy.spatial.transform import Rotation

from catalog import StarCatalog
from emulator.firmware.attitude import quaternion_from_matrix
from emulator.firmware.detect import detect
from emulator.firmware.detect_windows import detect_windows, windows_detector
from emulator.firmware.readout import Readout, _cos_reach, plan_pinhole, plan_windows, project
from emulator.firmware.tracker_kernels import (
    accept_attitude,
    accept_matched_packed,
    centroid_table,
    propagate,
)
from emulator.frames import ARCSEC_PER_RAD, NS_PER_S, canonical_xyzw
from emulator.sensor.camera import Camera
from emulator.sensor.sky import _MAX_SPEED_M_S, SPEED_OF_LIGHT_M_S

__all__ = ["LOCK_LOSING_READOUTS", "MODES", "REASONS", "Tracker", "TrackerOutput", "TrackerSettings"]

MODES = ("BOOT", "STANDBY", "LOST_IN_SPACE", "TRACKING", "FAULT")
REASONS = (
    "ok", "too_few_stars", "no_match", "low_confidence", "sun_in_fov", "earth_in_fov",
    "moon_in_fov", "rate_too_high", "booting", "standby", "fault",
)
# readouts (emulator.firmware.readout.Readout.reason) that end the lock: lost-in-space on the full frame
LOCK_LOSING_READOUTS = ("no_star_predicted", "too_few_predicted", "rate_beyond_tracking_limit")


@dataclass(frozen=True)
class TrackerOutput:
    """What the tracker reports for one frame (the attribute set of ``protocol``'s TrackerReport).

    ``quaternion_xyzw`` is ``sensor_from_icrf`` (scalar-last, w >= 0); it is the identity when
    ``valid`` is False and no solution exists. ``rate_rad_s`` is the sensor's inertial angular
    rate in the sensor frame, estimated from successive solutions. ``sigma_arcsec`` is the
    1-sigma attitude uncertainty about sensor x, y, z (z = roll about the boresight).
    """

    t_ns: int
    frame: int
    mode: str
    valid: bool
    reason: str
    quaternion_xyzw: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    rate_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    confidence: float = 0.0
    n_detected: int = 0
    n_identified: int = 0
    n_removed: int = 0
    stable_count: int = 0
    centroids: tuple[tuple[float, float, float], ...] = ()
    matched: tuple[tuple[int, float, float, float, float], ...] = ()
    sigma_arcsec: tuple[float, float, float] = (0.0, 0.0, 0.0)
    temperature_c: float = 20.0
    strategy: str = "lisa"
    false_match_probability: float = 1.0
    readout: str = "lost_in_space"
    n_windows: int = 0

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {self.mode!r}")
        if self.reason not in REASONS:
            raise ValueError(f"reason must be one of {REASONS}, got {self.reason!r}")

    @property
    def sensor_from_icrf(self) -> Rotation:
        return Rotation.from_quat(self.quaternion_xyzw)


_OUTPUT_DEFAULTS = {f.name: f.default for f in fields(TrackerOutput)}  # (MISSING for the 5 always given)


def _locked_output(**values: object) -> TrackerOutput:
    """The :class:`TrackerOutput` ``TrackerOutput(**values)`` makes, for a lock's output, whose
    ``mode`` and ``reason`` are literals of :data:`MODES` and :data:`REASONS`: its ``__dict__``
    filled at once (the same keys in the same order) instead of the frozen ``__init__``'s 20
    ``object.__setattr__`` calls and the checks (~12 us of a ~0.5 ms windowed frame)."""
    out = object.__new__(TrackerOutput)
    d = out.__dict__
    d.update(_OUTPUT_DEFAULTS)
    d.update(values)
    return out


@dataclass(frozen=True)
class TrackerSettings:
    """Firmware parameters (several are set over the wire by the flight computer).

    Attributes:
        identifier: lost-in-space identifier name (see ``emulator.firmware.starid``).
        use_tracking: use the recursive ``tracking`` identifier once locked.
        boot_time_s: time from power-on to the first frame processed.
        min_identified: fewest matched stars for a valid solution.
        max_false_match_probability: solutions less certain than this are not valid.
        lost_after: consecutive failed frames in TRACKING before falling back to lost-in-space.
        max_rate_deg_s: above this estimated rate the output is flagged ``rate_too_high``.
        max_stars: brightest detections passed to the identifier.
        rate_window: locked frames in the least-squares rate estimate (a straight-line fit of
            the attitude against time; 2 is the plain finite difference).
        correct_aberration: when the caller passes the observer's velocity (Earth's orbital
            velocity plus the spacecraft's, as a flight computer provides it to trackers that
            accept it), the attitude is re-solved against aberrated catalogue directions, so the
            output is the geometric attitude and not one biased by up to ~20 arcsec.
        detect_options: keyword arguments of ``emulator.firmware.detect.detect``.
        windowed: read out and process only windows around the predicted stars in TRACKING.
        search_interval: every this many frames in TRACKING the full frame is read (the
            search for new stars and the check of the track); 0: never.
        max_windows: windows per frame (the brightest predicted stars); see
            ``emulator.firmware.readout.DEFAULT_MAX_WINDOWS`` for the device defaults.
        max_window_px: the tracking limit: a window wider than this (the smear of the estimated
            rate plus the PSF and the prediction's uncertainty) sends the tracker to
            lost-in-space instead.
        exposure_s: the exposure, for the smear of the windows when :meth:`Tracker.plan` is
            not told it.
        psf_sigma_px: the PSF sigma for the windows' reach (``None``: the detections' median).
    """

    identifier: str = "fast"
    use_tracking: bool = True
    boot_time_s: float = 0.0
    min_identified: int = 4
    max_false_match_probability: float = 1e-6
    lost_after: int = 3
    max_rate_deg_s: float = 3.0
    max_stars: int = 30
    rate_window: int = 5
    correct_aberration: bool = True
    identifier_options: dict = field(default_factory=dict)
    detect_options: dict = field(default_factory=dict)
    windowed: bool = True
    search_interval: int = 10
    max_windows: int = 16
    max_window_px: int = 96
    exposure_s: float = 0.1
    psf_sigma_px: float | None = None

    def __post_init__(self) -> None:
        if not (isinstance(self.search_interval, int) and self.search_interval >= 0):
            raise ValueError(f"search_interval must be an integer >= 0 frames, got {self.search_interval!r}")
        if not (isinstance(self.max_windows, int) and 1 <= self.max_windows <= 1000):
            raise ValueError(f"max_windows must be an integer in [1, 1000], got {self.max_windows!r}")
        if not (isinstance(self.max_window_px, int) and 16 <= self.max_window_px <= 4096):
            raise ValueError(f"max_window_px must be an integer in [16, 4096] px, got {self.max_window_px!r}")
        if not (math.isfinite(self.exposure_s) and 0 < self.exposure_s <= 100):
            raise ValueError(f"exposure_s must be in (0, 100] s, got {self.exposure_s!r}")


@dataclass
class _State:
    mode: str = "BOOT"
    boot_t_ns: int = 0
    frame: int = 0
    last_t_ns: int = 0
    rate: np.ndarray = field(default_factory=lambda: np.zeros(3))
    misses: int = 0
    stable: int = 0
    history: list = field(default_factory=list)  # (t_ns, sensor_from_icrf matrix) of the last locked frames
    last_matrix: np.ndarray | None = None
    prev_rate: np.ndarray = field(default_factory=lambda: np.zeros(3))
    sigma_rad: tuple = (0.0, 0.0, 0.0)  # the last solution's 1-sigma about x, y, z
    since_full: int = 0  # frames since the last full-frame readout
    psf_sigma_px: float = 1.0
    planned: tuple | None = None  # (frame number, t_ns, exposure, Readout) of the plan made ahead


class Tracker:
    """The firmware model. ``process`` is the only per-frame entry point."""

    def __init__(self, catalog: StarCatalog, camera: Camera, settings: TrackerSettings | None = None) -> None:
        from emulator.firmware.starid import make_identifier

        self.catalog = catalog
        self.camera = camera
        self.settings = settings or TrackerSettings()
        self._lis = make_identifier(self.settings.identifier, catalog, camera, **self.settings.identifier_options)
        self._tracking = (
            # No fallback inside: the firmware decides when to go lost-in-space (after lost_after misses).
            # A 1 px match radius: fitted centroids are good to ~0.1-0.4 px, and a blend of two close
            # stars (its fit pulled ~2 px towards the fainter one) must not bend the attitude.
            make_identifier("tracking", catalog, camera, fallback=False, match_radius_px=1.0)
            if self.settings.use_tracking else None
        )
        self._state = _State()
        self._id_order = np.argsort(catalog.ids)  # catalogue rows by id: rows = order[searchsorted(sorted, ids)]
        self._sorted_ids = catalog.ids[self._id_order]
        self._zero_point: float | None = None
        self._velocity: np.ndarray | None = None
        self._readout: Readout | None = None
        self._near_cache: tuple | None = None
        self._half_diagonal_rad = camera.half_diagonal_rad  # a property computed per call
        self._unit = np.ascontiguousarray(catalog.unit_icrf, dtype=np.float64)
        self._mag = np.ascontiguousarray(catalog.mag, dtype=np.float64)
        self._f, self._cx, self._cy = float(camera.focal_length_px), float(camera.cx), float(camera.cy)
        self._pinhole = not camera.has_distortion
        self._cos_reach = _cos_reach(camera)
        self._prior_cache: tuple | None = None  # (t_ns, last matrix, rate, the prior at t_ns)
        self._plan_boxes: tuple | None = None  # (the Readout of the last plan, its boxes as an int64 array)
        self._detector: tuple | None = None  # (settings, windowed detector with the settings' options)

    def warm_up(self) -> None:
        """Build the identifiers' lazy tables now (one solve of a synthetic frame), so the first
        real frame of a real-time run costs what every other frame costs."""
        from emulator.firmware.starid import make_scene

        scene = make_scene(self.catalog, self.camera, np.random.default_rng(0), noise_px=0.1, n_false=0, n_missing=0)
        solution = self._lis.identify(scene.xy, scene.brightness)
        # the compiled kernels of a TRACKING frame (loaded from the on-disk cache, or compiled on
        # a new machine): the plan, the tracking association, the accept path; no state is kept
        m = scene.sensor_from_icrf.as_matrix() if solution is None else solution.sensor_from_icrf.as_matrix()
        unit, mag = self._near(m[2])
        m = propagate(m, np.zeros(3), 0.0)
        plan_windows(unit, mag, self.camera, m, np.zeros(3), self.settings.exposure_s, uncertainty_px=1.0)
        if self._tracking is not None:
            self._tracking.identify(scene.xy, scene.brightness, prior=m)
            self._tracking.track(np.ascontiguousarray(scene.xy, dtype=np.float64), m)
            self._tracking.reset()
        accept_attitude(np.zeros((2, 2)), np.eye(3)[:2].copy(), np.zeros(2), np.ones(2), np.zeros(3), m,
                        self._f, self._cx, self._cy, np.zeros(1), m[None].copy(), 0.1, 2)
        accept_matched_packed(np.zeros((2, 2)), np.ones(2), np.zeros((2, 2), np.int64), np.zeros(2, np.int64),
                              self._unit, self._mag, np.zeros(3), m, self._f, self._cx, self._cy, np.zeros(1),
                              m[None].copy(), 2)

    # -- mode commands -------------------------------------------------------------------
    @property
    def mode(self) -> str:
        return self._state.mode

    def reboot(self, t_ns: int) -> None:
        """Power-cycle: back to BOOT, forgetting the attitude."""
        self._state = _State(mode="BOOT", boot_t_ns=t_ns, frame=self._state.frame)

    def skip_frames(self, n: int) -> None:
        """``n`` exposures went by unprocessed (the processor was busy): the frame counter moves on."""
        self._state.frame += n

    def standby(self, on: bool) -> None:
        if on:
            self._state.mode = "STANDBY"
        elif self._state.mode == "STANDBY":
            self._state.mode = "LOST_IN_SPACE"

    # -- readout ---------------------------------------------------------------------------
    def plan(self, t_ns: int, exposure_s: float | None = None) -> Readout:
        """The readout of the next frame (mid-exposure ``t_ns``): windows around the predicted
        stars in TRACKING, the full frame otherwise (see ``emulator.firmware.readout``).

        Changes no state: the frame's processing (:meth:`process`) acts on the plan's reason.
        """
        st, cfg = self._state, self.settings
        t_exp = cfg.exposure_s if exposure_s is None else float(exposure_s)
        if not (math.isfinite(t_exp) and 0 < t_exp <= 100):
            raise ValueError(f"exposure_s must be in (0, 100] s, got {exposure_s!r}")
        key = (st.frame + 1, int(t_ns), t_exp, st.mode)
        if st.planned is not None and st.planned[:4] == key:
            return st.planned[4]
        readout = self._plan(int(t_ns), t_exp)
        st.planned = (*key, readout)
        return readout

    def plan_boxes(self, readout: Readout) -> np.ndarray | None:
        """``readout``'s windows as the int64 (N, 4) array its tuple was made from, row for row,
        when ``readout`` is this tracker's last plan and has them (else None). Read only."""
        planned = self._plan_boxes
        return planned[1] if planned is not None and planned[0] is readout else None

    def full_frame_next(self) -> bool:
        """Whether the next frame is read in full for a reason known now, before its time: not
        in TRACKING, acquiring (one solution since lock), the periodic search due, or windowing
        off. (Its plan can still fall back to the full frame for reasons only its time shows:
        a prior with no catalogue star on the detector, a rate beyond the tracking limit.) A
        renderer can draw that frame's full background ahead while this frame is processed."""
        st, cfg = self._state, self.settings
        return (not cfg.windowed or self._tracking is None or st.mode != "TRACKING" or st.last_matrix is None
                or len(st.history) < 2 or bool(cfg.search_interval and st.since_full + 1 >= cfg.search_interval))

    def _plan(self, t_ns: int, t_exp: float) -> Readout:
        st, cfg = self._state, self.settings
        if not cfg.windowed or self._tracking is None:
            return Readout((), "windowing_off")
        if st.mode != "TRACKING" or st.last_matrix is None:
            return Readout((), "lost_in_space")
        if len(st.history) < 2:  # one solution since lock: no rate to predict the motion with
            return Readout((), "acquiring")
        if cfg.search_interval and st.since_full + 1 >= cfg.search_interval:
            return Readout((), "search")
        dt = (t_ns - st.last_t_ns) / NS_PER_S
        prior = self._prior(t_ns)
        f = self._f
        sx, sy, sz = st.sigma_rad
        # the prediction's 1-sigma: the attitude's (roll at the field's corner), the rate's change
        # over the last update carried over dt (unmodelled acceleration), growing while coasting,
        # and 0.5 px for what the prior leaves out (aberration of the image, distortion residuals)
        (rx, ry, rz), (px, py, pz) = st.rate.tolist(), st.prev_rate.tolist()
        dx, dy, dz = rx - px, ry - py, rz - pz
        drift = math.sqrt(dx * dx + dy * dy + dz * dz) * abs(dt) * f
        unc = math.sqrt((sx * f) ** 2 + (sy * f) ** 2 + (sz * self._half_diagonal_rad * f) ** 2
                        + drift ** 2 + 0.25) * (1 + st.misses)
        psf = cfg.psf_sigma_px if cfg.psf_sigma_px is not None else st.psf_sigma_px
        b = int(cfg.detect_options.get("bin_factor", 2))
        unit, mag = self._near(prior[2])
        if self._pinhole:  # the same plan with the camera's constants resolved once
            if not (math.isfinite(unc) and unc >= 0):
                raise ValueError(f"uncertainty_px must be finite and >= 0, got {unc}")
            readout, boxes = plan_pinhole(unit, mag, prior, st.rate, t_exp, self._f, self._cx, self._cy,
                                          self.camera.width, self.camera.height, self._cos_reach,
                                          3.5 * psf + 1.0 + 3.0 * unc, cfg.max_windows, max(cfg.min_identified, 3),
                                          cfg.max_window_px, b)
            self._plan_boxes = (readout, boxes)
            return readout
        return plan_windows(unit, mag, self.camera, prior, st.rate, t_exp,
                            uncertainty_px=unc, psf_sigma_px=psf, max_windows=cfg.max_windows,
                            min_stars=max(cfg.min_identified, 3), max_window_px=cfg.max_window_px, align=b)

    def _prior(self, t_ns: int) -> np.ndarray:
        """The lock propagated with the estimated rate to ``t_ns`` (the plan's and the frame's
        tracking prior: made once per frame)."""
        st = self._state
        c = self._prior_cache
        if c is not None and c[0] == t_ns and c[1] is st.last_matrix and c[2] is st.rate:
            return c[3]
        prior = propagate(st.last_matrix, st.rate, (t_ns - st.last_t_ns) / NS_PER_S)
        self._prior_cache = (t_ns, st.last_matrix, st.rate, prior)
        return prior

    def _near(self, boresight: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Catalogue stars within the half diagonal + 2 deg of a boresight, kept while the
        boresight stays within 1 deg of the one they were chosen for (a frame's plan then
        projects a few dozen stars, not the catalogue)."""
        cached = self._near_cache
        if cached is not None:
            (x, y, z), (u, v, w) = boresight.tolist(), cached[0]
            if x * u + y * v + z * w >= _COS_1DEG:
                return cached[1], cached[2]
        reach = math.cos(min(self._half_diagonal_rad + math.radians(2.0), math.pi / 2))
        rows = np.flatnonzero(self.catalog.unit_icrf @ boresight > reach)
        cached = self._near_cache = (boresight.tolist(), np.ascontiguousarray(self.catalog.unit_icrf[rows]),
                                     np.ascontiguousarray(self.catalog.mag[rows], dtype=np.float64))
        return cached[1], cached[2]

    # -- one frame -------------------------------------------------------------------------
    def process(self, image: np.ndarray, t_ns: int, *, blinded_by: str | None = None,
                observer_velocity_icrf_m_s: np.ndarray | None = None,
                readout: Readout | None = None) -> TrackerOutput:
        """Process one exposure whose mid-point is ``t_ns``.

        ``blinded_by`` ("sun", "earth", "moon") is the onboard bright-body prediction; when set
        the frame is reported invalid with that reason (what real trackers do with their
        ephemeris-based avoidance flags). ``observer_velocity_icrf_m_s`` enables the aberration
        correction (see :class:`TrackerSettings`). ``readout`` is the frame's :meth:`plan`
        (made here when not given); with windows only their pixels are read.
        """
        self._velocity = observer_velocity_icrf_m_s if self.settings.correct_aberration else None
        self._readout = readout
        st = self._state
        st.frame += 1
        if st.mode == "BOOT":
            if (t_ns - st.boot_t_ns) < self.settings.boot_time_s * NS_PER_S:
                return self._invalid(t_ns, "booting")
            st.mode = "LOST_IN_SPACE"
        if st.mode == "STANDBY":
            return self._invalid(t_ns, "standby")
        if st.mode == "FAULT":
            return self._invalid(t_ns, "fault")
        try:
            return self._solve(image, t_ns, blinded_by)
        except Exception:  # a firmware bug must not take the emulator down; FAULT is reported
            st.mode = "FAULT"
            raise

    def _solve(self, image: np.ndarray, t_ns: int, blinded_by: str | None) -> TrackerOutput:
        st, cfg = self._state, self.settings
        readout = self._readout if self._readout is not None else self.plan(t_ns)
        self._readout = readout
        if st.mode == "TRACKING" and readout.reason in LOCK_LOSING_READOUTS:  # the plan failed: lost
            st.mode, st.last_matrix, st.misses = "LOST_IN_SPACE", None, 0
        windowed = bool(readout.windows)
        if windowed:
            planned = self._plan_boxes
            if planned is not None and planned[0] is readout:  # the plan's boxes, options resolved once
                det = self._windows_detector()(image, planned[1])
            else:
                det = detect_windows(image, readout.windows, **{"max_stars": cfg.max_stars, **cfg.detect_options})
            st.since_full += 1
        else:
            det = detect(image, **{"max_stars": cfg.max_stars, **cfg.detect_options})
            st.since_full = 0
            point = det.sigma_px[~det.streak]
            if point.size >= 3:  # the PSF the windows must hold
                st.psf_sigma_px = float(np.median(point))
        n_det = len(det.xy)
        xy = det.xy[: cfg.max_stars]
        flux = det.flux[: cfg.max_stars]
        zp = self._zero_point if self._zero_point is not None else 20.0
        table, finite = centroid_table(xy, flux, zp, 16)  # (x, y, zp - 2.5 log10(max(flux, 1e-9))) rows
        centroids = tuple(map(tuple, table.tolist()))
        if blinded_by is not None:
            return self._fail(t_ns, f"{blinded_by}_in_fov", n_det, centroids)
        if len(xy) < 3:
            return self._fail(t_ns, "too_few_stars", n_det, centroids)
        solution, strategy = None, "lisa"
        if st.mode == "TRACKING" and self._tracking is not None and st.last_matrix is not None:
            prior = self._prior(t_ns)
            strategy = "tracking"
            if self._pinhole and finite:
                # the tracking identifier's attitude as its matrix: no Solution (nor its scipy Rotation)
                track = self._tracking.track(xy, prior)
                if track is not None:
                    return self._checked(track.matches, track.rows, track.covariance_rad2,
                                         track.false_match_probability, strategy, t_ns, xy, flux, n_det, centroids,
                                         None, track.matrix)
            else:
                track = solution = self._tracking.identify(xy, flux, prior=prior)
            if track is None and (windowed or st.misses + 1 < cfg.lost_after):
                # A tracking miss: coast on the prior and try tracking again next frame; the
                # (expensive) lost-in-space search runs only once the lock is declared lost (on
                # the full frame: a windowed frame's stars are too few to search in).
                return self._fail(t_ns, "no_match", n_det, centroids)
        if solution is None:
            solution = self._lis.identify(xy, flux)
            strategy = "lisa"
        if solution is None:
            return self._fail(t_ns, "no_match" if len(xy) >= cfg.min_identified else "too_few_stars",
                              n_det, centroids)
        return self._checked(solution.matches, self._rows(solution), solution.covariance_rad2,
                             solution.false_match_probability, strategy, t_ns, xy, flux, n_det, centroids, solution,
                             None)

    def _rows(self, solution) -> np.ndarray:
        """The catalogue rows of a solution's matched stars."""
        return self._id_order[np.searchsorted(self._sorted_ids, solution.matches[:, 1])]

    def _windows_detector(self):
        """The windowed detector with the settings' options (made again when the settings change)."""
        d = self._detector
        if d is None or d[0] is not self.settings:
            cfg = self.settings
            d = self._detector = (cfg, windows_detector(**{"max_stars": cfg.max_stars, **cfg.detect_options}))
        return d[1]

    def _checked(self, matches, rows, cov, prob, strategy, t_ns, xy, flux, n_det, centroids, solution,
                 matrix) -> TrackerOutput:
        """The identification's acceptance rules (enough matches, confident enough), then :meth:`_accept`."""
        cfg = self.settings
        if len(matches) < cfg.min_identified:
            return self._fail(t_ns, "no_match" if len(xy) >= cfg.min_identified else "too_few_stars",
                              n_det, centroids)
        if prob > cfg.max_false_match_probability:
            return self._fail(t_ns, "low_confidence", n_det, centroids)
        return self._lock(matches, rows, cov, prob, strategy, t_ns, xy, flux, n_det, centroids, solution, matrix)

    def _accept(self, solution, strategy, t_ns, xy, flux, n_det, centroids) -> TrackerOutput:
        """Lock on an identified frame's ``solution`` (a Solution)."""
        return self._lock(solution.matches, self._rows(solution), solution.covariance_rad2,
                          solution.false_match_probability, strategy, t_ns, xy, flux, n_det, centroids, solution, None)

    def _lock(self, matches, rows, cov, prob, strategy, t_ns, xy, flux, n_det, centroids, solution,
              matrix) -> TrackerOutput:
        """Lock on an identified frame: ``matches`` (K, 2: observation, catalogue id), ``rows``
        their catalogue rows, ``cov`` and ``prob`` the identification's covariance and
        false-match probability; the attitude is the ``solution``'s (a Solution) or ``matrix``."""
        st, cfg = self._state, self.settings
        if st.mode != "TRACKING" or st.last_matrix is None:
            st.history = []
        history = st.history[-(cfg.rate_window - 1):]
        if not self._pinhole:
            obs_idx = matches[:, 0].astype(int)
            m, q, rate, predicted = self._accept_general(solution, rows, obs_idx, xy, flux, history, t_ns)
            mxy = xy[obs_idx[:16]]
            d = mxy - predicted
            cols = np.column_stack([mxy, d]).T.tolist()  # x, y, dx, dy of the first 16 matched stars
            q, (wx, wy, wz) = q.tolist(), rate.tolist()
        else:  # the attitude, rate, zero point and predicted pixels in one compiled call
            if self._velocity is not None:
                beta = _checked_velocity(self._velocity) / SPEED_OF_LIGHT_M_S
                matrix = _NO_MATRIX
            elif solution is not None:
                beta, matrix = _NO_BETA, solution.sensor_from_icrf.as_matrix()
            else:
                beta = _NO_BETA
            hist_t = np.array([(ti - t_ns) / NS_PER_S for ti, _ in history])
            hist_m = np.array([mi for _, mi in history]) if history else _NO_HISTORY
            packed = accept_matched_packed(xy, flux, np.ascontiguousarray(matches, dtype=np.int64), rows, self._unit,
                                           self._mag, beta, matrix, self._f, self._cx, self._cy, hist_t, hist_m, 16)
            # attitude (9), quaternion (4), rate (3), zero point, (x, y, dx, dy) rows in one array:
            # its values as Python floats at once, the attitude and the rate as views of it
            vals = packed.tolist()
            m, rate = packed[:9].reshape(3, 3), packed[13:16]
            q, (wx, wy, wz), zp = vals[9:13], vals[13:16], vals[16]
            cols = (vals[17::4], vals[18::4], vals[19::4], vals[20::4])
            if self._velocity is None:
                q = canonical_xyzw(solution.sensor_from_icrf.as_quat() if solution is not None
                                   else quaternion_from_matrix(matrix)).tolist()
            if zp == zp:  # not NaN: some matched flux was positive
                self._zero_point = zp
        st.history = [*history, (t_ns, m)]
        st.prev_rate = st.rate if len(st.history) > 2 else rate
        st.rate = rate
        st.last_matrix, st.last_t_ns = m, t_ns
        st.mode, st.misses = "TRACKING", 0
        st.stable += 1
        matched = tuple(zip(matches[:16, 1].tolist(), *cols, strict=True))
        c00, c11, c22 = cov[0, 0], cov[1, 1], cov[2, 2]
        st.sigma_rad = (math.sqrt(max(float(c00), 0.0)), math.sqrt(max(float(c11), 0.0)),
                        math.sqrt(max(float(c22), 0.0)))
        rate_ok = math.degrees(math.sqrt(wx * wx + wy * wy + wz * wz)) <= cfg.max_rate_deg_s
        n_id = len(matches)
        prob = float(prob)
        return _locked_output(
            t_ns=t_ns, frame=st.frame, mode="TRACKING", valid=bool(rate_ok),
            reason="ok" if rate_ok else "rate_too_high",
            quaternion_xyzw=tuple(q), rate_rad_s=(wx, wy, wz),
            confidence=float(max(0.0, 1.0 - prob)),
            n_detected=n_det, n_identified=n_id,
            n_removed=max(0, len(xy) - n_id), stable_count=st.stable,
            centroids=centroids, matched=matched, sigma_arcsec=tuple(v * ARCSEC_PER_RAD for v in st.sigma_rad),
            strategy=strategy, false_match_probability=prob,
            **self._readout_fields(),
        )

    def _accept_general(self, solution, rows, obs_idx, xy, flux, history, t_ns):
        """:meth:`_accept`'s attitude work for a camera with distortion (NumPy): the attitude,
        its quaternion, the rate and the predicted pixels of the first 16 matched stars."""
        if self._velocity is not None:
            m = self._deaberrated(xy[obs_idx], rows)
            q = quaternion_from_matrix(m)  # unit, w >= 0
        else:
            rot = solution.sensor_from_icrf
            m = rot.as_matrix()
            q = canonical_xyzw(rot.as_quat())
        rate = _rate_from_history([*history, (t_ns, m)])
        self._calibrate(rows, obs_idx, flux)
        return m, q, rate, project(self.camera, self.catalog.unit_icrf[rows[:16]] @ m.T)

    def _fail(self, t_ns: int, reason: str, n_det: int, centroids: tuple) -> TrackerOutput:
        st = self._state
        st.stable = 0
        if st.mode == "TRACKING":
            st.misses += 1
            if st.misses >= self.settings.lost_after:
                st.mode = "LOST_IN_SPACE"
        return TrackerOutput(
            t_ns=t_ns, frame=st.frame, mode=st.mode, valid=False, reason=reason,
            n_detected=n_det, centroids=centroids,
            strategy="tracking" if st.mode == "TRACKING" else "lisa", **self._readout_fields(),
        )

    def _readout_fields(self) -> dict:
        r = self._readout
        return {} if r is None else {"readout": r.reason, "n_windows": len(r.windows)}

    def _invalid(self, t_ns: int, reason: str) -> TrackerOutput:
        return TrackerOutput(t_ns=t_ns, frame=self._state.frame, mode=self._state.mode, valid=False, reason=reason)

    # -- helpers ----------------------------------------------------------------------------
    def _deaberrated(self, xy: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """The attitude (sensor_from_icrf matrix) solved from the matched centroids ``xy`` against
        their catalogue directions (rows ``rows``) as the moving observer sees them."""
        from emulator.firmware.attitude import wahba_matrix
        from emulator.sensor.sky import aberrate

        if self.camera.has_distortion:
            obs = self.camera.unproject(xy)
        else:  # pinhole: (x - cx, y - cy, f) normalised
            obs = np.empty((len(xy), 3))
            obs[:, 0] = xy[:, 0] - self.camera.cx
            obs[:, 1] = xy[:, 1] - self.camera.cy
            obs[:, 2] = self.camera.focal_length_px
            obs /= np.sqrt(np.einsum("ij,ij->i", obs, obs))[:, None]
        apparent = aberrate(self.catalog.unit_icrf[rows], np.asarray(self._velocity, dtype=float))
        return wahba_matrix(obs, apparent)

    def _calibrate(self, rows: np.ndarray, obs_idx: np.ndarray, flux: np.ndarray) -> None:
        """The magnitude zero point from the matched stars' fluxes and catalogue magnitudes."""
        f = flux[obs_idx]
        good = f > 0
        if good.any():
            zp = np.sort(self.catalog.mag[rows][good] + 2.5 * np.log10(f[good])).tolist()
            k = len(zp)
            self._zero_point = zp[k // 2] if k % 2 else 0.5 * (zp[k // 2 - 1] + zp[k // 2])



_COS_1DEG = math.cos(math.radians(1.0))
_NO_BETA = np.zeros(0)
_NO_MATRIX = np.eye(3)
_NO_HISTORY = np.zeros((0, 3, 3))


def _checked_velocity(v) -> np.ndarray:
    """The observer's velocity as 3 floats (ValueError naming the accepted range otherwise)."""
    arr = np.asarray(v, dtype=float)
    if arr.shape == (3,):
        x, y, z = arr.tolist()
        speed2 = x * x + y * y + z * z
        if math.isfinite(speed2) and speed2 <= _MAX_SPEED_M_S ** 2:
            return arr
    raise ValueError(f"observer_velocity_icrf_m_s must be 3 finite numbers with |v| < {_MAX_SPEED_M_S:.3g} m/s, "
                     f"got {v}")


def _rotvecs_from_matrices(m: np.ndarray) -> np.ndarray:
    """Rotation vectors (N, 3) of rotation matrices (N, 3, 3) turning less than pi."""
    axis = np.stack([m[:, 2, 1] - m[:, 1, 2], m[:, 0, 2] - m[:, 2, 0], m[:, 1, 0] - m[:, 0, 1]], axis=1) * 0.5
    sin = np.sqrt(np.einsum("ij,ij->i", axis, axis))
    cos = (np.trace(m, axis1=1, axis2=2) - 1.0) * 0.5
    theta = np.arctan2(sin, cos)
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.where(sin > 1e-12, theta / sin, 1.0 + sin**2 / 6.0)
    return axis * scale[:, None]


def _rate_from_history(history: list) -> np.ndarray:
    """Sensor-frame inertial rate from attitudes over a short window: a least-squares slope.

    With ``sensor_from_icrf(t) ~= exp(-[w] (t - t0)) sensor_from_icrf(t0)``, the rotation vector
    of ``R(t) R(t_last)^-1`` is linear in ``t`` with slope ``-w``. ``history`` holds
    ``(t_ns, sensor_from_icrf matrix)`` pairs.
    """
    if len(history) < 2:
        return np.zeros(3)
    t_last, m_last = history[-1]
    t = np.array([(ti - t_last) / NS_PER_S for ti, _ in history])
    v = _rotvecs_from_matrices(np.stack([mi for _, mi in history]) @ m_last.T)
    tc = t - t.mean()
    denom = float(tc @ tc)
    if denom <= 0:
        return np.zeros(3)
    return -(tc @ (v - v.mean(axis=0))) / denom
