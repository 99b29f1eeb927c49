"""``fast``: the product's lost-in-space identifier (pair k-vector, triangle join, strict verify).

Design (ours; the facts behind it are public: Mortari's k-vector and pyramid, tetra3's
brightness-ordered patterns, astrometry.net's verification by odds):

1. The catalogue's star pairs closer than the field's diagonal, both orientations, sorted by
   separation (:mod:`catalog.patterns.pairs`). Candidates for an observed pair are one slice.
2. Observed triangles are tried brightest first: (0, 1, 2), (0, 1, 3), (0, 2, 3), (1, 2, 3),
   (0, 1, 4), ... For a triangle the two shortest sides meeting at vertex ``i`` give two
   candidate slices; joining them on the catalogue star at ``i`` (sort + binary search, all in
   numpy) yields catalogue triplets, which keep only those whose third side and handedness
   (sign of the triple product) agree with the observation.
3. Each surviving triplet gives an attitude (SVD on three stars) that the shared verifier
   (:mod:`emulator.starid.verify`) checks against every observed star, refines and scores.
   The look-elsewhere factor is the number of catalogue pair hypotheses behind the tried
   triangles (every oriented pair in the searched slices is an attitude hypothesis), with the
   two stars of a pair not counted as evidence. Only a strict false-match probability is
   accepted: a wrong answer is worse than none.
"""

from __future__ import annotations

from itertools import combinations
from typing import Any

import numpy as np

from catalog import StarCatalog
from catalog.patterns.pairs import load_pair_database
from emulator.attitude import wahba_matrix
from emulator.camera import Camera
from emulator.starid.base import Solution, sanitize_observations
from emulator.starid.verify import Verification, Verifier

__all__ = ["FastIdentifier", "triangle_order"]


def triangle_order(n: int, max_triangles: int) -> np.ndarray:
    """Index triples (i < j < k) of the ``n`` brightest stars, those using only bright stars first."""
    out = []
    for k in range(2, n):
        for i, j in combinations(range(k), 2):
            out.append((i, j, k))
            if len(out) >= max_triangles:
                return np.array(out, dtype=np.intp)
    return np.array(out, dtype=np.intp).reshape(-1, 3)


