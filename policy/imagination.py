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
from policy.networks import Observation, pad_slots
from policy.shaping import ReachForm, ReachPotential, shape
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

    def __init__(
        self, model: WorldModel, episodes: list[ObjectBatch], stride: int = 1, members: list[WorldModel] | None = None
    ):
        parts, actions = [], []
        members = members or []
        member_theta: list[list[Tensor | None]] = [[] for _ in members]
        model.eval()
        with torch.no_grad():
            for ep in episodes:
                theta = model.context_latents(ep)  # [E, M, K] or None
                others = [m.eval().context_latents(ep) for m in members]  # each member reads its own θ
                for t in range(0, ep.attrs.shape[1] - 1, stride):
                    s = State.at(ep, t)
                    parts.append(Observation(s.attrs, s.cls, s.present, s.agent, theta))
                    actions.append(ep.actions[:, t])
                    for k, th in enumerate(others):
                        member_theta[k].append(th)
        self.obs = Observation.cat(parts)
        self.member_latents = [_cat_latents(th, self.obs.attrs.shape[1]) for th in member_theta]
        """θ of the start states as each further ensemble member reads them (None for a member without θ)"""
        self.actions = torch.cat(actions)  # the behaviour policy's action in each start state
        self.size = self.obs.attrs.shape[0]
        # the real gripper is clipped to its workspace, which a learned model does not know: imagined
        # agent states are held to the range the real episodes visited
        agents = torch.cat([ep.agent.flatten(0, 1) for ep in episodes])
        self.agent_low, self.agent_high = agents.min(0).values, agents.max(0).values

    def clamp_agent(self, agent: Tensor) -> Tensor:
        """An imagined agent state held to the range the real episodes visited."""
        return torch.maximum(torch.minimum(agent, self.agent_high), self.agent_low)

    def sample_index(self, n: int, generator: torch.Generator) -> Tensor:
        return torch.randint(self.size, (n,), generator=generator)

    def sample(self, n: int, generator: torch.Generator) -> Observation:
        return self.obs.index(self.sample_index(n, generator))


def _cat_latents(parts: list[Tensor | None], slots: int) -> Tensor | None:
    """Per-episode θ [E, M, K] repeated per start, padded to ``slots`` objects as ``Observation.cat`` pads."""
    if not parts or parts[0] is None:
        return None
    return torch.cat([pad_slots(p, slots) for p in parts])


