"""The DAFT world model: straight-through graphs, recovery of a known sparse graph, action binding,
θ refinement, checkpoints (retired options included), the loss terms and how a stage weighs them."""

from __future__ import annotations

import re

import numpy as np
import pytest
import torch

from envs.spec import Attribute, EnvSpec, ObjectBatch, ObjectClass, template
from worldmodel.base import State
from worldmodel.config import DAFTConfig
from worldmodel.daft import DAFTWorldModel
from worldmodel.graphs import gumbel_sigmoid
from worldmodel.metrics import learned_graphs
from worldmodel.training import CheckpointError, WorldModelModule, load_model, save_model

SMALL = DAFTConfig(mlp=32, gru=32, binding_hidden=32, latent_hidden=16, interaction_hidden=16)


@pytest.fixture(autouse=True)
def one_thread():
    """Small models on a shared 2-core machine run far faster on one thread."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def toy_spec(max_objects: int = 1) -> EnvSpec:
    """p' = p + 0.1 v, v' = 0.9 v + 0.5 a (when bound), g constant, r = -|p' - g|."""
    attrs = ("p", "v", "g")
    t = template(
        attrs,
        ("m",),
        ss={"p": ["p", "v"], "v": ["v"], "g": ["g"]},
        action=["v"],
        latent={},
        reward=["p", "g"],  # read off s^{t+1}: r = -|p' - g|
        action_reward=False,
    )
    c = ObjectClass("obj", (Attribute("p", 1), Attribute("v", 1), Attribute("g", 1)), ("m",), t)
    return EnvSpec("toy", (c,), action_size=1, agent_size=1, max_objects=max_objects)


def toy_batch(B: int, T: int, gen: torch.Generator, M: int = 1) -> ObjectBatch:
    """M objects; the action drives the one whose p is nearest the agent's position."""
    p = torch.zeros(B, T, M)
    v = torch.zeros(B, T, M)
    g = (torch.rand(B, M, generator=gen) * 2 - 1)[:, None].expand(B, T, M)
    a = torch.rand(B, T, generator=gen) * 2 - 1
    agent = torch.rand(B, T, 1, generator=gen) * 2 - 1
    r = torch.zeros(B, T, M)
    p[:, 0] = torch.rand(B, M, generator=gen) * 2 - 1
    v[:, 0] = torch.randn(B, M, generator=gen) * 0.5
    bound = torch.zeros(B, T, M)
    for t in range(T - 1):
        near = (p[:, t] - agent[:, t]).abs().argmin(-1)
        bound[:, t] = torch.nn.functional.one_hot(near, M).float()
        p[:, t + 1] = p[:, t] + 0.1 * v[:, t]
        v[:, t + 1] = 0.9 * v[:, t] + 0.5 * a[:, t, None] * bound[:, t]
        r[:, t] = -(p[:, t + 1] - g[:, t]).abs()
    attrs = torch.stack([p, v, g], -1)  # [B, T, M, 3]
    return ObjectBatch(
        attrs,
        torch.zeros(B, M, dtype=torch.long),
        torch.ones(B, M, dtype=torch.bool),
        a[..., None],
        r,
        agent,
        extras={"bound": bound},
    )


def train(model, stage, batches, steps, lr=3e-3, graph_lr=3e-2, gamma_sparse=0.003):
    module = WorldModelModule(
        model, stage, lr=lr, graph_lr=graph_lr, gamma_sparse=gamma_sparse, max_steps=steps, sparse_warmup=0.3
    )
    opt = module.configure_optimizers()["optimizer"]
    for step in range(steps):
        module.schedule(step)
        out = module.loss(batches(step))
        opt.zero_grad()
        out["loss"].backward()
        opt.step()
    return out


def test_straight_through_samples_are_binary_and_pass_gradients():
    logits = torch.zeros(50, requires_grad=True)
    g = gumbel_sigmoid(logits)
    assert torch.allclose(g.detach(), g.detach().round(), atol=1e-6)
    (g * torch.arange(50.0)).sum().backward()
    assert logits.grad is not None and logits.grad.abs().sum() > 0


