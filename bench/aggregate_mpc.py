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

import argparse
import sys
from pathlib import Path

_here = Path(__file__).resolve().parent  # keep bench/ itself off the path (bench/envs.py shadows `envs`)
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _here]

import torch  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402

from envs.datasets import collect  # noqa: E402
from envs.registry import make  # noqa: E402
from pipelines.collect import dataset_path  # noqa: E402
from pipelines.config import load_config  # noqa: E402
from pipelines.model import train_daft_step  # noqa: E402
from pipelines.policy import adaptation_context, load_method, new_env_latents  # noqa: E402
from policy.deploy import LockstepPlanner, adapt  # noqa: E402
from policy.mpc import MPCAgent  # noqa: E402
from worldmodel.training import load_model, save_model  # noqa: E402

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
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run-dir", required=True, help="a run directory with DAFT's Steps 1-2.2 and D_multi")
    ap.add_argument("--work", required=True, help="where the rounds' episodes and models go")
    ap.add_argument("--config", default="configs/push_switch.yaml")
    ap.add_argument("--profile", default="cpu")
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--weight", type=int, default=4, help="how many times each round's file counts")
    ap.add_argument("--env", default="daft/PushSwitch-2S-v2")
    args = ap.parse_args()
    torch.set_num_threads(1)
    cfg = load_config(args.config, args.profile, args.sets)
    run, work = Path(args.run_dir), Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    multi = [dataset_path(run, n) for n in cfg.model.multi]
    step1 = run / "models" / "daft" / "step1.pt"
    model, planned_with = load_method(run, "daft"), str(run)
    rows, collected = [], []
    for k in range(1, args.rounds + 1):
        out = work / f"mpc_r{k}.h5"
        summary = plan_episodes(cfg, model, args.env, args.episodes, out, k)
        rows.append((k, planned_with, summary.success_rate, summary.mean_return, summary.contact_rate, summary.seconds))
        print(rows[-1], flush=True)
        collected.append(out)
        model, _ = load_model(step1)
        paths = multi + [p for p in collected for _ in range(args.weight)]
        for step in ("2.1", "2.2"):
            train_daft_step(cfg, model, step, paths, model.spec, work / f"r{k}" / "lightning" / step, progress=False)
        save_model(model, work / f"r{k}" / "step2.2.pt", "daft", {"aggregated": [str(p) for p in collected]})
        model, planned_with = model.eval(), str(work / f"r{k}")
    table = Table(title=f"CEM through DAFT on {args.env}, {args.episodes} episodes a round (success at the last step)")
    for col in ("round", "planned through", "success", "return", "contact rate", "seconds"):
        table.add_column(col, justify="right")
    for k, m, s, r, c, t in rows:
        table.add_row(str(k), m, f"{s:.2f}", f"{r:.1f}", f"{c:.2f}", f"{t:.0f}")
    Console().print(table)


if __name__ == "__main__":
    main()
