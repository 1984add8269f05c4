"""Reach shaping: get the agent to the objects it must move.

The dense object-goal reward of Push & Switch says nothing until the gripper touches an object, so
neither PPO in imagination nor CEM finds the objects in a short budget. Both read the potential

    Φ(s) = −min_i ‖agent position − position_i‖   over the objects i still off their goal,

(0 once every object is on its goal), in the form each learner needs:

* PPO (:func:`dense`) adds ``w · Φ(s')``: minus the distance the step leaves the gripper from the
  nearest object still off its goal, every step. It changes what is optimal (staying near an open
  object pays), which is the point: the potential-based form (Ng, Harada & Russell 1999), which
  leaves a discounted learner's optimum unchanged, did not outweigh what the task reward teaches an
  unskilled policy (a push in a random direction moves an object away from its goal on average), and
  PPO with it moved the gripper away from the objects (README, *Policies*). When an object reaches
  its goal the target moves to the next open one, so the term drops by ``w`` × their distance: the
  task reward has to outweigh that.
* CEM (:func:`potential`) adds ``w · (γ Φ(s') − Φ(s))``, which over an undiscounted plan telescopes
  to ``w · (Φ(s_H) − Φ(s_0))``: a reward for where the plan ends, which leads it to the objects.

Whether an object is off its goal is read off the model's own per-object reward (r_i <
−``threshold``), so the same shaping serves any world model, imagined or real states alike. Not part
of DAFT-RL: an option (``policy.reach``), the same for every method.
"""

from __future__ import annotations

from typing import TypeVar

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


T = TypeVar("T", Tensor, float)


def dense(reward: T, phi: T, weight: float) -> T:
    """PPO's shaped reward of a step that leaves Φ = ``phi``."""
    return reward + weight * phi


def potential(reward: T, phi: T, phi_before: T, weight: float, gamma: float) -> T:
    """CEM's shaped reward of a step from Φ = ``phi_before`` to Φ = ``phi``."""
    return reward + weight * (gamma * phi - phi_before)
