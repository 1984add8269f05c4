"""Frames and instance masks from pixel datasets, as a torch Dataset of single frames (for SA training).

Held in memory: a pretraining set (200 × 50 frames of 64×64) is ~120 MB, and random access into
gzip-chunked HDF5 from several loader workers would cost more than it saves.
"""

from __future__ import annotations

import os
from collections.abc import Sequence

import numpy as np
import torch
from torch.utils.data import Dataset

from envs.datasets import open_dataset
from envs.errors import DatasetError

AGENT = -2  # the agent's id in the envs' instance masks


def resize_frames(frames: np.ndarray, masks: np.ndarray | None, size: int) -> tuple[np.ndarray, np.ndarray | None]:
    """Frames ``[..., H, W, 3]`` uint8 (and id masks ``[..., H, W]``) to ``size × size``.

    scikit-image does the work: anti-aliased for frames, nearest (order 0) for masks, so ids stay ids.
    """
    if frames.shape[-2] == size:
        return frames, masks
    from skimage.transform import resize

    lead = frames.shape[:-3]
    f = frames.reshape(-1, *frames.shape[-3:])
    out = np.stack([resize(x, (size, size), anti_aliasing=True, preserve_range=True) for x in f])
    frames = np.clip(out.round(), 0, 255).astype(np.uint8).reshape(*lead, size, size, 3)
    if masks is not None:
        m = masks.reshape(-1, *masks.shape[-2:])
        mo = np.stack([resize(x, (size, size), order=0, preserve_range=True, anti_aliasing=False) for x in m])
        masks = mo.astype(masks.dtype).reshape(*lead, size, size)
    return frames, masks


def class_names(spec_classes: Sequence[str]) -> list[str]:
    """Labels of the class head: 0 background/empty slot, then the spec's classes, last the agent."""
    return ["background", *spec_classes, "agent"]


def load_episodes(path: str | os.PathLike, size: int, episodes: int | None = None) -> dict[str, np.ndarray]:
    """Frames, masks, per-object class labels and lengths of a pixels dataset, resized to ``size``."""
    with open_dataset(path) as f:
        if "frames" not in f:
            raise DatasetError(f"{path} has no frames: collect it with obs_mode: pixels")
        E = int(f.attrs["n_episodes"]) if episodes is None else min(episodes, int(f.attrs["n_episodes"]))
        frames, masks = f["frames"][:E], f["masks"][:E]
        cls, length = f["cls"][:E], f["length"][:E]
    frames, masks = resize_frames(frames, masks, size)
    return {"frames": frames, "masks": masks, "cls": cls.astype(np.int64), "length": length.astype(np.int64)}


class FrameDataset(Dataset):
    """Every valid frame (t ≤ episode length) of some pixel datasets; items are dicts of numpy arrays.

    ``obj_cls[i]`` is the class-head label of sprite index i (spec class + 1; the agent's label is
    ``n_classes - 1``), so a training step can label slots after Hungarian matching.
    """

    def __init__(self, paths: Sequence[str | os.PathLike], size: int, n_spec_classes: int, episodes: int | None = None):
        frames, masks, obj_cls = [], [], []
        self.M = 0
        loaded = [load_episodes(p, size, episodes) for p in paths]
        self.M = max(d["cls"].shape[1] for d in loaded)
        for d in loaded:
            for e in range(len(d["frames"])):
                T = int(d["length"][e]) + 1
                frames.append(d["frames"][e, :T])
                masks.append(d["masks"][e, :T])
                c = np.zeros(self.M, np.int64)
                c[: d["cls"].shape[1]] = d["cls"][e] + 1
                obj_cls.append(np.repeat(c[None], T, 0))
        self.frames = np.concatenate(frames)
        self.masks = np.concatenate(masks)
        self.obj_cls = np.concatenate(obj_cls)
        self.agent_label = n_spec_classes + 1

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, i: int) -> dict[str, np.ndarray]:
        return {"frames": self.frames[i], "masks": self.masks[i], "obj_cls": self.obj_cls[i]}


def collate_frames(items: Sequence[dict[str, np.ndarray]]) -> dict[str, torch.Tensor]:
    return {k: torch.from_numpy(np.stack([it[k] for it in items])) for k in items[0]}
