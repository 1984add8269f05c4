"""Env speed: steps/s of every Push & Switch variant, symbolic and pixels, random actions, one process.

    python bench/envs.py [--steps 2000] [--image-size 64]

pybullet runs single-threaded, so this is the figure for one core.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

# run as `python bench/envs.py`, this file's own folder would shadow the `envs` package
_here = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _here]

import numpy as np  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402

import envs  # noqa: E402, F401  (registers the grid)
from envs.registry import PUSH_SWITCH_TASKS, make  # noqa: E402


def steps_per_second(env_id: str, steps: int, **kwargs) -> float:
    env = make(env_id, **kwargs)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (steps, 4)).astype(np.float32)
    env.reset(seed=0)
    t0 = time.perf_counter()
    for a in actions:
        _, _, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            env.reset()
    dt = time.perf_counter() - t0
    env.close()
    return steps / dt


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--image-size", type=int, default=64)
    args = ap.parse_args()
    table = Table(title=f"Push & Switch env steps/s ({args.steps} random steps, resets included)")
    for col in ("env id", "objects", "symbolic", f"pixels {args.image_size}×{args.image_size}"):
        table.add_column(col, justify="right")
    ids = [f"daft/PushSwitch-{name}-v0" for name in PUSH_SWITCH_TASKS] + ["daft/PushSwitch-Single-v0"]
    for env_id in ids:
        sym = steps_per_second(env_id, args.steps)
        pix = steps_per_second(env_id, max(args.steps // 4, 100), obs_mode="pixels", image_size=args.image_size)
        n = make(env_id).unwrapped.task.n_objects
        table.add_row(env_id, str(n), f"{sym:,.0f}", f"{pix:,.0f}")
    Console().print(table)


if __name__ == "__main__":
    main()
