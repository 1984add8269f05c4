"""What the world model is measured by: graph recovery (nSHD), binding and edge accuracy, θ R², prediction error."""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np
import torch
from scipy.stats import rankdata

from envs.spec import ObjectBatch
from worldmodel.base import State, WorldModel
from worldmodel.daft import DAFTWorldModel
from worldmodel.graphs import nshd, true_patterns, true_template


def learned_graphs(model: DAFTWorldModel) -> dict[str, np.ndarray]:
    t = model.template
    out = {name: g.read() for name, g in t.groups().items()}
    if not model.K:  # ablation I: no latents, so no θ → s edges at all
        out["G_θs"] = np.zeros((*out["G_θs"].shape[:2], len(model.spec.latent_names)), bool)
    out["patterns"] = model.patterns.G.read()
    return out


def graph_scores(model: DAFTWorldModel, reward: bool = True) -> dict[str, tuple[float, int, int]]:
    """nSHD of each class's template graph (all five groups together) and, once Step 2.2 has learned
    them, of each interaction pattern. ``reward=False`` leaves out the reward edges G_sr, G_ar: a
    Step 1 that never sees a goal step (D.2.3, Spriteworld) cannot learn them."""
    spec, L = model.spec, model.L
    if model.config.single_class:  # one class for all: not comparable edge by edge
        return {}
    true_t, true_p = true_template(spec, L), true_patterns(spec, L)
    learned = learned_graphs(model)
    groups = model.template.groups(latents=model.uses_step2 and model.K > 0)  # θ → s is learned in Step 2.2
    scores = {}
    for c, oc in enumerate(spec.classes):
        wrong = total = 0
        for name, g in groups.items():
            if not reward and name in ("G_sr", "G_ar"):
                continue
            _, w, n = nshd(learned[name][c], true_t[name][c], g.free[c].cpu().numpy())
            wrong, total = wrong + w, total + n
        scores[f"template {oc.name}"] = (wrong / max(total, 1), wrong, total)
    if not model.uses_step2:  # interaction patterns are Step 2.2's to learn
        return scores
    free = model.patterns.G.free.cpu().numpy()
    for ct, target in enumerate(spec.classes):
        for cs, source in enumerate(spec.classes):
            scores[f"pattern {source.name}→{target.name}"] = nshd(
                learned["patterns"][ct, cs], true_p[ct, cs], free[ct, cs]
            )
    return scores


@torch.no_grad()
def one_step_error(model: WorldModel, batches: Iterable[ObjectBatch]) -> float:
    """Mean per-attribute one-step loss (normalised units) over held-out windows."""
    model.eval()
    vals = [float(model.loss_terms(b)["pred"]) for b in batches]
    return float(np.mean(vals)) if vals else float("nan")


@torch.no_grad()
def rollout_error(model: WorldModel, batches: Iterable[ObjectBatch]) -> dict[str, float]:
    """Open-loop error of imagining a whole window from its first state with the logged actions.

    What planning and imagination rely on: ``state`` is the mean absolute error of the continuous
    attributes at the window's last step, in units of each dim's spread (std) in the data;
    ``return`` the mean absolute error of the window's summed reward. θ comes from the window.
    """
    model.eval()
    state_err, return_err = [], []
    for b in batches:
        cls, present = b.cls.long(), b.present.bool()
        ctx = model.start_context(model.context_latents(b))
        H = b.attrs.shape[1] - 1
        attrs, rewards, _ = model.rollout(State.at(b, 0), b.actions[:, :H], ctx)
        cont = (model.tensors.continuous_dims * model.tensors.width)[cls].bool()  # [B, M, D]
        err = (attrs[:, -1] - b.attrs[:, -1]).abs() / model.norm.std[cls]
        state_err.append(float(err[cont & present[..., None]].mean()))
        r_real = (b.rewards[:, :H] * present[:, None]).sum((1, 2))
        return_err.append(float((rewards.sum((1, 2)) - r_real).abs().mean()))
    return {"state": float(np.mean(state_err)), "return": float(np.mean(return_err))}


