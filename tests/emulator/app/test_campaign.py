"""Monte Carlo campaigns: seeded dispersions, pre-flight validation, executors, metrics, report."""

from __future__ import annotations

import dataclasses
import math
import tomllib
import zlib
from pathlib import Path

import numpy as np
import pytest
from scipy import stats
from scipy.spatial.transform import Rotation

from emulator.app.campaign import (
    CampaignError,
    campaign_from_dict,
    draw_runs,
    load_campaign,
    parameter_seed,
    run_campaign,
    scenario_seed,
)
from emulator.app.campaign_report import read_table, worst_runs, write_outputs
from emulator.app.campaign_run import (
    METRICS,
    FrameRecord,
    MetricSettings,
    RunSpec,
    run_one,
    summarize,
)

ROOT = Path(__file__).resolve().parents[3]
CAMPAIGN_DATA = ROOT / "tests" / "data" / "campaign"


def _campaign(runs=20, dispersions=(), **extra):
    base = {"name": "unit", "duration_s": 1.0, "spacecraft": {"gravity_gradient": False}}
    return campaign_from_dict({"scenario": base, "runs": runs, "seed": 42, "dispersion": list(dispersions), **extra})


INERTIA_SCALE = {"parameter": "spacecraft.inertia_kg_m2[0][0]", "distribution": "normal", "mean": 1.0,
                 "std": 0.05, "apply": "scale"}
RATE_ADD = {"parameter": "spacecraft.initial_rate_deg_s", "distribution": "uniform", "low": -0.2, "high": 0.2,
            "apply": "add"}
MOUNT = {"parameter": "spacecraft.tracker_body_from_sensor_xyzw", "distribution": "normal", "mean": 0.0,
         "std": 0.05, "apply": "rotate_deg"}
NOISE = {"parameter": "tracker.read_noise_e", "distribution": "choice", "values": [5.0, 10.0, 20.0],
         "weights": [0.5, 0.3, 0.2]}


# ------------------------------------------------------------------------------ seeds
def test_seeds_are_63_bit_and_distinct_per_run_and_parameter():
    seeds = {scenario_seed(7, i) for i in range(500)} | {parameter_seed(7, i, "a.b") for i in range(500)}
    assert len(seeds) == 1000
    assert all(0 <= s < 2**63 for s in seeds)
    # the derivation is the documented SeedSequence one
    ss = np.random.SeedSequence(7, spawn_key=(3, 1, zlib.crc32(b"a.b")))
    assert parameter_seed(7, 3, "a.b") == int(ss.generate_state(1, np.uint64)[0]) >> 1


def test_a_run_redrawn_alone_equals_the_same_run_in_the_campaign():
    camp = _campaign(runs=30, dispersions=[INERTIA_SCALE, RATE_ADD, MOUNT, NOISE])
    all_runs = draw_runs(camp)
    alone = draw_runs(camp, [17])[0]
    assert alone.scenario == all_runs[17].scenario
    assert alone.params == all_runs[17].params
    assert all_runs[17].scenario != all_runs[18].scenario


def test_reordering_or_removing_dispersions_keeps_the_other_draws():
    a = _campaign(dispersions=[INERTIA_SCALE, RATE_ADD, NOISE]).run_spec(5)
    b = _campaign(dispersions=[NOISE, INERTIA_SCALE]).run_spec(5)
    assert a.params[INERTIA_SCALE["parameter"]] == b.params[INERTIA_SCALE["parameter"]]
    assert a.params[NOISE["parameter"]] == b.params[NOISE["parameter"]]


