"""Object-indexed options for Push & Switch, planned through a model: which object, how hard, how long.

CEM over raw 4-D actions fails this task even with the true simulator as its model: independent
noise per step averages v3's spring-force push away, and a 10-step horizon ends before most pushes
pay. The literature's answer for pushing is a higher-level action space: act on one object, and let
the state give the low-level approach. An option here is

* the object: the next unfinished one, by the scripted expert's rule (boxes nearest first, a box
  whose goal another box holds parked beside it, then the switches);
* the approach, from the state alone (no model, nothing touched): the expert's up-over-down path
  to the point behind the box on the line to its goal (around objects in the way), or to the lever
  arm's side — :mod:`envs.push_switch.scripted` with no θ and no drive;
* the push, which the planner chooses: a constant command of ``level`` (action units, along the
  push direction) held for ``steps`` steps, then ``coast`` steps of rest while the object slides.
  Under v3's impedance drive a constant command is a constant force, so how far an object goes is
  θ's doing (mass and friction), and that is what the model must know.

Every (level, steps) pair is one candidate; its ``steps + coast`` actions are imagined through the
model in one batched rollout, and the candidate whose last step leaves the objects nearest their
goals (the model's own per-object reward, A1) is executed, open loop. Then the next decision reads
the new real state. Through the true simulator (:class:`SimulatorRollouts`) the same planner is the
ceiling of the table's row; through a world model (:class:`ModelRollouts`) it is that model's row.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import torch
from torch import Tensor

from envs.push_switch import scripted as S
from policy.networks import Observation
from worldmodel.base import Context, State, WorldModel


@dataclass(frozen=True)
class OptionSettings:
    """The push's candidates: every level × steps pair, each followed by ``coast`` steps of rest."""

    levels: tuple[float, ...] = (0.06, 0.1, 0.15, 0.22, 0.3, 0.4, 0.55, 0.75, 1.0)
    """push commands, in action units along the push (× 0.05 m of servo offset: v3's force)"""
    steps: tuple[int, ...] = (2, 4, 6, 9)
    """steps the command is held"""
    coast: int = 4
    """steps of rest after it, imagined so the scored end is where the object stops (not executed: the
    next decision reads the real state as soon as the push ends)"""
    replan: int = 2
    """> 0: after this many steps of a push, plan it again from the real state (the same object and
    way; stopping now among the candidates), as MPC replans, so a model's error in a push's first
    steps is corrected before it adds up; 0: a push runs as planned"""
    step_cost: float = 0.002
    """subtracted from a candidate's score per step held (reward units: m or rad), so of pushes that end
    alike the shortest is taken: the episode's steps are the budget (20 per switch on 2-S)"""
    memory: int = 9
    """real steps a recurrent model's state is warmed up on before each decision (as MPC's)"""


class Rollouts(Protocol):
    """What an option is scored through: the summed per-object reward after each candidate sequence."""

    def final_reward(self, obs: Observation, actions: Tensor) -> Tensor: ...  # [N, H, A] -> [N]


class SimulatorRollouts:
    """The true simulator as the model: each candidate played out from a snapshot of the env (the
    unwrapped env, so a TimeLimit wrapper counts real steps only)."""

    def __init__(self, env):
        self.base = env.unwrapped

    def observe(self, obs, action) -> None:  # the simulator needs no history
        pass

    def reset(self) -> None:
        pass

    def final_reward(self, obs: Observation, actions: Tensor) -> Tensor:
        base = self.base
        snap = base.snapshot()
        out = []
        for seq in actions.numpy():
            base.restore(snap)
            for a in seq:
                _, r, *_ = base.step(a)
            out.append(r)
        base.restore(snap)
        base.release(snap)
        return torch.tensor(out)


class ModelRollouts:
    """A world model as the model: every candidate imagined in one batched rollout from the real state,
    the recurrent state warmed up on the last real steps, with θ̂ where the model reads it."""

    def __init__(self, model: WorldModel, latents: Tensor | None, memory: int = 9):
        self.model, self.latents = model.eval(), latents
        self.memory: deque[tuple[State, Tensor]] = deque(maxlen=memory)

    def reset(self) -> None:
        self.memory.clear()

    def observe(self, obs: Observation, action: Tensor) -> None:
        if self.memory.maxlen:
            self.memory.append((State(obs.attrs, obs.cls, obs.present, obs.agent), action[None]))

    @torch.no_grad()
    def final_reward(self, obs: Observation, actions: Tensor) -> Tensor:
        model, N = self.model, actions.shape[0]
        ctx: Context = model.start_context(self.latents)
        for s, a in self.memory:
            _, _, ctx = model.predict(s, a, ctx)
        hidden = ctx.hidden
        tile = State(*(x.repeat_interleave(N, 0) for x in (obs.attrs, obs.cls, obs.present, obs.agent)))
        lat = None if self.latents is None else self.latents.repeat_interleave(N, 0)
        ctx = model.start_context(lat)
        if hidden is not None:  # [rows, ...] of the one real state, one copy per candidate
            ctx.hidden = hidden.repeat(N, *([1] * (hidden.dim() - 1)))
        _, rewards, _ = model.rollout(tile, actions.float(), ctx)
        return (rewards[:, -1] * tile.present).sum(-1)


