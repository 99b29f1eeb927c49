"""The star-pair database of the ``fast`` identifier: every catalogue pair within a field of view,
both orientations, sorted by angular separation (a k-vector in the sense of Mortari: a range of
separations is two binary searches and a contiguous slice).

Built in well under a second for Hp < 6 and cached (``catalog.storage``) with the catalogue hash
and the build parameters in the header.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from catalog.star_table import StarCatalog
from catalog.storage import cache_dir, load_npz, save_npz

__all__ = ["PAIR_DB_VERSION", "PairDatabase", "build_pair_database", "load_pair_database"]

PAIR_DB_VERSION = 2


@dataclass(frozen=True, eq=False)
class PairDatabase:
    """Oriented catalogue pairs sorted by separation.

    Attributes:
        separation_rad: (P,) ascending angular separations.
        first, second: (P,) catalogue rows of the pair (each unordered pair appears twice).
        max_separation_rad: the largest separation kept.
    """

    separation_rad: np.ndarray
    first: np.ndarray
    second: np.ndarray
    max_separation_rad: float

    def __len__(self) -> int:
        return len(self.separation_rad)

    def window(self, separation_rad: float, tolerance_rad: float) -> tuple[int, int]:
        """Index range [lo, hi) of the pairs within ``tolerance_rad`` of ``separation_rad``."""
        lo, hi = np.searchsorted(
            self.separation_rad, (separation_rad - tolerance_rad, separation_rad + tolerance_rad))
        return int(lo), int(hi)


def build_pair_database(catalog: StarCatalog, max_separation_rad: float) -> PairDatabase:
    """All pairs of ``catalog`` closer than ``max_separation_rad`` (no cache)."""
    if not (np.isfinite(max_separation_rad) and 0.0 < max_separation_rad < np.pi / 2):
        raise ValueError(f"max_separation_rad must be in (0, pi/2) rad, got {max_separation_rad}")
    unit = np.asarray(catalog.unit_icrf, dtype=float)
    if len(unit) < 2:
        empty = np.zeros(0)
        return PairDatabase(empty, empty.astype(np.int32), empty.astype(np.int32),
                            float(max_separation_rad))
    chord = 2.0 * np.sin(max_separation_rad / 2.0)
    pairs = cKDTree(unit).query_pairs(chord, output_type="ndarray")
    a, b = pairs[:, 0], pairs[:, 1]
    cross = np.linalg.norm(np.cross(unit[a], unit[b]), axis=1)
    sep = np.arctan2(cross, np.sum(unit[a] * unit[b], axis=1))
    sep2 = np.concatenate([sep, sep])
    dtype = np.int16 if len(unit) < 2**15 else np.int32  # int16 sorts by radix: fast joins
    first = np.concatenate([a, b]).astype(dtype)
    second = np.concatenate([b, a]).astype(dtype)
    order = np.argsort(sep2, kind="stable")
    return PairDatabase(sep2[order], first[order], second[order], float(max_separation_rad))


def load_pair_database(
    catalog: StarCatalog, max_separation_rad: float, cache: str | Path | None | bool = None
) -> PairDatabase:
    """The pair database, from the cache when its header matches, else built and cached.

    ``cache`` is a folder, None for the default cache folder, or False for no cache.
    """
    import hashlib

    ids_digest = hashlib.sha1(np.ascontiguousarray(catalog.ids, dtype=np.int64).tobytes()
                              + np.ascontiguousarray(catalog.unit_icrf, dtype=float).tobytes()
                              ).hexdigest()[:16]
    params = {"max_separation_rad": round(float(max_separation_rad), 12), "n_stars": len(catalog),
              "stars_digest": ids_digest, "catalog_parameters": dict(catalog.parameters)}
    header = {"kind": "fast-pair-database", "version": PAIR_DB_VERSION,
              "source_hash": catalog.source_hash, "parameters": params}
    path = None
    if cache is not False:
        import json

        tag = hashlib.sha1(json.dumps(header, sort_keys=True).encode()).hexdigest()[:16]
        path = cache_dir(None if cache is None else cache) / f"pairs-{tag}.npz"
        arrays = load_npz(path, header)
        if arrays is not None:
            return PairDatabase(arrays["separation_rad"], arrays["first"], arrays["second"],
                                float(max_separation_rad))
    db = build_pair_database(catalog, max_separation_rad)
    if path is not None:
        save_npz(path, header, {"separation_rad": db.separation_rad, "first": db.first,
                                "second": db.second})
    return db
