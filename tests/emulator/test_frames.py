"""Worked examples that pin each convention of emulator/frames.py and the camera."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from emulator import frames
from emulator.sensor.camera import Camera


def test_a_from_b_maps_coordinates_of_b_into_a():
    # The sensor frame is the ICRF turned +90 deg about ICRF z. Then the ICRF x axis has sensor
    # coordinates (0, -1, 0): sensor_from_icrf rotates coordinates by -90 deg about z.
    icrf_from_sensor = Rotation.from_euler("z", 90, degrees=True)
    sensor_from_icrf = icrf_from_sensor.inv()
    np.testing.assert_allclose(sensor_from_icrf.apply([1, 0, 0]), [0, -1, 0], atol=1e-15)
    # Composition reads right to left, like matrices.
    body_from_sensor = Rotation.from_euler("x", 180, degrees=True)
    body_from_icrf = body_from_sensor * sensor_from_icrf
    np.testing.assert_allclose(body_from_icrf.apply([1, 0, 0]), [0, 1, 0], atol=1e-15)


def test_quaternions_are_scalar_last_with_non_negative_w():
    r = Rotation.from_euler("z", 90, degrees=True)
    q = frames.xyzw_from_rotation(r)
    np.testing.assert_allclose(q, [0, 0, np.sqrt(0.5), np.sqrt(0.5)], atol=1e-15)
    # The sign is canonical: -q names the same rotation but is flipped to w >= 0.
    np.testing.assert_allclose(frames.canonical_xyzw(-q), q)
    # Scalar-first at a wire or MuJoCo boundary, and back.
    wxyz = frames.wxyz_from_xyzw(q)
    np.testing.assert_allclose(wxyz, [np.sqrt(0.5), 0, 0, np.sqrt(0.5)])
    np.testing.assert_allclose(frames.xyzw_from_wxyz(wxyz), q)


@pytest.mark.parametrize("bad", [[0, 0, 0, 0], [np.nan, 0, 0, 1], [1, 2, 3]])
def test_bad_quaternions_are_rejected(bad):
    with pytest.raises(ValueError, match="quaternion"):
        frames.canonical_xyzw(np.array(bad, dtype=float))


def test_pixel_convention_column_row_and_centre_of_first_pixel():
    cam = Camera(width=640, height=480, focal_length_px=1000.0)
    # The optical axis is at ((W-1)/2, (H-1)/2): the boresight lands between the middle pixels.
    np.testing.assert_allclose(cam.project(np.array([0.0, 0.0, 1.0])), [[319.5, 239.5]])
    # +X sensor -> increasing column (x); +Y sensor -> increasing row (y).
    xy = cam.project(np.array([[0.01, 0.0, 1.0], [0.0, 0.01, 1.0]]))
    np.testing.assert_allclose(xy, [[329.5, 239.5], [319.5, 249.5]])
    # The centre of pixel (row 0, column 0) is (0, 0); its edges are at -0.5.
    assert frames.pixel_centre(row=0, col=0) == (0.0, 0.0)
    assert cam.in_image(np.array([[-0.5, -0.5]]))[0]
    assert not cam.in_image(np.array([[-0.51, 0.0]]))[0]


def test_time_is_integer_nanoseconds():
    assert frames.nanoseconds(0.1) == 100_000_000
    assert isinstance(frames.nanoseconds(0.1), int)
    assert frames.seconds(1_500_000_000) == 1.5


def test_radec_round_trip_and_small_angles():
    ra, dec = np.deg2rad([10.0, 350.0]), np.deg2rad([-30.0, 80.0])
    v = frames.radec_to_unit(ra, dec)
    ra2, dec2 = frames.unit_to_radec(v)
    np.testing.assert_allclose(ra2, ra, atol=1e-12)
    np.testing.assert_allclose(dec2, dec, atol=1e-12)
    tiny = frames.angle_between(np.array([1.0, 0, 0]), np.array([1.0, 1e-9, 0]))
    assert tiny == pytest.approx(1e-9, rel=1e-6)


def test_compose_and_matrix_of_scalar_last_quaternions_by_hand():
    """90 deg about z maps x to y; composing 90 deg about x after it (a * b: b first) maps x to z:
    hand-derived, independent of scipy."""
    from emulator.frames import compose_xyzw, matrix_from_xyzw

    h = np.sqrt(0.5)
    rz, rx = (0.0, 0.0, h, h), (h, 0.0, 0.0, h)
    np.testing.assert_allclose(matrix_from_xyzw(rz) @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(matrix_from_xyzw(rz), [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-15)
    both = compose_xyzw(rx, rz)  # rz first: x -> y, then rx: y -> z
    np.testing.assert_allclose(matrix_from_xyzw(both) @ [1.0, 0.0, 0.0], [0.0, 0.0, 1.0], atol=1e-15)
    # q_x (x) q_z = (w_a v_b + w_b v_a + v_a x v_b, w_a w_b - v_a . v_b) = ((0.5, -0.5, 0.5), 0.5)
    np.testing.assert_allclose(both, (0.5, -0.5, 0.5, 0.5), atol=1e-15)
    np.testing.assert_allclose(matrix_from_xyzw(both), [[0, -1, 0], [0, 0, -1], [1, 0, 0]], atol=1e-15)
    np.testing.assert_allclose(compose_xyzw(rz, (-0.0, -0.0, -h, h)), (0.0, 0.0, 0.0, 1.0), atol=1e-15)
