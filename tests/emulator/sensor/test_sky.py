"""Sky: field-of-view query against a brute-force scan, aberration, bright bodies, MuJoCo occlusion."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from emulator.sensor.camera import Camera
from emulator.sensor.sky import (
    SPEED_OF_LIGHT_M_S,
    BodyEnvironment,
    Exclusion,
    Sky,
    aberrate,
    bright_body_check,
    earth_velocity_icrf_m_s,
    occluded,
)


@pytest.fixture(scope="module")
def sky(request):
    import catalog

    return Sky(catalog.load(mag_limit=6.0, epoch=2026.0))


def test_stars_in_view_equals_brute_force(sky):
    cam = Camera.preset("paper")
    for seed in range(10):
        att = Rotation.random(random_state=seed)
        got = sky.stars_in_view(att, cam, margin_px=0.0)
        xy = cam.project(att.apply(np.array(sky.stars.unit_icrf)))
        want = sky.stars.ids[np.isfinite(xy[:, 0]) & cam.in_image(xy)]
        assert sorted(got.ids) == sorted(want)
        assert np.all(np.diff(got.mag) >= 0)  # brightest first
        np.testing.assert_allclose(got.xy, cam.project(got.v_sensor))



def test_stars_in_view_along_a_slew_equals_brute_force(sky):
    # the candidate set is reused while the boresight moves less than CANDIDATE_MARGIN_RAD: along
    # a 6 deg slew in 0.05 deg steps (re-queried every ~20 frames), then jumps, every frame's
    # stars are exactly the catalogue stars that project on the detector, brightest first, with
    # the same margin and magnitude cut switched between calls
    cam = Camera.preset("paper")
    start = Rotation.from_rotvec([0.3, -1.2, 0.5])
    axis = np.array([0.6, 0.0, 0.8])
    steps = [start * Rotation.from_rotvec(axis * np.radians(0.05 * k)) for k in range(120)]
    steps += [Rotation.random(random_state=s) for s in range(3)]
    u = np.array(sky.stars.unit_icrf)
    for k, att in enumerate(steps):
        margin, limit = (5.0, 5.5) if k % 7 == 3 else (0.0, None)
        got = sky.stars_in_view(att, cam, margin_px=margin, mag_limit=limit)
        xy = cam.project(att.apply(u))
        keep = np.isfinite(xy[:, 0]) & cam.in_image(xy, -margin)
        if limit is not None:
            keep &= sky.stars.mag <= limit
        order = np.argsort(sky.stars.mag[keep], kind="stable")
        np.testing.assert_array_equal(got.ids, sky.stars.ids[keep][order])
        np.testing.assert_allclose(got.xy, xy[keep][order], atol=1e-9)

def test_candidates_reused_while_the_speed_changes_along_a_slew(sky):
    # with aberration the query's cone widens with the speed, which changes every frame: the wide
    # cone's rows are still reused while the new cone lies inside it (a tree query every ~20
    # frames here, not every frame), and every frame's stars are the brute-force selection over
    # the whole aberrated catalogue, brightest first
    cam = Camera.preset("paper")
    start = Rotation.from_rotvec([-0.9, 0.4, 2.0])
    axis = np.array([0.0, 0.6, 0.8])
    fresh = Sky(sky.stars)
    queries = []
    tree = fresh._tree
    fresh._tree = type("Counting", (), {"query_ball_point": lambda self, *a, **k: (
        queries.append(1), tree.query_ball_point(*a, **k))[1]})()
    u = np.array(fresh.stars.unit_icrf)
    for k in range(80):
        att = start * Rotation.from_rotvec(axis * np.radians(0.05 * k))
        vel = np.array([2.9e4 + 30.0 * np.sin(k), 7.6e3 * np.cos(0.1 * k), 1.0e3])
        got = fresh.stars_in_view(att, cam, observer_velocity_icrf_m_s=vel)
        xy = cam.project(att.apply(aberrate(u, vel)))
        keep = np.isfinite(xy[:, 0]) & cam.in_image(xy, -3.0)
        order = np.argsort(fresh.stars.mag[keep], kind="stable")
        np.testing.assert_array_equal(got.ids, fresh.stars.ids[keep][order])
        np.testing.assert_allclose(got.xy, xy[keep][order], atol=1e-9)
    assert 2 <= len(queries) <= 8  # 4 deg of slew against a 1 deg margin


def test_aberration_moves_stars_by_v_over_c_toward_apex():
    v = np.array([30_000.0, 0, 0])
    u = np.array([[0, 1.0, 0], [0, 0, 1.0], [np.cos(1.0), np.sin(1.0), 0]])
    out = aberrate(u, v)
    beta = 30_000.0 / SPEED_OF_LIGHT_M_S
    shift = np.arccos(np.clip(np.sum(out * u, axis=1), -1, 1))
    np.testing.assert_allclose(shift[:2], beta, rtol=1e-4)
    np.testing.assert_allclose(shift[2], beta * np.sin(1.0), rtol=1e-3)
    assert np.all(out[:, 0] > u[:, 0])  # toward the apex (+x)


def test_aberration_in_stars_in_view_shifts_pixels(sky):
    cam = Camera.preset("paper")
    att = Rotation.random(random_state=3)
    vel_icrf = att.inv().apply([30_000.0, 0, 0])  # along sensor +x, perpendicular to the boresight
    a = sky.stars_in_view(att, cam)
    b = sky.stars_in_view(att, cam, observer_velocity_icrf_m_s=vel_icrf)
    common, ia, ib = np.intersect1d(a.ids, b.ids, return_indices=True)
    dx = b.xy[ib, 0] - a.xy[ia, 0]
    expected = cam.focal_length_px * 30_000.0 / SPEED_OF_LIGHT_M_S
    np.testing.assert_allclose(dx, expected, rtol=0.02)


def test_earth_velocity_against_jpl_de421():
    from pathlib import Path

    import skyfield_data
    from skyfield.api import load_file

    eph = load_file(str(Path(skyfield_data.__file__).parent / "data" / "de421.bsp"))
    from skyfield.api import load as sf_load

    ts = sf_load.timescale(builtin=True)
    for jd in (2460000.5, 2461041.5, 2461200.25):
        t = ts.tt_jd(jd)
        ref = (eph["earth"].at(t).velocity.km_per_s - eph["sun"].at(t).velocity.km_per_s) * 1e3
        got = earth_velocity_icrf_m_s(jd)
        assert np.linalg.norm(got - ref) < 0.01 * np.linalg.norm(ref)


def _env(sun, earth=(0, 0, -1.0), moon=(0, -1.0, 0), earth_r=1.2, sunlit=1.0):
    return BodyEnvironment(np.array(sun, float), np.array(moon, float), np.array(earth, float),
                           4.65e-3, 4.5e-3, earth_r, sunlit)


def test_sun_exclusion_and_eclipse():
    cam = Camera.preset("paper")
    att = Rotation.identity()
    excl = Exclusion(sun_rad=np.deg2rad(40))
    near = _env([np.sin(np.deg2rad(30)), 0, np.cos(np.deg2rad(30))])
    far = _env([np.sin(np.deg2rad(50)), 0, np.cos(np.deg2rad(50))])
    st = bright_body_check(att, cam, near, excl)
    assert st.sun.excluded and st.blinded_by == "sun"
    assert st.sun.boresight_angle_rad == pytest.approx(np.deg2rad(30))
    assert not bright_body_check(att, cam, far, excl).sun.excluded
    eclipsed = _env([np.sin(np.deg2rad(30)), 0, np.cos(np.deg2rad(30))], sunlit=0.0)
    assert not bright_body_check(att, cam, eclipsed, excl).sun.excluded


def test_earth_exclusion_is_limb_aware():
    cam = Camera.preset("paper")
    excl = Exclusion(earth_limb_rad=np.deg2rad(20))
    centre = [np.sin(np.deg2rad(80)), 0, np.cos(np.deg2rad(80))]  # centre 80 deg off the boresight
    big = bright_body_check(Rotation.identity(), cam, _env([-1, 0, 0], earth=centre, earth_r=np.deg2rad(65)), excl)
    small = bright_body_check(Rotation.identity(), cam, _env([-1, 0, 0], earth=centre, earth_r=np.deg2rad(50)), excl)
    assert big.earth.limb_angle_rad == pytest.approx(np.deg2rad(15))
    assert big.earth.excluded and not small.earth.excluded
    assert big.blinded_by == "earth"


def test_bad_attitude_raises(sky):
    cam = Camera.preset("paper")
    bad = None  # scipy refuses NaN quaternions itself; a non-Rotation must be refused too
    with pytest.raises(ValueError, match="sensor_from_icrf"):
        sky.stars_in_view(bad, cam)
    with pytest.raises(ValueError, match="observer_velocity"):
        sky.stars_in_view(Rotation.identity(), cam, observer_velocity_icrf_m_s=np.array([np.inf, 0, 0]))



def test_the_attitude_as_a_matrix_gives_the_same_sky_and_a_non_rotation_is_refused(sky):
    cam = Camera.preset("paper")
    att = Rotation.random(random_state=3)
    env = BodyEnvironment(np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, -1.0]))
    a, b = sky.stars_in_view(att, cam), sky.stars_in_view(att.as_matrix(), cam)
    assert list(a.ids) == list(b.ids) and np.array_equal(a.xy, b.xy)
    assert bright_body_check(att.as_matrix(), cam, env).sun.boresight_angle_rad == \
        bright_body_check(att, cam, env).sun.boresight_angle_rad
    for bad in (np.eye(3) * 2.0, np.eye(4), np.full((3, 3), np.nan)):
        with pytest.raises(ValueError, match="sensor_from_icrf as a matrix must be a finite .3, 3. rotation"):
            sky.stars_in_view(bad, cam)
        with pytest.raises(ValueError, match="rotation matrix"):
            bright_body_check(bad, cam, env)


_MJCF = """
<mujoco>
  <worldbody>
    <body name="bus" pos="0 0 0">
      <geom name="panel" type="box" size="0.5 0.5 0.01" pos="0 0 1"/>
      <site name="tracker" pos="0 0 0"/>
    </body>
  </worldbody>
</mujoco>
"""


def test_occlusion_by_a_box_with_mujoco_rays():
    import mujoco

    model = mujoco.MjModel.from_xml_string(_MJCF)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    site = data.site("tracker").xpos.copy()
    dirs = np.array([[0, 0, 1.0], [0.3, 0.2, 1.0], [0, 0, -1.0], [1.0, 0, 0.5], [0.49, 0, 1.0]])
    hit = occluded(model, data, site, dirs)
    assert hit.tolist() == [True, True, False, False, True]
    # geometry test: a ray is blocked exactly when it crosses z = 1 inside |x|, |y| < 0.5
    rng = np.random.default_rng(0)
    d = rng.normal(size=(500, 3))
    with np.errstate(divide="ignore", invalid="ignore"):
        t = 0.99 / d[:, 2]
    expect = (t > 0) & (np.abs(d[:, 0] * t) < 0.5) & (np.abs(d[:, 1] * t) < 0.5)
    margin = (np.abs(np.abs(d[:, 0] * t) - 0.5) > 0.02) & (np.abs(np.abs(d[:, 1] * t) - 0.5) > 0.02)
    got = occluded(model, data, site, d)
    assert np.array_equal(got[margin], expect[margin])
