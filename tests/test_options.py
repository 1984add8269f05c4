"""Object-indexed options (policy/options.py) and the planners' ceiling through the true simulator."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from envs.registry import make
from policy.imagination import observation
from policy.options import ModelRollouts, OptionAgent, OptionSettings, SimulatorRollouts


def test_an_executed_push_ends_where_its_plan_through_the_simulator_said():
    env = make("daft/PushSwitch-2P-v3")
    obs, _ = env.reset(seed=501)
    agent = OptionAgent(SimulatorRollouts(env))
    agent.reset()
    for _ in range(60):  # the approach, read off the state; then the first decision
        obs, r, *_ = env.step(agent.act(observation(obs))[0].numpy())
        if agent.decisions:
            break
    assert agent.decisions == 1, "the fingers never got behind a box"
    while agent.queue:  # the push, then the rest its plan imagined after it
        obs, r, *_ = env.step(agent.act(observation(obs))[0].numpy())
    for _ in range(agent.s.coast):
        obs, r, *_ = env.step(np.array([0.0, 0.0, 0.0, -1.0], np.float32))
    assert r == pytest.approx(agent.predicted, abs=1e-4)
    env.close()


def _solves(env, obs, agent, steps: int) -> bool:
    """Whether ``agent`` ends the episode of ``env`` solved within ``steps`` steps."""
    for _ in range(steps):
        obs, _, terminated, truncated, info = env.step(agent.act(observation(obs))[0].numpy())
        if terminated or truncated:
            break
    env.close()
    return bool(info["is_success"])


def test_options_through_the_simulator_solve_two_boxes():
    env = make("daft/PushSwitch-2P-v3")
    obs, _ = env.reset(seed=500)
    assert _solves(env, obs, OptionAgent(SimulatorRollouts(env)), 100)


def test_candidates_push_along_the_direction_then_rest():
    s = OptionSettings(levels=(0.1, 0.5), steps=(1, 3), coast=2)
    agent = OptionAgent(SimulatorRollouts(make("daft/PushSwitch-2P-v3")), s)
    cand = agent.candidates(np.array([0.6, 0.8]), 0.1)
    assert cand.shape == (4, 5, 4)
    np.testing.assert_allclose(cand[3, :3, :2].numpy(), [[0.3, 0.4]] * 3, atol=1e-6)
    assert (cand[3, 3:, :3] == 0).all() and (cand[0, 1:, :3] == 0).all() and (cand[..., 3] == -1).all()


def test_model_rollouts_score_every_candidate_in_one_batch():
    """Through a world model: one reward per candidate, the recurrent state warmed on real steps."""
    from envs.push_switch.task import SPEC
    from worldmodel.baselines import make_baseline

    env = make("daft/PushSwitch-2P-v3")
    obs, _ = env.reset(seed=0)
    model = make_baseline("gnn", SPEC.with_max_objects(2), hidden=16)
    rollouts = ModelRollouts(model, None, memory=2)
    o = observation(obs)
    rollouts.observe(o, torch.zeros(4))
    cand = OptionAgent(rollouts).candidates(np.array([1.0, 0.0]), 0.0)
    scores = rollouts.final_reward(o, cand)
    assert scores.shape == (cand.shape[0],) and torch.isfinite(scores).all()
    env.close()


# ------------------------------------------------------------------------------ Stacking
def _stacking(n: int = 4, seed: int = 500):
    env = make(f"daft/Stacking-{n}B-v0")
    obs, _ = env.reset(seed=seed)
    return env, obs


def test_every_stacking_pick_grasps_the_block_it_names():
    from policy.options import PlaceAgent

    env, obs = _stacking()
    base = env.unwrapped
    agent = PlaceAgent(SimulatorRollouts(env))
    cand = agent.candidates(obs["objects"])
    pos = obs["objects"][:, 8:11]
    snap = base.snapshot()
    for a in cand[::3]:
        base.restore(snap)
        named = int(np.argmin(np.linalg.norm(pos[:, :2] - a[:2] * agent.scale, axis=1)))
        *_, info = base.step(a)
        assert info["contacts_gripper"][named] and info["contacts_gripper"].sum() == 1
    base.restore(snap)
    base.release(snap)
    env.close()


def test_blocks_in_place_or_buried_leave_the_choice():
    from policy.options import PlaceAgent

    env, obs = _stacking()
    agent = PlaceAgent(SimulatorRollouts(env))
    objects = obs["objects"].copy()
    objects[0, 8:11] = objects[0, 15:18]  # block 0 on its goal (a bottom block's goal is on the table)…
    objects[0, 10] = objects[0, 17] = 0.025
    objects[2, 8:10] = objects[1, 8:10]  # … and block 2 stands on block 1
    objects[2, 10] = objects[1, 10] + 0.05
    _, _, movable = agent._geometry(objects)
    assert 0 not in movable and 1 not in movable and 2 in movable and 3 in movable
    env.close()


def test_places_through_the_simulator_stack_four_blocks():
    from policy.options import PlaceAgent

    env, obs = _stacking()
    assert _solves(env, obs, PlaceAgent(SimulatorRollouts(env)), 8)


def test_a_push_under_way_is_planned_again_from_the_real_state():
    env = make("daft/PushSwitch-2P-v3")
    obs, _ = env.reset(seed=501)
    agent = OptionAgent(SimulatorRollouts(env), OptionSettings(replan=2))
    while not agent.decisions:
        obs, *_ = env.step(agent.act(observation(obs))[0].numpy())
    first = len(agent.queue) + 1  # the push's steps, one of them taken
    for _ in range(2):
        obs, *_ = env.step(agent.act(observation(obs))[0].numpy())
    assert first <= 3 or agent.decisions == 2  # after two steps of a longer push, a second decision
    env.close()
