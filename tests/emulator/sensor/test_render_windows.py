"""Windowed rendering: the readout of a tracking star tracker, only the window pixels rendered."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from emulator.sensor.camera import Camera
from emulator.sensor.render import Renderer, SensorModel
from emulator.sensor.sky import BodyEnvironment, Exclusion, StarsInView, bright_body_check
from emulator.sensor.windows import merge_windows

STAR_XY = np.array([[100.3, 200.7], [512.5, 511.2], [515.0, 530.0], [900.2, 880.9], [3.0, 700.0], [640.0, 60.4]])
STAR_MAG = np.array([4.0, 5.0, 6.0, 4.5, 5.5, 3.5])
# around every star (one cut by the image edge, two overlapping ones), one on the Earth's limb, one empty
WINDOWS = [(88, 188, 112, 212), (500, 500, 524, 524), (505, 518, 529, 542), (888, 868, 912, 892),
           (-10, 688, 15, 712), (628, 48, 652, 72), (20, 960, 52, 992), (300, 300, 316, 316)]


def test_windows_are_clipped_merged_and_sorted():
    # (0,0,10,10) and (5,5,15,15) overlap -> (0,0,15,15), which then overlaps (14,0,20,3) -> (0,0,20,15);
    # (30,30,40,40) and (40,30,50,40) only touch; (-5,-5,2,2) is clipped to (0,0,2,2) inside the first
    got = merge_windows([(14, 0, 20, 3), (30, 30, 40, 40), (0, 0, 10, 10), (40, 30, 50, 40), (5, 5, 15, 15),
                         (-5, -5, 2, 2), (1000, 1000, 1100, 1030), (2000, 5, 2100, 10)], 1024, 1024)
    assert got == [(0, 0, 20, 15), (30, 30, 40, 40), (40, 30, 50, 40), (1000, 1000, 1024, 1024)]
    assert merge_windows([], 10, 10) == []
    assert merge_windows(np.array([[1, 2, 3, 4]]), 10, 10) == [(1, 2, 3, 4)]


@pytest.mark.parametrize("windows, message", [
    ([(1, 2, 3)], r"windows\[0\] must be 4 integers"),
    ([(1, 2, 3, 4), (1.5, 2, 3, 4)], r"windows\[1\] must be 4 integers"),
    ([(3, 2, 3, 4)], r"windows\[0\] = \(3, 2, 3, 4\) is empty"),
    ("0,0,4,4", "windows must be a sequence"),
    ([(1, 2, 3, 4), "abcd"], r"windows\[1\] must be 4 integers"),
])
def test_bad_windows_are_refused_with_the_window_named(windows, message):
    r = _renderer()
    with pytest.raises(ValueError, match=message):
        r.render(_stars(r.camera), rng=np.random.default_rng(0), windows=windows)


def _renderer(seed: int = 3, **kw) -> Renderer:
    """The paper sensor with an Earth disc of 15 mag/arcsec^2 (~480 e- per pixel and exposure: a
    disc that does not saturate, so its pixels keep their noise)."""
    return Renderer(Camera.preset("paper"), SensorModel.preset("paper", **{"earth_disc_mag_arcsec2": 15.0, **kw}),
                    seed=seed)


def _stars(cam: Camera) -> StarsInView:
    return StarsInView(np.arange(len(STAR_XY)), cam.unproject(STAR_XY), STAR_MAG, STAR_XY)


def _bodies(cam: Camera):
    """The Sun 50 deg off the boresight (glare), the Earth's limb crossing the window at (20, 960)."""
    a = np.deg2rad(50.0)
    corner = cam.unproject([[36.0, 976.0]])[0]  # the Earth's limb through this pixel
    axis = np.cross(corner, [0.0, 0.0, 1.0])
    earth = Rotation.from_rotvec(axis / np.linalg.norm(axis) * 1.2).inv().apply(corner)
    env = BodyEnvironment(np.array([np.sin(a), 0.0, np.cos(a)]), np.array([0.0, -1.0, 0.0]), earth,
                          4.65e-3, 4.5e-3, 1.2)
    return bright_body_check(Rotation.identity(), cam, env, Exclusion(sun_rad=np.deg2rad(30)))


def _window_pixels(image: np.ndarray, windows) -> np.ndarray:
    return np.concatenate([image[y0:y1, x0:x1].ravel() for x0, y0, x1, y1 in windows]).astype(float)


def test_only_the_merged_windows_are_rendered():
    r = _renderer()
    res = r.render(_stars(r.camera), rng=np.random.default_rng(1), windows=WINDOWS, bodies=_bodies(r.camera))
    merged = merge_windows(WINDOWS, 1024, 1024)
    assert res.windows == tuple(merged) and len(merged) == len(WINDOWS) - 1
    assert res.image.shape == (1024, 1024) and res.image.dtype == np.uint16
    inside = np.zeros(res.image.shape, bool)
    for x0, y0, x1, y1 in merged:
        inside[y0:y1, x0:x1] = True
    assert not np.any(res.image[~inside])
    assert np.all(res.image[inside] > 0)  # bias 100 ADU: every window pixel was read out
    assert len(res.truth) == len(STAR_XY)  # the truth is every star in view
    full = r.render(_stars(r.camera), rng=np.random.default_rng(1))
    assert full.windows is None and np.all(full.image > 0)


