"""The readout plan: window merging, window placement and size, the lock-losing plans."""

from __future__ import annotations

import math

import numpy as np
import pytest

from emulator.firmware.readout import Readout, default_max_windows, merge_windows, plan_windows
from emulator.sensor.camera import Camera

CAM = Camera(width=1024, height=1024, focal_length_px=4000.0)


def _dirs(xy: list[tuple[float, float]]) -> np.ndarray:
    """ICRF = sensor frame (identity prior): pinhole directions of pixels, by hand."""
    v = np.array([[x - 511.5, y - 511.5, 4000.0] for x, y in xy])
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def test_overlapping_windows_are_merged_into_their_bounding_box():
    # A overlaps B, B overlaps C (A and C do not touch): one box; D only touches C's edge: kept apart
    boxes = [(10, 10, 20, 20), (18, 15, 30, 25), (28, 24, 40, 34), (40, 24, 50, 30)]
    assert merge_windows(boxes, 100, 100) == ((10, 10, 40, 34), (40, 24, 50, 30))


def test_merge_clips_to_the_image_aligns_to_the_binning_and_drops_empty_boxes():
    assert merge_windows([(-5, -3, 7, 9), (95, 96, 130, 140), (200, 0, 210, 10)], 100, 100, align=2) == (
        (0, 0, 8, 10), (94, 96, 100, 100))
    # merging after alignment: 11 -> 10 and 10 make these two boxes overlap
    assert merge_windows([(0, 0, 11, 4), (11, 0, 20, 4)], 100, 100, align=2) == ((0, 0, 20, 4),)
    assert merge_windows([], 100, 100) == ()


@pytest.mark.parametrize("bad", [[(0.5, 0, 4, 4)], [(0, 0, 4)], [[(0, 0, 4, 4)]]])
def test_merge_rejects_boxes_that_are_not_four_integers(bad):
    with pytest.raises(ValueError, match="integer"):
        merge_windows(bad, 100, 100)


def test_windows_cover_each_predicted_star_with_psf_and_uncertainty_margins():
    xy = [(100.3, 200.7), (800.0, 300.0), (500.0, 500.0), (300.0, 900.0)]
    r = plan_windows(_dirs(xy), np.array([1.0, 2.0, 3.0, 4.0]), CAM, np.eye(3), np.zeros(3), 0.1,
                     uncertainty_px=1.0, psf_sigma_px=1.0, align=1)
    assert r.reason == "tracking" and r.predicted == 4 and len(r.windows) == 4
    pad = 3.5 + 1.0 + 3.0  # 3.5 sigma + 1 px + 3 x the 1-sigma uncertainty
    for (x, y), (x0, y0, x1, y1) in zip(sorted(xy, key=lambda p: p[1]), r.windows, strict=True):
        # the star and its margin inside (x1 is exclusive: the last pixel is x1 - 1), and no more
        # than the margin, a pixel of rounding and a pixel of alignment on each side
        assert x0 <= x - pad and x1 - 1 >= x + pad and y0 <= y - pad and y1 - 1 >= y + pad
        assert x1 - x0 <= 2 * pad + 4 and y1 - y0 <= 2 * pad + 4
    assert len({(x1 - x0, y1 - y0) for x0, y0, x1, y1 in r.windows}) == 1  # one size for all


def test_windows_stretch_along_the_smear():
    # a rate about sensor y moves a star near the centre along x by f * w * T px over the exposure
    w_rad_s, t_exp = math.radians(1.0), 0.1
    smear = 4000.0 * math.tan(w_rad_s * t_exp)  # ~6.98 px, centred on the mid-exposure position
    xy = [(511.5, 511.5), (200.0, 200.0), (800.0, 200.0), (200.0, 800.0)]
    still = plan_windows(_dirs(xy), np.arange(4.0), CAM, np.eye(3), np.zeros(3), t_exp, uncertainty_px=0.0, align=1)
    moving = plan_windows(_dirs(xy), np.arange(4.0), CAM, np.eye(3), np.array([0.0, w_rad_s, 0.0]), t_exp,
                          uncertainty_px=0.0, align=1)
    centre = next(b for b in still.windows if b[0] < 511.5 < b[2] and b[1] < 511.5 < b[3])
    centre_m = next(b for b in moving.windows if b[0] < 511.5 < b[2] and b[1] < 511.5 < b[3])
    grow_x = (centre_m[2] - centre_m[0]) - (centre[2] - centre[0])
    assert abs(grow_x - smear) <= 2  # whole pixels: the box size rounds up
    assert abs((centre_m[3] - centre_m[1]) - (centre[3] - centre[1])) <= 1  # ~no smear across the motion


def test_the_brightest_stars_get_the_windows_up_to_the_cap():
    xy = [(100.0 + 80 * i, 100.0 + 70 * i) for i in range(10)]
    mag = np.array([5.0, 1.0, 4.0, 2.0, 3.0, 6.0, 7.0, 8.0, 0.5, 9.0])
    r = plan_windows(_dirs(xy), mag, CAM, np.eye(3), np.zeros(3), 0.1, uncertainty_px=0.5, max_windows=4, align=1)
    got = sorted(int(round((b[0] + b[2] - 1) / 2 - 100) / 80) for b in r.windows)
    assert got == [1, 3, 4, 8]  # magnitudes 1, 2, 3 and 0.5


