"""The model stage: DAFT's Steps 1, 2.1, 2.2 (or end to end) and the baselines, on a run directory.

    RUN_DIR/models/daft[-VARIANT]/step1.pt, step2.1.pt, step2.2.pt   the model after each step
    RUN_DIR/models/daft[-VARIANT]/lightning/STEP/last.ckpt           to resume an interrupted step
    RUN_DIR/models/baseline-NAME.pt
    RUN_DIR/metrics/model[-VARIANT].json, RUN_DIR/figures/graphs[-VARIANT].png

A step whose ``.pt`` exists is complete and skipped; one that was interrupted resumes from its last
Lightning checkpoint. Datasets that are missing are collected first.
"""

from __future__ import annotations

import json
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
import torch

from envs.datamodule import TrajectoryDataModule, write_splits
from envs.datasets import file_spec
from envs.errors import DaftError
from pipelines.collect import dataset_path, require_datasets
from pipelines.config import MODEL_STAGES, VARIANTS, Config, ConfigError, ModelConfig, StageConfig
from worldmodel.base import WorldModel
from worldmodel.baselines import make_baseline
from worldmodel.config import DAFTConfig
from worldmodel.daft import DAFTWorldModel
from worldmodel.graphs import heatmaps, true_patterns, true_template
from worldmodel.metrics import (
    binding_accuracy,
    edge_scores,
    graph_scores,
    latent_r2,
    learned_graphs,
    one_step_error,
    rollout_error,
)
from worldmodel.training import CheckpointError, WorldModelModule, load_model, save_model


def daft_config(mc: ModelConfig, variant: str | None) -> DAFTConfig:
    """DAFT's settings for ``variant`` (an ablation, or None); ``model.relative_action`` decides that one."""
    base = replace(mc.daft, relative_action=mc.relative_action)
    if variant is None:
        return base
    if variant not in VARIANTS:
        raise ConfigError(f"unknown variant {variant!r}; variants are {sorted(VARIANTS)}")
    return replace(base, **VARIANTS[variant])


def _datamodule(cfg: Config, run_dir: Path, names: list[str], stage: StageConfig, spec) -> TrajectoryDataModule:
    paths = [dataset_path(run_dir, n) for n in names]
    return TrajectoryDataModule(
        paths,
        window=stage.window,
        batch_size=stage.batch_size,
        val_fraction=cfg.model.val_fraction,
        train_fraction=cfg.model.data_fraction,
        seed=cfg.seed,
        spec=spec,
        skip_success=stage.skip_success,
    )


def _fit(
    module: WorldModelModule, dm: TrajectoryDataModule, stage: StageConfig, mc: ModelConfig, work: Path, progress: bool
) -> None:
    """Train through a Lightning Trainer (strategy, devices, nodes from the config), resuming from ``work``."""
    from pipelines.trainer import make_trainer

    trainer = make_trainer(stage.steps, mc.trainer, work, progress)
    last = work / "last.ckpt"
    trainer.fit(module, dm, ckpt_path=str(last) if last.exists() else None)


def _fit_normaliser(model: WorldModel, cfg: Config, run_dir: Path, s: StageConfig, spec) -> None:
    """Statistics from D_single and D_multi alike, so every model scales every dataset the same way."""
    mc = cfg.model
    batches = []
    for name in (mc.single, *mc.multi):
        dm = _datamodule(cfg, run_dir, [name], s, spec)
        dm.setup()
        batches += [b for _, b in zip(range(10), dm.train_dataloader())]
    model.norm.fit(batches, model.tensors)


def _module(model: WorldModel, stage_name: str, s: StageConfig) -> WorldModelModule:
    return WorldModelModule(
        model,
        stage_name,
        lr=s.lr,
        gamma_sparse=s.gamma_sparse,
        gamma_kl=s.gamma_kl,
        decay_every=s.decay_every,
        graph_lr=s.graph_lr,
        max_steps=s.steps,
        sparse_warmup=s.sparse_warmup,
        gamma_uniform=s.gamma_uniform,
        gamma_edge=s.gamma_edge,
    )


def _check_datasets(cfg: Config, run_dir: Path, names: list[str]):
    specs = [file_spec(dataset_path(run_dir, n)) for n in names]
    for n, s in zip(names[1:], specs[1:]):
        if not specs[0].compatible(s):
            raise DaftError(f"dataset {n!r} has another spec than {names[0]!r}")
    return specs[0].with_max_objects(max(s.max_objects for s in specs))


