"""The pipeline as a declared graph of stages, and the one runner that orders and resumes them.

Each stage names the stages whose outputs it needs, and what it reads and writes in the run
directory. A stage does its own work only: it skips what is complete, resumes what was interrupted,
and fails with a clear error when an input is missing, never producing another stage's outputs on the
way. :func:`run_stages` runs a target and every stage it needs, in order; ``daft-rl run`` is the
target ``report`` (or ``--until``), and each stage command (``daft-rl policy`` …) is its own target.
A new benchmark adds a config, and perhaps a stage here, not a new chain of calls.

With several workers and PPO, ``model`` and ``policy`` run as one step, ``model+policy``: each
method's policies start as soon as its own world model is trained.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pipelines.config import Config, ConfigError, save_config


@dataclass(frozen=True)
class Stage:
    """One stage: what it needs before it can run, what it reads and writes (run-directory paths)."""

    name: str
    needs: tuple[str, ...]
    reads: tuple[str, ...]
    writes: tuple[str, ...]
    run: Callable[[Config, Path, bool], Any]
    sections: tuple[str, ...] = ()
    """config sections it needs (checked before any work)"""


def _collect(cfg: Config, run_dir: Path, progress: bool) -> Any:
    from pipelines.collect import run_collect

    return run_collect(cfg, run_dir, progress=progress)


def _pretrain(cfg: Config, run_dir: Path, progress: bool) -> Any:

    from pipelines.pretrain import run_pretrain

    return run_pretrain(cfg, run_dir, progress=progress)


def _outcome(cfg: Config, run_dir: Path, progress: bool) -> Any:
    from pipelines.model import run_outcome

    return run_outcome(cfg, run_dir, progress)


def _model(cfg: Config, run_dir: Path, progress: bool) -> Any:
    from pipelines.policy import ensure_models

    assert cfg.model is not None and cfg.policy is not None
    return ensure_models(cfg, run_dir, cfg.policy.methods, progress)


def _policy(cfg: Config, run_dir: Path, progress: bool) -> Any:
    from pipelines.policy import run_policy

    return run_policy(cfg, run_dir, progress)


def _models_and_policies(cfg: Config, run_dir: Path, progress: bool) -> Any:
    from pipelines.policy import run_models_and_policies

    return run_models_and_policies(cfg, run_dir, progress)


def _adapt(cfg: Config, run_dir: Path, progress: bool) -> Any:
    from pipelines.evaluate import run_adapt

    return run_adapt(cfg, run_dir, progress)


def _evaluate(cfg: Config, run_dir: Path, progress: bool) -> Any:
    from pipelines.evaluate import run_evaluate

    return run_evaluate(cfg, run_dir, progress)


def _report(cfg: Config, run_dir: Path, progress: bool) -> Any:
    from pipelines.report import run_report

    return run_report(cfg, run_dir)


#: every stage, in the order the runner takes them
STAGES: dict[str, Stage] = {
    s.name: s
    for s in (
        Stage("collect", (), (), ("data/NAME.h5",), _collect),
        Stage(
            "pretrain",
            ("collect",),
            ("data/FRAMES.h5",),
            ("models/encoder-*", "metrics/pretrain-*.json", "figures/"),
            _pretrain,
            ("pretrain",),
        ),
        Stage(
            "outcome",
            ("collect",),
            ("data/*.h5",),
            ("models/outcome.pt", "metrics/outcome.json"),
            _outcome,
        ),
        Stage(
            "model",
            ("collect",),
            ("data/*.h5",),
            ("models/METHOD/", "metrics/model*.json", "figures/graphs*.png"),
            _model,
            ("model", "policy"),
        ),
        Stage(
            "policy",
            ("model", "outcome"),
            ("models/METHOD/", "models/outcome.pt", "data/STARTS.h5"),
            ("policies/METHOD/seedK/",),
            _policy,
            ("model", "policy"),
        ),
        Stage("adapt", ("model",), ("models/METHOD/",), ("adapt/METHOD/SPLIT-seedK.json",), _adapt, ("evaluate",)),
        Stage(
            "evaluate",
            ("policy", "adapt"),
            ("models/METHOD/", "policies/METHOD/seedK/policy.pt", "adapt/"),
            ("evaluate/METHOD/SPLIT-seedK.json", "metrics/evaluate.json"),
            _evaluate,
            ("evaluate",),
        ),
        Stage(
            "report",
            ("evaluate",),
            ("metrics/evaluate.json", "policies/METHOD/seedK/curve.json"),
            ("report.md", "report.csv", "figures/"),
            _report,
        ),
    )
}


def plan(target: str) -> list[str]:
    """``target`` and every stage it needs, transitively, in the runner's order."""
    if target not in STAGES:
        raise ConfigError(f"unknown stage {target!r}; stages are {tuple(STAGES)}")
    wanted: set[str] = set()

    def add(name: str) -> None:
        if name not in wanted:
            wanted.add(name)
            for n in STAGES[name].needs:
                add(n)

    add(target)
    return [n for n in STAGES if n in wanted]