@pytest.mark.parametrize("lit", [False, True], ids=["dark", "stray-light"])
def test_window_pixels_have_the_full_frames_distribution(lit):
    """Over many seeds, every window pixel's mean and variance and every star's flux equal those
    of the same pixels of full frames within their statistical error. Pixels are independent,
    so the per-pixel z-scores of the mean difference are ~N(0, 1); the log variance ratios have
    mean 0 and variance 4 / (n - 1). Windowed frames come from a renderer that never rendered a
    full frame (its stray light is evaluated in the windows only); both share the fixed pattern."""
    n = 120
    full_r, win_r = _renderer(), _renderer()
    cam = full_r.camera
    stars, rate = _stars(cam), np.deg2rad([0.05, -0.03, 0.2])
    bodies = _bodies(cam) if lit else None
    merged = merge_windows(WINDOWS, 1024, 1024)
    full = np.array([_window_pixels(full_r.render(stars, rng=np.random.default_rng(1000 + k), bodies=bodies,
                                                  rate_sensor_rad_s=rate, cosmic_rays=False).image, merged)
                     for k in range(n)])
    win = np.array([_window_pixels(win_r.render(stars, rng=np.random.default_rng(5000 + k), bodies=bodies,
                                                rate_sensor_rad_s=rate, cosmic_rays=False, windows=WINDOWS).image,
                                   merged) for k in range(n)])
    assert win_r.background.lit_cache is None  # no full-frame stray light was ever built there
    m_f, m_w = full.mean(axis=0), win.mean(axis=0)
    v_f, v_w = full.var(axis=0, ddof=1), win.var(axis=0, ddof=1)
    live = (v_f > 0) & (v_w > 0)  # dead pixels read the bias in both
    assert np.array_equal(m_f[~live], m_w[~live])
    z = (m_w - m_f)[live] / np.sqrt((v_f + v_w)[live] / n)
    assert abs(z.mean()) < 5.0 / np.sqrt(live.sum()) and 0.9 < z.std() < 1.1 and np.max(np.abs(z)) < 5.5
    log_ratio = np.log(v_w[live] / v_f[live])
    assert abs(log_ratio.mean()) < 5.0 * np.sqrt(4.0 / (n - 1) / live.sum())
    index = np.cumsum([0] + [(x1 - x0) * (y1 - y0) for x0, y0, x1, y1 in merged])
    if lit:  # the glare lifts every window far above the dark level, the Earth's disc (~145 ADU) covers part of one
        assert np.median(m_f) > full_r.sensor.bias_adu + 500
        k = merged.index((20, 960, 52, 992))
        earth = m_w[index[k]:index[k + 1]]
        assert earth.max() - earth.min() > 100
    # star flux: ADU in a 15 x 15 box around each star fully inside a window, minus a star-free frame
    no_stars = StarsInView(np.zeros(0, int), np.zeros((0, 3)), np.zeros(0), np.zeros((0, 2)))
    darks = np.array([_window_pixels(full_r.render(no_stars, rng=np.random.default_rng(9000 + k), bodies=bodies,
                                                   cosmic_rays=False).image, merged) for k in range(n)])
    dark, dark_var = darks.mean(axis=0), darks.var(axis=0, ddof=1) / n
    gain = full_r.sensor.gain_e_per_adu
    for (x, y), mag in zip(STAR_XY, STAR_MAG, strict=True):
        k = next((i for i, (x0, y0, x1, y1) in enumerate(merged) if x0 + 7 <= x < x1 - 7 and y0 + 7 <= y < y1 - 7),
                 None)
        if k is None:
            continue
        x0, y0, x1, y1 = merged[k]
        box = np.zeros((y1 - y0, x1 - x0), bool)
        box[int(round(y)) - y0 - 7:int(round(y)) - y0 + 8, int(round(x)) - x0 - 7:int(round(x)) - x0 + 8] = True
        sel = slice(index[k], index[k + 1])
        f_full = (full[:, sel] - dark[sel])[:, box.ravel()].sum(axis=1)
        f_win = (win[:, sel] - dark[sel])[:, box.ravel()].sum(axis=1)
        err = np.sqrt(f_full.var(ddof=1) / n + f_win.var(ddof=1) / n)
        assert abs(f_win.mean() - f_full.mean()) < 4.5 * err
        # the photometry: within the statistical error (frames and the star-free mean) and 2 % (PRNU 1 % rms)
        want = float(full_r.sensor.electrons_per_s(mag)) * full_r.sensor.exposure_s / gain
        err_abs = np.sqrt(f_win.var(ddof=1) / n + dark_var[sel][box.ravel()].sum())
        assert abs(f_win.mean() - want) < 4.5 * err_abs + 0.02 * want


