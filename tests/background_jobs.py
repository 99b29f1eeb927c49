"""Long deterministic flights computed in a background process while the suite runs other tests.

A test marked ``@pytest.mark.background(fn, *args, **kwargs)`` asks for the fixture ``background``
and gets ``fn(out_dir, *args, **kwargs)``'s return value (give at least one argument: pytest reads
a mark called with a single function as a decorator of that function). Every such job of the
selected tests is submitted right after collection (and after the Numba warm-up flight) to a pool
of spawned worker processes, in test order, and those tests run after all the others (``last``);
each blocks on its own job when it comes (no wall-clock condition: the job's own lockstep reply
timeouts end a stuck flight, ``JOB_TIMEOUT_S`` a hung worker). The same job (same function and
arguments) marked on several tests is computed once and shared. The test itself asserts on the
result, so what is checked does not change; only the process the flight is flown in does.

Jobs must be deterministic (lockstep, seeded) and must not depend on the test process's state: a
job is a module-level function of a test module, importable in the worker by the same name, that
writes only under ``out_dir`` and returns a picklable value. In the worker the suite's
``filterwarnings`` apply as in a test (a warning that would fail a test raises in the job), the
job's stdout/stderr are returned and printed by the test (shown on failure), and a job that leaves
``mem://`` links open fails like a test that does.

Workers: one less than the CPUs this process may use (at least one), at most one per job, niced
(``WORKER_NICE``) below the test process;
``STEMU_TEST_BACKGROUND=0`` runs every job in the test process when its test asks (inline, as
before), ``STEMU_TEST_BACKGROUND=N`` sets N workers.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import multiprocessing
import os
import sys
import tempfile
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

JOB_TIMEOUT_S = 3600.0  # a shipped flight takes ~1 min warm; a slow, loaded, cold machine still fits
MARKER = "background"
ENV = "STEMU_TEST_BACKGROUND"


class BackgroundJobError(Exception):
    """A background job raised: the worker's traceback (the original exception is chained)."""


def _job(marker: pytest.Mark) -> tuple[tuple[str, str, str], Callable[..., Any], tuple, dict]:
    """(key, fn, args, kwargs) of a ``background`` mark; the key names the job (same key: one job)."""
    if not marker.args or not callable(marker.args[0]) or len(marker.args) + len(marker.kwargs) < 2:
        raise pytest.UsageError(f"@pytest.mark.{MARKER}(fn, *args, **kwargs) needs a function and at least one "
                                f"argument, got {marker.args!r} {marker.kwargs!r}")
    fn, *args = marker.args
    return (fn.__module__, fn.__qualname__, repr((tuple(args), sorted(marker.kwargs.items())))), fn, tuple(args), \
        dict(marker.kwargs)


def _run_job(filters: list[str], fn: Callable[..., Any], out: Path, args: tuple, kwargs: dict) -> tuple:
    """In the worker: ``fn(out, *args, **kwargs)`` under the suite's warning filters, output captured.
    Returns (ok, result or exception, traceback text, output)."""
    import warnings

    from _pytest.config import parse_warning_filter

    from firmware_bridge import memory_link

    out.mkdir(parents=True, exist_ok=True)
    log_path = out / "job-output.txt"
    sys.stdout.flush()
    sys.stderr.flush()
    saved = os.dup(1), os.dup(2)
    with log_path.open("w") as log:
        os.dup2(log.fileno(), 1)
        os.dup2(log.fileno(), 2)
        try:
            with warnings.catch_warnings(), contextlib.redirect_stdout(log), contextlib.redirect_stderr(log):
                warnings.filterwarnings("always", category=DeprecationWarning)
                warnings.filterwarnings("always", category=PendingDeprecationWarning)
                for f in filters:
                    warnings.filterwarnings(*parse_warning_filter(f, escape=False))
                result = fn(out, *args, **kwargs)
            left = memory_link.open_names()
            assert left == [], f"the background job left mem:// links open: {left}"
            ok, tb = True, ""
        except BaseException as exc:  # noqa: BLE001 - handed to the test, which raises it
            ok, result, tb = False, exc, traceback.format_exc()
        finally:
            log.flush()
            sys.stdout.flush()
            sys.stderr.flush()
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            os.close(saved[0])
            os.close(saved[1])
    if not ok:
        import pickle

        try:
            pickle.dumps(result)
        except Exception:  # noqa: BLE001 - an unpicklable exception still reaches the test as text
            result = BackgroundJobError(repr(result))
    return ok, result, tb, log_path.read_text()


