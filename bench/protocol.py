"""Protocol throughput: decoding + device state machine + encoding, per frame, one core.

Prints median and p99 per-frame time and frames per second for each scenario, and writes
bench/out/protocol.png (latency distributions). The issue asks for >= 20 000 frames/s.

Scenarios (each "frame" = one inbound command decoded, handled and its replies encoded):
  sagitta_solution    OBC requests Solution (ID 24); device answers from the latest report
  sagitta_set_param   OBC sets the Mounting parameter (decode, validate, store, reply)
  sagitta_async       one camera frame -> async Solution + Temperature frames (subscription)
  st16_combination    COMBINATION go 0x0B bits 0x3F -> two reply frames
  wheel_rw4_12        READ FILE speed and WRITE FILE torque alternately
  client_reader       the flight computer decoding Solution frames (SagittaReader)
and, for the record, the CRC-16 fast path against the pure-Python ``crc`` package.

Usage: .venv/bin/python bench/protocol.py [--frames N]
"""

from __future__ import annotations

import argparse
import gc
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from protocol import sagitta, st16, wheel  # noqa: E402
from protocol.checks import crc16_mcrf4xx, crc16_mcrf4xx_reference  # noqa: E402
from protocol.report import FrameReport  # noqa: E402
from protocol.sagitta_device import SagittaDevice  # noqa: E402
from protocol.sagitta_params import Mounting, Subscription  # noqa: E402
from protocol.st16_device import ST16Device  # noqa: E402
from protocol.wheel import WheelTelemetry  # noqa: E402
from protocol.wheel_device import WheelDevice  # noqa: E402

TARGET_FPS = 20_000


def _report(k: int) -> FrameReport:
    c = np.cos(1e-3 * k)
    s = np.sin(1e-3 * k)
    cents = tuple((100.0 + i, 200.0 + 3 * i, 3.0 + 0.2 * i) for i in range(16))
    return FrameReport(t_ns=k * 100_000_000, frame=k, quaternion_xyzw=(0.0, 0.0, float(s), float(c)),
                       centroids=cents)


def _time_loop(step, n: int, clock=time.process_time_ns) -> np.ndarray:
    """Per-call times in ns. Default clock: this process's CPU time, so that other jobs on a
    shared machine do not count against the protocol code (wall time is reported too)."""
    out = np.empty(n, dtype=np.int64)
    gc.disable()
    try:
        for i in range(n):
            t0 = clock()
            step(i)
            out[i] = clock() - t0
    finally:
        gc.enable()
    return out


def _timed(step, n: int) -> tuple[np.ndarray, float]:
    """(per-call CPU ns, wall-clock frames/s of the same loop)."""
    t0 = time.perf_counter()
    ns = _time_loop(step, n)
    return ns, n / (time.perf_counter() - t0)


def scenarios(n: int) -> dict[str, tuple[np.ndarray, float]]:
    res: dict[str, tuple[np.ndarray, float]] = {}

    d = SagittaDevice(booted=True)
    req = sagitta.encode_request_telemetry(24)
    reports = [_report(k) for k in range(100)]

    def sag_solution(i: int) -> None:
        if i % 10 == 0:  # a 10 Hz camera and 100 requests/s: a new report every 10 requests
            d.on_frame(reports[(i // 10) % 100], i)
        assert d.receive(req, i)
    res["sagitta_solution"] = _timed(sag_solution, n)

    d2 = SagittaDevice(booted=True)
    mounts = [sagitta.encode_set_parameter(Mounting((float(np.cos(a)), float(np.sin(a)), 0.0, 0.0)))
              for a in np.linspace(0, 1, 64)]
    res["sagitta_set_param"] = _timed(lambda i: d2.receive(mounts[i % 64], i), n)

    d3 = SagittaDevice(booted=True)
    d3.receive(sagitta.encode_set_parameter(Subscription.of(24, 27)), 0)
    res["sagitta_async"] = _timed(lambda i: d3.on_frame(reports[i % 100], i), n)

    st = ST16Device(start_in_application=True)
    combo = st16.encode_combination(0x0B, 0x3F)

    def st16_combo(i: int) -> None:
        if i % 10 == 0:
            st.on_frame(reports[(i // 10) % 100], i)
        assert len(st.receive(combo, i)) == 2
    res["st16_combination"] = _timed(st16_combo, n)

    w = WheelDevice("rw4-12", initialised=True)
    cmds = [wheel.encode_read(0x15), wheel.encode_write_mode("torque", 0.01)]
    tlm = WheelTelemetry(speed_rad_s=42.0)
    res["wheel_rw4_12"] = _timed(lambda i: w.receive(cmds[i & 1], i, tlm), n)

    stream = [d3.on_frame(reports[k % 100], k)[0] for k in range(100)]
    reader = sagitta.SagittaReader()

    def client(i: int) -> None:
        (msg,) = reader.feed(stream[i % 100])
        assert msg.value.valid
    res["client_reader"] = _timed(client, n)
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=20_000, help="frames per scenario (default 20000)")
    args = ap.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})  # one core
    res = scenarios(args.frames)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"protocol throughput, {args.frames} frames per scenario, pinned to one core "
          f"(target {TARGET_FPS} frames/s; load average {load:.1f})")
    print("per-frame CPU time of this process; 'wall frames/s' includes time taken by other jobs")
    print(f"{'scenario':<20} {'median us':>10} {'p99 us':>9} {'CPU frames/s':>13} {'wall frames/s':>14}  meets target")
    ok = True
    for name, (ns, wall_fps) in res.items():
        fps = len(ns) / (ns.sum() * 1e-9)
        med, p99 = np.median(ns) / 1e3, np.percentile(ns, 99) / 1e3
        ok &= fps >= TARGET_FPS
        print(f"{name:<20} {med:>10.1f} {p99:>9.1f} {fps:>13.0f} {wall_fps:>14.0f}  "
              f"{'yes' if fps >= TARGET_FPS else 'NO'}")
    data = bytes(range(80))
    fast = _time_loop(lambda i: crc16_mcrf4xx(data), 20_000)
    ref = _time_loop(lambda i: crc16_mcrf4xx_reference(data), 500)
    print(f"CRC-16/MCRF4XX, 80 bytes: fast path median {np.median(fast) / 1e3:.2f} us, "
          f"crc package median {np.median(ref) / 1e3:.1f} us")

    out = ROOT / "bench" / "out"
    out.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for name, (ns, _) in res.items():
        us = np.sort(ns) / 1e3
        ax.plot(us, np.linspace(0, 1, len(us)), label=f"{name} ({len(ns) / (ns.sum() * 1e-9):,.0f}/s)")
    ax.axvline(1e6 / TARGET_FPS, color="k", ls="--", lw=1, label="50 us = 20 000 frames/s")
    ax.set_xscale("log")
    ax.set_xlabel("CPU time per frame (us): decode + state machine + encode")
    ax.set_ylabel("cumulative fraction")
    ax.set_title("protocol/ per-frame time (one core)")
    ax.legend(fontsize=8, loc="lower right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path = out / "protocol.png"
    fig.savefig(path, dpi=120)
    print(f"plot: {path.relative_to(ROOT)}")
    print("all scenarios meet the target" if ok else "SOME SCENARIOS MISS THE TARGET")


if __name__ == "__main__":
    main()
