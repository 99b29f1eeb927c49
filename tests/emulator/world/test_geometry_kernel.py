"""The frame's sensor geometry in one compiled call (emulator/world/geometry_kernel.py): the same
bits as the Python it replaces (``attitude_xyzw``, ``compose_xyzw``, ``matrix_from_xyzw``,
``rate_body_tuple`` and NumPy's matmul) on random states and mounts, and a hand-derived case."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from emulator.frames import compose_xyzw, matrix_from_xyzw
from emulator.world.geometry_kernel import DGEMV_ADDRESS, sensor_geometry


def test_same_bits_as_the_python_path():
    assert DGEMV_ADDRESS is not None  # (the wheels' scipy-openblas on Linux)
    rng = np.random.default_rng(3)
    for k in range(3000):
        qpos = rng.normal(size=11)
        q0 = int(rng.integers(0, 4))
        qpos[q0 + 3: q0 + 7] = Rotation.random(random_state=k).as_quat()[[3, 0, 1, 2]]
        qvel = rng.normal(size=10) * 10.0 ** rng.uniform(-6, 1)
        v0 = int(rng.integers(0, 4))
        x, y, z, w = Rotation.random(random_state=10_000 + k).as_quat().tolist()
        n = math.sqrt(w * w + x * x + y * y + z * z)
        mount = (-x / n, -y / n, -z / n, w / n)
        mount_matrix = matrix_from_xyzw(mount)
        m, body, sensor, rate = sensor_geometry(DGEMV_ADDRESS, qpos, q0, qvel, v0, mount, mount_matrix)
        qw, qx, qy, qz = qpos[q0 + 3: q0 + 7].tolist()
        want_body = (-qx, -qy, -qz, qw)
        want_sensor = compose_xyzw(mount, want_body)
        want_rate = tuple(qvel[v0 + 3: v0 + 6].tolist())
        assert body == want_body and sensor == want_sensor and rate == want_rate, k
        assert m[:3].tobytes() == matrix_from_xyzw(want_sensor).tobytes(), k
        assert m[3].tobytes() == (mount_matrix @ want_rate).tobytes(), k
        assert m[:3].flags.c_contiguous and m.dtype == np.float64


def test_hand_derived_quarter_turn():
    # the bus turned +90 deg about ICRF z (icrf_from_body = (cos 45, 0, 0, sin 45), w first), the
    # sensor mounted without rotation: sensor_from_icrf = body_from_icrf = -90 deg about z
    c = math.sqrt(0.5)
    qpos = np.array([0.0, 0.0, 0.0, c, 0.0, 0.0, c])
    qvel = np.array([0.0, 0.0, 0.0, 0.1, 0.2, 0.3])
    m, body, sensor, rate = sensor_geometry(DGEMV_ADDRESS, qpos, 0, qvel, 0, (0.0, 0.0, 0.0, 1.0), np.eye(3))
    assert body == pytest.approx((0.0, 0.0, -c, c)) and sensor == pytest.approx((0.0, 0.0, -c, c))
    assert m[:3] == pytest.approx(np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]), abs=1e-15)
    assert rate == (0.1, 0.2, 0.3) and m[3].tolist() == [0.1, 0.2, 0.3]
