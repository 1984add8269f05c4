"""Spriteworld: the gym contract, rendering and masks, the four tasks, scripted experts, splits, datasets."""

from __future__ import annotations

import cv2
import gymnasium as gym
import h5py
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import envs  # noqa: F401  (registers the grid)
from envs.datasets import collect
from envs.errors import LayoutError
from envs.registry import ENV_IDS, SPRITEWORLD_SPLITS, SPRITEWORLD_TASKS, make
from envs.spec import ObjectBatch
from envs.spriteworld.env import SpriteworldEnv
from envs.spriteworld.scripted import EXTENT, plan_push, plan_reach
from envs.spriteworld.sim import AGENT_HALF
from envs.spriteworld.task import COLOURS, NC, NS, POS, SHAPES, SPLITS, TASKS

SPRITEWORLD_IDS = [i for i in ENV_IDS if i.startswith("daft/Spriteworld")]
TASK_IDS = [f"daft/Spriteworld-{t}-{s}-v0" for t in SPRITEWORLD_TASKS for s in SPRITEWORLD_SPLITS]
BLUE, TRIANGLE = list(COLOURS).index("blue"), NC + SHAPES.index("triangle")


def run_expert(env, seed):
    env = env.unwrapped
    obs, info = env.reset(seed=seed)
    ret = 0.0
    while True:
        state = info["objects"] if env.obs_mode == "pixels" else obs
        obs, r, terminated, truncated, info = env.step(env.expert_action(state))
        ret += r
        if terminated or truncated:
            return info, ret


def test_grid_has_every_task_and_split():
    assert set(TASK_IDS) <= set(SPRITEWORLD_IDS)
    assert "daft/Spriteworld-Single-v0" in SPRITEWORLD_IDS
    assert "daft/PushSwitch-2P-v2" in ENV_IDS  # the Push & Switch ids are untouched
    # each id makes the env of its name: the task and split it says, sprites from that split only
    for name, task in SPRITEWORLD_TASKS.items():
        for split_name, split in SPRITEWORLD_SPLITS.items():
            env = make(f"daft/Spriteworld-{name}-{split_name}-v0").unwrapped
            assert (env.task.task, env.task.split_def.name) == (task, split)
            obs, _ = env.reset(seed=3)
            n = int(obs["present"].sum())
            assert n in env.task.split_def.counts, f"{name}-{split_name}: {n} sprites"
            env.close()


@pytest.mark.parametrize("env_id", SPRITEWORLD_IDS)
def test_check_env_passes_for_every_registered_variant(env_id):
    env = gym.make(env_id)
    check_env(env.unwrapped, skip_render_check=True)
    env.close()


def test_check_env_passes_with_pixels():
    env = SpriteworldEnv(task="object_interaction", obs_mode="pixels", image_size=32, render_mode="rgb_array")
    check_env(env, skip_render_check=True)
    assert env.render().shape == (32, 32, 3)


