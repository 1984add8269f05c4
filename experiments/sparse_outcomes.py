"""Why does a policy learned in imagination fail a sparse task? How its real episodes end, and what the
world model and the reward and termination head said at every step of them.

A trained policy (``--policy METHOD``, default the world model's own) plays ``--episodes`` real
episodes of a task's training split (Spriteworld). Every step, the world model predicts the next
state from the real one and the action taken, and the run's learned head (``models/outcome.pt``)
reads success and failure off that prediction. The tables give how the episodes ended (success, a
wrong touch, the step limit), the agent's one-step error, and the head's calls on the model's
predictions against what the env said: the false successes are what a policy learned in imagination
is paid for and the real env is not.

    python -m experiments.sparse_outcomes --run-dir RUN/ObjectGoal --task ObjectGoal [--method daft]
        [--policy model_free] [--episodes 20] --config configs/spriteworld.yaml

Nothing is written to the run directory.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from rich.console import Console
from rich.table import Table

from envs.registry import make
from experiments._cli import run_parser
from pipelines.config import for_task, load_config
from pipelines.policy import load_method, load_policy, load_run_outcome, policy_dir
from policy.imagination import observation
from worldmodel.base import State


def play(env, net, model, outcome, seed: int) -> tuple[str, list[tuple[bool, bool, bool, bool]], list[float]]:
    """One real episode: how it ended, per step (head's success, env's, head's failure, env's) on
    the model's prediction, and the agent's one-step error."""
    obs, _ = env.reset(seed=seed)
    ctx = model.start_context(None)
    calls, errors, info, done = [], [], {}, False
    while not done:
        o = observation(obs)
        a = net.act(o)
        with torch.no_grad():
            nxt, _, ctx = model.predict(State(o.attrs, o.cls, o.present, o.agent), a, ctx)
            p_success, p_failure = outcome(nxt)
        obs, _, te, tr, info = env.step(a[0].numpy())
        errors.append(float((nxt.agent[0] - torch.from_numpy(obs["agent"])).abs().max()))
        calls.append((bool(p_success[0] > 0.5), bool(info["is_success"]), bool(p_failure[0] > 0.5), info["is_failure"]))
        done = te or tr
    end = "success" if info["is_success"] else "wrong touch" if info["is_failure"] else "step limit"
    return end, calls, errors


def main(argv: Sequence[str] | None = None) -> None:
    ap = run_parser(__doc__.split("\n\n")[0])
    ap.add_argument("--task", default="ObjectGoal", help="the task whose sub-run --run-dir is")
    ap.add_argument("--policy", default=None, help="whose policy plays (default: --method's)")
    ap.add_argument("--seed", type=int, default=0, help="policy seed")
    ap.add_argument("--episodes", type=int, default=20)
    args = ap.parse_args(argv)
    cfg = for_task(load_config(args.config, args.profile, args.set), args.task)
    run = Path(args.run_dir)
    torch.set_num_threads(1)
    model = load_method(run, args.method, cfg)
    who = args.policy or args.method
    net = load_policy(policy_dir(run, who, args.seed) / "policy.pt", load_method(run, who, cfg))
    outcome = load_run_outcome(cfg, run)
    if outcome is None:
        raise SystemExit("this config has no reward and termination head (model.outcome)")
    env = make(cfg.evaluate.splits[0])
    ends: dict[str, int] = {"success": 0, "wrong touch": 0, "step limit": 0}
    calls, errors = [], []
    for e in range(args.episodes):
        end, c, err = play(env, net, model, outcome, 900_000 + e)
        ends[end] += 1
        calls += c
        errors += err
    env.close()
    c = np.array(calls)
    console = Console()
    t = Table(title=f"{who}'s policy in {cfg.evaluate.splits[0]}, {args.episodes} episodes")
    for k in ends:
        t.add_column(k, justify="right")
    t.add_row(*(str(v) for v in ends.values()))
    console.print(t)
    t = Table(title=f"{args.method}'s predictions read by the head, {len(c)} steps")
    for col in ("event", "head and env", "head only (false)", "env only (missed)", "agent error mean / max"):
        t.add_column(col, justify="right")
    for name, (h, r) in (("success", (0, 1)), ("failure", (2, 3))):
        both, head, env_ = (
            int((c[:, h] & c[:, r]).sum()),
            int((c[:, h] & ~c[:, r]).sum()),
            int((~c[:, h] & c[:, r]).sum()),
        )
        t.add_row(name, str(both), str(head), str(env_), f"{np.mean(errors):.4f} / {np.max(errors):.4f}")
    console.print(t)


if __name__ == "__main__":
    main()
