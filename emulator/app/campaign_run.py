"""One campaign run: the closed loop of ``stemu run`` in process and in lockstep, and its metrics.

A run is a pure function of its :class:`RunSpec` (no wall clock, no process, no thread), so the
same spec gives the same metrics on any executor.

``closed_loop`` runs fly exactly what ``stemu run`` flies in lockstep
(:func:`emulator.app.session.run_session`: the :class:`~emulator.sim.loop.Simulation`, the
Sagitta and NSP device endpoints, :class:`~firmware_bridge.closed_loop.ClosedLoop`, the
scenario's byte faults), with the reference flight computer
(:mod:`firmware_bridge.reference_obc`) reading and writing the real device bytes over
in-process ``mem://`` links, running in this process as the lockstep counterpart
(:mod:`firmware_bridge.reference_obc.in_process`) instead of as a separate process on ptys.
The flight computer is configured from the *nominal* spacecraft (the campaign's base scenario:
inertia, tracker mounting, wheel axes), as a flight computer knows only its design values, so
dispersed mass properties and mounting show up as pointing error and changed transients.

``open_loop`` runs fly the same loop without a flight computer: no links, the tracker over the
dynamics.
"""

from __future__ import annotations

import itertools
import math
import os
import time
import traceback
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from emulator.frames import ARCSEC_PER_RAD, NS_PER_S, xyzw_from_rotation
from firmware_bridge.registry import link_baud

__all__ = ["METRICS", "FrameRecord", "FrameRecorder", "MetricSettings", "RunResult", "RunSpec", "fly",
           "nominal_obc_config", "run_one", "summarize"]

METRICS = (
    "acquisition_time_s",
    "error_final_arcsec",
    "error_p95_arcsec",
    "time_valid_pct",
    "loss_of_lock_count",
    "settle_time_s",
    "pointing_error_final_arcsec",
    "max_rate_deg_s",
    "n_frames",
)


