"""The adapt and evaluate stages: Step 4 in every test split, then success rates in the real env.

    RUN_DIR/adapt/METHOD/SPLIT-seedK.json      the new env's true θ, the adapted θ̂, the edge rate
    RUN_DIR/evaluate/METHOD/SPLIT-seedK.json   success rate, return, length over the episodes
    RUN_DIR/metrics/evaluate.json              all of them, and mean ± std over seeds per method × split

Each (method, split, seed) is written when done, so an interrupted stage resumes where it stopped.
A "new environment" of a split and seed is that split with its objects' mass and friction drawn
once (seeded) from the split's latent set; adaptation and evaluation episodes both run in it.
"""

from __future__ import annotations

import json
import re
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from envs.errors import CheckpointError
from pipelines.config import Config, ConfigError
from pipelines.encode import make_env
from pipelines.parallel import run_jobs, start_job
from pipelines.policy import (
    REFERENCES,
    adaptation_context,
    base_method,
    base_methods,
    is_her,
    is_options,
    load_method,
    load_policy,
    load_run_outcome,
    new_env_latents,
    policy_dir,
    require_models,
)
from policy.config import CEMSettings
from policy.deploy import adapt, run_episodes, run_episodes_together
from policy.lattice import LatticeAgent, ModelLattice, ModelPushes, PushAgent, SimulatorLattice, SimulatorPushes
from policy.mpc import MPCAgent, SimulatorPlanner
from policy.options import ModelRollouts, OptionSettings, SimulatorRollouts, option_agent


def slug(env_id: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "-", env_id.removeprefix("daft/")).strip("-")


def _write(path: Path, data: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(data, indent=2, default=float))
    tmp.replace(path)


def run_adapt(cfg: Config, run_dir: Path, progress: bool = True) -> dict[str, Any]:
    """θ̂ of every object of every new env, per world model (what adapts; ``daft@her`` reads ``daft``'s)."""
    run_dir = Path(run_dir)
    require_models(cfg, run_dir, cfg.policy.methods)
    out: dict[str, Any] = {}
    bases = base_methods(cfg.policy.methods)
    for part in run_jobs([(_adapt_method, (cfg, run_dir, m)) for m in bases], cfg.workers):
        out.update(part)
    return out


def _adapt_method(cfg: Config, run_dir: Path, method: str) -> dict[str, Any]:
    ev, pc = cfg.evaluate, cfg.policy
    start_job(cfg.model.trainer.threads, cfg.seed, method)
    model = None
    out: dict[str, Any] = {}
    for env_id in ev.splits:
        for seed in pc.seeds:
            path = adapt_path(run_dir, method, env_id, seed)
            if not path.exists():
                env = make_env(cfg, env_id)
                t0 = time.perf_counter()
                latents = new_env_latents(env, seed)
                if method in REFERENCES or not latents.shape[-1]:  # nothing to adapt: no model, or no θ
                    theta, edge_rate = None, None
                else:
                    model = model or load_method(run_dir, method, cfg)
                    batch = adaptation_context(env, latents, seed, ev)
                    theta, edge_rate = adapt(model, batch)
                env.close()
                record = {
                    "env": env_id,
                    "seed": seed,
                    "true_latents": latents.tolist(),
                    "theta": None if theta is None else theta[0].tolist(),
                    "edge_rate": edge_rate,
                }
                _write(path, {**record, "seconds": time.perf_counter() - t0})
            out[f"{method}/{slug(env_id)}/seed{seed}"] = json.loads(path.read_text())
    return out


def adapt_path(run_dir: Path, method: str, env_id: str, seed: int) -> Path:
    return Path(run_dir) / "adapt" / method / f"{slug(env_id)}-seed{seed}.json"


def load_adapted(cfg: Config, run_dir: Path) -> dict[str, Any]:
    """The adapt stage's results, one per (method, split, seed); a missing one names the stage to run."""
    out: dict[str, Any] = {}
    for method in base_methods(cfg.policy.methods):
        for env_id in cfg.evaluate.splits:
            for seed in cfg.policy.seeds:
                path = adapt_path(run_dir, method, env_id, seed)
                if not path.exists():
                    raise CheckpointError(f"no adaptation at {path}; run `daft-rl adapt` (or `daft-rl run`) first")
                out[f"{method}/{slug(env_id)}/seed{seed}"] = json.loads(path.read_text())
    return out


