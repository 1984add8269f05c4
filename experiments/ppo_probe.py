"""What PPO in imagination does in the real env as it trains: does the gripper go to the objects, touch
them, move them?

PPO learns through a run's world model exactly as the policy stage does (`policy.*` of the config,
overridable with --set); every --every iterations the deterministic policy plays --episodes real
episodes of each training env (θ̂ from Step 4's context, as the learning curve does). Per env:

* distance -- mean over the steps of the x-y distance from the gripper to the nearest object;
* touching -- share of steps in which the gripper touched an object (pybullet contacts);
* moving   -- share of steps in which a lever turned by more than 0.005 rad or a box moved more than 5 mm;
* worst    -- median over the episodes of the largest per-object goal error at the end;
* on goal  -- the share of objects within the success tolerance (0.05) of their goal at the end;
* success;
* imagined -- success of the same policy from the same starts closed loop through the world model
  (scored by the task's own success test on the imagined states): high here and low in the real env is
  a model the policy exploits, low in both a policy that has not learned the task.

    python -m experiments.ppo_probe --run-dir runs/demo [--method daft] [--iterations 100] [--every 10]
        [--episodes 10] [--seed 0] [--config FILE] [--profile cpu] [--set policy.reach=2 ...]

Nothing is written to the run directory.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from rich.console import Console
from rich.table import Table

from envs.push_switch.scripted import K
from envs.push_switch.task import SUCCESS_DISTANCE
from experiments._cli import run_parser
from pipelines.config import load_config
from pipelines.policy import CurveProbe, imagined_env, load_method, make_net, start_pool
from policy.imagination import observation
from policy.networks import Observation, SetActorCritic
from policy.ppo import PPO

TURN, SHIFT = 0.005, 0.005  # rad, m: a lever turn, a box displacement, that counts as moving it


@torch.no_grad()
def imagine(env, model, net: SetActorCritic, sym: dict, theta, pool) -> bool:
    """Whether the policy solves the episode starting at ``sym`` in the world model's imagination."""
    state = observation(sym, theta)
    ctx = model.start_context(state.latents)
    task = env.unwrapped.task
    for _ in range(task.max_steps):
        s, _, ctx = model.predict(state, net.act(state), ctx)
        state = Observation(s.attrs, s.cls, s.present, pool.clamp_agent(s.agent), state.latents)  # as ImaginedEnv
        if task.is_success(state.attrs[0][state.present[0]].numpy()):
            return True
    return False


def play(env, net: SetActorCritic, latents: np.ndarray, theta, episodes: int, model, pool) -> dict[str, float]:
    """The probe's measures over ``episodes`` deterministic episodes (seeds 500, 501, …)."""
    dist, touch, moving, worst, success, on_goal, imagined = [], [], [], [], [], [], []
    for e in range(episodes):
        sym, info = env.reset(seed=500 + e, options={"latents": latents})
        imagined.append(float(imagine(env, model, net, sym, theta, pool)))
        cls = sym["cls"]
        prev = sym["objects"][:, K : K + 4].copy()
        d, c, m = [], [], []
        done = False
        while not done:
            sym, _, te, tr, info = env.step(net.act(observation(sym, theta))[0].numpy())
            done = te or tr
            now = sym["objects"][:, K : K + 4]
            turned = np.abs(now[:, 3] - prev[:, 3]) > TURN
            shifted = np.linalg.norm(now[:, :2] - prev[:, :2], axis=1) > SHIFT
            m.append(bool(np.any(np.where(cls == 1, turned, shifted) & sym["present"])))
            prev = now.copy()
            d.append(float(np.min(np.linalg.norm(now[:, :2] - sym["agent"][:2], axis=1))))
            c.append(bool(np.any(info["contacts_gripper"])))
        dist.append(np.mean(d))
        touch.append(np.mean(c))
        moving.append(np.mean(m))
        worst.append(float(np.max(-np.asarray(info["rewards"]))))
        on_goal.append(float(np.mean(-np.asarray(info["rewards"]) < SUCCESS_DISTANCE)))
        success.append(float(info["is_success"]))
    return {
        "distance": float(np.mean(dist)),
        "touching": float(np.mean(touch)),
        "moving": float(np.mean(moving)),
        "worst": float(np.median(worst)),
        "success": float(np.mean(success)),
        "on goal": float(np.mean(on_goal)),
        "imagined": float(np.mean(imagined)),
    }


def main(argv: Sequence[str] | None = None) -> None:
    ap = run_parser(__doc__.split("\n\n")[0])
    ap.add_argument("--iterations", type=int, default=100)
    ap.add_argument("--every", type=int, default=10)
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0, help="PPO's seed and the probe envs' latents")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    torch.manual_seed(args.seed)
    cfg = load_config(args.config, args.profile, args.set)
    pc = cfg.policy
    run_dir = Path(args.run_dir)
    model = load_method(run_dir, args.method)
    pool = start_pool(run_dir, model, pc)
    source = imagined_env(model, pool, pc, args.seed)
    n_latents = 0 if pool.obs.latents is None else pool.obs.latents.shape[-1]
    net = make_net(model, pc, n_latents)
    learner = PPO(net, pc.ppo, pc.horizon, seed=args.seed)
    probes = CurveProbe(cfg, model, args.seed, n_latents)  # the learning curve's envs, each adapted once

    table = Table(title=f"PPO in imagination through {args.method} (policy.reach {pc.reach:g})")
    for col in (
        "it",
        "imagined r",
        "env",
        "distance",
        "touching",
        "moving",
        "worst",
        "on goal",
        "success",
        "imagined",
    ):
        table.add_column(col, justify="right")
    console = Console(width=140)  # the table's ten columns, also when printed to a file
    t0 = time.perf_counter()
    reward = float("nan")
    for it in range(args.iterations + 1):
        if it:
            reward = learner.iteration(source)["reward"]
        if it % args.every and it != args.iterations:
            continue
        done = []
        for k, (env_id, env, latents, theta) in enumerate(probes.items):
            p = play(env, net, latents, theta, args.episodes, model, pool)
            name = env_id.removeprefix("daft/PushSwitch-")
            done.append(f"{name} {p['success']:.2f}")
            cells = [
                f"{p['distance'] * 100:.1f} cm",
                f"{p['touching']:.2f}",
                f"{p['moving']:.2f}",
                f"{p['worst']:.2f}",
                f"{p['on goal']:.2f}",
            ]
            head = [str(it), f"{reward:.3f}"] if k == 0 else ["", ""]
            table.add_row(*head, name, *cells, f"{p['success']:.2f}", f"{p['imagined']:.2f}")
        # the probe as it goes, so a long run that is stopped still tells what it reached
        line = f"iteration {it}: {time.perf_counter() - t0:.0f} s, imagined r {reward:.3f}, success {', '.join(done)}"
        console.print(line, highlight=False)
    probes.close()
    console.print(table)


if __name__ == "__main__":
    main()
