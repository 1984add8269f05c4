"""Spriteworld through the world models: discrete PPO and CEM, the learned reward and termination,
imagined episodes that end, unseen object counts, the datasets' per-step outcomes, the task configs
and the tiny end-to-end run that writes Tables A4–A7."""

from __future__ import annotations

import csv
import itertools
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
import torch.nn.functional as F

import envs  # noqa: F401  (registers the grid)
from envs.datasets import TrajectoryWindows, collate, collect, file_spec
from envs.registry import make
from envs.spec import Attribute, EnvSpec, ObjectClass, template
from envs.spriteworld.env import SpriteworldEnv
from envs.spriteworld.lattice import greedy, plan_reach
from pipelines.config import for_task, load_config, to_dict, without_tasks
from policy.config import CEMSettings, PPOSettings
from policy.imagination import ImaginedEnv, StartPool, observation
from policy.mpc import cem_discrete
from policy.networks import Observation, SetActorCritic
from policy.ppo import PPO
from worldmodel.base import State
from worldmodel.baselines import BASELINES, make_baseline
from worldmodel.config import DAFTConfig
from worldmodel.daft import DAFTWorldModel
from worldmodel.outcome import OutcomeModel, train_outcome

ROOT = Path(__file__).resolve().parent.parent
SPRITEWORLD = ROOT / "configs" / "spriteworld.yaml"
GOAL_TRAIN = "daft/Spriteworld-ObjectGoal-Train-v0"
GOAL_UNSEEN_COUNT = "daft/Spriteworld-ObjectGoal-UnseenCount-v0"
NO_TERMINATION = {"terminate_on_success": False, "terminate_on_failure": False}
SMALL_DAFT = DAFTConfig(mlp=16, gru=16, binding_hidden=16, latent_hidden=16, interaction_hidden=16)


@pytest.fixture(scope="module")
def goal_data(tmp_path_factory) -> dict[str, Path]:
    """ObjectGoal training-split episodes that run on after success and failure: the scripted expert
    (with random moves, many success steps) and random moves (some wrong touches)."""
    folder = tmp_path_factory.mktemp("spriteworld")
    paths = {}
    for policy, seed in (("noisy", 0), ("random", 1000)):
        paths[policy] = folder / f"{policy}.h5"
        collect(
            GOAL_TRAIN,
            episodes=20,
            out=paths[policy],
            policy=policy,
            seed=seed,
            progress=False,
            env_kwargs={**NO_TERMINATION, "max_steps": 30},
        )
    return paths


def _pool(model, path: Path) -> StartPool:
    """A start pool read as ``pipelines.policy.start_pool`` reads one: whole episodes of the file."""
    with h5py.File(path, "r") as f:
        shortest = int(f["length"][:].min())
    ds = TrajectoryWindows(path, window=shortest)
    return StartPool(model, [collate([ds[i] for i in range(len(ds))])], stride=1)


# ------------------------------------------------------------------------------ end to end
def _mtimes(folder: Path) -> dict[str, float]:
    return {str(p.relative_to(folder)): p.stat().st_mtime_ns for p in folder.rglob("*") if p.is_file()}


