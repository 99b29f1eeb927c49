"""Renderer: each physical effect is checked against its own analytic expectation."""

from __future__ import annotations

import numpy as np
import pytest

from emulator.firmware.detect import detect
from emulator.sensor.camera import Camera
from emulator.sensor.render import Renderer, SensorModel, pixel_psf
from emulator.sensor.sky import BodyEnvironment, Exclusion, StarsInView, bright_body_check

QUIET = dict(read_noise_e=0.0, dark_current_e_s=0.0, dsnu_e=0.0, prnu=0.0, hot_pixel_fraction=0.0,
             dead_pixel_fraction=0.0, cosmic_ray_rate_per_cm2_s=0.0, sky_background_mag_arcsec2=None)


def _stars(cam: Camera, xy, mag) -> StarsInView:
    xy = np.atleast_2d(np.asarray(xy, float))
    return StarsInView(np.arange(len(xy)), cam.unproject(xy), np.asarray(mag, float), xy)


def _renderer(cam=None, seed=1, **kw) -> Renderer:
    cam = cam or Camera.preset("paper")
    return Renderer(cam, SensorModel.preset("paper", **kw), seed=seed)


def test_pixel_psf_is_normalised_and_centred():
    win = pixel_psf(np.array([10.3]), np.array([9.8]), 1.2, 1.2, 0, 0, 21, 21)
    assert win.sum() == pytest.approx(1.0, abs=1e-6)
    yy, xx = np.mgrid[0:21, 0:21]
    assert (win * xx).sum() == pytest.approx(10.3, abs=1e-6)
    assert (win * yy).sum() == pytest.approx(9.8, abs=1e-6)


def test_photometry_matches_the_zero_point_formula():
    s = SensorModel.preset("paper")
    area = np.pi * (s.aperture_diameter_m / 2) ** 2
    assert s.electrons_per_s(0.0) == pytest.approx(s.zero_point * area * s.qe * s.transmission)
    assert s.electrons_per_s(5.0) / s.electrons_per_s(0.0) == pytest.approx(0.01)


def test_photo_electrons_scale_with_exposure(rng):
    r = _renderer(**QUIET, gain_e_per_adu=1.0, adc_bits=16, full_well_e=1e6)
    cam = r.camera
    st = _stars(cam, [[300.2, 400.7]], [5.0])
    sums = []
    for t in (0.05, 0.2):  # the mean of 20 frames: 3 % is then > 5 sigma of the shot noise (2.7 % per frame at 0.05 s)
        frames = [r.render(st, rng=rng, exposure_s=t).image.astype(float) for _ in range(20)]
        sums.append(np.mean([f[390:412, 290:312].sum() for f in frames]) - 22 * 22 * (r.sensor.bias_adu + 0.0))
    expected = r.sensor.electrons_per_s(5.0) * np.array([0.05, 0.2])
    np.testing.assert_allclose(sums, expected, rtol=0.03)
    assert sums[1] / sums[0] == pytest.approx(4.0, rel=0.03)


def test_overlapping_and_edge_stars_keep_their_electrons(rng):
    """Star windows are drawn as one batch: overlapping windows add, windows at the edge are shifted
    onto the detector and only the off-detector part of the PSF is lost."""
    r = _renderer(**QUIET, gain_e_per_adu=1.0, adc_bits=16, full_well_e=1e7)
    cam = r.camera
    xy = [[400.3, 300.6], [403.1, 302.2], [0.4, 600.2], [1023.0, 10.7]]
    res = r.render(_stars(cam, xy, [4.0, 4.5, 4.0, 4.0]), rng=rng)
    img = res.image.astype(float) - r.sensor.bias_adu
    e = res.truth.electrons
    pair = img[285:320, 385:420].sum()
    assert pair == pytest.approx(e[0] + e[1], abs=4 * np.sqrt(e[0] + e[1]) + 40)
    # the star 0.4 px from the left edge keeps the part of its PSF that falls on pixels x >= 0
    on_detector = pixel_psf(np.array([0.4]), np.array([600.2]), 1.0, 1.0, 0, 585, 12, 31).sum()
    left = img[585:616, 0:12].sum()
    assert left == pytest.approx(e[2] * on_detector, abs=4 * np.sqrt(e[2]) + 40)
    corner = img[0:26, 1010:1024].sum()
    on_detector = pixel_psf(np.array([1023.0]), np.array([10.7]), 1.0, 1.0, 1010, 0, 14, 26).sum()
    assert corner == pytest.approx(e[3] * on_detector, abs=4 * np.sqrt(e[3]) + 40)
    # and the overlap adds: the pair's centroid is the electron-weighted mean of the two stars
    yy, xx = np.mgrid[285:320, 385:420]
    sub = img[285:320, 385:420]
    cx = (sub * xx).sum() / sub.sum()
    assert cx == pytest.approx((e[0] * 400.3 + e[1] * 403.1) / (e[0] + e[1]), abs=0.02)


