"""Model-data aggregation for CEM through DAFT: plan, add what the planner met to D_multi, retrain.

A planner finds the actions for which its model is most wrong: CEM through the cpu main job's
DAFT model pushed levers from where they never move (bench/lever_map.py), in states the
behaviour policy's data never showed. Each round here

1. plans ``--episodes`` episodes of ``--env`` with CEM through the current DAFT model (all of them
   in one lockstep batch), θ̂ adapted as in Step 4, and writes them to ``WORK/mpc_rK.h5`` (their
   success is the round's row);
2. trains Steps 2.1 and 2.2 again from the run's Step 1, on D_multi plus every round's episodes so
   far, each file counted ``--weight`` times, into ``WORK/rK/step2.2.pt``: the next round's model.

    python bench/aggregate_mpc.py --run-dir runs/demo --work runs/demo/aggregate [--rounds 3]
        [--episodes 20] [--weight 4] [--env daft/PushSwitch-2S-v2] [--profile cpu] [--set key=value ...]

``--config/--profile/--set`` must be those the run directory was made with. Not part of DAFT-RL,
whose world model learns from the behaviour policy's data alone.
"""

from __future__ import annotations

import sys
from pathlib import Path

_here = Path(__file__).resolve().parent  # keep bench/ itself off the path (bench/envs.py shadows `envs`)
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _here]

import torch  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402

from envs.datasets import collect  # noqa: E402
from envs.registry import make  # noqa: E402
from pipelines.cli import aggregation_parser  # noqa: E402
from pipelines.config import load_config  # noqa: E402
from pipelines.model import retrain_with  # noqa: E402
from pipelines.policy import adaptation_context, load_method, new_env_latents  # noqa: E402
from policy.deploy import LockstepPlanner, adapt  # noqa: E402
from policy.mpc import MPCAgent  # noqa: E402

SEED = 700_000  # round k's episodes are reset with seeds SEED + 1000 k + e


def plan_episodes(cfg, model, env_id: str, episodes: int, out: Path, k: int):
    """Round ``k``'s episodes, planned through ``model`` in one lockstep batch; their summary
    (success, return, contacts)."""
    ev, pc = cfg.evaluate, cfg.policy
    env = make(env_id)
    latents = new_env_latents(env, k)
    theta, _ = adapt(model, adaptation_context(env, latents, k, ev), refine_steps=ev.refine_steps, lr=ev.refine_lr)
    agent = MPCAgent(model, pc.cem, seed=k, reach=pc.reach, reach_threshold=pc.reach_threshold)
    return collect(
        env_id,
        episodes,
        out,
        policy="mpc",
        seed=SEED + 1000 * k,
        overwrite=True,
        env_kwargs={"obs_mode": "symbolic", "terminate_on_success": False},
        progress=False,
        lockstep=LockstepPlanner(agent, theta),
        together=episodes,
    )


def main() -> None:
    ap = aggregation_parser(__doc__.split("\n\n")[0], episodes=20, env="daft/PushSwitch-2S-v2")
    args = ap.parse_args()
    torch.set_num_threads(1)
    cfg = load_config(args.config, args.profile, args.set)
    run, work = Path(args.run_dir), Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    model, planned_with = load_method(run, "daft"), str(run)
    rows, collected = [], []
    for k in range(1, args.rounds + 1):
        out = work / f"mpc_r{k}.h5"
        summary = plan_episodes(cfg, model, args.env, args.episodes, out, k)
        rows.append((k, planned_with, summary.success_rate, summary.mean_return, summary.contact_rate, summary.seconds))
        print(rows[-1], flush=True)
        collected.append(out)
        model, planned_with = retrain_with(cfg, run, collected, args.weight, work / f"r{k}"), str(work / f"r{k}")
    table = Table(title=f"CEM through DAFT on {args.env}, {args.episodes} episodes a round (success at the last step)")
    for col in ("round", "planned through", "success", "return", "contact rate", "seconds"):
        table.add_column(col, justify="right")
    for k, m, s, r, c, t in rows:
        table.add_row(str(k), m, f"{s:.2f}", f"{r:.1f}", f"{c:.2f}", f"{t:.0f}")
    Console().print(table)


if __name__ == "__main__":
    main()
