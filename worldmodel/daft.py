"""The DAFT-MDP world model: factored per-(class, attribute) predictors over masked inputs.

For object ``i`` of class ``c`` and its attribute slot ``l``, the predictor p_λs(c, l) sees (A5):

* its own attributes masked by ``G_ss[c, l]``                          -- the class template graph
* the action input ``G_as[c, l] · α_i · f_v(a, agent)``                 -- action binding (A4)
* its latent ``G_θs[c, l] ⊙ θ_i``                                      -- latent parameters
* ``Σ_j G_inter(i, j) · (G[c, c_j, l] ⊙ o_j)``, one sum per source class -- interactions

In Step 2.2 each object's GRU state is cleared at random training steps (``history_dropout``), so the
effects of θ and of neighbours have to come through θ and the edges rather than the object's past.
With ``messages: pair`` (the default; docs/deviations.md) an edge j → i instead carries
``f_{c,l}(own input of i, G[c, c_j, l] ⊙ o_j, p_j − p_i)``, a learned function of the pair as in NRI's
decoder, added to the slot's prediction after the GRU: an effect that depends on where j is from i
(a contact) becomes expressible, and it cannot be carried by the object's own history instead.

Every predictor is an MLP (64) → GRU (128) → MLP (64) (D.2.3). Their weights are stacked over
(class, slot); objects are grouped by class and each group runs all its slots' predictors in one
batched matmul. The only Python loop is over classes: none over objects or attributes.

Ablations (Fig. A3) are switches of this one model: ``latents`` (I), ``factored_template`` (II),
``dynamic_interactions`` (III), ``factored_interactions`` (IV), ``single_class`` (V),
``action_binding`` (VI), ``hard_binding`` (VII).
"""

from __future__ import annotations

import math
from dataclasses import replace

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from envs.spec import EnvSpec, ObjectBatch
from worldmodel import losses
from worldmodel.base import Context, StepOutput, WorldModel, position_columns, relative_applies, relative_width
from worldmodel.config import DAFTConfig
from worldmodel.graphs import ClassTemplateGraphs, InteractionPatterns

REACH_START = 3.0  # the action reach's starting radius, in agent position spreads: all in reach
REACH_WIDTH = 0.2  # the reach gate's width, as a fraction of its radius


class GroupedLinear(nn.Module):
    """Independent linear maps, one per (class, slot): ``x [N, L, in]`` of objects with classes ``cls [N]``.

    Each object is multiplied only by its own class's ``L`` maps: objects are grouped by class and
    each group goes through one batched matmul over its slots (a loop over classes, not objects).
    """

    def __init__(self, C: int, L: int, d_in: int, d_out: int):
        super().__init__()
        bound = 1 / math.sqrt(d_in)
        self.weight = nn.Parameter(torch.empty(C, L, d_in, d_out).uniform_(-bound, bound))
        self.bias = nn.Parameter(torch.empty(C, L, d_out).uniform_(-bound, bound))

    def forward(self, x: Tensor, groups: list[tuple[int, Tensor]]) -> Tensor:
        if len(groups) == 1 and groups[0][1].numel() == x.shape[0]:  # one class: no gather, no scatter
            c = groups[0][0]
            return torch.baddbmm(self.bias[c][:, None], x.transpose(0, 1), self.weight[c]).transpose(0, 1)
        out = x.new_empty(x.shape[1], x.shape[0], self.weight.shape[-1])  # [L, N, out]
        for c, rows in groups:
            xc = x.index_select(0, rows).transpose(0, 1)  # [L, n_c, in]
            out.index_copy_(1, rows, torch.baddbmm(self.bias[c][:, None], xc, self.weight[c]))  # rows only
        return out.transpose(0, 1)


class GroupedGRUCell(nn.Module):
    """One GRU cell per (class, slot), stepped together."""

    def __init__(self, C: int, L: int, d_in: int, hidden: int):
        super().__init__()
        self.ih = GroupedLinear(C, L, d_in, 3 * hidden)
        self.hh = GroupedLinear(C, L, hidden, 3 * hidden)

    def forward(self, x: Tensor, h: Tensor, groups: list[tuple[int, Tensor]]) -> Tensor:
        ri, zi, ni = self.ih(x, groups).chunk(3, -1)
        rh, zh, nh = self.hh(h, groups).chunk(3, -1)
        r, z = torch.sigmoid(ri + rh), torch.sigmoid(zi + zh)
        n = torch.tanh(ni + r * nh)
        return (1 - z) * n + z * h


