"""Push & Switch: gymnasium compliance, determinism, physics of the latents, reward and success, bad layouts."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from envs.errors import LayoutError
from envs.push_switch import SPEC, PushSwitchEnv, split_name
from envs.push_switch.scripted import LEVER_Z, TRAVEL_Z, Drive, K, env_drive, scripted_action
from envs.push_switch.sim import ANGLE_LIMIT
from envs.push_switch.task import GOAL_ANGLE_RANGE
from envs.registry import ENV_IDS, make

POS = slice(K, K + 3)


@pytest.mark.parametrize("env_id", list(ENV_IDS))
def test_check_env_passes_for_every_registered_variant(env_id):
    env = gym.make(env_id)
    check_env(env.unwrapped, skip_render_check=True)
    env.close()


def test_check_env_passes_with_pixels():
    env = PushSwitchEnv(n_boxes=1, n_switches=1, obs_mode="pixels", image_size=32, render_mode="rgb_array")
    check_env(env)
    env.close()


def rollout(env, seed, actions, options=None):
    obs, info = env.reset(seed=seed, options=options)
    states = [obs["objects"].copy()]
    for a in actions:
        obs, *_ = env.step(a)
        states.append(obs["objects"].copy())
    return np.stack(states)


def test_same_seed_same_trajectory():
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (60, 4)).astype(np.float32)
    a, b = make("daft/PushSwitch-2P2S-v2"), make("daft/PushSwitch-2P2S-v2")
    t1 = rollout(a.unwrapped, 5, actions)
    rollout(a.unwrapped, 9, actions)  # another episode in between must not leak into the next
    t2 = rollout(a.unwrapped, 5, actions)
    t3 = rollout(b.unwrapped, 5, actions)
    np.testing.assert_array_equal(t1, t2)
    np.testing.assert_array_equal(t1, t3)
    assert not np.array_equal(t1, rollout(b.unwrapped, 6, actions))


def waypoint_actions(env, seed, waypoints, steps_each, speeds=None):
    """Open-loop actions that drive the gripper through waypoints, recorded once and replayed on other θ."""
    obs, _ = env.reset(seed=seed)
    actions = []
    for k, (wp, n) in enumerate(zip(waypoints, steps_each)):
        speed = 1.0 if speeds is None else speeds[k]
        for _ in range(n):
            a = np.clip((np.asarray(wp) - obs["agent"][:3]) / 0.05, -speed, speed)
            a = np.append(a, -1.0).astype(np.float32)
            obs, *_ = env.step(a)
            actions.append(a)
    return actions


def push_distance(latents, physics="v2"):
    env = PushSwitchEnv(n_boxes=1, physics=physics)
    obs, _ = env.reset(seed=2)
    box = obs["objects"][0, POS]
    start = box[:2] - [0.06, 0.0]
    # behind the box (from -x), down, then a push of 0.2 m in +x and a pause while it slides
    wps = [[*start, 0.1], [*start, 0.03], [start[0] + 0.2, start[1], 0.03], [start[0] + 0.2, start[1], 0.03]]
    actions = waypoint_actions(env, 2, wps, [8, 4, 5, 15])
    states = rollout(env, 2, actions, options={"latents": latents})
    return float(np.linalg.norm(states[-1, 0, POS] - states[0, 0, POS]))


def test_a_restored_snapshot_replays_the_same_steps():
    """Planning with the simulator (experiments/oracle_mpc.py) plays candidates out from a snapshot."""
    env = make("daft/PushSwitch-2S-v2")
    base = env.unwrapped
    obs, _ = env.reset(seed=3)
    for _ in range(5):
        obs, *_ = env.step(scripted_action(obs["objects"], obs["cls"], obs["agent"]))
    snap = base.snapshot()
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (12, 4)).astype(np.float32)
    first = [env.step(a) for a in actions]
    base.restore(snap)
    again = [env.step(a) for a in actions]
    base.release(snap)
    for (o1, r1, *_), (o2, r2, *_) in zip(first, again, strict=True):  # pybullet restores to ~1e-8
        np.testing.assert_allclose(o1["objects"], o2["objects"], atol=1e-6)
        np.testing.assert_allclose(o1["agent"], o2["agent"], atol=1e-6)
        assert r1 == pytest.approx(r2, abs=1e-5)


@pytest.mark.parametrize("version, hidden", [("v2", False), ("v1", False), ("v0", True)])
def test_only_v0_keeps_the_servo_target_as_hidden_state(version, hidden):
    """v1 and v2 take each displacement from the grip site, so what follows a state is fixed by the
    physics alone; v0 adds it to the last target, which a fast move leaves ahead of the gripper."""
    env = make(f"daft/PushSwitch-2P-{version}")
    base = env.unwrapped
    env.reset(seed=0)
    for _ in range(5):
        env.step(np.array([1.0, 0.0, 0.0, 0.0], np.float32))
    snap = base.snapshot()
    rest = np.zeros(4, np.float32)
    x_true = [env.step(rest)[0]["agent"][0] for _ in range(3)]
    base.restore(snap)
    base._target = base.sim.gripper_state()[0]  # the same physics, with the target where the gripper is
    x_moved = [env.step(rest)[0]["agent"][0] for _ in range(3)]
    base.release(snap)
    gap = float(np.max(np.abs(np.subtract(x_true, x_moved))))
    assert (gap > 1e-3) if hidden else (gap < 1e-6)


def test_the_v0_and_v1_ids_are_made_but_not_listed():
    assert "daft/PushSwitch-2S-v0" not in ENV_IDS and "daft/PushSwitch-2S-v1" not in ENV_IDS
    v1 = make("daft/PushSwitch-2S-v1").unwrapped
    assert (v1.servo, v1.task.switch_goals, v1.sim.hard_stops) == ("relative", "range", False)
    assert make("daft/PushSwitch-2S-v0").unwrapped.servo == "accumulate"
    assert make("daft/PushSwitch-2S-v2").unwrapped.servo == "relative"
    with pytest.raises(LayoutError, match="servo must be one of"):
        PushSwitchEnv(servo="teleport")


def test_latents_act_through_the_physics_of_a_push():
    slippery, rough = push_distance([[6.0, 0.4]]), push_distance([[6.0, 1.0]])
    light, heavy = push_distance([[4.0, 0.8]]), push_distance([[10.0, 0.8]])
    assert slippery > rough + 0.02, (slippery, rough)
    assert light > heavy + 0.01, (light, heavy)


def lever_turn(latents, physics="v2"):
    env = PushSwitchEnv(n_boxes=0, n_switches=1, physics=physics)
    obs, _ = env.reset(seed=4)
    pivot = obs["objects"][0, K : K + 2]
    contact = pivot + [0.036, 0.0]
    # from -y of the arm, a short slow push in +y at arm height, then back off and let it coast
    wps = [
        [contact[0], contact[1] - 0.025, 0.1],
        [contact[0], contact[1] - 0.025, 0.03],
        [contact[0], contact[1] - 0.002, 0.03],
        [contact[0], contact[1] - 0.03, 0.03],
    ]
    actions = waypoint_actions(env, 4, wps, [8, 4, 3, 6], speeds=[1, 1, 0.3, 1])
    states = rollout(env, 4, actions, options={"latents": latents})
    return float(abs(states[-1, 0, K + 3] - states[0, 0, K + 3]))


def test_v3s_push_is_a_force_so_each_latent_moves_the_object_by_centimetres():
    """The same actions on the lowest and the highest training value of one latent (the other at its
    middle): v3 moves the box ≥ 4 cm less when heavy or rough, and the lever ≥ 0.2 rad less when its
    joint is stiff; v2's servo leaves ≤ 1 cm of the box's mass (the margins: docs/experiments.md)."""
    light, heavy = push_distance([[4.0, 0.6]], "v3"), push_distance([[10.0, 0.6]], "v3")
    slippery, rough = push_distance([[6.0, 0.4]], "v3"), push_distance([[6.0, 1.0]], "v3")
    assert light > heavy + 0.04 and slippery > rough + 0.04, (light, heavy, slippery, rough)
    assert abs(push_distance([[4.0, 0.6]]) - push_distance([[10.0, 0.6]])) < light - heavy
    loose, stiff = lever_turn([[6.0, 0.4]], "v3"), lever_turn([[6.0, 1.0]], "v3")
    assert loose > stiff + 0.2, (loose, stiff)
    assert env_drive(PushSwitchEnv(physics="v2")) is None


def test_the_v3_expert_pushes_a_heavier_or_rougher_box_harder():
    from envs.push_switch.sim import PHYSICS

    drive = Drive(PHYSICS["v3"], np.array([[4.0, 0.4], [10.0, 0.4], [4.0, 1.0]]))
    light, heavy, rough = (drive.push_force(i, 0.0, 0.3) for i in range(3))
    assert light < heavy and light < rough and drive.push_force(0, 0.3, 0.3) < light
    assert drive.push_force(1, 0.0, 0.0) == 0.0 and drive.offset(10.0, 0.0) == pytest.approx(10.0 / 400)


def test_switch_with_more_joint_friction_turns_less():
    loose, stiff = lever_turn([[6.0, 0.4]]), lever_turn([[6.0, 1.0]])
    assert loose > 0.02 and loose > stiff + 0.01, (loose, stiff)


@pytest.mark.parametrize(
    ("along", "way", "turns"), [(0.035, 1, True), (0.035, -1, False), (-0.02, 1, False), (0.075, 1, False)]
)
def test_a_lever_turns_only_when_a_push_crosses_its_arm(along, way, turns):
    """Placed 3 cm beside the arm's line, at ``along`` from the pivot, the gripper pushes across it
    (way 1) or away (-1): only a push that meets the arm (1.2-4.5 cm) turns it (experiments/lever_map.py)."""
    env = make("daft/PushSwitch-2S-v2").unwrapped
    obs, _ = env.reset(seed=3)
    env.sim.set_lever_angle(env.task.bodies[0], 0.0)
    pivot = obs["objects"][0, K : K + 2]
    env.sim.place_gripper(np.array([pivot[0] + along, pivot[1] + 0.03, 0.03]), 0.01)
    start = env.symbolic()
    assert np.allclose(start["agent"][:2], [pivot[0] + along, pivot[1] + 0.03], atol=1e-6)
    after, *_ = env.step(np.array([0.0, -way, 0.0, -1.0]))
    turn = float(after["objects"][0, K + 3] - start["objects"][0, K + 3])
    assert (turn < -0.1) if turns else (abs(turn) < 0.01), turn


@pytest.mark.parametrize(("z", "blocked"), [(LEVER_Z, True), (TRAVEL_Z, False)])
def test_a_post_stops_the_gripper_at_lever_height_and_not_above_it(z, blocked):
    """Pushed at full speed into a post from 2.5 cm beside its axis (the side away from the arm), the
    gripper stays put at lever height and passes over the post's top (experiments/lever_map.py)."""
    env = make("daft/PushSwitch-2S-v2").unwrapped
    obs, _ = env.reset(seed=3)
    env.sim.set_lever_angle(env.task.bodies[0], 0.0)
    axis = obs["objects"][0, K : K + 2]
    env.sim.place_gripper(np.array([axis[0], axis[1] + 0.025, z]), 0.01)
    start = env.symbolic()
    after, *_ = env.step(np.array([0.0, -1.0, 0.0, -1.0]))
    moved = float(start["agent"][1] - after["agent"][1])
    assert (moved < 0.01) if blocked else (moved > 0.03), moved


