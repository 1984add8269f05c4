"""The policy stage: for every method (a world model) and seed, a policy learned in imagination.

    RUN_DIR/policies/METHOD/seedK/policy.pt      the trained actor-critic (its presence = complete)
    RUN_DIR/policies/METHOD/seedK/learner.pt     the learner's checkpoint, to resume an interrupted stage
    RUN_DIR/policies/METHOD/seedK/curve.json     learning curve: imagined reward, real-env success
    RUN_DIR/policies/METHOD/tensorboard/seedK/   TensorBoard scalars

A method is ``daft`` (the last DAFT step trained), ``daft-VARIANT`` (an ablation of Fig. A3),
``daft-e2e`` (the end-to-end model, Table A8) or a baseline world model (``gnn``, ``self_attention``,
``deep_sets``). The world models must be there: the model stage trains them (``pipelines/run.py``).
Two references need none: ``model_free``, the same PPO and network on real env steps of
``policy.real_envs`` (``policy.model_free`` sets its budget), and ``random``, uniform actions, which
trains nothing.

A method with the suffix ``@her`` (``daft@her``, ``gnn@her``, ``model_free@her``) is the same world model
(or, for ``model_free@her``, the real simulator) with the goal-conditioned learner of
:mod:`policy.her` in place of PPO (``policy.her`` sets it), so one run's table has both learners'
rows; its policy lives in ``RUN_DIR/policies/METHOD@her/``.

A method with the suffix ``@options`` (``daft@options``, ``gnn@options``, ``simulator@options``) plans
object-indexed options through that world model (or the true simulator: the ceiling) at evaluation
time (:mod:`policy.options`: pushes on Push & Switch, pick-and-places on Stacking; :mod:`policy.lattice`:
Spriteworld's breadth-first search over the agent's moves, with the reward and termination head); it
trains nothing here.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from envs.datasets import TrajectoryWindows, collate, open_dataset
from envs.errors import CheckpointError, drop_retired
from envs.spec import ObjectBatch
from pipelines.collect import dataset_path
from pipelines.config import VARIANTS, Config, ConfigError, EvaluateConfig, PolicyConfig
from pipelines.encode import make_env
from pipelines.parallel import Job, run_after, run_jobs, start_job
from policy.config import HERSettings
from policy.deploy import adapt, context_trajectories, run_episodes
from policy.her import HER, EntityActor
from policy.imagination import ImaginedEnv, RealEnv, StartPool
from policy.networks import SetActorCritic
from policy.ppo import PPO
from policy.shaping import ReachPotential
from worldmodel.base import WorldModel
from worldmodel.training import load_model

# ------------------------------------------------------------------------------ methods
#: methods without a world model: PPO on real env steps, uniform random actions, and (learner: mpc) CEM
#: through the true simulator, the planner's ceiling
REFERENCES = ("model_free", "random", "simulator")
#: the suffix of a method learned by the goal-conditioned learner (policy/her.py) instead of PPO
HER_SUFFIX = "@her"
#: the suffix of a method that plans object-indexed options through its model (policy/options.py)
OPTIONS_SUFFIX = "@options"


def base_method(method: str) -> str:
    """The world model (or reference) of a method: ``daft@her`` → ``daft``, ``gnn@options`` → ``gnn``."""
    return method.removesuffix(HER_SUFFIX).removesuffix(OPTIONS_SUFFIX)


def is_options(method: str) -> bool:
    """Whether a method plans object-indexed options at evaluation time (nothing to train)."""
    return method.endswith(OPTIONS_SUFFIX)


def is_her(method: str) -> bool:
    """Whether a method's policy is learned by the goal-conditioned learner."""
    return method.endswith(HER_SUFFIX)


def base_methods(methods: list[str]) -> list[str]:
    """The distinct world models (and references) of a list of methods, in order."""
    return list(dict.fromkeys(base_method(m) for m in methods))


class DataStats:
    """What a policy without a world model takes from one: the spec, and input statistics from the data."""

    def __init__(self, spec, norm):
        self.spec, self.norm = spec, norm