@pytest.mark.slow
def test_sparsity_recovers_a_known_sparse_graph():
    torch.manual_seed(0)
    gen = torch.Generator().manual_seed(0)
    model = DAFTWorldModel(toy_spec(), SMALL)
    model.norm.fit([toy_batch(256, 8, gen)], model.tensors)
    train(model, "1", lambda s: toy_batch(64, 6, gen), steps=400)
    g = learned_graphs(model)
    true = toy_spec().classes[0].template
    np.testing.assert_array_equal(g["G_ss"][0], true.G_ss)
    np.testing.assert_array_equal(g["G_as"][0], true.G_as)
    np.testing.assert_array_equal(g["G_sr"][0], true.G_sr)
    assert bool(g["G_ar"][0]) == bool(true.G_ar)


def test_binding_picks_the_object_the_action_moves():
    torch.manual_seed(1)
    gen = torch.Generator().manual_seed(1)
    model = DAFTWorldModel(toy_spec(max_objects=3), SMALL)
    model.norm.fit([toy_batch(256, 8, gen, M=3)], model.tensors)
    train(model, "1", lambda s: toy_batch(64, 6, gen, M=1), steps=150)
    train(model, "2.1", lambda s: toy_batch(64, 6, gen, M=3), steps=300, gamma_sparse=0.0)
    model.eval()
    b = toy_batch(256, 6, gen, M=3)
    x = model.norm.states(b.attrs, b.cls[:, None])
    u = torch.cat([b.actions, model.norm.agent(b.agent)], -1)
    hits = []
    for t in range(5):
        alpha, _ = model.binding(model.features(x[:, t], b.cls), b.present, u[:, t])
        hits.append((alpha.argmax(-1) == b.extras["bound"][:, t].argmax(-1)).float().mean())
    assert float(torch.stack(hits).mean()) > 0.9


def test_latent_refinement_lowers_the_prediction_loss_from_a_wrong_start():
    """θ enters through G_θs: a toy whose velocity decays at a per-object rate θ, refined at test time."""
    torch.manual_seed(3)
    gen = torch.Generator().manual_seed(3)
    attrs = ("p", "v")
    t = template(
        attrs,
        ("k",),
        ss={"p": ["p", "v"], "v": ["v"]},
        action=["v"],
        latent={"v": ["k"]},
        reward=["p"],
        action_reward=False,
    )
    spec = EnvSpec(
        "decay",
        (ObjectClass("obj", (Attribute("p", 1), Attribute("v", 1)), ("k",), t),),
        action_size=1,
        agent_size=1,
        max_objects=1,
    )

    def batch(B: int) -> ObjectBatch:
        k = torch.rand(B, generator=gen) * 0.8 + 0.1  # the latent: a decay rate per object
        T = 8
        p, v = torch.zeros(B, T), torch.zeros(B, T)
        v[:, 0] = torch.randn(B, generator=gen)
        a = torch.rand(B, T, generator=gen) * 2 - 1
        for s in range(T - 1):
            p[:, s + 1] = p[:, s] + 0.1 * v[:, s]
            v[:, s + 1] = (1 - k) * v[:, s] + 0.3 * a[:, s]
        return ObjectBatch(
            torch.stack([p, v], -1)[:, :, None],
            torch.zeros(B, 1, dtype=torch.long),
            torch.ones(B, 1, dtype=torch.bool),
            a[..., None],
            torch.zeros(B, T, 1),
            torch.zeros(B, T, 1),
            extras={"latents": k[:, None, None]},
        )

    model = DAFTWorldModel(spec, SMALL)
    model.norm.fit([batch(256)], model.tensors)
    train(model, "2.2", lambda s: batch(64), steps=300, gamma_sparse=0.0)
    b = batch(32)
    model.eval()
    wrong = torch.full((32, 1, 1), 3.0)  # far from anything the encoder produces
    ctx = model.infer(b)
    ctx.latents = wrong
    before = float(model.loss_terms(b, ctx)["pred"].detach())
    theta = model.refine_latents(b, steps=60, lr=0.1, start=wrong)
    ctx.latents = theta
    after = float(model.loss_terms(b, ctx)["pred"].detach())
    assert after < 0.7 * before, (before, after)
    assert all(p.requires_grad for p in model.latent_encoder.parameters())  # unfrozen again


