"""Spacecraft API: replay, time stepping, sensor frames, self-occlusion, user MJCF, bad input."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from emulator.world import (
    OrbitConfig,
    PanelBox,
    SensorMount,
    Spacecraft,
    SpacecraftConfig,
    WheelConfig,
    WheelMode,
    build_mjcf,
)

CFG = SpacecraftConfig(
    initial_body_from_icrf_xyzw=tuple(Rotation.from_euler("zyx", [0.4, 0.2, -1.0]).as_quat()),
    initial_rate_body_rad_s=(0.002, -0.001, 0.003),
    initial_wheel_speeds_rad_s=(20.0, -10.0, 5.0, 0.0),
    magnetic_dipole_am2=(0.1, -0.05, 0.2),
    srp=True,
    aero=True,
)


def _trajectory(sc: Spacecraft, steps: int) -> list[bytes]:
    out = []
    for k in range(steps):
        if k == 7:
            sc.set_wheel_commands(np.array([0.01, -0.004, 0.0, 0.002]))
        if k == 20:
            sc.set_wheel_mode(2, WheelMode.SPEED, 30.0)
        sc.step()
        out.append(sc.data.qpos.tobytes() + sc.data.qvel.tobytes())
    return out


def test_restore_reproduces_trajectory_bit_for_bit():
    sc = Spacecraft(CFG)
    sc.set_wheel_mode(1, WheelMode.SPEED, -12.0)
    sc.step_to(1_234_567_891)  # off the 10 ms grid: last step shortened
    assert sc.t_ns == 1_234_567_891
    saved = sc.state()
    first = _trajectory(sc, 60)
    sc.restore(saved)
    assert sc.t_ns == 1_234_567_891
    assert _trajectory(sc, 60) == first
    other = Spacecraft(CFG)  # a fresh instance restored from the saved state too
    other.restore(saved)
    assert _trajectory(other, 60) == first
    assert first[0] != first[-1]


def test_step_to_lands_exactly_and_refuses_going_back():
    sc = Spacecraft(CFG)
    sc.step_to(25_000_001)
    assert sc.t_ns == 25_000_001
    sc.step_to(25_000_001)  # no-op
    with pytest.raises(ValueError, match="t_ns must be >="):
        sc.step_to(1)
    # a shortened last step changes nothing for a torque-free body compared with exact steps
    a = Spacecraft(SpacecraftConfig(gravity_gradient=False, initial_rate_body_rad_s=(0.01, 0.02, -0.01)))
    b = Spacecraft(SpacecraftConfig(gravity_gradient=False, initial_rate_body_rad_s=(0.01, 0.02, -0.01)))
    a.step_to(10**9 + 5_000_000)
    b.step_to(10**9)
    b.step_to(10**9 + 5_000_000)
    assert (a.attitude() * b.attitude().inv()).magnitude() < 1e-14


def test_sensor_frame_follows_mounting():
    sc = Spacecraft(CFG)
    sc.step_to(10**9)
    boresight_icrf = sc.sensor_from_icrf().inv().apply([0.0, 0.0, 1.0])
    np.testing.assert_allclose(boresight_icrf, sc.attitude().inv().apply([0.0, 0.0, -1.0]), atol=1e-15)
    x_icrf = sc.sensor_from_icrf("tracker").inv().apply([1.0, 0.0, 0.0])
    np.testing.assert_allclose(x_icrf, sc.attitude().inv().apply([1.0, 0.0, 0.0]), atol=1e-15)
    with pytest.raises(ValueError, match="sensor must be one of"):
        sc.sensor_from_icrf("nope")



def test_float_attitude_mount_and_wheel_state_are_the_rotations_and_arrays():
    """The frame loop's float accessors: the mount's inverse maps the body's -Z (this mount's
    boresight) to the sensor's +Z and keeps x; the attitude is the Rotation's; one wheel's state
    is the entries of the arrays."""
    from emulator.frames import matrix_from_xyzw

    sc = Spacecraft(SpacecraftConfig(initial_rate_body_rad_s=(0.01, -0.02, 0.03)))
    for k in range(4):
        sc.set_wheel_mode(k, "torque", 0.001 * (k + 1))
    sc.step_to(10**9)
    m = matrix_from_xyzw(sc.sensor_from_body_xyzw())
    np.testing.assert_allclose(m @ [0.0, 0.0, -1.0], [0.0, 0.0, 1.0], atol=1e-15)
    np.testing.assert_allclose(m @ [1.0, 0.0, 0.0], [1.0, 0.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(matrix_from_xyzw(sc.attitude_xyzw()), sc.attitude().as_matrix(), atol=1e-15)
    np.testing.assert_allclose(sc.rate_body_tuple(), sc.rate_body(), rtol=0, atol=0)
    for k in range(4):
        assert sc.wheel_state(k) == (sc.wheel_speeds()[k], sc.wheel_motor_torques()[k], sc.wheel_torques()[k])
    assert sc.wheel_state(3)[0] != 0.0


def _hits_box(origin, d, centre, half):
    """Slab test for an axis-aligned box (independent of MuJoCo)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (centre - half - origin) / d
        t2 = (centre + half - origin) / d
    tmin = np.nanmax(np.minimum(t1, t2))
    tmax = np.nanmin(np.maximum(t1, t2))
    return tmax >= max(tmin, 0.0)


