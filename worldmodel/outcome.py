"""A learned reward and termination: whether arriving in a state succeeds or fails the episode.

Sparse tasks (Spriteworld) pay 1 when the agent reaches the answer sprite, and end the episode
unsuccessfully when it touches another. Neither is a property of one object: success in the
comparison tasks depends on which sprite differs from the others, and both depend on where the
agent is. So imagination reads them off a set network that sees the agent and every object:

    h_i = enc([x_i, class one-hot, (agent − position_i) / step, x_i − mean_j x_j])
    h_i ← h_i + Σ_j σ(q_i·k_j) v_j,  h_i ← h_i + mlp(h_i)      (``layers`` blocks over present objects)
    success logit = logsumexp_i s(h_i),  failure logit = logsumexp_i f(h_i)

``step`` is the agent's RMS displacement per step, so "touching" is a few units wide in any arena.
The attention's weights are sigmoids, not a softmax, and their sum is kept: a softmax averages, so a
sprite among 3 that shares nothing reads like one among 7 that shares with two, and the odd one (a
count of others alike of 0) is what the comparisons ask. The logsumexp is a soft "some object decides
it", so the head takes any number of objects. Trained by binary cross-entropy on the datasets'
per-step ``successes`` and ``failures`` (the state the step arrived in), beside the world model, and
shared by every world model of a run, so a table compares dynamics models, not heads.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from envs.errors import CheckpointError, DatasetError
from envs.spec import EnvSpec
from worldmodel.base import Normalizer, SpecTensors, State, position_columns, sample_windows


class CountingAttention(nn.Module):
    """Attention that sums: ``Σ_j σ(q_i·k_j / √d) v_j`` over the other present objects, per head.

    A sigmoid weight says "j is like i" on its own, and the sum counts how many are, which a softmax's
    average cannot (it is the same for 1 of 3 and 2 of 6)."""

    def __init__(self, hidden: int, heads: int = 4):
        super().__init__()
        if hidden % heads:
            raise ValueError(f"hidden={hidden} must be divisible by heads={heads}")
        self.heads, self.scale = heads, (hidden // heads) ** -0.5
        self.qkv = nn.Linear(hidden, 3 * hidden)
        self.out = nn.Linear(hidden, hidden)

    def forward(self, h: Tensor, present: Tensor) -> Tensor:
        B, M, H = h.shape
        q, k, v = self.qkv(h).view(B, M, 3, self.heads, H // self.heads).permute(2, 0, 3, 1, 4)  # [B, h, M, d]
        w = torch.sigmoid(q @ k.transpose(-1, -2) * self.scale)  # [B, heads, M, M]
        others = present[:, None, None, :] & ~torch.eye(M, dtype=torch.bool, device=h.device)
        a = (w * others) @ v  # [B, heads, M, d]
        return self.out(a.transpose(1, 2).reshape(B, M, H))


class OutcomeModel(nn.Module):
    """P(success) and P(failure) of arriving in a state, from the agent and all objects."""

    def __init__(self, spec: EnvSpec, hidden: int = 128, heads: int = 4, layers: int = 2):
        super().__init__()
        self.spec, self.hidden, self.layers = spec, hidden, layers
        self.tensors = SpecTensors(spec)
        self.norm = Normalizer(spec)
        self.register_buffer("position_cols", position_columns(spec), persistent=False)
        C, D, P = spec.n_classes, spec.D, self.position_cols.shape[1]
        self.encoder = nn.Sequential(nn.Linear(2 * D + C + P, hidden), nn.SiLU(), nn.Linear(hidden, hidden), nn.SiLU())
        self.attention = nn.ModuleList(CountingAttention(hidden, heads) for _ in range(layers))
        self.mlp = nn.ModuleList(
            nn.Sequential(nn.LayerNorm(hidden), nn.Linear(hidden, hidden), nn.SiLU(), nn.Linear(hidden, hidden))
            for _ in range(layers)
        )
        self.norm_h = nn.ModuleList(nn.LayerNorm(hidden) for _ in range(layers))
        self.head = nn.Sequential(nn.Linear(hidden, hidden), nn.SiLU(), nn.Linear(hidden, 2))

    def probabilities(self, state: State) -> Tensor:
        """``[B, 2]``: P(success) and P(failure) of arriving in ``state``."""
        cls, present = state.cls.long(), state.present.bool()
        x = self.norm.states(state.attrs, cls) * present[..., None]
        cols = self.position_cols[cls]  # [B, M, P]
        pos = state.attrs.gather(-1, cols)
        step = self.norm.agent_delta_std[: cols.shape[-1]]
        rel = (state.agent[:, None, : cols.shape[-1]] - pos) / step
        n = present.sum(1, keepdim=True).clamp(min=1)[..., None]
        mean = x.sum(1, keepdim=True) / n
        onehot = F.one_hot(cls, self.spec.n_classes).to(x.dtype)
        h = self.encoder(torch.cat([x, onehot, rel, (x - mean) * present[..., None]], -1))
        for attention, mlp, norm in zip(self.attention, self.mlp, self.norm_h, strict=True):
            h = h + attention(norm(h), present)
            h = h + mlp(h)
        # absent rows count for nothing, unless none is present (an encoder that saw no sprite): then all alike
        padding = ~present & present.any(1, keepdim=True)
        out = self.head(h)  # [B, M, 2]: does object i decide this step (an event), and is it the answer
        event = torch.sigmoid(out[..., 0]).masked_fill(padding, 0.0)
        answer = out[..., 1].masked_fill(padding, float("-inf")).softmax(1)
        # first touch: any event on a non-answer fails; success needs one on the answer and no failure
        p_fail = 1 - torch.prod(1 - event * (1 - answer), 1)
        p_succ = (1 - p_fail) * (1 - torch.prod(1 - event * answer, 1))
        return torch.stack([p_succ, p_fail], -1)

    def logits(self, state: State) -> Tensor:
        """``[B, 2]``: the success and failure logits of arriving in ``state``."""
        return torch.logit(self.probabilities(state), eps=1e-6)

    @torch.no_grad()
    def __call__(self, state: State) -> tuple[Tensor, Tensor]:  # type: ignore[override]
        """(P(success) [B], P(failure) [B]) of arriving in ``state``."""
        p = self.probabilities(state)
        return p[:, 0], p[:, 1]


# ------------------------------------------------------------------------------ data
def transitions(paths: list[Path], spec: EnvSpec, episodes: str = "train", val_fraction: float = 0.1, seed: int = 0):
    """Every step of the files' ``episodes`` ("train", "val" or "all") as (state after the step, success,
    failure); the held-out split is the world model's (:func:`envs.datamodule.episode_split`)."""
    from envs.datamodule import episode_split

    attrs, agent, cls, present, succ, fail = [], [], [], [], [], []
    M = spec.max_objects
    for path in paths:
        with h5py.File(path, "r") as f:
            if "successes" not in f:
                raise DatasetError(
                    f"{path} has no per-step successes and failures (collected before they were stored); "
                    "collect it again to train a reward and termination head"
                )
            E = len(f["length"])
            rest, held = episode_split(path, E, val_fraction, seed)
            pick = {"train": rest, "val": held, "all": np.arange(E)}[episodes]
            length = f["length"][:]
            a, g, c, p = f["attrs"][:], f["agent"][:], f["cls"][:], f["present"][:]
            s, fl = f["successes"][:], f["failures"][:]
            for e in sorted(pick.tolist()):
                L = int(length[e])
                pad = M - a.shape[2]
                attrs.append(np.pad(a[e, 1 : L + 1], ((0, 0), (0, pad), (0, 0))))
                agent.append(g[e, 1 : L + 1])
                cls.append(np.repeat(np.pad(c[e], (0, pad))[None], L, 0))
                present.append(np.repeat(np.pad(p[e], (0, pad))[None], L, 0))
                succ.append(s[e, :L])
                fail.append(fl[e, :L])
    if not attrs and episodes == "val":  # too few episodes to hold any out: score the training ones
        return transitions(paths, spec, "train", val_fraction, seed)
    if not attrs:
        raise DatasetError(f"no {episodes} episodes in {[str(p) for p in paths]}")
    t = lambda xs, dt: torch.from_numpy(np.concatenate(xs)).to(dt)  # noqa: E731
    state = State(t(attrs, torch.float32), t(cls, torch.long), t(present, torch.bool), t(agent, torch.float32))
    labels = torch.stack([t(succ, torch.float32), t(fail, torch.float32)], -1)
    return state, labels


