"""Lockstep speed of the closed loop: emulator + reference flight computer over ptys.

    .venv/bin/python bench/lockstep.py [--runs 3] [--only demo|slew30|tumble] [--baseline DIR]

Each case runs ``emulator.app.session.run_session`` in lockstep with the full image
pipeline (render, detect, identify) and the reference OBC in its own process, as ``make demo``
does. Printed per case: the speed (simulated time / wall time of the paced loop, the figure the
run summary prints), and per frame (median, p99): the simulation step (dynamics + render +
detect + identify), the flight computer's turn (from the telemetry push until the step's last
wheel write arrived) and the rest of the loop; the emulator's CPU per frame split into its
main thread and the noise worker thread, and the OBC process's CPU per frame. In lockstep the
two processes take turns, so on a quiet machine wall ~= emulator main thread + OBC turn.

Cases: ``demo`` (the shipped slew scenario for 40 s, what ``make demo`` runs), ``demo-gyro``
(the same with a STIM210 on a ``gyro`` link: the OBC flies on its MEKF), ``slew30`` (the
30 deg slew of ``tests/firmware_bridge/test_closed_loop.py``, 60 s) and ``tumble`` (1 deg/s
detumble, 30 s), ``heads1-gyro`` and ``heads2-gyro`` (``scenarios/two-heads.toml`` without its
blinding event for 30 s, STIM210 + MEKF, with head a alone and with both Sagitta heads: the cost
of a second head, as a ratio within the same run). The plot goes to ``bench/out/lockstep.png``.
With ``--baseline DIR`` each ``demo`` run is preceded by one of the code in DIR
(``git archive <commit> | tar -x -C DIR``), and the speed ratios are printed run by run.
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

START_XYZW = (1.0, 0.0, 0.0, 0.0)


def _closed_loop_scenario(name: str, duration_s: float, **fc):
    from emulator.sim.scenario import scenario_from_dict

    spacecraft = fc.pop("spacecraft", {})
    return scenario_from_dict({
        "name": name, "seed": 5, "duration_s": duration_s,
        "spacecraft": {"initial_attitude_xyzw": list(START_XYZW), "gravity_gradient": False, **spacecraft},
        "links": {"tracker": "pty://", "wheels": "pty://"},
        "flight_computer": {"kind": "reference", **fc},
    })


def _cases() -> dict:
    from scipy.spatial.transform import Rotation

    from emulator.sim.scenario import load_scenario

    r = Rotation.from_rotvec(np.radians(30.0) * np.array([0.0, 0.6, 0.8])) * Rotation.from_quat(START_XYZW)
    q = r.as_quat()
    target = [float(x) for x in (q if q[3] >= 0 else -q)]
    rate = np.radians(1.0) * np.array([0.6, -0.48, 0.64])
    import dataclasses

    from emulator.sim.scenario import GyroConfig

    demo = load_scenario(ROOT / "scenarios" / "slew.toml")
    # the same slew with the STIM210 on its own link: the OBC flies on its MEKF
    demo_gyro = dataclasses.replace(demo, links={**demo.links, "gyro": "pty://"}, gyro=GyroConfig())
    from emulator.sim.scenario import read_toml, scenario_from_dict

    heads = read_toml(ROOT / "scenarios" / "two-heads.toml", ValueError, "scenario")
    heads.pop("timeline")  # both heads track throughout
    heads2 = scenario_from_dict(heads)
    heads1 = scenario_from_dict({**heads, "trackers": heads["trackers"][:1],
                                 "links": {k: v for k, v in heads["links"].items() if k != "tracker_b"}})
    return {
        "demo": (demo, 40.0),
        "heads1-gyro": (heads1, 30.0),
        "heads2-gyro": (heads2, 30.0),
        "demo-gyro": (demo_gyro, 40.0),
        "slew30": (_closed_loop_scenario("slew30", 60.0, controller="slew", target_xyzw=target), None),
        "tumble": (_closed_loop_scenario("tumble", 30.0, controller="detumble",
                                         spacecraft={"initial_rate_deg_s": np.degrees(rate).tolist()}), None),
    }


def run_case(scenario, duration_s: float | None) -> dict:
    import emulator.sim.loop as loop
    import firmware_bridge.pacing as pacing
    from emulator.app.session import run_session

    step_wall, step_cpu, turn = [], [], []
    orig_step, orig_wait = loop.Simulation.step_frame, pacing.LockstepPacer.wait_for_reply

    def step(self):
        w, c = time.perf_counter_ns(), time.thread_time_ns()
        out = orig_step(self)
        step_wall.append(time.perf_counter_ns() - w)
        step_cpu.append(time.thread_time_ns() - c)
        return out

    def wait(self, *a, **k):
        w = time.perf_counter_ns()
        out = orig_wait(self, *a, **k)
        turn.append(time.perf_counter_ns() - w)
        return out

    frame_wall: list[int] = []

    def on_frame(_result, _t) -> None:
        frame_wall.append(time.perf_counter_ns())

    loop.Simulation.step_frame, pacing.LockstepPacer.wait_for_reply = step, wait
    children0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    proc0 = time.process_time_ns()
    main0 = time.thread_time_ns()
    try:
        with open(os.devnull, "w") as devnull:
            summary = run_session(scenario, None, "lockstep", duration_s=duration_s, on_frame=on_frame,
                                  obc_stderr=devnull, print_links=None)
    finally:
        loop.Simulation.step_frame, pacing.LockstepPacer.wait_for_reply = orig_step, orig_wait
    main_ns = time.thread_time_ns() - main0
    proc_ns = time.process_time_ns() - proc0
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    obc_s = (children.ru_utime - children0.ru_utime) + (children.ru_stime - children0.ru_stime)
    p = summary.loop.pacing
    n = max(summary.frames, 1)
    return {
        "speed": p.real_time_factor if p is not None else float("nan"),
        "frames": summary.frames, "valid": summary.valid,
        "step_ms": np.array(step_wall[2:]) / 1e6, "step_cpu_ms": np.array(step_cpu[2:]) / 1e6,
        "turn_ms": np.array(turn[2:]) / 1e6,
        "frame_ms": np.diff(np.array(frame_wall[2:])) / 1e6,
        # the main thread's CPU includes start-up (catalogue, warm-up); the worker's is the rest
        "main_cpu_ms": main_ns / 1e6 / n, "worker_cpu_ms": (proc_ns - main_ns) / 1e6 / n,
        "obc_cpu_ms": obc_s * 1e3 / n,
    }


_BASELINE = """
import os, sys, time
sys.path.insert(0, {root!r})
try:  # the layout since issue 15
    from emulator.app.session import run_session
    from emulator.sim.scenario import load_scenario
