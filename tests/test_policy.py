"""Policy learning, planning and adaptation on problems whose answer is known."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch
from torch import Tensor

from envs.push_switch.task import SPEC
from envs.spec import ObjectBatch
from policy.config import CEMSettings, PPOSettings
from policy.deploy import adapt
from policy.imagination import ImaginedEnv, StartPool
from policy.mpc import MPCAgent, cem
from policy.networks import Observation, SetActorCritic
from policy.ppo import PPO
from worldmodel.base import Context, State, StepOutput, WorldModel

K = SPEC.classes[0].slices()["goal"].start  # the box's goal dims
STEP = 0.05


class ReachModel(WorldModel):
    """A perfect model of reaching: the gripper moves by 0.05·action; each box pays −‖gripper − goal‖ (x, y)."""

    def step(self, x, cls, present, u, ctx) -> StepOutput:  # pragma: no cover - predict is overridden
        raise NotImplementedError

    def reward(self, x_next, cls, present) -> Tensor:  # pragma: no cover - predict is overridden
        raise NotImplementedError

    def predict(self, state: State, action: Tensor, ctx: Context) -> tuple[State, Tensor, Context]:
        agent = state.agent.clone()
        agent[:, :3] = agent[:, :3] + STEP * action[:, :3].clamp(-1, 1)
        dist = (agent[:, None, :2] - state.attrs[:, :, K : K + 2]).norm(dim=-1)
        return replace(state, agent=agent), -dist * state.present, ctx


def reach_starts(n: int, seed: int) -> ObjectBatch:
    g = torch.Generator().manual_seed(seed)
    attrs = torch.zeros(n, 2, 1, SPEC.D)
    attrs[..., K : K + 2] = torch.rand(n, 1, 1, 2, generator=g) * 0.4 - 0.2
    agent = torch.zeros(n, 2, SPEC.agent_size)
    agent[..., :2] = torch.rand(n, 1, 2, generator=g) * 0.4 - 0.2
    return ObjectBatch(
        attrs,
        torch.zeros(n, 1, dtype=torch.long),
        torch.ones(n, 1, dtype=torch.bool),
        torch.zeros(n, 2, 4),
        torch.zeros(n, 2, 1),
        agent,
    )


def mean_final_distance(net: SetActorCritic, env: ImaginedEnv, steps: int) -> float:
    obs = env.reset()
    for _ in range(steps):
        obs, *_ = env.step(net.act(obs))
    return float((obs.agent[:, :2] - obs.attrs[:, 0, K : K + 2]).norm(dim=-1).mean())


def test_ppo_in_imagination_solves_reach_with_a_perfect_model():
    torch.manual_seed(0)
    model = ReachModel(SPEC)
    pool = StartPool(model, [reach_starts(512, 0)], stride=1)
    env = ImaginedEnv(model, pool, n=128, horizon=12, seed=0)
    net = SetActorCritic(SPEC, 0, hidden=(64, 64), embed=32)
    before = mean_final_distance(net, ImaginedEnv(model, pool, 256, 12, seed=1), 12)
    learner = PPO(net, PPOSettings(lr=3e-3, entropy=0.0, minibatch=256, epochs=4), horizon=12, seed=0)
    for _ in range(60):
        learner.iteration(env)
    after = mean_final_distance(net, ImaginedEnv(model, pool, 256, 12, seed=1), 12)
    assert before > 0.12
    assert after < 0.04, (before, after)  # within a step of the goal: 12 steps reach 0.6 m


class LoudReachModel(ReachModel):
    """The reach task with every reward 50 times larger: returns in the hundreds."""

    def predict(self, state: State, action: Tensor, ctx: Context) -> tuple[State, Tensor, Context]:
        s, r, ctx = super().predict(state, action, ctx)
        return s, 50.0 * r, ctx


def test_value_norm_keeps_the_critic_at_unit_scale_and_ppo_still_solves_reach():
    torch.manual_seed(0)
    model = LoudReachModel(SPEC)
    pool = StartPool(model, [reach_starts(512, 0)], stride=1)
    env = ImaginedEnv(model, pool, n=128, horizon=12, seed=0)
    net = SetActorCritic(SPEC, 0, hidden=(64, 64), embed=32, actor_init=0.01)
    settings = PPOSettings(lr=3e-3, entropy=0.0, minibatch=256, epochs=4, value_norm=True, actor_init=0.01)
    learner = PPO(net, settings, horizon=12, seed=0)
    for _ in range(60):
        learner.iteration(env)
    after = mean_final_distance(net, ImaginedEnv(model, pool, 256, 12, seed=1), 12)
    assert after < 0.04, after
    batch = learner.collect(env)
    _, ret = learner.advantages(batch)
    raw = net(Observation.cat(batch["obs"]))[1]
    assert ret.abs().mean() > 20  # the returns are of tens to hundreds …
    assert raw.abs().mean() < 3  # … the critic's own outputs of one
    assert (batch["values"].mean() - ret.mean()).abs() < 0.2 * ret.abs().mean()  # and stand for the returns
    saved = SetActorCritic(SPEC, 0, hidden=(64, 64), embed=32)  # the scale travels with the policy
    saved.load_state_dict(net.state_dict())
    assert PPO(saved, settings, horizon=12)._value_scale() == learner._value_scale() != (0.0, 1.0)
    older = {k: v for k, v in net.state_dict().items() if k != "return_moments"}  # before value_norm
    saved.load_state_dict(older)
    assert PPO(saved, settings, horizon=12)._value_scale() == (0.0, 1.0)


def test_a_small_actor_init_starts_every_action_mean_near_zero():
    obs = Observation.cat(
        [ImaginedEnv(ReachModel(SPEC), StartPool(ReachModel(SPEC), [reach_starts(64, 0)], 1), 64, 4).reset()]
    )
    torch.manual_seed(0)
    default = SetActorCritic(SPEC, 0, hidden=(64, 64), embed=32)(obs)[0].mean
    torch.manual_seed(0)
    small = SetActorCritic(SPEC, 0, hidden=(64, 64), embed=32, actor_init=0.01)(obs)[0].mean
    assert default.abs().max() > 0.05 and small.abs().max() < 0.01
    with pytest.raises(ValueError, match="actor_init"):
        SetActorCritic(SPEC, 0, actor_init=0.0)


def test_cem_finds_the_optimum_of_a_known_cost():
    target = torch.tensor([[0.3, -0.5], [0.8, 0.1], [-0.2, 0.0]])

    def score(a: Tensor) -> Tensor:
        return -((a - target) ** 2).sum((-1, -2))

    g = torch.Generator().manual_seed(0)
    best = cem(score, 3, 2, CEMSettings(iterations=8, samples=200), g)
    assert torch.allclose(best, target, atol=0.05)


def test_cem_never_leaves_the_action_bounds():
    g = torch.Generator().manual_seed(0)
    best = cem(lambda a: a.sum((-1, -2)), 4, 3, CEMSettings(), g)
    assert best.max() <= 1.0 and best.min() > 0.5  # pushed to the upper bound, never past it


def test_mpc_plans_a_reach_through_the_model():
    model = ReachModel(SPEC)
    start = reach_starts(1, 3)
    state = State.at(start, 0)
    agent = MPCAgent(model, CEMSettings(horizon=5), seed=0)
    d0 = float((state.agent[0, :2] - state.attrs[0, 0, K : K + 2]).norm())
    for _ in range(10):
        a = agent.act(state)
        state, _, _ = model.predict(state, a[None], Context())
    d1 = float((state.agent[0, :2] - state.attrs[0, 0, K : K + 2]).norm())
    assert d1 < 0.3 * d0


def test_batched_cem_finds_each_searchs_own_optimum():
    targets = torch.tensor([[[0.3, -0.5]], [[-0.7, 0.2]], [[0.0, 0.9]]])  # [E, H, A]

    def score(a: Tensor) -> Tensor:  # [E, N, H, A] -> [E, N]
        return -((a - targets[:, None]) ** 2).sum((-1, -2))

    best = cem(score, 1, 2, CEMSettings(iterations=8, samples=200), torch.Generator().manual_seed(0), batch=3)
    assert best.shape == (3, 1, 2) and torch.allclose(best, targets, atol=0.05)


def test_batched_mpc_plans_every_episode_and_drops_ended_ones():
    model = ReachModel(SPEC)
    start = reach_starts(3, 5)
    state = State(start.attrs[:, 0], start.cls, start.present, start.agent[:, 0])
    agent = MPCAgent(model, CEMSettings(horizon=5, memory=2), seed=0)

    def dist(s: State) -> Tensor:
        return (s.agent[:, :2] - s.attrs[:, 0, K : K + 2]).norm(dim=-1)

    d0 = dist(state)
    for t in range(10):
        if t == 4:  # the second episode ends
            rows = torch.tensor([0, 2])
            agent.keep(rows)
            state, d0 = State(*(x[rows] for x in (state.attrs, state.cls, state.present, state.agent))), d0[rows]
        a = agent.act_batch(state)
        assert a.shape == (state.attrs.shape[0], 4)
        state, _, _ = model.predict(state, a, Context())
    assert (dist(state) < 0.3 * d0).all()
    with pytest.raises(ValueError, match="keep"):
        agent.act_batch(State(*(x[:1] for x in (state.attrs, state.cls, state.present, state.agent))))


def test_episodes_in_lockstep_score_as_episodes_one_by_one():
    """``run_episodes_together`` meets the episodes ``run_episodes`` meets (a state-only policy)."""
    from envs.registry import make
    from policy.deploy import run_episodes, run_episodes_together

    def push(obs: Observation) -> Tensor:  # toward each episode's first object
        d = obs.attrs[:, 0, :2] - obs.agent[:, :2]
        return torch.cat([(8 * d).clamp(-1, 1), -torch.ones(len(d), 1), 1 - 2 * obs.agent[:, 2:3]], -1)

    class Lockstep:
        def reset(self):
            pass

        def act_batch(self, obs, latents):
            return push(obs)

        def keep(self, rows):
            pass

    latents = np.array([[1.0, 0.5], [2.0, 0.5]])
    envs = [make("daft/PushSwitch-2S-v2", max_steps=15) for _ in range(3)]
    one = run_episodes(envs[0], push, 3, seed=2, latents=latents, theta=None)
    together = run_episodes_together(envs, Lockstep(), seed=2, latents=latents, theta=None)
    assert one == together


class DragModel(WorldModel):
    """x-velocity changes by θ·action: θ (a mass-like latent) is identifiable from pushes."""

    V = SPEC.classes[0].slices()["velocity"].start

    def step(self, x, cls, present, u, ctx) -> StepOutput:
        out = torch.zeros_like(x)
        out[:, :, self.V] = ctx.latents[:, :, 0] * u[:, None, 0]
        return StepOutput(out, torch.zeros(x.shape[0], SPEC.agent_size), ctx)

    def reward(self, x_next, cls, present) -> Tensor:
        return torch.zeros(x_next.shape[:2])


def test_adaptation_moves_theta_toward_the_truth_from_a_wrong_start():
    rng = np.random.default_rng(0)
    true_theta = torch.tensor([[[1.5, 0.0], [0.4, 0.0]]])  # two objects: [1, M, K]
    E, T, M = 3, 12, 2
    actions = torch.from_numpy(rng.uniform(-1, 1, (E, T, 4))).float()
    attrs = torch.zeros(E, T, M, SPEC.D)
    for t in range(1, T):
        attrs[:, t] = attrs[:, t - 1]
        attrs[:, t, :, DragModel.V] += true_theta[..., 0] * actions[:, t - 1, None, 0]
    batch = ObjectBatch(
        attrs,
        torch.zeros(E, M, dtype=torch.long),
        torch.ones(E, M, dtype=torch.bool),
        actions,
        torch.zeros(E, T, M),
        torch.zeros(E, T, SPEC.agent_size),
    )
    model = DragModel(SPEC)
    wrong = torch.tensor([[[0.5, 0.0], [1.2, 0.0]]])
    theta, _ = adapt(model, batch, refine_steps=150, lr=0.05, start=wrong)
    err_before = (wrong - true_theta)[..., 0].abs()
    err_after = (theta - true_theta)[..., 0].abs()
    assert (err_after < 0.25 * err_before).all(), (theta, true_theta)


def test_the_set_policy_runs_with_any_object_count_and_ignores_padding():
    torch.manual_seed(0)
    net = SetActorCritic(SPEC, 2, hidden=(16,), embed=8)
    obs = Observation(
        torch.randn(1, 3, SPEC.D),
        torch.tensor([[0, 1, 0]]),
        torch.ones(1, 3, dtype=torch.bool),
        torch.randn(1, SPEC.agent_size),
        torch.randn(1, 3, 2),
    )
    padded = Observation.cat(
        [
            obs,
            Observation(
                torch.randn(1, 5, SPEC.D),
                torch.zeros(1, 5, dtype=torch.long),
                torch.ones(1, 5, dtype=torch.bool),
                torch.randn(1, SPEC.agent_size),
                torch.randn(1, 5, 2),
            ),
        ]
    )
    assert padded.attrs.shape[1] == 5 and not padded.present[0, 3:].any()
    a_alone = net.act(obs)
    a_padded = net.act(padded)[:1]
    assert torch.allclose(a_alone, a_padded, atol=1e-6)
    perm = torch.tensor([2, 0, 1])
    shuffled = Observation(obs.attrs[:, perm], obs.cls[:, perm], obs.present[:, perm], obs.agent, obs.latents[:, perm])
    assert torch.allclose(net.act(shuffled), a_alone, atol=1e-6)


def test_behaviour_cloning_fits_logged_actions():
    from policy.ppo import behaviour_cloning

    torch.manual_seed(0)
    n = 512
    obs = Observation(
        torch.zeros(n, 1, SPEC.D),
        torch.zeros(n, 1, dtype=torch.long),
        torch.ones(n, 1, dtype=torch.bool),
        torch.randn(n, SPEC.agent_size),
        None,
    )
    actions = torch.tanh(obs.agent[:, :4])
    net = SetActorCritic(SPEC, 0, hidden=(64,), embed=16)
    before = float(((net(obs)[0].mean - actions) ** 2).mean())
    behaviour_cloning(net, obs, actions, steps=300, lr=3e-3, batch=128)
    after = float(((net(obs)[0].mean - actions) ** 2).mean())
    assert after < 0.2 * before


POS = SPEC.classes[0].slices()["position"].start  # a box's position dims


class FarObjectModel(WorldModel):
    """The gripper moves by 0.05·action; the objects never move and always pay −0.3 each.

    The reward says nothing about where the gripper goes: only reach shaping can lead it to an object.
    """

    def step(self, x, cls, present, u, ctx) -> StepOutput:  # pragma: no cover - predict is overridden
        raise NotImplementedError

    def reward(self, x_next, cls, present) -> Tensor:  # pragma: no cover - state_reward is overridden
        raise NotImplementedError

    def state_reward(self, state: State) -> Tensor:
        return -0.3 * state.present.float()

    def predict(self, state: State, action: Tensor, ctx: Context) -> tuple[State, Tensor, Context]:
        agent = state.agent.clone()
        agent[:, :3] = agent[:, :3] + STEP * action[:, :3].clamp(-1, 1)
        nxt = replace(state, agent=agent)
        return nxt, self.state_reward(nxt), ctx


def two_boxes() -> State:
    attrs = torch.zeros(1, 2, SPEC.D)
    attrs[0, 0, POS : POS + 3] = torch.tensor([0.2, 0.0, 0.0])
    attrs[0, 1, POS : POS + 3] = torch.tensor([-0.1, 0.0, 0.0])
    return State(attrs, torch.zeros(1, 2, dtype=torch.long), torch.ones(1, 2, dtype=torch.bool), torch.zeros(1, 7))


def test_reach_potential_is_the_distance_to_the_nearest_object_off_its_goal():
    from policy.shaping import ReachPotential

    phi = ReachPotential(SPEC, threshold=0.05)
    s = two_boxes()
    off, on = torch.tensor([[-0.3, -0.3]]), torch.tensor([[-0.3, -0.01]])
    assert torch.allclose(phi(s.attrs, s.cls, s.present, s.agent, off), torch.tensor([-0.1]))
    # the nearer box is on its goal: the potential leads to the other one
    assert torch.allclose(phi(s.attrs, s.cls, s.present, s.agent, on), torch.tensor([-0.2]))
    # every object on its goal: nothing left to reach
    assert phi(s.attrs, s.cls, s.present, s.agent, torch.full((1, 2), -0.01)).item() == 0.0
    # padding is never reached for
    absent = replace(s, present=torch.tensor([[True, False]]))
    assert torch.allclose(phi(absent.attrs, absent.cls, absent.present, absent.agent, off), torch.tensor([-0.2]))


def test_a_reach_bonus_makes_an_object_reaching_its_goal_raise_the_potential():
    from policy.shaping import ReachPotential

    s = two_boxes()
    off, on = torch.tensor([[-0.3, -0.3]]), torch.tensor([[-0.3, -0.01]])
    for bonus, rises in ((0.0, False), (0.3, True)):
        phi = ReachPotential(SPEC, threshold=0.05, bonus=bonus)
        before, after = (phi(s.attrs, s.cls, s.present, s.agent, r).item() for r in (off, on))
        assert (after > before) == rises, (bonus, before, after)
    phi = ReachPotential(SPEC, threshold=0.05, bonus=0.3)
    assert phi(s.attrs, s.cls, s.present, s.agent, off).item() == pytest.approx(-0.1 - 0.6)
    assert phi(s.attrs, s.cls, s.present, s.agent, torch.full((1, 2), -0.01)).item() == 0.0
    with pytest.raises(ValueError, match="bonus"):
        ReachPotential(SPEC, threshold=0.05, bonus=-1.0)


def test_reach_shaping_leads_the_planner_to_an_object_the_reward_is_silent_about():
    model = FarObjectModel(SPEC)

    def final_distance(reach: float) -> float:
        state = two_boxes()
        agent = MPCAgent(model, CEMSettings(horizon=5), seed=0, reach=reach)
        for _ in range(8):
            state, _, _ = model.predict(state, agent.act(state)[None], Context())
        return float((state.agent[0, :3] - state.attrs[0, 1, POS : POS + 3]).norm())

    assert final_distance(2.0) < 0.05  # 0.1 m away at the start: closed in on
    assert final_distance(0.0) > 0.1  # without shaping the plan is noise and drifts


def test_shaped_imagined_returns_telescope_to_the_potential_difference():
    model = FarObjectModel(SPEC)
    starts = ObjectBatch(
        two_boxes().attrs[:, None].expand(-1, 2, -1, -1).clone(),
        torch.zeros(1, 2, dtype=torch.long),
        torch.ones(1, 2, dtype=torch.bool),
        torch.zeros(1, 2, 4),
        torch.zeros(1, 2, 2),
        torch.tensor([[[0.0] * 7, [0.3] + [0.0] * 6]]),  # the real gripper went to x = 0.3: imagined ones may too
    )
    pool = StartPool(model, [starts], stride=1)
    env = ImaginedEnv(model, pool, n=4, horizon=3, seed=0, reach=2.0, gamma=1.0)
    env.reset()
    total = torch.zeros(4)
    for _ in range(3):  # three steps of +x: from 0.1 m behind box 1 to 0.25 m behind it, box 0 nearer
        _, r, _, _ = env.step(torch.tensor([[1.0, 0.0, 0.0, 0.0]]).expand(4, -1))
        total += r
    # the reward pays 3 × (−0.6); the shaping 2 × (Φ_end − Φ_start) = 2 × (−0.05 − (−0.1))
    assert torch.allclose(total, torch.full((4,), -1.8 + 0.1), atol=1e-5)


def far_starts(n: int, seed: int) -> ObjectBatch:
    """Two boxes as in :func:`two_boxes`, the gripper anywhere within 0.3 m of the centre."""
    g = torch.Generator().manual_seed(seed)
    attrs = two_boxes().attrs[:, None].expand(n, 2, -1, -1).clone()
    agent = torch.zeros(n, 2, SPEC.agent_size)
    agent[..., :2] = torch.rand(n, 1, 2, generator=g) * 0.6 - 0.3
    ones = torch.ones(n, 2, dtype=torch.bool)
    return ObjectBatch(
        attrs, torch.zeros(n, 2, dtype=torch.long), ones, torch.zeros(n, 2, 4), torch.zeros(n, 2, 2), agent
    )


def test_dense_reach_shaping_pays_minus_the_distance_the_step_leaves():
    model = FarObjectModel(SPEC)
    starts = far_starts(1, 0)
    starts.agent[:] = 0.0  # 0.1 m from box 1 (x = −0.1), 0.2 m from box 0
    starts.agent[:, 1, 0] = 0.3  # the real gripper went to x = 0.3: imagined ones may too
    env = ImaginedEnv(model, StartPool(model, [starts], stride=1), n=2, horizon=3, reach=2.0, gamma=0.9, form="dense")
    env.reset()
    for x in (0.05, 0.10, 0.15):  # +x: box 0 (x = 0.2) becomes the nearer one after the second step
        _, r, _, _ = env.step(torch.tensor([[1.0, 0.0, 0.0, 0.0]]).expand(2, -1))
        nearest = min(abs(x - 0.2), abs(x + 0.1))
        assert torch.allclose(r, torch.full((2,), -0.6 - 2.0 * nearest), atol=1e-5)


def test_ppo_with_dense_reach_shaping_goes_to_an_object_the_reward_is_silent_about():
    """The object reward is constant; only the shaping says where to go, and in its dense form PPO follows it."""
    torch.manual_seed(0)
    model = FarObjectModel(SPEC)
    pool = StartPool(model, [far_starts(512, 0)], stride=1)

    def final_distance(net: SetActorCritic) -> float:
        env = ImaginedEnv(model, pool, 256, 10, seed=1)
        obs = env.reset()
        for _ in range(10):
            obs, *_ = env.step(net.act(obs))
        boxes = obs.attrs[:, :, POS : POS + 3]
        return float((obs.agent[:, None, :3] - boxes).norm(dim=-1).min(-1).values.mean())

    env = ImaginedEnv(model, pool, n=128, horizon=10, seed=0, reach=2.0, gamma=0.97, form="dense")
    net = SetActorCritic(SPEC, 0, hidden=(64, 64), embed=32)
    before = final_distance(net)
    learner = PPO(net, PPOSettings(lr=3e-3, entropy=0.0, minibatch=256, epochs=4), horizon=10, seed=0)
    # 100 iterations: with the critic's own readout the distance falls below 4 cm by about iteration
    # 80 (seeds 0 and 1), with the readout shared by about 60
    for _ in range(100):
        learner.iteration(env)
    after = final_distance(net)
    assert before > 0.1
    assert after < 0.04, (before, after)


class DelayModel(ReachModel):
    """Reaching where an action takes effect one step late: the pending action is the model's hidden state."""

    def predict(self, state: State, action: Tensor, ctx: Context) -> tuple[State, Tensor, Context]:
        pending = ctx.hidden if ctx.hidden is not None else torch.zeros_like(action)
        agent = state.agent.clone()
        agent[:, :3] = agent[:, :3] + STEP * pending[:, :3].clamp(-1, 1)
        dist = (agent[:, None, :2] - state.attrs[:, :, K : K + 2]).norm(dim=-1)
        return replace(state, agent=agent), -dist * state.present, Context(ctx.latents, action.clone(), ctx.extras)


