"""A goal-conditioned entity actor-critic: TD3 with hindsight goal relabelling over object sets.

The second learner beside the paper's PPO (docs/deviations.md). PPO with a sparse success and a
20-step imagined horizon does not find pushes; the methods that solve multi-object pushing learn
off-policy with relabelled goals and attention over objects. This one:

* **entity networks** (:class:`EntityActor`, :class:`EntityCritic`): every object is a token (its
  normalised attributes, class, θ, its position and goal relative to the agent's), the agent state
  another; a self-attention block over them and a readout of the agent token and the objects' mean
  give the action (tanh) or Q. Any object count, any order: the unseen-count splits run as they are.
* **segments** (:class:`SegmentBuffer`): a source (imagined branches from real states through a world
  model, or real envs) is stepped ``horizon`` steps at a time; each segment is stored whole, with
  where each transition's episode ends inside it, so a relabelled goal is one its own episode reached.
* **hindsight relabelling**: with probability ``relabel`` every object's goal is replaced by what it
  achieved at a later step of the same episode (HER's *future*), and the reward is recomputed from the
  goals: minus the share of objects off their goal (:class:`~envs.goals.GoalColumns`).
* **TD3** (twin critics, target policy smoothing, delayed actor, Polyak targets), targets clipped to
  the reward's range [−1/(1−γ), 0], no terminal states (a goal-conditioned task is continuing);
  with ``factored`` one value per object for its own reward (the task's reward is their sum, A1).
* **the datasets** (``add_data``): the world models' real trajectories, relabelled like the rest, are
  a share ``data`` of every batch, and the actor imitates their actions where the critic rates them
  above its own (``bc``, Q-filtered cloning): a random start rarely meets a contact, the data do.

docs/deviations.md (rows 51–53) gives what each part changed, measured.
"""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from envs.goals import GoalColumns
from envs.spec import EnvSpec, ObjectBatch
from policy.config import HERSettings
from policy.imagination import Source
from policy.networks import Observation, pad_slots
from worldmodel.base import position_columns


# ------------------------------------------------------------------------------ networks
class ObjectTokens(nn.Module):
    """Observation → object tokens ``[B, M, d]`` and an agent row ``[B, G]``, normalised with the world
    model's statistics; each object's goal offset and position relative to the agent are in its row,
    at ``scale`` env units, since normalised attributes leave centimetres too small to act on."""

    def __init__(self, spec: EnvSpec, n_latents: int, norm: Any, scale: float):
        super().__init__()
        C, D, G = spec.n_classes, spec.D, spec.agent_size
        self.n_classes, self.n_latents, self.scale = C, n_latents, float(scale)
        self.goals = GoalColumns.of(spec)
        self.register_buffer("position_columns", position_columns(spec), persistent=False)
        self.register_buffer("mean", torch.zeros(C, D) if norm is None else norm.mean.clone())
        self.register_buffer("std", torch.ones(C, D) if norm is None else norm.std.clone())
        self.register_buffer("agent_mean", torch.zeros(G) if norm is None else norm.agent_mean.clone())
        self.register_buffer("agent_std", torch.ones(G) if norm is None else norm.agent_std.clone())
        self.d_obj = D + C + n_latents + self.position_columns.shape[1] + self.goals.width
        self.d_agent = G

    def forward(self, obs: Observation) -> tuple[Tensor, Tensor]:
        cls = obs.cls.long()
        x = (obs.attrs - self.mean[cls]) / self.std[cls]
        parts = [x, F.one_hot(cls, self.n_classes).to(x.dtype)]
        if self.n_latents:
            if obs.latents is None:
                raise ValueError("this policy reads θ: the observation needs latents [B, M, K]")
            parts.append(obs.latents)
        cols = self.position_columns[cls]
        position = obs.attrs.gather(-1, cols)
        parts.append((position - obs.agent[:, None, : cols.shape[-1]]) / self.scale)
        offset = self.goals.desired_goals(obs.attrs, cls) - self.goals.achieved_goals(obs.attrs, cls)
        parts.append(offset / self.scale)
        return torch.cat(parts, -1), (obs.agent - self.agent_mean) / self.agent_std


