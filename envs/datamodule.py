"""A Lightning DataModule over HDF5 trajectory files: windows of T steps as object batches."""

from __future__ import annotations

import json
import os
import zlib
from collections.abc import Sequence
from pathlib import Path

import lightning as L
import numpy as np
from torch.utils.data import ConcatDataset, DataLoader

from envs.datasets import TrajectoryWindows, collate, open_dataset
from envs.errors import DatasetError
from envs.spec import EnvSpec


def episode_split(
    path: str | os.PathLike, n_episodes: int, val_fraction: float, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """(training, held-out) episode indices of one dataset file, the training ones in drawn order.

    The permutation is seeded by the run's seed and the file's name alone, so the normaliser, every
    world model (whatever other files it reads beside this one), the reward head and every held-out
    figure hold out the same episodes of a file. (Drawn from one stream over a model's list of files,
    a baseline that reads D_single first held out other D_multi episodes than DAFT's Step 2.)
    """
    order = np.random.default_rng([seed, zlib.crc32(Path(path).stem.encode())]).permutation(n_episodes)
    n_val = round(n_episodes * val_fraction) if n_episodes > 1 else 0
    return order[n_val:], np.sort(order[:n_val])


def write_splits(paths: Sequence[str | os.PathLike], val_fraction: float, seed: int, out: Path) -> dict:
    """Record every file's held-out episodes in ``out`` (JSON), for a run directory: what no model trained on."""
    record: dict = {"seed": seed, "val_fraction": val_fraction, "held_out": {}}
    for path in paths:
        with open_dataset(path) as f:
            E = int(f.attrs["n_episodes"])
        record["held_out"][Path(path).stem] = episode_split(path, E, val_fraction, seed)[1].tolist()
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(f".{os.getpid()}.tmp")  # parallel model jobs write the same record
    lines = [f"  {json.dumps(k)}: {json.dumps(v)}" for k, v in record["held_out"].items()]
    head = f'{{"seed": {seed}, "val_fraction": {val_fraction}, "held_out": {{\n'
    tmp.write_text(head + ",\n".join(lines) + "\n}}\n")  # one line a dataset
    tmp.replace(out)
    return record


class TrajectoryDataModule(L.LightningDataModule):
    """Windows of ``window`` steps from one or more files of one spec, split into train/val by episode.

    Splitting by episode (not by window) keeps overlapping windows of one episode out of both sets;
    each file's split is :func:`episode_split`'s, the same in every module that reads the file.
    ``train_fraction`` trains on that share of each file's training episodes (at least one); the
    held-out episodes stay the same, so models trained on less data are scored on the same windows.
    Files of different object counts mix: :func:`~envs.datasets.collate` pads objects, ``present``
    marks the real ones.
    """

    def __init__(
        self,
        paths: Sequence[str | os.PathLike] | str | os.PathLike,
        window: int,
        batch_size: int,
        val_fraction: float = 0.1,
        seed: int = 0,
        num_workers: int = 0,
        spec: EnvSpec | None = None,
        skip_success: bool = False,
        train_fraction: float = 1.0,
    ):
        super().__init__()
        self.paths = [paths] if isinstance(paths, (str, os.PathLike)) else list(paths)
        if not self.paths:
            raise DatasetError("no dataset files given")
        if not 0.0 <= val_fraction < 1.0:
            raise DatasetError(f"val_fraction must be in [0, 1), got {val_fraction}")
        if not 0.0 < train_fraction <= 1.0:
            raise DatasetError(f"train_fraction must be in (0, 1], got {train_fraction}")
        self.train_fraction = train_fraction
        self.window, self.batch_size = window, batch_size
        self.val_fraction, self.seed, self.num_workers = val_fraction, seed, num_workers
        self.spec, self.skip_success = spec, skip_success
        self.train_set: ConcatDataset | None = None
        self.val_set: ConcatDataset | None = None

    def setup(self, stage: str | None = None) -> None:
        if self.train_set is not None:
            return
        train, val = [], []
        for path in self.paths:
            with open_dataset(path, self.spec) as f:
                spec = EnvSpec.from_json(f.attrs["spec"])
                E = int(f.attrs["n_episodes"])
            if self.spec is None:
                self.spec = spec
            rest, held = episode_split(path, E, self.val_fraction, self.seed)
            skip = self.skip_success
            rest = rest[: max(1, round(len(rest) * self.train_fraction))]
            train.append(TrajectoryWindows(path, self.window, self.spec, sorted(rest.tolist()), skip))
            if len(held):
                val.append(TrajectoryWindows(path, self.window, self.spec, held.tolist(), skip))
        self.train_set = ConcatDataset(train)
        self.val_set = ConcatDataset(val) if val else None

    def train_dataloader(self) -> DataLoader:
        return DataLoader(
            self.train_set,
            batch_size=self.batch_size,
            shuffle=True,
            collate_fn=collate,
            num_workers=self.num_workers,
            drop_last=False,
        )

    def eval_dataloader(self) -> DataLoader:
        """Held-out windows in a fixed order (the training windows, unshuffled, when there is no validation split)."""
        data = self.val_set if self.val_set is not None else self.train_set
        return DataLoader(
            data, batch_size=self.batch_size, shuffle=False, collate_fn=collate, num_workers=self.num_workers
        )

    def val_dataloader(self) -> DataLoader:
        if self.val_set is None:
            return []
        return DataLoader(
            self.val_set, batch_size=self.batch_size, shuffle=False, collate_fn=collate, num_workers=self.num_workers
        )
