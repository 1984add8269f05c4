"""Attend-Infer-Repeat (Eslami et al. 2016) as a LightningModule, with a supervised class head and object tracks.

    for t = 1 … N:  r = x − canvas_{t−1}                                      (DAIR's difference input)
                    h_t = LSTM([CNN(x, r), z_{t−1}], h_{t−1})
                    z_where_t = (scale, x, y) ~ N(μ(h_t) + peak of the attention map over r, σ(h_t))
                    glimpse_t = STN([x, r], z_where_t) → z_pres_t ~ Bern(q(h_t, glimpse_t)) · z_pres_{t−1}
                                                        z_what_t ~ N(·|glimpse_t)
                    (rgb_t, α_t) = decoder(z_what_t), written back with the inverse transform:
                    canvas_t = canvas_{t−1} · (1 − z_pres_t α_t) + z_pres_t α_t rgb_t

The generative model and the ELBO are AIR's: a Gaussian likelihood of the frame under the canvas
(black background) minus the KL of every step's latents to their priors. The inference network
departs from AIR's in two places, both for small objects on a small budget: the position's mean
comes from where an attention map over the unexplained intensity peaks (:meth:`AIR.attend`; an
MLP read-out of the LSTM had not learnt to find 3-pixel sprites after thousands of steps, its
glimpses huddled in the middle of the frame), and z_pres is inferred after z_where, from the
glimpse too (is something left to explain there?).

**z_pres: relaxed, not REINFORCE.** AIR's discrete z_pres needs a score-function gradient with
NVIL's learned baseline; its variance is what makes AIR need ~10⁵–10⁶ steps. On this project's CPU
budget (a few ×10⁴ steps) a Concrete / Gumbel-sigmoid relaxation (Maddison et al. 2017; Jang et al.
2017) gives a pathwise gradient instead, so no baseline (and no baseline learning rate) is needed.
It is used *straight-through*: the forward pass takes the hard 0/1 sample, the backward pass the
relaxed sample's gradient, so training draws exactly the discrete scenes that evaluation counts
(a plainly relaxed z_pres lets the decoder draw "half objects" that a count at test time rounds).
The KL of z_pres is the analytic Bernoulli one, against a geometric prior on the count
(success probability ``pres_prior`` per step, annealed down from ``pres_prior_start``).

The known pitfalls, and what this module does about them:

* a large z_pres prior lets a step be spent on nothing: the prior's success probability ends small;
* a randomly initialised decoder paints grey over the black canvas, so every step taken at first
  worsens the likelihood and z_pres collapses to 0 before the decoder learns anything: the decoder's
  α bias starts negative (glimpses start transparent), and the prior starts at ``pres_prior_start``;
* a step switched off saves the KL of its z_what and z_where, a strong push to take no step before
  the decoder can draw: with ``absent_kl`` (the default) those latents are drawn for every step and
  their KL counted whether the step is taken or not (a step not taken draws them from the prior,
  unused), so switching a step off saves only its z_pres KL;
* objects of one known size: the glimpse's scale is squashed into ``(scale_min, scale_max)`` and
  its prior centred on ``scale_prior`` (glimpse side / image side), which keeps one glimpse from
  swallowing two neighbours.

Inputs carry a colour-blind channel (the max over RGB) next to RGB, so where an object is does not
hinge on a colour seen in training (Spriteworld's test split is blue, unseen).

The class head (C.1.2) is an MLP on the detached (z_what, z_pres) of each step, trained with
cross-entropy on labels got by Hungarian matching of the steps' visible masks to the ground-truth
instance masks, as for Slot Attention. Labels: 0 background/empty, 1… the spec's classes, last the agent.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
import torch
from einops import rearrange
from scipy.optimize import linear_sum_assignment
from torch import nn
from torch.nn import functional as F

from perception import checkpoint
from perception.data import resize_frames
from perception.metrics import hard_masks, match_slots
from perception.schedule import adam_warmup_decay

KIND = "air"


def coord_channels(size: int) -> torch.Tensor:
    """``[2, size, size]``: each pixel centre's (x, y) in ``F.grid_sample``'s [−1, 1] (``align_corners=False``)."""
    r = torch.linspace(-1.0 + 1.0 / size, 1.0 - 1.0 / size, size)
    y, x = torch.meshgrid(r, r, indexing="ij")
    return torch.stack([x, y])


def with_intensity(x: torch.Tensor) -> torch.Tensor:
    """``[B, 3, H, W]`` → ``[B, 4, H, W]``: RGB and its max over channels (a colour-blind view)."""
    return torch.cat([x, x.amax(1, keepdim=True)], 1)


def where_to_theta(z_where: torch.Tensor, inverse: bool = False) -> torch.Tensor:
    """``[B, 3]`` (scale, x, y) → ``[B, 2, 3]`` affine of ``F.affine_grid``.

    Read (image → glimpse): x_image = s · x_glimpse + x; write (glimpse → image) is its inverse.
    """
    s, tx, ty = z_where.unbind(-1)
    zero = torch.zeros_like(s)
    if inverse:
        s_inv = 1.0 / s
        rows = [s_inv, zero, -tx * s_inv, zero, s_inv, -ty * s_inv]
    else:
        rows = [s, zero, tx, zero, s, ty]
    return torch.stack(rows, -1).view(-1, 2, 3)


def read_glimpse(image: torch.Tensor, z_where: torch.Tensor, size: int) -> torch.Tensor:
    """Spatial transformer read: the ``size × size`` window of ``image [B, C, H, W]`` at ``z_where``."""
    grid = F.affine_grid(where_to_theta(z_where), [image.shape[0], image.shape[1], size, size], align_corners=False)
    return F.grid_sample(image, grid, align_corners=False)


def write_glimpse(glimpse: torch.Tensor, z_where: torch.Tensor, size: int) -> torch.Tensor:
    """Spatial transformer write: ``glimpse [B, C, g, g]`` placed at ``z_where`` on a ``size × size`` canvas."""
    theta = where_to_theta(z_where, inverse=True)
    grid = F.affine_grid(theta, [glimpse.shape[0], glimpse.shape[1], size, size], align_corners=False)
    return F.grid_sample(glimpse, grid, align_corners=False)


def bernoulli_kl(q: torch.Tensor, p: float | torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
    """KL(Bern(q) ‖ Bern(p)), elementwise."""
    q = q.clamp(eps, 1 - eps)
    p = torch.as_tensor(p, dtype=q.dtype, device=q.device).clamp(eps, 1 - eps)
    return q * (q.log() - p.log()) + (1 - q) * ((1 - q).log() - (1 - p).log())


def gaussian_kl(mu: torch.Tensor, std: torch.Tensor, mu0: torch.Tensor, std0: torch.Tensor) -> torch.Tensor:
    """KL(N(μ, σ) ‖ N(μ0, σ0)), summed over the last axis."""
    return (std0.log() - std.log() + (std**2 + (mu - mu0) ** 2) / (2 * std0**2) - 0.5).sum(-1)


class ImageEncoder(nn.Module):
    """Stride-2 CoordConv CNN on (x, x − canvas) down to 8×8, then a linear layer: the LSTM's view of the frame."""

    def __init__(self, size: int, channels: int, out: int):
        super().__init__()
        downs = math.log2(size / 8)
        if size < 8 or downs != int(downs):
            raise ValueError(f"AIR's resolution must be 8 × a power of 2, got {size}")
        self.register_buffer("coords", coord_channels(size), persistent=False)
        mods: list[nn.Module] = []
        c_in = 8 + 2
        for _ in range(max(1, int(downs))):
            stride = 2 if downs >= 1 else 1
            mods += [nn.Conv2d(c_in, channels, 3, stride, 1), nn.ReLU()]
            c_in = channels
        side = size // 2 ** int(downs) if downs >= 1 else size
        self.net = nn.Sequential(*mods, nn.Flatten(), nn.Linear(channels * side * side, out), nn.ReLU())

    def forward(self, x: torch.Tensor, residual: torch.Tensor) -> torch.Tensor:
        coords = self.coords.expand(x.shape[0], -1, -1, -1)
        return self.net(torch.cat([with_intensity(x), with_intensity(residual), coords], 1))


