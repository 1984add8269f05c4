"""Spriteworld's planner rows: snapshots of the env, the breadth-first search over the agent's lattice
(through the simulator and through a model with the reward and termination head), and a head whose
attention counts (the odd one out among 3 and among 7, any order of the objects)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F

import envs  # noqa: F401  (registers the envs)
from envs.spec import Attribute, EnvSpec, ObjectClass, template
from envs.spriteworld.env import SpriteworldEnv
from envs.spriteworld.scripted import expert_move
from policy.deploy import run_episodes
from policy.lattice import LatticeAgent, LatticeSettings, ModelLattice, SimulatorLattice, search
from policy.networks import Observation
from worldmodel.base import Context, State
from worldmodel.outcome import OutcomeModel


def test_a_restored_snapshot_steps_as_a_plain_step():
    """The pushes of ObjectInteraction re-stepped from a snapshot land where the plain step put them:
    the arena's positions are its whole state (no contact cache carried from move to move)."""
    env = SpriteworldEnv("object_interaction", terminate_on_success=False)
    pushes = 0
    for seed in range(3):
        env.reset(seed=seed)
        for _ in range(40):
            s = env.symbolic()
            move = expert_move("object_interaction", s["objects"], s["present"], s["agent"])
            snap = env.snapshot()
            obs, r, te, tr, info = env.step(move)
            after = (obs["objects"].copy(), obs["agent"].copy(), r, info["is_success"])
            pushes += bool(np.abs(obs["objects"] - snap.states).max() > 1e-6)
            env.restore(snap)
            again, r2, *_, info2 = env.step(move)
            assert np.array_equal(again["objects"], after[0]) and np.array_equal(again["agent"], after[1])
            assert (r2, info2["is_success"]) == after[2:]
            env.release(snap)
    assert pushes > 10  # the check met pushes, not only free moves


def _no_latents(env) -> np.ndarray:
    return np.zeros((env.unwrapped.task.n_objects, 0), np.float32)


def test_the_search_through_the_simulator_solves_the_reach_tasks():
    """The ceiling of the planner rows: the search with the true env as its model reaches the answer."""
    for task in ("ObjectGoal", "ObjectComparison", "PropertyComparison"):
        env = gym.make(f"daft/Spriteworld-{task}-UnseenCount-v0")
        agent = LatticeAgent(SimulatorLattice(env))
        r = run_episodes(env, agent.act, 3, 0, _no_latents(env), None, on_reset=agent.reset)
        assert r["success"] == 1.0, (task, r["successes"])


class MovesModel(torch.nn.Module):
    """A world model of the agent alone: each one-hot move shifts it by 0.05, the objects stay put."""

    def __init__(self, spec: EnvSpec):
        super().__init__()
        self.spec = spec
        self.calls = 0

    def start_context(self, latents):
        return Context(latents=latents, extras={"t": 0})

    def predict(self, state: State, action: torch.Tensor, ctx: Context):
        self.calls += 1
        moves = torch.tensor([[0.0, 0.05], [0.0, -0.05], [-0.05, 0.0], [0.05, 0.0]])
        nxt = State(state.attrs, state.cls, state.present, state.agent + action @ moves)
        return nxt, torch.zeros(state.attrs.shape[:2]), Context(ctx.latents, None, {"t": ctx.extras["t"] + 1})


class WallOutcome:
    """Success at x > 0.62, failure at y < 0.38 or on the column x ≈ 0.55 below y = 0.52 (a wall)."""

    def __call__(self, state: State):
        x, y = state.agent[:, 0], state.agent[:, 1]
        wall = (x - 0.55).abs() < 0.01
        return (x > 0.62).float(), ((y < 0.38) | (wall & (y < 0.52))).float()


def _spec() -> EnvSpec:
    names = ["position"]
    graph = template(
        names, (), ss={"position": ["position"]}, action=[], latent={}, reward=["position"], action_reward=True
    )
    sprite = ObjectClass("sprite", (Attribute("position", 2),), (), graph)
    return EnvSpec("moves", (sprite,), action_size=4, agent_size=2, max_objects=1, continuous_actions=False)


def _obs(agent: tuple[float, float]) -> Observation:
    return Observation(
        torch.zeros(1, 1, 2),
        torch.zeros(1, 1, dtype=torch.long),
        torch.ones(1, 1, dtype=torch.bool),
        torch.tensor([agent]),
    )