def run_model(
    cfg: Config,
    run_dir: Path,
    stage: str = "all",
    variant: str | None = None,
    progress: bool = True,
    measure: bool = True,
    baselines: list[str] | None = None,
) -> dict[str, Any]:
    """Train what ``stage`` asks for (skipping complete steps), then measure and write the metrics.

    ``baselines`` restricts which baselines ``all`` / ``baselines`` train (default: the config's);
    ``measure=False`` only trains (parallel workers leave the metrics to one final call).
    """
    if cfg.model is None:
        raise ConfigError("the config has no 'model' section")
    if stage not in MODEL_STAGES:
        raise ConfigError(f"unknown stage {stage!r}; stages are {MODEL_STAGES}")
    mc = cfg.model
    dcfg = daft_config(mc, variant)
    run_dir = Path(run_dir)
    require_datasets(run_dir, [mc.single, *mc.multi], "model")
    torch.set_num_threads(mc.trainer.threads)
    spec = _check_datasets(cfg, run_dir, [mc.single, *mc.multi])
    # the held-out episodes of every dataset, the same for every model and figure: on record in the run
    write_splits(
        [dataset_path(run_dir, n) for n in (mc.single, *mc.multi)], mc.val_fraction, cfg.seed, splits_path(run_dir)
    )
    name = "daft" + (f"-{variant}" if variant else "")
    mdir = run_dir / "models" / name
    path = {s: mdir / f"step{s}.pt" for s in ("1", "2.1", "2.2")}
    path["e2e"] = mdir / "e2e.pt"
    timings: dict[str, float] = {}

    def train_daft(step: str, prev: str | None, data: list[str]) -> None:
        if path[step].exists():
            return
        s = daft_stage(mc, step)
        L.seed_everything(cfg.seed, workers=True, verbose=False)
        if prev is None:
            model = DAFTWorldModel(spec, dcfg)
            _fit_normaliser(model, cfg, run_dir, s, spec)
        else:
            if not path[prev].exists():
                raise CheckpointError(
                    f"step {step} needs step {prev} first: {path[prev]} is missing (run `daft-rl model --stage {prev}`)"
                )
            model, _ = load_model(path[prev], spec)
        paths = [dataset_path(run_dir, n) for n in data]
        timings[step] = train_daft_step(cfg, model, step, paths, spec, mdir / "lightning" / step, progress)
        save_model(model, path[step], "daft", {"seconds": timings[step], "steps": s.steps})

    # a single step needs the one before it to exist; "all" runs whatever is missing of model.daft_steps
    if stage in ("1", "all"):
        train_daft("1", None, [mc.single])
    if stage == "2.1" or (stage == "all" and "2.1" in mc.daft_steps):
        train_daft("2.1", "1", mc.multi)
    if stage == "2.2" or (stage == "all" and "2.2" in mc.daft_steps):
        train_daft("2.2", "2.1", mc.multi)
    if stage == "e2e":
        train_daft("e2e", None, mc.multi)
    trained: dict[str, WorldModel] = {}
    if stage in ("all", "baselines"):
        for b in mc.baselines if baselines is None else baselines:
            trained[b] = train_baseline(cfg, run_dir, spec, b, progress)
    if not measure:
        return {}
    # the last step on disk: the model the policy stage will use (pipelines/policy.py: method_model)
    final = next((path[s] for s in ("e2e", "2.2", "2.1", "1") if path[s].exists()), None)
    if final is None and not trained:
        raise CheckpointError(f"no trained model in {mdir}")
    return evaluate(cfg, run_dir, spec, final, trained, variant)


def daft_stage(mc: ModelConfig, step: str) -> StageConfig:
    """The config's settings for DAFT step ``step`` ("1", "2.1", "2.2", "e2e")."""
    s = {"1": mc.step1, "2.1": mc.step2_1, "2.2": mc.step2_2, "e2e": mc.e2e}[step]
    if s is None:
        key = {"2.1": "step2_1", "2.2": "step2_2", "e2e": "e2e"}[step]
        raise ConfigError(f"DAFT step {step} needs the config's model.{key} section")
    return s


def train_daft_step(
    cfg: Config, model: DAFTWorldModel, step: str, paths: list[Path], spec, work: Path, progress: bool = True
) -> float:
    """Train ``model`` through DAFT step ``step`` on the datasets at ``paths`` (a file listed twice
    counts twice), with the config's settings for that step; resumes from ``work``. Returns seconds."""
    mc = cfg.model
    s = daft_stage(mc, step)
    L.seed_everything(cfg.seed, workers=True, verbose=False)
    dm = TrajectoryDataModule(
        paths,
        window=s.window,
        batch_size=s.batch_size,
        val_fraction=mc.val_fraction,
        train_fraction=mc.data_fraction,
        seed=cfg.seed,
        spec=spec,
        skip_success=s.skip_success,
    )
    t0 = time.perf_counter()
    _fit(_module(model, step, s), dm, s, mc, work, progress)
    model.set_stage(step)
    return time.perf_counter() - t0