@torch.no_grad()
def binding_accuracy(model: DAFTWorldModel, batches: Iterable[ObjectBatch]) -> float:
    """How often argmax α is the object the gripper touches, over steps where it touches exactly one
    (α as it reaches the predictors: times the reach gate, with ``action_reach``)."""
    model.eval()
    hits = total = 0
    for b in batches:
        cls, present = b.cls.long(), b.present.bool()
        x, u = model.inputs(b)
        touch = b.extras["contacts_gripper"].bool()  # [B, T, M]
        for t in range(x.shape[1]):
            one = touch[:, t].sum(-1) == 1
            if not one.any():
                continue
            rel = model.relative(x[:, t], cls, u[:, t])
            feats = model.features(x[:, t], cls)
            alpha, _, _ = model.binding_weights(x[:, t], cls, present, u[:, t], feats, rel)
            hits += int((alpha.argmax(-1) == touch[:, t].float().argmax(-1))[one].sum())
            total += int(one.sum())
    return hits / total if total else float("nan")


def _auc(score: np.ndarray, truth: np.ndarray) -> float:
    """Area under the ROC curve: how well ``score`` ranks the true cases above the others (0.5: chance)."""
    n1 = int(truth.sum())
    n0 = len(truth) - n1
    if not n1 or not n0:
        return float("nan")
    ranks = rankdata(score)  # ties share their mean rank
    return float((ranks[truth].sum() - n1 * (n1 + 1) / 2) / (n1 * n0))


@torch.no_grad()
def edge_scores(model: DAFTWorldModel, batches: Iterable[ObjectBatch]) -> dict[str, float]:
    """The posterior interaction graph against true object–object contacts, over all ordered pairs of
    present objects and steps: ``accuracy`` (p > 0.5), ``base_rate`` (the accuracy of always answering
    'no edge'), and ``auc`` (how well the edge probability ranks contact pairs above the rest)."""
    model.eval()
    probs, truths = [], []
    for b in batches:
        ctx = model.infer(b)
        if "edge_prob" not in ctx.extras:
            continue
        prob = ctx.extras["edge_prob"]  # [B, T, M, M]
        truth = b.extras["contacts_objects"].bool()
        present = b.present.bool()
        M = present.shape[1]
        pair = (present[:, :, None] & present[:, None, :] & ~torch.eye(M, dtype=torch.bool))[:, None]
        pair = pair.expand_as(truth)
        probs.append(prob[pair].numpy())
        truths.append(truth[pair].numpy())
    if not probs or not sum(len(t) for t in truths):
        return {"accuracy": float("nan"), "base_rate": float("nan"), "auc": float("nan")}
    return edge_summary(np.concatenate(probs), np.concatenate(truths))


def edge_summary(prob: np.ndarray, truth: np.ndarray) -> dict[str, float]:
    """Edge probabilities against the true edges (bool): ``accuracy`` at 0.5, ``base_rate`` (the
    accuracy of always answering 'no edge') and ``auc``."""
    return {
        "accuracy": float(((prob > 0.5) == truth).mean()),
        "base_rate": float((~truth).mean()),
        "auc": _auc(prob, truth),
    }


@torch.no_grad()
def latent_r2(model: DAFTWorldModel, batches: Iterable[ObjectBatch]) -> dict[str, float]:
    """R² of a linear probe (least squares, fitted and scored on halves) from learned θ to each true
    latent: over every object (``"mass"``), and per class (``"mass, box"``), where a latent may act on
    one class and not on another."""
    model.eval()
    thetas, trues, classes = [], [], []
    for b in batches:
        present = b.present.bool()
        th = model.infer_latents(b)  # [B, M, K]
        thetas.append(th[present].numpy())
        trues.append(b.extras["latents"][present].numpy())
        classes.append(b.cls[present].numpy())
    if not thetas:
        return {}
    X, Y, C = np.concatenate(thetas), np.concatenate(trues), np.concatenate(classes)
    out = _probe_r2(X, Y, model.spec.latent_names, "")
    for c, oc in enumerate(model.spec.classes):
        if (C == c).any() and (C != c).any():
            out.update(_probe_r2(X[C == c], Y[C == c], model.spec.latent_names, f", {oc.name}"))
    return out


def _probe_r2(X: np.ndarray, Y: np.ndarray, names: Sequence[str], suffix: str) -> dict[str, float]:
    """A linear probe from ``X`` to each column of ``Y``, fitted on the first half, R² on the second."""
    X = np.concatenate([X, np.ones((len(X), 1))], 1)
    n = len(X) // 2
    if n < 4:
        return {}
    coef, *_ = np.linalg.lstsq(X[:n], Y[:n], rcond=None)
    pred = X[n:] @ coef
    out = {}
    for k, name in enumerate(names):
        resid = ((Y[n:, k] - pred[:, k]) ** 2).sum()
        var = ((Y[n:, k] - Y[n:, k].mean()) ** 2).sum()
        out[name + suffix] = float(1 - resid / var) if var > 0 else float("nan")
    return out