def test_a_prior_with_no_catalogue_star_in_the_field_plans_no_windows_with_a_reason():
    behind = -_dirs([(500.0, 500.0), (100.0, 100.0)])  # the stars are behind the camera
    r = plan_windows(behind, np.zeros(2), CAM, np.eye(3), np.zeros(3), 0.1, uncertainty_px=1.0)
    assert r == Readout((), "no_star_predicted", 0) and r.full_frame
    # two stars in view, four needed
    r = plan_windows(_dirs([(500.0, 500.0), (100.0, 100.0)]), np.zeros(2), CAM, np.eye(3), np.zeros(3), 0.1,
                     uncertainty_px=1.0, min_stars=4)
    assert r.reason == "too_few_predicted" and r.full_frame


def test_a_rate_beyond_the_tracking_limit_plans_no_huge_windows():
    xy = [(200.0, 200.0), (800.0, 200.0), (200.0, 800.0), (800.0, 800.0)]
    rate = np.array([0.0, math.radians(20.0), 0.0])  # 20 deg/s: a ~140 px smear in 0.1 s
    r = plan_windows(_dirs(xy), np.zeros(4), CAM, np.eye(3), rate, 0.1, uncertainty_px=1.0, max_window_px=96)
    assert r.reason == "rate_beyond_tracking_limit" and r.full_frame


def test_plan_rejects_bad_input():
    with pytest.raises(ValueError, match="uncertainty_px"):
        plan_windows(_dirs([(1.0, 1.0)]), np.zeros(1), CAM, np.eye(3), np.zeros(3), 0.1, uncertainty_px=math.nan)
    with pytest.raises(ValueError, match="3x3"):
        plan_windows(_dirs([(1.0, 1.0)]), np.zeros(1), CAM, np.eye(2), np.zeros(3), 0.1, uncertainty_px=1.0)
    with pytest.raises(ValueError, match="max_windows"):
        plan_windows(_dirs([(1.0, 1.0)]), np.zeros(1), CAM, np.eye(3), np.zeros(3), 0.1, uncertainty_px=1.0,
                     max_windows=0)
    with pytest.raises(ValueError, match="reason"):
        Readout((), "because")


def test_device_defaults():
    assert default_max_windows("paper") == 16 and default_max_windows("st16rt2") == 12
    assert default_max_windows("unknown-device") == 16


def test_inward_alignment_keeps_boxes_inside_what_was_asked():
    assert merge_windows([(3, 5, 17, 12)], 100, 100, align=2, inward=True) == ((4, 6, 16, 12),)
    assert merge_windows([(3, 5, 4, 12)], 100, 100, align=2, inward=True) == ()


def test_merged_windows_cover_their_inputs_and_never_overlap():
    """Random boxes: no two results overlap, each clipped and aligned input lies in exactly one
    result, and each result is the bounding box of the inputs inside it (nothing merged that
    did not have to be, as far as overlap chains go)."""
    rng = np.random.default_rng(5)
    for _ in range(200):
        n = int(rng.integers(1, 25))
        lo = rng.integers(-10, 120, (n, 2))
        boxes = np.concatenate([lo, lo + rng.integers(1, 30, (n, 2))], axis=1)
        out = np.array(merge_windows(boxes, 128, 100, 2)).reshape(-1, 4)
        x0, y0, x1, y1 = out.T
        assert np.all((x0 % 2 == 0) & (y0 % 2 == 0) & (x0 >= 0) & (y0 >= 0) & (x1 <= 128) & (y1 <= 100))
        overlap = (x0[:, None] < x1) & (x0 < x1[:, None]) & (y0[:, None] < y1) & (y0 < y1[:, None])
        assert np.count_nonzero(overlap) == len(out)
        assert list(map(tuple, out.tolist())) == sorted(map(tuple, out.tolist()), key=lambda b: (b[1], b[0]))
        c = np.concatenate([np.maximum(boxes[:, :2] // 2 * 2, 0),
                            np.minimum(-(-boxes[:, 2:] // 2) * 2, (128, 100))], axis=1)
        c = c[(c[:, 2] > c[:, 0]) & (c[:, 3] > c[:, 1])]
        inside = ((c[:, None, 0] >= x0) & (c[:, None, 1] >= y0) & (c[:, None, 2] <= x1) & (c[:, None, 3] <= y1))
        assert np.all(inside.sum(axis=1) == 1)
        for k in range(len(out)):
            mine = c[inside[:, k]]
            assert (mine[:, 0].min(), mine[:, 1].min(), mine[:, 2].max(), mine[:, 3].max()) == tuple(out[k])


def test_fast_projection_is_the_cameras():
    from emulator.firmware.readout import project

    rng = np.random.default_rng(8)
    v = rng.normal(size=(500, 3))
    v[:, 2] = np.abs(v[:, 2]) * 4
    v[:7, 2] = -1.0  # behind the camera: NaN
    for name in ("paper", "st16rt2", "sagitta"):
        cam = Camera.preset(name)
        np.testing.assert_array_equal(project(cam, v), cam.project(v))


def test_a_tracking_plans_readout_is_the_one_its_constructor_makes():
    """_readout builds the tracking Readout with its __dict__ filled at once: the same fields in the
    same order as Readout(windows, "tracking", n), equal to it, and still frozen."""
    import dataclasses

    from emulator.firmware.readout import _readout

    boxes = np.array([[10, 20, 26, 36], [100, 8, 116, 24]], dtype=np.int64)
    fast = _readout(0, 3, boxes)
    ref = Readout(((10, 20, 26, 36), (100, 8, 116, 24)), "tracking", 3)
    assert fast == ref and list(vars(fast)) == list(vars(ref)) and vars(fast) == vars(ref)
    assert all(type(v) is int for box in fast.windows for v in box)
    assert fast.n_pixels == 2 * 16 * 16 and not fast.full_frame
    with pytest.raises(dataclasses.FrozenInstanceError):
        fast.reason = "search"