def test_draws_follow_their_distributions():
    camp = _campaign(runs=1000, dispersions=[INERTIA_SCALE, RATE_ADD, NOISE])
    specs = [camp.run_spec(i) for i in range(camp.runs)]
    scale = np.array([s.params[INERTIA_SCALE["parameter"]] for s in specs])
    assert stats.kstest(scale, "norm", args=(1.0, 0.05)).pvalue > 1e-3
    rate = np.array([s.params[RATE_ADD["parameter"]] for s in specs])
    assert rate.shape == (1000, 3)
    for k in range(3):
        assert stats.kstest(rate[:, k], "uniform", args=(-0.2, 0.4)).pvalue > 1e-3
    # components are independent draws, not one draw repeated
    assert abs(np.corrcoef(rate[:, 0], rate[:, 1])[0, 1]) < 0.1
    noise = [s.params[NOISE["parameter"]] for s in specs]
    counts = [noise.count(v) for v in (5.0, 10.0, 20.0)]
    assert stats.chisquare(counts, [500, 300, 200]).pvalue > 1e-3


def test_apply_modes_change_the_scenario_as_documented():
    camp = _campaign(dispersions=[INERTIA_SCALE, RATE_ADD, MOUNT, NOISE])
    spec = camp.run_spec(0)
    sc = spec.scenario["spacecraft"]
    s = spec.params[INERTIA_SCALE["parameter"]]
    assert sc["inertia_kg_m2"][0][0] == pytest.approx(12.0 * s, rel=1e-15)  # default inertia I_xx = 12
    assert sc["inertia_kg_m2"][1][1] == 10.0 and sc["inertia_kg_m2"][0][1] == 0.30
    assert sc["initial_rate_deg_s"] == pytest.approx(spec.params[RATE_ADD["parameter"]])  # base rate is zero
    # the mounting error is a rotation of the drawn size away from the default mounting (180 deg about +X)
    drawn = np.radians(spec.params[MOUNT["parameter"]])
    nominal = Rotation.from_quat([1.0, 0.0, 0.0, 0.0])
    got = Rotation.from_quat(sc["tracker_body_from_sensor_xyzw"])
    assert (nominal.inv() * got).magnitude() == pytest.approx(np.linalg.norm(drawn), rel=1e-9)
    assert spec.scenario["tracker"]["read_noise_e"] == spec.params[NOISE["parameter"]]
    assert spec.scenario["seed"] == scenario_seed(42, 0)
    assert "inertia_kg_m2" not in camp.scenario.get("spacecraft", {})  # the base is not mutated


# ---------------------------------------------------------------------------- bad input
def test_negative_inertia_is_rejected_before_any_run_naming_parameter_and_draw():
    disp = {"parameter": "spacecraft.inertia_kg_m2[0][0]", "distribution": "normal", "mean": 12.0, "std": 10.0}
    camp = _campaign(runs=100, dispersions=[disp, NOISE])
    first_bad = next(i for i in range(100) if camp.run_spec(i).params[disp["parameter"]] <= 0)
    value = camp.run_spec(first_bad).params[disp["parameter"]]
    calls = []
    with pytest.raises(CampaignError) as info:
        run_campaign(camp, workers=1, progress=False, run_fn=lambda spec: calls.append(spec))
    msg = str(info.value)
    assert calls == []
    assert f"run {first_bad} " in msg
    assert "'spacecraft.inertia_kg_m2[0][0]'" in msg and repr(value) in msg
    assert "tracker.read_noise_e" not in msg  # the innocent dispersion is not blamed
    assert "positive definite" in msg


@pytest.mark.parametrize(("change", "needle"), [
    ({"runs": 0}, "runs must be"),
    ({"seed": -1}, "seed must be"),
    ({"mode": "sideways"}, "mode must be one of"),
    ({"bogus": 1}, "unknown key"),
    ({"dispersion": [{"parameter": "tracker.mag_limit", "distribution": "cauchy"}]}, "distribution must be one of"),
    ({"dispersion": [{"parameter": "tracker.mag_limit", "distribution": "normal", "std": -1.0}]}, "std >= 0"),
    ({"dispersion": [{"parameter": "tracker.mag_limit", "distribution": "uniform", "low": 2.0, "high": 1.0}]},
     "low <= high"),
    ({"dispersion": [{"parameter": "tracker.mag_limit", "distribution": "choice", "values": []}]}, "non-empty"),
    ({"dispersion": [{"parameter": "tracker..x", "distribution": "normal"}]}, "dotted key"),
    ({"dispersion": [{"parameter": "tracker.mag_limit", "distribution": "normal", "apply": "multiply"}]},
     "apply must be one of"),
    ({"metrics": {"settle_deg": 0.0}}, "settle_deg"),
])
def test_bad_campaign_files_are_rejected_naming_the_key(change, needle):
    data = {"scenario": {"name": "x"}, "runs": 3, "seed": 1, **change}
    with pytest.raises(CampaignError, match=needle):
        campaign_from_dict(data)