def test_mpc_warms_a_recurrent_model_up_on_the_last_real_steps():
    model = DelayModel(SPEC)
    state = State.at(reach_starts(1, 3), 0)
    agent = MPCAgent(model, CEMSettings(horizon=4, memory=2), seed=0)
    assert agent.warm_context(None).hidden is None  # nothing seen yet: a blank state
    actions = []
    for _ in range(3):
        actions.append(agent.act(state))
        state, _, _ = model.predict(state, actions[-1][None], Context())
    assert len(agent.memory) == 2  # only the last two real steps are kept
    torch.testing.assert_close(agent.warm_context(None).hidden, actions[-1][None])
    agent.reset()
    assert len(agent.memory) == 0 and agent.plan is None
    blank = MPCAgent(model, CEMSettings(horizon=4, memory=0), seed=0)
    blank.act(state)
    assert len(blank.memory) == 0


def test_a_planner_that_knows_the_pending_action_reaches_closer():
    model = DelayModel(SPEC)

    def final_distance(memory: int) -> float:
        start = reach_starts(1, 5)
        state, ctx = State.at(start, 0), Context()
        agent = MPCAgent(model, CEMSettings(horizon=5, memory=memory), seed=0)
        for _ in range(12):
            a = agent.act(state)
            state, _, ctx = model.predict(state, a[None], ctx)  # the real env: actions land late
        return float((state.agent[0, :2] - state.attrs[0, 0, K : K + 2]).norm())

    assert final_distance(1) < 0.2 * final_distance(0)  # 1.5 mm against 4 cm here


