"""The sky query's compiled passes (emulator/sensor/sky_kernels.py), on hand-built rows."""

from __future__ import annotations

import math

import numpy as np

from emulator.sensor.sky_kernels import rows_within, select_in_view


def test_rows_within_keeps_the_cone_in_row_order():
    a = math.radians(1.0)
    unit = np.array([[0, 0, 1.0], [math.sin(a), 0, math.cos(a)], [0, math.sin(3 * a), math.cos(3 * a)],
                     [0, 0, -1.0], [-math.sin(2 * a), 0, math.cos(2 * a)]])
    chord = 2 * math.sin(2.5 * a / 2)  # 2.5 deg: rows 0, 1 and 4, not 2 (3 deg) or 3 (180 deg)
    got = rows_within(unit, np.array([4, 3, 2, 1, 0], dtype=np.int64), 0.0, 0.0, 1.0, chord * chord)
    assert got.tolist() == [4, 1, 0]
    assert rows_within(unit, np.zeros(0, dtype=np.int64), 0.0, 0.0, 1.0, 1.0).size == 0


def test_select_in_view_brightest_first_ties_in_order():
    rows = np.array([7, 2, 5, 0], dtype=np.int64)
    keep = np.array([True, True, False, True])
    ids = np.array([100, 101, 102, 103, 104, 105, 106, 107])
    mag = np.array([3.0, 9.0, 3.0, 9.0, 9.0, 1.0, 9.0, 3.0])  # rows 7, 2, 0 all at mag 3
    v = np.arange(12, dtype=float).reshape(4, 3)
    xy = np.arange(8, dtype=float).reshape(4, 2)
    out_ids, out_v, out_mag, out_xy = select_in_view(rows, keep, ids, mag, v, xy)
    assert out_ids.tolist() == [107, 102, 100]  # equal magnitudes: candidate order; row 5 not kept
    assert out_mag.tolist() == [3.0, 3.0, 3.0]
    assert out_v.tolist() == [v[0].tolist(), v[1].tolist(), v[3].tolist()]
    assert out_xy.tolist() == [xy[0].tolist(), xy[1].tolist(), xy[3].tolist()]
    keep2 = np.array([True, True, True, True])
    mag2 = mag.copy()
    mag2[5] = 0.5
    assert select_in_view(rows, keep2, ids, mag2, v, xy)[0].tolist() == [105, 107, 102, 100]
    empty = select_in_view(rows[:0], keep[:0], ids, mag, v[:0], xy[:0])
    assert [a.shape for a in empty] == [(0,), (0, 3), (0,), (0, 2)]


def test_body_vectors_are_numpys_normalisation_and_matmul_bit_for_bit():
    from scipy.spatial.transform import Rotation

    from emulator.sensor.sky_kernels import BLAS_ADDRESSES, body_vectors

    assert BLAS_ADDRESSES is not None  # (the wheels' scipy-openblas on Linux)
    ddot, dgemv = BLAS_ADDRESSES[:2]
    rng = np.random.default_rng(17)
    for k in range(4000):
        m = Rotation.random(random_state=k).as_matrix() if k % 4 else rng.normal(size=(3, 3))
        bodies = tuple(rng.normal(size=3) * 10.0 ** rng.uniform(-3, 3) for _ in range(3))
        got, ok = body_vectors(ddot, dgemv, m, bodies, True)
        assert ok
        want = [m @ (v / math.sqrt(float(v.dot(v)))) for v in bodies]  # BodyEnvironment's, then the view's
        assert got.tobytes() == np.array(want).tobytes()
        got, ok = body_vectors(ddot, dgemv, m, bodies, False)
        assert ok and got.tobytes() == np.array([m @ v for v in bodies]).tobytes()
    e = np.eye(3)
    assert not body_vectors(ddot, dgemv, e, (e[0], np.array([np.nan, 0.0, 1.0]), e[2]), True)[1]
    assert not body_vectors(ddot, dgemv, e, (e[0], e[1], np.zeros(3)), True)[1]