def _target(objects: np.ndarray, cls: np.ndarray, grip: np.ndarray) -> tuple[int, np.ndarray | None] | None:
    """The object to act on and, for a box, the point to push it to (the expert's choice), or None: done."""
    K = S.K
    boxes = [i for i, c in enumerate(cls) if c == 0 and not S._box_done(objects[i])]
    free = [i for i in boxes if S._occupant(objects, cls, i) is None]
    if free:
        i = min(free, key=lambda b: float(np.linalg.norm(objects[b, K : K + 2] - grip[:2])))
        return i, objects[i, K + 6 : K + 8]
    if boxes:
        i = boxes[0]
        j = S._occupant(objects, cls, i)
        return i, S._park_point(objects[j, K + 6 : K + 8], objects[i, K + 6 : K + 8])
    for i, (row, c) in enumerate(zip(objects, cls, strict=True)):
        if c == 1 and abs(row[K + 3] - row[K + 4]) >= S.SUCCESS_DISTANCE * S.DONE_FRACTION:
            return i, None
    return None


def _box_ready(agent: np.ndarray, pos: np.ndarray, via: np.ndarray) -> tuple[bool, np.ndarray]:
    """Whether the fingers are low, behind the box and on the line to ``via``; and the push direction."""
    grip = agent[:3]
    d = via - pos
    u = d / max(float(np.linalg.norm(d)), 1e-9)
    reach = S.BOX_HALF + S._pusher_reach(u)
    rel = pos - grip[:2]
    along, across = float(rel @ u), float(rel[0] * u[1] - rel[1] * u[0])
    low = abs(grip[2] - S.PUSH_Z) < 0.006
    ready = low and abs(across) < S.ALIGN and S.BOX_HALF < along < reach + 3 * S.APPROACH_GAP
    return ready and float(np.linalg.norm(agent[3:5])) < S.SETTLED, u


