"""Stacking: the gym contract, the pick-and-place primitive, mass through the physics, goals, the stacker, planning."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

import envs  # noqa: F401  (registers the grid)
from envs.errors import LayoutError
from envs.registry import ENV_IDS, make
from envs.stacking.sim import BLOCK_HALF, WORKSPACE, Simulation
from envs.stacking.task import MASS_SETS, SPEC
from policy.config import CEMSettings
from policy.mpc import SimulatorPlanner, cem_pick_place

STACKING_IDS = [i for i in ENV_IDS if i.startswith("daft/Stacking")]
ROOT = Path(__file__).resolve().parent.parent
POS = SPEC.classes[0].slices()["position"]


def run_expert(env, seed: int) -> dict:
    obs, info = env.reset(seed=seed)
    while True:
        obs, _, terminated, truncated, info = env.step(env.unwrapped.expert_action(obs))
        if terminated or truncated:
            return info


@pytest.mark.parametrize("env_id", STACKING_IDS)
def test_check_env(env_id):
    env = make(env_id)
    check_env(env.unwrapped, skip_render_check=True)
    env.close()


def test_check_env_pixels():
    env = make("daft/Stacking-4B-v0", obs_mode="pixels", image_size=32)
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=0)
    assert obs.shape == (32, 32, 3) and info["goal_image"].shape == (32, 32, 3)
    assert set(np.unique(info["masks"])) <= {-1, 0, 1, 2, 3}
    env.close()


@pytest.mark.parametrize("env_id", ["daft/Stacking-2B-v0", "daft/Stacking-4B-v0", "daft/Stacking-8B-v0"])
def test_scripted_stacker_achieves_the_goal(env_id):
    env = make(env_id)
    assert all(run_expert(env, seed)["is_success"] for seed in range(3))
    env.close()


def test_goal_stacks_and_success():
    env = make("daft/Stacking-8B-v0")
    env.reset(seed=3)
    lay = env.unwrapped.task.layout
    assert sorted(len(s) for s in lay.stacks) == [2, 3, 3]
    for stack in lay.stacks:  # each stack: one x, y; levels one block apart, bottom on the table
        g = lay.goal[stack]
        assert np.allclose(g[:, :2], g[0, :2])
        assert np.allclose(g[:, 2], BLOCK_HALF * (1 + 2 * np.arange(len(stack))))
    assert set(lay.mass) <= set(MASS_SETS["train"])
    env.close()


def test_pick_on_empty_table_changes_nothing():
    env = make("daft/Stacking-2B-v0")
    obs, _ = env.reset(seed=0)
    pos = obs["objects"][:, POS]
    empty = np.array([0.19, 0.19])  # a corner no block starts on (cells stop at 0.17 m)
    assert np.min(np.linalg.norm(pos[:, :2] - empty, axis=1)) > 0.05
    a = np.concatenate([empty, [0.0, 0.0]]) / WORKSPACE
    after, _, _, _, info = env.step(a)
    assert np.array_equal(after["objects"], obs["objects"])
    assert not info["contacts_gripper"].any()
    env.close()


def test_pick_and_place_moves_the_block_there():
    env = make("daft/Stacking-2B-v0")
    obs, _ = env.reset(seed=1)
    pos = obs["objects"][:, POS]
    place = pos[1, :2]  # block 0 onto block 1
    after, _, _, _, info = env.step(np.concatenate([pos[0, :2], place]) / WORKSPACE)
    new = after["objects"][:, POS]
    assert info["contacts_gripper"][0] and not info["contacts_gripper"][1]
    assert np.linalg.norm(new[0, :2] - place) < 0.01
    assert abs(new[0, 2] - 3 * BLOCK_HALF) < 0.005  # on top of block 1
    assert info["contacts_objects"][0, 1]
    env.close()


def _one_block(mass: float) -> Simulation:
    sim = Simulation()
    sim.reset_world()
    sim.add_block(np.array([-0.1, 0.0, BLOCK_HALF]), 0.0, (1, 0, 0, 1), mass)
    return sim


def test_a_heavier_block_takes_longer_to_lift():
    def steps_to(mass: float, height: float = 0.1) -> int:
        sim = _one_block(mass)
        h = sim.pick_and_place(np.array([-0.1, 0.0]), np.array([0.1, 0.0])).lift_heights
        sim.close()
        return int(np.argmax(h > height))

    light, heavy = steps_to(min(MASS_SETS["test"])), steps_to(max(MASS_SETS["test"]))
    assert heavy > 1.8 * light  # measured: 19 and 42 physics steps (mass 0.5 and 3)


def test_a_heavier_block_falls_faster():
    def fall_steps(mass: float) -> int:
        sim = _one_block(mass)
        sim.set_poses(np.array([[0.0, 0.0, 0.25]]), np.array([[0.0, 0.0, 0.0, 1.0]]))
        n = 0
        while sim.poses()[0][0, 2] > BLOCK_HALF + 0.002:
            sim._step(sim.blocks[0])
            n += 1
        sim.close()
        return n

    assert fall_steps(3.0) < fall_steps(0.5)  # air drag slows the light block more


def test_reset_fixes_masses_and_rejects_bad_ones():
    env = make("daft/Stacking-2B-UnseenMass-v0")
    _, info = env.reset(seed=0, options={"latents": [[3.0], [0.5]]})
    assert info["latents"].tolist() == [[3.0], [0.5]]
    with pytest.raises(LayoutError, match="mass per block"):
        env.reset(seed=0, options={"latents": [[1.0]]})
    with pytest.raises(LayoutError, match="n_blocks"):
        make("daft/Stacking-v0", n_blocks=9)
    env.close()


def test_observe_mass_puts_the_true_mass_in_the_state():
    """Table A11's true latent: the mass is the last attribute, with edges to position and orientation,
    follows a reset's latents, and the scripted stacker still reads the other columns."""
    env = make("daft/Stacking-2B-UnseenMass-v0", observe_mass=True)
    spec = env.unwrapped.object_spec
    c = spec.classes[0]
    assert c.attribute_names()[-1] == "mass" and spec.D == SPEC.D + 1 and spec.name == "stacking-mass"
    assert c.template.G_ss[c.index("position"), c.index("mass")]
    obs, _ = env.reset(seed=0, options={"latents": [[3.0], [0.5]]})
    assert obs["objects"][:, -1].tolist() == [3.0, 0.5]
    assert run_expert(env, 1)["is_success"]
    env.close()


