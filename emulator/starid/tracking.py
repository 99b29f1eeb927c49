"""``tracking``: recursive identification from the previous attitude and the body rate.

The prior attitude (given, or this identifier's last solution) is propagated over ``dt_s`` with
the sensor-frame rate ``rate_sensor_rad_s`` (``sensor_from_icrf(t + dt) =
exp(-[omega dt]x) sensor_from_icrf(t)``; without a rate, the rate estimated from the last two
solutions). Catalogue stars near the predicted field (a cached neighbourhood, refreshed when
the boresight moves) are projected to pixels, every observed centroid takes its nearest
predicted star inside a gate, the attitude is solved on the matches (SVD, :mod:`emulator.attitude`),
matches with residuals above the match radius are dropped, and the result is scored with the
shared false-match probability (one hypothesis). On loss (too few matches, a poor score, no
prior) it falls back to the lost-in-space identifier ``fast``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from catalog import StarCatalog
from emulator.attitude import wahba_matrix
from emulator.camera import Camera
from emulator.starid.base import Solution, sanitize_observations
from emulator.starid.fast import FastIdentifier
from emulator.starid.verify import false_match_probability, rotation_from_matrix

__all__ = ["TrackingIdentifier"]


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
        self._sigma_rad = None if centroid_sigma_px is None else centroid_sigma_px / f
        self._omega_sr = camera.width * camera.height / f**2
        self._unit = np.ascontiguousarray(catalog.unit_icrf, dtype=float)
        self._ids = np.asarray(catalog.ids, dtype=np.int64)
        self._margin = np.deg2rad(2.0)
        self._cos_region = np.cos(min(camera.half_diagonal_rad + 2 * self._margin, np.pi / 2))
        self._region_axis: np.ndarray | None = None
        self._region_rows = np.zeros(0, dtype=np.intp)
        self.last: Solution | None = None
        self._history: list[tuple[Rotation, float]] = []
        self.n_fallbacks = 0

    # -- public ---------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the track (the next frame is lost-in-space unless a prior is given)."""
        self.last = None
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
        prior: Rotation | None = None,
        rate_sensor_rad_s: np.ndarray | None = None,
        dt_s: float = 0.0,
        **kwargs: Any,
    ) -> Solution | None:
        """Track from ``prior`` (or the last solution) propagated by the rate over ``dt_s``."""
        if not np.isfinite(dt_s) or dt_s < 0:
            raise ValueError(f"dt_s must be >= 0 s, got {dt_s}")
        arr = np.asarray(xy, dtype=float)
        if arr.ndim != 2 or arr.shape[1] != 2 or (
                brightness is not None and np.shape(brightness) != (len(arr),)):
            index, arr, _ = sanitize_observations(xy, brightness, self.camera.width, self.camera.height)
        elif not np.isfinite(arr).all():
            index, arr, _ = sanitize_observations(arr, None, self.camera.width, self.camera.height)
        else:
            index = None
        base = prior if prior is not None else (self.last.sensor_from_icrf if self.last else None)
        solution = None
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
            self._history.clear()
            return
        self._history.append((solution.sensor_from_icrf, float(dt_s)))
        del self._history[:-2]

    def _predict(self, base: Rotation, rate: np.ndarray | None, dt_s: float, own: bool):
        gate = self.gate_px
        if rate is not None:
            step = np.asarray(rate, dtype=float).reshape(3) * dt_s
            if not np.all(np.isfinite(step)):
                raise ValueError("rate_sensor_rad_s must be 3 finite numbers (rad/s)")
        elif own and len(self._history) == 2 and self._history[1][1] > 0 and dt_s > 0:
            (r0, _), (r1, dt1) = self._history
            step = (r1 * r0.inv()).inv().as_rotvec() * (dt_s / dt1)
        else:
            step = None
            gate = self.gate_px_no_rate
        a = base.as_matrix()
        if step is not None and np.any(step):
            a = Rotation.from_rotvec(-step).as_matrix() @ a
            gate += 0.1 * float(np.linalg.norm(step)) * self._f
        return a, gate

    def _rows_near(self, axis: np.ndarray) -> np.ndarray:
        if self._region_axis is None or float(axis @ self._region_axis) < np.cos(self._margin):
            self._region_axis = axis.copy()
            self._region_rows = np.flatnonzero(self._unit @ axis > self._cos_region)
        return self._region_rows

    def _track(self, xy, index, base, rate, dt_s, own) -> Solution | None:
        a, gate = self._predict(base, rate, dt_s, own)
        rows = self._rows_near(a[2])
        if len(rows) < self.min_matches:
            return None
        vp = self._unit[rows] @ a.T
        front = vp[:, 2] > 0.1
        rows, vp = rows[front], vp[front]
        pp = self._f * vp[:, :2] / vp[:, 2:3] + self._c
        d2 = (xy[:, 0:1] - pp[:, 0]) ** 2 + (xy[:, 1:2] - pp[:, 1]) ** 2
        best = d2.argmin(axis=1)
        obs = np.flatnonzero(d2[np.arange(len(xy)), best] < gate * gate)
        if len(obs) < self.min_matches:
            return None
        best = best[obs]
        if np.bincount(best).max() > 1:
            return None  # ambiguous association: let lost-in-space decide
        t = (xy[obs] - self._c) / self._f
        b = np.column_stack([t, np.ones(len(t))])
        b /= np.sqrt((b * b).sum(axis=1))[:, None]
        r = self._unit[rows[best]]
        a = wahba_matrix(b, r)
        res = np.sqrt(((b - r @ a.T) ** 2).sum(axis=1))
        good = res <= self._match_rad
        if not good.all():
            obs, b, r, best = obs[good], b[good], r[good], best[good]
            if len(obs) < self.min_matches:
                return None
            a = wahba_matrix(b, r)
            res = np.sqrt(((b - r @ a.T) ** 2).sum(axis=1))
        k = len(obs)
        on = (pp[:, 0] >= -0.5) & (pp[:, 0] <= self.camera.width - 0.5) & (
            pp[:, 1] >= -0.5) & (pp[:, 1] <= self.camera.height - 0.5)
        m = int(on.sum())
        radius = max(float(res.max()), 0.5 / self._f)
        prob = false_match_probability(k, len(xy), max(m, k), max(radius, gate / self._f) if
                                       False else radius, self._omega_sr, 1.0, 2)
        if prob > self.max_false_probability or k < 0.5 * min(len(xy), m):
            return None
        if self._sigma_rad is not None:
            s2 = self._sigma_rad**2
        else:
            s2 = max(float((res**2).sum()) / max(2 * k - 3, 1), 1e-6 / self._f**2)
        cov = np.linalg.inv((np.eye(3) * k - b.T @ b) / s2)
        obs_index = obs if index is None else index[obs]
        return Solution.build(rotation_from_matrix(a), np.column_stack(
            [obs_index, self._ids[rows[best]]]), res, cov, prob, self.name, 1)