def _lever_side(switch: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The lever arm's radial and the tangent that turns it toward its goal, and where the fingers push it."""
    K = S.K
    pivot, angle, goal = switch[K : K + 2], float(switch[K + 3]), float(switch[K + 4])
    radial = np.array([np.cos(angle), np.sin(angle)])
    tangent = np.array([-radial[1], radial[0]]) * np.sign(goal - angle)
    return radial, tangent, S._lever_contact(pivot, radial, tangent, S.LEVER_CONTACT)


def _lever_ready(agent: np.ndarray, switch: np.ndarray) -> tuple[bool, np.ndarray]:
    """Whether the fingers wait at the lever arm's side, and the direction that turns it toward its goal."""
    grip = agent[:3]
    radial, tangent, contact = _lever_side(switch)
    rel = grip[:2] - contact
    behind, off = float(rel @ tangent), float(rel @ radial)
    low = abs(grip[2] - S.LEVER_Z) < 0.006
    return low and -3 * S.LEVER_GAP < behind < 0.004 and abs(off) < 0.01, tangent


class OptionAgent:
    """Acts in a Push & Switch episode by object-indexed options, each push planned through ``rollouts``.

    ``act(obs)`` returns one action ``[1, 4]``: an approach step read off the state, or the next step
    of the push chosen at the last decision. ``reset`` at each new episode.
    """

    def __init__(self, rollouts: Rollouts, settings: OptionSettings | None = None):
        self.rollouts, self.s = rollouts, settings or OptionSettings()
        self.queue: list[np.ndarray] = []
        self.decisions = 0
        self.predicted: float | None = None
        self.pushing: tuple[int, bool] | None = None  # the object a push under way acts on, and whether a box
        self.pushed = 0  # its steps since it was last planned

    def reset(self) -> None:
        self.queue, self.pushing = [], None
        self.rollouts.reset()

    def candidates(self, direction: np.ndarray, dz: float, steps: tuple[int, ...] | None = None) -> Tensor:
        """``[N, H, 4]``: every (level, steps) push along ``direction``, padded with rest to one length."""
        s, steps = self.s, steps or self.s.steps
        H = max(s.steps) + s.coast
        rest = np.array([0.0, 0.0, 0.0, S.CLOSED])
        out = np.tile(rest, (len(s.levels) * len(steps), H, 1))
        for k, (level, n) in enumerate((lv, n) for lv in s.levels for n in steps):
            out[k, :n, :2] = direction * level
            out[k, :n, 2] = dz
        return torch.from_numpy(out.astype(np.float32))

    def decide(self, obs: Observation, direction: np.ndarray, dz: float, again: bool = False) -> None:
        """Score every push, queue the best one's steps (its rest is imagined, not executed); ``again``:
        a push under way planned anew, stopping now among the candidates."""
        steps = (0, *self.s.steps) if again else self.s.steps
        cand = self.candidates(direction, dz, steps)
        held = torch.tensor([float(n) for _ in self.s.levels for n in steps])
        scores = self.rollouts.final_reward(obs, cand)
        best = int((scores - self.s.step_cost * held).argmax())
        self.predicted = float(scores[best])  # the reward the model says the push and its rest end with
        n = steps[best % len(steps)]
        self.queue = list(cand[best, :n].numpy())
        self.pushed = 0
        self.decisions += 1

    @torch.no_grad()
    def act(self, obs: Observation) -> Tensor:
        action = self._act(obs)
        self.rollouts.observe(obs, torch.from_numpy(action))
        return torch.from_numpy(action)[None]

    def _act(self, obs: Observation) -> np.ndarray:
        objects = obs.attrs[0].numpy()
        cls, agent = obs.cls[0].numpy(), obs.agent[0].numpy()
        keep = obs.present[0].numpy().astype(bool)
        objects, cls = objects[keep], cls[keep]
        if self.queue and self.s.replan and self.pushed >= self.s.replan and self.pushing is not None:
            self._again(obs, objects, cls, agent)
        if self.queue:
            self.pushed += 1
            return self.queue.pop(0).astype(np.float32)
        self.pushing = None
        choice = _target(objects, cls, agent)
        if choice is None:  # everything is on its goal: hold still
            return np.array([0.0, 0.0, 0.0, S.CLOSED], np.float32)
        i, goal = choice
        K = S.K
        if goal is not None:  # a box: around what is in the way, then along the line to the goal
            pos = objects[i, K : K + 2]
            via = S._waypoint(pos, goal, S._obstacles(objects, cls, i))
            ready, u = _box_ready(agent, pos, via)
            if not ready:
                return np.append(S._approach(agent[:3], agent[3:6], S._push_start(pos, u)), S.CLOSED).astype(np.float32)
            self.decide(obs, u, (S.PUSH_Z - agent[2]) / S.ACTION_SCALE)
        else:
            ready, tangent = _lever_ready(agent, objects[i])
            if not ready:
                return np.append(self._lever_approach(agent, objects[i]), S.CLOSED).astype(np.float32)
            self.decide(obs, tangent, (S.LEVER_Z - agent[2]) / S.ACTION_SCALE)
        self.pushing = (i, goal is not None)
        if not self.queue:  # the model says no push helps: rest a step, then decide again
            return np.array([0.0, 0.0, 0.0, S.CLOSED], np.float32)
        self.pushed += 1
        return self.queue.pop(0).astype(np.float32)

    def _again(self, obs: Observation, objects: np.ndarray, cls: np.ndarray, agent: np.ndarray) -> None:
        """Plan the push under way anew from the real state, along the way it now points."""
        i, box = self.pushing
        K = S.K
        if box:
            choice = _target(objects, cls, agent)
            if choice is None or choice[0] != i:
                self.queue = []
                return
            pos = objects[i, K : K + 2]
            via = S._waypoint(pos, choice[1], S._obstacles(objects, cls, i))
            d = via - pos
            self.decide(obs, d / max(float(np.linalg.norm(d)), 1e-9), (S.PUSH_Z - agent[2]) / S.ACTION_SCALE, True)
        else:
            _, tangent = _lever_ready(agent, objects[i])
            self.decide(obs, tangent, (S.LEVER_Z - agent[2]) / S.ACTION_SCALE, True)

    @staticmethod
    def _lever_approach(agent: np.ndarray, switch: np.ndarray) -> np.ndarray:
        _, tangent, contact = _lever_side(switch)
        return S._approach(agent[:3], agent[3:6], np.array([*(contact - tangent * S.LEVER_GAP), S.LEVER_Z]))


# ------------------------------------------------------------------------------ Stacking
@dataclass(frozen=True)
class PlaceSettings:
    """Stacking's candidates: every block that can move, placed at a state-anchored point."""

    jitter: float = 0.006
    """m: the goal is also tried this far off in ±x and ±y (where a block lands depends on its mass)"""
    free_cells: int = 2
    """free grid cells per block (away from every block and goal): where a block that is in the way goes"""


class PlaceAgent:
    """Acts in a Stacking episode one pick-and-place at a time, each planned through ``rollouts``.

    The pick is a block (OP3's object-centric action mode), at its position; only a block that is not
    already in place (with every block under it in its goal stack) and has nothing on top of it can be
    picked. The place is one of a few points read off the state: the block's goal (and ± ``jitter``
    about it), or a free cell of the table. Every candidate is imagined one step ahead (OP3's horizon)
    and the best is executed. A second step (every candidate, then a block on its goal, where no single
    step put one in place) was tried and dropped: the simulator stacked 8 blocks without it, and
    through the learned models it cost 2 blocks from 0.8 to 0.0–0.4 (docs/experiments.md, 2026-12-25).
    """

    def __init__(self, rollouts: Rollouts, settings: PlaceSettings | None = None):
        from envs.stacking import scripted as T
        from envs.stacking.sim import WORKSPACE

        self.rollouts, self.s, self.T, self.scale = rollouts, settings or PlaceSettings(), T, WORKSPACE
        self.decisions = 0

    def reset(self) -> None:
        self.rollouts.reset()

    def _geometry(self, objects: np.ndarray) -> tuple[np.ndarray, np.ndarray, list[int]]:
        """Positions, goals, and the blocks that may be picked: not in place, nothing on top."""
        T = self.T
        pos, goal = objects[:, T.K : T.K + 3].astype(np.float64), objects[:, T.K + 7 : T.K + 10].astype(np.float64)
        done = np.linalg.norm(pos - goal, axis=1) < T.SUCCESS_DISTANCE
        same = np.linalg.norm(goal[:, None, :2] - goal[None, :, :2], axis=-1) < 1e-6
        below = same & (goal[None, :, 2] < goal[:, None, 2] - 1e-6)
        placed = [bool(done[i] and done[below[i]].all()) for i in range(len(pos))]
        movable = [
            i for i in range(len(pos)) if not placed[i] and T._topmost(pos, pos[i], pos[i, 2] + T.BLOCK_HALF, i) < 0
        ]
        return pos, goal, movable

    def _places(self, pos: np.ndarray, goal: np.ndarray, i: int) -> list[np.ndarray]:
        j = self.s.jitter
        out = [goal[i, :2] + d for d in ((0, 0), (j, 0), (-j, 0), (0, j), (0, -j))]
        taken = np.concatenate([pos[:, :2], goal[:, :2]])
        free = [c for c in self.T.GRID if np.min(np.linalg.norm(taken - c, axis=1)) > self.T.CLEAR]
        free.sort(key=lambda c: float(np.linalg.norm(c - pos[i, :2])))
        return out + free[: self.s.free_cells]

    def _action(self, pick: np.ndarray, place: np.ndarray) -> np.ndarray:
        return np.clip(np.concatenate([pick[:2], place[:2]]) / self.scale, -1.0, 1.0).astype(np.float32)

    def candidates(self, objects: np.ndarray) -> np.ndarray:
        """``[N, 4]`` one-step pick-and-places of every movable block (empty: nothing can move)."""
        pos, goal, movable = self._geometry(objects)
        out = [self._action(pos[i], p) for i in movable for p in self._places(pos, goal, i)]
        return np.stack(out) if out else np.zeros((0, 4), np.float32)

    @torch.no_grad()
    def act(self, obs: Observation) -> Tensor:
        keep = obs.present[0].numpy().astype(bool)
        objects = obs.attrs[0].numpy()[keep]
        first = self.candidates(objects)
        if not len(first):  # every block in place: a pick on an empty spot changes nothing
            action = self._action(np.full(2, self.scale), np.full(2, self.scale))
        else:
            action = first[int(self.rollouts.final_reward(obs, torch.from_numpy(first)[:, None]).argmax())]
        self.decisions += 1
        a = torch.from_numpy(np.asarray(action, np.float32))
        self.rollouts.observe(obs, a)
        return a[None]


def option_agent(benchmark: str, rollouts: Rollouts) -> OptionAgent | PlaceAgent:
    """The options of a benchmark: pushes (Push & Switch) or pick-and-places (Stacking)."""
    if benchmark == "push_switch":
        return OptionAgent(rollouts)
    if benchmark == "stacking":
        return PlaceAgent(rollouts)
    raise ValueError(f"no object-indexed options for the {benchmark!r} benchmark (push_switch, stacking)")
