"""Dynamic interaction graph G_inter^t (DAFT-RL Step 2.2): a dNRI encoder.

Dynamic Neural Relational Inference (Graber & Schwing, CVPR 2020), written here from the paper's description.
Per step, object states are embedded as nodes, then every ordered pair (i, j), i ≠ j, as an edge through
NRI's node → edge → node → edge message passing. Two LSTMs run over time per edge:

* forward, over s^{1:t}: its state gives the learned prior p_φ(z^t | s^{1:t}, z^{1:t-1}) (the dependence on
  z^{1:t-1} is carried by the recurrent state, as in dNRI; samples are not fed back);
* backward, over s^{t:T}: with the forward state it gives the posterior q_φ(z^t | s^{1:T}).

Edges M^t ~ Bern(z^t) are drawn with Gumbel-softmax over edge types (type 0 = "no edge"), temperature τ = 0.5,
so the decoder's sum (A5) Σ_j G_inter(i,j)^t · (G_{C_j→C_i.s_l} ⊙ o_j^t) is differentiable in G_inter^t.
The KL term (A6) L_KL = Σ_{t=2..T} KL(q_φ(z^t | s^{1:T}) || p_φ(z^t | s^{1:t}, z^{1:t-1})) and the project's
two edge terms are computed by worldmodel/losses.py from the logits made here.

Convention: ``edges[b, t, i, j]`` is the influence of sender j on receiver i at step t.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from worldmodel.losses import edge_kl, edge_kl_uniform, edge_rate

LSTMState = tuple[Tensor, Tensor]  # (h, c), each [1, B * E, prior_hidden]

_NO_EDGE_LOGIT = -1e4  # fill for invalid pairs: "no edge" for certain, finite so log-softmax stays NaN-free


@dataclass
class InteractionOutput:
    """What :meth:`DynamicInteractionGraph.forward` returns; invalid pairs (diagonal, absent objects) are masked."""

    edges: Tensor  # [B, T, M, M] sampled G_inter(i, j)^t in [0, 1]; 0 on the diagonal and for absent objects
    posterior_logits: Tensor  # [B, T, M, M, K]; invalid pairs hold certain "no edge" logits
    prior_logits: Tensor  # [B, T, M, M, K]; same fill
    kl: Tensor  # scalar: A6 averaged over batch, valid edges and steps t ≥ 2
    edge_prob: Tensor  # [B, T, M, M] posterior probability of an edge (any type but 0)
    kl_uniform: Tensor  # scalar: KL(q || uniform over types), averaged over batch, valid edges and all steps
    edge_rate: Tensor  # scalar: posterior probability of an edge, averaged over batch, valid edges and steps


def _mlp(i: int, h: int, o: int) -> nn.Sequential:
    """Two-layer ELU MLP, as NRI's node and edge functions."""
    return nn.Sequential(nn.Linear(i, h), nn.ELU(), nn.Linear(h, o), nn.ELU())


def _head(i: int, h: int, o: int) -> nn.Sequential:
    """MLP with a linear output, for logits."""
    return nn.Sequential(nn.Linear(i, h), nn.ELU(), nn.Linear(h, o))