def train_baseline(cfg: Config, run_dir: Path, spec, b: str, progress: bool = True) -> WorldModel:
    """One baseline world model on D_single and D_multi together (skipped when its file exists); with
    ``model.baseline_latents``, reading the θ̂ of the run's DAFT model, which must be trained first."""
    mc = cfg.model
    bpath = Path(run_dir) / "models" / f"baseline-{b}.pt"
    if not bpath.exists():
        L.seed_everything(cfg.seed, workers=True, verbose=False)
        source = latent_source(cfg, run_dir) if mc.baseline_latents else None
        K = source.K if source is not None else 0
        model = make_baseline(b, spec, hidden=mc.baseline_hidden, relative=mc.relative_action, latent_size=K)
        meta: dict[str, Any] = {}
        if source is not None:
            model.read_latents_from(source)
            meta["latent_source"] = str(source_path(cfg, run_dir).relative_to(run_dir))
        _fit_normaliser(model, cfg, run_dir, mc.baseline, spec)
        dm = _datamodule(cfg, run_dir, [mc.single, *mc.multi], mc.baseline, spec)
        t0 = time.perf_counter()
        work = Path(run_dir) / "models" / "lightning" / f"baseline-{b}"
        _fit(_module(model, "baseline", mc.baseline), dm, mc.baseline, mc, work, progress)
        save_model(model, bpath, b, {**meta, "seconds": time.perf_counter() - t0, "steps": mc.baseline.steps})
    return load_baseline(bpath, Path(run_dir), spec)


def source_path(cfg: Config, run_dir: Path) -> Path:
    """The DAFT model whose θ̂ the baselines read (``model.baseline_latents``): the run's last DAFT step."""
    return Path(run_dir) / "models" / "daft" / f"step{cfg.model.daft_steps[-1]}.pt"


def latent_source(cfg: Config, run_dir: Path) -> DAFTWorldModel:
    """The trained DAFT model that gives the baselines θ̂; one without θ is an error, not silent zeros."""
    path = source_path(cfg, Path(run_dir))
    if not path.exists():
        raise CheckpointError(f"model.baseline_latents: the baselines read DAFT's θ̂, and {path} is not trained yet")
    model, _ = load_model(path)
    if not (isinstance(model, DAFTWorldModel) and model.K and model.uses_step2):
        raise CheckpointError(f"model.baseline_latents: {path} infers no θ (it needs latents and Step 2.2)")
    return model


def load_baseline(path: Path, run_dir: Path, spec=None) -> WorldModel:
    """A saved baseline, with the DAFT model it reads θ̂ from attached (its meta names the file)."""
    model, meta = load_model(path, spec)
    if getattr(model, "latent_size", 0):
        name = meta.get("latent_source")
        src = Path(run_dir) / name if name else None
        if src is None or not src.exists():
            raise CheckpointError(f"{path} reads θ̂ from a DAFT model, and {src or 'its source'} is missing")
        source, _ = load_model(src, model.spec)
        model.read_latents_from(source)
    return model


def evaluate(
    cfg: Config, run_dir: Path, spec, final: Path | None, baselines: dict[str, WorldModel], variant: str | None
) -> dict[str, Any]:
    """Metrics on held-out D_multi windows (the same windows for every model), written as JSON and PNG."""
    mc = cfg.model
    s = replace(mc.step2_2 or mc.step1, skip_success=False)  # held-out windows of D_multi, goal steps too
    dm = _datamodule(cfg, run_dir, mc.multi, s, spec)
    dm.setup()
    held_out = [b for _, b in zip(range(mc.eval_batches), dm.eval_dataloader())]
    metrics: dict[str, Any] = {"variant": variant, "one_step_error": {}, "rollout_error": {}}
    if final is not None:
        model, _ = load_model(final, spec)
        metrics["daft_stage"] = model.stage
        metrics["daft_model"] = final.name
        metrics["one_step_error"]["daft"] = one_step_error(model, held_out)
        metrics["rollout_error"]["daft"] = rollout_error(model, held_out)
        scores = graph_scores(model, reward=not mc.step1.skip_success)  # no goal step: no reward edges to learn
        metrics["graphs"] = {k: {"nshd": v[0], "wrong": v[1], "edges": v[2]} for k, v in scores.items()}
        if radii := model.reach_radii():
            metrics["action_reach"] = radii
        if model.stage != "1":
            metrics["binding_accuracy"] = binding_accuracy(model, held_out)
        if model.uses_step2:
            edges = edge_scores(model, held_out)
            metrics["edge_accuracy"], metrics["edge_base_rate"] = edges["accuracy"], edges["base_rate"]
            metrics["edge_auc"] = edges["auc"]
            if model.K:
                # θ as adaptation reads it: from each held-out episode whole, not from a training window
                # whose first half may hold no push at all
                metrics["latent_r2"] = latent_r2(model, _whole_episodes(cfg, run_dir, spec))
        metrics["figure"] = str(_figure(model, run_dir, variant))
    for name, b in baselines.items():
        metrics["one_step_error"][name] = one_step_error(b, held_out)
        metrics["rollout_error"][name] = rollout_error(b, held_out)
    out = run_dir / "metrics" / ("model" + (f"-{variant}" if variant else "") + ".json")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(metrics, indent=2, default=float))
    metrics["path"] = str(out)
    return metrics


