"""Saving and loading a trained encoder (SA or AIR): one file with its kind, hyperparameters and weights.

A checkpoint of another encoder, another resolution or (when the caller says what it wants) another
architecture is a :class:`~envs.errors.CheckpointError` naming the difference, never a
silent mismatch.
"""

from __future__ import annotations

from collections.abc import Collection
from pathlib import Path
from typing import Any

import torch
from torch import nn


def save_encoder(module: nn.Module, path: Path, kind: str, meta: dict[str, Any] | None = None) -> Path:
    """The trained encoder with what rebuilds it; written to a temporary name, then renamed."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    blob = {"kind": kind, "hparams": dict(module.hparams), "state": module.state_dict(), "meta": meta or {}}
    tmp = path.with_name(path.name + ".tmp")
    torch.save(blob, tmp)
    tmp.replace(path)
    return path


def load_encoder(
    path: Path, cls: type[nn.Module], kind: str, name: str, resolution: int | None = None
) -> tuple[Any, dict[str, Any]]:
    """Rebuild a saved encoder of class ``cls``; a missing, damaged, other-encoder or other-resolution file is
    a CheckpointError (``name`` says which encoder in the message)."""
    from envs.errors import CheckpointError

    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"no encoder checkpoint at {path}")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=False)
        found, hparams = blob.get("kind"), dict(blob["hparams"])
    except Exception as e:  # torch raises many kinds on a damaged file
        raise CheckpointError(f"{path} is not a readable encoder checkpoint: {e}") from e
    check_compatible(path, found, hparams, resolution, kind=kind, name=name)
    module = cls(**hparams)
    try:
        module.load_state_dict(blob["state"])
    except RuntimeError as e:
        raise CheckpointError(f"{path} does not fit this configuration of the {name} encoder: {e}") from e
    module.eval()
    return module, blob.get("meta", {})


def check_compatible(
    path: Path,
    found: Any,
    hparams: dict[str, Any],
    resolution: int | None,
    want: dict | None = None,
    *,
    kind: str,
    name: str,
    read_out: Collection[str] = (),
) -> None:
    """Refuse a checkpoint of another encoder, resolution or (when ``want`` is given) architecture.

    Keys in ``read_out`` (settings that do not change the trained weights) may differ.
    """
    from envs.errors import CheckpointError

    if found != kind:
        article = "an" if name[:1] in "AEIOU" else "a"
        raise CheckpointError(f"{path} holds a {found!r} encoder, not {article} {name} ({kind!r}) one")
    if resolution is not None and hparams.get("resolution") != resolution:
        raise CheckpointError(
            f"{path} was trained at {hparams.get('resolution')}×{hparams.get('resolution')} pixels, "
            f"the config asks for {resolution}×{resolution}; use another --run-dir"
        )
    for key, value in (want or {}).items():
        if key == "image_every" or key in read_out:
            continue
        if hparams.get(key) != value:
            raise CheckpointError(
                f"{path} was trained with {key}={hparams.get(key)!r}, the config asks for {value!r}; "
                "use another --run-dir"
            )