@dataclass(frozen=True)
class MetricSettings:
    """Tolerances of the settle time (closed loop: pointing; open loop: knowledge)."""

    settle_deg: float = 0.1
    settle_arcsec: float = 60.0
    worst_by: str = "error_p95_arcsec"

    def __post_init__(self) -> None:
        for name in ("settle_deg", "settle_arcsec"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a number > 0, got {v!r}")
        if self.worst_by not in METRICS:
            raise ValueError(f"worst_by must be one of {METRICS}, got {self.worst_by!r}")


@dataclass(frozen=True)
class RunSpec:
    """Everything one run needs (plain, picklable data); see ``emulator.app.campaign``."""

    run: int
    campaign: str
    campaign_seed: int
    scenario: dict
    scenario_seed: int
    mode: str
    params: dict
    parameter_seeds: dict
    metrics: MetricSettings = field(default_factory=MetricSettings)
    nominal: dict | None = None


@dataclass(frozen=True)
class RunResult:
    """The outcome of one run: metrics, or the error and traceback of a run that raised."""

    run: int
    campaign_seed: int
    scenario_seed: int
    status: str
    metrics: dict
    params: dict
    parameter_seeds: dict
    error: str = ""
    traceback: str = ""
    wall_s: float = 0.0

    @classmethod
    def failure(cls, spec: RunSpec, exc: BaseException, tb: str, wall_s: float = 0.0) -> RunResult:
        return cls(run=spec.run, campaign_seed=spec.campaign_seed, scenario_seed=spec.scenario_seed,
                   status="failed", metrics={m: math.nan for m in METRICS}, params=spec.params,
                   parameter_seeds=spec.parameter_seeds, error=f"{type(exc).__name__}: {exc}", traceback=tb,
                   wall_s=wall_s)

    def row(self) -> dict:
        """A flat table row (wall time excluded, so rows compare across executors)."""
        row: dict = {"run": self.run, "scenario_seed": self.scenario_seed, "status": self.status}
        row.update({m: self.metrics[m] for m in METRICS})
        for name, value in self.params.items():
            row.update(_flatten(name, value))
        row["error"] = self.error.splitlines()[0] if self.error else ""
        return row


def _flatten(name: str, value) -> dict:
    if isinstance(value, list | tuple):
        out: dict = {}
        for i, v in enumerate(value):
            out.update(_flatten(f"{name}[{i}]", v))
        return out
    return {name: value}


# ----------------------------------------------------------------------------- frame loop
@dataclass(frozen=True)
class FrameRecord:
    """What the metrics need of one frame."""

    t_s: float
    valid: bool
    mode: str
    error_arcsec: float          # knowledge error of a valid output (nan if invalid)
    pointing_error_arcsec: float  # true body attitude vs the flight computer's target (nan: none)
    rate_deg_s: float             # true body rate magnitude


class FrameRecorder:
    """The loop's ``on_frame`` callback: one :class:`FrameRecord` per frame.

    The pointing error is the true body attitude against the target the flight computer holds
    at the end of the frame's cycle (``obc.target_body_from_icrf``; none while it detumbles or
    before it has one). A frame the timeline dropped is invalid and keeps the previous mode.
    """

    def __init__(self) -> None:
        self.records: list[FrameRecord] = []
        self.obc = None
        self._target_matrix = None
        self._target: Rotation | None = None

    def _current_target(self) -> Rotation | None:
        m = None if self.obc is None else self.obc.target_body_from_icrf
        if m is None:
            return None
        if m is not self._target_matrix:
            self._target_matrix, self._target = m, Rotation.from_matrix(m)
        return self._target

    def __call__(self, result, _t_out_ns: int) -> None:
        out, truth = result.output, result.truth
        target = self._current_target()
        pointing = math.nan
        if target is not None:
            pointing = float((Rotation.from_quat(truth.body_from_icrf_xyzw) * target.inv()).magnitude()
                             * ARCSEC_PER_RAD)
        err = result.error_arcsec
        mode = out.mode if out is not None else (self.records[-1].mode if self.records else "")
        self.records.append(FrameRecord(
            t_s=truth.t_ns / NS_PER_S, valid=bool(out is not None and out.valid), mode=mode,
            error_arcsec=math.nan if err is None else float(err), pointing_error_arcsec=pointing,
            rate_deg_s=math.degrees(float(np.linalg.norm(truth.rate_body_rad_s))),
        ))


_NOMINAL: dict[str, dict] = {}
_LINK_IDS = itertools.count()


def nominal_obc_config(nominal_scenario) -> dict:
    """What the reference flight computer is told of the spacecraft: the nominal design's
    composite inertia, wheel axes and tracker mounting (``obc_config``'s keys)."""
    from emulator.app.session import DEFAULT_WHEEL_PROFILE
    from emulator.sim.loop import spacecraft_config
    from emulator.world import Spacecraft
    from firmware_bridge.endpoints import wheel_config_overrides

    key = repr((nominal_scenario.spacecraft, nominal_scenario.tracker.sensor, nominal_scenario.trackers))
    if key not in _NOMINAL:
        sc = Spacecraft(spacecraft_config(nominal_scenario, wheel_config_overrides(DEFAULT_WHEEL_PROFILE)))
        _NOMINAL[key] = {
            "inertia_kg_m2": np.asarray(sc.inertia_body()).tolist(),
            "wheel_axes_body": [list(w.axis_body) for w in sc.config.wheels],
            "body_from_sensor_xyzw": xyzw_from_rotation(sc.body_from_sensor(nominal_scenario.tracker.sensor)).tolist(),
        }
        if len(nominal_scenario.heads) > 1:  # every head's nominal mount, as obc_config gives them
            _NOMINAL[key]["heads"] = [{"name": h.name, "body_from_sensor_xyzw": xyzw_from_rotation(
                sc.body_from_sensor(h.config.sensor)).tolist()} for h in nominal_scenario.heads]
    return dict(_NOMINAL[key])


def _memory_links(scenario, run: int) -> dict[str, str]:
    """Every link of the scenario (at least ``tracker`` and ``wheels``) as a fresh ``mem://`` pair,
    with the wire rate of the link it replaces, so the lockstep turns are those of ``stemu run``."""
    names = list(scenario.links)
    if "tracker" not in names:
        names.append("tracker")
    if not any(n == "wheels" or (n.startswith("wheel") and n[5:].isdigit()) for n in names):
        names.append("wheels")
    tag = f"campaign-{os.getpid()}-{run}-{next(_LINK_IDS)}"
    out = {}
    for name in names:  # the wire time of the link `stemu run` would open (a pty: 115200 8N1)
        baud = link_baud(scenario.links.get(name, "pty://"), name)
        out[name] = f"mem://{tag}/{name}" + (f"?baud={baud}" if baud else "")
    return out


def fly(scenario, nominal=None, *, closed_loop: bool = True, run: int = 0) -> list[FrameRecord]:
    """Fly ``scenario`` to its end and return its frames.

    ``closed_loop``: the closed loop of ``stemu run`` with the reference flight computer in
    process, configured from ``nominal`` (the design scenario; default ``scenario`` itself);
    ``run`` only names the links. Otherwise open loop: the same loop without links.
    """
    from firmware_bridge.closed_loop import ClosedLoop
    from firmware_bridge.pacing import LockstepPacer

    recorder = FrameRecorder()
    if not closed_loop:
        from emulator.sim.loop import Simulation

        ClosedLoop(Simulation(scenario), None, [], LockstepPacer(), reply="none", on_frame=recorder).run()
        return recorder.records
    from emulator.app.session import run_session

    def attach(obc) -> None:
        recorder.obc = obc

    summary = run_session(scenario, _memory_links(scenario, run), "lockstep", obc="reference",
                          obc_overrides=nominal_obc_config(nominal or scenario), obc_in_process=True,
                          on_obc=attach, on_frame=recorder, print_links=None)
    if summary.loop.timed_out:
        raise RuntimeError(f"the closed loop stopped after {summary.frames} frames: {summary.loop.timed_out}")
    return recorder.records


# -------------------------------------------------------------------------------- metrics
def _settle_time(t: np.ndarray, ok: np.ndarray) -> float:
    """Earliest frame time from which ``ok`` holds for every remaining frame (nan if never)."""
    if len(ok) == 0 or not ok[-1]:
        return math.nan
    bad = np.flatnonzero(~ok)
    return float(t[0] if len(bad) == 0 else t[bad[-1] + 1])


def summarize(records: list[FrameRecord], settings: MetricSettings, closed_loop: bool) -> dict:
    """The run's summary metrics (``METRICS``) from its frames; see ``docs/campaigns.md``."""
    n = len(records)
    t = np.array([r.t_s for r in records])
    valid = np.array([r.valid for r in records], dtype=bool)
    err = np.array([r.error_arcsec for r in records])
    pointing = np.array([r.pointing_error_arcsec for r in records])
    modes = [r.mode for r in records]
    losses = sum(1 for a, b in zip(modes[:-1], modes[1:], strict=True) if a == "TRACKING" and b != "TRACKING")
    good_err = err[valid & np.isfinite(err)]
    if closed_loop:
        ok = np.isfinite(pointing) & (pointing <= settings.settle_deg * 3600.0)
    else:
        ok = valid & np.isfinite(err) & (err <= settings.settle_arcsec)
    return {
        "acquisition_time_s": float(t[valid][0]) if valid.any() else math.nan,
        "error_final_arcsec": float(good_err[-1]) if len(good_err) else math.nan,
        "error_p95_arcsec": float(np.percentile(good_err, 95)) if len(good_err) else math.nan,
        "time_valid_pct": 100.0 * float(valid.mean()) if n else math.nan,
        "loss_of_lock_count": int(losses),
        "settle_time_s": _settle_time(t, ok),
        "pointing_error_final_arcsec": float(pointing[-1]) if closed_loop and n else math.nan,
        "max_rate_deg_s": float(max(r.rate_deg_s for r in records)) if n else math.nan,
        "n_frames": n,
    }


def run_one(spec: RunSpec) -> RunResult:
    """Execute one run; an exception inside the run becomes a failed :class:`RunResult`."""
    from emulator.sim.scenario import scenario_from_dict

    t0 = time.perf_counter()
    try:
        scenario = scenario_from_dict(spec.scenario, source=f"{spec.campaign} run {spec.run}")
        closed = spec.mode == "closed_loop"
        nominal = scenario_from_dict(spec.nominal) if closed and spec.nominal is not None else None
        records = fly(scenario, nominal, closed_loop=closed, run=spec.run)
        metrics = summarize(records, spec.metrics, closed_loop=closed)
    except Exception as exc:
        return RunResult.failure(spec, exc, traceback.format_exc(), time.perf_counter() - t0)
    return RunResult(run=spec.run, campaign_seed=spec.campaign_seed, scenario_seed=spec.scenario_seed, status="ok",
                     metrics=metrics, params=spec.params, parameter_seeds=spec.parameter_seeds,
                     wall_s=time.perf_counter() - t0)
