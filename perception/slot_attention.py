"""Slot Attention auto-encoder (Locatello et al. 2020) as a LightningModule, with a supervised class head.

    frames → CNN encoder + soft position embedding → MLP → Slot Attention (K slots, T iterations)
           → spatial-broadcast decoder per slot (RGB + mask logit) → softmax over slots → mixture

For a CPU (the ``cpu`` profile) three options change the cost and the inductive bias, not the
interface: a stride-2 encoder (SA over a quarter of the locations), an ``attention`` decoder (the
mask of a slot is its attention map, its colour flat: a spatial-broadcast decoder is most of a step's
cost and spends thousands of steps on a plateau where all slots hold the background), and a
Gaussian locality prior in Slot Attention that keeps a slot on one compact object.

The class head (C.1.2) is an MLP on the slot vectors, trained jointly with cross-entropy on labels
got by Hungarian matching of the slots' argmax masks to the ground-truth instance masks; it sees
detached slots, so it never shapes the segmentation. Labels: 0 background/empty, 1… the spec's
classes (Spriteworld has one, ``sprite``), last the agent.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
import torch
from einops import rearrange, repeat
from torch import nn
from torch.nn import functional as F

from perception import checkpoint
from perception.metrics import hard_masks, match_slots
from perception.schedule import adam_warmup_decay

KIND = "sa"
DECODERS = ("cnn", "attention")


def position_grid(size: int) -> torch.Tensor:
    """``[size, size, 4]``: (x, y, 1 − x, 1 − y) in [0, 1], the 4-d grid of SA's soft position embedding."""
    r = torch.linspace(0.0, 1.0, size)
    y, x = torch.meshgrid(r, r, indexing="ij")
    return torch.stack([x, y, 1 - x, 1 - y], -1)


