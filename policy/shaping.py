"""Potential-based reach shaping (Ng, Harada & Russell 1999): get the agent to the objects it must move.

The dense object-goal reward of Push & Switch says nothing until the gripper touches an object, so
neither PPO in imagination nor CEM finds the objects in a short budget. The potential

    Φ(s) = −min_i ‖agent position − position_i‖   over the objects i still off their goal,

(0 once every object is on its goal) adds ``w · (γ Φ(s') − Φ(s))`` to each step's reward. Shaping
of this form leaves the optimal policies unchanged; over an undiscounted plan it telescopes to
``w · (Φ(s_H) − Φ(s_0))``, which is how the planner uses it. Whether an object is off its goal is read
off the model's own per-object reward (r_i < −``threshold``), so the same shaping serves any world
model, imagined or real states alike. Not part of DAFT-RL: an option (``policy.reach``), the same for
every method.
"""

from __future__ import annotations

import torch
from torch import Tensor

from envs.spec import EnvSpec
from worldmodel.base import position_columns


class ReachPotential:
    """Φ over a batch of states: ``attrs [..., M, D]``, ``cls``, ``present [..., M]``, ``agent [..., G]``,
    per-object rewards ``[..., M]``; returns ``[...]``."""

    def __init__(self, spec: EnvSpec, threshold: float):
        self.columns = position_columns(spec)  # [C, P] each class's position in the padded row
        self.size = self.columns.shape[1]
        self.threshold = float(threshold)

    def __call__(self, attrs: Tensor, cls: Tensor, present: Tensor, agent: Tensor, rewards: Tensor) -> Tensor:
        cols = self.columns.to(cls.device)[cls.long()]  # [..., M, P], broadcast to the states' batch shape
        pos = attrs.gather(-1, cols.expand(*attrs.shape[:-1], self.size))
        dist = (pos - agent[..., None, : self.size]).norm(dim=-1)  # [..., M]
        open_ = present.bool() & (rewards < -self.threshold)
        nearest = dist.masked_fill(~open_, float("inf")).min(-1).values
        return -torch.where(open_.any(-1), nearest, torch.zeros_like(nearest))
