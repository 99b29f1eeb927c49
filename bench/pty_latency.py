"""The kernel's own pty delay: write to a pty master -> the reader of the slave has the bytes.

    .venv/bin/python bench/pty_latency.py [--duration 10] [--burners 2] [--burn-ms 30]

No emulator code: a writer process (SCHED_FIFO 20, like the device I/O thread) writes 89 bytes
(one Sagitta Solution) to a pty master every 37 ms; a reader process (SCHED_FIFO 30, like the
bench's client) blocks in ``select`` on the slave and notes the arrival (both CLOCK_MONOTONIC).
Meanwhile ``--burners`` processes each burn ``--burn-ms`` of CPU every 100 ms (like the frame
thread and its workers): at the normal policy, at SCHED_FIFO 10 (the emulator's real-time frame
priority), at the normal policy with nice -10, at SCHED_FIFO 10 pinned to the last CPU, and pinned
there with the kernel's unbound workqueue moved to the other CPUs (what the emulator's real-time
session does when permitted: ``firmware_bridge.cpu_isolation``; needs root, else that case says so).
``--hogs N`` adds N ``yes`` processes for every case (one core kept busy each).
Linux moves pty bytes from the writer's side to the reader's side in a kernel worker thread of
the normal policy (flush_to_ldisc, on a workqueue): while real-time threads hold the CPU that
worker waits, however high the reader's and the writer's priorities.
"""

from __future__ import annotations

import argparse
import os
import select
import sys
import threading
import time
import tty
from multiprocessing import Process, Queue

import numpy as np

PAYLOAD = bytes(range(89))


def _fifo(prio: int) -> bool:
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
        return True
    except (PermissionError, OSError):
        return False


def burner(burn_s: float, duration_s: float, fifo: bool | str, offset_s: float) -> None:
    if fifo == "nice":
        os.setpriority(os.PRIO_PROCESS, 0, -10)
    elif fifo == "pinned":
        os.sched_setaffinity(0, {max(os.sched_getaffinity(0))})
        _fifo(10)
    elif fifo:
        _fifo(10)
    t_end = time.monotonic() + duration_s
    next_t = time.monotonic() + offset_s
    while time.monotonic() < t_end:
        time.sleep(max(0.0, next_t - time.monotonic()))
        t_stop = time.monotonic() + burn_s
        x = 0
        while time.monotonic() < t_stop:
            x += 1
        next_t += 0.1


def reader(path: str, n: int, out: Queue) -> None:
    _fifo(30)
    fd = os.open(path, os.O_RDWR | os.O_NOCTTY)
    tty.setraw(fd)
    got, arrivals = 0, []
    while len(arrivals) < n:
        r, _, _ = select.select([fd], [], [], 2.0)
        if not r:
            break
        got += len(os.read(fd, 4096))
        while got >= len(PAYLOAD):
            got -= len(PAYLOAD)
            arrivals.append(time.monotonic_ns())
    out.put(arrivals)


def case(burners: int, burn_ms: float, fifo: bool | str, duration_s: float, hogs: int = 0) -> np.ndarray:
    import subprocess

    isolation = None
    if fifo == "isolated":
        from firmware_bridge.cpu_isolation import CpuIsolation

        isolation = CpuIsolation()
        if not isolation.apply([threading.get_native_id()]).applied:  # moves the mask (this thread: pinned)
            raise PermissionError(isolation.report.reason)
        os.sched_setaffinity(0, isolation.cpus)  # the writer itself stays free; the burners pin themselves
        fifo = "pinned"
    hog_procs = [subprocess.Popen(["yes"], stdout=subprocess.DEVNULL) for _ in range(hogs)]
    master, slave = os.openpty()
    tty.setraw(slave)
    path = os.ttyname(slave)
    n = int(duration_s / 0.037)
    q: Queue = Queue()
    rd = Process(target=reader, args=(path, n, q))
    rd.start()
    time.sleep(0.3)
    procs = [Process(target=burner, args=(burn_ms / 1e3, duration_s + 1, fifo, 0.01 * i)) for i in range(burners)]
    for p in procs:
        p.start()
    _fifo(20)
    sent = []
    next_t = time.monotonic() + 0.2
    for _ in range(n):
        time.sleep(max(0.0, next_t - time.monotonic()))
        sent.append(time.monotonic_ns())
        os.write(master, PAYLOAD)
        next_t += 0.037
    arrivals = q.get(timeout=10)
    rd.join()
    for p in procs:
        p.join()
    for h in hog_procs:
        h.kill()
        h.wait()
    if isolation is not None:
        isolation.restore()
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    os.close(master)
    os.close(slave)
    m = min(len(sent), len(arrivals))
    return (np.asarray(arrivals[:m]) - np.asarray(sent[:m])) / 1e6


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=10.0)
    p.add_argument("--burners", type=int, default=2)
    p.add_argument("--burn-ms", type=float, default=30.0)
    p.add_argument("--hogs", type=int, default=0)
    args = p.parse_args()
    sys.path.insert(0, os.path.dirname(__file__))
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    from realtime import calibration

    print(calibration(), flush=True)
    for label, burners, fifo in (("no burners", 0, False), ("burners SCHED_OTHER", args.burners, False),
                                 ("burners SCHED_FIFO 10", args.burners, True),
                                 ("burners nice -10", args.burners, "nice"),
                                 ("burners FIFO 10, 1 CPU", args.burners, "pinned"),
                                 ("FIFO 10, 1 CPU, isolated", args.burners, "isolated")):
        try:
            d = case(burners, args.burn_ms, fifo, args.duration, args.hogs)
        except PermissionError as exc:
            print(f"{label:22s}: not possible here ({exc})", flush=True)
            continue
        print(f"{label:22s} ({args.burners} x {args.burn_ms:.0f} ms per 100 ms): write -> read p50 "
              f"{np.median(d):6.3f}  p99 {np.percentile(d, 99):6.3f}  max {d.max():6.3f} ms  (n {d.size}); "
              f"{args.hogs} hogs; "
              f"load {os.getloadavg()[0]:.1f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
