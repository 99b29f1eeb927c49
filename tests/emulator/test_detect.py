"""Detection: systematic error, Cramér–Rao efficiency, rejection, streaks, real night-sky frames."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from emulator.detect import detect
from emulator.render import pixel_psf

ROOT = Path(__file__).resolve().parents[2]
SHARED_SKY = ROOT.parent / "shared" / "data" / "real-sky"
LOCAL_SKY = ROOT / "tests" / "data" / "real-sky"


def _star_image(n, stars, sigma, bg=100.0):
    img = np.full((n, n), bg)
    for x, y, flux in stars:
        img += flux * pixel_psf(np.array([x]), np.array([y]), sigma, sigma, 0, 0, n, n)
    return img


@pytest.mark.parametrize("sigma", [0.7, 1.0, 1.5])
def test_noise_free_systematic_error_below_0_01_px(sigma):
    worst = 0.0
    for fx in np.linspace(0.0, 0.9, 4):
        for fy in np.linspace(0.05, 0.95, 4):
            x, y = 20.0 + fx, 21.0 + fy
            d = detect(_star_image(48, [(x, y, 5000.0)], sigma).astype(np.float32))
            assert len(d) == 1
            worst = max(worst, float(np.hypot(d.xy[0, 0] - x, d.xy[0, 1] - y)))
            assert d.sigma_px[0] == pytest.approx(sigma, abs=1e-3)
    assert worst < 0.01


def _crb_x(x0, y0, n_e, sigma, read, n):
    """Cramér–Rao bound on x for (x, y, flux, background, sigma) unknown; shot + read noise."""
    def mu(p):
        return p[2] * pixel_psf(np.array([p[0]]), np.array([p[1]]), p[4], p[4], 0, 0, n, n) + p[3]
    p = np.array([x0, y0, n_e, 0.0, sigma])
    var = (mu(p) + read ** 2).ravel()
    jac = []
    for i in range(5):
        dp = np.zeros(5)
        dp[i] = 1e-4 * max(1.0, abs(p[i]))
        jac.append(((mu(p + dp) - mu(p - dp)) / (2 * dp[i])).ravel())
    jac = np.array(jac)
    return float(np.sqrt(np.linalg.inv((jac / var) @ jac.T)[0, 0]))


@pytest.mark.parametrize("snr, sigma", [(10.0, 1.0), (100.0, 1.0), (50.0, 1.5), (20.0, 0.7)])
def test_centroid_rms_within_1_2_of_cramer_rao(snr, sigma):
    read, n = 10.0, 24
    n_e = (snr ** 2 + np.sqrt(snr ** 4 + 4 * snr ** 2 * 4 * np.pi * sigma ** 2 * read ** 2)) / 2
    rng = np.random.default_rng(7)
    err, crb = [], []
    for _ in range(200):
        x0, y0 = rng.uniform(11, 13, 2)
        lam = n_e * pixel_psf(np.array([x0]), np.array([y0]), sigma, sigma, 0, 0, n, n)
        img = (rng.poisson(lam) + rng.normal(0, read, (n, n)) + 100.0).astype(np.float32)
        d = detect(img)
        if len(d):
            err.append(d.xy[0, 0] - x0)
            crb.append(_crb_x(x0, y0, n_e, sigma, read, n))
    assert len(err) >= 190
    ratio = np.sqrt(np.mean(np.square(err))) / np.sqrt(np.mean(np.square(crb)))
    assert 0.8 < ratio < 1.2


def test_brightest_first_and_max_stars():
    stars = [(20.3, 20.1, 2000.0), (60.2, 30.7, 8000.0), (40.8, 70.4, 4000.0)]
    rng = np.random.default_rng(1)
    img = (_star_image(96, stars, 1.0) + rng.normal(0, 3, (96, 96))).astype(np.float32)
    d = detect(img)
    assert np.allclose(d.xy[:, 0], [60.2, 40.8, 20.3], atol=0.1)
    assert np.all(np.diff(d.flux) < 0)
    assert detect(img, max_stars=2).xy.shape == (2, 2)
    assert d.noise == pytest.approx(3.0, rel=0.1)


def test_rejected_bright_candidates_do_not_crowd_out_stars():
    """Candidates are fitted brightest first in batches; when fit rejections (here bright two-pixel
    hits, too narrow for a PSF) leave a batch short of max_stars, the next batch is fitted."""
    rng = np.random.default_rng(5)
    stars = [(30.0 + 40 * k + 0.3, 200.4 - 7 * k, 3000.0 + 100 * k) for k in range(5)]
    img = _star_image(256, stars, 1.0) + rng.normal(0, 3, (256, 256))
    for k in range(15):  # 15 bright double-pixel hits: peak holds half the 3x3 flux, fit sigma < 0.35
        y, x = 20 + 15 * (k % 3), 20 + 45 * (k // 3)
        img[y, x] += 20000.0
        img[y, x + 1] += 20000.0
    d = detect(img.astype(np.float32), max_stars=5)
    assert len(d) == 5
    truth = np.array([s[:2] for s in stars])
    assert np.all(np.min(np.hypot(*(d.xy[:, None, :] - truth[None]).transpose(2, 0, 1)), axis=1) < 0.05)
    assert d.n_rejected >= 15


def test_hot_pixels_and_cosmic_ray_hits_are_rejected():
    rng = np.random.default_rng(2)
    img = _star_image(128, [(64.4, 64.6, 5000.0)], 1.0) + rng.normal(0, 3, (128, 128))
    img[20, 30] += 3000.0  # hot pixel
    img[100, 15] += 1500.0  # cosmic ray: two pixels
    img[100, 16] += 400.0
    d = detect(img.astype(np.float32))
    assert len(d) == 1 and np.hypot(*(d.xy[0] - [64.4, 64.6])) < 0.05
    assert d.n_rejected >= 2


def test_background_gradient_gives_no_false_stars():
    rng = np.random.default_rng(3)
    yy, xx = np.mgrid[0:512, 0:512]
    img = 100.0 + 0.5 * xx + _star_image(512, [(300.5, 200.2, 3000.0)], 1.0, bg=0.0) + rng.normal(0, 3, (512, 512))
    d = detect(img.astype(np.float32))
    assert len(d) == 1 and np.hypot(*(d.xy[0] - [300.5, 200.2])) < 0.1


def test_saturated_pixels_are_left_out_of_the_fit():
    img = _star_image(64, [(30.3, 31.6, 200_000.0)], 1.2)
    clipped = np.minimum(img, 4095.0).astype(np.uint16)
    d = detect(clipped)
    assert d.saturated[0]
    assert np.hypot(*(d.xy[0] - [30.3, 31.6])) < 0.05


@pytest.mark.parametrize("image, word", [
    (np.zeros((64, 64), bool), "dtype"), (np.zeros((64, 64), np.int64), "dtype"),
    (np.zeros((64, 64, 3), np.uint16), "2-D"), (np.full((64, 64), np.nan, np.float32), "finite"),
    ([[1, 2], [3, 4]], "numpy array"),
])
def test_bad_image_raises(image, word):
    with pytest.raises(ValueError, match=word):
        detect(image)


@pytest.mark.parametrize("kw, word", [(dict(threshold_sigma=0.0), "threshold_sigma"),
                                      (dict(bin_factor=3), "bin_factor"), (dict(psf_sigma_px=0.1), "psf_sigma_px")])
def test_bad_options_raise(kw, word):
    with pytest.raises(ValueError, match=word):
        detect(np.zeros((64, 64), np.uint16), **kw)


def _real_frames():
    folder = SHARED_SKY if SHARED_SKY.is_dir() else LOCAL_SKY
    return sorted(folder.glob("*.tiff"))


@pytest.mark.parametrize("path", _real_frames(), ids=lambda p: p.name[18:36])
def test_real_night_sky_frames(path):
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert img.dtype == np.uint16 and img.shape == (768, 1024)
    d = detect(img)
    assert 30 <= len(d) <= 100
    top = slice(0, 10)
    assert not d.streak[top].any()
    # the brightest detections are point-like: fitted sigma of a sharp real PSF, not a hot pixel
    assert np.all((d.sigma_px[top] > 0.35) & (d.sigma_px[top] < 3.0))
    assert np.median(d.sigma_px[top]) < 1.2
    assert np.all(d.snr[:5] > 20)


def test_steep_glare_gradient_at_the_edge_gives_no_band_of_false_detections():
    # Glare from a bright body just outside the field falls off like angle^-3: hundreds of ADU at
    # one edge, ~100 ADU less at the other. A background read as flat tiles clamped at the edge
    # turned this into a band of spurious "stars" along the bright edge.
    rng = np.random.default_rng(7)
    h = w = 1024
    x = np.arange(w, dtype=float)
    glare = 120.0 * (300.0 / (x + 300.0)) ** 3
    image = 100.0 + glare[None, :] + rng.normal(0.0, 4.4, (h, w))
    yy, xx = np.mgrid[0:h, 0:w]
    truth = rng.uniform(20, 1000, (10, 2))
    for cx, cy in truth:
        sl = (slice(int(cy) - 6, int(cy) + 7), slice(int(cx) - 6, int(cx) + 7))
        image[sl] += 3000.0 / (2 * np.pi) * np.exp(-((xx[sl] - cx) ** 2 + (yy[sl] - cy) ** 2) / 2.0)
    det = detect(np.clip(image, 0, 65535).astype(np.uint16))
    d = np.linalg.norm(det.xy[:, None, :] - truth[None, :, :], axis=2)
    assert np.all(d.min(axis=0) < 0.5)            # every star found, to sub-pixel
    assert np.count_nonzero(d.min(axis=1) > 2.0) <= 2   # and (almost) nothing else


def test_no_two_detections_share_a_position():
    rng = np.random.default_rng(3)
    image = rng.normal(100.0, 4.0, (256, 256))
    yy, xx = np.mgrid[0:256, 0:256]
    for cx, cy, f in ((60.3, 70.7, 5e4), (61.9, 71.2, 3e3), (180.0, 40.0, 2e4)):
        image += f / (2 * np.pi * 1.2**2) * np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / (2 * 1.2**2))
    det = detect(np.clip(image, 0, 65535).astype(np.uint16))
    d = np.linalg.norm(det.xy[:, None, :] - det.xy[None, :, :], axis=2) + np.eye(len(det.xy)) * 99
    assert d.min() >= 1.0