def method_model(run_dir: Path, method: str, cfg: Config | None = None) -> Path:
    """Where a method's world model lives (whether or not it exists yet).

    For DAFT with ``cfg``: Step 2.2, the last step the config asks for; without: the last step on disk.
    """
    models = Path(run_dir) / "models"
    method = base_method(method)
    if method == "daft-e2e":
        return models / "daft" / "e2e.pt"
    if method == "daft" or method.startswith("daft-"):
        d = models / method
        if cfg is not None and cfg.model is not None:
            return d / f"step{cfg.model.daft_steps[-1]}.pt"
        for step in ("2.2", "2.1", "1"):
            if (d / f"step{step}.pt").exists():
                return d / f"step{step}.pt"
        return d / "step2.2.pt"
    return models / f"baseline-{method}.pt"


def policy_dir(run_dir: Path, method: str, seed: int) -> Path:
    """Where one (method, seed) policy lives: ``policy.pt``, ``learner.pt``, ``curve.json``."""
    return Path(run_dir) / "policies" / method / f"seed{seed}"


def check_methods(cfg: Config, methods: list[str]) -> None:
    baselines = cfg.model.baselines if cfg.model else []
    for method in methods:
        m = base_method(method)
        ok = m in ("daft", "daft-e2e", *REFERENCES) or m in baselines
        ok = ok or (m.startswith("daft-") and m[5:] in VARIANTS)
        if not ok:
            raise ConfigError(
                f"unknown method {method!r}; methods are daft, daft-e2e, daft-VARIANT ({', '.join(sorted(VARIANTS))}), "
                f"a baseline of model.baselines ({', '.join(baselines)}), model_free, random or simulator, "
                f"each but random and simulator also with {HER_SUFFIX} (the goal-conditioned learner)"
            )
        if is_her(method) and m in ("random", "simulator"):
            raise ConfigError(f"method {method!r}: {m} learns no policy, so it has no {HER_SUFFIX} form")
        if is_options(method):
            if m in ("random", "model_free"):
                raise ConfigError(f"method {method!r}: options are planned through a model, and {m} has none")
            if cfg.benchmark not in ("push_switch", "stacking", "spriteworld"):
                raise ConfigError(
                    f"method {method!r}: planned options are Push & Switch's and Stacking's (policy/options.py) "
                    "and Spriteworld's lattice search (policy/lattice.py)"
                )
            continue
        if m == "simulator" and (cfg.policy is None or cfg.policy.learner != "mpc"):
            raise ConfigError("method 'simulator' plans through the true simulator: it needs policy.learner: mpc")


def _model_jobs(cfg: Config, run_dir: Path, missing: list[str], progress: bool) -> list[Job]:
    """One training job per missing world model (DAFT chains first: they are the longest)."""
    from pipelines.model import run_model

    shown = progress and cfg.workers <= 1
    jobs: list[Job] = []
    for m in missing:
        if m == "daft":
            jobs.append((run_model, (cfg, run_dir, "all", None, shown, False, [])))
        elif m == "daft-e2e":
            jobs.append((run_model, (cfg, run_dir, "e2e", None, shown, False, [])))
        elif m.startswith("daft-"):
            jobs.append((run_model, (cfg, run_dir, "all", m[5:], shown, False, [])))
    jobs += [
        (run_model, (cfg, run_dir, "baselines", None, shown, False, [m])) for m in missing if m in cfg.model.baselines
    ]
    return jobs


