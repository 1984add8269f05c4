"""Training the world models with Lightning: one module, told which stage it trains and what it owns.

Stage → what trains (C.1.1); everything else is frozen (``requires_grad`` off, so DDP sees only the
parameters in use):

* ``1``   -- class template graphs and predictors, on D_single (A1–A3)
* ``2.1`` -- action binding (key, query, value) and predictors, on D_multi (A4)
* ``2.2`` -- predictors, θ encoder and G_θs, interaction patterns, dNRI, on D_multi (A5–A8)
* ``2.3`` -- predictors alone, on D_multi, with the open-loop term (not in the paper); the model
  stays a Step 2.2 model, everything but the predictors as Step 2.2 left it
* ``e2e`` -- everything at once on D_multi (Table A8)
* ``baseline`` -- a baseline world model, all of it
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import lightning as L
import torch
from torch import Tensor

from envs.errors import DaftError
from envs.spec import EnvSpec, ObjectBatch
from worldmodel.base import WorldModel
from worldmodel.config import DAFTConfig
from worldmodel.daft import DAFTWorldModel

STAGE_GROUPS = {
    "1": ("template", "predictors"),
    "2.1": ("binding", "predictors"),
    "2.2": ("predictors", "latents", "interaction"),
    "2.3": ("predictors",),
    "e2e": ("template", "predictors", "binding", "latents", "interaction"),
}
#: the model stage a training stage runs the model in (the refinement adds no part of its own)
MODEL_STAGE = {"2.3": "2.2"}


class CheckpointError(DaftError):
    """A model checkpoint is missing, damaged, or of another spec or kind."""


class WorldModelModule(L.LightningModule):
    """Trains ``model`` for one stage: Adam with the paper's step decay (× 0.5 every ``decay_every`` epochs)."""

    def __init__(
        self,
        model: WorldModel,
        stage: str,
        lr: float,
        gamma_sparse: float = 0.0,
        gamma_kl: float = 0.0,
        decay_every: int = 100,
        graph_lr: float | None = None,
        max_steps: int = 0,
        sparse_warmup: float = 0.0,
        gamma_uniform: float = 0.0,
        gamma_edge: float = 0.0,
        hold_patterns: bool = False,
        open_loop: float = 0.0,
    ):
        super().__init__()
        self.model, self.stage, self.lr, self.decay_every = model, stage, lr, decay_every
        self.graph_lr = graph_lr or lr
        self.max_steps, self.sparse_warmup = max_steps, sparse_warmup
        self.gamma_sparse, self.gamma_uniform, self.gamma_edge = gamma_sparse, gamma_uniform, gamma_edge
        self.hold_patterns = hold_patterns
        self.open_loop = open_loop
        if isinstance(model, DAFTWorldModel):
            model.set_stage(MODEL_STAGE.get(stage, stage))
            model.gamma_sparse, model.gamma_kl = gamma_sparse, gamma_kl
            groups = model.parameter_groups()
            owned = {id(p) for g in STAGE_GROUPS[stage] for p in groups[g]}
            for p in model.parameters():
                p.requires_grad_(id(p) in owned)
            # graphs forced on by an ablation stay fixed
            for g in (*model.template.groups().values(), model.patterns.G):
                if bool(g.fixed_on[g.exists].all()):
                    g.logits.requires_grad_(False)

    def on_train_batch_start(self, batch: ObjectBatch, batch_idx: int) -> None:
        """Schedules: sparsity off during a warm-up (predictors first learn to use every input), and the
        edge-posterior warm-up term annealed to 0 over the first 60 % of the stage."""
        m = self.model
        if isinstance(m, DAFTWorldModel) and self.max_steps:
            frac = self.global_step / self.max_steps
            m.gamma_sparse = self.gamma_sparse if frac >= self.sparse_warmup else 0.0
            m.gamma_edge = self.gamma_edge if frac >= self.sparse_warmup else 0.0
            m.gamma_uniform = self.gamma_uniform * max(0.0, 1.0 - frac / 0.6)
            # interaction patterns held on through the warm-up, so the dNRI edges become informative
            # before sparsity can prune the patterns that carry them
            m.patterns.G.hold = self.hold_patterns and frac < self.sparse_warmup

    def on_train_end(self) -> None:
        if isinstance(self.model, DAFTWorldModel):
            self.model.patterns.G.hold = False

    def training_step(self, batch: ObjectBatch, batch_idx: int) -> Tensor:
        out = self.model.loss(batch, open_loop=self.open_loop)
        self.log_dict(
            {f"train/{k}": v for k, v in out.items() if v.ndim == 0}, prog_bar=False, batch_size=batch.attrs.shape[0]
        )
        self.log("loss", out["loss"], prog_bar=True, batch_size=batch.attrs.shape[0])
        if not torch.isfinite(out["loss"]):
            raise FloatingPointError(f"non-finite loss in stage {self.stage} at step {self.global_step}")
        return out["loss"]

    def validation_step(self, batch: ObjectBatch, batch_idx: int) -> None:
        out = self.model.loss(batch)
        self.log_dict({f"val/{k}": v for k, v in out.items() if v.ndim == 0}, batch_size=batch.attrs.shape[0])

    def configure_optimizers(self):
        # graph logits get their own rate: Adam moves each by ~lr a step, and an edge must be able to
        # cross from on to off within a stage's budget
        graphs = {id(p) for n, p in self.model.named_parameters() if n.endswith("logits")}
        params = [p for p in self.model.parameters() if p.requires_grad and id(p) not in graphs]
        logits = [p for p in self.model.parameters() if p.requires_grad and id(p) in graphs]
        groups = [{"params": params, "lr": self.lr}] + ([{"params": logits, "lr": self.graph_lr}] if logits else [])
        opt = torch.optim.Adam(groups)
        sched = torch.optim.lr_scheduler.StepLR(opt, step_size=self.decay_every, gamma=0.5)
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "epoch"}}