@pytest.mark.parametrize("task", TASKS)
def test_masks_match_the_sprites(task):
    env = SpriteworldEnv(task=task, split="unseen_colour_shape", obs_mode="pixels", image_size=96)
    kernel = np.ones((3, 3), np.uint8)
    palette = np.array(list(COLOURS.values()))
    for seed in range(4):
        frame, info = env.reset(seed=seed)
        masks, state = info["masks"], info["objects"]
        assert frame.shape == (96, 96, 3) and frame.dtype == np.uint8
        assert masks.shape == (96, 96) and masks.dtype == np.int16
        n = int(state["present"].sum())
        assert set(np.unique(masks)) == {-2, -1, *range(n)}  # every sprite and the agent are seen
        for i in range(n):
            inner = cv2.erode((masks == i).astype(np.uint8), kernel).astype(bool)
            assert inner.sum() > 10
            colour = palette[state["objects"][i, :NC].argmax()]
            assert np.all(frame[inner] == colour), f"sprite {i} interior is not its colour"
        agent = frame[masks == -2].astype(int)  # white on black, anti-aliased: grey levels only
        assert np.all(agent == agent[:, :1]) and agent.max() == 255
        near = cv2.dilate((masks != -1).astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
        far = frame[~near].astype(int)  # background away from sprites: black, or the goal's grey outline
        assert np.all(far == far[:, :1]) and (far.any() == (task == "object_interaction"))


@pytest.mark.parametrize("env_id", TASK_IDS)
def test_scripted_expert_solves_each_task(env_id):
    env = make(env_id)
    results = [run_expert(env, seed) for seed in range(20)]
    rate = np.mean([info["is_success"] for info, _ in results])
    assert rate >= 0.95, f"{env_id}: expert success {rate:.2f}"
    for info, ret in results:  # sparse: 1 on success, on the one sprite that decided it
        assert ret == float(info["is_success"]) == info["rewards"].sum()


def test_touching_a_distractor_ends_the_episode_without_reward():
    env = SpriteworldEnv(task="object_goal", n_objects=5)
    obs, _ = env.reset(seed=0)
    lay = env.task.layout
    wrong = next(i for i in range(lay.n) if i != lay.answer)
    for _ in range(100):
        move = plan_reach(obs["agent"].astype(float), lay.position, lay.shape_names(), wrong)
        obs, r, terminated, truncated, info = env.step(move)
        if terminated or truncated:
            break
    assert terminated and not truncated
    assert r == 0.0 and not info["is_success"] and info["rewards"].sum() == 0
    assert info["contacts_gripper"][wrong] and not info["contacts_gripper"][lay.answer]


def test_pushing_moves_the_target_and_a_wall_stops_it():
    env = SpriteworldEnv(task="object_interaction", single_object=True)
    obs, _ = env.reset(seed=1)
    shapes = env.task.layout.shape_names()
    start = obs["objects"][0, POS : POS + 2].copy()
    side = 1.0 if start[0] < 0.5 else -1.0  # push toward the farther wall, and beyond it
    xs, touched = [], False
    for _ in range(100):
        pos = obs["objects"][:1, POS : POS + 2].astype(float)
        move = plan_push(obs["agent"].astype(float), pos, shapes, 0, np.array([0.5 + side * 1.5, pos[0, 1]]))
        obs, _, _, truncated, info = env.step(move)
        touched |= bool(info["contacts_gripper"][0])
        xs.append(obs["objects"][0, POS])
        if truncated:
            break
    assert touched and (xs[-1] - start[0]) * side > 0.2
    wall = 1.0 if side > 0 else 0.0
    assert abs(xs[-1] - wall) >= EXTENT[shapes[0]][0] - 2e-3  # the wall holds it inside the arena
    assert np.ptp(xs[-5:]) < 1e-3  # … and it no longer moves
    assert AGENT_HALF - 1e-3 <= obs["agent"][0] <= 1.0 - AGENT_HALF + 1e-3
    assert abs(obs["objects"][0, POS + 1] - start[1]) < 0.01  # a flat push moves it straight


def test_objects_block_each_other_and_record_contacts():
    env = SpriteworldEnv(task="object_interaction", n_objects=7)
    seen = False
    for seed in range(4):
        obs, info = env.reset(seed=seed)
        while True:
            obs, _, terminated, truncated, info = env.step(env.expert_action(obs))
            co = info["contacts_objects"]
            assert np.array_equal(co, co.T) and not co.diagonal().any()
            seen |= bool(co.any())
            if terminated or truncated:
                break
    pos = obs["objects"][obs["present"] == 1, POS : POS + 2]
    d = np.linalg.norm(pos[:, None] - pos[None], axis=-1) + np.eye(len(pos))
    assert d.min() > 0.07  # no two sprites pushed into each other
    assert seen


def test_same_seed_same_frames():
    def frames(seed):
        env = SpriteworldEnv(task="object_interaction", obs_mode="pixels", terminate_on_success=False)
        frame, info = env.reset(seed=seed)
        out, masks = [frame], [info["masks"]]
        for a in np.random.default_rng(0).integers(4, size=30):
            frame, *_, info = env.step(int(a))
            out.append(frame)
            masks.append(info["masks"])
        return np.stack(out), np.stack(masks)

    (f1, m1), (f2, m2), (f3, _) = frames(7), frames(7), frames(8)
    assert np.array_equal(f1, f2) and np.array_equal(m1, m2)
    assert not np.array_equal(f1, f3)


@pytest.mark.parametrize("task", TASKS)
@pytest.mark.parametrize("split", list(SPLITS))
def test_splits_never_leak(task, split):
    env = SpriteworldEnv(task=task, split=split)
    counts = set()
    for seed in range(60):
        obs, _ = env.reset(seed=seed)
        rows = obs["objects"][obs["present"] == 1]
        n = len(rows)
        counts.add(n)
        unseen = rows[:, BLUE].any() or rows[:, TRIANGLE].any()
        assert unseen == (split == "unseen_colour_shape"), f"seed {seed}: unseen colour/shape {unseen}"
        assert np.all(obs["objects"][obs["present"] == 0] == 0)
        colour, shape = rows[:, :NC].argmax(1), rows[:, NC : NC + NS].argmax(1)
        if task == "object_comparison":  # all identical but one
            combo = colour * NS + shape
            values, k = np.unique(combo, return_counts=True)
            assert len(values) == 2 and sorted(k) == [1, n - 1]
        if task == "property_comparison":  # exactly one sprite has a colour or a shape nobody else has
            once = lambda v: np.array([np.sum(v == x) == 1 for x in v])  # noqa: E731
            assert (once(colour) | once(shape)).sum() == 1
    allowed = set(SPLITS[split].counts) - ({2} if "comparison" in task else set())
    assert counts <= allowed and len(counts) > 1


def test_single_object_mode_and_its_spec():
    env = make("daft/Spriteworld-Single-v0", obs_mode="pixels")
    frame, info = env.reset(seed=0)
    assert info["objects"]["objects"].shape[0] == 1 and info["split"] == "single"
    info, _ = run_expert(env.unwrapped, 0)
    assert info["is_success"]
    multi = make("daft/Spriteworld-ObjectInteraction-Train-v0").unwrapped.object_spec
    assert env.unwrapped.object_spec.compatible(multi)  # D_single trains the same world model


def test_observation_is_a_valid_object_batch_and_spec_is_right():
    for env_id in TASK_IDS[::3]:
        env = make(env_id)
        spec = env.unwrapped.object_spec
        obs, info = env.reset(seed=0)
        obs2, *_, info = env.step(0)
        M = env.unwrapped.task.n_objects
        attrs = np.stack([obs["objects"], obs2["objects"]])[None]
        batch = ObjectBatch(
            attrs,
            obs["cls"][None],
            obs["present"][None],
            np.eye(4)[None, :2],
            info["rewards"][None, None].repeat(2, 1),
            np.stack([obs["agent"], obs2["agent"]])[None],
        )
        spec.validate(batch)
        assert info["latents"].shape == (M, 0) and spec.latent_names == ()
        assert spec.action_size == 4 and spec.agent_size == 2 and not spec.continuous_actions
        names = spec.classes[0].attribute_names()
        assert names[:4] == ["colour", "shape", "position", "velocity"]
        assert ("target" in names) == ("ObjectGoal" in env_id or "ObjectInteraction" in env_id)
        assert ("goal" in names) == ("ObjectInteraction" in env_id)


def test_actions_index_or_vector():
    env = SpriteworldEnv(task="object_comparison")
    obs, _ = env.reset(seed=0)
    a0 = obs["agent"].copy()
    obs, *_ = env.step(np.array([0.1, 0.0, 0.0, 0.9], np.float32))  # argmax: right
    assert np.allclose(obs["agent"] - a0, [0.05, 0.0], atol=1e-6) or obs["agent"][0] >= 0.95 - 1e-6
    for bad in (4, -1, np.zeros(3), [np.nan] * 4, "up"):
        with pytest.raises(ValueError, match="action"):
            env.step(bad)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"task": "fetch"}, "task"),
        ({"split": "test"}, "split"),
        ({"n_objects": 4}, "n_objects"),
        ({"task": "object_comparison", "split": "unseen_count", "n_objects": 2}, "n_objects"),
        ({"target": ("purple", "circle")}, "target"),
        ({"target": ("blue", "circle")}, "target"),  # blue is unseen in training
        ({"obs_mode": "depth"}, "obs_mode"),
        ({"image_size": 4}, "image_size"),
    ],
)
def test_bad_arguments_are_clear_errors(kwargs, message):
    with pytest.raises(LayoutError, match=message):
        SpriteworldEnv(**kwargs)


