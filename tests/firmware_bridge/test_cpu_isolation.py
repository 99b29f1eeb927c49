"""CPU isolation for real time: the kernel's mask format, the mask moved and put back, threads pinned
and unpinned, refusals that leave nothing changed (issue 16)."""

from __future__ import annotations

import os
import threading

import pytest

from firmware_bridge import RealTimePacer
from firmware_bridge.cpu_isolation import CpuIsolation, format_cpumask, parse_cpumask


@pytest.mark.parametrize("text, mask", [
    ("3\n", 0b11),
    ("1", 1),
    ("ff", 255),
    ("00000001,00000000", 1 << 32),            # CPU 32 alone
    ("f,0000000c", (0xF << 32) | 0xC),          # CPUs 2, 3, 32-35
])
def test_cpumask_text_as_the_kernel_writes_it(text, mask):
    assert parse_cpumask(text) == mask
    assert parse_cpumask(format_cpumask(mask)) == mask


def test_cpumask_formatting_groups_32_bits_as_the_kernel_requires():
    assert format_cpumask(0b01) == "1"
    assert format_cpumask(1 << 32 | 5) == "1,00000005"
    assert format_cpumask((1 << 64) | (1 << 33)) == "1,00000002,00000000"


@pytest.mark.parametrize("bad", ["", "  ", "xyz", "1,,2g"])
def test_cpumask_bad_text_is_named(bad):
    with pytest.raises(ValueError, match="CPU mask|hex"):
        parse_cpumask(bad)
    with pytest.raises(ValueError, match="at least one CPU"):
        format_cpumask(0)


class _Worker:
    """A real thread that waits, so its affinity can be set and read."""

    def __enter__(self):
        self.done = threading.Event()
        self.ready = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()
        self.ready.wait(10)
        return self

    def _run(self):
        self.tid = threading.get_native_id()
        self.ready.set()
        self.done.wait(30)

    def __exit__(self, *exc):
        self.done.set()
        self.thread.join(10)


def test_isolation_moves_the_workqueue_off_the_last_cpu_pins_the_threads_and_undoes_both(tmp_path):
    cpus = sorted(os.sched_getaffinity(0))
    everything = sum(1 << c for c in cpus)
    mask = tmp_path / "cpumask"
    mask.write_text(format_cpumask(everything) + "\n")
    with _Worker() as worker:
        before = os.sched_getaffinity(worker.tid)
        iso = CpuIsolation(boost=False, workqueue_path=mask, state_file=tmp_path / "note.json")
        report = iso.apply([worker.tid])
        if len(cpus) < 2:  # nothing to isolate from: nothing changed, and the reason says so
            assert not report.applied and "1 CPU" in report.reason
            assert parse_cpumask(mask.read_text()) == everything
            return
        assert report.applied and report.rt_cpu == cpus[-1] and report.threads == 1
        assert parse_cpumask(mask.read_text()) == everything & ~(1 << cpus[-1])
        assert report.workqueue_cpus == tuple(cpus[:-1])
        assert os.sched_getaffinity(worker.tid) == {cpus[-1]}
        assert f"on CPU {cpus[-1]}" in report.line()
        iso.restore()
        assert os.sched_getaffinity(worker.tid) == before
        assert parse_cpumask(mask.read_text()) == everything


def test_a_mask_already_off_the_cpu_is_not_written_and_not_restored(tmp_path, monkeypatch):
    mask = tmp_path / "cpumask"
    mask.write_text("1\n")  # the kernel's workers already on CPU 0 only (an administrator's setting)
    iso = CpuIsolation(boost=False, cpus={0, 1}, workqueue_path=mask, state_file=tmp_path / "note.json")
    calls = []  # CPU 1 may not exist on this machine: record instead of pinning
    monkeypatch.setattr(os, "sched_setaffinity", lambda tid, cpus: calls.append((tid, set(cpus))))
    report = iso.apply([os.getpid()])
    assert report.applied and report.workqueue_cpus == (0,)
    assert mask.read_text() == "1\n"
    mask.write_text("3\n")
    iso.restore()
    assert mask.read_text() == "3\n"  # never written by us: left as the administrator set it
    assert calls[0] == (os.getpid(), {1})


def test_a_mask_changed_by_someone_else_during_the_run_is_left_alone(tmp_path, monkeypatch):
    mask = tmp_path / "cpumask"
    mask.write_text("3\n")
    monkeypatch.setattr(os, "sched_setaffinity", lambda tid, cpus: None)
    iso = CpuIsolation(boost=False, cpus={0, 1}, workqueue_path=mask, state_file=tmp_path / "note.json")
    assert iso.apply([os.getpid()]).applied
    assert mask.read_text() == "1"
    mask.write_text("2")  # another program moved it meanwhile
    iso.restore()
    assert mask.read_text() == "2"


