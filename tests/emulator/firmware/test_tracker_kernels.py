"""The tracker's compiled per-frame passes against independent truth: the de-aberrated attitude
(photon momentum boosted into the observer's frame), the rate of a uniform rotation, the zero
point and the predicted pixels (hand-computed pinhole)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from emulator.firmware.tracker_kernels import accept_attitude, quaternion_from_matrix_nb, rate_fit, rotvec_matrix_nb

F, CX, CY = 2000.0, 511.5, 511.5


def _apparent(u: np.ndarray, beta: np.ndarray) -> np.ndarray:
    """Direction of a star at ``u`` seen by an observer moving at ``beta`` (v / c): the photon's
    4-momentum (1, -u) boosted along beta, its direction reversed."""
    b = float(np.linalg.norm(beta))
    n = beta / b
    g = 1.0 / math.sqrt(1.0 - b * b)
    out = []
    for ui in u:
        p = -ui
        p_par = float(p @ n)
        p_new = g * (p_par - b) * n + (p - p_par * n)
        out.append(-p_new / np.linalg.norm(p_new))
    return np.array(out)


def _stars(att: Rotation, n: int, rng) -> np.ndarray:
    """n ICRF unit vectors within ~5 deg of the boresight of ``att`` (sensor_from_icrf)."""
    v = np.column_stack([rng.uniform(-0.08, 0.08, (n, 2)), np.ones(n)])
    v /= np.linalg.norm(v, axis=1)[:, None]
    return att.inv().apply(v)


def test_the_deaberrated_attitude_is_the_true_one():
    rng = np.random.default_rng(3)
    att = Rotation.from_rotvec([0.3, -1.1, 2.0])
    unit = _stars(att, 12, rng)
    beta = np.array([2e-4, -5e-4, 7e-4])  # 270 km/s: ~3 arcmin of aberration, far above the tolerance
    seen = att.apply(_apparent(unit, beta))
    xy = np.column_stack([CX + F * seen[:, 0] / seen[:, 2], CY + F * seen[:, 1] / seen[:, 2]])
    flux = np.full(12, 1000.0)
    m, q, rate, zp, pred = accept_attitude(xy, unit, np.full(12, 5.0), flux, beta, np.eye(3), F, CX, CY,
                                           np.zeros(0), np.zeros((0, 3, 3)), 0.0, 16)
    err = Rotation.from_matrix(m) * att.inv()
    assert err.magnitude() < 1e-10
    assert np.allclose(q, att.as_quat() * np.sign(att.as_quat()[3]), atol=1e-10) and q[3] >= 0
    assert np.array_equal(rate, np.zeros(3))  # one attitude: no rate
    assert zp == pytest.approx(5.0 + 2.5 * 3.0)  # mag + 2.5 log10(1000)
    # predicted = the catalogue (not aberrated) directions through the solved attitude, pinhole
    v = att.apply(unit)
    assert np.allclose(pred, np.column_stack([CX + F * v[:, 0] / v[:, 2], CY + F * v[:, 1] / v[:, 2]]), atol=1e-6)
    # without the correction (no beta) the identifier's attitude is the answer
    m0, *_ = accept_attitude(xy, unit, np.full(12, 5.0), flux, np.zeros(0), att.as_matrix(), F, CX, CY,
                             np.zeros(0), np.zeros((0, 3, 3)), 0.0, 16)
    assert np.array_equal(m0, att.as_matrix())  # the identifier's attitude kept as given


def test_the_zero_point_is_the_median_over_positive_fluxes():
    att = Rotation.identity()
    unit = _stars(att, 4, np.random.default_rng(1))
    v = att.apply(unit)
    xy = np.column_stack([CX + F * v[:, 0] / v[:, 2], CY + F * v[:, 1] / v[:, 2]])
    mag = np.array([4.0, 5.0, 6.0, 3.0])
    flux = np.array([100.0, 1000.0, -5.0, 10.0])  # the negative one is left out
    *_, zp, _ = accept_attitude(xy, unit, mag, flux, np.zeros(0), np.eye(3), F, CX, CY, np.zeros(0),
                                np.zeros((0, 3, 3)), 0.0, 2)
    assert zp == pytest.approx(9.0)  # median of 4 + 5, 5 + 7.5, 3 + 2.5 = (9, 12.5, 5.5)
    *_, zp, pred = accept_attitude(xy, unit, mag, np.full(4, -1.0), np.zeros(0), np.eye(3), F, CX, CY,
                                   np.zeros(0), np.zeros((0, 3, 3)), 0.0, 2)
    assert math.isnan(zp) and pred.shape == (2, 2)


@pytest.mark.parametrize("n", [2, 3, 5])
def test_the_rate_of_a_uniform_rotation(n):
    w = np.array([0.01, -0.02, 0.015])  # rad/s, sensor frame
    a0 = Rotation.from_rotvec([0.4, 0.1, -0.7]).as_matrix()
    t = np.arange(n) * 0.1 - 0.1 * (n - 1)
    # sensor_from_icrf(t) = exp(-[w] t) sensor_from_icrf(0)
    ms = np.array([Rotation.from_rotvec(-w * ti).as_matrix() @ a0 for ti in t])
    assert np.allclose(rate_fit(t, ms), w, atol=1e-12)
    assert np.array_equal(rate_fit(t[:1], ms[:1]), np.zeros(3))
    assert np.array_equal(rate_fit(np.zeros(n), ms), np.zeros(3))  # no spread in time


def test_rodrigues_and_shepperd_agree_with_scipy():
    for rv in ([0.0, 0.0, 0.0], [1e-6, -2e-6, 3e-6], [0.5, -1.0, 2.0], [math.pi - 1e-3, 0.0, 0.0]):
        assert np.allclose(rotvec_matrix_nb(*rv), Rotation.from_rotvec(rv).as_matrix(), atol=1e-14)
    for r in Rotation.random(50, random_state=2):
        q = quaternion_from_matrix_nb(r.as_matrix())
        ref = r.as_quat() * (1 if r.as_quat()[3] >= 0 else -1)
        assert np.allclose(q, ref, atol=1e-14) and q[3] >= 0


def test_a_camera_with_distortion_tracks_through_the_numpy_path():
    import dataclasses

    import catalog
    from emulator.firmware.starid import make_scene
    from emulator.firmware.tracker import Tracker
    from emulator.sensor.camera import Camera

    cam = dataclasses.replace(Camera.preset("paper"), k1=-0.05, p1=1e-3)  # ~4 px at the corners
    cat = catalog.load(mag_limit=6.0, epoch=2026.0)
    tracker = Tracker(cat, cam)
    scene = make_scene(cat, cam, np.random.default_rng(8), noise_px=0.0, n_false=0, n_missing=0)
    truth = scene.sensor_from_icrf
    nudged = Rotation.from_rotvec([2e-5, -1e-5, 3e-5]) * truth  # ~8 arcsec off, as a propagated prior is
    sol = tracker._tracking.identify(scene.xy, scene.brightness, prior=nudged.as_matrix())
    assert sol is not None and len(sol.matches) == len(scene.xy)
    out = tracker._accept(sol, "tracking", 0, np.asarray(scene.xy, float), np.asarray(scene.brightness, float),
                          len(scene.xy), ())
    err = Rotation.from_quat(out.quaternion_xyzw) * truth.inv()
    assert err.magnitude() < 2e-9  # noiseless centroids: one Gauss-Newton step leaves ~|step|^2 / 2 = 7e-10 rad
    assert np.abs(np.array(out.matched)[:, 3:]).max() < 1e-5  # predicted pixels: the distorted projection


def test_polar_rotation_is_the_wahba_rotation_and_leaves_reflections_and_degenerate_fields_to_lapack():
    """The Jacobi polar factor of the attitude profile matrix recovers the true attitude of a
    noise-free star field (2-20 deg across, 4-16 stars) to ~1e-13 rad, and reports False for a
    reflection or a rank-deficient matrix (wahba_nb then takes LAPACK's SVD, as before)."""
    from emulator.firmware.tracker_kernels import polar_rotation, wahba_nb

    rng = np.random.default_rng(12)
    for _ in range(200):
        k = int(rng.integers(4, 17))
        fov = np.radians(rng.uniform(2, 20))
        b = np.column_stack([rng.uniform(-fov, fov, k), rng.uniform(-fov, fov, k), np.ones(k)])
        b /= np.linalg.norm(b, axis=1)[:, None]
        truth = Rotation.random(random_state=int(rng.integers(1 << 30))).as_matrix()  # sensor_from_icrf
        r = b @ truth  # the ICRF directions
        ok, m = polar_rotation(b.T @ r)
        assert ok
        d = m @ truth.T
        assert 0.5 * np.linalg.norm([d[2, 1] - d[1, 2], d[0, 2] - d[2, 0], d[1, 0] - d[0, 1]]) < 1e-12
        np.testing.assert_allclose(wahba_nb(b, r), truth, atol=1e-12)
    flip = np.diag([1.0, 1.0, -1.0])
    assert not polar_rotation(flip @ np.diag([3.0, 2.0, 1.0]))[0]  # det < 0: a reflection
    assert not polar_rotation(np.outer([0.0, 0.0, 1.0], [0.6, 0.0, 0.8]))[0]  # one star: rank 1
    m = wahba_nb(np.array([[0.0, 0.0, 1.0]]), np.array([[0.6, 0.0, 0.8]]))  # LAPACK's: a rotation taking r to b
    np.testing.assert_allclose(m @ [0.6, 0.0, 0.8], [0.0, 0.0, 1.0], atol=1e-15)
    assert np.linalg.det(m) == pytest.approx(1.0)
