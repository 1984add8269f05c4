"""Jobs of a stage (datasets, world models, policies, evaluations) side by side, each either
independent or waiting for one earlier job (a policy for its world model).

A job's numbers depend on its arguments alone, not on which worker runs it or what that worker ran
before: it starts with :func:`start_job`, which fixes the torch thread count and reseeds every global
RNG from the job's own key (config seed, method, policy seed), and it draws its own random streams
from generators seeded from that key. So a run gives the same numbers with one worker or several,
whatever the order the jobs finish in. Workers are spawned processes with one torch thread each: on
a 2-core machine, two of them finish two small trainings in the time of one.
"""

from __future__ import annotations

import hashlib
import multiprocessing as mp
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from typing import Any

Job = tuple[Callable[..., Any], tuple[Any, ...]]


def _one_thread() -> None:
    import torch

    torch.set_num_threads(1)


def start_job(threads: int, *key: int | str) -> None:
    """Put this process in the state a job may depend on: ``threads`` torch threads, and Python's,
    NumPy's and torch's global RNGs seeded from ``key`` alone.

    A spawned worker starts with NumPy and Python seeded from the OS, and one that trained a world
    model before carries what ``seed_everything`` and training left there; without this, a job that
    ever drew from them would give numbers that depend on the schedule.
    """
    import random

    import numpy as np
    import torch

    torch.set_num_threads(threads)
    seed = int.from_bytes(hashlib.sha256(repr(key).encode()).digest()[:8], "little")
    random.seed(seed)
    np.random.seed(seed % 2**32)  # noqa: NPY002 - the legacy global is the state to reset
    torch.manual_seed(seed)


def run_jobs(jobs: list[Job], workers: int) -> list[Any]:
    """Run ``jobs`` (function, args) and return their results in order; longest jobs should come first."""
    return run_after([(job, None) for job in jobs], workers)


def run_after(jobs: list[tuple[Job, int | None]], workers: int) -> list[Any]:
    """Run jobs of which each may need one earlier job (its index) to have finished first.

    A worker that comes free takes the first job in list order whose prerequisite is done, so the
    list order is the priority: no job waits behind one queued before it that could not start. Results
    come back in list order, as :func:`run_jobs`'s do.
    """
    for k, (_, after) in enumerate(jobs):
        if after is not None and not 0 <= after < k:
            raise ValueError(f"job {k} may only wait on an earlier job, not on {after}")
    if workers <= 1 or len(jobs) <= 1:
        return [f(*args) for (f, args), _ in jobs]
    ctx = mp.get_context("spawn")
    results: dict[int, Any] = {}
    waiting = list(range(len(jobs)))
    with ProcessPoolExecutor(min(workers, len(jobs)), mp_context=ctx, initializer=_one_thread) as pool:
        running: dict[Future, int] = {}
        while waiting or running:
            # fill the free workers, first ready job first (only as many as there are workers, so
            # the pool's own queue never holds a job that a more urgent one should overtake)
            for k in [k for k in waiting if jobs[k][1] is None or jobs[k][1] in results]:
                if len(running) >= workers:
                    break
                (f, args), _ = jobs[k]
                running[pool.submit(f, *args)] = k
                waiting.remove(k)
            done, _ = wait(running, return_when=FIRST_COMPLETED)
            for fut in done:
                results[running.pop(fut)] = fut.result()  # a failed job stops the run here, as in run_jobs
    return [results[k] for k in range(len(jobs))]
