"""Star catalogue: Hipparcos-2 navigation stars at an epoch, and the databases built from them.

The one entry point most code needs is :func:`load`::

    import catalog
    stars = catalog.load(mag_limit=6.0, epoch=2026.0)
"""

from catalog.errors import CacheError, CatalogError, CatalogFormatError, CatalogMissingError
from catalog.hipparcos import HipparcosRaw, catalog_file, parse_hip2
from catalog.loader import load, source_digest
from catalog.selection import combined_magnitude, merge_close_stars
from catalog.star_table import StarCatalog, propagate_unit_vectors, radec_to_unit
from catalog.storage import cache_dir, load_npz, save_npz

__all__ = [
    "CacheError",
    "CatalogError",
    "CatalogFormatError",
    "CatalogMissingError",
    "HipparcosRaw",
    "StarCatalog",
    "cache_dir",
    "catalog_file",
    "combined_magnitude",
    "load",
    "load_npz",
    "merge_close_stars",
    "parse_hip2",
    "propagate_unit_vectors",
    "radec_to_unit",
    "save_npz",
    "source_digest",
]