def ensure_models(cfg: Config, run_dir: Path, methods: list[str], progress: bool = True) -> None:
    """The model stage of a run: train every method's world model that is missing, ``cfg.workers`` at a
    time, then measure them all (``metrics/model.json``)."""
    from pipelines.model import run_model

    check_methods(cfg, methods)
    methods = [m for m in base_methods(methods) if m not in REFERENCES]
    missing = [m for m in methods if not method_model(run_dir, m, cfg).exists()]
    if not missing:
        metrics = Path(run_dir) / "metrics"
        if all((metrics / name).exists() for name in _metrics_files(cfg, methods)):
            return
        # trained, but the measurement was interrupted: measure again, train nothing
        missing_jobs: list[Job] = []
    else:
        if cfg.model.baseline_latents and any(m in cfg.model.baselines for m in missing):
            # the baselines read DAFT's θ̂: DAFT's chain is trained first, whether or not it is a method here
            from pipelines.model import source_path

            if not source_path(cfg, run_dir).exists():
                run_jobs(_model_jobs(cfg, run_dir, ["daft"], progress), cfg.workers)
            missing = [m for m in missing if m != "daft"]
        missing_jobs = _model_jobs(cfg, run_dir, missing, progress)
    run_jobs(missing_jobs, cfg.workers)
    measured = [m for m in methods if m in cfg.model.baselines]
    if "daft" in methods or measured:
        run_model(cfg, run_dir, "all" if "daft" in methods else "baselines", progress=progress, baselines=measured)
    for m in methods:
        if m.startswith("daft-") and m != "daft-e2e":
            run_model(cfg, run_dir, "all", variant=m[5:], progress=progress, baselines=[])


def require_models(cfg: Config, run_dir: Path, methods: list[str]) -> None:
    """A stage that reads world models trains none: a missing one is an error naming the stage to run."""
    check_methods(cfg, methods)
    for m in base_methods(methods):
        if m in REFERENCES:
            continue
        path = method_model(run_dir, m, cfg)
        if not path.exists():
            raise CheckpointError(
                f"method {m!r} has no world model at {path}; run `daft-rl model` (or `daft-rl run`) first"
            )


def _metrics_files(cfg: Config, methods: list[str]) -> list[str]:
    """The files under ``RUN_DIR/metrics`` that measure these methods' world models."""
    methods = base_methods(methods)
    names = ["model.json"] if "daft" in methods or any(m in cfg.model.baselines for m in methods) else []
    return names + [f"model-{m[5:]}.json" for m in methods if m.startswith("daft-") and m != "daft-e2e"]


def load_method(run_dir: Path, method: str, cfg: Config | None = None) -> WorldModel:
    """A method's world model, in eval mode; for ``model_free`` its :class:`DataStats` (needs ``cfg``)."""
    method = base_method(method)
    if method == "model_free":
        return data_stats(run_dir, cfg)  # type: ignore[return-value]
    from pipelines.model import load_baseline

    path = method_model(run_dir, method, cfg)
    if not path.exists():
        raise CheckpointError(f"method {method!r} has no world model at {path}; run `daft-rl model` first")
    model = load_model(path)[0] if method.startswith("daft") else load_baseline(path, run_dir)
    return model.eval()


def data_stats(run_dir: Path, cfg: Config | None) -> DataStats:
    """The spec and input statistics of the model-free policy: from the model stage's datasets, as
    the world models take theirs."""
    from envs.datasets import file_spec
    from worldmodel.base import Normalizer, SpecTensors, sample_windows

    if cfg is None or cfg.model is None:
        raise ConfigError("the model-free policy takes its input statistics from the config's model datasets")
    paths = [dataset_path(run_dir, n) for n in (cfg.model.single, *cfg.model.multi)]
    specs = [file_spec(p) for p in paths]
    spec = specs[0].with_max_objects(max(s.max_objects for s in specs))
    norm = Normalizer(spec)
    norm.fit(sample_windows(paths, spec, cfg.seed, val_fraction=cfg.model.val_fraction), SpecTensors(spec))
    return DataStats(spec, norm)


def load_run_outcome(cfg: Config, run_dir: Path):
    """The run's reward and termination head, where the config has one (``model.outcome``), else None."""
    if cfg.model is None or cfg.model.outcome is None:
        return None
    from pipelines.model import outcome_path
    from worldmodel.outcome import load_outcome

    return load_outcome(outcome_path(run_dir))