def test_occlusion_matches_analytic_ray_box(rng):
    panel = PanelBox("wing", (0.0, 0.7, 0.15), (0.5, 0.5, 0.02))
    mount = SensorMount("tracker", tuple(Rotation.from_euler("x", 100, degrees=True).as_quat()), (0.0, 0.1, 0.0))
    sc = Spacecraft(
        SpacecraftConfig(
            panels=(panel,), sensors=(mount,), gravity_gradient=False, initial_body_from_icrf_xyzw=(0.3, 0.1, -0.2, 0.9)
        )
    )
    dirs = rng.normal(size=(3000, 3))
    dirs /= np.linalg.norm(dirs, axis=1)[:, None]
    blocked = sc.occluded(dirs)
    dirs_body = Rotation.from_quat(mount.body_from_sensor_xyzw).apply(dirs)
    truth = np.array(
        [
            _hits_box(np.array(mount.position_body_m), d, np.array(panel.centre_body_m), np.array(panel.half_size_m))
            for d in dirs_body
        ]
    )
    assert 0.05 < truth.mean() < 0.5
    assert np.array_equal(blocked, truth)
    assert sc.ray_blocked((0.0, 0.1, 0.0), (0.0, 1.0, 0.2))
    assert not sc.ray_blocked((0.0, 0.1, 0.0), (0.0, -1.0, 0.0))


def test_user_mjcf_gives_the_same_trajectory(tmp_path):
    path = tmp_path / "sc.xml"
    path.write_text(build_mjcf(CFG))
    a, b = Spacecraft(CFG), Spacecraft(CFG, mjcf_path=str(path))
    for sc in (a, b):
        sc.set_wheel_commands(np.array([0.001, 0.0, -0.002, 0.0]))
        sc.step_to(3 * 10**9)
    assert a.data.qpos.tobytes() == b.data.qpos.tobytes()
    bad = tmp_path / "bad.xml"
    bad.write_text(
        '<mujoco><worldbody><body name="box"><freejoint/>'
        '<inertial pos="0 0 0" mass="1" diaginertia="1 1 1"/></body></worldbody></mujoco>'
    )
    with pytest.raises(ValueError, match="body 'bus'"):
        Spacecraft(CFG, mjcf_path=str(bad))


def test_environment_from_default_orbit_and_tle():
    sc = Spacecraft(SpacecraftConfig(), epoch_utc="2026-03-20T12:00:00Z")
    env = sc.environment()
    assert np.linalg.norm(env.position_icrf_m) == pytest.approx(6_878_137.0)
    assert np.linalg.norm(env.velocity_icrf_m_s) == pytest.approx(7612.6, rel=1e-3)
    tle = OrbitConfig(
        tle_line1="1 25544U 98067A   08264.51782528 -.00002182  00000-0 -11606-4 0  2927",
        tle_line2="2 25544  51.6416 247.4627 0006703 130.5360 325.0288 15.72125391563537",
    )
    env2 = Spacecraft(SpacecraftConfig(), orbit=tle, epoch_utc="2008-09-20T12:00:00Z").environment()
    assert 6.6e6 < np.linalg.norm(env2.position_icrf_m) < 6.8e6


