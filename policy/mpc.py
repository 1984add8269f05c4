"""CEM model-predictive control through any world model of the common interface.

The cross-entropy method (OP3-style settings: 5 iterations, 200 samples, top 10 %) searches action
sequences of a horizon; each candidate is scored by the world model's imagined return, all candidates
in one batched ``rollout``. The first action of the final mean is executed and the plan is shifted
one step to warm-start the next search. A recurrent model's state is first warmed up on the last
real steps (``CEMSettings.memory``), so imagination starts from what the real episode has shown.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable

import torch
from torch import Tensor

from policy.config import CEMSettings
from policy.shaping import ReachPotential
from worldmodel.base import Context, State, WorldModel


def cem(
    score: Callable[[Tensor], Tensor],
    horizon: int,
    action_size: int,
    settings: CEMSettings,
    generator: torch.Generator,
    mean: Tensor | None = None,
    low: float = -1.0,
    high: float = 1.0,
) -> Tensor:
    """Maximise ``score(actions [N, H, A]) -> [N]`` over action sequences in [low, high]; returns the mean [H, A]."""
    mu = torch.zeros(horizon, action_size) if mean is None else mean.clone()
    std = torch.full((horizon, action_size), settings.init_std)
    n_elite = max(1, round(settings.samples * settings.elite_fraction))
    for _ in range(settings.iterations):
        eps = torch.randn(settings.samples, horizon, action_size, generator=generator)
        cand = (mu + std * eps).clamp(low, high)
        cand[0] = mu.clamp(low, high)  # the current mean always competes
        values = score(cand)
        elite = cand[values.topk(n_elite).indices]
        mu = elite.mean(0)
        std = elite.std(0, unbiased=False).clamp(min=settings.min_std) if n_elite > 1 else std
    return mu


class MPCAgent:
    """Plan with a world model at every real step; ``reset`` at each new episode."""

    def __init__(
        self,
        model: WorldModel,
        settings: CEMSettings,
        seed: int = 0,
        gamma: float = 1.0,
        reach: float = 0.0,
        reach_threshold: float = 0.05,
    ):
        self.model, self.s, self.gamma = model.eval(), settings, gamma
        self.reach = reach
        self.potential = ReachPotential(model.spec, reach_threshold) if reach else None
        self.generator = torch.Generator().manual_seed(seed)
        self.plan: Tensor | None = None
        self.memory: deque[tuple[State, Tensor]] = deque(maxlen=settings.memory)

    def reset(self) -> None:
        self.plan = None
        self.memory.clear()

    def warm_context(self, latents: Tensor | None) -> Context:
        """The model's context after the last real steps, teacher-forced: a recurrent model (DAFT's
        GRUs) was trained on windows with history, and its first step from a blank state is its worst."""
        ctx = self.model.start_context(latents)
        for s, a in self.memory:
            _, _, ctx = self.model.predict(s, a[None], ctx)
        return ctx

    @torch.no_grad()
    def act(self, state: State, latents: Tensor | None = None) -> Tensor:
        """One action [A] for a batch-of-one ``state``, with θ [1, M, K] where the model uses it."""
        H, A, N = self.s.horizon, self.model.spec.action_size, self.s.samples
        tiled = State(
            state.attrs.expand(N, -1, -1),
            state.cls.expand(N, -1),
            state.present.expand(N, -1),
            state.agent.expand(N, -1),
        )
        lat = None if latents is None else latents.expand(N, -1, -1)
        discount = self.gamma ** torch.arange(H, dtype=torch.float32)

        phi0 = None
        if self.potential is not None:
            phi0 = self.potential(state.attrs, state.cls, state.present, state.agent, self.model.state_reward(state))

        hidden = self.warm_context(latents).hidden if self.memory else None

        def score(actions: Tensor) -> Tensor:
            ctx: Context = self.model.start_context(lat)
            if hidden is not None:  # [M, ...] rows of the one real state, one copy per candidate
                ctx.hidden = hidden.repeat(N, *([1] * (hidden.dim() - 1)))
            attrs, rewards, agents = self.model.rollout(tiled, actions, ctx)
            r = (rewards * tiled.present[:, None]).sum(-1)  # [N, H]
            if self.potential is not None:  # r_h + w (γ Φ(s_{h+1}) − Φ(s_h)), policy/shaping.py
                phi = self.potential(attrs, tiled.cls[:, None], tiled.present[:, None], agents, rewards)
                before = torch.cat([phi0.expand(phi.shape[0], 1), phi[:, :-1]], 1)
                r = r + self.reach * (self.gamma * phi - before)
            return (r * discount).sum(-1)

        warm = None if self.plan is None else torch.cat([self.plan[1:], torch.zeros(1, A)])
        self.plan = cem(score, H, A, self.s, self.generator, warm)
        if self.memory.maxlen:
            self.memory.append((state, self.plan[0]))
        return self.plan[0]