# ------------------------------------------------------------------------------ pieces
def start_episodes(run_dir: Path, pc: PolicyConfig) -> list[ObjectBatch]:
    """The ``starts`` datasets' episodes (each cut to its dataset's shortest), in batches of 256."""
    episodes = []
    for name in pc.starts:
        path = dataset_path(run_dir, name)
        with open_dataset(path) as f:
            shortest = int(f["length"][:].min())
        ds = TrajectoryWindows(path, window=shortest)
        for k in range(0, len(ds), 256):
            episodes.append(collate([ds[i] for i in range(k, min(k + 256, len(ds)))]))
    return episodes


def start_pool(run_dir: Path, model: WorldModel, pc: PolicyConfig) -> StartPool:
    """Real start states from the ``starts`` datasets' episodes, every ``start_stride`` steps, with θ as
    ``model`` reads it."""
    return StartPool(model, start_episodes(run_dir, pc), pc.start_stride)


def imagined_env(model: WorldModel, pool: StartPool, pc: PolicyConfig, seed: int, outcome=None) -> ImaginedEnv:
    """PPO's imagined experience as the policy config asks for it (reach shaping and, for a sparse
    task, the learned reward and termination ``outcome`` included)."""
    return ImaginedEnv(
        model, pool, pc.envs, pc.horizon, seed=seed, reach=pc.reach, reach_threshold=pc.reach_threshold, outcome=outcome
    )


def make_net(model: WorldModel, pc: PolicyConfig, n_latents: int) -> SetActorCritic:
    n = model.norm
    return SetActorCritic(
        model.spec,
        n_latents,
        hidden=tuple(pc.ppo.hidden),
        embed=pc.ppo.embed,
        init_log_std=pc.ppo.init_log_std,
        mean=n.mean,
        std=n.std,
        agent_mean=n.agent_mean,
        agent_std=n.agent_std,
        relative=pc.ppo.relative,
        separate_critic=pc.ppo.separate_critic,
    )


def new_env_latents(env, seed: int) -> np.ndarray:
    """One new environment of a split: its objects' (mass, friction), drawn from the split's latent set;
    ``[M, 0]`` for an env whose objects have no latents (Spriteworld)."""
    task = env.unwrapped.task
    if not env.unwrapped.object_spec.latent_names:
        return np.zeros((task.n_objects, 0), np.float32)
    return task.sample(np.random.default_rng([seed, 7])).latents


def adaptation_context(env, latents: np.ndarray, seed: int, ev: EvaluateConfig) -> ObjectBatch:
    """What Step 4 sees of a new env: ``ev.adapt_episodes`` trajectories of the behaviour policy there."""
    return context_trajectories(env, latents, ev.adapt_episodes, ev.adapt_steps, seed, ev.adapt_policy)


class CurveProbe:
    """Real-env success of the policy on the training envs, each adapted once (for learning curves)."""

    def __init__(self, cfg: Config, model: WorldModel, seed: int, n_latents: int):
        ev, pc = cfg.evaluate, cfg.policy
        self.items = []
        for env_id in pc.real_envs:
            env = make_env(cfg, env_id)
            latents = new_env_latents(env, seed)
            theta = None
            if ev is not None and n_latents and not isinstance(model, DataStats):
                theta, _ = adapt(model, adaptation_context(env, latents, seed, ev))
            self.items.append((env_id, env, latents, theta))
        self.episodes, self.seed = pc.curve_episodes, seed

    def __call__(self, net: SetActorCritic) -> dict[str, float]:
        out = {}
        for env_id, env, latents, theta in self.items:
            out[env_id] = run_episodes(env, net.act, self.episodes, self.seed, latents, theta)["success"]
        return out

    def close(self) -> None:
        for _, env, _, _ in self.items:
            env.close()