class MirageModel(ReachModel):
    """Reaching, plus a reward the real task does not pay: a bump of 2 around ``MIRAGE`` (x, y)."""

    MIRAGE = torch.tensor([-0.2, 0.0])

    def predict(self, state: State, action: Tensor, ctx: Context) -> tuple[State, Tensor, Context]:
        nxt, r, ctx = super().predict(state, action, ctx)
        bump = 2.0 * torch.exp(-((nxt.agent[:, :2] - self.MIRAGE) ** 2).sum(-1) / 0.04)
        return nxt, r + bump[:, None] * state.present, ctx


def test_an_ensembles_disagreement_keeps_the_planner_off_one_members_mirage():
    start = reach_starts(1, 0)
    start.attrs[..., K : K + 2] = torch.tensor([0.2, 0.0])  # the goal, and the mirage 0.4 m the other way
    start.agent[..., :2] = 0.0
    members = [ReachModel(SPEC), ReachModel(SPEC), MirageModel(SPEC)]

    def final_distance(disagreement: float) -> float:
        state = State.at(start, 0)
        agent = MPCAgent(members, CEMSettings(horizon=6, disagreement=disagreement), seed=0)
        for _ in range(8):
            state, _, _ = members[0].predict(state, agent.act(state)[None], Context())  # the real env
        return float((state.agent[0, :2] - state.attrs[0, 0, K : K + 2]).norm())

    assert final_distance(0.0) > 0.3  # the mean return still pays two thirds of the mirage
    assert final_distance(2.0) < 0.05
    with pytest.raises(ValueError, match="2 latents for an ensemble of 3"):
        MPCAgent(members, CEMSettings()).act(State.at(start, 0), [None, None])