class FastIdentifier:
    """Lost-in-space identification in a fraction of a millisecond.

    Args:
        catalog: navigation stars (their ids are the ``matches``' second column).
        camera: the sensor's optics.
        pair_tolerance_px: allowed error of an observed separation (px at the focal length).
        max_stars: only the brightest ``max_stars`` observed stars form triangles.
        max_triangles: give up after this many triangles.
        max_false_probability: the verifier's acceptance threshold.
        match_radius_px: the verifier's match radius.
        min_matches: fewest matched stars accepted.
        centroid_sigma_px: noise for the reported covariance (None: from residuals).
        cache: pair-database cache folder, None for the default, False for none.
    """

    name = "fast"

    def __init__(
        self,
        catalog: StarCatalog,
        camera: Camera,
        *,
        pair_tolerance_px: float = 2.5,
        max_stars: int = 12,
        max_triangles: int = 60,
        max_false_probability: float = 1e-5,
        match_radius_px: float = 2.0,
        min_matches: int = 4,
        centroid_sigma_px: float | None = None,
        cache: Any = None,
    ) -> None:
        if not (np.isfinite(pair_tolerance_px) and 0 < pair_tolerance_px < 100):
            raise ValueError(f"pair_tolerance_px must be in (0, 100) px, got {pair_tolerance_px}")
        if max_stars < 3 or max_triangles < 1:
            raise ValueError(f"max_stars must be >= 3 and max_triangles >= 1, got {max_stars}, {max_triangles}")
        self.catalog = catalog
        self.camera = camera
        self.verifier = Verifier(
            catalog, camera, match_radius_px=match_radius_px,
            max_false_probability=max_false_probability, min_matches=min_matches,
            centroid_sigma_px=centroid_sigma_px,
        )
        f = camera.focal_length_px
        self._f = f
        self._tol = pair_tolerance_px / f
        self._unit = np.ascontiguousarray(catalog.unit_icrf, dtype=float)
        self._ids = np.asarray(catalog.ids, dtype=np.int64)
        self._n = len(self._unit)
        max_sep = 2.0 * camera.half_diagonal_rad + 2.0 * self._tol
        self.pairs = load_pair_database(catalog, min(max_sep, 1.5), cache=cache)
        self._sep = self.pairs.separation_rad
        self._first = self.pairs.first
        self._second = self.pairs.second
        self.max_stars = int(max_stars)
        self.triangles = triangle_order(self.max_stars, int(max_triangles))
        k = self.triangles[:, 2]
        self._tier = np.where(k < 5, 0.0, np.where(k < 8, 10.0, 20.0))
        self._count_below = np.searchsorted(k, np.arange(self.max_stars + 2))
        self._count_below = np.minimum(self._count_below, len(self.triangles))
        self._ea = np.array([0, 0, 1])
        self._eb = np.array([1, 2, 2])

    # -- public ---------------------------------------------------------------------------
    def identify(
        self, xy: np.ndarray, brightness: np.ndarray | None = None, **kwargs: Any
    ) -> Solution | None:
        """Identify centroids ``xy`` (N, 2) px, brightest first; None when not sure."""
        index, pts, bright = sanitize_observations(xy, brightness, self.camera.width, self.camera.height)
        if bright is not None and len(bright) > 1 and np.any(np.diff(bright) > 0):
            order = np.argsort(-bright, kind="stable")
            index, pts = index[order], pts[order]
        if len(pts) < max(3, self.verifier.min_matches) or len(self._sep) == 0:
            return None
        v = self.camera.unproject(pts)
        result = self.search(v)
        if result is None:
            return None
        ver, tried = result
        return Solution.build(
            ver.sensor_from_icrf, np.column_stack([index[ver.obs], self._ids[ver.rows]]),
            ver.residuals_rad, ver.covariance_rad2, ver.false_match_probability, self.name, tried,
        )

    def search(self, v: np.ndarray) -> tuple[Verification, int] | None:
        """Search observed sensor-frame unit vectors (brightest first) for a verified attitude.

        Returns the verification and the number of catalogue triplets tried, or None.
        """
        n = min(len(v), self.max_stars)
        if n < 3:
            return None
        vt = v[:n]
        cosd = np.clip(vt @ vt.T, -1.0, 1.0)
        dist = np.arccos(cosd)
        count = self._count_below[n]
        tris = self.triangles[:count]
        # within a brightness tier, compact triangles first (their candidate slices are short)
        d = dist[tris[:, self._ea], tris[:, self._eb]]
        tris = tris[np.argsort(self._tier[:count] + d.sum(axis=1) - d.max(axis=1))]
        tried = 0
        hypotheses = 0.0
        for i0, j0, k0 in tris:
            out = self._triangle(vt, dist, i0, j0, k0)
            if out is None:
                continue
            triplets, n_hyp, order = out
            hypotheses += n_hyp
            for trip in triplets:
                tried += 1
                b = vt[order]
                a = wahba_matrix(b, self._unit[trip])
                ver = self.verifier.verify(a, v, n_hypotheses=hypotheses)
                if ver is not None:
                    return ver, tried
        return None

    # -- internals ------------------------------------------------------------------------
    def _triangle(self, v, dist, i0, j0, k0):
        """Catalogue triplets matching observed triangle (i0, j0, k0), best-fitting first."""
        # the join vertex is opposite the longest side: its two sides are the shortest
        tri = (i0, j0, k0)
        i = tri[int(np.argmax((dist[j0, k0], dist[i0, k0], dist[i0, j0])))]
        j, k = (t for t in tri if t != i)
        tol = self._tol
        lo1, hi1, lo2, hi2 = np.searchsorted(
            self._sep, (dist[i, j] - tol, dist[i, j] + tol, dist[i, k] - tol, dist[i, k] + tol))
        n_hyp = float(hi1 - lo1)
        if hi1 <= lo1 or hi2 <= lo2:
            return None
        a1 = self._first[lo1:hi1]
        a2 = self._first[lo2:hi2]
        o1 = np.argsort(a1, kind="stable")
        o2 = np.argsort(a2, kind="stable")
        a1s = a1[o1]
        a2s = a2[o2]
        left = np.searchsorted(a2s, a1s)
        cnt = np.bincount(a2, minlength=self._n)[a1s]
        total = int(cnt.sum())
        if total == 0:
            return None
        csum = np.cumsum(cnt)
        rep = np.repeat(o1, cnt)
        pos = np.repeat(left - (csum - cnt), cnt) + np.arange(total)
        sk = self._second[lo2:hi2][o2[pos]]
        sj = self._second[lo1:hi1][rep]
        uj = self._unit[sj]
        uk = self._unit[sk]
        err = np.abs(np.einsum("ij,ij->i", uj, uk) - np.cos(dist[j, k]))
        ok = np.flatnonzero(err <= np.sin(max(dist[j, k], tol)) * tol)
        if len(ok) == 0:
            return None
        si = a1[rep[ok]]
        hand = np.linalg.det(np.stack((self._unit[si], uj[ok], uk[ok]), axis=1))
        obs_hand = np.linalg.det(v[[i, j, k]])
        good = (hand > 0) == (obs_hand > 0)
        if not good.any():
            return None
        ok = ok[good]
        trips = np.column_stack([si[good], sj[ok], sk[ok]])
        if len(trips) > 1:
            trips = trips[np.argsort(err[ok], kind="stable")]
        return trips, n_hyp, np.array([i, j, k])