# ------------------------------------------------------------------------------ stage
def run_policy(cfg: Config, run_dir: Path, progress: bool = True, stop_after: int | None = None) -> dict[str, Any]:
    """Train every (method, seed) policy that is missing; resume interrupted ones from ``learner.pt``.

    ``stop_after`` interrupts the stage after that many iterations of one policy (for resume tests).
    """
    pc = cfg.policy
    if pc is None:
        raise ConfigError("the config has no 'policy' section")
    if cfg.model is None:
        raise ConfigError("the policy stage needs the config's 'model' section")
    run_dir = Path(run_dir)
    require_models(cfg, run_dir, pc.methods)
    torch.set_num_threads(cfg.model.trainer.threads)
    summary: dict[str, Any] = {}
    todo = [(m, s) for m in pc.methods for s in pc.seeds if m not in ("random", "simulator") and not is_options(m)]
    if pc.learner == "mpc":  # CEM plans at evaluation time: only the goal-conditioned learner's policies train
        todo = [(m, s) for m, s in todo if is_her(m)]
        if not todo:
            return {"learner": "mpc", "note": "MPC plans at evaluation time; nothing to train"}
    out = {(m, s): policy_dir(run_dir, m, s) for m, s in todo}
    jobs: list[Job] = [
        (_train_one, (cfg, run_dir, m, s, out[m, s], progress and cfg.workers <= 1, stop_after))
        for m, s in todo
        if not (out[m, s] / "policy.pt").exists()
    ]
    run_jobs(jobs, cfg.workers)
    for m, s in todo:
        summary[f"{m}/seed{s}"] = json.loads((out[m, s] / "curve.json").read_text())
    return summary


def run_models_and_policies(cfg: Config, run_dir: Path, progress: bool = True) -> dict[str, Any]:
    """The model and policy stages side by side, for ``run`` with several workers and PPO.

    Every missing world model is a job and every missing policy a job that waits for its model
    (:func:`~pipelines.parallel.run_after`, which gives a free worker the first ready job of the list).
    The list has the baselines' models first (short: both workers train them before one takes DAFT's
    chain of steps), then DAFT's, then the policies in the order of ``policy.methods``, so DAFT's
    policy, the longest, starts as soon as its model is there. With each method's model and policies
    in one job, the worker left with DAFT's chain idled while the other trained the last baseline
    (about 3 of the cpu profile's 11 minutes of ``model+policy``). Each job seeds itself as in the
    stages, so the models, policies and metrics are the same.
    """
    pc = cfg.policy
    if pc is None or cfg.model is None:
        raise ConfigError("training models and policies together needs the config's 'model' and 'policy' sections")
    check_methods(cfg, pc.methods)
    run_dir = Path(run_dir)
    shown = progress and cfg.workers <= 1
    bases = base_methods(pc.methods)
    missing = [m for m in bases if m not in REFERENCES and not method_model(run_dir, m, cfg).exists()]
    for name in _metrics_files(cfg, missing):  # what measured the models before these are trained is stale
        (run_dir / "metrics" / name).unlink(missing_ok=True)
    order = sorted(missing, key=lambda m: m not in cfg.model.baselines)  # baselines first, else as listed
    jobs: list[tuple[Job, int | None]] = [(_model_jobs(cfg, run_dir, [m], shown)[0], None) for m in order]
    for m in pc.methods:
        if m == "random" or is_options(m):  # nothing to train
            continue
        after = order.index(base_method(m)) if base_method(m) in order else None
        for s in pc.seeds:
            out = policy_dir(run_dir, m, s)
            if not (out / "policy.pt").exists():
                jobs.append(((_train_one, (cfg, run_dir, m, s, out, shown, None)), after))
    run_after(jobs, cfg.workers)
    ensure_models(cfg, run_dir, pc.methods, progress)  # everything is trained: this measures the models
    return run_policy(cfg, run_dir, progress)  # … and this collects the curves