# --------------------------------------------------------------------------- checkpoints of models
def save_model(model: WorldModel, path: Path, kind: str, meta: dict[str, Any] | None = None) -> Path:
    """The model with what rebuilds it: spec, kind, config. Written to a temporary name, then renamed."""
    path.parent.mkdir(parents=True, exist_ok=True)
    blob = {"kind": kind, "spec": model.spec.to_json(), "state": model.state_dict(), "meta": meta or {}}
    if isinstance(model, DAFTWorldModel):
        blob["config"] = dataclasses.asdict(model.config)
        blob["stage"] = model.stage
    else:
        blob["config"] = {
            "hidden": model.hidden_size,
            "relative": model.relative,
            "relative_scale": model.relative_scale,
        }
    tmp = path.with_name(path.name + ".tmp")
    torch.save(blob, tmp)
    tmp.replace(path)
    return path


def load_model(path: Path, spec: EnvSpec | None = None) -> tuple[WorldModel, dict[str, Any]]:
    """Rebuild a saved model; a missing, damaged or other-spec file is a :class:`CheckpointError`."""
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"no model checkpoint at {path}")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=False)
        file_spec = EnvSpec.from_json(blob["spec"])
        kind = blob["kind"]
    except Exception as e:  # torch raises many kinds on a damaged file
        raise CheckpointError(f"{path} is not a readable model checkpoint: {e}") from e
    if spec is not None and not spec.compatible(file_spec):
        raise CheckpointError(f"{path} was trained for another spec ({file_spec.name}) than {spec.name}")
    try:
        if kind == "daft":
            model: WorldModel = DAFTWorldModel(file_spec, DAFTConfig(**blob["config"]))
            model.set_stage(blob["stage"])
        else:
            from worldmodel.baselines import make_baseline

            model = make_baseline(kind, file_spec, **blob["config"])
    except TypeError as e:  # a setting this version does not know: saved by another version
        raise CheckpointError(f"{path} holds {kind} settings this version does not know: {e}") from e
    try:
        model.load_state_dict(blob["state"])
    except RuntimeError as e:
        raise CheckpointError(f"{path} does not fit this version of the {kind} model: {e}") from e
    return model, blob.get("meta", {})
