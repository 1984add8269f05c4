"""A set-structured actor-critic: one policy for any number of objects.

Each object row (its attributes, class one-hot and learned θ, next to the agent's state, so relative
positions are one layer away; optionally its position relative to the agent's at a scale of its own,
since per-attribute normalisation leaves a few millimetres of difference too small to act on) goes
through a shared encoder; an attention readout queried by the agent state, plus a masked mean,
pools the set (:class:`SetReadout`; the critic has one of its own unless ``separate_critic`` is
off); MLP heads (256-128 in the paper, D.2.4) give the value and a Gaussian over a continuous
action, or, for a spec of discrete actions (Spriteworld's four moves), a categorical over them whose
actions reach the env as one-hot vectors, as the datasets store them.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.distributions import Categorical, Normal

from envs.errors import CheckpointError
from envs.spec import EnvSpec
from worldmodel.base import State, position_columns


@dataclass
class Observation(State):
    """What the policy sees at one step of a batch of episodes: a state and each object's θ (env units;
    the policy normalises)."""

    latents: Tensor | None = None  # θ [B, M, K]

    def index(self, idx: Tensor) -> Observation:
        lat = None if self.latents is None else self.latents[idx]
        return Observation(self.attrs[idx], self.cls[idx], self.present[idx], self.agent[idx], lat)

    @staticmethod
    def cat(obs: list[Observation]) -> Observation:
        """Concatenate along the batch, padding object slots to the largest M."""
        M = max(o.attrs.shape[1] for o in obs)
        lat = None
        if obs[0].latents is not None:
            lat = torch.cat([pad_slots(o.latents, M) for o in obs])
        return Observation(
            torch.cat([pad_slots(o.attrs, M) for o in obs]),
            torch.cat([pad_slots(o.cls, M) for o in obs]),
            torch.cat([pad_slots(o.present, M) for o in obs]),
            torch.cat([o.agent for o in obs]),
            lat,
        )


def pad_slots(x: Tensor, slots: int) -> Tensor:
    """``x [B, M, ...]`` padded with zeros to ``slots`` object slots (a batch of fewer objects)."""
    return F.pad(x, [0, 0] * (x.dim() - 2) + [0, slots - x.shape[1]])


def mlp(sizes: list[int], out: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    for a, b in itertools.pairwise(sizes):
        layers += [nn.Linear(a, b), nn.Tanh()]
    layers.append(nn.Linear(sizes[-1], out))
    return nn.Sequential(*layers)


class SetReadout(nn.Module):
    """Object rows → one vector: a shared per-object encoder, then an attention readout queried by the
    agent state beside a masked mean, with the agent state appended (``[B, 2·embed + G]``)."""

    def __init__(self, d_obj: int, G: int, embed: int):
        super().__init__()
        self.encoder = nn.Sequential(nn.Linear(d_obj, embed), nn.Tanh(), nn.Linear(embed, embed), nn.Tanh())
        self.query = nn.Linear(G, embed)
        self.key = nn.Linear(embed, embed)

    def forward(self, x: Tensor, g: Tensor, present: Tensor) -> Tensor:
        h = self.encoder(x)  # [B, M, E]
        score = (self.key(h) * self.query(g)[:, None]).sum(-1) / h.shape[-1] ** 0.5
        alpha = score.masked_fill(~present, -1e9).softmax(-1) * present
        attended = (alpha[..., None] * h).sum(1)
        pooled = (h * present[..., None]).sum(1) / present.sum(1, keepdim=True).clamp(min=1)
        return torch.cat([attended, pooled, g], -1)


class SetActorCritic(nn.Module):
    """Gaussian actor and critic over an object set (masked, permutation invariant)."""

    def __init__(
        self,
        spec: EnvSpec,
        n_latents: int,
        hidden: tuple[int, ...] = (256, 128),
        embed: int = 64,
        init_log_std: float = -0.5,
        mean: Tensor | None = None,
        std: Tensor | None = None,
        agent_mean: Tensor | None = None,
        agent_std: Tensor | None = None,
        relative: float = 0.0,
        separate_critic: bool = True,
    ):
        super().__init__()
        C, D, G, A = spec.n_classes, spec.D, spec.agent_size, spec.action_size
        self.n_classes, self.n_latents = C, n_latents
        self.discrete = not spec.continuous_actions
        if relative < 0:
            raise ValueError(f"relative: a length scale must be ≥ 0 (0: off), got {relative}")
        self.relative = float(relative)
        n_rel = 0
        if self.relative:
            self.register_buffer("position_columns", position_columns(spec), persistent=False)  # from the spec
            n_rel = self.position_columns.shape[1]
        # normalisation statistics, taken from the world model the policy is trained with
        self.register_buffer("mean", torch.zeros(C, D) if mean is None else mean.clone())
        self.register_buffer("std", torch.ones(C, D) if std is None else std.clone())
        self.register_buffer("agent_mean", torch.zeros(G) if agent_mean is None else agent_mean.clone())
        self.register_buffer("agent_std", torch.ones(G) if agent_std is None else agent_std.clone())
        d_obj = D + C + n_latents + G + n_rel
        self.readout = SetReadout(d_obj, G, embed)
        # the critic's own readout: with one shared between the two heads, the value loss (returns of
        # tens against normalised advantages of one) sent it gradients 130-660 times the policy
        # loss's in the first iterations through DAFT, so it learned for the critic (README, Policies)
        self.critic_readout = SetReadout(d_obj, G, embed) if separate_critic else None
        d_head = 2 * embed + G
        self.actor = mlp([d_head, *hidden], A)
        self.critic = mlp([d_head, *hidden], 1)
        self.log_std = nn.Parameter(torch.full((A,), float(init_log_std)))

    def rows(self, obs: Observation) -> tuple[Tensor, Tensor]:
        """Each object's input row ``[B, M, d_obj]`` and the normalised agent state ``[B, G]``."""
        cls = obs.cls.long()
        x = (obs.attrs - self.mean[cls]) / self.std[cls]
        g = (obs.agent - self.agent_mean) / self.agent_std
        M = x.shape[1]
        parts = [x, F.one_hot(cls, self.n_classes).to(x.dtype)]
        if self.n_latents:
            if obs.latents is None:
                raise ValueError("this policy reads θ: the observation needs latents [B, M, K]")
            parts.append(obs.latents)
        parts.append(g[:, None].expand(-1, M, -1))
        if self.relative:
            cols = self.position_columns[cls]  # [B, M, P]
            position = obs.attrs.gather(-1, cols)
            parts.append((position - obs.agent[:, None, : cols.shape[-1]]) / self.relative)
        return torch.cat(parts, -1), g

    def _policy(self, f: Tensor) -> Normal | Categorical:
        if self.discrete:
            return Categorical(logits=self.actor(f))
        mean = self.actor(f)
        std = self.log_std.clamp(-3.0, 0.0).exp()  # never wider than the action range
        return Normal(mean, std.expand_as(mean))

    def forward(self, obs: Observation) -> tuple[Normal | Categorical, Tensor]:
        x, g = self.rows(obs)
        present = obs.present.bool()
        f = self.readout(x, g, present)
        f_critic = f if self.critic_readout is None else self.critic_readout(x, g, present)
        return self._policy(f), self.critic(f_critic).squeeze(-1)

    def load_state_dict(self, state_dict, strict: bool = True, assign: bool = False):  # type: ignore[override]
        """Also reads checkpoints from before :class:`SetReadout`, whose readout weights sat on the net,
        and those of the retired ``policy.ppo.value_norm`` while it was off (its return moments all 0)."""
        old = ("encoder.", "query.", "key.")
        state_dict = {(f"readout.{k}" if k.startswith(old) else k): v for k, v in state_dict.items()}
        moments = state_dict.pop("return_moments", None)
        if moments is not None and bool(moments.any()):
            raise CheckpointError(
                "this policy was trained with policy.ppo.value_norm (its critic predicts standardised returns), "
                "an option since retired; retrain it"
            )
        return super().load_state_dict(state_dict, strict=strict, assign=assign)

    @torch.no_grad()
    def act(self, obs: Observation, deterministic: bool = True) -> Tensor:
        """Actions in [-1, 1] for deployment: the mean (discrete: the likeliest move, one-hot), or a
        sample (the critic is not run)."""
        x, g = self.rows(obs)
        dist = self._policy(self.readout(x, g, obs.present.bool()))
        if isinstance(dist, Categorical):
            idx = dist.probs.argmax(-1) if deterministic else dist.sample()
            return F.one_hot(idx, dist.probs.shape[-1]).to(x.dtype)
        a = dist.mean if deterministic else dist.sample()
        return a.clamp(-1.0, 1.0)
