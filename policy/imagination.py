"""Where PPO's experience comes from: a learned world model imagining from real states, or the real env.

Both sources are batched over ``n`` episodes and speak :class:`~policy.networks.Observation`:

* :class:`ImaginedEnv` -- every rollout starts from real states drawn from D_multi episodes, with θ
  inferred from the episode (so the policy sees latents as it will at deployment), and steps the
  world model's ``predict``: dynamics and per-object rewards (D.2.4);
* :class:`RealEnv` -- gymnasium envs stepped one by one, for the "no imagination" option (Table A9).
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np
import torch
from torch import Tensor

from envs.spec import ObjectBatch
from policy.networks import Observation
from policy.shaping import ReachPotential, dense
from worldmodel.base import Context, State, WorldModel


class Source(Protocol):
    """A batch of ``n`` episodes the learner can reset and step."""

    n: int

    def reset(self) -> Observation: ...

    def step(self, action: Tensor) -> tuple[Observation, Tensor, Tensor, Tensor]:
        """Next observations, rewards [n], terminated [n] (no bootstrap), truncated [n] (bootstrap)."""
        ...


class StartPool:
    """Real start states, every ``stride`` steps of real episodes, with the θ a model reads off each episode.

    θ is constant in an episode, so it is inferred from the whole real trajectory the start comes from,
    as adaptation infers it from other trajectories of the same objects; starts at t = 0 are included,
    so the policy learns to act from where a real episode begins.
    """

    def __init__(self, model: WorldModel, episodes: list[ObjectBatch], stride: int = 1):
        parts = []
        model.eval()
        with torch.no_grad():
            for ep in episodes:
                theta = model.context_latents(ep)  # [E, M, K] or None
                for t in range(0, max(ep.attrs.shape[1] - 1, 1), stride):  # a one-step window: its start
                    s = State.at(ep, t)
                    parts.append(Observation(s.attrs, s.cls, s.present, s.agent, theta))
        self.obs = Observation.cat(parts)
        self.size = self.obs.attrs.shape[0]
        # the real gripper is clipped to its workspace, which a learned model does not know: imagined
        # agent states are held to the range the real episodes visited
        agents = torch.cat([ep.agent.flatten(0, 1) for ep in episodes])
        self.agent_low, self.agent_high = agents.min(0).values, agents.max(0).values

    def clamp_agent(self, agent: Tensor) -> Tensor:
        """An imagined agent state held to the range the real episodes visited."""
        return torch.maximum(torch.minimum(agent, self.agent_high), self.agent_low)

    def sample(self, n: int, generator: torch.Generator) -> Observation:
        """``n`` start states drawn uniformly (with replacement)."""
        return self.obs.index(torch.randint(self.size, (n,), generator=generator))


class ImaginedEnv:
    """``n`` imagined episodes of ``horizon`` steps, all restarted together from the start pool.

    ``episodic``: the learner resets it at the start of every iteration, so an iteration is exactly
    one imagined episode per start and a resumed run replays the same starts.

    The reward is the sum of the model's per-object rewards over present objects (r = Σ r_i, A1),
    plus ``reach`` × Φ(s′), PPO's dense reach shaping (:mod:`policy.shaping`), where that is on; an
    imagined episode is truncated at the horizon, so the learner bootstraps from its value there.

    With an ``outcome`` head (a sparse task: :mod:`worldmodel.outcome`) the reward is 1 where the
    head says the step succeeds, and an episode ends where it says the step succeeds or fails; that
    episode restarts from a new real start (its recurrent state cleared) and runs on to the horizon.
    """

    episodic = True

    def __init__(
        self,
        model: WorldModel,
        pool: StartPool,
        n: int,
        horizon: int,
        seed: int = 0,
        reach: float = 0.0,
        reach_threshold: float = 0.05,
        outcome: Any = None,
    ):
        self.model, self.pool, self.n, self.horizon = model.eval(), pool, n, horizon
        self.outcome = outcome
        self.generator = torch.Generator().manual_seed(seed)
        self.reach = reach
        self.potential = ReachPotential(model.spec, reach_threshold) if reach else None
        self._state: State | None = None
        self._latents: Tensor | None = None
        self._ctx: Context | None = None
        self._t = 0

    @torch.no_grad()
    def reset(self) -> Observation:
        obs = self.pool.sample(self.n, self.generator)
        self._state = State(obs.attrs, obs.cls, obs.present, obs.agent)  # the model steps plain states
        self._latents = obs.latents
        self._ctx = self.model.start_context(obs.latents)
        self._t = 0
        return obs

    @torch.no_grad()
    def step(self, action: Tensor) -> tuple[Observation, Tensor, Tensor, Tensor]:
        assert self._state is not None and self._ctx is not None, "reset() first"
        action = action.clamp(-1, 1)
        state, rewards, self._ctx = self.model.predict(self._state, action, self._ctx)
        state.agent = self.pool.clamp_agent(state.agent)
        self._state = state
        self._t += 1
        terminal = torch.zeros(self.n, dtype=torch.bool)
        if self.outcome is not None:  # a sparse task: the learned reward and termination
            p_success, p_failure = self.outcome(state)
            reward = (p_success > 0.5).float()
            terminal = (p_success > 0.5) | (p_failure > 0.5)
        else:
            reward = (rewards * state.present).sum(-1)
        if self.potential is not None:  # reach shaping (policy/shaping.py)
            phi = self.potential(state.attrs, state.cls, state.present, state.agent, rewards)
            reward = dense(reward, phi, self.reach)
        done = torch.full((self.n,), self._t >= self.horizon)
        obs = Observation(state.attrs, state.cls, state.present, state.agent, self._latents)
        self.final = obs
        if terminal.any() and not done.all():
            obs = self._restart(terminal)
        return obs, reward, terminal, done & ~terminal

    def _restart(self, rows: Tensor) -> Observation:
        """Episodes ``rows`` (ended) begin again from new real starts, their recurrent state zeroed."""
        k = int(rows.sum())
        fresh = self.pool.sample(k, self.generator)
        st = self._state
        attrs, cls, present, agent = st.attrs.clone(), st.cls.clone(), st.present.clone(), st.agent.clone()
        attrs[rows], cls[rows], present[rows], agent[rows] = fresh.attrs, fresh.cls, fresh.present, fresh.agent
        self._state = State(attrs, cls, present, agent)
        if self._latents is not None and fresh.latents is not None:
            self._latents = self._latents.clone()
            self._latents[rows] = fresh.latents
            self._ctx.latents = self._latents
        h = self._ctx.hidden
        if isinstance(h, Tensor):  # [B·M, …] or [B, M, …]: B leads either way
            h = h.clone(memory_format=torch.contiguous_format)
            h.view(self.n, -1)[rows] = 0.0
            self._ctx.hidden = h
        return Observation(attrs, cls, present, agent, self._latents)

    def state_dict(self) -> dict[str, Any]:
        return {"generator": self.generator.get_state()}

    def load_state_dict(self, d: dict[str, Any]) -> None:
        self.generator.set_state(d["generator"])


def observation(sym: dict[str, np.ndarray], latents: Tensor | None = None) -> Observation:
    """One env's symbolic observation as a batch of one."""
    return Observation(
        torch.from_numpy(sym["objects"])[None],
        torch.from_numpy(sym["cls"]).long()[None],
        torch.from_numpy(sym["present"]).bool()[None],
        torch.from_numpy(sym["agent"])[None],
        latents,
    )


