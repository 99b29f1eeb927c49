"""Real time under load: reply latency, skipped frames and clock lag, quiet and with a CPU hog.

    .venv/bin/python bench/realtime.py [--duration 60] [--device sagitta|st16|both] [--hog off|on|both]
                                       [--period-ms 37] [--baud 115200] [--pipeline full|truth]
                                       [--trace] [--frame-policy session|fifo|fifo1|nice] [--frame-nice N]
                                       [--io process|thread] [--link pty|tcp]

Each case runs ``emulator.app.session.run_session`` in real time (``stemu run ... --obc external``)
with the tracker on a pty at ``--baud`` and a flight computer in a **separate process** that
opens the pty slave with pyserial and, out of step with the 10 Hz frames, polls every
``--period-ms``:

* ``sagitta``: boots the tracker, subscribes to the Solution stream (the 10 Hz push), and sends
  Request Telemetry 24 (Solution) every period;
* ``st16``: starts the application (INIT) and sends COMBINATION (sequence, return code,
  quaternion, rate, epoch) every period.

Per request the client notes when it wrote the request and when the reply's last byte arrived.
Printed: the reply latency (p50 / p99 / max) as measured, and **beyond the wire**: minus the
reply's own wire time (its bytes x 10 bits / baud) and minus any wait for the wire to finish
a frame that was already on it (the Solution push) — the emulator's own part; requests with no
reply within 1 s; from the session: frames, skipped frames, overruns (late frames) and the
emission lateness, and the clock lag (how far the frame pipeline ever trailed the wall clock).
``--link tcp`` puts the tracker on a loopback TCP socket instead of a pty (the client connects
with pyserial's ``socket://``). ``--hog on`` runs a ``yes > /dev/null`` process (one core kept busy) for the whole case
(``--hogs 2``: two of them, one per core of a 2-core machine).

Before the cases one line calibrates the machine: the median time of a 1-megapixel OpenCV
GaussianBlur (5x5, float32), and the load average; absolute figures are only comparable
between machines through it. ``--pipeline truth`` replaces the image pipeline by the true
attitude (the transport alone).

The tracker link is served by the device I/O process (``firmware_bridge.io_process``, the
session's default since session 6); ``--io thread`` serves it on the in-process device I/O
thread instead, the design before (a comparison within one tree).

``--trace`` splits every reply's latency into where it went, from timestamps taken inside the
emulator's process (``bench/realtime_trace.py``: the kernel's pty hop in, the interpreter lock,
the loop lock, the device, the wire backlog, the wire pacer's lateness, the kernel's pty hop
out). ``--frame-policy`` changes the scheduling of the frame thread and its workers for an
experiment (the session's default is SCHED_FIFO 10, below the device I/O thread's 20).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

CLIENT = textwrap.dedent(r"""
    import json, os, sys, time, serial
    path, device, period_s, duration_s = sys.argv[1], sys.argv[2], float(sys.argv[3]), float(sys.argv[4])
    try:  # the measuring instrument runs above the emulator, so its own scheduling does not count
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(30))
        fifo = True
    except (PermissionError, OSError):
        fifo = False
    FEND = 0xC0
    port = serial.serial_for_url(path, 115200, timeout=0)  # a pty's path or socket://host:port
    buf = bytearray()
    frames = []  # (arrival monotonic ns, raw frame bytes)

    def pump(wait_s):
        import select
        r, _, _ = select.select([port.fileno()], [], [], max(0.0, wait_s))
        if not r:
            return
        try:
            data = port.read(4096)
        except serial.SerialException:
            raise SystemExit(0)
        now = time.monotonic_ns()
        buf.extend(data)
        while True:
            start = buf.find(bytes([FEND]))
            if start < 0:
                buf.clear(); return
            while start + 1 < len(buf) and buf[start + 1] == FEND:
                start += 1
            end = buf.find(bytes([FEND]), start + 1)
            if end < 0:
                del buf[:start]; return
            frames.append((now, bytes(buf[start:end + 1])))
            del buf[:end + 1]

    def settle(seconds):
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            pump(0.01)

    if device == "sagitta":
        from protocol import sagitta
        from protocol.sagitta_params import Subscription
        port.write(sagitta.encode_boot(1) + sagitta.encode_set_parameter(Subscription.of(24)))
        request = sagitta.encode_request_telemetry(24)
    else:
        from protocol import st16
        port.write(st16.encode_init())
        request = st16.encode_combination(0x0B, 0x1F)
    t_wait = time.monotonic()  # the emulator serves once its loop runs: its first answer (or push)
    while not frames and time.monotonic() - t_wait < 120:
        pump(0.05)
    settle(1.0)
    frames.clear()
    sent = []
    t0 = time.monotonic()
    next_t = time.monotonic()
    while time.monotonic() - t0 < duration_s:
        now = time.monotonic()
        if now >= next_t:
            sent.append(time.monotonic_ns())
            port.write(request)
            next_t += period_s
        pump(min(0.005, max(0.0, next_t - time.monotonic())))
    settle(1.2)
    print(json.dumps({"sent": sent, "frames": [(t, f.hex()) for t, f in frames], "fifo": fifo}))
