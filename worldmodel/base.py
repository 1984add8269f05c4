"""What every world model shares: the spec as tensors, data normalisation, and the common interface.

The interface, used by the policy learner and the planner, whatever the model (DAFT or a baseline):

* ``loss_terms(batch) -> dict`` -- the unweighted terms of the training loss, teacher-forced over a
  window (worldmodel/losses.py); the training module weighs and sums them
* ``infer(batch) -> Context`` -- from a context of real steps: latents θ, interactions, recurrent state
* ``predict(state, action, ctx) -> (next state, per-object rewards, ctx)`` -- one step
* ``rollout(state, actions [B, H, A], ctx)`` -- a horizon in one batched call

States travel as :class:`State` (object attributes in the spec's padded layout, class ids, presence,
agent state), in the env's own units: normalisation is the model's business.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field, replace
from typing import Any

import torch
from torch import Tensor, nn

from envs.spec import EnvSpec, ObjectBatch
from worldmodel import losses


@dataclass
class State:
    """One time step of an object batch."""

    attrs: Tensor  # [B, M, D]
    cls: Tensor  # [B, M] long
    present: Tensor  # [B, M] bool
    agent: Tensor  # [B, G]

    @classmethod
    def at(cls, batch: ObjectBatch, t: int) -> State:
        return cls(batch.attrs[:, t], batch.cls.long(), batch.present.bool(), batch.agent[:, t])


@dataclass
class Context:
    """What a model inferred from real steps and carries through a rollout."""

    latents: Tensor | None = None  # θ [B, M, K]
    hidden: Any = None  # recurrent state of the dynamics
    extras: dict[str, Any] = field(default_factory=dict)  # model-specific (interaction state, binding, …)


class SpecTensors(nn.Module):
    """The spec's layout as buffers: which dims belong to which attribute of which class.

    ``member[c, l, d]`` is 1 when dim ``d`` of a class-``c`` row belongs to its attribute ``l``;
    ``categorical[c, l]`` and ``valid[c, l]`` say what kind of attribute slot ``l`` is, if any.
    """

    def __init__(self, spec: EnvSpec):
        super().__init__()
        self.spec = spec
        C, D = spec.n_classes, spec.D
        L = max(len(c.attributes) for c in spec.classes)
        member = torch.zeros(C, L, D)
        categorical = torch.zeros(C, L, dtype=torch.bool)
        valid = torch.zeros(C, L, dtype=torch.bool)
        width = torch.zeros(C, D)
        for k, c in enumerate(spec.classes):
            for slot, (a, sl) in enumerate(zip(c.attributes, c.slices().values())):
                member[k, slot, sl] = 1.0
                categorical[k, slot] = a.categorical
                valid[k, slot] = True
            width[k, : c.width] = 1.0
        self.n_classes, self.n_slots, self.D = C, L, D
        self.register_buffer("member", member, persistent=False)
        self.register_buffer("categorical", categorical, persistent=False)
        self.register_buffer("valid", valid, persistent=False)
        self.register_buffer("width", width, persistent=False)  # [C, D] dims a class uses
        self.register_buffer("continuous_dims", (member * (~categorical)[..., None]).sum(1), persistent=False)


class Normalizer(nn.Module):
    """Per-class, per-dim statistics of states and one-step deltas, and of agent states and rewards.

    Fitted once from training data and saved with the model, so a checkpoint predicts in env units.
    """

    def __init__(self, spec: EnvSpec):
        super().__init__()
        C, D = spec.n_classes, spec.D
        self.register_buffer("mean", torch.zeros(C, D))
        self.register_buffer("std", torch.ones(C, D))
        self.register_buffer("delta_std", torch.ones(C, D))
        self.register_buffer("agent_mean", torch.zeros(spec.agent_size))
        self.register_buffer("agent_std", torch.ones(spec.agent_size))
        self.register_buffer("agent_delta_std", torch.ones(spec.agent_size))
        self.register_buffer("reward_mean", torch.zeros(()))
        self.register_buffer("reward_std", torch.ones(()))

    @torch.no_grad()
    def fit(self, batches: list[ObjectBatch], tensors: SpecTensors) -> Normalizer:
        """Statistics over every present object and step of ``batches``; categorical dims are only centred."""
        C, D = self.mean.shape
        s1, s2, d2, n = (torch.zeros(C, D, dtype=torch.float64) for _ in range(4))
        agents, agent_deltas, rewards = [], [], []
        for b in batches:
            attrs, cls, present = b.attrs.double(), b.cls.long(), b.present.bool()
            delta = attrs[:, 1:] - attrs[:, :-1]
            for k in range(C):
                sel = (present & (cls == k))[:, None].expand(-1, attrs.shape[1], -1)
                x = attrs[sel]  # [n, D]
                dx = delta[sel[:, 1:]]
                s1[k] += x.sum(0)
                s2[k] += (x**2).sum(0)
                d2[k] += (dx**2).sum(0)
                n[k] += x.shape[0]
            G = b.agent.shape[-1]  # 0 for a spec without an agent: its statistics stay empty
            agents.append(b.agent.reshape(b.agent.shape[0] * b.agent.shape[1], G).double())
            agent_deltas.append((b.agent[:, 1:] - b.agent[:, :-1]).reshape(-1 if G else 0, G).double())
            rewards.append(b.rewards[b.present.bool()[:, None].expand_as(b.rewards)].double())
        seen = (n > 0).any(-1, keepdim=True)  # a class absent from the data keeps the identity scaling
        n = n.clamp(min=1)
        mean = s1 / n
        std = (s2 / n - mean**2).clamp(min=0).sqrt()
        dstd = (d2 / n).sqrt()
        # only continuous dims get scaled; constant ones (goals, fixed posts) keep a 1 mm floor, so
        # numerical noise in them cannot blow up
        keep = tensors.continuous_dims.bool() & tensors.width.bool() & seen
        # one-hot dims are centred, not scaled: one that never changes within a class (a box's
        # shape) then reads as 0, so a graph edge from it cannot stand in for a bias and is pruned
        onehot = ~tensors.continuous_dims.bool() & tensors.width.bool() & seen
        self.mean.copy_(torch.where(keep | onehot, mean, 0).float())
        self.std.copy_(torch.where(keep, std.clamp(min=1e-3), 1).float())
        self.delta_std.copy_(torch.where(keep, dstd.clamp(min=1e-3), 1).float())
        a = torch.cat(agents)
        da = torch.cat(agent_deltas)
        if a.shape[-1]:  # a spec without an agent has no statistics of it
            self.agent_mean.copy_(a.mean(0).float())
            self.agent_std.copy_(a.std(0).clamp(min=1e-3).float())
            self.agent_delta_std.copy_(da.pow(2).mean(0).sqrt().clamp(min=1e-4).float())
        r = torch.cat(rewards)
        self.reward_mean.copy_(r.mean().float())
        self.reward_std.copy_(r.std().clamp(min=1e-3).float())
        return self

    def states(self, attrs: Tensor, cls: Tensor) -> Tensor:
        """Normalised attributes: ``attrs [..., M, D]`` with ``cls [..., M]`` broadcast over leading dims."""
        return (attrs - self.mean[cls]) / self.std[cls]

    def agent(self, agent: Tensor) -> Tensor:
        return (agent - self.agent_mean) / self.agent_std


def sample_windows(
    paths: list, spec: EnvSpec, seed: int = 0, windows: int = 2048, val_fraction: float = 0.1
) -> list[ObjectBatch]:
    """Up to ``windows`` two-step windows of each file's training episodes, one batch a file: enough for
    :meth:`Normalizer.fit` where no world model's statistics are at hand (the reward head, a model-free
    policy); the held-out episodes are :func:`envs.datamodule.episode_split`'s, as the models'."""
    import numpy as np

    from envs.datamodule import episode_split
    from envs.datasets import TrajectoryWindows, collate, open_dataset

    batches = []
    for path in paths:
        with open_dataset(path, spec) as f:
            E = int(f.attrs["n_episodes"])
        train = sorted(episode_split(path, E, val_fraction, seed)[0].tolist())
        ds = TrajectoryWindows(path, window=2, spec=spec, episodes=train)
        pick = np.random.default_rng(seed).permutation(len(ds))[:windows]
        batches.append(collate([ds[int(k)] for k in pick]))
    return batches


def relative_applies(spec: EnvSpec) -> bool:
    """Whether ``relative_action`` has anything to relate: action points, or an agent with a position. A
    spec without an agent and without points (objects that move on their own) leaves it off."""
    return bool(spec.action_points or spec.agent_size)


def relative_width(spec: EnvSpec) -> int:
    """How many numbers ``WorldModel.relative_agent`` gives per object: each action point's (x, y) offset,
    or the agent's position offset."""
    return 2 * spec.action_points if spec.action_points else position_columns(spec).shape[1]