class DynamicInteractionGraph(nn.Module):
    """dNRI encoder of G_inter^t: learned forward-LSTM prior, forward+backward-LSTM posterior, per ordered pair.

    ``in_dim`` is the per-object feature size F, ``edge_types`` K ≥ 2 (type 0 means "no edge"), ``tau`` the
    Gumbel-softmax temperature, ``hidden`` the embedding width and ``prior_hidden`` the width of both LSTMs.
    """

    def __init__(self, in_dim: int, hidden: int = 64, edge_types: int = 2, tau: float = 0.5, prior_hidden: int = 64):
        super().__init__()
        if edge_types < 2:
            raise ValueError("need at least two edge types (no edge / edge)")
        self.in_dim, self.hidden, self.prior_hidden = in_dim, hidden, prior_hidden
        self.edge_types, self.tau = edge_types, tau
        self.node1 = _mlp(in_dim, hidden, hidden)
        self.edge1 = _mlp(2 * hidden, hidden, hidden)
        self.node2 = _mlp(hidden, hidden, hidden)
        self.edge2 = _mlp(3 * hidden, hidden, hidden)  # [h_i, h_j, e_ij]: skip connection keeps the pair's identity
        self.fwd = nn.LSTM(hidden, prior_hidden, batch_first=True)
        self.bwd = nn.LSTM(hidden, prior_hidden, batch_first=True)
        self.prior_head = _head(prior_hidden, hidden, edge_types)
        self.post_head = _head(2 * prior_hidden, hidden, edge_types)

    # ------------------------------------------------------------------ helpers
    @staticmethod
    def pairs(M: int, device: torch.device | None = None) -> tuple[Tensor, Tensor]:
        """Receiver and sender indices of the E = M(M-1) ordered pairs i ≠ j, row-major in (i, j)."""
        idx = torch.arange(M, device=device)
        recv, send = torch.meshgrid(idx, idx, indexing="ij")
        off = recv != send
        return recv[off], send[off]  # [E], [E]

    def embed(self, x: Tensor, present: Tensor) -> tuple[Tensor, Tensor]:
        """Edge embeddings per step ``[B, T, E, H]`` (no mixing over time) and which edges are valid ``[B, E]``."""
        B, T, M, _ = x.shape
        recv, send = self.pairs(M, x.device)
        valid = present[:, recv] & present[:, send]  # [B, E]
        h = self.node1(x)  # [B, T, M, H]
        e = self.edge1(torch.cat([h[:, :, recv], h[:, :, send]], -1))  # [B, T, E, H]
        # edge → node: mean of incoming messages from present senders only
        w = valid[:, None, :, None].to(e.dtype)  # [B, 1, E, 1]
        agg = e.new_zeros(B, T, M, self.hidden).index_add_(2, recv, e * w)  # [B, T, M, H]
        count = torch.zeros(B, M, device=x.device, dtype=e.dtype).index_add_(1, recv, valid.to(e.dtype))  # [B, M]
        h2 = self.node2(agg / count.clamp(min=1)[:, None, :, None])  # [B, T, M, H]
        e2 = self.edge2(torch.cat([h2[:, :, recv], h2[:, :, send], e], -1))  # [B, T, E, H]
        return e2, valid

    def _scatter(self, values: Tensor, valid: Tensor, M: int, fill: float | Tensor = 0.0) -> Tensor:
        """Per-edge ``values [B, T, E, ...]`` into a pair grid ``[B, T, M, M, ...]``; invalid pairs get ``fill``."""
        B, T, E = values.shape[:3]
        recv, send = self.pairs(M, values.device)
        grid = values.new_zeros(B, T, M, M, *values.shape[3:])
        grid = grid + torch.as_tensor(fill, dtype=values.dtype, device=values.device)
        mask = valid[:, None, :].expand(B, T, E).reshape(B, T, E, *([1] * (values.dim() - 3)))
        grid[:, :, recv, send] = torch.where(mask, values, grid[:, :, recv, send])
        return grid

    def _fill_logits(self, like: Tensor) -> Tensor:
        fill = torch.full((self.edge_types,), _NO_EDGE_LOGIT, dtype=like.dtype, device=like.device)
        fill[0] = 0.0
        return fill  # [K]

    # ------------------------------------------------------------------ training
    def forward(self, x: Tensor, present: Tensor, hard: bool = False) -> InteractionOutput:
        """Posterior samples of G_inter^t for a whole window, prior and posterior logits, and the A6 KL.

        ``x [B, T, M, F]`` object features per step, ``present [B, M]`` bool. In training mode edges are
        Gumbel-softmax samples (straight-through one-hot if ``hard``); in eval mode they are the posterior
        probabilities (one-hot argmax if ``hard``), so metrics are reproducible.
        """
        B, T, M, _ = x.shape
        present = present.bool()
        e, valid = self.embed(x, present)  # [B, T, E, H], [B, E]
        E = e.shape[2]
        seq = e.permute(0, 2, 1, 3).reshape(B * E, T, self.hidden)  # [B*E, T, H]
        h_f, _ = self.fwd(seq)  # [B*E, T, P]: state after s^{1:t}
        h_b, _ = self.bwd(seq.flip(1))
        h_b = h_b.flip(1)  # [B*E, T, P]: state after s^{t:T}
        prior = self.prior_head(h_f)  # [B*E, T, K]
        post = self.post_head(torch.cat([h_f, h_b], -1))  # [B*E, T, K]
        prior = prior.reshape(B, E, T, self.edge_types).transpose(1, 2)  # [B, T, E, K]
        post = post.reshape(B, E, T, self.edge_types).transpose(1, 2)  # [B, T, E, K]

        log_q, log_p = F.log_softmax(post, -1), F.log_softmax(prior, -1)  # [B, T, E, K]
        kl = edge_kl(log_q, log_p, valid)  # A6
        kl_uniform = edge_kl_uniform(log_q, valid)
        rate = edge_rate(log_q, valid)

        if self.training:
            sample = F.gumbel_softmax(post, tau=self.tau, hard=hard, dim=-1)  # [B, T, E, K]
        else:
            sample = log_q.exp()
            if hard:
                sample = F.one_hot(sample.argmax(-1), self.edge_types).to(sample.dtype)
        edges = self._scatter(1.0 - sample[..., 0], valid, M)  # [B, T, M, M]
        edge_prob = self._scatter(1.0 - log_q[..., 0].exp(), valid, M)  # [B, T, M, M]
        fill = self._fill_logits(post)
        return InteractionOutput(
            edges=edges,
            posterior_logits=self._scatter(post, valid, M, fill),  # [B, T, M, M, K]
            prior_logits=self._scatter(prior, valid, M, fill),  # [B, T, M, M, K]
            kl=kl,
            edge_prob=edge_prob,
            kl_uniform=kl_uniform,
            edge_rate=rate,
        )

    # ------------------------------------------------------------------ online
    def prior_logits(self, x: Tensor, present: Tensor, state: LSTMState | None = None) -> tuple[Tensor, LSTMState]:
        """Prior logits ``[B, T, M, M, K]`` for the given steps (forward LSTM only) and the state to continue from."""
        B, T, M, _ = x.shape
        e, valid = self.embed(x, present.bool())  # [B, T, E, H], [B, E]
        E = e.shape[2]
        h_f, state = self.fwd(e.permute(0, 2, 1, 3).reshape(B * E, T, self.hidden), state)  # [B*E, T, P]
        logits = self.prior_head(h_f).reshape(B, E, T, self.edge_types).transpose(1, 2)  # [B, T, E, K]
        return self._scatter(logits, valid, M, self._fill_logits(logits)), state

    def prior(self, x: Tensor, present: Tensor, state: Any = None) -> tuple[Tensor, Any]:
        """Edge probabilities p(edge | s^{1:t}) ``[B, T, M, M]`` for online use (imagination, adaptation).

        Call again with the next steps and the returned state to continue the sequence; the state is tied to
        this batch size and object count. Masked like :class:`InteractionOutput`'s ``edges``.
        """
        logits, state = self.prior_logits(x, present, state)
        prob = 1.0 - logits.softmax(-1)[..., 0]  # [B, T, M, M]
        return prob, state