def test_doubled_read_noise_doubles_background_sigma(rng):
    sig = []
    for read in (8.0, 16.0):
        r = _renderer(**{**QUIET, "read_noise_e": read}, gain_e_per_adu=1.0)
        img = r.render(_stars(r.camera, [[500, 500]], [20.0]), rng=rng).image.astype(float)
        sig.append(img[:200].std())
    assert sig[0] == pytest.approx(8.0, rel=0.02)
    assert sig[1] / sig[0] == pytest.approx(2.0, rel=0.02)


def test_dark_current_adds_mean_and_shot_noise(rng):
    r = _renderer(**{**QUIET, "dark_current_e_s": 2000.0}, gain_e_per_adu=1.0, adc_bits=16)
    img = r.render(_stars(r.camera, [[500, 500]], [20.0]), rng=rng, exposure_s=0.5).image.astype(float)
    assert img[:200].mean() - r.sensor.bias_adu == pytest.approx(1000.0, rel=0.01)
    assert img[:200].var() == pytest.approx(1000.0 + 1 / 12, rel=0.03)


def test_noise_is_fresh_every_frame_and_deterministic():
    r = _renderer(**{**QUIET, "read_noise_e": 10.0})
    st = _stars(r.camera, [[500, 500]], [4.0])
    a = r.render(st, rng=np.random.default_rng(3)).image.astype(float)
    b = r.render(st, rng=np.random.default_rng(3)).image.astype(float)
    c = r.render(st, rng=np.random.default_rng(4)).image.astype(float)
    assert np.array_equal(a, b)
    assert abs(np.corrcoef(a[:300].ravel(), c[:300].ravel())[0, 1]) < 0.01
    # and the Gaussian field has Gaussian tails (5 sigma rate ~ 5.7e-7, not truncated)
    z = (a[:400] - a[:400].mean()) / a[:400].std()
    assert 0.0015 < np.mean(np.abs(z) > 3) < 0.0035


def test_prnu_multiplies_the_signal(rng):
    flat = dict(QUIET, sky_background_mag_arcsec2=15.0)
    r0 = _renderer(**flat, gain_e_per_adu=1.0, adc_bits=16, full_well_e=1e6)
    r1 = _renderer(**{**flat, "prnu": 0.05}, gain_e_per_adu=1.0, adc_bits=16, full_well_e=1e6)
    st = _stars(r0.camera, [[500, 500]], [25.0])
    i0 = r0.render(st, rng=rng).image[:300].astype(float)
    i1 = r1.render(st, rng=rng).image[:300].astype(float)
    mean = i0.mean() - r0.sensor.bias_adu
    assert i0.var() == pytest.approx(mean, rel=0.05)  # shot noise only
    assert i1.var() == pytest.approx(mean + (0.05 * mean) ** 2, rel=0.05)


