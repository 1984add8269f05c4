"""How much each latent parameter θ changes a Push & Switch trajectory: the ceiling on learning θ.

An episode of the ``decoy`` behaviour policy is recorded with a box or a switch at the middle of the
training latents; its actions are then replayed with one latent moved to each end of the training
set (the other held at its middle). The table gives the largest difference this makes to the
object's state per step, in units of the data's per-step change (what the world model predicts),
and in how many steps the difference exceeds a tenth of that unit: a latent that moves nothing
cannot be read off a trajectory, whatever the encoder.

The second table (``--run-dir DIR``, a run directory with D_multi) is an upper bound on the θ R²
the model stage reports: the DAFT θ encoder's architecture (as ``--config``, ``--profile`` and
``--set`` build it) trained *supervised* on the true mass and friction of whole training episodes,
scored by R² on the held-out ones, over all objects and per class. Its windows are whole episodes (the
shortest of the config's ``model.multi`` datasets) unless ``--window`` says otherwise.

    python -m experiments.latents [--episodes 20] [--max-steps N]
        [--run-dir DIR [--steps 600] [--window W] [--profile cpu] [--set model.daft.latent_hidden=128 ...]]
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

from envs.datasets import behaviour_policy
from envs.push_switch.scripted import K
from envs.push_switch.task import LATENT_SETS
from envs.registry import make
from experiments._cli import add_config_options
from worldmodel.config import DAFTConfig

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


def main(argv: Sequence[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--max-steps", type=int, help="episode length of the replays (default: the env's)")
    ap.add_argument("--run-dir", help="run directory with D_multi: also print the supervised bound on θ R²")
    ap.add_argument("--steps", type=int, default=600, help="supervised training steps")
    ap.add_argument("--window", type=int, help="steps θ is read from (default: the shortest D_multi episode)")
    add_config_options(ap)  # the DAFT settings of the encoder, and the names of the D_multi datasets
    args = ap.parse_args(argv)
    kwargs = {} if args.max_steps is None else {"max_steps": args.max_steps}
    env = make("daft/PushSwitch-Single-v3", terminate_on_success=False, **kwargs)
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
    Console(width=max(Console().width, 140)).print(table)
    env.close()
    if args.run_dir:
        from pipelines.collect import dataset_path
        from pipelines.config import load_config
        from pipelines.model import daft_config

        cfg = load_config(args.config, args.profile, args.set)
        files = [dataset_path(Path(args.run_dir), name) for name in cfg.model.multi]
        supervised_bound(files, args.steps, daft_config(cfg.model, None), args.window)


def supervised_bound(files: list[Path], steps: int, config: DAFTConfig, window: int | None = None) -> None:
    """R² of the θ encoder trained on the true latents: what reading θ off one episode can reach."""
    import torch

    from envs.datamodule import TrajectoryDataModule
    from envs.datasets import open_dataset
    from envs.push_switch.task import SPEC
    from experiments.identifiability import r2_table
    from worldmodel.daft import DAFTWorldModel

    torch.manual_seed(0)
    torch.set_num_threads(1)
    if window is None:  # whole episodes
        window = 10**9
        for path in files:
            with open_dataset(path) as f:
                window = min(window, int(f["length"][:].min()))
    model = DAFTWorldModel(SPEC.with_max_objects(2), config)
    train = TrajectoryDataModule(files, window=window, batch_size=50, spec=model.spec)
    train.setup()
    model.norm.fit([b for _, b in zip(range(10), train.train_dataloader())], model.tensors)
    sets = LATENT_SETS["train"]
    mean = torch.tensor([np.mean(sets["mass"]), np.mean(sets["friction"])], dtype=torch.float32)
    std = torch.tensor([np.std(sets["mass"]), np.std(sets["friction"])], dtype=torch.float32)
    opt = torch.optim.Adam(model.latent_encoder.parameters(), lr=1e-3)

    def r2() -> list[float]:
        """R² of mass and friction: over all objects, then over the boxes and over the switches."""
        pred, true, cls = [], [], []
        with torch.no_grad():
            for b in train.eval_dataloader():
                present = b.present.bool()
                pred.append(model.infer_latents(b)[present].numpy())
                true.append(((b.extras["latents"] - mean) / std)[present].numpy())
                cls.append(b.cls[present].numpy())
        return list(r2_table(np.concatenate(pred), np.concatenate(true), np.concatenate(cls)).values())

    batches, step, rows = iter(train.train_dataloader()), 0, []
    while step <= steps:
        try:
            b = next(batches)
        except StopIteration:
            batches = iter(train.train_dataloader())
            continue
        present = b.present.bool()
        loss = ((model.infer_latents(b) - (b.extras["latents"] - mean) / std) ** 2)[present].mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        if step % max(1, steps // 4) == 0:
            rows.append((step, loss.item(), *r2()))
        step += 1
    where = ", ".join(str(p) for p in files)
    table = Table(title=f"θ encoder trained on the true latents ({window}-step windows of {where})")
    cols = ["step", "training loss (σ²)"]
    cols += [f"held-out R² {k}{w}" for w in ("", ", boxes", ", switches") for k in ("mass", "friction")]
    for col in cols:
        table.add_column(col, justify="right")
    for r in rows:
        table.add_row(str(r[0]), f"{r[1]:.3f}", *(f"{v:.3f}" for v in r[2:]))
    Console(width=max(Console().width, 140)).print(table)


if __name__ == "__main__":
    main()
