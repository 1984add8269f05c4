"""Whether a world model knows that a switch's post stops the gripper, beside what pybullet does.

A 2-Switch scene with the first lever at angle 0 (its arm points +x); the gripper is placed at rest
``gap`` from the post's axis, on the +y, −y or −x side (away from the arm), at lever height or above
the post, and pushes toward the axis at full speed with the fingers closing. Each row is the one-step
displacement of the gripper (cm) that the model predicts from a blank recurrent state, and that
pybullet gives. The post is 6 cm tall with a 1.2 cm radius: at lever height a push into it goes
nowhere, above it the gripper moves the full 4 cm or so.

    python bench/post_map.py --run-dir runs/demo [--method daft]

Summary: *passes*, the rows at lever height where the model moves the gripper more than 1 cm further
toward the axis than pybullet does (a planner or a policy in imagination then plans through posts).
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

from envs.push_switch.scripted import LEVER_Z, TRAVEL_Z, K  # noqa: E402
from envs.registry import make  # noqa: E402
from pipelines.config import load_config  # noqa: E402
from pipelines.policy import adaptation_context, load_method, new_env_latents  # noqa: E402
from policy.deploy import adapt  # noqa: E402
from policy.imagination import observation  # noqa: E402

SIDES = {"+y": (0.0, 1.0), "−y": (0.0, -1.0), "−x": (-1.0, 0.0)}
GAPS = (0.025, 0.04)  # m from the post's axis
HEIGHTS = {"lever height": LEVER_Z, "above the post": TRAVEL_Z}


def post_map(args: argparse.Namespace) -> list[tuple[str, float, str, np.ndarray, np.ndarray]]:
    """Rows of (side, gap, height, the model's Δgripper xyz, pybullet's), in metres."""
    cfg = load_config(args.config, args.profile, [])
    model = load_method(Path(args.run_dir), args.method)
    env = make("daft/PushSwitch-2S-v2")
    base = env.unwrapped
    latents = new_env_latents(env, args.seed)
    theta, _ = adapt(model, adaptation_context(env, latents, args.seed, cfg.evaluate))
    env.reset(seed=args.seed, options={"latents": latents})
    base.sim.set_lever_angle(base.task.bodies[0], 0.0)
    snap = base.snapshot()
    axis = base.symbolic()["objects"][0, K : K + 2]
    rows = []
    for side, d in SIDES.items():
        d = np.asarray(d)
        action = np.array([-d[0], -d[1], 0.0, -1.0], np.float32)  # toward the axis
        for gap in GAPS:
            for height, z in HEIGHTS.items():
                base.restore(snap)
                base.sim.place_gripper(np.array([axis[0] + d[0] * gap, axis[1] + d[1] * gap, z]), 0.01)
                start = base.symbolic()
                o = observation(start, theta)
                with torch.no_grad():  # an Observation is the model's State, θ beside it
                    nxt, _, _ = model.predict(o, torch.from_numpy(action)[None], model.start_context(o.latents))
                after, *_ = env.step(action)
                rows.append(
                    (
                        side,
                        gap,
                        height,
                        nxt.agent[0, :3].numpy() - start["agent"][:3],
                        after["agent"][:3] - start["agent"][:3],
                    )
                )
    base.release(snap)
    env.close()
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run-dir", required=True)
    ap.add_argument("--method", default="daft")
    ap.add_argument("--config", default="configs/push_switch.yaml")
    ap.add_argument("--profile", default="cpu")
    ap.add_argument("--seed", type=int, default=3, help="the scene (and the new env's latents)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    rows = post_map(args)
    table = Table(title=f"one-step gripper displacement toward a post's axis (cm): {args.method}, then pybullet")
    for col in ("side", "gap", "height", args.method, "pybullet"):
        table.add_column(col, justify="right")
    passes = 0
    for side, gap, height, pred, true in rows:
        toward = -np.array([*SIDES[side], 0.0])
        table.add_row(side, f"{gap * 100:.1f} cm", height, f"{pred @ toward * 100:+.1f}", f"{true @ toward * 100:+.1f}")
        passes += int(height == "lever height" and (pred - true) @ toward > 0.01)
    console = Console()
    console.print(table)
    n = sum(row[2] == "lever height" for row in rows)
    console.print(f"passes: {passes} of {n} pushes at lever height")


if __name__ == "__main__":
    main()
