"""Saving and loading a trained encoder (SA or AIR): one file with its kind, hyperparameters and weights.

A checkpoint of another encoder, another resolution or (when the caller says what it wants) another
architecture is a :class:`~envs.errors.CheckpointError` naming the difference, never a
silent mismatch. So is one trained with an option this version retired, unless it was off then.
"""

from __future__ import annotations

from collections.abc import Collection, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import nn

#: the commit whose code last has the retired options (docs/experiments.md, *Retired options*)
RETIRED_IN = "e2ed4b2"


@dataclass(frozen=True)
class Retired:
    """What an encoder's checkpoints may still carry of options this version retired.

    ``options``: hyperparameters removed, each → the value that meant off (a checkpoint with it off
    loads as if it had none); ``values``: choices removed from a hyperparameter that stays.
    """

    options: Mapping[str, Any] = field(default_factory=dict)
    values: Mapping[str, Collection[Any]] = field(default_factory=dict)

    def check(self, path: Path, hparams: Mapping[str, Any], kind: str) -> None:
        """A CheckpointError naming the option (``pretrain.KIND.KEY``) if ``hparams`` has a retired one on."""
        from envs.errors import CheckpointError, drop_retired

        drop_retired(path, dict(hparams), dict(self.options), f"pretrain.{kind}.", RETIRED_IN)
        for key, gone in self.values.items():
            if key in hparams and hparams[key] in gone:
                raise CheckpointError(
                    f"{path} was trained with pretrain.{kind}.{key}={hparams[key]!r}, a choice this version "
                    f"retired (it showed no gain); retrain it. Commit {RETIRED_IN} still has it"
                )

    def strip(self, hparams: Mapping[str, Any]) -> dict[str, Any]:
        """``hparams`` less the retired options (checked off by :meth:`check`)."""
        return {k: v for k, v in hparams.items() if k not in self.options}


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
    path: Path,
    cls: type[nn.Module],
    kind: str,
    name: str,
    resolution: int | None = None,
    retired: Retired | None = None,
) -> tuple[Any, dict[str, Any]]:
    """Rebuild a saved encoder of class ``cls``; a missing, damaged, other-encoder or other-resolution file, or
    one with a ``retired`` option on, is a CheckpointError (``name`` says which encoder in the message)."""
    from envs.errors import CheckpointError

    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"no encoder checkpoint at {path}")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=False)
        found, hparams = blob.get("kind"), dict(blob["hparams"])
    except Exception as e:  # torch raises many kinds on a damaged file
        raise CheckpointError(f"{path} is not a readable encoder checkpoint: {e}") from e
    check_compatible(path, found, hparams, resolution, kind=kind, name=name, retired=retired)
    module = cls(**(retired or Retired()).strip(hparams))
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
    retired: Retired | None = None,
) -> None:
    """Refuse a checkpoint of another encoder, resolution or (when ``want`` is given) architecture, or one
    trained with a ``retired`` option on.

    Keys in ``read_out`` (settings that do not change the trained weights) may differ.
    """
    from envs.errors import CheckpointError

    if found != kind:
        article = "an" if name[:1] in "AEIOU" else "a"
        raise CheckpointError(f"{path} holds a {found!r} encoder, not {article} {name} ({kind!r}) one")
    (retired or Retired()).check(path, hparams, kind)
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
