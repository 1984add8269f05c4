"""The pretrain stage: an object-centric encoder (Slot Attention ``sa`` or AIR ``air``) on a run directory's frames.

    RUN_DIR/models/ENC.pt                              the trained encoder (complete: training is skipped)
    RUN_DIR/models/lightning/pretrain-ENC/last.ckpt    to resume an interrupted training
    RUN_DIR/metrics/pretrain-ENC.json                  FG-ARI, class/count accuracy, track consistency, MSE
    RUN_DIR/figures/pretrain-ENC-*.png                 reconstructions and per-slot (per-object) masks

Missing datasets are collected first. Metrics are measured on the test-split frames with tracks
(SA: slots carried over in time; AIR: steps matched across frames on z_where), the way ``extract``
produces object batches for the world model.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader

from envs.datasets import file_spec
from envs.errors import CheckpointError, DaftError
from perception import air
from perception.air import AIR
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
from pipelines.collect import dataset_path, require_datasets
from pipelines.config import Config, ConfigError, PretrainConfig, TrainerConfig

ENCODERS = ("sa", "air")


def matched_labels(matches: dict[int, int], n: int, obj_cls: np.ndarray, agent: int) -> tuple[np.ndarray, np.ndarray]:
    """Class-head labels of ``n`` slots (or AIR steps) from a frame's matching (object → slot): the object's
    class + 1, the agent's label for the agent (object −2 … any negative id), 0 unmatched; and which matched."""
    labels, matched = np.zeros(n, np.int64), np.zeros(n, bool)
    for obj, k in matches.items():
        labels[k] = agent if obj < 0 else obj_cls[obj] + 1
        matched[k] = True
    return labels, matched


def datasets(pc: PretrainConfig, encoder: str) -> tuple[list[str], str]:
    """The training and test datasets of an encoder: AIR's own where its block names them."""
    if encoder == "air":
        return pc.air.frames or pc.frames, pc.air.test or pc.test
    return pc.frames, pc.test


def _check(cfg: Config, encoder: str) -> PretrainConfig:
    """Everything that can be wrong with the request, before any work starts."""
    if encoder not in ENCODERS:
        raise ConfigError(f"unknown encoder {encoder!r}; encoders are {ENCODERS}")
    pc = cfg.pretrain
    if pc is None:
        raise ConfigError("the config has no 'pretrain' section")
    frames, test = datasets(pc, encoder)
    if not frames:
        raise ConfigError("pretrain.frames names no dataset to train on")
    for name in (*frames, test):
        d = cfg.collect.datasets.get(name)
        if d is None:
            raise ConfigError(f"pretrain names dataset {name!r}; collect.datasets has {sorted(cfg.collect.datasets)}")
        if d.obs_mode != "pixels":
            raise ConfigError(f"collect.datasets.{name}.obs_mode must be 'pixels' for pretraining, not {d.obs_mode!r}")
    if encoder == "air":
        r = pc.air.resolution
        if r < 8 or math.log2(r / 8) != int(math.log2(r / 8)):
            raise ConfigError(f"pretrain.air.resolution: must be 8 × a power of 2, got {r}")
        if pc.air.max_objects < 1 or pc.air.glimpse < 2:
            raise ConfigError("pretrain.air.max_objects must be ≥ 1 and pretrain.air.glimpse ≥ 2")
        if not 0 < pc.air.pres_prior < 1 or not 0 < pc.air.pres_prior_start < 1:
            raise ConfigError("pretrain.air.pres_prior and pres_prior_start must lie in (0, 1)")
        if not 0 <= pc.air.scale_min < pc.air.scale_prior < pc.air.scale_max <= 1:
            raise ConfigError("pretrain.air.scale_prior must lie in (scale_min, scale_max) within [0, 1]")
        return pc
    try:
        attribute_slices(pc.attribute_groups, pc.sa.slot_dim)
    except ValueError as e:
        raise ConfigError(f"pretrain.attribute_groups: {e}") from None
    return pc


