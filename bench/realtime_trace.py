"""``bench/realtime.py --trace``: where a reply's time goes, per request, inside the emulator.

Wraps (in the benchmark's process only, the emulator's code is unchanged) the pty's (or TCP
socket's) reads and writes, the :class:`~firmware_bridge.wire.WireLink` queue and the device I/O thread's wake-ups,
and stamps each with ``time.monotonic_ns`` (CLOCK_MONOTONIC, the client's clock too). Per request
it then splits the client-measured latency into:

* ``wake``: client wrote the request -> the I/O thread's ``select`` returned in the kernel (a
  timestamp taken in C right after ``ppoll``, before the interpreter lock is taken again; the
  kernel's pty hop and the thread's wake-up). Needs ``gcc`` (else: with the GIL, ``gil`` 0);
* ``gil``: from there to the I/O thread running Python again (the interpreter lock);
* ``lock``: wake-up -> the device I/O thread's ``serve`` started (the loop lock);
* ``read``: ``serve`` started -> the request's bytes were read from the pty;
* ``device``: read -> the reply was queued on the wire;
* ``backlog``: wire time still owed to bytes queued before it (a Solution push);
* ``pace``: how late the WireLink handed the reply's last byte to the pty against its due time
  (queued + backlog + its own wire time);
* ``kernel``: the last write to the pty (socket) -> the client's read of it (the kernel's hop and
  the client's loop).
"""

from __future__ import annotations

import ctypes
import os
import shutil
import subprocess
import tempfile
import threading
import time

import numpy as np

COMPONENTS = ("wake", "gil", "lock", "read", "device", "backlog", "pace", "kernel")


_C = r"""
#define _GNU_SOURCE
#include <poll.h>
#include <stdint.h>
#include <time.h>
int ppoll_ts(struct pollfd *fds, int n, int64_t timeout_ns, int64_t *t_ns) {
    struct timespec to = {timeout_ns / 1000000000LL, timeout_ns % 1000000000LL}, now;
    int r = ppoll(fds, n, timeout_ns < 0 ? NULL : &to, NULL);
    clock_gettime(CLOCK_MONOTONIC, &now);
    *t_ns = (int64_t)now.tv_sec * 1000000000LL + now.tv_nsec;
    return r;
}
"""


class _PollFd(ctypes.Structure):
    _fields_ = [("fd", ctypes.c_int), ("events", ctypes.c_short), ("revents", ctypes.c_short)]


def _ppoll_ts():
    """``ppoll_ts`` from a tiny C library built now (None without a C compiler)."""
    d = tempfile.mkdtemp(prefix="stemu-trace-")
    src, lib = os.path.join(d, "ppoll_ts.c"), os.path.join(d, "ppoll_ts.so")
    with open(src, "w") as f:
        f.write(_C)
    try:
        subprocess.run(["gcc", "-O2", "-shared", "-fPIC", "-o", lib, src], check=True, capture_output=True)
        fn = ctypes.CDLL(lib).ppoll_ts  # a CDLL call releases the interpreter lock for its duration
    except (OSError, subprocess.CalledProcessError):
        return None
    finally:
        shutil.rmtree(d, ignore_errors=True)  # loaded (or failed): the files are no longer needed
    fn.argtypes = [ctypes.POINTER(_PollFd), ctypes.c_int, ctypes.c_int64, ctypes.POINTER(ctypes.c_int64)]
    fn.restype = ctypes.c_int
    return fn


class _Select:
    """Stands in for the ``select`` module in ``firmware_bridge.link``: ``select.select`` for reading,
    through ``ppoll_ts``, noting the kernel-side wake-up time of the device I/O thread."""

    def __init__(self, fn, module, kwakes: list[int]) -> None:
        self._fn, self._module, self._kwakes = fn, module, kwakes

    def __getattr__(self, name):
        return getattr(self._module, name)

    def select(self, rlist, wlist, xlist, timeout=None):
        if wlist or xlist or threading.current_thread().name != "stemu-device-io":
            return self._module.select(rlist, wlist, xlist, timeout)
        fds = (_PollFd * len(rlist))(*[_PollFd(fd, self._module.POLLIN, 0) for fd in rlist])
        t = ctypes.c_int64(0)
        r = self._fn(fds, len(rlist), -1 if timeout is None else int(timeout * 1e9), ctypes.byref(t))
        if r < 0:
            return self._module.select(rlist, wlist, xlist, 0)
        mask = self._module.POLLIN | self._module.POLLHUP | self._module.POLLERR
        ready = [fd for fd, p in zip(rlist, fds, strict=True) if p.revents & mask]
        if ready:
            self._kwakes.append(t.value)
        return ready, [], []


