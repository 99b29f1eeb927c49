"""The kernel's unbound workers found in /proc, reniced for a run and put back (issue 16)."""

from __future__ import annotations

import os
import time

import pytest

from firmware_bridge.cpu_isolation import CpuIsolation
from firmware_bridge.kernel_workers import WorkerBoost, unbound_workers


def _proc(tmp_path, tasks: dict[int, tuple[str, int]], children: bool = True):
    """A /proc with these processes (pid -> (comm, parent pid)); kthreadd's children file or not."""
    for pid, (comm, ppid) in tasks.items():
        d = tmp_path / str(pid)
        d.mkdir(parents=True, exist_ok=True)
        (d / "comm").write_text(comm + "\n")
        (d / "stat").write_text(f"{pid} ({comm}) I {ppid} 0 0 0 -1 69238880 0 0 0 0\n")
    if children:
        kids = [str(p) for p, (_, ppid) in tasks.items() if ppid == 2]
        (tmp_path / "2" / "task" / "2").mkdir(parents=True, exist_ok=True)
        (tmp_path / "2" / "task" / "2" / "children").write_text(" ".join(kids) + " \n")
    return tmp_path


TASKS = {
    2: ("kthreadd", 0),
    11: ("kworker/u8:0-events_unbound", 2),
    12: ("kworker/0:1-mm_percpu_wq", 2),     # a per-CPU worker: not ours to touch
    13: ("ksoftirqd/0", 2),
    14: ("kworker/u9:1", 2),
    300: ("kworker/u8:0 (fake)", 1),          # a user process named like one: not a kernel thread
    301: ("python", 1),
}


@pytest.mark.parametrize("children", [True, False])
def test_unbound_workers_are_kthreadd_children_named_kworker_u(tmp_path, children):
    proc = _proc(tmp_path, TASKS, children=children)
    assert unbound_workers(proc) == [11, 14]


def test_no_proc_means_no_workers(tmp_path):
    assert unbound_workers(tmp_path / "absent") == []


class _Nice:
    def __init__(self, monkeypatch, nice: dict[int, int], refuse: set[int] = frozenset()):
        self.nice, self.refuse = nice, refuse
        monkeypatch.setattr(os, "getpriority", lambda which, pid: self._get(pid))
        monkeypatch.setattr(os, "setpriority", lambda which, pid, v: self._set(pid, v))

    def _get(self, pid):
        if pid not in self.nice:
            raise ProcessLookupError(3, "No such process")
        return self.nice[pid]

    def _set(self, pid, v):
        if pid in self.refuse:
            raise PermissionError(1, "Operation not permitted")
        if pid not in self.nice:
            raise ProcessLookupError(3, "No such process")
        self.nice[pid] = v


def test_boost_renices_new_workers_and_puts_back_only_its_own(monkeypatch):
    fake = _Nice(monkeypatch, {11: 0, 14: -20, 15: 5})
    found = [[11, 14]]
    boost = WorkerBoost(period_s=0.01, workers=lambda: found[0])
    assert boost.start() == 1                   # 14 is a high-priority worker already at -20
    assert fake.nice == {11: -20, 14: -20, 15: 5}
    found[0] = [11, 14, 15, 99]                 # the kernel started 15; 99 retired before the look
    for _ in range(500):
        if fake.nice[15] == -20:
            break
        time.sleep(0.01)
    assert fake.nice[15] == -20
    fake.nice[11] = 3                           # someone else changed 11 meanwhile: left as it is
    del fake.nice[14]
    boost.stop()
    assert fake.nice == {11: 3, 15: 5}
    with pytest.raises(ValueError, match="nice"):
        WorkerBoost(nice=-21)
    with pytest.raises(ValueError, match="period"):
        WorkerBoost(period_s=0)


def test_boost_refused_changes_nothing(monkeypatch):
    fake = _Nice(monkeypatch, {11: 0, 14: 0}, refuse={14})
    boost = WorkerBoost(workers=lambda: [11, 14])
    with pytest.raises(PermissionError):
        boost.start()
    assert fake.nice == {11: 0, 14: 0}


def test_isolation_reports_the_boost_and_undoes_it(tmp_path, monkeypatch):
    monkeypatch.setattr(os, "sched_setaffinity", lambda tid, cpus: None)
    mask = tmp_path / "cpumask"
    mask.write_text("3\n")
    fake = _Nice(monkeypatch, {11: 0})
    iso = CpuIsolation(cpus={0, 1}, workqueue_path=mask, state_file=tmp_path / "n.json",
                       boost=WorkerBoost(workers=lambda: [11]))
    report = iso.apply([os.getpid()])
    assert report.applied and report.workers_boosted == 1 and fake.nice[11] == -20
    assert "at nice -20 (1 reniced at the start)" in report.line()
    iso.restore()
    assert fake.nice[11] == 0 and mask.read_text() == "3"
    refused = _Nice(monkeypatch, {11: 0}, refuse={11})
    iso = CpuIsolation(cpus={0, 1}, workqueue_path=mask, state_file=tmp_path / "n.json",
                       boost=WorkerBoost(workers=lambda: [11]))
    report = iso.apply([os.getpid()])
    assert report.applied and report.workers_boosted is None and "not reniced" in report.line()
    assert refused.nice[11] == 0 and mask.read_text() == "1"  # the mask and the pin still hold
    iso.restore()