class DriftModel(ReachModel):
    """Reaching, but the box also drifts by ``drift`` in x every step: a member that disagrees on objects."""

    def __init__(self, spec, drift: float):
        super().__init__(spec)
        self.drift = drift

    def predict(self, state: State, action: Tensor, ctx: Context) -> tuple[State, Tensor, Context]:
        nxt, r, ctx = super().predict(state, action, ctx)
        attrs = nxt.attrs.clone()
        attrs[..., 0] = attrs[..., 0] + self.drift
        return replace(nxt, attrs=attrs), r, ctx


def test_an_imagined_ensemble_pays_its_spread_and_steps_with_its_members():
    """ImaginedEnv with further members (policy.disagreement): a penalty of λ × spread, zero for identical
    members, and next states drawn from the members' predictions."""
    model, starts = ReachModel(SPEC), reach_starts(64, 0)
    action = torch.full((16, 4), 0.5)

    def episode(members, disagreement: float) -> tuple[list[Tensor], list[Tensor]]:
        pool = StartPool(model, [starts], stride=1, members=members)
        env = ImaginedEnv(model, pool, n=16, horizon=3, seed=0, members=members, disagreement=disagreement)
        env.reset()
        rewards, xs = [], []
        for _ in range(3):
            obs, r, *_ = env.step(action)
            rewards.append(r)
            xs.append(obs.attrs[:, 0, 0])
        return rewards, xs

    alone, _ = episode(None, 0.0)
    twins, _ = episode([ReachModel(SPEC)], 1.0)
    assert all(torch.allclose(a, b) for a, b in zip(alone, twins))  # identical members: no spread

    drift = 0.3  # std of {0, 0.3} is 0.15 in this one dim (the normaliser is the identity here)
    free, xs = episode([DriftModel(SPEC, drift)], 0.0)
    paid, _ = episode([DriftModel(SPEC, drift)], 2.0)
    assert all(torch.allclose(p, f - 2.0 * 0.15) for p, f in zip(paid, free))
    moved = xs[0]  # dim 0 is 0 in every start: after one step, either member's prediction, both drawn
    assert sorted({round(x, 4) for x in moved.tolist()}) == [0.0, drift]
    with pytest.raises(ValueError, match="θ for 0 further members, the ensemble 1"):
        ImaginedEnv(model, StartPool(model, [starts]), n=4, horizon=2, members=[ReachModel(SPEC)])


