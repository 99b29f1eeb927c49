"""Star-pair database for triangle identification (Liebe 1992/1995 style).

Every pair of navigation stars closer than ``max_separation_deg`` (a camera's FOV diagonal),
stored sorted by angular separation so that all pairs within ``[d - tol, d + tol]`` are one
contiguous slice found by binary search (``np.searchsorted``; a k-vector would give the same
slice in O(1), which matters little next to the join that follows). Cached like the LPT
databases (``catalog.storage``), header with the catalogue hash and the build parameters.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from catalog.patterns.lpt import _cached
from catalog.star_table import StarCatalog

__all__ = ["TrianglePairs", "build_triangle_pairs"]


@dataclass(frozen=True, eq=False)
class TrianglePairs:
    """Pairs (``first[i]`` < ``second[i]``, catalogue rows) sorted by ``separation_rad``."""

    separation_rad: np.ndarray
    first: np.ndarray
    second: np.ndarray
    max_separation_rad: float

    def __len__(self) -> int:
        return len(self.separation_rad)

    def within(self, angle_rad: float, tol_rad: float) -> tuple[np.ndarray, np.ndarray]:
        """Both orientations (a, b) of every pair whose separation is within ``tol_rad``."""
        lo, hi = np.searchsorted(self.separation_rad, [angle_rad - tol_rad, angle_rad + tol_rad])
        a, b = self.first[lo:hi], self.second[lo:hi]
        return np.concatenate([a, b]), np.concatenate([b, a])


def build_triangle_pairs(catalog: StarCatalog, max_separation_deg: float, cache=None) -> TrianglePairs:
    """All pairs of ``catalog`` closer than ``max_separation_deg``, sorted by separation."""
    if not (np.isfinite(max_separation_deg) and 0.0 < max_separation_deg < 90.0):
        raise ValueError(f"max_separation_deg must be in (0, 90) deg, got {max_separation_deg}")
    limit = float(np.deg2rad(max_separation_deg))

    def build() -> dict[str, np.ndarray]:
        u = np.asarray(catalog.unit_icrf, dtype=float)
        if len(u) < 2:
            return {"separation_rad": np.zeros(0), "first": np.zeros(0, np.int32),
                    "second": np.zeros(0, np.int32)}
        pairs = cKDTree(u).query_pairs(2 * np.sin(limit / 2) * (1 + 1e-12), output_type="ndarray")
        pairs = np.sort(pairs.reshape(-1, 2), axis=1)
        a, b = u[pairs[:, 0]], u[pairs[:, 1]]
        sep = np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), np.sum(a * b, axis=1))
        keep = (sep <= limit) & (sep > 0)
        order = np.argsort(sep[keep], kind="stable")
        return {"separation_rad": sep[keep][order], "first": pairs[keep, 0][order].astype(np.int32),
                "second": pairs[keep, 1][order].astype(np.int32)}

    arrays = _cached("triangle-pairs", catalog, {"max_separation_deg": float(max_separation_deg)}, build, cache)
    return TrianglePairs(arrays["separation_rad"], arrays["first"], arrays["second"], limit)
