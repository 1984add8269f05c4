"""Baseline world models (GNN, self-attention, deep sets): the shared interface, learning, and object symmetries."""

from __future__ import annotations

import pytest
import torch

from envs.datasets import TrajectoryWindows, collate, collect
from envs.push_switch import SPEC
from envs.spec import ObjectBatch
from worldmodel.base import Context, State
from worldmodel.baselines import BASELINES, make_baseline
from worldmodel.training import WorldModelModule

NAMES = sorted(BASELINES)


@pytest.fixture(scope="module")
def batch(tmp_path_factory) -> ObjectBatch:
    """Eight 6-step windows spread over three short noisy-expert episodes of 2 boxes + 2 switches."""
    path = tmp_path_factory.mktemp("baselines") / "2p2s.h5"
    collect(
        "daft/PushSwitch-2P2S-v2", episodes=3, out=path, policy="noisy", progress=False, env_kwargs={"max_steps": 30}
    )
    ds = TrajectoryWindows(path, window=6)
    return collate([ds[i] for i in range(0, len(ds), len(ds) // 8)][:8])


def fitted(name: str, batch: ObjectBatch, hidden: int = 64):
    torch.manual_seed(0)
    model = make_baseline(name, SPEC, hidden=hidden)
    model.norm.fit([batch], model.tensors)
    return model


def random_inputs(batch: ObjectBatch) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Normalised-looking inputs of ``batch``'s shape: x [B, M, D], cls, present, u [B, A + G]."""
    g = torch.Generator().manual_seed(1)
    B, _, M, D = batch.attrs.shape
    x = torch.randn(B, M, D, generator=g)
    u = torch.randn(B, SPEC.action_size + SPEC.agent_size, generator=g)
    return x, batch.cls.long(), batch.present.bool().clone(), u


@pytest.mark.parametrize("name", NAMES)
def test_loss_is_finite_with_its_parts(name, batch):
    model = fitted(name, batch, hidden=128)
    parts = WorldModelModule(model, "baseline", lr=1e-3).loss(batch)
    assert set(parts) == {"loss", "pred", "reward", "agent", "per_attribute"}  # no regularizers
    for key in ("loss", "pred", "reward", "agent"):
        assert parts[key].ndim == 0 and torch.isfinite(parts[key]), key
    assert torch.equal(parts["loss"], parts["pred"] + parts["reward"] + parts["agent"])
    x, cls, present, u = random_inputs(batch)
    o = model.step(x, cls, present, u, Context())
    B, M = cls.shape
    assert o.ctx.hidden.shape == (B, M, 128)
    assert o.out.shape == (B, M, SPEC.D) and o.agent.shape == (B, SPEC.agent_size)
    assert model.reward(x, cls, present).shape == (B, M)


@pytest.mark.parametrize("name", NAMES)
def test_overfits_a_fixed_batch(name, batch):
    model = fitted(name, batch)
    module = WorldModelModule(model, "baseline", lr=3e-3)
    opt = module.configure_optimizers()["optimizer"]
    with torch.no_grad():
        before = module.loss(batch)["loss"].item()
    for _ in range(40):
        opt.zero_grad()
        module.loss(batch)["loss"].backward()
        opt.step()
    with torch.no_grad():
        after = module.loss(batch)["loss"].item()
    print(f"{name}: loss {before:.3f} -> {after:.3f}")
    assert after < 0.5 * before, (before, after)


@pytest.mark.parametrize("name", NAMES)
def test_rollout_shapes(name, batch):
    model = fitted(name, batch).eval()
    H = 4
    with torch.no_grad():
        attrs, rewards, agent = model.rollout(State.at(batch, 0), batch.actions[:, :H], Context())
    B, _, M, D = batch.attrs.shape
    assert attrs.shape == (B, H, M, D) and rewards.shape == (B, H, M) and agent.shape == (B, H, SPEC.agent_size)
    assert torch.isfinite(attrs).all() and torch.isfinite(rewards).all() and torch.isfinite(agent).all()


@pytest.mark.parametrize("name", NAMES)
def test_permuting_objects_permutes_outputs(name, batch):
    model = fitted(name, batch).eval()
    perm = torch.tensor([2, 0, 3, 1])
    state = State.at(batch, 0)
    permuted = State(state.attrs[:, perm], state.cls[:, perm], state.present[:, perm], state.agent)
    actions = batch.actions[:, :3]
    with torch.no_grad():
        attrs, rewards, agent = model.rollout(state, actions, Context())  # through the GRU state too
        p_attrs, p_rewards, p_agent = model.rollout(permuted, actions, Context())
    torch.testing.assert_close(p_attrs, attrs[:, :, perm], atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(p_rewards, rewards[:, :, perm], atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(p_agent, agent, atol=1e-5, rtol=1e-4)


@pytest.mark.parametrize("mode", ["train", "eval"])
@pytest.mark.parametrize("name", NAMES)
def test_absent_objects_do_not_influence_present_ones(name, mode, batch):
    model = fitted(name, batch).train(mode == "train")
    x, cls, present, u = random_inputs(batch)
    present[:, 3] = False
    present[0, 1] = False  # a second padded slot in one item, in the middle
    other_x, other_cls = x.clone(), cls.clone()
    other_x[~present] = 100 * torch.randn_like(other_x[~present])
    other_cls[~present] = 1 - other_cls[~present]
    ctx, other_ctx = Context(), Context()
    for _ in range(3):  # a few steps, so the recurrent state is checked as well
        a = model.step(x, cls, present, u, ctx)
        b = model.step(other_x, other_cls, present, u, other_ctx)
        ctx, other_ctx = a.ctx, b.ctx
        torch.testing.assert_close(a.out[present], b.out[present])
        ra, rb = model.reward(x, cls, present), model.reward(other_x, other_cls, present)
        torch.testing.assert_close(ra[present], rb[present])
        torch.testing.assert_close(a.agent, b.agent)
        torch.testing.assert_close(a.ctx.hidden[present], b.ctx.hidden[present])


@pytest.mark.parametrize("name", NAMES)
def test_extra_padding_slots_change_nothing(name, batch):
    """How many absent slots a batch is padded with (its M) must not matter either, e.g. to a mean or a softmax."""
    model = fitted(name, batch).eval()
    x, cls, present, u = random_inputs(batch)
    B, M, D = x.shape
    pad_x = torch.cat([x, torch.randn(B, 2, D)], 1)  # [B, M + 2, D]
    pad_cls = torch.cat([cls, torch.ones(B, 2, dtype=cls.dtype)], 1)
    pad_present = torch.cat([present, torch.zeros(B, 2, dtype=torch.bool)], 1)
    with torch.no_grad():
        a = model.step(x, cls, present, u, Context())
        b = model.step(pad_x, pad_cls, pad_present, u, Context())
        ra, rb = model.reward(x, cls, present), model.reward(pad_x, pad_cls, pad_present)
    torch.testing.assert_close(b.out[:, :M], a.out, atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(rb[:, :M], ra, atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(b.agent, a.agent, atol=1e-5, rtol=1e-4)


def test_unknown_baseline_name_is_a_clear_error():
    with pytest.raises(ValueError, match=r"'transformer'.*deep_sets.*gnn.*self_attention"):
        make_baseline("transformer", SPEC)


@pytest.fixture(scope="module")
def daft_source(batch):
    """A small DAFT model past Step 2.2 (untrained weights suffice: θ̂ is what it infers, whatever it is)."""
    from worldmodel.config import DAFTConfig
    from worldmodel.daft import DAFTWorldModel

    torch.manual_seed(0)
    model = DAFTWorldModel(SPEC, DAFTConfig(mlp=16, gru=16, binding_hidden=16, latent_hidden=16, interaction_hidden=16))
    model.norm.fit([batch], model.tensors)
    model.set_stage("2.2")
    return model.eval()


@pytest.mark.parametrize("name", NAMES)
def test_a_baseline_reads_dafts_theta_and_trains_nothing_of_daft(name, batch, daft_source):
    """Table A11's "DAFT's θ given to the baselines": the baseline infers DAFT's θ̂ of each object, its
    prediction depends on it, and its loss moves no DAFT weight."""
    K = daft_source.K
    model = make_baseline(name, SPEC, hidden=32, latent_size=K)
    model.norm.fit([batch], model.tensors)
    with pytest.raises(ValueError, match="no model to read it from"):
        model.infer(batch)
    model.read_latents_from(daft_source)
    ctx = model.infer(batch)
    torch.testing.assert_close(ctx.latents, daft_source.context_latents(batch))
    x, cls, present, u = random_inputs(batch)
    out = model.step(x, cls, present, u, ctx).out
    other = model.step(x, cls, present, u, Context(latents=ctx.latents + 1.0)).out
    assert not torch.allclose(out[present], other[present])
    with pytest.raises(ValueError, match="got none"):
        model.step(x, cls, present, u, Context())
    model.loss_terms(batch)["pred"].backward()
    assert all(p.grad is None for p in daft_source.parameters())
    assert model.encoder[0].weight.grad is not None
    assert not any(k.startswith("_latent") for k in model.state_dict())  # DAFT is not saved inside


def test_a_baseline_without_latents_refuses_a_source(batch, daft_source):
    with pytest.raises(ValueError, match="without latents"):
        make_baseline("gnn", SPEC).read_latents_from(daft_source)
    assert make_baseline("gnn", SPEC).infer(batch).latents is None