def run_evaluate(cfg: Config, run_dir: Path, progress: bool = True) -> dict[str, Any]:
    """Success of every (method, seed) policy in every adapted new env; aggregates to metrics/evaluate.json."""
    run_dir = Path(run_dir)
    require_models(cfg, run_dir, cfg.policy.methods)
    horizon_splits(cfg)  # a bad split of Table A9 fails before any work
    adapted = load_adapted(cfg, run_dir)
    jobs = [(_evaluate_method, (cfg, run_dir, m, adapted, progress and cfg.workers <= 1)) for m in cfg.policy.methods]
    results: dict[str, Any] = {}
    for part in run_jobs(jobs, cfg.workers):
        results.update(part)
    table = aggregate(cfg, results)
    out = {"runs": results, "table": table}
    horizons = aggregate_horizons(cfg, results)
    if horizons:
        out["horizons"] = horizons
    _write(run_dir / "metrics" / "evaluate.json", out)
    return out


def _evaluate_method(
    cfg: Config, run_dir: Path, method: str, adapted: dict[str, Any], progress: bool
) -> dict[str, Any]:
    from rich.progress import Progress

    ev, pc = cfg.evaluate, cfg.policy
    start_job(cfg.model.trainer.threads, cfg.seed, method)
    results: dict[str, Any] = {}
    model = None
    # (horizon, split, seed): the table's, then Table A9's other planning horizons (world models, MPC)
    todo: list[tuple[int | None, str, int]] = [(None, e, s) for e in ev.splits for s in pc.seeds]
    plans = pc.learner == "mpc" and not is_her(method) and not is_options(method)
    if plans and method not in ("random", "simulator"):
        todo += [(h, e, s) for h in ev.horizons if h != pc.cem.horizon for e in horizon_splits(cfg) for s in pc.seeds]
    with Progress(disable=not progress, transient=True) as bar:
        task = bar.add_task(f"evaluate {method}", total=len(todo))
        for h, env_id, seed in todo:
            tag = "" if h is None else f"H{h}-"
            path = run_dir / "evaluate" / method / f"{tag}{slug(env_id)}-seed{seed}.json"
            if not path.exists():
                a = adapted[f"{base_method(method)}/{slug(env_id)}/seed{seed}"]
                theta = None if a["theta"] is None else torch.tensor(a["theta"], dtype=torch.float32)[None]
                latents = np.asarray(a["true_latents"])
                env = make_env(cfg, env_id)
                t0 = time.perf_counter()
                if method == "random":  # the floor: uniform actions
                    r = run_episodes(env, random_actor(env, seed), ev.episodes, seed, latents, None)
                elif is_options(method):  # options or the lattice search, through the model or the simulator
                    if base_method(method) != "simulator":
                        model = model or load_method(run_dir, method, cfg)
                    agent = _planner(cfg, run_dir, model, env, theta, seed)
                    r = run_episodes(env, agent.act, ev.episodes, seed, latents, None, on_reset=agent.reset)
                elif method == "simulator":  # the ceiling: CEM through the true simulator
                    planner = SimulatorPlanner(env, pc.simulator_cem or pc.cem, seed=seed)
                    r = run_episodes(env, planner.act, ev.episodes, seed, latents, None, on_reset=planner.reset)
                elif plans:  # every episode's search in one batch (policy/mpc.py)
                    model = model or load_method(run_dir, method, cfg)
                    cem = pc.cem if h is None else replace(pc.cem, horizon=h)
                    r = _plan(cfg, run_dir, model, cem, env, env_id, seed, latents, theta)
                else:
                    model = model or load_method(run_dir, method, cfg)
                    net = load_policy(policy_dir(run_dir, method, seed) / "policy.pt", model)
                    r = run_episodes(env, net.act, ev.episodes, seed, latents, theta if net.n_latents else None)
                split = env.unwrapped.task.split
                env.close()
                record = {"method": method, "env": env_id, "split": split, "seed": seed, **r}
                if h is not None:
                    record["horizon"] = h
                _write(path, {**record, "seconds": time.perf_counter() - t0})
            results[f"{method}{'' if h is None else f'/H{h}'}/{slug(env_id)}/seed{seed}"] = json.loads(path.read_text())
            bar.advance(task)
    return results


