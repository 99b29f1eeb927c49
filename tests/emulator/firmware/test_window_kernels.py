"""The windowed detector's two paths: the compiled one of tracking frames, and the general rules
it hands streaks, blobs and saturated frames to. Both against the image's truth, and the
compiled path against the general rules on the same components."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.special import erf

from emulator.firmware import detect as det
from emulator.firmware.detect_windows import detect_windows
from emulator.firmware.window_kernels import windows_front

SIGMA = 1.0


def _spot(img: np.ndarray, x: float, y: float, flux: float, sigma: float = SIGMA) -> None:
    """Add a pixel-integrated Gaussian (centre x, y; pixel (r, c) spans c +- 0.5, r +- 0.5)."""
    h, w = img.shape
    edges_x = (np.arange(w + 1) - 0.5 - x) / (math.sqrt(2) * sigma)
    edges_y = (np.arange(h + 1) - 0.5 - y) / (math.sqrt(2) * sigma)
    px, py = 0.5 * np.diff(erf(edges_x)), 0.5 * np.diff(erf(edges_y))
    img += flux * np.outer(py, px)


def _frame(stars, seed=0, shape=(256, 256), bg=100.0, noise=3.0, streak=None, clip=None):
    rng = np.random.default_rng(seed)
    img = np.zeros(shape)
    for x, y, f in stars:
        _spot(img, x, y, f)
    if streak is not None:  # (x0, y0, x1, y1, flux): a star smeared along a segment
        x0, y0, x1, y1, f = streak
        for s in np.linspace(0.0, 1.0, 41):
            _spot(img, x0 + s * (x1 - x0), y0 + s * (y1 - y0), f / 41)
    img = rng.poisson(img) + bg + rng.normal(0.0, noise, shape)
    if clip is not None:
        img = np.minimum(img, clip)
    return np.clip(np.rint(img), 0, 65535).astype(np.uint16)


STARS = [(40.3, 50.7, 4000.0), (120.6, 60.2, 2500.0), (200.1, 190.9, 6000.0), (70.8, 180.4, 1500.0),
         (180.2, 100.5, 900.0)]
BOXES = [(int(x) - 9, int(y) - 9, int(x) + 11, int(y) + 11) for x, y, _ in STARS]


def _front(img, boxes, **kw):
    b = 2
    h, w = img.shape
    mask = np.zeros((h // b, w // b), np.uint8)
    labels = np.zeros((h // b, w // b), np.int32)
    out = windows_front(img, np.array(boxes, np.int64), b, 4.75, mask, labels, 1, 6.0, math.nan, 65535.0, 0.6,
                        math.nan, 30)
    return out, labels


def test_tracking_windows_take_the_compiled_path_and_find_every_star_at_its_position():
    img = _frame(STARS)
    (status, *_), _ = _front(img, BOXES)
    assert status == 1
    d = detect_windows(img, BOXES)
    assert len(d) == len(STARS) and not d.streak.any()
    truth = np.array([s[:2] for s in STARS])
    dist = np.hypot(*(truth[:, None, :] - d.xy[None]).transpose(2, 0, 1)).min(axis=1)
    assert dist.max() < 0.15  # SNR >= 40 at sigma 1 px: centroid error ~0.03 px
    assert np.all(np.diff(d.flux) <= 0)  # brightest first


def test_the_compiled_path_gives_what_the_general_rules_give():
    img = _frame(STARS, seed=5)
    (status, box_arr, medians, noise, bg_med, stats, cents, box_of, *_), labels = _front(img, BOXES)
    assert status == 1
    opts = det._options(4.75, 1, 30, 2, None, 1.0, 0.6, 0.35, 3.0, 6.0, None, 8, 0.05, 0.6, 2.0)
    ref = det._from_components(img, stats, cents, labels, opts, None, bg_med, noise, bounds=box_arr[box_of],
                               cand_bg=medians[box_of].astype(np.float64))
    got = detect_windows(img, BOXES)
    for name in ("xy", "flux", "snr", "sigma_px", "streak", "saturated"):
        np.testing.assert_array_equal(getattr(got, name), getattr(ref, name), err_msg=name)
    assert (got.background, got.noise, got.n_rejected) == (ref.background, ref.noise, ref.n_rejected)


def test_a_streak_in_a_window_goes_to_the_general_rules_and_is_found_at_its_mean_position():
    streak = (100.0, 120.0, 118.0, 126.0, 40000.0)  # 19 px long: a streak
    img = _frame(STARS[:2], seed=2, streak=streak)
    boxes = [*BOXES[:2], (90, 110, 130, 138)]
    (status, *_), _ = _front(img, boxes)
    assert status == 2
    d = detect_windows(img, boxes)
    assert d.streak.sum() == 1
    mid = np.array([0.5 * (streak[0] + streak[2]), 0.5 * (streak[1] + streak[3])])
    assert np.hypot(*(d.xy[d.streak][0] - mid)) < 0.5
    assert (~d.streak).sum() == 2


def test_a_saturated_star_in_a_window_goes_to_the_general_rules_and_is_flagged():
    bright = (150.3, 30.6, 60000.0)  # peak ~9000 ADU: clipped at a 12-bit full scale
    img = _frame([*STARS, bright], seed=3, clip=4095)
    boxes = [*BOXES, (141, 21, 161, 41)]
    (status, *_), _ = _front(img, boxes)
    assert status == 2
    d = detect_windows(img, boxes)
    assert len(d) == len(STARS) + 1 and d.saturated.sum() == 1
    assert np.hypot(*(d.xy[d.saturated][0] - bright[:2])) < 0.3  # fitted on its unsaturated wings


@pytest.mark.parametrize("boxes", [[], [(5, 5, 6, 6)]])
def test_no_window_or_nothing_above_the_threshold_detects_nothing(boxes):
    d = detect_windows(_frame([]), boxes)
    assert len(d) == 0


def test_bad_windows_raise():
    with pytest.raises(ValueError, match="windows"):
        detect_windows(_frame([]), [(1.5, 2, 3, 4)])