def _index(state: State, idx: Tensor) -> State:
    return State(state.attrs[idx], state.cls[idx], state.present[idx], state.agent[idx])


def scores(model: OutcomeModel, state: State, labels: Tensor, batch: int = 4096) -> dict[str, Any]:
    """Precision and recall of success and of failure steps at P > 0.5, and their base rates."""
    model.eval()
    preds = []
    with torch.no_grad():
        for k in range(0, labels.shape[0], batch):
            idx = torch.arange(k, min(k + batch, labels.shape[0]))
            preds.append(model.logits(_index(state, idx)) > 0)
    pred = torch.cat(preds)
    out: dict[str, Any] = {"steps": int(labels.shape[0])}
    for j, name in enumerate(("success", "failure")):
        y, p = labels[:, j].bool(), pred[:, j]
        tp = int((y & p).sum())
        out[name] = {
            "precision": tp / max(int(p.sum()), 1) if int(p.sum()) else None,
            "recall": tp / max(int(y.sum()), 1) if int(y.sum()) else None,
            "positives": int(y.sum()),
            "predicted": int(p.sum()),
        }
    return out


def train_outcome(
    paths: list[Path],
    spec: EnvSpec,
    steps: int,
    lr: float = 1e-3,
    batch_size: int = 256,
    hidden: int = 128,
    val_fraction: float = 0.1,
    seed: int = 0,
    layers: int = 2,
) -> tuple[OutcomeModel, dict[str, Any]]:
    """Fit the head on the training episodes of ``paths``; returns it and its held-out scores.

    Batches draw success steps, failure steps and the rest a third each, since the events are a few
    in a hundred steps (without it the head learned to say "nothing happens") and failures a few in a
    hundred of the events (with success and failure pooled, the comparisons' failure precision was
    0.35: a head that saw few wrong touches called most touches wrong)."""
    torch.manual_seed(seed)
    state, labels = transitions(paths, spec, "train", val_fraction, seed)
    model = OutcomeModel(spec, hidden, layers=layers)
    model.norm.fit(sample_windows(paths, spec, seed, val_fraction=val_fraction), model.tensors)
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    g = torch.Generator().manual_seed(seed)
    success = torch.nonzero(labels[:, 0] > 0).squeeze(-1)
    failure = torch.nonzero((labels[:, 1] > 0) & (labels[:, 0] == 0)).squeeze(-1)
    rest = torch.nonzero(~labels.any(-1)).squeeze(-1)
    pools = [p for p in (success, failure, rest) if len(p)]
    t0 = time.perf_counter()
    model.train()
    for _ in range(steps):
        sizes = [batch_size // len(pools)] * len(pools)
        sizes[-1] += batch_size - sum(sizes)
        idx = torch.cat([p[torch.randint(len(p), (n,), generator=g)] for p, n in zip(pools, sizes)])
        p = model.probabilities(_index(state, idx)).clamp(1e-6, 1 - 1e-6)
        loss = F.binary_cross_entropy(p, labels[idx])
        opt.zero_grad()
        loss.backward()
        opt.step()
    seconds = time.perf_counter() - t0
    val_state, val_labels = transitions(paths, spec, "val" if val_fraction > 0 else "all", val_fraction, seed)
    metrics = {"held_out": scores(model, val_state, val_labels), "train": scores(model, state, labels)}
    metrics.update({"seconds": seconds, "steps": steps, "event_share": float(labels.any(-1).float().mean())})
    return model.eval(), metrics


def save_outcome(model: OutcomeModel, path: Path, metrics: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    blob = {
        "spec": model.spec.to_json(),
        "hidden": model.hidden,
        "layers": model.layers,
        "state": model.state_dict(),
        "metrics": metrics,
    }
    torch.save(blob, tmp)
    tmp.replace(path)
    (path.parent / (path.stem + ".json")).write_text(json.dumps(metrics, indent=2))


def load_outcome(path: Path) -> OutcomeModel:
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"no reward and termination head at {path}; run `daft-rl model` (or `daft-rl run`) first")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=False)
        if "layers" not in blob:
            raise CheckpointError("written before the head's counting attention; run `daft-rl model` again")
        model = OutcomeModel(EnvSpec.from_json(blob["spec"]), blob["hidden"], layers=blob["layers"])
        model.load_state_dict(blob["state"])
    except Exception as e:
        raise CheckpointError(f"{path} is not a readable reward and termination head: {e}") from e
    return model.eval()
