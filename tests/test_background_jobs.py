"""The suite's background jobs (tests/background_jobs.py): one computation per job, shared; a job
runs under the suite's warning filters, with its output captured, and fails like a test."""

from __future__ import annotations

import warnings

import pytest
from background_jobs import _job, _run_job

FILTERS = ["error", "ignore::DeprecationWarning:mujoco.*"]


def count_runs(out, tag: str) -> tuple:
    """Appends one line per execution to a file of the job's own directory."""
    with (out / "runs.txt").open("a") as f:
        f.write(f"{tag}\n")
    return out, tag


@pytest.mark.background(count_runs, "shared")
def test_a_job_marked_on_two_tests_runs_once_a(background):
    out, tag = background
    assert tag == "shared" and (out / "runs.txt").read_text() == "shared\n"


@pytest.mark.background(count_runs, "shared")
def test_a_job_marked_on_two_tests_runs_once_b(background):
    out, tag = background
    assert tag == "shared" and (out / "runs.txt").read_text() == "shared\n"


def _warns(_out, text: str) -> str:
    warnings.warn(text, UserWarning, stacklevel=1)
    return "not reached"


def _prints_then_fails(_out, text: str) -> None:
    print(text)
    raise ValueError("the job's own error")


def test_a_warning_the_suite_turns_into_an_error_raises_in_the_job(tmp_path):
    ok, value, tb, _ = _run_job(FILTERS, _warns, tmp_path, ("careful",), {})
    assert not ok and isinstance(value, UserWarning) and "careful" in str(value) and "_warns" in tb
    ok, value, _, _ = _run_job(["ignore::UserWarning"], _warns, tmp_path, ("careful",), {})
    assert ok and value == "not reached"


def test_a_failing_job_hands_back_its_exception_traceback_and_output(tmp_path):
    ok, value, tb, output = _run_job(FILTERS, _prints_then_fails, tmp_path, ("hello from the job",), {})
    assert not ok and isinstance(value, ValueError) and "the job's own error" in tb
    assert output == "hello from the job\n"


def test_a_mark_needs_a_function_and_an_argument():
    key, fn, args, kwargs = _job(pytest.mark.background(count_runs, "x", y=1).mark)
    assert fn is count_runs and args == ("x",) and kwargs == {"y": 1}
    assert key == _job(pytest.mark.background(count_runs, "x", y=1).mark)[0]
    assert key != _job(pytest.mark.background(count_runs, "x", y=2).mark)[0]
    with pytest.raises(pytest.UsageError, match="needs a function and at least one argument"):
        _job(pytest.mark.background.with_args(count_runs).mark)
    with pytest.raises(pytest.UsageError, match="needs a function"):
        _job(pytest.mark.background("count_runs", 1).mark)
