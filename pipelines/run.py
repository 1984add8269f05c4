"""``run``: every stage of the pipeline in order on one run directory, each skipping what is complete.

collect → model → policy → adapt → evaluate → report. ``until`` stops after the named stage. The
resolved config is written to ``RUN_DIR/config.yaml`` first, so a run directory says how it was made.
With several workers and PPO, ``model`` and ``policy`` run as one step, ``model+policy``: each
method's policies start as soon as its own world model is trained.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from pipelines.config import Config, ConfigError, save_config

RUN_STAGES = ("collect", "model", "policy", "adapt", "evaluate", "report")


def check_run(cfg: Config, run_dir: Path) -> None:
    """Everything that can be checked before work starts: sections, methods, env ids, datasets named."""
    from envs.registry import make
    from pipelines.policy import check_methods

    for section in ("model", "policy", "evaluate"):
        if getattr(cfg, section) is None:
            raise ConfigError(f"`run` needs the config's {section!r} section")
    names = set(cfg.collect.datasets)
    for key, name in (
        [("model.single", cfg.model.single)]
        + [("model.multi", n) for n in cfg.model.multi]
        + [("policy.starts", n) for n in cfg.policy.starts]
    ):
        if name not in names:
            raise ConfigError(f"{key}: no dataset {name!r} in collect.datasets (it has {sorted(names)})")
    check_methods(cfg, cfg.policy.methods)
    for env_id in [*cfg.evaluate.splits, *cfg.policy.real_envs]:
        make(env_id).close()


def run_all(cfg: Config, run_dir: Path, until: str = "report", progress: bool = True) -> dict[str, Any]:
    """Run the stages up to ``until``; returns what each produced and the wall time of each."""
    from pipelines.collect import run_collect
    from pipelines.evaluate import run_adapt, run_evaluate
    from pipelines.policy import ensure_models, run_models_and_policies, run_policy
    from pipelines.report import run_report

    if until not in RUN_STAGES:
        raise ConfigError(f"unknown stage {until!r}; stages are {RUN_STAGES}")
    run_dir = Path(run_dir)
    check_run(cfg, run_dir)
    save_config(cfg, run_dir / "config.yaml")
    steps = {
        "collect": lambda: run_collect(cfg, run_dir, progress=progress),
        "model": lambda: ensure_models(cfg, run_dir, cfg.policy.methods, progress),
        "policy": lambda: run_policy(cfg, run_dir, progress),
        "adapt": lambda: run_adapt(cfg, run_dir, progress),
        "evaluate": lambda: run_evaluate(cfg, run_dir, progress),
        "report": lambda: run_report(cfg, run_dir),
    }
    stages: list[str] = list(RUN_STAGES[: RUN_STAGES.index(until) + 1])
    if "policy" in stages and cfg.policy.learner == "ppo" and cfg.workers > 1:
        # a policy waits for its own world model only: see run_models_and_policies
        stages[stages.index("model") : stages.index("policy") + 1] = ["model+policy"]
        steps["model+policy"] = lambda: run_models_and_policies(cfg, run_dir, progress)
    out: dict[str, Any] = {"seconds": {}}
    for name in stages:
        t0 = time.perf_counter()
        result = steps[name]()
        out["seconds"][name] = time.perf_counter() - t0
        if name == "model+policy":
            out["model"], out["policy"] = None, result
        else:
            out[name] = result
    return out