@pytest.mark.parametrize("version", ["v2", "v1"])
def test_switch_goals_lie_at_the_stops_in_v2_and_anywhere_in_range_in_v1(version):
    env = make(f"daft/PushSwitch-3S-{version}").unwrapped
    goals = []
    for seed in range(8):
        obs, _ = env.reset(seed=seed)
        goals += obs["objects"][:, K + 4].tolist()
        assert np.all(obs["objects"][:, K + 3] == 0.0)  # every lever starts in the middle
    size = np.abs(goals)
    if version == "v2":
        assert np.all(size == np.float32(ANGLE_LIMIT)) and min(goals) < 0 < max(goals)
    else:
        assert np.all((size >= GOAL_ANGLE_RANGE[0]) & (size <= GOAL_ANGLE_RANGE[1])) and len(set(goals)) == len(goals)


def sweep_lever(env_id: str) -> list[float]:
    """The lever's angle while the gripper sweeps its arm at full speed, well past the +0.7 stop."""
    env = make(env_id).unwrapped
    obs, _ = env.reset(seed=3, options={"latents": [[4.0, 0.4], [4.0, 0.4]]})
    env.sim.set_lever_angle(env.task.bodies[0], 0.0)
    pivot = obs["objects"][0, K : K + 2]
    env.sim.place_gripper(np.array([pivot[0] + 0.035, pivot[1] - 0.03, 0.03]), 0.01)
    return [float(env.step(np.array([0.0, 1.0, 0.0, -1.0]))[0]["objects"][0, K + 3]) for _ in range(4)]