def test_real_env_adds_the_same_reach_shaping_as_imagination():
    """No imagination (Table A9) shapes the env's own reward as ImaginedEnv shapes the model's."""
    from envs.registry import make
    from policy.imagination import RealEnv, observation
    from policy.shaping import ReachPotential

    def env():
        return make("daft/PushSwitch-2S-v2", max_steps=6)

    phi = ReachPotential(SPEC, threshold=0.05)

    def potential(sym: dict, info: dict) -> float:
        o = observation(sym)
        return float(phi(o.attrs, o.cls, o.present, o.agent, torch.as_tensor(info["rewards"])[None]))

    shaped = RealEnv([env], seed=3, potential=phi, reach=2.0)
    dense = RealEnv([env], seed=3, potential=phi, reach=2.0, form="dense")
    plain = RealEnv([env], seed=3)
    twin = env()  # replays the same episode, to read Φ independently
    start = before = potential(*twin.reset(seed=3 * 100_003))
    shaped.reset(), dense.reset(), plain.reset()
    gen = torch.Generator().manual_seed(0)
    shaping = 0.0
    for _ in range(6):
        a = torch.rand(1, 4, generator=gen) * 2 - 1
        _, r_shaped, _, trunc = shaped.step(a)
        _, r_plain, _, _ = plain.step(a)
        _, r_dense, _, _ = dense.step(a)
        sym, r, *_, info = twin.step(a[0].numpy())
        after = potential(sym, info)
        assert r_plain.item() == pytest.approx(r, abs=1e-6)  # without reach: the env's reward
        assert (r_shaped - r_plain).item() == pytest.approx(2.0 * (after - before), abs=1e-5)
        assert (r_dense - r_plain).item() == pytest.approx(2.0 * after, abs=1e-5)  # minus 2 × the distance
        shaping += (r_shaped - r_plain).item()
        before = after
    assert bool(trunc[0]) and start != after
    assert shaping == pytest.approx(2.0 * (after - start), abs=1e-4)  # over the episode it telescopes