def schedule(pc: PretrainConfig, encoder: str) -> dict[str, Any]:
    """Steps, batch size and learning-rate schedule of an encoder: AIR's own where its block sets them."""
    keys = ("steps", "batch_size", "lr", "warmup_steps", "decay_rate", "decay_steps")
    shared = {k: getattr(pc, k) for k in keys}
    if encoder != "air":
        return shared
    return {k: v if (v := getattr(pc.air, k)) is not None else shared[k] for k in keys}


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
        "encoder_stride": s.encoder_stride,
        "locality": s.locality,
        "colour_augment": s.colour_augment,
        "mask_posterior_std": s.mask_posterior_std,
        "class_names": names,
        "lr": pc.lr,
        "warmup_steps": pc.warmup_steps,
        "decay_rate": pc.decay_rate,
        "decay_steps": pc.decay_steps,
        "class_weight": pc.class_weight,
        "image_every": max(1, pc.steps // 10),
    }


def _trainer(pc: PretrainConfig, encoder: str) -> TrainerConfig:
    """The Trainer settings of an encoder: AIR's own where its block sets them."""
    return pc.air.trainer if encoder == "air" and pc.air.trainer is not None else pc.trainer


def air_hparams(pc: PretrainConfig, names: list[str]) -> dict[str, Any]:
    """The AIR arguments a config asks for (also what a checkpoint must match to be resumed)."""
    a, sched = pc.air, schedule(pc, "air")
    return {
        "resolution": a.resolution,
        "max_objects": a.max_objects,
        "z_what": a.z_what,
        "glimpse": a.glimpse,
        "lstm_hidden": a.lstm_hidden,
        "encoder_channels": a.encoder_channels,
        "mlp_hidden": a.mlp_hidden,
        "pres_prior": a.pres_prior,
        "pres_prior_start": a.pres_prior_start,
        "prior_anneal_steps": a.prior_anneal_steps,
        "scale_prior": a.scale_prior,
        "scale_prior_std": a.scale_prior_std,
        "scale_min": a.scale_min,
        "scale_max": a.scale_max,
        "shift_prior_std": a.shift_prior_std,
        "likelihood_std": a.likelihood_std,
        "temperature": a.temperature,
        "absent_kl": a.absent_kl,
        "alpha_bias": a.alpha_bias,
        "track_gate": a.track_gate,
        "class_names": names,
        "lr": sched["lr"],
        "warmup_steps": sched["warmup_steps"],
        "decay_rate": sched["decay_rate"],
        "decay_steps": sched["decay_steps"],
        "class_weight": pc.class_weight,
        "image_every": max(1, sched["steps"] // 10),
    }


def _encoder(encoder: str) -> tuple[Any, Any, Any, Any, Any]:
    """An encoder's (module class, load, save, check_compatible, hparams-from-config)."""
    if encoder == "air":
        return AIR, air.load_encoder, air.save_encoder, air.check_compatible, air_hparams
    return SlotAttentionAE, load_encoder, save_encoder, check_compatible, module_hparams


def run_pretrain(cfg: Config, run_dir: Path, encoder: str = "sa", progress: bool = True) -> dict[str, Any]:
    """Train (or resume, or skip) the encoder, then measure it on the test frames; return the metrics."""
    pc = _check(cfg, encoder)
    _, load, save, check, hparams_of = _encoder(encoder)
    kind = air.KIND if encoder == "air" else KIND
    run_dir = Path(run_dir)
    model_path = run_dir / "models" / f"{kind}.pt"
    metrics_path = run_dir / "metrics" / f"pretrain-{kind}.json"
    res = pc.air.resolution if encoder == "air" else pc.sa.resolution
    if model_path.exists() and metrics_path.exists():
        # a checkpoint of another encoder, resolution or architecture is an error, not a skip
        module, _ = load(model_path, res)
        want = {k: v for k, v in hparams_of(pc, []).items() if k != "class_names"}
        check(model_path, kind, dict(module.hparams), res, want)
        metrics = json.loads(metrics_path.read_text())
        metrics.update(skipped=True, path=str(metrics_path))
        return metrics
    frames, test_name = datasets(pc, encoder)
    require_datasets(run_dir, [*frames, test_name], "pretrain")
    torch.set_num_threads(_trainer(pc, encoder).threads)
    spec = file_spec(dataset_path(run_dir, frames[0]))
    hparams = hparams_of(pc, class_names([c.name for c in spec.classes]))
    if model_path.exists():
        module, meta = load(model_path, res)
        check(model_path, kind, dict(module.hparams), res, hparams)
    else:
        module, meta = _train(cfg, run_dir, hparams, len(spec.classes), progress, encoder)
        if meta["rank"] != 0:  # under a launcher that runs this script once per process, rank 0 alone measures
            return {}
        save(module, model_path, meta)
    if encoder == "sa":
        module.mask_posterior_std = pc.sa.mask_posterior_std  # a read-out setting: the config's, not training's
    test = dataset_path(run_dir, test_name)
    if encoder == "air":
        metrics = evaluate_air(module, test, pc)
    else:
        metrics = evaluate(module, test, pc, seed=cfg.seed)
    metrics.update(
        encoder=kind,
        train=meta,
        figures=[str(p) for p in figures(module, test, run_dir, cfg.seed)],
    )
    metrics_path.parent.mkdir(parents=True, exist_ok=True)
    metrics_path.write_text(json.dumps(metrics, indent=2, default=float))
    metrics["path"] = str(metrics_path)
    return metrics


def _train(
    cfg: Config, run_dir: Path, hparams: dict[str, Any], n_spec_classes: int, progress: bool, encoder: str = "sa"
) -> tuple[SlotAttentionAE | AIR, dict[str, Any]]:
    """Fit through a Lightning Trainer (accelerator, devices, strategy from the config), resuming from last.ckpt."""
    from pipelines.trainer import make_trainer

    pc = cfg.pretrain
    assert pc is not None
    cls, _, _, check, _ = _encoder(encoder)
    kind = air.KIND if encoder == "air" else KIND
    res = pc.air.resolution if encoder == "air" else pc.sa.resolution
    sched = schedule(pc, encoder)
    work = run_dir / "models" / "lightning" / f"pretrain-{kind}"
    last = work / "last.ckpt"
    if last.exists():
        try:
            ck = torch.load(last, map_location="cpu", weights_only=False)
        except Exception as e:
            raise CheckpointError(f"{last} is not a readable checkpoint: {e}; delete it to start afresh") from e
        check(last, ck.get("daft_encoder"), dict(ck.get("hyper_parameters", {})), res, hparams)
    L.seed_everything(cfg.seed, workers=True, verbose=False)
    module = cls(**hparams)
    data = FrameDataset([dataset_path(run_dir, n) for n in datasets(pc, encoder)[0]], res, n_spec_classes)
    loader = DataLoader(
        data,
        batch_size=sched["batch_size"],
        shuffle=True,
        drop_last=len(data) >= sched["batch_size"],
        num_workers=pc.workers,
        persistent_workers=pc.workers > 0,
        collate_fn=collate_frames,
    )
    trainer = make_trainer(sched["steps"], _trainer(pc, encoder), work, progress)
    t0 = time.perf_counter()
    try:
        trainer.fit(module, loader, ckpt_path=str(last) if last.exists() else None)
    except FloatingPointError as e:
        raise DaftError(f"{kind.upper()} training diverged ({e}); the last good checkpoint is {last}") from e
    meta = {
        "steps": sched["steps"],
        "seconds": time.perf_counter() - t0,
        "frames": len(data),
        "rank": trainer.global_rank,
    }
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
            labels, matched = matched_labels(matches[t], module.num_slots, d["cls"][e], agent)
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


def _nanmean(x: list[float]) -> float:
    """The mean of the finite entries; NaN (without numpy's warning) when there are none."""
    a = np.asarray(x, np.float64)
    return float(a[np.isfinite(a)].mean()) if np.isfinite(a).any() else float("nan")


def _with_background(masks: np.ndarray) -> np.ndarray:
    """AIR's visible masks ``[..., N, H, W]`` → ``[..., 1 + N, H, W]``, the background (what no step covers) first."""
    bg = np.clip(1 - masks.sum(-3, keepdims=True), 0, None)
    return np.concatenate([bg, masks], -3)


def evaluate_air(module: AIR, path: Path, pc: PretrainConfig) -> dict[str, Any]:
    """AIR on the first test episodes: count accuracy (steps taken vs objects, the agent included), FG-ARI of the
    glimpse masks, reconstruction MSE, class accuracy and track consistency (steps matched across frames)."""
    d = load_episodes(path, module.resolution, pc.eval_episodes)
    agent, N = len(module.class_names) - 1, module.max_objects
    aris, mses, tracks, raw_tracks, errors = [], [], [], [], []
    pred_all, true_all, matched_all = [], [], []
    for e in range(len(d["frames"])):
        T = int(d["length"][e]) + 1
        frames, gt = d["frames"][e, :T], d["masks"][e, :T]
        enc = air.encode_episode(module, frames, track=True)
        soft = _with_background(enc["masks"])  # [T, 1 + N, H, W]
        aris.append(fg_ari(gt, soft.argmax(1)))
        mses.append(reconstruction_mse(enc["recon"], frames / 255.0))
        matches = [match_slots(hard_masks(soft[t])[1:], gt[t]) for t in range(T)]
        tracks.append(track_consistency(matches))
        raw = _with_background(air.encode_episode(module, frames, track=False)["masks"])
        raw_tracks.append(track_consistency([match_slots(hard_masks(raw[t])[1:], gt[t]) for t in range(T)]))
        pred = enc["class_logits"].argmax(-1)
        for t in range(T):
            labels, matched = matched_labels(matches[t], N, d["cls"][e], agent)
            pred_all.append(pred[t])
            true_all.append(labels)
            matched_all.append(matched)
            n_true = len(np.unique(gt[t][gt[t] != -1]))  # sprites and the agent
            errors.append(int((enc["z_pres"][t] > 0.5).sum()) - n_true)
    pred_np, true_np, matched_np = np.concatenate(pred_all), np.concatenate(true_all), np.concatenate(matched_all)
    err = np.asarray(errors)
    return {
        "fg_ari": float(np.nanmean(aris)),
        "mse": float(np.mean(mses)),
        "class_accuracy": class_accuracy(pred_np, true_np),
        "class_accuracy_matched": class_accuracy(pred_np, true_np, matched_np),
        "count_accuracy": float(np.mean(err == 0)),
        "count_error_mean": float(err.mean()),
        "count_error_abs": float(np.abs(err).mean()),
        "track_consistency": _nanmean(tracks),
        "track_consistency_without_matching": _nanmean(raw_tracks),
        "episodes": len(d["frames"]),
        "frames": len(err),
        "class_names": list(module.class_names),
    }


def _views(module: SlotAttentionAE | AIR, frames: np.ndarray, seed: int) -> dict[str, Any]:
    """What the figures show of an episode: recon, per-object RGB and masks, an argmax labelling, AIR's boxes."""
    if isinstance(module, AIR):
        enc = air.encode_episode(module, frames, track=True)
        return {
            "recon": enc["recon"],
            "rgb": enc["rgb"],
            "masks": enc["masks"],
            "labels": _with_background(enc["masks"]).argmax(1) - 1,  # background −1, object k → k
            "where": enc["z_where"],
            "present": enc["z_pres"] > 0.5,
            "name": "object",
        }
    enc = encode_episode(module, frames, carry=True, seed=seed)
    return {"recon": enc["recon"], "rgb": enc["rgb"], "masks": enc["masks"], "labels": enc["masks"].argmax(1)}


def figures(module: SlotAttentionAE | AIR, path: Path, run_dir: Path, seed: int = 0, n: int = 4) -> list[Path]:
    """Two PNGs of the first test episode: frames / reconstructions / segmentation, and every slot's masked RGB.

    For AIR the input panels carry each taken step's glimpse box, in its track's colour.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle
    from skimage.segmentation import mark_boundaries

    palette = np.asarray(plt.get_cmap("tab20").colors)

    def overlay(labels: np.ndarray, frame: np.ndarray) -> np.ndarray:
        """A fixed colour per label (slot k is always the same colour), blended with the frame."""
        img = 0.55 * palette[labels % len(palette)] + 0.45 * frame / 255.0
        # boundaries help at 64×64; below that they would cover the sprites
        return mark_boundaries(img, labels, color=(1, 1, 1), mode="inner") if labels.shape[0] >= 48 else img

    kind = air.KIND if isinstance(module, AIR) else KIND
    d = load_episodes(path, module.resolution, 1)
    T = int(d["length"][0]) + 1
    frames = d["frames"][0, :T]
    view = _views(module, frames, seed)
    ts = np.unique(np.linspace(0, T - 1, min(n, T)).round().astype(int))
    rgb, masks = view["rgb"][ts], view["masks"][ts]
    name = view.get("name", "slot")
    out_dir = Path(run_dir) / "figures"
    out_dir.mkdir(parents=True, exist_ok=True)

    fig, ax = plt.subplots(len(ts), 4, figsize=(8, 2 * len(ts)), squeeze=False)
    for r, t in enumerate(ts):
        labels = view["labels"][t]
        seg = (
            overlay(labels, frames[t])
            if name == "slot"
            else np.where((labels < 0)[..., None], frames[t] / 255.0, overlay(labels, frames[t]))
        )
        gt = overlay(d["masks"][0, t].astype(int) + 2, frames[t])  # agent -2 → 0, background -1 → 1
        for c, (img, title) in enumerate(
            [
                (frames[t], "input"),
                (view["recon"][t], "reconstruction"),
                (seg, f"{name}s (argmax)"),
                (gt, "ground truth"),
            ]
        ):
            ax[r, c].imshow(img, interpolation="nearest")
            ax[r, c].set_title(f"{title}, t={t}" if c == 0 else title, fontsize=8)
            ax[r, c].axis("off")
        if "where" in view:  # glimpse boxes: side s·R around (x, y), from [−1, 1] to pixel coordinates
            R = module.resolution
            for k in np.flatnonzero(view["present"][t]):
                s, x, y = view["where"][t, k]
                side = s * R
                x0, y0 = (x + 1) / 2 * R - 0.5 - side / 2, (y + 1) / 2 * R - 0.5 - side / 2
                colour = palette[k % len(palette)]
                ax[r, 0].add_patch(Rectangle((x0, y0), side, side, fill=False, edgecolor=colour, linewidth=1))
        ax[r, 0].set_title(
            f"input, t={t}" + (f", {int(view['present'][t].sum())} objects" if "where" in view else ""), fontsize=8
        )
    fig.tight_layout()
    p1 = out_dir / f"pretrain-{kind}-reconstructions.png"
    fig.savefig(p1, dpi=100)
    plt.close(fig)

    K = masks.shape[1]
    fig, ax = plt.subplots(len(ts), K, figsize=(1.3 * K, 1.4 * len(ts)), squeeze=False)
    for r in range(len(ts)):
        for k in range(K):
            ax[r, k].imshow(rgb[r, k] * masks[r, k][..., None] + (1 - masks[r, k][..., None]), interpolation="nearest")
            ax[r, k].set_title(f"{name} {k}  {masks[r, k].mean():.0%}", fontsize=7)
            ax[r, k].axis("off")
    fig.tight_layout()
    p2 = out_dir / f"pretrain-{kind}-{name}s.png"
    fig.savefig(p2, dpi=100)
    plt.close(fig)
    return [p1, p2]