WORKER_NICE = 5


def _worker_init() -> None:
    """A worker yields the CPU to the test process (its real-time and pty tests) when they contend;
    a lockstep flight's result does not depend on its speed."""
    os.nice(WORKER_NICE)


class Background:
    """The jobs of one session and the pool computing them."""

    def __init__(self, config: pytest.Config, items: list[pytest.Item]) -> None:
        self.filters = list(config.getini("filterwarnings"))
        self.jobs: dict[tuple, tuple[Callable[..., Any], tuple, dict, Path]] = {}
        marks = [m for m in (item.get_closest_marker(MARKER) for item in items) if m is not None]
        self.root = self._root(config) if marks else Path()
        for marker in marks:
            key, fn, args, kwargs = _job(marker)
            if key not in self.jobs:
                self.jobs[key] = (fn, args, kwargs, self.root / f"job{len(self.jobs)}-{fn.__name__}")
        self.futures: dict[tuple, concurrent.futures.Future] = {}
        self.pool = None
        workers = 0 if config.option.collectonly else self._workers(len(self.jobs))
        if workers:
            self.pool = concurrent.futures.ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"),
                                                               initializer=_worker_init)
            for key, (fn, args, kwargs, out) in self.jobs.items():
                self.futures[key] = self.pool.submit(_run_job, self.filters, fn, out, args, kwargs)

    @staticmethod
    def _root(config: pytest.Config) -> Path:
        factory = getattr(config, "_tmp_path_factory", None)  # pytest's tmp_path_factory (kept for 3 runs)
        return factory.mktemp("background") if factory is not None else Path(tempfile.mkdtemp(prefix="stemu-bg-"))

    @staticmethod
    def _workers(n_jobs: int) -> int:
        setting = os.environ.get(ENV, "").strip()
        if setting:
            if not setting.isdigit():
                raise pytest.UsageError(f"{ENV}={setting!r}: expected a number of workers (0 = run jobs inline)")
            return min(int(setting), n_jobs)
        cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
        return min(max(1, cpus - 1), n_jobs)

    def result(self, marker: pytest.Mark) -> Any:
        key = _job(marker)[0]
        fn, args, kwargs, out = self.jobs[key]
        future = self.futures.get(key)
        if future is None:  # inline: in this process, now
            ok, value, tb, output = _run_job(self.filters, fn, out, args, kwargs)
        else:
            ok, value, tb, output = future.result(timeout=JOB_TIMEOUT_S)
        if output:
            sys.stdout.write(output)
        if not ok:
            raise value from BackgroundJobError(f"in the background job {fn.__name__}{args}:\n{tb}")
        return value

    def close(self) -> None:
        if self.pool is None:
            return
        if any(not f.done() for f in self.futures.values()):  # an aborted run (-x, Ctrl-C): no one waits on it
            for process in list((self.pool._processes or {}).values()):
                process.terminate()
        self.pool.shutdown(wait=True, cancel_futures=True)


BACKGROUND_KEY = pytest.StashKey[Background]()


def last(items: list[pytest.Item]) -> None:
    """Run the tests with a background job after all the others (each group in its own order):
    the worker computes the jobs while the test process runs the rest, and the rest never waits."""
    items[:] = [i for i in items if i.get_closest_marker(MARKER) is None] + \
        [i for i in items if i.get_closest_marker(MARKER) is not None]


def start(session: pytest.Session) -> None:
    """Submit the selected tests' background jobs (call after collection)."""
    session.config.stash[BACKGROUND_KEY] = Background(session.config, session.items)


def stop(config: pytest.Config) -> None:
    background = config.stash.get(BACKGROUND_KEY, None)
    if background is not None:
        background.close()


@pytest.fixture
def background(request: pytest.FixtureRequest) -> Any:
    """The return value of this test's ``@pytest.mark.background(fn, *args)`` job."""
    marker = request.node.get_closest_marker(MARKER)
    if marker is None:
        raise pytest.UsageError(f"{request.node.nodeid} uses `background` without @pytest.mark.{MARKER}(fn, *args)")
    return request.config.stash[BACKGROUND_KEY].result(marker)
