"""The planners with the true simulator as their model: their ceiling on Push & Switch.

Every candidate is played out in the (unwrapped) env itself from a snapshot of the episode
(`PushSwitchEnv.snapshot` / `restore`). ``--controller cem``: CEM over raw actions with the settings
`policy.learner=mpc` uses through a learned world model (5 iterations × 200 samples, top 10 %, the
plan shifted to warm-start the next step); ``--controller options``: the object-indexed options of
`policy/options.py`, the planner of the ``METHOD@options`` rows. What a planner solves here, it
would through a perfect world model; what it does not, no model helps.

    python -m experiments.oracle_mpc [--controller cem|options] [--envs daft/PushSwitch-2S-v3 ...]
        [--episodes 4] [--horizon 10] [--samples 200] [--iterations 5] [--reach 2] [--max-steps N]
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence

import numpy as np
import torch
from rich.console import Console
from rich.table import Table

from envs.registry import make
from policy.config import CEMSettings
from policy.imagination import observation
from policy.mpc import cem
from policy.options import OptionAgent, SimulatorRollouts
from policy.shaping import ReachPotential


def reach_potential(base, potential: ReachPotential) -> float:
    """Φ of the simulator's current state (policy/shaping.py), from the true per-object rewards."""
    obs = base.symbolic()
    t = {k: torch.from_numpy(np.asarray(v)) for k, v in obs.items()}
    rewards = torch.from_numpy(base.task.object_rewards(obs["objects"]))
    return float(potential(t["objects"], t["cls"], t["present"], t["agent"], rewards))


def options_episode(env_id: str, seed: int, max_steps: int | None = None) -> tuple[bool, float, int]:
    """One episode of object-indexed options planned through the simulator: success, return, steps."""
    env = make(env_id) if max_steps is None else make(env_id, max_steps=max_steps)
    obs, _ = env.reset(seed=seed)
    agent = OptionAgent(SimulatorRollouts(env))
    total, steps = 0.0, 0
    while True:
        obs, r, terminated, truncated, info = env.step(agent.act(observation(obs))[0].numpy())
        total, steps = total + r, steps + 1
        if terminated or truncated:
            env.close()
            return bool(info["is_success"]), total, steps


def episode(
    env_id: str, seed: int, settings: CEMSettings, reach: float = 0.0, max_steps: int | None = None
) -> tuple[bool, float, int]:
    """One episode planned by CEM through the simulator: success, return, steps.

    ``reach`` > 0 adds the reach shaping ``policy.reach`` adds to MPC through a model; undiscounted
    over a plan it comes to ``reach`` × Φ(s_H) up to a constant, which is what is added here.
    Candidates step the unwrapped env: through gymnasium's TimeLimit they would count as real steps,
    and the first real step would end the episode.
    """
    env = make(env_id) if max_steps is None else make(env_id, max_steps=max_steps)
    base = env.unwrapped
    potential = ReachPotential(base.object_spec, 0.05)
    env.reset(seed=seed)
    generator = torch.Generator().manual_seed(seed)
    plan, total, steps = None, 0.0, 0
    while True:
        snap = base.snapshot()

        def score(actions: torch.Tensor, snap=snap) -> torch.Tensor:
            values = []
            for sequence in actions.numpy():
                base.restore(snap)
                values.append(
                    sum(base.step(a)[1] for a in sequence)
                    + (reach * reach_potential(base, potential) if reach else 0.0)
                )
            return torch.tensor(values)

        warm = None if plan is None else torch.cat([plan[1:], torch.zeros(1, plan.shape[1])])
        plan = cem(score, settings.horizon, 4, settings, generator, warm)
        base.restore(snap)
        base.release(snap)
        _, r, terminated, truncated, info = env.step(plan[0].numpy())
        total, steps = total + r, steps + 1
        if terminated or truncated:
            env.close()
            return bool(info["is_success"]), total, steps


def main(argv: Sequence[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controller", choices=("cem", "options"), default="cem")
    ap.add_argument("--envs", nargs="+", default=["daft/PushSwitch-2S-v3"])
    ap.add_argument("--max-steps", type=int, help="episode length (default: the env's)")
    ap.add_argument("--episodes", type=int, default=4)
    ap.add_argument("--seed", type=int, default=500, help="episode e is reset with seed + e")
    ap.add_argument("--horizon", type=int, default=10)
    ap.add_argument("--samples", type=int, default=200)
    ap.add_argument("--iterations", type=int, default=5, help="CEM iterations")
    ap.add_argument("--reach", type=float, default=0.0, help="weight of the reach shaping (policy.reach); 0: off")
    args = ap.parse_args(argv)
    settings = CEMSettings(horizon=args.horizon, samples=args.samples, iterations=args.iterations)
    title = f"CEM-MPC through the true simulator (horizon {args.horizon}, {args.samples} samples, reach {args.reach:g})"
    if args.controller == "options":
        title = "Object-indexed options planned through the true simulator (policy/options.py)"
    table = Table(title=title)
    table.add_column("setting", no_wrap=True)
    for col in ("episodes", "success", "mean return", "mean steps", "s / episode"):
        table.add_column(col, justify="right")
    for env_id in args.envs:
        t0 = time.perf_counter()
        if args.controller == "options":
            runs = [options_episode(env_id, args.seed + e, args.max_steps) for e in range(args.episodes)]
        else:
            runs = [episode(env_id, args.seed + e, settings, args.reach, args.max_steps) for e in range(args.episodes)]
        wins, returns, steps = zip(*runs, strict=True)
        table.add_row(
            make(env_id).unwrapped.task.split,
            str(args.episodes),
            f"{np.mean(wins):.2f}",
            f"{np.mean(returns):.1f}",
            f"{np.mean(steps):.0f}",
            f"{(time.perf_counter() - t0) / args.episodes:.0f}",
        )
    Console().print(table)


if __name__ == "__main__":
    main()
