"""The sky query's compiled passes (emulator/sensor/sky_kernels.py), on hand-built rows."""

from __future__ import annotations

import math

import numpy as np

from emulator.sensor.sky_kernels import rows_within, select_in_view


def test_rows_within_keeps_the_cone_in_row_order():
    a = math.radians(1.0)
    unit = np.array([[0, 0, 1.0], [math.sin(a), 0, math.cos(a)], [0, math.sin(3 * a), math.cos(3 * a)],
                     [0, 0, -1.0], [-math.sin(2 * a), 0, math.cos(2 * a)]])
    chord = 2 * math.sin(2.5 * a / 2)  # 2.5 deg: rows 0, 1 and 4, not 2 (3 deg) or 3 (180 deg)
    got = rows_within(unit, np.array([4, 3, 2, 1, 0], dtype=np.int64), 0.0, 0.0, 1.0, chord * chord)
    assert got.tolist() == [4, 1, 0]
    assert rows_within(unit, np.zeros(0, dtype=np.int64), 0.0, 0.0, 1.0, 1.0).size == 0


def test_select_in_view_brightest_first_ties_in_order():
    rows = np.array([7, 2, 5, 0], dtype=np.int64)
    keep = np.array([True, True, False, True])
    ids = np.array([100, 101, 102, 103, 104, 105, 106, 107])
    mag = np.array([3.0, 9.0, 3.0, 9.0, 9.0, 1.0, 9.0, 3.0])  # rows 7, 2, 0 all at mag 3
    v = np.arange(12, dtype=float).reshape(4, 3)
    xy = np.arange(8, dtype=float).reshape(4, 2)
    out_ids, out_v, out_mag, out_xy = select_in_view(rows, keep, ids, mag, v, xy)
    assert out_ids.tolist() == [107, 102, 100]  # equal magnitudes: candidate order; row 5 not kept
    assert out_mag.tolist() == [3.0, 3.0, 3.0]
    assert out_v.tolist() == [v[0].tolist(), v[1].tolist(), v[3].tolist()]
    assert out_xy.tolist() == [xy[0].tolist(), xy[1].tolist(), xy[3].tolist()]
    keep2 = np.array([True, True, True, True])
    mag2 = mag.copy()
    mag2[5] = 0.5
    assert select_in_view(rows, keep2, ids, mag2, v, xy)[0].tolist() == [105, 107, 102, 100]
    empty = select_in_view(rows[:0], keep[:0], ids, mag, v[:0], xy[:0])
    assert [a.shape for a in empty] == [(0,), (0, 3), (0,), (0, 2)]