def test_checkpoint_round_trip_predicts_the_same(tmp_path):
    gen = torch.Generator().manual_seed(2)
    spec = toy_spec(max_objects=2)
    model = DAFTWorldModel(spec, SMALL)
    b = toy_batch(8, 5, gen, M=2)
    model.norm.fit([b], model.tensors)
    model.set_stage("2.2")
    model.eval()
    path = save_model(model, tmp_path / "m.pt", "daft")
    again, _ = load_model(path, spec)
    again.eval()
    state = State.at(b, 0)
    ctx1, ctx2 = model.infer(b), again.infer(b)
    out1 = model.rollout(state, b.actions[:, :4], ctx1)
    out2 = again.rollout(state, b.actions[:, :4], ctx2)
    for x, y in zip(out1, out2):
        torch.testing.assert_close(x, y)
    assert out1[0].shape == (8, 4, 2, 3) and out1[1].shape == (8, 4, 2)


def test_damaged_or_missing_checkpoints_are_clear_errors(tmp_path):
    with pytest.raises(CheckpointError, match="no model checkpoint"):
        load_model(tmp_path / "none.pt")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="not a readable model checkpoint"):
        load_model(bad)
    model = DAFTWorldModel(toy_spec(), SMALL)
    path = save_model(model, tmp_path / "toy.pt", "daft")
    from envs.push_switch import SPEC

    with pytest.raises(CheckpointError, match="another spec"):
        load_model(path, SPEC)
    blob = torch.load(path, weights_only=False)
    blob["config"]["warp_drive"] = True  # a setting from another version of the code
    torch.save(blob, path)
    with pytest.raises(CheckpointError, match=r"settings this version does not know.*warp_drive"):
        load_model(path)


def test_new_inputs_start_harmless_theta_and_messages_do_not_move_a_fresh_model():
    """θ and interaction messages are zero throughout Step 1, so their weights must start at zero:
    random ones would inject noise the moment Step 2.2 switches them on."""
    torch.manual_seed(0)
    model = DAFTWorldModel(toy_spec(max_objects=3), SMALL)
    model.set_stage("2.2")
    model.eval()
    gen = torch.Generator().manual_seed(0)
    b = toy_batch(8, 4, gen, M=3)
    x, u = model.inputs(b)
    from worldmodel.base import Context

    quiet = Context(latents=torch.zeros(8, 3, 1), extras={"t": 0, "edges": torch.zeros(8, 4, 3, 3)})
    loud = Context(latents=torch.randn(8, 3, 1) * 5, extras={"t": 0, "edges": torch.ones(8, 4, 3, 3)})
    a = model.step(x[:, 0], b.cls, b.present, u[:, 0], quiet).out
    c = model.step(x[:, 0], b.cls, b.present, u[:, 0], loud).out
    torch.testing.assert_close(a, c)


def test_constant_one_hot_inputs_read_as_zero_after_normalisation():
    """A one-hot attribute that never changes within a class (a box's shape) is centred to 0, so no
    graph edge from it can act as a bias; one that varies keeps its information."""
    from envs.push_switch.task import SPEC

    model = DAFTWorldModel(SPEC.with_max_objects(2))
    gen = np.random.default_rng(0)
    B, T, M, D = 16, 3, 2, SPEC.D
    attrs = torch.zeros(B, T, M, D)
    colour = torch.as_tensor(gen.integers(0, 6, (B, M)))
    attrs[torch.arange(B)[:, None], :, torch.arange(M)[None], colour] = 1.0  # colours vary
    attrs[..., 6] = 1.0  # every object a cube
    attrs[..., 8:11] = torch.randn(B, T, M, 3)
    b = ObjectBatch(
        attrs,
        torch.zeros(B, M, dtype=torch.long),
        torch.ones(B, M, dtype=torch.bool),
        torch.zeros(B, T, 4),
        torch.zeros(B, T, M),
        torch.zeros(B, T, 7),
    )
    model.norm.fit([b], model.tensors)
    x, _ = model.inputs(b)
    assert x[..., 6].abs().max() < 1e-6  # the constant shape dim
    assert x[..., :6].std() > 0.1  # colours still tell objects apart


