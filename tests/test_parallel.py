"""Jobs side by side: a job that waits for another starts only once that one is done."""

from __future__ import annotations

import subprocess

import pytest

from pipelines.parallel import run_after


def _append(path, text: str, delay: float = 0.0):
    """A job (picklable, as spawned workers need) that writes ``text`` to ``path`` after ``delay`` s."""
    return (subprocess.run, (["bash", "-c", f"sleep {delay}; echo {text} >> {path}"],))


def _jobs(path):
    # job 1 waits for job 0 (slow); job 2 waits for nothing, so a second worker runs it at once. Job 0
    # sleeps long enough for the second worker to be spawned on a loaded machine (at 0.5 s a fresh-clone
    # CI run once saw job 0 end first)
    return [(_append(path, "a", 3.0), None), (_append(path, "b"), 0), (_append(path, "c"), None)]


def test_a_job_waits_for_the_one_it_needs_and_a_free_worker_takes_the_rest(tmp_path):
    log = tmp_path / "log"
    results = run_after(_jobs(log), workers=2)
    assert log.read_text().split() == ["c", "a", "b"]
    assert [r.returncode for r in results] == [0, 0, 0]  # results in list order
    assert [r.args[-1].split()[-3] for r in results] == ["a", "b", "c"]


def test_a_job_that_comes_ready_goes_before_later_ones_in_the_list(tmp_path):
    """Job 1 becomes ready when job 0 ends; job 3 was ready all along but comes later in the list."""
    log = tmp_path / "log"
    jobs = [
        (_append(log, "a", 0.3), None),
        (_append(log, "b"), 0),
        (_append(log, "c", 1.0), None),
        (_append(log, "d", 0.2), None),
    ]
    run_after(jobs, workers=2)
    assert log.read_text().split() == ["a", "b", "d", "c"]


def test_one_worker_runs_the_jobs_in_list_order(tmp_path):
    log = tmp_path / "log"
    run_after(_jobs(log), workers=1)
    assert log.read_text().split() == ["a", "b", "c"]


def test_a_job_may_only_wait_on_an_earlier_one(tmp_path):
    jobs = [((print, ("x",)), 1), ((print, ("y",)), None)]
    with pytest.raises(ValueError, match="job 0 may only wait on an earlier job"):
        run_after(jobs, workers=2)
