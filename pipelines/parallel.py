"""Independent jobs of a stage (datasets, world models, policies, evaluations) side by side.

Each job is deterministic on its own (it seeds itself), so a run gives the same numbers with one
worker or several. Workers are spawned processes with one torch thread each: on a 2-core machine,
two of them finish two small trainings in the time of one.
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from typing import Any

Job = tuple[Callable[..., Any], tuple[Any, ...]]


def _one_thread() -> None:
    import torch

    torch.set_num_threads(1)


def run_jobs(jobs: list[Job], workers: int) -> list[Any]:
    """Run ``jobs`` (function, args) and return their results in order; longest jobs should come first."""
    if workers <= 1 or len(jobs) <= 1:
        return [f(*args) for f, args in jobs]
    ctx = mp.get_context("spawn")
    with ProcessPoolExecutor(min(workers, len(jobs)), mp_context=ctx, initializer=_one_thread) as pool:
        futures = [pool.submit(f, *args) for f, args in jobs]
        return [f.result() for f in futures]


def run_after(jobs: list[tuple[Job, int | None]], workers: int) -> list[Any]:
    """Run jobs of which each may need one earlier job (its index) to have finished first.

    A job is queued when what it needs is done, behind every job queued before it, so the jobs that
    need nothing go first in list order and a worker free early takes them instead of waiting on the
    longest chain. Results come back in list order, as :func:`run_jobs`'s do.
    """
    for k, (_, after) in enumerate(jobs):
        if after is not None and not 0 <= after < k:
            raise ValueError(f"job {k} may only wait on an earlier job, not on {after}")
    if workers <= 1 or len(jobs) <= 1:
        return [f(*args) for (f, args), _ in jobs]
    ctx = mp.get_context("spawn")
    results: dict[int, Any] = {}
    with ProcessPoolExecutor(min(workers, len(jobs)), mp_context=ctx, initializer=_one_thread) as pool:
        running: dict[Future, int] = {}

        def submit(after: int | None) -> None:
            for k, ((f, args), a) in enumerate(jobs):
                if a == after:
                    running[pool.submit(f, *args)] = k

        submit(None)
        while running:
            done, _ = wait(running, return_when=FIRST_COMPLETED)
            for fut in sorted(done, key=running.__getitem__):
                k = running.pop(fut)
                results[k] = fut.result()  # a failed job stops the run here, as in run_jobs
                submit(k)
    return [results[k] for k in range(len(jobs))]
