"""Every term of the world models' training losses, one function each (Appendix C.1.1).

The appendix's equations, by the number it prints:

* A1 L_pred^1, A4 L_pred^2, A5 L_pred^3 -- :func:`attribute_nll` per (step, object, attribute),
  averaged by :func:`prediction_nll`; A1's reward part is :func:`reward_nll`. The three differ only in
  what the predictors see (binding from A4 on, θ and interactions in A5), not in the term itself.
* A2 L_sparse^1 -- :func:`template_sparsity`; A7 L_sparse^3 -- :func:`pattern_sparsity`
* A6 L_KL^3 -- :func:`edge_kl`
* A3 L^1 and A8 L^3, the weighted sums -- ``worldmodel.training.WorldModelModule.total``

Terms of this project that are not in the paper: :func:`agent_nll` (the agent's own next state),
:func:`edge_kl_uniform` (a warm-up against a saturated edge posterior), :func:`edge_rate` (a price on
dynamic interaction edges) and :func:`reach_price` (a price on the action's reach).

The paper sums over t, i and l; these average, so a term's weight does not depend on the window or
the number of objects. Each function keeps the operations, and their order, of the code it replaced,
so a run trains bit for bit as before.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import torch
import torch.nn.functional as F
from torch import Tensor

from worldmodel.graphs import EdgeGroup


def _flush_tiny(grad: Tensor) -> Tensor:
    """Zero gradients below 1e-30. A saturated one-hot head (a colour copied with certainty) sends
    gradients of ~1e-40 down its predictor; as denormal floats they made the CPU's backward matmuls
    ~5× slower (a Step 2.1 batch: 1.4 s → 0.29 s here). Nothing that small moves a weight."""
    return grad.masked_fill(grad.abs() < 1e-30, 0.0)


# ------------------------------------------------------------------------ prediction (A1, A4, A5)
def attribute_nll(out: Tensor, attrs: Tensor, member: Tensor, categorical: Tensor, delta_std: Tensor) -> Tensor:
    """−log p_λs(o_i.s_l^{t+1} | …) up to a constant, per (step, object, attribute slot): the summand
    of A1, A4 and A5. ``[B, T-1, M, L]``

    Continuous attributes: squared error of the normalised delta s^{t+1} − s^t (a unit-variance
    Gaussian); one-hot ones: cross-entropy of the next category. ``out [B, T-1, M, D]`` the predictions,
    ``attrs [B, T, M, D]`` the real window, and per object ``member [B, M, L, D]`` (which dims form
    each slot), ``categorical [B, M, L]`` and ``delta_std [B, M, D]``.
    """
    if out.requires_grad:
        out.register_hook(_flush_tiny)
    member = member[:, None]  # [B, 1, M, L, D]
    cat = categorical[:, None]  # [B, 1, M, L]
    delta = (attrs[:, 1:] - attrs[:, :-1]) / delta_std[:, None]  # [B, T-1, M, D]
    sq = (((out - delta) ** 2).unsqueeze(-2) * member).sum(-1)  # [B, T-1, M, L]
    logits = out.unsqueeze(-2).masked_fill(member == 0, -1e9)  # [B, T-1, M, L, D]
    target = (attrs[:, 1:].unsqueeze(-2) * member).argmax(-1)  # [B, T-1, M, L]
    ce = F.cross_entropy(logits.flatten(0, -2), target.flatten(), reduction="none")
    return torch.where(cat, ce.view_as(sq), sq)


def prediction_nll(per_attribute: Tensor, slots: Tensor) -> Tensor:
    """The state part of L_pred (A1, A4, A5): :func:`attribute_nll` averaged over the ``slots``
    [B, T-1, M, L] that exist (present objects, attributes their class has)."""
    return per_attribute[slots].mean()


def reward_nll(reward: Tensor, target: Tensor, present: Tensor) -> Tensor:
    """A1's reward part, −log p_λr(r_i^t | …) up to a constant: the squared error of the normalised
    per-object reward ``[B, T-1, M]`` (a unit-variance Gaussian) over present objects."""
    return ((reward - target) ** 2)[present].mean()


def agent_nll(agent: Tensor, target: Tensor) -> Tensor:
    """Not in the paper: the squared error of the agent's normalised next-state delta ``[B, T-1, G]``.
    The paper's agent state is observed; imagination has to predict it too. A spec without an agent: 0."""
    if not target.shape[-1]:
        return agent.sum() * 0.0
    return ((agent - target) ** 2).mean()