def test_hot_and_dead_pixels_are_fixed_by_the_seed(rng):
    kw = dict(QUIET, hot_pixel_fraction=1e-4, dead_pixel_fraction=1e-4, sky_background_mag_arcsec2=15.0)
    r = _renderer(**kw, gain_e_per_adu=1.0, adc_bits=16, full_well_e=1e6)
    img = r.render(_stars(r.camera, [[500, 500]], [25.0]), rng=rng).image.ravel().astype(float)
    base = np.median(img)
    assert np.all(img[r.hot_pixels] > base + 0.5 * r.sensor.hot_pixel_dark_e_s * r.sensor.exposure_s)
    assert np.all(img[r.dead_pixels] <= r.sensor.bias_adu + 1)
    again = _renderer(**kw, gain_e_per_adu=1.0, adc_bits=16, full_well_e=1e6)
    assert np.array_equal(again.hot_pixels, r.hot_pixels)


def test_full_well_clips_without_blooming(rng):
    r = _renderer(**QUIET, gain_e_per_adu=1.0, adc_bits=16, full_well_e=20_000.0)
    img = r.render(_stars(r.camera, [[500.0, 500.0]], [-1.0]), rng=rng).image.astype(float)
    sat = r.sensor.bias_adu + 20_000.0
    assert img.max() == np.floor(sat + 0.5)
    assert np.count_nonzero(img == img.max()) >= 9  # flat top
    assert img[500, 520] < r.sensor.bias_adu + 5  # charge does not spill along the column


def test_adc_quantises_and_clips(rng):
    r = _renderer(**QUIET, gain_e_per_adu=1.0, adc_bits=10, full_well_e=1e6)
    img = r.render(_stars(r.camera, [[500.0, 500.0]], [0.0]), rng=rng).image
    assert img.dtype == np.uint16 and img.max() == 1023


def test_smear_streak_length_and_mid_exposure_centroid(rng):
    """1 deg/s on the paper sensor over 0.1 s: an 8.5 px streak whose centroid is the mid-exposure truth."""
    r = _renderer(**{**QUIET, "read_noise_e": 10.0}, gain_e_per_adu=1.0, adc_bits=16, full_well_e=1e6)
    cam = r.camera
    rate = np.array([0.0, np.deg2rad(1.0), 0.0])  # about sensor y: stars move along x
    errs = []
    for x0 in (300.3, 600.7, 420.5):
        res = r.render(_stars(cam, [[x0, 480.2]], [2.0]), rng=rng, rate_sensor_rad_s=rate, exposure_s=0.1)
        d = detect(res.image, gain_e_per_adu=1.0)
        assert d.streak[0]
        errs.append(np.hypot(*(d.xy[0] - res.truth.xy[0])))
        row = res.image[480].astype(float) - r.sensor.bias_adu
        lit = np.flatnonzero(row > 0.3 * row.max())
        assert np.ptp(lit) + 1 == pytest.approx(cam.focal_length_px * np.deg2rad(0.1), abs=1.5)
    assert max(errs) < 0.05


def test_rolling_shutter_shifts_stars_by_row_time(rng):
    line_s = 20e-6
    r = _renderer(**QUIET, rolling_shutter_line_s=line_s)
    cam = r.camera
    rate = np.array([0.0, np.deg2rad(2.0), 0.0])
    st = _stars(cam, [[500.0, 100.0], [500.0, 900.0]], [5.0, 5.0])
    res = r.render(st, rng=rng, rate_sensor_rad_s=rate)
    # the star at row y is imaged (y - cy) * line_s after mid-frame and has moved -rate * t * f in x
    dt = (np.array([100.0, 900.0]) - cam.cy) * line_s
    np.testing.assert_allclose(res.truth.xy[:, 0] - 500.0, -np.deg2rad(2.0) * dt * cam.focal_length_px, rtol=0.02)


def test_cosmic_rays_arrive_at_the_configured_rate():
    r = _renderer(**{**QUIET, "cosmic_ray_rate_per_cm2_s": 500.0})
    area = 1024 * 1024 * (5.5e-4) ** 2
    st = _stars(r.camera, [[500, 500]], [20.0])
    n = [len(r.render(st, rng=np.random.default_rng(i)).cosmic_ray_xy) for i in range(20)]
    assert np.mean(n) == pytest.approx(500.0 * area * 0.1, rel=0.15)