@pytest.mark.slow
def test_tiny_profile_writes_every_table(tmp_path: Path):
    """The whole Spriteworld pipeline over two tasks: every table of the report, the reward-head and
    graph outputs of each task, and a second run that resumes from what is there instead of retraining."""
    from pipelines.run import run_all

    cfg = load_config(SPRITEWORLD, "tiny", ["tasks=[ObjectGoal,ObjectComparison]"])
    run_dir = tmp_path / "run"
    run_all(cfg, run_dir, progress=False)

    report = (run_dir / "report.md").read_text()
    for heading in ("Table A4", "Table A5", "Table A6", "Table A7", "Real env steps", "Reward and termination head"):
        assert heading in report, heading
    assert "Table A7: DAFT@options" in report  # the planner's rows (policy/lattice.py) have theirs too
    with open(run_dir / "report.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    got = {(r["task"], r["method"], r["split"]) for r in rows}
    splits = ("train", "unseen_count", "unseen_colour_shape")
    want = set(itertools.product(cfg.tasks, cfg.policy.methods, splits))
    assert got == want and len(rows) == len(want)
    for r in rows:
        assert 0.0 <= float(r["success_mean"]) <= 1.0
    for task in cfg.tasks:
        assert (run_dir / task / "metrics" / "outcome.json").exists(), task
        assert (run_dir / task / "figures" / "graphs.png").exists(), task
        assert f"| {task} |" in report

    trained = {task: _mtimes(run_dir / task / "models") | _mtimes(run_dir / task / "policies") for task in cfg.tasks}
    assert all(trained.values())
    t0 = time.perf_counter()
    run_all(cfg, run_dir, progress=False)
    again = time.perf_counter() - t0
    for task in cfg.tasks:
        assert _mtimes(run_dir / task / "models") | _mtimes(run_dir / task / "policies") == trained[task], task
    assert "Table A7" in (run_dir / "report.md").read_text()
    assert again < 30, f"the resumed run took {again:.1f} s"


# ------------------------------------------------------------------------------ discrete PPO
SEQUENCE = (2, 1)  # the moves that pay, at steps 0 and 1


def _step_spec() -> EnvSpec:
    thing = ObjectClass(
        "thing",
        (Attribute("position", 2),),
        (),
        template(["position"], [], ss={"position": ["position"]}, action=[], latent={}, reward=[], action_reward=True),
    )
    return EnvSpec("two-steps", (thing,), action_size=4, agent_size=2, max_objects=1, continuous_actions=False)


class TwoStepSource:
    """``n`` episodes of two steps: reward 1 at the second step only if the moves were 2 then 1. The
    agent state is (step index, 0), so the policy can tell the two steps apart."""

    episodic = True

    def __init__(self, n: int):
        self.n = n
        self.t = 0
        self.first = torch.zeros(n, dtype=torch.long)

    def _obs(self) -> Observation:
        agent = torch.zeros(self.n, 2)
        agent[:, 0] = float(self.t)
        return Observation(
            torch.full((self.n, 1, 2), 0.5),
            torch.zeros(self.n, 1, dtype=torch.long),
            torch.ones(self.n, 1, dtype=torch.bool),
            agent,
        )

    def reset(self) -> Observation:
        self.t = 0
        return self._obs()

    def step(self, action: torch.Tensor):
        assert action.shape == (self.n, 4) and bool(((action == 0) | (action == 1)).all())
        assert bool((action.sum(-1) == 1).all()), "a categorical policy sends one-hot moves"
        move = action.argmax(-1)
        if self.t == 0:
            self.first = move
            self.t = 1
            self.final = self._obs()
            zeros = torch.zeros(self.n, dtype=torch.bool)
            return self.final, torch.zeros(self.n), zeros, zeros
        reward = ((self.first == SEQUENCE[0]) & (move == SEQUENCE[1])).float()
        self.t = 0
        self.final = self._obs()
        done = torch.ones(self.n, dtype=torch.bool)
        return self.reset(), reward, done, torch.zeros(self.n, dtype=torch.bool)


def test_categorical_ppo_learns_a_two_step_discrete_task():
    """Spriteworld's policies are categorical over four moves: PPO must sample, score and update
    move indices, and assign the second step's reward to the first step's move (chance: 1/16)."""
    torch.manual_seed(0)
    spec = _step_spec()
    net = SetActorCritic(spec, 0, hidden=(32, 32), embed=16)
    assert net.discrete
    source = TwoStepSource(128)
    learner = PPO(net, PPOSettings(lr=0.01, entropy=0.001, minibatch=128, epochs=4), horizon=2, seed=0)
    successes = []
    for _ in range(12):
        stats = learner.iteration(source)
        successes.append(2 * stats["reward"])  # one paying step in two
    assert np.mean(successes[:2]) < 0.25, successes[:2]
    assert np.mean(successes[-3:]) > 0.6, successes
    first = net.act(source.reset())
    source.t = 1
    second = net.act(source._obs())
    assert first.shape == (128, 4) and bool((first.sum(-1) == 1).all())
    assert set(first.argmax(-1).tolist()) == {SEQUENCE[0]}
    assert set(second.argmax(-1).tolist()) == {SEQUENCE[1]}


# ------------------------------------------------------------------------------ imagination
class ScriptedOutcome:
    """A reward and termination head by rule: at the 2nd step the even rows succeed, at the 3rd row 1
    fails, at the 5th row 3 fails; other probabilities stay below one half."""

    def __init__(self):
        self.calls = 0

    def __call__(self, state: State):
        self.calls += 1
        rows = torch.arange(state.attrs.shape[0])
        succeed = (rows % 2 == 0) & (self.calls == 2)
        fail = ((rows == 1) & (self.calls == 3)) | ((rows == 3) & (self.calls == 5))
        return torch.where(succeed, 0.9, 0.3), torch.where(fail, 0.8, 0.4)


def _in_pool(pool: StartPool, obs: Observation, row: int) -> bool:
    same = (pool.obs.attrs == obs.attrs[row]).flatten(1).all(1)
    same &= (pool.obs.agent == obs.agent[row]).all(1)
    same &= (pool.obs.cls == obs.cls[row]).all(1) & (pool.obs.present == obs.present[row]).all(1)
    return bool(same.any())


def _rows_equal(a: Observation, b: Observation, row: int) -> bool:
    return bool(torch.equal(a.attrs[row], b.attrs[row]) and torch.equal(a.agent[row], b.agent[row]))


def test_imagined_episodes_end_where_the_learned_termination_says(goal_data):
    """With an outcome head, imagination pays 1 exactly where it predicts success, ends episodes where
    it predicts success or failure, and restarts those from a real start with a cleared recurrent
    state; the rest run on to the horizon, where they are truncated."""
    torch.manual_seed(0)
    spec = file_spec(goal_data["noisy"])
    model = DAFTWorldModel(spec, SMALL_DAFT)
    pool = _pool(model, goal_data["noisy"])
    n, horizon = 6, 5
    env = ImaginedEnv(model, pool, n=n, horizon=horizon, seed=0, outcome=ScriptedOutcome())
    obs = env.reset()
    assert all(_in_pool(pool, obs, r) for r in range(n))
    ends = {2: [0, 2, 4], 3: [1], 5: [3]}
    for t in range(1, horizon + 1):
        a = F.one_hot(torch.arange(n) % 4, 4).float()
        obs, reward, terminated, truncated = env.step(a)
        ended = torch.zeros(n, dtype=torch.bool)
        ended[ends.get(t, [])] = True
        assert terminated.tolist() == ended.tolist(), t
        paid = ended if t == 2 else torch.zeros(n, dtype=torch.bool)  # failures pay nothing
        assert reward.tolist() == paid.float().tolist(), t
        # at the horizon the episodes that did not end there are cut off (the learner bootstraps them)
        assert truncated.tolist() == ((~ended).tolist() if t == horizon else [False] * n), t
        if t == horizon:
            break
        for r in range(n):
            if ended[r]:  # a new real start, not the state the model predicted
                assert _in_pool(pool, obs, r) and not _rows_equal(obs, env.final, r), (t, r)
            else:
                assert _rows_equal(obs, env.final, r), (t, r)
        if ended.any():
            hidden = env._ctx.hidden.reshape(n, -1)
            assert bool((hidden[ended] == 0).all()), "an ended episode's recurrent state is cleared"
            assert bool((hidden[~ended] != 0).any(1).all()), "running episodes keep theirs"


def test_a_start_pool_takes_episodes_that_end_on_their_first_step(tmp_path: Path):
    """The ``starts`` datasets stop at success or failure, and a random first move sometimes touches a
    sprite (about 1.4 % of the default 1000 episodes): such an episode sets the window to one state,
    and the pool must still hold every episode's first state instead of none at all."""
    from pipelines.config import PolicyConfig
    from pipelines.policy import start_pool

    path = tmp_path / "data" / "starts.h5"
    collect(GOAL_TRAIN, episodes=4, out=path, policy="random", seed=68, progress=False, env_kwargs={"max_steps": 2})
    d = _arrays(path)
    assert 1 in d["length"].tolist(), "seed 68 no longer draws an episode that ends on its first step"
    model = make_baseline("deep_sets", file_spec(path), hidden=16)
    pool = start_pool(tmp_path, model, PolicyConfig(starts=["starts"], start_stride=1))
    assert pool.size >= len(d["length"])
    first = _states(d, np.arange(len(d["length"])), np.zeros(len(d["length"]), int))
    starts = Observation(first.attrs, first.cls, first.present, first.agent)
    assert all(_in_pool(pool, starts, e) for e in range(len(d["length"])))


# ------------------------------------------------------------------------------ the real env
def _reachable_distractor(env: SpriteworldEnv, seed: int):
    """After a reset with ``seed``: the observation and a sprite other than the answer that the agent
    can walk to while keeping clear of the rest (None if there is none)."""
    obs, _ = env.reset(seed=seed)
    lay = env.task.layout
    shapes = lay.shape_names()
    for wrong in (i for i in range(lay.n) if i != lay.answer):
        agent = obs["agent"].astype(float)
        if plan_reach(agent, lay.position, shapes, wrong) is not None:
            return obs, wrong
    return None, None


def test_a_distractor_touch_ends_the_real_episode_unsuccessfully():
    """The reach tasks fail an episode on a wrong touch: the env must end it (no reward, ``is_failure``),
    and the datasets, which run on after failure, must still see ``is_failure`` at that step."""
    for seed in range(20):
        env = SpriteworldEnv(task="object_goal", n_objects=5)
        obs, wrong = _reachable_distractor(env, seed)
        if wrong is not None:
            break
    else:  # pragma: no cover
        pytest.fail("no layout with a reachable distractor in 20 seeds")
    lay = env.task.layout
    moves = []
    for _ in range(100):
        move = plan_reach(obs["agent"].astype(float), lay.position, lay.shape_names(), wrong)
        move = greedy(obs["agent"].astype(float), lay.position[wrong]) if move is None else move
        moves.append(move)
        obs, r, terminated, truncated, info = env.step(move)
        assert not info["is_failure"] or terminated
        if terminated or truncated:
            break
    assert terminated and not truncated
    assert r == 0.0 and not info["is_success"] and info["is_failure"]
    assert info["contacts_gripper"][wrong] and info["rewards"].sum() == 0

    # the same walk with terminate_on_failure off: the touch is reported, the episode goes on
    env = SpriteworldEnv(task="object_goal", n_objects=5, terminate_on_failure=False)
    env.reset(seed=seed)
    for k, move in enumerate(moves):
        obs, r, terminated, truncated, info = env.step(move)
        assert not terminated and not truncated
        assert info["is_failure"] == (k == len(moves) - 1), k
    assert not info["is_success"] and r == 0.0
    obs, r, terminated, truncated, info = env.step(moves[-1])  # one more step onto the distractor
    assert not terminated and info["is_failure"] and not info["is_success"]


# ------------------------------------------------------------------------------ unseen counts
def test_a_split_with_more_sprites_than_training_works():
    """The unseen-count split shows 8 sprites to models built for the training split's 7: no world
    model, reward head or policy may have the object count baked in."""
    torch.manual_seed(0)
    spec = make(GOAL_TRAIN).unwrapped.object_spec
    assert spec.max_objects == 7
    env = make(GOAL_UNSEEN_COUNT, n_objects=8).unwrapped
    sym, _ = env.reset(seed=0)
    obs = Observation.cat([observation(sym), observation(env.reset(seed=1)[0])])
    assert obs.attrs.shape[1] == 8 and bool((obs.present.sum(1) == 8).all())
    action = F.one_hot(torch.tensor([0, 3]), 4).float()
    state = State(obs.attrs, obs.cls, obs.present, obs.agent)
    models = {"daft": DAFTWorldModel(spec, SMALL_DAFT)}
    models |= {name: make_baseline(name, spec, hidden=16, relative=True) for name in BASELINES}
    for name, model in models.items():
        model.eval()
        with torch.no_grad():
            nxt, rewards, _ = model.predict(state, action, model.start_context(None))
        assert nxt.attrs.shape == (2, 8, spec.D) and nxt.agent.shape == (2, 2), name
        assert rewards.shape == (2, 8) and bool(torch.isfinite(nxt.attrs).all()), name
    p_success, p_failure = OutcomeModel(spec, hidden=16)(state)
    assert p_success.shape == p_failure.shape == (2,)
    assert bool(((p_success >= 0) & (p_success <= 1) & (p_failure >= 0) & (p_failure <= 1)).all())
    net = SetActorCritic(spec, 0, hidden=(16, 16), embed=16)
    move = net.act(obs)
    assert move.shape == (2, 4) and bool((move.sum(-1) == 1).all())
    dist, value = net(obs)
    assert dist.probs.shape == (2, 4) and value.shape == (2,)
    env.step(move[0].numpy())  # the env takes the policy's one-hot move


# ------------------------------------------------------------------------------ datasets and the head
def _arrays(path: Path) -> dict[str, np.ndarray]:
    with h5py.File(path, "r") as f:
        return {k: f[k][:] for k in ("attrs", "agent", "cls", "present", "successes", "failures", "rewards", "length")}


def _states(d: dict[str, np.ndarray], e: np.ndarray, t: np.ndarray) -> State:
    """The states s^t of episodes e (one per pair)."""
    return State(
        torch.from_numpy(d["attrs"][e, t]),
        torch.from_numpy(d["cls"][e]).long(),
        torch.from_numpy(d["present"][e]).bool(),
        torch.from_numpy(d["agent"][e, t]),
    )


def test_outcome_head_learns_success_and_failure(goal_data):
    """The datasets' per-step ``successes`` and ``failures`` are what the env said, and the reward and
    termination head learns both from them, on the state each step arrived in: precision as well as
    recall (a head that says "yes" everywhere has full recall), and "no" just before the goal."""
    data = {policy: _arrays(path) for policy, path in goal_data.items()}
    for policy, d in data.items():
        succ, fail = d["successes"], d["failures"]
        steps = np.arange(succ.shape[1])[None] < d["length"][:, None]
        assert np.array_equal(succ, (d["rewards"].sum(-1) > 0) & steps), policy
        assert not (succ & fail).any() and not (fail & ~steps).any(), policy
    assert data["noisy"]["successes"].sum() > 50  # the expert reaches its target
    assert data["random"]["failures"].sum() > 10  # random moves touch distractors
    paths = list(goal_data.values())
    spec = file_spec(paths[0])
    head, metrics = train_outcome(paths, spec, steps=300, hidden=64, batch_size=128, seed=0)
    train = metrics["train"]
    assert train["success"]["positives"] > 0 and train["failure"]["positives"] > 0
    for name in ("success", "failure"):
        assert train[name]["recall"] > 0.8, (name, train[name])
        assert train[name]["precision"] > 0.7, (name, train[name])
    # read independently of the head's own scores: the state after step t is s^{t+1}
    for policy, d in data.items():
        for j, key in enumerate(("successes", "failures")):
            e, t = np.nonzero(d[key])
            if len(e):
                p = head(_states(d, e, t + 1))[j]
                assert float((p > 0.5).float().mean()) > 0.8, (policy, key)
        first = [(e, int(d["successes"][e].argmax())) for e in range(len(d["length"])) if d["successes"][e].any()]
        e, t = (np.array(x) for x in zip(*first))
        e, t = e[t > 0], t[t > 0]
        if len(e):  # the state a successful step starts from has not reached the goal yet
            p_success = head(_states(d, e, t))[0]
            assert float((p_success < 0.5).float().mean()) > 0.8, (policy, float((p_success < 0.5).float().mean()))


def test_skip_success_leaves_out_goal_windows(goal_data):
    """Spriteworld's Step 1 (D.2.3) learns on every transition but those that reach the goal: no kept
    window may hold a success step among its transitions, and some windows must go."""
    path = goal_data["noisy"]
    with h5py.File(path, "r") as f:
        hit = f["successes"][:]
    window = 6
    every = TrajectoryWindows(path, window)
    kept = TrajectoryWindows(path, window, skip_success=True)
    assert 0 < len(kept) < len(every)
    assert set(kept.index) < set(every.index)
    for e, t in kept.index:
        assert not hit[e, t : t + window - 1].any(), (e, t)
    # the windows left out are exactly those with a success among their transitions
    dropped = set(every.index) - set(kept.index)
    assert all(hit[e, t : t + window - 1].any() for e, t in dropped)


# ------------------------------------------------------------------------------ configs
def _strings(v):
    if isinstance(v, str):
        yield v
    elif isinstance(v, dict):
        for x in v.values():
            yield from _strings(x)
    elif isinstance(v, list):
        for x in v:
            yield from _strings(x)


def test_for_task_fills_env_ids_and_keeps_only_used_datasets():
    """A task's sub-run must name its own envs and collect only what its stages read; the task-free
    part (pretrain) keeps the frames only."""
    cfg = load_config(SPRITEWORLD)
    assert cfg.tasks == ["ObjectGoal", "ObjectInteraction", "ObjectComparison", "PropertyComparison"]
    sub = for_task(cfg, "ObjectGoal")
    assert sub.tasks == []
    assert not [s for s in _strings(to_dict(sub)) if "{task}" in s]
    assert set(sub.collect.datasets) == {"single", "multi_expert", "multi_random", "starts", "events"}
    assert "frames" not in sub.collect.datasets and "test_frames" not in sub.collect.datasets
    assert sub.collect.datasets["single"].env == "daft/Spriteworld-ObjectGoal-Single-v0"
    assert sub.policy.real_envs == [GOAL_TRAIN]
    assert sub.evaluate.splits == [
        GOAL_TRAIN,
        GOAL_UNSEEN_COUNT,
        "daft/Spriteworld-ObjectGoal-UnseenColourShape-v0",
    ]
    for d in sub.collect.datasets.values():
        make(d.env).close()  # every filled id exists
    other = for_task(cfg, "PropertyComparison")
    assert other.collect.datasets["multi_random"].env == "daft/Spriteworld-PropertyComparison-Train-v0"
    assert "{task}" in cfg.collect.datasets["single"].env  # the config itself is left as it was

    free = without_tasks(cfg)
    assert free.tasks == []
    assert set(free.collect.datasets) == {"frames", "test_frames"}


# ------------------------------------------------------------------------------ discrete CEM
def test_discrete_cem_finds_the_best_sequence():
    """CEM over moves (Spriteworld's planner) must refit per-step categoricals to the elites, each
    search of a batch on its own score: the argmax of each is its best 3-move sequence."""
    targets = torch.tensor([[2, 0, 3], [1, 1, 2]])  # one sequence per search
    best = F.one_hot(targets, 4).float()  # [E, H, A]

    def score(cand: torch.Tensor) -> torch.Tensor:  # [E, N, H, A] -> [E, N]
        matches = (cand * best[:, None]).sum((-1, -2))
        return matches + 10.0 * (matches == 3)

    settings = CEMSettings(horizon=3, iterations=5, samples=200, elite_fraction=0.1)
    g = torch.Generator().manual_seed(0)
    probs = cem_discrete(score, 3, 4, settings, g, batch=2)
    assert probs.shape == (2, 3, 4)
    assert torch.allclose(probs.sum(-1), torch.ones(2, 3))
    assert bool((probs >= settings.min_std / 2).all()), "no move is ruled out for good"
    assert probs.argmax(-1).tolist() == targets.tolist()
    assert bool((probs.max(-1).values > 0.5).all())


class LatticeModel(torch.nn.Module):
    """A world model of the agent alone: each one-hot move shifts it by 0.05, objects stay put."""

    def __init__(self, spec: EnvSpec):
        super().__init__()
        self.spec = spec

    def start_context(self, latents):
        from worldmodel.base import Context

        return Context(latents=latents)

    def rollout(self, state: State, actions: torch.Tensor, ctx):
        moves = torch.tensor([[0.0, 0.05], [0.0, -0.05], [-0.05, 0.0], [0.05, 0.0]])
        agent = state.agent[:, None] + (actions @ moves).cumsum(1)  # [B, H, 2]
        H = actions.shape[1]
        attrs = state.attrs[:, None].expand(-1, H, -1, -1)
        return attrs, torch.zeros(attrs.shape[:3]), agent


class RightWallOutcome:
    """Success once the agent is past x = 0.62, failure once it is below y = 0.38."""

    def __call__(self, state: State):
        x, y = state.agent[:, 0], state.agent[:, 1]
        return (x > 0.62).float(), (y < 0.38).float()


def test_discrete_mpc_plans_to_the_heads_success_and_around_its_failure():
    """CEM over discrete moves through the model with the reward and termination head: from (0.5, 0.4)
    the plan goes right (success in three moves) and never down (a failure in one)."""
    from policy.mpc import MPCAgent

    spec = _step_spec()
    agent = MPCAgent(
        LatticeModel(spec), CEMSettings(horizon=4, samples=64, iterations=3, memory=0), outcome=RightWallOutcome()
    )
    state = State(
        torch.zeros(2, 1, spec.D),
        torch.zeros(2, 1, dtype=torch.long),
        torch.ones(2, 1, dtype=torch.bool),
        torch.tensor([[0.5, 0.4], [0.5, 0.4]]),
    )
    moves = [agent.act_batch(state).argmax(-1) for _ in range(3)]
    assert all(bool((m == 3).all()) for m in moves), moves


def test_task_settings_overlay_one_task_and_are_checked_at_load():
    """A task's own overrides reach its sub-run only, and a wrong key in them fails before any work."""
    from pipelines.config import ConfigError

    cfg = load_config(SPRITEWORLD, "tiny", ["task_settings={ObjectGoal: {policy: {iterations: 7}}}"])
    assert for_task(cfg, "ObjectGoal").policy.iterations == 7
    assert for_task(cfg, "ObjectComparison").policy.iterations == cfg.policy.iterations != 7
    with pytest.raises(ConfigError, match=r"policy\.bogus"):
        load_config(SPRITEWORLD, "tiny", ["task_settings={ObjectGoal: {policy: {bogus: 1}}}"])