class EntityEncoder(nn.Module):
    """Tokens of the agent and the objects → one vector: a self-attention block (pre-norm, residual)
    over them, then the agent token beside the present objects' mean (``[B, 2·embed]``)."""

    def __init__(self, d_obj: int, d_agent: int, embed: int, heads: int):
        super().__init__()
        self.obj = nn.Sequential(nn.Linear(d_obj, embed), nn.ReLU(), nn.Linear(embed, embed))
        self.agent = nn.Sequential(nn.Linear(d_agent, embed), nn.ReLU(), nn.Linear(embed, embed))
        if embed % heads:
            raise ValueError(f"policy.her: embed ({embed}) must be a multiple of heads ({heads})")
        self.heads = heads
        self.norm1, self.norm2 = nn.LayerNorm(embed), nn.LayerNorm(embed)
        self.qkv = nn.Linear(embed, 3 * embed)
        self.out = nn.Linear(embed, embed)
        self.ff = nn.Sequential(nn.Linear(embed, 2 * embed), nn.ReLU(), nn.Linear(2 * embed, embed))

    def attend(self, h: Tensor, keep: Tensor) -> Tensor:
        """Multi-head self-attention over a few tokens, written out: for sets of a handful of objects it
        costs a fifth of ``nn.MultiheadAttention``'s kernels on a CPU."""
        B, T, E = h.shape
        q, k, v = self.qkv(h).view(B, T, 3, self.heads, E // self.heads).unbind(2)  # [B, T, H, d]
        score = torch.einsum("bthd,bshd->bhts", q, k) / (E // self.heads) ** 0.5
        alpha = score.masked_fill(~keep[:, None, None, :], float("-inf")).softmax(-1)
        return self.out(torch.einsum("bhts,bshd->bthd", alpha, v).reshape(B, T, E))

    def encode(self, x: Tensor, g: Tensor, present: Tensor) -> Tensor:
        """The tokens after the attention block: ``[B, 1 + M, E]``, the agent's first."""
        h = torch.cat([self.agent(g)[:, None], self.obj(x)], 1)
        keep = torch.cat([torch.ones_like(present[:, :1]), present], 1)  # the agent token is always there
        h = h + self.attend(self.norm1(h), keep)
        return h + self.ff(self.norm2(h))

    def forward(self, x: Tensor, g: Tensor, present: Tensor) -> Tensor:
        h = self.encode(x, g, present)
        objs = h[:, 1:] * present[..., None]
        mean = objs.sum(1) / present.sum(1, keepdim=True).clamp(min=1)
        return torch.cat([h[:, 0], mean], -1)


def head(d_in: int, hidden: list[int], out: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    for h in hidden:
        layers += [nn.Linear(d_in, h), nn.ReLU()]
        d_in = h
    layers.append(nn.Linear(d_in, out))
    return nn.Sequential(*layers)


class EntityActor(nn.Module):
    """The deterministic policy μ(s, g) over an object set; ``act`` is what deployment calls."""

    def __init__(self, spec: EnvSpec, n_latents: int, s: HERSettings, norm: Any = None):
        super().__init__()
        if not spec.continuous_actions:
            raise ValueError(f"the HER learner needs continuous actions; spec {spec.name!r} has discrete moves")
        self.n_latents = n_latents
        self.tokens = ObjectTokens(spec, n_latents, norm, s.scale)
        self.encoder = EntityEncoder(self.tokens.d_obj, self.tokens.d_agent, s.embed, s.heads)
        self.mu = head(2 * s.embed, s.hidden, spec.action_size)

    def forward(self, obs: Observation) -> Tensor:
        x, g = self.tokens(obs)
        return torch.tanh(self.mu(self.encoder(x, g, obs.present.bool())))

    @torch.no_grad()
    def act(self, obs: Observation, deterministic: bool = True) -> Tensor:
        return self(obs)


class EntityCritic(nn.Module):
    """Twin Q(s, g, a) over an object set; the action joins the agent token and every object token.

    ``factored``: one value per object, Q_i, read off that object's token beside the agent's, for its own
    reward (on its goal or not): the task's reward is the objects' sum (A1), so its value is the sum of
    theirs, and each object's success is a learning signal of its own. Otherwise one Q of the pooled set.
    """

    def __init__(self, spec: EnvSpec, n_latents: int, s: HERSettings, norm: Any = None):
        super().__init__()
        self.factored = s.factored
        self.tokens = ObjectTokens(spec, n_latents, norm, s.scale)
        A = spec.action_size
        self.encoders = nn.ModuleList(
            EntityEncoder(self.tokens.d_obj + A, self.tokens.d_agent + A, s.embed, s.heads) for _ in range(2)
        )
        self.qs = nn.ModuleList(head(2 * s.embed, s.hidden, 1) for _ in range(2))

    def forward(self, obs: Observation, action: Tensor) -> tuple[Tensor, Tensor]:
        """Q1, Q2: ``[B, M]`` per object (factored; 0 in empty slots), else ``[B]``."""
        x, g = self.tokens(obs)
        present = obs.present.bool()
        x = torch.cat([x, action[:, None].expand(-1, x.shape[1], -1)], -1)
        g = torch.cat([g, action], -1)
        if not self.factored:
            q1, q2 = (q(enc(x, g, present)).squeeze(-1) for enc, q in zip(self.encoders, self.qs))
            return q1, q2
        out = []
        for enc, q in zip(self.encoders, self.qs):
            h = enc.encode(x, g, present)
            pair = torch.cat([h[:, :1].expand(-1, h.shape[1] - 1, -1), h[:, 1:]], -1)
            out.append(q(pair).squeeze(-1) * present)
        return out[0], out[1]


# ------------------------------------------------------------------------------ replay
class SegmentBuffer:
    """A ring of ``capacity`` segments of ``H`` transitions with ``M`` object slots.

    Per segment: the states ``s_t`` and the states the steps led to ``s′_t`` (an episode that ended at
    step t restarts at t + 1, so ``s′_t`` is not ``s_{t+1}`` there), the actions, and per transition
    the last step of its own episode inside the segment (``end``), which bounds the relabelled goals.
    """

    def __init__(self, capacity: int, H: int, M: int, D: int, G: int, A: int, K: int):
        self.capacity, self.H, self.M = capacity, H, M
        self.attrs = torch.zeros(capacity, H, M, D)
        self.next_attrs = torch.zeros(capacity, H, M, D)
        self.agent = torch.zeros(capacity, H, G)
        self.next_agent = torch.zeros(capacity, H, G)
        self.actions = torch.zeros(capacity, H, A)
        self.end = torch.zeros(capacity, H, dtype=torch.long)
        self.cls = torch.zeros(capacity, M, dtype=torch.long)
        self.present = torch.zeros(capacity, M, dtype=torch.bool)
        self.latents = torch.zeros(capacity, M, K) if K else None
        self.size, self.cursor = 0, 0

    def add(self, states: list[Observation], actions: Tensor, nexts: list[Observation], episode_end: Tensor) -> None:
        """One segment per source episode: ``states``/``nexts`` H observations of n rows, ``actions``
        ``[H, n, A]``, ``episode_end [H, n]`` (true where the step ended its episode). The object set
        must stay the same along a segment (every source here keeps it)."""
        H, n = actions.shape[:2]
        if H != self.H:
            raise ValueError(f"segment of {H} steps, buffer of {self.H}")
        rows = (self.cursor + torch.arange(n)) % self.capacity
        for t in range(H):
            s, s2 = states[t], nexts[t]
            self.attrs[rows, t] = pad_slots(s.attrs, self.M)
            self.next_attrs[rows, t] = pad_slots(s2.attrs, self.M)
            self.agent[rows, t], self.next_agent[rows, t] = s.agent, s2.agent
        self.actions[rows] = actions.transpose(0, 1)
        # end[t]: the first t' ≥ t whose step ended the episode (else the segment's last step)
        end = torch.full((n,), H - 1)
        ends = torch.empty(H, n, dtype=torch.long)
        for t in reversed(range(H)):
            end = torch.where(episode_end[t], torch.full_like(end, t), end)
            ends[t] = end
        self.end[rows] = ends.T
        self.cls[rows] = pad_slots(states[0].cls, self.M)
        self.present[rows] = pad_slots(states[0].present, self.M)
        if self.latents is not None:
            self.latents[rows] = pad_slots(states[0].latents, self.M)
        self.cursor = int((self.cursor + n) % self.capacity)
        self.size = min(self.size + n, self.capacity)

    def add_episodes(self, episodes: ObjectBatch, latents: Tensor | None = None) -> None:
        """Real trajectories (``attrs [E, T, M, D]``, ``actions [E, T, A]``; transition t is s^t, a^t →
        s^{t+1}) cut into segments of ``H`` transitions, each segment one episode; ``latents [E, M, K]``
        as a model reads them off each trajectory."""
        E, T = episodes.attrs.shape[:2]
        cls, present = episodes.cls.long(), episodes.present.bool()

        def at(t: int) -> Observation:
            return Observation(episodes.attrs[:, t], cls, present, episodes.agent[:, t], latents)

        for t0 in range(0, T - self.H, self.H):
            states = [at(t) for t in range(t0, t0 + self.H)]
            nexts = [at(t + 1) for t in range(t0, t0 + self.H)]
            ended = torch.zeros(self.H, E, dtype=torch.bool)
            ended[-1] = True
            self.add(states, episodes.actions[:, t0 : t0 + self.H].transpose(0, 1).float(), nexts, ended)

    def indices(self, batch: int, generator: torch.Generator) -> tuple[Tensor, Tensor, Tensor]:
        """``batch`` transitions (segment i, step t) and for each a step t ≤ t' ≤ end of its own episode,
        whose s′ is what the objects achieved (HER's *future*)."""
        i = torch.randint(self.size, (batch,), generator=generator)
        t = torch.randint(self.H, (batch,), generator=generator)
        u = torch.rand(batch, generator=generator)
        future = t + (u * (self.end[i, t] - t + 1).float()).long().clamp(max=self.H - 1)
        return i, t, future

    def sample(
        self, batch: int, relabel: float, goals: GoalColumns, generator: torch.Generator
    ) -> tuple[Observation, Tensor, Observation, Tensor]:
        """``batch`` transitions (s, a, s′, r), a share ``relabel`` of them with hindsight goals; ``r [B, M]``
        is each object's reward at s′ (−1 off its goal, 0 on it or an empty slot)."""
        i, t, future = self.indices(batch, generator)
        cls, present = self.cls[i], self.present[i]
        attrs, next_attrs = self.attrs[i, t], self.next_attrs[i, t]
        swap = torch.rand(batch, generator=generator) < relabel
        if bool(swap.any()):
            new = goals.achieved_goals(self.next_attrs[i, future], cls)
            attrs = torch.where(swap[:, None, None], goals.write_goals(attrs, cls, new), attrs)
            next_attrs = torch.where(swap[:, None, None], goals.write_goals(next_attrs, cls, new), next_attrs)
        lat = None if self.latents is None else self.latents[i]
        s = Observation(attrs, cls, present, self.agent[i, t], lat)
        s2 = Observation(next_attrs, cls, present, self.next_agent[i, t], lat)
        return s, self.actions[i, t], s2, goals.object_rewards(next_attrs, cls, present)

    def state_dict(self) -> dict[str, Any]:
        n = self.size
        keys = ("attrs", "next_attrs", "agent", "next_agent", "actions", "end", "cls", "present")
        d: dict[str, Any] = {k: getattr(self, k)[:n].clone() for k in keys}
        d["latents"] = None if self.latents is None else self.latents[:n].clone()
        return {**d, "size": n, "cursor": self.cursor}

    def load_state_dict(self, d: dict[str, Any]) -> None:
        n = d["size"]
        for k in ("attrs", "next_attrs", "agent", "next_agent", "actions", "end", "cls", "present", "latents"):
            if d[k] is not None:
                getattr(self, k)[:n] = d[k]
        self.size, self.cursor = n, d["cursor"]


# ------------------------------------------------------------------------------ learner
class HER:
    """TD3 + HER over a batched source; ``iteration(source)`` collects one segment per source episode
    (``horizon`` steps, exploring) and makes ``updates`` gradient steps; the state is checkpointable,
    replay included, so an interrupted run resumes where it stopped."""

    def __init__(self, spec: EnvSpec, n_latents: int, s: HERSettings, horizon: int, norm: Any = None, seed: int = 0):
        self.s, self.horizon, self.spec = s, horizon, spec
        self.net = EntityActor(spec, n_latents, s, norm)  # `net`: what the policy stage saves and deploys
        self.critic = EntityCritic(spec, n_latents, s, norm)
        self.actor_target = EntityActor(spec, n_latents, s, norm)
        self.critic_target = EntityCritic(spec, n_latents, s, norm)
        self.actor_target.load_state_dict(self.net.state_dict())
        self.critic_target.load_state_dict(self.critic.state_dict())
        for p in (*self.actor_target.parameters(), *self.critic_target.parameters()):
            p.requires_grad_(False)
        self.actor_opt = torch.optim.Adam(self.net.parameters(), lr=s.lr, foreach=True)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=s.lr, foreach=True)
        self.goals = self.net.tokens.goals
        self.generator = torch.Generator().manual_seed(seed)
        self.buffer: SegmentBuffer | None = None
        self.data: SegmentBuffer | None = None  # real trajectories (the datasets), sampled beside the source's
        self.iterations = self.updates = 0
        self.n_latents = n_latents
        self._obs: Observation | None = None

    # -------------------------------------------------------------- collect
    def explore(self, obs: Observation) -> Tensor:
        """μ(s) with Gaussian noise, and with probability ``random_eps`` a uniform action instead."""
        with torch.no_grad():
            a = self.net(obs)
        a = (a + self.s.noise * torch.randn(a.shape, generator=self.generator)).clamp(-1, 1)
        uniform = torch.rand(a.shape, generator=self.generator) * 2 - 1
        pick = torch.rand(a.shape[0], generator=self.generator) < self.s.random_eps
        return torch.where(pick[:, None], uniform, a)

    @torch.no_grad()
    def collect(self, source: Source) -> dict[str, float]:
        if self._obs is None or getattr(source, "episodic", False):
            self._obs = source.reset()
        states, nexts, actions, ended = [], [], [], []
        for _ in range(self.horizon):
            obs = self._obs
            a = self.explore(obs)
            self._obs, _, te, tr = source.step(a)
            states.append(obs)
            nexts.append(source.final)
            actions.append(a)
            ended.append(te | tr)
        ended[-1] = torch.ones_like(ended[-1])  # a segment's last step bounds its relabelled goals
        if self.buffer is None:
            o = states[0]
            K = 0 if o.latents is None else o.latents.shape[-1]
            M = max(self.spec.max_objects, o.attrs.shape[1])
            self.buffer = SegmentBuffer(
                self.s.buffer, self.horizon, M, o.attrs.shape[-1], o.agent.shape[-1], a.shape[-1], K
            )
        self.buffer.add(states, torch.stack(actions), nexts, torch.stack(ended))
        last = nexts[-1]
        return {"success": float((self.goals.reward(last.attrs, last.cls, last.present) == 0).float().mean())}

    # --------------------------------------------------------------- update
    def add_data(self, episodes: list[ObjectBatch], latents: list[Tensor | None]) -> None:
        """Real trajectories to learn from beside the source's segments (a share ``data`` of every batch):
        the world models' datasets, whose contacts a random start rarely meets."""
        b0 = episodes[0]
        K = 0 if latents[0] is None else latents[0].shape[-1]
        M = max(self.spec.max_objects, *(ep.attrs.shape[2] for ep in episodes))
        n = sum(ep.attrs.shape[0] * ((ep.attrs.shape[1] - 1) // self.horizon) for ep in episodes)
        self.data = SegmentBuffer(
            max(n, 1), self.horizon, M, b0.attrs.shape[-1], b0.agent.shape[-1], b0.actions.shape[-1], K
        )
        for ep, lat in zip(episodes, latents):
            self.data.add_episodes(ep, lat)

    def _batch(self) -> tuple[Observation, Tensor, Observation, Tensor, int]:
        """A batch of transitions: the first ``n_data`` (a share ``data``) from the real trajectories, the
        rest from the source's."""
        s, g = self.s, self.generator
        n_data = round(s.batch * s.data) if self.data is not None and self.data.size else 0
        parts = []
        if n_data:
            parts.append(self.data.sample(n_data, s.relabel, self.goals, g))
        if s.batch - n_data:
            assert self.buffer is not None
            parts.append(self.buffer.sample(s.batch - n_data, s.relabel, self.goals, g))
        if len(parts) == 1:
            return (*parts[0], n_data)
        (o1, a1, n1, r1), (o2, a2, n2, r2) = parts
        return Observation.cat([o1, o2]), torch.cat([a1, a2]), Observation.cat([n1, n2]), torch.cat([r1, r2]), n_data

    def update(self) -> dict[str, float]:
        s, g = self.s, self.generator
        obs, a, nxt, r, n_data = self._batch()
        with torch.no_grad():
            noise = (torch.randn(a.shape, generator=g) * s.target_noise).clamp(-s.noise_clip, s.noise_clip)
            a2 = (self.actor_target(nxt) + noise).clamp(-1, 1)
            q1t, q2t = self.critic_target(nxt, a2)
            present = obs.present.float()
            if not s.factored:  # the task's reward: minus the share of objects off their goal
                r = r.sum(-1) / present.sum(-1).clamp(min=1)
            y = (r + s.gamma * torch.minimum(q1t, q2t)).clamp(-1.0 / (1.0 - s.gamma), 0.0)
        q1, q2 = self.critic(obs, a)
        if s.factored:  # each object's TD error, over the objects present
            critic_loss = (((q1 - y) ** 2 + (q2 - y) ** 2) * present).sum() / present.sum().clamp(min=1)
            q1 = q1.sum(-1) / present.sum(-1).clamp(min=1)  # the task's value, for the filter and the log
        else:
            critic_loss = F.mse_loss(q1, y) + F.mse_loss(q2, y)
        self.critic_opt.zero_grad()
        critic_loss.backward()
        self.critic_opt.step()
        out = {"critic_loss": critic_loss.item(), "q": q1.mean().item()}
        self.updates += 1
        if self.updates % s.policy_delay == 0:
            mu = self.net(obs)
            q_mu = self.critic(obs, mu)[0]
            if s.factored:
                q_mu = q_mu.sum(-1) / obs.present.float().sum(-1).clamp(min=1)
            actor_loss = -q_mu.mean() + s.action_l2 * (mu**2).mean()
            if s.bc and n_data:
                # Q-filtered behaviour cloning (Nair et al. 2018) on the real trajectories' relabelled
                # steps: a recorded action is imitated where the critic rates it above the actor's own
                with torch.no_grad():
                    better = q1[:n_data] > q_mu[:n_data]
                err = ((mu[:n_data] - a[:n_data]) ** 2).sum(-1)
                bc = (err * better).sum() / better.sum().clamp(min=1)
                actor_loss = actor_loss + s.bc * bc
                out["bc_share"] = better.float().mean().item()
            self.actor_opt.zero_grad()
            actor_loss.backward()
            self.actor_opt.step()
            out["actor_loss"] = actor_loss.item()
            with torch.no_grad():
                for net, target in ((self.net, self.actor_target), (self.critic, self.critic_target)):
                    for p, pt in zip(net.parameters(), target.parameters()):
                        pt.lerp_(p, s.tau)
        return out

    def iteration(self, source: Source) -> dict[str, float]:
        """Collect one segment per source episode, then ``updates`` gradient steps."""
        stats: dict[str, float] = self.collect(source)
        sums: dict[str, float] = {}
        counts: dict[str, int] = {}
        for _ in range(self.s.updates):
            for k, v in self.update().items():
                sums[k] = sums.get(k, 0.0) + v
                counts[k] = counts.get(k, 0) + 1
        self.iterations += 1
        stats.update({k: sums[k] / counts[k] for k in sums})
        stats["reward"] = stats["success"]
        stats["iteration"] = self.iterations
        return stats

    def state_dict(self) -> dict[str, Any]:
        return {
            "actor": self.net.state_dict(),
            "critic": self.critic.state_dict(),
            "actor_target": self.actor_target.state_dict(),
            "critic_target": self.critic_target.state_dict(),
            "actor_opt": self.actor_opt.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
            "generator": self.generator.get_state(),
            "iterations": self.iterations,
            "updates": self.updates,
            "buffer": None if self.buffer is None else self.buffer.state_dict(),
            "buffer_shape": None if self.buffer is None else self._buffer_shape(),
        }

    def _buffer_shape(self) -> tuple[int, ...]:
        b = self.buffer
        assert b is not None
        K = 0 if b.latents is None else b.latents.shape[-1]
        return (b.capacity, b.H, b.M, b.attrs.shape[-1], b.agent.shape[-1], b.actions.shape[-1], K)

    def load_state_dict(self, d: dict[str, Any]) -> None:
        self.net.load_state_dict(d["actor"])
        self.critic.load_state_dict(d["critic"])
        self.actor_target.load_state_dict(d["actor_target"])
        self.critic_target.load_state_dict(d["critic_target"])
        self.actor_opt.load_state_dict(d["actor_opt"])
        self.critic_opt.load_state_dict(d["critic_opt"])
        self.generator.set_state(d["generator"])
        self.iterations, self.updates = d["iterations"], d["updates"]
        if d["buffer"] is not None:
            self.buffer = SegmentBuffer(*d["buffer_shape"])
            self.buffer.load_state_dict(d["buffer"])
        self._obs = None  # episodes restart after a resume
