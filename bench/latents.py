"""How much each latent parameter θ changes a Push & Switch trajectory: the ceiling on learning θ.

An episode of the ``decoy`` behaviour policy is recorded with a box or a switch at the middle of the
training latents; its actions are then replayed with one latent moved to each end of the training
set (the other held at its middle). The table gives the largest difference this makes to the
object's state per step, in units of the data's per-step change (what the world model predicts),
and in how many steps the difference exceeds a tenth of that unit: a latent that moves nothing
cannot be read off a trajectory, whatever the encoder.

python bench/latents.py [--episodes 20]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

_here = Path(__file__).resolve().parent  # keep bench/ itself off the path (bench/envs.py shadows `envs`)
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _here]

import numpy as np  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402

from envs.datasets import behaviour_policy  # noqa: E402
from envs.push_switch.scripted import K  # noqa: E402
from envs.push_switch.task import LATENT_SETS  # noqa: E402
from envs.registry import make  # noqa: E402

#: the columns of an object row that the latents act on: box position and velocity, switch angle
AFFECTED = {0: slice(K, K + 6), 1: slice(K + 3, K + 4)}


def replay(env, seed: int, latents: np.ndarray, actions: list[np.ndarray] | None):
    """One episode with the object's θ fixed: the object rows per step, and the actions taken."""
    obs, _ = env.reset(seed=seed, options={"latents": latents[None]})
    policy = behaviour_policy("decoy", 4, np.random.default_rng(seed))
    rows, taken = [obs["objects"][0].copy()], []
    for t in range(env.unwrapped.task.max_steps):
        a = policy(obs) if actions is None else actions[t]
        obs, *_ = env.step(a)
        rows.append(obs["objects"][0].copy())
        taken.append(a)
    return np.array(rows), taken


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=20)
    args = ap.parse_args()
    env = make("daft/PushSwitch-Single-v0", terminate_on_success=False)
    train = LATENT_SETS["train"]
    mid = np.array([train["mass"][1], train["friction"][1]], float)
    ends = {0: (min(train["mass"]), max(train["mass"])), 1: (min(train["friction"]), max(train["friction"]))}
    effect: dict[tuple[int, int], list[np.ndarray]] = {}
    deltas: dict[int, list[np.ndarray]] = {0: [], 1: []}
    for seed in range(args.episodes):
        base, actions = replay(env, seed, mid, None)
        c = int(env.unwrapped.task.layout.cls[0])
        cols = AFFECTED[c]
        deltas[c].append(np.diff(base[:, cols], axis=0))
        for k, (lo, hi) in ends.items():
            runs = []
            for v in (lo, hi):
                th = mid.copy()
                th[k] = v
                runs.append(replay(env, seed, th, actions)[0][:, cols])
            effect.setdefault((c, k), []).append(np.abs(np.diff(runs[1] - runs[0], axis=0)))
    table = Table(title=f"effect of θ on replayed trajectories ({args.episodes} decoy episodes, D_single)")
    for col in ("class", "latent", "training range", "max effect / step (σ of Δs)", "steps with effect > 0.1 σ"):
        table.add_column(col, justify="right")
    for (c, k), diffs in sorted(effect.items()):
        std = np.concatenate(deltas[c]).std(0) + 1e-9  # [cols]
        d = np.concatenate(diffs) / std  # [steps, cols]
        per_step = d.max(1)
        name = ("mass", "friction")[k]
        table.add_row(
            ("box", "switch")[c],
            name,
            f"{ends[k][0]:g}–{ends[k][1]:g}",
            f"{per_step.max():.2f} (mean {per_step.mean():.3f})",
            f"{(per_step > 0.1).mean():.1%}",
        )
    Console().print(table)


if __name__ == "__main__":
    main()
