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


class ContextModel(ReachModel):
    """θ of each object is its mean x position over the episode; edge probabilities are fixed."""

    EDGE = torch.tensor([[0.0, 0.2, 0.4], [0.6, 0.0, 0.8], [1.0, 0.3, 0.0]])  # [M, M], diagonal ignored

    def context_latents(self, batch: ObjectBatch) -> Tensor:
        return batch.attrs[..., :1].mean(1)  # [E, M, 1]

    def infer(self, batch: ObjectBatch) -> Context:
        E, T = batch.attrs.shape[:2]
        return Context(extras={"edge_prob": self.EDGE.expand(E, T, 3, 3)})


def test_adaptation_reads_theta_as_the_mean_over_the_context_and_the_off_diagonal_edge_rate():
    E, T, M = 3, 5, 3
    attrs = torch.arange(E * T * M * SPEC.D, dtype=torch.float32).reshape(E, T, M, SPEC.D)
    batch = ObjectBatch(
        attrs,
        torch.zeros(E, M, dtype=torch.long),
        torch.ones(E, M, dtype=torch.bool),
        torch.zeros(E, T, 4),
        torch.zeros(E, T, M),
        torch.zeros(E, T, SPEC.agent_size),
    )
    theta, edge_rate = adapt(ContextModel(SPEC), batch)
    assert theta.shape == (1, M, 1)
    torch.testing.assert_close(theta[0, :, 0], attrs[..., 0].mean((0, 1)))  # θ̂: the mean over episodes
    assert edge_rate == pytest.approx((0.2 + 0.4 + 0.6 + 0.8 + 1.0 + 0.3) / 6)
    assert adapt(ReachModel(SPEC), batch) == (None, None)  # a model without θ or interaction graph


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


def test_cems_shaped_returns_telescope_to_the_potential_difference(monkeypatch):
    """CEM scores a plan by its reward plus w(Φ(s_H) − Φ(s_0)): a reward for where the plan ends."""
    import policy.mpc

    scores = []

    def keep_score(score, horizon, action_size, settings, generator, mean=None, batch=None):
        scores.append(score)
        return torch.zeros(batch, horizon, action_size)

    monkeypatch.setattr(policy.mpc, "cem", keep_score)
    agent = MPCAgent(FarObjectModel(SPEC), CEMSettings(horizon=3, samples=4, memory=0), reach=2.0)
    agent.act(two_boxes())
    plan = torch.tensor([1.0, 0.0, 0.0, 0.0]).expand(1, 4, 3, 4)  # three steps of +x, every candidate
    # from 0.1 m behind box 1 (x = −0.1) to 0.15 m from box 0 (x = 0.2), now the nearer one
    # the reward pays 3 × (−0.6); the shaping 2 × (Φ_end − Φ_start) = 2 × (−0.05 − (−0.1))
    torch.testing.assert_close(scores[0](plan), torch.full((1, 4), -1.8 + 0.1))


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
    env = ImaginedEnv(model, StartPool(model, [starts], stride=1), n=2, horizon=3, reach=2.0)
    env.reset()
    for x in (0.05, 0.10, 0.15):  # +x: box 0 (x = 0.2) becomes the nearer one after the second step
        _, r, _, _ = env.step(torch.tensor([[1.0, 0.0, 0.0, 0.0]]).expand(2, -1))
        nearest = min(abs(x - 0.2), abs(x + 0.1))
        assert torch.allclose(r, torch.full((2,), -0.6 - 2.0 * nearest), atol=1e-5)


@pytest.mark.slow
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

    env = ImaginedEnv(model, pool, n=128, horizon=10, seed=0, reach=2.0)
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


def test_real_env_adds_the_same_reach_shaping_as_imagination():
    """No imagination (Table A9) shapes the env's own reward as ImaginedEnv shapes the model's: w·Φ(s′)."""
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
    plain = RealEnv([env], seed=3)
    unshaped = RealEnv([env], seed=3, potential=phi, reach=0.0)  # a potential without a weight: off
    twin = env()  # replays the same episode, to read Φ independently
    twin.reset(seed=3 * 100_003)
    shaped.reset(), plain.reset(), unshaped.reset()
    gen = torch.Generator().manual_seed(0)
    for _ in range(6):
        a = torch.rand(1, 4, generator=gen) * 2 - 1
        _, r_shaped, _, trunc = shaped.step(a)
        _, r_plain, _, _ = plain.step(a)
        _, r_unshaped, _, _ = unshaped.step(a)
        sym, r, *_, info = twin.step(a[0].numpy())
        assert r_plain.item() == pytest.approx(r, abs=1e-6)  # without reach: the env's reward
        assert r_unshaped.item() == r_plain.item()
        after = potential(sym, info)
        assert after < 0  # an object is off its goal: the shaping is paid
        assert (r_shaped - r_plain).item() == pytest.approx(2.0 * after, abs=1e-5)  # minus 2 × the distance
    assert bool(trunc[0])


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