class PairEffects(nn.Module):
    """The effect of sender j on receiver i's slot l, one MLP per (receiver class, slot):
    ``z [N, L, S, in]`` (N receivers, S senders) → ``[N, L, S, out]``. The last layer starts at zero,
    so switching interactions on (Step 2.1's dense messages, Step 2.2) starts from the prediction as it was."""

    def __init__(self, C: int, L: int, d_in: int, hidden: int, d_out: int):
        super().__init__()
        self.l1 = GroupedLinear(C, L, d_in, hidden)
        self.l2 = GroupedLinear(C, L, hidden, hidden)
        self.l3 = GroupedLinear(C, L, hidden, d_out)
        with torch.no_grad():
            self.l3.weight.zero_()
            self.l3.bias.zero_()

    def forward(self, z: Tensor, groups: list[tuple[int, Tensor]]) -> Tensor:
        N, L, S, _ = z.shape
        # each (receiver, sender) pair is a row of its receiver's class
        rows = [(c, (r[:, None] * S + torch.arange(S, device=z.device)).flatten()) for c, r in groups]
        flat = z.transpose(1, 2).reshape(N * S, L, -1)  # [N·S, L, in]
        h = torch.relu(self.l2(torch.relu(self.l1(flat, rows)), rows))
        return self.l3(h, rows).reshape(N, S, L, -1).transpose(1, 2)  # [N, L, S, out]


class ActionBinding(nn.Module):
    """Soft attention α_i^t over objects (Step 2.1, A4): key f_k(o_i), query f_q(a, agent), value f_v(a, agent).

    The value network is a zero-initialised residual on the raw action input, so Step 2.1 starts from
    exactly what the Step-1 predictors were trained on (the lone object always bound, fed ``u``).
    """

    def __init__(self, d_obj: int, d_u: int, hidden: int, hard: bool = False):
        super().__init__()
        self.f_k = nn.Sequential(nn.Linear(d_obj, hidden), nn.ReLU(), nn.Linear(hidden, hidden))
        self.f_q = nn.Sequential(nn.Linear(d_u, hidden), nn.ReLU(), nn.Linear(hidden, hidden))
        self.f_v = nn.Sequential(nn.Linear(d_u, hidden), nn.ReLU(), nn.Linear(hidden, d_u))
        nn.init.zeros_(self.f_v[-1].weight)
        nn.init.zeros_(self.f_v[-1].bias)
        self.hard = hard
        self.scale = 1 / math.sqrt(hidden)

    def forward(self, obj: Tensor, present: Tensor, u: Tensor) -> tuple[Tensor, Tensor]:
        """obj [B, M, d_obj], present [B, M], u [B, d_u] → α [B, M], value [B, d_u]."""
        q = self.f_q(u)
        scores = torch.einsum("bmh,bh->bm", self.f_k(obj), q) * self.scale
        scores = scores.masked_fill(~present, float("-inf"))
        # no object present (an encoder that saw none): nothing to bind, rather than softmax's NaN
        alpha = torch.where(present.any(-1, keepdim=True), scores.softmax(-1), torch.zeros_like(scores))
        if self.hard:
            hot = F.one_hot(alpha.argmax(-1), alpha.shape[-1]).to(alpha.dtype)
            alpha = hot + alpha - alpha.detach()
        return alpha[:, : obj.shape[1]], u + self.f_v(u)