class Trace:
    def __init__(self) -> None:
        self.reads: list[tuple[int, int]] = []            # (t after os.read, bytes)
        self.writes: list[tuple[int, int, int]] = []      # (t before, t after os.write, bytes asked)
        self.queued: list[tuple[int, int, bool, int, bool]] = []  # (t, bytes, accepted, backlog, I/O thread)
        self.wakes: list[int] = []                        # I/O thread: select returned
        self.kwakes: list[int] = []                       # I/O thread: ppoll returned (kernel side)
        self.serves: list[int] = []                       # I/O thread: serve() entered (lock held)
        self._undo: list[tuple[object, str, object]] = []

    def install(self) -> None:
        import firmware_bridge.closed_loop as cl
        import firmware_bridge.device_io as dio
        from firmware_bridge.pty_link import PtyLink
        from firmware_bridge.tcp_link import TcpLink
        from firmware_bridge.wire import WireLink

        tr = self
        clock = time.monotonic_ns

        def reader(orig):
            def read_some(self, size, timeout_s):
                data = orig(self, size, timeout_s)
                if data:
                    tr.reads.append((clock(), len(data)))
                return data
            return read_some

        def writer(orig):
            def write_some(self, data):
                t0 = clock()
                n = orig(self, data)
                tr.writes.append((t0, clock(), len(data)))
                return n
            return write_some

        orig_queue = WireLink.write

        def queue(self, data):
            t = clock()
            backlog = self.backlog_ns()
            n = orig_queue(self, data)
            tr.queued.append((t, len(data), n > 0, backlog, threading.current_thread().name == "stemu-device-io"))
            return n

        orig_wait = dio.wait_readable

        def wait(links, timeout_s):
            ready = orig_wait(links, timeout_s)
            if ready and threading.current_thread().name == "stemu-device-io":
                tr.wakes.append(clock())
            return ready

        orig_serve = cl.ClosedLoop.serve

        def serve(self, ready):
            if ready and threading.current_thread().name == "stemu-device-io":
                tr.serves.append(clock())
            return orig_serve(self, ready)

        import firmware_bridge.link as link_module

        fn = _ppoll_ts()
        if fn is not None:
            self._undo.append((link_module, "select", link_module.select))
            link_module.select = _Select(fn, link_module.select, self.kwakes)
        for owner, name, new in ((PtyLink, "_read_some", reader(PtyLink._read_some)),
                                 (PtyLink, "_write_some", writer(PtyLink._write_some)),
                                 (TcpLink, "_read_some", reader(TcpLink._read_some)),
                                 (TcpLink, "_write_some", writer(TcpLink._write_some)),
                                 (WireLink, "write", queue), (dio, "wait_readable", wait),
                                 (cl.ClosedLoop, "serve", serve)):
            self._undo.append((owner, name, getattr(owner, name)))
            setattr(owner, name, new)

    def uninstall(self) -> None:
        for owner, name, old in reversed(self._undo):
            setattr(owner, name, old)
        self._undo.clear()

    def split(self, sent: list[int], arrival: np.ndarray, setup_bytes: int, request_bytes: int,
              byte_ns: int) -> dict[str, np.ndarray]:
        """Per request, the components of the module docstring (ms; NaN where not matched)."""
        n = len(sent)
        out = {k: np.full(n, np.nan) for k in COMPONENTS}
        r_t = np.array([t for t, _ in self.reads], dtype=np.int64)
        r_cum = np.cumsum([b for _, b in self.reads]) if self.reads else np.zeros(0, dtype=np.int64)
        w_after = np.array([t for _, t, _ in self.writes], dtype=np.int64)
        w_cum = np.cumsum([b for _, _, b in self.writes]) if self.writes else np.zeros(0, dtype=np.int64)
        acc = [q for q in self.queued if q[2]]
        q_t = np.array([q[0] for q in acc], dtype=np.int64)
        q_cum = np.cumsum([q[1] for q in acc]) if acc else np.zeros(0, dtype=np.int64)
        q_io = np.array([q[4] for q in acc], dtype=bool)
        wakes = np.array(self.wakes, dtype=np.int64)
        kwakes = np.array(self.kwakes, dtype=np.int64)
        serves = np.array(self.serves, dtype=np.int64)
        for i in range(n):
            j = int(np.searchsorted(r_cum, setup_bytes + (i + 1) * request_bytes))
            if j >= len(r_t) or np.isnan(arrival[i]):
                continue
            t_read = r_t[j]
            t_next = r_t[j + 1] if j + 1 < len(r_t) else np.iinfo(np.int64).max
            k = np.nonzero(q_io & (q_t >= t_read) & (q_t < t_next))[0]
            if not k.size:
                continue
            first, last = k[0], k[-1]
            t_wake = wakes[np.searchsorted(wakes, t_read, side="right") - 1] if wakes.size else t_read
            t_kwake = kwakes[np.searchsorted(kwakes, t_wake, side="right") - 1] if kwakes.size else t_wake
            t_serve = serves[np.searchsorted(serves, t_read, side="right") - 1] if serves.size else t_read
            end = q_cum[last]
            m = int(np.searchsorted(w_cum, end))
            if m >= len(w_after):
                continue
            t_last = w_after[m]
            backlog = acc[first][3]
            nbytes = int(q_cum[last] - (q_cum[first] - acc[first][1]))
            due = q_t[first] + backlog + nbytes * byte_ns
            vals = {"wake": t_kwake - sent[i], "gil": t_wake - t_kwake, "lock": t_serve - t_wake,
                    "read": t_read - t_serve,
                    "device": q_t[first] - t_read, "backlog": backlog, "pace": t_last - due,
                    "kernel": arrival[i] - t_last}
            for key, v in vals.items():
                out[key][i] = v / 1e6
        return out


def report(parts: dict[str, np.ndarray], beyond: np.ndarray) -> list[str]:
    ok = ~np.isnan(parts["wake"]) & ~np.isnan(beyond)
    lines = [f"    trace: {int(ok.sum())} of {len(beyond)} requests matched (ms: p50 / p99 / max)"]
    for key in COMPONENTS:
        a = parts[key][ok]
        if a.size:
            lines.append(f"      {key:8s} {np.median(a):7.3f} / {np.percentile(a, 99):7.3f} / {a.max():7.3f}")
    if ok.sum() >= 20:
        cut = np.percentile(beyond[ok], 98)
        worst = ok & (beyond >= cut)
        lines.append(f"      the worst 2 % by 'beyond the wire' (>= {cut:.2f} ms, {int(worst.sum())} requests), "
                     "mean per component: " + ", ".join(f"{k} {np.mean(parts[k][worst]):.2f}" for k in COMPONENTS))
    return lines