def test_the_search_through_a_model_takes_the_shortest_way_round_what_the_head_calls_a_failure():
    """From (0.50, 0.45) the success (x > 0.62) is 3 moves right, but the head calls the column x = 0.55
    below y = 0.52 a failure: the shortest safe path goes up first, then right, and never down."""
    model = MovesModel(_spec())
    moves, where = search(ModelLattice(model, WallOutcome(), None, memory=0), _obs((0.5, 0.45)), LatticeSettings())
    assert moves[:2] == [0, 0] and moves.count(3) == 3 and 1 not in moves, moves
    assert len(moves) == 5 and np.allclose(where[-1], (0.65, 0.55))
    # the agent follows the plan without searching again while the real agent is where it was predicted
    agent = LatticeAgent(ModelLattice(model, WallOutcome(), None, memory=0))
    state = (0.5, 0.45)
    for _ in range(5):
        a = int(agent.act(_obs(state)).argmax())
        state = tuple(np.add(state, [(0, 0.05), (0, -0.05), (-0.05, 0), (0.05, 0)][a]).round(10))
    assert state[0] > 0.62 and agent.searches == 1


def _odd_spec() -> EnvSpec:
    names = ["colour", "position"]
    graph = template(
        names,
        (),
        ss={"colour": ["colour"], "position": ["position"]},
        action=[],
        latent={},
        reward=names,
        action_reward=True,
    )
    sprite = ObjectClass("sprite", (Attribute("colour", 4, True), Attribute("position", 2)), (), graph)
    return EnvSpec("odd", (sprite,), action_size=4, agent_size=2, max_objects=7, continuous_actions=False)


def _odd_batch(B: int, g: torch.Generator) -> tuple[State, torch.Tensor]:
    """Scenes of 3 or 7 sprites of which one has a colour no other has; the agent on a random sprite.
    Labels: success when that sprite is the odd one, failure when it is not."""
    M = 7
    n = torch.where(torch.rand(B, generator=g) < 0.5, 3, 7)
    base = torch.randint(4, (B,), generator=g)
    odd = (base + torch.randint(1, 4, (B,), generator=g)) % 4
    colour = base[:, None].expand(B, M).clone()
    which = (torch.rand(B, generator=g) * n).long()
    colour[torch.arange(B), which] = odd
    pos = torch.rand(B, M, 2, generator=g)
    present = torch.arange(M)[None] < n[:, None]
    attrs = torch.cat([F.one_hot(colour, 4).float(), pos], -1) * present[..., None]
    on = (torch.rand(B, generator=g) * n).long()
    agent = pos[torch.arange(B), on]
    success = (on == which).float()
    return State(attrs, torch.zeros(B, M, dtype=torch.long), present, agent), torch.stack([success, 1 - success], -1)


STEPS = 600  # Adam steps of 128 scenes


def test_the_head_counts_the_odd_one_out_among_3_and_among_7():
    """Which sprite differs is a count (how many others share its colour): a softmax's average reads
    1 of 3 as it reads 2 of 6; the head's summing attention learns it in a few hundred steps."""
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    head = OutcomeModel(_odd_spec(), hidden=32, heads=2)
    head.norm.agent_delta_std.fill_(0.05)
    opt = torch.optim.Adam(head.parameters(), lr=3e-3)
    for _ in range(STEPS):
        state, labels = _odd_batch(128, g)
        loss = F.binary_cross_entropy(head.probabilities(state).clamp(1e-6, 1 - 1e-6), labels)
        opt.zero_grad()
        loss.backward()
        opt.step()
    state, labels = _odd_batch(1000, torch.Generator().manual_seed(1))
    p = head.probabilities(state).detach()
    n = state.present.sum(1)
    for count in (3, 7):
        rows = n == count
        acc = float(((p[rows] > 0.5) == labels[rows].bool()).all(-1).float().mean())
        assert acc > 0.95, (count, acc)


def test_permuting_the_objects_permutes_nothing_in_the_head():
    head = OutcomeModel(_odd_spec(), hidden=32, heads=2).eval()
    state, _ = _odd_batch(16, torch.Generator().manual_seed(2))
    perm = torch.randperm(7)
    shuffled = State(state.attrs[:, perm], state.cls[:, perm], state.present[:, perm], state.agent)
    assert torch.allclose(head.probabilities(state), head.probabilities(shuffled), atol=1e-6)
