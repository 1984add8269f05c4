"""Can DAFT's dynamic interaction graph find interactions whose answer is known? Springs (NRI's system).

``M`` balls move in the plane; in each episode every pair is joined by a spring with probability
one half (the answer), and a joined pair pulls along p_j − p_i: a force that depends on the pair, as
contacts in the benchmarks do. DAFT is trained end to end (template graphs, interaction patterns,
the dNRI encoder and predictors at once: there is no action to bind and no θ) on a few hundred
episodes, and its posterior edges on held-out episodes are scored against the springs: accuracy (an
edge called where p(edge) > 0.5) and AUC. Rows: the way an edge carries its effect
(``model.daft.messages``: ``pair``, a learned function of both objects, or ``sum``, A5 as printed),
with and without ``model.daft.history_dropout`` (each ball's predictor history cleared at random
steps, so the springs cannot be read off a ball's own past instead).

    python -m experiments.interactions [--episodes 400] [--steps 2000] [--balls 3] [--every 0]
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
import torch
from rich.console import Console
from rich.table import Table

from envs.spec import Attribute, EnvSpec, ObjectBatch, ObjectClass, pattern, template
from worldmodel.config import DAFTConfig
from worldmodel.daft import DAFTWorldModel
from worldmodel.metrics import edge_summary
from worldmodel.training import WorldModelModule

DT = 0.1  # seconds a step
WINDOW = 20  # steps a training window: the posterior sees a spring through a few of its swings
STIFFNESS = 2.0  # N/m of a spring (unit masses), rest length 0
#: the model's sizes: small, since the system is small and the run should take minutes on a laptop CPU
#: the rows: (messages, history_dropout); the last is A5 with the paper's predictors
VARIANTS = (("pair", 0.5), ("pair", 0.0), ("sum", 0.5), ("sum", 0.0))
SIZES = DAFTConfig(mlp=32, gru=32, binding_hidden=16, latent_hidden=16, interaction_hidden=32)


def spring_spec(balls: int) -> EnvSpec:
    """One class of ball, position and velocity; a ball's velocity changes by its neighbours' positions."""
    t = template(
        ("position", "velocity"),
        (),
        ss={"position": ["position", "velocity"], "velocity": ["velocity"]},
        action=[],
        latent={},
        reward=["position"],
        action_reward=False,
    )
    ball = ObjectClass("ball", (Attribute("position", 2), Attribute("velocity", 2)), (), t)
    inter = (pattern(ball, ball, {"velocity": ["position"]}),)
    return EnvSpec("springs", (ball,), action_size=0, agent_size=0, max_objects=balls, interactions=inter)


@dataclass
class Springs:
    """Episodes of the spring system: states ``[E, S, M, 4]`` and each episode's springs ``[E, M, M]``."""

    states: np.ndarray
    springs: np.ndarray


def simulate(episodes: int, steps: int, balls: int, seed: int) -> Springs:
    """Semi-implicit Euler; positions start in [-1, 1]², velocities at ~0.3 m/s."""
    rng = np.random.default_rng(seed)
    upper = np.triu(rng.random((episodes, balls, balls)) < 0.5, 1)
    A = (upper | upper.transpose(0, 2, 1)).astype(np.float32)  # symmetric, no self-springs
    p = rng.uniform(-1, 1, (episodes, balls, 2))
    v = rng.normal(0, 0.3, (episodes, balls, 2))
    out = np.zeros((episodes, steps, balls, 4), np.float32)
    for t in range(steps):
        out[:, t, :, :2], out[:, t, :, 2:] = p, v
        force = STIFFNESS * np.einsum("eij,ejd->eid", A, p) - STIFFNESS * A.sum(-1)[..., None] * p
        v = v + DT * force
        p = p + DT * v
    return Springs(out, A)


def batch(s: Springs, idx: np.ndarray, window: int, rng: np.random.Generator) -> ObjectBatch:
    """Windows of ``window`` steps from episodes ``idx``, each starting at a random step."""
    S = s.states.shape[1]
    start = rng.integers(0, S - window + 1, len(idx))
    attrs = np.stack([s.states[e, t0 : t0 + window] for e, t0 in zip(idx, start)])
    B, T, M, _ = attrs.shape
    return ObjectBatch(
        torch.as_tensor(attrs),
        torch.zeros(B, M, dtype=torch.long),
        torch.ones(B, M, dtype=torch.bool),
        torch.zeros(B, T, 0),
        torch.zeros(B, T, M),
        torch.zeros(B, T, 0),
        {"springs": torch.as_tensor(s.springs[idx])},
    )