def test_disturbances_change_the_motion():
    base = dict(wheels=(), initial_rate_body_rad_s=(0.0, 0.0, 0.0), gravity_gradient=False)
    quiet = Spacecraft(SpacecraftConfig(**base))
    for flags in ({"gravity_gradient": True}, {"magnetic_dipole_am2": (1.0, 0.0, 0.0)}, {"srp": True}, {"aero": True}):
        sc = Spacecraft(SpacecraftConfig(**{**base, **flags}))
        sc.step_to(10 * 10**9)
        assert np.linalg.norm(sc.rate_body()) > 1e-9, flags
    quiet.step_to(10 * 10**9)
    assert np.all(quiet.rate_body() == 0.0)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (
            {"inertia_kg_m2": ((1.0, 2.0, 0.0), (2.0, 1.0, 0.0), (0.0, 0.0, 1.0))},
            "inertia_kg_m2 must be positive definite",
        ),
        ({"inertia_kg_m2": ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 3.0))}, "inertia_kg_m2.*triangle"),
        ({"inertia_kg_m2": ((1.0, 0.1, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))}, "inertia_kg_m2 must be symmetric"),
        ({"mass_kg": 0.0}, "mass_kg"),
        ({"timestep_s": -0.01}, "timestep_s"),
    ],
)
def test_bad_spacecraft_config(kwargs, match):
    with pytest.raises(ValueError, match=match):
        SpacecraftConfig(**kwargs)


def test_bad_wheels_and_epoch():
    with pytest.raises(ValueError, match="inertia_kg_m2 .wheel rotor axial inertia"):
        WheelConfig(axis_body=(1, 0, 0), inertia_kg_m2=0.0)
    with pytest.raises(ValueError, match="axis_body must have non-zero length"):
        WheelConfig(axis_body=(0, 0, 0))
    with pytest.raises(ValueError, match="epoch_utc .* outside the analytic ephemeris range"):
        Spacecraft(SpacecraftConfig(), epoch_utc="1949-12-31T23:59:59Z")
    with pytest.raises(ValueError, match="epoch_utc"):
        Spacecraft(SpacecraftConfig(), epoch_utc="2051-01-01T00:00:00Z")
    with pytest.raises(ValueError, match="epoch_utc must be an ISO 8601"):
        Spacecraft(SpacecraftConfig(), epoch_utc="yesterday")
    with pytest.raises(ValueError, match="torque_nm must be 4"):
        Spacecraft(SpacecraftConfig()).set_wheel_commands(np.zeros(3))


def test_occluder_on_a_turning_wheel_moves_with_it(tmp_path):
    # a small occluder on wheel 0's rotor, 0.5 m off its axis: the rays see it where the rotor's
    # angle puts it (the ray casts' kinematics are redone when an occluder can move)
    cfg = SpacecraftConfig(wheels=(WheelConfig(axis_body=(0.0, 0.0, 1.0), position_body=(0.0, 0.0, 0.0)),),
                           panels=(), gravity_gradient=False)
    xml = build_mjcf(cfg).replace(
        '<joint name="wheel_0"',
        '<geom name="flag" type="sphere" size="0.1" pos="0.5 0 0" group="1" contype="0" conaffinity="0"/>\n'
        '        <joint name="wheel_0"')
    path = tmp_path / "flag.xml"
    path.write_text(xml)
    sc = Spacecraft(cfg, mjcf_path=str(path))
    assert sc.ray_blocked((0.0, 0.0, 0.0), (1.0, 0.0, 0.0))
    assert not sc.ray_blocked((0.0, 0.0, 0.0), (0.0, 1.0, 0.0))
    sc.data.qpos[sc._wheel_dof[0] + 1] = np.pi / 2  # the rotor turned a quarter about +z: the flag at +y
    assert not sc.ray_blocked((0.0, 0.0, 0.0), (1.0, 0.0, 0.0))
    assert sc.ray_blocked((0.0, 0.0, 0.0), (0.0, 1.0, 0.0))
    rigid = Spacecraft(dataclasses.replace(cfg, panels=(PanelBox("wing", (0.0, 0.7, 0.0), (0.2, 0.2, 0.02)),)))
    # an occluder fixed to the bus alone: the casts use kinematics computed once
    assert rigid.ray_blocked((0.0, 0.0, 0.0), (0.0, 1.0, 0.0))
    assert not rigid.ray_blocked((0.0, 0.0, 0.0), (1.0, 0.0, 0.0))
    assert rigid._rays_rigid and not sc._rays_rigid
