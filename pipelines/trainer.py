"""The one Lightning ``Trainer`` every trainable stage uses: scale-out from the config, checkpoints to resume."""

from __future__ import annotations

import logging
import warnings
from pathlib import Path

import lightning as L

from pipelines.config import TrainerConfig

# Lightning's own notices (devices found, "max_steps reached", tips for its cloud products) are info
# messages; the stages print their own progress and results. Warnings still show.
logging.getLogger("lightning.pytorch.utilities.rank_zero").setLevel(logging.WARNING)
# Lightning 2.6 builds torch's LeafSpec, which torch ≥ 2.10 deprecates: upstream, and nothing to act on here
warnings.filterwarnings("ignore", message=r"`isinstance\(treespec, LeafSpec\)` is deprecated", category=FutureWarning)


def make_trainer(steps: int, t: TrainerConfig, work: Path, progress: bool) -> L.Trainer:
    """A Trainer for ``steps`` optimisation steps; strategy, devices and nodes come from ``t``.

    Checkpoints (``work/last.ckpt``, ten a run) let an interrupted stage resume; TensorBoard logs go
    beside ``work``.
    """
    from lightning.pytorch.callbacks import ModelCheckpoint
    from lightning.pytorch.loggers import TensorBoardLogger

    work.mkdir(parents=True, exist_ok=True)
    ckpt = ModelCheckpoint(dirpath=work, save_last=True, every_n_train_steps=max(1, steps // 10), save_top_k=0)
    return L.Trainer(
        max_steps=steps,
        accelerator=t.accelerator,
        devices=t.devices,
        strategy=t.strategy,
        num_nodes=t.num_nodes,
        precision=t.precision,
        logger=TensorBoardLogger(work.parent, name="tensorboard", version=work.name),
        callbacks=[ckpt],
        enable_progress_bar=progress,
        enable_model_summary=False,
        limit_val_batches=0,
        num_sanity_val_steps=0,
        log_every_n_steps=max(1, min(50, steps // 10)),
    )