def test_collect_writes_a_pixels_dataset(tmp_path):
    out = tmp_path / "sw.h5"
    s = collect(
        "daft/Spriteworld-ObjectGoal-Train-v0",
        episodes=2,
        out=out,
        policy="scripted",
        env_kwargs={"obs_mode": "pixels"},
        progress=False,
    )
    assert s.episodes == 2 and s.success_rate == 1.0 and s.obs_mode == "pixels"
    with h5py.File(out) as f:
        E, S, M = 2, 101, 7
        assert f["frames"].shape == (E, S, 64, 64, 3) and f["masks"].shape == (E, S, 64, 64)
        assert f["latents"].shape == (E, M, 0)
        for e in range(E):
            L, n = int(f["length"][e]), int(f["present"][e].sum())
            masks = f["masks"][e, : L + 1]
            assert set(np.unique(masks[0])) == {-2, -1, *range(n)}
            assert f["frames"][e, L].any() and not f["frames"][e, L + 1 :].any()
            acts = f["actions"][e, :L]
            assert np.all(acts.sum(-1) == 1) and set(np.unique(acts)) == {0.0, 1.0}
    random = collect("daft/Spriteworld-ObjectGoal-Train-v0", 2, tmp_path / "r.h5", policy="random", progress=False)
    with h5py.File(random.path) as f:
        acts = f["actions"][0, : int(f["length"][0])]
        assert np.all(acts.sum(-1) == 1)  # random moves are one-hot too
