"""Small numeric helpers of the identifiers' hot paths."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

__all__ = ["row_dot"]


def _einsum_row_dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.einsum("ij,ij->i", a, b)


#: row-wise dot products of two (N, 3) arrays: ``np.vecdot`` (a ufunc, about half the call cost
#: of ``einsum`` on a few dozen rows) where numpy has it (>= 2.0), else ``einsum``
row_dot: Callable[[np.ndarray, np.ndarray], np.ndarray] = getattr(np, "vecdot", None) or _einsum_row_dot