def test_a_hard_stop_holds_the_lever_that_a_soft_limit_lets_overrun():
    """pybullet's joint limit is soft: v1's lever, swept at full speed, ends past its stop, beyond the
    success tolerance of a goal there; v2 holds it on the stop (``lever_stops="hard"``)."""
    hard, soft = sweep_lever("daft/PushSwitch-2S-v2"), sweep_lever("daft/PushSwitch-2S-v1")
    assert max(hard) == pytest.approx(ANGLE_LIMIT, abs=1e-6) and max(hard) <= ANGLE_LIMIT
    assert max(soft) > ANGLE_LIMIT + 0.05, soft
    with pytest.raises(LayoutError, match="lever_stops must be one of"):
        PushSwitchEnv(lever_stops="rigid")
    with pytest.raises(LayoutError, match="switch_goals must be one of"):
        PushSwitchEnv(switch_goals="anywhere")


def test_scripted_push_succeeds_and_rewards_are_right():
    env = make("daft/PushSwitch-2P-v2").unwrapped
    obs, info = env.reset(seed=0)
    rewards, total, terminated = [], 0.0, False
    for _ in range(env.task.max_steps):
        obs, r, terminated, truncated, info = env.step(scripted_action(obs["objects"], obs["cls"], obs["agent"]))
        o = obs["objects"]
        expect = -np.linalg.norm(o[:, POS] - o[:, K + 6 : K + 9], axis=-1)
        np.testing.assert_allclose(info["rewards"], expect, rtol=1e-5, atol=1e-6)
        assert r == pytest.approx(float(expect.sum()), abs=1e-5)
        rewards.append(r)
        total += r
        if terminated or truncated:
            break
    assert terminated and info["is_success"]
    assert np.all(-info["rewards"] < 0.05)
    assert rewards[-1] > rewards[0]
    assert info["contacts_gripper"].dtype == bool