def _offset_task(n: int) -> tuple[Observation, Tensor]:
    """Boxes anywhere within ±0.3 m, the gripper a few millimetres off each: the action is the offset's sign."""
    g = torch.Generator().manual_seed(1)
    attrs = torch.zeros(n, 1, SPEC.D)
    attrs[:, 0, POS : POS + 3] = 0.6 * torch.rand(n, 3, generator=g) - 0.3
    offset = 0.005 * torch.randn(n, 3, generator=g)
    agent = torch.zeros(n, SPEC.agent_size)
    agent[:, :3] = attrs[:, 0, POS : POS + 3] - offset
    obs = Observation(attrs, torch.zeros(n, 1, dtype=torch.long), torch.ones(n, 1, dtype=torch.bool), agent, None)
    actions = torch.zeros(n, SPEC.action_size)
    actions[:, :3] = torch.tanh(offset / 0.005)
    return obs, actions


def test_relative_inputs_let_the_policy_act_on_millimetre_offsets():
    from policy.ppo import behaviour_cloning

    obs, actions = _offset_task(1024)
    errors = {}
    for relative in (0.0, 0.01):
        torch.manual_seed(0)
        net = SetActorCritic(SPEC, 0, hidden=(64,), embed=16, relative=relative)
        behaviour_cloning(net, obs, actions, steps=300, lr=3e-3, batch=128)
        with torch.no_grad():
            errors[relative] = float(((net(obs)[0].mean - actions)[:, :3] ** 2).mean())
    assert errors[0.01] < 0.3 * errors[0.0], errors
    with pytest.raises(ValueError, match="relative"):
        SetActorCritic(SPEC, 0, relative=-1.0)