except ImportError:  # before it (e.g. 44bb2a2, the code when issue 17 was filed)
    from emulator.scenario import load_scenario
    from firmware_bridge.session import run_session
p0 = time.process_time()
with open(os.devnull, "w") as devnull:
    s = run_session(load_scenario({scenario!r}), None, "lockstep", duration_s={duration!r}, obc_stderr=devnull,
                    print_links=None)
print(s.loop.pacing.real_time_factor, s.frames, s.valid, (time.process_time() - p0) * 1e3 / max(s.frames, 1))
"""


def run_baseline(root: Path, duration_s: float) -> dict:
    """``make demo`` (the shipped slew scenario, lockstep) with the code in ``root`` (e.g. an export
    of main before issue 17), in a child process: speed and the emulator's CPU per frame."""
    import subprocess

    code = _BASELINE.format(root=str(root), scenario=str(root / "scenarios" / "slew.toml"), duration=duration_s)
    env = {**os.environ, "PYTHONPATH": str(root)}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=root, check=True)
    speed, frames, valid, cpu = out.stdout.split()[-4:]
    return {"speed": float(speed), "frames": int(frames), "valid": int(valid), "cpu_ms": float(cpu)}


def _stats(a: np.ndarray) -> str:
    return f"median {np.median(a):6.2f}  p99 {np.percentile(a, 99):6.2f}" if a.size else "n/a"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--only", choices=("demo", "demo-gyro", "slew30", "tumble", "heads1-gyro", "heads2-gyro"),
                    action="append")
    ap.add_argument("--baseline", type=Path, help="a tree of the code to compare with (e.g. `git archive` of "
                    "main before issue 17): its `demo` runs alternate with this code's, same machine, same run")
    args = ap.parse_args()
    print(f"machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} at start; "
          f"threads {threading.active_count()}")
    from machine import calibration_line  # bench/ is on sys.path (after the project root)

    print(calibration_line(), flush=True)
    cases = _cases()
    results: dict[str, list[dict]] = {}
    selected = [(name, case) for name, case in cases.items() if not args.only or name in args.only]
    # run k of every case, then run k + 1: cases compared as ratios see the same machine load
    for k, (name, (scenario, duration)) in ((k, nc) for k in range(args.runs) for nc in selected):
        if args.baseline is not None and name == "demo":
            base = run_baseline(args.baseline.resolve(), duration)
            results.setdefault("baseline demo", []).append(base)
            print(f"baseline demo run {k + 1}: {base['speed']:5.2f}x real time ({base['frames']} frames, "
                  f"{base['valid']} valid); emulator process CPU {base['cpu_ms']:.2f} ms/frame", flush=True)
        r = run_case(scenario, duration)
        results.setdefault(name, []).append(r)
        print(f"{name:9s} run {k + 1}: {r['speed']:5.2f}x real time ({r['frames']} frames, {r['valid']} valid); "
              f"per frame ms: wall {_stats(r['frame_ms'])} | step {_stats(r['step_ms'])} "
              f"(CPU {np.median(r['step_cpu_ms']):.2f}) | OBC turn {_stats(r['turn_ms'])} | "
              f"CPU main {r['main_cpu_ms']:.2f}, noise worker {r['worker_cpu_ms']:.2f}, OBC {r['obc_cpu_ms']:.2f}",
              flush=True)
    print(f"load average at end: {os.getloadavg()[0]:.2f}")
    for name, rs in results.items():
        speeds = [r["speed"] for r in rs]
        print(f"{name}: speed median {np.median(speeds):.2f}x, best {max(speeds):.2f}x, worst {min(speeds):.2f}x "
              f"over {len(rs)} runs")
    if "baseline demo" in results and "demo" in results:
        pairs = [a["speed"] / b["speed"] for a, b in zip(results["demo"], results["baseline demo"], strict=True)]
        print(f"demo speed / baseline demo speed, run by run: {', '.join(f'{x:.2f}' for x in pairs)}; "
              f"median {np.median(pairs):.2f} (the issue's floor: >= 2.5)")
    if "demo" in results and "demo-gyro" in results:
        pairs = [a["speed"] / b["speed"] for a, b in zip(results["demo-gyro"], results["demo"], strict=True)]
        cpu = [a["main_cpu_ms"] / b["main_cpu_ms"] for a, b in zip(results["demo-gyro"], results["demo"], strict=True)]
        print(f"demo-gyro speed / demo speed, run by run: {', '.join(f'{x:.2f}' for x in pairs)}; median "
              f"{np.median(pairs):.2f}; emulator main-thread CPU per frame, gyro / none: {np.median(cpu):.2f}")
    if "heads1-gyro" in results and "heads2-gyro" in results:
        one, two = results["heads1-gyro"], results["heads2-gyro"]
        pairs = [a["speed"] / b["speed"] for a, b in zip(two, one, strict=True)]
        step = [np.median(a["step_cpu_ms"]) / np.median(b["step_cpu_ms"]) for a, b in zip(two, one, strict=True)]
        obc = [a["obc_cpu_ms"] / b["obc_cpu_ms"] for a, b in zip(two, one, strict=True)]
        print(f"heads2-gyro speed / heads1-gyro speed, run by run: {', '.join(f'{x:.2f}' for x in pairs)}; median "
              f"{np.median(pairs):.2f}; simulation step CPU two heads / one: {np.median(step):.2f}; "
              f"OBC CPU per frame two heads / one: {np.median(obc):.2f}")
    results.pop("baseline demo", None)
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, len(results), figsize=(5 * len(results), 3.5), squeeze=False)
        for ax, (name, rs) in zip(axes[0], results.items(), strict=True):
            r = rs[-1]
            bins = np.linspace(0, max(30.0, float(np.percentile(r["frame_ms"], 99))), 60)
            ax.hist(r["frame_ms"], bins=bins, alpha=0.6, label="frame (wall)")
            ax.hist(r["step_ms"], bins=bins, alpha=0.6, label="simulation step")
            ax.hist(r["turn_ms"], bins=bins, alpha=0.6, label="OBC turn")
            ax.axvline(10.0, color="k", ls="--", lw=1, label="10x real time at 10 Hz")
            ax.set_title(f"{name}: {np.median([x['speed'] for x in rs]):.1f}x real time")
            ax.set_xlabel("ms per frame")
            ax.legend(fontsize=7)
        out = ROOT / "bench" / "out" / "lockstep.png"
        out.parent.mkdir(parents=True, exist_ok=True)
        fig.tight_layout()
        fig.savefig(out, dpi=110)
        print(f"plot: {out.relative_to(ROOT)}")
    except ImportError:
        pass
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
