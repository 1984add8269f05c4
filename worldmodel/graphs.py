"""Learnable binary graphs of the DAFT-MDP (Appendix C.1): class template graphs and interaction patterns.

Each group of edges is a tensor of logits. While training, edges are Gumbel-sigmoid samples with a
straight-through estimator (a hard 0/1 forward pass with the soft sample's gradient), so the
predictors learn to rely on an edge being fully on or off; when read, an edge is on where its
probability exceeds 0.5. The sparsity terms (A2, A7: worldmodel/losses.py) are the sums of edge
probabilities.

Two kinds of entries are not learned: an attribute always informs its own next value (the
predictors output s^{t+1} - s^t, so s_l^t → s_l^{t+1} is structural), and slots a class does not
have are always off.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import Tensor, nn

from envs.spec import EnvSpec


def gumbel_sigmoid(logits: Tensor, tau: float = 1.0, hard: bool = True) -> Tensor:
    """A relaxed Bernoulli sample per logit; ``hard``: 0/1 forward, soft gradient (straight-through)."""
    u = torch.rand_like(logits).clamp(1e-6, 1 - 1e-6)
    soft = torch.sigmoid((logits + torch.log(u) - torch.log1p(-u)) / tau)
    if not hard:
        return soft
    return (soft > 0.5).to(soft.dtype) + soft - soft.detach()


class EdgeGroup(nn.Module):
    """One group of binary edges: logits, a mask of edges fixed on, and a mask of edges that exist."""

    def __init__(
        self,
        shape: tuple[int, ...],
        exists: Tensor,
        fixed_on: Tensor | None = None,
        init: float = 2.0,
    ):
        super().__init__()
        self.logits = nn.Parameter(torch.full(shape, init))
        self.register_buffer("exists", exists.to(torch.bool).expand(shape).clone())
        on = torch.zeros(shape, dtype=torch.bool) if fixed_on is None else fixed_on.to(torch.bool).expand(shape)
        self.register_buffer("fixed_on", on.clone() & self.exists)

    @property
    def free(self) -> Tensor:
        """Entries that are learned (exist and are not structural)."""
        return self.exists & ~self.fixed_on

    def sample(self, tau: float = 1.0) -> Tensor:
        """Edges for one training step (straight-through samples) or, in eval mode / frozen, the read graph."""
        if self.training and self.logits.requires_grad:
            g = gumbel_sigmoid(self.logits, tau)
        else:
            g = (self.logits > 0).to(self.logits.dtype)
        return torch.where(self.fixed_on, torch.ones_like(g), g) * self.exists

    def probs(self) -> Tensor:
        return torch.where(self.fixed_on, torch.ones_like(self.logits), torch.sigmoid(self.logits)) * self.exists

    def read(self) -> np.ndarray:
        """The graph as a boolean array (probability > 0.5)."""
        return (self.probs() > 0.5).cpu().numpy()

    def force_on(self) -> None:
        """Make every existing edge structural (the unfactored ablations II and IV)."""
        self.fixed_on |= self.exists
        self.logits.requires_grad_(False)


class ClassTemplateGraphs(nn.Module):
    """Per class ``c`` and attribute slot ``l`` (rows are children, as in the spec):

    ``G_ss [C, L, L]``, ``G_as [C, L]``, ``G_θs [C, L, K]``, ``G_sr [C, L]``, ``G_ar [C]``.
    """

    def __init__(self, valid: Tensor, n_latents: int, init: float = 2.0):
        super().__init__()
        C, L = valid.shape
        pair = valid[:, :, None] & valid[:, None, :]
        self.G_ss = EdgeGroup((C, L, L), pair, torch.eye(L, dtype=torch.bool)[None], init)
        self.G_as = EdgeGroup((C, L), valid, init=init)
        self.G_θs = EdgeGroup((C, L, n_latents), valid[:, :, None].expand(C, L, n_latents), init=init)
        self.G_sr = EdgeGroup((C, L), valid, init=init)
        # r^t is read off s^{t+1} (WorldModel.reward), which already holds the action's effect: no
        # action → reward edge can exist, and the group reads back empty
        self.G_ar = EdgeGroup((C,), torch.zeros(C, dtype=torch.bool), init=init)

    def groups(self, latents: bool = True) -> dict[str, EdgeGroup]:
        g = {"G_ss": self.G_ss, "G_as": self.G_as, "G_sr": self.G_sr, "G_ar": self.G_ar}
        if latents:
            g["G_θs"] = self.G_θs
        return g


class InteractionPatterns(nn.Module):
    """``G [C_target, C_source, L_target, L_source]``: attribute s_j of a source-class object drives
    attribute s_l of a target-class object when they interact (G_{C_i → C_j.s_l}, C.1)."""

    def __init__(self, valid: Tensor, init: float = 2.0):
        super().__init__()
        C, L = valid.shape
        exists = valid[:, None, :, None] & valid[None, :, None, :]
        self.G = EdgeGroup((C, C, L, L), exists, init=init)


# ----------------------------------------------------------------------------- reading and scoring
def true_template(spec: EnvSpec, n_slots: int) -> dict[str, np.ndarray]:
    """The spec's true class template graphs in the learned layout (slots padded to ``n_slots``)."""
    C, K = spec.n_classes, len(spec.latent_names)
    out = {
        "G_ss": np.zeros((C, n_slots, n_slots), bool),
        "G_as": np.zeros((C, n_slots), bool),
        "G_θs": np.zeros((C, n_slots, K), bool),
        "G_sr": np.zeros((C, n_slots), bool),
        "G_ar": np.zeros(C, bool),
    }
    for c, oc in enumerate(spec.classes):
        n = len(oc.attributes)
        t = oc.template
        out["G_ss"][c, :n, :n] = t.G_ss
        out["G_as"][c, :n] = t.G_as
        cols = [spec.latent_names.index(k) for k in oc.latents]
        out["G_θs"][c, :n][:, cols] = t.G_θs
        out["G_sr"][c, :n] = t.G_sr
        out["G_ar"][c] = t.G_ar
    return out


