"""The dNRI interaction-graph encoder: masking, KL, online prior, and recovery of springs that switch on and off."""

from __future__ import annotations

import time

import pytest
import torch
from torch import Tensor, nn

from worldmodel.interaction import DynamicInteractionGraph, InteractionOutput


def _inputs(B: int = 3, T: int = 6, M: int = 4, F: int = 5, seed: int = 0) -> tuple[Tensor, Tensor]:
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(B, T, M, F, generator=g)
    present = torch.ones(B, M, dtype=torch.bool)
    present[0, 2] = False
    present[1, 0] = False
    present[1, M - 1] = False
    return x, present


def _check_masked(grid: Tensor, present: Tensor) -> None:
    M = grid.shape[-1]
    assert (grid[..., torch.arange(M), torch.arange(M)] == 0).all()
    absent = ~present  # [B, M]
    assert (grid.permute(0, 2, 1, 3)[absent] == 0).all()  # as receiver
    assert (grid.permute(0, 3, 1, 2)[absent] == 0).all()  # as sender


def test_shapes_masking_and_kl():
    torch.manual_seed(0)
    x, present = _inputs()
    B, T, M, F = x.shape
    enc = DynamicInteractionGraph(F, hidden=16, prior_hidden=16)
    out = enc(x, present)
    assert isinstance(out, InteractionOutput)
    assert out.edges.shape == out.edge_prob.shape == (B, T, M, M)
    assert out.posterior_logits.shape == out.prior_logits.shape == (B, T, M, M, 2)
    assert out.kl.shape == out.kl_uniform.shape == ()
    for grid in (out.edges, out.edge_prob):
        _check_masked(grid, present)
        assert ((grid >= 0) & (grid <= 1)).all()
    assert out.kl >= 0 and out.kl_uniform >= 0
    # the edge rate is the mean posterior edge probability over valid pairs only
    valid = present[:, :, None] & present[:, None, :] & ~torch.eye(M, dtype=torch.bool)
    torch.testing.assert_close(out.edge_rate, out.edge_prob.permute(0, 2, 3, 1)[valid].mean())
    # KL ≥ 0 for any input, and 0 with a single step (A6 starts at t = 2)
    for seed in range(5):
        xs, ps = _inputs(B=2, T=4, M=3, F=F, seed=seed + 1)
        assert enc(xs * 10, ps).kl >= 0
    assert enc(x[:, :1], present).kl == 0
    assert enc(x[:, :, :1], present[:, :1]).edges.shape == (B, T, 1, 1)  # one object: no pairs, no crash
    # gradients reach the encoder through the samples and the KL
    (out.edges.sum() + out.kl).backward()
    assert all(p.grad is not None for p in enc.parameters())
    # straight-through samples are one-hot
    hard = enc(x, present, hard=True).edges
    assert torch.minimum(hard, 1 - hard).abs().max() < 1e-6
    _check_masked(hard, present)


def test_eval_is_deterministic_and_absent_objects_are_ignored():
    torch.manual_seed(0)
    x, present = _inputs()
    enc = DynamicInteractionGraph(x.shape[-1], hidden=16, prior_hidden=16).eval()
    with torch.no_grad():
        a, b = enc(x, present), enc(x, present)
        assert torch.equal(a.edges, b.edges) and torch.equal(a.edges, a.edge_prob)
        # an absent object's features change nothing
        x2 = x.clone()
        x2[0, :, 2] = 100.0
        c = enc(x2, present)
    assert torch.allclose(a.edge_prob, c.edge_prob) and torch.allclose(a.kl, c.kl)


def test_prior_continues_across_chunks():
    torch.manual_seed(0)
    x, present = _inputs(T=7)
    enc = DynamicInteractionGraph(x.shape[-1], hidden=16, prior_hidden=16)
    with torch.no_grad():
        whole, _ = enc.prior(x, present)
        p1, state = enc.prior(x[:, :3], present)
        p2, state = enc.prior(x[:, 3:5], present, state)
        p3, _ = enc.prior(x[:, 5:], present, state)
        out = enc(x, present)
    assert whole.shape == x.shape[:2] + (x.shape[2], x.shape[2])
    assert torch.allclose(torch.cat([p1, p2, p3], 1), whole, atol=1e-6)
    _check_masked(whole, present)
    # the prior of forward() is the same forward LSTM
    assert torch.allclose(1 - out.prior_logits.softmax(-1)[..., 0], whole, atol=1e-6)


