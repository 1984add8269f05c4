"""Training the world models with Lightning: one module, told which stage it trains and what it owns.

Stage → what trains (C.1.1); everything else is frozen (``requires_grad`` off, so DDP sees only the
parameters in use):

* ``1``   -- class template graphs and predictors, on D_single (A1–A3)
* ``2.1`` -- action binding (key, query, value) and predictors (and the pair effects with
  ``binding_interactions``), on D_multi (A4)
* ``2.2`` -- predictors and pair effects, θ encoder and G_θs, interaction patterns, dNRI, on D_multi (A5–A8)
* ``e2e`` -- everything at once on D_multi (Table A8)
* ``baseline`` -- a baseline world model, all of it

The model computes the terms of its loss (worldmodel/losses.py); the module weighs them, on the
stage's schedule, and sums them (A3, A8).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import lightning as L
import torch
from torch import Tensor

from envs.errors import CheckpointError, drop_retired
from envs.spec import EnvSpec, ObjectBatch
from worldmodel.base import WorldModel
from worldmodel.config import DAFTConfig
from worldmodel.daft import DAFTWorldModel

STAGE_GROUPS = {
    "1": ("template", "predictors"),
    "2.1": ("binding", "predictors", "pair"),  # pair: only with binding_interactions (every pair interacts)
    "2.2": ("predictors", "pair", "latents", "interaction"),
    "e2e": ("template", "predictors", "pair", "binding", "latents", "interaction"),
}
#: options retired (no measured gain; README of commit RETIRED_IN) → the value that meant off. A
#: checkpoint saved with one off loads; with one on it is refused, naming the key
RETIRED_DAFT = {"null_binding": False, "hard_reach": False}  # model.daft.*
RETIRED_BASELINE = {"relative_scale": 0.0}  # model.baseline_relative_scale
RETIRED_IN = "d87a75b"


class WorldModelModule(L.LightningModule):
    """Trains ``model`` for one stage: Adam with the paper's step decay (× 0.5 every ``decay_every`` epochs).

    ``gamma_*`` weigh the model's loss terms (:meth:`total`); ``sparse_warmup`` and ``max_steps`` set
    their schedule (:meth:`on_train_batch_start`).
    """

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
    ):
        super().__init__()
        self.model, self.stage, self.lr, self.decay_every = model, stage, lr, decay_every
        self.graph_lr = graph_lr or lr
        self.max_steps, self.sparse_warmup = max_steps, sparse_warmup
        self.gamma_sparse, self.gamma_kl = gamma_sparse, gamma_kl
        self.gamma_uniform, self.gamma_edge = gamma_uniform, gamma_edge
        # the weights in force at this step; without a schedule (max_steps 0) the two warm-up terms are off
        self.weights = {"sparse": gamma_sparse, "edge": 0.0, "kl_uniform": 0.0}
        if isinstance(model, DAFTWorldModel):
            model.set_stage(stage)
            groups = model.parameter_groups()
            dense = model.config.binding_interactions  # Step 2.1's pairs interact only with it
            names = [g for g in STAGE_GROUPS[stage] if g != "pair" or stage != "2.1" or dense]
            owned = {id(p) for g in names for p in groups[g]}
            for p in model.parameters():
                p.requires_grad_(id(p) in owned)
            # graphs forced on by an ablation stay fixed
            for g in (*model.template.groups().values(), model.patterns.G):
                if bool(g.fixed_on[g.exists].all()):
                    g.logits.requires_grad_(False)

    def on_train_batch_start(self, batch: ObjectBatch, batch_idx: int) -> None:
        self.schedule(self.global_step)

    def schedule(self, step: int) -> None:
        """The weights at ``step`` of ``max_steps`` (DAFT only): sparsity and the edge price off during
        the warm-up (predictors first learn to use every input), and the edge posterior's uniform-prior
        term annealed to 0 over the first 60 % of the stage."""
        if isinstance(self.model, DAFTWorldModel) and self.max_steps:
            frac = step / self.max_steps
            self.weights["sparse"] = self.gamma_sparse if frac >= self.sparse_warmup else 0.0
            self.weights["edge"] = self.gamma_edge if frac >= self.sparse_warmup else 0.0
            self.weights["kl_uniform"] = self.gamma_uniform * max(0.0, 1.0 - frac / 0.6)

    def total(self, terms: dict[str, Tensor]) -> Tensor:
        """The terms weighed and summed: A3, L^1 = L_pred^1 + γ_sparse^1 L_sparse^1 (Step 1); A4 alone
        (Step 2.1, the template graphs frozen); A8, L^3 = L_pred^3 + γ_KL^3 L_KL^3 + γ_sparse^3
        L_sparse^3 (Step 2.2, e2e). L_pred is ``pred`` + ``reward`` + ``agent``; beyond the paper the
        action reach's price (already priced by the model), γ_edge and γ_uniform. A term whose weight is
        0 is left out; the order of the sum is fixed, so runs repeat bit for bit."""
        w = self.weights
        parts = [terms["pred"], terms["reward"], terms["agent"]]
        if w["sparse"] and "sparse" in terms:
            parts.append(w["sparse"] * terms["sparse"])  # A2 / A7
        if self.gamma_kl and "kl" in terms:
            parts.append(self.gamma_kl * terms["kl"])  # A6
        if "reach" in terms:
            parts.append(terms["reach"])
        if w["edge"] and "edge" in terms:
            parts.append(w["edge"] * terms["edge"])
        if w["kl_uniform"] and "kl_uniform" in terms:
            parts.append(w["kl_uniform"] * terms["kl_uniform"])
        return sum(parts)

    def loss(self, batch: ObjectBatch) -> dict[str, Tensor]:
        """The model's loss terms on ``batch`` (unweighted) and their weighted sum, ``loss``."""
        terms = self.model.loss_terms(batch)
        terms["loss"] = self.total(terms)
        return terms

    def training_step(self, batch: ObjectBatch, batch_idx: int) -> Tensor:
        out = self.loss(batch)
        self.log_dict(
            {f"train/{k}": v for k, v in out.items() if v.ndim == 0}, prog_bar=False, batch_size=batch.attrs.shape[0]
        )
        self.log("loss", out["loss"], prog_bar=True, batch_size=batch.attrs.shape[0])
        if not torch.isfinite(out["loss"]):
            raise FloatingPointError(f"non-finite loss in stage {self.stage} at step {self.global_step}")
        return out["loss"]

    def validation_step(self, batch: ObjectBatch, batch_idx: int) -> None:
        out = self.loss(batch)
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
        blob["config"] = {"hidden": model.hidden_size, "relative": model.relative, "latent_size": model.latent_size}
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
    config = _without_retired(path, kind, blob.get("config", {}))
    if kind == "daft":
        config.setdefault("messages", "sum")  # saved before pair messages: A5's sum is what it learned
        config.setdefault("history_dropout", 0.0)
    try:
        if kind == "daft":
            model: WorldModel = DAFTWorldModel(file_spec, DAFTConfig(**config))
            model.set_stage(blob["stage"])
        else:
            from worldmodel.baselines import make_baseline

            model = make_baseline(kind, file_spec, **config)
    except TypeError as e:  # a setting this version does not know: saved by another version
        raise CheckpointError(f"{path} holds {kind} settings this version does not know: {e}") from e
    try:
        model.load_state_dict(blob["state"])
    except RuntimeError as e:
        raise CheckpointError(f"{path} does not fit this version of the {kind} model: {e}") from e
    return model, blob.get("meta", {})


def _without_retired(path: Path, kind: str, config: dict[str, Any]) -> dict[str, Any]:
    """A saved config less the retired options it carries, each of which must have been off."""
    retired, prefix = (RETIRED_DAFT, "model.daft.") if kind == "daft" else (RETIRED_BASELINE, "model.baseline_")
    return drop_retired(path, config, retired, prefix, RETIRED_IN)