def test_out_of_range_sensor_value_is_rejected_before_start():
    disp = {"parameter": "tracker.psf_sigma_px", "distribution": "normal", "mean": 1.0, "std": 0.4, "apply": "scale"}
    camp = _campaign(runs=200, dispersions=[disp])
    # the base is the paper camera's PSF sigma (1.0 px); the sensor model accepts [0.3, 50] px
    assert camp.run_spec(0).scenario["tracker"]["psf_sigma_px"] == pytest.approx(camp.run_spec(0).params[
        "tracker.psf_sigma_px"])
    with pytest.raises(CampaignError, match=r"'tracker.psf_sigma_px' drew .*psf_sigma_px must be in \[0.3, 50\]"):
        draw_runs(camp)


def test_invalid_dispersed_tracker_value_is_rejected_before_start():
    disp = {"parameter": "tracker.exposure_s", "distribution": "uniform", "low": 0.05, "high": 0.5}
    mag = {"parameter": "tracker.mag_limit", "distribution": "normal", "std": 0.1, "apply": "add"}  # base: default
    with pytest.raises(CampaignError, match=r"'tracker.exposure_s' drew .*exposure_s .* must not exceed interval_s"):
        draw_runs(_campaign(runs=10, dispersions=[disp, mag]))


# ------------------------------------------------------------------------------ metrics
def _rec(t, valid, mode="TRACKING", err=math.nan, pointing=math.nan, rate=0.0):
    return FrameRecord(t_s=t, valid=valid, mode=mode, error_arcsec=err, pointing_error_arcsec=pointing, rate_deg_s=rate)


def test_summary_metrics_on_a_hand_built_run():
    recs = [
        _rec(0.0, False, "LOST_IN_SPACE", rate=0.3),
        _rec(0.1, False, "LOST_IN_SPACE", rate=0.2),
        _rec(0.2, True, err=30.0, pointing=900.0, rate=0.1),
        _rec(0.3, True, err=10.0, pointing=200.0),
        _rec(0.4, False, "TRACKING", pointing=500.0),
        _rec(0.5, False, "LOST_IN_SPACE", pointing=350.0),   # loss of lock 1
        _rec(0.6, True, err=20.0, pointing=100.0),
        _rec(0.7, False, "LOST_IN_SPACE", pointing=50.0),     # loss of lock 2
        _rec(0.8, True, err=5.0, pointing=40.0),
    ]
    closed = summarize(recs, MetricSettings(settle_deg=0.1, settle_arcsec=25.0), closed_loop=True)
    assert closed["acquisition_time_s"] == 0.2
    assert closed["error_final_arcsec"] == 5.0
    assert closed["error_p95_arcsec"] == pytest.approx(np.percentile([30, 10, 20, 5], 95))
    assert closed["time_valid_pct"] == pytest.approx(100 * 4 / 9)
    assert closed["loss_of_lock_count"] == 2
    assert closed["settle_time_s"] == 0.5  # 350 arcsec <= 360 from t = 0.5 s on
    assert closed["pointing_error_final_arcsec"] == 40.0
    assert closed["max_rate_deg_s"] == 0.3
    assert closed["n_frames"] == 9
    opened = summarize(recs, MetricSettings(settle_deg=0.1, settle_arcsec=25.0), closed_loop=False)
    assert opened["settle_time_s"] == 0.8  # the last invalid frame is at 0.7 s
    assert math.isnan(opened["pointing_error_final_arcsec"])
    assert set(closed) == set(METRICS)


