"""Where a world model believes a push turns a lever, beside where the simulator turns it.

A 2-Switch scene with the first lever at angle 0; the gripper is placed at rest beside the arm's
line, on either side, at each distance ``along`` it from the pivot (negative: behind the post), and
pushes at full speed with the fingers closing, toward the line or away from it. Each cell is the
one-step Δangle (rad) that the model predicts from a blank recurrent state, and that pybullet
gives. The arm spans 1.2-4.5 cm; a push away from it never turns it.

    python -m experiments.lever_map --run-dir runs/demo [--method daft] [--across 0.03] [--z 0.03] [--speed 1]

Summary: RMSE over the cells, *false turns* (the model says > 0.1 rad where the lever does not
move: what a planner chases) and *missed turns* (the lever turns > 0.1 rad, the model says < 0.02).

A second table asks whether the model knows the post stops the gripper: placed 2.5 or 4 cm from the
post's axis on the +y, −y or −x side (away from the arm), at lever height or above the post (6 cm
tall, 1.2 cm radius), the gripper pushes toward the axis at full speed; each row is its one-step
displacement (cm) toward the axis, the model's and pybullet's. *Passes*: pushes at lever height the
model carries more than 1 cm further than pybullet (a planner, or a policy in imagination, then
goes through posts).
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from rich.console import Console
from rich.table import Table

from envs.push_switch.scripted import LEVER_Z, TRAVEL_Z, K
from envs.registry import make
from experiments._cli import run_parser
from pipelines.config import load_config
from pipelines.policy import adaptation_context, load_method, new_env_latents
from policy.deploy import adapt
from policy.imagination import observation
from worldmodel.base import State

ALONG = np.round(np.arange(-0.04, 0.081, 0.01), 3)
SIDES = {"+y": (0.0, 1.0), "−y": (0.0, -1.0), "−x": (-1.0, 0.0)}  # of the post, for the second table
GAPS = (0.025, 0.04)  # m from the post's axis
HEIGHTS = {"lever height": LEVER_Z, "above the post": TRAVEL_Z}


class Scene:
    """A 2-Switch scene with the first lever at angle 0 (its arm along +x), θ̂ adapted from Step 4's
    context, and a snapshot to return to before each push."""

    def __init__(self, args: argparse.Namespace):
        cfg = load_config(args.config, args.profile, args.set)
        self.model = load_method(Path(args.run_dir), args.method)
        self.env = make("daft/PushSwitch-2S-v3")
        self.base = self.env.unwrapped
        latents = new_env_latents(self.env, args.seed)
        self.theta, _ = adapt(self.model, adaptation_context(self.env, latents, args.seed, cfg.evaluate))
        self.env.reset(seed=args.seed, options={"latents": latents})
        self.base.sim.set_lever_angle(self.base.task.bodies[0], 0.0)
        self.snap = self.base.snapshot()
        self.pivot = self.base.symbolic()["objects"][0, K : K + 2]

    def push(self, grip: np.ndarray, action: np.ndarray) -> tuple[dict, State, dict]:
        """From the snapshot, the gripper at rest at ``grip``: the start, the model's next state (from a
        blank recurrent state) and pybullet's."""
        self.base.restore(self.snap)
        self.base.sim.place_gripper(grip, 0.01)
        start = self.base.symbolic()
        o = observation(start, self.theta)
        with torch.no_grad():  # an Observation is the model's State, θ beside it
            nxt, _, _ = self.model.predict(o, torch.from_numpy(action)[None], self.model.start_context(o.latents))
        after, *_ = self.env.step(action)
        return start, nxt, after

    def close(self) -> None:
        self.base.release(self.snap)
        self.env.close()


def lever_map(scene: Scene, args: argparse.Namespace) -> tuple[np.ndarray, np.ndarray]:
    """``[4, len(ALONG)]`` Δangle of the model and of the simulator; rows: gripper on the +y side
    pushing toward the line, then away, then the same on the −y side."""
    pivot = scene.pivot
    pred, true = np.zeros((4, len(ALONG))), np.zeros((4, len(ALONG)))
    for r, (side, way) in enumerate(((1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0))):
        action = np.array([0.0, -side * way * args.speed, 0.0, -1.0], np.float32)  # way 1: toward the line
        for c, along in enumerate(ALONG):
            grip = np.array([pivot[0] + along, pivot[1] + side * args.across, args.z])
            start, nxt, after = scene.push(grip, action)
            pred[r, c] = float(nxt.attrs[0, 0, K + 3]) - float(start["objects"][0, K + 3])
            true[r, c] = float(after["objects"][0, K + 3]) - float(start["objects"][0, K + 3])
    return pred, true


def post_map(scene: Scene) -> list[tuple[str, float, str, float, float]]:
    """Rows of (side, gap, height, the model's and pybullet's one-step move toward the post's axis, m)."""
    rows = []
    for side, d in SIDES.items():
        toward = -np.array([*d, 0.0])
        action = np.array([*toward, -1.0], np.float32)  # full speed toward the axis, fingers closing
        for gap in GAPS:
            for height, z in HEIGHTS.items():
                grip = np.array([scene.pivot[0] + d[0] * gap, scene.pivot[1] + d[1] * gap, z])
                start, nxt, after = scene.push(grip, action)
                moved_model = float((nxt.agent[0, :3].numpy() - start["agent"][:3]) @ toward)
                rows.append((side, gap, height, moved_model, float((after["agent"][:3] - start["agent"][:3]) @ toward)))
    return rows


def main(argv: Sequence[str] | None = None) -> None:
    ap = run_parser(__doc__.split("\n\n")[0])
    ap.add_argument("--seed", type=int, default=3, help="the scene (and the new env's latents)")
    ap.add_argument("--across", type=float, default=0.03, help="gripper's distance beside the arm's line (m)")
    ap.add_argument("--z", type=float, default=0.03, help="grip-site height (m); the arm spans 2-4 cm")
    ap.add_argument("--speed", type=float, default=1.0, help="|action| of the push (1: 5 cm a step)")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    scene = Scene(args)
    pred, true = lever_map(scene, args)
    posts = post_map(scene)
    scene.close()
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
    table = Table(title=f"one-step gripper move toward a post's axis (cm): {args.method}, then pybullet")
    for col in ("side", "gap", "height", args.method, "pybullet"):
        table.add_column(col, justify="right")
    for side, gap, height, moved_model, moved in posts:
        table.add_row(side, f"{gap * 100:.1f} cm", height, f"{moved_model * 100:+.1f}", f"{moved * 100:+.1f}")
    console.print(table)
    low = [(m, t) for _, _, h, m, t in posts if h == "lever height"]
    console.print(f"passes: {sum(m - t > 0.01 for m, t in low)} of {len(low)} pushes at lever height")


if __name__ == "__main__":
    main()