def test_an_evaluation_env_takes_the_configs_env_kwargs():
    from pipelines.config import load_config
    from pipelines.encode import make_env

    cfg = load_config(ROOT / "configs" / "stacking.yaml", "tiny,true_mass")
    env = make_env(cfg, cfg.evaluate.splits[0])
    assert env.unwrapped.object_spec.classes[0].attribute_names()[-1] == "mass"
    env.close()


def test_goal_image_shows_the_goal_arrangement():
    env = make("daft/Stacking-4B-v0", obs_mode="pixels")
    obs, info = env.reset(seed=2)
    goal = info["goal_image"].astype(int)
    start = np.abs(obs.astype(int) - goal).mean()
    while True:
        obs, _, terminated, truncated, info = env.step(env.unwrapped.expert_action(info["objects"]))
        if terminated or truncated:
            break
    assert info["is_success"]
    # the solved scene looks like the goal image (blocks within 3 cm, a pixel or two) and the start did not
    assert np.abs(obs.astype(int) - goal).mean() < 0.3 * start
    env.close()


def test_cem_picks_place_toward_a_known_target():
    """The object-pick CEM finds the object and the place that a score rewards, in a few iterations."""
    target = torch.tensor([0.5, -0.5])
    picks = torch.tensor([[[0.1, 0.1], [-0.6, 0.3], [0.0, 0.0]]])

    def score(a: torch.Tensor) -> torch.Tensor:  # [E, N, 1, 4]: pick object 1, place it at target
        a = a[:, :, 0]
        return -(a[..., :2] - picks[0, 1]).norm(dim=-1) - (a[..., 2:] - target).norm(dim=-1)

    s = CEMSettings(horizon=1, iterations=5, samples=200, pick_scale=0.2)
    best = cem_pick_place(score, picks, torch.ones(1, 3, dtype=torch.bool), s, torch.Generator().manual_seed(0))[:, 0]
    assert (best[0, :2] - picks[0, 1]).norm() < 0.05 and (best[0, 2:] - target).norm() < 0.1


def test_cem_through_the_simulator_solves_two_block_stacks():
    env = make("daft/Stacking-2B-v0")
    planner = SimulatorPlanner(env, CEMSettings(horizon=1, iterations=3, samples=48, memory=0, pick_scale=0.2))
    solved = []
    for seed in range(3):  # measured: 9 of 10 episodes (docs/results-stacking.md)
        planner.reset()
        env.reset(seed=seed)
        while True:
            _, _, terminated, truncated, info = env.step(planner.act()[0].numpy())
            if terminated or truncated:
                break
        solved.append(info["is_success"])
    assert sum(solved) >= 2, solved
    env.close()


@pytest.mark.slow
def test_learned_mass_gives_the_baselines_dafts_theta(tmp_path):
    """`--profile …,learned_mass`: DAFT is trained first, every baseline reads its θ̂ of each block, and a
    baseline's adapted θ̂ in a new env is DAFT's own."""
    from pipelines.config import load_config
    from pipelines.evaluate import adapt_path
    from pipelines.policy import load_method
    from pipelines.run import run_all

    cfg = load_config(ROOT / "configs" / "stacking.yaml", "tiny,learned_mass")
    cfg.policy.methods = ["daft", "gnn"]
    run = tmp_path / "run"
    run_all(cfg, run, until="adapt", progress=False)
    gnn, daft = load_method(run, "gnn", cfg), load_method(run, "daft", cfg)
    assert gnn.latent_size == daft.K > 0
    meta = torch.load(run / "models" / "baseline-gnn.pt", weights_only=False)["meta"]
    assert meta["latent_source"] == "models/daft/step2.2.pt"
    split = cfg.evaluate.splits[0]
    a, b = (json.loads(adapt_path(run, m, split, 0).read_text())["theta"] for m in ("daft", "gnn"))
    assert a is not None and np.allclose(a, b)
