"""Planning speed: one CEM-MPC decision through each world model, one episode at a time or many at once.

    python -m bench.mpc [--env daft/PushSwitch-2S-v3] [--batches 1,5,20] [--threads 1] [--repeats 3]
        [--config configs/push_switch.yaml] [--profile cpu] [--set KEY=VALUE ...]

The models are built as the config's ``model`` section builds them (DAFT at Step 2.2, with binding,
θ and the dynamic interaction graph; the baselines), untrained: a decision costs the same whatever
the weights. CEM settings are the config's ``policy.cem`` (5 iterations × 200 samples × horizon 10
by default). ``E`` episodes planned together (``MPCAgent.act_batch``) make one rollout of E × 200
candidates per CEM iteration; the table gives milliseconds per decision per episode.

A second table times one decision of the object-indexed options (``METHOD@options``, policy/options.py):
every candidate push imagined through each model in one rollout, and played out through the true
simulator (the ``simulator@options`` row) from a snapshot.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from dataclasses import replace

import torch
from rich.console import Console
from rich.table import Table

from bench.common import add_run_arguments, setup
from envs.registry import make
from pipelines.model import daft_config
from policy.imagination import observation
from policy.mpc import MPCAgent
from policy.networks import Observation
from policy.options import ModelRollouts, OptionAgent, SimulatorRollouts
from worldmodel.baselines import make_baseline
from worldmodel.daft import DAFTWorldModel


def time_decision(agent: MPCAgent, obs: Observation, repeats: int) -> float:
    """Median seconds of one ``act_batch`` over ``obs`` (the first call warms up)."""
    times = []
    for i in range(repeats + 1):
        agent.reset()
        t0 = time.perf_counter()
        agent.act_batch(obs, obs.latents)
        if i:
            times.append(time.perf_counter() - t0)
    return sorted(times)[len(times) // 2]


def main(argv: Sequence[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", default="daft/PushSwitch-2S-v3")
    ap.add_argument("--batches", default="1,5,20", help="episodes planned together, comma-separated")
    add_run_arguments(ap, repeats=3)
    args = ap.parse_args(argv)
    cfg = setup(args)
    mc, pc = cfg.model, cfg.policy
    batches = [int(b) for b in args.batches.split(",")]
    env = make(args.env)
    states = [env.reset(seed=e)[0] for e in range(max(batches))]
    env.close()
    spec = env.unwrapped.object_spec.with_max_objects(states[0]["objects"].shape[0])
    daft = DAFTWorldModel(spec, daft_config(mc, None))
    daft.set_stage("2.2")
    models = {"daft": daft} | {
        b: make_baseline(b, spec, hidden=mc.baseline_hidden, relative=mc.relative_action) for b in mc.baselines
    }
    K = len(spec.latent_names)
    table = Table(
        title=f"one CEM decision on {args.env}: {pc.cem.iterations} iterations × {pc.cem.samples} samples × "
        f"horizon {pc.cem.horizon}, {args.threads} thread(s); ms per episode"
    )
    table.add_column("world model")
    for E in batches:
        table.add_column(f"{E} at once", justify="right")
    for name, model in models.items():
        row = [name]
        for E in batches:
            theta = torch.zeros(1, spec.max_objects, K) if name == "daft" else None
            obs = Observation.cat([observation(s, theta) for s in states[:E]])
            obs = replace(obs, latents=None) if theta is None else obs
            agent = MPCAgent(model, pc.cem, seed=0, reach=pc.reach, reach_threshold=pc.reach_threshold)
            row.append(f"{1000 * time_decision(agent, obs, args.repeats) / E:.0f}")
        table.add_row(*row)
    Console().print(table)
    Console().print(options_table(args.env, models, spec, states[0], args.repeats))


def options_table(env_id: str, models: dict, spec, state: dict, repeats: int) -> Table:
    """ms per options decision (every candidate push scored) through each model and the simulator."""
    env = make(env_id)
    env.reset(seed=0)
    obs = observation(env.unwrapped.symbolic())
    K = len(spec.latent_names)
    sources = {
        n: ModelRollouts(m, torch.zeros(1, spec.max_objects, K) if n == "daft" else None) for n, m in models.items()
    }
    sources["simulator"] = SimulatorRollouts(env)
    agent = OptionAgent(sources["simulator"])
    cand = agent.candidates(torch.tensor([1.0, 0.0]).numpy(), 0.0)
    table = Table(title=f"one options decision on {env_id}: {cand.shape[0]} pushes × {cand.shape[1]} steps; ms")
    table.add_column("model")
    table.add_column("ms per decision", justify="right")
    for name, rollouts in sources.items():
        times = []
        for i in range(repeats + 1):
            rollouts.reset()
            t0 = time.perf_counter()
            rollouts.final_reward(obs, cand)
            if i:
                times.append(time.perf_counter() - t0)
        table.add_row(name, f"{1000 * sorted(times)[len(times) // 2]:.0f}")
    env.close()
    return table


if __name__ == "__main__":
    main()