@pytest.mark.parametrize(
    "env_id",
    [f"daft/PushSwitch-{t}-{v}" for v in ("v2", "v3") for t in ("2P", "2S", "Single")] + ["daft/PushSwitch-2P2S-v3"],
)
def test_scripted_expert_solves_training_tasks(env_id):
    """v3's expert reads the drive and θ (privileged) to command the force a push needs."""
    env = make(env_id).unwrapped
    wins = 0
    for seed in range(10, 16):
        obs, _ = env.reset(seed=seed)
        while True:
            a = scripted_action(obs["objects"], obs["cls"], obs["agent"], drive=env_drive(env))
            obs, _, terminated, truncated, _ = env.step(a)
            if terminated or truncated:
                break
        wins += terminated
    assert wins >= 5


def test_success_ends_the_episode_unless_told_otherwise():
    for terminate in (True, False):
        env = PushSwitchEnv(single_object=True, terminate_on_success=terminate)
        obs, _ = env.reset(seed=0)
        steps, succeeded = 0, False
        while True:
            obs, _, terminated, truncated, info = env.step(scripted_action(obs["objects"], obs["cls"], obs["agent"]))
            steps += 1
            succeeded |= info["is_success"]
            if terminated or truncated:
                break
        assert succeeded
        assert (steps < 100) if terminate else (steps == 100 and truncated and not terminated)


