"""The four-star pattern hash of the ``fast`` identifier.

A pattern is four navigation stars whose six pairwise separations are all at most
``max_separation_rad``. Its key is the six separations, sorted, each quantised into bins of
``bin_rad``. A pattern is stored under every key its separations can take within
``tolerance_rad`` (at most two bins per separation, usually one: about three keys per pattern
on average), in the bucket ``hash(key)`` of a static hash table (entries sorted by bucket plus
a bucket offset array, all plain numpy arrays). An observed pattern is then looked up with its
one key: a handful of array reads whatever the catalogue size. The stars of the hits are
checked exactly by the caller.

Separations are absolute angles (the camera's focal length is known), which makes a pattern
far more selective than scale-free edge ratios: with 0.5 px centroids a random catalogue
pattern matches an observed one with a probability of order 1e-4 per lookup.

Pattern stars: a catalogue star takes part in patterns only if fewer than ``max_brighter``
brighter stars lie within ``max_separation_rad`` of it (observed patterns are formed from the
brightest stars of a frame, so faint stars in crowded regions would only bloat the table);
``max_brighter=None`` keeps every star.

Built once (a few seconds for Hp < 6) and cached with ``catalog.storage`` under a header with
the kind, version, catalogue hash and the build parameters.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from catalog.star_table import StarCatalog
from catalog.storage import cache_dir, load_npz, save_npz

__all__ = ["QUAD_DB_VERSION", "QUAD_EDGES", "QuadDatabase", "build_quad_database", "load_quad_database"]

QUAD_DB_VERSION = 3

#: the six vertex pairs of a pattern, in the order used for unsorted separations
QUAD_EDGES = np.array([(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)], dtype=np.intp)

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_PROBE_BITS = ((np.arange(64)[:, None] >> np.arange(6)[None, :]) & 1).astype(bool)  # (64, 6)


def _bucket(keys: np.ndarray, bits: int) -> np.ndarray:
    """Multiplicative (Fibonacci) hash of int64 keys into ``2**bits`` buckets."""
    return ((keys.astype(np.uint64) * _GOLDEN) >> np.uint64(64 - bits)).astype(np.intp)


@dataclass(frozen=True, eq=False)
class QuadDatabase:
    """Four-star patterns in a static hash table.

    Attributes:
        quads: (P, 4) catalogue rows of each pattern, in bucket order.
        keys: (P,) the key of each entry (quantised separations), same order; a pattern has
            one entry per key it can take.
        offsets: (2**bits + 1,) start of each bucket in ``quads``.
        bin_rad: quantisation step of a separation.
        tolerance_rad: largest error of an observed separation the keys allow for.
        levels: bins per separation (key = sum bin_i * levels**i).
        bits: log2 of the number of buckets.
        max_separation_rad: the largest separation inside a pattern.
        n_pattern_stars: catalogue stars that take part in patterns.
    """

    quads: np.ndarray
    keys: np.ndarray
    offsets: np.ndarray
    bin_rad: float
    tolerance_rad: float
    levels: int
    bits: int
    max_separation_rad: float
    n_pattern_stars: int

    def __post_init__(self) -> None:
        object.__setattr__(self, "_powers", self.levels ** np.arange(6, dtype=np.int64))
        object.__setattr__(self, "_power_list", [self.levels**i for i in range(6)])

    def __len__(self) -> int:
        return len(self.quads)

    def key(self, sorted_edges_rad: np.ndarray) -> np.ndarray:
        """Keys (Q,) of observed patterns' ascending separations (Q, 6)."""
        return np.floor(sorted_edges_rad / self.bin_rad).astype(np.int64) @ self._powers

    def lookup_one(self, sorted_edges_rad: list[float]) -> np.ndarray:
        """Candidate patterns (C, 4) of one observed pattern's six ascending separations (a
        list of floats): the same as :meth:`lookup` of a single row, in plain integers."""
        if len(self.quads) == 0:
            return self.quads[:0]
        b = self.bin_rad
        k = 0
        for x, p in zip(sorted_edges_rad, self._power_list, strict=True):
            k += math.floor(x / b) * p
        h = ((k * 0x9E3779B97F4A7C15) & 0xFFFFFFFFFFFFFFFF) >> (64 - self.bits)
        lo, hi = self.offsets[h:h + 2].tolist()
        if hi - lo == 1:
            return self.quads[lo:hi] if int(self.keys[lo]) == k else self.quads[:0]
        return self.quads[lo:hi][self.keys[lo:hi] == k]

    def lookup(self, sorted_edges_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Candidate patterns of observed patterns.

        Args:
            sorted_edges_rad: (Q, 6) ascending separations of Q observed patterns, each off by
                at most the database's ``tolerance_rad``.

        Returns:
            (quads, which): (C, 4) catalogue rows of the candidates and (C,) the observed
            pattern each belongs to (ordered by ``which``). A catalogue pattern whose
            separations are all within the tolerance of an observed pattern's is always among
            them; others (within about a bin) may be too: check them exactly before use.
        """
        e = np.asarray(sorted_edges_rad, dtype=float).reshape(-1, 6)
        if len(self.quads) == 0 or len(e) == 0:
            return np.zeros((0, 4), dtype=self.quads.dtype), np.zeros(0, dtype=np.intp)
        keys = self.key(e)
        if len(keys) == 1:
            k = int(keys[0])
            b = ((k * 0x9E3779B97F4A7C15) & 0xFFFFFFFFFFFFFFFF) >> (64 - self.bits)
            lo, hi = int(self.offsets[b]), int(self.offsets[b + 1])
            hit = self.keys[lo:hi] == k
            return self.quads[lo:hi][hit], np.zeros(int(hit.sum()), dtype=np.intp)
        b = _bucket(keys, self.bits)
        start = self.offsets[b]
        cnt = self.offsets[b + 1] - start
        total = int(cnt.sum())
        if total == 0:
            return np.zeros((0, 4), dtype=self.quads.dtype), np.zeros(0, dtype=np.intp)
        csum = np.cumsum(cnt)
        pos = np.repeat(start - (csum - cnt), cnt) + np.arange(total)
        which = np.repeat(np.arange(len(keys)), cnt)
        hit = np.flatnonzero(self.keys[pos] == keys[which])
        return self.quads[pos[hit]], which[hit]


def pattern_stars(catalog: StarCatalog, max_separation_rad: float, max_brighter: int | None) -> np.ndarray:
    """Rows of the stars that take part in patterns (see the module docstring)."""
    n = len(catalog)
    if max_brighter is None or n == 0:
        return np.arange(n)
    from catalog.patterns.pairs import build_pair_database

    pairs = build_pair_database(catalog, max_separation_rad) if n > 1 else None
    if pairs is None or len(pairs) == 0:
        return np.arange(n)
    mag = np.asarray(catalog.mag, dtype=float)
    a, b = pairs.first.astype(np.intp), pairs.second.astype(np.intp)
    brighter = np.bincount(a, weights=(mag[b] < mag[a]) | ((mag[b] == mag[a]) & (b < a)), minlength=n)
    return np.flatnonzero(brighter < max_brighter)


def _neighbour_csr(unit: np.ndarray, max_separation_rad: float) -> tuple[np.ndarray, np.ndarray]:
    """Pairs (i < j) closer than the limit as CSR: start (n+1,), second (P,) sorted by (i, j)."""
    from catalog.patterns.pairs import build_pair_database

    n = len(unit)
    if n < 2:
        return np.zeros(n + 1, dtype=np.intp), np.zeros(0, dtype=np.intp)
    sub = StarCatalog(np.arange(n, dtype=np.int64), unit, np.zeros(n), 2000.0, "quad-build")
    db = build_pair_database(sub, max_separation_rad)
    i, j = db.first.astype(np.intp), db.second.astype(np.intp)
    keep = i < j
    i, j = i[keep], j[keep]
    order = np.lexsort((j, i))
    i, j = i[order], j[order]
    return np.searchsorted(i, np.arange(n + 1)), j


def _extend(groups: np.ndarray, start: np.ndarray, second: np.ndarray, unit: np.ndarray,
            cos_max: float) -> np.ndarray:
    """Groups of stars (G, k), increasing rows, extended by every later neighbour of the last
    star that is close enough to all the others."""
    last = groups[:, -1]
    cnt = start[last + 1] - start[last]
    total = int(cnt.sum())
    if total == 0:
        return np.zeros((0, groups.shape[1] + 1), dtype=np.intp)
    rep = np.repeat(np.arange(len(groups)), cnt)
    off = np.arange(total) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    new = second[start[last[rep]] + off]
    ok = np.ones(total, dtype=bool)
    for col in range(groups.shape[1] - 1):
        ok &= np.einsum("ij,ij->i", unit[groups[rep, col]], unit[new]) >= cos_max
    return np.column_stack([groups[rep[ok]], new[ok]])


def sorted_edges(unit4: np.ndarray) -> np.ndarray:
    """(..., 4, 3) unit vectors -> (..., 6) ascending pairwise angles (rad)."""
    dots = np.einsum("...ei,...ei->...e", unit4[..., QUAD_EDGES[:, 0], :], unit4[..., QUAD_EDGES[:, 1], :])
    dots.sort(axis=-1)
    return np.arccos(np.clip(dots[..., ::-1], -1.0, 1.0))


def build_quad_database(
    catalog: StarCatalog,
    max_separation_rad: float,
    bin_rad: float,
    tolerance_rad: float,
    max_brighter: int | None = None,
) -> QuadDatabase:
    """Every four-star pattern of the pattern stars of ``catalog`` (no cache), stored under
    every key reachable with separation errors up to ``tolerance_rad``."""
    if not (np.isfinite(max_separation_rad) and 0.0 < max_separation_rad < np.pi / 4):
        raise ValueError(f"max_separation_rad must be in (0, pi/4) rad, got {max_separation_rad}")
    if not (np.isfinite(bin_rad) and 0.0 < bin_rad < max_separation_rad):
        raise ValueError(f"bin_rad must be in (0, max_separation_rad) rad, got {bin_rad}")
    if not (np.isfinite(tolerance_rad) and 0.0 < tolerance_rad < bin_rad / 2.0):
        raise ValueError(f"tolerance_rad must be in (0, bin_rad / 2) rad, got {tolerance_rad}")
    if max_brighter is not None and max_brighter < 3:
        raise ValueError(f"max_brighter must be None or >= 3, got {max_brighter}")
    levels = int(np.ceil(max_separation_rad / bin_rad)) + 2
    rows = pattern_stars(catalog, max_separation_rad, max_brighter)
    unit = np.asarray(catalog.unit_icrf, dtype=float)[rows]
    start, second = _neighbour_csr(unit, max_separation_rad)
    cos_max = float(np.cos(max_separation_rad))
    i = np.repeat(np.arange(len(unit)), np.diff(start))
    quads = np.column_stack([i, second]) if len(second) else np.zeros((0, 2), dtype=np.intp)
    for _ in range(2):
        quads = _extend(quads, start, second, unit, cos_max) if len(quads) else np.zeros(
            (0, quads.shape[1] + 1), dtype=np.intp)
    n_q = len(quads)
    entries, keys = [], []
    powers = levels ** np.arange(6, dtype=np.int64)
    for s in range(0, n_q, 1 << 19):  # in chunks: six float64 edges per pattern add up
        chunk = np.arange(s, min(s + (1 << 19), n_q))
        e = sorted_edges(unit[quads[chunk]])
        lo = np.floor((e - tolerance_rad) / bin_rad).astype(np.int64)
        hi = np.floor((e + tolerance_rad) / bin_rad).astype(np.int64)
        # every combination of lower/upper bin; taking the upper where it equals the lower
        # would repeat a key and is skipped
        valid = ~(_PROBE_BITS[None, :, :] & (hi == lo)[:, None, :]).any(axis=2)
        which, probe = np.nonzero(valid)
        entries.append(chunk[which])
        keys.append(np.where(_PROBE_BITS[probe], hi[which], lo[which]) @ powers)
    entries = np.concatenate(entries) if entries else np.zeros(0, dtype=np.intp)
    keys = np.concatenate(keys) if keys else np.zeros(0, dtype=np.int64)
    bits = max(4, int(np.ceil(np.log2(max(len(keys), 1)))))
    bucket = _bucket(keys, bits)
    order = np.argsort(bucket, kind="stable")
    quads = rows[quads[entries[order]]] if len(entries) else np.zeros((0, 4), dtype=np.intp)
    keys = keys[order]
    offsets = np.searchsorted(bucket[order], np.arange((1 << bits) + 1)).astype(np.int32)
    dtype = np.int16 if len(catalog) < 2**15 else np.int32
    return QuadDatabase(quads.astype(dtype), keys, offsets, float(bin_rad), float(tolerance_rad), levels, bits,
                        float(max_separation_rad), int(len(rows)))


def load_quad_database(
    catalog: StarCatalog,
    max_separation_rad: float,
    bin_rad: float,
    tolerance_rad: float,
    max_brighter: int | None = None,
    cache: str | Path | None | bool = None,
) -> QuadDatabase:
    """The pattern hash, from the cache when its header matches, else built and cached.

    ``cache`` is a folder, None for the default cache folder, or False for no cache.
    """
    digest = hashlib.sha1(np.ascontiguousarray(catalog.ids, dtype=np.int64).tobytes()
                          + np.ascontiguousarray(catalog.unit_icrf, dtype=float).tobytes()
                          + np.ascontiguousarray(catalog.mag, dtype=float).tobytes()).hexdigest()[:16]
    params = {"max_separation_rad": round(float(max_separation_rad), 12), "bin_rad": round(float(bin_rad), 12),
              "tolerance_rad": round(float(tolerance_rad), 12),
              "max_brighter": max_brighter, "n_stars": len(catalog), "stars_digest": digest,
              "catalog_parameters": dict(catalog.parameters)}
    header = {"kind": "fast-quad-database", "version": QUAD_DB_VERSION,
              "source_hash": catalog.source_hash, "parameters": params}
    path = None
    if cache is not False:
        tag = hashlib.sha1(json.dumps(header, sort_keys=True).encode()).hexdigest()[:16]
        path = cache_dir(None if cache is None else cache) / f"quads-{tag}.npz"
        arrays = load_npz(path, header)
        if arrays is not None:
            meta = arrays["meta"]
            return QuadDatabase(arrays["quads"], arrays["keys"], arrays["offsets"], float(bin_rad),
                                float(tolerance_rad), int(meta[0]),
                                int(meta[1]), float(max_separation_rad), int(meta[2]))
    db = build_quad_database(catalog, max_separation_rad, bin_rad, tolerance_rad, max_brighter)
    if path is not None:
        save_npz(path, header, {"quads": db.quads, "keys": db.keys, "offsets": db.offsets,
                                "meta": np.array([db.levels, db.bits, db.n_pattern_stars], dtype=np.int64)})
    return db