@pytest.mark.parametrize("messages", ["pair", "sum"])
@pytest.mark.parametrize("dense", [True, False])
def test_step_2_1_lets_neighbours_inform_the_predictors_only_when_asked(dense, messages):
    """binding_interactions: in Step 2.1 every pair interacts, so the predictors' message weights
    learn; without it (the paper's Step 2.1) they get no gradient at all."""
    from dataclasses import replace

    torch.manual_seed(0)
    model = DAFTWorldModel(toy_spec(max_objects=3), replace(SMALL, binding_interactions=dense, messages=messages))
    gen = torch.Generator().manual_seed(0)
    model.norm.fit([toy_batch(64, 6, gen, M=3)], model.tensors)
    WorldModelModule(model, "2.1", lr=1e-3).loss(toy_batch(16, 5, gen, M=3))["loss"].backward()
    D = model.tensors.D
    if messages == "sum":
        msg_grad = model.inp.weight.grad[:, :, D + model.d_u + 1 :].abs().sum()
    else:
        grad = model.pair.l3.weight.grad  # None: not in the graph at all
        msg_grad = torch.tensor(0.0) if grad is None else grad.abs().sum()
    assert (msg_grad > 0) == dense


def test_a_stage_weighs_and_sums_the_terms_in_a_fixed_order():
    """A8 (Step 2.2): L_pred + γ_KL L_KL + γ_sparse L_sparse (A7), and the project's edge and uniform
    terms, each with its weight; the terms themselves come unweighted from the model."""
    torch.manual_seed(0)
    model = DAFTWorldModel(toy_spec(max_objects=3), SMALL)
    gen = torch.Generator().manual_seed(0)
    b = toy_batch(8, 5, gen, M=3)
    model.norm.fit([b], model.tensors)
    module = WorldModelModule(model, "2.2", lr=1e-3, gamma_sparse=0.2, gamma_kl=0.9, gamma_edge=0.5, gamma_uniform=2.0)
    module.schedule(0)  # no max_steps: no schedule, the two warm-up terms stay off
    assert module.weights == {"sparse": 0.2, "edge": 0.0, "kl_uniform": 0.0}
    module.weights.update(edge=0.5, kl_uniform=2.0)
    terms = model.loss_terms(b)
    assert {"pred", "reward", "agent", "sparse", "kl", "edge", "kl_uniform"} <= set(terms)
    assert "reach" not in terms  # no action reach in this model
    expect = (
        terms["pred"]
        + terms["reward"]
        + terms["agent"]
        + 0.2 * terms["sparse"]
        + 0.9 * terms["kl"]
        + 0.5 * terms["edge"]
        + 2.0 * terms["kl_uniform"]
    )
    assert torch.equal(module.total(terms), expect)
    # the A7 term is the interaction patterns' and θ → s edges' expected count
    from worldmodel import losses

    torch.testing.assert_close(
        terms["sparse"],
        torch.sigmoid(model.patterns.G.logits)[model.patterns.G.free].sum()
        + torch.sigmoid(model.template.G_θs.logits)[model.template.G_θs.free].sum(),
    )
    assert torch.equal(terms["sparse"], losses.pattern_sparsity(model.patterns.G, model.template.G_θs))
    # a weight of 0 leaves its term out
    module.weights.update(sparse=0.0, edge=0.0, kl_uniform=0.0)
    module.gamma_kl = 0.0
    assert torch.equal(module.total(terms), terms["pred"] + terms["reward"] + terms["agent"])


