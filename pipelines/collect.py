"""The collect stage: every dataset a config names, into ``RUN_DIR/data/NAME.h5``.

A dataset already there and collected with the same settings is complete and skipped; one whose
collection was interrupted resumes; one collected with other settings is an error unless
``overwrite`` (so a changed config never mixes silently with old data).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from envs.datasets import DatasetSummary, collect, open_dataset, summarize
from envs.errors import DatasetError
from envs.registry import make
from envs.spec import EnvSpec
from pipelines.config import Config, DatasetConfig


def env_kwargs(d: DatasetConfig) -> dict[str, Any]:
    kwargs: dict[str, Any] = {"obs_mode": d.obs_mode, **d.env_kwargs}
    if d.obs_mode == "pixels":
        kwargs["image_size"] = d.image_size
    if d.max_steps is not None:
        kwargs["max_steps"] = d.max_steps
    return kwargs


def dataset_path(run_dir: Path, name: str) -> Path:
    return Path(run_dir) / "data" / f"{name}.h5"


def require_datasets(run_dir: Path, names: list[str], stage: str) -> None:
    """A stage that reads datasets collects none: a missing one is an error naming the stage to run."""
    missing = [n for n in names if not dataset_path(run_dir, n).exists()]
    if missing:
        raise DatasetError(
            f"the {stage} stage reads {', '.join(missing)}, not in {Path(run_dir) / 'data'}; "
            "run `daft-rl collect` (or the stage's own command, which collects first) first"
        )


def _mismatch(path: Path, d: DatasetConfig) -> str | None:
    """The first setting in which the file at ``path`` differs from ``d``, or None."""
    with open_dataset(path) as f:
        a = f.attrs
        have = {
            "env": a["env_id"],
            "episodes": int(a["n_episodes"]),
            "policy": a["policy"],
            "seed": int(a["seed"]),
            "env arguments": json.loads(a["env_kwargs"]),
        }
        spec = None if "readout" in a else a["spec"]  # an encoded file's spec is its read-out's (pipelines/encode.py)
    want = {"env": d.env, "episodes": d.episodes, "policy": d.policy, "seed": d.seed, "env arguments": env_kwargs(d)}
    for key in want:
        if have[key] != want[key]:
            return f"{key}: file has {have[key]!r}, config asks for {want[key]!r}"
    if spec is None:
        return None
    env = make(d.env, **env_kwargs(d))
    current = env.unwrapped.object_spec.to_json()
    env.close()
    if EnvSpec.from_json(spec).to_json() != current:  # the env changed since (a new attribute, graph, action)
        return "the env's spec: the file was collected from an earlier version of the env"
    return None


def run_collect(
    cfg: Config, run_dir: Path, overwrite: bool = False, progress: bool = True, workers: int | None = None
) -> list[DatasetSummary]:
    """Collect (or skip, or resume) every dataset of ``cfg``; return their summaries.

    With several workers (``cfg.workers`` unless given) the datasets are collected side by side.
    """
    from pipelines.parallel import run_jobs

    workers = cfg.workers if workers is None else workers
    # a config of several tasks: its task-free datasets here (each task's come with its sub-run, RUN_DIR/TASK/)
    names = [n for n, d in cfg.collect.datasets.items() if not (cfg.tasks and "{task}" in d.env)]
    missing = [n for n in names if overwrite or not dataset_path(run_dir, n).exists()]
    done: list[str] = []
    if workers > 1 and len(missing) > 1:
        run_jobs([(collect_one, (cfg, run_dir, n, overwrite, False)) for n in missing], workers)
        done = missing
    return [collect_one(cfg, run_dir, n, overwrite and n not in done, progress) for n in names]


def collect_one(cfg: Config, run_dir: Path, name: str, overwrite: bool, progress: bool) -> DatasetSummary:
    """One dataset of the config: skipped when complete with the same settings, else collected or resumed."""
    d = cfg.collect.datasets[name]
    path = dataset_path(run_dir, name)
    if path.exists() and not overwrite:
        why = _mismatch(path, d)
        if why is not None:
            raise DatasetError(
                f"{path} was collected with other settings ({why}); pass --overwrite or use another --run-dir"
            )
        return summarize(path)
    return collect(
        d.env,
        d.episodes,
        path,
        policy=d.policy,
        seed=d.seed,
        overwrite=overwrite,
        env_kwargs=env_kwargs(d),
        progress=progress,
    )
