"""CPU isolation for real time: the computing real-time threads on one CPU, the kernel's
unbound workers on the others.

Why (issue 16, BENCHMARKS.md "CPU isolation"): Linux carries every byte of a pseudo-terminal
from one side to the other in a kernel worker of the *normal* policy (``flush_to_ldisc``, queued
on the unbound workqueue). A SCHED_FIFO frame thread that computes for ~10 ms starves that worker
whenever the worker is woken on the frame thread's CPU, however high the priorities of the
device I/O process and of the flight computer: the flight computer's request and the tracker's
reply each wait for the rest of the frame's computation. ``bench/pty_latency.py`` (no emulator
code, one core hogged): write -> read p99 29 ms with a computing SCHED_FIFO thread, 0.14 ms when
that thread is pinned to one CPU and the unbound workqueue to the others.

:class:`CpuIsolation` does this for a run and undoes it after it:

* the frame process's real-time threads are pinned to the **last** CPU the process may use
  (``sched_setaffinity``; a process may always pin its own threads). Threads they start later
  inherit the pin;
* the kernel's unbound-workqueue CPU mask (``/sys/devices/virtual/workqueue/cpumask``, writable
  by root) is set to the other CPUs, and put back at the end only if nobody changed it meanwhile
  (a second emulator, an administrator). A note of the change is kept in
  ``/tmp/stemu-workqueue-cpumask.json`` (:data:`STATE_FILE`) while the run lasts: a run killed
  with SIGKILL cannot put the mask back, so the next run that finds the note of a dead process
  and the mask it wrote still in place takes the note's original mask as the one to restore;
* those workers at nice -20 while the run lasts (:mod:`firmware_bridge.kernel_workers`: on the
  other CPUs they still compete with the machine's other programs, and the fair scheduler let
  them wait up to a tick against one CPU hog). Refused, the rest still holds (reported). A
  killed run leaves them at -20 until the kernel retires them.

It is all or nothing: pinning alone does not help (the worker still runs on the pinned CPU) and
costs the frame process its other cores, so when the mask cannot be written (no privilege, one
CPU, a kernel without the file) nothing is changed and the reason is reported.
"""

from __future__ import annotations

import json
import logging
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

from .kernel_workers import WORKER_NICE, WorkerBoost

__all__ = ["STATE_FILE", "WORKQUEUE_CPUMASK", "CpuIsolation", "IsolationReport", "format_cpumask", "parse_cpumask"]

log = logging.getLogger("firmware_bridge")

WORKQUEUE_CPUMASK = Path("/sys/devices/virtual/workqueue/cpumask")
STATE_FILE = Path(tempfile.gettempdir()) / "stemu-workqueue-cpumask.json"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def parse_cpumask(text: str) -> int:
    """The kernel's CPU-mask text (hex, comma-separated 32-bit groups: ``3``,
    ``ffffffff,00000001``) as an integer bit mask (bit N: CPU N)."""
    digits = text.strip().replace(",", "")
    if not digits:
        raise ValueError(f"empty CPU mask {text!r}; expected hex digits like '3' or 'ff,00000001'")
    try:
        return int(digits, 16)
    except ValueError:
        raise ValueError(f"CPU mask {text!r} is not hex digits in comma-separated 32-bit groups") from None


def format_cpumask(mask: int) -> str:
    """``mask`` in the kernel's format: hex, a comma between 32-bit groups (the kernel refuses a
    group longer than 8 digits)."""
    if mask <= 0:
        raise ValueError(f"a CPU mask needs at least one CPU, got {mask}")
    groups = []
    while mask:
        groups.append(mask & 0xFFFFFFFF)
        mask >>= 32
    return ",".join([f"{groups[-1]:x}", *(f"{g:08x}" for g in reversed(groups[:-1]))])


def _cpus(mask: int) -> tuple[int, ...]:
    return tuple(i for i in range(mask.bit_length()) if mask >> i & 1)


@dataclass
class IsolationReport:
    """What :meth:`CpuIsolation.apply` did (``applied`` False: nothing; ``reason`` says why)."""

    applied: bool
    rt_cpu: int | None = None
    workqueue_cpus: tuple[int, ...] = ()
    threads: int = 0
    reason: str = ""
    workers_boosted: int | None = None  # kworkers reniced at the start (None: not asked, or refused)
    boost_note: str = ""

    def line(self) -> str:
        if self.applied:
            boost = (f" at nice {WORKER_NICE} ({self.workers_boosted} reniced at the start)"
                     if self.workers_boosted is not None else f" ({self.boost_note})" if self.boost_note else "")
            return (f"CPU isolation: {self.threads} real-time frame threads on CPU {self.rt_cpu}, kernel "
                    f"unbound workers on CPU {','.join(map(str, self.workqueue_cpus))}{boost}")
        return f"CPU isolation: off ({self.reason})"


