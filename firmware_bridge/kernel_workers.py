"""The kernel's unbound workqueue workers at a high share of their CPU, for a real-time run.

Why (issue 16, BENCHMARKS.md "CPU isolation"): with the frame threads isolated on their own CPU
(:mod:`firmware_bridge.cpu_isolation`), the worker that carries a pty's bytes
(``flush_to_ldisc``, on an unbound ``kworker/u*`` thread of the normal policy, nice 0) still
competes on the other CPUs with whatever else runs there. Against one ``yes`` hog, Linux's fair
scheduler (EEVDF) sometimes lets it wait a whole scheduler tick (~4 ms) before it runs: measured
with ``perf sched``, and in ``bench/realtime.py``'s split, the flight computer's request took p99
3.4-3.6 ms from its write to the emulator's read. At nice -20 (the weight of the kernel's own
high-priority pools, ``kworker/u*H``), the same hop took p99 0.36 ms.

:class:`WorkerBoost` renices every unbound kworker to nice -20 when the run starts, looks again
every second for workers the kernel started since (it starts and retires them as needed), and
puts every one it changed back to its own nice at the end (only if still at -20 and alive).
Renicing kernel threads needs root; refused, it reports so and changes nothing.
"""

from __future__ import annotations

import logging
import os
import threading
from collections.abc import Callable
from pathlib import Path

__all__ = ["WORKER_NICE", "WorkerBoost", "unbound_workers"]

log = logging.getLogger("firmware_bridge")

WORKER_NICE = -20
KTHREADD = 2  # every kernel thread is a child of kthreadd


def unbound_workers(proc: Path | str = "/proc") -> list[int]:
    """Process ids of the kernel's unbound workqueue workers (``kworker/u*``), from ``proc``."""
    proc = Path(proc)
    try:
        pids = [int(p) for p in (proc / str(KTHREADD) / "task" / str(KTHREADD) / "children").read_text().split()]
    except (OSError, ValueError):  # a kernel without CONFIG_PROC_CHILDREN: every process's parent
        pids = []
        for entry in proc.iterdir() if proc.is_dir() else ():
            if entry.name.isdigit():
                try:
                    fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
                except (OSError, IndexError):
                    continue
                if len(fields) > 1 and fields[1] == str(KTHREADD):
                    pids.append(int(entry.name))
    out = []
    for pid in pids:
        try:
            name = (proc / str(pid) / "comm").read_text()
        except OSError:  # retired meanwhile
            continue
        if name.startswith("kworker/u"):
            out.append(pid)
    return sorted(out)


class WorkerBoost:
    """Unbound kworkers at ``nice`` for a run; ``cpus``: where its own re-scan thread may run."""

    def __init__(self, *, nice: int = WORKER_NICE, period_s: float = 1.0, cpus: set[int] | None = None,
                 workers: Callable[[], list[int]] = unbound_workers) -> None:
        if not -20 <= nice <= 19:
            raise ValueError(f"nice must be -20..19, got {nice}")
        if not period_s > 0:
            raise ValueError(f"period_s must be > 0, got {period_s}")
        self.nice, self.period_s, self.cpus, self._workers = nice, period_s, cpus, workers
        self.saved: dict[int, int] = {}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()

    def start(self) -> int:
        """Renice the workers now and keep doing it; the number reniced. ``PermissionError`` when
        refused (nothing changed)."""
        self._pass(first=True)
        self._thread = threading.Thread(target=self._run, name="stemu-kworker-boost", daemon=True)
        self._thread.start()
        return len(self.saved)

    def stop(self) -> None:
        """Stop looking, and put every worker it changed back (if still at ``nice``)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5)
            self._thread = None
        with self._lock:
            for pid, nice in self.saved.items():
                try:
                    if os.getpriority(os.PRIO_PROCESS, pid) == self.nice:
                        os.setpriority(os.PRIO_PROCESS, pid, nice)
                except OSError:  # retired meanwhile (or its id reused by a process we must not touch)
                    pass
            self.saved = {}

    def _run(self) -> None:
        try:  # started by a pinned SCHED_FIFO frame thread: this one is neither
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
            if self.cpus:
                os.sched_setaffinity(0, self.cpus)
        except OSError:
            pass
        while not self._stop.wait(self.period_s):
            self._pass(first=False)

    def _pass(self, *, first: bool) -> None:
        with self._lock:
            if self._stop.is_set() and not first:
                return
            for pid in self._workers():
                if pid in self.saved:
                    continue
                try:
                    nice = os.getpriority(os.PRIO_PROCESS, pid)
                    if nice <= self.nice:
                        continue
                    os.setpriority(os.PRIO_PROCESS, pid, self.nice)
                    self.saved[pid] = nice
                except PermissionError:
                    if first:
                        self._undo()
                        raise
                except OSError:  # retired meanwhile
                    continue

    def _undo(self) -> None:
        """Put back what the first pass changed before it was refused (the lock held)."""
        for pid, nice in self.saved.items():
            try:
                os.setpriority(os.PRIO_PROCESS, pid, nice)
            except OSError:
                pass
        self.saved = {}
