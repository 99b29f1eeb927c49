"""Shared fixtures: seeded RNG, the navigation catalogue, the paper camera, path to shared data."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from background_jobs import background, last, start, stop  # noqa: F401 - `background` is the suite's fixture
from hypothesis import HealthCheck, settings

ROOT = Path(__file__).resolve().parent.parent
SHARED = ROOT.parent / "shared"
DATA = Path(__file__).resolve().parent / "data"

# Property tests judge behaviour, not speed: on a shared 2-core machine a slow example is load, not a bug.
settings.register_profile("stemu", deadline=None, suppress_health_check=[HealthCheck.too_slow])
settings.load_profile("stemu")


# The Numba kernels (``cache=True``) compile on first use and are then loaded from ``__pycache__``.
# In a fresh clone nothing is cached: every process the suite starts before the cache is filled
# (``stemu run`` subprocesses, replays) compiles the same kernels again, and the pytest process
# compiles them under the coverage tracer (~1.7x the CPU time of the same compilation untraced).
# One short lockstep flight in a plain subprocess before the first test (after collection) compiles them once and
# fills the caches (the catalogue's too); every later process loads them. Warm caches: ~5 s.
WARM_UP = [sys.executable, "-m", "emulator.app.cli", "run", "hold", "--pacing", "lockstep", "--obc", "none",
           "--link", "tracker=mem://warm-up-tracker", "--link", "wheels=mem://warm-up-wheels"]
WARM_UP_TIMEOUT_S = 3600.0  # a cold compilation on a slow, loaded machine; a hung warm-up still ends


NO_KERNELS = ("protocol", "catalog")  # test folders that never run a kernel: a selection of only these skips it


def _needs_kernels(items: list[pytest.Item]) -> bool:
    tests = ROOT / "tests"
    for item in items:
        path = Path(item.path).resolve()
        if not path.is_relative_to(tests) or path.relative_to(tests).parts[0] not in NO_KERNELS:
            return True
    return False


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "background(fn, *args): the test's `background` fixture is fn(out_dir, *args), "
                                       "computed in a background process (tests/background_jobs.py)")


def pytest_collection_modifyitems(session: pytest.Session, config: pytest.Config, items: list[pytest.Item]) -> None:
    last(items)


def pytest_collection_finish(session: pytest.Session) -> None:
    _warm_up(session)
    start(session)  # after the warm-up: the workers load the kernels it compiled


def pytest_unconfigure(config: pytest.Config) -> None:
    stop(config)


def _warm_up(session: pytest.Session) -> None:
    if os.environ.get("STEMU_TEST_NO_WARM_UP") or not _needs_kernels(session.items):  # opt out: a warm checkout
        return
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    start = time.monotonic()
    try:
        done = subprocess.run(WARM_UP, cwd=ROOT, env=env, capture_output=True, text=True, timeout=WARM_UP_TIMEOUT_S)
        failed = f"exit {done.returncode}: {(done.stdout + done.stderr)[-2000:]}" if done.returncode else ""
    except subprocess.TimeoutExpired:
        failed = f"no exit after {WARM_UP_TIMEOUT_S:.0f} s"
    note = f"Numba kernel warm-up ({' '.join(WARM_UP[1:])}): {time.monotonic() - start:.1f} s"
    if failed:  # not fatal: the tests that fly the same code fail on their own, with their own message
        note += f", FAILED ({failed})"
    session.config.stash[_WARM_UP_NOTE] = note


_WARM_UP_NOTE = pytest.StashKey[str]()


def pytest_terminal_summary(terminalreporter, exitstatus, config) -> None:
    note = config.stash.get(_WARM_UP_NOTE, None)
    if note:
        terminalreporter.write_line(note)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20261213)


@pytest.fixture(scope="session")
def nav_catalog():
    import catalog

    return catalog.load(mag_limit=6.0, epoch=2026.0)


@pytest.fixture(scope="session")
def paper_camera():
    from emulator.sensor.camera import Camera

    return Camera.preset("paper")


@pytest.fixture(autouse=True)
def _no_leaked_memory_links():
    """Every test closes the mem:// links it opened."""
    yield
    from firmware_bridge import memory_link

    assert memory_link.open_names() == [], "a test left mem:// links open"