class CpuIsolation:
    """Pins real-time threads to one CPU and the kernel's unbound workers to the others, for one run.

    ``cpus``: the CPUs the process may use (default: its affinity); ``workqueue_path``: the
    kernel's unbound-workqueue mask file (a test passes a file of its own); ``boost``: also
    renice those workers for the run (:class:`~firmware_bridge.kernel_workers.WorkerBoost`;
    a ``WorkerBoost`` given: that one)."""

    def __init__(self, *, cpus: set[int] | None = None, workqueue_path: Path | str = WORKQUEUE_CPUMASK,
                 state_file: Path | str = STATE_FILE, boost: bool | WorkerBoost = True) -> None:
        self.cpus = set(os.sched_getaffinity(0) if cpus is None else cpus)
        self.workqueue_path = Path(workqueue_path)
        self.state_file = Path(state_file)
        self._saved_affinity: dict[int, set[int]] = {}
        self._saved_mask: str | None = None
        self._written_mask: int | None = None
        self.boost = boost
        self._boost: WorkerBoost | None = None
        self.report = IsolationReport(False, reason="not applied yet")

    def apply(self, tids: list[int]) -> IsolationReport:
        """Pin ``tids`` (native thread ids) to the last CPU and move the kernel's unbound workers
        off it; on any refusal nothing stays changed."""
        if len(self.cpus) < 2:
            return self._off(f"{len(self.cpus)} CPU available: nothing to isolate from")
        if not tids:
            return self._off("no real-time threads to pin")
        rt_cpu = max(self.cpus)
        try:
            current_text = self.workqueue_path.read_text()
            current = parse_cpumask(current_text)
        except (OSError, ValueError) as exc:
            return self._off(f"cannot read {self.workqueue_path}: {exc}")
        original = self._left_by_a_killed_run(current)
        if original is not None:  # a killed run's mask: ours to put back at the end
            log.info("CPU isolation: %s was left at %s by a killed run; its original %s is restored after this run",
                     self.workqueue_path, current_text.strip(), original)
            current_text, current = original, parse_cpumask(original)
        wanted = current & ~(1 << rt_cpu)
        if not wanted & sum(1 << c for c in self.cpus):
            wanted = sum(1 << c for c in self.cpus if c != rt_cpu)
        try:
            if wanted != current or original is not None:
                self.workqueue_path.write_text(format_cpumask(wanted))
                self._saved_mask, self._written_mask = current_text.strip(), wanted
                self._note()
        except OSError as exc:
            return self._off(f"cannot write {self.workqueue_path} ({exc.strerror or exc}); needs root")
        try:
            for tid in tids:
                saved = os.sched_getaffinity(tid)
                os.sched_setaffinity(tid, {rt_cpu})
                self._saved_affinity[tid] = saved
        except OSError as exc:
            self.restore()
            return self._off(f"cannot pin thread to CPU {rt_cpu} ({exc.strerror or exc})")
        self.report = IsolationReport(True, rt_cpu, _cpus(wanted), len(tids))
        if self.boost is not False:
            booster = self.boost if isinstance(self.boost, WorkerBoost) else WorkerBoost(cpus=self.cpus - {rt_cpu})
            try:
                self.report.workers_boosted = booster.start()
                self._boost = booster
            except PermissionError as exc:  # the mask and the pin still keep the frame threads off them
                self.report.boost_note = f"not reniced: {exc.strerror or exc}"
        if self._saved_mask is not None:
            log.info("%s (kernel mask %s was %s; restored at the end; by hand: echo %s > %s)",
                     self.report.line(), format_cpumask(wanted), self._saved_mask, self._saved_mask,
                     self.workqueue_path)
        else:
            log.info("%s (the kernel mask already kept them off it)", self.report.line())
        return self.report

    def restore(self) -> None:
        """Undo :meth:`apply`: workers' nice, thread affinities, the mask (unless changed since)."""
        if self._boost is not None:
            self._boost.stop()
            self._boost = None
        for tid, cpus in self._saved_affinity.items():
            try:
                os.sched_setaffinity(tid, cpus)
            except OSError:  # the thread has ended
                pass
        self._saved_affinity = {}
        if self._saved_mask is not None:
            try:
                if parse_cpumask(self.workqueue_path.read_text()) == self._written_mask:
                    self.workqueue_path.write_text(self._saved_mask)
                else:
                    log.info("CPU isolation: the kernel mask %s was changed by someone else; left as it is",
                             self.workqueue_path)
            except (OSError, ValueError) as exc:
                log.warning("CPU isolation: could not restore %s to %s (%s)", self.workqueue_path,
                            self._saved_mask, exc)
            self._forget()
        self._saved_mask = self._written_mask = None

    def _note(self) -> None:
        try:
            self.state_file.write_text(json.dumps({"pid": os.getpid(), "path": str(self.workqueue_path),
                                                   "saved": self._saved_mask, "written": self._written_mask}))
        except OSError as exc:  # the change is still undone at the end of this run
            log.info("CPU isolation: no note of the change in %s (%s)", self.state_file, exc)

    def _forget(self) -> None:
        try:
            note = json.loads(self.state_file.read_text())
            if note.get("pid") == os.getpid() and note.get("path") == str(self.workqueue_path):
                self.state_file.unlink()
        except (OSError, ValueError):
            pass

    def _left_by_a_killed_run(self, current: int) -> str | None:
        """The original mask a killed run noted, if the mask it wrote is still in place."""
        try:
            note = json.loads(self.state_file.read_text())
            if (note.get("path") == str(self.workqueue_path) and note.get("written") == current
                    and not _alive(int(note["pid"])) and note.get("saved")):
                parse_cpumask(note["saved"])
                return str(note["saved"])
        except (OSError, ValueError, KeyError, TypeError):
            pass
        return None

    def _off(self, reason: str) -> IsolationReport:
        self.report = IsolationReport(False, reason=reason)
        log.info(self.report.line())
        return self.report
