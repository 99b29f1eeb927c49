"""Readout windows: the pixel boxes a windowed (tracking) frame reads out, clipped and merged.

A window is ``(x0, y0, x1, y1)``: columns ``x0:x1`` and rows ``y0:y1``, half-open, in pixels.
Windows are clipped to the detector (those left empty are dropped) and overlapping windows are
replaced by their bounding box, repeatedly, until no two overlap; the result is sorted by
``(y0, x0)``. Windows that only touch (share an edge) stay apart.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from emulator.sensor.render_kernels import merge_boxes

__all__ = ["Window", "merge_windows", "merged_boxes", "window_boxes"]

Window = tuple[int, int, int, int]


def merge_windows(windows: Sequence[Sequence[int]], width: int, height: int) -> list[Window]:
    """The windows clipped to a ``width`` x ``height`` detector and merged (see the module docstring)."""
    return [tuple(b) for b in window_boxes(windows, width, height).tolist()]


def merged_boxes(windows: Sequence[Sequence[int]], width: int, height: int,
                 rows: np.ndarray | None = None) -> tuple[np.ndarray, int, tuple[Window, ...]]:
    """``(boxes, n_px, merged)``: :func:`window_boxes`, the boxes' number of pixels and
    :func:`merge_windows` as a tuple (``windows`` itself when it is a tuple of 4-tuples of
    ``int`` that clipping and merging leave as they are: a tracker's windows, usually).

    ``rows``: ``windows`` already as an int64 (N, 4) array, row for row (a readout plan's boxes,
    which its tuple of tuples was made from): used as they are instead of converting ``windows``
    again (ignored unless an int64 array of ``len(windows)`` rows of 4 and ``windows`` a tuple)."""
    if (type(rows) is np.ndarray and rows.dtype == np.int64 and rows.ndim == 2 and rows.shape[1] == 4
            and type(windows) is tuple and rows.shape[0] == len(windows)):
        rows = (rows, True)
    else:
        rows = _python_int_rows(windows)
    if rows is None:
        boxes = window_boxes(windows, width, height)
        merged = tuple(map(tuple, boxes.tolist()))
        return boxes, sum((x1 - x0) * (y1 - y0) for x0, y0, x1, y1 in merged), merged
    arr, tuples = rows
    boxes, n_px, same = _merged(arr, width, height)
    return boxes, n_px, (windows if same and tuples else tuple(map(tuple, boxes.tolist())))


def window_boxes(windows: Sequence[Sequence[int]], width: int, height: int) -> np.ndarray:
    """:func:`merge_windows` as an int64 array of ``(x0, y0, x1, y1)`` rows (for the compiled passes)."""
    rows = _python_int_rows(windows)
    if rows is not None:  # the firmware's boxes: validated as they are built
        return _merged(rows[0], width, height)[0]
    if isinstance(windows, (str, bytes)) or not isinstance(windows, (Sequence, np.ndarray)):
        raise ValueError(f"windows must be a sequence of (x0, y0, x1, y1) boxes or None, got {type(windows).__name__}")
    try:
        arr = np.asarray(windows)
    except ValueError:
        arr = np.zeros((0,), object)  # ragged: reported below
    if len(windows) and (arr.ndim != 2 or arr.shape[1] != 4 or arr.dtype.kind not in "iu"):
        bad = next(((k, w) for k, w in enumerate(windows)
                    if np.ndim(w) != 1 or len(w) != 4 or np.asarray(w).dtype.kind not in "iu"), (0, windows[0]))
        raise ValueError(f"windows[{bad[0]}] must be 4 integers (x0, y0, x1, y1) in pixels, got {bad[1]!r}")
    return _merged(np.ascontiguousarray(arr.reshape(-1, 4), dtype=np.int64), width, height)[0]


def _merged(arr: np.ndarray, width: int, height: int) -> tuple[np.ndarray, int, bool]:
    """``arr``'s int64 boxes clipped and merged (:func:`merge_boxes`), their pixel count and whether
    they are ``arr`` unchanged; a clear error for the first empty box."""
    k, boxes, n_px, same = merge_boxes(arr, int(width), int(height))
    if k >= 0:
        raise ValueError(f"windows[{k}] = {tuple(arr[k].tolist())} is empty: a window needs x1 > x0 and y1 > y0 "
                         "(half-open box)")
    return boxes, n_px, same


def _python_int_rows(windows: object) -> tuple[np.ndarray, bool] | None:
    """``(rows, tuples)``: ``windows`` as int64 rows when it is a list or tuple of 4-tuples (or
    lists) of plain ``int`` that fit in int64 (what the firmware builds), and whether it is a
    tuple of tuples; else None (the general path checks it): ~4x cheaper than ``np.asarray`` on
    nested tuples."""
    if type(windows) not in (list, tuple):
        return None
    flat: list = []
    for w in windows:
        if type(w) not in (tuple, list) or len(w) != 4:
            return None
        flat.extend(w)
    if set(map(type, flat)) - {int}:  # (bool, float, NumPy scalars: the general path)
        return None
    try:
        arr = np.array(flat, np.int64).reshape(-1, 4)
    except OverflowError:
        return None
    return arr, type(windows) is tuple and set(map(type, windows)) == {tuple}