def test_step_1_prices_the_class_template_graphs_and_schedules_the_warm_up():
    """A3: L^1 = L_pred^1 + γ_sparse L_sparse^1, with L_sparse^1 (A2) over the four template groups
    without θ; no sparsity during ``sparse_warmup``, the uniform-prior term annealed over 60 %."""
    from worldmodel import losses

    model = DAFTWorldModel(toy_spec(), SMALL)
    module = WorldModelModule(
        model, "1", lr=1e-3, gamma_sparse=0.01, gamma_edge=0.1, gamma_uniform=1.0, max_steps=10, sparse_warmup=0.3
    )
    groups = model.template.groups(latents=False)
    assert set(groups) == {"G_ss", "G_as", "G_sr", "G_ar"}
    b = toy_batch(4, 5, torch.Generator().manual_seed(0))
    model.norm.fit([b], model.tensors)
    terms = model.loss_terms(b)
    assert torch.equal(terms["sparse"], losses.template_sparsity(groups.values()))
    assert "kl" not in terms and "edge" not in terms  # no dynamic interaction graph in Step 1
    module.schedule(2)  # within the warm-up
    assert module.weights == {"sparse": 0.0, "edge": 0.0, "kl_uniform": pytest.approx(1 - 0.2 / 0.6)}
    assert torch.equal(module.total(terms), terms["pred"] + terms["reward"] + terms["agent"])
    module.schedule(7)
    assert module.weights == {"sparse": 0.01, "edge": 0.1, "kl_uniform": 0.0}
    assert torch.equal(module.total(terms), terms["pred"] + terms["reward"] + terms["agent"] + 0.01 * terms["sparse"])


def test_the_prediction_terms_are_gaussian_and_categorical_negative_log_likelihoods():
    """A1's summand: squared error of the normalised delta (continuous), cross-entropy (one-hot)."""
    from worldmodel import losses

    member = torch.zeros(1, 1, 2, 3)
    member[0, 0, 0, 0] = 1  # slot 0: a continuous dim
    member[0, 0, 1, 1:] = 1  # slot 1: a one-hot attribute of two dims
    categorical = torch.tensor([[[False, True]]])
    attrs = torch.tensor([[[[0.0, 1.0, 0.0]], [[0.3, 0.0, 1.0]]]])  # [B=1, T=2, M=1, D=3]
    out = torch.tensor([[[[0.1, 2.0, 0.0]]]])  # predicted delta 0.1; logits favour the wrong category
    nll = losses.attribute_nll(out, attrs, member, categorical, torch.full((1, 1, 3), 0.5))
    assert nll.shape == (1, 1, 1, 2)
    torch.testing.assert_close(nll[0, 0, 0, 0], torch.tensor((0.1 - 0.3 / 0.5) ** 2))
    torch.testing.assert_close(nll[0, 0, 0, 1], -torch.log_softmax(torch.tensor([2.0, 0.0]), 0)[1])
    slots = torch.tensor([[[[True, False]]]])
    assert torch.equal(losses.prediction_nll(nll, slots), nll[0, 0, 0, 0])


