"""The goal-conditioned learner (policy/her.py): relabelling, entity networks, a toy task it must solve."""

from __future__ import annotations

from dataclasses import fields, replace

import pytest
import torch

from envs.goals import GoalColumns
from envs.push_switch.task import SPEC
from envs.spec import ObjectBatch
from policy.config import HERSettings
from policy.her import HER, EntityActor, SegmentBuffer
from policy.networks import Observation

SPEC2 = SPEC.with_max_objects(2)
POS = SPEC.classes[0].slices()["position"].start
GOAL = SPEC.classes[0].slices()["goal"].start
ANGLE = SPEC.classes[1].slices()["angle"].start
GOAL_ANGLE = SPEC.classes[1].slices()["goal_angle"].start


class CarryBox:
    """A toy goal-reaching task: the gripper holds one box and moves it by 0.05·action; the box's goal
    is up to 0.3 m away on the table. Solved when the box ends within 5 cm of it."""

    episodic = True

    def __init__(self, n: int, seed: int, objects: int = 1):
        self.n, self.g, self.M = n, torch.Generator().manual_seed(seed), objects  # boxes after the first stay put

    def _obs(self) -> Observation:
        return Observation(
            self.attrs.clone(),
            torch.zeros(self.n, self.M, dtype=torch.long),
            torch.ones(self.n, self.M, dtype=torch.bool),
            self.agent.clone(),
        )

    def reset(self) -> Observation:
        self.attrs = torch.zeros(self.n, self.M, SPEC.D)
        self.attrs[..., POS : POS + 2] = torch.rand(self.n, self.M, 2, generator=self.g) * 0.3 - 0.15
        self.attrs[..., GOAL : GOAL + 2] = torch.rand(self.n, self.M, 2, generator=self.g) * 0.3 - 0.15
        self.agent = torch.zeros(self.n, SPEC.agent_size)
        self.agent[:, :3] = self.attrs[:, 0, POS : POS + 3]
        return self._obs()

    def step(self, action: torch.Tensor):
        self.attrs[:, 0, POS : POS + 3] += 0.05 * action[:, :3].clamp(-1, 1)
        self.agent[:, :3] = self.attrs[:, 0, POS : POS + 3]
        self.final = self._obs()
        none = torch.zeros(self.n, dtype=torch.bool)
        return self.final, torch.zeros(self.n), none, none


def success(actor: EntityActor, seed: int) -> float:
    env = CarryBox(200, seed)
    obs = env.reset()
    for _ in range(10):
        obs, *_ = env.step(actor.act(obs))
    d = (obs.attrs[:, 0, POS : POS + 3] - obs.attrs[:, 0, GOAL : GOAL + 3]).norm(dim=-1)
    return float((d < 0.05).float().mean())


def test_the_learner_solves_a_toy_goal_reaching_task_in_a_few_hundred_updates():
    torch.manual_seed(0)
    s = HERSettings(envs=64, horizon=10, updates=40, batch=128, hidden=[64, 64], embed=32, buffer=2000)
    learner = HER(SPEC.with_max_objects(1), 0, s, s.horizon, seed=0)
    env = CarryBox(s.envs, 1)
    before = success(learner.net, 2)
    for _ in range(10):  # 400 updates
        learner.iteration(env)
    assert before < 0.3 and success(learner.net, 2) >= 0.8