def _env_at(angle_deg, **kw):
    a = np.deg2rad(angle_deg)
    return BodyEnvironment(np.array([np.sin(a), 0, np.cos(a)]), np.array([0, -1.0, 0]), np.array([0, 0, -1.0]),
                           4.65e-3, 4.5e-3, 1.2, **kw)


def test_sun_in_exclusion_washes_out_and_near_sun_glare_has_a_gradient(rng):
    from scipy.spatial.transform import Rotation

    r = _renderer(**QUIET)
    cam, st = r.camera, _stars(r.camera, [[500, 500]], [20.0])
    excl = Exclusion(sun_rad=np.deg2rad(40))
    blind = bright_body_check(Rotation.identity(), cam, _env_at(20), excl)
    out = r.render(st, rng=rng, bodies=blind)
    assert out.washed_out and np.median(out.image) >= 0.95 * r.sensor.adc_max
    near = bright_body_check(Rotation.identity(), cam, _env_at(50), excl)
    img = r.render(st, rng=rng, bodies=near).image.astype(float)
    left, right = img[:, :100].mean(), img[:, -100:].mean()
    assert right > left + 1.0  # brighter on the side toward the Sun (+x)


def test_moon_disc_in_view_is_bright(rng):
    from scipy.spatial.transform import Rotation

    r = _renderer(**QUIET)
    cam = r.camera
    moon = cam.unproject([[700.0, 300.0]])[0]
    env = BodyEnvironment(np.array([-1.0, 0, 0]), moon, np.array([0, 0, -1.0]), 4.65e-3, np.deg2rad(1.0), 0.5)
    st = bright_body_check(Rotation.identity(), cam, env, Exclusion(moon_limb_rad=0.0))
    img = r.render(_stars(cam, [[100, 100]], [20.0]), rng=rng, bodies=st).image.astype(float)
    radius_px = cam.focal_length_px * np.deg2rad(1.0)
    assert img[300, 700] > img[300, int(700 + 2 * radius_px)] + 100
    assert img[300, int(700 + 0.8 * radius_px)] > img[300, int(700 + 1.2 * radius_px)] + 100


@pytest.mark.parametrize("kw, word", [
    (dict(exposure_s=0.0), "exposure_s"), (dict(exposure_s=-1.0), "exposure_s"),
    (dict(psf_sigma_px=0.2), "psf_sigma_px"), (dict(qe=1.5), "qe"), (dict(adc_bits=20), "adc_bits"),
])
def test_bad_sensor_raises(kw, word):
    with pytest.raises(ValueError, match=word):
        SensorModel.preset("paper", **kw)


def test_bad_render_input_raises(rng):
    r = _renderer()
    st = _stars(r.camera, [[500, 500]], [5.0])
    with pytest.raises(ValueError, match=r"exposure_s must be in \(0"):
        r.render(st, rng=rng, exposure_s=0.0)
    with pytest.raises(ValueError, match="rng"):
        r.render(st, rng=3)
    with pytest.raises(ValueError, match="rate_sensor_rad_s"):
        r.render(st, rng=rng, rate_sensor_rad_s=np.array([np.nan, 0, 0]))
    for bad in (np.nan, np.inf, -np.inf):
        v = np.array(st.v_sensor, float)
        v[0, 1] = bad
        with pytest.raises(ValueError, match="v_sensor must be finite unit vectors"):
            r.render(StarsInView(st.ids, v, st.mag, st.xy), rng=rng)


@pytest.mark.parametrize("name", ["paper", "sagitta", "st16rt2"])
def test_presets_render_detectable_stars(name, rng):
    cam = Camera.preset(name)
    r = Renderer(cam, SensorModel.preset(name), seed=2)
    xy = [[200.3, 300.6], [600.1, 500.9], [400.8, 150.2]]
    res = r.render(_stars(cam, xy, [4.0, 4.5, 5.0]), rng=rng)
    d = detect(res.image, gain_e_per_adu=r.sensor.gain_e_per_adu)
    for p in xy:
        assert np.min(np.hypot(*(d.xy - p).T)) < 0.3


