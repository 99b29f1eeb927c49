"""Navigation-star selection: merge close pairs, then cut on magnitude."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["combined_magnitude", "merge_close_stars"]


def combined_magnitude(mags: np.ndarray) -> float:
    """Magnitude of unresolved stars together (fluxes add)."""
    return float(-2.5 * np.log10(np.sum(10.0 ** (-0.4 * np.asarray(mags)))))


def merge_close_stars(
    ids: np.ndarray, unit: np.ndarray, mag: np.ndarray, separation_rad: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Merge groups of stars closer than ``separation_rad`` into one entry.

    A tracker cannot resolve such a group: it sees one blob at the flux-weighted centre with
    the summed flux. The merged entry keeps the brightest member's id. Groups are the
    connected components of the "closer than" graph. Returns (ids, unit, mag), brightest first
    order is not implied (input order of the surviving brightest members).
    """
    if separation_rad < 0 or not np.isfinite(separation_rad):
        raise ValueError(f"separation_rad must be finite and >= 0, got {separation_rad}")
    if separation_rad == 0 or len(ids) < 2:
        return ids.copy(), unit.copy(), mag.copy()
    chord = 2.0 * np.sin(separation_rad / 2.0)
    pairs = cKDTree(unit).query_pairs(chord, output_type="ndarray")
    if len(pairs) == 0:
        return ids.copy(), unit.copy(), mag.copy()
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n = len(ids)
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, label = connected_components(graph, directed=False)
    flux = 10.0 ** (-0.4 * mag)
    keep = np.zeros(n, dtype=bool)
    new_unit = unit.copy()
    new_mag = mag.copy()
    order = np.argsort(label, kind="stable")
    bounds = np.flatnonzero(np.diff(label[order])) + 1
    for group in np.split(order, bounds):
        head = group[np.argmin(mag[group])]
        keep[head] = True
        if len(group) > 1:
            v = (flux[group, None] * unit[group]).sum(axis=0)
            new_unit[head] = v / np.linalg.norm(v)
            new_mag[head] = -2.5 * np.log10(flux[group].sum())
    return ids[keep].copy(), new_unit[keep], new_mag[keep]
