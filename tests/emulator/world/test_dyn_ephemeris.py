"""Analytic Sun and Moon against JPL DE421 (skyfield + the de421.bsp shipped by skyfield-data)."""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pytest
import skyfield_data
from skyfield.api import load, load_file

from emulator.world import earth_velocity_icrf_m_s, moon_position_icrf_m, sun_position_icrf_m
from emulator.world.timescale import check_in_range, gmst_rad

DE421 = Path(skyfield_data.__file__).parent / "data" / "de421.bsp"
LO = datetime(1950, 1, 1, tzinfo=UTC).timestamp()
HI = datetime(2050, 12, 31, tzinfo=UTC).timestamp()


@pytest.fixture(scope="module")
def de421():
    eph = load_file(str(DE421))
    ts = load.timescale(builtin=True)
    unix = np.sort(np.random.default_rng(421).uniform(LO, HI, 2000))
    t = ts.from_datetimes([datetime.fromtimestamp(u, tz=UTC) for u in unix])
    earth = eph["earth"].at(t)
    sun = eph["sun"].at(t).position.m - earth.position.m
    moon = eph["moon"].at(t).position.m - earth.position.m
    eph.close()  # (left open, its file's ResourceWarning surfaced in whichever later test the collector ran)
    return unix, sun.T, moon.T, earth.velocity.m_per_s.T, ts, t


def _angle_deg(a, b):
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), np.sum(a * b, axis=1)))


def test_sun_direction_within_0p1_deg_1950_2050(de421):
    unix, sun, _, _, _, _ = de421
    mine = np.array([sun_position_icrf_m(u) for u in unix])
    err = _angle_deg(mine, sun)
    assert err.max() < 0.02  # measured 0.010 deg; requirement 0.1 deg
    np.testing.assert_allclose(np.linalg.norm(mine, axis=1), np.linalg.norm(sun, axis=1), rtol=2e-4)


def test_moon_direction_within_0p1_deg_1950_2050(de421):
    unix, _, moon, _, _, _ = de421
    mine = np.array([moon_position_icrf_m(u) for u in unix])
    err = _angle_deg(mine, moon)
    assert err.max() < 0.05  # measured 0.033 deg; requirement 0.1 deg
    np.testing.assert_allclose(np.linalg.norm(mine, axis=1), np.linalg.norm(moon, axis=1), rtol=5e-4)


def test_earth_velocity_good_for_annual_aberration(de421):
    unix, _, _, v_earth, _, _ = de421
    mine = np.array([earth_velocity_icrf_m_s(u) for u in unix[::4]])
    err = np.linalg.norm(mine - v_earth[::4], axis=1)
    assert err.max() < 40.0  # m/s, i.e. < 0.03 arcsec of aberration
    assert np.all(np.linalg.norm(mine, axis=1) > 29e3)


def test_gmst_matches_skyfield(de421):
    unix, _, _, _, _, t = de421
    # where UTC is kept within 0.9 s of UT1 by leap seconds and UT1 is measured (1972-2024)
    keep = (unix > datetime(1972, 1, 1, tzinfo=UTC).timestamp()) & (
        unix < datetime(2024, 1, 1, tzinfo=UTC).timestamp()
    )
    mine = np.array([gmst_rad(u) for u in unix[keep]])
    ref = np.radians(t.gmst[keep] * 15.0)
    diff = np.angle(np.exp(1j * (mine - ref)))
    # UT1 - UTC (not modelled) is the whole difference: at most 0.9 s of Earth rotation
    assert np.max(np.abs(diff)) < 0.95 * 7.2921e-5


def test_out_of_range_epoch_rejected():
    check_in_range(LO)
    with pytest.raises(ValueError, match="epoch_utc.*1950-01-01 .. 2050-12-31"):
        check_in_range(LO - 1.0)
    with pytest.raises(ValueError, match="epoch_utc"):
        check_in_range(HI + 2 * 86400.0)
