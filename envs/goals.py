"""Which attribute of each class is the goal, and which one has to reach it: the goal-conditioned view.

A goal-conditioned learner with hindsight relabelling (HER) needs the reward as a function of an
*achieved* and a *desired* goal, so that a goal can be replaced by one the episode reached. In the
object rows both sit side by side: a box's ``position`` has to come within ``threshold`` of its
``goal``, a switch's ``angle`` within ``threshold`` of its ``goal_angle`` (the success test of the
task). :class:`GoalColumns` reads and writes those columns in a batch of rows, for any object count.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from envs.errors import SpecError
from envs.spec import EnvSpec

#: benchmark → (class → (achieved attribute, desired attribute), success distance)
GOAL_ATTRIBUTES: dict[str, tuple[dict[str, tuple[str, str]], float]] = {
    "push_switch": ({"box": ("position", "goal"), "switch": ("angle", "goal_angle")}, 0.05),
}


@dataclass
class GoalColumns:
    """Per class, the row columns of the achieved and the desired goal (``[C, W]``, padded to the widest
    with a mask), and the distance under which an object counts as on its goal."""

    achieved: Tensor  # [C, W] long
    desired: Tensor  # [C, W] long
    mask: Tensor  # [C, W] bool: which of the W columns the class uses
    threshold: float
    D: int

    @classmethod
    def of(cls, spec: EnvSpec) -> GoalColumns:
        if spec.name not in GOAL_ATTRIBUTES:
            raise SpecError(
                f"spec {spec.name!r} has no goal attributes; goal-conditioned learning knows {sorted(GOAL_ATTRIBUTES)}"
            )
        pairs, threshold = GOAL_ATTRIBUTES[spec.name]
        ach, des = [], []
        for c in spec.classes:
            if c.name not in pairs:
                raise SpecError(f"spec {spec.name!r}: class {c.name!r} has no goal attribute")
            a, d = (c.slices()[name] for name in pairs[c.name])
            if a.stop - a.start != d.stop - d.start:
                raise SpecError(f"class {c.name!r}: {pairs[c.name]} differ in size")
            ach.append(list(range(a.start, a.stop)))
            des.append(list(range(d.start, d.stop)))
        W = max(len(a) for a in ach)
        # a class narrower than W points its unused columns at column D, a scratch column (write_goals)

        def pad(cols: list[int]) -> list[int]:
            return cols + [spec.D] * (W - len(cols))

        mask = torch.tensor([[k < len(a) for k in range(W)] for a in ach])
        return cls(torch.tensor([pad(a) for a in ach]), torch.tensor([pad(d) for d in des]), mask, threshold, spec.D)

    @property
    def width(self) -> int:
        return self.achieved.shape[1]

    def _gather(self, attrs: Tensor, cls: Tensor, cols: Tensor) -> Tensor:
        idx = cols.to(cls.device)[cls.long()]  # [..., M, W]
        scratch = torch.cat([attrs, torch.zeros_like(attrs[..., :1])], -1)
        return scratch.gather(-1, idx) * self.mask.to(attrs.device)[cls.long()]

    def achieved_goals(self, attrs: Tensor, cls: Tensor) -> Tensor:
        """``[..., M, W]``: what each object has reached (zero in a class's unused columns)."""
        return self._gather(attrs, cls, self.achieved)

    def desired_goals(self, attrs: Tensor, cls: Tensor) -> Tensor:
        """``[..., M, W]``: each object's goal, as the rows carry it."""
        return self._gather(attrs, cls, self.desired)

    def write_goals(self, attrs: Tensor, cls: Tensor, goals: Tensor) -> Tensor:
        """The rows with every object's desired goal replaced by ``goals [..., M, W]`` (a new tensor)."""
        idx = self.desired.to(cls.device)[cls.long()]
        scratch = torch.cat([attrs, torch.zeros_like(attrs[..., :1])], -1)
        return scratch.scatter(-1, idx, goals.to(attrs.dtype))[..., : self.D]

    def distances(self, attrs: Tensor, cls: Tensor) -> Tensor:
        """``[..., M]``: each object's distance from its goal (Euclidean over the goal's columns)."""
        return (self.achieved_goals(attrs, cls) - self.desired_goals(attrs, cls)).norm(dim=-1)

    def object_rewards(self, attrs: Tensor, cls: Tensor, present: Tensor) -> Tensor:
        """``[..., M]``: −1 for an object off its goal, 0 on it (and in an empty slot)."""
        return -((self.distances(attrs, cls) >= self.threshold) & present.bool()).float()

    def reward(self, attrs: Tensor, cls: Tensor, present: Tensor) -> Tensor:
        """``[...]``: minus the share of present objects off their goal (0 exactly when the task is solved)."""
        off = (self.distances(attrs, cls) >= self.threshold) & present.bool()
        return -off.float().sum(-1) / present.float().sum(-1).clamp(min=1)
