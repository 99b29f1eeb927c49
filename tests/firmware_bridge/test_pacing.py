"""Pacers: absolute deadlines, overrun counting, lockstep timeout, byte pacing; public names."""

from __future__ import annotations

import os
import time

import pytest

from firmware_bridge import BytePacer, LockstepPacer, LockstepTimeoutError, RealTimePacer


def test_realtime_events_are_never_early_and_scheduled_from_one_start():
    pacer = RealTimePacer()
    pacer.start(5_000_000_000)
    calls = []
    for k in range(1, 6):
        t_ns = 5_000_000_000 + k * 10_000_000
        pacer.wait_until(t_ns, calls.append)
        assert time.perf_counter_ns() >= pacer.deadline_ns(t_ns)
    # Deadlines are absolute: the 5th is exactly 50 ms after the start, whatever happened between.
    assert pacer.deadline_ns(5_050_000_000) - pacer.deadline_ns(5_000_000_000) == 50_000_000
    assert all(0 < c <= 0.02 for c in calls)  # the waiting time went to the service callback
    assert pacer.summary().events == 5


def test_realtime_counts_an_overrun_when_the_deadline_already_passed():
    pacer = RealTimePacer()
    pacer.start(0)
    pacer.wait_until(-1_000_000, lambda _s: None)
    assert pacer.overruns == 1
    assert pacer.summary().overruns == 1


def test_lockstep_timeout_is_a_clear_error_not_a_hang():
    pacer = LockstepPacer(timeout_s=0.05)
    pacer.start(0)
    with pytest.raises(LockstepTimeoutError, match=r"lockstep frame 7: .*no WRITE FILE.*0.05 s") as info:
        pacer.wait_for_reply(lambda: False, lambda _s: None, 7, "WRITE FILE")
    assert info.value.frame == 7 and pacer.reply_timeouts == 1


def test_lockstep_returns_when_the_reply_arrives():
    pacer = LockstepPacer(timeout_s=5)
    pacer.start(0)
    state = {"n": 0}

    def service(_s):
        state["n"] += 1

    assert pacer.wait_for_reply(lambda: state["n"] >= 3, service, 1, "reply")
    assert state["n"] == 3


@pytest.mark.parametrize("kwargs, match", [({"spin_s": 1.0}, "spin_s"), ({"priority": 500}, "priority"),
                                           ({"nice": -21}, "nice"), ({"nice": 20}, "nice")])
def test_pacer_arguments_are_checked(kwargs, match):
    with pytest.raises(ValueError, match=match):
        RealTimePacer(**kwargs)
    with pytest.raises(ValueError, match="timeout_s"):
        LockstepPacer(timeout_s=0)


def test_byte_pacer_releases_each_byte_when_its_last_bit_is_due():
    clock = [1_000]
    out: list[bytes] = []
    pacer = BytePacer(lambda b: out.append(b) or len(b), baud=50, clock=lambda: clock[0])  # 200 ms per byte
    assert pacer.byte_ns == 200_000_000  # 10 bits (8N1) / 50 baud
    assert pacer.send(b"abc")
    assert pacer.busy_until_ns() == 1_000 + 600_000_000
    assert pacer.next_due_ns() == 1_000 + 200_000_000
    pacer.pump()
    assert out == []  # nothing has fully crossed the wire yet
    clock[0] += 199_999_999
    pacer.pump()
    assert out == []
    clock[0] += 1
    pacer.pump()
    assert out == [b"a"]
    assert pacer.next_due_ns(chunk_ns=10**9) == 1_000 + 600_000_000  # the rest ends with the queue
    clock[0] += 10**9  # late pump: everything overdue goes at once, in order
    assert pacer.pump() == 2
    assert out == [b"a", b"bc"] and pacer.pending == 0
    assert pacer.next_due_ns() is None and pacer.next_due_s() == float("inf")
    assert pacer.busy_until_ns() == clock[0]
    # a new burst starts its own schedule when the wire is idle
    assert pacer.send(b"d")
    assert pacer.next_due_s() == pytest.approx(0.2)
    with pytest.raises(ValueError, match="baud"):
        BytePacer(lambda b: 0, baud=10)
    with pytest.raises(ValueError, match="capacity"):
        BytePacer(lambda b: 0, baud=9600, capacity=0)


def test_byte_pacer_refuses_a_write_that_does_not_fit_whole():
    pacer = BytePacer(lambda b: len(b), baud=9600, capacity=10, clock=lambda: 0)
    assert pacer.send(b"x" * 8)
    assert not pacer.send(b"yyy")  # 8 + 3 > 10: refused whole, nothing of it queued
    assert pacer.pending == 8
    assert pacer.send(b"zz")
    assert pacer.pending == 10


class _FakeScheduler:
    """Threads 1 (the caller), 2 (a worker) in the normal policy at nice 0, 3 already SCHED_FIFO 20."""

    def __init__(self, monkeypatch) -> None:
        import firmware_bridge.pacing as pacing

        self.policy = {1: os.SCHED_OTHER, 2: os.SCHED_OTHER, 3: os.SCHED_FIFO}
        self.param = {1: 0, 2: 0, 3: 20}
        self.nice = {1: 0, 2: 0, 3: 0}
        monkeypatch.setattr(pacing, "_thread_ids", lambda: [1, 2, 3])
        monkeypatch.setattr(pacing.threading, "get_native_id", lambda: 1)
        monkeypatch.setattr(pacing.os, "sched_getscheduler", lambda tid: self.policy[tid])
        monkeypatch.setattr(pacing.os, "sched_getparam", lambda tid: os.sched_param(self.param[tid]))
        monkeypatch.setattr(pacing.os, "sched_setscheduler", self._set)
        monkeypatch.setattr(pacing.os, "getpriority", lambda which, tid: self.nice[tid])
        monkeypatch.setattr(pacing.os, "setpriority", lambda which, tid, v: self.nice.__setitem__(tid, v))

    def _set(self, tid, policy, param) -> None:
        self.policy[tid], self.param[tid] = policy, param.sched_priority


@pytest.mark.parametrize("priority, nice, fifo, niced", [
    (10, None, {1, 2}, set()),   # SCHED_FIFO for every normal-policy thread
    (None, -10, set(), {1, 2}),  # the normal policy, niced (the kernel's pty worker is not starved)
    (10, -10, {1}, {2}),         # SCHED_FIFO for the calling (frame) thread only, its workers niced
])
def test_realtime_pacer_scheduling_goes_to_the_right_threads_and_is_restored(monkeypatch, priority, nice,
                                                                            fifo, niced):
    fake = _FakeScheduler(monkeypatch)
    pacer = RealTimePacer(priority=priority, nice=nice)
    pacer.start(0)
    assert pacer.priority_granted
    assert {t for t in (1, 2) if fake.policy[t] == os.SCHED_FIFO and fake.param[t] == 10} == fifo
    assert {t for t in (1, 2, 3) if fake.nice[t] == -10} == niced
    assert fake.policy[3] == os.SCHED_FIFO and fake.param[3] == 20  # the I/O thread keeps its own
    pacer.stop()
    assert fake.policy == {1: os.SCHED_OTHER, 2: os.SCHED_OTHER, 3: os.SCHED_FIFO}
    assert fake.nice == {1: 0, 2: 0, 3: 0}
