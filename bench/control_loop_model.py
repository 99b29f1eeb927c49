"""The reference flight computer's hold in a synthetic closed loop, seconds per run: where its
pointing error comes from.

The real ``Mekf`` and ``AttitudeController`` (and the ``AttitudeFilter`` that gives the controller
its rate with ``control_rate = "model"``), on a rigid body (``high-rate``'s inertia, the flight
computer's 10 % off) with the torque applied directly, white gyro rate noise (ARW, 10 Hz
samples) plus a constant bias, and one head (boresight body -Z) with white errors of
``tcross``/``troll`` arcsec (default: what the emulated Sagitta shows in ``high-rate``'s field,
0.45"/7.4"), the filter assuming ``cross``/``roll``. Prints the mean over seeds of the pointing
(truth against target), control (estimate against target) and knowledge errors after 20 s.

    .venv/bin/python bench/control_loop_model.py '{"rate_src": "gyro", "cross": 5, "roll": 40}'
    .venv/bin/python bench/control_loop_model.py '{"rate_src": "smooth", "cross": 2, "roll": 20}'

``rate_src``: "gyro" (the last sample - bias, the old control rate), "smooth" (the MEKF
attitude's rate through the dynamics model, the new default), "true" (the truth: the floor).
"""
import json
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from scipy.spatial.transform import Rotation  # noqa: E402

from firmware_bridge.reference_obc.attitude_filter import AttitudeFilter  # noqa: E402
from firmware_bridge.reference_obc.controller import AttitudeController, ControllerGains  # noqa: E402
from firmware_bridge.reference_obc.mekf import GyroNoise, Mekf, TrackerHead  # noqa: E402

ARCSEC = 180 / math.pi * 3600


def run(t_end=120.0, seed=0, arw=0.1, cross=5.0, roll=40.0, gains=None, inertia=(0.6, 0.5, 0.4), obc_scale=1.1,
        rate_src="gyro", tracker_noise=True, sub=10, bias=(-1.7e-4, 3e-4, -2.3e-4), age=0.045, ab=(0.2, 0.02),
        att_src="mekf", tcross=0.45, troll=7.4):
    """One run; returns per cycle (t, pointing, knowledge, control) rotation vectors in arcsec."""
    rng = np.random.default_rng(seed)
    inertia = np.diag(inertia)
    inv = np.linalg.inv(inertia)
    smooth = AttitudeFilter(inertia * obc_scale, alpha=ab[0], beta=ab[1])
    ctl = AttitudeController(inertia * obc_scale, np.eye(3), 1.2e-3, 0.02, ControllerGains(**(gains or {})))
    ctl.pinv = np.eye(3)  # the torque goes to the body directly
    mekf = Mekf(GyroNoise.from_datasheet(0.1, 0.3, 0.15, 100.0), initial_bias_sigma_rad_s=1e-3)
    head = TrackerHead("a", (1.0, 0, 0, 0), cross / ARCSEC, roll / ARCSEC)
    mount = Rotation.from_quat([1.0, 0, 0, 0])
    q, w, target = Rotation.identity(), np.zeros(3), np.eye(3)
    dt = 0.1
    h = dt / sub
    tau = np.zeros(3)
    sv = arw * math.pi / 180 / 60  # rad/sqrt(s)
    bias = np.array(bias)
    log, t = [], 0.0
    for k in range(int(t_end / dt)):
        wsum, seen = np.zeros(3), q
        for j in range(sub):  # truth over one cycle, the torque held; the head sees it age_s before the end
            w = w + inv @ (tau - np.cross(w, inertia @ w)) * h
            q = Rotation.from_rotvec(-w * h) * q
            wsum += w * h
            if abs((j + 1) * h - (dt - age)) < h / 2:
                seen = q
        t += dt
        mekf.propagate(wsum / dt + bias + rng.normal(0, sv / math.sqrt(dt), 3), dt)
        err = ([rng.normal(0, tcross), rng.normal(0, tcross), rng.normal(0, troll)] if tracker_noise
               else [0.0, 0.0, 0.0])
        sensor = Rotation.from_rotvec(np.array(err) / ARCSEC) * (mount.inv() * seen)
        if k >= 5:
            mekf.update(sensor.as_quat(), head, age_s=age if mekf.initialised else 0.0)
        if not mekf.initialised:
            continue
        att = mekf.body_from_icrf
        smooth.propagate(t, tau, np.zeros(3))
        smooth.update(t, att)
        rate = {"gyro": mekf.rate_rad_s, "true": w, "smooth": smooth.rate}[rate_src]
        if att_src == "smooth":
            att = smooth.body_from_icrf
        tau = ctl.body_torque(att, rate, np.zeros(3), target)
        est = Rotation.from_matrix(att)
        log.append((t, q.as_rotvec() * ARCSEC, (est * q.inv()).as_rotvec() * ARCSEC, est.as_rotvec() * ARCSEC))
    return log


def _rms(v: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(v**2, 1))))


def stats(log, t0):
    p, k, c = (np.array([row[i] for row in log if row[0] >= t0]) for i in (1, 2, 3))
    return {"point_rms": _rms(p), "point_max": float(np.linalg.norm(p, axis=1).max()), "ctrl_rms": _rms(c),
            "know_rms": _rms(k), "axis": np.sqrt(np.mean(p**2, 0)), "know_axis": np.sqrt(np.mean(k**2, 0))}


def main() -> None:
    kw = json.loads(sys.argv[1]) if len(sys.argv) > 1 else {}
    seeds = kw.pop("seeds", 4)
    t_end = kw.pop("T", 120.0)
    res = [stats(run(t_end=t_end, seed=s, **kw), 20.0) for s in range(seeds)]
    keys = ("point_rms", "point_max", "ctrl_rms", "know_rms")
    mean = {k: round(float(np.mean([r[k] for r in res])), 2) for k in keys}
    print(json.dumps(kw), mean, "max of max", round(max(r["point_max"] for r in res), 1),
          "pointing per axis", np.mean([r["axis"] for r in res], 0).round(1).tolist(),
          "knowledge per axis", np.mean([r["know_axis"] for r in res], 0).round(1).tolist())


if __name__ == "__main__":
    main()
