"""PPO (Schulman et al. 2017) over a batched experience source: imagined (D.2.4) or real (Table A9).

A Gaussian policy for continuous actions (Push & Switch), a categorical one for discrete moves
(Spriteworld: D.2.4's lr 0.003, entropy 0.05). One iteration collects ``horizon`` steps from each of
the source's ``n`` episodes, computes GAE
advantages (bootstrapping from the value at truncations, not at terminations), and runs ``epochs``
passes of clipped-surrogate minibatch updates with a value loss and an entropy bonus (0.05, D.2.4).
The learner runs on the CPU beside the world model that feeds it: the networks are small and the
imagined rollouts dominate the cost.
"""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor
from torch.distributions import Categorical, Distribution

from policy.config import PPOSettings
from policy.imagination import Source
from policy.networks import Observation, SetActorCritic


def log_prob(dist: Distribution, a: Tensor) -> Tensor:
    """log π(a) per sample: a Gaussian's summed over action dims, a categorical's of the index."""
    return dist.log_prob(a) if isinstance(dist, Categorical) else dist.log_prob(a).sum(-1)


def entropy(dist: Distribution) -> Tensor:
    return dist.entropy() if isinstance(dist, Categorical) else dist.entropy().sum(-1)


class PPO:
    """The learner: ``iteration(source)`` is one collect-and-update round; state is checkpointable."""

    def __init__(self, net: SetActorCritic, settings: PPOSettings, horizon: int, seed: int = 0):
        self.net, self.s, self.horizon = net, settings, horizon
        # foreach: one batched update of all parameters (on the CPU torch steps them one by one by
        # default); the same numbers, 6-8 % off an update of the cpu profile's policy
        self.opt = torch.optim.Adam(net.parameters(), lr=settings.lr, foreach=True)
        self.generator = torch.Generator().manual_seed(seed)
        self.iterations = 0
        self._obs: Observation | None = None

    # -------------------------------------------------------------- collect
    @torch.no_grad()
    def collect(self, source: Source) -> dict[str, Any]:
        if self._obs is None or getattr(source, "episodic", False):
            self._obs = source.reset()
        obs_list, actions, logps, values, rewards, term, trunc, final_values = [], [], [], [], [], [], [], []
        for _ in range(self.horizon):
            obs = self._obs
            dist, v = self.net(obs)
            if isinstance(dist, Categorical):  # discrete moves: an index, sent to the source one-hot
                a = torch.multinomial(dist.probs, 1, generator=self.generator).squeeze(-1)
                env_action = F.one_hot(a, dist.probs.shape[-1]).float()
            else:
                noise = torch.randn(dist.mean.shape, generator=self.generator)
                a = dist.mean + dist.stddev * noise
                env_action = a.clamp(-1.0, 1.0)
            obs_list.append(obs)
            actions.append(a)
            logps.append(log_prob(dist, a))
            values.append(v)
            self._obs, r, te, tr = source.step(env_action)
            rewards.append(r)
            term.append(te)
            trunc.append(tr)
            # the value of the state an episode was cut off in (the source keeps it as `final`)
            final_values.append(self.net(source.final)[1] if bool(tr.any()) else torch.zeros_like(r))
        last_value = self.net(self._obs)[1]
        return {
            "obs": obs_list,
            "actions": torch.stack(actions),
            "logp": torch.stack(logps),
            "values": torch.stack(values),
            "rewards": torch.stack(rewards),
            "terminated": torch.stack(term).float(),
            "truncated": torch.stack(trunc).float(),
            "final_values": torch.stack(final_values),
            "last_value": last_value,
        }

    def advantages(self, b: dict[str, Any]) -> tuple[Tensor, Tensor]:
        """GAE(λ): ``[H, n]`` advantages and returns."""
        g, lam = self.s.gamma, self.s.gae_lambda
        H = b["rewards"].shape[0]
        adv = torch.zeros_like(b["rewards"])
        running = torch.zeros_like(b["last_value"])
        for t in reversed(range(H)):
            ended = torch.maximum(b["terminated"][t], b["truncated"][t])
            next_v = b["last_value"] if t == H - 1 else b["values"][t + 1]
            # after a truncation the next state is a fresh episode: bootstrap from the cut-off state
            next_v = torch.where(b["truncated"][t].bool(), b["final_values"][t], next_v)
            delta = b["rewards"][t] + g * next_v * (1 - b["terminated"][t]) - b["values"][t]
            running = delta + g * lam * (1 - ended) * running
            adv[t] = running
        return adv, adv + b["values"]

    # --------------------------------------------------------------- update
    def update(self, b: dict[str, Any]) -> dict[str, float]:
        adv, ret = self.advantages(b)
        obs = Observation.cat(b["obs"])
        actions, logp_old = b["actions"].flatten(0, 1), b["logp"].flatten(0, 1)
        adv, ret = adv.flatten(), ret.flatten()
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        N = adv.shape[0]
        stats = {"policy_loss": 0.0, "value_loss": 0.0, "entropy": 0.0}
        count = 0
        for _ in range(self.s.epochs):
            perm = torch.randperm(N, generator=self.generator)
            for start in range(0, N, self.s.minibatch):
                idx = perm[start : start + self.s.minibatch]
                dist, v = self.net(obs.index(idx))
                logp = log_prob(dist, actions[idx])
                ratio = (logp - logp_old[idx]).exp()
                a = adv[idx]
                pl = -torch.min(ratio * a, ratio.clamp(1 - self.s.clip, 1 + self.s.clip) * a).mean()
                vl = ((v - ret[idx]) ** 2).mean()
                ent = entropy(dist).mean()
                loss = pl + self.s.value_coef * vl - self.s.entropy * ent
                self.opt.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(self.net.parameters(), self.s.max_grad_norm)
                self.opt.step()
                stats["policy_loss"] += pl.item()
                stats["value_loss"] += vl.item()
                stats["entropy"] += ent.item()
                count += 1
        return {k: v / max(count, 1) for k, v in stats.items()}

    def iteration(self, source: Source) -> dict[str, float]:
        """Collect, update; returns the iteration's statistics (mean reward per step among them)."""
        b = self.collect(source)
        stats = self.update(b)
        self.iterations += 1
        stats["reward"] = float(b["rewards"].mean())
        stats["iteration"] = self.iterations
        return stats

    def state_dict(self) -> dict[str, Any]:
        return {
            "net": self.net.state_dict(),
            "opt": self.opt.state_dict(),
            "generator": self.generator.get_state(),
            "iterations": self.iterations,
        }

    def load_state_dict(self, d: dict[str, Any]) -> None:
        self.net.load_state_dict(d["net"])
        self.opt.load_state_dict(d["opt"])
        self.generator.set_state(d["generator"])
        self.iterations = d["iterations"]
        self._obs = None  # episodes restart after a resume