def _fit_actor(net: SetActorCritic, obs: Observation, actions: Tensor, steps: int, lr: float, batch: int) -> None:
    """Regress the actor's mean on ``actions`` (squared error): how well the net can represent them."""
    g = torch.Generator().manual_seed(0)
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    for _ in range(steps):
        idx = torch.randint(actions.shape[0], (batch,), generator=g)
        loss = ((net(obs.index(idx))[0].mean - actions[idx]) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()


def test_relative_inputs_let_the_policy_act_on_millimetre_offsets():
    obs, actions = _offset_task(1024)
    errors = {}
    for relative in (0.0, 0.01):
        torch.manual_seed(0)
        net = SetActorCritic(SPEC, 0, hidden=(64,), embed=16, relative=relative)
        _fit_actor(net, obs, actions, steps=300, lr=3e-3, batch=128)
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


def test_checkpoints_of_retired_options_load_when_off_and_name_the_option_when_on(tmp_path):
    """policy.ppo.goal_offset, value_norm and actor_init are retired: a policy.pt or learner.pt saved
    with them off is the net it always was; one trained with an option on is refused, naming it."""
    from envs.errors import CheckpointError
    from pipelines.config import PolicyConfig
    from pipelines.policy import _net_config, load_policy, make_net
    from worldmodel.baselines import make_baseline

    model = make_baseline("deep_sets", SPEC, hidden=16)
    pc = PolicyConfig(ppo=PPOSettings(hidden=[16], embed=8, relative=0.1))
    torch.manual_seed(0)
    net = make_net(model, pc, 0)
    obs, _ = _offset_task(8)
    old_net = {**net.state_dict(), "return_moments": torch.zeros(3, dtype=torch.float64)}
    old_config = {**_net_config(pc, 0), "goal_offset": 0.0, "value_norm": False, "actor_init": 1.0}
    torch.save({"net": old_net, "config": old_config}, tmp_path / "policy.pt")
    loaded = load_policy(tmp_path / "policy.pt", model)
    assert torch.equal(loaded.act(obs), net.act(obs)) and torch.equal(loaded(obs)[1], net(obs)[1])
    learner = PPO(make_net(model, pc, 0), pc.ppo, horizon=4)
    learner.load_state_dict({**PPO(net, pc.ppo, horizon=4).state_dict(), "net": old_net})  # a learner.pt
    assert torch.equal(learner.net.act(obs), net.act(obs))

    for key, on in (("goal_offset", 0.1), ("value_norm", True), ("actor_init", 0.01)):
        torch.save({"net": net.state_dict(), "config": {**old_config, key: on}}, tmp_path / "on.pt")
        with pytest.raises(CheckpointError, match=rf"policy\.ppo\.{key}={on!r}, an option since retired"):
            load_policy(tmp_path / "on.pt", model)
    moments = {**old_net, "return_moments": torch.tensor([1.5, 9.0, 1.0], dtype=torch.float64)}
    torch.save({"net": moments, "config": _net_config(pc, 0)}, tmp_path / "normed.pt")
    with pytest.raises(CheckpointError, match=r"policy\.ppo\.value_norm"):
        load_policy(tmp_path / "normed.pt", model)
    with pytest.raises(CheckpointError, match=r"policy\.ppo\.value_norm"):
        learner.load_state_dict({**learner.state_dict(), "net": moments})


# ------------------------------------------------------------------ every option is read
PPO_CHANGES = [
    ("lr", 0.02),
    ("entropy", 0.5),
    ("hidden", [8, 8]),
    ("embed", 4),
    ("gamma", 0.5),
    ("gae_lambda", 0.5),
    ("clip", 0.01),
    ("epochs", 3),
    ("minibatch", 16),
    ("value_coef", 5.0),
    ("max_grad_norm", 1e-3),
    ("init_log_std", -1.0),
    ("separate_critic", False),
    ("relative", 0.1),
]
CEM_CHANGES = [
    ("horizon", 3),
    ("iterations", 2),
    ("samples", 50),
    ("elite_fraction", 0.3),
    ("init_std", 0.2),
    ("min_std", 0.5),
    ("pick_scale", 0.2),
    ("memory", 0),
]


def test_every_learner_setting_has_a_test_below():
    from dataclasses import fields

    assert [f.name for f in fields(PPOSettings)] == [k for k, _ in PPO_CHANGES]
    assert [f.name for f in fields(CEMSettings)] == [k for k, _ in CEM_CHANGES]


def _after_one_ppo_iteration(settings: PPOSettings) -> list[Tensor]:
    from pipelines.config import PolicyConfig
    from pipelines.policy import make_net

    model = ReachModel(SPEC)
    env = ImaginedEnv(model, StartPool(model, [reach_starts(64, 0)], stride=1), n=32, horizon=4, seed=0)
    torch.manual_seed(0)
    net = make_net(model, PolicyConfig(ppo=settings), 0)
    PPO(net, settings, horizon=4, seed=0).iteration(env)
    return list(net.state_dict().values())


@pytest.mark.parametrize("field, value", PPO_CHANGES)
def test_every_ppo_setting_changes_what_ppo_learns(field, value):
    base = PPOSettings(hidden=[16], embed=8, minibatch=32, epochs=2)
    a, b = _after_one_ppo_iteration(base), _after_one_ppo_iteration(replace(base, **{field: value}))
    assert len(a) != len(b) or any(x.shape != y.shape or not torch.equal(x, y) for x, y in zip(a, b))


def _planned_actions(settings: CEMSettings) -> Tensor:
    model = DelayModel(SPEC)  # recurrent, so the warm-up memory matters too
    state, ctx = State.at(reach_starts(1, 3), 0), Context()
    agent = MPCAgent(model, settings, seed=0)
    actions = []
    for _ in range(3):
        actions.append(agent.act(state))
        state, _, ctx = model.predict(state, actions[-1][None], ctx)
    return torch.stack(actions)


@pytest.mark.parametrize("field, value", CEM_CHANGES)
def test_every_cem_setting_changes_the_plan(field, value):
    base = CEMSettings(horizon=4, iterations=3, samples=40, memory=2)
    assert not torch.equal(_planned_actions(base), _planned_actions(replace(base, **{field: value})))


def test_the_policy_config_sizes_the_imagined_batch():
    """policy.envs episodes of policy.horizon steps an iteration, truncated (bootstrapped) at the horizon."""
    from pipelines.config import PolicyConfig
    from pipelines.policy import imagined_env

    model = ReachModel(SPEC)
    pc = PolicyConfig(envs=12, horizon=3, ppo=PPOSettings(hidden=[16], embed=8))
    env = imagined_env(model, StartPool(model, [reach_starts(64, 0)], stride=1), pc, seed=0)
    b = PPO(SetActorCritic(SPEC, 0, hidden=(16,), embed=8), pc.ppo, pc.horizon).collect(env)
    assert b["rewards"].shape == (3, 12)
    assert b["truncated"][:, 0].tolist() == [0.0, 0.0, 1.0] and not b["terminated"].any()


def test_start_stride_takes_a_start_every_stride_steps_of_each_episode():
    E, T = 2, 10
    attrs = torch.arange(T, dtype=torch.float32)[None, :, None, None].expand(E, T, 1, SPEC.D).clone()  # dim = t
    episodes = ObjectBatch(
        attrs,
        torch.zeros(E, 1, dtype=torch.long),
        torch.ones(E, 1, dtype=torch.bool),
        torch.zeros(E, T, 4),
        torch.zeros(E, T, 1),
        torch.zeros(E, T, SPEC.agent_size),
    )
    pool = StartPool(ReachModel(SPEC), [episodes], stride=3)
    assert sorted(pool.obs.attrs[:, 0, 0].tolist()) == [0.0, 0.0, 3.0, 3.0, 6.0, 6.0]  # t = 0, 3, 6 (< T − 1)


def test_the_evaluation_table_is_the_mean_and_spread_over_policy_seeds():
    from pathlib import Path

    from pipelines.config import load_config
    from pipelines.evaluate import aggregate

    config = Path(__file__).resolve().parents[1] / "configs" / "push_switch.yaml"
    sets = ["policy.methods=[daft]", "policy.seeds=[0, 1]", "evaluate.splits=[daft/PushSwitch-2P-v2]"]
    cfg = load_config(config, "tiny", sets)
    runs = {
        "daft/PushSwitch-2P-v2/seed0": {"success": 0.2, "return": -10.0, "split": "2-P"},
        "daft/PushSwitch-2P-v2/seed1": {"success": 0.6, "return": -20.0, "split": "2-P"},
    }
    cell = aggregate(cfg, runs)["daft"]["2-P"]
    assert cell["seeds"] == 2
    assert cell["mean"] == pytest.approx(0.4) and cell["std"] == pytest.approx(0.2)
    assert cell["return_mean"] == pytest.approx(-15.0) and cell["return_std"] == pytest.approx(5.0)


def test_adaptation_context_is_the_configured_episodes_of_the_configured_policy():
    from envs.registry import make
    from pipelines.config import EvaluateConfig
    from pipelines.policy import adaptation_context, new_env_latents

    env = make("daft/PushSwitch-2S-v2")
    latents = new_env_latents(env, 0)
    ev = EvaluateConfig(adapt_episodes=2, adapt_steps=5)
    noisy = adaptation_context(env, latents, 0, ev)
    assert noisy.attrs.shape[:2] == (2, 5) and noisy.actions.shape[:2] == (2, 5)
    assert torch.equal(adaptation_context(env, latents, 0, ev).actions, noisy.actions)  # seeded
    random = adaptation_context(env, latents, 0, replace(ev, adapt_policy="random"))
    assert not torch.equal(random.actions, noisy.actions)
    env.close()