def horizon_splits(cfg: Config) -> list[str]:
    """The splits Table A9's horizons are planned on: ``evaluate.horizon_splits``, else the last split."""
    ev = cfg.evaluate
    if not ev.horizons:
        return []
    for e in ev.horizon_splits:
        if e not in ev.splits:
            raise ConfigError(f"evaluate.horizon_splits: {e} is none of evaluate.splits (θ is adapted there)")
    return list(ev.horizon_splits or ev.splits[-1:])


def _planner(cfg: Config, run_dir: Path, model, env, theta, seed: int):
    """A ``METHOD@options`` row's agent: object-indexed options (Push & Switch, Stacking; Spriteworld's
    pushes) or the lattice search (Spriteworld's reach tasks), through ``model`` (None: the simulator)."""
    if cfg.benchmark == "spriteworld" and env.unwrapped.task.pushable:  # ObjectInteraction: pushes
        return PushAgent(SimulatorPushes(env) if model is None else ModelPushes(model, theta), seed=seed)
    if cfg.benchmark == "spriteworld":  # the reach tasks: the search, with the reward and termination head
        if model is None:
            return LatticeAgent(SimulatorLattice(env), seed=seed)
        return LatticeAgent(ModelLattice(model, load_run_outcome(cfg, run_dir), theta), seed=seed)
    rollouts = SimulatorRollouts(env) if model is None else ModelRollouts(model, theta, OptionSettings().memory)
    return option_agent(cfg.benchmark, rollouts)


def _plan(cfg: Config, run_dir: Path, model, cem: CEMSettings, env, env_id: str, seed: int, latents, theta):
    """``evaluate.episodes`` episodes of CEM-MPC through ``model``, every episode's search in one batch."""
    pc = cfg.policy
    agent = MPCAgent(
        model,
        cem,
        seed=seed,
        reach=pc.reach,
        reach_threshold=pc.reach_threshold,
        outcome=load_run_outcome(cfg, run_dir),
    )
    envs = [env] + [make_env(cfg, env_id) for _ in range(cfg.evaluate.episodes - 1)]
    r = run_episodes_together(envs, agent, seed, latents, theta)
    for other in envs[1:]:
        other.close()
    return r


def random_actor(env, seed: int):
    """Uniform random actions (one-hot moves for a discrete env), seeded: the floor of a table."""
    spec = env.unwrapped.object_spec
    rng = np.random.default_rng([seed, 11])

    def act(obs) -> torch.Tensor:
        if spec.continuous_actions:
            return torch.from_numpy(rng.uniform(-1, 1, (1, spec.action_size)).astype(np.float32))
        a = torch.zeros(1, spec.action_size)
        a[0, rng.integers(spec.action_size)] = 1.0
        return a

    return act


def aggregate(cfg: Config, results: dict[str, Any]) -> dict[str, Any]:
    """Mean ± std of success over seeds, per method and split (the appendix's tables)."""
    table: dict[str, Any] = {}
    for method in cfg.policy.methods:
        row = {}
        for env_id in cfg.evaluate.splits:
            runs = [results[f"{method}/{slug(env_id)}/seed{s}"] for s in cfg.policy.seeds]
            ret = np.array([r["return"] for r in runs])
            row[runs[0]["split"]] = {
                **_over_seeds(runs),
                "return_mean": float(ret.mean()),
                "return_std": float(ret.std()),
            }
        table[method] = row
    return table


def _over_seeds(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Success's mean and std over the seeds' runs of one cell."""
    sr = np.array([r["success"] for r in runs])
    return {"mean": float(sr.mean()), "std": float(sr.std()), "seeds": len(sr)}


def aggregate_horizons(cfg: Config, results: dict[str, Any]) -> dict[str, Any]:
    """Table A9: success (mean, std over seeds) per world-model method, planning horizon and split; the
    main table's horizon beside ``evaluate.horizons``. Empty without them."""
    pc = cfg.policy
    if not cfg.evaluate.horizons or pc.learner != "mpc":
        return {}
    out: dict[str, Any] = {}
    for method in (m for m in pc.methods if m not in ("random", "simulator") and not is_her(m) and not is_options(m)):
        out[method] = {}
        for h in sorted({pc.cem.horizon, *cfg.evaluate.horizons}):
            key = "" if h == pc.cem.horizon else f"/H{h}"
            for env_id in horizon_splits(cfg):
                runs = [results[f"{method}{key}/{slug(env_id)}/seed{s}"] for s in pc.seeds]
                out[method].setdefault(f"H = {h}", {})[runs[0]["split"]] = _over_seeds(runs)
    return out