def test_bright_body_check_fast_path_equals_the_numpy_path(monkeypatch):
    import dataclasses

    from scipy.spatial.transform import Rotation

    import emulator.sensor.sky as sky
    from emulator.sensor.camera import Camera
    from emulator.world.environment import environment_at

    camera = Camera.from_fov(1024, 1024, 12.0)
    rng = np.random.default_rng(5)
    cases = []
    for k in range(300):
        r = rng.normal(size=3)
        env = environment_at(0, float(rng.uniform(-6e8, 2.5e9)), r / np.linalg.norm(r) * rng.uniform(6.6e6, 4e7),
                             np.zeros(3))
        if k % 5 == 0:
            env = dataclasses.replace(env, sunlit_fraction=0.0)
        body_env = sky.BodyEnvironment(env.sun_icrf.copy(), env.moon_icrf.copy(), env.earth_icrf.copy(),
                                       env.sun_angular_radius_rad, env.moon_angular_radius_rad,
                                       env.earth_angular_radius_rad, env.sunlit_fraction)
        cases.append((Rotation.random(random_state=k).as_matrix(), env, body_env))

    def run():
        out = []
        for m, env, body_env in cases:
            for e in (env, body_env):
                s = sky.bright_body_check(m, camera, e)
                out.append(repr(s) + repr([(getattr(s, b).v_sensor.tobytes(), getattr(s, b).limb_angle_rad.hex())
                                           for b in ("sun", "earth", "moon")]))
        return out

    fast = run()
    monkeypatch.setattr(sky, "BLAS_ADDRESSES", None)
    assert run() == fast
    assert any("excluded=True" in s for s in fast)


def test_the_fused_passes_equal_the_separate_ones():
    from emulator.sensor.camera_kernels import in_bounds, pinhole_project
    from emulator.sensor.sky_kernels import pinhole_select, rows_within_gather

    rng = np.random.default_rng(23)
    unit = rng.normal(size=(500, 3))
    unit /= np.linalg.norm(unit, axis=1, keepdims=True)
    ids, mag = np.arange(500) + 1000, np.round(rng.uniform(0, 6, 500), 1)  # rounded: ties
    for _ in range(200):
        b = unit[rng.integers(500)]
        rows = np.sort(rng.choice(500, size=rng.integers(0, 200), replace=False)).astype(np.int64)
        kept, u = rows_within_gather(unit, rows, *b.tolist(), 0.3)
        assert kept.tolist() == rows_within(unit, rows, *b.tolist(), 0.3).tolist()
        assert u.tobytes() == unit[kept].tobytes()
        v = rng.normal(size=(len(kept), 3)) + np.array([0.0, 0.0, 2.0])
        v[::7, 2] *= -1  # some behind the camera: NaN pixels, never kept
        bounds = (-0.5 - 3, 1023.5 + 3, -0.5 - 3, 1023.5 + 3)
        xy = pinhole_project(v, 1000.0, 511.5, 511.5)
        want = select_in_view(kept, in_bounds(xy, *bounds), ids, mag, v, xy)
        got = pinhole_select(kept, ids, mag, v, 1000.0, 511.5, 511.5, *bounds)
        assert [a.tobytes() for a in got] == [a.tobytes() for a in want]
        assert [a.dtype for a in got] == [a.dtype for a in want]


def test_aberrate_blas_equals_the_numpy_aberration_bit_for_bit():
    from emulator.sensor.sky import SPEED_OF_LIGHT_M_S, _aberrate
    from emulator.sensor.sky_kernels import BLAS_ADDRESSES, aberrate_blas

    rng = np.random.default_rng(29)
    for k in range(3000):
        n = 1 + k % 60  # one row (NumPy: a dot) and more (a dgemv)
        u = rng.normal(size=(n, 3))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        v = rng.normal(size=3) * 10.0 ** rng.uniform(2, 5)
        got = aberrate_blas(BLAS_ADDRESSES[0], BLAS_ADDRESSES[1], u, v, SPEED_OF_LIGHT_M_S)
        assert got.tobytes() == _aberrate(u, v).tobytes(), k


def test_pinhole_view_select_is_numpys_product_then_the_selection():
    from scipy.spatial.transform import Rotation

    from emulator.sensor.sky_kernels import BLAS_ADDRESSES, pinhole_select, pinhole_view_select

    rng = np.random.default_rng(37)
    ids, mag = np.arange(300) + 7, np.round(rng.uniform(0, 6, 300), 1)
    bounds = (-3.5, 1026.5, -3.5, 1026.5)
    for k in range(1500):
        n = 1 + k % 50
        rows = np.sort(rng.choice(300, size=n, replace=False)).astype(np.int64)
        m = Rotation.random(random_state=k).as_matrix()
        u = m[2] + rng.normal(size=(n, 3)) * 0.05  # around the boresight: some on the detector
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        got = pinhole_view_select(BLAS_ADDRESSES[1], BLAS_ADDRESSES[2], rows, ids, mag, u, m, 4700.0, 511.5, 511.5,
                                  *bounds)
        want = pinhole_select(rows, ids, mag, u @ m.T, 4700.0, 511.5, 511.5, *bounds)
        assert [a.tobytes() for a in got] == [a.tobytes() for a in want], k


