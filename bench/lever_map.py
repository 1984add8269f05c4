"""Where a world model believes a push turns a lever, beside where the simulator turns it.

A 2-Switch scene with the first lever at angle 0; the gripper is placed at rest beside the arm's
line, on either side, at each distance ``along`` it from the pivot (negative: behind the post), and
pushes at full speed with the fingers closing, toward the line or away from it. Each cell is the
one-step Δangle (rad) that the model predicts from a blank recurrent state, and that pybullet
gives. The arm spans 1.2-4.5 cm; a push away from it never turns it.

    python bench/lever_map.py --run-dir runs/demo [--method daft] [--across 0.03] [--z 0.03] [--speed 1]

Summary: RMSE over the cells, *false turns* (the model says > 0.1 rad where the lever does not
move: what a planner chases) and *missed turns* (the lever turns > 0.1 rad, the model says < 0.02).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

_here = Path(__file__).resolve().parent  # keep bench/ itself off the path (bench/envs.py shadows `envs`)
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _here]

import numpy as np  # noqa: E402
import torch  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402

from envs.push_switch.scripted import K  # noqa: E402
from envs.registry import make  # noqa: E402
from pipelines.config import load_config  # noqa: E402
from pipelines.policy import adaptation_context, load_method, new_env_latents  # noqa: E402
from policy.deploy import adapt  # noqa: E402
from policy.imagination import observation  # noqa: E402

ALONG = np.round(np.arange(-0.04, 0.081, 0.01), 3)


def lever_map(args: argparse.Namespace) -> tuple[np.ndarray, np.ndarray]:
    """``[4, len(ALONG)]`` Δangle of the model and of the simulator; rows: gripper on the +y side
    pushing toward the line, then away, then the same on the −y side."""
    cfg = load_config(args.config, args.profile, [])
    model = load_method(Path(args.run_dir), args.method)
    env = make("daft/PushSwitch-2S-v2")
    base = env.unwrapped
    latents = new_env_latents(env, args.seed)
    theta, _ = adapt(model, adaptation_context(env, latents, args.seed, cfg.evaluate))
    obs, _ = env.reset(seed=args.seed, options={"latents": latents})
    lever = base.task.bodies[0]
    base.sim.set_lever_angle(lever, 0.0)
    obs = base.symbolic()
    snap = base.snapshot()
    pivot = obs["objects"][0, K : K + 2]
    pred, true = np.zeros((4, len(ALONG))), np.zeros((4, len(ALONG)))
    for r, (side, way) in enumerate(((1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0))):
        action = np.array([0.0, -side * way * args.speed, 0.0, -1.0], np.float32)  # way 1: toward the line
        for c, along in enumerate(ALONG):
            base.restore(snap)
            base.sim.place_gripper(np.array([pivot[0] + along, pivot[1] + side * args.across, args.z]), 0.01)
            start = base.symbolic()
            o = observation(start, theta)
            with torch.no_grad():  # an Observation is the model's State, θ beside it
                nxt, _, _ = model.predict(o, torch.from_numpy(action)[None], model.start_context(o.latents))
            pred[r, c] = float(nxt.attrs[0, 0, K + 3]) - float(start["objects"][0, K + 3])
            after, *_ = env.step(action)
            true[r, c] = float(after["objects"][0, K + 3]) - float(start["objects"][0, K + 3])
    base.release(snap)
    return pred, true


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run-dir", required=True)
    ap.add_argument("--method", default="daft")
    ap.add_argument("--config", default="configs/push_switch.yaml")
    ap.add_argument("--profile", default="cpu")
    ap.add_argument("--seed", type=int, default=3, help="the scene (and the new env's latents)")
    ap.add_argument("--across", type=float, default=0.03, help="gripper's distance beside the arm's line (m)")
    ap.add_argument("--z", type=float, default=0.03, help="grip-site height (m); the arm spans 2-4 cm")
    ap.add_argument("--speed", type=float, default=1.0, help="|action| of the push (1: 5 cm a step)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    pred, true = lever_map(args)
    table = Table(
        title=f"one-step Δangle (rad): {args.method}, then pybullet; gripper {args.across * 100:.0f} cm beside the arm"
        ", pushing in toward its line or out"
    )
    table.add_column("along", justify="right")
    for side in ("+y in", "+y out", "−y in", "−y out"):  # in: toward the arm's line, out: away
        table.add_column(side, justify="right")
        table.add_column("true", justify="right")
    for c, along in enumerate(ALONG):
        cells = [f"{v:+.2f}" for r in range(4) for v in (pred[r, c], true[r, c])]
        table.add_row(f"{along * 100:+.0f} cm", *cells)
    console = Console()
    console.print(table)
    false = int(((np.abs(pred) > 0.1) & (np.abs(true) < 0.02)).sum())
    missed = int(((np.abs(true) > 0.1) & (np.abs(pred) < 0.02)).sum())
    rmse = float(np.sqrt(((pred - true) ** 2).mean()))
    console.print(f"RMSE {rmse:.3f} rad over {pred.size} cells; false turns {false}, missed turns {missed}")


if __name__ == "__main__":
    main()
