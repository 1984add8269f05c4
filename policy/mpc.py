"""CEM model-predictive control through any world model of the common interface.

The cross-entropy method (OP3-style settings: 5 iterations, 200 samples, top 10 %) searches action
sequences of a horizon; each candidate is scored by the world model's imagined return, all candidates
in one batched ``rollout``. The first action of the final mean is executed and the plan is shifted
one step to warm-start the next search. A recurrent model's state is first warmed up on the last
real steps (``CEMSettings.memory``), so imagination starts from what the real episode has shown.
``act_batch`` runs one search per episode for a batch of episodes, every candidate of every episode
in the same rollout; ``act`` is its batch of one and draws what it drew before batching existed.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable

import numpy as np
import torch
from torch import Tensor

from policy.config import CEMSettings
from policy.shaping import ReachPotential, potential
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
    batch: int | None = None,
) -> Tensor:
    """Maximise ``score(actions [N, H, A]) -> [N]`` over action sequences in [low, high]; returns the mean [H, A].

    With ``batch=E``: ``E`` independent searches at once, ``score(actions [E, N, H, A]) -> [E, N]``,
    ``mean [E, H, A]`` in and out. One scoring call per iteration for all of them, so a world model
    imagines the candidates of every episode in one rollout. A single search is the batch of one.
    """
    if batch is None:
        start = None if mean is None else mean[None]
        return cem(lambda c: score(c[0])[None], horizon, action_size, settings, generator, start, low, high, 1)[0]
    E, N = batch, settings.samples
    mu = torch.zeros(E, horizon, action_size) if mean is None else mean.clone()
    std = torch.full((E, horizon, action_size), settings.init_std)
    n_elite = max(1, round(N * settings.elite_fraction))
    for _ in range(settings.iterations):
        eps = torch.randn(E, N, horizon, action_size, generator=generator)
        cand = (mu[:, None] + std[:, None] * eps).clamp(low, high)
        cand[:, 0] = mu.clamp(low, high)  # the current mean always competes
        top = score(cand).topk(n_elite, dim=1).indices  # [E, n_elite]
        elite = cand.gather(1, top[..., None, None].expand(-1, -1, horizon, action_size))
        mu = elite.mean(1)
        std = elite.std(1, unbiased=False).clamp(min=settings.min_std) if n_elite > 1 else std
    return mu


def cem_discrete(
    score: Callable[[Tensor], Tensor],
    horizon: int,
    n_actions: int,
    settings: CEMSettings,
    generator: torch.Generator,
    probs: Tensor | None = None,
    batch: int = 1,
) -> Tensor:
    """CEM over sequences of discrete moves: per step a categorical, refitted to the elites' counts.

    ``score(one_hot [E, N, H, A]) -> [E, N]``; returns the fitted probabilities ``[E, H, A]`` (the
    plan is their argmax). The likeliest sequence always competes; ``settings.min_std`` is read as
    the floor of every probability, so no move is ruled out for good.
    """
    E, N = batch, settings.samples
    p = torch.full((E, horizon, n_actions), 1.0 / n_actions) if probs is None else probs.clone()
    n_elite = max(1, round(N * settings.elite_fraction))
    floor = min(settings.min_std, 1.0 / n_actions)
    for _ in range(settings.iterations):
        idx = torch.multinomial(p.reshape(-1, n_actions), N, replacement=True, generator=generator)  # [E·H, N]
        idx = idx.reshape(E, horizon, N).transpose(1, 2).clone()  # [E, N, H]
        idx[:, 0] = p.argmax(-1)
        cand = torch.nn.functional.one_hot(idx, n_actions).float()
        top = score(cand).topk(n_elite, dim=1).indices
        elite = cand.gather(1, top[..., None, None].expand(-1, -1, horizon, n_actions))
        p = elite.mean(1).clamp(min=floor)
        p = p / p.sum(-1, keepdim=True)
    return p


def cem_pick_place(
    score: Callable[[Tensor], Tensor],
    picks: Tensor,
    present: Tensor,
    settings: CEMSettings,
    generator: torch.Generator,
    noise: float = 0.01,
) -> Tensor:
    """CEM over ``settings.horizon`` pick-and-places, each picking one of the objects: ``[E, H, 4]``.

    Uniform picks on a table mostly grasp nothing (a 5 cm block covers ~1.5 % of a 40 cm table), so
    a few hundred samples left few candidates that moved anything and CEM's elites were mostly
    no-ops. Here step h of a candidate picks an object from a categorical (``picks [E, M, 2]`` are
    where the objects are, in action units; one moved earlier in the candidate is picked where it was
    placed), with ``noise`` jitter, and places it from that step's and object's own Gaussian; all are
    refitted to the elites (the categoricals to their counts, floored at ``settings.min_std``, each
    Gaussian to its own elites). ``score(actions [E, N, H, 4]) -> [E, N]``; the best candidate seen
    is returned.
    """
    E, M, _ = picks.shape
    H, N = settings.horizon, settings.samples
    n_elite = max(1, round(N * settings.elite_fraction))
    live = present.float()[:, None].expand(E, H, M)
    p = live / live.sum(-1, keepdim=True).clamp(min=1)
    mu, std = torch.zeros(E, H, M, 2), torch.full((E, H, M, 2), settings.init_std)
    best, best_score = torch.zeros(E, H, 4), torch.full((E,), -torch.inf)
    e_, n_ = torch.arange(E)[:, None], torch.arange(N)[None]
    for _ in range(settings.iterations):
        idx = torch.multinomial(p.clamp(min=1e-12).reshape(E * H, M), N, replacement=True, generator=generator)
        idx = idx.reshape(E, H, N).transpose(1, 2)  # [E, N, H]
        where = picks[:, None].expand(E, N, M, 2).clone()  # each candidate's objects, as its steps move them
        steps = []
        for h in range(H):
            i = idx[..., h]
            pick = where[e_, n_, i] + noise * torch.randn(E, N, 2, generator=generator)
            place = mu[e_, h, i] + std[e_, h, i] * torch.randn(E, N, 2, generator=generator)
            step = torch.cat([pick, place], -1).clamp(-1.0, 1.0)
            where[e_, n_, i] = step[..., 2:]
            steps.append(step)
        cand = torch.stack(steps, 2)  # [E, N, H, 4]
        top = score(cand).topk(n_elite, dim=1)
        better = top.values[:, 0] > best_score
        best[better] = cand[e_[:, 0], top.indices[:, 0]][better]
        best_score = torch.maximum(best_score, top.values[:, 0])
        w = torch.nn.functional.one_hot(idx.gather(1, top.indices[..., None].expand(-1, -1, H)), M).float()
        elite = cand.gather(1, top.indices[..., None, None].expand(-1, -1, H, 4))[..., 2:]  # [E, K, H, 2]
        count = w.sum(1)  # [E, H, M]
        mean = torch.einsum("ekhm,ekhd->ehmd", w, elite) / count.clamp(min=1)[..., None]
        var = torch.einsum("ekhm,ekhd->ehmd", w, elite**2) / count.clamp(min=1)[..., None] - mean**2
        mu = torch.where(count[..., None] > 0, mean, mu)
        std = torch.where(count[..., None] > 1, var.clamp(min=0).sqrt().clamp(min=settings.min_std), std)
        p = (count / n_elite).clamp(min=settings.min_std) * live
        p = p / p.sum(-1, keepdim=True).clamp(min=1e-12)
    return best


def object_xy(spec, attrs: Tensor, cls: Tensor, scale: float) -> Tensor:
    """``[..., M, 2]``: each object's position (x, y) in action units (env units / ``scale``)."""
    starts = torch.tensor([c.slices()["position"].start for c in spec.classes])[cls]  # [..., M]
    cols = torch.stack([starts, starts + 1], -1)
    return attrs.gather(-1, cols) / scale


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
        outcome=None,
    ):
        self.model, self.s, self.gamma = model.eval(), settings, gamma
        self.outcome = outcome  # a sparse task's learned reward and termination (worldmodel/outcome.py)
        self.discrete = not model.spec.continuous_actions
        self.reach = reach
        self.potential = ReachPotential(self.model.spec, reach_threshold) if reach else None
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
            _, _, ctx = self.model.predict(s, a, ctx)
        return ctx

    def keep(self, rows: Tensor) -> None:
        """Go on planning only for the episodes ``rows`` of the batch (the others have ended)."""
        if self.plan is not None:
            self.plan = self.plan[rows]
        self.memory = deque(((_rows(s, rows), a[rows]) for s, a in self.memory), maxlen=self.memory.maxlen)

    @torch.no_grad()
    def act(self, state: State, latents: Tensor | None = None) -> Tensor:
        """One action [A] for a batch-of-one ``state``, with θ [1, M, K] where the model uses it."""
        return self.act_batch(state, latents)[0]

    @torch.no_grad()
    def act_batch(self, state: State, latents: Tensor | None = None) -> Tensor:
        """One action per episode [E, A] for a batch of ``E`` states, θ [E, M, K]: ``E`` searches,
        every candidate of every episode imagined in one rollout per CEM iteration."""
        E = state.attrs.shape[0]
        H, A, N = self.s.horizon, self.model.spec.action_size, self.s.samples
        if self.plan is not None and self.plan.shape[0] != E:
            raise ValueError(f"{E} states for a plan of {self.plan.shape[0]} episodes; call keep() when episodes end")
        model = self.model
        tiled = State(*(x.repeat_interleave(N, 0) for x in (state.attrs, state.cls, state.present, state.agent)))
        discount = self.gamma ** torch.arange(H, dtype=torch.float32)
        phi0 = None
        if self.potential is not None:
            phi0 = self.potential(state.attrs, state.cls, state.present, state.agent, model.state_reward(state))
            phi0 = phi0.repeat_interleave(N)[:, None]
        hidden = h = self.warm_context(latents).hidden if self.memory else None
        if h is not None:  # [E · rows, ...] per real state, one copy per candidate
            rows = h.shape[0] // E
            hidden = h.reshape(E, 1, rows, *h.shape[1:]).expand(E, N, rows, *h.shape[1:]).reshape(-1, *h.shape[1:])
        lat = None if latents is None else latents.repeat_interleave(N, 0)

        def score(actions: Tensor) -> Tensor:  # [E, N, H, A] -> [E, N]: each candidate's imagined return
            ctx: Context = model.start_context(lat)
            ctx.hidden = hidden
            attrs, rewards, agents = model.rollout(tiled, actions.reshape(E * N, H, A), ctx)
            if self.outcome is not None:  # success until the first predicted end; a failure costs 1
                return self._sparse_return(tiled, attrs, agents, discount).reshape(E, N)
            r = (rewards * tiled.present[:, None]).sum(-1)  # [E·N, H]
            if self.potential is not None:  # r_h + w (γ Φ(s_{h+1}) − Φ(s_h)), policy/shaping.py
                phi = self.potential(attrs, tiled.cls[:, None], tiled.present[:, None], agents, rewards)
                before = torch.cat([phi0, phi[:, :-1]], 1)
                r = potential(r, phi, before, self.reach, self.gamma)
            return (r * discount).sum(-1).reshape(E, N)

        if self.s.pick_scale > 0:  # one pick-and-place whose pick is an object (Stacking)
            picks = object_xy(model.spec, state.attrs, state.cls, self.s.pick_scale)
            action = cem_pick_place(score, picks, state.present.bool(), self.s, self.generator)[:, 0]
        elif self.discrete:  # self.plan holds the categoricals; the move is the likeliest first one
            warm = None if self.plan is None else torch.cat([self.plan[:, 1:], torch.full((E, 1, A), 1.0 / A)], 1)
            self.plan = cem_discrete(score, H, A, self.s, self.generator, warm, batch=E)
            action = torch.nn.functional.one_hot(self.plan[:, 0].argmax(-1), A).float()
        else:
            warm = None if self.plan is None else torch.cat([self.plan[:, 1:], torch.zeros(E, 1, A)], 1)
            self.plan = cem(score, H, A, self.s, self.generator, warm, batch=E)
            action = self.plan[:, 0]
        if self.memory.maxlen:
            self.memory.append((state, action))
        return action

    def _sparse_return(self, start: State, attrs: Tensor, agents: Tensor, discount: Tensor) -> Tensor:
        """``[E·N]``: Σ_h γ^h (P(success) − P(failure)) of step h, while no earlier step has ended."""
        B, H = attrs.shape[:2]
        rep = lambda v: v[:, None].expand(B, H, *v.shape[1:]).flatten(0, 1)  # noqa: E731
        states = State(attrs.flatten(0, 1), rep(start.cls), rep(start.present), agents.flatten(0, 1))
        p_s, p_f = (p.view(B, H) for p in self.outcome(states))
        ended = torch.cat([torch.zeros(B, 1), (p_s + p_f).clamp(max=1)[:, :-1]], 1)
        alive = (1 - ended).cumprod(1)
        return (alive * (p_s - p_f) * discount).sum(-1)


