"""Detection: systematic error, Cramér–Rao efficiency, rejection, streaks, real night-sky frames."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from emulator.firmware.detect import detect
from emulator.sensor.render import pixel_psf

ROOT = Path(__file__).resolve().parents[3]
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


# --- internals of the fast paths, each against an independent (slower) reference ----------------

from emulator.firmware import background as _bg  # noqa: E402
from emulator.firmware import detect as _det  # noqa: E402
from emulator.firmware import psf_fit as _fit  # noqa: E402


@pytest.mark.parametrize("shape, b", [((1024, 1024), 2), ((768, 1024), 2), ((1023, 1001), 2), ((512, 1093), 4),
                                      ((100, 130), 1), ((40, 64), 2), ((256, 256), 4)])
def test_tile_map_matches_the_stencil_at_every_bin_centre(shape, b):
    rng = np.random.default_rng(11)
    h, w = shape
    x = np.arange(w)
    img = 100.0 + 80.0 * (300.0 / (x + 300.0)) ** 3 + rng.normal(0, 4, (h, w))  # glare: curved at the edge
    tiles, _, _ = _bg.estimate_background(img.astype(np.float32))
    hb, wb = h // b, w // b
    ref = _bg._interp_tiles(tiles, shape, (np.arange(wb) * b + (b - 1) / 2.0)[None, :],
                             (np.arange(hb) * b + (b - 1) / 2.0)[:, None])
    out = _bg.tile_map(tiles, shape, b, (hb, wb))
    assert out.dtype == np.float32 and out.flags.c_contiguous
    np.testing.assert_allclose(out, ref, rtol=3e-7, atol=0)


def test_background_reads_match_the_stencil():
    rng = np.random.default_rng(12)
    h, w = 768, 1024
    img = (100.0 + 0.05 * np.arange(w)[None, :] + 0.0001 * np.arange(h)[:, None] ** 2
           + rng.normal(0, 3, (h, w))).astype(np.float32)
    tiles, med, noise = _bg.estimate_background(img)
    stats = np.array([[3, 4, 2, 2, 4]], np.int32)
    cand = _det._Candidates(img, tiles, med, noise, stats, np.array([[4.0, 5.0]]), np.array([1]), 2, 6.0,
                            np.zeros((h // 2, w // 2), np.uint16), 3.0)
    for xa, ya, xb, yb in ((0, 0, 17, 9), (1000, 700, 1024, 768), (300, 200, 341, 230)):
        ref = _bg._interp_tiles(tiles, (h, w), np.arange(xa, xb)[None, :], np.arange(ya, yb)[:, None])
        np.testing.assert_allclose(cand.bg_window(0, xa, ya, xb, yb), ref, rtol=1e-12)
    px, py = rng.integers(0, w, 50), rng.integers(0, h, 50)
    np.testing.assert_allclose(cand.bg_at(None, px, py), _bg._interp_tiles(tiles, (h, w), px, py), rtol=1e-12)


def _same_labelling(mine, theirs, my_stats, their_stats, my_cents, their_cents, first=0):
    """Two labellings of one mask equal up to the numbering (OpenCV's block scan numbers in its
    own order; ours is raster order of each component's first pixel), with equal statistics."""
    on = theirs > 0
    assert np.array_equal(mine > 0, on)
    pairs = np.unique(np.stack([mine[on] - first, theirs[on]], axis=1), axis=0)
    assert len(np.unique(pairs[:, 0])) == len(np.unique(pairs[:, 1])) == len(pairs)  # one to one
    to_theirs = dict(pairs.tolist())
    order = np.array([to_theirs[k] for k in range(1, len(pairs) + 1)]) - 1
    assert np.array_equal(my_stats, their_stats[order])
    np.testing.assert_allclose(my_cents, their_cents[order], rtol=0, atol=1e-12)


def test_component_statistics_match_opencv():
    """The compiled labelling (one box: the whole mask) against OpenCV's on random masks."""
    from emulator.firmware.detect_kernels import label_boxes

    rng = np.random.default_rng(13)
    for _ in range(100):
        h, w = rng.integers(1, 90, 2)
        mask = (rng.random((h, w)) < rng.uniform(0.005, 0.7)).astype(np.uint8)
        if not mask.any():
            continue
        n, labels, stats, cents = cv2.connectedComponentsWithStats(mask, connectivity=8, ltype=cv2.CV_32S)
        lab2 = np.full((h, w), -1, np.int32)
        stats2, cents2, box_of = label_boxes(mask, np.array([[0, 0, w, h]], np.int64), lab2)
        _same_labelling(lab2, labels, stats2, stats[1:], cents2, cents[1:])
        assert not box_of.any()


def test_components_stay_inside_their_boxes():
    """Boxes label apart (a component touching two boxes is two), each as OpenCV labels its crop;
    labels outside the boxes are not written."""
    from emulator.firmware.detect_kernels import label_boxes

    rng = np.random.default_rng(14)
    mask = (rng.random((60, 80)) < 0.3).astype(np.uint8)
    boxes = np.array([[0, 0, 20, 30], [20, 0, 45, 30], [50, 40, 80, 60]], np.int64)
    lab = np.full(mask.shape, -1, np.int32)
    stats, cents, box_of = label_boxes(mask, boxes, lab)
    first = 0
    for k, (x0, y0, x1, y1) in enumerate(boxes.tolist()):
        n, labels, st, ce = cv2.connectedComponentsWithStats(mask[y0:y1, x0:x1], connectivity=8, ltype=cv2.CV_32S)
        mine = box_of == k
        assert np.count_nonzero(mine) == n - 1
        st = st[1:].copy()
        st[:, 0] += x0
        st[:, 1] += y0
        _same_labelling(lab[y0:y1, x0:x1], labels, stats[mine], st, cents[mine], ce[1:] + [x0, y0], first)
        first += n - 1
    assert (lab[30:40] == -1).all() and (lab[:30, 45:] == -1).all()


def test_normal_equations_match_pixel_psf_and_its_finite_differences():
    """The compiled likelihood, J^T W J and J^T W r against the independent ``pixel_psf`` model
    and a central-difference Jacobian of it, with shot-plus-read-noise weights."""
    n, noise, gain = 11, 4.0, 2.5
    rng = np.random.default_rng(21)
    bufs = [np.empty(n) for _ in range(6)]

    def model(q):
        return q[2] * pixel_psf(np.array([q[0]]), np.array([q[1]]), q[4], q[4], 0, 0, n, n) + q[3]

    for q in ([4.3, 5.8, 2500.0, 110.0, 0.9], [6.1, 4.4, 800.0, 95.0, 1.7]):
        q = np.array(q)
        win = model(q) + rng.normal(0, noise, (n, n))
        unsat = rng.random((n, n)) > 0.1  # some pixels left out
        hess, grad = np.zeros((5, 5)), np.zeros(5)
        nll = _fit._evaluate(win, unsat, q, noise, gain, hess, grad, *bufs, np.empty((6, n * n)))
        var = (model(q) - q[3]) / gain + noise ** 2
        r = win - model(q)
        np.testing.assert_allclose(nll, np.sum((np.log(var) + r * r / var)[unsat]), rtol=1e-12)
        jac = np.empty((5, n, n))
        for i in range(5):
            dq = np.zeros(5)
            dq[i] = 1e-5 * max(1.0, abs(q[i]))
            jac[i] = (model(q + dq) - model(q - dq)) / (2 * dq[i])
        jw = jac[:, unsat] / var[unsat]
        np.testing.assert_allclose(hess, jw @ jac[:, unsat].T, rtol=1e-6, atol=1e-9 * np.abs(hess).max())
        np.testing.assert_allclose(grad, jw @ r[unsat], rtol=1e-6, atol=1e-6 * np.abs(grad).max())



def _one_pass_sums(win, unsat, q, noise, gain, ex, dxc, dxs, ey, dyc, dys):
    """The likelihood and normal equations as one pass over the pixels in plain Python floats
    (IEEE doubles, each operation rounded as the compiled code's), from the axis profiles."""
    n = win.shape[0]
    f, bg = q[2], q[3]
    fg, noise2 = f / gain, noise * noise
    acc = dict.fromkeys(("h00 h10 h11 h20 h21 h22 h30 h31 h32 h33 h40 h41 h42 h43 h44 g0 g1 g2 g3 g4 "
                         "chi2 logv").split(), 0.0)
    prod = 1.0
    for i in range(n):
        fey, fdyc, fdys = f * ey[i], f * dyc[i], f * dys[i]
        for j in range(n):
            if not unsat[i, j]:
                continue
            psf = float(ey[i]) * float(ex[j])
            var = psf * fg + noise2
            r = float(win[i, j]) - (f * psf + bg)
            w = 1.0 / var
            wr = w * r
            acc["chi2"] += wr * r
            prod *= var
            if not 1e-150 < prod < 1e150:
                acc["logv"] += math.log(prod)
                prod = 1.0
            jac = (float(fey * dxc[j]), float(fdyc * ex[j]), psf, 1.0, float(fdys * ex[j] + fey * dxs[j]))
            for a in range(5):
                acc[f"g{a}"] += wr * jac[a] if a != 3 else wr
                for b in range(a + 1):
                    acc[f"h{a}{b}"] += (w * jac[a]) * jac[b] if b != 3 else w * jac[a]
    nll = (acc["logv"] + math.log(prod)) + acc["chi2"]
    hess = np.array([[acc[f"h{max(a, b)}{min(a, b)}"] for b in range(5)] for a in range(5)])
    return nll, hess, np.array([acc[f"g{a}"] for a in range(5)])


def test_normal_equations_are_the_one_pass_sums_bit_for_bit():
    """The compiled three-pass sums equal the one-pass sums exactly (the same operations on each
    accumulator in the pixels' order), saturated pixels left out, windows of 5-13 px."""
    rng = np.random.default_rng(5)
    for _ in range(40):
        n = int(rng.integers(5, 14))
        q = np.array([rng.uniform(1, n - 2), rng.uniform(1, n - 2), rng.uniform(20, 3e4), rng.uniform(0, 300),
                      rng.uniform(0.4, 2.5)])
        win = q[3] + rng.normal(0, 5, (n, n)) + rng.uniform(0, 3e3, (n, n)) * (rng.random((n, n)) < 0.1)
        unsat = rng.random((n, n)) > 0.1
        bufs = [np.empty(n) for _ in range(6)]
        hess, grad = np.zeros((5, 5)), np.zeros(5)
        nll = _fit._evaluate(win, unsat, q, 4.0, 1.7, hess, grad, *bufs, np.empty((6, n * n)))
        want = _one_pass_sums(win, unsat, q, 4.0, 1.7, *bufs)
        assert nll == want[0]
        np.testing.assert_array_equal(hess, want[1])
        np.testing.assert_array_equal(grad, want[2])

def _group(rng, m, n, sigma=1.0, flux=3000.0):
    """Noisy stars centred near the middle of n x n windows, with start parameters."""
    c = (n - 1) / 2.0 + rng.uniform(-0.4, 0.4, (m, 2))
    win = np.stack([flux * pixel_psf(np.array([x]), np.array([y]), sigma, sigma, 0, 0, n, n) + 100.0
                    + rng.normal(0, 3, (n, n)) for x, y in c])
    p = np.column_stack([np.round(c), np.full(m, flux * 0.7), np.full(m, 100.0), np.full(m, 1.3)])
    return win, p, np.zeros(win.shape, bool), c


@pytest.mark.parametrize("fit_sigma", [True, False])
def test_fit_finds_the_stars_and_each_fit_is_independent_of_the_others(fit_sigma):
    rng = np.random.default_rng(14)
    g_small, g_wide = _group(rng, 12, 9), _group(rng, 2, 21, sigma=1.8)
    together = _fit.gauss_newton([g[:3] for g in (g_small, g_wide)], 3.0, 2.0, fit_sigma, 8)
    for g, p in zip((g_small, g_wide), together, strict=True):
        assert np.abs(p[:, :2] - g[3]).max() < 0.05  # SNR ~ 300: the truth within a few sigma
        if fit_sigma:
            assert np.abs(p[:, 4] - (1.0 if g is g_small else 1.8)).max() < 0.05
        else:
            np.testing.assert_array_equal(p[:, 4], g[1][:, 4])
        for k in range(len(p)):  # alone, in its own group of one
            alone = _fit.gauss_newton([(g[0][k:k + 1], g[1][k:k + 1], g[2][k:k + 1])], 3.0, 2.0, fit_sigma, 8)[0]
            np.testing.assert_array_equal(p[k], alone[0])


def test_a_singular_star_stops_at_its_start_and_no_other_star_notices():
    rng = np.random.default_rng(15)
    win, p0, sat, _ = _group(rng, 3, 9)
    sat = sat.copy()
    sat[1] = True  # every pixel saturated: zero weights, a singular normal matrix
    fitted = _fit.gauss_newton([(win, p0, sat)], 3.0, 2.0, True, 8)[0]
    np.testing.assert_array_equal(fitted[1], p0[1])
    for k in (0, 2):
        np.testing.assert_array_equal(fitted[k], _fit.gauss_newton([(win[k:k + 1], p0[k:k + 1], sat[k:k + 1])],
                                                                   3.0, 2.0, True, 8)[0][0])
        assert not np.array_equal(fitted[k], p0[k])


def test_fit_rejects_mismatched_group_shapes():
    win = np.zeros((2, 9, 9))
    with pytest.raises(ValueError, match="start parameters"):
        _fit.gauss_newton([(win, np.zeros((3, 5)), np.zeros(win.shape, bool))], 3.0, 2.0, True, 8)


def test_saturation_level_found_in_a_box_or_by_the_full_scan():
    img = np.full((64, 64), 100, np.uint16)
    img[10, 10:12] = 4095  # a clipped star: two pixels in its box
    boxes = np.array([[8, 8, 14, 14]])
    assert _det._auto_saturation(img, np.array([4095.0]), boxes) == 4095.0
    img[10, 11] = 100
    img[50, 50] = 4095  # one clipped pixel in the box, the second elsewhere: the full scan finds it
    assert _det._auto_saturation(img, np.array([4095.0]), boxes) == 4095.0
    img[50, 50] = 100
    assert _det._auto_saturation(img, np.array([4095.0]), boxes) == np.inf


def test_work_arrays_reused_across_frames_do_not_leak_between_them():
    rng = np.random.default_rng(16)
    a = (_star_image(256, [(60.3, 80.6, 4000.0)], 1.0) + rng.normal(0, 3, (256, 256))).astype(np.uint16)
    b = (_star_image(256, [(150.7, 40.2, 9000.0), (30.2, 200.9, 2500.0)], 1.3, bg=300.0)
         + rng.normal(0, 5, (256, 256))).astype(np.uint16)
    first = detect(a)
    detect(b)
    again = detect(a)
    np.testing.assert_array_equal(first.xy, again.xy)
    np.testing.assert_array_equal(first.flux, again.flux)


def test_a_strided_view_gives_the_same_detections_as_its_copy():
    """Windows are gathered by flat takes on C-order images and by fancy indexing otherwise."""
    rng = np.random.default_rng(17)
    stars = [(40.3, 50.6, 4000.0), (150.7, 140.2, 9000.0), (90.2, 200.9, 2500.0)]
    big = np.zeros((256, 512), np.uint16)
    big[:, ::2] = (_star_image(256, stars, 1.1) + rng.normal(0, 3, (256, 256))).astype(np.uint16)
    view = big[:, ::2]
    assert not view.flags.c_contiguous
    d_view, d_copy = detect(view), detect(np.ascontiguousarray(view))
    assert len(d_view) == 3
    np.testing.assert_array_equal(d_view.xy, d_copy.xy)
    np.testing.assert_array_equal(d_view.flux, d_copy.flux)


def test_window_background_is_each_windows_median_and_the_pooled_mad():
    """Per window the upper median of its pixels (np.partition's), and the upper median of all
    windows' absolute deviations from their own window's median, on integer and float images."""
    from emulator.firmware.detect_kernels import window_background

    rng = np.random.default_rng(15)
    boxes = np.array([[0, 0, 7, 5], [10, 3, 30, 23], [40, 40, 41, 41], [5, 30, 19, 44]], np.int64)
    for img in (rng.integers(0, 4096, (64, 64)).astype(np.uint16), rng.normal(100, 5, (64, 64)).astype(np.float32),
                np.full((64, 64), 7, np.uint16), rng.integers(-300, 300, (64, 64)).astype(np.int16)):
        med, mad = window_background(img, boxes)
        devs = []
        for k, (x0, y0, x1, y1) in enumerate(boxes.tolist()):
            px = img[y0:y1, x0:x1].astype(np.float32).ravel()
            ref = np.partition(px, px.size // 2)[px.size // 2]
            assert med[k] == ref
            devs.append(np.abs(px - ref))
        dev = np.concatenate(devs)
        assert mad == np.partition(dev, dev.size // 2)[dev.size // 2]
