"""Independent jobs of a stage (datasets, world models, policies, evaluations) side by side.

Each job is deterministic on its own (it seeds itself), so a run gives the same numbers with one
worker or several. Workers are spawned processes with one torch thread each: on a 2-core machine,
two of them finish two small trainings in the time of one.
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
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
