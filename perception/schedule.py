"""The optimiser both encoders train with: Adam, a linear warm-up, then an exponential decay (SA's schedule)."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import torch


def adam_warmup_decay(
    parameters: Iterable[torch.nn.Parameter], lr: float, warmup_steps: int, decay_rate: float, decay_steps: int
) -> dict[str, Any]:
    """Lightning's ``configure_optimizers`` answer: ``lr · min(1, step / warmup) · decay_rate^(step / decay_steps)``."""
    opt = torch.optim.Adam(parameters, lr=lr)

    def factor(step: int) -> float:
        warm = min(1.0, (step + 1) / warmup_steps) if warmup_steps > 0 else 1.0
        return warm * decay_rate ** (step / decay_steps)

    sched = torch.optim.lr_scheduler.LambdaLR(opt, factor)
    return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step"}}