# ------------------------------------------------------------------------------ sparsity (A2, A7)
def expected_edges(group: EdgeGroup) -> Tensor:
    """‖G‖₁ of one group of learned edges, relaxed: the sum of their probabilities (structural and
    non-existent entries excluded)."""
    return (torch.sigmoid(group.logits) * group.free).sum()


def template_sparsity(groups: Iterable[EdgeGroup]) -> Tensor:
    """A2, L_sparse^1: ‖G_{s→s_l}‖₁ + ‖G_{s→r}‖₁ + ‖G_{a→s_l}‖₁ + ‖G_{a→r}‖₁ summed over the class
    template graphs (Step 1; θ → s is learned in Step 2.2)."""
    return sum(expected_edges(g) for g in groups)


def pattern_sparsity(patterns: EdgeGroup, latents: EdgeGroup | None) -> Tensor:
    """A7, L_sparse^3: ‖G_{C_i→C_j.s_l}‖₁ over the interaction patterns, plus ‖C_i.G_{θ→s_l}‖₁
    (``latents``; None for a model without θ)."""
    return expected_edges(patterns) + (expected_edges(latents) if latents is not None else 0.0)


# -------------------------------------------------------------- dynamic interaction graph (A6, …)
def _valid_steps(valid: Tensor, T: int) -> Tensor:
    """``valid [B, E]`` (both objects present) repeated over the window's steps: ``[B, T, E]``."""
    return valid[:, None, :].expand(valid.shape[0], T, valid.shape[1])


def edge_kl(log_q: Tensor, log_p: Tensor, valid: Tensor) -> Tensor:
    """A6, L_KL^3 = Σ_{t=2..T} KL(q_φ(z^t | s^{1:T}) ‖ p_φ(z^t | s^{1:t}, z^{1:t-1})), the KL of the
    edge-type categoricals averaged over valid edges and steps t ≥ 2. ``log_q``, ``log_p``: the
    posterior's and the prior's log-probabilities ``[B, T, E, K]``; ``valid [B, E]``."""
    kl = (log_q.exp() * (log_q - log_p)).sum(-1)  # [B, T, E]
    mask = _valid_steps(valid, log_q.shape[1]).clone()
    mask[:, 0] = False  # A6 starts at t = 2
    return (kl * mask).sum() / mask.sum().clamp(min=1)


def edge_kl_uniform(log_q: Tensor, valid: Tensor) -> Tensor:
    """Not in A6: KL(q_φ ‖ uniform over edge types), as NRI's fixed prior, over valid edges and every
    step (``model.<stage>.gamma_uniform``). Early on, a decoder gains most from "all edges on"; the
    learned prior alone follows the posterior there, this keeps it from saturating."""
    unif = (log_q.exp() * (log_q + math.log(log_q.shape[-1]))).sum(-1)  # [B, T, E]
    w = _valid_steps(valid, log_q.shape[1])
    return (unif * w).sum() / w.sum().clamp(min=1)


def edge_rate(log_q: Tensor, valid: Tensor) -> Tensor:
    """Not in A7: the posterior probability of an edge of G_inter^t (any type but 0, "no edge"),
    averaged over valid edges and steps (``model.<stage>.gamma_edge``). Without a price the decoder
    takes every pair on, since it can tell contact from the neighbour's state itself."""
    w = _valid_steps(valid, log_q.shape[1])
    return ((1.0 - log_q[..., 0].exp()) * w).sum() / w.sum().clamp(min=1)


# -------------------------------------------------------------------------------- action reach
def reach_price(reach_sum: Tensor, steps: int, price: float) -> Tensor:
    """Not in the paper: ``price`` (``model.daft.reach_price``) times the mean share of objects within
    the action's reach over the window's ``steps``, from ``reach_sum`` (that share summed over them).
    Nothing else pulls a reach radius r_c in: a far object ignores the action anyway.

    Priced here, not weighed by the training module: the price is the model's setting, not a stage's,
    and price · Σ / T in this order keeps earlier runs' numerics."""
    return price * reach_sum / steps