def test_a_refused_mask_changes_nothing_and_says_why(tmp_path, monkeypatch):
    with _Worker() as worker:
        before = os.sched_getaffinity(worker.tid)
        missing = CpuIsolation(boost=False, cpus={0, 1}, workqueue_path=tmp_path / "no" / "cpumask",
                               state_file=tmp_path / "note.json")
        report = missing.apply([worker.tid])
        assert not report.applied and "cannot read" in report.reason and "cpumask" in report.reason
        assert "off" in report.line()
        mask = tmp_path / "cpumask"
        mask.write_text("3\n")

        def refuse(self, *a, **k):
            raise PermissionError(13, "Permission denied")

        monkeypatch.setattr(type(mask), "write_text", refuse)
        note = tmp_path / "note.json"
        report = CpuIsolation(boost=False, cpus={0, 1}, workqueue_path=mask, state_file=note).apply([worker.tid])
        assert not report.applied and "needs root" in report.reason
        assert mask.read_text() == "3\n"
        assert os.sched_getaffinity(worker.tid) == before  # pinning alone would not help: not done
        assert not CpuIsolation(boost=False, cpus={0}, workqueue_path=mask, state_file=note).apply([worker.tid]).applied
        nobody = CpuIsolation(boost=False, cpus={0, 1}, workqueue_path=mask, state_file=note).apply([])
        assert "no real-time threads" in nobody.reason


def test_a_thread_that_cannot_be_pinned_puts_the_mask_back(tmp_path, monkeypatch):
    mask = tmp_path / "cpumask"
    mask.write_text("3\n")

    def refuse(tid, cpus):
        raise OSError(22, "Invalid argument")

    monkeypatch.setattr(os, "sched_setaffinity", refuse)
    iso = CpuIsolation(boost=False, cpus={0, 1}, workqueue_path=mask, state_file=tmp_path / "note.json")
    report = iso.apply([os.getpid()])
    assert not report.applied and "cannot pin" in report.reason
    assert parse_cpumask(mask.read_text()) == 3


def test_realtime_pacer_isolates_exactly_the_threads_it_made_real_time(tmp_path, monkeypatch):
    import firmware_bridge.pacing as pacing

    policy = {1: os.SCHED_OTHER, 2: os.SCHED_OTHER, 3: os.SCHED_FIFO}  # 3: the device I/O thread
    affinity = {1: {0, 1}, 2: {0, 1}, 3: {0, 1}}
    monkeypatch.setattr(pacing, "_thread_ids", lambda: [1, 2, 3])
    monkeypatch.setattr(pacing.threading, "get_native_id", lambda: 1)
    monkeypatch.setattr(os, "sched_getscheduler", lambda tid: policy[tid])
    monkeypatch.setattr(os, "sched_getparam", lambda tid: os.sched_param(0))
    monkeypatch.setattr(os, "sched_setscheduler", lambda tid, p, param: policy.__setitem__(tid, p))
    monkeypatch.setattr(os, "sched_getaffinity", lambda tid: set(affinity[tid]))
    monkeypatch.setattr(os, "sched_setaffinity", lambda tid, cpus: affinity.__setitem__(tid, set(cpus)))
    mask = tmp_path / "cpumask"
    mask.write_text("3\n")
    iso = CpuIsolation(boost=False, cpus={0, 1}, workqueue_path=mask, state_file=tmp_path / "note.json")
    pacer = RealTimePacer(priority=10, isolate=iso)
    pacer.start(0)
    assert affinity == {1: {1}, 2: {1}, 3: {0, 1}}  # the I/O thread stays free to run anywhere
    assert mask.read_text() == "1"
    assert "2 real-time frame threads on CPU 1" in "\n".join(pacer.summary().lines())
    pacer.stop()
    assert affinity == {1: {0, 1}, 2: {0, 1}, 3: {0, 1}} and mask.read_text() == "3"
    assert policy == {1: os.SCHED_OTHER, 2: os.SCHED_OTHER, 3: os.SCHED_FIFO}
    plain = RealTimePacer(priority=10)  # isolation is the session's choice, not the pacer's default
    plain.start(0)
    assert plain.isolation is None and affinity[1] == {0, 1}
    plain.stop()


def test_the_mask_a_killed_run_left_behind_is_restored_by_the_next_run(tmp_path, monkeypatch):
    import json
    import subprocess
    import sys

    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()  # a process id that no longer runs: the killed run
    mask, note = tmp_path / "cpumask", tmp_path / "note.json"
    mask.write_text("1\n")  # what the killed run wrote; it had found "3"
    note.write_text(json.dumps({"pid": dead.pid, "path": str(mask), "saved": "3", "written": 1}))
    monkeypatch.setattr(os, "sched_setaffinity", lambda tid, cpus: None)
    iso = CpuIsolation(boost=False, cpus={0, 1}, workqueue_path=mask, state_file=note)
    assert iso.apply([os.getpid()]).applied
    assert json.loads(note.read_text())["pid"] == os.getpid()  # the note is this run's now
    iso.restore()
    assert mask.read_text() == "3" and not note.exists()


def test_a_note_of_a_live_run_is_not_taken_over(tmp_path, monkeypatch):
    import json

    mask, note = tmp_path / "cpumask", tmp_path / "note.json"
    mask.write_text("1\n")  # another emulator, still running, isolated its frame threads
    note.write_text(json.dumps({"pid": os.getppid(), "path": str(mask), "saved": "3", "written": 1}))
    monkeypatch.setattr(os, "sched_setaffinity", lambda tid, cpus: None)
    iso = CpuIsolation(boost=False, cpus={0, 1}, workqueue_path=mask, state_file=note)
    assert iso.apply([os.getpid()]).applied  # the mask already keeps CPU 1 free: nothing written
    iso.restore()
    assert mask.read_text() == "1\n" and json.loads(note.read_text())["pid"] == os.getppid()