def test_a_policy_checkpoint_keeps_its_relative_inputs(tmp_path):
    from pipelines.config import PolicyConfig
    from pipelines.policy import _net_config, load_policy, make_net
    from worldmodel.baselines import make_baseline

    model = make_baseline("deep_sets", SPEC, hidden=16)
    pc = PolicyConfig(ppo=PPOSettings(hidden=[16], embed=8, relative=0.1))
    torch.manual_seed(0)
    net = make_net(model, pc, 0)
    torch.save({"net": net.state_dict(), "config": _net_config(pc, 0)}, tmp_path / "policy.pt")
    obs, _ = _offset_task(8)
    loaded = load_policy(tmp_path / "policy.pt", model)
    assert torch.equal(loaded.act(obs), net.act(obs))
    assert loaded.critic_readout is not None and torch.equal(loaded(obs)[1], net(obs)[1])


def test_goal_offsets_pair_each_goal_with_the_attribute_it_is_for(tmp_path):
    from pipelines.config import PolicyConfig
    from pipelines.policy import _net_config, load_policy, make_net
    from policy.networks import goal_columns
    from worldmodel.baselines import make_baseline

    goals, of, mask = goal_columns(SPEC)
    box, switch = (SPEC.classes[k].slices() for k in range(2))
    assert goals[0].tolist() == list(range(box["goal"].start, box["goal"].stop))
    assert of[0].tolist() == list(range(box["position"].start, box["position"].stop))
    assert goals[1, 0] == switch["goal_angle"].start and of[1, 0] == switch["angle"].start
    assert mask.tolist() == [[True] * 3, [True, False, False]]
    # the net's extra columns are the scaled offsets, zero where a class has no goal dim
    net = SetActorCritic(SPEC, 0, hidden=(16,), embed=8, goal_offset=0.1)
    obs, _ = _offset_task(4)
    obs.attrs[:, 0, box["goal"]] = obs.attrs[:, 0, box["position"]] + torch.tensor([0.1, -0.2, 0.0])
    rows, _ = net.rows(obs)
    assert torch.allclose(rows[:, 0, -3:], torch.tensor([1.0, -2.0, 0.0]).expand(4, 3), atol=1e-5)
    with pytest.raises(ValueError, match="goal_offset"):
        SetActorCritic(SPEC, 0, goal_offset=-1.0)
    # and a checkpoint keeps them
    model = make_baseline("deep_sets", SPEC, hidden=16)
    pc = PolicyConfig(ppo=PPOSettings(hidden=[16], embed=8, goal_offset=0.1))
    net = make_net(model, pc, 0)
    torch.save({"net": net.state_dict(), "config": _net_config(pc, 0)}, tmp_path / "policy.pt")
    assert torch.equal(load_policy(tmp_path / "policy.pt", model).act(obs), net.act(obs))