def _segment_buffer(n: int = 6, H: int = 5) -> tuple[SegmentBuffer, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    cls = torch.tensor([[0, 1]]).expand(n, -1)
    present = torch.ones(n, 2, dtype=torch.bool)
    states = [
        Observation(torch.rand(n, 2, SPEC.D, generator=g), cls, present, torch.rand(n, 7, generator=g))
        for _ in range(H + 1)
    ]
    ended = torch.zeros(H, n, dtype=torch.bool)
    ended[1, :3] = True  # the first three segments hold two episodes: steps 0-1 and 2-4
    buf = SegmentBuffer(10, H, 2, SPEC.D, 7, 4, 0)
    buf.add(states[:H], torch.rand(H, n, 4, generator=g), states[1:], ended)
    return buf, torch.stack([s.attrs for s in states[1:]], 1)  # s′ [n, H, M, D]


def test_relabelled_goals_are_what_the_same_episode_achieved_later_and_the_reward_follows():
    buf, nexts = _segment_buffer()
    goals = GoalColumns.of(SPEC2)
    g = torch.Generator().manual_seed(1)
    s, _, s2, r = buf.sample(200, 1.0, goals, g)
    for row in range(200):
        # which transition this is: its positions are the buffer's (random, so unique)
        where = (buf.attrs[: buf.size, :, :, POS] == s.attrs[row, :, POS]).all(-1).nonzero()
        assert len(where) == 1
        i, t = where[0].tolist()
        cls = s.cls[row : row + 1]
        desired = goals.desired_goals(s.attrs[row : row + 1], cls)
        later = [
            u for u in range(nexts.shape[1]) if torch.allclose(goals.achieved_goals(nexts[i, u][None], cls), desired)
        ]
        assert later and all(t <= u <= int(buf.end[i, t]) for u in later)  # this episode, now or later
    # s and s′ carry the same goal, and the reward is minus the share of objects off it at s′
    assert torch.equal(goals.desired_goals(s.attrs, s.cls), goals.desired_goals(s2.attrs, s2.cls))
    off = (goals.distances(s2.attrs, s2.cls) >= goals.threshold).float()
    assert torch.equal(r, -off)


def test_a_relabelled_goal_never_comes_from_another_episode_or_an_earlier_step():
    buf, _ = _segment_buffer()
    # end[t]: the last step of t's episode within the segment
    assert buf.end[0].tolist() == [1, 1, 4, 4, 4] and buf.end[5].tolist() == [4, 4, 4, 4, 4]
    i, t, future = buf.indices(5000, torch.Generator().manual_seed(2))
    assert bool((t <= future).all()) and bool((future <= buf.end[i, t]).all())
    assert set(future[(i == 0) & (t == 0)].tolist()) == {0, 1}  # every step of the episode is drawn


def test_goal_columns_write_and_read_each_classs_own_goal():
    goals = GoalColumns.of(SPEC2)
    attrs = torch.zeros(1, 2, SPEC.D)
    attrs[0, 0, POS : POS + 3] = torch.tensor([0.1, 0.2, 0.025])
    attrs[0, 1, ANGLE] = 0.3
    cls = torch.tensor([[0, 1]])
    new = goals.write_goals(attrs, cls, goals.achieved_goals(attrs, cls))
    assert torch.allclose(new[0, 0, GOAL : GOAL + 3], torch.tensor([0.1, 0.2, 0.025]))
    assert float(new[0, 1, GOAL_ANGLE]) == pytest.approx(0.3)
    changed = (new != attrs)[0].nonzero().tolist()
    assert changed == [[0, c] for c in range(GOAL, GOAL + 3)] + [[1, GOAL_ANGLE]]  # the goals alone
    assert goals.distances(new, cls).abs().max() < 1e-6 and float(goals.reward(new, cls, torch.ones(1, 2))) == 0.0


def _obs(M: int, seed: int) -> Observation:
    g = torch.Generator().manual_seed(seed)
    return Observation(
        torch.rand(3, M, SPEC.D, generator=g),
        torch.randint(2, (3, M), generator=g),
        torch.ones(3, M, dtype=torch.bool),
        torch.rand(3, 7, generator=g),
        torch.rand(3, M, 2, generator=g),
    )


def test_the_entity_actor_ignores_object_order_and_takes_any_object_count():
    torch.manual_seed(0)
    actor = EntityActor(SPEC2, 2, HERSettings(hidden=[32], embed=16))
    obs = _obs(3, 0)
    perm = torch.tensor([2, 0, 1])
    shuffled = Observation(obs.attrs[:, perm], obs.cls[:, perm], obs.present[:, perm], obs.agent, obs.latents[:, perm])
    assert torch.allclose(actor(obs), actor(shuffled), atol=1e-6)
    assert actor(_obs(5, 1)).shape == (3, 4)  # more objects than it was built for
    # a padded slot (not present) changes nothing
    padded = Observation.cat([obs, _obs(4, 2)])
    assert torch.allclose(actor(padded)[:3], actor(obs), atol=1e-6)


#: every setting of the learner but the pipeline's budgets (iterations, real_envs: tests/test_run_stage.py)
HER_CHANGES = [
    ("envs", 16),
    ("horizon", 4),
    ("updates", 3),
    ("batch", 16),
    ("buffer", 1),
    ("lr", 1e-2),
    ("gamma", 0.5),
    ("tau", 0.5),
    ("relabel", 0.0),
    ("data", 0.75),
    ("factored", False),
    ("bc", 1.0),
    ("noise", 0.9),
    ("random_eps", 1.0),
    ("target_noise", 0.0),
    ("noise_clip", 0.01),
    ("policy_delay", 1),
    ("action_l2", 0.0),
    ("hidden", [16]),
    ("embed", 16),
    ("heads", 1),
    ("scale", 1.0),
]


def test_every_her_setting_has_a_test_below():
    budgets = {"iterations", "real_envs"}
    assert [f.name for f in fields(HERSettings) if f.name not in budgets] == [k for k, _ in HER_CHANGES]


def carried(n: int, T: int, seed: int, objects: int = 1) -> ObjectBatch:
    """Real-looking trajectories of the toy task under random actions, as a dataset holds them."""
    env = CarryBox(n, seed, objects)
    g = torch.Generator().manual_seed(seed)
    states, agents, actions = [], [], []
    obs = env.reset()
    for _ in range(T):
        a = torch.rand(n, 4, generator=g) * 2 - 1
        states.append(obs.attrs)
        agents.append(obs.agent)
        actions.append(a)
        obs, *_ = env.step(a)
    states.append(obs.attrs)
    agents.append(obs.agent)
    actions.append(torch.zeros(n, 4))
    return ObjectBatch(
        torch.stack(states, 1),
        obs.cls,
        obs.present,
        torch.stack(actions, 1),
        torch.zeros(n, T + 1, 1),
        torch.stack(agents, 1),
    )


def _after_two_iterations(s: HERSettings) -> list[torch.Tensor]:
    torch.manual_seed(0)
    learner = HER(SPEC.with_max_objects(2), 0, s, s.horizon, seed=0)
    learner.add_data([carried(8, 12, 5, objects=2)], [None])
    env = CarryBox(s.envs, 0, objects=2)  # a second box: a value per object differs from the set's
    for _ in range(2):
        learner.iteration(env)
    return [*learner.net.state_dict().values(), *learner.critic.state_dict().values()]


@pytest.mark.parametrize("field, value", HER_CHANGES)
def test_every_her_setting_changes_what_the_learner_learns(field, value):
    base = HERSettings(envs=8, horizon=6, updates=4, batch=32, buffer=100, hidden=[32], embed=32, heads=2, data=0.25)
    a, b = _after_two_iterations(base), _after_two_iterations(replace(base, **{field: value}))
    assert len(a) != len(b) or any(x.shape != y.shape or not torch.equal(x, y) for x, y in zip(a, b))