class AIR(L.LightningModule):
    """AIR + class head; batches are dicts with ``frames`` uint8 ``[B, H, W, 3]`` (+ masks for the head).

    Optimiser: Adam, linear warm-up over ``warmup_steps``, then ``lr · decay_rate^(step / decay_steps)``.
    """

    def __init__(
        self,
        resolution: int = 64,
        max_objects: int = 9,
        z_what: int = 32,
        glimpse: int = 16,
        lstm_hidden: int = 256,
        encoder_channels: int = 32,
        mlp_hidden: int = 256,
        pres_prior: float = 0.01,
        pres_prior_start: float = 0.5,
        prior_anneal_steps: int = 5000,
        scale_prior: float = 0.2,
        scale_prior_std: float = 0.5,
        scale_min: float = 0.0,
        scale_max: float = 1.0,
        shift_prior_std: float = 1.0,
        likelihood_std: float = 0.3,
        temperature: float = 0.5,
        absent_kl: bool = True,
        alpha_bias: float = -3.0,
        track_gate: float = 0.5,
        class_names: list[str] | None = None,
        lr: float = 1e-4,
        warmup_steps: int = 1000,
        decay_rate: float = 0.5,
        decay_steps: int = 100_000,
        class_weight: float = 1.0,
        image_every: int = 500,
    ):
        super().__init__()
        self.save_hyperparameters()
        self.resolution, self.max_objects, self.z_what_dim, self.glimpse = resolution, max_objects, z_what, glimpse
        self.class_names = list(class_names or ["background", "object"])
        self.encoder = ImageEncoder(resolution, encoder_channels, mlp_hidden)
        self.lstm = nn.LSTMCell(mlp_hidden + z_what + 3 + 1, lstm_hidden)
        self.attention = nn.Sequential(nn.Conv2d(8 + 2, 8, 3, padding=1), nn.ReLU(), nn.Conv2d(8, 1, 3, padding=1))
        self.attention_gain = nn.Parameter(torch.tensor(10.0))
        self.register_buffer("coords", coord_channels(resolution), persistent=False)
        self.where_head = nn.Linear(lstm_hidden, 6)
        g_in = 4 * glimpse * glimpse
        self.pres_head = nn.Linear(lstm_hidden + mlp_hidden, 1)
        self.glimpse_encoder = nn.Sequential(  # reads the frame and the residual
            nn.Linear(2 * g_in, mlp_hidden), nn.ReLU(), nn.Linear(mlp_hidden, mlp_hidden), nn.ReLU()
        )
        self.what_head = nn.Linear(mlp_hidden, 2 * z_what)
        self.decoder = nn.Sequential(  # z_what → RGB + α per glimpse pixel
            nn.Linear(z_what, mlp_hidden),
            nn.ReLU(),
            nn.Linear(mlp_hidden, mlp_hidden),
            nn.ReLU(),
            nn.Linear(mlp_hidden, 4 * glimpse * glimpse),
        )
        self.class_head = nn.Sequential(
            nn.Linear(z_what + 1, mlp_hidden // 2), nn.ReLU(), nn.Linear(mlp_hidden // 2, len(self.class_names))
        )
        if not scale_min < scale_prior < scale_max:
            raise ValueError(
                f"scale_prior {scale_prior} must lie in (scale_min, scale_max) = ({scale_min}, {scale_max})"
            )
        u = (scale_prior - scale_min) / (scale_max - scale_min)
        scale_logit = math.log(u / (1 - u))
        self.register_buffer("where_prior_mu", torch.tensor([scale_logit, 0.0, 0.0]), persistent=False)
        self.register_buffer(
            "where_prior_std", torch.tensor([scale_prior_std, shift_prior_std, shift_prior_std]), persistent=False
        )
        with torch.no_grad():
            # glimpses start at the prior's scale near the centre, the step taken, the decoder transparent
            self.where_head.weight.mul_(0.1)
            self.where_head.bias.copy_(torch.tensor([scale_logit, 0.0, 0.0, -1.0, -3.0, -3.0]))
            self.pres_head.bias.fill_(2.0)
            self.attention[-1].weight.mul_(0.01)  # the attention map starts as the unexplained intensity
            last = self.decoder[-1]
            last.bias.view(-1, glimpse, glimpse)[-1].fill_(alpha_bias)

    # ------------------------------------------------------------------ model
    @staticmethod
    def to_input(frames: torch.Tensor) -> torch.Tensor:
        """uint8 ``[B, H, W, 3]`` → float ``[B, 3, H, W]`` in [0, 1] (the black background is 0)."""
        return rearrange(frames, "b h w c -> b c h w").float().div(255.0)

    def pres_prior_now(self) -> float:
        """The z_pres prior's success probability at this training step (log-linear anneal)."""
        h = self.hparams
        if h.prior_anneal_steps <= 0:
            return h.pres_prior
        f = min(1.0, self.global_step / h.prior_anneal_steps)
        return math.exp((1 - f) * math.log(h.pres_prior_start) + f * math.log(h.pres_prior))

    def attend(self, x4: torch.Tensor, r4: torch.Tensor, window: int = 2) -> torch.Tensor:
        """``[B, 2]``: where the attention map over the frame peaks, as (x, y) in [−1, 1].

        The map is ``gain · max(residual, 0)`` (unexplained intensity, colour-blind) plus a learned
        CoordConv map; its argmax picks a pixel, and the soft-argmax over the ``(2·window + 1)²``
        pixels around it gives a sub-pixel position with a gradient. Unlike a global soft-argmax it
        does not average over several objects; unlike an MLP read-out it finds small objects from
        the first step on, where the likelihood alone gives z_where no gradient.
        """
        B, R = x4.shape[0], self.resolution
        inp = torch.cat([x4, r4, self.coords.expand(B, -1, -1, -1)], 1)
        heat = (self.attention_gain * r4[:, 3].clamp_min(0) + self.attention(inp)[:, 0]).flatten(1)  # [B, R·R]
        peak = heat.detach().argmax(1)
        d = torch.arange(-window, window + 1, device=x4.device)
        py = (peak // R)[:, None, None] + d[None, :, None]
        px = (peak % R)[:, None, None] + d[None, None, :]
        inside = ((py >= 0) & (py < R) & (px >= 0) & (px < R)).flatten(1)
        idx = (py.clamp(0, R - 1) * R + px.clamp(0, R - 1)).flatten(1)  # [B, (2w+1)²]
        w = heat.gather(1, idx).masked_fill(~inside, float("-inf")).softmax(-1)
        xy = self.coords.flatten(1).t()[idx]  # [B, (2w+1)², 2]
        return (w.unsqueeze(-1) * xy).sum(1)

    def forward(self, frames: torch.Tensor, generator: torch.Generator | None = None) -> dict[str, torch.Tensor]:
        """Infer and render uint8 ``frames [B, H, W, 3]``; sampled in training, the posterior modes in eval.

        Returns (N = ``max_objects``): ``target``/``recon`` ``[B, 3, H, W]`` in [0, 1]; ``masks [B, N, H, W]``
        (each step's *visible* write-back α · z_pres; with ``background = 1 − Σ masks`` they sum to 1);
        ``rgb [B, N, 3, H, W]``; ``z_pres [B, N]``, ``pres_prob [B, N]``, ``z_where [B, N, 3]`` (scale, x, y
        in the image's [−1, 1] coordinates of ``F.grid_sample``), ``z_what [B, N, Z]``; ``class_logits [B, N, C]``; the
        per-image ``nll``, ``kl_pres``, ``kl_where``, ``kl_what`` ``[B]``.
        """
        R, G = self.resolution, self.glimpse
        if frames.shape[1] != R or frames.shape[2] != R:
            raise ValueError(f"frames are {tuple(frames.shape[1:3])}, this encoder takes {R}×{R}")
        sample = self.training
        x = self.to_input(frames)
        B = x.shape[0]
        x4 = with_intensity(x)
        canvas = torch.zeros_like(x)
        h = c = x.new_zeros(B, self.hparams.lstm_hidden)
        z_what = x.new_zeros(B, self.z_what_dim)
        z_where_raw = x.new_zeros(B, 3)
        z_pres = x.new_ones(B, 1)
        prior = self.pres_prior_now() if self.training else self.hparams.pres_prior
        out: dict[str, list[torch.Tensor]] = {k: [] for k in ("pres", "prob", "where", "what", "alpha", "rgb")}
        kl_pres = kl_where = kl_what = x.new_zeros(B)

        def noise(shape: torch.Size | tuple[int, ...]) -> torch.Tensor:
            return torch.randn(shape, generator=generator, device=x.device)

        for _ in range(self.max_objects):
            residual = x - canvas.detach()  # the inference network's input: no gradient into earlier steps' drawing
            r4 = with_intensity(residual)
            feats = self.encoder(x, residual)
            h, c = self.lstm(torch.cat([feats, z_what, z_where_raw, z_pres], -1), (h, c))
            # z_where: (scale, x, y); the position's mean is where the attention map peaks, refined from h
            mu_w, sd_w = self.where_head(h).chunk(2, -1)
            sd_w = F.softplus(sd_w) + 1e-4
            mu_w = torch.cat([mu_w[:, :1], mu_w[:, 1:] + self.attend(x4, r4)], -1)
            z_where_raw = mu_w + sd_w * noise(mu_w.shape) if sample else mu_w
            span = self.hparams.scale_max - self.hparams.scale_min
            scale = self.hparams.scale_min + span * torch.sigmoid(z_where_raw[:, :1])
            where = torch.cat([scale, z_where_raw[:, 1:]], -1)
            # the glimpse of frame and residual: z_what, and whether there is an object left to take
            patch = read_glimpse(torch.cat([x4, r4], 1), where, G)  # [B, 8, G, G]
            g = self.glimpse_encoder(patch.flatten(1))
            # z_pres: hard forward, relaxed (Concrete) backward; a step is taken only if every one before was
            logit = self.pres_head(torch.cat([h, g], -1))
            q = torch.sigmoid(logit)
            if sample:
                u = torch.rand(logit.shape, generator=generator, device=x.device).clamp(1e-6, 1 - 1e-6)
                soft = torch.sigmoid((logit + u.log() - (1 - u).log()) / self.hparams.temperature)
                step = (soft > 0.5).float() + soft - soft.detach()
            else:
                step = (q > 0.5).float()
            kl_pres = kl_pres + z_pres[:, 0] * bernoulli_kl(q[:, 0], prior)
            z_pres = z_pres * step
            taken = z_pres[:, 0] if not self.hparams.absent_kl else 1.0
            kl_where = kl_where + taken * gaussian_kl(mu_w, sd_w, self.where_prior_mu, self.where_prior_std)
            mu_z, sd_z = self.what_head(g).chunk(2, -1)
            sd_z = F.softplus(sd_z) + 1e-4
            z_what = mu_z + sd_z * noise(mu_z.shape) if sample else mu_z
            dec = torch.sigmoid(self.decoder(z_what).view(B, 4, G, G))
            kl_what = kl_what + taken * gaussian_kl(mu_z, sd_z, torch.zeros_like(mu_z), torch.ones_like(sd_z))
            # write back onto the canvas
            written = write_glimpse(dec, where, R)
            rgb, alpha = written[:, :3], written[:, 3:] * z_pres[:, :, None, None]
            canvas = canvas * (1 - alpha) + rgb * alpha
            for k, v in (("pres", z_pres[:, 0]), ("prob", q[:, 0]), ("where", where), ("what", z_what)):
                out[k].append(v)
            out["alpha"].append(alpha[:, 0])
            out["rgb"].append(rgb)
        alphas = torch.stack(out["alpha"], 1)  # [B, N, H, W]
        # visible mask of step k: its α times what the later steps leave uncovered
        cover = torch.cumprod(torch.flip(1 - alphas, [1]), 1)
        behind = torch.flip(torch.cat([torch.ones_like(cover[:, :1]), cover[:, :-1]], 1), [1])
        masks = alphas * behind
        nll = 0.5 * ((x - canvas) / self.hparams.likelihood_std).pow(2).sum((1, 2, 3))
        z_pres_all, z_what_all = torch.stack(out["pres"], 1), torch.stack(out["what"], 1)
        head_in = torch.cat([z_what_all, z_pres_all.unsqueeze(-1)], -1).detach()
        return {
            "target": x,
            "recon": canvas,
            "masks": masks,
            "rgb": torch.stack(out["rgb"], 1),
            "z_pres": z_pres_all,
            "pres_prob": torch.stack(out["prob"], 1),
            "z_where": torch.stack(out["where"], 1),
            "z_what": z_what_all,
            "class_logits": self.class_head(head_in),
            "nll": nll,
            "kl_pres": kl_pres,
            "kl_where": kl_where,
            "kl_what": kl_what,
        }

    # -------------------------------------------------------------- training
    def object_labels(self, masks: torch.Tensor, gt: torch.Tensor, obj_cls: torch.Tensor) -> torch.Tensor:
        """Class-head targets ``[B, N]``: the class of the object each step is Hungarian-matched to, else 0."""
        soft, gt_np, cls_np = with_background(masks.detach()).cpu().numpy(), gt.cpu().numpy(), obj_cls.cpu().numpy()
        labels = np.zeros(masks.shape[:2], np.int64)
        agent = len(self.class_names) - 1
        for b in range(len(soft)):
            for obj, k in match_slots(hard_masks(soft[b])[1:], gt_np[b]).items():
                labels[b, k] = agent if obj < 0 else cls_np[b, obj]
        return torch.from_numpy(labels).to(masks.device)

    def training_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> torch.Tensor:
        out = self(batch["frames"])
        kl = out["kl_pres"] + out["kl_where"] + out["kl_what"]
        neg_elbo = (out["nll"] + kl).mean()
        pixels = self.resolution**2
        loss = neg_elbo / pixels  # per pixel, so the learning rate does not depend on the resolution
        if "masks" in batch and self.hparams.class_weight > 0:
            labels = self.object_labels(out["masks"], batch["masks"], batch["obj_cls"])
            ce = F.cross_entropy(out["class_logits"].flatten(0, 1), labels.flatten())
            loss = loss + self.hparams.class_weight * ce
            self.log("train/class_ce", ce, prog_bar=True)
        if not torch.isfinite(loss):
            raise FloatingPointError(f"non-finite loss at step {self.global_step}")
        self.log("train/neg_elbo", neg_elbo, prog_bar=True)
        self.log("train/mse", F.mse_loss(out["recon"], out["target"]))
        self.log("train/count", out["z_pres"].sum(1).mean(), prog_bar=True)
        self.log("train/kl_pres", out["kl_pres"].mean())
        self.log("train/kl_what", out["kl_what"].mean())
        self.log("train/kl_where", out["kl_where"].mean())
        self._log_images(out)
        return loss

    def _log_images(self, out: dict[str, torch.Tensor]) -> None:
        """Reconstructions and per-step masks to TensorBoard now and then (only where the logger can take images)."""
        every = self.hparams.image_every
        exp = getattr(self.logger, "experiment", None)
        if not every or self.global_step % every or not hasattr(exp, "add_images") or self.global_rank != 0:
            return
        with torch.no_grad():
            exp.add_images(
                "reconstruction", torch.cat([out["target"][:4], out["recon"][:4]]).clamp(0, 1), self.global_step
            )
            exp.add_images("masks", out["masks"][0].unsqueeze(1), self.global_step)

    def configure_optimizers(self) -> dict[str, Any]:
        h = self.hparams
        return adam_warmup_decay(self.parameters(), h.lr, h.warmup_steps, h.decay_rate, h.decay_steps)

    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        checkpoint["daft_encoder"] = KIND  # so a resume can refuse another encoder's checkpoint


def with_background(masks: torch.Tensor) -> torch.Tensor:
    """``[B, N, H, W]`` visible masks → ``[B, 1 + N, H, W]`` with the background (what no step covers) first."""
    return torch.cat([(1 - masks.sum(1, keepdim=True)).clamp_min(0), masks], 1)


# ------------------------------------------------------------------ tracks
def match_tracks(
    prev: np.ndarray, alive: np.ndarray, where: np.ndarray, pres: np.ndarray, gate: float = 0.5
) -> np.ndarray:
    """Hungarian assignment of this frame's steps to tracks: ``perm[k]`` is the step that continues track k.

    Cost: the distance of the track's last (x, y) to the step's (both present); ``gate`` for a live
    track without a present step or a present step starting a new track; 0 for empty to empty.
    """
    live, on = alive[:, None], pres[None, :]
    dist = np.linalg.norm(prev[:, None, :] - where[None, :, :], axis=-1)
    cost = np.where(live & on, np.minimum(dist, 2 * gate), np.where(live | on, gate, 0.0))
    rows, cols = linear_sum_assignment(cost)
    perm = np.empty(len(prev), np.int64)
    perm[rows] = cols
    return perm


@torch.no_grad()
def encode_episode(module: AIR, frames: np.ndarray, track: bool = True, chunk: int = 64) -> dict[str, np.ndarray]:
    """Run AIR (posterior modes) over ``frames [T, H, W, 3]`` uint8; with ``track`` index k is one object throughout.

    Steps are re-ordered per frame by :func:`match_tracks` on z_where (AIR's steps take objects in
    an order of their own each frame). Returns z_pres ``[T, N]``, z_where ``[T, N, 3]`` (scale, x, y),
    z_what ``[T, N, Z]``, masks ``[T, N, H, W]``, rgb ``[T, N, H, W, 3]`` and recon ``[T, H, W, 3]`` in
    [0, 1], class logits ``[T, N, C]``, and ``order [T, N]`` (the step behind each track).
    """
    module.eval()
    frames, _ = resize_frames(np.asarray(frames), None, module.resolution)
    x = torch.from_numpy(frames).to(module.device)
    outs = [module(x[s : s + chunk]) for s in range(0, len(x), chunk)]
    keys = ("z_pres", "z_where", "z_what", "masks", "rgb", "recon", "class_logits")
    enc = {k: torch.cat([o[k] for o in outs]).cpu().numpy() for k in keys}
    enc["recon"] = enc["recon"].transpose(0, 2, 3, 1).clip(0, 1)
    enc["rgb"] = enc["rgb"].transpose(0, 1, 3, 4, 2).clip(0, 1)
    T, N = enc["z_pres"].shape
    order = np.tile(np.arange(N), (T, 1))
    if track:
        pos, alive = np.zeros((N, 2)), np.zeros(N, bool)
        for t in range(T):
            pres = enc["z_pres"][t] > 0.5
            order[t] = match_tracks(pos, alive, enc["z_where"][t, :, 1:], pres, module.hparams.track_gate)
            on = pres[order[t]]
            pos[on] = enc["z_where"][t, order[t], 1:][on]
            alive |= on
        for k in keys:
            if k != "recon":
                enc[k] = np.take_along_axis(enc[k], order.reshape(T, N, *[1] * (enc[k].ndim - 2)), 1)
    enc["order"] = order
    return enc


def features(enc: dict[str, np.ndarray]) -> tuple[np.ndarray, dict[str, slice]]:
    """``[T, N, 3 + Z]`` per-object vectors: position (x, y in [0, 1], z_where), scale, appearance (z_what)."""
    where = enc["z_where"]
    pos = np.clip((where[..., 1:] + 1) / 2, 0, 1)  # a glimpse may sit partly off the frame
    attrs = np.concatenate([pos, where[..., :1], enc["z_what"]], -1).astype(np.float32)
    Z = enc["z_what"].shape[-1]
    return attrs, {"position": slice(0, 2), "scale": slice(2, 3), "appearance": slice(3, 3 + Z)}


# ------------------------------------------------------------------ saving
READ_OUT = ("track_gate",)  # hyperparameters that do not change the trained weights
#: retired for want of a measured gain (docs/experiments.md): ``colour: flat`` (α decoded, the colour a latent)
RETIRED = checkpoint.Retired(options={"colour": "decoded"})


def save_encoder(module: AIR, path: Path, meta: dict[str, Any] | None = None) -> Path:
    """The trained encoder with what rebuilds it; written to a temporary name, then renamed."""
    return checkpoint.save_encoder(module, path, KIND, meta)


def load_encoder(path: Path, resolution: int | None = None) -> tuple[AIR, dict[str, Any]]:
    """Rebuild a saved AIR encoder; a missing, damaged, other-encoder or other-resolution file, or one trained
    with a retired option on (:data:`RETIRED`), is a CheckpointError."""
    return checkpoint.load_encoder(path, AIR, KIND, "AIR", resolution, RETIRED)


def check_compatible(path: Path, kind: Any, hparams: dict[str, Any], resolution: int | None, want: dict | None = None):
    """Refuse a checkpoint of another encoder, resolution or (when ``want`` is given) architecture, or with a
    retired option on."""
    checkpoint.check_compatible(
        path, kind, hparams, resolution, want, kind=KIND, name="AIR", read_out=READ_OUT, retired=RETIRED
    )
