"""What the sky shows a star tracker: stars in view, stellar aberration, bright bodies, occlusion.

* :class:`Sky` indexes the catalogue's unit vectors in a ``cKDTree`` and returns the stars whose
  apparent (aberrated) directions project onto the detector for a given ``sensor_from_icrf``.
* :func:`aberrate` is the special-relativistic aberration of light for an observer moving at
  velocity ``v`` (``u' = (u / gamma + beta + gamma / (1 + gamma) (u . beta) beta) / (1 + u . beta)``);
  to first order a star moves by ``|beta| sin(theta)`` rad toward the apex of the motion.
  :func:`earth_velocity_icrf_m_s` gives the Earth's orbital velocity (low-precision solar
  theory, ~0.5 % accurate, i.e. < 0.1 arcsec of aberration) so callers can add it to the
  spacecraft's orbital velocity.
* :func:`bright_body_check` tests Sun, Earth and Moon against exclusion angles; Earth and Moon
  are limb-aware (the angle is measured to the nearest point of their disc).
* :func:`occluded` casts MuJoCo rays from the sensor site to hide stars behind the spacecraft.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from catalog import StarCatalog
from emulator.sensor.camera import Camera
from emulator.sensor.camera_kernels import aberrate_rows, in_bounds, rotation_matrix_ok
from emulator.sensor.sky_kernels import (
    BLAS_ADDRESSES,
    aberrate_blas,
    body_vectors,
    pinhole_query,
    pinhole_select,
    pinhole_view_select,
    rows_within_gather,
    select_in_view,
)

__all__ = [
    "BodyEnvironment",
    "BodyStatus",
    "BodyView",
    "CANDIDATE_MARGIN_RAD",
    "Exclusion",
    "SPEED_OF_LIGHT_M_S",
    "Sky",
    "StarsInView",
    "aberrate",
    "bright_body_check",
    "check_rotation",
    "earth_velocity_icrf_m_s",
    "occluded",
]

SPEED_OF_LIGHT_M_S = 299_792_458.0
_AU_M = 149_597_870_700.0
_MAX_SPEED_M_S = 0.01 * SPEED_OF_LIGHT_M_S


def check_rotation(sensor_from_icrf: Rotation, name: str = "sensor_from_icrf") -> None:
    """ValueError unless ``sensor_from_icrf`` is a single scipy Rotation with a finite quaternion."""
    if not isinstance(sensor_from_icrf, Rotation) or not sensor_from_icrf.single:
        raise ValueError(f"{name} must be a single scipy Rotation, got {type(sensor_from_icrf)!r}")
    if not np.all(np.isfinite(sensor_from_icrf.as_quat())):
        raise ValueError(f"{name} must have a finite quaternion, got {sensor_from_icrf.as_quat()}")


def _matrix(sensor_from_icrf: Rotation | np.ndarray, name: str = "sensor_from_icrf") -> np.ndarray:
    """The rotation matrix of a checked ``sensor_from_icrf``: a single scipy Rotation (one scipy
    call: matrix products on a few vectors are ~10x cheaper than ``Rotation.apply``) or already
    its (3, 3) rotation matrix (the frame loop's, built from floats without scipy)."""
    if isinstance(sensor_from_icrf, np.ndarray):
        m = sensor_from_icrf
        if m.shape != (3, 3) or m.dtype.kind not in "fiu" or not rotation_matrix_ok(np.asarray(m, float), 1e-9):
            raise ValueError(f"{name} as a matrix must be a finite (3, 3) rotation matrix, got {m!r}")
        return m
    if not isinstance(sensor_from_icrf, Rotation) or not sensor_from_icrf.single:
        raise ValueError(f"{name} must be a single scipy Rotation or its (3, 3) matrix, got "
                         f"{type(sensor_from_icrf)!r}")
    m = sensor_from_icrf.as_matrix()
    if not np.all(np.isfinite(m)):
        raise ValueError(f"{name} must have a finite quaternion, got {sensor_from_icrf.as_quat()}")
    return m


def _check_velocity(v: np.ndarray | None, name: str) -> np.ndarray | None:
    return _checked_velocity(v, name)[0]


def _checked_velocity(v: np.ndarray | None, name: str) -> tuple[np.ndarray | None, float]:
    """:func:`_check_velocity`'s velocity and its norm (``np.linalg.norm``, 0 for ``None``)."""
    if v is None:
        return None, 0.0
    v = np.asarray(v, dtype=float)
    if v.shape != (3,) or not all(map(math.isfinite, v.tolist())):
        raise ValueError(f"{name} must be 3 finite numbers with |v| < {_MAX_SPEED_M_S:.3g} m/s, got {v}")
    speed = math.sqrt(float(v.dot(v)))  # np.linalg.norm's arithmetic for a 1-D float array, without its overhead
    if speed > _MAX_SPEED_M_S:
        raise ValueError(f"{name} must be 3 finite numbers with |v| < {_MAX_SPEED_M_S:.3g} m/s, got {v}")
    return v, speed


def aberrate(u_icrf: np.ndarray, observer_velocity_icrf_m_s: np.ndarray) -> np.ndarray:
    """Apparent unit vectors (N, 3) of true directions ``u_icrf`` seen by a moving observer."""
    return _aberrate(np.atleast_2d(np.asarray(u_icrf, dtype=float)),
                     _check_velocity(observer_velocity_icrf_m_s, "observer_velocity_icrf_m_s"))


def _aberrate(u: np.ndarray, velocity: np.ndarray) -> np.ndarray:
    """:func:`aberrate` of (N, 3) unit vectors for a checked velocity: the dot products in NumPy,
    the per-star rest in one compiled pass (the same arithmetic, the same bits)."""
    beta = velocity / SPEED_OF_LIGHT_M_S
    b2 = float(beta @ beta)
    gamma = 1.0 / math.sqrt(1.0 - b2)  # np.sqrt's IEEE square root
    return aberrate_rows(np.ascontiguousarray(u), beta, gamma, u @ beta)


def earth_velocity_icrf_m_s(t_tt_jd: float) -> np.ndarray:
    """The Earth's heliocentric orbital velocity in ICRF (m/s) at a TT Julian date.

    Derivative of the low-precision solar coordinates of the Astronomical Almanac (section C,
    "Sun, low precision", valid 1950–2050: about 0.01 deg in longitude). The Sun-barycentre
    offset (~13 m/s) and the Earth–Moon wobble (~12 m/s) are neglected (< 1e-7 rad aberration).
    """
    if not (np.isfinite(t_tt_jd) and 2_415_020.0 <= t_tt_jd <= 2_488_070.0):
        raise ValueError(f"t_tt_jd must be a Julian date in [2415020, 2488070] (1900–2100), got {t_tt_jd}")
    h = 0.01  # days; central difference
    p_plus, p_minus = _earth_position_icrf_m(t_tt_jd + h), _earth_position_icrf_m(t_tt_jd - h)
    return (p_plus - p_minus) / (2 * h * 86400.0)


def _earth_position_icrf_m(t_jd: float) -> np.ndarray:
    n = t_jd - 2_451_545.0
    g = np.deg2rad(357.528 + 0.9856003 * n)
    lam = np.deg2rad(280.460 + 0.9856474 * n + 1.915 * np.sin(g) + 0.020 * np.sin(2 * g))
    r = 1.00014 - 0.01671 * np.cos(g) - 0.00014 * np.cos(2 * g)
    eps = np.deg2rad(23.439 - 4.0e-7 * n)
    sun_geo = r * np.array([np.cos(lam), np.cos(eps) * np.sin(lam), np.sin(eps) * np.sin(lam)])
    return -sun_geo * _AU_M


@dataclass(frozen=True, eq=False)
class StarsInView:
    """Stars whose apparent directions land on the detector, brightest first.

    Attributes:
        ids: catalogue ids (N,).
        v_sensor: apparent unit vectors in the sensor frame (N, 3).
        mag: catalogue magnitudes (N,).
        xy: projected pixel coordinates (N, 2).
    """

    ids: np.ndarray
    v_sensor: np.ndarray
    mag: np.ndarray
    xy: np.ndarray

    def __len__(self) -> int:
        return len(self.ids)


class Sky:
    """The catalogue with a spatial index, for fast field-of-view queries."""

    def __init__(self, stars: StarCatalog) -> None:
        if len(stars) == 0:
            raise ValueError("stars must hold at least one star, got an empty catalogue")
        self.stars = stars
        self._tree = cKDTree(np.asarray(stars.unit_icrf, dtype=float))
        self._unit = np.asarray(stars.unit_icrf, dtype=float)
        self._ids, self._mag = np.ascontiguousarray(stars.ids), np.ascontiguousarray(stars.mag)
        # (boresight, wide cone's half-angle, mag limit, candidate rows), newest first: one per camera head
        # that shares this sky (each head's boresight points elsewhere)
        self._cache: list[tuple] = []

    def stars_in_view(
        self,
        sensor_from_icrf: Rotation | np.ndarray,
        camera: Camera,
        *,
        observer_velocity_icrf_m_s: np.ndarray | None = None,
        margin_px: float = 3.0,
        mag_limit: float | None = None,
    ) -> StarsInView:
        """Stars whose apparent direction projects within ``margin_px`` outside the detector edge.

        ``sensor_from_icrf``: a scipy Rotation or its (3, 3) matrix.

        ``observer_velocity_icrf_m_s`` (Earth's orbit plus the spacecraft's; ``None`` for none)
        switches on stellar aberration. ``mag_limit`` drops fainter stars.
        """
        m = _matrix(sensor_from_icrf)
        vel, speed = _checked_velocity(observer_velocity_icrf_m_s, "observer_velocity_icrf_m_s")
        if not (math.isfinite(margin_px) and -1e4 < margin_px < 1e4):
            raise ValueError(f"margin_px must be finite in (-1e4, 1e4), got {margin_px}")
        boresight_icrf = m[2].copy()  # the sensor's +Z in ICRF: the matrix's third row
        angle = camera.half_diagonal_rad + max(margin_px, 0.0) / camera.focal_length_px \
            + 2.0 * speed / SPEED_OF_LIGHT_M_S + 1e-6
        angle = min(angle, math.pi)
        chord = 2.0 * np.sin(angle / 2.0)
        grow = -margin_px
        if (BLAS_ADDRESSES is not None and self._unit is self.stars.unit_icrf and not camera.has_distortion
                and m.dtype == _F8 and m.flags.c_contiguous):
            # the cone filter, the aberration and the selection in one compiled call (sky_kernels.py)
            # (on the cone's own compact copies of its rows' vectors, ids and magnitudes: a frame reads
            # ~40 kB in order instead of ~1500 scattered rows of the whole catalogue's arrays)
            b0, b1, b2 = boresight_icrf.tolist()
            local, unit, ids, mag = self._candidate_cone(boresight_icrf, angle, mag_limit)[4]
            found = pinhole_query(BLAS_ADDRESSES, unit, local, b0, b1, b2, chord * chord, ids, mag, vel is not None,
                                  _NO_VELOCITY if vel is None else vel, SPEED_OF_LIGHT_M_S, m,
                                  (float(camera.focal_length_px), float(camera.cx), float(camera.cy), -0.5 + grow,
                                   camera.width - 0.5 - grow, -0.5 + grow, camera.height - 0.5 - grow))
            out = object.__new__(StarsInView)  # StarsInView(*found), its __dict__ at once
            out.__dict__.update(zip(_STARS_FIELDS, found, strict=True))
            return out
        rows, u = self._candidates(boresight_icrf, chord, angle, mag_limit)
        if self._unit is not self.stars.unit_icrf:  # (a catalogue not in float64: its own values)
            u = self.stars.unit_icrf[rows]
        if vel is not None and rows.size:
            if BLAS_ADDRESSES is not None and u.dtype == _F8 and u.flags.c_contiguous:  # one compiled call
                u = aberrate_blas(BLAS_ADDRESSES[0], BLAS_ADDRESSES[1], u, vel, SPEED_OF_LIGHT_M_S)
            else:
                u = _aberrate(u, vel)
        # camera.in_image(xy, -margin_px) and a finite x, then the kept rows brightest first (a
        # stable sort), gathered: one compiled pass (with the projection for a pinhole camera, and
        # u @ m.T by NumPy's own BLAS call when u and m are C-contiguous float64)
        bounds = (-0.5 + grow, camera.width - 0.5 - grow, -0.5 + grow, camera.height - 0.5 - grow)
        pinhole = rows.size and not camera.has_distortion
        if (pinhole and BLAS_ADDRESSES is not None and u.dtype == _F8 and u.flags.c_contiguous
                and m.dtype == _F8 and m.flags.c_contiguous):
            found = pinhole_view_select(BLAS_ADDRESSES[1], BLAS_ADDRESSES[2], rows, self._ids, self._mag, u, m,
                                        float(camera.focal_length_px), float(camera.cx), float(camera.cy), *bounds)
        elif pinhole:
            found = pinhole_select(rows, self._ids, self._mag, u @ m.T, float(camera.focal_length_px),
                                   float(camera.cx), float(camera.cy), *bounds)
        else:
            v = u @ m.T if rows.size else np.zeros((0, 3))
            xy = camera.project(v) if rows.size else np.zeros((0, 2))
            found = select_in_view(rows, in_bounds(xy, *bounds), self._ids, self._mag, v, xy)
        out = object.__new__(StarsInView)  # StarsInView(*found), its __dict__ at once
        out.__dict__.update(zip(_STARS_FIELDS, found, strict=True))
        return out


    def _candidates(self, boresight_icrf: np.ndarray, chord: float, angle: float,
                    mag_limit: float | None) -> tuple[np.ndarray, np.ndarray]:
        """Catalogue rows (sorted) within ``chord`` (Euclidean, unit vectors) of the boresight, and
        their unit vectors (``unit_icrf[rows]``): the rows are what
        the tree query of that radius returns, taken from the rows of a cone ``CANDIDATE_MARGIN_RAD``
        wider, queried once and reused while the cone of half-angle ``angle`` about the new
        boresight lies inside that wide one (its angle from the wide cone's axis at most the wide
        half-angle less ``angle``: the cone's own angle may change from query to query, e.g. with
        the aberration's speed term, without a new tree query)."""
        b0, b1, b2 = boresight_icrf.tolist()
        return rows_within_gather(self._unit, self._candidate_cone(boresight_icrf, angle, mag_limit)[3], b0, b1, b2,
                                  chord * chord)

    def _candidate_cone(self, boresight_icrf: np.ndarray, angle: float, mag_limit: float | None) -> tuple:
        """The cached wide cone holding the cone of half-angle ``angle`` about ``boresight_icrf``
        (queried from the tree when none does; see :meth:`_candidates`): (axis, wide half-angle, mag limit, sorted rows,
        (``arange(len(rows))``, and the rows' unit vectors, ids and magnitudes: compact copies))."""
        c = None
        for e in self._cache:
            room = e[1] - angle - 1e-9  # how far the boresight may be from the wide cone's axis
            if e[2] == mag_limit and room >= 0.0 and float(boresight_icrf @ e[0]) >= math.cos(room):
                c = e
                break
        if c is None:
            wide_angle = min(angle + CANDIDATE_MARGIN_RAD, np.pi)
            wide = 2.0 * math.sin(wide_angle / 2.0)
            rows = np.asarray(self._tree.query_ball_point(boresight_icrf, wide), dtype=np.int64)
            if mag_limit is not None and rows.size:
                rows = rows[self.stars.mag[rows] <= mag_limit]
            rows.sort()  # catalogue order is brightest first
            compact = (np.arange(rows.size, dtype=np.int64), self._unit[rows], self._ids[rows], self._mag[rows])
            c = (boresight_icrf, wide_angle, mag_limit, rows, compact)
            self._cache = [c, *self._cache[:CANDIDATE_CACHE_SIZE - 1]]
        return c


_STARS_FIELDS = ("ids", "v_sensor", "mag", "xy")
_NO_VELOCITY = np.zeros(3)  # (pinhole_query's velocity argument when there is none: not read)

CANDIDATE_CACHE_SIZE = 8
"""How many candidate cones :meth:`Sky.stars_in_view` keeps (tracker heads sharing one sky)."""

CANDIDATE_MARGIN_RAD = math.radians(1.0)
"""How far (rad) the boresight may move before :meth:`Sky.stars_in_view` queries the tree again
(the candidate cone is this much wider than the field's)."""


# -- bright bodies ------------------------------------------------------------------------


@dataclass(frozen=True)
class BodyEnvironment:
    """Where the bright bodies are, seen from the spacecraft (the dynamics' ephemeris output).

    Unit vectors from the spacecraft in ICRF and angular radii in radians.
    """

    sun_icrf: np.ndarray
    moon_icrf: np.ndarray
    earth_icrf: np.ndarray
    sun_radius_rad: float = 4.65e-3
    moon_radius_rad: float = 4.5e-3
    earth_radius_rad: float = 1.2
    sunlit_fraction: float = 1.0

    def __post_init__(self) -> None:
        for name in ("sun_icrf", "moon_icrf", "earth_icrf"):
            v = np.asarray(getattr(self, name), dtype=float)
            # np.linalg.norm's arithmetic (sqrt of the dot product) without its overhead
            n = 0.0
            if v.shape == (3,):
                x, y, z = v.tolist()
                if math.isfinite(x) and math.isfinite(y) and math.isfinite(z):
                    n = math.sqrt(float(v.dot(v)))
            if n < 1e-12:
                raise ValueError(f"{name} must be a finite non-zero 3-vector, got {getattr(self, name)}")
            object.__setattr__(self, name, v / n)
        for name in ("sun_radius_rad", "moon_radius_rad", "earth_radius_rad"):
            r = getattr(self, name)
            if not (math.isfinite(r) and 0.0 <= r < math.pi / 2):
                raise ValueError(f"{name} must be in [0, pi/2) rad, got {r}")
        if not (math.isfinite(self.sunlit_fraction) and 0.0 <= self.sunlit_fraction <= 1.0):
            raise ValueError(f"sunlit_fraction must be in [0, 1], got {self.sunlit_fraction}")


def _environment_from(env: object) -> BodyEnvironment:
    """A BodyEnvironment from any object with the same fields (``*_radius_rad`` or
    ``*_angular_radius_rad``), e.g. the dynamics' ``Environment``."""
    fast = _fast_environment(env)
    if fast is not None:
        return fast
    def radius(body: str, names: tuple[str, str]) -> float:
        for name in names:
            r = getattr(env, name, _MISSING)  # (not hasattr + getattr: a missing name raised twice)
            if r is not _MISSING:
                return float(r)
        raise ValueError(f"env must give {body}_radius_rad (or {body}_angular_radius_rad)")
    return BodyEnvironment(
        np.asarray(env.sun_icrf, float), np.asarray(env.moon_icrf, float), np.asarray(env.earth_icrf, float),
        radius("sun", _RADIUS_NAMES[0]), radius("moon", _RADIUS_NAMES[1]), radius("earth", _RADIUS_NAMES[2]),
        float(getattr(env, "sunlit_fraction", 1.0)),
    )


def _fast_environment(env: object) -> BodyEnvironment | None:
    """``_environment_from(env)`` for an environment of the dynamics (``Environment``: float64
    3-vectors, ``*_angular_radius_rad``) that passes every check, the same normalisation
    (``v / sqrt(v . v)``, NumPy's dot and division) without the checks' NumPy calls and the frozen
    ``__init__``'s: its ``__dict__`` filled at once. None (the general constructor, which names
    what is wrong) for anything else."""
    if not _fast_kind_cached(type(env)):
        return None
    vectors = (env.sun_icrf, env.moon_icrf, env.earth_icrf)
    radii = (env.sun_angular_radius_rad, env.moon_angular_radius_rad, env.earth_angular_radius_rad)
    lit = env.sunlit_fraction
    values = []
    for v in vectors:
        if type(v) is not np.ndarray or v.dtype != _F8 or v.shape != (3,):
            return None
        x, y, z = v.tolist()
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
            return None
        n = math.sqrt(float(v.dot(v)))
        if n < 1e-12:
            return None
        values.append(v / n)
    for r in radii:
        if type(r) is not float or not (math.isfinite(r) and 0.0 <= r < math.pi / 2):
            return None
    if type(lit) is not float or not (math.isfinite(lit) and 0.0 <= lit <= 1.0):
        return None
    out = object.__new__(BodyEnvironment)
    out.__dict__.update(zip(_BODY_ENV_FIELDS, (*values, *radii, lit), strict=True))
    return out


_F8 = np.dtype(np.float64)
_MISSING = object()
_RADIUS_NAMES = tuple((f"{b}_radius_rad", f"{b}_angular_radius_rad") for b in ("sun", "moon", "earth"))
_VECTOR_NAMES = ("sun_icrf", "moon_icrf", "earth_icrf")
_ANGULAR_NAMES = tuple(r[1] for r in _RADIUS_NAMES)
_FAST_KINDS: dict[type, bool] = {}  # environment type -> may take _fast_environment


@dataclass(frozen=True)
class Exclusion:
    """Exclusion half-angles (rad): Sun to its centre; Earth and Moon to their limb."""

    sun_rad: float = np.deg2rad(40.0)
    earth_limb_rad: float = np.deg2rad(20.0)
    moon_limb_rad: float = np.deg2rad(10.0)

    def __post_init__(self) -> None:
        for name in ("sun_rad", "earth_limb_rad", "moon_limb_rad"):
            a = getattr(self, name)
            if not (np.isfinite(a) and 0.0 <= a <= np.pi):
                raise ValueError(f"{name} must be in [0, pi] rad, got {a}")


@dataclass(frozen=True)
class BodyView:
    """One bright body as the sensor sees it.

    Attributes:
        v_sensor: unit vector to the body's centre in the sensor frame.
        radius_rad: angular radius.
        boresight_angle_rad: angle from the boresight to the centre.
        limb_angle_rad: angle from the boresight to the nearest point of the disc (<= 0 inside).
        excluded: inside the exclusion cone.
        in_fov: some of the disc may fall on the detector (conservative: the half-diagonal cone).
    """

    v_sensor: np.ndarray
    radius_rad: float
    boresight_angle_rad: float
    limb_angle_rad: float
    excluded: bool
    in_fov: bool


@dataclass(frozen=True)
class BodyStatus:
    """Sun, Earth and Moon seen from the sensor."""

    sun: BodyView
    earth: BodyView
    moon: BodyView
    sunlit_fraction: float = 1.0

    @property
    def any_excluded(self) -> bool:
        return self.sun.excluded or self.earth.excluded or self.moon.excluded

    @property
    def excluded_names(self) -> tuple[str, ...]:
        return tuple(n for n in ("sun", "earth", "moon") if getattr(self, n).excluded)

    @property
    def blinded_by(self) -> str | None:
        """The first excluded body (``"sun"``, ``"earth"``, ``"moon"``) or ``None``."""
        names = self.excluded_names
        return names[0] if names else None


_DEFAULT_EXCLUSION = Exclusion()


def bright_body_check(
    sensor_from_icrf: Rotation | np.ndarray, camera: Camera, env: BodyEnvironment, exclusion: Exclusion | None = None
) -> BodyStatus:
    """Exclusion flags and angles of the Sun (centre), Earth and Moon (limb-aware).

    ``sensor_from_icrf``: a scipy Rotation or its (3, 3) matrix.

    ``env`` is a :class:`BodyEnvironment` or any object with the same attributes (the dynamics'
    ``Environment``); ``exclusion`` defaults to :class:`Exclusion()`.
    """
    m = _matrix(sensor_from_icrf)
    exclusion = _DEFAULT_EXCLUSION if exclusion is None else exclusion
    half_diag = camera.half_diagonal_rad
    fast = _fast_views(m, env)
    if fast is not None:  # the vectors in one compiled call (sky_kernels.body_vectors, the same bits)
        vectors, radii, lit = fast
        return _status(vectors[0], vectors[1], vectors[2], *radii, lit, exclusion, half_diag)
    if not isinstance(env, BodyEnvironment):
        env = _environment_from(env)
    return _status(m @ env.sun_icrf, m @ env.earth_icrf, m @ env.moon_icrf, env.sun_radius_rad, env.earth_radius_rad,
                   env.moon_radius_rad, env.sunlit_fraction, exclusion, half_diag)


def _fast_views(m: np.ndarray, env: object) -> tuple | None:
    """The bright-body check's sensor-frame vectors (Sun, Earth, Moon), their angular radii and the
    sunlit fraction, by :func:`~emulator.sensor.sky_kernels.body_vectors` (NumPy's own BLAS calls:
    the same bits as ``m @ v`` after ``_environment_from``'s normalisation), for a C-contiguous
    float64 matrix and a :class:`BodyEnvironment` or an environment of the dynamics that passes
    the checks; None (the NumPy path) otherwise."""
    if BLAS_ADDRESSES is None or m.dtype != _F8 or not m.flags.c_contiguous:
        return None
    if isinstance(env, BodyEnvironment):
        normalise = False
        radii = (env.sun_radius_rad, env.earth_radius_rad, env.moon_radius_rad)
    else:
        if not _fast_kind_cached(type(env)):
            return None
        normalise = True
        radii = (env.sun_angular_radius_rad, env.earth_angular_radius_rad, env.moon_angular_radius_rad)
        for r in radii:
            if type(r) is not float or not (math.isfinite(r) and 0.0 <= r < math.pi / 2):
                return None
    lit = env.sunlit_fraction
    if type(lit) is not float or not (math.isfinite(lit) and 0.0 <= lit <= 1.0):
        return None
    bodies = (env.sun_icrf, env.earth_icrf, env.moon_icrf)
    for v in bodies:
        if type(v) is not np.ndarray or v.dtype != _F8 or v.shape != (3,) or not v.flags.c_contiguous:
            return None
    vectors, ok = body_vectors(BLAS_ADDRESSES[0], BLAS_ADDRESSES[1], m, bodies, normalise)
    return (vectors, radii, lit) if ok else None


def _status(sun_v: np.ndarray, earth_v: np.ndarray, moon_v: np.ndarray, sun_r: float, earth_r: float,
            moon_r: float, lit: float, exclusion: Exclusion, half_diag: float) -> BodyStatus:
    """:func:`bright_body_check`'s BodyStatus of the sensor-frame vectors and angular radii (the
    objects' ``__dict__`` filled at once)."""
    views = []
    sun_on = lit > 0.0  # eclipsed (sunlit fraction 0): the Sun cannot blind the sensor
    new = object.__new__
    for v, radius, limit, limb_aware in ((sun_v, sun_r, exclusion.sun_rad, False),
                                         (earth_v, earth_r, exclusion.earth_limb_rad, True),
                                         (moon_v, moon_r, exclusion.moon_limb_rad, True)):
        x, y, z = v.tolist()
        theta = math.atan2(math.hypot(x, y), z)
        limb = theta - radius
        on = sun_on or limb_aware
        out = new(BodyView)
        d = out.__dict__  # (the fields in their order, stored one by one: no zip, no tuple)
        d["v_sensor"] = v
        d["radius_rad"] = float(radius)
        d["boresight_angle_rad"] = theta
        d["limb_angle_rad"] = limb
        d["excluded"] = on and bool((limb if limb_aware else theta) < limit)
        d["in_fov"] = on and bool(limb < half_diag)
        views.append(out)
    status = new(BodyStatus)
    d = status.__dict__
    d["sun"], d["earth"], d["moon"], d["sunlit_fraction"] = views[0], views[1], views[2], float(lit)
    return status


def _fast_kind(kind: type) -> bool:
    """Whether an environment type may take the fast paths: a dataclass with the angular radii
    and not the plain ones (which the general path would take first)."""
    names = set(getattr(kind, "__dataclass_fields__", ()))
    return (names >= {*_VECTOR_NAMES, *_ANGULAR_NAMES, "sunlit_fraction"}
            and not any(hasattr(kind, r[0]) or r[0] in names for r in _RADIUS_NAMES))


def _fast_kind_cached(kind: type) -> bool:
    """:func:`_fast_kind`, decided once per type."""
    ok = _FAST_KINDS.get(kind)
    if ok is None:
        ok = _FAST_KINDS[kind] = _fast_kind(kind)
    return ok


_BODY_ENV_FIELDS = ("sun_icrf", "moon_icrf", "earth_icrf", "sun_radius_rad", "moon_radius_rad", "earth_radius_rad",
                    "sunlit_fraction")


# -- self-occlusion -----------------------------------------------------------------------


def occluded(
    model: object,
    data: object,
    site_pos_world: np.ndarray,
    directions_world: np.ndarray,
    *,
    body_exclude: int = -1,
    geomgroup: np.ndarray | None = None,
    include_static: bool = True,
) -> np.ndarray:
    """True for each direction whose ray from the sensor site hits the spacecraft's geometry.

    Uses ``mujoco.mj_multiRay`` (one call for all rays). ``body_exclude`` skips one body (e.g. the
    tracker's own housing); ``geomgroup`` is a 6-element uint8 mask as in ``mjvOption``.
    """
    import mujoco

    pnt = np.asarray(site_pos_world, dtype=np.float64).reshape(3)
    vec = np.ascontiguousarray(np.atleast_2d(np.asarray(directions_world, dtype=np.float64)))
    if vec.shape[-1] != 3 or not np.all(np.isfinite(vec)) or not np.all(np.isfinite(pnt)):
        raise ValueError(f"directions_world must be finite (N, 3) and site_pos_world finite (3,), got {vec.shape}")
    n = len(vec)
    if n == 0:
        return np.zeros(0, dtype=bool)
    vec = vec / np.linalg.norm(vec, axis=1, keepdims=True)
    geomid = np.full(n, -1, dtype=np.int32)
    dist = np.full(n, -1.0, dtype=np.float64)
    group = None if geomgroup is None else np.asarray(geomgroup, dtype=np.uint8).reshape(6)
    mujoco.mj_multiRay(model, data, pnt, vec.reshape(-1), group, bool(include_static),
                       int(body_exclude), geomid, dist, None, n, float(np.finfo(float).max))
    return dist >= 0.0
