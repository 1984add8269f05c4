"""Shared fixtures: small datasets collected once per test session."""

from __future__ import annotations

import warnings

import lightning as L
import pytest
import torch

import envs  # noqa: F401  (registers the env grid)
from envs.datasets import collect

# the suite's models are small: one thread is as fast, and two oversubscribe a 2-core machine that
# also runs a training in the background
torch.set_num_threads(1)
warnings.filterwarnings("ignore", message=".*observation space (minimum|maximum) value is.*")


@pytest.fixture(scope="session")
def multi_dataset(tmp_path_factory):
    path = tmp_path_factory.mktemp("data") / "2p2s.h5"
    collect("daft/PushSwitch-2P2S-v2", episodes=4, out=path, policy="random", seed=3, progress=False)
    return path


@pytest.fixture(scope="session")
def pixel_dataset(tmp_path_factory):
    path = tmp_path_factory.mktemp("data") / "2p_pixels.h5"
    collect(
        "daft/PushSwitch-2P-v2",
        episodes=2,
        out=path,
        policy="scripted",
        seed=0,
        progress=False,
        env_kwargs={"obs_mode": "pixels", "image_size": 32},
    )
    return path


class SaveWeights(L.Callback):
    """Each DDP rank writes its final weights (of ``module.<part>``, or the module), so a test can compare them."""

    def __init__(self, folder: str, part: str | None = None):
        self.folder, self.part = folder, part

    def on_train_end(self, trainer, module):
        net = getattr(module, self.part) if self.part else module
        torch.save(net.state_dict(), f"{self.folder}/rank{trainer.global_rank}.pt")


def fit_on_two_ranks(module, data, folder, part: str | None = None) -> tuple[dict, dict]:
    """A few steps of ``module`` under DDP with two CPU processes (gloo); the final weights of both ranks."""
    trainer = L.Trainer(
        max_steps=3,
        accelerator="cpu",
        devices=2,
        strategy="ddp_spawn",
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        callbacks=[SaveWeights(str(folder), part)],
        limit_val_batches=0,
        num_sanity_val_steps=0,
    )
    trainer.fit(module, data)
    return torch.load(f"{folder}/rank0.pt"), torch.load(f"{folder}/rank1.pt")


def fit_steps(module, frames, masks, steps: int) -> None:
    """Fit an encoder for ``steps`` full-batch steps on ``frames``/``masks`` (two objects of class 1), on the CPU."""
    import numpy as np

    from perception.data import collate_frames

    items = [{"frames": f, "masks": k, "obj_cls": np.ones(2, np.int64)} for f, k in zip(frames, masks)]
    loader = torch.utils.data.DataLoader(items, batch_size=len(items), shuffle=True, collate_fn=collate_frames)
    trainer = L.Trainer(
        max_steps=steps,
        accelerator="cpu",
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
    )
    trainer.fit(module, loader)