def test_a_run_that_never_acquires_has_nan_times():
    m = summarize([_rec(0.1 * k, False, "LOST_IN_SPACE") for k in range(5)], MetricSettings(), closed_loop=False)
    assert math.isnan(m["acquisition_time_s"]) and math.isnan(m["settle_time_s"]) and m["time_valid_pct"] == 0.0


# ------------------------------------------------------------- the reference flight computer
def _hold_campaign(duration_s: float = 1.6):
    """The campaign test scene held in place by the reference flight computer (no target given)."""
    base = tomllib.loads((CAMPAIGN_DATA / "short-slew-scenario.toml").read_text())
    base["flight_computer"] = {"kind": "reference", "controller": "hold"}
    return campaign_from_dict({"name": "hold", "scenario": base, "runs": 1, "seed": 11, "duration_s": duration_s})


def test_a_closed_loop_run_flies_the_reference_obc_told_only_the_nominal_mounting():
    """The flight computer sets the *nominal* mounting (180 deg about X) on the tracker and holds
    the first attitude it measures through it. A true mounting turned by 0.05 deg about the sensor
    x axis (cross-boresight) makes its body estimate wrong by exactly that rotation, so the true
    body sits 0.05 deg = 180 arcsec from the held target: M_nom R_x(d) M_nom^-1 has angle d (well
    inside the 0.1 deg settle tolerance, so both runs settle at once)."""
    camp = _hold_campaign()
    finals = {}
    for delta_deg in (0.0, 0.05):
        spec = camp.run_spec(0)
        mount = Rotation.from_quat([1.0, 0.0, 0.0, 0.0]) * Rotation.from_rotvec(np.radians([delta_deg, 0.0, 0.0]))
        spec.scenario.setdefault("spacecraft", {})["tracker_body_from_sensor_xyzw"] = mount.as_quat().tolist()
        result = run_one(spec)
        assert result.status == "ok", result.traceback
        finals[delta_deg] = result.metrics
    assert finals[0.05]["pointing_error_final_arcsec"] == pytest.approx(180.0, abs=30.0)
    assert finals[0.0]["pointing_error_final_arcsec"] < 30.0
    for m in finals.values():  # the flight computer holds from its first cycle on, and never loses lock
        assert m["n_frames"] == 9 and m["time_valid_pct"] == 100.0 and m["settle_time_s"] == pytest.approx(0.2)
        assert m["max_rate_deg_s"] < 0.01
    from firmware_bridge.memory_link import open_names

    assert open_names() == []  # every in-process link closed after the run


def test_an_open_loop_run_has_no_flight_computer_and_no_pointing():
    camp = campaign_from_dict({"scenario": "short-slew-scenario.toml", "runs": 1, "seed": 3, "duration_s": 0.6,
                               "mode": "open_loop"}, base_dir=CAMPAIGN_DATA)
    result = run_one(camp.run_spec(0))
    assert result.status == "ok", result.traceback
    m = result.metrics
    assert m["n_frames"] == 4 and math.isnan(m["pointing_error_final_arcsec"])
    assert m["max_rate_deg_s"] < 1e-3  # nothing commands the wheels: the spacecraft stays put
    assert m["time_valid_pct"] == 100.0 and m["error_p95_arcsec"] < 60.0


# ------------------------------------------------------------------------- failing runs
def _explode_in_run_3(spec: RunSpec):
    if spec.run == 3:
        raise RuntimeError(f"injected failure in run {spec.run}")
    return _fast_metrics(spec)


def _fast_metrics(spec: RunSpec):
    """A stand-in run function (no rendering) whose metrics are a pure function of the spec."""
    from emulator.app.campaign_run import RunResult

    rng = np.random.default_rng(spec.scenario_seed)
    metrics = {m: float(rng.uniform()) for m in METRICS}
    return RunResult(run=spec.run, campaign_seed=spec.campaign_seed, scenario_seed=spec.scenario_seed, status="ok",
                     metrics=metrics, params=spec.params, parameter_seeds=spec.parameter_seeds)