def test_pushing_records_gripper_contacts():
    env = make("daft/PushSwitch-2P-v2").unwrapped
    obs, info = env.reset(seed=0)
    touched = np.zeros(2, bool)
    for _ in range(60):
        obs, r, te, tr, info = env.step(scripted_action(obs["objects"], obs["cls"], obs["agent"]))
        touched |= info["contacts_gripper"]
        if te or tr:
            break
    assert touched[0]
    assert info["latents"].shape == (2, 2)
    assert set(np.unique(info["latents"][:, 0])) <= {4.0, 6.0, 8.0, 10.0}


def test_test_latents_come_from_the_unseen_sets():
    env = make("daft/PushSwitch-2P-L-v2").unwrapped
    seen = np.concatenate([env.reset(seed=s)[1]["latents"] for s in range(20)])
    assert set(seen[:, 0]) <= {1, 2, 3, 5, 7, 9, 11, 13}
    assert set(np.round(seen[:, 1].astype(float), 2)) <= {0.1, 0.2, 0.5, 0.7, 0.9, 1.1, 1.3}


def test_pixels_come_with_masks_that_cover_the_objects():
    env = PushSwitchEnv(n_boxes=2, n_switches=1, obs_mode="pixels", image_size=64)
    frame, info = env.reset(seed=1)
    assert frame.shape == (64, 64, 3) and frame.dtype == np.uint8
    masks = info["masks"]
    for i in range(3):
        pix = frame[masks == i]
        assert len(pix) > 3, f"object {i} is not visible"
        colour = info["objects"]["objects"][i, :6].argmax()
        # the object's dominant channel is the one its colour is brightest in
        from envs.push_switch.task import COLOURS

        rgb = np.array(list(COLOURS.values())[colour])
        assert np.corrcoef(pix.mean(0), rgb)[0, 1] > 0.5


def test_episode_lengths_and_split_names():
    assert make("daft/PushSwitch-2P-v2").unwrapped.task.max_steps == 100
    assert make("daft/PushSwitch-3S-v2").unwrapped.task.max_steps == 60
    assert make("daft/PushSwitch-3P3S-v2").unwrapped.task.max_steps == 210
    assert split_name(2, 0, "train") == "2-P"
    assert split_name(0, 3, "test") == "3-S (L+O)"
    assert split_name(3, 3, "test") == "3-P+3-S (L+O+S)"
    assert make("daft/PushSwitch-Single-v2").unwrapped.object_spec.max_objects == 1


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"n_boxes": 20, "n_switches": 10}, "do not fit"),
        ({"n_boxes": -1}, "n_boxes must be a non-negative integer"),
        ({"n_boxes": 0, "n_switches": 0}, "at least one"),
        ({"latents": "weird"}, "unknown latent set 'weird'"),
        ({"obs_mode": "depth"}, "obs_mode"),
    ],
)
def test_impossible_layouts_are_clear_errors(kwargs, message):
    with pytest.raises(LayoutError, match=message):
        PushSwitchEnv(**kwargs)


def test_bad_actions_are_refused():
    env = PushSwitchEnv(n_boxes=1)
    env.reset(seed=0)
    for bad in ([0, 0, np.nan, 0], [0, 0, 0], [[0, 0, 0, 0]]):
        with pytest.raises(ValueError, match="action must be 4 finite numbers"):
            env.step(bad)


def test_unknown_env_id_and_argument():
    with pytest.raises(LayoutError, match="unknown env id 'daft/Nope-v0'"):
        make("daft/Nope-v0")
    with pytest.raises(LayoutError, match="bad argument"):
        make("daft/PushSwitch-2P-v2", colour_count=3)


def test_observation_is_a_valid_object_batch():
    env = make("daft/PushSwitch-2P2S-v2").unwrapped
    obs, _ = env.reset(seed=0)
    from envs.spec import ObjectBatch

    b = ObjectBatch(
        obs["objects"][None, None],
        obs["cls"][None],
        obs["present"][None],
        np.zeros((1, 1, 4)),
        np.zeros((1, 1, 4)),
        obs["agent"][None, None],
    )
    SPEC.validate(b)


