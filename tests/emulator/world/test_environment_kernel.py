"""The environment in one compiled call (emulator/world/environment_kernel.py): the same bits as
the Python path of ``environment_at`` on random instants and positions, and NumPy's own BLAS dot
called from compiled code equal to NumPy's ``dot`` (the same function, its arguments right)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import emulator.world.environment as environment
from emulator.world.environment_kernel import DDOT_ADDRESS, blas_dot


def _fields(env) -> list:
    out = []
    for f in dataclasses.fields(env):
        v = getattr(env, f.name)
        out.append((f.name, v.dtype.str, v.shape, v.tobytes(), v.flags.writeable) if isinstance(v, np.ndarray)
                   else (f.name, type(v).__name__, repr(v)))
    return out


def test_numpys_blas_dot_is_found_and_called_right():
    assert DDOT_ADDRESS is not None  # (the wheels' scipy-openblas on Linux)
    rng = np.random.default_rng(7)
    for n in (2, 3, 5, 17, 40):  # (a size-1 operand is a scalar product in NumPy, not a dot)
        for _ in range(50):
            x, y = rng.normal(size=n) * 10.0 ** rng.uniform(-5, 5), rng.normal(size=n)
            assert blas_dot(DDOT_ADDRESS, x, y) == x.dot(y) == x @ y
    z, one = np.array([-0.0, -0.0, -0.0]), np.ones(3)
    assert str(blas_dot(DDOT_ADDRESS, z, one)) == str(z.dot(one)) == "0.0"  # a zero's sign as NumPy's


def test_the_compiled_environment_equals_the_python_path(monkeypatch):
    rng = np.random.default_rng(11)
    lo, hi = -6.3e8, 2.5e9  # 1950 .. 2049 in Unix seconds
    cases = []
    for k in range(3000):
        unix = float(rng.uniform(lo, hi))
        if k % 3 == 0:  # low orbit; k % 3 == 1: far out (GEO to near the Moon); else: grazing the Earth's radius
            r = rng.normal(size=3) * 7.0e6 / np.sqrt(3)
        elif k % 3 == 1:
            r = rng.normal(size=3) * 10.0 ** rng.uniform(7.5, 8.6)
        else:
            u = rng.normal(size=3)
            r = u / np.linalg.norm(u) * 6_378_137.0 * (1.0 + rng.uniform(-1e-9, 1e-3))
        cases.append((k * 100_000_000, unix, r, rng.normal(size=3) * 7.5e3))
    fast = [_fields(environment.environment_at(t, u, r, v)) for t, u, r, v in cases]
    monkeypatch.setattr(environment, "DDOT_ADDRESS", None)
    slow = [_fields(environment.environment_at(t, u, r, v)) for t, u, r, v in cases]
    assert fast == slow
    assert any(f[12][2] == "True" for f in fast) and any(f[12][2] == "False" for f in fast)  # eclipses and not


def test_bad_position_still_refused():
    with pytest.raises(ValueError, match="position_icrf_m must be a 3-vector"):
        environment.environment_at(0, 1.8e9, np.zeros(2), np.zeros(3))


def test_the_kepler_environment_equals_the_propagators_state_through_environment_at():
    """``kepler_environment_at`` (the orbit and the environment in one compiled call) against
    ``environment_at`` of ``KeplerPropagator.state``: every field the same bits, over random orbits
    and instants 1950-2049 and instants within 300 s of a leap second (TT - UTC differing between
    the Earth velocity's two ends)."""
    import math
    from datetime import UTC, datetime

    from emulator.world import OrbitConfig
    from emulator.world.orbit import KeplerPropagator
    from emulator.world.timescale import _LEAP_UNIX, julian_centuries_tt, julian_centuries_tt_about

    rng = np.random.default_rng(5)
    epoch = datetime(2026, 1, 1, tzinfo=UTC).timestamp()
    leaps = [u + float(d) for u in _LEAP_UNIX for d in (-400.0, -300.0, -299.5, -1.0, 0.0, 0.5, 299.9, 300.0, 301.0)]
    for k in range(400):
        a = float(rng.uniform(6.7e6, 4.2e7))
        e = float(rng.choice([0.0, rng.uniform(0, min(0.9, 1.0 - 6.6e6 / a))]))
        orbit = OrbitConfig(a_m=a, e=e, i_rad=float(rng.uniform(0, math.pi)),
                            raan_rad=float(rng.uniform(0, 2 * math.pi)), argp_rad=float(rng.uniform(0, 2 * math.pi)),
                            nu_rad=float(rng.uniform(0, 2 * math.pi)))
        p = KeplerPropagator(orbit, epoch)
        kep = np.array([p._m0, p._n, p.epoch_unix_s, orbit.e, orbit.a_m, *p._p_xyz, *p._q_xyz])
        u = leaps[k] if k < len(leaps) else float(rng.uniform(-6.3e8, 2.5e9))
        t_ns = int(rng.integers(0, 10**12))
        pos, vel = p.state(u)
        assert _fields(environment.kepler_environment_at(t_ns, u, kep)) == _fields(
            environment.environment_at(t_ns, u, pos, vel, copy=False))
        h = float(rng.choice([300.0, 0.5, 1e4]))
        assert julian_centuries_tt_about(u, h) == (julian_centuries_tt(u), julian_centuries_tt(u + h),
                                                   julian_centuries_tt(u - h))
    # a circular equatorial orbit, hand-derived: r = a (cos n t, sin n t, 0), v = a n (-sin n t, cos n t, 0)
    a = 7.0e6
    p = KeplerPropagator(OrbitConfig(a_m=a, e=0.0, i_rad=0.0), epoch)
    kep = np.array([p._m0, p._n, p.epoch_unix_s, 0.0, a, *p._p_xyz, *p._q_xyz])
    n = math.sqrt(3.986004418e14 / a ** 3)
    env = environment.kepler_environment_at(0, epoch + 1000.0, kep)
    c, s = math.cos(n * 1000.0), math.sin(n * 1000.0)
    assert env.position_icrf_m == pytest.approx([a * c, a * s, 0.0], abs=1e-6)
    assert env.velocity_icrf_m_s == pytest.approx([-a * n * s, a * n * c, 0.0], abs=1e-9)
    assert env.earth_icrf == pytest.approx([-c, -s, 0.0], abs=1e-12)
    assert not env.position_icrf_m.flags.writeable