@pytest.mark.parametrize("scale", [0.0, 0.02])
def test_relative_action_sees_the_agent_from_each_object_and_survives_a_checkpoint(tmp_path, scale):
    """DAFT in the agent's spread (scale 0) or in a length of its own (model.daft.relative_scale), the
    baselines in the spread; kept on reload."""
    from dataclasses import replace

    from envs.push_switch.task import SPEC
    from worldmodel.baselines import make_baseline

    spec = SPEC.with_max_objects(2)
    pos = spec.classes[0].slices()["position"]
    torch.manual_seed(0)
    models = {
        "daft": DAFTWorldModel(spec, replace(SMALL, relative_action=True, relative_scale=scale, action_reach=True)),
        "gnn": make_baseline("gnn", spec, hidden=16, relative=True),
    }
    B = 3
    attrs = torch.zeros(B, 2, spec.D)
    attrs[..., pos] = torch.randn(B, 2, 3) * 0.1
    cls = torch.tensor([[0, 1]] * B)
    agent = torch.randn(B, spec.agent_size) * 0.1
    for kind, model in models.items():
        n = model.norm  # statistics that are not the identity, so units matter
        n.mean[:, pos] = torch.tensor([0.02, -0.01, 0.03])
        n.std[:, pos] = torch.tensor([0.1, 0.2, 0.05])
        n.agent_mean.copy_(torch.linspace(-0.1, 0.1, spec.agent_size))
        n.agent_std.copy_(torch.linspace(0.05, 0.3, spec.agent_size))
        x = n.states(attrs, cls)
        u = torch.cat([torch.zeros(B, spec.action_size), n.agent(agent)], -1)
        offset = agent[:, None, :3] - attrs[..., pos]
        expect = offset / (n.agent_std[:3] if scale == 0 or kind == "gnn" else scale)
        assert torch.allclose(model.relative_agent(x, cls, u), expect, atol=1e-5), kind
        if kind == "daft":  # the action reach is a distance on the table, whatever the input's unit
            unit = n.agent_std[:3].pow(2).mean().sqrt()
            r = model.reach_logits.exp()[cls]
            gate = torch.sigmoid((r - offset.norm(dim=-1) / unit) / (0.2 * r))
            assert torch.allclose(model.reach(x, cls, u), gate, atol=1e-5)
        state = State(attrs, cls, torch.ones(B, 2, dtype=torch.bool), agent)
        action = torch.rand(B, spec.action_size) * 2 - 1
        with torch.no_grad():  # eval: the graphs are thresholded, not sampled
            before, _, _ = model.eval().predict(state, action, model.start_context(None))
        again, _ = load_model(save_model(model, tmp_path / f"{kind}.pt", kind), spec)
        with torch.no_grad():
            after, _, _ = again.eval().predict(state, action, again.start_context(None))
        assert torch.allclose(before.attrs, after.attrs, atol=1e-6), kind


def _two_object_state(spec, gap: float):
    """A box 3 cm from the agent and a switch ``gap`` m away along x."""
    pos = spec.classes[0].slices()["position"]
    attrs = torch.zeros(1, 2, spec.D)
    attrs[0, 0, pos] = torch.tensor([0.0, 0.03, 0.0])
    attrs[0, 1, pos] = torch.tensor([gap, 0.0, 0.0])
    agent = torch.zeros(1, spec.agent_size)
    return State(attrs, torch.tensor([[0, 1]]), torch.ones(1, 2, dtype=torch.bool), agent)


@pytest.mark.parametrize(
    "kind, key, on, name",
    [
        ("daft", "null_binding", True, "model.daft.null_binding"),
        ("daft", "hard_reach", True, "model.daft.hard_reach"),
        ("gnn", "relative_scale", 0.02, "model.baseline_relative_scale"),
    ],
)
def test_a_checkpoint_with_a_retired_option_loads_when_it_was_off_and_names_it_when_on(tmp_path, kind, key, on, name):
    from worldmodel.baselines import make_baseline
    from worldmodel.training import RETIRED_BASELINE, RETIRED_DAFT

    spec = toy_spec(max_objects=2)
    torch.manual_seed(0)
    model = DAFTWorldModel(spec, SMALL) if kind == "daft" else make_baseline(kind, spec, hidden=16)
    path = save_model(model, tmp_path / "m.pt", kind)
    blob = torch.load(path, weights_only=False)
    off = (RETIRED_DAFT if kind == "daft" else RETIRED_BASELINE)[key]
    blob["config"][key] = off  # as a checkpoint of the version before saved it
    torch.save(blob, path)
    again, _ = load_model(path, spec)
    assert all(torch.equal(a, b) for a, b in zip(model.state_dict().values(), again.state_dict().values()))
    blob["config"][key] = on
    torch.save(blob, path)
    with pytest.raises(CheckpointError, match=re.escape(f"{name}={on!r}") + ".*retired"):
        load_model(path, spec)


def test_the_model_sizes_reach_their_networks():
    """mlp, gru, binding_hidden, latent_hidden, interaction_hidden (D.2.3's sizes are the defaults)."""
    cfg = DAFTConfig(mlp=8, gru=12, binding_hidden=10, latent_hidden=6, interaction_hidden=5)
    model = DAFTWorldModel(toy_spec(max_objects=2), cfg)
    assert model.inp.weight.shape[-1] == 8 and model.out1.weight.shape[-1] == 8
    assert model.gru.hh.weight.shape[-2:] == (12, 36)  # GRU hidden → its three gates
    assert model.binding.f_k[0].out_features == 10 and model.binding.f_q[-1].out_features == 10
    assert model.latent_encoder.net[0].out_features == 6
    assert model.interaction.hidden == 5


