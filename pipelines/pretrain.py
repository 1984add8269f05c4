"""The pretrain stage: an object-centric encoder (Slot Attention; AIR later) on a run directory's frames.

    RUN_DIR/models/sa.pt                              the trained encoder (complete: training is skipped)
    RUN_DIR/models/lightning/pretrain-sa/last.ckpt    to resume an interrupted training
    RUN_DIR/metrics/pretrain-sa.json                  FG-ARI, class/count accuracy, track consistency, MSE
    RUN_DIR/figures/pretrain-sa-*.png                 reconstructions and per-slot masks

Missing datasets are collected first. Metrics are measured on the test-split frames with slots
carried over in time (tracks), the way ``extract`` produces object batches for the world model.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader

from envs.datasets import file_spec
from envs.errors import DaftError
from perception.data import FrameDataset, class_names, collate_frames, load_episodes
from perception.extract import attribute_slices, encode_episode
from perception.metrics import (
    class_accuracy,
    fg_ari,
    hard_masks,
    match_slots,
    reconstruction_mse,
    track_consistency,
)
from perception.slot_attention import KIND, SlotAttentionAE, check_compatible, load_encoder, save_encoder
from pipelines.collect import dataset_path, run_collect
from pipelines.config import Config, ConfigError, PretrainConfig
from worldmodel.training import CheckpointError

ENCODERS = ("sa", "air")


def _check(cfg: Config, encoder: str) -> PretrainConfig:
    """Everything that can be wrong with the request, before any work starts."""
    if encoder == "air":
        raise ConfigError("AIR is not built yet; use --encoder sa")
    if encoder not in ENCODERS:
        raise ConfigError(f"unknown encoder {encoder!r}; encoders are {ENCODERS}")
    pc = cfg.pretrain
    if pc is None:
        raise ConfigError("the config has no 'pretrain' section")
    if not pc.frames:
        raise ConfigError("pretrain.frames names no dataset to train on")
    for name in (*pc.frames, pc.test):
        d = cfg.collect.datasets.get(name)
        if d is None:
            raise ConfigError(f"pretrain names dataset {name!r}; collect.datasets has {sorted(cfg.collect.datasets)}")
        if d.obs_mode != "pixels":
            raise ConfigError(f"collect.datasets.{name}.obs_mode must be 'pixels' for pretraining, not {d.obs_mode!r}")
    try:
        attribute_slices(pc.attribute_groups, pc.sa.slot_dim)
    except ValueError as e:
        raise ConfigError(f"pretrain.attribute_groups: {e}") from None
    return pc


def module_hparams(pc: PretrainConfig, names: list[str]) -> dict[str, Any]:
    """The SlotAttentionAE arguments a config asks for (also what a checkpoint must match to be resumed)."""
    s = pc.sa
    return {
        "resolution": s.resolution,
        "slots": s.slots,
        "slot_dim": s.slot_dim,
        "iterations": s.iterations,
        "mlp_hidden": s.mlp_hidden,
        "encoder_channels": s.encoder_channels,
        "encoder_layers": s.encoder_layers,
        "encoder_kernel": s.encoder_kernel,
        "decoder": s.decoder,
        "decoder_channels": s.decoder_channels,
        "decoder_kernel": s.decoder_kernel,
        "decoder_layers": s.decoder_layers,
        "broadcast": s.broadcast,
        "class_names": names,
        "lr": pc.lr,
        "warmup_steps": pc.warmup_steps,
        "decay_rate": pc.decay_rate,
        "decay_steps": pc.decay_steps,
        "class_weight": pc.class_weight,
        "image_every": max(1, pc.steps // 10),
    }


def run_pretrain(cfg: Config, run_dir: Path, encoder: str = "sa", progress: bool = True) -> dict[str, Any]:
    """Train (or resume, or skip) the encoder, then measure it on the test frames; return the metrics."""
    pc = _check(cfg, encoder)
    run_dir = Path(run_dir)
    model_path = run_dir / "models" / f"{KIND}.pt"
    metrics_path = run_dir / "metrics" / f"pretrain-{KIND}.json"
    res = pc.sa.resolution
    if model_path.exists() and metrics_path.exists():
        # a checkpoint of another encoder, resolution or architecture is an error, not a skip
        module, _ = load_encoder(model_path, res)
        want = {k: v for k, v in module_hparams(pc, []).items() if k != "class_names"}
        check_compatible(model_path, KIND, dict(module.hparams), res, want)
        metrics = json.loads(metrics_path.read_text())
        metrics.update(skipped=True, path=str(metrics_path))
        return metrics
    run_collect(cfg, run_dir, progress=progress)  # collects only what is missing
    torch.set_num_threads(pc.trainer.threads)
    spec = file_spec(dataset_path(run_dir, pc.frames[0]))
    hparams = module_hparams(pc, class_names([c.name for c in spec.classes]))
    if model_path.exists():
        module, meta = load_encoder(model_path, res)
        check_compatible(model_path, KIND, dict(module.hparams), res, hparams)
    else:
        module, meta = _train(cfg, run_dir, hparams, len(spec.classes), progress)
        if meta["rank"] != 0:  # under a launcher that runs this script once per process, rank 0 alone measures
            return {}
        save_encoder(module, model_path, meta)
    metrics = evaluate(module, dataset_path(run_dir, pc.test), pc, seed=cfg.seed)
    metrics.update(
        encoder=KIND,
        train=meta,
        figures=[str(p) for p in figures(module, dataset_path(run_dir, pc.test), run_dir, cfg.seed)],
    )
    metrics_path.parent.mkdir(parents=True, exist_ok=True)
    metrics_path.write_text(json.dumps(metrics, indent=2, default=float))
    metrics["path"] = str(metrics_path)
    return metrics


def _train(
    cfg: Config, run_dir: Path, hparams: dict[str, Any], n_spec_classes: int, progress: bool
) -> tuple[SlotAttentionAE, dict[str, Any]]:
    """Fit through a Lightning Trainer (accelerator, devices, strategy from the config), resuming from last.ckpt."""
    from pipelines.trainer import make_trainer

    pc = cfg.pretrain
    assert pc is not None
    work = run_dir / "models" / "lightning" / f"pretrain-{KIND}"
    last = work / "last.ckpt"
    if last.exists():
        try:
            ck = torch.load(last, map_location="cpu", weights_only=False)
        except Exception as e:
            raise CheckpointError(f"{last} is not a readable checkpoint: {e}; delete it to start afresh") from e
        check_compatible(last, ck.get("daft_encoder"), dict(ck.get("hyper_parameters", {})), pc.sa.resolution, hparams)
    L.seed_everything(cfg.seed, workers=True, verbose=False)
    module = SlotAttentionAE(**hparams)
    data = FrameDataset([dataset_path(run_dir, n) for n in pc.frames], pc.sa.resolution, n_spec_classes)
    loader = DataLoader(
        data,
        batch_size=pc.batch_size,
        shuffle=True,
        drop_last=len(data) >= pc.batch_size,
        num_workers=pc.workers,
        persistent_workers=pc.workers > 0,
        collate_fn=collate_frames,
    )
    trainer = make_trainer(pc.steps, pc.trainer, work, progress)
    t0 = time.perf_counter()
    try:
        trainer.fit(module, loader, ckpt_path=str(last) if last.exists() else None)
    except FloatingPointError as e:
        raise DaftError(f"SA training diverged ({e}); the last good checkpoint is {last}") from e
    meta = {"steps": pc.steps, "seconds": time.perf_counter() - t0, "frames": len(data), "rank": trainer.global_rank}
    return module, meta


def evaluate(module: SlotAttentionAE, path: Path, pc: PretrainConfig, seed: int = 0) -> dict[str, Any]:
    """FG-ARI, reconstruction MSE, class and count accuracy, track consistency on the first test episodes."""
    d = load_episodes(path, module.resolution, pc.eval_episodes)
    agent = len(module.class_names) - 1
    aris, mses, tracks, bag_tracks = [], [], [], []
    pred_all, true_all, matched_all, count_ok = [], [], [], []
    for e in range(len(d["frames"])):
        T = int(d["length"][e]) + 1
        frames, gt = d["frames"][e, :T], d["masks"][e, :T]
        enc = encode_episode(module, frames, carry=True, seed=seed)
        aris.append(fg_ari(gt, enc["masks"].argmax(1)))
        mses.append(reconstruction_mse(enc["recon"], frames / 255.0))
        matches = [match_slots(hard_masks(enc["masks"][t]), gt[t]) for t in range(T)]
        tracks.append(track_consistency(matches))
        bag = encode_episode(module, frames, carry=False, seed=seed)
        bag_tracks.append(track_consistency([match_slots(hard_masks(bag["masks"][t]), gt[t]) for t in range(T)]))
        pred = enc["class_logits"].argmax(-1)
        area = enc["masks"].reshape(T, module.num_slots, -1).mean(-1)
        for t in range(T):
            labels = np.zeros(module.num_slots, np.int64)
            matched = np.zeros(module.num_slots, bool)
            for obj, slot in matches[t].items():
                labels[slot] = agent if obj < 0 else d["cls"][e, obj] + 1
                matched[slot] = True
            pred_all.append(pred[t])
            true_all.append(labels)
            matched_all.append(matched)
            n_true = len(np.unique(gt[t][gt[t] != -1]))
            n_pred = int(((pred[t] != 0) & (area[t] > pc.presence_threshold)).sum())
            count_ok.append(n_pred == n_true)
    pred_np, true_np, matched_np = np.concatenate(pred_all), np.concatenate(true_all), np.concatenate(matched_all)
    return {
        "fg_ari": float(np.nanmean(aris)),
        "mse": float(np.mean(mses)),
        "class_accuracy": class_accuracy(pred_np, true_np),
        "class_accuracy_matched": class_accuracy(pred_np, true_np, matched_np),
        "count_accuracy": float(np.mean(count_ok)),
        "track_consistency": float(np.nanmean(tracks)),
        "track_consistency_without_carry": float(np.nanmean(bag_tracks)),
        "episodes": len(d["frames"]),
        "frames": len(count_ok),
        "class_names": list(module.class_names),
    }


def figures(module: SlotAttentionAE, path: Path, run_dir: Path, seed: int = 0, n: int = 4) -> list[Path]:
    """Two PNGs of the first test episode: frames / reconstructions / segmentation, and every slot's masked RGB."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from skimage.segmentation import mark_boundaries

    palette = np.asarray(plt.get_cmap("tab20").colors)

    def overlay(labels: np.ndarray, frame: np.ndarray) -> np.ndarray:
        """A fixed colour per label (slot k is always the same colour), blended with the frame."""
        img = 0.55 * palette[labels % len(palette)] + 0.45 * frame / 255.0
        # boundaries help at 64×64; below that they would cover the sprites
        return mark_boundaries(img, labels, color=(1, 1, 1), mode="inner") if labels.shape[0] >= 48 else img

    d = load_episodes(path, module.resolution, 1)
    T = int(d["length"][0]) + 1
    frames = d["frames"][0, :T]
    enc = encode_episode(module, frames, carry=True, seed=seed)
    ts = np.unique(np.linspace(0, T - 1, min(n, T)).round().astype(int))
    rgb, masks = enc["rgb"][ts], enc["masks"][ts]
    out_dir = Path(run_dir) / "figures"
    out_dir.mkdir(parents=True, exist_ok=True)

    fig, ax = plt.subplots(len(ts), 4, figsize=(8, 2 * len(ts)), squeeze=False)
    for r, t in enumerate(ts):
        seg = overlay(masks[r].argmax(0), frames[t])
        gt = overlay(d["masks"][0, t].astype(int) + 2, frames[t])  # agent -2 → 0, background -1 → 1
        for c, (img, title) in enumerate(
            [(frames[t], "input"), (enc["recon"][t], "reconstruction"), (seg, "slots (argmax)"), (gt, "ground truth")]
        ):
            ax[r, c].imshow(img, interpolation="nearest")
            ax[r, c].set_title(f"{title}, t={t}" if c == 0 else title, fontsize=8)
            ax[r, c].axis("off")
    fig.tight_layout()
    p1 = out_dir / f"pretrain-{KIND}-reconstructions.png"
    fig.savefig(p1, dpi=100)
    plt.close(fig)

    K = module.num_slots
    fig, ax = plt.subplots(len(ts), K, figsize=(1.3 * K, 1.4 * len(ts)), squeeze=False)
    for r in range(len(ts)):
        for k in range(K):
            ax[r, k].imshow(rgb[r, k] * masks[r, k][..., None] + (1 - masks[r, k][..., None]), interpolation="nearest")
            ax[r, k].set_title(f"slot {k}  {masks[r, k].mean():.0%}", fontsize=7)
            ax[r, k].axis("off")
    fig.tight_layout()
    p2 = out_dir / f"pretrain-{KIND}-slots.png"
    fig.savefig(p2, dpi=100)
    plt.close(fig)
    return [p1, p2]