@dataclass
class Result:
    messages: str
    accuracy: float
    auc: float
    base_rate: float
    pred: float
    seconds: float


def train(
    data: Springs,
    held_out: Springs,
    messages: str,
    steps: int,
    history_dropout: float = 0.5,
    window: int = WINDOW,
    seed: int = 0,
    lr: float = 3e-3,
    every: int = 0,
) -> tuple[DAFTWorldModel, Result]:
    """DAFT end to end on ``data``; posterior edges on ``held_out`` scored against its springs (and
    printed every ``every`` steps, if set)."""
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    spec = spring_spec(data.states.shape[2])
    model = DAFTWorldModel(spec, replace(SIZES, messages=messages, history_dropout=history_dropout))
    E = len(data.states)
    model.norm.fit([batch(data, np.arange(E), window, rng)], model.tensors)
    module = WorldModelModule(
        model, "e2e", lr=lr, gamma_kl=0.1, gamma_sparse=0.003, graph_lr=1e-2, max_steps=steps,
        sparse_warmup=0.3, gamma_uniform=1.0, gamma_edge=0.1,
    )  # fmt: skip
    opt = module.configure_optimizers()["optimizer"]
    t0 = time.perf_counter()
    model.train()
    for step in range(steps):
        module.schedule(step)
        loss = module.loss(batch(data, rng.integers(0, E, 32), window, rng))["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
        if every and (step + 1) % every == 0:
            r = score(model, held_out, window, messages)
            head = f"{messages}, history dropout {history_dropout:g}, step {step + 1}"
            print(f"{head}: edge accuracy {r.accuracy:.3f}, AUC {r.auc:.3f}", flush=True)
            model.train()
    seconds = time.perf_counter() - t0
    return model, score(model, held_out, window, messages, seconds)


@torch.no_grad()
def score(model: DAFTWorldModel, s: Springs, window: int, messages: str, seconds: float = 0.0) -> Result:
    """Posterior p(edge) of each ordered pair and step against the springs, and the prediction loss."""
    model.eval()
    b = batch(s, np.arange(len(s.states)), window, np.random.default_rng(1))
    ctx = model.infer(b)
    prob = ctx.extras["edge_prob"]  # [B, T, M, M]
    M = prob.shape[-1]
    off = ~torch.eye(M, dtype=torch.bool)
    truth = b.extras["springs"][:, None].expand_as(prob)[:, :, off].flatten().numpy() > 0.5
    p = prob[:, :, off].flatten().numpy()
    pred = float(model.loss_terms(b)["pred"])
    e = edge_summary(p, truth)
    return Result(messages, e["accuracy"], e["auc"], e["base_rate"], pred, seconds)


def main(argv: Sequence[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=400)
    ap.add_argument("--held-out", type=int, default=100)
    ap.add_argument("--length", type=int, default=40, help="steps an episode")
    ap.add_argument("--balls", type=int, default=3)
    ap.add_argument("--steps", type=int, default=2000, help=f"training steps (batch 32, window {WINDOW})")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--every", type=int, default=0, help="score the held-out edges every N steps (0: at the end)")
    a = ap.parse_args(argv)
    if a.length < WINDOW:
        ap.error(f"--length: an episode needs at least the {WINDOW} steps of a training window, got {a.length}")
    torch.set_num_threads(1)  # small models: one thread is fastest, and leaves the other core free
    data = simulate(a.episodes, a.length, a.balls, a.seed)
    held = simulate(a.held_out, a.length, a.balls, a.seed + 1)
    table = Table(title=f"Springs, {a.balls} balls: posterior edges on {a.held_out} held-out episodes")
    for col in ("messages", "history dropout", "edge accuracy", "edge AUC", "no-edge rate", "prediction loss", "s"):
        table.add_column(col)
    for m, p in VARIANTS:
        _, r = train(data, held, m, a.steps, p, seed=a.seed, every=a.every)
        scores = (f"{r.accuracy:.3f}", f"{r.auc:.3f}", f"{r.base_rate:.2f}", f"{r.pred:.4f}", f"{r.seconds:.0f}")
        table.add_row(m, f"{p:g}", *scores)
    Console().print(table)


if __name__ == "__main__":
    main()
