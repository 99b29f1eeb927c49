"""A 60 s gyro-only coast inside the emulator, then reacquisition (closed loop, lockstep).

The shipped ``gyro-slew`` spacecraft and gyro, holding its start attitude; the tracker is
blinded by the Sun (timeline ``sun_in_fov``) from 25 s to 85 s, so for 60 s every frame is
invalid and the reference flight computer's MEKF runs on the STIM210 alone. The drift of its
attitude against ``/truth`` over the coast is compared with the analytic prediction from the
configured ARW, flicker bias instability and RRW plus the filter's uncertainty at the start of
the coast (``tests/emulator/sensor/test_gyro_coast.py`` checks the same prediction over 40
seeds; one closed-loop run is one draw, so here each axis must lie within 3 sigma and the
three together within the chi-square(3) 99.9 % bound). Then the tracker reacquires, the filter
takes Solutions again and the pointing returns below 30 arcsec.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from emulator.app.session import run_session
from emulator.sim.scenario import scenario_from_dict

ROOT = Path(__file__).resolve().parents[3]
ARCSEC = math.pi / 180 / 3600
BLIND_FROM_S, COAST_S = 25.0, 60.0


def _flicker_drift_variance(b: float, t: float, band_s: tuple[float, float]) -> float:
    import importlib.util

    path = ROOT / "tests" / "emulator" / "sensor" / "test_gyro_coast.py"
    spec = importlib.util.spec_from_file_location("coast", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.flicker_drift_variance(b, t, band_s)


def fly_coast(_out, coast_s: float) -> tuple:
    """The closed-loop flight (in process, lockstep; a background job, ``tests/background_jobs.py``):
    (scenario, timed-out message, one row per frame)."""
    data = tomllib.loads((ROOT / "scenarios" / "gyro-slew.toml").read_text())
    data["name"], data["duration_s"] = "gyro-coast", BLIND_FROM_S + coast_s + 10.0
    data["flight_computer"].pop("inertia_scale")
    data["timeline"] = [{"t_s": BLIND_FROM_S, "event": "sun_in_fov", "duration_s": coast_s}]
    scenario = scenario_from_dict(data, "gyro coast")
    obc, rows = [], []

    def on_frame(result, t_out):
        g = obc[0].fc.gyro
        est = Rotation.from_matrix(g.body_from_icrf) if g.mekf.initialised else None
        rows.append((result.truth.t_ns * 1e-9, result.output.valid, result.output.reason,
                     Rotation.from_quat(result.truth.body_from_icrf_xyzw), est, g.mekf.covariance.copy(),
                     g.updates))

    links = {name: f"mem://coast-{name}?baud={460800 if name == 'gyro' else 115200}" for name in scenario.links}
    summary = run_session(scenario, links, "lockstep", obc_in_process=True, print_links=None,
                          on_frame=on_frame, on_obc=obc.append)
    return scenario, summary.loop.timed_out, rows


@pytest.mark.background(fly_coast, COAST_S)
def test_sixty_second_sun_blinding_coasts_on_the_gyro_then_reacquires(background):
    scenario, timed_out, rows = background
    assert timed_out is None
    t = np.array([r[0] for r in rows])
    blind = (t >= BLIND_FROM_S) & (t < BLIND_FROM_S + COAST_S)
    assert all(not r[1] and r[2] == "sun_in_fov" for r, b in zip(rows, blind, strict=True) if b)
    k0 = int(np.flatnonzero(blind)[0]) - 1   # the last Solution the filter took
    k1 = int(np.flatnonzero(blind)[-1])      # the last blinded frame: 60 s later
    assert rows[k1][6] == rows[k0][6]        # no update during the coast
    assert math.isclose(t[k1] - t[k0], COAST_S, abs_tol=1e-6)

    def err(k):
        return (rows[k][4] * rows[k][3].inv()).as_rotvec()  # estimate against truth, body axes

    from emulator.sensor.gyro import GyroErrorConfig

    e = scenario.gyro.errors if scenario.gyro is not None else GyroErrorConfig()
    n = e.arw_deg_sqrt_h * math.pi / 180 / 60
    b = e.bias_instability_deg_h * math.pi / 180 / 3600
    k_rrw = e.rrw_deg_h_sqrt_h * math.pi / 180 / 3600 / 60
    v_flicker = _flicker_drift_variance(b, COAST_S, e.bias_instability_band_s)
    v_coast = n * n * COAST_S + k_rrw**2 * COAST_S**3 / 3 + v_flicker
    p = rows[k0][5]
    start = np.diag(p[:3, :3] - COAST_S * (p[:3, 3:] + p[3:, :3]) + COAST_S**2 * p[3:, 3:])
    sigma = np.sqrt(start + v_coast)
    z = err(k1) / sigma
    assert np.all(np.abs(z) < 3.0), (z, sigma / ARCSEC)
    assert float(z @ z) < chi2.ppf(0.999, 3), z
    assert np.linalg.norm(err(k1)) > 2 * np.linalg.norm(err(k0))  # it did drift on the gyro alone
    # reacquisition: valid frames, the filter takes them, the pointing is back below 30 arcsec
    after = np.flatnonzero(t >= BLIND_FROM_S + COAST_S)
    assert rows[after[0]][1] and rows[-1][6] > rows[k1][6] + 50
    target = rows[0][3]
    pointing = [np.degrees((rows[k][3] * target.inv()).magnitude()) * 3600 for k in after[-30:]]
    assert max(pointing) < 30.0