def test_the_value_loss_reaches_the_actor_only_when_the_readout_is_shared():
    obs, _ = _offset_task(16)
    for separate in (True, False):
        torch.manual_seed(0)
        net = SetActorCritic(SPEC, 0, hidden=(16,), embed=8, separate_critic=separate)
        _, v = net(obs)
        (v**2).mean().backward()
        actor_grad = sum(float(p.grad.abs().sum()) for p in net.readout.parameters() if p.grad is not None)
        assert (actor_grad == 0.0) == separate
        assert (net.critic_readout is None) != separate


def test_a_policy_checkpoint_from_before_the_separate_critic_still_loads(tmp_path):
    """Old policy.pt files kept the shared readout's weights on the net itself (encoder., query., key.)."""
    from pipelines.config import PolicyConfig
    from pipelines.policy import _net_config, load_policy, make_net
    from worldmodel.baselines import make_baseline

    model = make_baseline("deep_sets", SPEC, hidden=16)
    pc = PolicyConfig(ppo=PPOSettings(hidden=[16], embed=8, relative=0.1, separate_critic=False))
    torch.manual_seed(0)
    net = make_net(model, pc, 0)
    sd = {k.removeprefix("readout."): v for k, v in net.state_dict().items()}
    config = _net_config(pc, 0)
    del config["separate_critic"]
    torch.save({"net": sd, "config": config}, tmp_path / "policy.pt")
    obs, _ = _offset_task(8)
    loaded = load_policy(tmp_path / "policy.pt", model)
    assert loaded.critic_readout is None
    assert torch.equal(loaded.act(obs), net.act(obs))
    assert torch.equal(loaded(obs)[1], net(obs)[1])