def test_pinhole_query_is_the_cone_the_aberration_and_the_selection_in_numpy():
    """The fused sky query against its steps in NumPy: the cone (``rows_within``), the gather,
    ``sky._aberrate`` (or none), ``u @ m.T`` and ``pinhole_select``; empty cones included."""
    from scipy.spatial.transform import Rotation

    from emulator.sensor.sky import SPEED_OF_LIGHT_M_S, _aberrate
    from emulator.sensor.sky_kernels import BLAS_ADDRESSES, pinhole_query, pinhole_select

    rng = np.random.default_rng(41)
    unit = rng.normal(size=(2000, 3))
    unit /= np.linalg.norm(unit, axis=1, keepdims=True)
    ids, mag = np.arange(2000) + 3, np.round(rng.uniform(0, 6, 2000), 1)
    camera = (4700.0, 511.5, 511.5, -3.5, 1026.5, -3.5, 1026.5)
    sizes = []
    for k in range(600):
        m = Rotation.random(random_state=k).as_matrix()
        b = m[2]
        chord2 = (2 * math.sin(math.radians(float(rng.choice([0.01, 5.0, 9.0]))) / 2)) ** 2
        candidates = np.sort(rng.choice(2000, size=int(rng.integers(0, 2000)), replace=False)).astype(np.int64)
        velocity = rng.normal(size=3) * 3e4 if k % 3 else None
        got = pinhole_query(BLAS_ADDRESSES, unit, candidates, *b.tolist(), chord2, ids, mag, velocity is not None,
                            np.zeros(3) if velocity is None else velocity, SPEED_OF_LIGHT_M_S, m, camera)
        d = unit[candidates] - b
        rows = candidates[np.einsum("ij,ij->i", d, d) <= chord2]
        u = unit[rows]
        if velocity is not None and len(rows):
            u = _aberrate(u, velocity)
        want = pinhole_select(rows, ids, mag, u @ m.T, *camera)
        assert [a.tobytes() for a in got] == [a.tobytes() for a in want], k
        assert [(a.dtype, a.shape) for a in got] == [(a.dtype, a.shape) for a in want], k
        sizes.append(len(got[0]))
    assert min(sizes) == 0 and max(sizes) > 10  # empty fields and full ones both met


def test_stars_in_view_fast_path_equals_the_numpy_path(monkeypatch):
    """``Sky.stars_in_view`` through ``pinhole_query`` and through the NumPy path (no BLAS
    addresses): the same stars, bytes and dtypes, with and without aberration."""
    from scipy.spatial.transform import Rotation

    import emulator.sensor.sky as sky
    from catalog import StarCatalog
    from emulator.sensor.camera import Camera

    rng = np.random.default_rng(43)
    unit = rng.normal(size=(20000, 3))
    unit /= np.linalg.norm(unit, axis=1, keepdims=True)
    cat = StarCatalog(ids=np.arange(20000) + 1, unit_icrf=unit, mag=np.sort(np.round(rng.uniform(0, 7, 20000), 1)),
                      epoch=2026.0, source_hash="test")
    camera = Camera.from_fov(1024, 1024, 17.0)
    cases = []
    for k in range(150):
        m = Rotation.random(random_state=100 + k).as_matrix()
        velocity = rng.normal(size=3) * 3e4 if k % 2 else None
        cases.append((m, velocity, float(rng.choice([0.0, 3.0, -2.0])), [None, 5.0][k % 3 == 0]))
    fast = [sky.Sky(cat).stars_in_view(m, camera, observer_velocity_icrf_m_s=v, margin_px=g, mag_limit=lim)
            for m, v, g, lim in cases]
    monkeypatch.setattr(sky, "BLAS_ADDRESSES", None)
    slow = [sky.Sky(cat).stars_in_view(m, camera, observer_velocity_icrf_m_s=v, margin_px=g, mag_limit=lim)
            for m, v, g, lim in cases]
    for a, b in zip(fast, slow, strict=True):
        for f in ("ids", "v_sensor", "mag", "xy"):
            x, y = getattr(a, f), getattr(b, f)
            assert (x.dtype, x.shape, x.tobytes()) == (y.dtype, y.shape, y.tobytes())
    assert sum(len(s) for s in fast) > 1000
