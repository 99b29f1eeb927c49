"""The windowed frame's fast paths give what the general code and the physics say."""

from __future__ import annotations

import numpy as np
import pytest

from emulator.sensor.camera import Camera
from emulator.sensor.model import SensorModel
from emulator.sensor.sky import BodyStatus, BodyView
from emulator.sensor.stray_light import GRID, StrayLight
from emulator.sensor.windows import merged_boxes, window_boxes


def _view(angle_deg: float, radius_rad: float) -> BodyView:
    a = np.deg2rad(angle_deg)
    return BodyView(np.array([np.sin(a), 0.0, np.cos(a)]), radius_rad, a, a - radius_rad, False, False)


def test_glare_grid_follows_the_inverse_cube_law_from_centre_and_limbs():
    cam, s = Camera.preset("paper"), SensorModel.preset("paper")
    bodies = BodyStatus(_view(40.0, 4.65e-3), _view(90.0, 0.3), _view(120.0, 0.01), sunlit_fraction=0.5)
    grid = StrayLight(cam, s).glare_grid(bodies)
    assert grid.shape == (GRID, GRID) and grid.dtype == np.float32
    # grid point (8, 8) is the detector's centre, the boresight: the angles are the ones set above
    ref = s.glare_reference_rad
    want = (0.5 * s.sun_glare_e_s_px * (ref / np.deg2rad(40.0)) ** 3
            + s.earth_glare_e_s_px * (ref / (np.deg2rad(90.0) - 0.3)) ** 3
            + s.moon_glare_e_s_px * (ref / (np.deg2rad(120.0) - 0.01)) ** 3)
    assert grid[GRID // 2, GRID // 2] == pytest.approx(want, rel=1e-6)
    # a Sun 5 deg off the boresight: the angle is floored at 10 deg
    near = BodyStatus(_view(5.0, 4.65e-3), _view(180.0, 0.3), _view(180.0, 0.01), sunlit_fraction=1.0)
    centre = StrayLight(cam, s).glare_grid(near)[GRID // 2, GRID // 2]
    floor = s.sun_glare_e_s_px * (ref / np.deg2rad(10.0)) ** 3
    assert centre == pytest.approx(floor + (s.earth_glare_e_s_px + s.moon_glare_e_s_px) * (ref / (np.pi - 0.31)) ** 3,
                                   rel=1e-6)


def test_firmware_style_windows_take_the_fast_path_with_the_general_paths_result():
    boxes = [(14, 0, 20, 3), (30, 30, 40, 40), (0, 0, 10, 10), (5, 5, 15, 15), (-5, -5, 2, 2), (1000, 1000, 1100, 1030)]
    want = [[0, 0, 20, 15], [30, 30, 40, 40], [1000, 1000, 1024, 1024]]
    for given in (boxes, tuple(boxes), [list(b) for b in boxes], np.array(boxes),
                  [tuple(np.int64(v) for v in b) for b in boxes]):  # NumPy scalars: the general path
        got = window_boxes(given, 1024, 1024)
        assert got.dtype == np.int64 and got.tolist() == want
    assert window_boxes([], 10, 10).shape == (0, 4)


def test_merged_boxes_count_the_pixels_and_hand_back_windows_already_merged():
    # disjoint, on the detector, sorted by (y0, x0): nothing to merge, the caller's tuple itself
    given = ((20, 0, 30, 5), (0, 10, 10, 20))
    boxes, n_px, merged = merged_boxes(given, 1024, 1024)
    assert merged is given and n_px == 10 * 5 + 10 * 10 and boxes.tolist() == [list(b) for b in given]
    # overlapping, clipped, unsorted or lists: merged anew (15 x 15 box, then a 10 x 10 one clipped to 5 x 10)
    for given in (((0, 0, 10, 10), (5, 5, 15, 15), (-5, 30, 5, 40)), [(0, 0, 10, 10), (5, 5, 15, 15), (-5, 30, 5, 40)],
                  ((-5, 30, 5, 40), (0, 0, 10, 10), (5, 5, 15, 15)), ((0, 0, 10, 10), [5, 5, 15, 15], (-5, 30, 5, 40))):
        boxes, n_px, merged = merged_boxes(given, 1024, 1024)
        assert merged == ((0, 0, 15, 15), (0, 30, 5, 40)) and n_px == 225 + 50
        assert all(type(v) is int for b in merged for v in b) and boxes.dtype == np.int64
    # ((0, 30, 5, 40) then (0, 0, 15, 15): sorted by y0 first)
    assert merged_boxes(((0, 30, 5, 40), (0, 0, 15, 15)), 1024, 1024)[2] == ((0, 0, 15, 15), (0, 30, 5, 40))
    # the general path (NumPy input) agrees
    boxes, n_px, merged = merged_boxes(np.array([(5, 5, 15, 15), (0, 0, 10, 10)]), 1024, 1024)
    assert merged == ((0, 0, 15, 15),) and n_px == 225
    with pytest.raises(ValueError, match=r"windows\[1\] = \(5, 5, 5, 9\) is empty"):
        merged_boxes(((0, 0, 4, 4), (5, 5, 5, 9)), 1024, 1024)


def test_merged_boxes_use_the_callers_int64_rows_as_given():
    # a readout plan's tuple and the array it was made from: the same merge, the caller's tuple back
    given = ((20, 0, 30, 5), (0, 10, 10, 20))
    rows = np.array(given, np.int64)
    boxes, n_px, merged = merged_boxes(given, 1024, 1024, rows)
    assert merged is given and n_px == 10 * 5 + 10 * 10 and boxes.tolist() == [[20, 0, 30, 5], [0, 10, 10, 20]]
    assert boxes is not rows  # (a new array: the caller's is not handed on to be kept)
    overlapping = ((0, 0, 10, 10), (5, 5, 15, 15), (-5, 30, 5, 40))
    boxes, n_px, merged = merged_boxes(overlapping, 1024, 1024, np.array(overlapping, np.int64))
    assert merged == ((0, 0, 15, 15), (0, 30, 5, 40)) and n_px == 225 + 50
    # rows that are not int64 (N, 4) of len(windows) rows, or windows not a tuple: ignored (converted anew)
    for bad in (np.array(given, np.int32), np.array(given[:1], np.int64), np.zeros((2, 3), np.int64), list(given)):
        assert merged_boxes(given, 1024, 1024, bad)[2] is given
    assert merged_boxes(list(given), 1024, 1024, rows)[2] == given
    with pytest.raises(ValueError, match=r"windows\[1\] = \(5, 5, 5, 9\) is empty"):
        merged_boxes(((0, 0, 4, 4), (5, 5, 5, 9)), 1024, 1024, np.array([(0, 0, 4, 4), (5, 5, 5, 9)], np.int64))


@pytest.mark.parametrize("windows, message", [
    ([(0, 0, 4, 4), (0, 0, 2**70, 4)], r"windows\[1\] must be 4 integers"),  # beyond int64
    ([[0, 0, 4, 4], [5, 5, 5, 9]], r"windows\[1\] = \(5, 5, 5, 9\) is empty"),
    ([(0, 0, 4, 4.0)], r"windows\[0\] must be 4 integers"),
])
def test_bad_windows_are_still_refused(windows, message):
    with pytest.raises(ValueError, match=message):
        window_boxes(windows, 1024, 1024)


def test_pooled_star_counts_are_independent_poisson_of_the_pixel_integrated_psf():
    from scipy.special import erf

    from emulator.sensor.render_kernels import add_stars_pooled

    e, cx, cy, x_lo, y_lo, w = 60.0, 15.3, 14.7, 9, 8, 13
    # the mean electrons of each pixel: the Gaussian (sigma 1 px) integrated over it (independent of the kernel)
    edges_x, edges_y = np.arange(x_lo, x_lo + w + 1) - 0.5, np.arange(y_lo, y_lo + w + 1) - 0.5
    px = np.diff(0.5 * erf((edges_x - cx) / np.sqrt(2.0)))
    py = np.diff(0.5 * erf((edges_y - cy) / np.sqrt(2.0)))
    lam = e * np.outer(py, px)
    pooled = lam < 1.0
    assert 40 < pooled.sum() < lam.size  # both kinds of pixel are in the stamp
    n = 6000
    counts = np.empty((n, w, w))
    prnu = np.ones((32, 32), np.float32)
    for k in range(n):
        frame = np.zeros((32, 32), np.float32)
        add_stars_pooled(frame, prnu, np.array([[cx]]), np.array([[cy]]), 1.0, 1.0, np.array([x_lo]), np.array([y_lo]),
                         w, w, np.array([e]), 1.0, 1e9, k, 1.0)
        counts[k] = frame[y_lo:y_lo + w, x_lo:x_lo + w]
        assert frame.sum() == counts[k].sum()  # nothing lands outside the stamp
    mean = counts.mean(axis=0)
    assert np.all(np.abs(mean - lam) <= 5.0 * np.sqrt(lam / n) + 1e-3)
    var = counts.var(axis=0)
    assert np.all(np.abs(var - lam)[lam > 0.05] <= 6.0 * np.sqrt((lam + 2 * lam ** 2) / n)[lam > 0.05])
    # the pooled pixels' total is Poisson (variance = mean), not a fixed number spread about
    total = counts[:, pooled].sum(axis=1)
    big = lam[pooled].sum()
    assert abs(total.mean() - big) < 5.0 * np.sqrt(big / n)
    assert abs(total.var() - big) < 6.0 * np.sqrt((big + 2 * big ** 2) / n)
    # and two pooled neighbours are uncorrelated (a multinomial alone would anti-correlate them)
    ring = np.argwhere(pooled & (lam > 0.3))
    a, b = counts[:, ring[0][0], ring[0][1]], counts[:, ring[1][0], ring[1][1]]
    assert abs(np.corrcoef(a, b)[0, 1]) < 5.0 / np.sqrt(n)


def test_frozen_results_are_the_dataclass_instances():
    """The renderer's fast StarTruth / RenderResult are what their frozen ``__init__`` makes: the
    same ``__dict__`` (keys in order, values), still frozen; a wrong field count is refused."""
    import dataclasses

    from emulator.sensor.render import _RESULT_FIELDS, _TRUTH_FIELDS, RenderResult, StarTruth, _frozen

    a, b = np.arange(3), np.ones((3, 2))
    truth = _frozen(StarTruth, _TRUTH_FIELDS, a, b, a * 2.0, a + 0.5)
    ref = StarTruth(a, b, a * 2.0, a + 0.5)
    assert list(vars(truth)) == list(vars(ref)) == ["ids", "xy", "electrons", "mag"]
    assert all(np.array_equal(vars(truth)[k], vars(ref)[k]) for k in vars(ref))
    image = np.zeros((4, 4), np.uint16)
    res = _frozen(RenderResult, _RESULT_FIELDS, image, truth, 0.1, b, True, ((0, 0, 2, 2),))
    assert list(vars(res)) == list(vars(RenderResult(image, truth, 0.1, b, True, ((0, 0, 2, 2),))))
    assert res.windows == ((0, 0, 2, 2),) and res.washed_out is True and res.truth is truth
    with pytest.raises(dataclasses.FrozenInstanceError):
        res.exposure_s = 1.0
    with pytest.raises(ValueError):
        _frozen(StarTruth, _TRUTH_FIELDS, a, b, a)


def test_glare_only_windows_follow_the_full_frames_lit_maps_and_the_two_pass_bits():
    """Glare alone (no disc in view, no washout): the windows' background, composed in one pass,
    is ``min(mean + sigma * N, full well)`` with the full frame's lit maps (``cv2.resize`` of the
    grid, whose float weights differ from the exact bilinear ones by < 4e-5 of the glare) read at
    the window pixels; and bit for bit what the two passes (interpolate, then compose) gave."""
    from emulator.sensor.background_field import _SKIP, BackgroundField
    from emulator.sensor.detector import Detector
    from emulator.sensor.noise import draw_normals
    from emulator.sensor.render_kernels import glare_in_boxes, lit_compose_boxes

    cam, s = Camera.preset("paper"), SensorModel.preset("paper")
    bodies = BodyStatus(_view(35.0, 4.65e-3), _view(150.0, 0.3), _view(100.0, 0.01), sunlit_fraction=0.7)
    assert not (bodies.earth.in_fov or bodies.moon.in_fov or bodies.sun.excluded)
    det, light = Detector(cam, s, 5), StrayLight(cam, s)
    boxes = window_boxes([(0, 0, 20, 16), (500, 300, 531, 322), (1000, 1010, 1024, 1024), (63, 64, 65, 700)],
                         1024, 1024)
    frame, sat = BackgroundField(det, light).draw(1234, 0.1, bodies, boxes)
    mean, sigma, clip = det.lit_noise_maps(0.1, light.full_field(bodies, 0.1))
    n = sum(int((x1 - x0) * (y1 - y0)) for x0, y0, x1, y1 in boxes)
    raw = draw_normals(np.empty(n + _SKIP, np.float32), 1234)[_SKIP:]
    glare = np.empty(n, np.float32)
    glare_in_boxes(light.glare_grid(bodies), boxes, 1024, 1024, glare)
    two_pass = np.zeros((1024, 1024), np.float32)
    lit_compose_boxes(two_pass, boxes, raw, glare, det.prnu_map, det.dark_frame(0.1), det.offset_adu, 0.1,
                      s.gain_e_per_adu, s.read_noise_e, s.full_well_e, float(sat))
    k = 0
    for x0, y0, x1, y1 in boxes.tolist():
        m = (y1 - y0) * (x1 - x0)
        want = np.minimum(mean[y0:y1, x0:x1] + sigma[y0:y1, x0:x1] * raw[k:k + m].reshape(y1 - y0, x1 - x0), clip)
        np.testing.assert_allclose(frame[y0:y1, x0:x1], want, rtol=1e-4)
        assert np.array_equal(frame[y0:y1, x0:x1], two_pass[y0:y1, x0:x1])
        k += m
    assert sat == clip and float(np.ptp(mean)) > 1.0  # a glare gradient across the frame, not a flat field


def test_poisson_by_inversion_has_the_poisson_distribution():
    """The windowed frames' sampler of pixel means in [1, 10) e-: chi-square against the Poisson pmf
    (scipy), and mean = variance = lam, at the ends and the middle of its range."""
    import numba
    from scipy import stats

    from emulator.sensor.render_kernels import poisson_by_inversion

    @numba.njit
    def draws(lam, n, seed):
        np.random.seed(seed)
        out = np.empty(n, np.int64)
        for i in range(n):
            out[i] = poisson_by_inversion(lam)
        return out

    n = 200_000
    for lam, seed in ((1.0, 1), (3.7, 2), (9.99, 3), (0.2, 4)):
        k = draws(lam, n, seed)
        assert abs(k.mean() - lam) < 5.0 * np.sqrt(lam / n)
        assert abs(k.var() - lam) < 6.0 * np.sqrt((lam + 2 * lam ** 2) / n)
        top = int(stats.poisson.ppf(1 - 1e-4, lam))  # cells 0..top-1 and the tail k >= top
        observed = np.bincount(np.minimum(k, top), minlength=top + 1)
        expected = n * np.append(stats.poisson.pmf(np.arange(top), lam), stats.poisson.sf(top - 1, lam))
        chi2 = float(np.sum((observed - expected) ** 2 / expected))
        assert stats.chi2.sf(chi2, top) > 1e-3, (lam, chi2, top)