def _rows(state: State, rows: Tensor) -> State:
    return State(state.attrs[rows], state.cls[rows], state.present[rows], state.agent[rows])


class SimulatorPlanner:
    """CEM through the true simulator: every candidate is played out in the env itself from a snapshot
    (``env.snapshot`` / ``restore``). What this solves, MPC through a perfect world model would: it is
    the planner's ceiling beside the learned models'. ``act`` plans from the env's current state."""

    def __init__(self, env, settings: CEMSettings, seed: int = 0):
        self.base, self.s = env.unwrapped, settings
        self.generator = torch.Generator().manual_seed(seed)
        self.plan: Tensor | None = None

    def reset(self) -> None:
        self.plan = None

    def act(self, _obs=None) -> Tensor:
        base, s = self.base, self.s
        snap = base.snapshot()

        def score(actions: Tensor) -> Tensor:
            values = []
            for sequence in actions.numpy():
                base.restore(snap)
                values.append(sum(base.step(a)[1] for a in sequence))
            return torch.tensor(values)

        A = base.object_spec.action_size
        if s.pick_scale > 0:  # the pick is an object (Stacking): as MPCAgent plans it
            obs = base.symbolic()
            t = {k: torch.from_numpy(np.asarray(v)) for k, v in obs.items()}
            picks = object_xy(base.object_spec, t["objects"][None], t["cls"][None], s.pick_scale)
            plan = cem_pick_place(lambda c: score(c[0])[None], picks, t["present"][None].bool(), s, self.generator)
            first = plan[:, 0]
            base.restore(snap)
            base.release(snap)
            return first
        self.plan = cem(score, s.horizon, A, s, self.generator, self.plan)
        base.restore(snap)
        base.release(snap)
        first = self.plan[0].clone()
        self.plan = torch.cat([self.plan[1:], torch.zeros(1, A)])  # shifted: the next search's start
        return first[None]
