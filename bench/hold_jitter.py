"""Where the reference flight computer's hold error comes from: a per-cycle log of one scenario.

Runs a shipped scenario in lockstep with the reference flight computer in process (``mem://``
links), and logs per control cycle what the flight computer had (its attitude estimate, its rate,
the target, the torque it asked for, the wheel speeds it read, how many heads were valid) beside
the truth of the same frame. Prints, over a window (default: the last ``--hold-s`` seconds),
the rms and max of

* pointing: truth against the target (what a scenario asserts),
* control: estimate against the target (what the controller sees),
* knowledge: estimate against the truth,
* the rate the controller used against the true rate,

per body axis and in total, and the spectrum of the pointing error in a few bands.

    PYTHONPATH=$PWD .venv/bin/python bench/hold_jitter.py --scenario high-rate --hold-s 15
    ... --set gyro.arw_deg_sqrt_h=0 --set flight_computer.k_att=0.3 --gains k_rate=2.0
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # before bench/ (the script's own directory): bench/protocol.py is not the package
from machine import calibration_line  # noqa: E402

ARCSEC = 180.0 / np.pi * 3600.0


def _set(data: dict, dotted: str) -> None:
    key, _, value = dotted.partition("=")
    *path, last = key.split(".")
    node = data
    for k in path:
        node = node.setdefault(k, {})
    node[last] = json.loads(value)


def run(name: str, sets: list[str], gains: dict, obc: dict, duration_s: float | None) -> dict:
    from emulator.app.session import run_session
    from emulator.sim.scenario import scenario_from_dict
    from firmware_bridge.reference_obc import obc as obc_module
    from firmware_bridge.reference_obc.attitude_filter import xyzw_from_matrix

    data = tomllib.loads((ROOT / "scenarios" / f"{name}.toml").read_text())
    for s in sets:
        _set(data, s)
    if duration_s is not None:
        data["duration_s"] = duration_s
    scenario = scenario_from_dict(data, name)
    links = {k: f"mem://hj-{k}-{id(data)}?baud=115200" for k in scenario.links}
    cycles: list[dict] = []
    truth: dict[int, tuple] = {}
    original = obc_module.FlightComputer.cycle

    def cycle(self, solution, unix_us, speeds, others=None):
        original(self, solution, unix_us, speeds, others)
        est = self.gyro if self.gyro is not None and self.gyro.ready else self.filter
        if est.body_from_icrf is None or self.target is None:
            return
        row = {"unix_us": unix_us, "est": xyzw_from_matrix(est.body_from_icrf), "rate": np.array(self.control_rate),
               "target": xyzw_from_matrix(self.target), "torque": self.torque.copy(),
               "speeds": np.array(speeds), "mekf": est is self.gyro,
               "valid": int(bool(solution.valid)) + sum(1 for s in (others or []) if s is not None and s.valid)}
        cycles.append(row)

    def on_obc(o):
        o.fc.ctl.gains = type(o.fc.ctl.gains)(**{**o.fc.ctl.gains.__dict__, **gains})
        o.fc.cfg.update(obc)

    def on_frame(r, _t):
        truth[r.truth.t_ns] = (r.truth.body_from_icrf_xyzw, r.truth.rate_body_rad_s)

    obc_module.FlightComputer.cycle = cycle
    try:
        run_session(scenario, links, "lockstep", obc_in_process=True, print_links=None, on_frame=on_frame,
                    on_obc=on_obc)
    finally:
        obc_module.FlightComputer.cycle = original
    from emulator.app.recording import epoch_unix_ns

    epoch_us = round(epoch_unix_ns(scenario.epoch_utc) / 1000)
    out = []
    for c in cycles:
        t_ns = (c["unix_us"] - epoch_us) * 1000
        if t_ns in truth:
            out.append({**c, "t_s": t_ns * 1e-9, "truth": truth[t_ns][0], "true_rate": np.array(truth[t_ns][1])})
    return {"scenario": scenario, "rows": out}


def _rotvec(a_xyzw, b_xyzw) -> np.ndarray:
    """a * b^-1 as a rotation vector in arcsec (body axes: a, b are body_from_icrf)."""
    return (Rotation.from_quat(a_xyzw) * Rotation.from_quat(b_xyzw).inv()).as_rotvec() * ARCSEC


def summarise(rows: list[dict], t0: float, t1: float) -> dict:
    sel = [r for r in rows if t0 <= r["t_s"] < t1]
    point = np.array([_rotvec(r["truth"], r["target"]) for r in sel])
    ctrl = np.array([_rotvec(r["est"], r["target"]) for r in sel])
    know = np.array([_rotvec(r["est"], r["truth"]) for r in sel])
    rate_err = np.array([(r["rate"] - r["true_rate"]) * ARCSEC for r in sel])
    true_rate = np.array([r["true_rate"] * ARCSEC for r in sel])
    torque = np.array([r["torque"] for r in sel])

    def stats(v):
        n = np.linalg.norm(v, axis=1)
        return {"rms": float(np.sqrt(np.mean(n**2))), "max": float(n.max()),
                "axis_rms": np.sqrt(np.mean((v - 0 * v.mean(0))**2, axis=0)).round(2).tolist(),
                "mean": v.mean(0).round(2).tolist()}

    # pointing spectrum in bands (per axis summed), from the 10 Hz samples
    p = point - point.mean(0)
    f = np.fft.rfftfreq(len(p), 0.1)
    psd = (np.abs(np.fft.rfft(p, axis=0))**2).sum(1)
    total = psd[1:].sum()
    bands = {}
    for lo, hi in ((0, 0.05), (0.05, 0.2), (0.2, 0.5), (0.5, 1.0), (1.0, 5.01)):
        m = (f > lo) & (f <= hi)
        bands[f"{lo}-{hi} Hz"] = round(float(psd[m].sum() / total), 3) if total else 0.0
    return {"cycles": len(sel), "mekf": sum(r["mekf"] for r in sel), "pointing": stats(point),
            "control": stats(ctrl), "knowledge": stats(know), "rate_error": stats(rate_err),
            "true_rate": stats(true_rate), "torque_rms_mNm": (np.sqrt(np.mean(torque**2, 0)) * 1e3).round(3).tolist(),
            "pointing_bands": bands}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--scenario", default="high-rate")
    p.add_argument("--set", action="append", default=[], help="scenario key=json (dotted), e.g. gyro.arw_deg_sqrt_h=0")
    p.add_argument("--gains", default="{}", help="controller gains JSON (ControllerGains fields)")
    p.add_argument("--obc", default="{}", help="flight computer config JSON merged after start")
    p.add_argument("--hold-s", type=float, default=15.0, help="window: the last this many seconds")
    p.add_argument("--from-s", type=float, default=None, help="window start (overrides --hold-s)")
    p.add_argument("--to-s", type=float, default=None)
    p.add_argument("--duration-s", type=float, default=None)
    p.add_argument("--dump", default=None, help="write the per-cycle rows (npz) here")
    args = p.parse_args(argv)
    print(calibration_line())
    t = time.perf_counter()
    res = run(args.scenario, args.set, json.loads(args.gains), json.loads(args.obc), args.duration_s)
    rows = res["rows"]
    t_end = rows[-1]["t_s"] + 0.05
    t0 = args.from_s if args.from_s is not None else t_end - args.hold_s
    t1 = args.to_s if args.to_s is not None else t_end
    s = summarise(rows, t0, t1)
    print(f"{args.scenario} {' '.join(args.set)} gains={args.gains} obc={args.obc} window {t0:.1f}-{t1:.1f} s "
          f"({time.perf_counter() - t:.0f} s wall)")
    for k, v in s.items():
        print(f"  {k}: {v}")
    if args.dump:
        np.savez(args.dump, **{k: np.array([r[k] for r in rows]) for k in
                               ("t_s", "est", "rate", "target", "torque", "speeds", "mekf", "valid", "truth",
                                "true_rate")})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