def _whole_episodes(cfg: Config, run_dir: Path, spec) -> list:
    """The held-out D_multi episodes, each one window of the shortest episode's length."""
    from envs.datasets import open_dataset

    names = list(cfg.model.multi)
    length = None
    for n in names:
        with open_dataset(dataset_path(run_dir, n), spec) as f:
            shortest = int(np.min(f["length"][:]))
        length = shortest if length is None else min(length, shortest)
    dm = _datamodule(cfg, run_dir, names, replace(cfg.model.step2_2, window=length), spec)
    dm.setup()
    return list(dm.eval_dataloader())


def _template_block(g: dict[str, np.ndarray], c: int, n: int, k: int) -> np.ndarray:
    """One class's template graph as in Fig. A5: rows = next-step attributes and the reward, columns =
    the attributes at t, the action and the latents."""
    top = np.concatenate([g["G_ss"][c, :n, :n], g["G_as"][c, :n, None], g["G_θs"][c, :n]], 1)
    bottom = np.concatenate([g["G_sr"][c, None, :n], np.array([[g["G_ar"][c]]]), np.zeros((1, k))], 1)
    return np.concatenate([top, bottom], 0)


def _figure(model: DAFTWorldModel, run_dir: Path, variant: str | None) -> Path:
    spec, L_ = model.spec, model.L
    learned, tt, tp = learned_graphs(model), true_template(spec, L_), true_patterns(spec, L_)
    figs_l, figs_t, labels = {}, {}, {}
    C, K = (1 if model.config.single_class else spec.n_classes), len(spec.latent_names)
    for c in range(C):
        oc = spec.classes[c]
        names, n = oc.attribute_names(), len(oc.attributes)
        key = f"class template: {oc.name}"
        figs_l[key], figs_t[key] = _template_block(learned, c, n, K), _template_block(tt, c, n, K)
        labels[key] = ([*names, "reward"], [*names, "action", *spec.latent_names])
    if not model.config.single_class and model.stage != "1":
        box = spec.classes[0]
        key = f"interaction pattern: {box.name}→{box.name}"
        n = len(box.attributes)
        figs_l[key], figs_t[key] = learned["patterns"][0, 0, :n, :n], tp[0, 0, :n, :n]
        labels[key] = (box.attribute_names(), box.attribute_names())
    name = "graphs" + (f"-{variant}" if variant else "") + ".png"
    return heatmaps(figs_l, figs_t, labels, run_dir / "figures" / name, f"learned vs true graphs ({model.stage})")


def splits_path(run_dir: Path) -> Path:
    """``RUN_DIR/data/splits.json``: each dataset's held-out episodes (:func:`envs.datamodule.episode_split`)."""
    return Path(run_dir) / "data" / "splits.json"


def outcome_path(run_dir: Path) -> Path:
    """Where a run's learned reward and termination head lives."""
    return Path(run_dir) / "models" / "outcome.pt"


def run_outcome(cfg: Config, run_dir: Path, progress: bool = True) -> dict[str, Any] | None:
    """The reward and termination head of a sparse task (``model.outcome``), trained once per run and
    shared by every world model; its held-out precision and recall go to ``metrics/outcome.json``.
    Nothing to do without ``model.outcome``; skipped when its file exists."""
    from worldmodel.outcome import save_outcome, train_outcome

    if cfg.model is None or cfg.model.outcome is None:
        return None
    oc, mc = cfg.model.outcome, cfg.model
    run_dir = Path(run_dir)
    path = outcome_path(run_dir)
    metrics_path = run_dir / "metrics" / "outcome.json"
    if not path.exists():
        names = oc.data or list(mc.multi)
        require_datasets(run_dir, names, "outcome")
        torch.set_num_threads(mc.trainer.threads)
        spec = _check_datasets(cfg, run_dir, names)
        paths = [dataset_path(run_dir, n) for n in names]
        model, metrics = train_outcome(
            paths, spec, oc.steps, oc.lr, oc.batch_size, oc.hidden, mc.val_fraction, cfg.seed
        )
        metrics["data"] = names
        save_outcome(model, path, metrics)
    metrics = json.loads(path.with_suffix(".json").read_text())
    metrics_path.parent.mkdir(parents=True, exist_ok=True)
    metrics_path.write_text(json.dumps(metrics, indent=2))
    return metrics
