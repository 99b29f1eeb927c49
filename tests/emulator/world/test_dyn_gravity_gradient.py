"""Gravity gradient: the torque formula against a point-mass cloud, and pitch libration in orbit."""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

from emulator.world import OrbitConfig, Spacecraft, SpacecraftConfig
from emulator.world.disturbances import gravity_gradient_torque_body
from emulator.world.orbit import EARTH_MU_M3_S2


def test_torque_formula_matches_point_mass_sum(rng):
    # a lumpy body of point masses (products of inertia non-zero), exact Newtonian torque sum
    pts = rng.normal(size=(40, 3)) * [1.0, 0.6, 0.3]
    m = rng.uniform(0.5, 2.0, 40)
    pts -= (m[:, None] * pts).sum(0) / m.sum()
    inertia = sum(mi * (p @ p * np.eye(3) - np.outer(p, p)) for mi, p in zip(m, pts, strict=True))
    assert abs(inertia[0, 1]) > 0.1
    for _ in range(5):
        r = rng.normal(size=3)
        r *= 7.0e6 / np.linalg.norm(r)
        d = r + pts
        forces = -EARTH_MU_M3_S2 * m[:, None] * d / np.linalg.norm(d, axis=1)[:, None] ** 3
        exact = np.cross(pts, forces).sum(0)
        model = gravity_gradient_torque_body(r, inertia)
        assert np.linalg.norm(model - exact) < 1e-5 * np.linalg.norm(exact)


def test_pitch_libration_frequency_matches_small_angle_theory():
    ix, iy, iz = 11.0, 12.0, 5.0  # body x along track, y = -orbit normal, z = nadir
    a = 7.0e6
    n = math.sqrt(EARTH_MU_M3_S2 / a**3)
    theta0 = 0.01
    # LVLH at t = 0 on an equatorial circular orbit (r along +X, v along +Y, h along +Z):
    # x_lvlh = +Y, y_lvlh = -Z, z_lvlh = -X
    icrf_from_lvlh = Rotation.from_matrix(np.array([[0, 0, -1], [1, 0, 0], [0, -1, 0]], dtype=float))
    lvlh_from_body = Rotation.from_rotvec([0.0, theta0, 0.0])
    body_from_icrf = (icrf_from_lvlh * lvlh_from_body).inv()
    cfg = SpacecraftConfig(
        inertia_kg_m2=np.diag([ix, iy, iz]),
        wheels=(),
        panels=(),
        initial_body_from_icrf_xyzw=tuple(body_from_icrf.as_quat()),
        initial_rate_body_rad_s=tuple(lvlh_from_body.inv().apply([0.0, -n, 0.0])),
        timestep_s=1.0,
        gravity_gradient=True,
    )
    sc = Spacecraft(cfg, orbit=OrbitConfig(a_m=a, e=0.0, i_rad=0.0))
    omega = n * math.sqrt(3.0 * (ix - iz) / iy)
    period = 2 * math.pi / omega
    times = np.arange(0.0, 3.0 * period, 5.0)
    pitch = []
    for t in times:
        sc.step_to(int(round(t * 1e9)))
        u = n * t
        r_hat = np.array([math.cos(u), math.sin(u), 0.0])
        v_hat = np.array([-math.sin(u), math.cos(u), 0.0])
        icrf_from_lvlh_t = Rotation.from_matrix(np.column_stack([v_hat, [0.0, 0.0, -1.0], -r_hat]))
        rel = icrf_from_lvlh_t.inv() * sc.attitude().inv()  # lvlh_from_body
        pitch.append(rel.as_rotvec()[1])
    pitch = np.array(pitch)
    # zero crossings by linear interpolation -> measured period
    s = np.sign(pitch)
    idx = np.nonzero(s[:-1] * s[1:] < 0)[0]
    crossings = times[idx] - pitch[idx] * (times[idx + 1] - times[idx]) / (pitch[idx + 1] - pitch[idx])
    assert len(crossings) >= 5
    measured = 2.0 * np.mean(np.diff(crossings))
    rel_err = abs(measured - period) / period
    assert rel_err < 0.01
    assert np.max(np.abs(pitch)) < 1.05 * theta0  # bounded oscillation about the stable equilibrium


def test_applied_torque_matches_point_mass_sum_on_an_eccentric_orbit(rng):
    # the torque the spacecraft hands MuJoCo (ICRF axes) at a tilted attitude on an eccentric,
    # inclined orbit, against the Newtonian sum over a point-mass cloud with the same inertia
    # (principal axes, so the cloud is 6 masses on the axes) and the orbit's position from
    # Kepler's equation solved here by bisection
    ix, iy, iz = 9.0, 14.0, 6.0
    cfg = SpacecraftConfig(
        inertia_kg_m2=np.diag([ix, iy, iz]), wheels=(), panels=(),
        initial_body_from_icrf_xyzw=tuple(Rotation.from_rotvec([0.4, -0.7, 0.2]).as_quat()),
        timestep_s=0.01, gravity_gradient=True,
    )
    a, e, inc, raan, argp, nu0 = 8.0e6, 0.15, 0.9, 0.3, 1.1, 0.2
    sc = Spacecraft(cfg, orbit=OrbitConfig(a_m=a, e=e, i_rad=inc, raan_rad=raan, argp_rad=argp, nu_rad=nu0))
    sc.step_to(1_234_000_000)
    sc._apply_inputs(0.01)
    applied = sc.data.xfrc_applied[sc._bus, 3:6].copy()
    # position truth
    n = math.sqrt(EARTH_MU_M3_S2 / a**3)
    ea0 = 2 * math.atan(math.sqrt((1 - e) / (1 + e)) * math.tan(nu0 / 2))
    mean = ea0 - e * math.sin(ea0) + n * 1.234
    lo, hi = mean - 1.0, mean + 1.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if mid - e * math.sin(mid) < mean else (lo, mid)
    ea = 0.5 * (lo + hi)
    perifocal = np.array([a * (math.cos(ea) - e), a * math.sqrt(1 - e * e) * math.sin(ea), 0.0])
    r_icrf = (Rotation.from_euler("z", raan) * Rotation.from_euler("x", inc) * Rotation.from_euler("z", argp)).apply(
        perifocal)
    # a cloud of six masses on the body axes with the inertia diag(ix, iy, iz) about its centre
    d = 0.5
    second = np.array([iy + iz - ix, ix + iz - iy, ix + iy - iz]) / 2  # sum m x^2 per axis
    masses = second / (2 * d * d)  # two masses at +-d on each axis
    icrf_from_body = sc.attitude().inv()
    torque = np.zeros(3)
    for axis in range(3):
        for sign in (1.0, -1.0):
            p_body = np.zeros(3)
            p_body[axis] = sign * d
            p = icrf_from_body.apply(p_body)
            q = r_icrf + p
            torque += np.cross(p, -EARTH_MU_M3_S2 * masses[axis] * q / np.linalg.norm(q) ** 3)
    assert np.linalg.norm(torque) > 1e-6
    assert np.linalg.norm(applied - torque) < 1e-5 * np.linalg.norm(torque)