@pytest.mark.parametrize("lit", [False, True], ids=["dark", "stray-light"])
def test_windowed_frames_are_deterministic_and_leave_full_frames_bit_identical(lit):
    cam = Camera.preset("paper")
    stars, bodies = _stars(cam), (_bodies(cam) if lit else None)

    def run(windowed_second: bool, renderer: Renderer):
        out = [renderer.render(stars, rng=np.random.default_rng(1), bodies=bodies)]
        if windowed_second:
            out.append(renderer.render(stars, rng=np.random.default_rng(2), bodies=bodies, windows=WINDOWS))
        out.append(renderer.render(stars, rng=np.random.default_rng(3), bodies=bodies))
        return [o.image for o in out]

    a, b, c = run(True, _renderer()), run(True, _renderer()), run(False, _renderer())
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))  # same seeds and calls, same bits
    assert np.array_equal(a[2], c[1]) and np.array_equal(a[0], c[0])   # windows in between change nothing
    lone = _renderer().render(stars, rng=np.random.default_rng(2), bodies=bodies, windows=WINDOWS).image
    if not lit:  # without stray light a windowed frame does not depend on the frames before it
        assert np.array_equal(lone, a[1])
    else:  # with it, it reads the full frame's maps or evaluates its own: equal but for float rounding
        assert np.max(np.abs(lone.astype(int) - a[1].astype(int))) <= 1


def test_nothing_is_drawn_ahead_for_or_after_windowed_frames():
    """The worker draws a full frame's field ahead only after two full frames in a row (or the
    first frame): never after a windowed frame, nor after a single full frame between windows."""
    r = _renderer()
    calls = []
    prefetch = r.background.noise.prefetch

    def counted(*args, **kw):
        calls.append(frame)
        return prefetch(*args, **kw)

    r.background.noise.prefetch = counted
    plan = [None, None, WINDOWS, WINDOWS, None, WINDOWS, None, None, None]
    for frame, windows in enumerate(plan):
        r.render(_stars(r.camera), rng=np.random.default_rng(frame), windows=windows)
    assert calls == [0, 1, 7, 8]


def test_cosmic_rays_are_reported_on_window_pixels_only():
    r = _renderer(cosmic_ray_rate_per_cm2_s=2000.0)
    res = r.render(_stars(r.camera), rng=np.random.default_rng(4), windows=[(0, 0, 512, 1024)])
    full = r.render(_stars(r.camera), rng=np.random.default_rng(4))
    assert len(full.cosmic_ray_xy) > 20 and 0 < len(res.cosmic_ray_xy) < len(full.cosmic_ray_xy)
    # the same draws (the stars touch the window, so the generator moves alike): the hits left of x = 511.5
    assert np.array_equal(res.cosmic_ray_xy, full.cosmic_ray_xy[np.rint(full.cosmic_ray_xy[:, 0]) < 512])


def test_a_twin_renders_a_fresh_renderers_frames_without_disturbing_the_original():
    cam = Camera.preset("paper")
    stars, bodies = _stars(cam), _bodies(cam)
    r, fresh = _renderer(), _renderer()
    first = r.render(stars, rng=np.random.default_rng(1), bodies=bodies, windows=WINDOWS)
    twin = r.twin()
    full = twin.render(stars, rng=np.random.default_rng(7), bodies=bodies)  # e.g. the recording's full frame
    assert twin.background.noise._pending is None  # nothing drawn ahead for a twin's next (occasional) frame
    assert np.array_equal(full.image, fresh.render(stars, rng=np.random.default_rng(7), bodies=bodies).image)
    alone = _renderer()
    alone.render(stars, rng=np.random.default_rng(1), bodies=bodies, windows=WINDOWS)
    assert np.array_equal(r.render(stars, rng=np.random.default_rng(2), bodies=bodies, windows=WINDOWS).image,
                          alone.render(stars, rng=np.random.default_rng(2), bodies=bodies, windows=WINDOWS).image)
    assert first.windows is not None


def test_a_reused_window_image_equals_fresh_ones_frame_after_frame():
    # reuse_window_image: one buffer for windowed frames, the last frame's windows zeroed again;
    # through windows that move, shrink, grow and a full frame between, every image equals the
    # one a renderer allocating fresh zero images renders from the same calls
    cam = Camera.preset("paper")
    stars, bodies = _stars(cam), _bodies(cam)
    plans = [WINDOWS, WINDOWS[:3], [(x0 + 7, y0 - 5, x1 + 9, y1 - 5) for x0, y0, x1, y1 in WINDOWS[1:]], None,
             WINDOWS[4:], [(0, 0, 1024, 40)], WINDOWS]
    fresh, reused = _renderer(), _renderer()
    reused.reuse_window_image = True
    for k, windows in enumerate(plans):
        a = fresh.render(stars, rng=np.random.default_rng(k), bodies=bodies, windows=windows).image.copy()
        b = reused.render(stars, rng=np.random.default_rng(k), bodies=bodies, windows=windows).image
        assert np.array_equal(a, b), k
        if windows is not None:
            inside = np.zeros(b.shape, bool)
            for x0, y0, x1, y1 in merge_windows(windows, 1024, 1024):
                inside[y0:y1, x0:x1] = True
            assert not np.any(b[~inside])
