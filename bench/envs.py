"""Env speed: steps/s of every Push & Switch and Spriteworld variant, symbolic and pixels, random actions.

    python -m bench.envs [--steps 2000] [--image-size 64] [--only push_switch|spriteworld]

Everything runs in one process on one core (pybullet and pymunk are single-threaded). Spriteworld's
pixel figure is rendered frames/s with instance masks and physics, 5 sprites, episodes run to
their full length (no early termination) with resets included.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence

import numpy as np
from rich.console import Console
from rich.table import Table

import envs  # noqa: F401  (registers the grid)
from envs.registry import PUSH_SWITCH_TASKS, SPRITEWORLD_TASKS, make


def steps_per_second(env_id: str, steps: int, **kwargs) -> float:
    env = make(env_id, **kwargs)
    rng = np.random.default_rng(0)
    if env.unwrapped.object_spec.continuous_actions:
        actions = rng.uniform(-1, 1, (steps, 4)).astype(np.float32)
    else:
        actions = rng.integers(env.action_space.n, size=steps)
    env.reset(seed=0)
    t0 = time.perf_counter()
    for a in actions:
        _, _, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            env.reset()
    dt = time.perf_counter() - t0
    env.close()
    return steps / dt


def push_switch(args: argparse.Namespace) -> Table:
    table = Table(title=f"Push & Switch env steps/s ({args.steps} random steps, resets included)")
    for col in ("env id", "objects", "symbolic", f"pixels {args.image_size}×{args.image_size}"):
        table.add_column(col, justify="right")
    ids = [f"daft/PushSwitch-{name}-v2" for name in PUSH_SWITCH_TASKS] + ["daft/PushSwitch-Single-v2"]
    for env_id in ids:
        sym = steps_per_second(env_id, args.steps)
        pix = steps_per_second(env_id, max(args.steps // 4, 100), obs_mode="pixels", image_size=args.image_size)
        n = make(env_id).unwrapped.task.n_objects
        table.add_row(env_id, str(n), f"{sym:,.0f}", f"{pix:,.0f}")
    return table


def spriteworld(args: argparse.Namespace, sprites: int = 5) -> Table:
    size = args.image_size
    table = Table(title=f"Spriteworld frames/s ({sprites} sprites, {args.steps * 5} random steps, resets included)")
    for col in ("env id", "symbolic steps/s", f"pixels+masks {size}×{size} frames/s"):
        table.add_column(col, justify="right")
    run = {"n_objects": sprites, "terminate_on_success": False, "terminate_on_failure": False}
    for name in SPRITEWORLD_TASKS:
        env_id = f"daft/Spriteworld-{name}-Train-v0"
        steps = args.steps * 5
        sym = steps_per_second(env_id, steps, **run)
        pix = steps_per_second(env_id, steps, obs_mode="pixels", image_size=size, **run)
        table.add_row(env_id, f"{sym:,.0f}", f"{pix:,.0f}")
    return table


def main(argv: Sequence[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--image-size", type=int, default=64)
    ap.add_argument("--only", choices=("push_switch", "spriteworld"), default=None)
    args = ap.parse_args(argv)
    console = Console(width=max(Console().width, 120))
    if args.only in (None, "push_switch"):
        console.print(push_switch(args))
    if args.only in (None, "spriteworld"):
        console.print(spriteworld(args))


if __name__ == "__main__":
    main()
