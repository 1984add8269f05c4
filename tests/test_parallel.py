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


@pytest.mark.slow
def test_a_run_with_two_workers_gives_the_same_numbers_twice(tmp_path):
    """The main job's schedule (`run` with `workers: 2`: collect, then models and policies side by side,
    adapt, evaluate) twice from scratch: which worker runs which job, and after what, differs between
    the runs, the numbers may not. Each job seeds itself from its own key (pipelines/parallel.py)."""
    import json
    from pathlib import Path

    import torch

    from pipelines.config import load_config
    from pipelines.run import run_all

    config = Path(__file__).resolve().parents[1] / "configs" / "push_switch.yaml"
    sets = ["workers=2", "policy.methods=[daft, gnn]", "evaluate.splits=[daft/PushSwitch-2S-v2]"]
    runs = [tmp_path / "a", tmp_path / "b"]
    for run in runs:
        out = run_all(load_config(config, "tiny", sets), run, until="evaluate", progress=False)
        assert "model+policy" in out["seconds"]  # models and policies as jobs side by side
    a, b = runs
    for method in ("daft", "gnn"):
        d = Path("policies") / method / "seed0"
        na, nb = (torch.load(r / d / "policy.pt", weights_only=False)["net"] for r in runs)
        assert na.keys() == nb.keys() and all(torch.equal(na[k], nb[k]) for k in na), method
        assert (
            json.loads((a / d / "curve.json").read_text())["curve"]
            == json.loads((b / d / "curve.json").read_text())["curve"]
        )
        for kind in ("adapt", "evaluate"):
            ra, rb = (json.loads((r / kind / method / "PushSwitch-2S-v2-seed0.json").read_text()) for r in runs)
            ra.pop("seconds"), rb.pop("seconds")
            assert ra == rb, (kind, method)
    ma, mb = (json.loads((r / "metrics" / "model.json").read_text()) for r in runs)
    assert ma["one_step_error"] == mb["one_step_error"] and ma["rollout_error"] == mb["rollout_error"]
    ta, tb = (json.loads((r / "metrics" / "evaluate.json").read_text())["table"] for r in runs)
    assert ta == tb


def test_a_job_starts_from_its_own_key_whatever_the_process_ran_before():
    """start_job: every global RNG a job could draw from is a function of the job's key alone."""
    import random

    import numpy as np
    import torch

    from pipelines.parallel import start_job

    def draws() -> tuple:
        return random.random(), float(np.random.rand()), float(torch.rand(()))  # noqa: NPY002

    threads = torch.get_num_threads()
    start_job(1, 0, "daft", 0)
    first = draws()
    draws()  # the process goes on drawing, as an earlier job would
    torch.manual_seed(123)
    start_job(1, 0, "daft", 0)
    assert draws() == first and torch.get_num_threads() == 1
    start_job(1, 0, "gnn", 0)
    assert draws() != first  # another job, another stream
    torch.set_num_threads(threads)
