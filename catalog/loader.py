"""``catalog.load``: the navigation catalogue, built once from Hipparcos-2 and cached."""

from __future__ import annotations

import os

import numpy as np
import xxhash

from catalog.errors import CatalogError
from catalog.hipparcos import catalog_file, parse_hip2
from catalog.selection import merge_close_stars
from catalog.star_table import HIPPARCOS_EPOCH, StarCatalog, propagate_unit_vectors
from catalog.storage import cache_dir, load_npz, save_npz

__all__ = ["load", "source_digest"]

_MEMO: dict[tuple, StarCatalog] = {}


def source_digest(path: os.PathLike) -> str:
    """xxh64 hex digest of a file's bytes (fast: ~10 ms for hip2.dat)."""
    h = xxhash.xxh64()
    with open(path, "rb") as fobj:
        for block in iter(lambda: fobj.read(1 << 22), b""):
            h.update(block)
    return h.hexdigest()


def load(
    mag_limit: float = 6.0,
    epoch: float = 2026.0,
    merge_separation_deg: float = 0.02,
    merge_mag_margin: float = 1.0,
    cache: str | os.PathLike | None | bool = None,
) -> StarCatalog:
    """The navigation catalogue: Hipparcos-2 stars with Hp <= ``mag_limit`` at ``epoch``.

    Args:
        mag_limit: faintest Hp magnitude kept (after merging).
        epoch: Julian year to which proper motion is propagated (from J1991.25).
        merge_separation_deg: stars closer than this are one blob to a tracker and are merged
            (flux-weighted direction, summed flux); 0 disables merging.
        merge_mag_margin: stars up to ``mag_limit + margin`` take part in merging, so a faint
            companion still brightens its primary.
        cache: a folder, ``None`` for the default cache folder, or ``False`` for no cache.
    """
    for name, value, lo, hi in (
        ("mag_limit", mag_limit, -2.0, 15.0),
        ("epoch", epoch, 1900.0, 2100.0),
        ("merge_separation_deg", merge_separation_deg, 0.0, 1.0),
        ("merge_mag_margin", merge_mag_margin, 0.0, 5.0),
    ):
        if not (np.isfinite(value) and lo <= value <= hi):
            raise ValueError(f"{name} must be in [{lo}, {hi}], got {value}")
    path = catalog_file()
    params = {
        "mag_limit": float(mag_limit),
        "epoch": float(epoch),
        "merge_separation_deg": float(merge_separation_deg),
        "merge_mag_margin": float(merge_mag_margin),
    }
    stat = path.stat()
    memo_key = (str(path), stat.st_size, stat.st_mtime_ns, tuple(sorted(params.items())))
    if memo_key in _MEMO:
        return _MEMO[memo_key]
    digest = source_digest(path)
    header = {"kind": "navigation-catalog", "source_hash": digest, "parameters": params}
    cache_file = None
    if cache is not False:
        name = f"nav-{digest[:12]}-{xxhash.xxh64(repr(sorted(params.items())).encode()).hexdigest()[:12]}.npz"
        cache_file = cache_dir(cache) / name
        arrays = load_npz(cache_file, header)
        if arrays is not None:
            result = StarCatalog(arrays["ids"], arrays["unit_icrf"], arrays["mag"], float(epoch), digest, params)
            _MEMO[memo_key] = result
            return result
    result = _build(path, params, digest)
    if cache_file is not None:
        save_npz(cache_file, header, {"ids": result.ids, "unit_icrf": result.unit_icrf, "mag": result.mag})
    _MEMO[memo_key] = result
    return result


def _build(path: os.PathLike, params: dict, digest: str) -> StarCatalog:
    with open(path, "rb") as fobj:
        raw = parse_hip2(fobj)
    pre = raw.hp_mag <= params["mag_limit"] + params["merge_mag_margin"]
    if not np.any(pre):
        raise CatalogError(f"no star brighter than Hp {params['mag_limit']} in {path}")
    unit = propagate_unit_vectors(
        raw.ra_rad[pre], raw.dec_rad[pre], raw.pm_ra_mas_yr[pre], raw.pm_dec_mas_yr[pre],
        params["epoch"] - HIPPARCOS_EPOCH,
    )
    ids, unit, mag = merge_close_stars(
        raw.hip[pre], unit, raw.hp_mag[pre], np.deg2rad(params["merge_separation_deg"])
    )
    keep = mag <= params["mag_limit"]
    order = np.argsort(mag[keep], kind="stable")
    return StarCatalog(
        ids[keep][order], unit[keep][order], mag[keep][order], params["epoch"], digest, params
    )