#: the stages of ``daft-rl run`` (``--until`` picks where it stops)
RUN_STAGES = tuple(plan("report"))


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


def run_stages(cfg: Config, run_dir: Path, target: str = "report", progress: bool = True) -> dict[str, Any]:
    """Run ``target`` and every stage it needs, in order, each skipping what is complete.

    The resolved config is written to ``RUN_DIR/config.yaml`` first, so a run directory says how it was
    made. Returns what each stage produced and the wall time of each.
    """
    if cfg.obs == "pixels" and cfg.encode.encoder is None:  # frames → encoders → tracks → the same stages
        return run_pixels(cfg, Path(run_dir), target, progress)
    if cfg.tasks and target == "pretrain":  # the encoders learn from the task-free frames
        from pipelines.config import without_tasks

        cfg = without_tasks(cfg)
    if cfg.tasks:
        return run_tasks(cfg, Path(run_dir), target, progress)
    if target not in ("pretrain", "collect"):  # a run collects what its stages read, not the encoders' frames
        from pipelines.config import used_only

        cfg = used_only(cfg)
    names = plan(target)
    for name in names:
        for section in STAGES[name].sections:
            if getattr(cfg, section) is None:
                raise ConfigError(f"stage {name!r} needs the config's {section!r} section")
    run_dir = Path(run_dir)
    if any(n in names for n in ("policy", "adapt", "evaluate", "report")):
        check_run(cfg, run_dir)
    save_config(cfg, run_dir / "config.yaml")
    # a policy waits for its own world model only: see run_models_and_policies
    fuse = "policy" in names and cfg.policy is not None and cfg.policy.learner == "ppo" and cfg.workers > 1
    out: dict[str, Any] = {"seconds": {}}
    for name in names:
        if fuse and name == "policy":
            continue
        label, step = ("model+policy", _models_and_policies) if fuse and name == "model" else (name, STAGES[name].run)
        t0 = time.perf_counter()
        result = step(cfg, run_dir, progress)
        out["seconds"][label] = time.perf_counter() - t0
        if label == "model+policy":
            out["model"], out["policy"] = None, result
        else:
            out[name] = result
    return out


def run_tasks(cfg: Config, run_dir: Path, target: str = "report", progress: bool = True) -> dict[str, Any]:
    """A config of several tasks: each task's sub-run in ``RUN_DIR/TASK/`` (``config.for_task``), one after
    another, then, for the target ``report``, the tables over tasks (``RUN_DIR/report.md``)."""
    from pipelines.config import for_task

    save_config(cfg, run_dir / "config.yaml")
    out: dict[str, Any] = {"seconds": {}, "tasks": {}}
    for task in cfg.tasks:
        t0 = time.perf_counter()
        out["tasks"][task] = run_stages(for_task(cfg, task), run_dir / task, target, progress)
        out["seconds"][task] = time.perf_counter() - t0
    if target == "report":
        from pipelines.report import run_tasks_report

        out["report"] = run_tasks_report(cfg, run_dir)
    return out