def test_the_graph_and_edge_temperatures_reach_their_samplers(monkeypatch):
    """tau: the class template graphs' and patterns' Gumbel-sigmoid; edge_tau: the dNRI Gumbel-softmax."""
    import torch.nn.functional as F

    import worldmodel.graphs as graphs

    seen: dict[str, set] = {"tau": set(), "edge_tau": set()}
    sigmoid, softmax = graphs.gumbel_sigmoid, F.gumbel_softmax

    def spy_sigmoid(logits, tau=1.0, hard=True):
        seen["tau"].add(tau)
        return sigmoid(logits, tau, hard)

    def spy_softmax(logits, tau=1.0, hard=False, dim=-1):
        seen["edge_tau"].add(tau)
        return softmax(logits, tau=tau, hard=hard, dim=dim)

    monkeypatch.setattr(graphs, "gumbel_sigmoid", spy_sigmoid)
    monkeypatch.setattr(F, "gumbel_softmax", spy_softmax)
    model = DAFTWorldModel(toy_spec(max_objects=3), DAFTConfig(mlp=8, gru=8, tau=0.7, edge_tau=0.3))
    WorldModelModule(model, "e2e", lr=1e-3)  # every graph trains, so every graph is sampled
    b = toy_batch(2, 4, torch.Generator().manual_seed(0), M=3)
    model.norm.fit([b], model.tensors)
    model.loss_terms(b)
    assert seen == {"tau": {0.7}, "edge_tau": {0.3}}


def test_action_reach_cuts_the_action_off_from_far_objects_and_is_priced():
    from dataclasses import replace

    from envs.push_switch.task import SPEC

    spec = SPEC.with_max_objects(2)
    torch.manual_seed(0)
    model = DAFTWorldModel(spec, replace(SMALL, action_reach=True, reach_price=0.5))
    n = model.norm
    n.agent_std.fill_(0.1)  # positions spread 10 cm: reach radii are in these units
    with torch.no_grad():
        model.reach_logits.fill_(0.0)  # a radius of 1 unit: 10 cm
    s = _two_object_state(spec, 0.5)  # the switch 50 cm away, the box beside the gripper
    x = n.states(s.attrs, s.cls)
    u = torch.cat([torch.zeros(1, spec.action_size), n.agent(s.agent)], -1)
    g = model.reach(x, s.cls, u)
    assert g[0, 0] > 0.95 and g[0, 1] < 1e-3
    assert model.reach_radii() == pytest.approx({"box": 0.1, "switch": 0.1})
    # the far switch predicts the same whatever the action; the box beside the gripper does not
    model.eval()
    outs = []
    for a in (-1.0, 1.0):
        with torch.no_grad():
            nxt, _, _ = model.predict(s, torch.full((1, spec.action_size), a), model.start_context(None))
        outs.append(nxt.attrs)
    assert torch.allclose(outs[0][0, 1], outs[1][0, 1], atol=1e-4)
    assert not torch.allclose(outs[0][0, 0], outs[1][0, 0], atol=1e-4)
    # Step 1 trains the radii with the class template graphs, and pays for the share within reach
    model.train()
    module = WorldModelModule(model, "1", lr=1e-3)
    assert model.reach_logits.requires_grad
    B, T = 2, 4
    batch = ObjectBatch(
        s.attrs[:, None].expand(B, T, -1, -1).clone(),
        s.cls.expand(B, -1),
        s.present.expand(B, -1),
        torch.zeros(B, T, spec.action_size),
        torch.zeros(B, T, 2),
        s.agent[:, None].expand(B, T, -1).clone(),
    )
    out = module.loss(batch)
    torch.testing.assert_close(out["reach"], torch.tensor(0.5 * float(g.mean())), atol=1e-4, rtol=1e-4)
    out["loss"].backward()
    assert model.reach_logits.grad is not None and model.reach_logits.grad[0] > 0  # the price pulls r in