""")


def calibration() -> str:
    import cv2

    img = np.random.default_rng(0).random((1024, 1024), dtype=np.float32)
    times = []
    for _ in range(30):
        t = time.perf_counter()
        cv2.GaussianBlur(img, (5, 5), 1.0)
        times.append(time.perf_counter() - t)
    return (f"machine: {os.cpu_count()} cores, 1 Mpx GaussianBlur 5x5 float32 median "
            f"{np.median(times) * 1e3:.2f} ms, load average {os.getloadavg()[0]:.1f} "
            f"({os.getloadavg()[1]:.1f} over 5 min)")


def _classify(device: str, raw: bytes):
    """(is a reply to our request, is the end of that reply) for one wire frame."""
    from protocol import nsp, sagitta
    from protocol.slip import SlipDecoder

    decoded = SlipDecoder().feed(raw)
    if not decoded:
        return False, False
    try:
        msg = sagitta.decode(decoded[0]) if device == "sagitta" else nsp.decode(decoded[0])
    except Exception:  # noqa: BLE001 - a damaged frame is not a reply
        return False, False
    if device == "sagitta":
        reply = isinstance(msg, sagitta.TelemetryReply) and msg.tlm_id == 24 and not msg.asynchronous
        return reply, reply
    return msg.code == nsp.NspCode.COMBINATION, bool(msg.poll)


def analyse(device: str, sent: list[int], frames: list[tuple[int, bytes]], byte_ns: int) -> dict:
    """Pair each request with its reply (in order); latency raw and beyond the wire."""
    raw_ms, beyond_ms = [], []
    arrival = np.full(len(sent), np.nan)  # per request: when its reply's last byte arrived (client)
    beyond_req = np.full(len(sent), np.nan)
    index = {t: i for i, t in enumerate(sent)}
    pending = list(sent)
    prev_end = 0          # when the previous frame on the line finished arriving
    reply_bytes = 0       # bytes of the reply being assembled (ST-16: several frames)
    reply_wait_from = 0
    unanswered = 0
    for t, raw in frames:
        is_reply, final = _classify(device, raw)
        if is_reply:
            while pending and t - pending[0] > 1_000_000_000:
                pending.pop(0)
                unanswered += 1
            if not pending:
                prev_end = t
                continue
            if reply_bytes == 0:
                reply_wait_from = max(pending[0], prev_end)
            reply_bytes += len(raw)
            if final:
                req = pending.pop(0)
                arrival[index[req]] = t
                raw_ms.append((t - req) / 1e6)
                beyond_ms.append((t - reply_wait_from - reply_bytes * byte_ns) / 1e6)
                beyond_req[index[req]] = beyond_ms[-1]
                reply_bytes = 0
        prev_end = t
    unanswered += len(pending)
    return {"raw": np.asarray(raw_ms), "beyond": np.asarray(beyond_ms), "unanswered": unanswered,
            "requests": len(sent), "arrival": arrival,
            "beyond_req": beyond_req}


def _client_bytes(device: str) -> tuple[bytes, bytes]:
    """What the client sends first (setup) and per poll (the request), as CLIENT does."""
    if device == "sagitta":
        from protocol import sagitta
        from protocol.sagitta_params import Subscription

        return (sagitta.encode_boot(1) + sagitta.encode_set_parameter(Subscription.of(24)),
                sagitta.encode_request_telemetry(24))
    from protocol import st16

    return st16.encode_init(), st16.encode_combination(0x0B, 0x1F)


def truth_finish(sim, exposure):
    """``--pipeline truth``: the tracker reports the true attitude, no image is made."""
    from emulator.firmware.tracker import TrackerOutput
    from emulator.frames import canonical_xyzw
    from emulator.sim.loop import FrameResult

    sim.tracker.skip_frames(1)  # the frame counter moves on as if the frame were processed
    q = tuple(float(x) for x in canonical_xyzw(exposure.sensor_from_icrf.as_quat()))
    out = TrackerOutput(t_ns=exposure.t_ns, frame=sim.tracker._state.frame, mode="TRACKING", valid=True,
                        reason="ok", quaternion_xyzw=q, confidence=1.0, strategy="tracking",
                        n_detected=20, n_identified=20)
    return FrameResult(out, None)


def run_case(device: str, hog: bool, args) -> dict:
    import emulator.sim.loop as loop_module
    from emulator.app.session import run_session
    from emulator.sim.scenario import scenario_from_dict

    scenario = scenario_from_dict({
        "name": f"realtime-bench-{device}", "seed": 11, "duration_s": args.duration + 6.0,
        "spacecraft": {"initial_attitude_xyzw": [-0.66907604, 0.07268492, 0.0, 0.73963109]},
        "tracker": {"device": device, "camera": "paper", "interval_s": 0.1},
        "links": {"tracker": f"pty://?baud={args.baud}" if args.link == "pty" else
                  f"tcp://127.0.0.1:0?baud={args.baud}"},
        "flight_computer": {"kind": "external"},
    })
    hog_procs = [subprocess.Popen(["yes"], stdout=subprocess.DEVNULL) for _ in range(args.hogs if hog else 0)]
    client: list[subprocess.Popen] = []
    frame_step_ms: list[float] = []
    orig_finish = loop_module.Simulation.finish_frame
    finish = truth_finish if args.pipeline == "truth" else orig_finish

    def timed_finish(self, exposure):
        t = time.perf_counter_ns()
        try:
            return finish(self, exposure)
        finally:
            frame_step_ms.append((time.perf_counter_ns() - t) / 1e6)

    def print_links(line: str) -> None:
        after = line.split("-> ")[1]
        path = after.split("(pyserial: ")[1].split(")")[0] if "pyserial: " in after else after.split(" ")[0]
        client.append(subprocess.Popen([sys.executable, "-c", CLIENT, path, device, str(args.period_ms / 1e3),
                                        str(args.duration)], stdout=subprocess.PIPE, text=True, cwd=ROOT))

    loop_module.Simulation.finish_frame = timed_finish
    import emulator.app.session as session_module

    saved_priority = session_module.FRAME_PRIORITY, session_module.FRAME_NICE
    if args.frame_policy == "fifo":  # the policy before issue 16's fix, for comparison
        session_module.FRAME_PRIORITY, session_module.FRAME_NICE = 10, None
    elif args.frame_policy == "fifo1":  # SCHED_FIFO 10 for the frame thread, --frame-nice for its workers
        session_module.FRAME_PRIORITY, session_module.FRAME_NICE = 10, args.frame_nice
    elif args.frame_policy == "nice":
        session_module.FRAME_PRIORITY, session_module.FRAME_NICE = None, args.frame_nice
    import firmware_bridge.closed_loop as closed_loop_module

    saved_switch = closed_loop_module.SWITCH_INTERVAL_S
    if args.switch_ms is not None:
        closed_loop_module.SWITCH_INTERVAL_S = args.switch_ms / 1e3
    import firmware_bridge.io_process as io_process_module

    saved_for_endpoints = io_process_module.IOProcess.__dict__["for_endpoints"]
    if args.io == "thread" or args.trace:  # the tracker links on the in-process device I/O thread
        io_process_module.IOProcess.for_endpoints = classmethod(lambda cls, eps, priority=None: None)
    from firmware_bridge import ByteLog

    byte_log = ByteLog()
    trace = None
    if args.trace:
        from realtime_trace import Trace

        trace = Trace()
        trace.install()
    try:
        with open(os.devnull, "w") as devnull:
            old_err = sys.stderr
            sys.stderr = devnull  # the session's log lines (skips) are counted in the summary instead
            try:
                summary = run_session(scenario, None, "realtime", obc="external", print_links=print_links,
                                      cpu_isolation=args.isolation == "on", listeners=[byte_log])
            finally:
                sys.stderr = old_err
    finally:
        loop_module.Simulation.finish_frame = orig_finish
        session_module.FRAME_PRIORITY, session_module.FRAME_NICE = saved_priority
        closed_loop_module.SWITCH_INTERVAL_S = saved_switch
        io_process_module.IOProcess.for_endpoints = saved_for_endpoints
        if trace is not None:
            trace.uninstall()
        for hog_proc in hog_procs:
            hog_proc.terminate()
            hog_proc.wait()
    out, _ = client[0].communicate(timeout=30)
    data = json.loads(out.strip().splitlines()[-1])
    frames = [(t, bytes.fromhex(h)) for t, h in data["frames"]]
    result = analyse(device, data["sent"], frames, 10 * 10**9 // args.baud)
    result["client_fifo"] = data["fifo"]
    if trace is not None:
        from realtime_trace import report

        setup, request = _client_bytes(device)
        parts = trace.split(data["sent"], result["arrival"], len(setup), len(request), 10 * 10**9 // args.baud)
        result["trace"] = report(parts, result["beyond_req"])
    result["split"] = _split(data["sent"], result["beyond_req"], byte_log)
    p = summary.loop.pacing
    result.update(frames=summary.frames, skipped=summary.loop.skipped, overruns=p.overruns,
                  lateness_p50_ms=p.lateness_median_us / 1e3, lateness_p99_ms=p.lateness_p99_us / 1e3,
                  clock_lag_ms=p.clock_lag_max_us / 1e3, step_ms=np.asarray(frame_step_ms),
                  replies_dropped=summary.loop.replies_dropped, isolation=p.cpu_isolation or "CPU isolation: n/a")
    return result


def _split(sent: list[int], beyond_req: np.ndarray, byte_log) -> list[str]:
    """Each request's beyond-the-wire latency split at the moment the emulator read it (the device
    I/O process's own stamp, as recorded): ``in`` = client wrote -> the emulator had read the
    request (the kernel's pty hop and the reader's wake-up); ``rest`` = beyond - in (the device,
    the wire pacing, the hop out and the client's wake-up)."""
    offset = time.time_ns() - time.monotonic_ns()  # the recording's wall clock -> the client's
    rx = np.asarray(sorted(e.wall_ns - offset for e in byte_log.events if e.direction == "rx"), dtype=np.int64)
    if not rx.size or not len(sent):
        return []
    sent_a = np.asarray(sent, dtype=np.int64)
    k = np.searchsorted(rx, sent_a - 200_000)  # (the two clocks agree to well under 0.2 ms)
    ok = k < rx.size
    hop = np.full(sent_a.size, np.nan)
    hop[ok] = (rx[k[ok]] - sent_a[ok]) / 1e6
    good = ok & np.isfinite(beyond_req) & (hop < 1000)
    rest = beyond_req[good] - hop[good]
    worst = np.argsort(beyond_req[good])[-max(1, good.sum() // 100):]  # the worst 1 %
    return [f"    split: in (write -> emulator read) {_pct(hop[good])}",
            f"           rest (device, pacing, hop out) {_pct(rest)}",
            f"           worst 1 %: in mean {hop[good][worst].mean():.2f} ms, rest mean {rest[worst].mean():.2f} ms"]


def _pct(a: np.ndarray) -> str:
    if not a.size:
        return "n/a"
    return f"p50 {np.median(a):6.2f}  p99 {np.percentile(a, 99):6.2f}  max {a.max():7.2f} ms"


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=60.0, help="seconds of polling per case (the issue: 600)")
    p.add_argument("--device", choices=("sagitta", "st16", "both"), default="both")
    p.add_argument("--hog", choices=("off", "on", "both"), default="both")
    p.add_argument("--hogs", type=int, default=1, help="CPU hogs with --hog on (2: one per core of a 2-core machine)")
    p.add_argument("--period-ms", type=float, default=37.0)
    p.add_argument("--baud", type=int, default=115200)
    p.add_argument("--pipeline", choices=("full", "truth"), default="full")
    p.add_argument("--frame-policy", choices=("session", "fifo", "fifo1", "nice"), default="session",
                   help="the frame thread's scheduling: the session's, SCHED_FIFO 10 for all its threads, "
                        "for the frame thread only (the others at --frame-nice), or the normal policy at "
                        "--frame-nice")
    p.add_argument("--frame-nice", type=int, default=0)
    p.add_argument("--link", choices=("pty", "tcp"), default="pty",
                   help="the tracker's transport: a pty (default) or a loopback TCP socket (socket:// client)")
    p.add_argument("--switch-ms", type=float, default=None,
                   help="the interpreter's switch interval in real time (default: the loop's, 0.2 ms)")
    p.add_argument("--trace", action="store_true",
                   help="split each reply's latency inside the emulator (bench/realtime_trace.py; it sees one "
                        "process: implies --io thread)")
    p.add_argument("--io", choices=("process", "thread"), default="process",
                   help="who serves the tracker link: the device I/O process (the session's default) or the "
                        "in-process device I/O thread (the design before session 6)")
    p.add_argument("--isolation", choices=("on", "off", "both"), default="on",
                   help="CPU isolation (the session's default: on, when permitted): the frame threads on one "
                        "CPU, the kernel's pty workers on the others; both: off and on, alternating")
    args = p.parse_args()
    print(calibration(), flush=True)
    devices = ("sagitta", "st16") if args.device == "both" else (args.device,)
    hogs = (False, True) if args.hog == "both" else (args.hog == "on",)
    isolations = ("off", "on") if args.isolation == "both" else (args.isolation,)
    cases = [(d, h, i) for d in devices for h in hogs for i in isolations]
    for device, hog, isolation in cases:
        load0 = os.getloadavg()[0]
        r = run_case(device, hog, argparse.Namespace(**{**vars(args), "isolation": isolation}))
        policy = {"nice": f"normal, nice {args.frame_nice}", "fifo1": f"SCHED_FIFO 10 for the frame thread, "
                  f"workers nice {args.frame_nice}", "fifo": "SCHED_FIFO 10"}.get(args.frame_policy, "session's")
        print(f"{device:7s} {f'{args.hogs} hog' + 's' * (args.hogs > 1) if hog else 'quiet'} "
              f"{args.duration:.0f} s, poll every "
              f"{args.period_ms:.0f} ms, {args.baud} baud over {args.link}, {args.pipeline} pipeline, "
              f"frame policy {policy}, tracker I/O {'thread' if args.io == 'thread' or args.trace else 'process'}"
              f", switch interval "
              f"{args.switch_ms if args.switch_ms is not None else 'default'} ms; "
              f"load {load0:.1f} -> {os.getloadavg()[0]:.1f}", flush=True)
        print(f"    {r['isolation']}")
        print(f"    requests {r['requests']}, unanswered within 1 s: {r['unanswered']}, "
              f"not answered (wire busy): {r['replies_dropped']}; client SCHED_FIFO 30: "
              f"{'yes' if r['client_fifo'] else 'refused'}")
        print(f"    reply latency as measured: {_pct(r['raw'])}")
        print(f"    beyond the reply's wire time: {_pct(r['beyond'])}")
        print(f"    frames {r['frames']}, skipped {r['skipped']}, late (overruns) {r['overruns']}, "
              f"emission lateness p50 {r['lateness_p50_ms']:.1f} p99 {r['lateness_p99_ms']:.1f} ms, "
              f"clock lag max {r['clock_lag_ms']:.1f} ms (interval 100 ms); frame processing "
              f"{_pct(r['step_ms'])}", flush=True)
        for line in [*r.get("split", []), *r.get("trace", [])]:
            print(line, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
