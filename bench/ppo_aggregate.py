"""Model-data aggregation for PPO in imagination: train, add the policy's own real episodes, retrain.

PPO through a single DAFT model solves up to half of the 2-P episodes closed loop in the model's
imagination and a fifth or less in the real env (bench/ppo_probe.py's `imagined` column): it steers
into states the behaviour policy's data never showed, where the model is wrong. Each round here

1. trains the policy ``--iterations`` more PPO iterations through the current DAFT model (the same
   learner throughout: its weights, optimiser and generator carry over), and measures it as
   bench/ppo_probe.py does (real episodes of ``policy.real_envs``, and the same starts in imagination);
2. plays ``--episodes`` real episodes of ``--env`` with the policy, actions sampled from it (θ̂ adapted
   as in Step 4), and writes them to ``WORK/ppo_rK.h5``;
3. trains Steps 2.1 and 2.2 again from the run's Step 1 on D_multi plus every round's episodes so
   far, each file counted ``--weight`` times, into ``WORK/rK/step2.2.pt``: the next round's model,
   whose θ the start states are read with again.

    python bench/ppo_aggregate.py --run-dir runs/demo --work runs/demo/ppo-aggregate [--rounds 3]
        [--iterations 200] [--episodes 30] [--weight 4] [--env daft/PushSwitch-2P-v2] [--seed 0]
        [--profile cpu] [--set key=value ...]

``--config/--profile`` must be those the run directory was made with; ``--set`` may also change the
policy's settings (``policy.starts``, ``policy.real_envs``, ``policy.reach``). Not part of DAFT-RL,
whose world model learns from the behaviour policy's data alone. The run directory is only read.
"""

from __future__ import annotations

import importlib.util
import sys
import time
from pathlib import Path

_here = Path(__file__).resolve().parent  # keep bench/ itself off the path (bench/envs.py shadows `envs`)
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _here]

import numpy as np  # noqa: E402
import torch  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402

from envs.datasets import collect  # noqa: E402
from pipelines.cli import aggregation_parser  # noqa: E402
from pipelines.config import load_config  # noqa: E402
from pipelines.model import retrain_with  # noqa: E402
from pipelines.policy import CurveProbe, imagined_env, load_method, make_net, start_pool  # noqa: E402
from policy.imagination import observation  # noqa: E402
from policy.networks import SetActorCritic  # noqa: E402
from policy.ppo import PPO  # noqa: E402

SEED = 800_000  # round k's episodes are reset with seeds SEED + 1000 k + e

_spec = importlib.util.spec_from_file_location("ppo_probe", _here / "ppo_probe.py")
assert _spec is not None and _spec.loader is not None
ppo_probe = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(ppo_probe)


def sampling_actor(net: SetActorCritic, theta, seed: int):
    """``collect``'s per-episode actor: the policy's own Gaussian, each episode with its generator."""
    episode = [0]

    def make():
        g = torch.Generator().manual_seed(seed * 10_007 + episode[0])
        episode[0] += 1

        @torch.no_grad()
        def act(sym: dict) -> np.ndarray:
            dist, _ = net(observation(sym, theta))
            a = dist.mean + dist.stddev * torch.randn(dist.mean.shape, generator=g)
            return a[0].clamp(-1.0, 1.0).numpy()

        return act

    return make


def main() -> None:
    ap = aggregation_parser(__doc__.split("\n\n")[0], episodes=30, env="daft/PushSwitch-2P-v2")
    ap.add_argument("--iterations", type=int, default=200, help="PPO iterations a round")
    ap.add_argument("--probe-episodes", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0, help="PPO's seed and the probe envs' latents")
    args = ap.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(args.seed)
    cfg = load_config(args.config, args.profile, args.set)
    pc = cfg.policy
    run, work = Path(args.run_dir), Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    model, through = load_method(run, "daft"), "the run's"
    pool = start_pool(run, model, pc)
    n_latents = 0 if pool.obs.latents is None else pool.obs.latents.shape[-1]
    net = make_net(model, pc, n_latents)
    learner = PPO(net, pc.ppo, pc.horizon, seed=args.seed)
    rows, collected = [], []
    t0 = time.perf_counter()
    for k in range(1, args.rounds + 1):
        source = imagined_env(model, pool, pc, args.seed * 100 + k)
        reward = float("nan")
        for _ in range(args.iterations):
            reward = learner.iteration(source)["reward"]
        probes = CurveProbe(cfg, model, args.seed, n_latents)  # each training env, adapted with this model
        for env_id, env, latents, theta in probes.items:
            p = ppo_probe.play(env, net, latents, theta, args.probe_episodes, model, pool)
            rows.append((k, learner.iterations, through, reward, env_id, p))
            print(f"  {env_id}: success {p['success']:.2f}, imagined {p['imagined']:.2f}", flush=True)
        theta = probes.items[0][3]
        probes.close()
        print(f"round {k}: {learner.iterations} iterations, {time.perf_counter() - t0:.0f} s", flush=True)
        if k == args.rounds:
            break
        out = work / f"ppo_r{k}.h5"
        actor = sampling_actor(net, theta, SEED + k)
        env_kwargs = {"obs_mode": "symbolic", "terminate_on_success": False, "max_steps": 50}  # as D_multi
        collect(args.env, args.episodes, out, policy="ppo", seed=SEED + 1000 * k, overwrite=True,
                env_kwargs=env_kwargs, progress=False, actor=actor)  # fmt: skip
        collected.append(out)
        model, through = retrain_with(cfg, run, collected, args.weight, work / f"r{k}"), f"round {k}'s"
        pool = start_pool(run, model, pc)
    table = Table(title=f"PPO through DAFT, {args.episodes} real episodes of {args.env} added a round ×{args.weight}")
    for col in ("round", "it", "model", "imagined r", "env", "touching", "worst", "on goal", "success", "imagined"):
        table.add_column(col, justify="right")
    for k, it, m, r, env_id, p in rows:
        table.add_row(
            str(k), str(it), m, f"{r:.3f}", env_id.removeprefix("daft/PushSwitch-"), f"{p['touching']:.2f}",
            f"{p['worst']:.2f}", f"{p['on goal']:.2f}", f"{p['success']:.2f}", f"{p['imagined']:.2f}",
        )  # fmt: skip
    Console(width=130).print(table)


if __name__ == "__main__":
    main()
