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
