"""Does the env carry θ where Step 4 looks for it? θ read off the adaptation context, with supervision.

Step 4 reads each object's θ (mass, friction) off a short context: ``evaluate.adapt_episodes``
episodes of ``evaluate.adapt_steps`` steps of ``evaluate.adapt_policy`` in the new env. This
experiment draws many such new envs (each with its objects' θ drawn once from the split's latent set),
records their contexts as the adapt stage does, and trains DAFT's θ-encoder architecture *on the true
θ* of the training-latent envs. Its R² on held-out training-latent envs and on unseen-latent (L) envs
is the ceiling of any θ the world model can learn without labels: below the targets (0.95 training,
0.9 unseen), the env does not yet carry θ in its contexts, and the env (or the context) is what to
change, not the model. θ̂ of an env is the mean over its context episodes, as in the adapt stage.

    python -m experiments.identifiability [--config configs/push_switch.yaml] [--profile cpu]
        [--envs 200] [--steps 2000] [--version 3] [--set evaluate.adapt_steps=20 ...]
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from rich.console import Console
from rich.table import Table

from envs.registry import make
from envs.spec import ObjectBatch
from experiments._cli import add_config_options
from pipelines.config import Config, load_config
from policy.deploy import context_trajectories
from worldmodel.config import DAFTConfig
from worldmodel.daft import DAFTWorldModel

#: the tasks whose new envs are drawn: one box and one switch task, training latents and unseen (L)
TASKS = ("2P", "2S")


@dataclass
class Contexts:
    """Recorded adaptation contexts of many new envs: one batch each, and each env's true θ [M, K]."""

    batches: list[ObjectBatch]
    latents: list[np.ndarray]


def record(env_id: str, n: int, cfg: Config, seed0: int) -> Contexts:
    """``n`` new envs of ``env_id``, θ drawn from its latent set, each with its adaptation context."""
    ev = cfg.evaluate
    env = make(env_id)
    out = Contexts([], [])
    for k in range(n):
        seed = seed0 + k
        latents = env.unwrapped.task.sample(np.random.default_rng([seed, 7])).latents
        out.batches.append(context_trajectories(env, latents, ev.adapt_episodes, ev.adapt_steps, seed, ev.adapt_policy))
        out.latents.append(latents)
    env.close()
    return out


def r2_table(pred: np.ndarray, true: np.ndarray, cls: np.ndarray) -> dict[str, float]:
    """R² per latent over every object, the boxes and the switches: ``{"mass": …, "mass, boxes": …}``."""
    out = {}
    for name, rows in (("", cls >= 0), (", boxes", cls == 0), (", switches", cls == 1)):
        p, y = pred[rows], true[rows]
        for j, latent in enumerate(("mass", "friction")):
            var = ((y[:, j] - y[:, j].mean()) ** 2).sum()
            out[latent + name] = float(1 - ((p[:, j] - y[:, j]) ** 2).sum() / var) if var > 0 else float("nan")
    return out


def supervised_r2(
    train: Contexts, held: dict[str, Contexts], config: DAFTConfig, steps: int, lr: float = 1e-3, seed: int = 0
) -> dict[str, dict[str, float]]:
    """Train the θ encoder on ``train``'s true θ (normalised by the training set's), score R² on each of
    ``held``'s sets; θ̂ of an env is the mean of its context episodes' estimates."""
    torch.manual_seed(seed)
    spec = make(f"daft/PushSwitch-{TASKS[0]}-v2").unwrapped.object_spec
    M = max(b.attrs.shape[2] for b in train.batches)
    model = DAFTWorldModel(spec.with_max_objects(M), config)
    model.norm.fit(train.batches[:: max(1, len(train.batches) // 50)], model.tensors)  # every task's classes
    Y = np.concatenate(train.latents)
    mean, std = torch.tensor(Y.mean(0), dtype=torch.float32), torch.tensor(Y.std(0) + 1e-6, dtype=torch.float32)
    opt = torch.optim.Adam(model.latent_encoder.parameters(), lr=lr)
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        i = int(rng.integers(len(train.batches)))
        b, y = train.batches[i], torch.tensor(train.latents[i], dtype=torch.float32)
        theta = model.infer_latents(b).mean(0)  # [M, K]
        loss = ((theta - (y - mean) / std) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    out = {}
    with torch.no_grad():
        for name, sets in held.items():
            pred = [(model.infer_latents(b).mean(0) * std + mean).numpy() for b in sets.batches]
            cls = np.concatenate([b.cls[0].numpy() for b in sets.batches])
            out[name] = r2_table(np.concatenate(pred), np.concatenate(sets.latents), cls)
    return out


def main(argv: Sequence[str] | None = None) -> dict[str, dict[str, float]]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--envs", type=int, default=200, help="new envs per task and latent set for training")
    ap.add_argument("--held-out", type=int, default=40, help="new envs per task and latent set scored")
    ap.add_argument("--steps", type=int, default=2000, help="supervised training steps (one env each)")
    ap.add_argument("--version", type=int, default=3, help="the Push & Switch version (ids …-v3, …)")
    add_config_options(ap)
    args = ap.parse_args(argv)
    cfg = load_config(args.config, args.profile, args.set)
    from pipelines.model import daft_config

    v = f"v{args.version}"
    train = Contexts([], [])
    held = {"training latents": Contexts([], []), "unseen latents (L)": Contexts([], [])}
    held["the training envs (fit)"] = train  # against the held-out rows: capacity, not information, when low
    for t, task in enumerate(TASKS):
        seed = 10_000 * (t + 1)
        part = record(f"daft/PushSwitch-{task}-{v}", args.envs + args.held_out, cfg, seed)
        train.batches += part.batches[: args.envs]
        train.latents += part.latents[: args.envs]
        held["training latents"].batches += part.batches[args.envs :]
        held["training latents"].latents += part.latents[args.envs :]
        unseen = record(f"daft/PushSwitch-{task}-L-{v}", args.held_out, cfg, seed + 5_000)
        held["unseen latents (L)"].batches += unseen.batches
        held["unseen latents (L)"].latents += unseen.latents
    scores = supervised_r2(train, held, daft_config(cfg.model, None), args.steps)
    ev = cfg.evaluate
    table = Table(
        title=f"θ encoder trained on the true θ of {len(train.batches)} envs ({v}; contexts of "
        f"{ev.adapt_episodes} × {ev.adapt_steps} steps of {ev.adapt_policy})"
    )
    cols = list(next(iter(scores.values())))
    table.add_column("held-out envs")
    for c in cols:
        table.add_column(f"R² {c}", justify="right")
    for name, row in scores.items():
        table.add_row(name, *(f"{row[c]:.3f}" for c in cols))
    Console(width=max(Console().width, 140)).print(table)
    return scores


if __name__ == "__main__":
    main()
