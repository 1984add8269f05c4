"""World-model training speed: one optimisation step of DAFT (each stage) beside the baselines.

    python -m bench.worldmodel [--batch 100] [--window 10] [--threads 1] [--repeats 10]

Same data for every model: windows of a 2-Push + 2-Switch dataset collected on the fly. The last
row is the data side of a step: the batch's windows read and stacked.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

import torch
from rich.console import Console
from rich.table import Table

from envs.datasets import TrajectoryWindows, collate, collect
from worldmodel.baselines import make_baseline
from worldmodel.daft import DAFTWorldModel
from worldmodel.training import WorldModelModule


def time_step(model, stage: str, batch, repeats: int) -> float:
    module = WorldModelModule(model, stage, lr=1e-3, gamma_sparse=0.003, gamma_kl=0.1)
    opt = module.configure_optimizers()["optimizer"]
    model.train()
    times = []
    for i in range(repeats + 2):
        t0 = time.perf_counter()
        out = module.loss(batch)  # the model's loss terms, weighted as in training
        opt.zero_grad()
        out["loss"].backward()
        opt.step()
        if i >= 2:  # the first steps warm up allocators
            times.append(time.perf_counter() - t0)
    return 1000 * sorted(times)[len(times) // 2]


def main(argv: Sequence[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=100)
    ap.add_argument("--window", type=int, default=10)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=10)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "2p2s.h5"
        collect(
            "daft/PushSwitch-2P2S-v3",
            episodes=8,
            out=path,
            policy="noisy",
            progress=False,
            env_kwargs={"max_steps": 50},
        )
        ds = TrajectoryWindows(path, args.window)
        batch = collate([ds[i % len(ds)] for i in range(args.batch)])
        spec = ds.spec.with_max_objects(ds.n_objects)
        # what a training step waits for before the model runs: reading and stacking its windows
        draw = []
        for r in range(args.repeats):
            t0 = time.perf_counter()
            collate([ds[(37 * i + r) % len(ds)] for i in range(args.batch)])
            draw.append(time.perf_counter() - t0)
        draw_ms = 1000 * sorted(draw)[len(draw) // 2]
    table = Table(
        title=f"one training step, batch {args.batch} × window {args.window}, 4 objects, {args.threads} thread(s)"
    )
    for col in ("model", "ms / step", "× GNN"):
        table.add_column(col, justify="right")
    rows = []
    for name in ("gnn", "self_attention", "deep_sets"):
        m = make_baseline(name, spec, hidden=128)
        m.norm.fit([batch], m.tensors)
        rows.append((name, time_step(m, "baseline", batch, args.repeats)))
    for stage in ("1", "2.1", "2.2"):
        m = DAFTWorldModel(spec)
        m.norm.fit([batch], m.tensors)
        rows.append((f"DAFT step {stage}", time_step(m, stage, batch, args.repeats)))
    rows.append(("a batch of windows (read + collate)", draw_ms))
    gnn = rows[0][1]
    for name, ms in rows:
        table.add_row(name, f"{ms:.0f}", f"{ms / gnn:.2f}")
    Console().print(table)


if __name__ == "__main__":
    main()
