"""Success rate of the scripted expert on every Push & Switch (or Stacking) variant (the quality of `scripted` data).

python -m bench.scripted [--episodes 50] [--benchmark push_switch|stacking]
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence

import numpy as np
from rich.console import Console
from rich.table import Table

from envs.datasets import env_behaviour
from envs.registry import ENV_IDS, make

PREFIXES = {
    "push_switch": ("daft/PushSwitch-", "daft/PushSwitch-v3"),
    "stacking": ("daft/Stacking-", "daft/Stacking-v0"),
}


def success_rate(env_id: str, episodes: int) -> tuple[float, float]:
    env = make(env_id)
    wins, steps = [], []
    for seed in range(episodes):
        obs, _ = env.reset(seed=seed)
        # the expert as the datasets run it: Stacking's own stacker; Push & Switch's reads the drive (v3)
        expert = env_behaviour(env.unwrapped, "scripted", np.random.default_rng(seed))
        n = 0
        while True:
            a = expert(obs)
            obs, _, terminated, truncated, _ = env.step(a)
            n += 1
            if terminated or truncated:
                break
        wins.append(terminated)
        steps.append(n)
    return float(np.mean(wins)), float(np.mean(steps))


def main(argv: Sequence[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--benchmark", choices=sorted(PREFIXES), default="push_switch")
    args = ap.parse_args(argv)
    prefix, plain = PREFIXES[args.benchmark]
    table = Table(title=f"scripted expert, {args.episodes} seeded episodes per variant")
    for col in ("env id", "split", "success", "mean steps", "episode length", "time"):
        table.add_column(col, justify="right")
    for env_id in (i for i in ENV_IDS if i.startswith(prefix) and i != plain):
        t0 = time.perf_counter()
        rate, steps = success_rate(env_id, args.episodes)
        task = make(env_id).unwrapped.task
        table.add_row(
            env_id, task.split, f"{rate:.2f}", f"{steps:.0f}", str(task.max_steps), f"{time.perf_counter() - t0:.0f} s"
        )
    Console(width=max(Console().width, 120)).print(table)  # the env ids whole, also in a file


if __name__ == "__main__":
    main()