def _train_one(
    cfg: Config, run_dir: Path, method: str, seed: int, out: Path, progress: bool, stop_after: int | None
) -> None:
    from torch.utils.tensorboard import SummaryWriter

    pc = cfg.policy
    start_job(cfg.model.trainer.threads, cfg.seed, method, seed)
    model = load_method(run_dir, method, cfg)
    torch.manual_seed(seed)  # the stream the policy net is initialised from (as before start_job existed)
    model_free = base_method(method) == "model_free"
    her = is_her(method)
    if her:  # the goal-conditioned learner: short imagined branches, or real envs (model_free@her)
        hs = pc.her
        # the datasets' episodes, read once: the imagined starts and, with ``data``, the replayed trajectories
        episodes = start_episodes(run_dir, pc) if hs.data or not model_free else []
        if model_free:
            ids = [pc.real_envs[k % len(pc.real_envs)] for k in range(hs.real_envs)]
            source: Any = RealEnv([lambda i=i: make_env(cfg, i) for i in ids], seed)
            n_latents = 0
        else:
            pool = StartPool(model, episodes, pc.start_stride)
            source = ImaginedEnv(model, pool, hs.envs, hs.horizon, seed=seed)
            n_latents = 0 if pool.obs.latents is None else pool.obs.latents.shape[-1]
        horizon, iterations = hs.horizon, hs.iterations
    elif pc.imagination and not model_free:
        pool = start_pool(run_dir, model, pc)
        source = imagined_env(model, pool, pc, seed, load_run_outcome(cfg, run_dir))
        n_latents = 0 if pool.obs.latents is None else pool.obs.latents.shape[-1]
        horizon, iterations = pc.horizon, pc.iterations
    else:
        mf = pc.model_free
        n_envs = mf.envs if model_free else pc.envs
        ids = [pc.real_envs[k % len(pc.real_envs)] for k in range(n_envs)]
        potential = ReachPotential(model.spec, pc.reach_threshold) if pc.reach else None
        source = RealEnv([lambda i=i: make_env(cfg, i) for i in ids], seed, potential, pc.reach)
        n_latents = 0  # no model in the loop, no θ
        horizon, iterations = (mf.horizon, mf.iterations) if model_free else (pc.horizon, pc.iterations)
    out.mkdir(parents=True, exist_ok=True)
    ckpt = out / "learner.pt"
    if her:
        learner: Any = HER(model.spec, n_latents, pc.her, horizon, model.norm, seed=seed)
        if pc.her.data:  # the datasets' real trajectories, θ read off each as the imagined starts have it
            with torch.no_grad():
                thetas = [model.context_latents(ep) if n_latents else None for ep in episodes]
            learner.add_data(episodes, thetas)
    else:
        learner = PPO(make_net(model, pc, n_latents), pc.ppo, horizon, seed=seed)
    curve: list[dict[str, Any]] = []
    if ckpt.exists():
        try:
            state = torch.load(ckpt, weights_only=False)
            if state.get("bc_loss") is not None:
                raise CheckpointError("it was started by behaviour cloning (policy.bc_steps), an option since retired")
            learner.load_state_dict(state["learner"])
            source.load_state_dict(state["source"])
            curve = state["curve"]
        except Exception as e:
            raise CheckpointError(f"{ckpt} cannot be resumed ({e}); delete it to start this policy again") from e
    probe = CurveProbe(cfg, model, seed, n_latents) if pc.curve_episodes else None
    writer = SummaryWriter(str(run_dir / "policies" / method / "tensorboard" / f"seed{seed}"))
    t0 = time.perf_counter()
    done_here = 0
    try:
        from rich.progress import Progress

        with Progress(disable=not progress, transient=True) as bar:
            task = bar.add_task(f"policy {method} seed {seed}", total=iterations, completed=learner.iterations)
            while learner.iterations < iterations:
                stats = learner.iteration(source)
                it = learner.iterations
                for k, v in stats.items():
                    if k != "iteration":
                        writer.add_scalar(k, v, it)
                if it % pc.checkpoint_every == 0 or it == iterations:
                    point: dict[str, Any] = {"iteration": it, "reward": stats["reward"]}
                    if isinstance(source, RealEnv):  # real env steps so far (imagination takes none)
                        point["env_steps"] = it * horizon * source.n
                    if probe is not None:
                        point["success"] = probe(learner.net)
                        for env_id, sr in point["success"].items():
                            writer.add_scalar(f"success/{env_id}", sr, it)
                    curve.append(point)
                    tmp = ckpt.with_suffix(".tmp")
                    torch.save(
                        {"learner": learner.state_dict(), "source": source.state_dict(), "curve": curve},
                        tmp,
                    )
                    tmp.replace(ckpt)
                bar.advance(task)
                done_here += 1
                if stop_after is not None and done_here >= stop_after:
                    raise KeyboardInterrupt(f"stopped after {done_here} iterations")
    finally:
        writer.close()
        if probe is not None:
            probe.close()
    meta = {"method": method, "seed": seed, "n_latents": n_latents, "seconds": time.perf_counter() - t0}
    if isinstance(source, RealEnv):  # what a policy learned on the real env cost in env steps
        meta["env_steps"] = learner.iterations * horizon * source.n
    (out / "curve.json").write_text(json.dumps({"meta": meta, "curve": curve}, indent=2))
    config = _her_config(pc, n_latents) if her else _net_config(pc, n_latents)
    torch.save({"net": learner.net.state_dict(), "config": config, "meta": meta}, out / "policy.pt")
    if her:  # its resume point holds the replay (tens to hundreds of MB), of no use once the policy is done
        ckpt.unlink(missing_ok=True)