def true_patterns(spec: EnvSpec, n_slots: int) -> np.ndarray:
    C = spec.n_classes
    G = np.zeros((C, C, n_slots, n_slots), bool)
    for ct, target in enumerate(spec.classes):
        for cs, source in enumerate(spec.classes):
            g = spec.interaction(source.name, target.name)
            G[ct, cs, : g.shape[0], : g.shape[1]] = g
    return G


def nshd(learned: np.ndarray, true: np.ndarray, free: np.ndarray) -> tuple[float, int, int]:
    """Normalised structural Hamming distance over the learned entries: (wrong / total, wrong, total)."""
    wrong = int(((learned != true) & free).sum())
    total = int(free.sum())
    return (wrong / total if total else 0.0), wrong, total


def heatmaps(
    learned: dict[str, np.ndarray],
    true: dict[str, np.ndarray],
    labels: dict[str, tuple[list, list]],
    path: Path,
    title: str,
) -> Path:
    """Learned beside true for each named graph (Fig. A5), one row per graph, saved as PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(learned)
    fig, axes = plt.subplots(len(names), 2, figsize=(7, 3.2 * len(names)), squeeze=False)
    for r, name in enumerate(names):
        rows, cols = labels[name]
        for c, (kind, m) in enumerate((("learned", learned[name]), ("true", true[name]))):
            ax = axes[r, c]
            ax.imshow(np.asarray(m, float), cmap="Blues", vmin=0, vmax=1)
            ax.set_title(f"{name} — {kind}", fontsize=9)
            ax.set_xticks(range(len(cols)), cols, rotation=60, fontsize=7)
            ax.set_yticks(range(len(rows)), rows, fontsize=7)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
