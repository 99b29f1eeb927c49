"""The compiled per-frame geometry (``camera_kernels``, ``render_kernels.pinhole_tracks``): hand
values and analytic tracks, and the same bits as the NumPy/scipy formulas they replaced
(written out here from their definitions: the renderer's images and truth must not move by a bit)."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from emulator.sensor.camera import Camera
from emulator.sensor.camera_kernels import aberrate_rows, in_bounds, pinhole_project
from emulator.sensor.render_kernels import pinhole_tracks
from emulator.sensor.sky import SPEED_OF_LIGHT_M_S, aberrate

F, CX, CY = 2000.0, 511.5, 511.5


def _units(rng: np.random.Generator, n: int) -> np.ndarray:
    u = rng.normal(size=(n, 3))
    u[:, 2] = np.abs(u[:, 2]) * 4.0
    u[: n // 5, 2] *= -1.0  # some behind the camera
    return u / np.linalg.norm(u, axis=1, keepdims=True)


def test_pinhole_project_by_hand_and_nan_behind():
    v = np.array([[0.01, -0.02, 1.0], [0.0, 0.0, 2.0], [0.3, 0.1, 0.0], [0.1, 0.1, -1.0]])
    xy = pinhole_project(v, F, CX, CY)
    np.testing.assert_array_equal(xy[0], [511.5 + 20.0, 511.5 - 40.0])
    np.testing.assert_array_equal(xy[1], [511.5, 511.5])
    assert np.isnan(xy[2:]).all()


def test_pinhole_project_has_the_numpy_formulas_bits():
    rng = np.random.default_rng(1)
    v = _units(rng, 500)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(v[:, 2] > 0, v[:, 2], np.nan)
        ref = np.stack([CX + F * (v[:, 0] / z), CY + F * (v[:, 1] / z)], axis=1)
    np.testing.assert_array_equal(pinhole_project(v, F, CX, CY), ref)  # NaN where NaN
    cam = Camera.preset("paper")
    np.testing.assert_array_equal(cam.project(v), pinhole_project(v, cam.focal_length_px, cam.cx, cam.cy))


def test_in_bounds_edges_nan_and_inf():
    xy = np.array([[-0.5, 0.0], [-0.5000001, 0.0], [9.5, 9.5], [9.5, 9.50001], [np.nan, 1.0], [1.0, np.inf]])
    np.testing.assert_array_equal(in_bounds(xy, -0.5, 9.5, -0.5, 9.5), [True, False, True, False, False, False])


def test_pinhole_tracks_follow_an_analytic_turn():
    """A star on the boresight, the sensor turning at w about +x: the star's direction in the
    sensor frame turns by -w t, to (0, sin(w t), cos(w t)): y = cy + f tan(w t), x = cx."""
    w = 0.05
    t = np.linspace(-0.025, 0.025, 7)
    xs, ys = pinhole_tracks(np.array([[0.0, 0.0, 1.0]]), np.array([w, 0.0, 0.0]), t, F, CX, CY)
    np.testing.assert_allclose(xs[:, 0], CX, atol=1e-12)
    np.testing.assert_allclose(ys[:, 0], CY + F * np.tan(w * t), rtol=0, atol=1e-9)
    # about the boresight (roll): a star 100 px right of centre turns on a circle, by -w t
    a = 100.0 / F
    xs, ys = pinhole_tracks(np.array([[a, 0.0, 1.0]]) / np.hypot(a, 1.0), np.array([0.0, 0.0, w]), t, F, CX, CY)
    np.testing.assert_allclose(xs[:, 0] - CX, 100.0 * np.cos(w * t), atol=1e-9)
    np.testing.assert_allclose(ys[:, 0] - CY, -100.0 * np.sin(w * t), atol=1e-9)


def test_pinhole_tracks_have_scipys_bits():
    rng = np.random.default_rng(2)
    for scale in (1e-5, 1e-3, 0.05, 2.0):  # both sides of scipy's small-angle branch (1e-3 rad)
        v = _units(rng, 40)
        rate = rng.normal(size=3) * scale / 0.05
        t = (np.arange(9) + 0.5) / 9 * 0.05 - 0.025
        rot = Rotation.from_rotvec(-np.outer(t, rate)).as_matrix()
        vk = np.einsum("kij,nj->kni", rot, v).reshape(-1, 3)
        with np.errstate(divide="ignore", invalid="ignore"):
            z = np.where(vk[:, 2] > 0, vk[:, 2], np.nan)
            ref_x = (CX + F * (vk[:, 0] / z)).reshape(len(t), len(v))
            ref_y = (CY + F * (vk[:, 1] / z)).reshape(len(t), len(v))
        xs, ys = pinhole_tracks(v, rate, t, F, CX, CY)
        np.testing.assert_array_equal(xs, ref_x)
        np.testing.assert_array_equal(ys, ref_y)


def test_aberrate_rows_has_the_formulas_bits():
    rng = np.random.default_rng(3)
    u = rng.normal(size=(300, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    vel = np.array([29_000.0, -7_500.0, 3_000.0])
    beta = vel / SPEED_OF_LIGHT_M_S
    gamma = 1.0 / np.sqrt(1.0 - float(beta @ beta))
    ub = u @ beta
    ref = (u / gamma + beta + (gamma / (1.0 + gamma)) * ub[:, None] * beta) / (1.0 + ub)[:, None]
    ref = ref / np.linalg.norm(ref, axis=1, keepdims=True)
    np.testing.assert_array_equal(aberrate_rows(u, beta, float(gamma), ub), ref)
    np.testing.assert_array_equal(aberrate(u, vel), ref)