def run_pixels(cfg: Config, run_dir: Path, target: str = "report", progress: bool = True) -> dict[str, Any]:
    """A pixel run: the task-free frames, each encoder (``pretrain``, or ``encode.checkpoints``) and its
    read-out in ``RUN_DIR``; then per task and encoder the task's datasets as frames
    (``RUN_DIR/TASK/pixels-ENC/``), encoded into ``RUN_DIR/TASK/ENC/data/``, where the symbolic stages run
    up to ``target`` on the learned spec with the policy acting through the encoder (``encode.make_env``)."""
    import torch

    from envs.registry import make
    from pipelines.collect import dataset_path, run_collect
    from pipelines.config import encoded_config, for_task, pretrain_only, without_tasks
    from pipelines.encode import BATCH, encode_file, ensure_readout, load_tracker
    from pipelines.pretrain import _trainer, run_pretrain

    if target not in ("pretrain", "encode") and target not in STAGES:
        raise ConfigError(f"unknown stage {target!r}")
    if cfg.pretrain is None:
        raise ConfigError("a pixel run needs the config's 'pretrain' section (the encoders)")
    for task in cfg.tasks or [""]:  # before any work: the learned spec has one object class
        for name, d in (for_task(cfg, task) if task else cfg).collect.datasets.items():
            env = make(d.env)
            n = len(env.unwrapped.object_spec.classes)
            env.close()
            if n != 1:
                raise ConfigError(
                    f"collect.datasets.{name}: {d.env} has {n} object classes; the pixel pipeline's tracks "
                    "have one (the class head's object), so --obs pixels runs Spriteworld and Stacking"
                )
    save_config(cfg, run_dir / "config.yaml")
    base = without_tasks(cfg) if cfg.tasks else pretrain_only(cfg)
    out: dict[str, Any] = {"seconds": {}, "encoders": {}, "tasks": {}}
    t0 = time.perf_counter()
    run_collect(base, run_dir, progress=progress)
    for enc in cfg.encode.encoders:
        if enc not in cfg.encode.checkpoints:
            out["encoders"][enc] = run_pretrain(base, run_dir, enc, progress)
        if target != "pretrain":
            torch.set_num_threads(_trainer(cfg.pretrain, enc).threads)
            out["encoders"][enc] = {"readout": ensure_readout(base, run_dir, enc, progress)}
    out["seconds"]["pretrain"] = time.perf_counter() - t0
    if target == "pretrain":
        return out
    for task in cfg.tasks or [""]:
        tcfg, tdir = for_task(cfg, task), run_dir / task if task else run_dir
        for enc in cfg.encode.encoders:
            torch.set_num_threads(_trainer(cfg.pretrain, enc).threads)  # as the encoder trained: the cpu's one
            t0 = time.perf_counter()
            sub = encoded_config(tcfg, enc, run_dir / "models")
            pixels = tdir / f"pixels-{enc}"
            run_collect(sub, pixels, progress=progress)
            tracker = load_tracker(sub, enc, run_dir / "models")
            for name in sub.collect.datasets:
                encode_file(tracker, dataset_path(pixels, name), dataset_path(tdir / enc, name), BATCH, progress)
            key = f"{task}/{enc}" if task else enc
            out["seconds"][f"{key} encode"] = time.perf_counter() - t0
            if target != "encode":
                t0 = time.perf_counter()
                out["tasks"][key] = run_stages(sub, tdir / enc, target, progress)
                out["seconds"][key] = time.perf_counter() - t0
    if target == "report":
        from pipelines.report import run_pixels_report, run_tasks_report

        out["report"] = (run_tasks_report if cfg.tasks else run_pixels_report)(cfg, run_dir)
    return out


def run_all(cfg: Config, run_dir: Path, until: str = "report", progress: bool = True) -> dict[str, Any]:
    """``daft-rl run``: every stage of the pipeline up to ``until``."""
    pixel_stages = ("pretrain", "encode") if cfg.obs == "pixels" else ()
    if until not in RUN_STAGES + pixel_stages:
        raise ConfigError(f"unknown stage {until!r}; stages are {RUN_STAGES + pixel_stages}")
    return run_stages(cfg, run_dir, until, progress)