def _her_config(pc: PolicyConfig, n_latents: int) -> dict[str, Any]:
    """What rebuilds the goal-conditioned learner's actor (policy/her.py)."""
    h = pc.her
    return {
        "learner": "her",
        "n_latents": n_latents,
        "hidden": list(h.hidden),
        "embed": h.embed,
        "heads": h.heads,
        "scale": h.scale,
    }


def _net_config(pc: PolicyConfig, n_latents: int) -> dict[str, Any]:
    return {
        "n_latents": n_latents,
        "hidden": list(pc.ppo.hidden),
        "embed": pc.ppo.embed,
        "relative": pc.ppo.relative,
        "separate_critic": pc.ppo.separate_critic,
    }


#: net options of earlier policy checkpoints, since retired, and their off values: a checkpoint with
#: one of these off loads as the net it is; one with an option on is an error naming it
RETIRED_NET_OPTIONS: dict[str, Any] = {"goal_offset": 0.0, "value_norm": False, "actor_init": 1.0}
#: … and ``set_context`` (each row's difference from the mean row), which measured no gain on the
#: comparisons (docs/experiments.md, 2026-12-20); commit db558c0 still has it
RETIRED_SET_CONTEXT: dict[str, Any] = {"set_context": False}


def load_policy(path: Path, model: WorldModel) -> SetActorCritic | EntityActor:
    """A trained policy (PPO's actor-critic, or the goal-conditioned learner's actor); its normalisation
    buffers come from the checkpoint."""
    if not path.exists():
        raise CheckpointError(f"no trained policy at {path}; run `daft-rl policy` first")
    try:
        d = torch.load(path, weights_only=False)
        if d["config"].get("learner") == "her":
            c = d["config"]
            settings = HERSettings(hidden=list(c["hidden"]), embed=c["embed"], heads=c["heads"], scale=c["scale"])
            actor = EntityActor(model.spec, c["n_latents"], settings)
            actor.load_state_dict(d["net"])
            return actor.eval()
        c = drop_retired(path, d["config"], RETIRED_NET_OPTIONS, "policy.ppo.", "d87a75b")
        c = drop_retired(path, c, RETIRED_SET_CONTEXT, "policy.ppo.", "db558c0")
        net = SetActorCritic(
            model.spec,
            c["n_latents"],
            hidden=tuple(c["hidden"]),
            embed=c["embed"],
            relative=c.get("relative", 0.0),
            separate_critic=c.get("separate_critic", False),  # checkpoints from before the option shared it
        )
        net.load_state_dict(d["net"])
    except (KeyError, RuntimeError, EOFError) as e:
        raise CheckpointError(f"{path} is not a readable policy checkpoint ({e})") from e
    return net.eval()