@pytest.mark.parametrize("workers", [1, 2])
def test_a_failing_run_is_reported_with_seed_and_traceback_and_the_rest_complete(tmp_path, workers):
    camp = _campaign(runs=8, dispersions=[NOISE])
    result = run_campaign(camp, workers=workers, progress=False, run_fn=_explode_in_run_3)
    assert [r.run for r in result.results] == list(range(8))
    assert [r.run for r in result.failed] == [3]
    bad = result.failed[0]
    assert bad.scenario_seed == scenario_seed(42, 3)
    assert "RuntimeError: injected failure in run 3" in bad.error
    assert "_explode_in_run_3" in bad.traceback
    assert all(r.status == "ok" for r in result.results if r.run != 3)
    paths = write_outputs(result, tmp_path, campaign_path="c.toml")
    report = (tmp_path / "report.md").read_text()
    assert "### run 3: RuntimeError: injected failure in run 3" in report
    assert f"scenario seed {scenario_seed(42, 3)}" in report and "_explode_in_run_3" in report
    assert "`stemu campaign c.toml --only 3`" in report
    rows = read_table(tmp_path / "runs.csv")
    assert [r["status"] for r in rows].count("failed") == 1 and tmp_path / "histograms.png" in paths


def test_an_exception_inside_the_simulation_becomes_a_failed_result():
    spec = _campaign(runs=1).run_spec(0)
    spec.scenario["tracker"] = {"identifier": "no_such_identifier"}
    result = run_one(spec)
    assert result.status == "failed" and "no_such_identifier" in result.error
    assert "Traceback" in result.traceback and all(math.isnan(result.metrics[m]) for m in METRICS)


def test_table_round_trips_exactly_and_worst_runs_sort_nan_first(tmp_path):
    camp = _campaign(runs=6, dispersions=[RATE_ADD])
    result = run_campaign(camp, workers=1, progress=False, run_fn=_fast_metrics)
    paths = write_outputs(result, tmp_path)
    rows = read_table(tmp_path / "runs.csv")
    try:
        import pyarrow.parquet as pq
    except ImportError:  # Parquet is optional: without pyarrow only the CSV is written
        assert not (tmp_path / "runs.parquet").exists()
    else:
        assert tmp_path / "runs.parquet" in paths
        table = pq.read_table(tmp_path / "runs.parquet").to_pylist()
        assert [repr(r) for r in table] == [repr(r) for r in result.metrics_table()]
    for row, r in zip(rows, result.results, strict=True):
        assert row["acquisition_time_s"] == r.metrics["acquisition_time_s"]  # repr round trip, bit exact
        assert row["spacecraft.initial_rate_deg_s[2]"] == r.params["spacecraft.initial_rate_deg_s"][2]
    res = list(result.results)
    res[2] = dataclasses.replace(res[2], metrics={**res[2].metrics, "error_p95_arcsec": math.nan})
    order = [r.run for r in worst_runs(res, "error_p95_arcsec", k=6)]
    by_value = sorted((r for r in res if r.run != 2), key=lambda r: -r.metrics["error_p95_arcsec"])
    assert order == [2] + [r.run for r in by_value]  # never-computed first, then largest first
    low = [r.run for r in worst_runs(res, "time_valid_pct", k=6)]
    assert low == [r.run for r in sorted(res, key=lambda r: r.metrics["time_valid_pct"])]  # lower is worse