def test_stray_light_follows_the_sun_and_is_reused_only_while_it_stays_put():
    from scipy.spatial.transform import Rotation

    r = _renderer(**QUIET)
    cam, st = r.camera, _stars(r.camera, [[500, 500]], [20.0])

    def mean_level(angle_deg: float) -> float:
        bodies = bright_body_check(Rotation.identity(), cam, _env_at(angle_deg), Exclusion(sun_rad=np.deg2rad(30)))
        return float(r.render(st, rng=np.random.default_rng(0), bodies=bodies).image.mean())

    far, near, far_again = mean_level(80.0), mean_level(45.0), mean_level(80.0)
    assert near > far + 5.0            # the glare map was rebuilt when the Sun moved 35 deg closer
    assert far_again == pytest.approx(far, abs=0.5)
    tiny = mean_level(80.0 + np.degrees(1e-4))   # within the reuse tolerance: the same maps
    assert r.background.lit_cache is not None and tiny == pytest.approx(far, abs=0.5)


def test_lit_noise_maps_match_the_float64_formula():
    """mean = (light prnu t + dark + hot + sky, clipped at the full well + dsnu) / g + bias,
    sigma = sqrt(read^2 + electrons) / g, sat = bias + full well / g, in float64."""
    r = _renderer()
    s = r.sensor
    t = 0.1
    light = np.random.default_rng(3).uniform(0.0, 2e5, (r.camera.height, r.camera.width)).astype(np.float32)
    mean, sigma, sat = r.detector.lit_noise_maps(t, light)
    e = np.minimum(light.astype(float) * r.prnu_map * t + r.background_e(t, 0.0).astype(float), s.full_well_e)
    want_mean = (e + r.dsnu_map) / s.gain_e_per_adu + s.bias_adu
    np.testing.assert_allclose(mean, want_mean, rtol=2e-6, atol=1e-3)
    np.testing.assert_allclose(sigma, np.sqrt(s.read_noise_e**2 + e) / s.gain_e_per_adu, rtol=2e-6)
    assert sat == pytest.approx(s.bias_adu + s.full_well_e / s.gain_e_per_adu, rel=1e-7)
    assert np.any(e >= s.full_well_e)  # the clip was exercised


def test_digitise_rounds_to_the_nearest_code_and_clamps_like_the_adc():
    from emulator.sensor.render_kernels import digitise

    rng = np.random.default_rng(4)
    frame = rng.uniform(-50.0, 4200.0, (37, 53)).astype(np.float32)
    frame[0, :6] = [0.5, 1.5, 2.5, -0.4, 4094.6, 4095.5]  # ties go to the even code
    got = digitise(frame, 4095)
    assert got.dtype == np.uint16 and got.shape == frame.shape
    np.testing.assert_array_equal(got, np.clip(np.rint(frame.astype(float)), 0, 4095).astype(np.uint16))
    assert list(got[0, :6]) == [0, 2, 2, 0, 4095, 4095]