class SoftPositionEmbed(nn.Module):
    """Adds a learned linear projection of the position grid to a ``[B, C, H, W]`` feature map."""

    def __init__(self, channels: int, size: int):
        super().__init__()
        self.proj = nn.Linear(4, channels)
        self.register_buffer("grid", position_grid(size), persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + rearrange(self.proj(self.grid), "h w c -> 1 c h w")


class SlotAttention(nn.Module):
    """The iterative attention module of Locatello et al. (2020), Algorithm 1.

    Softmax over *slots* (slots compete for inputs), then a weighted mean over inputs, a GRU update
    and a residual MLP. Slots start from a learned Gaussian (reparameterised: μ + σ·ε), or from
    given slots — those of the previous frame, which keeps a slot on its object in time.

    ``locality`` σ > 0 adds a spatial prior: from the second iteration on, slot k's attention logits
    get −|p − c_k|² / 2σ², c_k the centroid of its previous attention, for every slot but the first,
    which stays free to take the background. Dot products with a linear position embedding can
    prefer a side of the image but not a neighbourhood, so without it a slot may hold every sprite
    of one colour; with it, one slot holds one compact object.
    """

    def __init__(
        self, num_slots: int, dim: int, iterations: int = 3, hidden: int = 128, eps: float = 1e-8, locality: float = 0.0
    ):
        super().__init__()
        self.num_slots, self.dim, self.iterations, self.eps = num_slots, dim, iterations, eps
        self.locality = locality
        self.mu = nn.Parameter(torch.empty(1, 1, dim))
        self.log_sigma = nn.Parameter(torch.empty(1, 1, dim))
        nn.init.xavier_uniform_(self.mu)
        nn.init.xavier_uniform_(self.log_sigma)
        self.norm_inputs, self.norm_slots, self.norm_mlp = nn.LayerNorm(dim), nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.to_q = nn.Linear(dim, dim, bias=False)
        self.to_k = nn.Linear(dim, dim, bias=False)
        self.to_v = nn.Linear(dim, dim, bias=False)
        self.gru = nn.GRUCell(dim, dim)
        self.mlp = nn.Sequential(nn.Linear(dim, hidden), nn.ReLU(), nn.Linear(hidden, dim))

    def initial_slots(self, batch: int, generator: torch.Generator | None = None) -> torch.Tensor:
        eps = torch.randn(batch, self.num_slots, self.dim, generator=generator, device=self.mu.device)
        return self.mu + self.log_sigma.exp() * eps

    def _prior(self, positions: torch.Tensor, centres: torch.Tensor) -> torch.Tensor:
        """Log of the Gaussian locality prior ``[B, K, N]`` around ``centres [B, K, 2]``; 0 for slot 0."""
        d2 = (positions[None, None] - centres[:, :, None]).square().sum(-1)  # [B, K, N]
        prior = -d2 / (2 * self.locality**2)
        return torch.cat([torch.zeros_like(prior[:, :1]), prior[:, 1:]], 1)  # slot 0: the background

    def forward(
        self,
        inputs: torch.Tensor,
        slots: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
        positions: torch.Tensor | None = None,
        centres: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``inputs [B, N, D]`` → slots ``[B, K, D]`` and the last iteration's attention ``[B, K, N]``.

        ``positions [N, 2]`` (in [0, 1]) are needed when ``locality`` > 0; ``centres [B, K, 2]`` (the
        previous frame's, with its slots) make the first iteration local too, so a carried slot looks
        for its object where it was rather than wherever its colour is.
        """
        B = inputs.shape[0]
        if slots is None:
            slots = self.initial_slots(B, generator)
        if self.locality > 0 and positions is None:
            raise ValueError("a locality prior needs the inputs' positions")
        inputs = self.norm_inputs(inputs)
        k, v = self.to_k(inputs), self.to_v(inputs)
        scale = self.dim**-0.5
        attn = inputs.new_zeros(B, slots.shape[1], inputs.shape[1])
        prior = None
        if self.locality > 0 and centres is not None:
            prior = self._prior(positions, centres)
        for _ in range(self.iterations):
            prev = slots
            q = self.to_q(self.norm_slots(slots))
            logits = torch.einsum("bkd,bnd->bkn", q, k).mul(scale)
            if prior is not None:
                logits = logits + prior
            attn = logits.softmax(dim=1)  # normalised over slots
            w = attn + self.eps
            w = w / w.sum(-1, keepdim=True)  # weighted mean over inputs
            if self.locality > 0:
                assert positions is not None
                prior = self._prior(positions, w @ positions)
            updates = torch.einsum("bkn,bnd->bkd", w, v)
            slots = self.gru(updates.reshape(-1, self.dim), prev.reshape(-1, self.dim)).reshape_as(prev)
            slots = slots + self.mlp(self.norm_mlp(slots))
        return slots, attn


class Encoder(nn.Module):
    """Convolutions, position embedding, then a per-location MLP (SA's CNN encoder).

    ``stride`` 2 makes the first convolution halve the grid: Slot Attention then attends over a
    quarter of the locations, which on a CPU costs a quarter as much, while 64×64 frames keep small
    sprites several pixels wide for the decoder to reconstruct.
    """

    def __init__(self, size: int, channels: int, layers: int, kernel: int, dim: int, stride: int = 1):
        super().__init__()
        if stride not in (1, 2) or size % stride:
            raise ValueError(f"encoder stride {stride}: must be 1 or 2 and divide the image size {size}")
        convs: list[nn.Module] = []
        c_in = 3
        for i in range(layers):
            s = stride if i == 0 else 1
            convs += [nn.Conv2d(c_in, channels, kernel, stride=s, padding=kernel // 2), nn.ReLU()]
            c_in = channels
        self.convs = nn.Sequential(*convs)
        self.grid = size // stride
        self.pos = SoftPositionEmbed(channels, self.grid)
        self.norm = nn.LayerNorm(channels)
        self.mlp = nn.Sequential(nn.Linear(channels, dim), nn.ReLU(), nn.Linear(dim, dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = self.pos(self.convs(x))
        return self.mlp(self.norm(rearrange(h, "b c h w -> b (h w) c")))


class BroadcastDecoder(nn.Module):
    """Spatial-broadcast decoder (Watters et al. 2019): each slot tiled on a grid, + positions, → RGB and a mask logit.

    The ``cnn`` decoder: broadcast on ``broadcast × broadcast`` then stride-2 transposed convolutions
    up to the image (SA's CLEVR/Multi-dSprites decoders: 8×8, 5×5 kernels).
    """

    def __init__(self, size: int, dim: int, channels: int, kernel: int, layers: int, broadcast: int):
        super().__init__()
        self.size = size
        ups = math.log2(size / broadcast)
        if ups < 0 or ups != int(ups):
            raise ValueError(f"decoder 'cnn': broadcast {broadcast} must be the image size {size} over a power of 2")
        self.broadcast = broadcast
        self.pos = SoftPositionEmbed(dim, broadcast)
        convs: list[nn.Module] = []
        c_in = dim
        for _ in range(int(ups)):
            convs += [nn.ConvTranspose2d(c_in, channels, kernel, 2, kernel // 2, output_padding=1), nn.ReLU()]
            c_in = channels
        for _ in range(layers):
            convs += [nn.Conv2d(c_in, channels, kernel, padding=kernel // 2), nn.ReLU()]
            c_in = channels
        last = 3 if kernel > 1 else 1
        convs.append(nn.Conv2d(c_in, 4, last, padding=last // 2))
        self.net = nn.Sequential(*convs)

    def forward(self, slots: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``slots [B, K, D]`` → per-slot RGB ``[B, K, 3, H, W]`` and mask logits ``[B, K, H, W]``."""
        B = slots.shape[0]
        x = repeat(slots, "b k d -> (b k) d h w", h=self.broadcast, w=self.broadcast)
        out = rearrange(self.net(self.pos(x)), "(b k) c h w -> b k c h w", b=B)
        return out[:, :, :3], out[:, :, 3]


class SlotAttentionAE(L.LightningModule):
    """SA auto-encoder + class head; batches are dicts with ``frames`` uint8 ``[B, H, W, 3]`` (+ masks for the head).

    Optimiser (SA paper): Adam, lr 4e-4, linear warm-up over ``warmup_steps``, then
    ``lr · decay_rate^(step / decay_steps)`` (0.5 every 100k steps in the paper).
    """

    def __init__(
        self,
        resolution: int = 64,
        slots: int = 7,
        slot_dim: int = 64,
        iterations: int = 3,
        mlp_hidden: int = 128,
        encoder_channels: int = 64,
        encoder_layers: int = 4,
        encoder_kernel: int = 5,
        decoder: str = "cnn",
        decoder_channels: int = 64,
        decoder_kernel: int = 5,
        decoder_layers: int = 1,
        broadcast: int = 8,
        encoder_stride: int = 1,
        locality: float = 0.0,
        colour_augment: bool = False,
        mask_posterior_std: float = 0.0,
        class_names: list[str] | None = None,
        lr: float = 4e-4,
        warmup_steps: int = 10_000,
        decay_rate: float = 0.5,
        decay_steps: int = 100_000,
        class_weight: float = 1.0,
        image_every: int = 500,
    ):
        super().__init__()
        if decoder not in DECODERS:
            raise ValueError(f"decoder {decoder!r}: one of {', '.join(map(repr, DECODERS))}")
        self.save_hyperparameters()
        self.resolution, self.num_slots, self.slot_dim = resolution, slots, slot_dim
        self.class_names = list(class_names or ["background", "object"])
        self.mask_posterior_std = mask_posterior_std  # read-out only: may differ from training's
        self.encoder = Encoder(resolution, encoder_channels, encoder_layers, encoder_kernel, slot_dim, encoder_stride)
        self.slot_attention = SlotAttention(slots, slot_dim, iterations, mlp_hidden, locality=locality)
        grid = self.encoder.grid
        xy = position_grid(grid)[..., :2].reshape(-1, 2)
        self.register_buffer("input_positions", xy, persistent=False)  # [N, 2] of SA's inputs
        if decoder == "attention":
            # each slot's mask is its attention; its colour is flat (sprites are one colour each)
            self.decoder = nn.Sequential(nn.Linear(slot_dim, mlp_hidden), nn.ReLU(), nn.Linear(mlp_hidden, 3))
        else:
            self.decoder = BroadcastDecoder(
                resolution, slot_dim, decoder_channels, decoder_kernel, decoder_layers, broadcast
            )
        self.class_head = nn.Sequential(
            nn.Linear(slot_dim, mlp_hidden), nn.ReLU(), nn.Linear(mlp_hidden, len(self.class_names))
        )

    # ------------------------------------------------------------------ model
    @staticmethod
    def to_input(frames: torch.Tensor) -> torch.Tensor:
        """uint8 ``[B, H, W, 3]`` → float ``[B, 3, H, W]`` in [−1, 1], SA's input range."""
        return rearrange(frames, "b h w c -> b c h w").float().div(127.5).sub(1.0)

    def forward(
        self,
        frames: torch.Tensor,
        slots: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
        centres: torch.Tensor | None = None,
    ) -> dict[str, torch.Tensor]:
        """Decode uint8 ``frames [B, H, W, 3]``; given ``slots [B, K, D]`` initialise SA instead of the Gaussian.

        ``centres [B, K, 2]``: where those slots attended (the output's ``centres``), for the locality prior.
        """
        if frames.shape[1] != self.resolution or frames.shape[2] != self.resolution:
            raise ValueError(
                f"frames are {tuple(frames.shape[1:3])}, this encoder takes {self.resolution}×{self.resolution}"
            )
        x = self.to_input(frames)
        slots, attn = self.slot_attention(self.encoder(x), slots, generator, self.input_positions, centres)
        if self.hparams.decoder == "attention":
            B, K = slots.shape[:2]
            side = math.isqrt(attn.shape[-1])
            grid = attn.reshape(B, K, side, side)
            prior = F.interpolate(grid, size=x.shape[-2:], mode="nearest")
            colour = self.decoder(slots)  # [B, K, 3] in [-1, 1]
            rgb = colour[..., None, None].expand(-1, -1, -1, *x.shape[-2:])
            recon = (rgb * prior.unsqueeze(2)).sum(1)
            masks = prior
            if self.mask_posterior_std > 0 and side != x.shape[-1]:
                # the attention grid is coarser than the image: read each pixel's slot off the mixture's
                # posterior, p(k | pixel) ∝ attention_k (bilinear) · N(pixel colour; slot colour, std²),
                # which puts the edges of flat-colour sprites back at full resolution
                up = F.interpolate(grid, size=x.shape[-2:], mode="bilinear", align_corners=False)
                d2 = (x.unsqueeze(1) - colour[..., None, None]).div(2).square().sum(2)  # [B, K, H, W], [0, 1] units
                masks = (up.clamp(min=1e-6).log() - d2 / (2 * self.mask_posterior_std**2)).softmax(1)
        else:
            rgb, logits = self.decoder(slots)
            masks = logits.softmax(dim=1)  # each pixel is explained by a mixture over slots
            recon = (rgb * masks.unsqueeze(2)).sum(1)
        return {
            "target": x,
            "recon": recon,
            "rgb": rgb,
            "masks": masks,
            "slots": slots,
            "attn": attn,
            "centres": (attn / attn.sum(-1, keepdim=True).clamp(min=1e-8)) @ self.input_positions,  # [B, K, 2]
            "class_logits": self.class_head(slots.detach()),
        }

    # -------------------------------------------------------------- training
    def slot_labels(self, masks: torch.Tensor, gt: torch.Tensor, obj_cls: torch.Tensor) -> torch.Tensor:
        """Class-head targets ``[B, K]``: the class of the object each slot is Hungarian-matched to, else 0."""
        soft, gt_np, cls_np = masks.detach().cpu().numpy(), gt.cpu().numpy(), obj_cls.cpu().numpy()
        labels = np.zeros(soft.shape[:2], np.int64)
        agent = len(self.class_names) - 1
        for b in range(len(soft)):
            for obj, slot in match_slots(hard_masks(soft[b]), gt_np[b]).items():
                labels[b, slot] = agent if obj < 0 else cls_np[b, obj]
        return torch.from_numpy(labels).to(masks.device)

    def training_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> torch.Tensor:
        frames = batch["frames"]
        if self.hparams.colour_augment:
            # a random channel order per frame: training colours then span others (green → red, blue),
            # so the encoder responds to colours the training split never shows
            order = torch.argsort(torch.rand(len(frames), 3, device=frames.device), -1)
            frames = torch.gather(frames, 3, order[:, None, None].expand_as(frames))
        out = self(frames)
        mse = F.mse_loss(out["recon"], out["target"])
        loss = mse
        if "masks" in batch and self.hparams.class_weight > 0:
            labels = self.slot_labels(out["masks"], batch["masks"], batch["obj_cls"])
            ce = F.cross_entropy(out["class_logits"].flatten(0, 1), labels.flatten())
            loss = loss + self.hparams.class_weight * ce
            self.log("train/class_ce", ce, prog_bar=True)
        if not torch.isfinite(loss):
            raise FloatingPointError(f"non-finite loss at step {self.global_step}")
        self.log("train/mse", mse, prog_bar=True)
        self._log_images(out)
        return loss

    def _log_images(self, out: dict[str, torch.Tensor]) -> None:
        """Reconstructions and per-slot masks to TensorBoard now and then (only where the logger can take images)."""
        every = self.hparams.image_every
        exp = getattr(self.logger, "experiment", None)
        if not every or self.global_step % every or not hasattr(exp, "add_images") or self.global_rank != 0:
            return
        with torch.no_grad():
            img = (out["target"][:4].add(1) / 2).clamp(0, 1)
            rec = (out["recon"][:4].add(1) / 2).clamp(0, 1)
            exp.add_images("reconstruction", torch.cat([img, rec]), self.global_step)
            exp.add_images("masks", out["masks"][0].unsqueeze(1), self.global_step)

    def configure_optimizers(self) -> dict[str, Any]:
        h = self.hparams
        return adam_warmup_decay(self.parameters(), h.lr, h.warmup_steps, h.decay_rate, h.decay_steps)

    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        checkpoint["daft_encoder"] = KIND  # so a resume can refuse another encoder's checkpoint


# ------------------------------------------------------------------ saving
READ_OUT = ("mask_posterior_std",)  # hyperparameters that do not change the trained weights
#: retired for want of a measured gain (docs/experiments.md): the sub-pixel MLP decoder
RETIRED = checkpoint.Retired(options={"subpixel": 1}, values={"decoder": ("mlp",)})


def save_encoder(module: SlotAttentionAE, path: Path, meta: dict[str, Any] | None = None) -> Path:
    """The trained encoder with what rebuilds it; written to a temporary name, then renamed."""
    return checkpoint.save_encoder(module, path, KIND, meta)


def load_encoder(path: Path, resolution: int | None = None) -> tuple[SlotAttentionAE, dict[str, Any]]:
    """Rebuild a saved SA encoder; a missing, damaged, other-encoder or other-resolution file, or one trained
    with a retired option on (:data:`RETIRED`), is a CheckpointError."""
    return checkpoint.load_encoder(path, SlotAttentionAE, KIND, "Slot Attention", resolution, RETIRED)


def check_compatible(path: Path, kind: Any, hparams: dict[str, Any], resolution: int | None, want: dict | None = None):
    """Refuse a checkpoint of another encoder, resolution or (when ``want`` is given) architecture, or with a
    retired option on."""
    checkpoint.check_compatible(
        path, kind, hparams, resolution, want, kind=KIND, name="Slot Attention", read_out=READ_OUT, retired=RETIRED
    )