class RealEnv:
    """``n`` real envs stepped in turn, reset when an episode ends (no imagination, Table A9).

    ``potential`` and ``reach``: the same reach shaping as :class:`ImaginedEnv`'s, on the env's own
    per-object rewards, so "no imagination" differs from imagination in where experience comes from
    and in nothing else.
    """

    def __init__(self, make_env: list[Any], seed: int = 0, potential: ReachPotential | None = None, reach: float = 0.0):
        self.envs = [m() for m in make_env]
        self.n = len(self.envs)
        self.seed = seed
        self.episodes = 0
        self.potential = potential if reach else None
        self.reach = reach
        self._obs: list[Observation] = []

    def _phi_of(self, obs: Observation, rewards: np.ndarray) -> float:
        assert self.potential is not None
        r = torch.as_tensor(np.asarray(rewards, np.float32))[None]
        return float(self.potential(obs.attrs, obs.cls, obs.present, obs.agent, r)[0])

    def _reset(self, k: int) -> Observation:
        sym, _ = self.envs[k].reset(seed=self.seed * 100_003 + self.episodes)
        self.episodes += 1
        return observation(sym)

    def reset(self) -> Observation:
        self._obs = [self._reset(k) for k in range(self.n)]
        return Observation.cat(self._obs)

    def step(self, action: Tensor) -> tuple[Observation, Tensor, Tensor, Tensor]:
        rewards, term, trunc, finals = [], [], [], []
        for k, env in enumerate(self.envs):
            sym, r, te, tr, info = env.step(action[k].numpy())
            finals.append(observation(sym))
            if self.potential is not None:  # reach shaping (policy/shaping.py)
                r = dense(float(r), self._phi_of(finals[-1], info["rewards"]), self.reach)
            rewards.append(r)
            term.append(te)
            trunc.append(tr)
            self._obs[k] = self._reset(k) if te or tr else finals[-1]
        self.final = Observation.cat(finals)
        return (
            Observation.cat(self._obs),
            torch.tensor(rewards, dtype=torch.float32),
            torch.tensor(term),
            torch.tensor(trunc),
        )

    def state_dict(self) -> dict[str, Any]:
        return {"episodes": self.episodes}

    def load_state_dict(self, d: dict[str, Any]) -> None:
        self.episodes = d["episodes"]
