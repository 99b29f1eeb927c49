"""The star table: frozen arrays of catalogue stars and their propagation to an epoch."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["MAS_TO_RAD", "StarCatalog", "propagate_unit_vectors", "radec_to_unit"]

MAS_TO_RAD = np.pi / 180.0 / 3600.0 / 1000.0
HIPPARCOS_EPOCH = 1991.25  # Julian year of the Hipparcos-2 astrometric epoch (J1991.25)


def radec_to_unit(ra_rad: np.ndarray, dec_rad: np.ndarray) -> np.ndarray:
    """ICRF unit vectors (N, 3) from right ascension and declination in radians."""
    cd = np.cos(dec_rad)
    return np.stack([cd * np.cos(ra_rad), cd * np.sin(ra_rad), np.sin(dec_rad)], axis=-1)


def propagate_unit_vectors(
    ra_rad: np.ndarray,
    dec_rad: np.ndarray,
    pm_ra_mas_yr: np.ndarray,
    pm_dec_mas_yr: np.ndarray,
    years: float,
) -> np.ndarray:
    """Unit vectors moved by their proper motion over ``years`` Julian years.

    ``pm_ra_mas_yr`` is mu_alpha* (already multiplied by cos(dec), as in Hipparcos-2). The
    motion is applied along the local east (``p``) and north (``q``) directions and the
    result renormalised; with no radial velocity in the catalogue this linear model is the
    standard one (error below 1 mas for any Hipparcos star over a century).
    """
    u = radec_to_unit(ra_rad, dec_rad)
    p = np.stack([-np.sin(ra_rad), np.cos(ra_rad), np.zeros_like(ra_rad)], axis=-1)
    q = np.stack(
        [-np.sin(dec_rad) * np.cos(ra_rad), -np.sin(dec_rad) * np.sin(ra_rad), np.cos(dec_rad)],
        axis=-1,
    )
    dt = float(years)
    v = u + dt * MAS_TO_RAD * (pm_ra_mas_yr[:, None] * p + pm_dec_mas_yr[:, None] * q)
    return v / np.linalg.norm(v, axis=1, keepdims=True)


@dataclass(frozen=True, eq=False)
class StarCatalog:
    """Navigation stars at one epoch.

    Attributes:
        ids: Hipparcos numbers (int64, N); a merged pair keeps the brighter star's number.
        unit_icrf: ICRF unit vectors at ``epoch`` (N, 3).
        mag: Hipparcos Hp magnitudes (N); merged pairs carry the combined magnitude.
        epoch: Julian year of the positions.
        source_hash: a hex digest of the source file and build parameters (for database headers).
    """

    ids: np.ndarray
    unit_icrf: np.ndarray
    mag: np.ndarray
    epoch: float
    source_hash: str
    parameters: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = len(self.ids)
        if self.unit_icrf.shape != (n, 3) or self.mag.shape != (n,):
            raise ValueError(
                f"StarCatalog arrays disagree: ids {self.ids.shape}, unit_icrf "
                f"{self.unit_icrf.shape}, mag {self.mag.shape}; expected (N,), (N, 3), (N,)"
            )
        for arr in (self.ids, self.unit_icrf, self.mag):
            arr.setflags(write=False)

    def __len__(self) -> int:
        return len(self.ids)

    def __repr__(self) -> str:
        return (
            f"StarCatalog({len(self)} stars, epoch={self.epoch}, "
            f"mag {self.mag.min():.2f}..{self.mag.max():.2f})" if len(self) else "StarCatalog(empty)"
        )

    def index_of(self, star_id: int) -> int:
        """Row of a Hipparcos number; ``KeyError`` if it is not in this catalogue."""
        rows = np.flatnonzero(self.ids == star_id)
        if rows.size == 0:
            raise KeyError(f"HIP {star_id} is not in this catalogue")
        return int(rows[0])

    def subset(self, rows: np.ndarray) -> StarCatalog:
        """A catalogue of the given rows (same epoch)."""
        rows = np.asarray(rows)
        return StarCatalog(
            self.ids[rows].copy(), self.unit_icrf[rows].copy(), self.mag[rows].copy(),
            self.epoch, self.source_hash, dict(self.parameters),
        )