@pytest.mark.parametrize("centre_px, radius_deg", [
    ((700.0, 300.0), 1.0),      # a Moon-sized disc inside the field
    ((1030.0, 500.0), 0.5),     # its centre just off the right edge: a sliver on the detector
    ((512.0, 512.0), 20.0),     # covering the whole detector
    ((-400.0, 300.0), 1.0),     # entirely off the detector
])
def test_disc_patch_equals_the_full_frame_mask_and_blur(centre_px, radius_deg):
    """Every pixel whose direction is within the disc (float64 test) is in the patch, the patch's
    mask equals that test but for pixels on the limb to float32 rounding, and the blur equals
    the full-frame blur of the same mask."""
    import cv2

    from emulator.sensor.sky import BodyView

    r = _renderer()
    cam, s = r.camera, r.sensor
    x, y = centre_px
    u = np.array([(x - cam.cx) / cam.focal_length_px, (y - cam.cy) / cam.focal_length_px, 1.0])
    v = u / np.linalg.norm(u)
    view = BodyView(v, np.deg2rad(radius_deg), 0.0, 0.0, False, True)
    yy, xx = np.mgrid[0:cam.height, 0:cam.width]
    dot = (cam.unproject(np.stack([xx.ravel(), yy.ravel()], 1)) @ v).reshape(cam.height, cam.width)
    full = dot >= np.cos(view.radius_rad)
    on_limb = np.abs(dot - np.cos(view.radius_rad)) < 1e-6
    patch = r.stray_light.disc_patch(view)
    assert (patch is None) == (not full.any())
    if patch is None:
        return
    (y0, y1, x0, x1), disc = patch
    assert (y1 - y0) * (x1 - x0) < cam.width * cam.height or radius_deg > 10
    outside = full.copy()
    outside[y0:y1, x0:x1] = False
    assert not outside.any()
    mask = np.zeros_like(full)
    dirs = r.stray_light.pixel_dirs().reshape(cam.height, cam.width, 3)
    mask[y0:y1, x0:x1] = dirs[y0:y1, x0:x1] @ v.astype(np.float32) >= np.cos(view.radius_rad)
    assert not np.any((mask != full) & ~on_limb)
    got = np.zeros(full.shape, np.float32)
    got[y0:y1, x0:x1] = disc
    np.testing.assert_allclose(got, cv2.GaussianBlur(mask.astype(np.float32), (0, 0), s.psf_sigma_px), atol=1e-6)


def test_compiled_star_stamps_average_to_the_smeared_pixel_psf_and_clip_at_the_full_well():
    """add_stars against the independent pixel_psf: the mean of many seeded draws is
    electrons x prnu x the sub-position-averaged PSF in every pixel; the same seed gives the
    same frame; overlapping windows add; nothing exceeds the full well."""
    from emulator.sensor.render_kernels import add_stars

    h, w, n = 40, 50, 400
    prnu = np.random.default_rng(5).uniform(0.8, 1.2, (h, w)).astype(np.float32)
    x0 = np.array([[20.3, 21.1, 21.9], [24.0, 24.2, 24.4]])  # two smeared stars, overlapping windows
    y0 = np.array([[15.6, 15.9, 16.2], [17.1, 17.1, 17.1]])
    e = np.array([3000.0, 1500.0])
    x_lo, y_lo, wx, wy = np.array([12, 16]), np.array([8, 9]), 18, 16
    total = np.zeros((h, w))
    for seed in range(n):
        frame = np.zeros((h, w), np.float32)
        add_stars(frame, prnu, x0, y0, 1.1, 0.9, x_lo, y_lo, wx, wy, e, 2.0, 1e9, seed)
        total += frame
    mean_e = total / n * 2.0  # ADU back to electrons (gain 2)
    want = np.zeros((h, w))
    for s in range(2):
        want[y_lo[s]:y_lo[s] + wy, x_lo[s]:x_lo[s] + wx] += e[s] * pixel_psf(
            x0[s], y0[s], 1.1, 0.9, x_lo[s], y_lo[s], wx, wy) * prnu[y_lo[s]:y_lo[s] + wy, x_lo[s]:x_lo[s] + wx]
    # per pixel within 5.5 sigma of the mean of n Poisson draws (in electrons), the total within 0.2 %
    assert np.max(np.abs(mean_e - want) / np.sqrt(want / n + 1e-6)) < 5.5
    assert abs(mean_e.sum() / want.sum() - 1.0) < 0.002
    a, b = np.zeros((h, w), np.float32), np.zeros((h, w), np.float32)
    add_stars(a, prnu, x0, y0, 1.1, 0.9, x_lo, y_lo, wx, wy, e, 2.0, 1e9, 7)
    add_stars(b, prnu, x0, y0, 1.1, 0.9, x_lo, y_lo, wx, wy, e, 2.0, 1e9, 7)
    assert np.array_equal(a, b)
    c = np.full((h, w), 100.0, np.float32)
    add_stars(c, prnu, x0, y0, 1.1, 0.9, x_lo, y_lo, wx, wy, e * 100, 2.0, 4000.0, 7)
    assert c.max() == np.float32(4000.0) and c[0, 0] == np.float32(100.0)  # clipped inside, untouched outside