def position_columns(spec: EnvSpec, agent: bool = True) -> Tensor:
    """``[C, P]``: where each class keeps its position in the padded row, for what compares object
    positions with the agent's (``relative_action``, reach shaping): the agent state starts with one
    (``agent``; a spec whose action is points on the table compares them with the objects instead)."""
    cols = []
    for c in spec.classes:
        if "position" not in c.attribute_names():
            raise ValueError(f"spec {spec.name!r}: class {c.name!r} has no 'position' attribute")
        cols.append(torch.arange(c.slices()["position"].start, c.slices()["position"].stop))
    if len({len(c) for c in cols}) != 1 or (agent and spec.agent_size < len(cols[0])):
        raise ValueError(
            f"spec {spec.name!r}: the classes need one position size, and the agent state must start with a position"
        )
    return torch.stack(cols)


POINT_UNIT = 0.05  # env units an action point's offset from an object is measured in, unless relative_scale is set


class WorldModel(nn.Module, ABC):
    """Base of every world model: one-step prediction in normalised space, and all that follows from it.

    A subclass implements :meth:`step`; this class turns it into the terms of the training loss
    (teacher-forced over a window, A1/A4/A5's prediction terms), one-step ``predict`` in env units, and
    ``rollout``.

    ``step`` sees normalised object states ``x [B, M, D]``, class ids, presence, the action input
    ``u [B, A + G]`` (action and normalised agent state: where the gripper is decides what a push
    does) and returns per dim of each object a prediction ``out [B, M, D]`` -- the normalised delta
    s^{t+1} - s^t for continuous dims, logits of the next category for one-hot ones -- the
    normalised agent delta ``[B, G]`` and its state; ``reward`` reads r^t off s^{t+1}.
    """

    def __init__(self, spec: EnvSpec):
        super().__init__()
        self.spec = spec
        self.tensors = SpecTensors(spec)
        self.norm = Normalizer(spec)
        self.relative_scale = 0.0  # relative_agent's length (env units; 0: the agent's spread): DAFT's to set
        try:  # a buffer, so it follows the model to its device; not saved, so checkpoints are unchanged
            cols = position_columns(spec, agent=not spec.action_points)
            self.register_buffer("position_cols", cols, persistent=False)
        except ValueError:
            self.position_cols = None  # a spec without positions: relative_agent will say why

    def relative_agent(self, x: Tensor, cls: Tensor, u: Tensor) -> Tensor:
        """Where the agent is seen from each object: ``[B, M, P]``, (agent − object position) / agent std.

        For models with ``relative_action``: an object's own frame makes "a push moves what it
        touches, and nothing 20 cm away" one function everywhere on the table, which a predictor fed
        the agent's absolute position has to learn place by place (and got wrong where data was thin:
        predicted lever turns for fast moves far from any switch, which a planner then chased).
        """
        if self.spec.action_points:
            return self.relative_points(x, cls, u)
        if self.position_cols is None:
            position_columns(self.spec)  # raises, naming what the spec lacks
        cols = self.position_cols[cls.long()]  # [B, M, P]
        P = cols.shape[-1]
        mean, std = self.norm.mean[cls.long()].gather(-1, cols), self.norm.std[cls.long()].gather(-1, cols)
        pos = x.gather(-1, cols) * std + mean
        A = self.spec.action_size
        agent = u[:, A : A + P] * self.norm.agent_std[:P] + self.norm.agent_mean[:P]
        return (agent[:, None] - pos) / self.relative_unit(P)

    def relative_points(self, x: Tensor, cls: Tensor, u: Tensor) -> Tensor:
        """Each action point (pick, place) seen from each object: ``[B, M, 2K]``, (point − object x, y) per
        ``relative_scale`` (env units; 0: 5 cm). "The block under the pick point moves to the place point"
        is then a comparison and a difference, which an MLP fed absolute coordinates learned to ~5 cm."""
        cols = self.position_cols[cls.long()][..., :2]  # [B, M, 2]
        mean, std = self.norm.mean[cls.long()].gather(-1, cols), self.norm.std[cls.long()].gather(-1, cols)
        xy = x.gather(-1, cols) * std + mean
        K = self.spec.action_points
        pts = u[:, : 2 * K].reshape(-1, 1, K, 2) * self.spec.action_scale  # the raw action: points in env units
        unit = self.relative_scale if self.relative_scale > 0 else POINT_UNIT
        return ((pts - xy[:, :, None]) / unit).flatten(2)

    def relative_unit(self, P: int) -> Tensor | float:
        """The length ``relative_agent`` measures in: ``relative_scale`` (env units) where that is set,
        else the agent's position spread per axis (``[P]``). The spread (17 cm on the Push & Switch
        table) leaves the centimetres that decide which side of a lever arm the gripper is on a few
        hundredths of a unit apart."""
        return self.relative_scale if self.relative_scale > 0 else self.norm.agent_std[:P]

    def set_relative_scale(self, scale: float) -> None:
        """Measure ``relative_agent`` in ``scale`` (env units; 0: the agent's spread)."""
        if scale < 0:
            raise ValueError(f"relative_scale: a length must be ≥ 0 (0: the agent's spread), got {scale}")
        self.relative_scale = float(scale)

    @abstractmethod
    def step(self, x: Tensor, cls: Tensor, present: Tensor, u: Tensor, ctx: Context) -> StepOutput:
        """One step in normalised space (see the class docstring)."""

    @abstractmethod
    def reward(self, x_next: Tensor, cls: Tensor, present: Tensor) -> Tensor:
        """Normalised per-object reward r^t ``[B, M]`` of the step that led to ``x_next [B, M, D]``.

        The env pays r^t = −distance(s^{t+1}, goal), so the reward is read off the state a step leads
        to, never off the action or the gripper: a reward head that could see them was exploited by
        policies learned in imagination (the predicted reward rose while predicted objects stood still).
        """

    def infer(self, batch: ObjectBatch) -> Context:
        """Context from real steps; models without latents or interactions need none."""
        return Context()

    def context_latents(self, batch: ObjectBatch) -> Tensor | None:
        """θ [B, M, K] of each object from a context of real steps; None for a model without latents."""
        return None

    def start_context(self, latents: Tensor | None) -> Context:
        """The context an imagined rollout starts from, given the θ read off real steps."""
        return Context(latents=latents)

    def refine_latents(
        self, batch: ObjectBatch, steps: int = 50, lr: float = 0.05, start: Tensor | None = None
    ) -> Tensor:
        """Test-time refinement of θ: gradient steps on the prediction loss with everything else frozen.

        Starts from the amortised estimate (or ``start``); returns θ [B, M, K]. For adaptation (Step 4)
        from Python: the pipeline's adapt stage keeps the amortised estimate, since no run measured a
        gain from refining it (``evaluate.refine_steps``, retired: docs/experiments.md).
        """
        was_training = self.training
        self.eval()
        ctx = self.infer(batch)
        first = ctx.latents if start is None else start
        if first is None:
            raise ValueError(f"{type(self).__name__} has no latents θ to refine")
        theta = first.detach().clone().requires_grad_(True)
        opt = torch.optim.Adam([theta], lr=lr)
        frozen = [p for p in self.parameters() if p.requires_grad]
        for p in frozen:
            p.requires_grad_(False)
        try:
            for _ in range(steps):
                ctx.latents = theta
                loss = self.loss_terms(batch, ctx)["pred"]
                opt.zero_grad()
                loss.backward()
                opt.step()
        finally:
            for p in frozen:
                p.requires_grad_(True)
            self.train(was_training)
        return theta.detach()

    def regularizers(self, ctx: Context) -> dict[str, Tensor]:
        """The model's terms beyond prediction (sparsity A2/A7, KL A6, …), unweighted; none by default."""
        return {}

    def inputs(self, batch: ObjectBatch) -> tuple[Tensor, Tensor]:
        """Normalised states ``x [B, T, M, D]`` and action inputs ``u [B, T, A + G]`` of a window."""
        x = self.norm.states(batch.attrs, batch.cls.long()[:, None])
        return x, torch.cat([batch.actions, self.norm.agent(batch.agent)], -1)

    # ------------------------------------------------------------------ training
    def loss_terms(self, batch: ObjectBatch, ctx: Context | None = None) -> dict[str, Tensor]:
        """The unweighted terms of the training loss, teacher-forced over the window: ``pred`` (A1, A4,
        A5), ``reward`` (A1), ``agent``, and :meth:`regularizers`; ``per_attribute`` [B, T-1, M, L] for
        the metrics. ``ctx`` (latents, interactions) is inferred from the window unless given."""
        ctx = self.infer(batch) if ctx is None else ctx
        cls, present = batch.cls.long(), batch.present.bool()
        x, u = self.inputs(batch)  # [B, T, M, D], [B, T, A + G]
        T = x.shape[1]
        outs, agents = [], []
        for t in range(T - 1):
            o = self.step(x[:, t], cls, present, u[:, t], ctx)
            ctx = o.ctx
            outs.append(o.out)
            agents.append(o.agent)
        out, agent = torch.stack(outs, 1), torch.stack(agents, 1)
        B = x.shape[0]
        rep = lambda v: v[:, None].expand(-1, T - 1, *v.shape[1:]).flatten(0, 1)  # noqa: E731
        reward = self.reward(x[:, 1:].flatten(0, 1), rep(cls), rep(present)).view(B, T - 1, -1)
        layout = self.tensors
        per_attribute = losses.attribute_nll(
            out, batch.attrs, layout.member[cls], layout.categorical[cls], self.norm.delta_std[cls]
        )  # [B, T-1, M, L]
        slots = (present[:, None, :, None] & layout.valid[cls][:, None]).expand_as(per_attribute)
        r_target = (batch.rewards[:, :-1] - self.norm.reward_mean) / self.norm.reward_std
        r_mask = present[:, None].expand_as(r_target)
        a_target = (batch.agent[:, 1:] - batch.agent[:, :-1]) / self.norm.agent_delta_std
        terms = {
            "pred": losses.prediction_nll(per_attribute, slots),
            "reward": losses.reward_nll(reward, r_target, r_mask),
            "agent": losses.agent_nll(agent, a_target),
        }
        terms.update(self.regularizers(ctx))
        terms["per_attribute"] = per_attribute.detach()
        return terms

    # ---------------------------------------------------------------- prediction
    def predict(self, state: State, action: Tensor, ctx: Context) -> tuple[State, Tensor, Context]:
        """One step in env units, as imagination takes it: continuous dims moved by the predicted deltas,
        one-hot dims the predicted argmax, padding zeroed, the agent moved by its predicted delta; and
        the per-object rewards of arriving there."""
        cls = state.cls
        x = self.norm.states(state.attrs, cls)
        u = torch.cat([action, self.norm.agent(state.agent)], -1)
        o = self.step(x, cls, state.present, u, ctx)
        categorical = onehot_argmax(o.out, self.tensors.member[cls] * self.tensors.categorical[cls][..., None])
        moved = state.attrs + o.out * self.norm.delta_std[cls]
        cont = self.tensors.continuous_dims[cls].bool()  # [B, M, D]
        attrs = torch.where(cont, moved, categorical) * self.tensors.width[cls] * state.present[..., None]
        agent = state.agent + o.agent * self.norm.agent_delta_std
        nxt = replace(state, attrs=attrs, agent=agent)
        return nxt, self.state_reward(nxt), o.ctx

    def state_reward(self, state: State) -> Tensor:
        """Per-object reward ``[B, M]`` (env units) of arriving in ``state``: what ``predict`` pays for it."""
        cls = state.cls
        r = self.reward(self.norm.states(state.attrs, cls), cls, state.present)
        return (r * self.norm.reward_std + self.norm.reward_mean) * state.present

    def rollout(self, state: State, actions: Tensor, ctx: Context) -> tuple[Tensor, Tensor, Tensor]:
        """Imagine ``H = actions.shape[1]`` steps from ``state``: attrs [B, H, M, D], rewards [B, H, M], agent."""
        attrs, rewards, agents = [], [], []
        for h in range(actions.shape[1]):
            state, r, ctx = self.predict(state, actions[:, h], ctx)
            attrs.append(state.attrs)
            rewards.append(r)
            agents.append(state.agent)
        return torch.stack(attrs, 1), torch.stack(rewards, 1), torch.stack(agents, 1)


@dataclass
class StepOutput:
    out: Tensor  # [B, M, D] normalised deltas (continuous dims) / logits (one-hot dims)
    agent: Tensor  # [B, G] normalised agent delta
    ctx: Context


def onehot_argmax(logits: Tensor, member: Tensor) -> Tensor:
    """Turn per-dim logits of categorical attributes into one-hot rows: [..., D] with ``member [..., L, D]``."""
    masked = logits.unsqueeze(-2).masked_fill(member == 0, float("-inf"))  # [..., L, D]
    idx = masked.argmax(-1, keepdim=True)
    hot = torch.zeros_like(masked).scatter_(-1, idx, 1.0) * (member.sum(-1, keepdim=True) > 0)
    return hot.sum(-2)
