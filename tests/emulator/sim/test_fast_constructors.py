"""The per-frame objects built by filling their ``__dict__`` (the frame loop's Truth, HeadFrame,
FrameResult; the dynamics' Environment; the bright-body check's BodyEnvironment, BodyView,
BodyStatus) equal what their dataclass constructors (with every check) build from the same values."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from emulator.sensor.camera import Camera
from emulator.sensor.sky import BodyEnvironment, BodyStatus, BodyView, _environment_from, bright_body_check
from emulator.sim.heads import HeadFrame
from emulator.sim.loop import FrameResult, Simulation, Truth
from emulator.sim.scenario import scenario_from_dict
from emulator.world.environment import Environment, environment_at


def _same(a, b) -> None:
    """Same type and every field equal (arrays: same dtype, shape and bytes; floats: same bits)."""
    assert type(a) is type(b)
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes(), f.name
        elif dataclasses.is_dataclass(x):
            _same(x, y)
        else:
            assert type(x) is type(y) and repr(x) == repr(y), f.name


def _rebuilt(obj):
    """``type(obj)(**fields)``: the normal constructor (checks, __post_init__) on the same values."""
    return type(obj)(**{f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)})


def test_the_frame_loops_objects_equal_their_constructors():
    sc = scenario_from_dict({"name": "fast", "seed": 3, "duration_s": 1.0, "flight_computer": {"kind": "external"}})
    sim = Simulation(sc)
    for _ in range(3):
        fr = sim.step_frame()
    assert isinstance(fr, FrameResult) and isinstance(fr.truth, Truth) and isinstance(fr.heads[0], HeadFrame)
    for obj in (fr.truth, fr.heads[0], fr):
        _same(obj, _rebuilt(obj))
        assert obj == _rebuilt(obj) and hash(obj.truth if obj is fr else obj) is not None
    with pytest.raises(dataclasses.FrozenInstanceError):
        fr.truth.t_ns = 0


def test_environment_without_copies_equals_the_constructor_and_is_read_only():
    pos, vel = np.array([6.9e6, -1.2e6, 3.3e5]), np.array([1.1e3, 7.4e3, -0.2e3])
    kept = environment_at(5, 1.8e9, pos, vel, copy=False)
    copied = environment_at(5, 1.8e9, pos.copy(), vel.copy())
    assert kept.position_icrf_m is pos and copied.position_icrf_m is not pos
    _same(kept, copied)
    _same(kept, _rebuilt(kept))
    assert isinstance(kept, Environment)
    for name in ("position_icrf_m", "velocity_icrf_m_s", "sun_icrf", "moon_icrf", "earth_icrf",
                 "earth_velocity_icrf_m_s"):
        assert not getattr(kept, name).flags.writeable
    # the unit vectors are unit vectors (independent check of the values kept)
    assert math.isclose(float(np.linalg.norm(kept.sun_icrf)), 1.0, rel_tol=1e-15)


@pytest.mark.parametrize("lit", [1.0, 0.4, 0.0])
def test_bright_body_check_of_an_environment_equals_the_general_path(lit):
    env = dataclasses.replace(environment_at(0, 1.8e9, np.array([6.9e6, 0.0, 0.0]), np.zeros(3)),
                              sunlit_fraction=lit)
    general = BodyEnvironment(np.asarray(env.sun_icrf), np.asarray(env.moon_icrf), np.asarray(env.earth_icrf),
                              env.sun_angular_radius_rad, env.moon_angular_radius_rad, env.earth_angular_radius_rad,
                              lit)
    _same(_environment_from(env), general)
    camera = Camera.from_fov(1024, 1024, 12.0)
    rng = np.random.default_rng(4)
    for _ in range(20):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        m = Rotation.from_quat(q).as_matrix()
        fast = bright_body_check(m, camera, env)
        assert isinstance(fast, BodyStatus) and isinstance(fast.sun, BodyView)
        slow = bright_body_check(m, camera, general)
        _same(fast, slow)
        for part in (fast.sun, fast.earth, fast.moon):
            _same(part, _rebuilt(part))
        if lit == 0.0:
            assert not fast.sun.excluded and not fast.sun.in_fov  # eclipsed: the Sun cannot blind


def test_an_object_with_plain_radii_takes_the_general_path():
    @dataclasses.dataclass(frozen=True)
    class Both:  # the plain radius comes first in the general path: the fast one must not take it
        sun_icrf: np.ndarray
        moon_icrf: np.ndarray
        earth_icrf: np.ndarray
        sun_angular_radius_rad: float = 0.1
        moon_angular_radius_rad: float = 0.1
        earth_angular_radius_rad: float = 0.1
        sun_radius_rad: float = 0.2
        sunlit_fraction: float = 1.0

    e = np.eye(3)
    assert _environment_from(Both(e[0], e[1], e[2])).sun_radius_rad == 0.2
    with pytest.raises(ValueError, match="sun_icrf must be a finite non-zero 3-vector"):
        _environment_from(dataclasses.replace(environment_at(0, 1.8e9, np.array([6.9e6, 0.0, 0.0]), np.zeros(3)),
                                              sun_icrf=np.array([np.nan, 0.0, 1.0])))


def test_the_compiled_geometry_and_environment_equal_the_python_paths(monkeypatch):
    """A turning spacecraft's frames with the frame loop's compiled sensor geometry and Kepler
    environment, and with their Python paths (no BLAS address, no Kepler constants): every
    exposure value and every frame result the same bits."""
    import emulator.world.spacecraft as spacecraft

    def run(python: bool) -> list:
        sc = scenario_from_dict({"name": "g", "seed": 5, "duration_s": 1.0, "flight_computer": {"kind": "external"},
                                 "spacecraft": {"initial_rate_deg_s": [0.4, -0.3, 0.8]}})
        sim = Simulation(sc)
        if python:
            sim.spacecraft._env_kep = None
        out = []
        while not sim.done():
            exp = sim.begin_frame()
            out.append((exp.sensor_from_icrf.tobytes(), exp.sensor_from_icrf_xyzw, exp.body_from_icrf,
                        exp.rate_body, exp.rate_sensor.tobytes(), repr(exp.env), exp.velocity.tobytes(),
                        repr(exp.bodies), repr(sim.finish_frame(exp))))
        return out

    fast = run(False)
    monkeypatch.setattr(spacecraft, "DGEMV_ADDRESS", None)
    assert run(True) == fast
    assert len(fast) == 11 and len({f[1] for f in fast}) == 11  # (turning: a new attitude every frame)