# ----------------------------------------------------------- executors give the same rows
# Dask's scheduler serves HTTP on 8787, or warns and takes another port when something else on the
# machine holds it (another suite's cluster, a neighbour's), leaking the socket of its failed try
# (distributed.node.start_http_server); both warnings are about the machine, not the run.
@pytest.mark.filterwarnings("ignore:Port 8787 is already in use:UserWarning")
@pytest.mark.filterwarnings("ignore:unclosed <socket.socket:ResourceWarning")
def test_ten_run_campaign_is_identical_locally_and_on_a_dask_local_cluster():
    camp = load_campaign(CAMPAIGN_DATA / "short-slew.toml")
    assert camp.runs == 10
    local = run_campaign(camp, workers=2, progress=False)
    dask = run_campaign(camp, executor="dask", dask_address="local", workers=2, progress=False)
    assert not local.failed, [r.traceback for r in local.failed]
    rows_local, rows_dask = local.metrics_table(), dask.metrics_table()
    assert [repr(r) for r in rows_local] == [repr(r) for r in rows_dask]  # bit for bit, nan == nan
    assert local.digest() == dask.digest()
    assert dask.executor == "dask:local" and dask.workers == 2
    # the campaign did something: runs differ from one another and the tracker locked
    assert len({r["error_p95_arcsec"] for r in rows_local}) == 10
    assert all(r["time_valid_pct"] > 0 for r in rows_local)


# -------------------------------------------------------------------------------- CLI
def _tiny_campaign_file(tmp_path: Path, runs: int = 2) -> Path:
    path = tmp_path / "tiny.toml"
    scenario = (CAMPAIGN_DATA / "short-slew-scenario.toml").as_posix()
    path.write_text(f'name = "tiny"\nscenario = "{scenario}"\nruns = {runs}\nseed = 5\nduration_s = 0.4\n\n'
                    '[[dispersion]]\nparameter = "tracker.read_noise_e"\ndistribution = "choice"\n'
                    'values = [5.0, 20.0]\n')
    return path


def test_cli_writes_table_and_report_and_only_reruns_one_run_identically(tmp_path, capsys):
    import argparse

    from emulator.app.campaign import cli_campaign
    from emulator.app.cli import main

    path = _tiny_campaign_file(tmp_path)
    out = tmp_path / "out"
    assert main(["campaign", str(path), "--workers", "1", "--out", str(out)]) == 0
    rows = read_table(out / "runs.csv")
    assert [r["run"] for r in rows] == [0, 1] and all(r["status"] == "ok" for r in rows)
    report = (out / "report.md").read_text()
    assert f"`stemu campaign {path} --only" in report and (out / "histograms.png").stat().st_size > 0
    capsys.readouterr()
    args = argparse.Namespace(campaign=str(path), dask=None, workers=None, out=None, only=1)
    assert cli_campaign(args) == 0
    printed = capsys.readouterr().out
    assert "run 1" in printed and f"scenario seed {scenario_seed(5, 1)}" in printed
    assert f"error_p95_arcsec: {rows[1]['error_p95_arcsec']!r}" in printed  # the same numbers, alone


@pytest.mark.parametrize(("body", "needles"), [
    ('scenario = "short-slew-scenario.toml"\nruns = 2\nseed = 1\nbogus = 3\n', ["bad.toml", "'bogus'"]),
    ('scenario = "short-slew-scenario.toml"\nruns = 2\nseed = 1\n[set]\n"tracker.device" = "st16"\n',
     ["bad.toml", "short-slew-scenario.toml", "tracker.device = 'st16'", "Sagitta", "open_loop"]),
    ('scenario = "short-slew-scenario.toml"\nruns = 2\nseed = 1\n[set]\n"tracker.interval_s" = -1.0\n',
     ["bad.toml", "short-slew-scenario.toml", "interval_s"]),
    ('scenario = "short-slew-scenario.toml"\nruns = 2\n', ["bad.toml", "missing key 'seed'"]),
    ('scenario = "short-slew-scenario.toml"\nruns = [2\n', ["bad.toml"]),
])
def test_a_bad_campaign_or_scenario_file_is_one_line_naming_file_and_key(tmp_path, capsys, body, needles):
    from emulator.app.cli import main

    path = tmp_path / "bad.toml"
    path.write_text(body.replace("short-slew-scenario.toml", (CAMPAIGN_DATA / "short-slew-scenario.toml").as_posix()))
    assert main(["campaign", str(path), "--workers", "1", "--out", str(tmp_path / "out")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err  # one line, no traceback
    for needle in needles:
        assert needle in err[0]
    assert not (tmp_path / "out").exists()  # nothing ran