@pytest.mark.parametrize("env_id", ["daft/PushSwitch-2P-v2", "daft/PushSwitch-2S-v2"])
def test_the_probe_pushes_every_object_within_a_context(env_id):
    """``adapt_policy: probe``: Step 4's two 40-step context episodes move each box and turn each lever,
    the same command whatever θ (so what follows is θ's doing)."""
    from policy.deploy import context_trajectories

    env = make(env_id)
    latents = env.unwrapped.task.sample(np.random.default_rng(3)).latents
    b = context_trajectories(env, latents, 2, 40, 3, "probe")
    a = b.attrs.numpy()  # [E, T, M, D]
    if "P" in env_id.split("-")[1]:
        moved = np.linalg.norm(a[:, -1, :, K : K + 2] - a[:, 0, :, K : K + 2], axis=-1).max(0)
        assert (moved > 0.01).all(), moved
    else:
        turned = np.abs(a[:, :, :, K + 3] - a[:, :1, :, K + 3]).max((0, 1))
        assert (turned > 0.05).all(), turned
    env.close()


def test_ids_carry_their_episode_length_so_gymnasiums_time_limit_applies():
    assert gym.make("daft/PushSwitch-2P-v3").spec.max_episode_steps == 100
    assert gym.make("daft/PushSwitch-2S-L-v3").spec.max_episode_steps == 40
    assert gym.make("daft/PushSwitch-3P3S-v3").spec.max_episode_steps == 210
    assert gym.make("daft/PushSwitch-Single-v3").spec.max_episode_steps == 100
    # the project's make follows its arguments: a dataset's max_steps, the bare id's objects
    assert make("daft/PushSwitch-2S-v3", max_steps=50).spec.max_episode_steps == 50
    assert make("daft/PushSwitch-v3", n_boxes=4).spec.max_episode_steps == 200
    env = make("daft/PushSwitch-2S-v3", terminate_on_success=False)
    env.reset(seed=0)
    ends = [env.step(np.zeros(4))[3] for _ in range(40)]
    assert ends == [False] * 39 + [True]
    with pytest.raises(LayoutError, match="max_steps"):
        make("daft/PushSwitch-2S-v3", max_steps="long")


def test_the_goal_conditioned_view_relabels_with_compute_reward():
    env = make("daft/PushSwitch-2P2S-v3", goal_conditioned=True)
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=3)
    assert env.observation_space.contains(obs)
    objects = info["objects"]["objects"]
    ag, dg = obs["achieved_goal"].reshape(4, 3), obs["desired_goal"].reshape(4, 3)
    assert np.allclose(ag[0], objects[0, POS]) and np.allclose(dg[0], objects[0, K + 6 : K + 9])
    assert np.allclose(ag[2], [objects[2, K + 3], 0, 0]) and np.allclose(dg[2], [objects[2, K + 4], 0, 0])
    assert not np.any(obs["observation"][7:].reshape(4, -1)[0, K + 6 : K + 9])  # no goal in the observation
    obs, r, *_, info = env.step(np.zeros(4))
    cr = env.unwrapped.compute_reward
    assert r == cr(obs["achieved_goal"], obs["desired_goal"], info) == -1.0
    # relabelled with what was achieved, the step is a success; half the goals met, −0.5; batched
    assert cr(obs["achieved_goal"], obs["achieved_goal"], info) == 0.0
    half = obs["achieved_goal"].copy().reshape(4, 3)
    half[:2] = obs["desired_goal"].reshape(4, 3)[:2]
    batch = np.stack([obs["achieved_goal"], half.reshape(-1)])
    assert cr(batch, np.stack([obs["desired_goal"]] * 2), [info, info]).tolist() == [-1.0, -0.5]
    with pytest.raises(LayoutError, match="symbolic"):
        make("daft/PushSwitch-2P-v3", goal_conditioned=True, obs_mode="pixels")
