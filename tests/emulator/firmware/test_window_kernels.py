"""The windowed detector's two paths: the compiled one of tracking frames (bright stars' blobs,
blends and saturated stars included), and the general rules it hands streaks to. Both against
the image's truth, the compiled path against the general rules on the same components, and the
compiled moments against OpenCV's."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from scipy.special import erf

from emulator.firmware import detect as det
from emulator.firmware.detect_windows import detect_windows
from emulator.firmware.window_kernels import NDTRI_ADDRESS, moment_shape, windows_front
from emulator.native import call_double1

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
    dtype_max = float(np.iinfo(img.dtype).max) if img.dtype.kind in "ui" else 0.0
    out = windows_front(img, np.array(boxes, np.int64), b, 4.75, mask, labels, 1, 6.0, 3.0, math.nan, dtype_max, 0.6,
                        math.nan, 30)
    return out, labels


_OPTS = det._options(4.75, 1, 30, 2, None, 1.0, 0.6, 0.35, 3.0, 6.0, None, 8, 0.05, 0.6, 2.0)


def _assert_as_the_general_rules(img, boxes, front):
    """The detections of the compiled path are those of detect._from_components on the same components."""
    (_, box_arr, medians, noise, bg_med, stats, cents, box_of, *_), labels = front
    ref = det._from_components(img, stats, cents, labels, _OPTS, None, bg_med, noise, bounds=box_arr[box_of],
                               cand_bg=medians[box_of].astype(np.float64))
    got = detect_windows(img, boxes, max_stars=30)
    for name in ("xy", "flux", "snr", "sigma_px", "streak", "saturated"):
        np.testing.assert_array_equal(getattr(got, name), getattr(ref, name), err_msg=name)
    assert (got.background, got.noise, got.n_rejected) == (ref.background, ref.noise, ref.n_rejected)
    return got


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
    front = _front(img, BOXES)
    assert front[0][0] == 1
    _assert_as_the_general_rules(img, BOXES, front)


def test_a_blend_takes_the_compiled_path_in_a_window_sized_to_it_as_the_general_rules_do():
    # two stars 3 px apart: one component 10+ px across (its moments are taken), RMS major-axis
    # extent ~1.8 px > 1.5 sigma, so it is fitted in a +-7 px window, not the +-4 px of a star
    pair = [(100.2, 100.4, 5000.0), (103.1, 100.9, 4000.0)]
    img = _frame([*STARS, *pair], seed=7)
    boxes = [*BOXES, (90, 90, 114, 112)]
    front = _front(img, boxes)
    status, *_, major = front[0]
    assert status == 1
    assert major.max() > 1.5 * SIGMA  # the blend's extent: between the pair's half-separation and its RMS width
    got = _assert_as_the_general_rules(img, boxes, front)
    assert len(got) == len(STARS) + 1  # the pair fitted as one (the split-detection rule keeps the brighter)
    centre = np.average(np.array(pair)[:, :2], axis=0, weights=[5000.0, 4000.0])
    assert np.hypot(*(got.xy - centre).T).min() < 0.5


def test_a_bright_star_blob_and_an_extended_glow_follow_the_general_rules():
    glow = np.zeros((256, 256))
    _spot(glow, 60.0, 120.0, 200000.0, sigma=5.0)  # sigma 5 px: wider than max_sigma_px (3): rejected
    img = _frame([*STARS, (150.3, 30.6, 200000.0)], seed=4) + np.rint(glow).astype(np.uint16)
    boxes = [*BOXES, (141, 21, 161, 41), (44, 104, 76, 136)]
    front = _front(img, boxes)
    assert front[0][0] == 1
    got = _assert_as_the_general_rules(img, boxes, front)
    assert got.n_rejected >= 1
    assert np.hypot(*(got.xy - (60.0, 120.0)).T).min() > 5  # the glow is not a star
    assert np.hypot(*(got.xy - (150.3, 30.6)).T).min() < 0.1


def test_the_compiled_moments_are_opencvs():
    rng = np.random.default_rng(11)
    for _ in range(300):
        h, w = rng.integers(1, 70, 2)  # across OpenCV's 32 x 32 tiles
        img = rng.integers(0, 4096, (h + 6, w + 6)).astype(np.uint16)
        bg = float(rng.uniform(0, 4000))
        ya, xa = rng.integers(0, 6, 2)
        ok, major, streak, extended = moment_shape(img, bg, xa, ya, xa + w, ya + h, 6.0, 3.0)
        sub = np.maximum(img[ya:ya + h, xa:xa + w] - bg, 0.0)
        m = cv2.moments(sub)
        assert ok == (m["m00"] > 0)
        if ok:
            cxx, cyy, cxy = m["mu20"] / m["m00"], m["mu02"] / m["m00"], m["mu11"] / m["m00"]
            lam1 = 0.5 * (cxx + cyy) + math.hypot(0.5 * (cxx - cyy), cxy)
            assert abs(major - math.sqrt(lam1)) <= 2e-16 * math.sqrt(lam1)  # (libm's hypot: within an ulp)


def test_a_line_of_pixels_is_a_streak_of_its_length():
    # L equal pixels in a row: variance (L^2 - 1) / 12 along it, 0 across: length sqrt(L^2 - 1)
    img = np.full((9, 30), 100, np.uint16)
    img[4, 5:25] = 1100
    ok, major, streak, extended = moment_shape(img, 100.0, 0, 0, 30, 9, 6.0, 3.0)
    assert ok and streak and not extended
    assert major == pytest.approx(math.sqrt((20 ** 2 - 1) / 12.0), rel=1e-12)
    ok, major, streak, _ = moment_shape(img, 100.0, 0, 0, 30, 9, 25.0, 3.0)  # longer than it: not a streak
    assert ok and not streak
    assert moment_shape(img, 5000.0, 0, 0, 30, 9, 6.0, 3.0)[0] is False  # nothing above the background


def test_a_float_image_with_a_large_component_goes_to_the_general_rules():
    pair = [(100.2, 100.4, 5000.0), (103.1, 100.9, 4000.0)]
    img = _frame([*STARS, *pair], seed=7).astype(np.float32)
    boxes = [*BOXES, (90, 90, 114, 112)]
    front = _front(img, boxes)
    assert front[0][0] == 2
    got = detect_windows(img, boxes, max_stars=30)
    assert len(got) == len(STARS) + 1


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


def test_a_saturated_star_in_a_window_takes_the_compiled_path_and_is_flagged():
    bright = (150.3, 30.6, 60000.0)  # peak ~9000 ADU: clipped at a 12-bit full scale
    img = _frame([*STARS, bright], seed=3, clip=4095)
    boxes = [*BOXES, (141, 21, 161, 41)]
    front = _front(img, boxes)
    assert front[0][0] == 1
    assert front[0][12] == 4095.0  # the automatic saturation level
    d = _assert_as_the_general_rules(img, boxes, front)
    assert len(d) == len(STARS) + 1 and d.saturated.sum() == 1
    assert np.hypot(*(d.xy[d.saturated][0] - bright[:2])) < 0.3  # fitted on its unsaturated wings


def test_one_full_scale_pixel_is_not_saturation_unless_a_window_holds_another():
    img = _frame(STARS, seed=3)
    x, y = int(STARS[2][0]), int(STARS[2][1])
    img[y, x] = 65535  # one hot peak at the full scale, in a star's box
    front = _front(img, BOXES)
    assert front[0][12] == math.inf
    img[int(STARS[4][1]) + 6, int(STARS[4][0]) + 6] = 65535  # another, in another window (not in a star's box)
    assert _front(img, BOXES)[0][12] == 65535.0
    img[int(STARS[4][1]) + 6, int(STARS[4][0]) + 6] = 100
    img[250, 250] = 65535  # outside every window: not read
    assert _front(img, BOXES)[0][12] == math.inf


@pytest.mark.parametrize("boxes", [[], [(5, 5, 6, 6)]])
def test_no_window_or_nothing_above_the_threshold_detects_nothing(boxes):
    d = detect_windows(_frame([]), boxes)
    assert len(d) == 0


def test_bad_windows_raise():
    with pytest.raises(ValueError, match="windows"):
        detect_windows(_frame([]), [(1.5, 2, 3, 4)])


def test_windowed_detections_are_the_dataclass_instance():
    """The windowed detector's fast Detections equals ``Detections(*same)``: same ``__dict__``
    keys in order and values, still frozen."""
    import dataclasses

    from emulator.firmware.detect_windows import _detections

    xy, v = np.ones((2, 2)), np.arange(2.0)
    fast = _detections(xy, v, v + 1, v + 2, np.zeros(2, bool), np.ones(2, bool), 100.0, 3.5, 4)
    ref = det.Detections(xy, v, v + 1, v + 2, np.zeros(2, bool), np.ones(2, bool), 100.0, 3.5, 4)
    assert list(vars(fast)) == list(vars(ref))
    assert all(np.array_equal(vars(fast)[k], vars(ref)[k]) for k in vars(ref)) and len(fast) == 2
    with pytest.raises(dataclasses.FrozenInstanceError):
        fast.noise = 1.0


def test_the_compiled_snr_threshold_is_scipys_quantile_and_pythons_power_bit_for_bit():
    """windows_detect's SNR threshold: scipy's ndtri called by its address, and ``math.pow`` with a
    run-time exponent (libm's pow, as CPython's ``x ** 2``; a constant exponent is folded to x * x,
    which differs from it for ~0.1 % of values), equal to the Python expressions bit for bit."""
    import numba
    from scipy.special import ndtri

    @numba.njit
    def threshold(p, s, two):
        q = np.empty(p.size)
        w = np.empty(s.size)
        for i in range(p.size):
            q[i] = -call_double1(NDTRI_ADDRESS, p[i])
        for i in range(s.size):
            w[i] = math.pow(s[i], two)
        return q, w

    rng = np.random.default_rng(8)
    p = np.concatenate([10 ** rng.uniform(-14, math.log10(0.5), 20000), [0.5, 0.25, 1e-300]])
    s = rng.uniform(0.4, 8.0, 20000)
    q, w = threshold(p, s, 2.0)
    assert np.array_equal(q, -ndtri(p))
    assert w.tolist() == [v ** 2 for v in s.tolist()]
