"""Step 4: carry a learned model and policy to a new environment, and measure success there.

A new environment is a test split with its objects' latent parameters fixed (mass, friction per
object slot). Adaptation collects a few real trajectories there with the behaviour policy, reads each
object's θ off them with the model's latent encoder (the amortised estimate, as in the paper), and
keeps the mean posterior interaction-edge rate as a record; the class template and interaction
pattern graphs are reused as learned. The policy is then deployed as
is, with the adapted θ as its latent input.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import torch
from torch import Tensor

from envs.datasets import env_behaviour
from envs.spec import ObjectBatch
from policy.imagination import observation
from policy.networks import Observation
from worldmodel.base import WorldModel


class BatchActor(Protocol):
    """What plans for a batch of episodes at once (``policy.mpc.MPCAgent``)."""

    def reset(self) -> None: ...
    def act_batch(self, state: Observation, latents: Tensor | None) -> Tensor: ...
    def keep(self, rows: Tensor) -> None: ...


@dataclass
class Adaptation:
    """What adaptation learned about one new environment."""

    latents: Tensor | None  # θ̂ [1, M, K] per object slot, or None for a model without latents
    true_latents: np.ndarray  # [M, 2] the env's mass and friction per object slot
    edge_rate: float | None  # mean posterior probability of an interaction edge over the context


def context_trajectories(
    env, latents: np.ndarray, episodes: int, steps: int, seed: int, policy: str = "noisy"
) -> ObjectBatch:
    """``episodes`` real trajectories of ``steps`` steps in ``env`` with the objects' θ fixed to ``latents``."""
    cols: dict[str, list[np.ndarray]] = {k: [] for k in ("attrs", "agent", "actions", "rewards")}
    cls = present = None
    for e in range(episodes):
        act = env_behaviour(env.unwrapped, policy, np.random.default_rng([seed, e]))
        obs, info = env.reset(seed=seed * 1_000 + e, options={"latents": latents})
        ep: dict[str, list[np.ndarray]] = {k: [] for k in cols}
        for _ in range(steps):
            # the exploring behaviour acts on the env's own state, as in collection (an encoded env's
            # observation is the encoder's rows)
            a = act(info.get("objects", obs))
            ep["attrs"].append(obs["objects"])
            ep["agent"].append(obs["agent"])
            ep["actions"].append(np.asarray(a, np.float32))
            obs, _, _, _, info = env.step(a)
            ep["rewards"].append(info["rewards"])
        cls, present = obs["cls"], obs["present"]
        for k in cols:
            cols[k].append(np.stack(ep[k]))
    t = {k: torch.from_numpy(np.stack(v)).float() for k, v in cols.items()}
    E = episodes
    return ObjectBatch(
        t["attrs"],
        torch.from_numpy(np.asarray(cls))[None].expand(E, -1).long(),
        torch.from_numpy(np.asarray(present))[None].expand(E, -1).bool(),
        t["actions"],
        t["rewards"],
        t["agent"],
    )


def adapt(model: WorldModel, batch: ObjectBatch) -> tuple[Tensor | None, float | None]:
    """θ̂ [1, M, K] from context trajectories (the mean over them; None for a model without θ) and
    the posterior edge rate (None for a model without a dynamic interaction graph)."""
    model.eval()
    with torch.no_grad():
        theta = model.context_latents(batch)
        ctx = model.infer(batch)
    edge_rate = None
    if "edge_prob" in ctx.extras:
        p = ctx.extras["edge_prob"]
        M = p.shape[-1]
        off = ~torch.eye(M, dtype=torch.bool)
        edge_rate = float(p[..., off].mean()) if M > 1 else None
    return (None if theta is None else theta.mean(0, keepdim=True)), edge_rate


def run_episodes(
    env,
    act: Callable[[Observation], Tensor],
    episodes: int,
    seed: int,
    latents: np.ndarray,
    theta: Tensor | None,
    on_reset: Callable[[], None] | None = None,
) -> dict[str, Any]:
    """Success rate, mean return and length of ``act`` over ``episodes`` episodes, the objects' θ fixed,
    and each episode's success (``successes``), so a rate can be checked against what it counts."""
    successes, returns, lengths, finals = [], [], [], []
    for e in range(episodes):
        obs, info = env.reset(seed=seed * 1_000 + 500 + e, options={"latents": latents})
        if on_reset is not None:
            on_reset()
        total, done, n = 0.0, False, 0
        while not done:
            a = act(observation(obs, theta))[0].numpy()
            obs, r, te, tr, info = env.step(a)
            total += r
            n += 1
            done = te or tr
        successes.append(float(info["is_success"]))
        returns.append(total)
        lengths.append(n)
        if e < FINAL_STATES:
            finals.append(_true_state(obs, info))
    return {
        "success": float(np.mean(successes)),
        "return": float(np.mean(returns)),
        "length": float(np.mean(lengths)),
        "successes": successes,
        "final_objects": finals,
    }


#: episodes whose last true state an evaluation keeps (the report draws them: scene, goal, end)
FINAL_STATES = 3


def _true_state(obs: dict, info: dict) -> list:
    """The episode's last object batch as the env knows it (a pixel env's is in ``info``)."""
    return np.asarray(info.get("objects", obs)["objects"]).round(5).tolist()


def run_episodes_together(
    envs: Sequence[Any],
    agent: BatchActor,
    seed: int,
    latents: np.ndarray,
    theta: Tensor | None,
) -> dict[str, Any]:
    """``run_episodes`` for a batch actor (CEM-MPC): episode ``e`` runs in ``envs[e]``, all of them in
    lockstep, one batched decision per step; an episode that ends leaves the batch.

    Episode ``e`` is reset with the same seed as in ``run_episodes``, so both meet the same episodes.
    """
    E = len(envs)
    obs = [env.reset(seed=seed * 1_000 + 500 + e, options={"latents": latents})[0] for e, env in enumerate(envs)]
    planner = LockstepPlanner(agent, theta)
    planner.reset()
    active = list(range(E))
    total, length, success = np.zeros(E), np.zeros(E, int), np.zeros(E)
    finals: list = [None] * min(E, FINAL_STATES)
    while active:
        actions = planner([obs[e] for e in active])
        still = []
        for row, e in enumerate(active):
            obs[e], r, te, tr, info = envs[e].step(actions[row])
            total[e] += r
            length[e] += 1
            if te or tr:
                success[e] = float(info["is_success"])
                if e < len(finals):
                    finals[e] = _true_state(obs[e], info)
            else:
                still.append(row)
        if len(still) < len(active):
            planner.keep(still)
            active = [active[row] for row in still]
    return {
        "success": float(success.mean()),
        "return": float(total.mean()),
        "length": float(length.mean()),
        "successes": success.tolist(),
        "final_objects": finals,
    }


class LockstepPlanner:
    """A batch actor (``MPCAgent``) as ``envs.datasets.collect``'s lockstep actor: env dicts in,
    actions out, every running episode's search in one batch, θ̂ the same for all."""

    def __init__(self, agent: BatchActor, theta: Tensor | None):
        self.agent, self.theta = agent, theta

    def reset(self) -> None:
        self.agent.reset()

    def __call__(self, states: list[dict]) -> np.ndarray:
        batch = Observation.cat([observation(s, self.theta) for s in states])
        return self.agent.act_batch(batch, batch.latents).numpy()

    def keep(self, rows: list[int]) -> None:
        self.agent.keep(torch.tensor(rows, dtype=torch.long))
