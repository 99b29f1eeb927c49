"""``tracking``: recursive identification from the previous attitude and the body rate.

The prior attitude (given, or this identifier's last solution) is propagated over ``dt_s`` with
the sensor-frame rate ``rate_sensor_rad_s`` (``sensor_from_icrf(t + dt) =
exp(-[omega dt]x) sensor_from_icrf(t)``; without a rate, the rate estimated from the last two
solutions). Catalogue stars near the predicted field (a cached neighbourhood, refreshed when
the boresight moves) are rotated into the sensor frame; every observed direction takes its
nearest predicted star inside a gate (one small matrix product of unit vectors), the attitude is
refined on the matches by Gauss-Newton steps of the Wahba problem (exact for the small
corrections of tracking, :func:`emulator.firmware.attitude.gauss_newton_step`; the association
and the steps are one compiled call, ``tracking_kernel.track_core``), matches with residuals
above the match radius are dropped, and the result is scored with the shared false-match
probability (one hypothesis; the number of predicted stars is bounded by those within the
detector's half diagonal, which errs on the strict side). On loss (too few matches, a poor
score, an ambiguous association, no prior) it falls back to the lost-in-space identifier
``fast``. Everything is plain 3x3 matrices and small arrays: the per-frame cost is a few dozen
numpy calls.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np
from scipy.spatial.transform import Rotation

from catalog import StarCatalog
from emulator.firmware.attitude import quaternion_from_matrix, rotation_from_quaternion
from emulator.firmware.starid.base import Solution, sanitize_observations
from emulator.firmware.starid.fast import FastIdentifier
from emulator.firmware.starid.numeric import binomial_tail, rotvec_matrix
from emulator.firmware.starid.tracking_kernel import track_core, track_frame
from emulator.sensor.camera import Camera

__all__ = ["Track", "TrackingIdentifier"]

class TrackingIdentifier:
    """Star tracking with a lost-in-space fallback.

    Args:
        gate_px: largest distance between a predicted and an observed star when the motion is
            modelled (the gate grows by 10 % of the predicted motion, and to ``gate_px_no_rate``
            when no rate is known).
        gate_px_no_rate: the gate without any rate information.
        match_radius_px: residual above which a match is dropped after the fit.
        min_matches: fewest matches kept in track.
        max_false_probability: acceptance threshold of the false-match probability.
        centroid_sigma_px: noise for the covariance (None: from residuals).
        fallback: use ``fast`` when tracking fails (options in ``fast_options``).
    """

    name = "tracking"

    def __init__(
        self,
        catalog: StarCatalog,
        camera: Camera,
        *,
        gate_px: float = 6.0,
        gate_px_no_rate: float = 25.0,
        match_radius_px: float = 2.0,
        min_matches: int = 4,
        max_false_probability: float = 1e-6,
        centroid_sigma_px: float | None = None,
        fallback: bool = True,
        fast_options: dict | None = None,
    ) -> None:
        for name, value in (("gate_px", gate_px), ("gate_px_no_rate", gate_px_no_rate),
                            ("match_radius_px", match_radius_px)):
            if not (np.isfinite(value) and 0 < value < 1e3):
                raise ValueError(f"{name} must be in (0, 1000) px, got {value}")
        if min_matches < 3:
            raise ValueError(f"min_matches must be >= 3, got {min_matches}")
        self.catalog = catalog
        self.camera = camera
        self.gate_px = float(gate_px)
        self.gate_px_no_rate = float(gate_px_no_rate)
        self.min_matches = int(min_matches)
        self.max_false_probability = float(max_false_probability)
        self.fallback = bool(fallback)
        self._fast_options = dict(fast_options or {})
        if centroid_sigma_px is not None:
            self._fast_options.setdefault("centroid_sigma_px", centroid_sigma_px)
        self._fast: FastIdentifier | None = None
        f = camera.focal_length_px
        self._f = f
        self._c = np.array([camera.cx, camera.cy])
        self._match_rad = match_radius_px / f
        self._match_rad2 = self._match_rad**2
        self._sigma_rad = None if centroid_sigma_px is None else centroid_sigma_px / f
        self._omega_sr = camera.width * camera.height / f**2
        self._unit = np.ascontiguousarray(catalog.unit_icrf, dtype=float)
        self._ids = np.asarray(catalog.ids, dtype=np.int64)
        self._margin = np.deg2rad(2.0)
        self._cos_margin = float(np.cos(self._margin))
        self._cos_region = np.cos(min(camera.half_diagonal_rad + 2 * self._margin, np.pi / 2))
        self._cos_half_diag = float(np.cos(camera.half_diagonal_rad))
        self._inv_f = 1.0 / f
        self._pinhole = not camera.has_distortion
        self._tracked: np.ndarray | None = None
        self._floor_rad = 0.5 / f
        self._region_axis: list | None = None
        self._region_rows = np.zeros(0, dtype=np.intp)
        self._region_unit = np.zeros((0, 3))
        self._region_ids = np.zeros(0, dtype=np.int64)
        self._last: Solution | None = None
        self._last_track: Track | None = None  # a track() result whose Solution is made on demand
        self._last_matrix: np.ndarray | None = None
        self._history: list[tuple[np.ndarray, float]] = []
        self.n_fallbacks = 0

    # -- public ---------------------------------------------------------------------------
    @property
    def last(self) -> Solution | None:
        """The last frame's solution (None: not identified)."""
        if self._last is None and self._last_track is not None:
            self._last = self._solution(self._last_track)
        return self._last

    @last.setter
    def last(self, solution: Solution | None) -> None:
        self._last, self._last_track = solution, None

    def reset(self) -> None:
        """Forget the track (the next frame is lost-in-space unless a prior is given)."""
        self.last = None
        self._last_matrix = None
        self._history.clear()

    @property
    def lost_in_space(self) -> FastIdentifier:
        """The fallback identifier (built on first use)."""
        if self._fast is None:
            self._fast = FastIdentifier(self.catalog, self.camera, **self._fast_options)
        return self._fast

    def identify(
        self,
        xy: np.ndarray,
        brightness: np.ndarray | None = None,
        prior: Rotation | np.ndarray | None = None,
        rate_sensor_rad_s: np.ndarray | None = None,
        dt_s: float = 0.0,
        **kwargs: Any,
    ) -> Solution | None:
        """Track from ``prior`` (``sensor_from_icrf`` as a Rotation or its 3x3 matrix; or the
        last solution) propagated by the rate over ``dt_s``."""
        if not (dt_s >= 0 and math.isfinite(dt_s)):
            raise ValueError(f"dt_s must be >= 0 s, got {dt_s}")
        arr = xy if isinstance(xy, np.ndarray) and xy.dtype == np.float64 else np.asarray(xy, dtype=float)
        if arr.ndim != 2 or arr.shape[1] != 2 or (
                brightness is not None and np.shape(brightness) != (len(arr),)):
            index, arr, _ = sanitize_observations(xy, brightness, self.camera.width, self.camera.height)
        elif not math.isfinite(np.add.reduce(arr, None)):  # a NaN or inf centroid (or an overflowing sum)
            index, arr, _ = sanitize_observations(arr, None, self.camera.width, self.camera.height)
        else:
            index = None
        if prior is not None:
            if isinstance(prior, np.ndarray):  # a Rotation's matrix needs no check
                base = prior if prior.dtype == np.float64 else prior.astype(float)
                if base.shape != (3, 3) or not math.isfinite(np.add.reduce(base, None)):
                    raise ValueError(f"prior must be a Rotation or a finite 3x3 matrix, got shape {base.shape}")
            else:
                base = prior.as_matrix()
        else:
            base = self._last_matrix
        solution = None
        self._tracked = None
        if base is not None and len(arr) >= self.min_matches:
            solution = self._track(arr, index, base, rate_sensor_rad_s, dt_s, prior is None)
        if solution is None and self.fallback:
            self.n_fallbacks += 1
            solution = self.lost_in_space.identify(xy, brightness)
        self._remember(solution, dt_s)
        return solution

    # -- internals ------------------------------------------------------------------------
    def _remember(self, solution: Solution | None, dt_s: float) -> None:
        self.last = solution
        if solution is None:
            self._last_matrix = None
            self._history.clear()
            return
        m = self._tracked if solution.identifier == self.name else None
        self._last_matrix = m if m is not None else solution.sensor_from_icrf.as_matrix()
        self._history.append((self._last_matrix, float(dt_s)))
        del self._history[:-2]

    def _predict(self, base: np.ndarray, rate: np.ndarray | None, dt_s: float, own: bool):
        gate = self.gate_px
        if rate is not None:
            wx, wy, wz = np.asarray(rate, dtype=float).reshape(3).tolist()
            x, y, z = wx * dt_s, wy * dt_s, wz * dt_s
            if not math.isfinite(x + y + z):
                raise ValueError("rate_sensor_rad_s must be 3 finite numbers (rad/s)")
        elif own and len(self._history) == 2 and self._history[1][1] > 0 and dt_s > 0:
            (m0, _), (m1, dt1) = self._history
            # m1 = exp(-[w dt1]x) m0  ->  exp(-[w dt1]x) = m1 m0^T
            d = m1 @ m0.T
            x, y, z = (-Rotation.from_matrix(d).as_rotvec() * (dt_s / dt1)).tolist()
        else:
            x = y = z = 0.0
            gate = self.gate_px_no_rate
        if x or y or z:
            base = rotvec_matrix(-x, -y, -z) @ base
            gate += 0.1 * math.sqrt(x * x + y * y + z * z) * self._f
        return base, gate

    def _region(self, axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        ax = axis.tolist()
        ra = self._region_axis
        if ra is None or ax[0] * ra[0] + ax[1] * ra[1] + ax[2] * ra[2] < self._cos_margin:
            self._region_axis = ax
            self._region_rows = np.flatnonzero(self._unit @ axis > self._cos_region)
            self._region_unit = np.ascontiguousarray(self._unit[self._region_rows])
            self._region_ids = self._ids[self._region_rows]
        return self._region_rows, self._region_unit

    def track(self, xy: np.ndarray, prior: np.ndarray) -> Track | None:
        """:meth:`identify` from a prior matrix with no rate and no fallback, for a caller that
        needs the attitude as a matrix (the tracker's windowed frames): ``xy`` (N, 2) float64
        finite centroids, ``prior`` the finite float64 3x3 ``sensor_from_icrf``; the same
        association, refinement and score, never the fallback. Returns the :class:`Track` or
        None, and remembers it as :meth:`identify` does (``last`` is its :class:`Solution`)."""
        track = self._track_core(xy, None, prior, None, 0.0, False) if len(xy) >= self.min_matches else None
        self._tracked = None
        if track is None:
            self._remember(None, 0.0)
            return None
        self.last = None
        self._last_track = track
        self._last_matrix = track.matrix
        self._history.append((track.matrix, 0.0))
        del self._history[:-2]
        return track

    def _track(self, xy, index, base, rate, dt_s, own) -> Solution | None:
        track = self._track_core(xy, index, base, rate, dt_s, own)
        if track is None:
            return None
        self._tracked = track.matrix
        return self._solution(track)

    def _solution(self, track: Track) -> Solution:
        q = quaternion_from_matrix(track.matrix)
        return Solution(rotation_from_quaternion(q), q, track.matches, track.residuals_rad, track.covariance_rad2,
                        track.false_match_probability, self.name, 1)

    def _track_core(self, xy, index, base, rate, dt_s, own) -> Track | None:
        a, gate = self._predict(base, rate, dt_s, own)
        rows, unit = self._region(a[2])
        if len(rows) < self.min_matches:
            return None
        if self._pinhole:  # the association, refinement and the result's arrays in one compiled call
            ok, a, matches, rows, res, cov, m, worst2 = track_frame(
                np.ascontiguousarray(xy), self._f, self._c[0], self._c[1], np.ascontiguousarray(a), unit,
                math.cos(gate * self._inv_f), self._match_rad2, self.min_matches, self._cos_half_diag,
                self._region_ids, self._region_rows, math.nan if self._sigma_rad is None else self._sigma_rad**2,
                1e-6 * self._inv_f**2)
            if not ok:
                return None
            n, k = len(xy), len(matches)
            radius = max(math.sqrt(worst2), self._floor_rad)
            p = min(1.0, m * math.pi * radius * radius / self._omega_sr)
            prob = binomial_tail(k - 2, n - 2, p) if k > 2 and n > 2 else 1.0  # P(>= k-2 of n-2)
            if prob > self.max_false_probability or k < 0.5 * min(n, m):
                return None
            if index is not None:
                matches[:, 0] = index[matches[:, 0]]
            return Track(a, matches, rows, res, cov, prob)
        directions = np.ascontiguousarray(self.camera.unproject(xy))
        ok, a, obs, best, res2, info, m = track_core(
            np.ascontiguousarray(xy), directions, self._pinhole, self._f, self._c[0], self._c[1],
            np.ascontiguousarray(a), unit, math.cos(gate * self._inv_f), self._match_rad2, self.min_matches,
            self._cos_half_diag)
        if not ok:
            return None  # too few matches, or the matched stars do not fix the attitude
        n, k = len(xy), len(obs)
        sq = res2.tolist()
        worst2 = max(sq)
        worst = math.sqrt(worst2)
        radius = max(worst, self._floor_rad)
        p = min(1.0, m * math.pi * radius * radius / self._omega_sr)
        prob = binomial_tail(k - 2, n - 2, p) if k > 2 and n > 2 else 1.0  # P(>= k-2 of n-2)
        if prob > self.max_false_probability or k < 0.5 * min(n, m):
            return None
        if self._sigma_rad is not None:
            s2 = self._sigma_rad**2
        else:
            s2 = max(sum(sq) / max(2 * k - 3, 1), 1e-6 * self._inv_f**2)
        matches = np.empty((k, 2), dtype=np.int64)
        matches[:, 0] = obs if index is None else index[obs]
        matches[:, 1] = self._region_ids[best]
        cov = info * s2
        np.sqrt(res2, out=res2)
        return Track(a, matches, self._region_rows[best], res2, cov, prob)


class Track(NamedTuple):
    """A tracked frame as :meth:`TrackingIdentifier.track` gives it (a :class:`Solution`'s
    contents, the attitude as its matrix): ``matrix`` sensor_from_icrf (3x3), ``matches`` (K, 2:
    observation index, catalogue id), ``rows`` the matched stars' catalogue rows (K),
    ``residuals_rad`` (K), ``covariance_rad2`` (3x3), ``false_match_probability``."""

    matrix: np.ndarray
    matches: np.ndarray
    rows: np.ndarray
    residuals_rad: np.ndarray
    covariance_rad2: np.ndarray
    false_match_probability: float