# ---------------------------------------------------------------------- recovery on switching springs
def _springs(n: int, T: int, M: int, seed: int, k: float = 1.0, dt: float = 0.1, p_flip: float = 0.05):
    """Particles in 2-D joined by zero-length springs; each pair's spring is on w.p. 1/2, flipping w.p. p_flip/step."""
    g = torch.Generator().manual_seed(seed)
    iu = torch.triu_indices(M, M, 1)
    on = torch.rand(n, iu.shape[1], generator=g) < 0.5  # [n, P]
    pos = torch.rand(n, M, 2, generator=g) * 2 - 1  # [n, M, 2]
    vel = torch.randn(n, M, 2, generator=g) * 0.3
    states, adjs = [], []
    for _ in range(T):
        adj = torch.zeros(n, M, M)
        adj[:, iu[0], iu[1]] = on.float()
        adj = adj + adj.transpose(1, 2)  # [n, M, M]
        states.append(torch.cat([pos, vel], -1))
        adjs.append(adj)
        acc = k * (adj[..., None] * (pos[:, None] - pos[:, :, None])).sum(2)  # [n, M, 2]: Σ_j A_ij (x_j - x_i)
        vel = vel + dt * acc
        pos = pos + dt * vel
        on = on ^ (torch.rand(on.shape, generator=g) < p_flip)
    return torch.stack(states, 1), torch.stack(adjs, 1)  # [n, T, M, 4], [n, T, M, M]


class _Decoder(nn.Module):
    """Next-velocity change of i from its own state and Σ_j edges[i, j] · f(x_i, x_j - x_i), as A5's sum over j."""

    def __init__(self, F: int, H: int = 64):
        super().__init__()
        self.msg = nn.Sequential(nn.Linear(2 * F, H), nn.ReLU(), nn.Linear(H, H), nn.ReLU())
        self.out = nn.Sequential(nn.Linear(F + H, H), nn.ReLU(), nn.Linear(H, 2))

    def forward(self, x: Tensor, edges: Tensor) -> Tensor:
        xi = x[..., :, None, :].expand(*x.shape[:-1], x.shape[-2], x.shape[-1])  # [B, T, M, M, F]
        xj = x[..., None, :, :].expand_as(xi)
        m = (edges[..., None] * self.msg(torch.cat([xi, xj - xi], -1))).sum(-2)  # [B, T, M, H]
        return self.out(torch.cat([x, m], -1))  # [B, T, M, 2]


@pytest.fixture
def one_thread():
    """Tiny ops run faster on one thread, and two threads beside another busy process can stall badly."""
    n = torch.get_num_threads()
    yield
    torch.set_num_threads(n)


@pytest.mark.slow
def test_recovers_switching_springs(one_thread):
    torch.manual_seed(0)
    M, T, steps, B = 3, 10, 1200, 32
    X, A = _springs(2200, T, M, seed=0)
    train, test = slice(0, 2000), slice(2000, None)
    mean, std = X[train].reshape(-1, 4).mean(0), X[train].reshape(-1, 4).std(0)
    x = (X - mean) / std
    dv = X[:, 1:, :, 2:] - X[:, :-1, :, 2:]  # [n, T-1, M, 2]
    target = dv / dv[train].std()

    enc = DynamicInteractionGraph(4, hidden=32, prior_hidden=32)
    dec = _Decoder(4)
    opt = torch.optim.Adam([*enc.parameters(), *dec.parameters()], lr=5e-3)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps)
    present = torch.ones(B, M, dtype=torch.bool)
    start = time.time()
    for it in range(steps):
        idx = torch.randint(0, 2000, (B,))
        out = enc(x[idx], present)
        pred = dec(x[idx, :-1], out.edges[:, :-1])  # edges at t predict s^{t+1}
        loss = ((pred - target[idx]) ** 2).sum(-1).mean() + 0.1 * out.kl
        # warm-up: a uniform edge prior, annealed away, keeps the posterior off "all edges on" (see kl_uniform)
        loss = loss + max(0.0, 1 - it / (0.6 * steps)) * out.kl_uniform
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
    elapsed = time.time() - start

    enc.eval()
    with torch.no_grad():
        prob = enc(x[test], torch.ones(X[test].shape[0], M, dtype=torch.bool)).edge_prob
    off = ~torch.eye(M, dtype=torch.bool)
    p, truth = prob[:, :-1][..., off], A[test, :-1][..., off] > 0.5  # the last step's edges predict nothing
    acc = ((p > 0.5) == truth).float().mean().item()
    base = max(truth.float().mean().item(), 1 - truth.float().mean().item())
    print(f"recovery accuracy {acc:.3f}, majority base rate {base:.3f}, {steps} steps in {elapsed:.1f} s")
    assert base <= 0.65
    assert acc >= 0.8


def test_daft_finds_known_springs_from_trajectories_alone():
    """Known answer: balls joined by springs at random (experiments/interactions.py). DAFT trained end
    to end for 300 steps ranks the true springs above the other pairs in its posterior edges on
    held-out episodes (AUC ≥ 0.8; 0.5 is chance; 1,800 steps reach 0.995). Springs pull along
    p_j − p_i, which pair messages express, and the history dropout keeps them from being read off
    each ball's own past (without it the edges are priced off: AUC ~0.5)."""
    from experiments.interactions import simulate, train

    _, r = train(simulate(400, 40, 3, 0), simulate(100, 40, 3, 1), "pair", steps=300)
    assert r.auc >= 0.8, r
