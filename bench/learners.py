"""Where a policy's experience comes from and what learning from it costs, per step and per update.

    python -m bench.learners [--batches 256,1024] [--threads 1] [--repeats 5]
        [--config configs/push_switch.yaml] [--profile cpu] [--set KEY=VALUE ...]

Experience: transitions per second imagined through each world model (built as the config builds
them, untrained: a step costs the same whatever the weights), ``n`` branches stepped together, against
one real env stepped in turn (``policy.real_envs``' first id). Learning: milliseconds of one PPO
minibatch step and of one update of the goal-conditioned learner (critic and, every
``policy_delay``-th, actor), at the config's sizes.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence

import numpy as np
import torch
from rich.console import Console
from rich.table import Table

from bench.common import add_run_arguments, setup
from envs.registry import make
from envs.spec import ObjectBatch
from pipelines.model import daft_config
from pipelines.policy import make_net
from policy.her import HER
from policy.imagination import ImaginedEnv, StartPool, observation
from policy.networks import Observation
from policy.ppo import PPO
from worldmodel.baselines import make_baseline
from worldmodel.daft import DAFTWorldModel


def _median(f, repeats: int) -> float:
    """Median seconds of ``f()`` over ``repeats`` calls after one to warm up."""
    f()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        f()
        times.append(time.perf_counter() - t0)
    return sorted(times)[len(times) // 2]


def main(argv: Sequence[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", default="256,1024", help="imagined branches stepped together, comma-separated")
    add_run_arguments(ap, repeats=5)
    args = ap.parse_args(argv)
    cfg = setup(args)
    mc, pc = cfg.model, cfg.policy
    batches = [int(b) for b in args.batches.split(",")]
    env = make(pc.real_envs[0])
    sym, _ = env.reset(seed=0)
    spec = env.unwrapped.object_spec.with_max_objects(sym["objects"].shape[0])
    K = len(spec.latent_names)

    # experience: real steps
    rng = np.random.default_rng(0)
    steps = 500

    def real() -> None:
        env.reset(seed=1)
        for _ in range(steps):
            _, _, te, tr, _ = env.step(rng.uniform(-1, 1, 4))
            if te or tr:
                env.reset()

    real_rate = steps / _median(real, max(1, args.repeats // 2))
    env.close()
    daft = DAFTWorldModel(spec, daft_config(mc, None))
    daft.set_stage("2.2")
    models = {"daft": daft} | {
        b: make_baseline(b, spec, hidden=mc.baseline_hidden, relative=mc.relative_action) for b in mc.baselines
    }
    start = observation(sym)
    table = Table(title=f"experience: transitions per second, {args.threads} thread(s)")
    table.add_column("source")
    for n in batches:
        table.add_column(f"{n} branches", justify="right")
    table.add_row(f"real env ({pc.real_envs[0]}, one at a time)", *[f"{real_rate:,.0f}"] * len(batches))
    # one real episode of two steps to start from: the cost of a step does not depend on where it starts
    ep = ObjectBatch(
        start.attrs[:, None].repeat(1, 2, 1, 1),
        start.cls,
        start.present,
        torch.zeros(1, 2, 4),
        torch.zeros(1, 2, spec.max_objects),
        start.agent[:, None].repeat(1, 2, 1),
    )
    for name, model in models.items():
        row = [f"imagined through {name}"]
        pool = StartPool(model, [ep])
        for n in batches:
            imagined = ImaginedEnv(model, pool, n, horizon=10)
            imagined.reset()
            action = torch.rand(n, 4) * 2 - 1
            row.append(f"{n / _median(lambda e=imagined, a=action: e.step(a), args.repeats):,.0f}")
        table.add_row(*row)

    # learning: one update of each learner
    learn = Table(title=f"learning: ms per update, {args.threads} thread(s)")
    learn.add_column("learner")
    learn.add_column("batch", justify="right")
    learn.add_column("ms", justify="right")
    net = make_net(daft, pc, K)
    ppo = PPO(net, pc.ppo, horizon=1)
    mb = pc.ppo.minibatch
    lat = torch.zeros(1, spec.max_objects, K)
    obs = Observation.cat([Observation(start.attrs, start.cls, start.present, start.agent, lat)] * mb)

    def ppo_step() -> None:
        dist, v = ppo.net(obs)
        loss = -dist.log_prob(torch.zeros(mb, 4)).mean() + (v**2).mean()
        ppo.opt.zero_grad()
        loss.backward()
        ppo.opt.step()

    learn.add_row("PPO (one minibatch step)", str(mb), f"{1000 * _median(ppo_step, args.repeats):.1f}")
    her = HER(spec, K, pc.her, pc.her.horizon, daft.norm)
    lat = torch.zeros(1, spec.max_objects, K)
    her.collect(_Repeat(Observation(start.attrs, start.cls, start.present, start.agent, lat), 64))
    learn.add_row("goal-conditioned (TD3 + HER)", str(pc.her.batch), f"{1000 * _median(her.update, args.repeats):.1f}")
    console = Console()
    console.print(table)
    console.print(learn)


class _Repeat:
    """A source that stays in one state (for timing updates on a filled replay)."""

    episodic = True

    def __init__(self, obs: Observation, n: int):
        self.obs = Observation.cat([obs] * n)
        self.n = n

    def reset(self) -> Observation:
        return self.obs

    def step(self, action: torch.Tensor):
        self.final = self.obs
        none = torch.zeros(self.n, dtype=torch.bool)
        return self.obs, torch.zeros(self.n), none, none


if __name__ == "__main__":
    main()
