"""Can the task be solved inside a learned world model? The scripted expert, acting on imagined states.

From each real start (seeds 500, 501, … of the learning curve's envs, θ̂ from Step 4's context), the
Push & Switch expert plays a whole episode twice: in the real env, and closed loop through the world
model, reading every decision off the model's own predicted state. What the expert cannot do in
imagination, a policy learned there cannot learn either; the imagined boxes and levers are scored
by their true geometry (position or angle against goal), not by the model's reward head.

    python -m experiments.imagined_expert --run-dir runs/demo [--method daft] [--episodes 10]

Nothing is written to the run directory.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from rich.console import Console
from rich.table import Table

from envs.push_switch.scripted import K, scripted_action
from envs.push_switch.task import SUCCESS_DISTANCE
from experiments._cli import run_parser
from pipelines.config import load_config
from pipelines.policy import CurveProbe, load_method
from policy.imagination import observation


def goal_errors(objects: np.ndarray, cls: np.ndarray, present: np.ndarray) -> np.ndarray:
    """Each present object's distance to its goal: x-y metres for a box, radians for a switch."""
    box = np.linalg.norm(objects[:, K : K + 2] - objects[:, K + 6 : K + 8], axis=1)
    lever = np.abs(objects[:, K + 3] - objects[:, K + 4])
    return np.where(cls == 0, box, lever)[present.astype(bool)]


def episode(env, model, latents: np.ndarray, theta, seed: int) -> tuple[bool, bool, float]:
    """(solved in the real env, solved in imagination, worst imagined goal error at the end)."""
    sym, _ = env.reset(seed=seed, options={"latents": latents})
    state = observation(sym, theta)
    ctx = model.start_context(state.latents)
    real_done, real_solved, imagined_solved = False, False, False
    for _ in range(env.unwrapped.task.max_steps):
        s = state.attrs[0].numpy()
        a = scripted_action(s, state.cls[0].numpy(), state.agent[0].numpy())
        with torch.no_grad():
            state, _, ctx = model.predict(state, torch.as_tensor(a)[None], ctx)
        err = goal_errors(state.attrs[0].numpy(), state.cls[0].numpy(), state.present[0].numpy())
        imagined_solved |= bool(np.all(err < SUCCESS_DISTANCE))
        if not real_done:
            sym, _, te, tr, info = env.step(scripted_action(sym["objects"], sym["cls"], sym["agent"]))
            real_done, real_solved = te or tr, bool(info["is_success"])
    return real_solved, imagined_solved, float(err.max())


def main(argv: Sequence[str] | None = None) -> None:
    ap = run_parser(__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", type=int, default=10)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    cfg = load_config(args.config, args.profile, args.set)
    model = load_method(Path(args.run_dir), args.method)
    n_latents = int(getattr(model, "K", 0))  # DAFT with θ; the baselines read none
    probes = CurveProbe(cfg, model, 0, n_latents)
    table = Table(title=f"the scripted expert in the real env and through {args.method}'s imagination")
    for col in ("env", "episodes", "solved, real", "solved in imagination", "worst imagined error at the end (median)"):
        table.add_column(col, justify="right")
    for env_id, env, latents, theta in probes.items:
        rows = [episode(env, model, latents, theta, 500 + e) for e in range(args.episodes)]
        real, imagined, worst = (np.array(c, float) for c in zip(*rows, strict=True))
        table.add_row(
            env_id.removeprefix("daft/PushSwitch-"),
            str(args.episodes),
            f"{real.mean():.2f}",
            f"{imagined.mean():.2f}",
            f"{np.median(worst):.3f}",
        )
    probes.close()
    Console(width=120).print(table)


if __name__ == "__main__":
    main()