@pytest.mark.parametrize("classes", [[0, 1, 1, 0, 2, 1], [1, 1, 1, 1, 1, 1]])
def test_grouped_linear_is_each_objects_own_class_maps(classes):
    """The batched per-class matmuls (and their gradients) equal one matmul per object with its class's maps."""
    from worldmodel.daft import GroupedLinear

    torch.manual_seed(0)
    lin = GroupedLinear(3, 4, 5, 7)
    cls = torch.tensor(classes)
    groups = [(c, rows) for c in range(3) if (rows := (cls == c).nonzero().squeeze(1)).numel()]
    x = torch.randn(len(classes), 4, 5, requires_grad=True)
    out = lin(x, groups)
    ref = torch.stack([torch.einsum("li,lio->lo", x[n], lin.weight[c]) + lin.bias[c] for n, c in enumerate(classes)])
    torch.testing.assert_close(out, ref)
    w = torch.randn_like(out)
    grads = torch.autograd.grad((out * w).sum(), (x, lin.weight, lin.bias))
    ref_grads = torch.autograd.grad((ref * w).sum(), (x, lin.weight, lin.bias))
    for g, r in zip(grads, ref_grads):
        torch.testing.assert_close(g, r)


def test_the_graph_metrics_score_the_true_graphs_exact_and_a_flipped_edge_as_one_error():
    """graph_scores on Push & Switch: logits set to the true class template graphs and interaction
    patterns read as nSHD 0 everywhere; one free edge flipped is one wrong edge, in its graph only."""
    from envs.push_switch import SPEC
    from worldmodel.graphs import true_patterns, true_template
    from worldmodel.metrics import graph_scores

    model = DAFTWorldModel(SPEC.with_max_objects(2), SMALL)
    model.set_stage("2.2")
    true_t, true_p = true_template(model.spec, model.L), true_patterns(model.spec, model.L)
    for name, g in model.template.groups().items():
        g.logits.data = torch.where(torch.from_numpy(true_t[name]), 5.0, -5.0)
    model.patterns.G.logits.data = torch.where(torch.from_numpy(true_p), 5.0, -5.0)
    exact = graph_scores(model)
    assert exact and all(wrong == 0 and edges > 0 for _, wrong, edges in exact.values()), exact
    g = model.template.G_ss
    c, i, j = (int(v) for v in torch.nonzero(g.free)[0])
    g.logits.data[c, i, j] *= -1
    flipped = graph_scores(model)
    name = f"template {model.spec.classes[c].name}"
    assert flipped[name][1] == 1 and flipped[name][0] == pytest.approx(1 / flipped[name][2])
    assert all(flipped[k][1] == 0 for k in flipped if k != name)


def test_the_latent_probe_scores_each_class_on_its_own():
    """latent_r2: a θ that tracks the truth for boxes only scores ~1 on boxes, ≤ 0 on switches."""
    from types import SimpleNamespace

    from envs.push_switch.task import SPEC
    from worldmodel.metrics import latent_r2

    gen = torch.Generator().manual_seed(0)
    B, M = 40, 2
    cls = torch.tensor([[0, 1]]).expand(B, M)
    true = torch.rand(B, M, 2, generator=gen) * torch.tensor([6.0, 0.6]) + torch.tensor([4.0, 0.4])
    theta = torch.where(cls[..., None] == 0, true, torch.rand(B, M, 2, generator=gen))
    model = SimpleNamespace(spec=SPEC, eval=lambda: None, infer_latents=lambda b: theta)
    batch = SimpleNamespace(present=torch.ones(B, M), cls=cls, extras={"latents": true})
    r2 = latent_r2(model, [batch])
    assert r2["mass, box"] == pytest.approx(1.0) and r2["friction, box"] == pytest.approx(1.0)
    assert r2["mass, switch"] < 0.3 and r2["friction, switch"] < 0.3