class ImaginedEnv:
    """``n`` imagined episodes of ``horizon`` steps, all restarted together from the start pool.

    ``episodic``: the learner resets it at the start of every iteration, so an iteration is exactly
    one imagined episode per start and a resumed run replays the same starts.

    The reward is the sum of the model's per-object rewards over present objects (r = Σ r_i, A1),
    plus ``reach`` × the reach shaping of :mod:`policy.shaping` (of form ``form``) where that is on;
    an imagined episode is truncated at the horizon, so the learner bootstraps from its value there.

    ``members`` (not in the paper): further world models of the same data, an ensemble with ``model``.
    Every member predicts each step from the shared state with its own θ and recurrent context, a
    member drawn per episode and step supplies the next state and reward (as MBPO does), and the
    reward loses ``disagreement`` × the members' spread (MOPO's penalty): the largest, over the present
    objects and the agent, of the norm of the per-dim std of their normalised next states. A policy
    that steers into states where the models disagree, which is where a single model's errors are
    there to exploit, pays for it.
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
        gamma: float = 1.0,
        form: ReachForm = "potential",
        reach_bonus: float = 0.0,
        members: list[WorldModel] | None = None,
        disagreement: float = 0.0,
    ):
        self.model, self.pool, self.n, self.horizon = model.eval(), pool, n, horizon
        self.members = [m.eval() for m in members or []]
        if len(pool.member_latents) != len(self.members):
            raise ValueError(
                f"the start pool has θ for {len(pool.member_latents)} further members, the ensemble {len(self.members)}"
            )
        self.disagreement = disagreement
        self._spread_sum = 0.0
        self._member_ctx: list[Context] = []
        self.generator = torch.Generator().manual_seed(seed)
        self.reach, self.gamma, self.form = reach, gamma, form
        self.potential = ReachPotential(model.spec, reach_threshold, reach_bonus) if reach else None
        self._state: State | None = None
        self._latents: Tensor | None = None
        self._ctx: Context | None = None
        self._phi: Tensor | None = None
        self._t = 0

    def _potential(self, state: State, rewards: Tensor) -> Tensor:
        assert self.potential is not None
        return self.potential(state.attrs, state.cls, state.present, state.agent, rewards)

    @torch.no_grad()
    def reset(self) -> Observation:
        idx = self.pool.sample_index(self.n, self.generator)
        obs = self.pool.obs.index(idx)
        self._state = State(obs.attrs, obs.cls, obs.present, obs.agent)  # the model steps plain states
        self._latents = obs.latents
        self._ctx = self.model.start_context(obs.latents)
        self._member_ctx = [
            m.start_context(None if th is None else th[idx]) for m, th in zip(self.members, self.pool.member_latents)
        ]
        self._spread_sum = 0.0
        if self.potential is not None:
            self._phi = self._potential(self._state, self.model.state_reward(self._state))
        self._t = 0
        return obs

    @torch.no_grad()
    def step(self, action: Tensor) -> tuple[Observation, Tensor, Tensor, Tensor]:
        assert self._state is not None and self._ctx is not None, "reset() first"
        action = action.clamp(-1, 1)
        state, rewards, self._ctx = self.model.predict(self._state, action, self._ctx)
        penalty = None
        if self.members:
            state, rewards, penalty = self._ensemble_step(state, rewards, action)
        state.agent = self.pool.clamp_agent(state.agent)
        self._state = state
        self._t += 1
        reward = (rewards * state.present).sum(-1)
        if self.potential is not None:  # reach shaping (policy/shaping.py)
            phi = self._potential(state, rewards)
            reward = shape(reward, phi, self._phi, self.reach, self.gamma, self.form)
            self._phi = phi
        if penalty is not None:
            reward = reward - self.disagreement * penalty
            self._spread_sum += float(penalty.mean())
        done = torch.full((self.n,), self._t >= self.horizon)
        obs = Observation(state.attrs, state.cls, state.present, state.agent, self._latents)
        self.final = obs
        return obs, reward, torch.zeros(self.n, dtype=torch.bool), done

    @property
    def spread(self) -> float:
        """The members' mean spread so far in the episode (0 without members)."""
        return self._spread_sum / max(self._t, 1)

    def _ensemble_step(self, own: State, own_rewards: Tensor, action: Tensor) -> tuple[State, Tensor, Tensor]:
        """Every member's next state from the shared one; the one of a member drawn per episode, its
        per-object rewards, and the members' spread [n]."""
        assert self._state is not None
        states, rewards = [own], [own_rewards]
        for k, m in enumerate(self.members):
            s, r, self._member_ctx[k] = m.predict(self._state, action, self._member_ctx[k])
            states.append(s)
            rewards.append(r)
        cls, present = own.cls, own.present
        norm = self.model.norm
        x = torch.stack([norm.states(s.attrs, cls) for s in states])  # [K, n, M, D] normalised
        g = torch.stack([norm.agent(s.agent) for s in states])  # [K, n, G]
        objects = (x.std(0, unbiased=False).norm(dim=-1) * present).amax(-1)  # [n]
        spread = torch.maximum(objects, g.std(0, unbiased=False).norm(dim=-1))
        pick = torch.randint(len(states), (self.n,), generator=self.generator)
        rows = torch.arange(self.n)
        attrs = torch.stack([s.attrs for s in states])[pick, rows]
        agent = torch.stack([s.agent for s in states])[pick, rows]
        return State(attrs, cls, present, agent), torch.stack(rewards)[pick, rows], spread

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

    ``potential``, ``reach`` and ``form``: the same reach shaping as :class:`ImaginedEnv`'s, on the env's
    own per-object rewards, so "no imagination" differs from imagination in where experience comes
    from and in nothing else.
    """

    def __init__(
        self,
        make_env: list[Any],
        seed: int = 0,
        potential: ReachPotential | None = None,
        reach: float = 0.0,
        gamma: float = 1.0,
        form: ReachForm = "potential",
    ):
        self.envs = [m() for m in make_env]
        self.n = len(self.envs)
        self.seed = seed
        self.episodes = 0
        self.potential = potential if reach else None
        self.reach, self.gamma, self.form = reach, gamma, form
        self._obs: list[Observation] = []
        self._phi: list[float] = []

    def _phi_of(self, obs: Observation, rewards: np.ndarray) -> float:
        assert self.potential is not None
        r = torch.as_tensor(np.asarray(rewards, np.float32))[None]
        return float(self.potential(obs.attrs, obs.cls, obs.present, obs.agent, r)[0])

    def _reset(self, k: int) -> Observation:
        sym, info = self.envs[k].reset(seed=self.seed * 100_003 + self.episodes)
        self.episodes += 1
        obs = observation(sym)
        if self.potential is not None:
            self._phi[k] = self._phi_of(obs, info["rewards"])
        return obs

    def reset(self) -> Observation:
        self._phi = [0.0] * self.n
        self._obs = [self._reset(k) for k in range(self.n)]
        return Observation.cat(self._obs)

    def step(self, action: Tensor) -> tuple[Observation, Tensor, Tensor, Tensor]:
        rewards, term, trunc, finals = [], [], [], []
        for k, env in enumerate(self.envs):
            sym, r, te, tr, info = env.step(action[k].numpy())
            finals.append(observation(sym))
            if self.potential is not None:  # reach shaping (policy/shaping.py)
                phi = self._phi_of(finals[-1], info["rewards"])
                r = shape(float(r), phi, self._phi[k], self.reach, self.gamma, self.form)
                self._phi[k] = phi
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
