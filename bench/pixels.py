"""Pixels to objects: what a frame costs through each encoder's tracker, one episode at a time or many at once.

    python -m bench.pixels [--config configs/spriteworld.yaml] [--profile cpu] [--batches 1,64] [--threads 1]

The encoders are built as the config's ``pretrain`` section builds them, untrained (a frame costs the
same whatever the weights), with a read-out of the config's appearance size; a step is
``Tracker.step`` and ``Tracker.objects`` on a frame of each episode of the batch (what ``EncodedEnv``
does per env step at batch 1, and the encode stage per time step at its batch of 64), with and
without the masks the encode stage matches to the true objects. The env's own pixel step is beside it.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from rich.console import Console
from rich.table import Table

from envs.registry import make
from perception.air import AIR
from perception.data import class_names
from perception.slot_attention import SlotAttentionAE
from perception.tracks import ReadOut, Tracker
from pipelines.config import load_config
from pipelines.pretrain import air_hparams, module_hparams


def _readout(kind: str, F: int, A: int) -> ReadOut:
    rng = np.random.default_rng(0)
    return ReadOut(kind, np.zeros(F), rng.normal(size=(A, F)), np.ones(F), rng.normal(size=(F + 3, 2)) * 0.01)


def time_steps(tracker: Tracker, frames: np.ndarray, masks: bool, repeats: int = 5) -> float:
    """Median seconds of one tracker step (encoder + rows) over a batch of frames, after a warm-up."""
    tracker.reset(list(range(len(frames))), 7)
    times = []
    for i in range(repeats + 1):
        t0 = time.perf_counter()
        tracker.objects(tracker.step(frames, masks=masks))
        if i:
            times.append(time.perf_counter() - t0)
    return float(np.median(times))


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--config", default="configs/spriteworld.yaml")
    p.add_argument("--profile", default="cpu")
    p.add_argument("--batches", default="1,64")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--env", default="daft/Spriteworld-ObjectGoal-Train-v0")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    cfg = load_config(args.config, args.profile)
    assert cfg.pretrain is not None
    names = class_names(["sprite"])
    table = Table(title=f"ms per frame ({args.profile} profile, {args.threads} thread(s))")
    for col in ("encoder", "resolution", "batch", "step", "step + masks", "env step (pixels)"):
        table.add_column(col, justify="right")
    for kind in ("sa", "air"):
        if kind == "sa":
            module: SlotAttentionAE | AIR = SlotAttentionAE(**module_hparams(cfg.pretrain, names))
            F, res = module.slot_dim, module.resolution
        else:
            module = AIR(**air_hparams(cfg.pretrain, names))
            F, res = 3 + module.z_what_dim, module.resolution
        tracker = Tracker(module, _readout(kind, F, cfg.encode.appearance))
        env = make(args.env, obs_mode="pixels", image_size=res)
        frame, _ = env.reset(seed=0)
        t0 = time.perf_counter()
        for _ in range(50):
            frame, *_ = env.step(env.action_space.sample())
        env_ms = (time.perf_counter() - t0) / 50 * 1e3
        env.close()
        for B in [int(b) for b in args.batches.split(",")]:
            frames = np.repeat(frame[None], B, 0)
            plain, full = time_steps(tracker, frames, False), time_steps(tracker, frames, True)
            row = (kind, f"{res}×{res}", str(B), f"{plain / B * 1e3:.2f}", f"{full / B * 1e3:.2f}", f"{env_ms:.2f}")
            table.add_row(*row)
    Console().print(table)


if __name__ == "__main__":
    main()