class LatentEncoder(nn.Module):
    """θ_i from object i's own trajectory (amortised): a pooled MLP over (state, change, action input)."""

    def __init__(self, d_obj: int, d_u: int, hidden: int, n_latents: int, pool: str = "mean"):
        super().__init__()
        if pool not in ("mean", "attention"):
            raise ValueError(f"latent_pool: 'mean' or 'attention', got {pool!r}")
        self.net = nn.Sequential(nn.Linear(2 * d_obj + d_u, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU())
        self.head = nn.Linear(hidden, n_latents)
        self.score = nn.Linear(hidden, 1) if pool == "attention" else None

    def forward(self, x: Tensor, u: Tensor, present: Tensor) -> Tensor:
        """x [B, T, M, d_obj] (T ≥ 2), u [B, T, d_u] → θ [B, M, K]."""
        dx = x[:, 1:] - x[:, :-1]
        uu = u[:, :-1, None].expand(-1, -1, x.shape[2], -1)
        h = self.net(torch.cat([x[:, :-1], dx, uu], -1))  # [B, T-1, M, hidden]
        if self.score is None:
            h = h.mean(1)
        else:  # each object weighs its own steps
            h = (torch.softmax(self.score(h), 1) * h).sum(1)
        return self.head(h) * present[..., None]  # [B, M, K]


class DAFTWorldModel(WorldModel):
    """The attribute-factored world model; ``stage`` decides which parts are active.

    stage ``"1"``: class template graphs and predictors, no binding (the lone object is bound), no θ,
    no interactions (A1–A3); ``"2.1"``: + action binding (A4); ``"2.2"`` and ``"e2e"``: + θ, interaction
    patterns and the dynamic interaction graph (A5–A8).
    """

    STAGES = ("1", "2.1", "2.2", "e2e")

    def __init__(self, spec: EnvSpec, config: DAFTConfig | None = None):
        super().__init__(spec)
        cfg = config or DAFTConfig()
        if not relative_applies(spec):  # no agent, no action points: nothing to relate, nothing in reach
            cfg = replace(cfg, relative_action=False, action_reach=False)
        self.config = cfg
        self.set_relative_scale(cfg.relative_scale)
        t = self.tensors
        C, L, D = t.n_classes, t.n_slots, t.D
        self.Cp = 1 if cfg.single_class else C  # classes as the predictors see them
        valid = t.valid.any(0, keepdim=True) if cfg.single_class else t.valid  # [Cp, L]
        self.K = len(spec.latent_names) if cfg.latents else 0
        self.d_u = spec.action_size + spec.agent_size
        # what reaches a bound object: u, and with relative_action where the agent is from the object
        self.d_act = self.d_u + (relative_width(spec) if cfg.relative_action else 0)
        self.template = ClassTemplateGraphs(valid, max(self.K, 1))
        self.patterns = InteractionPatterns(valid)
        if not cfg.factored_template:
            for g in self.template.groups().values():
                g.force_on()
        if not cfg.factored_interactions:
            self.patterns.G.force_on()
        # a slot's dims: the union over classes when one class stands for all (ablation V)
        member = t.member.amax(0, keepdim=True) if cfg.single_class else t.member  # [Cp, L, D]
        self.register_buffer("slot_member", member, persistent=False)
        # where each dim's prediction sits in its slot's output vector
        pos = (member.cumsum(-1) - 1).clamp(min=0) * member  # [Cp, L, D]
        self.register_buffer("dim_pos", pos.sum(1).long(), persistent=False)  # [Cp, D]
        self.register_buffer("dim_slot", member.argmax(1), persistent=False)  # [Cp, D]
        self.O = int(member.sum(-1).max())
        self.L = L
        if cfg.messages not in ("pair", "sum"):
            raise ValueError(f"messages: 'pair' or 'sum', got {cfg.messages!r}")
        Cp = self.Cp
        d_in = D + self.d_act + max(self.K, 1) + (Cp * D if cfg.messages == "sum" else 0)
        self.inp = GroupedLinear(Cp, L, d_in, cfg.mlp)
        if cfg.messages == "pair":  # receiver's own input, sender's masked state, its class, where it is
            try:
                self.register_buffer("pair_cols", position_columns(spec, agent=False), persistent=False)
            except ValueError:  # no common position attribute: the pair is read from the states alone
                self.pair_cols = None
            P = 0 if self.pair_cols is None else self.pair_cols.shape[1]
            self.pair = PairEffects(Cp, L, 2 * D + Cp + P, cfg.mlp, self.O)
        # θ and the interaction messages are zero in Step 1, so their input weights would stay at
        # their random start until Step 2.2 and then inject noise: the θ → s edges and the edges of
        # contact steps (large, unusual neighbour states) got pruned for harming the prediction.
        # Starting them at zero makes a new input harmless until it helps.
        with torch.no_grad():
            self.inp.weight[:, :, D + self.d_act :] = 0.0
        self.gru = GroupedGRUCell(Cp, L, cfg.mlp, cfg.gru)
        self.out1 = GroupedLinear(Cp, L, cfg.gru, cfg.mlp)
        self.out2 = GroupedLinear(Cp, L, cfg.mlp, self.O)
        self.reward1 = GroupedLinear(Cp, 1, D, cfg.mlp)
        self.reward2 = GroupedLinear(Cp, 1, cfg.mlp, cfg.mlp)
        self.reward3 = GroupedLinear(Cp, 1, cfg.mlp, 1)
        self.agent_net = nn.Sequential(
            nn.Linear(self.d_u + D, cfg.mlp),
            nn.ReLU(),
            nn.Linear(cfg.mlp, cfg.mlp),
            nn.ReLU(),
            nn.Linear(cfg.mlp, spec.agent_size),
        )
        d_obj = D + C
        # with relative_action the binding's keys see where the agent is from each object, so "the
        # object being touched" is one comparison rather than a bilinear form in absolute positions
        self.binding = ActionBinding(d_obj + self.d_act - self.d_u, self.d_u, cfg.binding_hidden, cfg.hard_binding)
        # action reach: the action reaches object i only within a learned distance r_c of the agent
        # (log r_c per class, in units of the agent's position spread; trained with the class
        # template graphs, at their rate, and priced by ``reach_price``: losses.reach_price), starting
        # with all in reach
        self.reach_logits = nn.Parameter(torch.full((self.Cp,), math.log(REACH_START))) if cfg.action_reach else None
        self.latent_encoder = LatentEncoder(d_obj, self.d_u, cfg.latent_hidden, max(self.K, 1), cfg.latent_pool)
        from worldmodel.interaction import DynamicInteractionGraph

        self.interaction = DynamicInteractionGraph(d_obj, hidden=cfg.interaction_hidden, tau=cfg.edge_tau)
        self.stage = "1"

    # ----------------------------------------------------------------- stages
    def set_stage(self, stage: str) -> None:
        if stage not in self.STAGES:
            raise ValueError(f"unknown stage {stage!r}; stages are {self.STAGES}")
        self.stage = stage

    @property
    def uses_binding(self) -> bool:
        return self.stage != "1" and self.config.action_binding

    @property
    def uses_step2(self) -> bool:
        return self.stage in ("2.2", "e2e")

    def pclass(self, cls: Tensor) -> Tensor:
        return torch.zeros_like(cls) if self.config.single_class else cls

    def features(self, x: Tensor, cls: Tensor) -> Tensor:
        """Object features for binding, θ and interactions: normalised attributes and class one-hot."""
        onehot = F.one_hot(cls, self.tensors.n_classes).to(x.dtype)
        return torch.cat([x, onehot.expand(*x.shape[:-1], -1)], -1)

    def relative(self, x: Tensor, cls: Tensor, u: Tensor) -> Tensor | None:
        """Where the agent is from each object ``[B, M, P]`` with ``relative_action``; None without."""
        return self.relative_agent(x, cls, u) if self.config.relative_action else None

    def reach(self, x: Tensor, cls: Tensor, u: Tensor, rel: Tensor | None = None) -> Tensor:
        """``[B, M]``: whether the agent is within its class's reach r_c of each object, a sigmoid of
        r_c − distance of width r_c / 5. Distances are in units of the agent's RMS position spread, so
        one starting radius suits any table. ``rel``: ``relative_agent``'s answer, when already at hand.
        """
        rel = self.relative_agent(x, cls, u) if rel is None else rel
        d = (rel * self.relative_unit(rel.shape[-1])).norm(dim=-1) / self._reach_unit()
        r = self.reach_logits.exp()[self.pclass(cls)]
        return torch.sigmoid((r - d) / (REACH_WIDTH * r))

    def reach_radii(self) -> dict[str, float]:
        """The learned action reach r_c per class, in env units (empty without ``action_reach``)."""
        if self.reach_logits is None:
            return {}
        unit = float(self._reach_unit())
        names = ["all"] if self.config.single_class else [c.name for c in self.spec.classes]
        return {n: float(r) * unit for n, r in zip(names, self.reach_logits.detach().exp().cpu())}

    def _reach_unit(self) -> Tensor:
        """The reach radii's unit: the RMS spread of the agent's position."""
        return self.norm.agent_std[: self.position_cols.shape[1]].pow(2).mean().sqrt()

    def binding_weights(
        self, x: Tensor, cls: Tensor, present: Tensor, u: Tensor, feats: Tensor, rel: Tensor | None
    ) -> tuple[Tensor, Tensor, Tensor | None]:
        """How much of the action reaches each object: α ``[B, M]`` (times the reach gate, with
        ``action_reach``), the action's value ``[B, A + G]``, and the gate itself (or None)."""
        if self.uses_binding:
            alpha, value = self.bind(feats, rel, present, u)
        else:  # Step 1 (the lone object), or ablation VI (the action reaches every object)
            alpha, value = present.to(x.dtype), u
        if self.reach_logits is None:
            return alpha, value, None
        g = self.reach(x, cls, u, rel) * present  # rel, computed once, when relative_action is on
        return alpha * g, value, g

    def bind(self, feats: Tensor, rel: Tensor | None, present: Tensor, u: Tensor) -> tuple[Tensor, Tensor]:
        """Action binding α and value (A4); the keys read each object's features and, with
        ``relative_action``, where the agent is from it."""
        return self.binding(feats if rel is None else torch.cat([feats, rel], -1), present, u)

    # ---------------------------------------------------------------- context
    def infer(self, batch: ObjectBatch) -> Context:
        """θ from the first half of the window (so it cannot simply encode what it predicts), and, in
        Step 2.2, the dynamic interaction graph's posterior over the whole window (A5–A6)."""
        ctx = Context(extras={"t": 0})
        if not self.uses_step2:
            return ctx
        present = batch.present.bool()
        x, u, feats = self._window(batch)
        if self.K:
            half = max(2, x.shape[1] // 2)
            ctx.latents = self.latent_encoder(feats[:, :half], u[:, :half], present)
        if self.config.dynamic_interactions and x.shape[2] > 1:
            inter = self.interaction(feats, present)
            ctx.extras["edges"] = inter.edges  # [B, T, M, M]
            ctx.extras["kl"] = inter.kl
            ctx.extras["kl_uniform"] = inter.kl_uniform
            ctx.extras["edge_prob"] = inter.edge_prob
            ctx.extras["edge_rate"] = inter.edge_rate
        return ctx

    def rollout(self, state, actions: Tensor, ctx: Context) -> tuple[Tensor, Tensor, Tensor]:
        """Imagine from ``state`` on: θ from ``ctx``; interactions from the learned prior, stepped online
        (the posterior edges of a context window describe that window, not the future)."""
        fresh = self.start_context(ctx.latents)
        fresh.hidden = ctx.hidden
        return super().rollout(state, actions, fresh)

    def context_latents(self, batch: ObjectBatch) -> Tensor | None:
        return self.infer_latents(batch) if self.uses_step2 and self.K else None

    def start_context(self, latents: Tensor | None) -> Context:
        return Context(latents=latents, extras={"t": 0})

    def infer_latents(self, batch: ObjectBatch) -> Tensor:
        """θ [B, M, K] from a whole context of real steps (adaptation, probes)."""
        _, u, feats = self._window(batch)
        return self.latent_encoder(feats, u, batch.present.bool())

    def _window(self, batch: ObjectBatch) -> tuple[Tensor, Tensor, Tensor]:
        """x [B, T, M, D], u [B, T, A + G] and object features [B, T, M, D + C] of a window."""
        x, u = self.inputs(batch)
        cls = batch.cls.long()[:, None].expand(-1, x.shape[1], -1)
        return x, u, self.features(x, cls)

    def regularizers(self, ctx: Context) -> dict[str, Tensor]:
        """This stage's terms beyond prediction, unweighted (the training module weighs them):
        ``sparse`` (A2 in Step 1 and 2.1, A7 from Step 2.2 on), ``kl`` (A6), and the project's
        ``reach`` (priced), ``edge`` and ``kl_uniform``; only those that apply to this stage."""
        terms: dict[str, Tensor] = {}
        if self.uses_step2:
            terms["sparse"] = losses.pattern_sparsity(self.patterns.G, self.template.G_θs if self.K else None)
        else:
            terms["sparse"] = losses.template_sparsity(self.template.groups(latents=False).values())
        if "kl" in ctx.extras:
            terms["kl"] = ctx.extras["kl"]
        if self.reach_logits is not None and self.reach_logits.requires_grad and "reach_sum" in ctx.extras:
            terms["reach"] = losses.reach_price(ctx.extras["reach_sum"], ctx.extras["t"], self.config.reach_price)
        if "edge_rate" in ctx.extras:
            terms["edge"] = ctx.extras["edge_rate"]
        if "kl_uniform" in ctx.extras:
            terms["kl_uniform"] = ctx.extras["kl_uniform"]
        return terms

    # ------------------------------------------------------------------- step
    def step(self, x: Tensor, cls: Tensor, present: Tensor, u: Tensor, ctx: Context) -> StepOutput:
        B, M, _ = x.shape
        L, N = self.L, B * M
        t_idx = ctx.extras.get("t", 0)
        pc = self.pclass(cls)  # [B, M]
        flat = pc.reshape(N)
        groups = [(c, (flat == c).nonzero().squeeze(1)) for c in range(self.Cp)]
        groups = [(c, rows) for c, rows in groups if rows.numel()]
        T = self.template
        G_ss = T.G_ss.sample(self.config.tau)  # [Cp, L, L]
        G_as = T.G_as.sample(self.config.tau)  # [Cp, L]
        member = self.slot_member  # [Cp, L, D]
        # dim-level masks: which of an object's dims the predictor of each of its slots may read
        own_mask = torch.einsum("clj,cjd->cld", G_ss, member).clamp(max=1)[pc]  # [B, M, L, D]
        feats = self.features(x, cls)
        # action binding: α_i and the value f_v(u) (A4); Step 1 (one object) binds it alone, raw
        rel = self.relative(x, cls, u)  # [B, M, P] or None
        alpha, value, g = self.binding_weights(x, cls, present, u, feats, rel)
        extras: dict = {}
        if g is not None:  # for the reach price: the mean share of objects within reach
            n = present.sum().clamp(min=1)
            extras = {"reach_sum": ctx.extras.get("reach_sum", 0.0) + g.sum() / n}
        own = x[:, :, None, :] * own_mask  # [B, M, L, D]
        value = value[:, None].expand(-1, M, -1)  # [B, M, A+G]
        if rel is not None:
            value = torch.cat([value, rel], -1)
        act = alpha[:, :, None, None] * value[:, :, None, :] * G_as[pc][..., None]  # [B, M, L, d_act]
        if self.uses_step2 and self.K:
            theta = ctx.latents[:, :, None, :] * T.G_θs.sample(self.config.tau)[pc]  # [B, M, L, K]
        else:
            theta = x.new_zeros(B, M, L, max(self.K, 1))
        graph = self._interactions(x, present, ctx, t_idx, feats)  # (edges, patterns) or None
        parts = [own, act, theta]
        if self.config.messages == "sum":
            parts.append(self._messages(x, pc, graph))  # [B, M, L, Cp·D]
        inputs = torch.cat(parts, -1).reshape(N, L, -1)
        h_in = torch.relu(self.inp(inputs, groups))  # [N, L, mlp]
        hidden = ctx.hidden if ctx.hidden is not None else x.new_zeros(N, L, self.config.gru)
        p = self.config.history_dropout
        if self.training and self.uses_step2 and p > 0 and ctx.hidden is not None:
            hidden = hidden * (torch.rand(N, 1, 1, device=x.device) >= p).to(hidden.dtype)
        hidden = self.gru(h_in, hidden, groups)
        slot_out = self.out2(torch.relu(self.out1(hidden, groups)), groups).reshape(B, M, L, self.O)
        if self.config.messages == "pair" and graph is not None:
            slot_out = slot_out + self._pair_effects(x, pc, own, graph, groups)
        # lay each slot's output vector back onto its object's dims
        ds, dp = self.dim_slot[pc], self.dim_pos[pc]  # [B, M, D]
        out = torch.gather(slot_out, 2, ds[..., None].expand(-1, -1, -1, self.O))  # [B, M, D, O]
        out = torch.gather(out, 3, dp[..., None]).squeeze(-1)  # [B, M, D]
        bound = (alpha[..., None] * x).sum(1)  # the bound object's state
        agent = self.agent_net(torch.cat([u, bound], -1))
        new_ctx = Context(
            latents=ctx.latents, hidden=hidden, extras={**ctx.extras, **extras, "t": t_idx + 1, "alpha": alpha}
        )
        return StepOutput(out, agent, new_ctx)

    def reward(self, x_next: Tensor, cls: Tensor, present: Tensor) -> Tensor:
        """p_λr per object (A1), per class, over the attributes of s^{t+1} that G_sr selects."""
        B, M, _ = x_next.shape
        pc = self.pclass(cls)
        flat = pc.reshape(B * M)
        groups = [(c, rows) for c in range(self.Cp) if (rows := (flat == c).nonzero().squeeze(1)).numel()]
        G_sr = self.template.G_sr.sample(self.config.tau)  # [Cp, L]
        r_mask = torch.einsum("cl,cld->cd", G_sr, self.slot_member).clamp(max=1)[pc]  # [B, M, D]
        r = torch.relu(self.reward1((x_next * r_mask).reshape(B * M, 1, -1), groups))
        return self.reward3(torch.relu(self.reward2(r, groups)), groups).reshape(B, M) * present

    def _interactions(
        self, x: Tensor, present: Tensor, ctx: Context, t_idx: int, feats: Tensor
    ) -> tuple[Tensor, Tensor] | None:
        """This step's dynamic interaction graph G_inter^t ``[B, M, M]`` (receiver, sender) and the
        interaction patterns ``[Cp, Cp, L, L]`` (target class, source class, target slot, source slot);
        None where no object talks to another (Step 1, one object, the paper's Step 2.1)."""
        M = x.shape[1]
        dense_binding = self.stage == "2.1" and self.config.binding_interactions
        if not (self.uses_step2 or dense_binding) or M == 1:
            return None
        if dense_binding or not self.config.dynamic_interactions:
            edges = (present[:, :, None] & present[:, None, :]).to(x.dtype)
            edges = edges * (1 - torch.eye(M, device=x.device))
        elif "edges" in ctx.extras and t_idx < ctx.extras["edges"].shape[1]:
            edges = ctx.extras["edges"][:, t_idx]
        else:  # beyond the observed window: the learned prior, stepped online
            prob, state = self.interaction.prior(feats[:, None], present, ctx.extras.get("prior_state"))
            ctx.extras["prior_state"] = state
            edges = prob[:, 0]
        if dense_binding:  # every pattern edge: the predictors learn what a neighbour can do
            G = self.patterns.G.exists.to(x.dtype)
        else:
            G = self.patterns.G.sample(self.config.tau)
        return edges, G

    def _messages(self, x: Tensor, pc: Tensor, graph: tuple[Tensor, Tensor] | None) -> Tensor:
        """``messages: sum``: Σ_j G_inter(i, j)^t · (G[c_i, c_j, l] ⊙ o_j^t), one sum per source class,
        the predictor's input ``[B, M, L, Cp·D]`` (A5)."""
        B, M, D = x.shape
        if graph is None:
            return x.new_zeros(B, M, self.L, self.Cp * D)
        edges, G = graph
        src = F.one_hot(pc, self.Cp).to(x.dtype)  # [B, M, Cp]
        S = torch.einsum("bij,bjc,bjd->bicd", edges, src, x)  # [B, M, Cp, D] Σ over neighbours by class
        mask = torch.einsum("tslj,sjd->tlsd", G, self.slot_member).clamp(max=1)[pc]  # [B, M, L, Cp, D]
        return (S[:, :, None] * mask).reshape(B, M, self.L, self.Cp * D)

    def _pair_effects(
        self, x: Tensor, pc: Tensor, own: Tensor, graph: tuple[Tensor, Tensor], groups: list[tuple[int, Tensor]]
    ) -> Tensor:
        """``messages: pair``: Σ_j G_inter(i, j)^t · a_ijl · f_{c_i,l}(own_il, G[c_i, c_j, l] ⊙ o_j, c_j,
        p_j − p_i), added to the prediction of slot l ``[B, M, L, O]``. a_ijl = 1 − Π_k (1 − G[c_i, c_j,
        l, k]) is whether any pattern edge into slot l exists: with none, j has no effect at all (the
        receiver's own input alone would otherwise make a message of every edge)."""
        edges, G = graph
        B, M, _ = x.shape
        L, S = self.L, M - 1
        # each receiver's senders, itself left out: [M, M - 1]
        idx = torch.arange(M, device=x.device)
        others = idx.expand(M, M)[idx[:, None] != idx[None, :]].view(M, S)
        ps = pc[:, others]  # [B, M, S] the senders' classes
        mask = torch.einsum("tslj,sjd->tsld", G, self.slot_member).clamp(max=1)  # [Cp, Cp, L, D]
        mask = mask[pc[:, :, None], ps]  # [B, M(recv), S(send), L, D]
        gate = (1 - (1 - G).prod(-1))[pc[:, :, None], ps]  # [B, M, S, L]
        parts = [
            own[:, :, None].expand(-1, -1, S, -1, -1),
            mask * x[:, others][:, :, :, None, :],
            F.one_hot(ps, self.Cp).to(x.dtype)[:, :, :, None, :].expand(B, M, S, L, self.Cp),
        ]
        if self.pair_cols is not None:  # where j is from i, in units of i's class's position spread
            cols = self.pair_cols[pc]  # [B, M, P]
            std = self.norm.std[pc].gather(-1, cols)
            pos = x.gather(-1, cols) * std + self.norm.mean[pc].gather(-1, cols)  # env units
            rel = (pos[:, others] - pos[:, :, None, :]) / std[:, :, None, :]  # [B, M, S, P]
            seen = mask.gather(-1, cols[:, others][:, :, :, None, :].expand(B, M, S, L, -1))  # j's position read
            parts.append(rel[:, :, :, None, :] * seen)
        z = torch.cat(parts, -1).permute(0, 1, 3, 2, 4).reshape(B * M, L, S, -1)  # [B·M, L, S, in]
        eff = self.pair(z, groups).reshape(B, M, L, S, self.O)
        w = edges.gather(2, others.expand(B, M, S))  # [B, M, S] G_inter(i, j) of each sender
        w = (w[:, :, None, :] * gate.permute(0, 1, 3, 2))[..., None]  # [B, M, L, S, 1]
        return (eff * w).sum(3)

    # --------------------------------------------------------------- reading
    def parameter_groups(self) -> dict[str, list[nn.Parameter]]:
        """The parameters each training step owns (which one trains what: C.1.1)."""
        T = self.template
        return {
            "template": [T.G_ss.logits, T.G_as.logits, T.G_sr.logits, T.G_ar.logits]
            + ([self.reach_logits] if self.reach_logits is not None else []),
            "predictors": [
                *self.inp.parameters(),
                *self.gru.parameters(),
                *self.out1.parameters(),
                *self.out2.parameters(),
                *self.reward1.parameters(),
                *self.reward2.parameters(),
                *self.reward3.parameters(),
                *self.agent_net.parameters(),
            ],
            # the pair effects (messages: pair): part of the predictors, trained wherever objects interact
            "pair": list(self.pair.parameters()) if self.config.messages == "pair" else [],
            "binding": list(self.binding.parameters()),
            "latents": [*self.latent_encoder.parameters(), T.G_θs.logits],
            "interaction": [*self.interaction.parameters(), *self.patterns.parameters()],
        }
