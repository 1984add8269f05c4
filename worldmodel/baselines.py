"""The object-level baseline world models of the paper's comparisons: GNN, self-attention and deep sets.

They share everything but how objects exchange information, so one :class:`InteractionWorldModel`
holds the pipeline -- node encoder on ``[x_i, class one-hot, u]``, a pluggable interaction block,
a node update, a GRU per object across time, and the output heads -- and each baseline only picks
its :class:`Interaction`. Unlike DAFT they see each object as one vector: no attribute factorisation,
no learned graphs, and no latents of their own -- though they may read another model's θ̂ per object
(``latent_size``, :meth:`InteractionWorldModel.read_latents_from`: Table A11's "DAFT's θ given to the
baselines"). They plug into :class:`~worldmodel.base.WorldModel`, which turns
``step`` into the shared loss, ``predict`` and ``rollout``.

Absent objects are zeroed before any interaction and masked out of every message and pool, so they
cannot influence present ones; their own outputs are left arbitrary (the base class masks them).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import replace
from typing import Literal

import torch
from einops import rearrange, repeat
from torch import Tensor, nn

from envs.spec import EnvSpec, ObjectBatch
from worldmodel.base import Context, StepOutput, WorldModel, relative_applies, relative_width


def mlp(n_in: int, hidden: int, n_out: int) -> nn.Sequential:
    """Two-layer MLP, the building block of every encoder, message function and head here."""
    return nn.Sequential(
        nn.Linear(n_in, hidden), nn.SiLU(), nn.Linear(hidden, hidden), nn.SiLU(), nn.Linear(hidden, n_out)
    )


class Interaction(nn.Module, ABC):
    """How objects exchange information: per-object encodings ``h [B, M, H]`` → messages ``[B, M, H]``.

    ``h`` is zero for absent objects; an interaction must also keep them out of what it aggregates.
    """

    @abstractmethod
    def forward(self, h: Tensor, present: Tensor) -> Tensor:
        """Messages for every object from the others."""


class MessagePassing(Interaction):
    """Fully connected graph: an edge MLP on ``[h_i, h_j]`` for every present ``j ≠ i``, summed over ``j``."""

    def __init__(self, hidden: int):
        super().__init__()
        self.edge = mlp(2 * hidden, hidden, hidden)

    def forward(self, h: Tensor, present: Tensor) -> Tensor:
        M = h.shape[1]
        receiver = repeat(h, "b i h -> b i j h", j=M)
        sender = repeat(h, "b j h -> b i j h", i=M)
        e = self.edge(torch.cat([receiver, sender], -1))  # [B, M, M, H]
        off_diagonal = ~torch.eye(M, dtype=torch.bool, device=h.device)  # [M, M]
        keep = off_diagonal & present[:, None, :]  # [B, M(i), M(j)]: only present senders, no self-loops
        return torch.where(keep[..., None], e, 0.0).sum(2)  # [B, M, H]


class SelfAttention(Interaction):
    """Multi-head self-attention over objects (Zadaianchuk et al.'s baseline), absent ones as padded keys."""

    def __init__(self, hidden: int, heads: int = 4):
        super().__init__()
        if hidden % heads:
            raise ValueError(f"hidden={hidden} must be divisible by heads={heads}")
        self.norm = nn.LayerNorm(hidden)
        self.attention = nn.MultiheadAttention(hidden, heads, batch_first=True)

    def forward(self, h: Tensor, present: Tensor) -> Tensor:
        # a row with no present object would attend to nothing (NaN); its outputs are masked anyway
        padding = ~present & present.any(1, keepdim=True)  # [B, M]
        q = self.norm(h)
        out, _ = self.attention(q, q, q, key_padding_mask=padding, need_weights=False)
        return out  # [B, M, H]


class DeepSet(Interaction):
    """Permutation-invariant pool of per-object features over present objects, handed to every object."""

    def __init__(self, hidden: int, pool: Literal["mean", "sum"] = "mean"):
        super().__init__()
        if pool not in ("mean", "sum"):
            raise ValueError(f"unknown pool {pool!r}; choose 'mean' or 'sum'")
        self.phi = mlp(hidden, hidden, hidden)
        self.pool = pool

    def forward(self, h: Tensor, present: Tensor) -> Tensor:
        pooled = masked_pool(self.phi(h), present, self.pool)  # [B, H]
        return repeat(pooled, "b h -> b m h", m=h.shape[1])


def masked_pool(h: Tensor, present: Tensor, pool: Literal["mean", "sum"] = "mean") -> Tensor:
    """Sum or mean of ``h [B, M, H]`` over present objects → ``[B, H]`` (zero when none is present)."""
    total = torch.where(present[..., None], h, 0.0).sum(1)
    if pool == "sum":
        return total
    return total / present.sum(1, keepdim=True).clamp(min=1)


class InteractionWorldModel(WorldModel):
    """An object-level recurrent world model whose only free choice is its :class:`Interaction`.

    Per step: ``e_i = enc([x_i, onehot(c_i), u])``, ``z_i = upd([e_i, interaction(e)_i])``,
    ``g_i = GRU(z_i, g_i)`` (``ctx.hidden [B, M, recurrent]``, zero at the start), then per-object
    heads read ``g_i`` and the agent head reads the masked mean of ``g`` with ``u``.

    With ``latent_size`` K > 0, ``θ_i`` (``ctx.latents [B, M, K]``) joins the encoder's input: θ̂ that
    another model (DAFT) reads off the same real steps, attached by :meth:`read_latents_from`.
    """

    def __init__(
        self,
        spec: EnvSpec,
        interaction: Interaction,
        hidden: int = 128,
        recurrent: int = 128,
        relative: bool = False,
        latent_size: int = 0,
    ):
        super().__init__(spec)
        C, D, U, G = spec.n_classes, spec.D, spec.action_size + spec.agent_size, spec.agent_size
        relative = relative and relative_applies(spec)  # nothing to relate without an agent or points
        self.hidden_size, self.recurrent_size, self.relative = hidden, recurrent, relative
        self.latent_size = latent_size
        self._latent_source: list[WorldModel] = []  # a plain list: the source is no submodule, nor saved
        P = relative_width(spec) if relative else 0  # relative_action: the agent seen from i
        self.encoder = mlp(D + C + U + P + latent_size, hidden, hidden)
        self.interaction = interaction
        self.update = mlp(2 * hidden, hidden, hidden)
        self.gru = nn.GRUCell(hidden, recurrent)
        self.out_head = mlp(recurrent, hidden, D)
        self.reward_head = mlp(D + C, hidden, 1)
        self.agent_head = mlp(recurrent + U, hidden, G)

    def step(self, x: Tensor, cls: Tensor, present: Tensor, u: Tensor, ctx: Context) -> StepOutput:
        B, M, _ = x.shape
        obj = present[..., None]  # [B, M, 1]
        onehot = nn.functional.one_hot(cls.clamp(0, self.spec.n_classes - 1), self.spec.n_classes).to(x.dtype)
        parts = [x, onehot, repeat(u, "b a -> b m a", m=M)]
        if self.relative:
            parts.append(self.relative_agent(x, cls, u))
        if self.latent_size:
            if ctx.latents is None:
                raise ValueError(f"{type(self).__name__} reads θ̂ ({self.latent_size} per object), and got none")
            parts.append(ctx.latents.to(x.dtype))
        inp = torch.cat(parts, -1)  # [B, M, D + C + A + G (+ P) (+ K)]
        e = torch.where(obj, self.encoder(inp), 0.0)  # [B, M, H]; absent rows zero, even if x there is not finite
        z = self.update(torch.cat([e, self.interaction(e, present)], -1))  # [B, M, H]
        g = ctx.hidden if ctx.hidden is not None else x.new_zeros(B, M, self.recurrent_size)
        g = self.gru(rearrange(z, "b m h -> (b m) h"), rearrange(g, "b m r -> (b m) r"))  # one GRU per object
        g = rearrange(g, "(b m) r -> b m r", b=B)
        g = torch.where(obj, g, 0.0)  # [B, M, R]; absent objects carry no state
        agent = self.agent_head(torch.cat([masked_pool(g, present), u], -1))  # [B, G]
        return StepOutput(out=self.out_head(g), agent=agent, ctx=replace(ctx, hidden=g))  # out [B, M, D]

    def read_latents_from(self, source: WorldModel) -> None:
        """Take θ̂ from ``source``'s :meth:`~WorldModel.context_latents` (frozen, never trained here): in
        training windows, in adaptation contexts, in the metrics, wherever this model infers."""
        if not self.latent_size:
            raise ValueError(f"{type(self).__name__} was built without latents (latent_size 0)")
        if not self.spec.compatible(source.spec):
            raise ValueError(f"θ̂'s source was trained for spec {source.spec.name!r}, this model for {self.spec.name!r}")
        self._latent_source[:] = [source.eval().requires_grad_(False)]

    def context_latents(self, batch: ObjectBatch) -> Tensor | None:
        if not self.latent_size:
            return None
        if not self._latent_source:
            raise ValueError(f"{type(self).__name__} reads θ̂, and no model to read it from is attached")
        source = self._latent_source[0]
        with torch.no_grad():
            theta = source.to(batch.attrs.device).context_latents(batch)
        if theta is None or theta.shape[-1] != self.latent_size:
            raise ValueError(
                f"θ̂'s source gives {None if theta is None else theta.shape[-1]} latents per object, "
                f"this model reads {self.latent_size}"
            )
        return theta

    def infer(self, batch: ObjectBatch) -> Context:
        return Context(latents=self.context_latents(batch))

    def reward(self, x_next: Tensor, cls: Tensor, present: Tensor) -> Tensor:
        onehot = nn.functional.one_hot(cls.clamp(0, self.spec.n_classes - 1), self.spec.n_classes).to(x_next.dtype)
        r = self.reward_head(torch.cat([x_next, onehot], -1)).squeeze(-1)  # [B, M]
        return torch.where(present, r, 0.0)


class GNNWorldModel(InteractionWorldModel):
    """Fully connected message-passing GNN over objects."""

    def __init__(
        self, spec: EnvSpec, hidden: int = 128, recurrent: int = 128, relative: bool = False, latent_size: int = 0
    ):
        super().__init__(spec, MessagePassing(hidden), hidden, recurrent, relative, latent_size)


class SelfAttentionWorldModel(InteractionWorldModel):
    """Objects exchange information by multi-head self-attention."""

    def __init__(
        self,
        spec: EnvSpec,
        hidden: int = 128,
        recurrent: int = 128,
        heads: int = 4,
        relative: bool = False,
        latent_size: int = 0,
    ):
        super().__init__(spec, SelfAttention(hidden, heads), hidden, recurrent, relative, latent_size)


class DeepSetsWorldModel(InteractionWorldModel):
    """Each object sees only itself and a permutation-invariant pool of all present objects."""

    def __init__(
        self,
        spec: EnvSpec,
        hidden: int = 128,
        recurrent: int = 128,
        pool: Literal["mean", "sum"] = "mean",
        relative: bool = False,
        latent_size: int = 0,
    ):
        super().__init__(spec, DeepSet(hidden, pool), hidden, recurrent, relative, latent_size)


BASELINES: dict[str, type[InteractionWorldModel]] = {
    "gnn": GNNWorldModel,
    "self_attention": SelfAttentionWorldModel,
    "deep_sets": DeepSetsWorldModel,
}


def make_baseline(
    name: str, spec: EnvSpec, hidden: int = 128, relative: bool = False, latent_size: int = 0
) -> InteractionWorldModel:
    """The baseline called ``name`` (a key of :data:`BASELINES`), so configs can pick one by name;
    ``relative``: the agent's position seen from each object joins its input (``model.relative_action``),
    measured in the agent's position spread; ``latent_size``: so does θ̂ of that many latents per object
    (``model.baseline_latents``)."""
    if name not in BASELINES:
        raise ValueError(f"unknown baseline world model {name!r}; choose one of {sorted(BASELINES)}")
    return BASELINES[name](spec, hidden=hidden, relative=relative, latent_size=latent_size)
